"""Hill muscle law (STUDY.md §3, eqs. (1)-(4)): numpy twin, in-kernel force, static equilibrium,
activation curves, config validation and the `thorax activation` command."""
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from taichi_thorax.config import ConfigError, parse_config
from taichi_thorax.geometry.mesh import TetMesh
from taichi_thorax.model.build import build_model
from taichi_thorax.model.muscles import (ActivationCurve, ActivationSchedule, BreathTiming, GridSchedule,
                                         HillParams, MuscleConfig, MuscleError, activation_curve, build_muscles,
                                         hill_active_fl, hill_force, hill_passive, hill_passive_energy,
                                         hill_tangent_bound, quintic_coefficients, quintic_smoothstep)
from taichi_thorax.solver.explicit import Solver, SolverConfig
from taichi_thorax.solver.kernels.muscles import HillMuscles

G = 9.81


def eqs_1_to_4(lam, A, alpha, F_max=70.0, C_sh=0.8, C_PE=8.0):
    """Equations (1)-(4) written out directly, scalar by scalar."""
    out = []
    for l, a, al in np.broadcast(lam, A, alpha):
        f_ce = F_max * a * 1.25 * math.exp(-(((l - 1) / C_sh) ** 2)) * al
        f_pe = F_max / (math.exp(C_PE) - 1) * (math.exp(C_PE / 1.05 * (l - 1)) - 1) if l > 1 else 0.0
        out.append(f_ce + f_pe)
    return np.array(out)


def test_hill_force_equals_equations_1_to_4():
    lam = np.linspace(0.2, 2.0, 181)
    for A in (0.0, 0.1, 0.5, 1.0):
        for alpha in (0.001, 0.464, 1.0):
            assert np.allclose(hill_force(lam, A, alpha), eqs_1_to_4(lam, A, alpha), rtol=1e-12, atol=1e-12)
    assert np.all(hill_passive(lam[lam <= 1]) == 0.0)  # λ <= 1: no passive force
    assert hill_passive(1.0 + 1e-9) > 0
    assert hill_active_fl(1.0) == 1.25 and np.argmax(hill_active_fl(lam)) == np.argmin(np.abs(lam - 1))
    assert hill_force(1.0, 1.0) == pytest.approx(1.25 * 70.0)  # F_max = 70 mm^2 x 1 MPa
    assert HillParams().F_max == pytest.approx(70.0)
    # passive energy is the integral of F_PE over the length
    l0, lam2 = 0.03, np.linspace(1.0, 1.8, 4001)
    U = hill_passive_energy(lam2, l0)
    assert np.allclose(np.gradient(U, lam2 * l0)[1:-1], hill_passive(lam2)[1:-1], rtol=1e-3, atol=1e-6)


def pair_model(lam, sets, spaces, hang_l0=0.02, hang_mass=0.02):
    """Fixed node pairs at stretch lam (l0 = 0.1 m) plus one muscle hanging a mass from a fixed node."""
    n = len(lam)
    x = np.zeros((2 * n + 2, 3))
    x[0:2 * n:2, 1] = np.arange(n) * 0.5
    x[1:2 * n:2, 1] = np.arange(n) * 0.5
    d = np.array([0.6, 0.0, 0.8])
    x[1:2 * n:2] += 0.1 * np.asarray(lam)[:, None] * d
    x[2 * n] = (0.0, -1.0, 0.0)
    x[2 * n + 1] = (0.0, -1.0, -hang_l0)
    nodes = np.c_[np.arange(0, 2 * n, 2), np.arange(1, 2 * n, 2)]
    nodes = np.r_[nodes, [[2 * n, 2 * n + 1]]]
    rest = np.r_[np.full(n, 0.1), hang_l0]
    mesh = TetMesh(node_x=x, tet_nodes=np.zeros((0, 4), np.int32), tet_part=np.zeros(0, np.int32), part_names=())
    mass = np.ones(len(x))
    mass[-1] = hang_mass
    model = build_model(mesh, {}, fixed_nodes=np.arange(2 * n + 1), extra_node_mass=mass)
    return x, nodes, rest, model


