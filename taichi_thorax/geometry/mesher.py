"""gmsh (OpenCASCADE) meshing of the trunk: one conforming tet mesh with embedded bone curves.

Representation (why)
--------------------
Thin bone solids force tiny tets (24 rib solids of 8 x 12 mm fragmented into the trunk mesh only
at element sizes <= 5 mm). Bones are rigid by default, so every bone is a *curve network embedded
in the soft-tissue volume* (OCC boolean fragments embed lower-dimensional entities automatically):

- ribs: their Holcombe centreline; vertebrae: a short segment on the body axis (60% of the body
  height) plus a segment to the spinous tip; sternum: its midline (manubrium, body, xiphoid) plus
  one transverse segment per costal notch.
- The mesh nodes on those curves follow the bone as a rigid body (`RigidBodySpec.body_nodes`).
  Element size at the bones is `h_bone`, independent of the bone's real thickness.
- Costal cartilage is elastic: the *narrow region of tets around its centreline* (every tet
  with its centroid within CARTILAGE_RADIUS_MM = 7 mm of it, i.e. a ~14 mm tube like the real
  cartilage at every resolution, plus every tet touching the rib-tip or costal-notch node). The
  centreline itself is not embedded (the lower cartilages 8-10 run a few mm from the rib and
  cartilage above, and embedded curves that close give sliver tets); it drives the size field
  (h_cart near it). Its rib end shares the rib tip node (a rib body node), its sternal end the
  costal-notch node (a sternum body node); 8-10 merge into the tube of the cartilage above. So
  rib -> cartilage -> sternum is one chain of shared nodes.
- Element size at the cartilage is `h_cart` (>= 5 mm), which sets the explicit step of the
  cartilage (c_p = sqrt((lambda + 2 mu) / rho) ~ 310 m/s for E 49 MPa, nu 0.4, rho 1100); the
  smallest cartilage altitude is recorded in meta (`cartilage_min_altitude_mm`).

Soft-tissue volumes (lofted OCC solids): the trunk envelope (skin and flesh: 'soft_tissue'), two
lungs ('lung'), the abdominal viscera ('viscera') and the abdominal-wall muscle band
('abdominal_wall'), fragmented into one conforming mesh. The wall band runs from the pelvis up to
just above the costal margin (its top follows the front view of cartilages 7-10 and rib 10); the
soft-tissue tets within TENDON_MM of the margin cartilage and below it are added to the wall (the
'tendon'), so wall tets share nodes with the cartilage tets of ribs 7-10 all along the margin.

gmsh runs single-threaded (General.NumThreads=1) with fixed algorithms, so a resolution always
gives the same arrays.
"""
from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .anatomy import Anatomy, quantize, resample

CARTILAGE_RADIUS_MM = 7.0
LUNG_RULED = True
APEX_H_MM = 6.0  # element size at the lung apex caps [mm] (mesh_trunk)
APEX_GROWTH = 0.5  # its growth with distance from the cap [mm/mm]
TENDON_MM = 16.0

# element sizes [mm] per resolution; mattress cells (X, Y, Z)
RESOLUTIONS = {
    "coarse": dict(h_bulk=60.0, h_lung=50.0, h_bone=20.0, h_cart=6.0, h_wall=18.0, h_skin=26.0,
                   mattress_cells=(3, 12, 16)),
    "default": dict(h_bulk=24.0, h_lung=28.0, h_bone=9.0, h_cart=5.0, h_wall=11.0, h_skin=20.0,
                    mattress_cells=(5, 24, 30)),
    "fine": dict(h_bulk=15.0, h_lung=18.0, h_bone=6.0, h_cart=4.0, h_wall=7.0, h_skin=12.0,
                 mattress_cells=(7, 36, 46)),
}

# --- the trunk shape, from the skeleton (mm) ---------------------------------------------------

FAT_MM = 14.0  # skin + subcutaneous fat over the abdominal wall (BMI ~25: 10-25 mm)
# In front of the sternum's midline: half its 12 mm plate, 2 mm skin and 12 mm of subcutaneous fat
# (11.3 +- 5.1 mm over the mesosternum in 2,500 adult chest CTs; Clin Anat 2023, sternal foramina
# study). Until session 10 the front was 36 mm over the most anterior cage point within 30 mm of
# each section's height, which put 46-54 mm of tissue over the mid-sternum.
PAD_STERNUM_MM = 20.0
PAD_CAGE_MM = 30.0  # over the ribs and cartilages beside the sternum: pectoralis major + fat
N_SECTIONS = 13  # skin sections of the loft, neck base to pelvis (about 44 mm apart)
WALL_MM = 14.0  # abdominal wall muscle band thickness (obliques + transversus + rectus ~ 12-25)


@dataclass
class BodyShape:
    z: np.ndarray  # (m,) section heights
    xp: np.ndarray  # posterior skin X
    xa: np.ndarray  # anterior skin X
    hw: np.ndarray  # half width (Y)
    z_top: float
    z_bot: float
    extra: dict = field(default_factory=dict)

    def section(self, i: int, inset: float = 0.0, n: int = 24) -> np.ndarray:
        """(n, 3) points of super-ellipse section i, inset (mm) inward."""
        xc = 0.5 * (self.xa[i] + self.xp[i])
        a = 0.5 * (self.xa[i] - self.xp[i]) - inset
        b = self.hw[i] - inset
        th = np.linspace(0, 2 * np.pi, n, endpoint=False)
        c, s = np.cos(th), np.sin(th)
        pa = np.where(c >= 0, 2.3, 3.2)  # flatter back
        x = xc + a * np.sign(c) * np.abs(c) ** (2 / pa)
        y = b * np.sign(s) * np.abs(s) ** (2 / 2.6)
        return np.stack([x, y, np.full(n, self.z[i])], axis=1)

    def at(self, z: float) -> tuple[float, float, float]:
        zz = self.z[::-1]
        return (float(np.interp(z, zz, self.xp[::-1])), float(np.interp(z, zz, self.xa[::-1])),
                float(np.interp(z, zz, self.hw[::-1])))


