"""Rib-cage muscles as 1-D springs: the builders of the generated muscle sets (taichi_thorax.muscle_sets).

Intercostals (STUDY.md §2), spaces 1-9 (rib 1 - rib 10), both sides. Counts (whole model, both
sides; the sets' declarations): eic_lateral 292, eic_dorsal 154, iic_parasternal 52, iic_lateral
278, i.e. per side 146, 77, 26, 139. Within a side, a portion's springs are shared among the
spaces in proportion to the arc length of that portion on the upper rib (largest remainder, so
the totals are exact).

Where on the rib (normalised arc length s of the upper rib, head 0 -> tip 1; s_a is the rib angle,
the rib's most posterior point; the declarations' `s_from`, `s_to`):
- eic_dorsal: s in [s_a + 0.02, s_a + 0.17]: the dorsal portion is short and carries about half
  as many springs as the lateral one, so its springs are about twice as dense (thicker muscle);
- eic_lateral: s in [s_a + 0.17, 0.93];
- iic_lateral: s in [s_a + 0.12, 0.97];
  (the anterior end is pulled back where the lower rib ends further back, spaces 7-9);
- iic_parasternal: between the costal cartilages of spaces 1-6 (cartilage k to k+1), on the
  medial 75% of the upper cartilage; these attach to cartilage mesh nodes (elastic part), see
  `parasternal_fibres`.

Attachment: from the lower edge of the upper rib (centreline + 6 mm toward the lower rib, the
12 mm section axis) to the upper edge of the lower rib; the external layer sits 3 mm outward, the
internal 3 mm inward (8 mm section). Rib attachments are exact points that become extra nodes of
the rib's rigid body, so the muscle geometry does not depend on the mesh resolution.

Fibre direction: the lower attachment is shifted along the lower rib from the point nearest the
upper attachment, toward the tip (external: antero-inferior) or toward the head (internal:
postero-inferior), by gap x tan(35 deg) and further if needed, until the fibre vector upper ->
lower has dZ < -1 mm and dX > +1 mm (external) or dX < -1 mm (internal).

Levatores costarum (optional set, not in the shipped meshes): see `levator_fibres`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..muscle_sets import SET_NAMES, BodyPoint, Fibre, FibreContext, MuscleSet, muscle_sets
from .anatomy import Anatomy, Rib

__all__ = ["SET_NAMES", "COUNTS", "RibSpring", "largest_remainder", "rib_angle_s", "nominal_range",
           "portion_range", "rib_fibres", "parasternal_fibres", "levator_fibres", "rib_springs"]

# springs per default generated set, whole model (the declarations' counts)
COUNTS = {s.name: s.count for s in muscle_sets("generate", default=True)}
SPACES = tuple(range(1, 10))
PARASTERNAL_SPACES = tuple(range(1, 7))
EDGE_MM = 6.0
LAYER_MM = 3.0
FIBRE_DEG = 35.0
MIN_D_MM = 1.0
MAX_PARASTERNAL_MM = 45.0
_LAYER = {"external": +1, "internal": -1}


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """a . b of two 3-vectors as a plain sum of products: np.dot and np.linalg.norm call BLAS,
    whose kernels (chosen by CPU: AVX2, AVX-512) round differently, and these points are nodes."""
    return float(np.sum(a * b))


def _norm(v: np.ndarray) -> float:
    """|v| as _dot does it (no BLAS)."""
    return float(np.sqrt(np.sum(v * v)))


@dataclass
class RibSpring:
    set_name: str
    space: int
    side: int
    upper_rib: str
    lower_rib: str
    upper_x: np.ndarray  # (3,) mm
    lower_x: np.ndarray  # (3,) mm


def largest_remainder(total: int, weights: np.ndarray) -> np.ndarray:
    w = np.asarray(weights, float)
    q = total * w / w.sum()
    n = np.floor(q).astype(int)
    rem = total - n.sum()
    order = np.argsort(-(q - n), kind="stable")
    n[order[:rem]] += 1
    return n


def rib_angle_s(rib: Rib) -> float:
    """Normalised arc length of the rib angle (the most posterior point), at least 0.05."""
    i = int(np.argmin(rib.points[:, 0]))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(rib.points, axis=0), axis=1))])
    return float(max(0.05, s[i] / s[-1]))


def nominal_range(ms: MuscleSet, rib: Rib) -> tuple[float, float]:
    """The set's range of s on the upper rib: each bound is ("angle", d): s_a + d, or ("head", d): d."""
    sa = rib_angle_s(rib)
    lo, hi = ((sa + d if ref == "angle" else d) for ref, d in (ms.params["s_from"], ms.params["s_to"]))
    return lo, hi


