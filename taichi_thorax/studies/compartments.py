"""The chest wall's three compartments of STUDY.md §5 as Eulerian volumes, the way
optoelectronic plethysmography (OEP) measures them: the volume the trunk encloses between two
horizontal planes (normal to Z, cranio-caudal) through surface landmarks (Cala et al., J Appl
Physiol 1996; Aliverti et al., Ann Biomed Eng 2001):

- RCp, the pulmonary rib cage: from the trunk's cranial end down to the plane through the
  xiphoid (landmark 'xiphoid');
- RCa, the abdominal rib cage: from the xiphoid plane down to the plane through the lowest point
  of the costal margin;
- AB, the abdomen: from the costal-margin plane down to the trunk's caudal end.

The lowest point of the costal margin is the lowest, at each sample, of the costal-margin
landmarks the mesh has (COSTAL_MARGIN): the upper (medial) ends of cartilages 7-10
('rib_<k>_cartilage_tip_<side>') and the lower end of cartilage 10 at the costochondral junction
of rib 10 ('rib_10_tip_<side>'), where the margin is lowest (the subcostal plane of anatomy). On
the coarse and default meshes the latter is 35-39 mm below 'rib_10_cartilage_tip': a plane
through the cartilage tip alone would put marker 3, which §5 places on the abdominal rib cage,
into the abdomen. The planes move with their landmarks, as the OEP boundaries are markers on the skin.

The trunk is every tet that is not part 'mattress' (the segmented cartilage's tets included:
they fill the trunk too). Each tet's volume below a plane is exact: it depends only on the
heights of its four vertices, and the closed forms of `fraction_below` (0-4 vertices below) have
no vanishing denominator, also where vertices share a height or lie on the plane.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import StudyError

CHEST_WALL = ("rcp", "rca", "abdomen")
XIPHOID = "xiphoid"
COSTAL_MARGIN = tuple(f"rib_{k}_cartilage_tip_{s}" for k in (7, 8, 9, 10) for s in ("left", "right")) + \
    ("rib_10_tip_left", "rib_10_tip_right")


def fraction_below(h: np.ndarray, z: float) -> np.ndarray:
    """(m,) [-] the share of each tet's volume below the plane Z = z, exactly.

    h: (m, 4) f64 [m] the heights (Z) of each tet's vertices. A vertex with h < z is below. With
    the heights sorted, h0 <= h1 <= h2 <= h3, and t_ij = (z - h_i) / (h_j - h_i) the point where
    the plane cuts edge ij (i below, j not: h_j - h_i >= z - h_i > 0, so no denominator vanishes):
    one vertex below: t01 t02 t03 (a corner tet); three below: 1 - s30 s31 s32 with
    s3i = (h3 - z) / (h3 - h_i) (the corner above); two below: the wedge between the plane and
    edge 01, split into three tets, t02 t03 + t03 t12 (1 - t02) + t12 t13 (1 - t03).
    """
    h = np.sort(np.asarray(h, np.float64), axis=1)
    h0, h1, h2, h3 = h.T
    n_below = (h < z).sum(axis=1)
    f = (n_below == 4).astype(np.float64)

    def ratio(num, den, sel):  # num / den where sel, 0 elsewhere (den > 0 where sel)
        return np.divide(num, den, out=np.zeros_like(num), where=sel)

    one, two, three = n_below == 1, n_below == 2, n_below == 3
    c = ratio((z - h0) ** 3, (h1 - h0) * (h2 - h0) * (h3 - h0), one)
    f = np.where(one, c, f)
    t02, t03 = ratio(z - h0, h2 - h0, two), ratio(z - h0, h3 - h0, two)
    t12, t13 = ratio(z - h1, h2 - h1, two), ratio(z - h1, h3 - h1, two)
    f = np.where(two, t02 * t03 + t03 * t12 * (1.0 - t02) + t12 * t13 * (1.0 - t03), f)
    c = ratio((h3 - z) ** 3, (h3 - h0) * (h3 - h1) * (h3 - h2), three)
    return np.where(three, 1.0 - c, f)


def volume_below(tet_volume: np.ndarray, tet_z: np.ndarray, z: float) -> float:
    """[m^3] the summed volume below Z = z of tets with signed volumes tet_volume (m,) [m^3] and
    vertex heights tet_z (m, 4) [m]; only the tets the plane cuts are clipped."""
    tet_z = np.asarray(tet_z, np.float64)
    return _below(np.asarray(tet_volume, np.float64), tuple(tet_z.T), z)


def _below(vol: np.ndarray, zc: tuple, z: float) -> float:
    """volume_below with the heights as four columns zc ((m,) each): the whole tets below by a dot
    product, the cut ones clipped (on the coarse mesh a plane cuts about 1,500 of 39,000 tets)."""
    lo = np.minimum(np.minimum(zc[0], zc[1]), np.minimum(zc[2], zc[3]))
    hi = np.maximum(np.maximum(zc[0], zc[1]), np.maximum(zc[2], zc[3]))
    whole = float(vol @ (hi < z))
    cut = np.flatnonzero((lo < z) & (hi >= z))
    if cut.size == 0:
        return whole
    return whole + float(vol[cut] @ fraction_below(np.stack([c[cut] for c in zc], axis=1), z))


@dataclass(frozen=True)
class ChestWall:
    """The compartments of one mesh. tets: (m, 4) i64 the trunk's tets; xiphoid: its node id;
    costal: (k,) i64 the costal-margin landmarks' node ids (COSTAL_MARGIN order)."""

    tets: np.ndarray
    xiphoid: int
    costal: np.ndarray

    def planes(self, x: np.ndarray) -> tuple[float, float]:
        """(xiphoid Z, costal-margin Z) [m] at positions x (n_nodes, 3) [m]."""
        return float(x[self.xiphoid, 2]), float(np.min(x[self.costal, 2]))

    def volumes(self, x: np.ndarray) -> np.ndarray:
        """(3,) f64 [m^3] RCp, RCa, AB at positions x (n_nodes, 3) [m]; they sum to the trunk's volume.

        The arithmetic runs on contiguous coordinate columns (x^T gathered per tet corner): the
        same triple product as geometry.mesh.tet_signed_volumes, 2.5x faster (the coarse trunk's
        39,000 tets: 8 against 20 ms a sample, measured on a busy 2-core machine), as the breath
        takes a sample every 2 ms of simulated time."""
        xt = np.ascontiguousarray(np.asarray(x, np.float64).T)
        (x0, y0, z0), (x1, y1, z1), (x2, y2, z2), (x3, y3, z3) = ((xt[0][i], xt[1][i], xt[2][i]) for i in self._cols)
        ax, ay, az = x1 - x0, y1 - y0, z1 - z0
        bx, by, bz = x2 - x0, y2 - y0, z2 - z0
        cx, cy, cz = x3 - x0, y3 - y0, z3 - z0
        vol = (ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)) / 6.0
        zc = (z0, z1, z2, z3)
        z_xi, z_cm = self.planes(x)
        below_xi, below_cm = _below(vol, zc, z_xi), _below(vol, zc, z_cm)
        return np.array([float(vol.sum()) - below_xi, below_xi - below_cm, below_cm])

    def __post_init__(self):
        # the node ids of each tet corner as four contiguous columns (the gathers of `volumes`)
        object.__setattr__(self, "_cols", tuple(np.ascontiguousarray(np.asarray(self.tets, np.int64).T)))