def _smooth(v: np.ndarray, k: int = 1) -> np.ndarray:
    out = v.copy()
    for _ in range(k):
        out[1:-1] = 0.25 * out[:-2] + 0.5 * out[1:-1] + 0.25 * out[2:]
    return out


def _front_x(xc: float, a: float, b: float, y) -> np.ndarray:
    """Anterior skin X [mm] of a section (BodyShape.section, exponent 2.3 in front, 2.6 across) at
    lateral position y: (|x - xc| / a)^2.3 + (|y| / b)^2.6 = 1."""
    u = np.clip(np.abs(np.asarray(y, float)) / b, 0.0, 1.0)
    return xc + a * (1.0 - u**2.6) ** (1 / 2.3)


def cage_pad(y) -> np.ndarray:
    """Tissue [mm] in front of a rib or cartilage point at lateral position y [mm]: PAD_STERNUM_MM
    beside the sternum, growing to PAD_CAGE_MM 60 mm out, where the pectoralis major covers the
    cage (its sternal origin is thin)."""
    u = np.clip(np.abs(np.asarray(y, float)) / 60.0, 0.0, 1.0)
    return PAD_STERNUM_MM + (PAD_CAGE_MM - PAD_STERNUM_MM) * u


def _front_apex(x_post: float, hw: float, x_sternum: float, cage: np.ndarray) -> float:
    """Smallest anterior apex X [mm] of a section whose front keeps PAD_STERNUM_MM in front of the
    sternum's midline (x_sternum, -inf if none at this height) and `cage_pad` in front of every
    rib and cartilage point of `cage` (k, 3) at its own lateral position (bisection)."""
    lo = max(x_sternum + PAD_STERNUM_MM, cage[:, 0].max() + PAD_STERNUM_MM if len(cage) else -np.inf)
    hi = (cage[:, 0].max() if len(cage) else x_sternum) + PAD_CAGE_MM + 200.0

    def ok(xa):
        xc, a = 0.5 * (xa + x_post), 0.5 * (xa - x_post)
        return not len(cage) or bool(np.all(_front_x(xc, a, hw, cage[:, 1]) >= cage[:, 0] + cage_pad(cage[:, 1])))

    if ok(lo):
        return float(lo)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return float(hi)


def body_shape(anat: Anatomy) -> BodyShape:
    """Skin sections fitted around the skeleton: 38 mm lateral; in front PAD_STERNUM_MM over the
    sternum's midline and PAD_CAGE_MM over the ribs and cartilages at their own lateral position
    (chest wall muscles, fat); 22 mm behind the spinous tips and 28 mm behind the ribs; the abdomen
    below the cage has a 160 mm half-width and reaches 165 mm anterior."""
    ribs = anat.cage_points()
    cart = np.concatenate([c.points for c in anat.cartilages.values()])
    ster = anat.sternum_polyline(40)
    front = np.concatenate([ribs, cart, ster])
    spin = np.array([v.spinous_tip for v in anat.vertebrae.values()])
    vc = np.array([v.centre for v in anat.vertebrae.values()])
    z_top = float(ribs[:, 2].max() + 30.0)
    z_bot = float(vc[:, 2].min() - 55.0)
    zs = np.linspace(z_top, z_bot, N_SECTIONS)
    xp, xa, hw = [], [], []
    z_cage_low = float(ribs[:, 2].min())
    half = 0.5 * abs(zs[1] - zs[0])  # the loft runs between sections: each covers its half-spacing
    cage_pts = np.concatenate([ribs, cart])
    for z in zs:
        band = front[np.abs(front[:, 2] - z) < 30.0]
        sp = float(np.interp(z, spin[::-1, 2], spin[::-1, 0]))
        x_post = sp - 22.0
        if len(band):
            x_post = min(x_post, band[:, 0].min() - 28.0)
        hw_cage = np.abs(band[:, 1]).max() + 38.0 if len(band) else -np.inf
        # abdomen: depth grows toward the umbilicus, width ~150 mm half
        near = ster[np.abs(ster[:, 2] - z) <= half]
        if not len(near):
            near = ster[np.abs(ster[:, 2] - z) < 30.0]
        cage = cage_pts[np.abs(cage_pts[:, 2] - z) < 30.0]
        xa_cage = (_front_apex(x_post, hw_cage, near[:, 0].max() if len(near) else -np.inf, cage)
                   if len(near) or len(cage) else -np.inf)
        t = np.clip((z_cage_low - z) / 60.0 + 0.5, 0.0, 1.0)  # 0 in the cage, 1 below it
        xa_abd = 165.0
        hw_abd = 160.0
        xa.append(max(xa_cage, (1 - t) * xa_cage + t * xa_abd) if len(band) else xa_abd)
        hw.append(max(hw_cage, (1 - t) * hw_cage + t * hw_abd) if len(band) else hw_abd)
        xp.append(x_post)
    xa = np.array(xa)
    hw = np.array(hw)
    xp = np.array(xp)
    # the top of the trunk (neck base) narrows a little; the pelvis keeps the waist width
    xa[0] = xa[1] - 20.0
    xp[0] = xp[1] + 8.0
    hw[0] = hw[1] - 30.0
    return BodyShape(zs, np.minimum(_smooth(xp, 2), xp), np.maximum(_smooth(xa, 2), xa),
                     np.maximum(_smooth(hw, 1), hw), z_top, z_bot)


