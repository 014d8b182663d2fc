"""Breath pictures beside the marker charts: the presets against the experiment, the compartment
volumes over the breath, and the mid-sagittal section at end-inspiration (STUDY.md §4.3, §5)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .plots import _plt, _save, marker_axes

PRESET_COLOURS = ("tab:blue", "tab:green", "tab:purple", "tab:brown")


def preset_bars(comparisons: dict[str, list[dict]], path: Path, title: str = "") -> Path:
    """One bar per preset and the experiment (mean, SD over the subjects) per marker and component.

    comparisons: {preset name: summary.json `comparison` rows}."""
    plt = _plt()
    names = list(comparisons)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    w = 0.8 / (len(names) + 1)
    for ax, comp in zip(axes, ("normal", "tangential")):
        exp = None
        for k, name in enumerate(names):
            rs = [r for r in comparisons[name] if r["component"] == comp]
            m = np.arange(len(rs))
            ax.bar(m - 0.4 + (k + 0.5) * w, [r["simulated_mm"] for r in rs], w, label=name,
                   color=PRESET_COLOURS[k % len(PRESET_COLOURS)])
            if exp is None and rs and rs[0].get("exp_mean_mm") is not None:
                exp = rs
        if exp is not None:
            m = np.arange(len(exp))
            ax.bar(m - 0.4 + (len(names) + 0.5) * w, [r["exp_mean_mm"] for r in exp], w,
                   yerr=[r["exp_sd_mm"] for r in exp], capsize=2, color="tab:orange",
                   label="experiment (mean, SD over 10 subjects)")
            ax.set_xticks(m, [r["marker"] for r in exp])
        marker_axes(ax, comp)
    axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title or "Breathing amplitude by preset, end-expiration to end-inspiration")
    return _save(fig, path)


VOLUME_COLUMNS = (("lung_volume_ml", "lung"), ("rcp_volume_ml", "RCp (pulmonary rib cage)"),
                  ("rca_volume_ml", "RCa (abdominal rib cage)"), ("abdomen_volume_ml", "abdomen"))


def volume_histories(times_s: np.ndarray, columns: dict[str, np.ndarray], t_settle_s: float,
                     path: Path, title: str = "") -> Path | None:
    """The lung's and the three compartments' volume change from the settled state [mL] over the
    breath, from histories.csv's columns (None when none of them was recorded)."""
    t = np.asarray(times_s, float)
    sel = t >= t_settle_s - 1e-12
    have = [(c, lab) for c, lab in VOLUME_COLUMNS if c in columns and np.isfinite(np.asarray(columns[c])[sel]).any()]
    if not have or sel.sum() < 2:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    tt = (t[sel] - t_settle_s) * 1e3
    for c, lab in have:
        v = np.asarray(columns[c], float)[sel]
        ax.plot(tt, v - v[np.flatnonzero(np.isfinite(v))[0]], label=lab, lw=2 if c == "lung_volume_ml" else 1.4,
                ls="-" if c != "lung_volume_ml" else "--", color="k" if c == "lung_volume_ml" else None)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("time from the start of breathing [ms]")
    ax.set_ylabel("volume change from the settled state [mL]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "Compartment volumes over the breath (Eulerian, between landmark planes)", fontsize=10)
    return _save(fig, path)


def section_polygons(x: np.ndarray, tets: np.ndarray, value: np.ndarray, axis: int = 1,
                     at: float = 0.0) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """The cut of tets (k, 4) at positions x (n, 3) by the plane x[axis] = at: (polygons, each
    (3 or 4, 3) on the plane, ordered round their centre; their value, the mean of `value` (n,)
    interpolated to their corners; the index of the tet of each). A node on the plane counts as
    above it, so a face on the plane is drawn once, from the tet below (a symmetric mesh has its
    midline nodes on Y = 0)."""
    x = np.asarray(x, float)
    d = x[tets, axis] - at
    cut = np.flatnonzero((d.min(axis=1) < 0) & (d.max(axis=1) >= 0))
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    polys, vals, kept = [], [], []
    other = [i for i in range(3) if i != axis]
    for t in cut:
        pts, vs = [], []
        for a, b in pairs:
            da, db = d[t, a], d[t, b]
            if (da < 0) != (db < 0):
                s = da / (da - db)
                na, nb = tets[t, a], tets[t, b]
                pts.append(x[na] + s * (x[nb] - x[na]))
                vs.append(value[na] + s * (value[nb] - value[na]))
        p, first = np.unique(np.round(np.array(pts), 12), axis=0, return_index=True)
        if len(p) < 3:  # the tet touches the plane at a node or an edge only
            continue
        vs = np.asarray(vs)[first]
        c = p[:, other].mean(axis=0)
        order = np.argsort(np.arctan2(p[:, other[1]] - c[1], p[:, other[0]] - c[0]))
        polys.append(p[order])
        vals.append(float(np.mean(vs)))
        kept.append(t)
    return polys, np.array(vals), np.array(kept, np.int64)


def sagittal_section(x: np.ndarray, x_ref: np.ndarray, tets: np.ndarray, tet_part: np.ndarray, part_names,
                     path: Path, title: str, markers: dict | None = None) -> Path:
    """The mid-sagittal section (Y = 0) at positions x [m], coloured by the cranio-caudal
    displacement from x_ref [mm] (blue caudal, red cranial: the dome's descent against the
    cage's rise), beside the same section coloured by part."""
    plt = _plt()
    from matplotlib.collections import PolyCollection

    x, x_ref = np.asarray(x, float), np.asarray(x_ref, float)
    dz = (x[:, 2] - x_ref[:, 2]) * 1e3
    polys, vals, cut = section_polygons(x, np.asarray(tets), dz)
    xz = [p[:, [0, 2]] * 1e3 for p in polys]
    lim = float(np.percentile(np.abs(vals), 99)) if len(vals) else 1.0
    lim = max(lim, 1e-3)
    fig, axes = plt.subplots(1, 2, figsize=(12, 7), gridspec_kw={"wspace": 0.3})
    pc = PolyCollection(xz, array=vals, cmap="RdBu_r", clim=(-lim, lim), edgecolors="face", linewidths=0.2)
    axes[0].add_collection(pc)
    fig.colorbar(pc, ax=axes[0], shrink=0.7, label="cranio-caudal displacement dZ [mm] (+ cranial)",
                 extend="both")
    from .views import _part_colour

    parts = np.asarray(tet_part)[cut]
    cols = [_part_colour(part_names[p], int(p)) for p in parts]
    axes[1].add_collection(PolyCollection(xz, facecolors=cols, edgecolors="face", linewidths=0.2))
    present = sorted(set(parts.tolist()))
    from matplotlib.patches import Patch

    axes[1].legend(handles=[Patch(color=_part_colour(part_names[p], int(p)), label=part_names[p]) for p in present],
                   fontsize=7, loc="lower left")
    for ax, name in zip(axes, ("displacement", "parts")):
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_xlabel("X anterior [mm]")
        ax.set_ylabel("Z cranial [mm]")
        ax.set_title(f"mid-sagittal section (Y = 0): {name}", fontsize=10)
        if markers:
            for k, p in markers.items():
                if abs(p[1]) < 0.03:
                    ax.plot(p[0] * 1e3, p[2] * 1e3, "o", ms=4, color="k")
                    ax.annotate(k, (p[0] * 1e3, p[2] * 1e3), xytext=(4, 2), textcoords="offset points", fontsize=7)
    fig.suptitle(title)
    return _save(fig, path)
