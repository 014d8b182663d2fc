"""`thorax calibrate` on the compression study: TPE recovers the foam's modulus from the closed-form
strain, the study continues from its database, and best.toml loads as a config."""
import json

import pytest

from taichi_thorax.config import load_toml
from taichi_thorax.params.calibrate import run_calibrate
from taichi_thorax.params.executor import Executor
from taichi_thorax.params.spec import load_study
from taichi_thorax.studies.compress import CompressConfig, analytic_top_displacement

E_TRUE = 5e3


def test_calibration_recovers_the_modulus_and_resumes(write_spec, tmp_path):
    """Target: the closed-form strain of E = 5 kPa (the simulation matches it within 0.05 %,
    test_compress.py); 12 trials, then the stopped study is continued to 16. The best E lies
    within 2 % of 5 kPa."""
    strain = analytic_top_displacement(CompressConfig())["top_displacement_m"] / 0.1
    spec = write_spec(f"""
        outputs = ["top_displacement_mm"]
        [set]
        duration_ms = 600.0
        [[parameters]]
        key = "material.E_pa"
        low = 3000.0
        high = 8000.0
        log = true
        [[targets]]
        key = "strain"
        value = {strain!r}
        sd = 0.001
        [calibrate]
        trials = 16
        startup_trials = 4
        seed = 0
        """)
    study, out = load_study(spec, "calibrate"), tmp_path / "cal"
    with Executor(workers=0) as ex:
        first = run_calibrate(study, out, ex, trials=12)
        assert first["trials_complete"] == 12
        t0 = (out / "cases" / "t0000" / "summary.json").stat().st_mtime_ns
        s = run_calibrate(study, out, ex, resume=True)
    assert s["trials_complete"] == 16
    assert (out / "cases" / "t0000" / "summary.json").stat().st_mtime_ns == t0  # not run again
    assert s["best_params"]["material.E_pa"] == pytest.approx(E_TRUE, rel=0.02)
    best = load_toml(CompressConfig, out / "best.toml")
    assert best.material.E_pa == pytest.approx(s["best_params"]["material.E_pa"], rel=1e-12)
    assert best.duration_ms == 600.0
    rows = (out / "trials.csv").read_text().splitlines()
    assert len(rows) == 17 and "objective" in rows[0]
    assert (out / "history.png").stat().st_size > 10_000
    assert json.loads((out / "summary.json").read_text())["best_trial"] == s["best_trial"]
