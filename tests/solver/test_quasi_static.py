"""Quasi-static accuracy: damped relaxation at the physical step reaches the static answer.

Each case is a model whose static answer is known in closed form (the nonlinear neo-Hookean
law in uniaxial strain or stress, so no small-strain approximation enters), placed 0.5 m from the
origin as the anatomy is: there, float32 positions froze a slow relaxation short of equilibrium
(the last steps' dt |v| fell below half the float spacing of a coordinate). The relaxation runs
at the solver's own CFL step with no mass scaling, damped at twice the first mode's frequency.
"""
import math

import numpy as np
import pytest

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.model.build import build_model
from taichi_thorax.model.contact import ContactConfig, build_contact, ground_wall
from taichi_thorax.model.materials import HyperFoam, NeoHookean
from taichi_thorax.solver.errors import InstabilityError
from taichi_thorax.solver.explicit import Solver, SolverConfig
from taichi_thorax.solver.kernels.contact import BodyContact
from taichi_thorax.studies.contact_bench import block_on_mattress

E, RHO, L, NZ = 2e4, 1000.0, 0.1, 40
G = 0.2  # [m/s^2] a light load: the last steps of the relaxation move a few 1e-10 m per step
ORIGIN = (0.3, 0.3, 0.5)


def _lame(nu):
    return E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))


def _uniaxial_displacement(Z, stress, lame, n=4001):
    """u_z(Z) = int_0^Z (lambda - 1) dZ' [m] for a stretch lambda(Z') with P_zz(lambda) = stress(Z')
    under F = diag(1, 1, lambda) (Newton on P_zz = mu lambda - (mu - lam ln lambda) / lambda)."""
    mu, lam = lame
    zs = np.linspace(0.0, L, n)
    P = stress(zs)
    s = np.ones_like(zs)
    for _ in range(60):
        f = mu * s - (mu - lam * np.log(s)) / s - P
        s -= f / (mu + mu / s**2 + lam * (1.0 - np.log(s)) / s**2)
    e = s - 1.0
    u = np.concatenate([[0.0], np.cumsum(0.5 * (e[1:] + e[:-1]) * np.diff(zs))])
    return np.interp(Z, zs, u)


def _relax(solver, w1, t_end):
    """Damped relaxation (alpha = 2 w1: every mode decays at least as fast as e^(-w1 t))."""
    solver.damping_per_s = 2.0 * w1
    solver.advance_to(t_end)


def _column(nu=0.3):
    """A column of 1 x 1 x NZ cells on a fixed base, its lateral faces on rollers."""
    mesh = box_mesh(1, 1, NZ, (L / NZ, L / NZ, L), origin=ORIGIN)
    fixed = np.zeros((mesh.n_nodes, 3), bool)
    fixed[:, :2] = True  # every node lies on the rollers of two lateral faces
    fixed[mesh.node_sets["zmin"]] = True
    model = build_model(mesh, {"box": NeoHookean(E_pa=E, nu=nu, rho_kg_m3=RHO)}, fixed_dofs=fixed)
    s = Solver(model, SolverConfig(gravity_m_s2=(0.0, 0.0, -G), dt_max_s=1e-2))
    return mesh, model, s


def test_self_weight_column_on_rollers_reaches_the_static_answer():
    """Uniaxial strain: P_zz(Z) = -rho g (L - Z); small strain u = -rho g / E_c (L Z - Z^2 / 2),
    E_c = E (1 - nu) / ((1 + nu)(1 - 2 nu)), here with the neo-Hookean stretch instead. The mesh's
    lumped masses match its face areas layer by layer, so the uniform-layer field is the discrete
    answer too, up to the free top layer (O(h^2): 3e-4 at 40 layers)."""
    nu = 0.3
    mesh, model, s = _column(nu)
    mu, lam = _lame(nu)
    w1 = math.pi / 2 * math.sqrt((lam + 2 * mu) / RHO) / L
    # the physical step: the CFL estimate of the unscaled masses
    assert np.array_equal(model.node_mass, model.node_mass_phys) and s.dt == s.stable_dt() < 1e-2
    _relax(s, w1, 16.0 / w1)
    Z = mesh.node_x[:, 2] - ORIGIN[2]
    u_ref = _uniaxial_displacement(Z, lambda z: -RHO * G * (L - z), (mu, lam))
    u = s.displacements()
    assert np.abs(u[:, 2] - u_ref).max() < 1e-3 * np.abs(u_ref).max()
    assert np.all(u[:, :2] == 0.0)
    # the same state through positions(): reference + displacement
    np.testing.assert_allclose(s.positions(), model.node_x0.astype(np.float64) + u, rtol=0, atol=1e-15)
    eq = s.equilibrium()
    assert eq.residual_force_ratio < 1e-3
    assert eq.support_to_weight == pytest.approx(1.0, abs=1e-3)
    np.testing.assert_allclose(eq.weight_N, [0.0, 0.0, -RHO * G * L * (L / NZ) ** 2], rtol=1e-6)


