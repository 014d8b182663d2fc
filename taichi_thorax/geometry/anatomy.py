"""Anatomy as pure numpy curves: ribs (Holcombe), spine, sternum and costal cartilage.

Everything here is in millimetres in the study frame (X anterior, Y lateral with +Y the body's
left, Z cranial); `mesher` converts to metres. Sources are in ../shared/spec/STUDY.md §2.

Ribs
----
In its own plane a rib is two logarithmic spirals joined at the peak (Holcombe, Wang & Grotberg
2017): the proximal spiral leaves the head (0, 0) at the angle PIA, passes the peak
(PkX Sx, PkY Sx); the distal spiral continues from the peak with the same tangent and ends at the
tip (Sx, 0). A spiral z(t) = P0 + A (exp((b - i) t) - 1) (complex plane, turning clockwise) is
fixed by its start point, its start tangent, its end point and its shape b; we use b = -Bp for
the proximal and b = +Bd for the distal spiral (the sign convention that reproduces the table's
arc lengths to within 2.5% for all 12 ribs; the other conventions have no solution for some ribs).

In 3D the chord head -> tip points along the generic cage's head-to-tip vector (STUDY.md §2; the
turn lateral of straight anterior and the descent angle are interpolated between the ribs of the
table, the turn angles of ribs 2, 6, 9, 11 are the quoted ones). The rib plane contains the chord
and the horizontal direction perpendicular to it (toward lateral-posterior), so the plane tilt
equals the chord's descent angle; that descent is clamped to 32-39.5 deg for ribs 2-11 (the table
vectors of ribs 8 and 10 descend 41.3 and 40.4 deg, just outside the quoted 32-40 deg tilt).
The Holcombe size is kept (arc lengths match the table); the chord length is Sx.

Rib flare (ribs 8-10): with `flare=True` each of ribs 8, 9, 10 is turned outward about the
vertical axis through its head by FLARE_DEG (4, 6, 8 deg), which moves the lower rib ends and the
costal margin laterally. Arc lengths are unchanged; no other rib moves.

Spine
-----
Vertebral centres T1-L5 along a planar (XZ) curve: the caudal tangent tilts posteriorly by +20 deg
at T2 and turns linearly to -20 deg at T12 (thoracic kyphosis 40 deg, STUDY.md: 30-50, men 42.8),
then back to +10 deg at L5 (lumbar lordosis 30 deg over L1-L5, flattened supine; STUDY.md: 36.8
deg lying, L1-S1). Body heights and discs are typical adult values (VERTEBRA_HEIGHT_MM, DISC_MM).

Sternum and cartilage
---------------------
Manubrium 51 mm, body 102 mm, xiphoid 25 mm (STUDY.md), sternal angle 162 deg (the body turns
18 deg back toward vertical from the manubrium), placed on the midline in front of the rib tips.
Costal cartilages are cubic Hermite curves: ribs 1-7 from the rib tip to the costal notch on the
sternum edge, ribs 8-10 from the rib tip to a point on the cartilage above (the costal margin);
ribs 11-12 float.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# --- Holcombe 2016 adult male coefficients (STUDY.md §2) ---------------------------------------
# rib: (Sx mm, PkX, PkY, PIA deg, Bp, Bd, arc length mm)
HOLCOMBE = {
    1: (71.9, .390, .523, 80.0, -.449, 1.742, 113.0),
    2: (113.4, .321, .628, 110.6, -.341, .713, 213.0),
    3: (144.5, .339, .596, 115.1, -.488, .344, 266.0),
    4: (170.6, .316, .533, 112.8, -.487, -.098, 294.0),
    5: (190.2, .308, .483, 111.3, -.488, -.369, 309.0),
    6: (202.7, .297, .444, 110.4, -.425, -.537, 314.0),
    7: (214.5, .290, .399, 108.0, -.364, -.300, 311.0),
    8: (215.6, .306, .372, 103.1, -.352, -.269, 300.0),
    9: (205.1, .352, .366, 96.4, -.478, -.190, 280.0),
    10: (189.7, .376, .335, 89.9, -.524, -.120, 248.0),
    11: (160.0, .393, .282, 81.2, -.562, .460, 194.0),
    12: (97.2, .378, .179, 60.7, -.907, 1.003, 106.0),
}
# head-to-tip vectors of a generic adult cage, (anterior, superior, lateral) mm (STUDY.md §2)
HEAD_TO_TIP = {1: (49, -44, 39), 3: (117, -88, 48), 6: (155, -136, 78), 8: (133, -152, 111),
               10: (75, -126, 128), 12: (-9, -64, 74)}
# quoted turn of the head-to-tip line lateral of straight anterior [deg]
TURN_QUOTED = {2: 21.0, 6: 27.0, 9: 47.0, 11: 78.0}
TILT_RANGE_DEG = (32.0, 39.5)
FLARE_DEG = {8: 4.0, 9: 6.0, 10: 8.0}
RIB_SECTION_MM = (8.0, 12.0)  # ellipse axes of a rib cross-section (STUDY.md: about 8 x 12)
BONE_DENSITY = 2000.0  # kg/m^3, cortical (STUDY.md)
VERTEBRA_DENSITY = 1200.0  # kg/m^3 effective (mostly cancellous bone + marrow); documented choice

NAMES_T = [f"T{i}" for i in range(1, 13)]
NAMES_L = [f"L{i}" for i in range(1, 6)]
VERTEBRAE = NAMES_T + NAMES_L
VERTEBRA_HEIGHT_MM = dict(zip(VERTEBRAE, [17, 18, 18.5, 19, 19.5, 20, 21, 21.5, 22, 23, 24, 25,
                                          26, 27, 28, 28, 27]))
VERTEBRA_DIAMETER_MM = dict(zip(VERTEBRAE, [26, 27, 28, 29, 30, 31, 32, 33, 35, 37, 39, 41,
                                            43, 45, 47, 48, 48]))
DISC_MM = dict(zip(VERTEBRAE, [3, 3, 3, 3.5, 3.5, 4, 4, 4, 4, 4.5, 5, 7, 9, 10, 10, 11, 11]))
SPINOUS_MM = dict(zip(VERTEBRAE, [45, 45, 45, 45, 45, 45, 45, 45, 42, 40, 38, 36,
                                  38, 40, 40, 38, 35]))

STERNUM_MM = {"manubrium": 51.0, "body": 102.0, "xiphoid": 25.0, "angle_deg": 162.0}
STERNUM_WIDTH_MM = {"manubrium_top": 50.0, "angle": 30.0, "body_bottom": 26.0, "xiphoid_tip": 10.0}
STERNUM_THICK_MM = 12.0
# where cartilage k (8-10) joins cartilage k-1: fraction of its length from the rib end
MARGIN_JOIN = {8: 0.55, 9: 0.5, 10: 0.5}


def _log_spiral(p0: complex, phi0: float, p1: complex, b: float, n: int) -> tuple[np.ndarray, float]:
    """Points of the clockwise log spiral from p0 (tangent angle phi0) to p1 with shape b.

    z(t) = p0 + A (exp((b - i) t) - 1), t in [0, T]; returns (n points, end tangent angle)."""
    s = -1.0
    d = p1 - p0
    th_a = phi0 - np.angle(b + 1j * s)

    def f(t):
        return np.angle((np.exp((b + 1j * s) * t) - 1.0) * np.exp(1j * th_a) / d)

    ts = np.linspace(1e-4, 2 * np.pi, 4000)
    fv = f(ts)
    idx = np.flatnonzero((np.sign(fv[:-1]) != np.sign(fv[1:])) & (np.abs(fv[:-1] - fv[1:]) < 1.0))
    if not len(idx):
        raise ValueError(f"no log spiral from {p0} at {np.degrees(phi0):.1f} deg to {p1} with b={b}")
    t0, t1 = ts[idx[0]], ts[idx[0] + 1]
    for _ in range(80):
        tm = 0.5 * (t0 + t1)
        if np.sign(f(tm)) == np.sign(f(t0)):
            t0 = tm
        else:
            t1 = tm
    tt = 0.5 * (t0 + t1)
    a = abs(d) / abs(np.exp((b + 1j * s) * tt) - 1.0) * np.exp(1j * th_a)
    t = np.linspace(0.0, tt, n)
    z = p0 + a * (np.exp((b + 1j * s) * t) - 1.0)
    z[-1] = p1
    return z, th_a + np.angle(b + 1j * s) + s * tt


def rib_curve_2d(k: int, n: int = 241) -> np.ndarray:
    """(n, 2) mm in-plane Holcombe curve of rib k: head (0, 0), peak, tip (Sx, 0)."""
    sx, pkx, pky, pia, bp, bd, _ = HOLCOMBE[k]
    pk = complex(pkx * sx, pky * sx)
    n1 = max(3, int(round(n * pkx)))
    z1, phik = _log_spiral(0j, np.radians(pia), pk, -bp, n1)
    z2, _ = _log_spiral(pk, phik, complex(sx, 0.0), bd, n - n1 + 1)
    z = np.concatenate([z1, z2[1:]])
    return np.stack([z.real, z.imag], axis=1)


def arc_length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def resample(p: np.ndarray, n: int) -> np.ndarray:
    """n points equally spaced in arc length along polyline p."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, p[:, i]) for i in range(p.shape[1])], axis=1)