def _star_section(obst: np.ndarray, xc: float, yc: float, z: float, margin: float,
                  r_max: np.ndarray, n: int = 24, scale: float = 1.0) -> np.ndarray:
    """(n, 3) star-shaped section around (xc, yc) that keeps `margin` mm from every obstacle point
    (XY distance) and stays inside r_max (n,) along each ray; smoothed."""
    al = np.linspace(0, 2 * np.pi, n, endpoint=False)
    dirs = np.stack([np.cos(al), np.sin(al)], 1)
    r = np.array(r_max, float)
    if len(obst):
        rel = obst[:, :2] - [xc, yc]
        for i, d in enumerate(dirs):
            along = rel @ d
            perp = np.abs(rel @ np.array([-d[1], d[0]]))
            # a point blocks the ray where the ray passes within `margin` of it
            blk = (along > 0) & (perp < margin)
            if blk.any():
                r[i] = min(r[i], float((along[blk] - np.sqrt(margin**2 - perp[blk] ** 2)).min()))
    r = np.maximum(r, 6.0)
    # smooth: keep 3 harmonics, then shrink uniformly so the smooth curve stays inside
    fr = np.fft.rfft(r)
    fr[4:] = 0.0
    rs = np.fft.irfft(fr, n)
    rs = np.maximum(rs, 1e-3)
    r = rs * min(1.0, float((r / rs).min())) * scale
    return np.stack([xc + r * dirs[:, 0], yc + r * dirs[:, 1], np.full(n, z)], 1)


def obstacle_points(anat: Anatomy) -> np.ndarray:
    """(k, 3) [mm] points of every bone and cartilage curve (ribs, cartilages, sternum, vertebrae)."""
    obst = [anat.cage_points()] + [resample(c.points, 80) for c in anat.cartilages.values()]
    obst += [anat.sternum_polyline(60)]
    for v in anat.vertebrae.values():
        obst.append(np.linspace(v.bottom, v.top, 8))
        obst.append(np.linspace(v.centre, v.spinous_tip, 12))
        obst.append(v.centre + np.array([[0, 0.5 * v.diameter, 0], [0, -0.5 * v.diameter, 0]]))
    return np.concatenate(obst)


def organ_sections(anat: Anatomy, shape: BodyShape) -> dict[str, list[np.ndarray]]:
    """Lung (left/right) and viscera sections that keep 14 mm from every bone and cartilage
    curve in a +-20 mm slab around their height (star-shaped sections around a centre)."""
    obst = obstacle_points(anat)
    ribs = anat.cage_points()
    out: dict[str, list[np.ndarray]] = {"lung_left": [], "lung_right": [], "viscera": []}
    n = 24
    al = np.linspace(0, 2 * np.pi, n, endpoint=False)
    z_apex = float(anat.ribs["rib_1_left"].head[2] - 46.0)
    z_base = float(anat.sternum[2, 2] - 25.0)
    for i, z in enumerate(np.linspace(z_apex, z_base, 7)):
        band = obst[np.abs(obst[:, 2] - z) < 20.0]
        for side, name in ((1, "lung_left"), (-1, "lung_right")):
            rb = ribs[(np.abs(ribs[:, 2] - z) < 20.0) & (ribs[:, 1] * side > 0)]
            y_out = np.abs(rb[:, 1]).max() if len(rb) else 60.0
            x0, x1 = (rb[:, 0].min(), rb[:, 0].max()) if len(rb) else (-20.0, 40.0)
            xc, yc = 0.5 * (x0 + x1) - 5.0, side * 0.5 * (32.0 + y_out)
            # medial limit: the mediastinum at |Y| = 32 mm
            dy = np.sin(al) * side
            r_max = np.where(dy < -1e-6, (abs(yc) - 32.0) / np.maximum(-dy, 1e-6), 400.0)
            sec = _star_section(band, xc, yc, z, 14.0, np.minimum(r_max, 400.0), n,
                                scale=1.0)
            out[name].append(sec)
    # viscera: under the lungs (15 mm diaphragm gap) to the pelvis, inside the wall
    z_vt = z_base - 15.0
    verts = list(anat.vertebrae.values())[::-1]
    for i, z in enumerate(np.linspace(z_vt, shape.z_bot + 25.0, 8)):
        xp, xa, hw = shape.at(z)
        band = obst[np.abs(obst[:, 2] - z) < 20.0]
        spine_x = float(np.interp(z, [v.centre[2] for v in verts], [v.centre[0] for v in verts]))
        x0 = spine_x + 26.0
        x1 = xa - FAT_MM - WALL_MM - 10.0
        xc = 0.5 * (x0 + x1) + 5.0
        # limit by the wall's inner surface (an ellipse of the skin section inset by fat + wall)
        # (the back muscles take ~56 mm behind, the wall + fat 38 mm in front and at the sides)
        ai = 0.5 * (xa - xp) - 47.0
        bi = hw - FAT_MM - WALL_MM - 10.0
        xs = 0.5 * (xa + xp) + 9.0
        r_max = np.empty(n)
        for j, a_ in enumerate(al):
            d = np.array([np.cos(a_), np.sin(a_)])
            # solve ((xc + t dx - xs)/ai)^2 + (t dy / bi)^2 = 1 for t > 0
            A = (d[0] / ai) ** 2 + (d[1] / bi) ** 2
            B = 2 * (xc - xs) * d[0] / ai**2
            C = ((xc - xs) / ai) ** 2 - 1
            r_max[j] = (-B + np.sqrt(max(B * B - 4 * A * C, 0.0))) / (2 * A)
        sec = _star_section(band, xc, 0.0, z, 14.0, r_max, n)
        out["viscera"].append(sec)
    return out


