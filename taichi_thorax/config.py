"""Validated, frozen configuration.

Every parameter carries its unit (in its description, as `[unit]`) and its valid range (pydantic
bounds), the way FEBio declares its parameters. Unknown keys are errors (`extra="forbid"`). Every
number, also inside a vector or a table, must be finite and at most `MAX_ABS` in magnitude.
`load_toml` turns any validation problem into a `ConfigError` that names the file and the key.
"""
from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from .errors import ThoraxError

# No value of this model comes near it in SI units (the largest bound, a Young's modulus, is
# 1e11 Pa), and the kernels run in float32: a NaN or 1e308 gravity used to pass and then blow the
# run up, blamed on the time step. Fields with a physical range declare their own tighter bounds.
MAX_ABS = 1e12


class ConfigError(ThoraxError, ValueError):
    """A configuration value is wrong; the message names the file (if any) and the key."""

    exit_code = 2


def _out_of_range(v: Any, where: str = "") -> str | None:
    """The first number in v (a scalar, vector or table) beyond MAX_ABS, described; else None."""
    if isinstance(v, float) and math.isfinite(v) and abs(v) > MAX_ABS:
        return f"{where} = {v:g} is beyond the range +-{MAX_ABS:g}"
    if isinstance(v, (tuple, list)):
        return next((m for i, c in enumerate(v) if (m := _out_of_range(c, f"{where}[{i}]"))), None)
    if isinstance(v, dict):
        return next((m for k, c in v.items() if (m := _out_of_range(c, f"{where}.{k}"))), None)
    return None


class Config(BaseModel):
    """Base of every config: frozen, validated, unknown keys rejected, numbers finite and bounded."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)

    @field_validator("*", mode="after")
    @classmethod
    def _bounded(cls, v, info):
        # nested configs check their own fields; this catches the vectors and tables, which have
        # no per-component bounds of their own
        if not isinstance(v, BaseModel) and (msg := _out_of_range(v, info.field_name)):
            raise ValueError(msg)
        return v

    def to_dict(self) -> dict[str, Any]:
        """The fully resolved config as plain JSON-able data (written into each run folder)."""
        return json.loads(self.model_dump_json())


C = TypeVar("C", bound=Config)


def format_validation_error(err: ValidationError, source: str = "<config>") -> str:
    """One line per problem: `file: key 'a.b': message (got value)`."""
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "<root>"
        msg = e["msg"].removeprefix("Value error, ")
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
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not a TOML config: the file is not UTF-8 text (byte {err.start} "
                          f"is {err.object[err.start:err.start + 1]!r})") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: malformed TOML: {err}") from None
    return parse_config(cls, data, str(path))
