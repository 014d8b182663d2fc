"""The diaphragm as a muscle (STUDY.md §4.2): Hill fibres over the dome, added to a mesh at assembly.

Anatomy. The costal fibres arise from the inner faces of the lower six ribs and their cartilages,
run up along the inner wall of the lower cage (the zone of apposition) and over the dome into
the central tendon; the crural fibres arise from the bodies of L1-L3 and run up the back of the
dome into the tendon; a small sternal part arises from the xiphoid (Gray's Anatomy; De Troyer &
Boriek, Compr Physiol 2011, 1:1273). The generator builds the dome (geometry.trunk_shape,
dome_sections): the viscera rise into the cage under a 10 mm soft layer that is the muscle.

Model. Each fibre bundle is a chain of Hill springs of the intercostals' law (STUDY.md §3, F_max =
PCSA sigma_max, 70 mm^2 per bundle by default) through mesh nodes: from its insertion (a rib,
xiphoid or vertebra node) to the viscera's surface and along it, by the shortest path over the
surface's edges, to the central tendon. That is where a taut string lies on a convex dome, so a
bundle lies along the wall first and then over the dome, as the costal fibres do. A chain under
tension T pushes each of its inner nodes along the bisector of its bend by 2 T sin(theta/2):
over a dome of curvature 1/R this is the membrane's pressure T_width / R (the Laplace law, tested
in tests/muscles/test_diaphragm_muscle.py), which pushes the viscera caudally, while the ends
pull the insertions toward the tendon: cranially along the wall at the zone of apposition, which
lifts the lower ribs. The insertion's first spring goes to a surface node at least 45 degrees
above it where one lies within reach (`min_rise`), so that the pull on the rib is cranial.

The central tendon is stiff next to the muscle (De Troyer & Boriek 2011), so it is a rigid body,
`central_tendon`: the viscera's surface nodes within `tendon_depth_mm` of the dome's top. Its own
mass is negligible (`TENDON_MASS_KG`; with the studies' node-mass rule the tets' lumped mass on
its nodes is added); it has no joints: the fibres and the tissue around it carry it.

PCSA. The muscle is about 2-4 mm thick at rest (1.6-3.8 mm by ultrasound at FRC; e.g. Boon et al.
2013, Muscle Nerve 47:884) over a costal origin about 50-60 cm round (twice the lower cage's
half-perimeter from xiphoid to spine). 2.5 mm x 55 cm gives about 14 cm^2. The default, 2 bundles
per rib on ribs 7-12, one from the xiphoid and one from each of L1-L3 per side (32 bundles of
70 mm^2), is 22 cm^2: the crura are thicker than the costal sheet. The study reports the
total (`info`).
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, model_validator
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from ..config import Config
from ..geometry.mesh import MeshError, RigidBodySpec, TetMesh, boundary_triangles
from ..muscle_sets import muscle_set

DIAPHRAGM_SET = muscle_set("diaphragm").name
TENDON = "central_tendon"
TENDON_MASS_KG = 1e-3  # [kg] the tendon body's own mass (its tissue's mass is the tets' on its nodes)
TENDON_DEPTH_MM = 8.0  # [mm] the central tendon: the dome's surface nodes this close to its top


class DiaphragmMuscleConfig(Config):
    """The diaphragm's fibres (module docstring). Off by default (the paper's drive, STUDY.md
    §4.1, has none); the physiological preset turns it on. `enabled = "auto"` adds it when the
    mesh has the dome's part and the insertions."""

    enabled: bool | Literal["auto"] = Field(default=False, description="add the diaphragm muscle: true, "
                                                                       "false or auto")
    part: str = Field(default="viscera", description="the part whose surface the fibres lie on (the dome)")
    costal_ribs: tuple[int, ...] = Field(default=(7, 8, 9, 10, 11, 12), min_length=1, max_length=12,
                                         description="ribs (each 1..12) whose tips carry costal insertions")
    insertions_mm_from_tip: tuple[float, ...] = Field(
        default=(0.0, 40.0), min_length=1, max_length=4,
        description="[mm] costal insertions on each rib: straight-line distance from its tip (0..120)")
    sternal: bool = Field(default=True, description="one bundle per side from the xiphoid")
    crural_vertebrae: tuple[str, ...] = Field(default=("L1", "L2", "L3"), max_length=5,
                                              description="vertebrae with a crural bundle per side")
    tendon_depth_mm: float = Field(default=TENDON_DEPTH_MM, gt=0.0, le=40.0,
                                   description="[mm] the central tendon: surface nodes this close to the top")
    min_rise: float = Field(default=0.7, ge=0.0, le=1.0,
                            description="[-] the first spring rises at least this share of its length (sine "
                                        "of its angle above horizontal) when a surface node allows it")
    reach_mm: float = Field(default=60.0, gt=5.0, le=200.0,
                            description="[mm] the surface node an insertion's first spring goes to lies this "
                                        "close (else a clear error)")

    @model_validator(mode="after")
    def _ranges(self):
        bad = [k for k in self.costal_ribs if not 1 <= k <= 12]
        if bad:
            raise ValueError(f"costal_ribs: {bad} are not ribs 1..12")
        bad = [d for d in self.insertions_mm_from_tip if not 0.0 <= d <= 120.0]
        if bad:
            raise ValueError(f"insertions_mm_from_tip: {bad} mm lie outside 0..120 mm")
        return self


