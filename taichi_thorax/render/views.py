"""Offscreen pictures of a TetMesh with matplotlib (Agg; no display, no GPU).

`render_mesh(mesh, out_dir)` writes, atomically:

- ``model_front.png``   boundary faces of the tet mesh seen from anterior (+X), coloured by part;
- ``model_side.png``    the same seen from the left (+Y), drawn supine (Z to the right, X up);
- ``model_section.png`` a parasagittal cut through the right lung (the tets with centroid Y
  below it) seen from +Y, drawn supine: the inner parts (lung, viscera, abdominal wall, ...);
- ``model_coronal.png`` a coronal cut through the lungs (the tets with centroid X below it)
  seen from +X;
- ``ribcage.png``       rib-body nodes (coloured by rib number), costal cartilage, sternum, spine,
  joint centres and recording points, in front, right-side and axial (from caudal) views;
- ``springs.png``       the muscle springs coloured by set (each declared set's colour,
  taichi_thorax.muscle_sets; an undeclared set of a user mesh gets a spare one) over the rib cage,
  in front, left-side (left springs only) and right-side (right springs only) views.

The last two are skipped when the mesh has no bones / no springs. Views are true orthographic
projections (never mirrored): a view's axis is inverted where needed so that tick labels stay
the study coordinates in mm. Surfaces use a painter's algorithm (back faces culled, faces sorted
far to near, Lambert shading), subsampled to `max_faces` so a 100k-tet mesh renders in seconds.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..geometry.mesh import TetMesh, boundary_triangles
from ..io.atomic import atomic_path
from ..muscle_sets import colours as _set_colours

__all__ = ["render_mesh", "boundary_faces", "PART_COLOURS", "SPRING_COLOURS"]

# faces of a positively oriented tet (0,1,2,3), each outward-oriented (opposite vertex 0..3)

PART_COLOURS = {
    "soft_tissue": "#e9b99c",
    "skin": "#e9b99c",
    "fat": "#f2d39b",
    "muscle": "#c0504d",
    "lung": "#f19cb1",
    "viscera": "#b97a4c",
    "abdominal_wall": "#a83f3a",
    "cartilage": "#7fc6e0",
    "tendon": "#d8d0a8",
    "mattress": "#8da2c0",
    "bone": "#efe9cf",
}
BONE_COLOUR = "#efe9cf"
CARTILAGE_COLOUR = "#d95f02"
SPRING_COLOURS = _set_colours()  # set name -> colour, from the declarations
FRAME_NOTE = "frame: X anterior, Y left, Z cranial (mm)"

_RIB_RE = re.compile(r"^rib_(\d+)_(left|right)$")
_CART_RE = re.compile(r"(^|_)cartilage")
_STERN_RE = re.compile(r"^(sternum|manubrium|xiphoid|sternebra)")
_SPINE_RE = re.compile(r"^([CTL]\d{1,2}|spine|vertebra.*|S\d|sacrum)$")


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


# ------------------------------------------------------------------------------------------
# geometry helpers
# ------------------------------------------------------------------------------------------

def boundary_faces(tet_nodes: np.ndarray, n_nodes: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Faces that belong to exactly one tet, outward-oriented, and the owning tet of each
    (geometry.mesh.boundary_triangles; n_nodes is accepted for compatibility)."""
    return boundary_triangles(tet_nodes, return_tets=True)


# a view: (horizontal axis, vertical axis, invert horizontal, invert vertical, toward-viewer axis,
# toward-viewer sign, description)
_VIEWS = {
    "front": (1, 2, False, False, 0, +1, "front view from anterior (+X)"),
    "left": (0, 2, True, False, 1, +1, "side view from the left (+Y)"),
    "right": (0, 2, False, False, 1, -1, "side view from the right (-Y)"),
    "axial": (1, 0, False, False, 2, -1, "axial view from caudal (-Z)"),
}
_AXIS_LABEL = {0: "X anterior [mm]", 1: "Y left [mm]", 2: "Z cranial [mm]"}


