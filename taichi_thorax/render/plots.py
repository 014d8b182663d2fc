"""Study plots (matplotlib, Agg: no display): marker bars, marker histories, state views."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.atomic import atomic_path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, dpi: int = 120) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png")
    _plt().close(fig)
    return Path(path)


def marker_bars(rows: list[dict], path: Path, title: str = "") -> Path:
    """The paper's bar chart: simulated vs experimental (mean +- SD over subjects), per marker."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=False)
    for ax, comp in zip(axes, ("normal", "tangential")):
        rs = [r for r in rows if r["component"] == comp]
        m = np.arange(len(rs))
        sim = [r["simulated_mm"] for r in rs]
        ax.bar(m - 0.2, sim, 0.4, label="simulated", color="tab:blue")
        if rs and rs[0].get("exp_mean_mm") is not None:
            ax.bar(m + 0.2, [r["exp_mean_mm"] for r in rs], 0.4, yerr=[r["exp_sd_mm"] for r in rs],
                   capsize=3, label="experiment (mean, SD over 10 subjects)", color="tab:orange")
            for i, r in enumerate(rs):
                if r.get("within_1sd"):
                    ax.annotate("*", (m[i] - 0.2, max(sim[i], 0)), ha="center", va="bottom", fontsize=12)
        ax.set_xticks(m, [r["marker"] for r in rs])
        marker_axes(ax, comp)
    axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title or "Breathing amplitude, end-expiration to end-inspiration (* within 1 SD)")
    return _save(fig, path)


def marker_axes(ax, comp: str) -> None:
    """The labels, zero line and grid of a bar chart of one component (normal | tangential)."""
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("marker")
    ax.set_ylabel(f"{comp} displacement [mm]")
    ax.set_title(f"{comp} (positive: {'outward' if comp == 'normal' else 'cranial'})")
    ax.grid(axis="y", alpha=0.3)


def marker_histories(times_s: np.ndarray, history: np.ndarray, normals: dict, t_settle_s: float,
                     path: Path) -> Path:
    """Normal and tangential displacement of markers 1-8 against time, from the settled state."""
    plt = _plt()
    times_s = np.asarray(times_s)
    sel = times_s >= t_settle_s - 1e-12
    t = (times_s[sel] - t_settle_s) * 1e3
    h = np.asarray(history)[sel]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
    for i, m in enumerate(sorted(normals)):
        d = (h[:, i] - h[0, i]) * 1e3
        ls = "-" if i < 4 else "--"
        axes[0].plot(t, d @ normals[m], ls, label=f"marker {m}")
        axes[1].plot(t, d[:, 2], ls, label=f"marker {m}")
    for ax, name in zip(axes, ("normal (outward)", "tangential (cranial)")):
        ax.set_xlabel("time from the start of breathing [ms]")
        ax.set_ylabel(f"{name} displacement [mm]")
        ax.grid(alpha=0.3)
        ax.axhline(0, color="k", lw=0.6)
    axes[1].legend(fontsize=7, ncol=2)
    fig.suptitle("Skin marker displacements during the breath (1-4 front, 5-8 mid-axillary)")
    return _save(fig, path)


def _colour_scale(values: np.ndarray, label: str, percentile: float = 99.0) -> tuple[float, float, str, str]:
    """(vmin, vmax, label, extend): the scale runs to the `percentile`-th value of |v| so a few
    extreme faces do not wash out the picture; when that cuts the largest values off, the label
    says so and the colour bar gets an arrow (extend='max')."""
    v = np.asarray(values, float)
    vmax = max(float(np.percentile(np.abs(v), percentile)), 1e-6)
    vmin = float(v.min()) if v.min() < 0 else 0.0
    if float(v.max()) > vmax * (1 + 1e-9):
        return vmin, vmax, f"{label}\n(scale clipped at the {percentile:g}th percentile; max {v.max():.4g})", "max"
    return vmin, vmax, label, "neither"


# (horizontal axis, vertical axis, depth axis toward the viewer, title): Z vertical in both, as in
# every view; the side is the left one, where markers 5-8 lie (X anterior then points left)
_STATE_VIEWS = ((0, 2, 1, "side view from the left (X anterior, Z cranial)"),
                (1, 2, 0, "front view from anterior (Y left, Z cranial)"))


def _draw_markers(ax, markers: dict | None, a: int, b: int) -> None:
    for name, p in (markers or {}).items():
        q = np.asarray(p, float) * 1e3
        ax.plot(q[a], q[b], "o", ms=5, mfc="red", mec="white", mew=0.8, zorder=5)
        ax.annotate(str(name), (q[a], q[b]), xytext=(4, 3), textcoords="offset points", fontsize=8,
                    color="red", zorder=6)


