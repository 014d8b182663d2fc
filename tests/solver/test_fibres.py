"""Tension-only fibre reinforcement: kernel against twin, P = d psi/dF, rigid motion, small-strain
stiffness along and across the fibres, no compression, the time step, and the hoop directions."""
import numpy as np
import pytest
import taichi as ti

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.model.build import ModelError, build_model
from taichi_thorax.model.fibres import hoop_directions
from taichi_thorax.model.materials import NeoHookean, fibre_pk1, fibre_psi, lame
from taichi_thorax.solver.explicit import Solver, SolverConfig
from taichi_thorax.solver.kernels.tets import fibre_stress

RNG = np.random.default_rng(11)
E_M, NU, E_F = 1e4, 0.3, 2e6   # matrix [Pa], Poisson, fibre modulus [Pa]


@ti.kernel
def _eval_fibre(F: ti.types.ndarray(), a: ti.types.ndarray(), P: ti.types.ndarray(), psi: ti.types.ndarray(),
                k: ti.f32):
    for n in range(F.shape[0]):
        f = ti.Matrix.zero(ti.f32, 3, 3)
        for i, j in ti.static(ti.ndrange(3, 3)):
            f[i, j] = F[n, i, j]
        v = ti.Vector([a[n, 0], a[n, 1], a[n, 2]])
        p, e = fibre_stress(f, v, k)
        for i, j in ti.static(ti.ndrange(3, 3)):
            P[n, i, j] = p[i, j]
        psi[n] = e


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_kernel_fibre_law_matches_numpy_twin():
    F = np.eye(3) + 0.2 * RNG.standard_normal((300, 3, 3))
    a = _unit(RNG.standard_normal((300, 3)))
    k = 0.25 * E_F
    P = np.zeros(F.shape, np.float32)
    psi = np.zeros(len(F), np.float32)
    _eval_fibre(F.astype(np.float32), a.astype(np.float32), P, psi, k)
    ref = fibre_pk1(F, a, k)
    assert np.count_nonzero(np.abs(ref).sum(axis=(1, 2))) > 50  # some fibres in tension, some not
    np.testing.assert_allclose(P, ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max())
    np.testing.assert_allclose(psi, fibre_psi(F, a, k), rtol=1e-3, atol=1e-5 * k)


def test_fibre_pk1_is_the_derivative_of_psi():
    F = np.eye(3) + 0.1 * RNG.standard_normal((3, 3))
    a = _unit(np.array([1.0, 0.4, -0.2]))
    F = F + 0.1 * np.outer(F @ a, a)  # make sure the fibre is stretched
    k, eps = 5e5, 1e-7
    P = fibre_pk1(F, a, k)
    assert np.abs(P).max() > 0
    for i in range(3):
        for j in range(3):
            d = np.zeros((3, 3))
            d[i, j] = eps
            num = (fibre_psi(F + d, a, k) - fibre_psi(F - d, a, k)) / (2 * eps)
            assert num == pytest.approx(P[i, j], rel=1e-5, abs=1e-8 * k)


def _box_solver(direction):
    mesh = box_mesh(2, 2, 2, (0.02, 0.02, 0.02))
    mat = NeoHookean(E_pa=E_M, nu=NU, rho_kg_m3=1000.0, fibre_E_pa=E_F)
    a = np.tile(np.asarray(direction, float), (mesh.n_tets, 1))
    model = build_model(mesh, {"box": mat}, tet_fibre=a)
    return mesh, model, Solver(model, SolverConfig(gravity_m_s2=(0.0, 0.0, 0.0)))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_small_strain_stiffness_along_and_across_the_fibres(sign):
    """Fibres along X: a small strain eps gives sigma = lin. elasticity + E_f eps_xx e_x e_x when
    the fibres stretch (sign +1) and linear elasticity alone when they shorten (sign -1)."""
    mesh, model, solver = _box_solver((1.0, 0.0, 0.0))
    e = 1e-4 * sign
    eps = e * np.array([[1.0, 0.2, 0.0], [0.2, -0.3, 0.1], [0.0, 0.1, 0.5]])
    f = solver.tet_forces_at(mesh.node_x + mesh.node_x @ eps.T)
    mu, lam = lame(E_M, NU)
    sigma = lam * np.trace(eps) * np.eye(3) + 2 * mu * eps
    if sign > 0:
        sigma[0, 0] += E_F * eps[0, 0]
    A = 0.02**2
    for axis, name in enumerate("xyz"):
        total = -f[mesh.node_sets[f"{name}max"]].sum(axis=0)
        np.testing.assert_allclose(total, sigma[:, axis] * A, rtol=2e-2, atol=2e-2 * np.abs(sigma).max() * A)


