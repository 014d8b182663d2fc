"""`thorax sensitivity` on the compression study: the Morris effects match those of the closed
form at the same design points, and a parameter that cannot change the result has mu* = 0."""
import numpy as np
import pytest

from taichi_thorax.params.executor import Executor
from taichi_thorax.params.sensitivity import analyse, morris_cases, run_sensitivity
from taichi_thorax.params.spec import load_study
from taichi_thorax.studies.compress import CompressConfig, analytic_top_displacement

SPEC = """
    outputs = ["strain", "lateral_stretch"]
    [set]
    duration_ms = 600.0
    [[parameters]]
    key = "material.E_pa"
    low = 4000.0
    high = 8000.0
    [[parameters]]
    key = "sample_every_ms"   # when the history is sampled: it cannot move the block
    low = 5.0
    high = 20.0
    [[parameters]]
    key = "pressure_Pa"
    low = 1000.0
    high = 1200.0
    [sensitivity]
    trajectories = 2
    levels = 4
    seed = 2
    """


def test_morris_ranking_matches_the_closed_form(write_spec, tmp_path):
    study = load_study(write_spec(SPEC), "sensitivity")
    with Executor(workers=0) as ex:
        s = run_sensitivity(study, tmp_path / "sens", ex)
    assert s["runs"] == 2 * (3 + 1) and not s["failed"]
    mu = {k: v["mu_star"] for k, v in s["outputs"]["strain"].items()}
    assert mu["sample_every_ms"] < 1e-9 * mu["material.E_pa"]
    assert [r["parameter"] for r in s["ranking"]] == ["material.E_pa", "pressure_Pa", "sample_every_ms"]
    # the same design through the closed form gives the same mu* (within the model's 0.1 %)
    X, cases = morris_cases(study)
    y = np.array([analytic_top_displacement(study.config_for(c))["top_displacement_m"] / 0.1 for c in cases])
    exact = analyse(study, X, {"strain": y})["outputs"]["strain"]
    for p in ("material.E_pa", "pressure_Pa"):
        assert mu[p] == pytest.approx(exact[p]["mu_star"], rel=0.02)
    for f in ("morris.csv", "morris_mu_sigma.png", "morris_ranking.png", "cases.csv"):
        assert (tmp_path / "sens" / f).is_file()
