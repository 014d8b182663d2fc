"""The diaphragm as an equivalent load (optional; off by default, see the README's "Diaphragm").

STUDY.md §4 drives its "chest breathing" with the intercostals alone. The model has no
diaphragm muscle; when it is wanted (mixed or abdominal breathing, or to test whether the measured
chest breathers used theirs), its action is applied as the two forces it exerts:
- the transdiaphragmatic pressure Pdi(t) = pdi_kPa A(t) on the dome: the cranial-facing boundary
  faces of the viscera's upper half, pushing them caudally (f = -Pdi a_face, a the outward area
  vector), and
- the equal and opposite resultant on its insertions, the muscle pulling them toward the dome:
  the xiphoid (sternal part), the tips of ribs 7-12 (costal part) and L1-L2 (crura), by
  `insertion_shares`.
The pair of forces has no net resultant (an internal muscle force). A(t) is an `ActivationCurve`
(an inspiratory quintic by default, like the intercostals').

Quiet breathing takes a Pdi swing of about 0.5-1 kPa (5-10 cmH2O; e.g. De Troyer & Boriek 2011,
Compr Physiol 1:1273).
"""
from __future__ import annotations

import numpy as np
from pydantic import Field, model_validator

from ..config import Config
from ..geometry.mesh import MeshError, TetMesh, boundary_triangles
from .muscles import ActivationCurve


class DiaphragmConfig(Config):
    """The equivalent diaphragm load (all off at pdi_kPa = 0)."""

    pdi_kPa: float = Field(default=0.0, ge=0.0, le=20.0,
                           description="[kPa] peak transdiaphragmatic pressure (quiet breathing 0.5-1)")
    curve: ActivationCurve = Field(default_factory=ActivationCurve,
                                   description="A(t) of Pdi (default: the inspiratory quintic)")
    dome_part: str = Field(default="viscera", description="the part whose top the dome presses")
    dome_min_nz: float = Field(default=0.3, ge=0.0, lt=1.0,
                               description="[-] a dome face's outward normal has a Z component above this")
    insertion_shares: dict[str, float] = Field(
        default_factory=lambda: {"xiphoid": 0.1, "ribs_7_12": 0.6, "crura": 0.3},
        description="[-] share of the resultant on xiphoid | ribs_7_12 | crura (sum 1)")

    @model_validator(mode="after")
    def _shares(self):
        bad = sorted(set(self.insertion_shares) - {"xiphoid", "ribs_7_12", "crura"})
        if bad:
            raise ValueError(f"insertion_shares: unknown insertions {bad} (xiphoid, ribs_7_12, crura)")
        if any(v < 0 for v in self.insertion_shares.values()) or \
                abs(sum(self.insertion_shares.values()) - 1.0) > 1e-6:
            raise ValueError(f"insertion_shares must be >= 0 and sum to 1, got {self.insertion_shares}")
        return self


def dome_faces(mesh: TetMesh, part: str, min_nz: float) -> np.ndarray:
    """(k, 3) i32 outward boundary faces of `part` that face cranially (n_z > min_nz) in its upper
    half (centroid above the part's mid-height): the surface under the diaphragm's dome."""
    tets = mesh.tets_of(part)
    if tets.size == 0:
        raise MeshError(f"diaphragm: part {part!r} has no tets")
    tris = boundary_triangles(mesh.tet_nodes, tets)
    x = mesh.node_x
    a = np.cross(x[tris[:, 1]] - x[tris[:, 0]], x[tris[:, 2]] - x[tris[:, 0]])
    nz = a[:, 2] / np.maximum(np.linalg.norm(a, axis=1), 1e-300)
    z = x[np.unique(mesh.tet_nodes[tets])][:, 2]
    top = x[tris][:, :, 2].mean(axis=1) > 0.5 * (z.min() + z.max())
    keep = (nz > min_nz) & top
    if not keep.any():
        raise MeshError(f"diaphragm: part {part!r} has no cranial-facing faces in its upper half")
    return tris[keep].astype(np.int32)


def insertion_nodes(mesh: TetMesh, shares: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """(nodes (m,) i32, weights (m,) f64 summing to 1) of the insertions: the 'xiphoid' landmark,
    the 'rib_N_tip_{left,right}' landmarks of ribs 7-12 and the node of L1 and of L2 nearest its
    centre of mass. Names the missing landmark or body."""
    groups: dict[str, list[int]] = {"xiphoid": [], "ribs_7_12": [], "crura": []}
    need = ["xiphoid"] + [f"rib_{r}_tip_{s}" for r in range(7, 13) for s in ("left", "right")]
    missing = [k for k in need if k not in mesh.landmarks]
    if missing:
        raise MeshError(f"diaphragm: the mesh has no landmark(s) {missing}")
    groups["xiphoid"] = [int(mesh.landmarks["xiphoid"])]
    groups["ribs_7_12"] = [int(mesh.landmarks[k]) for k in need[1:]]
    for name in ("L1", "L2"):
        if name not in mesh.bodies:
            raise MeshError(f"diaphragm: the mesh has no body {name!r} for the crura")
        b = mesh.bodies[name]
        ids = np.asarray(b.body_nodes, np.int64)
        groups["crura"].append(int(ids[np.argmin(np.linalg.norm(mesh.node_x[ids] - b.body_com, axis=1))]))
    nodes, w = [], []
    for g, ids in groups.items():
        share = float(shares.get(g, 0.0))
        if share > 0:
            nodes += ids
            w += [share / len(ids)] * len(ids)
    return np.asarray(nodes, np.int32), np.asarray(w, np.float64)


def diaphragm_forces(node_x: np.ndarray, faces: np.ndarray, ins_nodes: np.ndarray, ins_w: np.ndarray,
                     pdi_Pa: float) -> np.ndarray:
    """Numpy twin of the load: (n_nodes, 3) [N]. Each dome face gets -Pdi a (a its outward area
    vector [m^2]) shared equally by its corners; insertion i gets -w_i times their sum."""
    x = np.asarray(node_x, np.float64)
    a = 0.5 * np.cross(x[faces[:, 1]] - x[faces[:, 0]], x[faces[:, 2]] - x[faces[:, 0]])
    f = np.zeros_like(x)
    for c in range(3):
        np.add.at(f, faces[:, c], -pdi_Pa * a / 3.0)
    total = -pdi_Pa * a.sum(axis=0)
    np.add.at(f, ins_nodes, -np.outer(ins_w, total))
    return f