def margin_polyline(anat: Anatomy, side: int) -> np.ndarray:
    """The costal margin (mm): cartilage 7 from its sternal end out to the join of 8, then the
    lower cartilages to rib 10's tip and the last 25% of rib 10."""
    s = "left" if side > 0 else "right"
    c7 = anat.cartilages[f"cartilage_7_{s}"].points[::-1]
    pts = []
    # cartilage 7 from sternum to where 8 joins
    j8 = anat.cartilages[f"cartilage_8_{s}"].points[-1]
    i8 = int(np.argmin(np.linalg.norm(c7 - j8, axis=1)))
    pts.append(c7[: i8 + 1])
    for k in (8, 9):
        ck = anat.cartilages[f"cartilage_{k}_{s}"].points[::-1]
        jn = anat.cartilages[f"cartilage_{k + 1}_{s}"].points[-1]
        ik = int(np.argmin(np.linalg.norm(ck - jn, axis=1)))
        pts.append(ck[: ik + 1])
    pts.append(anat.cartilages[f"cartilage_10_{s}"].points[::-1])
    r10 = anat.ribs[f"rib_10_{s}"]
    pts.append(r10.at(np.linspace(1.0, 0.75, 10)))
    return np.concatenate(pts)


# --- gmsh ---------------------------------------------------------------------------------------

@dataclass
class RawMesh:
    node_x: np.ndarray  # (n, 3) mm
    tet_nodes: np.ndarray  # (m, 4)
    tet_group: np.ndarray  # (m,) 0 soft, 1 lung, 2 viscera, 3 wall
    curve_nodes: dict[str, np.ndarray]  # curve group name -> node indices
    point_nodes: dict[str, int]  # embedded named point -> node index
    stats: dict
    mesh_options: dict = field(default_factory=dict)  # the MESH_ATTEMPTS entry that meshed


# OpenCASCADE's booleans and gmsh's surface meshing of these lofts are sensitive to the last bits
# of their input: rounding the anatomy to one grid or another (2^-6 ... 2^-30 mm) makes the wall
# band's intersection with its prism come out right (1.48 L) or wrong (8.9-16 L, the band filled
# in), and the tet mesher accept or reject the surface mesh ("overlapping facets", two surface
# triangles folded onto each other where fragments meet at a grazing angle). So each try is
# checked (the volumes of every boolean, then the mesher), and a failed one is repeated with the
# whole CAD shifted by a fraction of a micrometre, which gives OCC and gmsh other bits for the
# same geometry; the mesh is shifted back. The input is bit-identical on every CPU
# (anatomy.quantize), so every machine takes the same path to the same mesh; the try used goes
# into the mesh meta ('mesh_options').
# The ladder starts at k = 1: the unshifted CAD (k = 0) fails the viscera fragment's volume check,
# while k = 1 meshes coarse, default and both musculoskeletal-only coarse meshes at the first try.
MESH_ATTEMPTS = tuple({"cad_shift_mm": (0.7e-3 * k, 0.3e-3 * k, 0.5e-3 * k)} for k in range(1, 11))


class _ShiftedOcc:
    """gmsh.model.occ with every new point shifted by `shift` [mm] and put on a fine grid."""

    def __init__(self, occ, shift):
        self._occ, self.shift = occ, np.asarray(shift, float)

    def __getattr__(self, name):
        return getattr(self._occ, name)

    def addPoint(self, x, y, z):
        q = quantize(np.array([x, y, z], float) + self.shift, 2.0**-24)
        return self._occ.addPoint(*map(float, q))


class _AttemptFailed(Exception):
    """One MESH_ATTEMPTS entry failed: gmsh's message and the surfaces it names, with their parts."""


def _check_volume(what: str, got: float, want: float, rel: float = 1e-2) -> None:
    """_AttemptFailed unless an OCC boolean's volume `got` [mm^3] is `want` to `rel` (OCC integrates
    the volumes of B-spline solids to about 1e-3; a failed boolean is off by a factor)."""
    if not abs(got - want) <= rel * abs(want):
        raise _AttemptFailed(f"OCC {what}: volume {got * 1e-6:.4f} L, expected {want * 1e-6:.4f} L")


def _generate(gmsh, vkind: dict[int, int]) -> None:
    """Mesh in 3D; _AttemptFailed (gmsh's message and the parts of the surfaces it names) when the
    tet mesher rejects the surface mesh."""
    try:
        gmsh.model.mesh.generate(3)
    except Exception as e:  # gmsh raises a bare Exception carrying its last error
        where = []
        for t in sorted({int(t) for t in re.findall(r"surface (\d+)", str(e))}):
            up, _ = gmsh.model.getAdjacencies(2, t)
            parts = sorted({GROUPS[vkind[int(v)]] for v in up if int(v) in vkind})
            where.append(f"surface {t} ({' / '.join(parts)})")
        raise _AttemptFailed(f"{e} [{', '.join(where) or 'no surface named'}]") from None


GROUPS = ("soft_tissue", "lung", "viscera", "abdominal_wall")


def _add_point(occ, p) -> int:
    """An OCC point at `p` [mm] snapped to the anatomy grid (anatomy.quantize), so that the CAD
    input is bit-identical on every CPU whatever numpy's SIMD paths computed in its last bits
    (and shifted by the try's offset when `occ` is a _ShiftedOcc)."""
    return occ.addPoint(*map(float, quantize(np.asarray(p, float))))


def _spline(occ, pts: np.ndarray, first: int | None = None, last: int | None = None) -> tuple[int, int, int]:
    tags = []
    for i, p in enumerate(pts):
        if i == 0 and first is not None:
            tags.append(first)
        elif i == len(pts) - 1 and last is not None:
            tags.append(last)
        else:
            tags.append(_add_point(occ, p))
    return occ.addSpline(tags), tags[0], tags[-1]


