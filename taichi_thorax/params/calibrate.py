"""`thorax calibrate`: Optuna's TPE sampler (Bergstra et al. 2011) over the declared parameters,
minimising sum_i w_i ((y_i - value_i) / sd_i)^2 over the declared targets.

The Optuna study lives in RDB storage: an SQLite file `study.db` in the study folder by default,
or any SQLAlchemy URL (`--storage postgresql://...`), so a stopped calibration continues where it
stopped and processes on several machines can share one study. Each trial is a case folder
`cases/t<number>`; the trial's number, case folder, host and process are kept as trial attributes.
A trial left 'running' by a process of this host that is gone is run again (its case resumes
from its checkpoint) and told. A failed case is told as a failed trial. The best case's config
is written as `best.toml` (a config `thorax <study> --config` accepts), with `trials.csv` and
`history.png`.
"""
from __future__ import annotations

import math
import os
import socket
from pathlib import Path

from ..io.atomic import atomic_write_json, atomic_write_text
from ..io.runlock import pid_alive
from ..studies.kinds import numeric_figure
from .executor import Done, Executor
from .spec import Study
from .sweep import study_folder
from .table import CaseTable, case_task


def objective(study: Study, summary: dict) -> tuple[float, dict[str, float]]:
    """The weighted sum of squared z-scores, and each target's value (NaN where missing)."""
    total, got = 0.0, {}
    for t in study.spec.targets:
        y = numeric_figure(summary, t.key)
        got[t.key] = y
        total += t.weight * ((y - t.value) / t.sd) ** 2
    return total, got


def _storage(out: Path, url: str | None):
    import optuna

    if url is None:
        url = f"sqlite:///{(out / 'study.db').resolve()}"
    try:
        return optuna.storages.RDBStorage(url, heartbeat_interval=None)
    except Exception as err:  # SQLAlchemy's errors: a bad URL, no driver, no server
        from ..errors import UsageError

        raise UsageError(f"--storage {url}: cannot open the Optuna storage ({type(err).__name__}: {err})") from None


def _distributions(study: Study) -> dict:
    from optuna.distributions import FloatDistribution

    return {p.key: FloatDistribution(p.low, p.high, log=p.log) for p in study.spec.parameters}


def run_calibrate(study: Study, out: Path, ex: Executor, *, resume: bool = False, overwrite: bool = False,
                  storage: str | None = None, trials: int | None = None, progress=None) -> dict:
    import optuna
    from optuna.trial import TrialState

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    cal = study.spec.calibrate
    n_total = trials or cal.trials
    out = out.resolve()
    with study_folder(study, out, resume, overwrite):
        sampler = optuna.samplers.TPESampler(seed=cal.seed, n_startup_trials=cal.startup_trials)
        ost = optuna.create_study(study_name=cal.study_name, storage=_storage(out, storage), sampler=sampler,
                                  direction="minimize", load_if_exists=True)
        params = [p.key for p in study.spec.parameters]
        table = CaseTable(out / "trials.csv", params + ["objective"], study.outputs + [t.key for t in study.spec.targets
                                                                                     if t.key not in study.outputs])
        dists = _distributions(study)

        def closed() -> int:
            return sum(t.state in (TrialState.COMPLETE, TrialState.FAIL) for t in ost.get_trials(deepcopy=False))

        live: dict[int, optuna.trial.Trial] = {}  # trial number -> its Trial, to set attributes on

        def task_for(trial_number: int, values: dict):
            name = f"t{trial_number:04d}"
            table.add(name, f"cases/{name}", values)
            return case_task(study, ex, out, name, values, meta=trial_number)

        def ask():
            trial = ost.ask(dists)
            trial.set_user_attr("case", f"cases/t{trial.number:04d}")
            trial.set_user_attr("host", socket.gethostname())
            trial.set_user_attr("pid", os.getpid())
            live[trial.number] = trial
            return task_for(trial.number, dict(trial.params))

        # trials this host left running in a process that is gone: run again (they resume) and tell
        orphans = [t for t in ost.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
                   if t.user_attrs.get("host") == socket.gethostname() and not pid_alive(t.user_attrs.get("pid", -1))]
        for t in orphans:
            live[t.number] = optuna.trial.Trial(ost, t._trial_id)
            live[t.number].set_user_attr("pid", os.getpid())
        for t in ost.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.FAIL)):
            name = f"t{t.number:04d}"
            table.add(name, f"cases/{name}", dict(t.params))
            _restore_row(table, name, t)
        tasks = [task_for(t.number, dict(t.params)) for t in orphans]
        in_flight = len(tasks)
        slots = ex.slots
        while in_flight < slots and closed() + in_flight < n_total:
            tasks.append(ask())
            in_flight += 1

        def more(done: Done) -> list:
            nonlocal in_flight
            in_flight -= 1
            _tell(ost, live.pop(done.task.meta), study, table, done)
            if closed() + in_flight < n_total:
                in_flight += 1
                return [ask()]
            return []

        table.write()
        n_done = closed()
        for done in ex.run(tasks, more, limit=slots):
            table.write()
            n_done += 1
            if progress is not None:
                progress(min(n_done, n_total), n_total, done.task.key, done.result)
        return _finish(study, ost, out)