def _setup_axes(ax, view: str, lo: np.ndarray, hi: np.ndarray, title: str, pad: float = 0.04):
    h, v, inv_h, inv_v, *_ = _VIEWS[view]
    span = np.maximum(hi - lo, 1e-9)
    ax.set_xlim(lo[h] - pad * span[h], hi[h] + pad * span[h])
    ax.set_ylim(lo[v] - pad * span[v], hi[v] + pad * span[v])
    if inv_h:
        ax.invert_xaxis()
    if inv_v:
        ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set_xlabel(_AXIS_LABEL[h])
    ax.set_ylabel(_AXIS_LABEL[v])
    ax.set_title(title, fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.4)


def _part_colour(name: str, i: int):
    import matplotlib.colors as mcolors

    if name in PART_COLOURS:
        return mcolors.to_rgb(PART_COLOURS[name])
    for key, c in PART_COLOURS.items():
        if name.startswith(key):
            return mcolors.to_rgb(c)
    if _RIB_RE.match(name) or _STERN_RE.match(name) or _SPINE_RE.match(name):
        return mcolors.to_rgb(BONE_COLOUR)
    import matplotlib

    return matplotlib.colormaps["tab20"](i % 20)[:3]


def _draw_surface(ax, x_mm, faces, face_part, part_rgb, view, max_faces, rng, shade_strength=0.55):
    """Painter's algorithm; returns the number of faces drawn."""
    from matplotlib.collections import PolyCollection

    h, v, _, _, d, sgn, _ = _VIEWS[view]
    p = x_mm[faces]  # (m, 3, 3)
    nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 0
    facing = ok & (sgn * nrm[:, d] > 0)
    idx = np.flatnonzero(facing)
    if len(idx) > max_faces:
        idx = np.sort(rng.choice(idx, max_faces, replace=False))
    if len(idx) == 0:
        return 0
    light = np.zeros(3)
    light[d] = sgn
    light[v] += 0.5
    light[h] += 0.3
    light /= np.linalg.norm(light)
    lam = np.abs(nrm[idx] @ light) / ln[idx]
    shade = 1.0 - shade_strength + shade_strength * lam
    rgb = np.clip(part_rgb[face_part[idx]] * shade[:, None], 0, 1)
    depth = sgn * p[idx, :, d].mean(axis=1)
    order = np.argsort(depth, kind="stable")  # far first
    verts = p[idx][order][:, :, [h, v]]
    col = rgb[order]
    pc = PolyCollection(verts, facecolors=col, edgecolors=col, linewidths=0.25, antialiased=False)
    ax.add_collection(pc)
    return len(idx)


def _save(fig, path: Path, dpi: int) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return path


def _legend_parts(ax, names, rgb, present):
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=rgb[i], edgecolor="k", lw=0.3, label=n) for i, n in enumerate(names)
               if present[i]]
    # merge bones in one entry when there are many
    bones = [h for h in handles if _RIB_RE.match(h.get_label()) or _SPINE_RE.match(h.get_label())]
    if len(bones) > 4:
        handles = [h for h in handles if h not in bones] + [
            Patch(facecolor=BONE_COLOUR, edgecolor="k", lw=0.3, label=f"bones ({len(bones)} parts)")]
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.85)


def _union_nodes(mesh: TetMesh, pattern: re.Pattern) -> np.ndarray:
    ids = [np.asarray(b.body_nodes) for k, b in mesh.bodies.items() if pattern.search(k)]
    ids += [np.asarray(v) for k, v in mesh.node_sets.items() if pattern.search(k)]
    for pid, k in enumerate(mesh.part_names):
        if pattern.search(k):
            ids.append(mesh.tet_nodes[mesh.tet_part == pid].ravel())
    return np.unique(np.concatenate(ids)).astype(np.int64) if ids else np.zeros(0, np.int64)


def _rib_groups(mesh: TetMesh) -> dict[str, np.ndarray]:
    from ..io.info import rib_nodes

    return rib_nodes(mesh)


