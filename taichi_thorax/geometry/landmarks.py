"""Joints and landmarks as data: costovertebral and intervertebral joints, recording points and
the skin markers of STUDY.md §5.

- cv_<k>_<side>: body_a rib_<k>_<side>, body_b T<k>, origin at the rib head; axes: row 0 along
  the rib neck (head -> tubercle, 25 mm along the rib), row 2 the rib-plane normal (upward),
  row 1 = row 2 x row 0 (right-handed).
- iv_<A>_<B>: between consecutive vertebrae, origin at the disc centre; row 2 cranial along the
  spine, row 0 anterior (orthogonalised), row 1 = row 2 x row 0 (= +Y, left).
- Bone landmarks (manubrium = mid-manubrium, mid_sternum = middle of the body, xiphoid = xiphoid
  tip, rib_<k>_lateral_<side> = the rib's outermost lateral point, k = 1..10) are exact points
  carried as extra nodes of the bone's rigid body; rib_<k>_head_<side> and rib_<k>_tip_<side>
  are the first/last nodes of the rib curve; rib_<k>_cartilage_tip_<side> is the distal end
  node of cartilage k (the costal-notch node on the sternum for 1-7; for 8-10 the cartilage
  node, not in any body, nearest the junction with the cartilage above).
- Skin markers (left side is +Y): 1 on the sternum body (mid-sternum height), 2 on the xiphoid,
  4 at the umbilicus (L3/L4 disc height), 3 midway between 2 and 4 (height), on the anterior
  midline; 5-8 on the left mid-axillary line (lateral-most skin at mid-depth) at the heights of
  1-4. Each is the skin node nearest to the target point; outward normals +X (1-4), +Y (5-8).
"""
from __future__ import annotations

import numpy as np

from .anatomy import Anatomy
from .mesh import JointSpec

MARKER_NORMALS = {f"marker_{i}": [1.0, 0.0, 0.0] for i in (1, 2, 3, 4)}
MARKER_NORMALS.update({f"marker_{i}": [0.0, 1.0, 0.0] for i in (5, 6, 7, 8)})


def _unit(v):
    v = np.asarray(v, float)
    return v / np.sqrt(np.sum(v * v))  # not np.linalg.norm: BLAS rounds by CPU (intercostals._dot)


def costovertebral_joints(anat: Anatomy, scale: float = 1e-3) -> list[JointSpec]:
    out = []
    for k in range(1, 13):
        for side in ("left", "right"):
            r = anat.ribs[f"rib_{k}_{side}"]
            n = _unit(r.plane_normal)
            neck = r.at(min(25.0 / r.length, 0.3)) - r.head
            e0 = _unit(neck - np.sum(neck * n) * n)
            e1 = np.cross(n, e0)
            out.append(JointSpec(f"cv_{k}_{side}", r.name, f"T{k}", r.head * scale,
                                 np.stack([e0, e1, n]), "costovertebral"))
    return out


def intervertebral_joints(anat: Anatomy, scale: float = 1e-3) -> list[JointSpec]:
    out = []
    vs = list(anat.vertebrae.values())
    for a, b in zip(vs[:-1], vs[1:]):
        o = 0.5 * (a.bottom + b.top)
        z = _unit(a.axis + b.axis)
        x = np.array([1.0, 0.0, 0.0])
        x = _unit(x - np.sum(x * z) * z)
        y = np.cross(z, x)
        out.append(JointSpec(f"iv_{a.name}_{b.name}", a.name, b.name, o * scale,
                             np.stack([x, y, z]), "intervertebral"))
    return out


def manubriosternal_joint(anat: Anatomy, scale: float = 1e-3) -> JointSpec:
    """The manubriosternal joint at the sternal angle: body_a the manubrium, body_b the sternum's
    body; rows: 0 the hinge axis (left-right, Y), 1 along the sternum's body toward the manubrium,
    2 the plate's normal (anterior)."""
    s = anat.sternum
    y = np.array([0.0, 1.0, 0.0])
    t = _unit(s[0] - s[2])
    t = _unit(t - np.sum(t * y) * y)
    return JointSpec("manubriosternal", "manubrium", "sternum", s[1] * scale,
                     np.stack([y, t, np.cross(y, t)]), "manubriosternal")


def bone_landmark_points(anat: Anatomy) -> dict[str, tuple[str, np.ndarray]]:
    """name -> (body, point mm) for the landmarks carried as extra rigid-body nodes."""
    s = anat.sternum
    out = {"manubrium": ("sternum", 0.5 * (s[0] + s[1])),
           "mid_sternum": ("sternum", 0.5 * (s[1] + s[2])),
           "xiphoid": ("sternum", s[3].copy())}
    for k in range(1, 11):
        for side in ("left", "right"):
            r = anat.ribs[f"rib_{k}_{side}"]
            i = int(np.argmax(np.abs(r.points[:, 1])))
            out[f"rib_{k}_lateral_{side}"] = (r.name, r.points[i].copy())
    return out


def marker_targets(anat: Anatomy, skin_x: np.ndarray) -> dict[str, np.ndarray]:
    """Target points (mm) of markers 1-8 from the skeleton and the skin node cloud (n, 3) mm."""
    s = anat.sternum
    z1 = 0.5 * (s[1, 2] + s[2, 2])
    z2 = 0.5 * (s[2, 2] + s[3, 2])
    l3, l4 = anat.vertebrae["L3"], anat.vertebrae["L4"]
    z4 = 0.5 * (l3.bottom[2] + l4.top[2])
    z3 = 0.5 * (z2 + z4)
    out = {}
    for i, z in zip((1, 2, 3, 4), (z1, z2, z3, z4)):
        band = skin_x[(np.abs(skin_x[:, 2] - z) < 15.0) & (np.abs(skin_x[:, 1]) < 30.0)]
        xa = band[:, 0].max() if len(band) else skin_x[:, 0].max()
        out[f"marker_{i}"] = np.array([xa, 0.0, z])
        band = skin_x[np.abs(skin_x[:, 2] - z) < 20.0]
        xm = 0.5 * (band[:, 0].max() + band[:, 0].min())
        side = band[np.abs(band[:, 0] - xm) < 25.0]
        ym = side[:, 1].max() if len(side) else band[:, 1].max()
        out[f"marker_{i + 4}"] = np.array([xm, ym, z])
    return out
