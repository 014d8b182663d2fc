"""PNG plots of the muscle activation law (the paper's activation figure): A(t) per spring set,
and the force-length curves f_a(λ) and F_PE(λ) of the Hill model (STUDY.md §3)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..model.muscles import MuscleConfig, SET_NAMES, ActivationSchedule, hill_active_fl, hill_passive
from ..muscle_sets import colours
from .plots import _plt, _save


def plot_activation_curves(config: MuscleConfig, path: str | Path, base_dir=None) -> Path:
    """A(t) of every configured set over the breath, in ms from the start of breathing; sets with
    the same A(t) share one line, labelled with all their names."""
    plt = _plt()
    tm = config.timing
    names = list(config.curves) or list(SET_NAMES)
    sched = ActivationSchedule(names, config, base_dir)
    t = tm.start_s + np.linspace(0.0, tm.breath_s, 801)
    fig, ax = plt.subplots(figsize=(7, 4.6), dpi=120)
    styles = ["-", "--", "-.", ":"]
    col = colours()  # each declared set's colour, as in springs.png
    # sets that share one curve are one line with all their names: drawn one over another, all
    # but the top one would be hidden
    groups: list[tuple[list[str], np.ndarray]] = []
    for n in names:
        a = sched.value(n, t)
        for members, curve in groups:
            if np.allclose(curve, a, atol=1e-9):
                members.append(n)
                break
        else:
            groups.append(([n], a))
    for k, (members, a) in enumerate(groups):
        roles = sorted({config.curves[n].role for n in members if n in config.curves})
        ax.plot((t - tm.start_s) * 1e3, a, styles[k % 4], lw=2.2, color=col.get(members[0]),
                label=", ".join(members) + (f" ({', '.join(roles)})" if roles else ""))
    ti_ms = tm.t_insp_s * 1e3
    ax.axvline(ti_ms, color="0.4", ls="--", lw=1)
    ax.text(ti_ms / 2, 1.04, "inspiration", ha="center", fontsize=9)
    ax.text(ti_ms + (tm.breath_s * 1e3 - ti_ms) / 2, 1.04, "expiration", ha="center", fontsize=9)
    ax.set_xlim(0, tm.breath_s * 1e3)
    ax.set_ylim(-0.02, 1.12)
    ax.set_xlabel("time from the start of breathing [ms]")
    ax.set_ylabel("activation A(t) [-]")
    ax.set_title("Muscle activation A(t) per set (quintic rise and relaxation)")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, Path(path))  # atomic, like every other picture


def plot_force_length(config: MuscleConfig, path: str | Path) -> Path:
    """f_a(λ) (eq. 3) and F_PE(λ)/F_max (eq. 4) against stretch, with F_max and the peak marked."""
    plt = _plt()
    h = config.hill
    lam = np.linspace(0.2, 2.2, 801)
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    ax.plot(lam, hill_active_fl(lam, h.C_sh), lw=2, label=f"active f_a(λ), C_sh = {h.C_sh:g}")
    ax.plot(lam, hill_passive(lam, h.F_max, h.C_PE) / h.F_max, lw=2,
            label=f"passive F_PE(λ) / F_max, C_PE = {h.C_PE:g}")
    ax.plot([1.0], [1.25], "k.", ms=8)
    ax.annotate("peak 1.25 at λ = 1", (1.0, 1.25), (1.05, 1.35), fontsize=8)
    lam_fmax = 1.0 + 1.05 / h.C_PE * np.log(np.expm1(h.C_PE) + 1.0)  # F_PE = F_max
    ax.axvline(lam_fmax, color="0.5", ls=":", lw=1)
    ax.annotate(f"F_PE = F_max at λ = {lam_fmax:.2f}", (lam_fmax, 1.0), (1.5, 1.3), fontsize=8,
                arrowprops=dict(arrowstyle="->", lw=0.8))
    ax.text(0.3, 0.05, "F_PE = 0 for λ ≤ 1", fontsize=8)
    ax.set_xlabel("stretch λ = l / l0 [-]")
    ax.set_ylabel("normalised force [-]")
    ax.set_ylim(0, 1.6)
    ax.set_title(f"Hill force-length laws (F_max = {h.F_max:g} N)")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, Path(path))  # atomic, like every other picture