def _interp_table(k: int, table: dict[int, float]) -> float:
    ks = sorted(table)
    return float(np.interp(k, ks, [table[i] for i in ks]))


def chord_angles(k: int) -> tuple[float, float]:
    """(turn lateral of anterior, descent below horizontal) of rib k's head-to-tip line [deg]."""
    turn, desc = {}, {}
    for i, (a, s, l) in HEAD_TO_TIP.items():
        turn[i] = np.degrees(np.arctan2(l, a))
        desc[i] = np.degrees(np.arctan2(-s, np.hypot(a, l)))
    turn.update(TURN_QUOTED)
    t, d = _interp_table(k, turn), _interp_table(k, desc)
    if 2 <= k <= 11:
        d = float(np.clip(d, *TILT_RANGE_DEG))
    return t, d


GRID_MM = 2.0**-10  # ~1 um: the anatomy's coordinates are multiples of it (quantize)


def quantize(a, grid: float = GRID_MM):
    """`a` rounded to multiples of `grid` (a power of two, so the result is exact).

    numpy picks its SIMD code for sin, cos, exp, power and the reductions by CPU (AVX-512 on one
    machine, AVX2 on another), and those paths differ in the last bits (up to 6e-14 mm here).
    gmsh turns such differences into a different mesh, or into a failed one. Rounding to a grid
    some 1e10 times coarser than that noise makes the geometry bit-identical everywhere, except
    for a value that falls within 1e-13 mm of a grid boundary (about 1e-10 per coordinate)."""
    return np.round(np.asarray(a, float) / grid) * grid


