"""The tested environment: the versions pinned in constraints.txt against those installed.

`thorax --version` prints the project's version, Python's, and for each key dependency the
installed version beside the tested (pinned) one, so a report from another machine says at once
whether it ran the tested environment.
"""
from __future__ import annotations

import platform
from importlib import metadata
from pathlib import Path

from . import __version__

KEY_PACKAGES = ("taichi", "numpy", "scipy", "gmsh", "meshio", "pydantic", "typer", "rich", "matplotlib", "dask",
                "distributed", "salib", "optuna")
CONSTRAINTS = Path(__file__).resolve().parents[1] / "constraints.txt"


def pinned(path: Path = CONSTRAINTS) -> dict[str, str]:
    """{package name (lower case, '-' for '_'): version} from a pip constraints file."""
    if not path.is_file():
        return {}
    out = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, ver = line.split("==", 1)
            out[name.strip().lower().replace("_", "-")] = ver.strip()
    return out


def installed(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def report() -> list[tuple[str, str | None, str | None]]:
    """(package, installed, tested) for the key packages."""
    pins = pinned()
    return [(n, installed(n), pins.get(n)) for n in KEY_PACKAGES]


def version_text() -> str:
    lines = [f"taichi-thorax {__version__} (Python {platform.python_version()}, {platform.machine()})"]
    for name, have, want in report():
        flag = "" if want is None or have == want else f"  (tested: {want})"
        lines.append(f"  {name:<11} {have or 'not installed'}{flag}")
    if not CONSTRAINTS.is_file():
        lines.append("  (constraints.txt not found: the tested versions are unknown for this install)")
    return "\n".join(lines)