def state_views(x: np.ndarray, tet_nodes: np.ndarray, tet_part: np.ndarray, part_names, value: np.ndarray,
                value_label: str, path: Path, title: str, max_faces: int = 40000,
                markers: dict | None = None) -> Path:
    """Side (XZ) and front (YZ) views of the boundary faces, coloured by a node value (mm).

    x: (n_nodes, 3) [m]; value: (n_nodes,); markers: {label: (3,) position [m]} drawn as red dots."""
    plt = _plt()
    from matplotlib.collections import PolyCollection

    from ..geometry.mesh import boundary_triangles

    faces = boundary_triangles(np.asarray(tet_nodes))
    if len(faces) > max_faces:
        faces = faces[np.random.default_rng(0).choice(len(faces), max_faces, replace=False)]
    xm = np.asarray(x) * 1e3
    fv = np.asarray(value)[faces].mean(axis=1)
    vmin, vmax, label, extend = _colour_scale(fv, value_label)
    fig, axes = plt.subplots(1, 2, figsize=(12, 6), gridspec_kw={"wspace": 0.35})
    for ax, (a, b, depth, name) in zip(axes, _STATE_VIEWS):
        order = np.argsort(xm[faces][:, :, depth].mean(axis=1))  # painter's algorithm: far faces first
        polys = xm[faces[order]][:, :, [a, b]]
        pc = PolyCollection(polys, array=fv[order], cmap="viridis", edgecolors="none", clim=(vmin, vmax))
        ax.add_collection(pc)
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_xlabel(["X", "Y", "Z"][a] + " [mm]")
        ax.set_ylabel(["X", "Y", "Z"][b] + " [mm]")
        ax.set_title(name)
        if depth == 1:
            ax.invert_xaxis()
        _draw_markers(ax, markers, a, b)
    fig.colorbar(pc, ax=axes, shrink=0.7, label=label, extend=extend)
    fig.suptitle(title)
    return _save(fig, path)


def element_views(x: np.ndarray, tet_nodes: np.ndarray, tet_value: np.ndarray, value_label: str, path: Path,
                  title: str, context_faces: np.ndarray | None = None,
                  context_points: np.ndarray | None = None) -> Path:
    """Front (YZ) and side (XZ) views of a set of tets, each boundary face coloured by its own
    tet's value (an element quantity such as von Mises stress is not averaged to the nodes),
    shaded by the face's tilt to the viewer so the shape reads, over `context_faces` (other
    boundary triangles) or `context_points` (e.g. the rigid ribs' nodes), drawn light grey behind.

    x: (n_nodes, 3) [m]; tet_nodes: (n, 4); tet_value: (n,); context_faces: (m, 3) node ids;
    context_points: (k, 3) [m]."""
    plt = _plt()
    import matplotlib as mpl
    from matplotlib.collections import PolyCollection

    from ..geometry.mesh import boundary_triangles

    faces, owner = boundary_triangles(np.asarray(tet_nodes), return_tets=True)
    xm = np.asarray(x, float) * 1e3
    fv = np.asarray(tet_value, float)[owner]
    vmin, vmax, label, extend = _colour_scale(fv, value_label)
    cmap, norm = mpl.colormaps["viridis"], mpl.colors.Normalize(vmin, vmax)
    n = np.cross(xm[faces[:, 1]] - xm[faces[:, 0]], xm[faces[:, 2]] - xm[faces[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.5), gridspec_kw={"wspace": 0.3})
    for ax, (a, b, depth, sgn, name) in zip(axes, ((1, 2, 0, +1, "front view from anterior (Y left, Z cranial)"),
                                                   (0, 2, 1, -1, "side view from the right (X anterior, Z cranial)"))):
        if context_faces is not None and len(context_faces):
            cf = np.asarray(context_faces)
            order = np.argsort(sgn * xm[cf][:, :, depth].mean(axis=1))
            ax.add_collection(PolyCollection(xm[cf[order]][:, :, [a, b]], facecolors="0.85", edgecolors="none",
                                             zorder=1))
        if context_points is not None and len(context_points):
            cp = np.asarray(context_points, float) * 1e3
            ax.plot(cp[:, a], cp[:, b], ".", ms=1.5, color="0.7", zorder=1)
        facing = sgn * n[:, depth]
        keep = facing > 0  # the faces that look toward the viewer (closed surfaces: the near side)
        order = np.flatnonzero(keep)[np.argsort(sgn * xm[faces[keep]][:, :, depth].mean(axis=1))]
        rgba = cmap(norm(fv[order]))
        rgba[:, :3] *= (0.55 + 0.45 * facing[order])[:, None]  # Lambert shading, light from the viewer
        ax.add_collection(PolyCollection(xm[faces[order]][:, :, [a, b]], facecolors=rgba, edgecolors="none",
                                         zorder=2))
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_xlabel(["X anterior", "Y left", "Z cranial"][a] + " [mm]")
        ax.set_ylabel(["X anterior", "Y left", "Z cranial"][b] + " [mm]")
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.25, lw=0.4)
    fig.colorbar(mpl.cm.ScalarMappable(norm, cmap), ax=axes, shrink=0.7, label=label, extend=extend)
    fig.suptitle(title)
    return _save(fig, path)
