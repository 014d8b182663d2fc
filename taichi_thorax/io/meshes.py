"""Mesh files: save/load a TetMesh, the shipped-mesh manifest, and importing a user's mesh.

File format (format_version 1)
------------------------------
A mesh is two files side by side, written atomically (sidecar last):

``NAME.vtu``  compressed (zlib, binary) VTK XML UnstructuredGrid, written by meshio, that any VTK
    tool (ParaView) opens: ``points`` = node_x [m] (float64, exact); a ``tetra`` block =
    tet_nodes; a ``line`` block = spring_nodes (only when there are springs). Cell data:
    ``part`` (tet_part on the tets, -1 on the lines), ``spring_set``, ``spring_space`` and
    ``spring_side`` (on the lines; -1 on the tets). So the cell tags live in the VTU itself.

``NAME.json`` the sidecar for what VTU (as written by meshio 5.3, which drops field data) cannot
    hold: format name and version, the sha256 of NAME.vtu (a torn pair is detected on load),
    counts, part_names, spring_set_names, node_sets (name -> node ids, order kept), bodies
    (name, nodes, mass, com, inertia), joints, landmarks and meta. Floats are written with
    Python's repr, so they round-trip bit for bit; numpy arrays inside meta are stored as
    ``{"__ndarray__": base64, "dtype", "shape"}`` and tuples as ``{"__tuple__": [...]}``, so
    ``load_mesh(save_mesh(m))`` equals ``m`` field by field (dtypes of the contract arrays:
    node_x f64, the index arrays i32).

``manifest.json`` (optional, one per folder; `write_manifest`): per mesh file its parameters
    (meta), counts, byte sizes and the sha256 of both files. `load_mesh` verifies the checksums
    when the folder has a manifest with an entry for the file.

The shipped meshes are ``meshes/coarse.vtu`` and ``meshes/default.vtu`` (+ sidecars and
manifest) in the repository; `resolve_mesh` finds them (``$THORAX_MESH_DIR`` overrides).

Import
------
`import_mesh(mesh_file, part_map_toml)` turns any meshio-readable tetrahedral mesh plus a TOML
part map into a TetMesh; see `PartMap` for the schema and `import_mesh` for what is checked.
"""
from __future__ import annotations

import base64
import hashlib
import json
import os
from pathlib import Path
from typing import Any, Iterable, Literal, Union

import numpy as np

from ..errors import ThoraxError
from ..geometry.mesh import JointSpec, MeshError, RigidBodySpec, TetMesh, orient_tets, tet_signed_volumes
from .atomic import atomic_path, atomic_write_json

try:  # Python 3.11+
    import tomllib as _toml
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as _toml  # type: ignore[no-redef]

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "RESOLUTIONS",
    "MeshNotFoundError",
    "PartMapError",
    "mesh_dir",
    "sidecar_path",
    "read_sidecar",
    "save_mesh",
    "load_mesh",
    "file_sha256",
    "write_manifest",
    "read_manifest",
    "resolve_mesh",
    "default_mesh_path",
    "body_mass_properties",
    "import_mesh",
    "PartMap",
]

FORMAT = "taichi-thorax-mesh"
FORMAT_VERSION = 1
RESOLUTIONS = ("coarse", "default", "fine")
MESH_SUFFIX = ".vtu"
MANIFEST_NAME = "manifest.json"


class MeshNotFoundError(ThoraxError, FileNotFoundError):
    """A mesh name or path that does not exist; the message says how to make it."""


class PartMapError(MeshError):
    """A part map (TOML) or the mesh it maps is wrong; the message names the file and the key."""


# --------------------------------------------------------------------------------------------
# locations
# --------------------------------------------------------------------------------------------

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


def sidecar_path(path: str | os.PathLike) -> Path:
    """The JSON sidecar of a mesh file: NAME.vtu -> NAME.json."""
    return Path(path).with_suffix(".json")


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
                f"`thorax mesh --resolution {base}{flags}` (it writes {cand}). Mesh folder: {folder} "
                f"(set $THORAX_MESH_DIR to use another); meshes there: {have or 'none'}."
            )
        raise MeshNotFoundError(
            f"mesh {s!r} is neither a file nor a mesh name: {cand} does not exist; names are "
            f"{list(RESOLUTIONS)} (made by `thorax mesh --resolution NAME`) or a path to a .vtu file"
        )
    raise MeshNotFoundError(
        f"mesh file {p} does not exist. A shipped mesh is named coarse, default or fine "
        f"(`thorax mesh --resolution NAME` makes it); a foreign mesh is converted with "
        f"`thorax import MESH_FILE PART_MAP.toml --out PATH`."
    )


# --------------------------------------------------------------------------------------------
# JSON encoding of meta (exact round trip of numpy arrays and tuples)
# --------------------------------------------------------------------------------------------

