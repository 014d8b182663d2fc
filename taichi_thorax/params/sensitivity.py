"""`thorax sensitivity`: Morris elementary effects (Morris 1991; Campolongo et al. 2007) with SALib.

r trajectories of k + 1 points on a p-level grid over the declared ranges (a `log` parameter on
a grid uniform in log value) give each parameter r elementary effects on each output:
EE = (y(x + delta e_i) - y(x)) / delta, delta in units of the parameter's whole range, so an EE is
the change of the output over the full range of the parameter. Reported per output and
parameter: mu* (the mean |EE|, its importance), sigma (the spread: interaction or
non-linearity), mu and the bootstrap confidence of mu*. A trajectory with a failed case (a
blow-up at a corner of the ranges) is left out of the analysis, and the summary says so. The overall ranking averages, over the
outputs, each parameter's mu* divided by that output's largest mu*.
"""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_write_json, atomic_write_text
from .executor import Executor
from .spec import Study
from .sweep import run_cases, study_folder


def _problem(study: Study) -> dict:
    ps = study.spec.parameters
    bounds = [[math.log(p.low), math.log(p.high)] if p.log else [p.low, p.high] for p in ps]
    return {"num_vars": len(ps), "names": [p.key for p in ps], "bounds": bounds}


def morris_cases(study: Study) -> tuple[np.ndarray, list[dict]]:
    """The Morris design (SALib): X in the sampled space (log for `log` parameters), and the
    cases as {key: value}."""
    from SALib.sample import morris as morris_sample

    s = study.spec.sensitivity
    X = morris_sample.sample(_problem(study), N=s.trajectories, num_levels=s.levels, seed=s.seed)
    ps = study.spec.parameters
    cases = [{p.key: float(math.exp(x[j]) if p.log else x[j]) for j, p in enumerate(ps)} for x in X]
    return X, cases


def analyse(study: Study, X: np.ndarray, Y: dict[str, np.ndarray]) -> dict:
    """mu*, sigma, mu and mu*'s confidence per output and parameter, and the overall ranking."""
    from SALib.analyze import morris as morris_analyze

    s, problem = study.spec.sensitivity, _problem(study)
    per_output, norm = {}, []
    for key, y in Y.items():
        if not np.all(np.isfinite(y)):
            continue
        si = morris_analyze.analyze(problem, X, y, num_levels=s.levels, print_to_console=False, seed=s.seed)
        per_output[key] = {name: {"mu_star": float(si["mu_star"][j]), "sigma": float(si["sigma"][j]),
                                  "mu": float(si["mu"][j]), "mu_star_conf": float(si["mu_star_conf"][j])}
                           for j, name in enumerate(problem["names"])}
        top = float(np.max(si["mu_star"]))
        if top > 0:
            norm.append(np.asarray(si["mu_star"], float) / top)
    score = np.mean(norm, axis=0) if norm else np.zeros(problem["num_vars"])
    order = np.argsort(-score)
    ranking = [{"parameter": problem["names"][j], "score": float(score[j])} for j in order]
    return {"outputs": per_output, "ranking": ranking}


def run_sensitivity(study: Study, out: Path, ex: Executor, *, resume: bool = False, overwrite: bool = False,
                    progress=None) -> dict:
    X, cases = morris_cases(study)
    params = [p.key for p in study.spec.parameters]
    with study_folder(study, out, resume, overwrite):
        table = run_cases(study, ex, out, cases, params, progress)
        failed = [k for k, r in table.rows.items() if r["status"] != "finished"]
        # a trajectory with a failed case gives no effects: the analysis keeps the complete ones
        k1 = len(params) + 1
        ok = np.array([r["status"] == "finished" for r in table.rows.values()]).reshape(-1, k1).all(axis=1)
        keep = np.repeat(ok, k1)
        Y = {key: np.array(table.column(key))[keep] for key in study.outputs}
        result = analyse(study, X[keep], Y) if ok.sum() >= 2 else {"outputs": {}, "ranking": []}
        summary = {"command": "sensitivity", "method": "morris", "study": study.kind.name,
                   "runs": len(cases), "trajectories": study.spec.sensitivity.trajectories,
                   "levels": study.spec.sensitivity.levels, "failed": failed,
                   "trajectories_used": int(ok.sum()),
                   "case_wall_s": float(np.nansum(table.column("wall_s"))),
                   "skipped_outputs": [k for k in study.outputs if k not in result["outputs"]], **result}
        if result["outputs"]:
            _write_csv(out / "morris.csv", result)
            from .plots import plot_morris

            plots = study.spec.sensitivity.plot_outputs or list(result["outputs"])[:6]
            plot_morris(out, result, [k for k in plots if k in result["outputs"]])
        atomic_write_json(out / "summary.json", summary)
    return summary


def _write_csv(path: Path, result: dict) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["output", "parameter", "mu_star", "sigma", "mu", "mu_star_conf"])
    for key, per in result["outputs"].items():
        for name, v in per.items():
            w.writerow([key, name, repr(v["mu_star"]), repr(v["sigma"]), repr(v["mu"]), repr(v["mu_star_conf"])])
    atomic_write_text(path, buf.getvalue())