def _tell(ost, trial, study: Study, table: CaseTable, done: Done) -> None:
    """Record a finished case in the table and tell its trial (failed, or its objective)."""
    from optuna.trial import TrialState

    res = done.result
    table.record(done.task.key, res)
    if res.get("status") != "finished":
        trial.set_user_attr("error", res.get("error", "")[:500])
        ost.tell(trial, state=TrialState.FAIL)
        return
    value, got = objective(study, res["summary"])
    table.rows[done.task.key].update(got)
    trial.set_user_attr("targets", {k: (y if math.isfinite(y) else None) for k, y in got.items()})
    trial.set_user_attr("figures", {k: (y if math.isfinite(y) else None)
                                    for k in study.outputs for y in [numeric_figure(res["summary"], k)]})
    if math.isfinite(value):
        table.rows[done.task.key]["objective"] = value
        ost.tell(trial, value)
    else:
        trial.set_user_attr("error", f"targets without a value: {[k for k, y in got.items() if not math.isfinite(y)]}")
        ost.tell(trial, state=TrialState.FAIL)


def _restore_row(table: CaseTable, name: str, t) -> None:
    row = table.rows[name]
    row["status"] = "finished" if t.state.name == "COMPLETE" else "failed"
    row["error"] = t.user_attrs.get("error", "")
    if t.value is not None:
        row["objective"] = t.value
    for k, v in {**t.user_attrs.get("figures", {}), **t.user_attrs.get("targets", {})}.items():
        row[k] = math.nan if v is None else v


def _finish(study: Study, ost, out: Path) -> dict:
    from optuna.trial import TrialState

    done = ost.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    summary = {"command": "calibrate", "study": study.kind.name, "sampler": "TPE",
               "trials_complete": len(done),
               "trials_failed": len(ost.get_trials(deepcopy=False, states=(TrialState.FAIL,))),
               "targets": [t.to_dict() for t in study.spec.targets]}
    if done:
        best = ost.best_trial
        case = out / best.user_attrs.get("case", f"cases/t{best.number:04d}")
        summary.update(best_trial=best.number, best_objective=best.value, best_params=best.params,
                       best_targets=best.user_attrs.get("targets", {}), best_case=str(case))
        if (case / "case.toml").is_file():
            atomic_write_text(out / "best.toml", (case / "case.toml").read_text(encoding="utf-8"))
            summary["best_config"] = str(out / "best.toml")
        from .plots import plot_history

        plot_history(out / "history.png", done, [p.key for p in study.spec.parameters])
    atomic_write_json(out / "summary.json", summary)
    return summary