# ------------------------------------------------------------------------------------------
# figures
# ------------------------------------------------------------------------------------------

def _fig_for(views, lo, hi, width_in=6.0, max_h_in=8.0):
    plt = _plt()
    ratios = []
    for view in views:
        h, v = _VIEWS[view][:2]
        span = np.maximum(hi - lo, 1e-9)
        ratios.append(span[v] / span[h])
    n = len(views)
    height = min(max_h_in, max(2.5, width_in * max(ratios))) + 0.9
    fig, axes = plt.subplots(1, n, figsize=(width_in * n, height), squeeze=False)
    return fig, axes[0]


def _model_views(mesh, x_mm, out_dir, dpi, max_faces, rng, title_prefix) -> list[Path]:
    plt = _plt()
    names = list(mesh.part_names)
    rgb = np.array([_part_colour(n, i) for i, n in enumerate(names)]).reshape(-1, 3)
    faces, owner = boundary_faces(mesh.tet_nodes, mesh.n_nodes)
    fpart = mesh.tet_part[owner]
    lo, hi = x_mm.min(0), x_mm.max(0)
    out = []
    for view, fname, what in (("front", "model_front.png", "outer surface"),
                              ("left", "model_side.png", "outer surface")):
        fig, (ax,) = _fig_for([view], lo, hi, width_in=7.0)
        n = _draw_surface(ax, x_mm, faces, fpart, rgb, view, max_faces, rng)
        present = np.zeros(len(names), bool)
        present[np.unique(fpart)] = True
        _setup_axes(ax, view, lo, hi, f"{title_prefix}: {what}, {_VIEWS[view][6]}\n"
                                      f"boundary faces of {mesh.n_tets} tets coloured by part "
                                      f"({n} faces drawn)")
        _legend_parts(ax, names, rgb, present)
        fig.text(0.01, 0.005, FRAME_NOTE, fontsize=7, color="0.3")
        fig.tight_layout()
        out.append(_save(fig, out_dir / fname, dpi))
        plt.close(fig)
    # sections: parasagittal through the right lung (or the midline) seen from +Y, and coronal
    # through the lungs (or the body's mid-depth) seen from +X; the near part is removed
    cen = x_mm[mesh.tet_nodes].mean(axis=1)
    lung = np.isin(mesh.tet_part, [i for i, n in enumerate(names) if n.startswith("lung")])
    body = ~np.isin(mesh.tet_part, [i for i, n in enumerate(names) if n.startswith("mattress")])
    if lung.any() and (lung & (cen[:, 1] < 0)).any():
        y_cut = float(np.median(cen[lung & (cen[:, 1] < 0), 1]))
        y_what = f"parasagittal cut through the right lung at Y = {y_cut:.0f} mm"
    else:
        y_cut = float(np.median(cen[body, 1])) if body.any() else 0.5 * (lo[1] + hi[1])
        y_what = f"sagittal cut at Y = {y_cut:.0f} mm"
    ref = lung if lung.any() else body
    x_cut = float(np.median(cen[ref, 0])) if ref.any() else 0.5 * (lo[0] + hi[0])
    for keep, view, fname, what in (
            (cen[:, 1] < y_cut, "left", "model_section.png", y_what + " (tets with Y < cut)"),
            (cen[:, 0] < x_cut, "front", "model_coronal.png",
             f"coronal cut through the lungs at X = {x_cut:.0f} mm (tets with X < cut)")):
        sub = np.flatnonzero(keep)
        if not len(sub):
            continue
        f2, o2 = boundary_faces(mesh.tet_nodes[sub], mesh.n_nodes)
        p2 = mesh.tet_part[sub][o2]
        fig, (ax,) = _fig_for([view], lo, hi, width_in=7.0)
        n = _draw_surface(ax, x_mm, f2, p2, rgb, view, max_faces, rng, shade_strength=0.25)
        present = np.zeros(len(names), bool)
        present[np.unique(p2)] = True
        _setup_axes(ax, view, lo, hi, f"{title_prefix}: {what},\n"
                                      f"{_VIEWS[view][6]}, coloured by part ({n} faces drawn)")
        _legend_parts(ax, names, rgb, present)
        fig.text(0.01, 0.005, FRAME_NOTE, fontsize=7, color="0.3")
        fig.tight_layout()
        out.append(_save(fig, out_dir / fname, dpi))
        plt.close(fig)
    return out