def _rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Rib:
    k: int
    side: int  # +1 left, -1 right
    points: np.ndarray  # (n, 3) mm head -> tip centreline
    plane_normal: np.ndarray  # (3,) unit, upward (+Z component)
    chord: np.ndarray  # (3,) unit head -> tip
    @property
    def name(self) -> str:
        return f"rib_{self.k}_{'left' if self.side > 0 else 'right'}"
    @property
    def head(self) -> np.ndarray:
        return self.points[0]
    @property
    def tip(self) -> np.ndarray:
        return self.points[-1]
    @property
    def length(self) -> float:
        return float(self._cs()[-1])
    def _cs(self) -> np.ndarray:
        c = self.__dict__.get("_cs_cache")
        if c is None or len(c) != len(self.points):
            p = self.points
            c = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
            self.__dict__["_cs_cache"] = c
        return c
    def at(self, s: float | np.ndarray) -> np.ndarray:
        """Point(s) at normalised arc length s in [0, 1]."""
        p = self.points
        cs = self._cs()
        t = np.asarray(s, float) * cs[-1]
        return np.stack([np.interp(t, cs, p[:, i]) for i in range(3)], axis=-1)
    def tangent(self, s: float | np.ndarray) -> np.ndarray:
        e = 1e-3
        s = np.asarray(s, float)
        d = self.at(np.clip(s + e, 0, 1)) - self.at(np.clip(s - e, 0, 1))
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