def test_kernel_force_equals_twin_and_muscle_holds_a_mass_at_the_predicted_equilibrium():
    rng = np.random.default_rng(3)
    lam = np.r_[np.linspace(0.3, 1.9, 33), 1.0]
    n = len(lam)
    sets = rng.integers(0, 2, n)
    spaces = rng.integers(1, 10, n)
    x, nodes, rest, model = pair_model(lam, sets, spaces)
    cfg = MuscleConfig(alpha={"a": tuple(np.linspace(1.0, 0.1, 9)), "b": tuple(np.linspace(0.2, 0.9, 9))},
                       alpha_other=1.0, hill=HillParams(damping_N_s_m=1.0), curves={})
    mus = build_muscles(x, nodes, np.r_[sets, 2], ("a", "b", "hang"), np.r_[spaces, 0], None, cfg, rest_length=rest)
    s = Solver(model, SolverConfig(gravity_m_s2=(0, 0, -G), check_every=50),
               terms=[lambda c: HillMuscles(c, mus)])
    m = s.terms[0]
    A = np.array([0.3, 0.8, 0.003], np.float32)
    m.set_activation_values(A)
    # one force pass on its own: node forces are ±T e along the current direction
    s.state.node_f.fill(0.0)
    m.apply(s.dt, True)
    out = m.outputs()
    alpha = np.array([cfg.alpha_of(("a", "b")[k], int(sp)) for k, sp in zip(sets, spaces)])
    T = eqs_1_to_4(lam, A[sets].astype(float), alpha)
    assert np.allclose(out["muscle_force"][:n], T, rtol=2e-6, atol=1e-5)
    assert np.allclose(out["muscle_stretch"][:n], lam, rtol=1e-6)
    assert np.allclose(out["muscle_activation"][:n], A[sets] * alpha, rtol=1e-6)
    f = s.state.node_f.to_numpy()
    e = np.array([0.6, 0.0, 0.8])
    assert np.allclose(f[0:2 * n:2], T[:, None] * e, rtol=1e-5, atol=1e-5)   # pulls node a toward b
    assert np.allclose(f[1:2 * n:2], -T[:, None] * e, rtol=1e-5, atol=1e-5)
    assert m.energy_stored()["muscle_passive"] == pytest.approx(
        hill_passive_energy(lam, 0.1).sum() + 0.0, rel=1e-5)

    # the hanging mass settles where F_mus(λ) = m g (active branch, λ < 1, then passive only, λ > 1)
    mg = 0.02 * G
    lam_active = brentq(lambda l: hill_force(l, 0.003, 1.0) - mg, 0.3, 1.0)
    lam_passive = brentq(lambda l: hill_passive(l) - mg, 1.0, 2.0)
    hang = 2 * n + 1
    errs = []
    for a_hang, expect in ((0.003, lam_active), (0.0, lam_passive)):
        m.set_activation_values({"hang": a_hang})
        s.advance(1500, on_check=lambda sv: errs.append(sv.energy().error))
        length = -s.positions()[hang, 2] - 0.0
        assert length / 0.02 == pytest.approx(expect, rel=2e-3), a_hang
        assert abs(s.velocities()[hang, 2]) < 1e-4
    assert max(errs) < 0.02  # the balance (with the contractile work and the damper) holds
    # rest-length rule: l0 := the current length (end of settling), so λ = 1 there
    m.set_rest_lengths_from_current()
    assert m.rest_lengths()[-1] == pytest.approx(lam_passive * 0.02, rel=2e-3)
    assert np.allclose(m.rest_lengths()[:n], 0.1 * lam, rtol=1e-6)
    # checkpoint round trip
    saved = {k: v.copy() for k, v in m.arrays().items()}
    m.set_activation_values(np.zeros(3))
    m.load_arrays(saved)
    assert np.allclose(m.muscle_set_activation.to_numpy(), [0.3, 0.8, 0.0])
    assert 0 < m.stable_dt() < math.inf