def chest_wall(mesh, extra_tets: np.ndarray | None = None, source: str = "the mesh") -> ChestWall | None:
    """The compartments of `mesh` (a TetMesh): every tet not in part 'mattress', plus extra_tets
    (k, 4) (the segmented cartilage's); None when the mesh lacks the xiphoid or every
    costal-margin landmark. StudyError when the costal margin lies above the xiphoid."""
    lm = mesh.landmarks
    costal = [lm[n] for n in COSTAL_MARGIN if n in lm]
    if XIPHOID not in lm or not costal:
        return None
    keep = mesh.tet_part != mesh.part_id("mattress") if "mattress" in mesh.part_names \
        else np.ones(len(mesh.tet_part), bool)
    tets = np.asarray(mesh.tet_nodes[keep], np.int64)
    if extra_tets is not None and len(extra_tets):
        tets = np.concatenate([tets, np.asarray(extra_tets, np.int64)])
    cw = ChestWall(tets, int(lm[XIPHOID]), np.asarray(costal, np.int64))
    z_xi, z_cm = cw.planes(mesh.node_x)
    if z_cm >= z_xi:
        raise StudyError(f"{source}: the costal margin's lowest landmark (Z = {z_cm * 1e3:.1f} mm) is not below "
                         f"the xiphoid (Z = {z_xi * 1e3:.1f} mm), so the abdominal rib cage of STUDY.md §5 "
                         f"is empty; check the landmarks {[n for n in COSTAL_MARGIN if n in lm]} and 'xiphoid'")
    return cw