@dataclass
class Vertebra:
    name: str
    centre: np.ndarray  # (3,) mm body centre
    axis: np.ndarray  # (3,) unit, cranial along the spine
    height: float
    diameter: float
    spinous: float  # mm from body centre to spinous tip (posterior)
    @property
    def top(self) -> np.ndarray:
        return self.centre + 0.5 * self.height * self.axis
    @property
    def bottom(self) -> np.ndarray:
        return self.centre - 0.5 * self.height * self.axis
    @property
    def posterior(self) -> np.ndarray:
        """(3,) unit posterior direction perpendicular to the axis, in the sagittal plane."""
        p = np.array([-1.0, 0.0, 0.0])
        p = p - p.dot(self.axis) * self.axis
        return p / np.linalg.norm(p)
    @property
    def spinous_tip(self) -> np.ndarray:
        return self.centre + self.spinous * self.posterior - 0.3 * self.height * self.axis


@dataclass
class Cartilage:
    k: int
    side: int
    points: np.ndarray  # (n, 3) mm, from the rib tip to the sternum / the cartilage above
    joins: str  # 'sternum' or the cartilage name it joins, e.g. 'cartilage_7_left'
    @property
    def name(self) -> str:
        return f"cartilage_{self.k}_{'left' if self.side > 0 else 'right'}"
    @property
    def length(self) -> float:
        return arc_length(self.points)


@dataclass
class Anatomy:
    """The parametric skeleton, in mm. Build with `build_anatomy(flare=...)`."""
    flare: bool
    vertebrae: dict[str, Vertebra]
    ribs: dict[str, Rib]
    sternum: np.ndarray  # (4, 3) jugular notch, sternal angle, xiphisternal joint, xiphoid tip
    notches: dict[str, np.ndarray]  # cartilage name -> (3,) costal notch on the sternum edge
    cartilages: dict[str, Cartilage]
    params: dict = field(default_factory=dict)

    def sternum_width(self, z: float) -> float:
        """Full sternum width [mm] at height z (linear between the sternum's key points)."""
        zs = self.sternum[::-1, 2]
        ws = np.array([STERNUM_WIDTH_MM["xiphoid_tip"], STERNUM_WIDTH_MM["body_bottom"],
                       STERNUM_WIDTH_MM["angle"], STERNUM_WIDTH_MM["manubrium_top"]])
        return float(np.interp(z, zs, ws))

    def sternum_polyline(self, n: int = 60) -> np.ndarray:
        return resample(self.sternum, n)

    def cage_points(self) -> np.ndarray:
        return np.concatenate([r.points for r in self.ribs.values()])

    def cage_size(self) -> dict[str, float]:
        """Extent of the rib centrelines [mm]: width (Y), depth (X), height (Z)."""
        p = self.cage_points()
        e = p.max(0) - p.min(0)
        return {"width_mm": float(e[1]), "depth_mm": float(e[0]), "height_mm": float(e[2])}


