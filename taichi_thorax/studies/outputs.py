"""Files of the breathing study: markers.csv, summary.json and the pictures (all atomic)."""
from __future__ import annotations

import csv
import io

import numpy as np

from ..io.atomic import atomic_write_json, atomic_write_text
from .markers import MARKERS


def markers_csv(rows: list[dict]) -> str:
    """marker, component, simulated_mm, exp_mean_mm, exp_sd_mm, within_1sd."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["marker", "component", "simulated_mm", "exp_mean_mm", "exp_sd_mm", "within_1sd"])
    for r in rows:
        w.writerow([r["marker"], r["component"], f"{r['simulated_mm']:.4f}",
                    "" if r["exp_mean_mm"] is None else f"{r['exp_mean_mm']:.4f}",
                    "" if r["exp_sd_mm"] is None else f"{r['exp_sd_mm']:.4f}", r.get("within_1sd", "")])
    return buf.getvalue()


def write_breathe_outputs(run, summary: dict, times, history, asm, snap: dict) -> list:
    """Write the result files and pictures of one breathing run into run.path."""
    from ..render.plots import marker_bars, marker_histories, state_views
    from .markers import marker_normals

    out = run.path
    atomic_write_text(out / "markers.csv", markers_csv(summary["comparison"]))
    normals = marker_normals(asm.mesh)
    pics = [marker_bars(summary["comparison"], out / "markers_vs_experiment.png",
                        f"Breathing amplitude ({summary['n_within_1sd']}/16 within 1 SD, "
                        f"{summary['n_same_sign']}/16 with the experimental sign)")]
    pics.append(marker_histories(times, history, normals, summary["t_settle_s"], out / "marker_histories.png"))
    m = asm.model
    x0 = m.node_x0.astype(np.float64)
    if snap.get("settled") is not None:
        xs = snap["settled"].astype(np.float64)
        pics.append(state_views(xs, m.tet_nodes, m.tet_part, m.part_names, np.linalg.norm(xs - x0, axis=1) * 1e3,
                                "settling displacement [mm]", out / "state_settled.png",
                                "Settled on the mattress (end of settling): displacement from the standing shape"))
        if snap.get("end_inspiration") is not None:
            xe = snap["end_inspiration"].astype(np.float64)
            pics.append(state_views(xe, m.tet_nodes, m.tet_part, m.part_names,
                                    np.linalg.norm(xe - xs, axis=1) * 1e3, "breathing displacement [mm]",
                                    out / "state_end_inspiration.png",
                                    "End-inspiration: displacement from the settled state"))
    summary["pictures"] = [p.name for p in pics]
    atomic_write_json(out / "summary.json", summary)
    return pics