def _enc(obj: Any, where: str = "meta") -> Any:
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        if a.dtype.kind not in "biufc":
            raise MeshError(f"{where}: numpy arrays of dtype {a.dtype} cannot be saved")
        return {"__ndarray__": base64.b64encode(a.tobytes()).decode("ascii"),
                "dtype": a.dtype.str, "shape": list(a.shape)}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return {"__tuple__": [_enc(v, f"{where}[{i}]") for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return [_enc(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                raise MeshError(f"{where}: keys must be strings to be saved, got {k!r}")
            out[k] = _enc(v, f"{where}.{k}")
        return out
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        if isinstance(obj, float) and not np.isfinite(obj):
            return {"__float__": repr(obj)}
        return obj
    raise MeshError(f"{where}: a value of type {type(obj).__name__} cannot be saved")


def _dec(obj: Any) -> Any:
    if isinstance(obj, dict):
        if "__ndarray__" in obj:
            a = np.frombuffer(base64.b64decode(obj["__ndarray__"]), dtype=np.dtype(obj["dtype"]))
            return a.reshape(obj["shape"]).copy()
        if "__tuple__" in obj:
            return tuple(_dec(v) for v in obj["__tuple__"])
        if "__float__" in obj:
            return float(obj["__float__"])
        return {k: _dec(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_dec(v) for v in obj]
    return obj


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


def _floats(a) -> list:
    return np.asarray(a, dtype=np.float64).tolist()


# --------------------------------------------------------------------------------------------
# save / load
# --------------------------------------------------------------------------------------------

def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _check_target(path: Path) -> None:
    if path.suffix != MESH_SUFFIX:
        raise MeshError(f"mesh files are {MESH_SUFFIX} (compressed VTU + JSON sidecar); got {path}")
    if path.stem == Path(MANIFEST_NAME).stem:
        raise MeshError(f"{path}: the name 'manifest' is reserved for the folder's manifest.json")


def save_mesh(mesh: TetMesh, path: str | os.PathLike) -> Path:
    """Write `mesh` to PATH.vtu + PATH.json (both atomically, the sidecar last); return PATH.vtu.

    The mesh is validated first (MeshError names the bad array). A manifest is not written here;
    call `write_manifest` for shipped meshes.
    """
    import meshio

    path = Path(path)
    _check_target(path)
    mesh.validate()
    nt, ns = mesh.n_tets, mesh.n_springs
    cells, part, sset, sspace, sside = [], [], [], [], []
    if nt:
        cells.append(("tetra", np.asarray(mesh.tet_nodes, np.int32)))
        part.append(np.asarray(mesh.tet_part, np.int32))
        for lst in (sset, sspace, sside):
            lst.append(np.full(nt, -1, np.int32))
    if ns:
        cells.append(("line", np.asarray(mesh.spring_nodes, np.int32)))
        part.append(np.full(ns, -1, np.int32))
        sset.append(np.asarray(mesh.spring_set, np.int32))
        sspace.append(np.asarray(mesh.spring_space, np.int32))
        sside.append(np.asarray(mesh.spring_side, np.int32))
    if not cells:
        raise MeshError("a mesh with neither tets nor springs cannot be saved")
    vm = meshio.Mesh(
        points=np.asarray(mesh.node_x, np.float64),
        cells=cells,
        cell_data={"part": part, "spring_set": sset, "spring_space": sspace, "spring_side": sside},
    )
    with atomic_path(path) as tmp:
        meshio.write(tmp, vm, file_format="vtu", binary=True, compression="zlib")
    side = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "vtu": path.name,
        "vtu_sha256": file_sha256(path),
        "counts": {"n_nodes": mesh.n_nodes, "n_tets": nt, "n_springs": ns,
                   "n_bodies": len(mesh.bodies), "n_joints": len(mesh.joints),
                   "n_landmarks": len(mesh.landmarks),
                   "parts": {n: int(c) for n, c in zip(
                       mesh.part_names, np.bincount(mesh.tet_part, minlength=len(mesh.part_names)))},
                   "springs": {n: int(c) for n, c in zip(
                       mesh.spring_set_names,
                       np.bincount(mesh.spring_set, minlength=len(mesh.spring_set_names)))}},
        "part_names": list(mesh.part_names),
        "spring_set_names": list(mesh.spring_set_names),
        "node_sets": {str(k): np.asarray(v).astype(np.int64).tolist() for k, v in mesh.node_sets.items()},
        "bodies": [
            {"name": b.name, "key": str(k), "nodes": np.asarray(b.body_nodes).astype(np.int64).tolist(),
             "mass": float(b.body_mass), "com": _floats(b.body_com), "inertia": _floats(b.body_inertia)}
            for k, b in mesh.bodies.items()
        ],
        "joints": [
            {"name": j.name, "body_a": j.body_a, "body_b": j.body_b, "origin": _floats(j.joint_origin),
             "axes": _floats(j.joint_axes), "kind": j.kind}
            for j in mesh.joints
        ],
        "landmarks": {str(k): int(v) for k, v in mesh.landmarks.items()},
        "meta": _enc(dict(mesh.meta)),
    }
    atomic_write_json(sidecar_path(path), side, indent=None)
    return path


def read_manifest(folder: str | os.PathLike) -> dict | None:
    """The folder's manifest.json as a dict, or None when there is none."""
    p = Path(folder) / MANIFEST_NAME
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise MeshError(f"{p} is not valid JSON ({_why(e)}); rewrite it with write_manifest") from None


def _why(e: ValueError) -> str:
    """Why a text file did not parse; a file of random bytes fails to decode before it fails to parse."""
    if isinstance(e, UnicodeDecodeError):
        return f"not UTF-8 text: byte {e.start} is {e.object[e.start:e.start + 1]!r}"
    return str(e)


def _read_meshio(path: Path, file_format: str | None = None):
    """meshio.read, with every failure a MeshError naming the file.

    When no reader accepts a file, meshio prints the reader's message and calls sys.exit, which
    would end the process without the file's name; its output is captured into the message.
    """
    import contextlib
    import io

    import meshio

    said = io.StringIO()
    what = f"a {file_format.upper()} file" if file_format else "a mesh"
    try:
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            return meshio.read(path, file_format=file_format)
    except SystemExit:
        why = " ".join(said.getvalue().split()).removeprefix("Error: ")
        raise MeshError(f"{path}: cannot be read as {what}: it is truncated, damaged or of another "
                        f"format (meshio: {why or 'no reader accepts it'}); remake or re-export it") from None
    except Exception as e:
        raise MeshError(f"{path}: cannot be read as {what} ({type(e).__name__}: {e})") from None


def _read_sidecar(path: Path) -> dict:
    sp = sidecar_path(path)
    if not sp.is_file():
        raise MeshError(
            f"{path}: its sidecar {sp.name} is missing, so part names, sets, bodies and landmarks "
            f"are unknown. A mesh made elsewhere goes through `thorax import {path.name} PART_MAP.toml "
            f"--out NAME.vtu`; a shipped mesh is remade with `thorax mesh --resolution NAME`."
        )
    try:
        side = json.loads(sp.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise MeshError(f"{sp}: the sidecar of {path.name} is not valid JSON ({_why(e)}); remake the mesh "
                        f"(`thorax mesh` or `thorax import`)") from None
    if not isinstance(side, dict):
        raise MeshError(f"{sp}: the sidecar of {path.name} is not a JSON object")
    if side.get("format") != FORMAT:
        raise MeshError(f"{sp} is not a {FORMAT} sidecar (format={side.get('format')!r})")
    if int(side.get("format_version", -1)) > FORMAT_VERSION:
        raise MeshError(f"{sp} has format_version {side['format_version']}; this code reads "
                        f"<= {FORMAT_VERSION}: update taichi-thorax")
    return side


def read_sidecar(path: str | os.PathLike) -> dict:
    """The JSON sidecar of mesh file `path` (names, landmarks, counts), without reading the VTU:
    what a study checks before it loads the mesh. MeshError names the file when it is bad."""
    return _read_sidecar(Path(path))


def load_mesh(path: str | os.PathLike, verify: bool = True) -> TetMesh:
    """Read a mesh written by `save_mesh` (PATH.vtu + PATH.json) and return the validated TetMesh.

    verify: check the sidecar's sha256 of the VTU and, when the folder has a manifest entry for
    this file, both checksums in the manifest (MeshError on a mismatch, naming the file).
    """
    path = Path(path)
    if not path.is_file():
        raise MeshNotFoundError(f"mesh file {path} does not exist")
    side = _read_sidecar(path)
    if verify:
        digest = file_sha256(path)
        if side.get("vtu_sha256") != digest:
            raise MeshError(f"{path} does not match its sidecar {sidecar_path(path).name} (sha256 "
                            f"differs): the pair was written by different runs or edited; remake it")
        man = read_manifest(path.parent)
        entry = (man or {}).get("files", {}).get(path.name)
        if entry is not None:
            if entry.get("sha256") != digest:
                raise MeshError(f"{path}: sha256 {digest[:12]}... differs from the manifest "
                                f"({str(entry.get('sha256'))[:12]}...): the file changed after the "
                                f"manifest was written; remake it or call write_manifest([{path.name!r}])")
            sd = file_sha256(sidecar_path(path))
            if entry.get("sidecar_sha256") not in (None, sd):
                raise MeshError(f"{sidecar_path(path)}: sha256 differs from the manifest; remake the "
                                f"mesh or call write_manifest")
    vm = _read_meshio(path, "vtu")
    tets, parts, lines, sset, sspace, sside = [], [], [], [], [], []
    for k, blk in enumerate(vm.cells):
        cd = {name: vm.cell_data[name][k] for name in vm.cell_data}
        if blk.type == "tetra":
            tets.append(blk.data)
            parts.append(cd["part"])
        elif blk.type == "line":
            lines.append(blk.data)
            sset.append(cd["spring_set"])
            sspace.append(cd["spring_space"])
            sside.append(cd["spring_side"])
        else:
            raise MeshError(f"{path}: unexpected cell block {blk.type!r}")

    def cat(lst, shape):
        return (np.concatenate(lst) if lst else np.zeros(shape)).astype(np.int32)

    i32 = lambda v: np.asarray(v, dtype=np.int64).astype(np.int32)  # noqa: E731
    bodies = {}
    for b in side.get("bodies", []):
        bodies[b.get("key", b["name"])] = RigidBodySpec(
            name=b["name"], body_nodes=i32(b["nodes"]), body_mass=float(b["mass"]),
            body_com=np.asarray(b["com"], np.float64), body_inertia=np.asarray(b["inertia"], np.float64))
    joints = tuple(
        JointSpec(name=j["name"], body_a=j["body_a"], body_b=j["body_b"],
                  joint_origin=np.asarray(j["origin"], np.float64),
                  joint_axes=np.asarray(j["axes"], np.float64), kind=j["kind"])
        for j in side.get("joints", []))
    mesh = TetMesh(
        node_x=np.asarray(vm.points, np.float64),
        tet_nodes=cat(tets, (0, 4)),
        tet_part=cat(parts, (0,)),
        part_names=tuple(side["part_names"]),
        node_sets={k: i32(v) for k, v in side.get("node_sets", {}).items()},
        spring_nodes=cat(lines, (0, 2)),
        spring_set=cat(sset, (0,)),
        spring_set_names=tuple(side.get("spring_set_names", ())),
        spring_space=cat(sspace, (0,)),
        spring_side=cat(sside, (0,)),
        bodies=bodies,
        joints=joints,
        landmarks={k: int(v) for k, v in side.get("landmarks", {}).items()},
        meta=_dec(side.get("meta", {})),
    )
    counts = side.get("counts", {})
    for key, val in (("n_nodes", mesh.n_nodes), ("n_tets", mesh.n_tets), ("n_springs", mesh.n_springs)):
        if key in counts and counts[key] != val:
            raise MeshError(f"{path}: {key} is {val} but the sidecar says {counts[key]}")
    try:
        return mesh.validate()
    except MeshError as e:
        raise MeshError(f"{path}: {e}") from None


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
        side = _read_sidecar(p)
        files[p.name] = {
            "sidecar": sidecar_path(p).name,
            "sha256": file_sha256(p),
            "sidecar_sha256": file_sha256(sidecar_path(p)),
            "bytes": p.stat().st_size + sidecar_path(p).stat().st_size,
            "counts": side.get("counts", {}),
            "parameters": _summary(_dec(side.get("meta", {}))),
        }
    try:
        from importlib.metadata import version
        ver = version("taichi-thorax")
    except Exception:
        ver = None
    out = {"format": FORMAT, "format_version": FORMAT_VERSION, "taichi_thorax_version": ver,
           **(extra or {}), "files": dict(sorted(files.items()))}
    return atomic_write_json(folder / MANIFEST_NAME, out)


# --------------------------------------------------------------------------------------------
# rigid-body mass properties from tets
# --------------------------------------------------------------------------------------------

def body_mass_properties(node_x: np.ndarray, tet_nodes: np.ndarray, density: float | np.ndarray
                         ) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass [kg], centre of mass (3,) [m] and inertia (3, 3) [kg m^2] about the centre of mass
    (global axes) of a solid made of tets with uniform `density` [kg/m^3] (or one per tet).

    Exact for linear tets: the second moment of a tet about the origin is
    m/20 (sum_i x_i x_i^T + s s^T) with s the sum of its four vertices.
    """
    p = np.asarray(node_x, np.float64)[np.asarray(tet_nodes)]
    vol = np.abs(tet_signed_volumes(np.asarray(node_x, np.float64), np.asarray(tet_nodes)))
    m = vol * np.asarray(density, np.float64)
    mass = float(m.sum())
    if mass <= 0:
        raise MeshError("body_mass_properties: the tets have no volume")
    com = (m[:, None] * p.mean(axis=1)).sum(0) / mass
    q = p - com
    s = q.sum(axis=1)
    c = (np.einsum("tia,tib->tab", q, q) + np.einsum("ta,tb->tab", s, s)) * (m / 20.0)[:, None, None]
    cov = c.sum(0)
    inertia = np.trace(cov) * np.eye(3) - cov
    return mass, com, inertia


# --------------------------------------------------------------------------------------------
# import: a user's mesh + TOML part map
# --------------------------------------------------------------------------------------------

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator  # noqa: E402

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
TagRef = Union[int, list[int], str]

_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
_TAG_FIELDS = ("part", "gmsh:physical", "medit:ref", "CellEntityIds", "cell_tags", "tag", "tags",
               "flac3d:zone")


class _Strict(BaseModel):
    # a NaN coordinate would snap a landmark or joint to an arbitrary node
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class MeshSection(_Strict):
    """[mesh]: how to read the file."""

    units: Literal["m", "cm", "mm"] = "m"  # of the mesh file and of every length in this TOML
    tag_field: str | None = None  # cell-data array with the integer tags (default: auto-detect)
    degenerate_rel_volume: float = Field(1e-9, gt=0)  # |vol| <= this x median |vol| is degenerate
    snap_tolerance: float | None = Field(None, gt=0)  # max distance of a landmark/joint to its node
    drop_unused_nodes: bool = True  # drop points that no tet, spring, body or node set uses


class BodyMap(_Strict):
    """[bodies.NAME]: a bone that becomes a rigid body; exactly one of part, node_set, nodes."""

    part: str | list[str] | None = None  # part name(s) from [parts]: nodes + mass from their tets
    node_set: str | None = None  # a name in [node_sets] or a point set / point-data mask in the mesh
    nodes: list[int] | None = None  # point ids in the mesh file
    density: float = Field(2000.0, gt=0)  # kg/m^3, for a body made of tets (STUDY.md: bone 2000)
    mass: float | None = Field(None, gt=0)  # kg; required without tets, overrides with tets
    com: Vec3 | None = None  # in mesh units; default: from the tets, else the node centroid
    inertia: Mat3 | None = None  # kg m^2 about the com; required without tets

    @model_validator(mode="after")
    def _one_source(self):
        given = [k for k in ("part", "node_set", "nodes") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of part, node_set, nodes (got {given or 'none'})")
        return self


class JointMap(_Strict):
    """[joints.NAME]: a 6-DOF joint; the origin is snapped to the nearest mesh node."""

    body_a: str
    body_b: str | None = None  # None: joint to the ground
    origin: Vec3
    axes: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))  # rows, orthonormalised
    kind: Literal["costovertebral", "intervertebral", "other"] = "other"
    snap: bool = True


class SpringMap(_Strict):
    """[springs.NAME]: a spring set made of the line cells with these tags (or this cell set)."""

    tag: TagRef
    space: int = Field(0, ge=0)  # intercostal space, constant for the set
    space_field: str | None = None  # or a cell-data array on the lines
    side: Literal[-1, 0, 1, "auto"] = "auto"  # auto: sign of the spring midpoint's Y (1 mm band = 0)
    side_field: str | None = None


class PartMap(_Strict):
    """The TOML part map of `import_mesh`.

    ```toml
    [mesh]
    units = "mm"                    # m | cm | mm; lengths below are in these units too
    tag_field = "gmsh:physical"     # optional; auto-detected

    [parts]                         # part name = tag value, list of tag values, or a cell set /
    soft_tissue = 1                 #   gmsh physical name; every tet must land in exactly one part
    lung = [2, 3]
    sternum = "Sternum"

    [node_sets]                     # name = point ids or a point set / point-data mask name
    skin = "skin"

    [bodies.sternum]                # a rigid bone: part (mass from tets x density), node_set or nodes
    part = "sternum"
    [bodies.rib_3_left]
    nodes = [10, 11, 12]
    mass = 0.1
    inertia = [[1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 1e-4]]

    [landmarks]                     # name = coordinates, snapped to the nearest node
    marker_1 = [120.0, 0.0, 300.0]

    [joints.cv_rib_3_left]
    body_a = "rib_3_left"
    body_b = "T3"
    origin = [0.0, 20.0, 310.0]
    kind = "costovertebral"

    [springs.eic_lateral]           # line cells with this tag; space/side constant or from data
    tag = 10
    space = 3
    ```
    Units: lengths in [mesh].units; mass kg; inertia kg m^2; density kg/m^3.
    """

    mesh: MeshSection = MeshSection()
    parts: dict[str, TagRef] = Field(min_length=1)
    node_sets: dict[str, Union[list[int], str]] = {}
    bodies: dict[str, BodyMap] = {}
    landmarks: dict[str, Vec3] = {}
    joints: dict[str, JointMap] = {}
    springs: dict[str, SpringMap] = {}
    meta: dict[str, Any] = {}


_UNION_HINT = {
    "parts": "expected a tag (integer), a list of tags or a cell-set / physical name (string)",
    "node_sets": "expected a list of point ids or a point-set / point-data name (string)",
    "tag": "expected a tag (integer), a list of tags or a cell-set / physical name (string)",
}


def _format_validation(e: ValidationError, src: Path) -> str:
    lines = []
    for err in e.errors():
        # pydantic puts union branch names in loc (e.g. 'int', 'list[int]'); drop them
        loc = [str(x) for x in err["loc"]
               if not str(x).startswith(("function-after", "union", "tagged-union"))
               and str(x) not in ("int", "list[int]", "str", "float")]
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key (not allowed here)"
        elif err["type"] == "missing" and loc and loc[-1].isdigit():
            msg = f"too few values (item {loc[-1]} missing; coordinates need 3, a 3x3 matrix 3 rows of 3)"
            loc = loc[:-1]
        elif len(loc) >= 2 and (loc[0] in ("parts", "node_sets") or loc[-1] == "tag" or
                                (len(loc) >= 3 and loc[-2] == "tag")):
            key = loc[0] if loc[0] in ("parts", "node_sets") else "tag"
            loc = loc[:2] if key != "tag" else loc[:loc.index("tag") + 1]
            msg = _UNION_HINT[key]
        lines.append(f"  {'.'.join(loc) or '<top>'}: {msg}")
    uniq = list(dict.fromkeys(lines))
    return f"{src}: invalid part map:\n" + "\n".join(uniq)


def _load_part_map(path: Path) -> PartMap:
    if not path.is_file():
        raise PartMapError(f"part map {path} does not exist")
    try:
        raw = _toml.loads(path.read_text(encoding="utf-8"))
    except (_toml.TOMLDecodeError, UnicodeDecodeError) as e:
        raise PartMapError(f"{path}: not valid TOML for a part map ({_why(e)})") from None
    try:
        return PartMap.model_validate(raw)
    except ValidationError as e:
        raise PartMapError(_format_validation(e, path)) from None


def import_mesh(mesh_path: str | os.PathLike, part_map_toml: str | os.PathLike) -> TetMesh:
    """Read any meshio-readable mesh with tetra cells and a TOML part map (`PartMap`); return a
    validated TetMesh in SI units.

    Checks, each raising PartMapError naming the file and the key: unknown or mistyped TOML
    keys; no tag data; a part/spring tag or cell set that is not in the mesh; a tet in no part
    (names its tag) or in two parts; a degenerate tet (names its element index among the file's
    tetra cells); references to unknown parts, bodies or node sets; a body without tets lacking
    mass or inertia; a landmark farther than [mesh].snap_tolerance from any node. Inverted tets
    are flipped (orient_tets); how many is in meta['import']['n_flipped'], with the dropped
    unused nodes and each landmark's snap distance [m].
    """
    mesh_path, map_path = Path(mesh_path), Path(part_map_toml)
    pm = _load_part_map(map_path)
    if not mesh_path.is_file():
        raise MeshNotFoundError(f"mesh file {mesh_path} does not exist")
    try:
        vm = _read_meshio(mesh_path)
    except MeshError as e:
        raise PartMapError(str(e)) from None

    def err(key: str, msg: str) -> PartMapError:
        return PartMapError(f"{map_path}: {key}: {msg} (mesh {mesh_path.name})")

    scale = _UNITS[pm.mesh.units]
    points = np.asarray(vm.points, np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise PartMapError(f"{mesh_path}: points have shape {points.shape}")
    if points.shape[1] == 2:
        raise PartMapError(f"{mesh_path}: a 2-D mesh cannot hold tetrahedra")
    x = points * scale

    # ---- tag field
    tag_field = pm.mesh.tag_field
    if tag_field is not None and tag_field not in vm.cell_data:
        raise err("mesh.tag_field", f"no cell data {tag_field!r}; cell data are {sorted(vm.cell_data)}")
    if tag_field is None:
        tag_field = next((f for f in _TAG_FIELDS if f in vm.cell_data), None)
        if tag_field is None and len(vm.cell_data) == 1:
            tag_field = next(iter(vm.cell_data))

    # ---- blocks
    tet_blocks, line_blocks = [], []  # (block index, connectivity, offset)
    n_t = n_l = 0
    for k, blk in enumerate(vm.cells):
        if blk.type in ("tetra", "tetra10"):
            tet_blocks.append((k, np.asarray(blk.data)[:, :4], n_t))
            n_t += len(blk.data)
        elif blk.type in ("line", "line3"):
            line_blocks.append((k, np.asarray(blk.data)[:, :2], n_l))
            n_l += len(blk.data)
    if not tet_blocks or n_t == 0:
        raise PartMapError(f"{mesh_path}: no tetra cells (cell blocks: {[b.type for b in vm.cells]})")
    tets_file = np.concatenate([b[1] for b in tet_blocks]).astype(np.int64)

    def block_tags(blocks, n, field, key) -> np.ndarray:
        if field is None:
            raise err(key, f"the mesh has no integer cell tags (cell data: {sorted(vm.cell_data)}); "
                           f"name the array with mesh.tag_field or use cell-set names")
        out = np.empty(n, np.int64)
        for k, data, off in blocks:
            v = np.asarray(vm.cell_data[field][k]).reshape(len(data), -1)[:, 0]
            # float tags (1.5) were truncated to integers and put the cells in the wrong part
            bad = np.flatnonzero(~np.isfinite(v) | (v != np.round(v))) if v.dtype.kind in "fc" else []
            if len(bad):
                what = "tetra" if blocks is tet_blocks else "line"
                raise err(key, f"cell data {field!r} holds non-integer tags: {what} element "
                               f"{off + int(bad[0])} has {v[bad[0]].item()!r} ({len(bad)} such cells); "
                               f"tags must be integers")
            out[off:off + len(data)] = v
        return out

    def block_field(blocks, n, field, key) -> np.ndarray:
        if field not in vm.cell_data:
            raise err(key, f"no cell data {field!r}; cell data are {sorted(vm.cell_data)}")
        return block_tags(blocks, n, field, key)

    def cell_set_members(name: str, blocks, n) -> np.ndarray | None:
        if name in vm.cell_sets:
            mask = np.zeros(n, bool)
            for k, data, off in blocks:
                ids = vm.cell_sets[name][k]
                if ids is not None and len(ids):
                    mask[off + np.asarray(ids, np.int64)] = True
            return mask
        return None

    tags_cache: dict = {}

    def select(ref: TagRef, blocks, n, key: str, what: str, dim: int) -> np.ndarray:
        """Boolean mask over the cells of `blocks` that `ref` names."""
        if isinstance(ref, str):
            m = cell_set_members(ref, blocks, n)
            if m is not None:
                if not m.any():
                    raise err(key, f"cell set {ref!r} has no {what} cells")
                return m
            fd = vm.field_data.get(ref)
            if fd is not None and len(np.ravel(fd)) >= 2 and int(np.ravel(fd)[1]) == dim:
                ref = int(np.ravel(fd)[0])
            else:
                phys = sorted(k for k, v in vm.field_data.items() if len(np.ravel(v)) >= 2)
                raise err(key, f"no cell set or physical name {ref!r} with {what} cells; cell sets are "
                               f"{sorted(vm.cell_sets)}, physical names {phys}")
        vals = [ref] if isinstance(ref, int) else list(ref)
        if not vals:
            raise err(key, "an empty list of tags")
        if id(blocks) not in tags_cache:
            tags_cache[id(blocks)] = block_tags(blocks, n, tag_field, key)
        tags = tags_cache[id(blocks)]
        present = np.unique(tags)
        missing = [v for v in vals if v not in present]
        if missing:
            raise err(key, f"tag {missing[0] if len(missing) == 1 else missing} is not on any {what} cell "
                           f"in cell data {tag_field!r} (tags present: {present.tolist()[:30]})")
        return np.isin(tags, vals)

    # ---- parts
    part_names = tuple(pm.parts)
    tet_part = np.full(n_t, -1, np.int64)
    for pid, (pname, ref) in enumerate(pm.parts.items()):
        m = select(ref, tet_blocks, n_t, f"parts.{pname}", "tetra", 3)
        clash = m & (tet_part >= 0)
        if clash.any():
            i = int(np.flatnonzero(clash)[0])
            raise err(f"parts.{pname}", f"tetra element {i} is already in part "
                                        f"{part_names[tet_part[i]]!r}; each tet must be in one part")
        tet_part[m] = pid
    if (tet_part < 0).any():
        bad = np.flatnonzero(tet_part < 0)
        hint = ""
        if tag_field is not None:
            tags = block_tags(tet_blocks, n_t, tag_field, "parts")
            hint = f" with tag(s) {np.unique(tags[bad]).tolist()[:20]} in {tag_field!r}"
        raise err("parts", f"{len(bad)} tetra cells (first: element {int(bad[0])}){hint} are in no "
                           f"part; map them under [parts]")

    # ---- degenerate / inverted tets
    vol = tet_signed_volumes(x, tets_file)
    absv = np.abs(vol)
    ref_v = float(np.median(absv)) if len(absv) else 0.0
    degen = absv <= pm.mesh.degenerate_rel_volume * ref_v
    if ref_v == 0.0 or degen.any():
        i = int(np.flatnonzero(degen)[0]) if degen.any() else 0
        raise PartMapError(
            f"{mesh_path}: tetra element {i} (nodes {tets_file[i].tolist()}) is degenerate: volume "
            f"{vol[i]:.3e} m^3 against a median of {ref_v:.3e} m^3 ({int(degen.sum())} such tets; "
            f"threshold [mesh].degenerate_rel_volume = {pm.mesh.degenerate_rel_volume:g} in {map_path.name})")
    n_flipped = int((vol < 0).sum())
    tets_file = orient_tets(x, tets_file).astype(np.int64)

    # ---- springs
    spring_file, spring_set, spring_space, spring_side = [], [], [], []
    if pm.springs:
        if not line_blocks:
            raise err("springs", f"the mesh has no line cells (cell blocks: {[b.type for b in vm.cells]})")
        lines_file = np.concatenate([b[1] for b in line_blocks]).astype(np.int64)
        owner = np.full(n_l, -1, np.int64)
        for sid, (sname, sm) in enumerate(pm.springs.items()):
            key = f"springs.{sname}"
            m = select(sm.tag, line_blocks, n_l, key + ".tag", "line", 1)
            if (owner[m] >= 0).any():
                i = int(np.flatnonzero(m & (owner >= 0))[0])
                raise err(key, f"line element {i} is already in spring set "
                               f"{list(pm.springs)[owner[i]]!r}")
            owner[m] = sid
            ids = np.flatnonzero(m)
            spring_file.append(lines_file[ids])
            spring_set.append(np.full(len(ids), sid))
            if sm.space_field:
                spring_space.append(block_field(line_blocks, n_l, sm.space_field, key + ".space_field")[ids])
            else:
                spring_space.append(np.full(len(ids), sm.space))
            if sm.side_field:
                spring_side.append(np.sign(block_field(line_blocks, n_l, sm.side_field, key + ".side_field")[ids]))
            elif sm.side == "auto":
                ymid = 0.5 * (x[lines_file[ids, 0], 1] + x[lines_file[ids, 1], 1])
                spring_side.append(np.where(ymid > 1e-3, 1, np.where(ymid < -1e-3, -1, 0)))
            else:
                spring_side.append(np.full(len(ids), int(sm.side)))
    spring_file = np.concatenate(spring_file) if spring_file else np.zeros((0, 2), np.int64)

    # ---- node sets (file ids)
    def node_ref(ref, key) -> np.ndarray:
        if isinstance(ref, list):
            ids = np.asarray(ref, np.int64)
            if ids.size and (ids.min() < 0 or ids.max() >= len(x)):
                raise err(key, f"point ids outside [0, {len(x)})")
            return ids
        if ref in vm.point_sets:
            return np.asarray(vm.point_sets[ref], np.int64)
        if ref in vm.point_data:
            return np.flatnonzero(np.asarray(vm.point_data[ref]).reshape(len(x), -1)[:, 0] != 0)
        raise err(key, f"no point set or point data {ref!r} in the mesh (point sets "
                       f"{sorted(vm.point_sets)}, point data {sorted(vm.point_data)})")

    sets_file = {name: node_ref(ref, f"node_sets.{name}") for name, ref in pm.node_sets.items()}

    # ---- bodies (file ids)
    bodies_file = {}
    for bname, bm in pm.bodies.items():
        key = f"bodies.{bname}"
        if bm.part is not None:
            plist = [bm.part] if isinstance(bm.part, str) else list(bm.part)
            for p in plist:
                if p not in part_names:
                    raise err(key + ".part", f"{p!r} is not a part; parts are {list(part_names)}")
            sel = np.isin(tet_part, [part_names.index(p) for p in plist])
            mass, com, inertia = body_mass_properties(x, tets_file[sel], bm.density)
            nodes = np.unique(tets_file[sel])
        else:
            if bm.node_set is not None:
                nodes = sets_file[bm.node_set] if bm.node_set in sets_file else node_ref(bm.node_set, key + ".node_set")
            else:
                nodes = node_ref(list(bm.nodes), key + ".nodes")
            if len(nodes) == 0:
                raise err(key, "the body has no nodes")
            if bm.mass is None or bm.inertia is None:
                raise err(key, "a body given by nodes (no tets) needs mass (kg) and inertia (kg m^2)")
            mass, com, inertia = bm.mass, x[nodes].mean(axis=0), None
        if bm.mass is not None:
            mass = float(bm.mass)
        if bm.com is not None:
            com = np.asarray(bm.com, np.float64) * scale
        if bm.inertia is not None:
            inertia = np.asarray(bm.inertia, np.float64)
        if not np.allclose(inertia, inertia.T, rtol=1e-9, atol=1e-15) or np.any(np.linalg.eigvalsh(0.5 * (inertia + inertia.T)) < -1e-15):
            raise err(key + ".inertia", "must be a symmetric positive semi-definite 3x3 matrix")
        bodies_file[bname] = (np.asarray(nodes, np.int64), float(mass), np.asarray(com, np.float64), inertia)

    # ---- keep / renumber nodes
    used = [tets_file.ravel(), spring_file.ravel()] + [b[0] for b in bodies_file.values()] + list(sets_file.values())
    if pm.mesh.drop_unused_nodes:
        keep = np.unique(np.concatenate(used))
    else:
        keep = np.arange(len(x))
    new_id = np.full(len(x), -1, np.int64)
    new_id[keep] = np.arange(len(keep))
    node_x = x[keep]

    def ren(a):
        return new_id[np.asarray(a, np.int64)].astype(np.int32)

    # ---- landmarks and joints, snapped
    def snap(p, key) -> tuple[int, float]:
        q = np.asarray(p, np.float64) * scale
        d2 = ((node_x - q) ** 2).sum(axis=1)
        i = int(np.argmin(d2))
        dist = float(np.sqrt(d2[i]))
        tol = pm.mesh.snap_tolerance
        if tol is not None and dist > tol * scale:
            raise err(key, f"the nearest node is {dist / scale:g} {pm.mesh.units} away, beyond "
                           f"mesh.snap_tolerance = {tol:g}")
        return i, dist

    landmarks, snaps = {}, {}
    for lname, p in pm.landmarks.items():
        landmarks[lname], snaps[lname] = snap(p, f"landmarks.{lname}")

    joints = []
    for jname, jm in pm.joints.items():
        key = f"joints.{jname}"
        for role in ("body_a", "body_b"):
            b = getattr(jm, role)
            if b is not None and b not in pm.bodies:
                raise err(f"{key}.{role}", f"{b!r} is not a body; bodies are {list(pm.bodies)}")
        if jm.snap:
            i, snaps[jname] = snap(jm.origin, key + ".origin")
            origin = node_x[i].copy()
        else:
            origin = np.asarray(jm.origin, np.float64) * scale
        axes = np.asarray(jm.axes, np.float64)
        if abs(np.linalg.det(axes)) < 1e-9:
            raise err(key + ".axes", "the axes are degenerate")
        u, _, vt = np.linalg.svd(axes)  # nearest orthonormal frame
        axes = u @ vt
        if np.linalg.det(axes) < 0:
            raise err(key + ".axes", "the axes form a left-handed frame")
        joints.append(JointSpec(name=jname, body_a=jm.body_a, body_b=jm.body_b, joint_origin=origin,
                                joint_axes=axes, kind=jm.kind))

    node_sets = {k: ren(v) for k, v in sets_file.items()}
    bodies = {}
    for bname, (nodes, mass, com, inertia) in bodies_file.items():
        bodies[bname] = RigidBodySpec(name=bname, body_nodes=ren(nodes), body_mass=mass, body_com=com,
                                      body_inertia=np.asarray(inertia, np.float64))
        node_sets.setdefault(bname, ren(nodes))

    meta = dict(pm.meta)
    meta["import"] = {
        "source": str(mesh_path), "part_map": str(map_path), "units": pm.mesh.units,
        "tag_field": tag_field, "n_flipped": n_flipped, "n_dropped_nodes": int(len(x) - len(keep)),
        "snap_distance_m": snaps,
    }
    mesh = TetMesh(
        node_x=node_x,
        tet_nodes=ren(tets_file),
        tet_part=tet_part.astype(np.int32),
        part_names=part_names,
        node_sets=node_sets,
        spring_nodes=ren(spring_file).reshape(-1, 2),
        spring_set=(np.concatenate(spring_set) if spring_set else np.zeros(0)).astype(np.int32),
        spring_set_names=tuple(pm.springs),
        spring_space=(np.concatenate(spring_space) if spring_space else np.zeros(0)).astype(np.int32),
        spring_side=(np.concatenate(spring_side) if spring_side else np.zeros(0)).astype(np.int32),
        bodies=bodies,
        joints=tuple(joints),
        landmarks=landmarks,
        meta=meta,
    )
    try:
        return mesh.validate()
    except MeshError as e:
        raise PartMapError(f"{mesh_path} with {map_path}: {e}") from None