def build_spine(z_t1: float = 0.0, x_t1: float = 0.0) -> dict[str, Vertebra]:
    """Vertebral bodies T1-L5 along the kyphotic/lordotic sagittal curve (module docstring)."""
    names = VERTEBRAE
    # caudal tangent angle (from -Z, positive = posterior) at each vertebra
    phi = np.zeros(len(names))
    for i, nm in enumerate(names):
        if i <= 11:  # T1..T12: +20 at T2 -> -20 at T12, T1 continues the line
            phi[i] = 20.0 - 40.0 * (i - 1) / 10.0
        else:  # L1..L5: -20 -> +10
            phi[i] = -20.0 + 30.0 * (i - 12) / 4.0
    c = [np.array([x_t1, 0.0, z_t1])]
    for i in range(1, len(names)):
        pitch = (0.5 * (VERTEBRA_HEIGHT_MM[names[i - 1]] + VERTEBRA_HEIGHT_MM[names[i]])
                 + DISC_MM[names[i - 1]])
        a = np.radians(0.5 * (phi[i - 1] + phi[i]))
        c.append(c[-1] + pitch * np.array([-np.sin(a), 0.0, -np.cos(a)]))
    out = {}
    for i, nm in enumerate(names):
        a = np.radians(phi[i])
        axis = np.array([np.sin(a), 0.0, np.cos(a)])  # cranial
        out[nm] = Vertebra(nm, c[i], axis, VERTEBRA_HEIGHT_MM[nm], VERTEBRA_DIAMETER_MM[nm],
                           SPINOUS_MM[nm])
    return out


def rib_head(v: Vertebra, side: int) -> np.ndarray:
    """Rib head at the posterolateral corner of its vertebral body (costal facet)."""
    lat = 0.5 * v.diameter + 2.0
    return v.centre + np.array([-0.25 * v.diameter, side * lat, 0.0]) + 0.45 * v.height * v.axis


def build_rib(k: int, side: int, head: np.ndarray, flare: bool, n: int = 241) -> Rib:
    uv = rib_curve_2d(k, n)
    turn, desc = chord_angles(k)
    t, d = np.radians(turn), np.radians(desc)
    u = np.array([np.cos(d) * np.cos(t), side * np.cos(d) * np.sin(t), -np.sin(d)])
    w = np.array([-np.sin(t), side * np.cos(t), 0.0])  # horizontal, lateral-posterior of the chord
    p = head + uv[:, :1] * u + uv[:, 1:] * w
    normal = np.cross(u, w)
    if flare and k in FLARE_DEG:
        r = _rot_z(side * FLARE_DEG[k])
        p = head + (p - head) @ r.T
        u, normal = r @ u, r @ normal
    if normal[2] < 0:
        normal = -normal
    return Rib(k, side, p, normal / np.linalg.norm(normal), u)