@pytest.mark.parametrize("a_max", [1.0, 0.065, 0.0])
def test_stable_step_is_bounded_at_the_activation_ceiling(a_max):
    """With activation_max the muscles' stable step is 2/ω of the hanging pair (one fixed node, the
    other 0.02 kg; no damper) with k = hill_tangent_bound(λ + 0.05, activation a_max) / l0, the
    numpy twin; activations above the ceiling are refused."""
    x, nodes, rest, model = pair_model(np.array([1.0]), np.array([0]), np.array([1]))
    cfg = MuscleConfig(alpha_other=1.0, alpha={}, hill=HillParams(damping_N_s_m=0.0), curves={})
    mus = build_muscles(x, nodes, np.array([0, 0]), ("a",), np.array([0, 0]), None, cfg, rest_length=rest)
    s = Solver(model, SolverConfig(gravity_m_s2=(0, 0, 0)), terms=[lambda c: HillMuscles(c, mus, activation_max=a_max)])
    m = s.terms[0]
    k = hill_tangent_bound(1.0 + 0.05, 70.0, 0.8, 8.0, alpha_max_activation=a_max) / 0.02  # the hanging one
    w = 1.0 / 0.02 + 1.0  # inverse masses of the two ends (the fixed one weighs 1 kg; the bound ignores fixity)
    assert m.stable_dt() == pytest.approx(2.0 / math.sqrt(k * w), rel=1e-5)
    m.set_activation_values([a_max])
    if a_max < 1.0:
        with pytest.raises(ValueError, match="activation_max"):
            m.set_activation_values([a_max + 0.01])
    with pytest.raises(ValueError, match="activation_max"):
        HillMuscles(s, mus, activation_max=1.5)


def test_activation_quintic_shapes():
    tm = BreathTiming()
    assert tm.t_insp_s == pytest.approx(0.4)
    t = np.linspace(1.9, 3.1, 12001)
    insp = activation_curve(ActivationCurve(role="inspiratory"), tm, t)
    expi = activation_curve(ActivationCurve(role="expiratory"), tm, t)
    assert insp.min() >= 0 and insp.max() == pytest.approx(1.0) and expi.max() == pytest.approx(1.0)
    # inspiratory: 0 before breathing, onset at its start, maximum at 0.9 T_i (toward end-inspiration)
    assert np.all(insp[t < 2.0] == 0) and insp[np.searchsorted(t, 2.01)] > 0
    assert t[np.argmax(insp)] == pytest.approx(2.0 + 0.9 * 0.4, abs=2e-4)
    # expiratory: starts at the start of expiration, maximum at mid-expiration, 0 at the end
    assert np.all(expi[t <= 2.4] == 0) and expi[np.searchsorted(t, 2.41)] > 0
    assert t[np.argmax(expi)] == pytest.approx(2.4 + 0.3, abs=2e-4)
    assert expi[np.searchsorted(t, 3.0)] == pytest.approx(0.0, abs=1e-9)
    # C1 (and C2) smooth: no jump in slope anywhere
    d = np.diff(insp) / np.diff(t)
    assert np.abs(np.diff(d)).max() < 0.05 * np.abs(d).max()
    # quintic smoothstep and its power-series coefficients agree
    c = quintic_coefficients(2.0, 2.36)
    tt = np.linspace(2.0, 2.36, 7)
    assert np.allclose(np.polynomial.polynomial.polyval(tt, c), quintic_smoothstep((tt - 2.0) / 0.36))
    assert quintic_smoothstep(0.5) == 0.5
    # it never leaves [0, 1], even by rounding near s = 1 (1 - S is the falling piece: a run once
    # stopped on an activation of -1.3e-16)
    s_near = np.linspace(1 - 1e-4, 1.0, 100001)
    assert quintic_smoothstep(s_near).max() <= 1.0 and quintic_smoothstep(1 - s_near).min() >= 0.0
    # a delayed onset
    late = activation_curve(ActivationCurve(role="inspiratory", onset=0.43), tm, t)
    assert np.all(late[t < 2.0 + 0.43 * 0.4 - 1e-9] == 0)