def test_rigid_rotation_gives_zero_fibre_force():
    mesh, model, solver = _box_solver(_unit(np.array([1.0, 1.0, 0.3])))
    th = 0.6
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    f = solver.tet_forces_at(mesh.node_x @ R.T + 0.01)
    # f32 round-off of the positions: compare with the fibres' E_f h^2 1e-4
    assert np.abs(f).max() < E_F * 0.01**2 * 1e-4


def test_fibres_shorten_the_stable_step_by_their_modulus():
    """A 1-D check of the bound: with fibres 200x stiffer than the matrix the step falls, by at
    most sqrt(1 + E_f / (lam + 2 mu)) (the p-wave speed with E_f added) and at least half that."""
    mesh = box_mesh(2, 2, 2, (0.02, 0.02, 0.02))
    iso = build_model(mesh, {"box": NeoHookean(E_pa=E_M, nu=NU, rho_kg_m3=1000.0)})
    _, fib, _ = _box_solver((0.0, 0.0, 1.0))
    mu, lam = lame(E_M, NU)
    ratio = iso.dt_elements / fib.dt_elements
    bound = np.sqrt(1.0 + E_F / (lam + 2 * mu))
    assert 0.5 * bound < ratio <= 1.01 * bound


def test_bad_fibre_directions_name_the_tet():
    mesh = box_mesh(1, 1, 1, (0.01, 0.01, 0.01))
    mat = NeoHookean(E_pa=E_M, nu=NU, rho_kg_m3=1000.0, fibre_E_pa=E_F)
    a = np.tile([1.0, 0.0, 0.0], (mesh.n_tets, 1))
    a[3] = [0.0, 0.0, 0.0]
    with pytest.raises(ModelError, match=r"tet 3 .*not a unit vector"):
        build_model(mesh, {"box": mat}, tet_fibre=a)
    with pytest.raises(ModelError, match="tet_fibre"):
        build_model(mesh, {"box": mat}, tet_fibre=np.ones((2, 3)))


def test_hoop_directions_run_round_an_elliptic_shell():
    """A shell of an elliptic cylinder about (x0, y0) = (0.05, 0): every hoop direction is
    horizontal, unit, and perpendicular to the offset from the centre line."""
    th = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    pts = []
    for z in (0.0, 0.01, 0.02):
        for r in (1.0, 1.1):
            pts += [[0.05 + 0.1 * r * np.cos(t), 0.15 * r * np.sin(t), z] for t in th]
    X = np.array(pts)
    # tets as 4 nearby points around each angle (only the centroids matter here)
    tets = np.array([[i, i + 40, (i + 1) % 40, i + 80] for i in range(40)])
    a = hoop_directions(X, tets, slab_m=0.05)
    c = X[tets].mean(axis=1)
    r = c - np.array([0.05, 0.0, 0.0])
    r[:, 2] = 0.0
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(a[:, 2], 0.0, atol=1e-12)
    assert np.abs(np.einsum("ij,ij->i", a, r / np.linalg.norm(r, axis=1, keepdims=True))).max() < 0.05


def test_energy_conserved_undamped_with_fibres_switching_on_and_off():
    """A free vibration that stretches and shortens the fibres (so the tension-only term switches
    every half period): kinetic + strain energy, fibres included, stays constant within 1 %."""
    mesh = box_mesh(4, 3, 3, (0.08, 0.06, 0.06))
    mat = NeoHookean(E_pa=2e4, nu=0.4, rho_kg_m3=1100.0, fibre_E_pa=2e5)
    model = build_model(mesh, {"box": mat}, tet_fibre=np.tile([1.0, 0.0, 0.0], (mesh.n_tets, 1)))
    s = Solver(model, SolverConfig(gravity_m_s2=(0, 0, 0), check_every=50, dt_safety=0.3))
    x = mesh.node_x * [1.06, 0.98, 1.0] + 0.004 * np.sin(np.pi * mesh.node_x[:, [1, 2, 0]] / 0.08)
    s.set_positions(x)
    totals, strain = [], []
    s.advance(6_000, on_check=lambda sv: (totals.append(sv.energy().total),
                                          strain.append(sv.energy().stored["strain"])))
    totals = np.array(totals)
    assert np.max(np.abs(totals - totals[0])) / totals[0] < 0.01
    # the fibres carried energy: the same start without them stores less strain energy
    iso = build_model(mesh, {"box": NeoHookean(E_pa=2e4, nu=0.4, rho_kg_m3=1100.0)})
    s0 = Solver(iso, SolverConfig(gravity_m_s2=(0, 0, 0), check_every=1))
    s0.set_positions(x)
    s0.step(measure=True)
    assert strain[0] > 1.5 * s0.energy().stored["strain"]
