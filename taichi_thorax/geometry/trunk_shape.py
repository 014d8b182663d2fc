"""The trunk's shape from the skeleton (pure numpy, mm): skin sections, organ sections, the costal margin.

`body_shape` fits the skin sections (super-ellipses, neck base to pelvis) around the ribs,
cartilages, sternum and spine; `organ_sections` the star-shaped lung and viscera sections that
keep clear of every bone and cartilage curve; `margin_polyline` the costal margin that bounds the
abdominal-wall band. `geometry.trunk_cad` lofts these sections into OCC solids.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .anatomy import Anatomy, resample

FAT_MM = 14.0  # skin + subcutaneous fat over the abdominal wall (BMI ~25: 10-25 mm)
# In front of the sternum's midline: half its 12 mm plate, 2 mm skin and 12 mm of subcutaneous fat
# (11.3 +- 5.1 mm over the mesosternum in 2,500 adult chest CTs; Clin Anat 2023, sternal foramina
# study). A 36 mm pad over the most anterior cage point within 30 mm of each section's height
# instead puts 46-54 mm of tissue over the mid-sternum.
PAD_STERNUM_MM = 20.0
PAD_CAGE_MM = 30.0  # over the ribs and cartilages beside the sternum: pectoralis major + fat
N_SECTIONS = 13  # skin sections of the loft, neck base to pelvis (about 44 mm apart)
WALL_MM = 14.0  # abdominal wall muscle band thickness (obliques + transversus + rectus ~ 12-25)
# The diaphragm's dome (organ_sections, "dome"): the viscera rise into the cage as a half-ellipsoid
# over DOME_BASE_SCALE of their top section, DOME_HEIGHT_MM high, flat-topped at DOME_TOP_FRACTION
# of that height (the central tendon). Supine at end-expiration the dome's top lies at about the
# T8-T9 level, above the xiphisternal joint (Gray's Anatomy: the right dome reaches the 5th rib in
# the midclavicular line at expiration; Whitelaw 1987, J Appl Physiol 62:180, CT of the supine
# diaphragm at FRC: a dome over a zone of apposition on the lower cage). With the viscera's top
# 40 mm below the xiphisternal joint, 50 mm puts the top between T8 and T9 (anatomy.VERTEBRAE).
# One dome for both sides: the two hemidomes and the heart's saddle are not modelled.
DOME_HEIGHT_MM = 50.0
DOME_BASE_SCALE = 0.85  # keeps the dome's rim (and its layer) clear of the lower ribs
DOME_TOP_FRACTION = 0.92
# The soft tissue over the dome, between it and the lungs: the diaphragm's muscle layer with its
# pleura and fascia (the muscle itself is 1.6-3.8 mm thick by ultrasound at FRC, e.g. Boon et al.
# 2013, Muscle Nerve 47:884; 10 mm is what the mesh sizes resolve). Its fibres are the diaphragm
# muscle set (model.diaphragm_muscle).
DIAPHRAGM_LAYER_MM = 10.0


@dataclass
class BodyShape:
    """The skin sections of the trunk loft, neck base first. All lengths [mm], study frame."""

    z: np.ndarray  # (m,) f64 section heights Z, descending
    xp: np.ndarray  # (m,) f64 posterior skin X of each section
    xa: np.ndarray  # (m,) f64 anterior skin X of each section
    hw: np.ndarray  # (m,) f64 half width (Y) of each section
    z_top: float  # the neck-base section's Z
    z_bot: float  # the pelvis section's Z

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
                  r_max: np.ndarray, n: int = 24) -> np.ndarray:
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
    r = rs * min(1.0, float((r / rs).min()))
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
    for z in np.linspace(z_apex, z_base, 7):
        band = obst[np.abs(obst[:, 2] - z) < 20.0]
        for side, name in ((1, "lung_left"), (-1, "lung_right")):
            rb = ribs[(np.abs(ribs[:, 2] - z) < 20.0) & (ribs[:, 1] * side > 0)]
            y_out = np.abs(rb[:, 1]).max() if len(rb) else 60.0
            x0, x1 = (rb[:, 0].min(), rb[:, 0].max()) if len(rb) else (-20.0, 40.0)
            xc, yc = 0.5 * (x0 + x1) - 5.0, side * 0.5 * (32.0 + y_out)
            # medial limit: the mediastinum at |Y| = 32 mm
            dy = np.sin(al) * side
            r_max = np.where(dy < -1e-6, (abs(yc) - 32.0) / np.maximum(-dy, 1e-6), 400.0)
            sec = _star_section(band, xc, yc, z, 14.0, np.minimum(r_max, 400.0), n)
            out[name].append(sec)
    # viscera: under the lungs (15 mm diaphragm gap) to the pelvis, inside the wall
    z_vt = z_base - 15.0
    verts = list(anat.vertebrae.values())[::-1]
    for z in np.linspace(z_vt, shape.z_bot + 25.0, 8):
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
    out["dome"], out["dome_layer"] = dome_sections(out["viscera"][0])
    return out


def dome_sections(top: np.ndarray, height: float = DOME_HEIGHT_MM, base_scale: float = DOME_BASE_SCALE,
                  top_fraction: float = DOME_TOP_FRACTION,
                  layer: float = DIAPHRAGM_LAYER_MM) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The dome over the viscera's top section `top` (n, 3) [mm] and the layer over it, as loft
    sections from the viscera's top (the dome is fused with them) up to the flat central tendon:
    the section scaled about its centre by base_scale
    sqrt(1 - (h/height)^2) at height h (a half-ellipsoid). The layer's sections lie `layer` mm
    further out along each ray and `layer` mm higher."""
    c = top.mean(axis=0)
    rel = top[:, :2] - c[:2]
    r = np.linalg.norm(rel, axis=1)
    u = rel / r[:, None]
    hs = height * np.array([0.0, 0.45, 0.75, top_fraction])
    dome, over = [], []
    for k, h in enumerate(hs):
        s = base_scale * np.sqrt(1.0 - (h / height) ** 2)
        for out, dr, dz in ((dome, 0.0, 0.0), (over, layer, layer)):
            rr = s * r + dr
            sec = np.stack([c[0] + rr * u[:, 0], c[1] + rr * u[:, 1], np.full(len(r), c[2] + h + dz)], 1)
            if k == 0 and dz:  # the layer reaches down to the viscera's top around the dome's rim
                out.append(np.concatenate([sec[:, :2], np.full((len(r), 1), c[2])], 1))
            out.append(sec)
    return dome, over