def test_activation_table_csv_and_schedule(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("time_ms,activation\n0,0\n100,0.5\n300,1\n600,0\n")
    cfg = MuscleConfig(curves={"eic_lateral": ActivationCurve(shape="table", table_csv=str(p)),
                               "iic_lateral": ActivationCurve(role="expiratory"),
                               "eic_dorsal": ActivationCurve(shape="off")})
    sch = ActivationSchedule(("eic_lateral", "eic_dorsal", "iic_lateral"), cfg)
    v = sch.values(2.2)  # 200 ms into the breath
    assert v[0] == pytest.approx(0.75) and v[1] == 0.0 and v[2] == 0.0
    assert sch.values(1.0)[0] == 0.0  # before breathing
    # on a control grid: the same values, looked up at the grid's times and computed elsewhere
    grid = GridSchedule(sch, 2.0, 3.0, 5e-4)
    ts = [2.0 + k * 5e-4 for k in range(0, 2001, 37)] + [2.00031, 0.5]
    assert np.array_equal(np.array([grid.values(t) for t in ts]), np.array([sch.values(t) for t in ts]))
    assert np.array_equal(sch.values_on(ts), np.array([sch.values(t) for t in ts]))
    bad = tmp_path / "bad.csv"
    bad.write_text("time_ms,activation\n0,0\n100,1.5\n")
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        ActivationSchedule(("eic_lateral",), MuscleConfig(curves={"eic_lateral": ActivationCurve(shape="table",
                                                                                                 table_csv=str(bad))}))
    with pytest.raises(ValueError, match="increase"):
        ActivationCurve(shape="table", table=((0, 0), (0, 1)))


def test_muscle_config_validation():
    cfg = MuscleConfig()
    assert cfg.alpha_of("eic_lateral", 1) == 0.928 and cfg.alpha_of("eic_lateral", 6) == 0.001
    # the dorsal and parasternal defaults follow from the measured discharge frequencies [Hz]
    # (module constants' comment): alpha = 0.464 / 6.0 Hz per Hz
    per_hz = 0.464 / 6.0
    dorsal = [11.9, 11.9, 11.9, (11.9 + 6.7) / 2, 6.7, 6.7 / 2]
    para = [8.9 * f / 10.7 for f in (13.4, 12.05, 10.7, 9.35, 8.0, 6.65)]
    for name, hz in (("eic_dorsal", dorsal), ("iic_parasternal", para)):
        got = [cfg.alpha_of(name, k) for k in range(1, 10)]
        np.testing.assert_allclose(got[:6], np.array(hz) * per_hz, atol=1.5e-3)
        assert got[6:] == [0.001] * 3  # the dorsal 7th space is silent; 7-9 carry no parasternals
    assert cfg.curves["iic_lateral"].role == "expiratory" and cfg.curves["eic_lateral"].role == "inspiratory"
    with pytest.raises(ConfigError, match="alpha.eic_lateral"):
        parse_config(MuscleConfig, {"alpha": {"eic_lateral": [0.9, 0.5]}})
    with pytest.raises(ConfigError, match="hill.C_sh"):
        parse_config(MuscleConfig, {"hill": {"C_sh": -1}})
    # a partial table keeps the other sets' defaults (dropping them would fail the model build
    # with "no alpha for spring set 'eic_lateral'")
    part = parse_config(MuscleConfig, {"alpha": {"eic_dorsal": [1.0] * 9}, "curves": {"eic_dorsal": {"onset": 0.4}}})
    assert part.alpha["eic_dorsal"] == (1.0,) * 9 and part.alpha["eic_lateral"] == cfg.alpha["eic_lateral"]
    assert set(part.alpha) == set(cfg.alpha) and set(part.curves) == set(cfg.curves)
    assert part.curves["eic_dorsal"].onset == 0.4 and part.curves["iic_lateral"] == cfg.curves["iic_lateral"]
    with pytest.raises(ConfigError, match="onset < peak < end"):
        parse_config(MuscleConfig, {"curves": {"x": {"onset": 1.2, "peak": 1.0}}})
    x = np.zeros((2, 3))
    x[1, 0] = 0.01
    with pytest.raises(MuscleError, match="no alpha for spring set 'mystery'"):
        build_muscles(x, [[0, 1]], [0], ("mystery",), [3], None, cfg)
    with pytest.raises(MuscleError, match="itself"):
        build_muscles(x, [[1, 1]], [0], ("eic_lateral",), [3], None, cfg)


def test_activation_command_writes_pngs_and_alpha_table(tmp_path):
    import typer
    from typer.testing import CliRunner

    from thorax_cli.activation_cmd import register
    from thorax_cli.errors import ThoraxGroup

    app = typer.Typer(cls=ThoraxGroup)  # the `thorax` app's error handler

    @app.callback()
    def _main():
        pass

    register(app)
    r = CliRunner().invoke(app, ["activation", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    for name in ("activation.png", "force_length.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert "eic_lateral" in r.output and "0.928" in r.output and "0.697" in r.output
    bad = tmp_path / "bad.toml"
    bad.write_text("[hill]\nC_sh = -2\n")
    r = CliRunner().invoke(app, ["activation", "--out", str(tmp_path), "--config", str(bad)])
    assert r.exit_code == 2 and "hill.C_sh" in r.output
