"""Validated, frozen configuration.

Every parameter carries its unit (in its description, as `[unit]`) and its valid range (pydantic
bounds), the way FEBio declares its parameters. Unknown keys are errors (`extra="forbid"`). Every
number, also inside a vector or a table, must be finite and at most `MAX_ABS` in magnitude.
`load_toml` turns any problem into a `ConfigError` that names the file and the key. Its two
halves are the project's one TOML reader (`read_toml`) and one validation-error formatter
(`format_validation_error`); the part map of `thorax import` uses them too, with its own
error class. `with_overrides` applies the `--set KEY=VALUE` overrides of the study commands
(dotted keys, TOML values) to a config, validated by the same model.
"""
from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from .errors import ThoraxError

# No value of this model comes near it in SI units (the largest bound, a Young's modulus, is
# 1e11 Pa), and the kernels run in float32: without the bound a NaN or 1e308 gravity would pass
# and then blow the run up, blamed on the time step. Fields with a physical range declare their own tighter bounds.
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
    # dotted keys that a validator derives from other keys (BreatheConfig: muscles.timing from
    # [protocol]); `editable_dict` leaves them out, so an edited config derives them again
    DERIVED_KEYS: ClassVar[tuple[str, ...]] = ()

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

    def editable_dict(self) -> dict[str, Any]:
        """model_dump() without the DERIVED_KEYS: the input to edit and validate again."""
        data = self.model_dump()
        for key in self.DERIVED_KEYS:
            *path, last = key.split(".")
            node = data
            for k in path:
                node = node.get(k, {}) if isinstance(node, dict) else {}
            if isinstance(node, dict):
                node.pop(last, None)
        return data


C = TypeVar("C", bound=Config)


def format_validation_error(err: ValidationError, source: str = "<config>") -> str:
    """One line per problem: `file: key 'a.b': message (got value)`."""
    lines = []
    for e in err.errors():
        loc = list(e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling; see the documented keys)"
        elif e["type"] == "missing" and loc and isinstance(loc[-1], int):
            # a vector or matrix row that is too short: pydantic reports its first absent item
            msg = f"too few values (item {loc.pop()} is missing)"
        key = ".".join(str(p) for p in loc) or "<root>"
        got = e.get("input")
        got_s = "" if e["type"] in ("extra_forbidden", "missing") else f" (got {got!r})"
        lines.append(f"{source}: key '{key}': {msg}{got_s}")
    return "\n".join(lines)


def parse_config(cls: type[C], data: dict[str, Any], source: str = "<config>",
                 error: type[ThoraxError] = ConfigError) -> C:
    """Validate a dict into `cls`, raising `error` (ConfigError) that names `source` and the key."""
    try:
        return cls.model_validate(data)
    except ValidationError as err:
        raise error(format_validation_error(err, source)) from None


def read_toml(path: str | Path, error: type[ThoraxError] = ConfigError, what: str = "config") -> dict[str, Any]:
    """The table of a UTF-8 TOML file; `error` (ConfigError) names the file when it is missing, not
    UTF-8 text or malformed. `what` names the kind of file in the messages ('config', 'part map')."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {what} file not found")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as err:
        raise error(f"{path}: not a TOML {what}: the file is not UTF-8 text (byte {err.start} "
                    f"is {err.object[err.start:err.start + 1]!r})") from None
    except tomllib.TOMLDecodeError as err:
        raise error(f"{path}: malformed TOML: {err}") from None


def load_toml(cls: type[C], path: str | Path, error: type[ThoraxError] = ConfigError, what: str = "config") -> C:
    """Read a TOML file into a validated config of type `cls` (`read_toml`, then `parse_config`)."""
    return parse_config(cls, read_toml(path, error, what), str(path), error)


def parse_override(text: str) -> tuple[list[str], Any]:
    """`KEY=VALUE` -> (key path, value): a dotted key ('protocol.activation_scale') and a TOML
    value (6e-2, true, [1, 2], "text"; a bare word that is no TOML value is taken as a string, so
    `mesh=coarse` works). ConfigError names the override when it has no '=' or an empty key part."""
    key, sep, raw = text.partition("=")
    path = [k.strip() for k in key.split(".")]
    if not sep or not all(path) or not raw.strip():
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE with a dotted key, e.g. "
                          "--set protocol.activation_scale=0.06")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return path, value


def with_overrides(cfg: C, sets: list[str] | tuple[str, ...], source: str = "<config>") -> C:
    """`cfg` with each `--set KEY=VALUE` of `sets` applied in order, validated by cfg's own model:
    an unknown key, a wrong type or an out-of-range value is a ConfigError naming the key (and
    the source with the overrides)."""
    if not sets:
        return cfg
    pairs = [(".".join(path), value, f"--set {text!r}") for text in sets for path, value in [parse_override(text)]]
    return _apply(cfg, pairs, f"{source} with --set {' '.join(sets)}", source)


def with_values(cfg: C, values: dict[str, Any], source: str = "<config>") -> C:
    """`cfg` with {dotted key: value} applied in order (a parameter study's case), validated as
    `with_overrides` does; the error names `source` and the key."""
    if not values:
        return cfg
    pairs = [(key, value, f"{key} = {value!r}") for key, value in values.items()]
    return _apply(cfg, pairs, f"{source} with " + ", ".join(f"{k}={v!r}" for k, v in values.items()), source)


def _apply(cfg: C, pairs: list[tuple[str, Any, str]], label: str, source: str) -> C:
    data = cfg.editable_dict()
    for key, value, what in pairs:
        path = [k.strip() for k in key.split(".")]
        if not all(path):
            raise ConfigError(f"{source}: {what}: expected a dotted key such as protocol.activation_scale")
        node = data
        for i, k in enumerate(path[:-1]):
            nxt = _child(node, k)
            if isinstance(nxt, tuple):  # a vector's item is set by its index: k_rot_Nm_rad.0
                nxt = list(nxt)
                node[int(k) if isinstance(node, list) else k] = nxt
            if not isinstance(nxt, (dict, list)):
                where = ".".join(path[: i + 1])
                kind = "unknown key" if nxt is None else "not a table"
                raise ConfigError(f"{source}: {what}: key '{where}': {kind}")
            node = nxt
        last = path[-1]
        if isinstance(node, list):
            if not (last.isdigit() and int(last) < len(node)):
                raise ConfigError(f"{source}: {what}: key '{key}': no item {last} (the vector has {len(node)})")
            node[int(last)] = value
        else:
            node[last] = value
    return parse_config(type(cfg), data, label)


def _child(node: Any, k: str) -> Any:
    if isinstance(node, dict):
        return node.get(k)
    if isinstance(node, list) and k.isdigit() and int(k) < len(node):
        return node[int(k)]
    return None