def _closed_wire(occ, pts: np.ndarray) -> int:
    tags = [_add_point(occ, p) for p in pts]
    c = occ.addSpline(tags + [tags[0]])
    return occ.addWire([c])


def _build_volumes(occ, anat: Anatomy, shape: BodyShape, organs: dict):
    """OCC volumes: envelope, lungs, viscera, abdominal-wall band. Returns (dimtags, kinds)."""
    # volumes
    env = occ.addThruSections([_closed_wire(occ, shape.section(i, 0.0)) for i in range(len(shape.z))])
    # the lungs are ruled between their sections: a smooth loft from the small apex section to
    # the much wider one below it rises above the apex cap as a lip, and the surface triangles of
    # cap and lip fold onto each other (gmsh: overlapping facets)
    lungs = [occ.addThruSections([_closed_wire(occ, s) for s in organs[nm]], makeRuled=LUNG_RULED)
             for nm in ("lung_left", "lung_right")]
    visc = occ.addThruSections([_closed_wire(occ, s) for s in organs["viscera"]], makeRuled=LUNG_RULED)
    # wall band: (envelope inset FAT) - (inset FAT+WALL), anterior-lateral, below the margin
    z_wall_top = float(anat.sternum[2, 2]) + 20.0
    iw = [i for i in range(len(shape.z)) if shape.z[i] <= z_wall_top or i == len(shape.z) - 1]
    iw = [max(iw[0] - 1, 0)] + iw
    w_out = occ.addThruSections([_closed_wire(occ, shape.section(i, FAT_MM)) for i in iw])
    w_in = occ.addThruSections([_closed_wire(occ, shape.section(i, FAT_MM + WALL_MM)) for i in iw])
    m_out, m_in = occ.getMass(*w_out[0]), occ.getMass(*w_in[0])
    band, _ = occ.cut(w_out, w_in)
    m_band = sum(occ.getMass(*d) for d in band)
    _check_volume("wall band (outer loft - inner loft)", m_band, m_out - m_in)
    # prism in front view: below the margin (+8 mm), above the pelvis cut (+12 mm)
    ml = margin_polyline(anat, 1)
    yz = ml[:, 1:]
    yz = yz[np.argsort(yz[:, 0])]
    ys = np.linspace(20.0, float(yz[:, 0].max()), 12)
    zs = np.interp(ys, yz[:, 0], yz[:, 1]) + 8.0
    # beside the midline the band starts below the xiphoid's tip: with the thin presternal pad
    # (PAD_STERNUM_MM) the xiphoid lies in the band's depth, and a bone curve that grazes the band's
    # surfaces makes an unmeshable PLC (the margin's tendon region still joins wall and cartilage)
    z_xiphoid = float(anat.sternum[3, 2]) - 6.0
    zs = np.where(ys < 40.0, np.minimum(zs, z_xiphoid), zs)
    left = [(float(y), float(z)) for y, z in zip(ys, zs)]
    zb, zl = shape.z_bot + 12.0, left[-1][1]
    prof = [(-260.0, zb), (260.0, zb), (260.0, zl)] + left[::-1] + [(0.0, left[0][1])]
    prof += [(-y, z) for (y, z) in left] + [(-260.0, zl)]
    # keep the part anterior of 45 mm behind the mid-depth (the lateral wall wraps partly). At
    # 40 mm the prism's back plane grazed the back of the lowest viscera sections (7-10 mm in
    # front of it, less between sections), and the fragments left zero-thickness slivers there.
    xcut = float(np.interp(-380.0, shape.z[::-1], (0.5 * (shape.xa + shape.xp))[::-1])) - 40.0
    pts = [_add_point(occ, (xcut, y, z)) for (y, z) in _dedup(prof)]
    lines = [occ.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
    face = occ.addPlaneSurface([occ.addCurveLoop(lines)])
    prism = occ.extrude([(2, face)], float(quantize(shape.xa.max() + 60.0 - xcut)), 0, 0)
    pvol = [d for d in prism if d[0] == 3]
    rest, _ = occ.cut(band, pvol, removeObject=False, removeTool=False)
    wall, _ = occ.intersect(band, pvol)
    m_wall = sum(occ.getMass(*d) for d in wall)
    _check_volume("wall (band & prism) + (band - prism)", m_wall + sum(occ.getMass(*d) for d in rest), m_band)
    occ.remove(rest, recursive=True)
    return env + lungs[0] + lungs[1] + visc + wall, [0, 1, 1, 2] + [3] * len(wall)


def mesh_trunk(anat: Anatomy, resolution: str, soft_tissue: bool = True, _curve_filter=None) -> RawMesh:
    """Build the OCC model, mesh it, return the raw arrays (mm). Each MESH_ATTEMPTS entry is tried
    in turn on a freshly built model (gmsh does not mesh again after a failed 3D pass); MeshError
    when none works."""
    import gmsh

    from .mesh import MeshError

    failures = []
    for i, opts in enumerate(MESH_ATTEMPTS):
        t0 = time.perf_counter()
        try:
            raw = _mesh_trunk_once(gmsh, anat, resolution, _curve_filter, i)
            raw.mesh_options["failed_attempts"] = failures
            return raw
        except _AttemptFailed as e:
            failures.append(f"attempt {i} {opts} ({time.perf_counter() - t0:.0f} s): {e}")
            gmsh.finalize()  # a failed 3D pass leaves gmsh unable to mesh again until restarted
    raise MeshError(
        f"gmsh {gmsh.__version__} could not mesh the {resolution} trunk with any of its "
        f"{len(MESH_ATTEMPTS)} settings:\n  " + "\n  ".join(failures) +
        "\nTry another resolution, or THORAX_GMSH_VERBOSE=1 for gmsh's log, and report it with "
        "`thorax --version`.")


def _mesh_trunk_once(gmsh, anat: Anatomy, resolution: str, _curve_filter, attempt: int) -> RawMesh:
    """One try of mesh_trunk with the gmsh options MESH_ATTEMPTS[attempt]."""

    par = RESOLUTIONS[resolution]
    shape = body_shape(anat)
    organs = organ_sections(anat, shape)
    shift = np.array(MESH_ATTEMPTS[attempt]["cad_shift_mm"])
    t0 = time.perf_counter()
    if not gmsh.isInitialized():
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    verbose = int(os.environ.get("THORAX_GMSH_VERBOSE", "0"))
    gmsh.option.setNumber("General.Terminal", 1 if verbose else 0)
    gmsh.option.setNumber("General.NumThreads", 1)
    gmsh.option.setNumber("General.Verbosity", verbose or 1)
    gmsh.clear()
    gmsh.model.add("trunk")
    occ = _ShiftedOcc(gmsh.model.occ, shift)
    try:
        vols, vol_kind = _build_volumes(occ, anat, shape, organs)
        t_vol = time.perf_counter()
        # curves
        curves: list[tuple[str, int]] = []
        ptag: dict[str, int] = {}
        for name, r in anat.ribs.items():
            pts_ = resample(r.points, 22)
            c, a, b = _spline(occ, pts_)
            ptag[name + "/head"], ptag[name + "/tip"] = a, b
            curves.append((name, c))
        # sternum midline with vertices at the notch levels
        sp = anat.sternum
        key = [(0.0, "jug")]
        notch_mid = {}
        segl = np.linalg.norm(np.diff(sp, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(segl)])

        def project(p):
            best = None
            for i in range(3):
                d = sp[i + 1] - sp[i]
                t = np.clip(np.dot(p - sp[i], d) / d.dot(d), 0, 1)
                q = sp[i] + t * d
                dist = np.linalg.norm((p - q)[[0, 2]])
                if best is None or dist < best[0]:
                    best = (dist, cum[i] + t * segl[i], q)
            return best[1], best[2]
        for nm, p in anat.notches.items():
            if nm.endswith("_left"):
                s_, q = project(p)
                notch_mid[nm.rsplit("_", 1)[0]] = (s_, q)
        mids = sorted(notch_mid.items(), key=lambda kv: kv[1][0])
        stations = [(0.0, sp[0])] + [(cum[1], sp[1]), (cum[2], sp[2]), (cum[3], sp[3])]
        stations += [(s_, q) for _, (s_, q) in mids]
        stations.sort(key=lambda t: t[0])
        merged = []
        for s_, q in stations:
            if merged and abs(s_ - merged[-1][0]) < 3.0:
                continue
            merged.append((s_, q))
        st_pts = [_add_point(occ, q) for _, q in merged]
        for i in range(len(st_pts) - 1):
            curves.append(("sternum", occ.addLine(st_pts[i], st_pts[i + 1])))
        ptag["sternum/jug"] = st_pts[0]
        # notch points + transverse segments
        for nm, p in anat.notches.items():
            s_, q = project(p)
            i = int(np.argmin([abs(s_ - m[0]) for m in merged]))
            pn = _add_point(occ, p)
            ptag[nm + "/notch"] = pn
            curves.append(("sternum", occ.addLine(st_pts[i], pn)))
        # cartilages: split the upper cartilage where the lower one joins
        for side in ("left", "right"):
            joins = {}
            for k in (8, 9, 10):
                c = anat.cartilages[f"cartilage_{k}_{side}"]
                up = anat.cartilages[c.joins]
                j = int(np.argmin(np.linalg.norm(up.points - c.points[-1], axis=1)))
                joins.setdefault(c.joins, []).append((j, f"cartilage_{k}_{side}"))
            for k in range(1, 11):
                nm = f"cartilage_{k}_{side}"
                c = anat.cartilages[nm]
                first = ptag[f"rib_{k}_{side}/tip"]
                last = ptag.get(nm + "/end")
                if c.joins == "sternum":
                    last = ptag[nm + "/notch"]
                pieces = sorted(joins.get(nm, []))
                cuts = [0] + [j for j, _ in pieces] + [len(c.points) - 1]
                start = first
                for ci in range(len(cuts) - 1):
                    seg = c.points[cuts[ci]: cuts[ci + 1] + 1]
                    if ci < len(pieces):
                        jp = _add_point(occ, seg[-1])
                        ptag[pieces[ci][1] + "/end"] = jp
                        end = jp
                    else:
                        end = last
                    seg = resample(seg, max(4, int(np.ceil(len(seg) / 5))))
                    cc, _, _ = _spline(occ, seg, start, end)
                    curves.append((nm, cc))
                    start = end
        # the lower cartilages (8-10) were split above only once their upper one was built;
        # build order 1..10 guarantees the join point exists before cartilage k uses it as 'end'
        for nm, v in anat.vertebrae.items():
            a = _add_point(occ, v.centre - 0.3 * v.height * v.axis)
            b = _add_point(occ, v.centre + 0.3 * v.height * v.axis)
            cpt = _add_point(occ, v.centre)
            sp_ = _add_point(occ, v.spinous_tip)
            curves.append((nm, occ.addLine(a, cpt)))
            curves.append((nm, occ.addLine(cpt, b)))
            curves.append((nm, occ.addLine(cpt, sp_)))
        occ.synchronize()
        t_cur = time.perf_counter()
        # fragment the volumes among themselves, then embed the bone/cartilage curves in the
        # soft-tissue volume (much faster than fragmenting ~250 curves with lofted surfaces);
        # every curve is checked to lie inside it.
        m_in = [occ.getMass(*d) for d in vols]
        out, omap = occ.fragment(vols[:1], vols[1:])
        occ.synchronize()
        for i, kind in enumerate(vol_kind):
            _check_volume(f"fragment of the {GROUPS[kind]} volume",
                          sum(occ.getMass(d, t) for d, t in omap[i] if d == 3), m_in[i])
        vkind: dict[int, int] = {}
        for i, kind in enumerate(vol_kind):
            for d, t in omap[i]:
                if d == 3 and (t not in vkind or kind > vkind[t]):
                    vkind[t] = kind
        soft = [t for t, k in vkind.items() if k == 0]
        curve_out: dict[str, list[int]] = {}
        if _curve_filter is not None:  # debugging aid
            curves = [(n, c) for n, c in curves if _curve_filter(n)]
        for name, c in curves:
            curve_out.setdefault(name, []).append(c)
        t_fv = time.perf_counter()
        if len(soft) != 1:
            raise RuntimeError(f"the soft tissue is not one volume: {soft}")
        # cartilage centrelines are NOT embedded: the lower cartilages (8-10) run close to the
        # rib and cartilage above (the costal margin is nearly a line), and embedded curves a few
        # mm apart give sliver tets. They only drive the size field; the cartilage tube is
        # tagged on the mesh by distance (generate.py).
        host = {soft[0]: [c for n, c in curves if not n.startswith("cartilage")]}
        for t, cs in host.items():
            gmsh.model.mesh.embed(1, cs, 3, t)
        t_frag = time.perf_counter()
        # size fields
        f = gmsh.model.mesh.field
        bone_c = [t for n, ts in curve_out.items() if not n.startswith("cartilage") for t in ts]
        cart_c = [t for n, ts in curve_out.items() if n.startswith("cartilage") for t in ts]
        fb = f.add("Distance"); f.setNumbers(fb, "CurvesList", bone_c); f.setNumber(fb, "Sampling", 60)
        tb = f.add("Threshold"); f.setNumber(tb, "InField", fb)
        f.setNumber(tb, "SizeMin", par["h_bone"]); f.setNumber(tb, "SizeMax", par["h_bulk"])
        f.setNumber(tb, "DistMin", 0.3 * par["h_bone"]); f.setNumber(tb, "DistMax", 2.5 * par["h_bulk"])
        fc = f.add("Distance"); f.setNumbers(fc, "CurvesList", cart_c); f.setNumber(fc, "Sampling", 60)
        tc = f.add("Threshold"); f.setNumber(tc, "InField", fc)
        f.setNumber(tc, "SizeMin", par["h_cart"]); f.setNumber(tc, "SizeMax", par["h_bulk"])
        f.setNumber(tc, "DistMin", CARTILAGE_RADIUS_MM); f.setNumber(tc, "DistMax", 2.0 * par["h_bulk"])
        wall_v = [t for t, k in vkind.items() if k == 3]
        lung_v = [t for t, k in vkind.items() if k == 1]
        fields = [tb, tc]
        # lung apices: the first lung section is a small cap (about 12 mm across) on a strongly
        # curved loft; with h_lung (up to 50 mm) on the loft next to it the surface triangles fold
        # over the cap (gmsh: overlapping facets). Grade the size from h_apex at the cap.
        for sec in ((organs["lung_left"][0], organs["lung_right"][0]) if APEX_H_MM else ()):
            c = quantize(sec.mean(axis=0) + shift)
            r = float(np.linalg.norm(sec - c, axis=1).max())
            fa = f.add("MathEval")
            f.setString(fa, "F", f"max({APEX_H_MM}, {APEX_H_MM} + {APEX_GROWTH} * "
                                 f"(sqrt((x{-c[0]:+.6f})^2 + (y{-c[1]:+.6f})^2 + (z{-c[2]:+.6f})^2) - {r:.6f}))")
            fields.append(fa)
        if wall_v:
            cw = f.add("MathEval"); f.setString(cw, "F", str(par["h_wall"]))
            rw = f.add("Restrict"); f.setNumber(rw, "InField", cw)
            f.setNumbers(rw, "VolumesList", wall_v)
            wb = gmsh.model.getBoundary([(3, t) for t in wall_v], combined=False, oriented=False)
            f.setNumbers(rw, "SurfacesList", sorted({abs(t) for _, t in wb}))
            fields.append(rw)
        if lung_v:
            cl = f.add("MathEval"); f.setString(cl, "F", str(par["h_lung"]))
            rl = f.add("Restrict"); f.setNumber(rl, "InField", cl)
            f.setNumbers(rl, "VolumesList", lung_v)
        # skin: the envelope's outer surfaces (h_skin), so that the thin fat layer over the
        # abdominal wall is resolved
        allv = [(3, t) for t in vkind]
        skin_s = sorted({abs(t) for _, t in gmsh.model.getBoundary(allv, combined=True, oriented=False)})
        cs = f.add("MathEval"); f.setString(cs, "F", str(par["h_skin"]))
        rs_ = f.add("Restrict"); f.setNumber(rs_, "InField", cs)
        f.setNumbers(rs_, "SurfacesList", skin_s)
        fields.append(rs_)
        cb = f.add("MathEval"); f.setString(cb, "F", str(par["h_bulk"]))
        fields.append(cb)
        fm = f.add("Min"); f.setNumbers(fm, "FieldsList", fields)
        f.setAsBackgroundMesh(fm)
        # skin: refine for the markers (front/side) a little
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.MeshSizeMax", par["h_bulk"])
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.5 * par["h_cart"])
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.option.setNumber("Mesh.Algorithm3D", 1)
        gmsh.option.setNumber("Mesh.Optimize", 1)
        gmsh.option.setNumber("Mesh.OptimizeThreshold", 0.3)
        gmsh.option.setNumber("Mesh.RandomSeed", 1)
        t1 = time.perf_counter()
        if os.environ.get("THORAX_GMSH_DEBUG2D"):
            gmsh.model.mesh.generate(2)
            _debug_intersections(gmsh, host)
        _generate(gmsh, vkind)
        t2 = time.perf_counter()
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        xyz = xyz.reshape(-1, 3) - shift
        order = np.argsort(tags)
        tags, xyz = tags[order], xyz[order]
        idx = np.full(int(tags.max()) + 1, -1, np.int64)
        idx[tags] = np.arange(len(tags))
        tets, grp = [], []
        for t, k in sorted(vkind.items()):
            et, _, en = gmsh.model.mesh.getElements(3, t)
            for e, nodes in zip(et, en):
                if e == 4:
                    tt = idx[nodes.reshape(-1, 4)]
                    tets.append(tt)
                    grp.append(np.full(len(tt), k, np.int32))
        tets = np.concatenate(tets)
        grp = np.concatenate(grp)
        # drop nodes in no tet (free model points and the non-embedded cartilage curves)
        used = np.zeros(len(xyz), bool)
        used[tets.ravel()] = True
        new_id = np.full(len(xyz), -1, np.int64)
        new_id[used] = np.arange(used.sum())
        idx = np.where(idx >= 0, new_id[np.maximum(idx, 0)], -1)
        xyz = xyz[used]
        tets = new_id[tets]
        cnodes = {}
        for name, ts in curve_out.items():
            ids = []
            for t in ts:
                nt, _, _ = gmsh.model.mesh.getNodes(1, t, includeBoundary=True)
                ids.append(idx[nt])
            ids = np.unique(np.concatenate(ids)) if ids else np.zeros(0, np.int64)
            cnodes[name] = ids[ids >= 0]
        tree = cKDTree(xyz)
        stats = {"mesh_s": t2 - t1, "cad_s": t1 - t0, "volumes_s": t_vol - t0,
                 "curves_s": t_cur - t_vol, "fragment_s": t_fv - t_cur}
        mesh_options = {"attempt": attempt, **MESH_ATTEMPTS[attempt], "gmsh": gmsh.__version__}
    finally:
        gmsh.clear()
    # positions of named points (from anatomy, exact) -> nearest node
    named = {}
    for nm in ptag:
        base, what = nm.rsplit("/", 1)
        if what == "head":
            p = anat.ribs[base].head
        elif what == "tip":
            p = anat.ribs[base].tip
        elif what == "notch":
            p = anat.notches[base]
        elif what == "end":
            p = anat.cartilages[base].points[-1]
        elif what == "jug":
            p = anat.sternum[0]
        else:
            continue
        d, i = tree.query(p)
        named[nm] = int(i)
    # used nodes only (gmsh may keep geometry points unused): all nodes are in tets or curves
    return RawMesh(xyz, tets.astype(np.int64), grp, cnodes, named, stats, mesh_options)