def _scatter_depth(ax, pts, view, **kw):
    h, v, _, _, d, sgn, _ = _VIEWS[view]
    if len(pts) == 0:
        return None
    o = np.argsort(sgn * pts[:, d], kind="stable")
    c = kw.pop("c", None)
    if c is not None and np.ndim(c) > 0 and len(c) == len(pts):
        c = np.asarray(c)[o]
    return ax.scatter(pts[o, h], pts[o, v], c=c, **kw)


def _bone_layers(mesh: TetMesh, x_mm: np.ndarray):
    ribs = _rib_groups(mesh)
    cart = _union_nodes(mesh, _CART_RE)
    stern = _union_nodes(mesh, _STERN_RE)
    spine = _union_nodes(mesh, _SPINE_RE)
    return ribs, cart, stern, spine


def _marker_size(n_pts: int, base: float) -> float:
    return float(np.clip(base * (3000.0 / max(n_pts, 1)) ** 0.5, 0.5, base * 2))


def _curve_order(pts: np.ndarray) -> np.ndarray | None:
    """An ordering of points that lie on one open curve (greedy nearest neighbour from an end),
    or None when they do not look like a curve (a solid bone's nodes): then only dots are drawn."""
    n = len(pts)
    if n < 3 or n > 600:
        return None
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    nn = d.min(axis=1)
    # curve test: almost every point has at most two neighbours within 1.8x its NN distance
    close = (d <= 1.8 * nn[:, None]).sum(axis=1)
    if (close > 2).mean() > 0.1:
        return None
    start = int(np.argmax(np.linalg.norm(pts - pts.mean(0), axis=1)))
    order, seen = [start], np.zeros(n, bool)
    seen[start] = True
    for _ in range(n - 1):
        row = np.where(seen, np.inf, d[order[-1]])
        j = int(np.argmin(row))
        order.append(j)
        seen[j] = True
    step = np.linalg.norm(np.diff(pts[order], axis=0), axis=1)
    if step.max() > 3.0 * np.median(step):
        return None
    return np.asarray(order)


def _draw_cage(ax, mesh, x_mm, view, ribs, cart, stern, spine, faint=False, legend=True):
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    n_all = sum(len(v) for v in ribs.values()) + len(cart) + len(stern) + len(spine)
    s = _marker_size(n_all, 6.0)
    alpha = 0.25 if faint else 0.9
    handles = []
    if ribs:
        pts = np.concatenate([x_mm[ids] for ids in ribs.values()])
        num = np.concatenate([np.full(len(ids), int(_RIB_RE.match(k).group(1))) for k, ids in ribs.items()])
        h, v = _VIEWS[view][:2]
        for k, ids in ribs.items():  # ribs whose nodes are stored along the curve: draw the curve
            o = _curve_order(x_mm[ids])
            if o is not None:
                r = int(_RIB_RE.match(k).group(1))
                ax.plot(x_mm[ids[o], h], x_mm[ids[o], v], lw=1.4 if not faint else 0.8,
                        color="0.6" if faint else cmap((r - 1) / 11), alpha=alpha, zorder=1)
        if faint:
            _scatter_depth(ax, pts, view, c="0.55", s=s, alpha=alpha, lw=0)
        else:
            sc = _scatter_depth(ax, pts, view, c=num, cmap=cmap, vmin=1, vmax=12, s=s, alpha=alpha, lw=0)
            handles.append(("ribs", sc))
    if len(cart):
        sc = _scatter_depth(ax, x_mm[cart], view, c=CARTILAGE_COLOUR if not faint else "0.7", s=s, alpha=alpha, lw=0,
                            label="costal cartilage")
        handles.append(("cartilage", sc))
    if len(stern):
        sc = _scatter_depth(ax, x_mm[stern], view, c="#a50f15" if not faint else "0.5", s=s, alpha=alpha,
                            lw=0, label="sternum")
        handles.append(("sternum", sc))
    if len(spine):
        sc = _scatter_depth(ax, x_mm[spine], view, c="0.25" if not faint else "0.6", s=s, alpha=alpha, lw=0,
                            label="spine (vertebrae)")
        handles.append(("spine", sc))
    return handles


