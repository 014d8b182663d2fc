"""Files of the breathing study: markers.csv, histories.csv, the end-inspiration VTK frame,
summary.json and the pictures (all atomic)."""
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


def write_end_inspiration_frame(folder, asm, snap: dict, time_s: float):
    """vtk/end_inspiration.pvd: one frame at time_s [s], the stored end-inspiration state, with
    the displacement from the reference (`displacement_m`) and from the settled state
    (`breath_displacement_m`, the breath itself) [m]. Written after the run from the snapshot,
    so it has no velocity, stress or contact fields (the thorax series' frames have them).
    Returns the .vtu path, or None without the snapshots."""
    from .breathe_record import thorax_series

    if snap.get("end_inspiration") is None or snap.get("settled") is None:
        return None
    xe, xs = snap["end_inspiration"].astype(np.float64), snap["settled"].astype(np.float64)
    series = thorax_series(asm, folder, "end_inspiration")
    series.truncate_after(-np.inf)  # one frame: a run written again replaces it
    return series.write(time_s, xe, {"displacement_m": xe - asm.model.node_x0.astype(np.float64),
                                     "breath_displacement_m": xe - xs})


def write_breathe_outputs(run, summary: dict, times, history, asm, snap: dict, histories=None,
                          ei_time_s: float | None = None) -> list:
    """Write the result files and pictures of one breathing run into run.path.

    histories: (times, stages, columns) of histories.csv (BreatheRecorder.history_columns);
    ei_time_s: the time [s] of snap['end_inspiration'] (default: the summary's end-inspiration).
    """
    from ..render.plots import marker_bars, marker_histories, state_views
    from .histories import history_csv
    from .markers import marker_nodes, marker_normals

    out = run.path
    atomic_write_text(out / "markers.csv", markers_csv(summary["comparison"]))
    if histories is not None:
        atomic_write_text(out / "histories.csv", history_csv(*histories))
    t_ei = ei_time_s if ei_time_s is not None else summary["end_inspiration_ms"] * 1e-3
    write_end_inspiration_frame(out / "vtk", asm, snap, t_ei)
    normals = marker_normals(asm.mesh)
    pics = [marker_bars(summary["comparison"], out / "markers_vs_experiment.png",
                        f"Breathing amplitude ({summary['n_within_1sd']}/16 within 1 SD, "
                        f"{summary['n_same_sign']}/16 with the experimental sign)")]
    pics.append(marker_histories(times, history, normals, summary["t_settle_s"], out / "marker_histories.png"))
    m = asm.model
    x0 = m.node_x0.astype(np.float64)
    ids = marker_nodes(asm.mesh)
    scale = summary.get("activation_scale")
    drive = f", activation scale {scale:g}" if scale is not None else ""
    if snap.get("settled") is not None:
        xs = snap["settled"].astype(np.float64)
        pics.append(state_views(xs, m.tet_nodes, m.tet_part, m.part_names, np.linalg.norm(xs - x0, axis=1) * 1e3,
                                "settling displacement [mm]", out / "state_settled.png",
                                f"Settled on the mattress, t = {summary['t_settle_s'] * 1e3:.0f} ms (end of "
                                "settling): displacement from the standing shape; markers in red",
                                markers={k: xs[i] for k, i in ids.items()}))
        if snap.get("end_inspiration") is not None:
            xe = snap["end_inspiration"].astype(np.float64)
            pics.append(state_views(xe, m.tet_nodes, m.tet_part, m.part_names,
                                    np.linalg.norm(xe - xs, axis=1) * 1e3, "breathing displacement [mm]",
                                    out / "state_end_inspiration.png",
                                    f"End-inspiration, t = {t_ei * 1e3:.0f} ms{drive}: displacement from the "
                                    "settled state; markers in red", markers={k: xe[i] for k, i in ids.items()}))
    pics += _breath_pictures(summary, asm, snap, histories, t_ei, out, ids)
    summary["pictures"] = [p.name for p in pics]
    atomic_write_json(out / "summary.json", summary)
    return pics


def _breath_pictures(summary: dict, asm, snap: dict, histories, t_ei: float, out, ids: dict) -> list:
    """volumes.png (the compartments over the breath) and sagittal_end_inspiration.png (the
    mid-sagittal section, the dome's descent): render.breath_plots. ids: marker -> node."""
    from ..render.breath_plots import sagittal_section, volume_histories

    pics = []
    if histories is not None:
        t, _, cols = histories
        p = volume_histories(t, cols, summary["t_settle_s"], out / "volumes.png")
        if p is not None:
            pics.append(p)
    if snap.get("settled") is not None and snap.get("end_inspiration") is not None:
        m = asm.model
        xe = snap["end_inspiration"].astype(np.float64)
        dia = summary.get("diaphragm") or {}
        exc = dia.get("dome_excursion_mm")
        pics.append(sagittal_section(
            xe, snap["settled"].astype(np.float64), m.tet_nodes, m.tet_part, m.part_names,
            out / "sagittal_end_inspiration.png",
            f"End-inspiration, t = {t_ei * 1e3:.0f} ms: displacement from the settled state"
            + (f"; dome excursion {exc:.1f} mm" if exc is not None else ""),
            markers={k: xe[i] for k, i in ids.items()}))
    return pics