def _dedup(prof):
    out = []
    for p in prof:
        if out and abs(p[0] - out[-1][0]) < 1e-6 and abs(p[1] - out[-1][1]) < 1e-6:
            continue
        out.append(p)
    if abs(out[0][0] - out[-1][0]) < 1e-6 and abs(out[0][1] - out[-1][1]) < 1e-6:
        out.pop()
    return out


def _debug_intersections(gmsh, host):  # pragma: no cover - debugging aid
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    X = np.zeros((int(tags.max()) + 1, 3))
    X[tags] = xyz.reshape(-1, 3)
    tri = []
    for d, t in gmsh.model.getEntities(2):
        et, _, en = gmsh.model.mesh.getElements(2, t)
        for e, n in zip(et, en):
            if e == 2:
                tri.append(np.c_[n.reshape(-1, 3).astype(np.int64), np.full(len(n) // 3, t)])
    tri = np.concatenate(tri)
    segs = []
    for vol, cs in host.items():
        for c in cs:
            et, _, en = gmsh.model.mesh.getElements(1, c)
            for e, n in zip(et, en):
                if e == 1:
                    segs.append(np.c_[n.reshape(-1, 2).astype(np.int64), np.full(len(n) // 2, c)])
    segs = np.concatenate(segs)
    A, B, C = X[tri[:, 0]], X[tri[:, 1]], X[tri[:, 2]]
    sn = np.unique(tri[:, :3])
    en = np.unique(segs[:, :2])
    d, j = cKDTree(X[sn]).query(X[en])
    o = np.argsort(d)[:8]
    print("CLOSEST embedded-surface node pairs", np.c_[d[o], X[en[o]]])
    # which surface / curve
    for i in o[:4]:
        print("  surf of node", sorted(set(tri[(tri[:, :3] == sn[j[i]]).any(1), 3].tolist())),
              "curve", sorted(set(segs[(segs[:, :2] == en[i]).any(1), 2].tolist())))
    for p0i, p1i, c in segs:
        p0, p1 = X[p0i], X[p1i]
        d = p1 - p0
        e1, e2 = B - A, C - A
        h = np.cross(d, e2)
        a = np.einsum("ij,ij->i", e1, h)
        ok = np.abs(a) > 1e-12
        f = np.zeros_like(a); f[ok] = 1.0 / a[ok]
        s_ = p0 - A
        u = f * np.einsum("ij,ij->i", s_, h)
        q = np.cross(s_, e1)
        v = f * (q @ d)
        t = f * np.einsum("ij,ij->i", e2, q)
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)
        if hit.any():
            print("HIT curve", c, "surface", tri[hit, 3], p0, p1)