def portion_range(ms: MuscleSet, rib_u: Rib, rib_l: Rib) -> tuple[float, float]:
    """The longest run (0.01 steps) of the nominal range on the upper rib where the lower rib can
    take a fibre of the right direction (the lower ribs end further back; rib 1 sits inside 2)."""
    a, b = nominal_range(ms, rib_u)
    sign = _LAYER[ms.params["layer"]]
    grid = np.arange(a, b + 1e-9, 0.01)
    ok = []
    for s_u in grid:
        try:
            _attach(rib_u, rib_l, float(s_u), sign, sign)
            ok.append(True)
        except ValueError:
            ok.append(False)
    best, cur, start = (0, 0, -1), 0, 0
    for i, v in enumerate(ok + [False]):
        if v:
            if cur == 0:
                start = i
            cur += 1
        else:
            if cur > best[0]:
                best = (cur, start, i - 1)
            cur = 0
    if best[0] < 2:
        return a, a  # no valid run: this space gets no spring of this portion
    return float(grid[best[1]]), float(grid[best[2]])


def _outward(p: np.ndarray) -> np.ndarray:
    r = p - np.array([40.0, 0.0, p[2]])
    return r / _norm(r)


def _attach(rib_u: Rib, rib_l: Rib, s_u: float, layer: int, direction: int):
    """Upper and lower attachment points (mm) for a spring starting at s_u on the upper rib."""
    cu = rib_u.at(s_u)
    grid = np.linspace(0.0, 1.0, 801)
    pl = rib_l.at(grid)
    i0 = int(np.argmin(np.linalg.norm(pl - cu, axis=1)))
    s0 = grid[i0]
    gap = _norm(pl[i0] - cu)
    ds = gap * np.tan(np.radians(FIBRE_DEG)) / rib_l.length
    for it in range(60):
        s_l = float(np.clip(s0 + direction * ds * (1.0 + 0.15 * it), 0.0, 0.995))
        cl = rib_l.at(s_l)
        tu, tl = rib_u.tangent(s_u), rib_l.tangent(s_l)
        d = cl - cu
        eu = d - _dot(d, tu) * tu
        eu /= _norm(eu)
        el = d - _dot(d, tl) * tl
        el /= _norm(el)
        pu = cu + EDGE_MM * eu + layer * LAYER_MM * _outward(cu)
        pl_ = cl - EDGE_MM * el + layer * LAYER_MM * _outward(cl)
        f = pl_ - pu
        ok = f[2] < -MIN_D_MM and (f[0] > MIN_D_MM if direction > 0 else f[0] < -MIN_D_MM)
        if ok:
            return pu, pl_
    raise ValueError(f"no {('antero' if direction > 0 else 'postero')}-inferior fibre from "
                     f"{rib_u.name} at s={s_u:.3f} to {rib_l.name}")


def _attach_near(ru: Rib, rl: Rib, s_u: float, sign: int, a: float, b: float):
    """_attach at s_u, else at the nearest s within [a, b] (0.002 steps) that works."""
    for j in range(0, 60):
        for cand in ((s_u,) if j == 0 else (s_u + 0.002 * j, s_u - 0.002 * j)):
            if a - 1e-9 <= cand <= b + 1e-9:
                try:
                    return _attach(ru, rl, cand, sign, sign)
                except ValueError:
                    pass
    return _attach(ru, rl, s_u, sign, sign)