def test_hanging_block_reaches_the_static_answer():
    """A 2 x 2 x NZ block hangs from its clamped top face, its lateral faces on rollers: uniaxial
    strain in tension, P_zz = rho g Z with Z measured up from the free bottom (the weight below).
    Its middle column of nodes is free in X and Y and stays on the axis by the load's symmetry
    up to the Kuhn split's (1e-4 of u)."""
    mesh = box_mesh(2, 2, NZ, (2 * L / NZ, 2 * L / NZ, L), origin=ORIGIN)
    fixed = np.zeros((mesh.n_nodes, 3), bool)
    for axis, name in enumerate("xy"):
        fixed[mesh.node_sets[f"{name}min"], axis] = fixed[mesh.node_sets[f"{name}max"], axis] = True
    fixed[mesh.node_sets["zmax"]] = True
    nu = 0.3
    model = build_model(mesh, {"box": NeoHookean(E_pa=E, nu=nu, rho_kg_m3=RHO)}, fixed_dofs=fixed)
    s = Solver(model, SolverConfig(gravity_m_s2=(0.0, 0.0, -G), dt_max_s=1e-2))
    mu, lam = _lame(nu)
    w1 = math.pi / 2 * math.sqrt((lam + 2 * mu) / RHO) / L
    _relax(s, w1, 16.0 / w1)
    Z = mesh.node_x[:, 2] - ORIGIN[2]
    # the stretch at depth d = L - Z below the top carries the weight below it, rho g (L - d)
    u_ref = -_uniaxial_displacement(L - Z, lambda d: RHO * G * (L - d), (mu, lam))
    u = s.displacements()
    assert np.abs(u[:, 2] - u_ref).max() < 1e-3 * np.abs(u_ref).max()
    assert np.abs(u[:, :2]).max() < 1e-3 * np.abs(u_ref).max()
    eq = s.equilibrium()
    assert eq.residual_force_ratio < 1e-3
    assert eq.support_to_weight == pytest.approx(1.0, abs=1e-3)


def test_a_model_at_rest_does_not_creep():
    """Unloaded, the reference state is exactly static (F = I + 0, no force at all); loaded and
    relaxed, an undamped run stays where it is (no drift of the settled shape)."""
    mesh, model, s = _column()
    s.set_gravity((0.0, 0.0, 0.0))
    s.advance(500)
    assert np.all(s.displacements() == 0.0) and np.all(s.velocities() == 0.0)
    s.set_gravity((0.0, 0.0, -G))
    mu, lam = _lame(0.3)
    w1 = math.pi / 2 * math.sqrt((lam + 2 * mu) / RHO) / L
    _relax(s, w1, s.state.time + 12.0 / w1)
    u0 = s.displacements()
    s.damping_per_s = 0.0
    s.advance_to(s.state.time + 4 * (2 * math.pi / w1))  # four periods of the first mode, undamped
    drift = np.abs(s.displacements() - u0).max()
    assert drift < 1e-4 * np.abs(u0).max()


def test_displacements_survive_a_checkpoint():
    """The checkpoint stores node_u (f64); a restore reproduces it bit for bit, and a checkpoint
    of the older format (f32 positions 'node_x') is read as node_x - node_x0."""
    mesh, model, s = _column()
    s.advance(200)
    ck = s.checkpoint()
    assert "node_u" in ck and "node_x" not in ck and ck["node_u"].dtype == np.float64
    s2 = Solver(model, SolverConfig(gravity_m_s2=(0.0, 0.0, -G), dt_max_s=1e-2))
    s2.restore(ck)
    np.testing.assert_array_equal(s2.displacements(), s.displacements())
    old = {k: v for k, v in ck.items() if k != "node_u"}
    old["node_x"] = s.positions().astype(np.float32)
    s2.restore(old)
    np.testing.assert_allclose(s2.positions(), s.positions(), atol=1e-7)


