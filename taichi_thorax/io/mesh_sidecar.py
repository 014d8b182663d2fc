"""The JSON sidecar of a mesh file: its name, its checksum, the exact encoding of meta, and reading it.

A mesh is NAME.vtu plus NAME.json (`io.mesh_file` writes both). The sidecar holds what VTU, as
meshio 5.3 writes it (it drops field data), cannot: the format name and version, the sha256 of
NAME.vtu, counts, names, node sets, bodies, joints, landmarks and meta. Floats are written with
Python's repr, so they round-trip bit for bit; numpy arrays inside meta are stored as
``{"__ndarray__": base64, "dtype", "shape"}``, tuples as ``{"__tuple__": [...]}`` and non-finite
floats as ``{"__float__": "nan"}`` (JSON has no NaN).
"""
from __future__ import annotations

import base64
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..geometry.mesh import MeshError

FORMAT = "taichi-thorax-mesh"
FORMAT_VERSION = 1
MESH_SUFFIX = ".vtu"


def sidecar_path(path: str | os.PathLike) -> Path:
    """The JSON sidecar of a mesh file: NAME.vtu -> NAME.json."""
    return Path(path).with_suffix(".json")


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a file (hex), read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def encode_meta(obj: Any, where: str = "meta") -> Any:
    """`obj` as JSON-able data that `decode_meta` turns back into an equal value (arrays bit for
    bit, tuples as tuples); MeshError naming the key (`where`) of a value that cannot be saved."""
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        if a.dtype.kind not in "biufc":
            raise MeshError(f"{where}: numpy arrays of dtype {a.dtype} cannot be saved")
        return {"__ndarray__": base64.b64encode(a.tobytes()).decode("ascii"),
                "dtype": a.dtype.str, "shape": list(a.shape)}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return {"__tuple__": [encode_meta(v, f"{where}[{i}]") for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return [encode_meta(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                raise MeshError(f"{where}: keys must be strings to be saved, got {k!r}")
            out[k] = encode_meta(v, f"{where}.{k}")
        return out
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        if isinstance(obj, float) and not np.isfinite(obj):
            return {"__float__": repr(obj)}
        return obj
    raise MeshError(f"{where}: a value of type {type(obj).__name__} cannot be saved")


def decode_meta(obj: Any) -> Any:
    """The value that `encode_meta` encoded."""
    if isinstance(obj, dict):
        if "__ndarray__" in obj:
            a = np.frombuffer(base64.b64decode(obj["__ndarray__"]), dtype=np.dtype(obj["dtype"]))
            return a.reshape(obj["shape"]).copy()
        if "__tuple__" in obj:
            return tuple(decode_meta(v) for v in obj["__tuple__"])
        if "__float__" in obj:
            return float(obj["__float__"])
        return {k: decode_meta(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [decode_meta(v) for v in obj]
    return obj


def parse_failure(e: ValueError) -> str:
    """Why a text file did not parse; a file of random bytes fails to decode before it fails to parse."""
    if isinstance(e, UnicodeDecodeError):
        return f"not UTF-8 text: byte {e.start} is {e.object[e.start:e.start + 1]!r}"
    return str(e)


def read_sidecar(path: str | os.PathLike) -> dict:
    """The JSON sidecar of mesh file `path` (names, landmarks, counts), without reading the VTU:
    what a study checks before it loads the mesh. MeshError names the file when it is missing,
    not JSON, of another format or of a newer format version."""
    path = Path(path)
    sp = sidecar_path(path)
    if not sp.is_file():
        raise MeshError(
            f"{path}: its sidecar {sp.name} is missing, so part names, sets, bodies and landmarks "
            f"are unknown. A mesh made elsewhere goes through `thorax import {path.name} PART_MAP.toml "
            f"--out NAME.vtu`; a shipped mesh is remade with `thorax mesh --mesh NAME`."
        )
    try:
        side = json.loads(sp.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise MeshError(f"{sp}: the sidecar of {path.name} is not valid JSON ({parse_failure(e)}); remake "
                        f"the mesh (`thorax mesh` or `thorax import`)") from None
    if not isinstance(side, dict):
        raise MeshError(f"{sp}: the sidecar of {path.name} is not a JSON object")
    if side.get("format") != FORMAT:
        raise MeshError(f"{sp} is not a {FORMAT} sidecar (format={side.get('format')!r})")
    if int(side.get("format_version", -1)) > FORMAT_VERSION:
        raise MeshError(f"{sp} has format_version {side['format_version']}; this code reads "
                        f"<= {FORMAT_VERSION}: update taichi-thorax")
    return side