def inside_sections(points: np.ndarray, sections: list[np.ndarray]) -> np.ndarray:
    """(k,) bool: the points [mm] inside the loft of star-shaped `sections` (dome_sections: the
    same rays about one centre, rising Z), with the radius along each ray linear in Z between
    sections (the ruled loft; the smooth one differs by a fraction of a mm)."""
    p = np.asarray(points, float)
    secs = np.asarray(sections, float)
    c = secs[0].mean(axis=0)
    zs = secs[:, 0, 2]
    rad = np.linalg.norm(secs[:, :, :2] - c[:2], axis=2)  # (m, n)
    ang = np.arctan2(secs[0, :, 1] - c[1], secs[0, :, 0] - c[0])
    order = np.argsort(ang)
    a_sorted = ang[order]
    d = p[:, :2] - c[:2]
    th = np.arctan2(d[:, 1], d[:, 0])
    a3 = np.r_[a_sorted - 2 * np.pi, a_sorted, a_sorted + 2 * np.pi]
    r_at = np.stack([np.interp(th, a3, np.tile(rad[j, order], 3)) for j in range(len(zs))], 1)  # (k, m)
    j = np.clip(np.searchsorted(zs, p[:, 2], side="right") - 1, 0, len(zs) - 2)
    t = np.clip((p[:, 2] - zs[j]) / (zs[j + 1] - zs[j]), 0.0, 1.0)
    rows = np.arange(len(p))
    r = (1.0 - t) * r_at[rows, j] + t * r_at[rows, j + 1]
    return (p[:, 2] >= zs[0]) & (p[:, 2] <= zs[-1]) & (np.hypot(d[:, 0], d[:, 1]) <= r)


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