# ----------------------------------------------------------------- the instability report
def _assert_report(err, model):
    assert err.step > 0 and err.time_s > 0 and err.dt_s > 0
    assert (err.node is not None) != (err.tet is not None)
    assert err.part in model.part_names or err.part.startswith("body ")
    msg = str(err)
    assert f"step {err.step} " in msg and "dt_s" in msg and "Hint" in msg and repr(err.part) in msg
    assert (f"node {err.node} " in msg) if err.node is not None else (f"tet {err.tet} " in msg)


def test_too_large_a_step_is_reported_with_step_time_element_part_and_dt_s():
    mesh = box_mesh(2, 2, 2, (0.05, 0.05, 0.05))
    model = build_model(mesh, {"box": NeoHookean(E_pa=1e6, nu=0.3, rho_kg_m3=1000.0)},
                        fixed_nodes=mesh.node_sets["zmin"])
    s = Solver(model, SolverConfig(dt_s=5e-3, check_every=10, gravity_m_s2=(0, 0, -9.81)))
    with pytest.raises(InstabilityError) as info:
        s.advance(2000)
    _assert_report(info.value, model)
    assert info.value.part == "box"


def _contact_scene(dt_s=None, check_every=100):
    mesh = block_on_mattress()
    model = build_model(mesh, {"mattress": HyperFoam(E_pa=5e3, nu=0.3, rho_kg_m3=60.0),
                               "block": NeoHookean(E_pa=20e3, nu=0.3, rho_kg_m3=1000.0)},
                        walls=(ground_wall(0.0),))
    cm = build_contact(model, {"block": "block", "mattress": "mattress"}, [("block", "mattress")], ContactConfig())
    s = Solver(model, SolverConfig(damping_per_s=30.0, check_every=check_every, dt_s=dt_s),
               terms=[lambda c: BodyContact(c, cm)])
    return mesh, model, cm, s


def test_a_blow_up_the_contact_broad_phase_sees_first_is_the_same_report():
    """A surface node thrown 100 m away (finite, so the NaN check would not see it): the broad
    phase's rebuild finds a triangle spanning thousands of cells, and the user gets the
    InstabilityError naming that node and its part, not the broad phase's own error."""
    mesh, model, cm, s = _contact_scene(check_every=10**6)
    s.advance(3)
    node = int(cm.tri_nodes[0, 1])
    x = s.positions()
    x[node] += 100.0
    s.set_positions(x)
    with pytest.raises(InstabilityError) as info:
        s.advance(5)
    _assert_report(info.value, model)
    assert info.value.node == node and "broad-phase" in str(info.value)


def test_too_large_a_step_with_contact_is_reported_as_an_instability():
    """The issue's case in small: dt_s far above the contact's stable step. Whichever check or
    kernel sees the blow-up first, it is the InstabilityError with step, element, part, dt_s."""
    mesh, model, cm, s = _contact_scene(dt_s=2e-3)
    with pytest.raises(InstabilityError) as info:
        s.advance(5000)
    _assert_report(info.value, model)


def test_equilibrium_without_weight_is_json_able(tmp_path):
    """Under zero gravity there is no weight to compare the residual with: the ratios are None in
    the summary's JSON (strict JSON has no inf or NaN), not an error that loses the summary."""
    import json

    from taichi_thorax.io.atomic import atomic_write_json
    from taichi_thorax.solver.control import Control

    mesh = box_mesh(1, 1, 1, (0.1, 0.1, 0.1))
    model = build_model(mesh, {"box": NeoHookean(E_pa=1e4, nu=0.3, rho_kg_m3=1000.0)},
                        fixed_nodes=mesh.node_sets["xmin"])
    s = Solver(model, SolverConfig(gravity_m_s2=(0.0, 0.0, 0.0)))
    s.set_control(Control(gravity_m_s2=(0.0, 0.0, 0.0)))
    s.advance(3)
    d = s.equilibrium().as_dict()
    assert d["support_to_weight"] is None and d["residual_force_ratio"] in (None, 0.0)
    atomic_write_json(tmp_path / "e.json", d)
    assert json.loads((tmp_path / "e.json").read_text())["support_to_weight"] is None
