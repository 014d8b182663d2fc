"""The compression study (studies/compress.py): the closed-form answer, a stop and resume, and
its config's errors. The law itself is checked point by point in tests/contact/test_contact_foam.py."""
import numpy as np
import pytest

from taichi_thorax.config import ConfigError, parse_config, with_values
from taichi_thorax.studies.compress import CompressConfig, Interrupted, analytic_top_displacement, run_compress


def test_block_matches_the_closed_form(tmp_path):
    """Soft foam (E 5 kPa, nu 0.3, 60 kg/m^3) under 1.5 kPa and its own weight: 24 % compression,
    top displacement and lateral stretch within 0.5 % of the closed form."""
    s = run_compress(CompressConfig(duration_ms=600.0), tmp_path / "run")
    a = s["analytic"]
    assert a["strain"] < -0.2
    assert s["top_displacement_mm"] == pytest.approx(a["top_displacement_mm"], rel=5e-3)
    assert s["lateral_stretch"] == pytest.approx(a["lateral_stretch"], rel=5e-3)
    assert abs(s["drift_mm"]) < 1e-3 * abs(s["top_displacement_mm"])  # at rest
    assert (tmp_path / "run" / "history.csv").read_text().startswith("time_s,top_displacement_mm")


def test_closed_form_limits():
    """Small load: the strain is p / E (Hooke); no density, no load: no displacement."""
    cfg = CompressConfig(material={"E_pa": 5e3, "rho_kg_m3": 1e-6}, pressure_Pa=5.0)
    assert analytic_top_displacement(cfg)["top_displacement_m"] / 0.1 == pytest.approx(-5.0 / 5e3, rel=2e-3)
    cfg = CompressConfig(material={"kind": "neo_hookean", "E_pa": 5e3, "nu": 0.3, "rho_kg_m3": 60.0})
    assert analytic_top_displacement(cfg) is None


def test_stopped_run_resumes_to_the_same_answer(tmp_path):
    cfg = CompressConfig(duration_ms=600.0, checkpoint_every_ms=100.0)
    with pytest.raises(Interrupted):
        run_compress(cfg, tmp_path / "a", stop_at_step=300)
    resumed = run_compress(cfg, tmp_path / "a", resume=True)
    whole = run_compress(cfg, tmp_path / "b")
    assert resumed["timing"]["segments"] == 2 and whole["timing"]["segments"] == 1
    assert resumed["top_displacement_mm"] == pytest.approx(whole["top_displacement_mm"], rel=1e-6)


@pytest.mark.parametrize("values, key", [({"material.E_pa": -1.0}, "material.E_pa"),
                                         ({"block.cells": [0, 2, 2]}, "block.cells.0"),
                                         ({"material.Epa": 1.0}, "material.Epa"),
                                         ({"pressure_Pa": "high"}, "pressure_Pa")])
def test_bad_values_name_the_key(values, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        with_values(CompressConfig(), values, "spec.toml")


def test_any_material_kind_loads():
    cfg = parse_config(CompressConfig, {"material": {"kind": "mooney_rivlin", "c1_pa": 1e3, "c2_pa": 2e2,
                                                     "bulk_pa": 5e4, "rho_kg_m3": 1000.0}})
    assert type(cfg.material).__name__ == "MooneyRivlin"
    assert cfg.material.c1_pa == 1e3


def test_resuming_a_finished_run_adds_no_sample(tmp_path):
    """`--resume` on a finished run has nothing left to step: its history keeps one row per
    sample, the end's included once (runner.StageRunner.final_sampled, kept in the checkpoint)."""
    cfg = CompressConfig(duration_ms=200.0, checkpoint_every_ms=100.0)
    first = run_compress(cfg, tmp_path / "a")
    rows = (tmp_path / "a" / "history.csv").read_text().splitlines()
    again = run_compress(cfg, tmp_path / "a", resume=True)
    assert (tmp_path / "a" / "history.csv").read_text().splitlines() == rows
    times = [float(r.split(",")[0]) for r in rows[1:]]
    assert len(times) == len(set(times))
    assert again["top_displacement_mm"] == first["top_displacement_mm"]
