"""`thorax bench --study` (studies/study_bench.py, solver/clock.py) on the small synthetic thorax:
the settled state is made once and reused only while it fits, the clock charges every phase of
the step without changing the physics, and the tet pass leaves the state as it found it."""
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from taichi_thorax.config import parse_config
from taichi_thorax.solver.clock import PhaseClock
from taichi_thorax.studies import study_bench
from taichi_thorax.studies.breathe import BreatheConfig
from thorax_cli.main import app


def _cfg(mesh, scale=0.05):
    p = {"settle_ms": 20.0, "breathe_ms": 100.0, "activation_scale": scale}
    alpha = {k: [0.01] * 9 for k in ("eic_lateral", "eic_dorsal", "iic_parasternal", "iic_lateral")}
    return parse_config(BreatheConfig, {"mesh": str(mesh), "protocol": p, "muscles": {"alpha": alpha}})


def test_phase_clock_charges_the_time_since_the_last_mark():
    c = PhaseClock()
    c.start()
    time.sleep(0.02)
    c.mark("a")
    time.sleep(0.01)
    c.mark("b")
    c.start()
    time.sleep(0.01)
    c.mark("a")
    assert c.seconds["a"] == pytest.approx(0.03, abs=0.01) and c.seconds["b"] == pytest.approx(0.01, abs=0.008)


def test_study_bench_profiles_every_phase_and_reuses_the_settled_state(synthetic_study_mesh, tmp_path):
    r = study_bench.run_study_bench(_cfg(synthetic_study_mesh), tmp_path / "b", steps=60)
    assert not r["settled_reused"] and (tmp_path / "b" / "settled.npz").is_file()
    assert r["steps"] == 60
    phases = r["phases_s"]
    # the step's phases as Solver._step runs them, each term by its name, and the host's rest
    assert {"tets", "gather", "muscles", "contact", "supports", "bodies", "integrate", "host"} <= set(phases)
    assert all(v >= 0 for v in phases.values()) and phases["tets"] > 0
    assert sum(phases.values()) == pytest.approx(r["profiled_step_s"], rel=1e-9)
    assert len(r["pairs_s"]) == 3 and r["step_s"] == pytest.approx(np.median([p[0] for p in r["pairs_s"]]))
    assert r["ratio"] == pytest.approx(np.median([a / b for a, b in r["pairs_s"]]))
    again = study_bench.run_study_bench(_cfg(synthetic_study_mesh), tmp_path / "b", steps=20, rounds=1)
    assert again["settled_reused"]
    # another config settles again (the key holds the resolved config)
    other = study_bench.run_study_bench(_cfg(synthetic_study_mesh, scale=0.06), tmp_path / "b", steps=20, rounds=1)
    assert not other["settled_reused"]
    # a damaged file is settled again, with the reason on the progress line
    (tmp_path / "b" / "settled.npz").write_bytes(b"PK\x03\x04 truncated")
    said = []
    study_bench.run_study_bench(_cfg(synthetic_study_mesh, scale=0.06), tmp_path / "b", steps=20,
                                progress=said.append, rounds=1)
    assert any("truncated or damaged" in m and "settling again" in m for m in said)


def test_the_clock_leaves_the_physics_alone_and_the_tet_pass_the_state(synthetic_study_mesh, tmp_path):
    from taichi_thorax.studies.assemble import assemble
    from taichi_thorax.studies.breathe import load_study_mesh

    cfg = _cfg(synthetic_study_mesh)
    mesh, path = load_study_mesh(cfg.mesh)
    asm = assemble(mesh, cfg, activation_max=cfg.protocol.activation_scale)
    settled, _ = study_bench._settled(asm, cfg, tmp_path, study_bench._key(cfg, path), None)
    _, n, volumes = study_bench._breath(asm, cfg, settled, 80)
    x_plain = asm.solver.positions()
    clock = PhaseClock()
    study_bench._breath(asm, cfg, settled, 80, clock, volumes)
    assert asm.solver.clock is None and set(clock.seconds) >= {"tets", "integrate"}
    assert n == 80 and np.abs(asm.solver.positions() - x_plain).max() < 1e-9
    moved = np.abs(x_plain - settled["node_u"] - asm.model.node_x0).max()
    assert moved > 0  # the breath's steps did move the body
    study_bench._tet_pass(asm, settled, 30)
    assert np.array_equal(asm.solver.state.node_u.to_numpy(), settled["node_u"])


def test_bench_study_names_a_bad_preset_or_mesh(tmp_path):
    r = CliRunner().invoke(app, ["bench", "--study", "coarse", "--preset", "nope", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "'nope'" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(app, ["bench", "--study", str(tmp_path / "missing.vtu"), "--out", str(tmp_path)])
    assert r.exit_code != 0 and "missing.vtu" in r.output and "Traceback" not in r.output
