"""The control run of STUDY.md §4.3: the same settling and breath with no drive, which shows how
far the body still drifts on the foam during the breathing stage.

`control_config(cfg)` is cfg with every drive off: every muscle set's activation 0
(protocol.activation_scale = 0 multiplies each set's A(t)) and the diaphragm's pressure 0
(diaphragm.pdi_kPa = 0). Everything else, the mesh, the model, the protocol's times and
damping, is the main run's. Its step can differ a little (the muscles' stable step is bounded at
the largest activation the run sets: on coarse 0.258 against 0.257 ms), so its samples lie near,
not exactly at, the main run's times. `run_control` runs it into OUT/control, a run folder of its own
(locked, resumable, refused when it holds a run unless resumed or overwritten, as any), and
writes its drift into the main run's summary.json as `control`:

- `markers`: each marker's normal and tangential displacement [mm] in the control run from its
  settled state (the first breathing sample) to the main run's end-inspiration time (the main
  summary's `end_inspiration_ms`; the control has no inspiration of its own, and the drift is
  wanted over the interval the main run's amplitudes span), read from the control's
  histories.csv at its sample nearest that time;
- `max_abs_mm`: the largest absolute value of those 16; `end_inspiration_ms`: the time used;
  `out`: the control's folder, relative to the main run's ('control').

A main run whose folder already holds a finished control run of its config (`existing_control`:
status finished, config.json that of control_config(cfg)) reports it without running it again.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from ..errors import ThoraxError
from ..io.atomic import atomic_write_json
from . import breathe
from .breathe import BreatheConfig, folder_config
from .markers import MARKERS

CONTROL_DIR = "control"


def control_config(cfg: BreatheConfig) -> BreatheConfig:
    """cfg with no drive: protocol.activation_scale 0 and diaphragm.pdi_kPa 0 (module docstring)."""
    data = cfg.editable_dict()
    data["protocol"] = {**data["protocol"], "activation_scale": 0.0}
    data["diaphragm"] = {**data["diaphragm"], "pdi_kPa": 0.0}
    return BreatheConfig.model_validate(data)


def control_folder(out: str | Path) -> Path:
    return Path(out) / CONTROL_DIR


def finished_control(cfg: BreatheConfig, out: str | Path) -> Path | None:
    """OUT/control when it holds a finished run of control_config(cfg), else None."""
    from ..io.meshes import resolve_mesh

    folder = control_folder(out)
    try:
        status = json.loads((folder / "status.json").read_text())
        stored = json.loads((folder / "config.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(status, dict) or status.get("state") != "finished" or \
            not (folder / "histories.csv").is_file():
        return None
    try:
        want = folder_config(control_config(cfg), resolve_mesh(cfg.mesh))
    except ThoraxError:  # a mesh that no longer resolves: no control of it to report
        return None
    return folder if stored == json.loads(json.dumps(want)) else None


def drift(histories_csv: str | Path, t_ms: float) -> dict:
    """The `control` entry (module docstring) from a control run's histories.csv at t_ms [ms]."""
    with open(histories_csv, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["stage"] == "breathe"]
    if not rows:
        raise ValueError(f"{histories_csv}: no breathing samples")
    row = min(rows, key=lambda r: abs(float(r["time_s"]) * 1e3 - t_ms))

    def value(col: str) -> float:
        return float(row[col]) if row.get(col, "") != "" else math.nan

    markers = {m: {c: value(f"marker_{m}_{c}") for c in ("normal_mm", "tangential_mm")} for m in MARKERS}
    return {"markers": markers, "max_abs_mm": max(abs(v) for d in markers.values() for v in d.values()),
            "end_inspiration_ms": float(row["time_s"]) * 1e3, "out": CONTROL_DIR}


def existing_control(cfg: BreatheConfig, out: str | Path, t_ms: float) -> dict | None:
    """The drift of a finished control run in OUT/control (finished_control) at t_ms [ms], or None."""
    folder = finished_control(cfg, out)
    return drift(folder / "histories.csv", t_ms) if folder is not None else None


def run_control(cfg: BreatheConfig, out: str | Path, *, resume: bool = False, overwrite: bool = False,
                progress=None, preset: str | None = None, run=None) -> dict:
    """Run control_config(cfg) into OUT/control (resume and overwrite apply to that folder as to
    any run folder) and write its drift into OUT/summary.json, the finished main run's summary,
    as `control`. Returns the main summary. run: the study function (None: breathe.run_breathe,
    looked up at the call, so a stand-in set on the module applies)."""
    main = Path(out) / "summary.json"
    try:
        summary = json.loads(main.read_text())
    except (OSError, ValueError) as err:
        from .errors import StudyError

        raise StudyError(f"{main}: the main run's summary cannot be read ({err}); the control run "
                         "reports into it, so run the main study first") from None
    run = run or breathe.run_breathe
    run(control_config(cfg), control_folder(out), resume=resume, overwrite=overwrite, progress=progress,
        preset=preset)
    summary["control"] = drift(control_folder(out) / "histories.csv", summary["end_inspiration_ms"])
    atomic_write_json(main, summary)
    return summary
