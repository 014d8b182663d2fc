"""Skin markers 1-8 of STUDY.md §5: positions, normal/tangential displacements, amplitudes.

Normal is the marker's outward surface normal: anterior (+X) for markers 1-4 on the front,
lateral (+Y, the body's left) for markers 5-8 on the mid-axillary line; positive means
expansion. Tangential is along the surface toward the head (+Z, cranial), positive cranial.

Amplitude rule (documented choice): the reported value is the displacement from end-expiration
to end-inspiration. In the simulated breath, end-expiration is the start of breathing (the
settled state) and end-inspiration is the instant of the largest lung volume (the physiological
definition: inspiration ends when the volume stops rising). Every one of the 16 quantities is read
at that one instant, as a stereo camera would see the surface at end-inspiration. A mesh without
lungs falls back to the instant at which marker 1 (sternum, normal) is furthest out. (The first
version used the marker-1 rule everywhere; it picks the end of the run when the sternum never
rises, and it favours a positive marker 1.)
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..geometry.mesh import tet_signed_volumes
from .assemble import StudyError

MARKERS = tuple(str(i) for i in range(1, 9))
DEFAULT_NORMALS = {**{m: (1.0, 0.0, 0.0) for m in "1234"}, **{m: (0.0, 1.0, 0.0) for m in "5678"}}
TANGENT = np.array([0.0, 0.0, 1.0])


def check_markers(landmarks, source: str = "the mesh") -> None:
    """StudyError naming `source` and every missing landmark 'marker_1'..'marker_8'."""
    missing = [f"marker_{m}" for m in MARKERS if f"marker_{m}" not in landmarks]
    if missing:
        have = sorted(landmarks)
        raise StudyError(
            f"{source}: the mesh has no landmark(s) {', '.join(missing)}, the skin markers 1-8 of "
            f"STUDY.md §5 that the breathing study measures (its landmarks: {have[:10] or 'none'}"
            f"{' ...' if len(have) > 10 else ''}). Give them under [landmarks] in the part map "
            f"(e.g. marker_1 = [x, y, z]) and import the mesh again with `thorax import`.")


def marker_nodes(mesh, source: str = "the mesh") -> dict[str, int]:
    """Marker number -> node id, from the landmarks 'marker_1'..'marker_8'."""
    check_markers(mesh.landmarks, source)
    return {m: int(mesh.landmarks[f"marker_{m}"]) for m in MARKERS}


def marker_normals(mesh) -> dict[str, np.ndarray]:
    """Outward unit normal per marker, from mesh.meta['marker_normals'] or the defaults."""
    given = mesh.meta.get("marker_normals", {}) or {}
    out = {}
    for m in MARKERS:
        n = np.asarray(given.get(f"marker_{m}", given.get(m, DEFAULT_NORMALS[m])), float)
        out[m] = n / np.linalg.norm(n)
    return out


def displacement_components(x: np.ndarray, x_ref: np.ndarray, normals: dict[str, np.ndarray]) -> dict:
    """x, x_ref: (8, 3) [m] marker positions in order 1..8 -> {m: (normal_m, tangential_m)}."""
    d = np.asarray(x, float) - np.asarray(x_ref, float)
    return {m: (float(d[i] @ normals[m]), float(d[i] @ TANGENT)) for i, m in enumerate(MARKERS)}


def breath_amplitudes(times: np.ndarray, history: np.ndarray, normals: dict[str, np.ndarray],
                      t_start: float, lung_volume: np.ndarray | None = None) -> tuple[dict, float]:
    """Amplitudes by the module's rule from a marker history.

    times: (k,) [s]; history: (k, 8, 3) [m] marker positions; t_start: start of breathing [s];
    lung_volume: optional (k,) [m^3] lung volume at the same samples (end-inspiration = its
    maximum; without it, the largest marker-1 normal displacement).
    Returns ({m: {'normal_mm', 'tangential_mm'}}, t_end_inspiration [s]).
    """
    times = np.asarray(times)
    history = np.asarray(history)
    sel = times >= t_start - 1e-12
    if sel.sum() < 2:
        raise ValueError("the marker history has no samples in the breathing stage")
    t, h = times[sel], history[sel]
    ref = h[0]
    if lung_volume is not None and len(lung_volume) == len(times):
        k = int(np.argmax(np.asarray(lung_volume)[sel]))
    else:
        k = int(np.argmax((h[:, 0] - ref[0]) @ normals["1"]))
    comps = displacement_components(h[k], ref, normals)
    return ({m: {"normal_mm": 1e3 * comps[m][0], "tangential_mm": 1e3 * comps[m][1]} for m in MARKERS},
            float(t[k]))


def experiment_table(path: str | Path) -> dict:
    """Mean and SD over the subject means per (component, marker) from the experiment CSV.

    The CSV (columns subject, component, marker, mean_mm, sd_mm) holds each subject's mean and SD;
    as in the paper's bar chart, the value is the mean of the subject means and the error bar the
    SD across subjects (ddof = 1).
    """
    rows: dict[tuple[str, str], list[float]] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows.setdefault((r["component"].strip(), r["marker"].strip()), []).append(float(r["mean_mm"]))
    return {key: {"mean_mm": float(np.mean(v)), "sd_mm": float(np.std(v, ddof=1)), "n_subjects": len(v)}
            for key, v in rows.items()}


def find_experiment_csv() -> Path | None:
    """The experiment CSV: the repository's copy in data/ (from ../shared/data), else the shared one."""
    here = Path(__file__).resolve()
    own = here.parents[2] / "data" / "surface_displacement_experiment.csv"
    if own.is_file():
        return own
    for base in [Path.cwd(), *here.parents]:
        p = base.parent / "shared" / "data" / "surface_displacement_experiment.csv"
        if p.is_file():
            return p
        p = base / "shared" / "data" / "surface_displacement_experiment.csv"
        if p.is_file():
            return p
    return None


def compare(amplitudes: dict, experiment: dict | None) -> list[dict]:
    """Rows (marker, component, simulated_mm, exp_mean_mm, exp_sd_mm, within_1sd, same_sign)."""
    rows = []
    for comp in ("normal", "tangential"):
        for m in MARKERS:
            sim = amplitudes[m][f"{comp}_mm"]
            e = (experiment or {}).get((comp, m))
            row = {"marker": m, "component": comp, "simulated_mm": sim,
                   "exp_mean_mm": e["mean_mm"] if e else None, "exp_sd_mm": e["sd_mm"] if e else None}
            if e:
                row["within_1sd"] = bool(abs(sim - e["mean_mm"]) <= e["sd_mm"])
                row["same_sign"] = bool(np.sign(sim) == np.sign(e["mean_mm"]))
            rows.append(row)
    return rows


def lung_volume(x: np.ndarray, lung_tets: np.ndarray) -> float:
    """Volume [m^3] of the lung tets (k, 4) at positions x (n_nodes, 3)."""
    if len(lung_tets) == 0:
        return float("nan")
    return float(tet_signed_volumes(np.asarray(x, np.float64), lung_tets).sum())
