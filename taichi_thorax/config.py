"""Validated, frozen configuration.

Every parameter carries its unit (in its description, as `[unit]`) and its valid range (pydantic
bounds), the way FEBio declares its parameters. Unknown keys are errors (`extra="forbid"`).
`load_toml` turns any validation problem into a `ConfigError` that names the file and the key.
"""
from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError


class ConfigError(ValueError):
    """A configuration value is wrong; the message names the file (if any) and the key."""


class Config(BaseModel):
    """Base of every config: frozen, validated, unknown keys rejected."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    def to_dict(self) -> dict[str, Any]:
        """The fully resolved config as plain JSON-able data (written into each run folder)."""
        return json.loads(self.model_dump_json())


C = TypeVar("C", bound=Config)


def format_validation_error(err: ValidationError, source: str = "<config>") -> str:
    """One line per problem: `file: key 'a.b': message (got value)`."""
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "<root>"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling; see the documented keys)"
        got = e.get("input")
        got_s = "" if e["type"] in ("extra_forbidden", "missing") else f" (got {got!r})"
        lines.append(f"{source}: key '{key}': {msg}{got_s}")
    return "\n".join(lines)


def parse_config(cls: type[C], data: dict[str, Any], source: str = "<config>") -> C:
    """Validate a dict into `cls`, raising ConfigError that names `source` and the key."""
    try:
        return cls.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None


def load_toml(cls: type[C], path: str | Path) -> C:
    """Read a TOML file into a validated config of type `cls`."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: malformed TOML: {err}") from None
    return parse_config(cls, data, str(path))
