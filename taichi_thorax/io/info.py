"""`mesh_info`: the numbers `thorax info` prints (parts, masses, springs, cage size, quality).

Masses
------
A part's mass is density x volume of its tets, with these densities [kg/m^3] (`part_density`):

- soft tissue, skin, muscle, viscera, abdominal wall, cartilage, tendon: 1100 (STUDY.md §2:
  soft-tissue density 1100);
- lung: 300. Inflated lung at functional residual capacity is mostly air: CT lung attenuation
  of about -700 HU gives about 0.25-0.30 g/cm^3; 300 is the upper end, taken so that the lung
  block carries its blood and interstitium. (A suggestion; change LUNG_DENSITY here and in the
  model config together.)
- mattress: 60 (memory-foam comfort layers are 48-72, STUDY.md §2);
- bone (rib_K_left/right, sternum, manubrium, xiphoid, vertebrae C7/T1-T12/L1-L5, 'bone',
  'spine'): 2000 (STUDY.md §2). When a part has a rigid body of the same name, its mass is the
  body's mass (a rib that is an embedded curve has no tets but a mass from the anatomy);
- anything else: 1100.

Quality
-------
- min_volume_m3: the smallest signed tet volume (negative = inverted).
- min_dihedral_deg / max_dihedral_deg: extreme dihedral angles over all tets (regular tet:
  70.53 deg).
- max_aspect: the largest aspect ratio, aspect = (longest edge / smallest altitude) x sqrt(2/3),
  normalised so that a regular tet has aspect 1 (it grows without bound as a tet flattens); the
  smallest altitude is 3 V / (largest face area).

Cage
----
width_mm, depth_mm, height_mm: extent of all rib-body nodes (bodies, else node sets, else parts
named rib_K_left/right) along Y, X and Z in mm.
"""
from __future__ import annotations

import re

import numpy as np

from ..geometry.mesh import TetMesh, tet_signed_volumes

__all__ = ["mesh_info", "part_density", "tet_quality", "rib_nodes", "DENSITY_KG_M3", "LUNG_DENSITY",
           "BONE_DENSITY", "is_bone_name", "RIB_RE"]

SOFT_DENSITY = 1100.0
LUNG_DENSITY = 300.0
MATTRESS_DENSITY = 60.0
BONE_DENSITY = 2000.0
DENSITY_KG_M3 = {
    "soft_tissue": SOFT_DENSITY,
    "skin": SOFT_DENSITY,
    "muscle": SOFT_DENSITY,
    "viscera": SOFT_DENSITY,
    "abdominal_wall": SOFT_DENSITY,
    "cartilage": SOFT_DENSITY,
    "tendon": SOFT_DENSITY,
    "lung": LUNG_DENSITY,
    "mattress": MATTRESS_DENSITY,
}
RIB_RE = re.compile(r"^rib_(\d+)_(left|right)$")
_BONE_RE = re.compile(r"^(rib_\d+_(left|right)|sternum|manubrium|xiphoid|[CTL]\d{1,2}|bone.*|spine|"
                      r"vertebra.*|pelvis|sacrum|clavicle.*|scapula.*)$")


def is_bone_name(name: str) -> bool:
    return bool(_BONE_RE.match(name))


def part_density(name: str) -> float:
    """Density [kg/m^3] used for a part's mass (see the module docstring)."""
    if name in DENSITY_KG_M3:
        return DENSITY_KG_M3[name]
    base = name.split("_")[0]
    if base in ("lung",):  # lung_left, lung_right
        return LUNG_DENSITY
    if name.startswith("mattress"):
        return MATTRESS_DENSITY
    if is_bone_name(name):
        return BONE_DENSITY
    for key, rho in DENSITY_KG_M3.items():
        if name.startswith(key):
            return rho
    return SOFT_DENSITY