def _rib_springs(anat: Anatomy, ms: MuscleSet, side: int) -> list[RibSpring]:
    """The rib-to-rib springs of one set and side."""
    sname = "left" if side > 0 else "right"
    sign = _LAYER[ms.params["layer"]]
    w = []
    rng = {}
    for k in SPACES:
        r, rl = anat.ribs[f"rib_{k}_{sname}"], anat.ribs[f"rib_{k + 1}_{sname}"]
        rng[k] = a, b = portion_range(ms, r, rl)
        w.append(max(b - a, 0.0) * r.length)
    n = largest_remainder(ms.count // 2, np.array(w))
    out = []
    for k, nk in zip(SPACES, n):
        ru, rl = anat.ribs[f"rib_{k}_{sname}"], anat.ribs[f"rib_{k + 1}_{sname}"]
        a, b = rng[k]
        for s_u in a + (np.arange(nk) + 0.5) * (b - a) / max(nk, 1):
            pu, pl = _attach_near(ru, rl, float(s_u), sign, a, b)
            out.append(RibSpring(ms.name, k, side, ru.name, rl.name, pu, pl))
    return out


def rib_fibres(ctx: FibreContext, ms: MuscleSet, side: int) -> list[Fibre]:
    """Builder of eic_lateral, eic_dorsal and iic_lateral: rib to rib, ends at exact points."""
    return [Fibre(BodyPoint(rs.upper_rib, rs.upper_x), BodyPoint(rs.lower_rib, rs.lower_x), rs.space, rs.side)
            for rs in _rib_springs(ctx.anat, ms, side)]


def rib_springs(anat: Anatomy) -> list[RibSpring]:
    """The rib-to-rib springs of the default sets, both sides, in the generator's order."""
    sets = [s for s in muscle_sets("generate", default=True) if s.builder.endswith(":rib_fibres")]
    return [rs for side in (-1, 1) for ms in sets for rs in _rib_springs(anat, ms, side)]


def parasternal_fibres(ctx: FibreContext, ms: MuscleSet, side: int) -> list[Fibre]:
    """Builder of iic_parasternal: springs between mesh nodes of cartilage k and k+1, one side.

    ctx.node_x (n, 3) mm; ctx.cart_nodes: cartilage name -> node ids on its centreline;
    ctx.exclude: node ids that belong to rigid bodies. A pair is valid when the lower node is
    below (dZ < -1 mm) and farther from the midline (|Y| larger by > 1 mm), i.e. postero-inferior
    *along the chest wall* (toward the rib's posterior end), and within MAX_PARASTERNAL_MM; the
    upper nodes are the medial 75% of cartilage k. In the global frame these fibres do not all
    point to -X: the sternum leans forward, so each lower cartilage lies in front of the one above
    near the sternum. The side's springs (ms.count / 2) go to the spaces (1-6) in proportion to
    their number of upper nodes with a valid partner."""
    anat, node_x, cart_nodes, exclude = ctx.anat, ctx.node_x, ctx.cart_nodes, ctx.exclude
    sname = "left" if side > 0 else "right"
    cand = {}
    for k in PARASTERNAL_SPACES:
        up = anat.cartilages[f"cartilage_{k}_{sname}"]
        lo = anat.cartilages[f"cartilage_{k + 1}_{sname}"]
        iu = np.array([i for i in cart_nodes[up.name] if int(i) not in exclude], int)
        il = np.array([i for i in cart_nodes[lo.name] if int(i) not in exclude], int)
        if not len(iu) or not len(il):
            cand[k] = (iu[:0], il, None)
            continue
        du = np.linalg.norm(node_x[iu] - up.points[-1], axis=1)
        iu = iu[np.argsort(du)]
        iu = iu[: max(1, int(np.ceil(0.75 * len(iu))))]
        f = node_x[il][None, :, :] - node_x[iu][:, None, :]
        lat = np.abs(node_x[il][None, :, 1]) - np.abs(node_x[iu][:, None, 1])
        ok = (f[..., 2] < -MIN_D_MM) & (lat > MIN_D_MM) & (np.linalg.norm(f, axis=-1) < MAX_PARASTERNAL_MM)
        keep = ok.any(axis=1)
        cand[k] = (iu[keep], il, ok[keep])
    w = np.array([len(cand[k][0]) for k in PARASTERNAL_SPACES], float)
    if w.sum() == 0:
        raise ValueError(f"no parasternal pairs on the {sname} side")
    counts = largest_remainder(ms.count // 2, w)
    out = []
    for k, nk in zip(PARASTERNAL_SPACES, counts):
        iu, il, ok = cand[k]
        if nk == 0:
            continue
        pick = np.round(np.linspace(0, len(iu) - 1, nk)).astype(int) if nk > 1 else np.array([0])
        used: set[int] = set()
        for p in pick:
            a = int(iu[p])
            gap = np.linalg.norm(node_x[il] - node_x[a], axis=1)
            cost = gap + 100.0 * np.isin(il, list(used))
            cost[~ok[p]] = np.inf
            b = int(il[int(np.argmin(cost))])
            used.add(b)
            out.append(Fibre(a, b, k, side))
    return out


# Levatores costarum: the rib neck runs NECK_MM from the head to the tubercle (as the
# costovertebral joint axes of geometry.landmarks), and the tip of the transverse process, which
# the tubercle of the same-numbered rib abuts, lies PROCESS_MM behind that tubercle.
NECK_MM = 25.0
PROCESS_MM = 5.0


def _tubercle_s(rib: Rib) -> float:
    return min(NECK_MM / rib.length, 0.3)


def levator_fibres(ctx: FibreContext, ms: MuscleSet, side: int) -> list[Fibre]:
    """Builder of levatores_costarum (breves), one side: for each rib k of ms.params["ribs"], a
    spring from the tip of the transverse process of T(k-1) (the tubercle of rib k-1 moved
    PROCESS_MM posteriorly, an extra node of T(k-1)) to the upper edge of rib k halfway between its
    tubercle and its angle, on the outer face (centreline + EDGE_MM toward the origin + LAYER_MM
    outward, an extra node of rib k). The fibres run obliquely down and lateral (Gray's Anatomy);
    a geometry where one does not (dZ > -1 mm or |Y| growing by < 1 mm) is an error. Space 0:
    the levatores are not intercostals (their alpha is muscles.alpha_other)."""
    anat = ctx.anat
    sname = "left" if side > 0 else "right"
    out = []
    for k in ms.params["ribs"]:
        upper, rib = anat.ribs[f"rib_{k - 1}_{sname}"], anat.ribs[f"rib_{k}_{sname}"]
        origin = upper.at(_tubercle_s(upper)) + np.array([-PROCESS_MM, 0.0, 0.0])
        s_t = _tubercle_s(rib)
        s_i = 0.5 * (s_t + max(rib_angle_s(rib), s_t))
        c = rib.at(s_i)
        t = rib.tangent(s_i)
        d = origin - c
        e = d - _dot(d, t) * t
        ins = c + EDGE_MM * e / _norm(e) + LAYER_MM * _outward(c)
        f = ins - origin
        if not (f[2] < -MIN_D_MM and abs(ins[1]) - abs(origin[1]) > MIN_D_MM):
            raise ValueError(f"levator of {rib.name}: the fibre from T{k - 1} does not run down and "
                             f"lateral (dZ {f[2]:.1f} mm, d|Y| {abs(ins[1]) - abs(origin[1]):.1f} mm)")
        out.append(Fibre(BodyPoint(f"T{k - 1}", origin), BodyPoint(rib.name, ins), 0, side))
    return out
