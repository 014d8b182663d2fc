"""The trunk as an OpenCASCADE model (gmsh.model.occ, mm): the soft-tissue solids and the bone curves.

`build_volumes` lofts the sections of `geometry.trunk_shape` into the envelope, lung, viscera and
abdominal-wall solids; `build_bone_curves` adds the rib, sternum, cartilage and vertebra curves;
`fragment_volumes` makes the solids one conforming set. Every boolean is checked by its volumes
(`check_volume`), and a failed check raises AttemptFailed so that `geometry.mesher` moves on to
its next try. Every point goes through `add_point`, which snaps it to the anatomy grid.
"""
from __future__ import annotations

import numpy as np

from .anatomy import Anatomy, quantize, resample
from .trunk_shape import FAT_MM, WALL_MM, BodyShape, margin_polyline

GROUPS = ("soft_tissue", "lung", "viscera", "abdominal_wall")  # the volume kinds, by their number


class ShiftedOcc:
    """gmsh.model.occ with every new point shifted by `shift` [mm] and put on a fine grid."""

    def __init__(self, occ, shift):
        self._occ, self.shift = occ, np.asarray(shift, float)

    def __getattr__(self, name):
        return getattr(self._occ, name)

    def addPoint(self, x, y, z):
        q = quantize(np.array([x, y, z], float) + self.shift, 2.0**-24)
        return self._occ.addPoint(*map(float, q))


class AttemptFailed(Exception):
    """One MESH_ATTEMPTS entry failed: gmsh's message and the surfaces it names, with their parts."""


def check_volume(what: str, got: float, want: float, rel: float = 1e-2) -> None:
    """AttemptFailed unless an OCC boolean's volume `got` [mm^3] is `want` to `rel` (OCC integrates
    the volumes of B-spline solids to about 1e-3; a failed boolean is off by a factor)."""
    if not abs(got - want) <= rel * abs(want):
        raise AttemptFailed(f"OCC {what}: volume {got * 1e-6:.4f} L, expected {want * 1e-6:.4f} L")


def add_point(occ, p) -> int:
    """An OCC point at `p` [mm] snapped to the anatomy grid (anatomy.quantize), so that the CAD
    input is bit-identical on every CPU whatever numpy's SIMD paths computed in its last bits
    (and shifted by the try's offset when `occ` is a ShiftedOcc)."""
    return occ.addPoint(*map(float, quantize(np.asarray(p, float))))


def _spline(occ, pts: np.ndarray, first: int | None = None, last: int | None = None) -> tuple[int, int, int]:
    tags = []
    for i, p in enumerate(pts):
        if i == 0 and first is not None:
            tags.append(first)
        elif i == len(pts) - 1 and last is not None:
            tags.append(last)
        else:
            tags.append(add_point(occ, p))
    return occ.addSpline(tags), tags[0], tags[-1]


def _closed_wire(occ, pts: np.ndarray) -> int:
    tags = [add_point(occ, p) for p in pts]
    c = occ.addSpline(tags + [tags[0]])
    return occ.addWire([c])


def _dedup(prof):
    """The (y, z) profile [mm] without repeated points (within 1e-6 mm) and without a last point
    equal to the first: a repeated point would make a zero-length line of the closed profile."""
    out = []
    for p in prof:
        if out and abs(p[0] - out[-1][0]) < 1e-6 and abs(p[1] - out[-1][1]) < 1e-6:
            continue
        out.append(p)
    if abs(out[0][0] - out[-1][0]) < 1e-6 and abs(out[0][1] - out[-1][1]) < 1e-6:
        out.pop()
    return out


