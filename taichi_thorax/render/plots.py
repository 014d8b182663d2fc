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
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xticks(m, [r["marker"] for r in rs])
        ax.set_xlabel("marker")
        ax.set_ylabel(f"{comp} displacement [mm]")
        ax.set_title(f"{comp} (positive: {'outward' if comp == 'normal' else 'cranial'})")
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title or "Breathing amplitude, end-expiration to end-inspiration (* within 1 SD)")
    return _save(fig, path)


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


def state_views(x: np.ndarray, tet_nodes: np.ndarray, tet_part: np.ndarray, part_names, value: np.ndarray,
                value_label: str, path: Path, title: str, max_faces: int = 40000) -> Path:
    """Side (XZ) and front (YZ) views of the boundary faces, coloured by a node value (mm)."""
    plt = _plt()
    from matplotlib.collections import PolyCollection

    from ..geometry.mesh import boundary_triangles

    faces = boundary_triangles(np.asarray(tet_nodes))
    if len(faces) > max_faces:
        faces = faces[np.random.default_rng(0).choice(len(faces), max_faces, replace=False)]
    xm = np.asarray(x) * 1e3
    fv = np.asarray(value)[faces].mean(axis=1)
    vmax = max(float(np.percentile(np.abs(fv), 99)), 1e-6)
    fig, axes = plt.subplots(1, 2, figsize=(12, 6), gridspec_kw={"wspace": 0.35})
    for ax, (a, b, depth, name) in zip(axes, ((0, 2, 1, "side view (X anterior, Z cranial)"),
                                                (1, 2, 0, "front view (Y left, Z cranial)"))):
        order = np.argsort(xm[faces][:, :, depth].mean(axis=1))  # painter's algorithm
        polys = xm[faces[order]][:, :, [a, b]]
        pc = PolyCollection(polys, array=fv[order], cmap="viridis", edgecolors="none",
                            clim=(float(fv.min()) if fv.min() < 0 else 0.0, vmax))
        ax.add_collection(pc)
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_xlabel(["X", "Y", "Z"][a] + " [mm]")
        ax.set_ylabel(["X", "Y", "Z"][b] + " [mm]")
        ax.set_title(name)
    fig.colorbar(pc, ax=axes, shrink=0.7, label=value_label)
    fig.suptitle(title)
    return _save(fig, path)
