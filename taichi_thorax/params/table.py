"""The case table of a study folder (`cases.csv`) and the task of each case.

One row per case, in case order: its name and folder, status (pending, finished, failed), the
run segments (1, or more after resumes), the case's wall time [s], each parameter's value, each
output (a summary.json path; empty where the case has not finished or its summary lacks it) and
the error of a failed case. The table is rewritten atomically after every finished case, so it
always matches the case folders.
"""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

from ..io.atomic import atomic_write_text
from ..studies.kinds import numeric_figure
from .cases import run_case, worker_run_case
from .executor import Executor, Task
from .spec import Study


class CaseTable:
    """The rows of `cases.csv`: `names` in order, their parameter values and results."""

    def __init__(self, path: Path, params: list[str], outputs: list[str]):
        self.path, self.params, self.outputs = path, params, outputs
        self.rows: dict[str, dict[str, Any]] = {}

    def add(self, name: str, folder: str, values: dict[str, Any]) -> None:
        self.rows[name] = {"case": name, "folder": folder, "status": "pending", "segments": "", "wall_s": "",
                           **{k: values.get(k, "") for k in self.params}, "error": ""}

    def record(self, name: str, result: dict) -> None:
        row = self.rows[name]
        row["status"] = result.get("status", "failed")
        row["wall_s"] = f"{result['wall_s']:.2f}" if "wall_s" in result else ""
        row["segments"] = result.get("segments", "")
        row["error"] = result.get("error", "")
        if "summary" in result:
            for key in self.outputs:
                row[key] = numeric_figure(result["summary"], key)

    def column(self, key: str) -> list[float]:
        return [float(r[key]) if r.get(key) not in ("", None) else math.nan for r in self.rows.values()]

    def write(self) -> None:
        cols = ["case", "folder", "status", "segments", "wall_s", *self.params, *self.outputs, "error"]
        buf = io.StringIO()
        w = csv.DictWriter(buf, cols, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in self.rows.values():
            w.writerow({c: _cell(r.get(c, "")) for c in cols})
        atomic_write_text(self.path, buf.getvalue())


def _cell(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return v


def case_task(study: Study, ex: Executor, out: Path, name: str, values: dict[str, Any], meta: Any = None) -> Task:
    """The task of one case: in this process (serial) or as a Dask task of plain data."""
    cfg = study.config_for(values, f"case {name}")
    folder = out / "cases" / name
    if ex.serial:
        return Task(name, run_case, (study.kind.name, cfg, folder, study.spec.threads_per_case), meta)
    return Task(name, worker_run_case, (study.kind.name, cfg.editable_dict(), str(folder),
                                        study.spec.threads_per_case), meta)
