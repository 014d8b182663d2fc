"""Files of a rib experiment: summary.json, ribs.csv, histories.csv and the pictures (atomic)."""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_write_json, atomic_write_text


def ribs_csv(summary: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["rib", "y_mm", "y_left_mm", "y_right_mm", "pump_deg", "bucket_deg"])
    for k, r in summary["ribs"].items():
        w.writerow([k, *(f"{r[c]:.4f}" for c in ("y_mm", "y_left_mm", "y_right_mm", "pump_deg", "bucket_deg"))])
    for k, v in summary["sternum_x_mm"].items():
        w.writerow([f"sternum_{k}_x_mm", f"{v:.4f}", "", "", "", ""])
    return buf.getvalue()


def cartilage_stress(asm) -> tuple[np.ndarray, np.ndarray, str]:
    """(tets (k, 4), von Mises [Pa] (k,), source) of the costal cartilage at the current state:
    with segments (model.cartilage) each replaced tet gets the largest stress of the beam that
    spans it, from its joint's load; with tets, the tets' own stress."""
    seg = asm.segmented
    if seg is not None:
        rb = asm.bodies
        load = rb.joints.outputs()["joint_load"]
        return seg.removed_tet_nodes, seg.tet_von_mises(rb.bm.joint_names, load), "beam sections of the segments"
    m = asm.model
    if "cartilage" not in m.part_names:
        return np.zeros((0, 4), np.int32), np.zeros(0), ""
    sel = m.tet_part == m.part_names.index("cartilage")
    return m.tet_nodes[sel], asm.solver.tets.von_mises()[sel], "tets"


def write_ribs_outputs(out: Path, summary: dict, asm, histories=None) -> list[Path]:
    """summary.json, ribs.csv, histories.csv (histories: its (times, stages, columns), from
    ribs.ribs_history), displacement and angle plots, cartilage stress view."""
    from ..render.plots import _plt, _save, element_views
    from .histories import history_csv

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "ribs.csv", ribs_csv(summary))
    if histories is not None:
        atomic_write_text(out / "histories.csv", history_csv(*histories))
    plt = _plt()
    ribs = sorted(summary["ribs"], key=int)
    k = np.array([int(r) for r in ribs])
    pics = []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    st = summary["sternum_x_mm"]
    axes[0].bar(list(st), list(st.values()), color="tab:red")
    axes[0].set_ylabel("X (antero-posterior) displacement [mm]")
    axes[0].set_title("sternum: pump-handle motion")
    axes[1].bar(k, [summary["ribs"][r]["y_mm"] for r in ribs], color="tab:blue")
    axes[1].set_xlabel("rib")
    axes[1].set_xticks(k)
    axes[1].set_ylabel("outward lateral displacement [mm]")
    axes[1].set_title("lateral-most rib point: bucket-handle motion (mean L/R)")
    for ax in axes:
        ax.axhline(0, color="k", lw=0.7)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Rib experiment: {summary['activate']} activated, flare {'on' if summary['flare'] else 'off'}")
    pics.append(_save(fig, out / "displacements.png"))
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(k, [summary["ribs"][r]["pump_deg"] for r in ribs], "o-", label="pump-handle (XZ), model")
    ax.plot(k, [summary["ribs"][r]["bucket_deg"] for r in ribs], "s-", label="bucket-handle (YZ), model")
    wk = sorted(summary["wilson_1987"], key=int)
    ax.plot([int(r) for r in wk], [summary["wilson_1987"][r]["pump_deg"] for r in wk], "o", mfc="none", ms=10,
            color="tab:blue", label="pump, Wilson 1987 (FRC-TLC)")
    ax.plot([int(r) for r in wk], [summary["wilson_1987"][r]["bucket_deg"] for r in wk], "s", mfc="none", ms=10,
            color="tab:orange", label="bucket, Wilson 1987 (FRC-TLC)")
    ax.set_xlabel("rib")
    ax.set_xticks(k)
    ax.set_ylabel("largest rotation [deg]")
    ax.axhline(0, color="k", lw=0.7)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Rib rotation angles against measured data")
    pics.append(_save(fig, out / "angles_vs_wilson1987.png"))
    tets, vm, how = cartilage_stress(asm)
    if len(tets):
        x = asm.solver.positions().astype(np.float64)
        bones = [b.body_nodes for name, b in asm.mesh.bodies.items()
                 if name.startswith("rib") or name in ("sternum", "manubrium")]
        pics.append(element_views(x, tets, vm * 1e-3, "von Mises stress [kPa]", out / "cartilage_stress.png",
                                  f"Costal cartilage von Mises stress at full {summary['activate']} activation "
                                  f"({how}); ribs and sternum in grey",
                                  context_points=x[np.concatenate(bones)] if bones else None))
        summary["cartilage_von_mises_kPa"] = {"max": float(vm.max() * 1e-3), "mean": float(vm.mean() * 1e-3),
                                              "from": how}
    summary["pictures"] = [p.name for p in pics]
    atomic_write_json(out / "summary.json", summary)
    return pics