def build_volumes(occ, anat: Anatomy, shape: BodyShape, organs: dict):
    """OCC volumes: envelope, lungs, viscera and the diaphragm's dome (a viscera solid), the
    abdominal-wall band. Returns (dimtags, kinds)."""
    env = occ.addThruSections([_closed_wire(occ, shape.section(i, 0.0)) for i in range(len(shape.z))])
    # the lungs are ruled between their sections: a smooth loft from the small apex section to
    # the much wider one below it rises above the apex cap as a lip, and the surface triangles of
    # cap and lip fold onto each other (gmsh: overlapping facets)
    lungs = [occ.addThruSections([_closed_wire(occ, s) for s in organs[nm]], makeRuled=True)
             for nm in ("lung_left", "lung_right")]
    # the viscera are ruled too: their smooth loft left zero-thickness slivers where the wall
    # prism cuts it
    visc = occ.addThruSections([_closed_wire(occ, s) for s in organs["viscera"]], makeRuled=True)
    # the diaphragm's dome (trunk_shape.dome_sections): a viscera solid rising into the cage; the
    # lungs give way to it and to the layer over it, which stays soft tissue (the diaphragm)
    dome = occ.addThruSections([_closed_wire(occ, s) for s in organs["dome"]], makeRuled=True)
    layer = occ.addThruSections([_closed_wire(occ, s) for s in organs["dome_layer"]], makeRuled=True)
    cut_lungs = []
    for lung in lungs:
        m_lung = occ.getMass(*lung[0])
        both, _ = occ.intersect(lung, layer, removeObject=False, removeTool=False)
        m_both = sum(occ.getMass(*d) for d in both)
        occ.remove(both, recursive=True)
        rest, _ = occ.cut(lung, layer, removeTool=False)
        check_volume("lung - diaphragm layer", sum(occ.getMass(*d) for d in rest), m_lung - m_both)
        cut_lungs.append(rest)
    occ.remove(layer, recursive=True)
    lungs = cut_lungs
    m_visc, m_dome = occ.getMass(*visc[0]), occ.getMass(*dome[0])
    visc, _ = occ.fuse(visc, dome)
    check_volume("viscera + dome", sum(occ.getMass(*d) for d in visc), m_visc + m_dome)
    # wall band: (envelope inset FAT) - (inset FAT+WALL), anterior-lateral, below the margin
    z_wall_top = float(anat.sternum[2, 2]) + 20.0
    iw = [i for i in range(len(shape.z)) if shape.z[i] <= z_wall_top or i == len(shape.z) - 1]
    iw = [max(iw[0] - 1, 0)] + iw
    w_out = occ.addThruSections([_closed_wire(occ, shape.section(i, FAT_MM)) for i in iw])
    w_in = occ.addThruSections([_closed_wire(occ, shape.section(i, FAT_MM + WALL_MM)) for i in iw])
    m_out, m_in = occ.getMass(*w_out[0]), occ.getMass(*w_in[0])
    band, _ = occ.cut(w_out, w_in)
    m_band = sum(occ.getMass(*d) for d in band)
    check_volume("wall band (outer loft - inner loft)", m_band, m_out - m_in)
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
    # keep the part anterior of a plane 40 mm behind the trunk's mid-depth at Z = -380 mm (the
    # lateral wall wraps partly); the lowest viscera sections lie a few mm in front of that plane
    xcut = float(np.interp(-380.0, shape.z[::-1], (0.5 * (shape.xa + shape.xp))[::-1])) - 40.0
    pts = [add_point(occ, (xcut, y, z)) for (y, z) in _dedup(prof)]
    lines = [occ.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
    face = occ.addPlaneSurface([occ.addCurveLoop(lines)])
    prism = occ.extrude([(2, face)], float(quantize(shape.xa.max() + 60.0 - xcut)), 0, 0)
    pvol = [d for d in prism if d[0] == 3]
    rest, _ = occ.cut(band, pvol, removeObject=False, removeTool=False)
    wall, _ = occ.intersect(band, pvol)
    m_wall = sum(occ.getMass(*d) for d in wall)
    check_volume("wall (band & prism) + (band - prism)", m_wall + sum(occ.getMass(*d) for d in rest), m_band)
    occ.remove(rest, recursive=True)
    organ_vols = lungs[0] + lungs[1] + visc
    kinds = [1] * (len(lungs[0]) + len(lungs[1])) + [2] * len(visc)
    return env + organ_vols + wall, [0] + kinds + [3] * len(wall)


def build_bone_curves(occ, anat: Anatomy) -> tuple[list[tuple[str, int]], dict[str, int]]:
    """The bone and cartilage curves: (group name, OCC curve tag) for each curve, and the OCC point
    tag of each named point ('rib_3_left/head', '/tip', 'cartilage_8_left/end', '/notch', 'sternum/jug').

    Ribs: their centreline; sternum: its midline with a vertex at each costal-notch level plus a
    transverse segment to each notch; cartilages: from the rib tip to its costal notch or, for
    8-10, to the point where it joins the cartilage above, which is split there; vertebrae: a
    segment on the body axis (60% of the body height) and one to the spinous tip.
    """
    curves: list[tuple[str, int]] = []
    ptag: dict[str, int] = {}
    for name, r in anat.ribs.items():
        pts_ = resample(r.points, 22)
        c, a, b = _spline(occ, pts_)
        ptag[name + "/head"], ptag[name + "/tip"] = a, b
        curves.append((name, c))
    # sternum midline with vertices at the notch levels
    sp = anat.sternum
    notch_mid = {}
    segl = np.linalg.norm(np.diff(sp, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(segl)])

    def project(p):
        # sums of products, not np.dot / np.linalg.norm: those call BLAS, whose kernels (chosen
        # by CPU: AVX2, AVX-512) round differently, and q is a CAD vertex
        best = None
        for i in range(3):
            d = sp[i + 1] - sp[i]
            t = np.clip(np.sum((p - sp[i]) * d) / np.sum(d * d), 0, 1)
            q = sp[i] + t * d
            dist = float(np.sqrt(np.sum((p - q)[[0, 2]] ** 2)))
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
    st_pts = [add_point(occ, q) for _, q in merged]
    for i in range(len(st_pts) - 1):
        curves.append(("sternum", occ.addLine(st_pts[i], st_pts[i + 1])))
    ptag["sternum/jug"] = st_pts[0]
    # notch points + transverse segments
    for nm, p in anat.notches.items():
        s_, q = project(p)
        i = int(np.argmin([abs(s_ - m[0]) for m in merged]))
        pn = add_point(occ, p)
        ptag[nm + "/notch"] = pn
        curves.append(("sternum", occ.addLine(st_pts[i], pn)))
    # cartilages: split the upper cartilage where the lower one joins. Built in order 1..10, so the
    # split of an upper cartilage makes the join point ('/end') before the lower one ends on it.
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
                    jp = add_point(occ, seg[-1])
                    ptag[pieces[ci][1] + "/end"] = jp
                    end = jp
                else:
                    end = last
                seg = resample(seg, max(4, int(np.ceil(len(seg) / 5))))
                cc, _, _ = _spline(occ, seg, start, end)
                curves.append((nm, cc))
                start = end
    for nm, v in anat.vertebrae.items():
        a = add_point(occ, v.centre - 0.3 * v.height * v.axis)
        b = add_point(occ, v.centre + 0.3 * v.height * v.axis)
        cpt = add_point(occ, v.centre)
        sp_ = add_point(occ, v.spinous_tip)
        curves.append((nm, occ.addLine(a, cpt)))
        curves.append((nm, occ.addLine(cpt, b)))
        curves.append((nm, occ.addLine(cpt, sp_)))
    return curves, ptag


def fragment_volumes(occ, vols: list, vol_kind: list[int]) -> dict[int, int]:
    """Fragment the volumes among themselves (each checked to keep its volume); return the kind
    (index in GROUPS) of each resulting OCC volume tag. Where volumes overlap, the higher kind
    wins (a lung inside the envelope is lung)."""
    m_in = [occ.getMass(*d) for d in vols]
    _, omap = occ.fragment(vols[:1], vols[1:])
    occ.synchronize()
    for i, kind in enumerate(vol_kind):
        check_volume(f"fragment of the {GROUPS[kind]} volume",
                     sum(occ.getMass(d, t) for d, t in omap[i] if d == 3), m_in[i])
    vkind: dict[int, int] = {}
    for i, kind in enumerate(vol_kind):
        for d, t in omap[i]:
            if d == 3 and (t not in vkind or kind > vkind[t]):
                vkind[t] = kind
    return vkind
