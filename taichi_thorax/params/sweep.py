"""`thorax sweep`: run a list or grid of cases and tabulate them (cases.csv, sweep.png).

The study folder is a run folder (io.runs) whose config is the resolved spec: locked while the
sweep runs, refused when it holds another sweep unless `resume` (finished cases are reused,
stopped ones resume from their checkpoints) or `overwrite`. Ctrl-C or SIGTERM stops it with
status 'stopped' and its table holding each case's status; the cases that were running are
continued by `--resume`.
"""
from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any, Callable

from ..io.atomic import atomic_write_json
from ..io.runs import RunFolder
from .executor import Executor
from .spec import Study
from .table import CaseTable, case_task

# what a study folder holds besides config.json and status.json (deleted by overwrite)
OUTPUTS = ("cases", "cases.csv", "*.png", "summary.json", "morris.csv", "study.db", "best.toml", "trials.csv")


@contextlib.contextmanager
def study_folder(study: Study, out: Path, resume: bool, overwrite: bool):
    from ..studies.signals import sigterm_as_interrupt

    run = RunFolder(out)
    with sigterm_as_interrupt(), run.open(study.resolved(), resume=resume, overwrite=overwrite, outputs=OUTPUTS):
        run.set_status("running")
        try:
            yield run
        except BaseException as err:
            run.set_status("stopped" if isinstance(err, KeyboardInterrupt) else "failed", error=str(err)[:500])
            raise
        run.set_status("finished")


def case_name(i: int) -> str:
    return f"{i + 1:04d}"


def run_cases(study: Study, ex: Executor, out: Path, cases: list[dict[str, Any]], params: list[str],
              progress: Callable[[int, int, str, dict], None] | None = None) -> CaseTable:
    """Run every case (in any order, as workers free up); the table is written after each."""
    out = out.resolve()
    table = CaseTable(out / "cases.csv", params, study.outputs)
    tasks = []
    for i, values in enumerate(cases):
        name = case_name(i)
        table.add(name, f"cases/{name}", values)
        tasks.append(case_task(study, ex, out, name, values))
    table.write()
    for n_done, done in enumerate(ex.run(tasks), 1):
        table.record(done.task.key, done.result)
        table.write()
        if progress is not None:
            progress(n_done, len(tasks), done.task.key, done.result)
    return table


def run_sweep(study: Study, out: Path, ex: Executor, *, resume: bool = False, overwrite: bool = False,
              progress=None) -> dict:
    sw = study.spec.sweep
    cases = sw.combinations()
    params = list(dict.fromkeys(k for c in cases for k in c))
    with study_folder(study, out, resume, overwrite):
        table = run_cases(study, ex, out, cases, params, progress)
        summary = {"command": "sweep", "study": study.kind.name, "cases": len(cases),
                   "finished": sum(r["status"] == "finished" for r in table.rows.values()),
                   "failed": [k for k, r in table.rows.items() if r["status"] != "finished"],
                   "table": str(out / "cases.csv")}
        if params:
            from .plots import plot_sweep

            x = sw.plot_x or params[0]
            plot_sweep(out / "sweep.png", table, x, sw.plot_y or study.outputs[:4])
            summary["plot"] = str(out / "sweep.png")
        atomic_write_json(out / "summary.json", summary)
    return summary