def _ribcage_figure(mesh, x_mm, out_dir, dpi, title_prefix) -> Path | None:
    plt = _plt()
    ribs, cart, stern, spine = _bone_layers(mesh, x_mm)
    if not ribs and not len(stern) and not len(spine):
        return None
    ids = np.unique(np.concatenate([*ribs.values(), cart, stern, spine]).astype(np.int64))
    lo, hi = x_mm[ids].min(0), x_mm[ids].max(0)
    views = ["front", "right", "axial"]
    fig, axes = _fig_for(views, lo, hi, width_in=5.2)
    h_, v_ = [], []
    for ax, view in zip(axes, views):
        handles = _draw_cage(ax, mesh, x_mm, view, ribs, cart, stern, spine)
        h, v, _, _, d, sgn, _ = _VIEWS[view]
        # joint centres
        cv = [j.joint_origin * 1e3 for j in mesh.joints if j.kind == "costovertebral"]
        if cv:
            cv = np.array(cv)
            ax.scatter(cv[:, h], cv[:, v], marker="x", c="k", s=14, lw=0.8, label="costovertebral joints")
        # recording points
        rec = {k: x_mm[i] for k, i in mesh.landmarks.items()
               if k in ("manubrium", "mid_sternum", "xiphoid")}
        for k, p in rec.items():
            ax.scatter([p[h]], [p[v]], marker="*", s=70, c="gold", edgecolors="k", lw=0.6, zorder=5)
            if view != "axial":
                ax.annotate(k, (p[h], p[v]), fontsize=6, xytext=(4, 2), textcoords="offset points")
        _setup_axes(ax, view, lo, hi, f"{_VIEWS[view][6]}")
        h_.append(handles)
    from matplotlib.lines import Line2D

    leg = []
    if ribs:
        import matplotlib

        cm = matplotlib.colormaps["viridis"]
        nums = sorted({int(_RIB_RE.match(k).group(1)) for k in ribs})
        for r in (nums[0], nums[len(nums) // 2], nums[-1]) if len(nums) > 2 else nums:
            leg.append(Line2D([], [], ls="", marker="o", color=cm((r - 1) / 11), label=f"rib {r}"))
    if len(cart):
        leg.append(Line2D([], [], ls="", marker="o", color=CARTILAGE_COLOUR, label="costal cartilage"))
    if len(stern):
        leg.append(Line2D([], [], ls="", marker="o", color="#a50f15", label="sternum"))
    if len(spine):
        leg.append(Line2D([], [], ls="", marker="o", color="0.25", label="spine"))
    if any(j.kind == "costovertebral" for j in mesh.joints):
        leg.append(Line2D([], [], ls="", marker="x", color="k", label="costovertebral joint"))
    if any(k in mesh.landmarks for k in ("manubrium", "mid_sternum", "xiphoid")):
        leg.append(Line2D([], [], ls="", marker="*", color="gold", markeredgecolor="k",
                          label="sternum recording points"))
    axes[0].legend(handles=leg, loc="lower left", fontsize=7, framealpha=0.85)
    n_ribs = len(ribs)
    fig.suptitle(f"{title_prefix}: rib cage ({n_ribs} ribs, colour = rib number 1 (dark) to 12 (yellow)), "
                 f"costal cartilage, sternum and spine; bone nodes", fontsize=10)
    fig.text(0.01, 0.005, FRAME_NOTE, fontsize=7, color="0.3")
    fig.tight_layout(rect=(0, 0.02, 1, 0.95))
    path = _save(fig, out_dir / "ribcage.png", dpi)
    plt.close(fig)
    return path


def _springs_figure(mesh, x_mm, out_dir, dpi, title_prefix) -> Path | None:
    if mesh.n_springs == 0:
        return None
    plt = _plt()
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    ribs, cart, stern, spine = _bone_layers(mesh, x_mm)
    ends = x_mm[mesh.spring_nodes]  # (s, 2, 3)
    cage = np.concatenate([*ribs.values(), cart, stern, spine, mesh.spring_nodes.ravel()]).astype(np.int64)
    lo, hi = x_mm[cage].min(0), x_mm[cage].max(0)
    views = [("front", None), ("left", +1), ("right", -1)]
    fig, axes = _fig_for([v for v, _ in views], lo, hi, width_in=5.2)
    others = iter(c for c in ("#7f7f7f", "#e377c2", "#bcbd22", "#9467bd", "#8c564b")
                  if c not in SPRING_COLOURS.values())
    colours = {n: SPRING_COLOURS.get(n) or next(others, "#7f7f7f") for n in mesh.spring_set_names}
    counts = np.bincount(mesh.spring_set, minlength=len(mesh.spring_set_names))
    for ax, (view, side) in zip(axes, views):
        h, v, _, _, d, sgn, desc = _VIEWS[view]
        rsel = {k: i for k, i in ribs.items()
                if side is None or k.endswith("_left" if side > 0 else "_right")}
        _draw_cage(ax, mesh, x_mm, view, rsel, cart, stern, spine, faint=True)
        for sid, name in enumerate(mesh.spring_set_names):
            sel = mesh.spring_set == sid
            if side is not None:
                sel &= mesh.spring_side == side
            seg = ends[sel]
            if not len(seg):
                continue
            seg = seg[np.argsort(sgn * seg[:, :, d].mean(axis=1))]
            ax.add_collection(LineCollection(seg[:, :, [h, v]], colors=colours[name], linewidths=0.9))
        which = "both sides" if side is None else ("left side only" if side > 0 else "right side only")
        _setup_axes(ax, view, lo, hi, f"{desc}, {which}")
    leg = [Line2D([], [], color=colours[n], lw=2, label=f"{n} ({int(c)})")
           for n, c in zip(mesh.spring_set_names, counts)]
    leg.append(Line2D([], [], ls="", marker="o", color="0.55", label="rib cage nodes"))
    axes[0].legend(handles=leg, loc="lower left", fontsize=7, framealpha=0.85)
    fig.suptitle(f"{title_prefix}: muscle springs ({mesh.n_springs}) coloured by set",
                 fontsize=10)
    fig.text(0.01, 0.005, FRAME_NOTE, fontsize=7, color="0.3")
    fig.tight_layout(rect=(0, 0.02, 1, 0.95))
    path = _save(fig, out_dir / "springs.png", dpi)
    plt.close(fig)
    return path


def render_mesh(mesh: TetMesh, out_dir: str | os.PathLike, dpi: int = 110, max_faces: int = 40000,
                title: str | None = None, seed: int = 0) -> list[Path]:
    """Write the PNGs listed in the module docstring into out_dir; return their paths.

    dpi: resolution; max_faces: the most surface triangles drawn per view (random subsample
    beyond, seeded, so the output is deterministic); title: a prefix for the titles (default:
    the mesh's meta 'resolution' or 'mesh').
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    x_mm = np.asarray(mesh.node_x, np.float64) * 1e3
    rng = np.random.default_rng(seed)
    prefix = title or (f"{mesh.meta['resolution']} mesh" if "resolution" in mesh.meta else "mesh")
    out: list[Path] = []
    if mesh.n_tets:
        out += _model_views(mesh, x_mm, out_dir, dpi, max_faces, rng, prefix)
    p = _ribcage_figure(mesh, x_mm, out_dir, dpi, prefix)
    if p is not None:
        out.append(p)
    p = _springs_figure(mesh, x_mm, out_dir, dpi, prefix)
    if p is not None:
        out.append(p)
    return out
