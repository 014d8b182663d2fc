"""The control run (studies.control): the same config with no drive, its drift reported in the
main run's summary.json. One driven run and its control on the synthetic thorax, kept short.

The synthetic ribs float free of tissue, so there the muscles do not move the skin; the drive
that does is the diaphragm's pressure on the viscera (with the rib-tip landmarks its costal
insertions need). Gravity is off: the synthetic body does not settle in a few milliseconds, and
with nothing else acting the control's markers must stay where they are.
"""
import json

import pytest

from taichi_thorax.config import parse_config
from taichi_thorax.studies.breathe import BreatheConfig, run_breathe
from taichi_thorax.studies.control import control_config, existing_control, run_control
from taichi_thorax.studies.markers import MARKERS

PROTOCOL = {"settle_ms": 4.0, "breathe_ms": 30.0, "checkpoint_every_ms": 10.0, "vtk_frames_settle": 0,
            "vtk_frames_breathe": 0}


def _cfg(mesh):
    return parse_config(BreatheConfig, {"mesh": str(mesh), "protocol": PROTOCOL, "diaphragm": {"pdi_kPa": 2.0},
                                        "solver": {"gravity_m_s2": [0.0, 0.0, 0.0]}})


def test_control_config_turns_every_drive_off():
    cfg = BreatheConfig(mesh="coarse", protocol={"activation_scale": 0.06, "settle_ms": 100.0},
                        diaphragm={"pdi_kPa": 1.0})
    c = control_config(cfg)
    assert c.protocol.activation_scale == 0.0 and c.diaphragm.pdi_kPa == 0.0
    # nothing else changes: the protocol's times (and the muscles' timing derived from them), the model
    a, b = cfg.to_dict(), c.to_dict()
    a["protocol"].pop("activation_scale"), b["protocol"].pop("activation_scale")
    a["diaphragm"].pop("pdi_kPa"), b["diaphragm"].pop("pdi_kPa")
    assert a == b and c.muscles.timing == cfg.muscles.timing
    assert control_config(c) == c


def test_the_control_run_does_not_drift_and_its_drift_goes_into_the_main_summary(
        synthetic_study_mesh_with_rib_tips, tmp_path):
    cfg, out = _cfg(synthetic_study_mesh_with_rib_tips), tmp_path / "run"
    main = run_breathe(cfg, out, preset="physiological")
    assert main["control"] is None and main["preset"] == "physiological"
    amplitude = max(abs(main["markers"][m][c]) for m in MARKERS for c in ("normal_mm", "tangential_mm"))
    assert amplitude > 1e-3  # the diaphragm moves the skin
    summary = run_control(cfg, out, preset="physiological")
    ctl = summary["control"]
    assert ctl["out"] == "control" and ctl["end_inspiration_ms"] == pytest.approx(main["end_inspiration_ms"], abs=1e-6)
    assert set(ctl["markers"]) == set(MARKERS)
    values = [abs(ctl["markers"][m][c]) for m in MARKERS for c in ("normal_mm", "tangential_mm")]
    assert ctl["max_abs_mm"] == max(values) < 1e-3 * amplitude
    assert json.loads((out / "summary.json").read_text())["control"] == ctl
    own = json.loads((out / "control" / "summary.json").read_text())
    assert own["activation_scale"] == 0.0 and own["preset"] == "physiological" and "load" not in own["diaphragm"]
    # a main run that finds the finished control beside it reports it; another config does not match it
    assert existing_control(cfg, out, main["end_inspiration_ms"]) == ctl
    other = parse_config(BreatheConfig, {**cfg.editable_dict(), "protocol": {**PROTOCOL, "breathe_damping_per_s": 3.0}})
    assert existing_control(other, out, main["end_inspiration_ms"]) is None
