"""Small text helpers shared by the deck writers: numbers that fit a fixed-width field, the
flattened config for the header comment, and the header's lines."""
from __future__ import annotations

import json
import math

from .content import FRAME, UNITS, DeckContent


def real(x: float, width: int = 10) -> str:
    """`x` right-justified in `width` characters, with as many significant digits as fit, always
    with a '.' or an exponent (a fixed-format real field, LS-DYNA Keyword User's Manual,
    'General card format'); fields of 16 characters or more keep one leading blank, so that
    adjacent numbers stay apart for a reader. ValueError for a non-finite x."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"{x} cannot be written into a deck")
    room = width - 1 if width >= 16 else width
    if x == 0.0:
        return "0.0".rjust(width)
    candidates = [repr(x)]
    # fewer digits until it fits; the exponent without its padding ('7.00925e-6') also counts
    for p in range(17, 0, -1):
        mantissa, _, exponent = f"{x:.{p - 1}e}".partition("e")
        candidates += [f"{x:.{p}g}", f"{mantissa}e{int(exponent)}"]
    for text in candidates:
        if "." not in text and "e" not in text:
            text += "."
        if len(text) <= room:
            return text.rjust(width)
    raise ValueError(f"{x} does not fit a field of {width} characters")


def integer(i: int, width: int = 10) -> str:
    """An integer right-justified in `width` characters."""
    text = str(int(i))
    if len(text) > width:
        raise ValueError(f"{i} does not fit a field of {width} characters")
    return text.rjust(width)


def flat_config(config: dict, prefix: str = "") -> list[tuple[str, str]]:
    """[(dotted key, JSON value)] of every leaf of the resolved config, in its order."""
    out = []
    for k, v in config.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out += flat_config(v, key + ".")
        else:
            out.append((key, json.dumps(v)))
    return out


def header_lines(content: DeckContent, fmt: str, carried: list[str], not_carried: list[str]) -> list[str]:
    """The header comment (without comment markers): source, checksum, config, units, what the
    deck carries and what it cannot carry, then the config's every key."""
    s = content.source
    lines = [f"taichi-thorax breathing model, {fmt} deck",
             f"source mesh: {s.mesh_path}",
             f"source mesh sha256: {s.mesh_sha256 or 'unknown (the mesh sidecar has none)'}",
             f"config: {s.config_source}" + (f"; overrides: {' '.join(s.overrides)}" if s.overrides else ""),
             f"units: {UNITS}",
             f"frame: {FRAME}",
             f"nodes {content.n_nodes}, tets {content.n_tets}, parts {len(content.parts)}, "
             f"muscle springs {content.springs.n}, rigid bodies {len(content.bodies)}, joints {len(content.joints)}",
             "carried:"]
    lines += [f"  - {c}" for c in carried]
    lines += ["not carried:"] + [f"  - {c}" for c in not_carried]
    lines += ["resolved config (dotted key = JSON value):"]
    lines += [f"  {k} = {v}" for k, v in flat_config(s.config)]
    return lines