def _hermite(p0, t0, p1, t1, n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * p0 + h10 * t0 + h01 * p1 + h11 * t1


def build_anatomy(flare: bool = True) -> Anatomy:
    """The whole skeleton (mm). Deterministic; only ribs 8-10 and their cartilages depend on flare."""
    verts = build_spine()
    ribs: dict[str, Rib] = {}
    for k in range(1, 13):
        for side in (-1, 1):
            r = build_rib(k, side, rib_head(verts[f"T{k}"], side), flare)
            ribs[r.name] = r

    def rib(k, side):
        return ribs[f"rib_{k}_{'left' if side > 0 else 'right'}"]

    # --- sternum: jugular notch above/in front of rib 1's tip, body inclined 20 deg ----------
    t1 = rib(1, 1).tip
    t7 = rib(7, 1).tip
    body_tilt = np.radians(22.0)  # body: lower end anterior of its upper end
    man_tilt = body_tilt + np.radians(180.0 - STERNUM_MM["angle_deg"])
    d_man = np.array([np.sin(man_tilt), 0.0, -np.cos(man_tilt)])
    d_body = np.array([np.sin(body_tilt), 0.0, -np.cos(body_tilt)])
    d_xiph = np.array([np.sin(body_tilt - np.radians(15.0)), 0.0, -np.cos(body_tilt - np.radians(15.0))])
    jug = np.array([t1[0] + 22.0, 0.0, t1[2] - 8.0])
    ang = jug + STERNUM_MM["manubrium"] * d_man
    xs = ang + STERNUM_MM["body"] * d_body
    # shift the sternum forward so that it sits in front of rib 7's tip too
    need = t7[0] + 18.0 - xs[0]
    if need > 0:
        jug, ang, xs = jug + [need, 0, 0], ang + [need, 0, 0], xs + [need, 0, 0]
    xt = xs + STERNUM_MM["xiphoid"] * d_xiph
    sternum = np.stack([jug, ang, xs, xt])
    anat = Anatomy(flare, verts, ribs, sternum, {}, {},
                   params={"body_tilt_deg": np.degrees(body_tilt)})
    # costal notches: rib 1 at 1/3 of the manubrium, rib 2 at the sternal angle, 3-6 along the
    # body (unequal spacing, closer below), 7 at the xiphisternal joint
    frac_body = {3: 0.24, 4: 0.46, 5: 0.66, 6: 0.84, 7: 1.0}
    cart: dict[str, Cartilage] = {}
    for side in (-1, 1):
        sname = "left" if side > 0 else "right"
        for k in range(1, 8):
            if k == 1:
                c = jug + 0.38 * (ang - jug)
            elif k == 2:
                c = ang.copy()
            else:
                c = ang + frac_body[k] * (xs - ang)
            if k == 7:
                c = c + np.array([-2.0, 0.0, 4.0])
            half = 0.5 * anat.sternum_width(c[2])
            notch = c + np.array([-0.3 * STERNUM_THICK_MM, side * half, 0.0])
            anat.notches[f"cartilage_{k}_{sname}"] = notch
            r = rib(k, side)
            p0, p1 = r.tip, notch
            L = np.linalg.norm(p1 - p0)
            t0 = r.tangent(1.0) * 0.9 * L
            t1v = np.array([0.25, -side * 1.0, 0.0]) * 0.9 * L / np.hypot(0.25, 1.0)
            pts = _hermite(p0, t0, p1, t1v, 41)
            cart[f"cartilage_{k}_{sname}"] = Cartilage(k, side, pts, "sternum")
        for k in (8, 9, 10):
            up = cart[f"cartilage_{k - 1}_{sname}"]
            j = resample(up.points, 201)[int(round(MARGIN_JOIN[k] * 200))]
            r = rib(k, side)
            p0 = r.tip
            L = np.linalg.norm(j - p0)
            t0 = r.tangent(1.0) * 0.8 * L
            tu = resample(up.points, 201)
            ti = int(round(MARGIN_JOIN[k] * 200))
            tdir = tu[min(ti + 1, 200)] - tu[max(ti - 1, 0)]
            tdir = tdir / np.linalg.norm(tdir)
            # arrive at the cartilage above at a clear angle (a tangential approach makes the
            # two embedded curves run side by side and gives sliver tets at the junction)
            app = (j - p0) / L
            t1 = app - 0.3 * app.dot(tdir) * tdir
            pts = _hermite(p0, t0, j, t1 / np.linalg.norm(t1) * 0.8 * L, 41)
            cart[f"cartilage_{k}_{sname}"] = Cartilage(k, side, pts, up.name)
    anat.cartilages = cart
    return _quantized(anat)


def _quantized(anat: Anatomy) -> Anatomy:
    """The same anatomy with every coordinate and direction on the grid of `quantize`, so that
    everything built from it (sections, organs, the mesh) starts from the same bits on every CPU."""
    ribs = {n: Rib(r.k, r.side, quantize(r.points), quantize(r.plane_normal, 2.0**-40),
                   quantize(r.chord, 2.0**-40)) for n, r in anat.ribs.items()}
    verts = {n: Vertebra(v.name, quantize(v.centre), quantize(v.axis, 2.0**-40), float(quantize(v.height)),
                         float(quantize(v.diameter)), float(quantize(v.spinous)))
             for n, v in anat.vertebrae.items()}
    cart = {n: Cartilage(c.k, c.side, quantize(c.points), c.joins) for n, c in anat.cartilages.items()}
    notches = {n: quantize(p) for n, p in anat.notches.items()}
    return Anatomy(anat.flare, verts, ribs, quantize(anat.sternum), notches, cart, dict(anat.params))


# --- mass properties of curved bones ------------------------------------------------------------

def curve_mass_properties(points_mm: np.ndarray, area_mm2: float, density: float,
                          radius_mm: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass [kg], COM [m] and inertia about the COM [kg m^2] of a rod along a polyline.

    Each segment is a thin rod (m L^2 / 12 about its transverse axes) plus its cross-section
    (m r^2 / 4 transverse, m r^2 / 2 axial, r the mean section radius)."""
    p = np.asarray(points_mm, float) * 1e-3
    seg = np.diff(p, axis=0)
    L = np.linalg.norm(seg, axis=1)
    mid = 0.5 * (p[1:] + p[:-1])
    m = L * area_mm2 * 1e-6 * density
    mass = float(m.sum())
    com = (m[:, None] * mid).sum(0) / mass
    r2 = (radius_mm * 1e-3) ** 2
    eye = np.eye(3)
    inertia = np.zeros((3, 3))
    for mi, li, ci, si in zip(m, L, mid, seg):
        t = si / max(li, 1e-12)
        d = ci - com
        inertia += mi * (d.dot(d) * eye - np.outer(d, d))
        inertia += mi * (li**2 / 12.0 + r2 / 4.0) * (eye - np.outer(t, t)) + mi * r2 / 2.0 * np.outer(t, t)
    return mass, com, inertia


def rib_mass_properties(rib: Rib) -> tuple[float, np.ndarray, np.ndarray]:
    a, b = RIB_SECTION_MM
    area = np.pi * a * b / 4.0
    return curve_mass_properties(rib.points, area, BONE_DENSITY, 0.25 * (a + b))


def sternum_mass_properties(anat: Anatomy, z_min_mm: float = -np.inf,
                            z_max_mm: float = np.inf) -> tuple[float, np.ndarray, np.ndarray]:
    """The sternum as a plate of thickness STERNUM_THICK_MM and the local width, density 2000;
    only the part between z_min_mm and z_max_mm (the manubrium above the sternal angle, the
    body and xiphoid below it)."""
    p = anat.sternum_polyline(160)
    mid_mm = 0.5 * (p[1:] + p[:-1])
    keep = (mid_mm[:, 2] >= z_min_mm) & (mid_mm[:, 2] < z_max_mm)
    mid = mid_mm[keep] * 1e-3
    L = np.linalg.norm(np.diff(p, axis=0), axis=1)[keep] * 1e-3
    w = np.array([anat.sternum_width(z * 1e3) for z in mid[:, 2]]) * 1e-3
    th = STERNUM_THICK_MM * 1e-3
    m = L * w * th * BONE_DENSITY
    mass = float(m.sum())
    com = (m[:, None] * mid).sum(0) / mass
    inertia = np.zeros((3, 3))
    for mi, li, wi, ci in zip(m, L, w, mid):
        d = ci - com
        inertia += mi * (d.dot(d) * np.eye(3) - np.outer(d, d))
        inertia += np.diag([mi * (wi**2 + li**2) / 12, mi * (th**2 + li**2) / 12, mi * (wi**2 + th**2) / 12])
    return mass, com, inertia


def vertebra_mass_properties(v: Vertebra) -> tuple[float, np.ndarray, np.ndarray]:
    """Body cylinder plus posterior elements (50% of the body volume at the spinous mid-point),
    effective density VERTEBRA_DENSITY."""
    r = 0.5 * v.diameter * 1e-3
    h = v.height * 1e-3
    vb = np.pi * r**2 * h
    mb = vb * VERTEBRA_DENSITY
    mp = 0.5 * mb
    cb = v.centre * 1e-3
    cp = 0.5 * (v.centre + v.spinous_tip) * 1e-3
    mass = mb + mp
    com = (mb * cb + mp * cp) / mass
    a = v.axis
    ib = mb * ((3 * r**2 + h**2) / 12 * (np.eye(3) - np.outer(a, a)) + r**2 / 2 * np.outer(a, a))
    inertia = ib.copy()
    for mi, ci in ((mb, cb), (mp, cp)):
        d = ci - com
        inertia += mi * (d.dot(d) * np.eye(3) - np.outer(d, d))
    inertia += mp * (0.02**2) * np.eye(3)
    return float(mass), com, inertia
