"""What a breathing run reports beside the 16 marker amplitudes (STUDY.md §4.3): the volume
changes of the lungs and of the chest wall's three compartments, and the markers relative to the
spine. Every figure is taken between the same two samples as the markers (markers.py): the
settled state, the first breathing sample, and end-inspiration, the summary's
`end_inspiration_ms`.

- `volumes_ml`: each volume's change [mL], with 'chest_wall' the sum of RCp, RCa and abdomen and
  'rib_cage_share' (RCp + RCa) / chest_wall, the share of the chest wall's volume change that
  optoelectronic plethysmography assigns to the rib cage (Aliverti et al., Ann Biomed Eng 2001:
  about 37 % in quiet supine breathing of ordinary breathers, 40-60 % for chest breathers, §4.3).
- `markers_spine`: the markers' normal and tangential motion after subtracting the translation
  of the T8 vertebra's centre (breathe_record.spine_reference) over the same interval: what the
  markers do relative to the spine rather than to the laboratory, where the whole body also
  moves on the foam.
"""
from __future__ import annotations

import math

import numpy as np

from .compartments import CHEST_WALL
from .markers import MARKERS, TANGENT

MIN_CHEST_WALL_ML = 1.0  # [mL] below this the chest wall's change is too small to share out


def breath_samples(times: np.ndarray, t_settle: float, t_ei: float) -> tuple[int, int]:
    """(k0, k_ei): the indices of the first breathing sample and of the end-inspiration sample
    (at t_ei [s], as markers.breath_amplitudes returned it) in times (k,) [s]."""
    times = np.asarray(times, np.float64)
    k0 = int(np.flatnonzero(times >= t_settle - 1e-12)[0])
    k_ei = int(np.argmin(np.abs(times - t_ei)))
    return k0, k_ei


def _ml(v) -> float | None:
    v = float(v)
    return v * 1e6 if math.isfinite(v) else None


def volume_changes(k0: int, k_ei: int, lung_v: np.ndarray | None = None,
                   chest_v: np.ndarray | None = None) -> dict:
    """{'lung', 'rcp', 'rca', 'abdomen', 'chest_wall', 'rib_cage_share'}: each volume's change
    [mL] from sample k0 to k_ei; lung_v (k,) [m^3], chest_v (k, 3) [m^3] (RCp, RCa, abdomen).
    None where the run has no such volume or did not record it at both samples (a run resumed
    from a checkpoint written before they were recorded), and the share None below
    MIN_CHEST_WALL_ML of chest-wall change."""
    out: dict = {"lung": _ml(lung_v[k_ei] - lung_v[k0]) if lung_v is not None else None}
    d = (np.asarray(chest_v[k_ei], np.float64) - chest_v[k0]) if chest_v is not None else np.full(3, np.nan)
    out.update({c: _ml(d[j]) for j, c in enumerate(CHEST_WALL)})
    total = _ml(d.sum())
    out["chest_wall"] = total
    share = None
    if total is not None and abs(total) >= MIN_CHEST_WALL_ML:
        share = (out["rcp"] + out["rca"]) / total
    out["rib_cage_share"] = share
    return out


def markers_from_spine(history: np.ndarray, spine_x: np.ndarray | None, normals: dict, k0: int,
                       k_ei: int) -> dict | None:
    """{m: {'normal_mm', 'tangential_mm'}}: each marker's motion from sample k0 to k_ei minus the
    spine reference's, on the marker's normal and on the tangent (+Z); history (k, 8, 3) [m] the
    markers, spine_x (k, 3) [m] the reference. None without a reference or where it was not
    recorded at both samples."""
    if spine_x is None:
        return None
    spine_d = np.asarray(spine_x[k_ei], np.float64) - spine_x[k0]
    if not np.all(np.isfinite(spine_d)):
        return None
    h = np.asarray(history, np.float64)
    d = (h[k_ei] - h[k0] - spine_d) * 1e3
    return {m: {"normal_mm": float(d[i] @ np.asarray(normals[m], np.float64)),
                "tangential_mm": float(d[i] @ TANGENT)} for i, m in enumerate(MARKERS)}
