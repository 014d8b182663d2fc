"""The mesh folder: where the shipped meshes are, how a mesh name is resolved, and its manifest.

The shipped meshes are ``meshes/coarse.vtu`` and ``meshes/default.vtu`` (+ sidecars and
``manifest.json``) in the repository; `resolve_mesh` finds them (``$THORAX_MESH_DIR`` overrides).

``manifest.json`` (optional, one per folder; `write_manifest`) holds per mesh file its parameters
(meta, arrays summarised), counts, byte sizes and the sha256 of both files. `io.mesh_file.load_mesh`
verifies the checksums when the folder has a manifest with an entry for the file.
"""
from __future__ import annotations

import json
import os
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from ..errors import ThoraxError
from ..geometry.mesh import MeshError
from .atomic import atomic_write_json
from .mesh_sidecar import (FORMAT, FORMAT_VERSION, MESH_SUFFIX, decode_meta, file_sha256, parse_failure,
                           read_sidecar, sidecar_path)

RESOLUTIONS = ("coarse", "default", "fine")
MANIFEST_NAME = "manifest.json"


class MeshNotFoundError(ThoraxError, FileNotFoundError):
    """A mesh name or path that does not exist; the message says how to make it."""


def mesh_dir() -> Path:
    """The folder of the shipped meshes: $THORAX_MESH_DIR, else the repository's meshes/."""
    env = os.environ.get("THORAX_MESH_DIR")
    if env:
        return Path(env).expanduser().resolve()
    return Path(__file__).resolve().parents[2] / "meshes"


def default_mesh_path(resolution: str, flare: bool = True, soft_tissue: bool = True) -> Path:
    """Where `thorax mesh` writes a resolution by default: meshes/<resolution>[_noflare][_msk].vtu."""
    name = resolution + ("" if flare else "_noflare") + ("" if soft_tissue else "_msk")
    return mesh_dir() / f"{name}{MESH_SUFFIX}"


def resolve_mesh(name_or_path: str | os.PathLike) -> Path:
    """Map 'coarse' | 'default' | 'fine' (or any NAME of a NAME.vtu in the mesh folder) or a path
    to an existing mesh file. Raises MeshNotFoundError naming the missing file and how to make it.
    """
    s = os.fspath(name_or_path)
    p = Path(s).expanduser()
    if p.is_file():
        return p.resolve()
    looks_like_name = not isinstance(name_or_path, Path) and os.sep not in s and "/" not in s \
        and not s.endswith(MESH_SUFFIX)
    if looks_like_name:
        folder = mesh_dir()
        cand = folder / f"{s}{MESH_SUFFIX}"
        if cand.is_file():
            return cand
        base = s.split("_")[0]
        if base in RESOLUTIONS:
            flags = "" if s == base else " " + " ".join(
                {"noflare": "--no-flare", "msk": "--no-soft-tissue"}.get(t, f"<{t}?>")
                for t in s.split("_")[1:])
            have = sorted(q.stem for q in folder.glob(f"*{MESH_SUFFIX}")) if folder.is_dir() else []
            raise MeshNotFoundError(
                f"mesh {s!r} not found: {cand} does not exist. Make it with "
                f"`thorax mesh --mesh {base}{flags}` (it writes {cand}). Mesh folder: {folder} "
                f"(set $THORAX_MESH_DIR to use another); meshes there: {have or 'none'}."
            )
        raise MeshNotFoundError(
            f"mesh {s!r} is neither a file nor a mesh name: {cand} does not exist; names are "
            f"{list(RESOLUTIONS)} (made by `thorax mesh --mesh NAME`) or a path to a .vtu file"
        )
    raise MeshNotFoundError(
        f"mesh file {p} does not exist. A shipped mesh is named coarse, default or fine "
        f"(`thorax mesh --mesh NAME` makes it); a foreign mesh is converted with "
        f"`thorax import MESH_FILE PART_MAP.toml --out PATH`."
    )


def read_manifest(folder: str | os.PathLike) -> dict | None:
    """The folder's manifest.json as a dict, or None when there is none."""
    p = Path(folder) / MANIFEST_NAME
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise MeshError(f"{p} is not valid JSON ({parse_failure(e)}); rewrite it with write_manifest") from None


def _summary(obj: Any) -> Any:
    """JSON-friendly summary of meta for the manifest: arrays shown as shape and dtype."""
    if isinstance(obj, np.ndarray):
        return {"array": list(obj.shape), "dtype": str(obj.dtype)}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (list, tuple)):
        return [_summary(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): _summary(v) for k, v in obj.items()}
    if isinstance(obj, float) and not np.isfinite(obj):
        return repr(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return repr(obj)


def write_manifest(paths: Iterable[str | os.PathLike], extra: dict | None = None) -> Path:
    """Write (or update) manifest.json in the folder of the given mesh files; return its path.

    Each entry (keyed by file name) holds the mesh's parameters (meta, arrays summarised), counts,
    sizes and the sha256 of the VTU and its sidecar. Entries of other files that still exist are
    kept; entries whose file is gone are dropped. All paths must be in one folder.
    """
    paths = [Path(p).resolve() for p in paths]
    if not paths:
        raise ValueError("write_manifest needs at least one mesh file")
    folders = {p.parent for p in paths}
    if len(folders) != 1:
        raise ValueError(f"write_manifest: mesh files must share one folder, got {sorted(map(str, folders))}")
    folder = folders.pop()
    man = read_manifest(folder) or {}
    files = {k: v for k, v in man.get("files", {}).items() if (folder / k).is_file()}
    for p in paths:
        if not p.is_file():
            raise MeshNotFoundError(f"write_manifest: {p} does not exist")
        side = read_sidecar(p)
        files[p.name] = {
            "sidecar": sidecar_path(p).name,
            "sha256": file_sha256(p),
            "sidecar_sha256": file_sha256(sidecar_path(p)),
            "bytes": p.stat().st_size + sidecar_path(p).stat().st_size,
            "counts": side.get("counts", {}),
            "parameters": _summary(decode_meta(side.get("meta", {}))),
        }
    try:
        ver = version("taichi-thorax")
    except PackageNotFoundError:  # run from a source tree that was never installed
        ver = None
    out = {"format": FORMAT, "format_version": FORMAT_VERSION, "taichi_thorax_version": ver,
           **(extra or {}), "files": dict(sorted(files.items()))}
    return atomic_write_json(folder / MANIFEST_NAME, out)
