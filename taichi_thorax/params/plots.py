"""The pictures of the parameter studies: outputs against a swept parameter, Morris mu*-sigma
and ranking, and a calibration's history."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..render.plots import _plt, _save


def _short(key: str) -> str:
    for prefix in ("materials.", "protocol.", "muscles.curves.", "bodies."):
        key = key.removeprefix(prefix)
    return key.replace("markers.", "marker ")


def plot_sweep(path: Path, table, x_key: str, y_keys: list[str]) -> Path:
    """One panel per output against the swept parameter `x_key` (categories for text values);
    the cases that share the other parameters' values make one line, labelled by them."""
    plt = _plt()
    rows = [r for r in table.rows.values() if r["status"] == "finished"]
    xs_raw = [r.get(x_key, "") for r in rows]
    try:
        xs = np.array([float(v) for v in xs_raw])
        labels = None
    except (TypeError, ValueError):
        cats = list(dict.fromkeys(map(str, xs_raw)))
        xs, labels = np.array([cats.index(str(v)) for v in xs_raw], float), cats
    others = [k for k in table.params if k != x_key]
    groups: dict[tuple, list[int]] = {}
    for i, r in enumerate(rows):
        groups.setdefault(tuple(str(r.get(k, "")) for k in others), []).append(i)
    n = max(1, len(y_keys))
    fig, axes = plt.subplots(1, n, figsize=(3.8 * n, 3.3), squeeze=False)
    for ax, key in zip(axes[0], y_keys):
        ys = np.array([float(r.get(key, math.nan)) if r.get(key) not in ("", None) else math.nan for r in rows])
        for g, idx in groups.items():
            idx = np.array(idx)[np.argsort(xs[idx], kind="stable")]
            label = ", ".join(f"{_short(k)}={v}" for k, v in zip(others, g)) or None
            ax.plot(xs[idx], ys[idx], "o-", label=label)
        ax.set_xlabel(_short(x_key))
        ax.set_title(_short(key), fontsize=9)
        ax.grid(alpha=0.3)
        if labels is not None:
            ax.set_xticks(range(len(labels)), labels)
    if others and len(groups) <= 12:
        axes[0, -1].legend(fontsize=7, loc="best")
    fig.suptitle(f"sweep: {len(rows)} finished cases of {len(table.rows)}", fontsize=10)
    return _save(fig, path)


def plot_morris(out: Path, result: dict, outputs: list[str]) -> list[Path]:
    """morris_mu_sigma.png: sigma against mu* per output (a parameter right of the others
    matters; one above the sigma = mu* line acts non-linearly or in interaction);
    morris_ranking.png: the overall score (mean of mu* / the output's largest mu*)."""
    plt = _plt()
    paths = []
    if outputs:
        n = len(outputs)
        cols = min(3, n)
        rows = math.ceil(n / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.9 * rows), squeeze=False,
                                 constrained_layout=True)
        for ax, key in zip(axes.ravel(), outputs):
            per = result["outputs"][key]
            names = list(per)
            mu = np.array([per[p]["mu_star"] for p in names])
            sg = np.array([per[p]["sigma"] for p in names])
            ax.scatter(mu, sg, color="tab:blue", zorder=3)
            # the parameters that matter are named; those near the origin would only overprint
            for p, a, b in zip(names, mu, sg):
                if a >= 0.1 * mu.max():
                    ax.annotate(_short(p), (a, b), fontsize=7, xytext=(3, 3), textcoords="offset points")
            xmax = max(float(mu.max()), 1e-30) * 1.35
            ymax = max(float(sg.max()), 1e-30) * 1.25
            ax.plot([0, xmax], [0, xmax], ":", color="grey", lw=1, label="sigma = mu*")
            ax.set_xlim(0, xmax)
            ax.set_ylim(0, ymax)
            ax.set_xlabel("mu* (output change over the range)")
            ax.set_ylabel("sigma")
            ax.set_title(_short(key), fontsize=9)
            ax.grid(alpha=0.3)
        for ax in axes.ravel()[n:]:
            ax.set_visible(False)
        fig.suptitle("Morris screening: mu* (importance) and sigma (interaction / non-linearity)", fontsize=10)
        paths.append(_save(fig, out / "morris_mu_sigma.png"))
    rank = result["ranking"]
    fig, ax = plt.subplots(figsize=(6.5, 0.45 * len(rank) + 1.2), constrained_layout=True)
    names = [_short(r["parameter"]) for r in rank][::-1]
    ax.barh(names, [r["score"] for r in rank][::-1], color="tab:blue")
    ax.set_xlabel(f"mean over {len(result['outputs'])} outputs of mu* / the output's largest mu*")
    ax.set_xlim(0, 1.0)
    ax.set_title("parameter ranking (Morris)", fontsize=10)
    ax.grid(axis="x", alpha=0.3)
    paths.append(_save(fig, out / "morris_ranking.png"))
    return paths


def plot_history(path: Path, trials, params: list[str]) -> Path:
    """The objective of each complete trial and the best so far (log scale), and each parameter
    against the trial number."""
    plt = _plt()
    num = np.array([t.number for t in trials])
    val = np.array([t.value for t in trials], float)
    order = np.argsort(num)
    num, val = num[order], val[order]
    n = 1 + len(params)
    fig, axes = plt.subplots(1, n, figsize=(3.8 * n, 3.2), squeeze=False)
    ax = axes[0, 0]
    floor = max(float(np.min(val[val > 0])) if np.any(val > 0) else 1e-12, 1e-12) * 0.5
    ax.semilogy(num, np.maximum(val, floor), "o", ms=3, color="tab:blue", label="trial")
    ax.semilogy(num, np.maximum(np.minimum.accumulate(val), floor), "-", color="tab:red", label="best so far")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective (sum of weighted z^2)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    best = int(np.argmin(val))
    for ax, key in zip(axes[0, 1:], params):
        v = np.array([trials[i].params[key] for i in order])
        ax.plot(num, v, "o", ms=3, color="tab:blue")
        ax.plot(num[best], v[best], "*", ms=12, color="tab:red")
        ax.set_xlabel("trial")
        ax.set_title(_short(key), fontsize=9)
        ax.grid(alpha=0.3)
    fig.suptitle(f"calibration: {len(trials)} trials, best {val[best]:.3g} at trial {num[best]}", fontsize=10)
    return _save(fig, path)