def _surface_graph(x: np.ndarray, tris: np.ndarray):
    """(nodes (k,) i64, sparse (k, k) edge-length graph [m]) of a triangulated surface."""
    nodes, local = np.unique(tris, return_inverse=True)
    local = local.reshape(-1, 3)
    e = np.concatenate([local[:, [0, 1]], local[:, [1, 2]], local[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    w = np.linalg.norm(x[nodes[e[:, 0]]] - x[nodes[e[:, 1]]], axis=1)
    k = len(nodes)
    g = coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(k, k)).tocsr()
    return nodes, g


def dome_top_nodes(mesh: TetMesh, part: str = "viscera", depth_m: float = TENDON_DEPTH_MM * 1e-3) -> np.ndarray:
    """(k,) i64 the surface nodes of `part` within depth_m of its highest surface node: the
    central tendon, and the dome's top that studies.dome follows (empty without the part)."""
    if part not in mesh.part_names or not mesh.tets_of(part).size:
        return np.zeros(0, np.int64)
    nodes = np.unique(boundary_triangles(mesh.tet_nodes, mesh.tets_of(part)))
    z = mesh.node_x[nodes, 2]
    return nodes[z >= z.max() - depth_m].astype(np.int64)


def insertion_nodes(mesh: TetMesh, cfg: DiaphragmMuscleConfig) -> list[tuple[str, int, int]]:
    """[(label, node, side)] of the bundles' origins: rib body nodes at the given distances from
    each rib's tip landmark, the xiphoid landmark, and the vertebra body node nearest the dome's
    part on each side. MeshError names what the mesh lacks."""
    out, missing = [], []
    for k in cfg.costal_ribs:
        for s, sign in (("left", 1), ("right", -1)):
            body, tip = f"rib_{k}_{s}", f"rib_{k}_tip_{s}"
            if body not in mesh.bodies or tip not in mesh.landmarks:
                missing.append(body if body not in mesh.bodies else f"landmark {tip}")
                continue
            ids = np.asarray(mesh.bodies[body].body_nodes, np.int64)
            d = np.linalg.norm(mesh.node_x[ids] - mesh.node_x[mesh.landmarks[tip]], axis=1)
            for dist in cfg.insertions_mm_from_tip:
                out.append((f"{body}@{dist:g}mm", int(ids[np.argmin(np.abs(d - dist * 1e-3))]), sign))
    if cfg.sternal:
        if "xiphoid" in mesh.landmarks:
            out += [(f"xiphoid_{s}", int(mesh.landmarks["xiphoid"]), sign) for s, sign in (("left", 1), ("right", -1))]
        else:
            missing.append("landmark xiphoid")
    part_x = mesh.node_x[np.unique(mesh.tet_nodes[mesh.tets_of(cfg.part)])]
    for v in cfg.crural_vertebrae:
        if v not in mesh.bodies:
            missing.append(v)
            continue
        ids = np.asarray(mesh.bodies[v].body_nodes, np.int64)
        for s, sign in (("left", 1), ("right", -1)):
            side_pts = part_x[part_x[:, 1] * sign >= 0]
            d = np.min(np.linalg.norm(mesh.node_x[ids][:, None] - side_pts[None], axis=2), axis=1)
            out.append((f"{v}_crus_{s}", int(ids[np.argmin(d)]), sign))
    if missing:
        raise MeshError(f"diaphragm muscle: the mesh lacks {missing}")
    return out


def diaphragm_chains(mesh: TetMesh, cfg: DiaphragmMuscleConfig) -> tuple[list[list[int]], np.ndarray, list]:
    """(chains: each bundle's node path from its insertion to a tendon node, tendon nodes (t,) i64,
    insertions (insertion_nodes)). The path: the insertion, a straight first spring to the
    nearest surface node on the insertion's side of the midline within `reach_mm` that lies at
    least `min_rise` of the distance higher (the muscle leaves the bone cranially along the cage
    wall; else the nearest), then the shortest path over the part's surface edges to the nearest
    tendon node."""
    tets = mesh.tets_of(cfg.part)
    if tets.size == 0:
        raise MeshError(f"diaphragm muscle: part {cfg.part!r} has no tets")
    x = mesh.node_x
    tris = boundary_triangles(mesh.tet_nodes, tets)
    nodes, g = _surface_graph(x, tris)
    is_tendon = np.isin(nodes, dome_top_nodes(mesh, cfg.part, cfg.tendon_depth_mm * 1e-3))
    dist, pred, _ = dijkstra(g, indices=np.flatnonzero(is_tendon), min_only=True, return_predecessors=True)
    ins = insertion_nodes(mesh, cfg)
    chains = []
    for label, r, sign in ins:
        d0 = np.linalg.norm(x[nodes] - x[r], axis=1)
        ok = (d0 <= cfg.reach_mm * 1e-3) & np.isfinite(dist) & (x[nodes, 1] * sign >= -1e-3) & (nodes != r)
        if not ok.any():
            raise MeshError(f"diaphragm muscle: no surface node of {cfg.part!r} within {cfg.reach_mm:g} mm "
                            f"of the insertion {label} (node {r})")
        up = ok & (x[nodes, 2] - x[r, 2] >= cfg.min_rise * d0)
        j = int(np.argmin(np.where(up if up.any() else ok, d0, np.inf)))
        path = [r, int(nodes[j])]
        while not is_tendon[j]:
            j = int(pred[j])
            path.append(int(nodes[j]))
        chains.append(path)
    return chains, nodes[is_tendon].astype(np.int64), ins


def add_diaphragm(mesh: TetMesh, cfg: DiaphragmMuscleConfig) -> TetMesh:
    """`mesh` with the diaphragm's springs (set "diaphragm", space 0) and the central tendon body.

    enabled false: the mesh unchanged; "auto": unchanged when the part, the insertions or a free
    tendon are missing; true: MeshError naming what is missing. Node ids are kept."""
    if cfg.enabled is False:
        return mesh
    try:
        if cfg.part not in mesh.part_names:
            raise MeshError(f"diaphragm muscle: the mesh has no part {cfg.part!r} (parts: {list(mesh.part_names)})")
        if DIAPHRAGM_SET in mesh.spring_set_names or TENDON in mesh.bodies:
            raise MeshError(f"diaphragm muscle: the mesh already has a spring set {DIAPHRAGM_SET!r} "
                            f"or a body {TENDON!r}")
        chains, tendon, ins = diaphragm_chains(mesh, cfg)
        taken = {int(n) for b in mesh.bodies.values() for n in b.body_nodes}
        if taken.intersection(tendon.tolist()):
            raise MeshError("diaphragm muscle: the central tendon's nodes belong to another body")
    except MeshError:
        if cfg.enabled == "auto":
            return mesh
        raise
    springs = [(c[i], c[i + 1]) for c in chains for i in range(len(c) - 1)]
    sides = [s for c, (_, _, s) in zip(chains, ins) for _ in range(len(c) - 1)]
    xt = mesh.node_x[tendon]
    com = xt.mean(axis=0)
    r2 = float(np.mean(np.sum((xt - com) ** 2, axis=1))) + 1e-6
    bodies = {**mesh.bodies, TENDON: RigidBodySpec(TENDON, tendon.astype(np.int32), TENDON_MASS_KG, com,
                                                   np.eye(3) * TENDON_MASS_KG * r2)}
    meta = {**mesh.meta, "diaphragm_muscle": {
        "bundles": len(chains), "springs": len(springs), "tendon_nodes": int(len(tendon)),
        "fibre_length_mm": [float(np.linalg.norm(np.diff(mesh.node_x[c], axis=0), axis=1).sum() * 1e3)
                            for c in chains],
        "insertions": [lab for lab, _, _ in ins]}}
    return mesh.with_spring_set(DIAPHRAGM_SET, springs, sides, bodies=bodies, meta=meta)
