"""`--preset` and `--control` of `thorax breathe` and `thorax validate` (cli/breathe_cmd.py,
studies.presets), with the study replaced by a stand-in: no test here starts a solver."""
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

import thorax_cli.breathe_cmd as cmd
from taichi_thorax.config import load_toml, parse_config
from taichi_thorax.studies.breathe import BreatheConfig
from taichi_thorax.studies.markers import MARKERS
from taichi_thorax.studies.presets import PRESETS, found_presets, preset_path, presets_dir
from thorax_cli.main import app

ROOT = Path(__file__).resolve().parents[2]
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _summary(name: str, shift: float) -> dict:
    rows = [{"marker": m, "component": c, "simulated_mm": shift + i, "exp_mean_mm": 1.0, "exp_sd_mm": 0.5,
             "within_1sd": i == 0, "same_sign": True}
            for c in ("normal", "tangential") for i, m in enumerate(MARKERS)]
    return {"comparison": rows, "n_within_1sd": 2, "n_same_sign": 16, "lung_volume_rise_ml": 400.0 + shift,
            "volumes_ml": {"lung": 400.0 + shift, "rcp": 100.0, "rca": 50.0, "abdomen": 150.0, "chest_wall": 300.0,
                           "rib_cage_share": 0.5}, "preset": name, "control": None,
            "timing": {"wall_s": 1.0, "steps": 10, "dt_s": 1e-4, "steps_per_s": 10.0}}


@pytest.fixture()
def calls(monkeypatch):
    """The study runs the commands asked for, in order: (cfg, out, preset, control); each returns
    a summary of its own (the paper preset's values shifted by 10)."""
    seen = []

    def fake_run(cfg, out, resume, threads, arch, config=None, overwrite=False, preset=None, control=False):
        seen.append((cfg, Path(out), preset, control))
        s = _summary(preset, 10.0 if preset == "paper" else 0.0)
        if control:
            s["control"] = {"markers": {}, "max_abs_mm": 0.01, "out": "control"}
        return s

    monkeypatch.setattr(cmd, "_run", fake_run)
    monkeypatch.setattr(cmd, "_preflight", lambda cfg, config: None)
    monkeypatch.delenv("THORAX_DEBUG", raising=False)
    return seen


def fails(r, code, *words):
    assert r.exit_code == code, r.output
    assert isinstance(r.exception, SystemExit) and "Traceback" not in r.output and "error:" in r.output
    assert len([ln for ln in r.output.splitlines() if ln.strip()]) == 1, r.output  # one line
    for w in words:
        assert str(w) in r.output.replace("\n", ""), (w, r.output)


def test_the_presets_are_the_repository_files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # resolved from the package, not the working directory
    assert presets_dir() == ROOT / "runs"
    for name in PRESETS:
        assert preset_path(name) == ROOT / "runs" / f"{name}.toml"
    # the spec files of the parameter studies in runs/ are not presets
    found = found_presets()
    assert set(PRESETS) <= set(found) and "sweep_activation" not in found and "screening" not in found


@pytest.mark.parametrize("command", ["breathe", "validate"])
def test_a_preset_and_a_config_together_are_refused(calls, tmp_path, command):
    cfg = tmp_path / "mine.toml"
    cfg.write_text('mesh = "coarse"\n')
    fails(run(command, "--preset", "paper", "--config", cfg, "--out", tmp_path / "o"), 2, "--preset", "--config",
          "exclude each other")
    assert calls == []


@pytest.mark.parametrize("command", ["breathe", "validate"])
def test_an_unknown_preset_is_named_with_its_path_and_the_presets_found(calls, tmp_path, command):
    fails(run(command, "--preset", "physiologcal", "--out", tmp_path / "o"), 2, "'physiologcal'",
          ROOT / "runs" / "physiologcal.toml", "physiological", "paper")
    fails(run(command, "--preset", "../breathe", "--out", tmp_path / "o"), 2, "'../breathe'")
    assert calls == []


def test_breathe_from_a_preset_records_it_and_the_control_runs_after_the_main_run(calls, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run("breathe", "--preset", "paper", "--mesh", "coarse", "--json")
    assert r.exit_code == 0, r.output
    (cfg, out, preset, control), = calls
    assert preset == "paper" and not control and out == Path("runs") / "breathe-paper-coarse"
    paper = load_toml(BreatheConfig, ROOT / "runs" / "paper.toml")
    assert cfg.mesh == "coarse" and cfg.protocol.activation_scale == paper.protocol.activation_scale
    assert not cfg.scalenes.enabled and not cfg.diaphragm_muscle.enabled  # the intercostals alone
    assert json.loads(r.output)["preset"] == "paper"
    calls.clear()
    # neither --preset nor --config: the main study, the physiological preset (STUDY.md §4.1)
    r = run("breathe", "--mesh", "coarse", "--control", "--out", tmp_path / "o", "--json")
    assert r.exit_code == 0, r.output
    assert [(c[1], c[2], c[3]) for c in calls] == [(tmp_path / "o", "physiological", False),
                                                  (tmp_path / "o", "physiological", True)]
    phys = load_toml(BreatheConfig, ROOT / "runs" / "physiological.toml")
    assert calls[0][0] == parse_config(BreatheConfig, {**phys.editable_dict(), "mesh": "coarse"}, "phys")
    assert calls[0][0].diaphragm_muscle.enabled and calls[0][0].scalenes.enabled
    assert json.loads(r.output)["control"]["out"] == "control"
    calls.clear()
    cfg = tmp_path / "mine.toml"  # a config file: that config, no preset
    cfg.write_text('mesh = "coarse"\n')
    assert run("breathe", "--config", cfg, "--out", tmp_path / "p", "--json").exit_code == 0
    assert calls[0][2] is None and calls[0][0] == BreatheConfig(mesh="coarse")


def test_validate_runs_both_presets_side_by_side(calls, tmp_path):
    r = run("validate", "--mesh", "coarse", "--out", tmp_path / "v", "--json")
    assert r.exit_code == 0, r.output
    assert [(c[1], c[2]) for c in calls] == [(tmp_path / "v" / n, n) for n in PRESETS]
    assert all(c[0].mesh == "coarse" for c in calls)
    d = json.loads(r.output)
    assert list(d) == ["physiological", "paper"]
    for name, shift in (("physiological", 0.0), ("paper", 10.0)):
        assert set(d[name]) == {"comparison", "n_within_1sd", "n_same_sign", "volumes_ml", "diaphragm"}
        assert len(d[name]["comparison"]) == 16 and d[name]["comparison"][1]["simulated_mm"] == shift + 1
        assert d[name]["volumes_ml"]["lung"] == 400.0 + shift and d[name]["volumes_ml"]["rib_cage_share"] == 0.5
    calls.clear()
    r = run("validate", "--mesh", "coarse", "--out", tmp_path / "v")
    assert r.exit_code == 0, r.output
    for words in ("physiological", "paper", "1.00 ± 0.50", "within 1 SD", "2/16", "lung volume rise", "400",
                  "410", "rib-cage share", "50", "dome excursion"):
        assert words in r.output, (words, r.output)
    # the chart of both presets beside the experiment
    png = tmp_path / "v" / "presets_vs_experiment.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_validate_with_a_preset_is_one_run_as_before(calls, tmp_path):
    r = run("validate", "--preset", "physiological", "--mesh", "coarse", "--out", tmp_path / "v", "--json")
    assert r.exit_code == 0, r.output
    assert [(c[1], c[2]) for c in calls] == [(tmp_path / "v", "physiological")]
    assert set(json.loads(r.output)) == {"comparison", "n_within_1sd", "n_same_sign"}