def tet_quality(node_x: np.ndarray, tet_nodes: np.ndarray) -> dict[str, np.ndarray]:
    """Per-tet volume [m^3], min/max dihedral angle [deg] and aspect (regular tet = 1)."""
    x = np.asarray(node_x, np.float64)
    t = np.asarray(tet_nodes)
    p = x[t]  # (n, 4, 3)
    vol = tet_signed_volumes(x, t)
    # faces opposite each vertex, with normals pointing away from that vertex (outward)
    opp = np.array([(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)])
    a, b, c = p[:, opp[:, 0]], p[:, opp[:, 1]], p[:, opp[:, 2]]  # (n, 4, 3)
    n = np.cross(b - a, c - a)  # (n, 4, 3), |n| = 2 area
    away = np.einsum("nfk,nfk->nf", n, p - a)  # p[:, f] - a: vertex f relative to its face
    n = np.where((away > 0)[..., None], -n, n)
    area2 = np.linalg.norm(n, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = n / area2[..., None]
        pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
        cos = np.stack([-np.einsum("nk,nk->n", u[:, i], u[:, j]) for i, j in pairs], axis=1)
        dih = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        edges = np.stack([p[:, j] - p[:, i] for i, j in pairs], axis=1)
        lmax = np.linalg.norm(edges, axis=-1).max(axis=1)
        amax = 0.5 * area2.max(axis=1)
        hmin = 3.0 * np.abs(vol) / amax
        aspect = np.where(np.abs(vol) > 0, lmax / hmin * np.sqrt(2.0 / 3.0), np.inf)
    return {"volume_m3": vol, "min_dihedral_deg": np.nanmin(dih, axis=1) if len(t) else np.zeros(0),
            "max_dihedral_deg": np.nanmax(dih, axis=1) if len(t) else np.zeros(0), "aspect": aspect}


def rib_nodes(mesh: TetMesh) -> dict[str, np.ndarray]:
    """rib_K_side -> node ids, from the rigid bodies, else node sets, else parts with that name."""
    out = {k: np.asarray(b.body_nodes) for k, b in mesh.bodies.items() if RIB_RE.match(k)}
    if not out:
        out = {k: np.asarray(v) for k, v in mesh.node_sets.items() if RIB_RE.match(k)}
    if not out:
        for k in mesh.part_names:
            if RIB_RE.match(k):
                out[k] = np.unique(mesh.tet_nodes[mesh.tets_of(k)])
    return dict(sorted(out.items(), key=lambda kv: (int(RIB_RE.match(kv[0]).group(1)), kv[0])))


def _f(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def _mm(v) -> list[float]:
    return [round(float(c) * 1e3, 3) for c in v]


def mesh_info(mesh: TetMesh) -> dict:
    """A JSON-ready summary: n_nodes, n_tets, n_springs, parts (name -> n_tets, volume_m3,
    density_kg_m3, mass_kg, rigid), mass totals, springs (set -> count), springs_detail (per set:
    left/right/midline and per-space counts), bodies (name -> n_nodes, mass_kg, com_mm), joints
    (count), joints_by_kind, markers (marker_* -> position mm), landmarks (all, position mm), cage
    (width_mm, depth_mm, height_mm), bbox_mm, quality (min_volume_m3, min_dihedral_deg,
    max_dihedral_deg, max_aspect, mean_aspect, n_inverted) and meta (resolution etc.)."""
    x = np.asarray(mesh.node_x, np.float64)
    q = tet_quality(x, mesh.tet_nodes)
    vol = q["volume_m3"]
    parts = {}
    total = mattress = 0.0
    for pid, name in enumerate(mesh.part_names):
        sel = mesh.tet_part == pid
        v = float(np.abs(vol[sel]).sum())
        body = mesh.bodies.get(name)
        rho = part_density(name)
        mass = float(body.body_mass) if body is not None else rho * v
        parts[name] = {"n_tets": int(sel.sum()), "volume_m3": v, "density_kg_m3": rho,
                       "mass_kg": mass, "rigid": body is not None}
        if name.startswith("mattress"):
            mattress += mass
        else:
            total += mass
    bodies = {}
    bodies_mass_extra = 0.0
    for k, b in mesh.bodies.items():
        bodies[k] = {"n_nodes": int(len(b.body_nodes)), "mass_kg": float(b.body_mass),
                     "com_mm": _mm(b.body_com)}
        if k not in parts:
            bodies_mass_extra += float(b.body_mass)
    springs = {n: int(c) for n, c in zip(
        mesh.spring_set_names, np.bincount(mesh.spring_set, minlength=len(mesh.spring_set_names)))}
    detail = {}
    for sid, n in enumerate(mesh.spring_set_names):
        sel = mesh.spring_set == sid
        side = mesh.spring_side[sel]
        sp, cnt = np.unique(mesh.spring_space[sel], return_counts=True)
        detail[n] = {"left": int((side > 0).sum()), "right": int((side < 0).sum()),
                     "midline": int((side == 0).sum()),
                     "by_space": {str(int(s)): int(c) for s, c in zip(sp, cnt)}}
    ribs = rib_nodes(mesh)
    if ribs:
        rx = x[np.unique(np.concatenate(list(ribs.values())))]
        ext = rx.max(0) - rx.min(0)
        cage = {"width_mm": float(ext[1] * 1e3), "depth_mm": float(ext[0] * 1e3),
                "height_mm": float(ext[2] * 1e3), "n_ribs": len(ribs)}
    else:
        cage = {"width_mm": None, "depth_mm": None, "height_mm": None, "n_ribs": 0}
    kinds: dict[str, int] = {}
    for j in mesh.joints:
        kinds[j.kind] = kinds.get(j.kind, 0) + 1
    landmarks = {k: _mm(x[int(i)]) for k, i in mesh.landmarks.items()}
    nt = mesh.n_tets
    quality = {
        "min_volume_m3": _f(vol.min()) if nt else None,
        "min_dihedral_deg": _f(np.nanmin(q["min_dihedral_deg"])) if nt else None,
        "max_dihedral_deg": _f(np.nanmax(q["max_dihedral_deg"])) if nt else None,
        "max_aspect": _f(q["aspect"].max()) if nt else None,
        "mean_aspect": _f(q["aspect"].mean()) if nt else None,
        "n_inverted": int((vol <= 0).sum()),
    }
    meta = {k: v for k, v in mesh.meta.items()
            if isinstance(v, (str, int, float, bool)) or v is None}
    return {
        "n_nodes": mesh.n_nodes,
        "n_tets": nt,
        "n_springs": mesh.n_springs,
        "parts": parts,
        "mass_body_kg": total + bodies_mass_extra,
        "mass_mattress_kg": mattress,
        "springs": springs,
        "springs_detail": detail,
        "bodies": bodies,
        "joints": len(mesh.joints),
        "joints_by_kind": kinds,
        "markers": {k: v for k, v in landmarks.items() if k.startswith("marker_")},
        "landmarks": landmarks,
        "cage": cage,
        "bbox_mm": {"min": _mm(x.min(0)), "max": _mm(x.max(0))} if mesh.n_nodes else None,
        "quality": quality,
        "meta": meta,
    }
