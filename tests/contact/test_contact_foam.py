"""The mattress foam law (HyperFoam): small-strain constants, kernel against numpy twin, and a
foam block under its own weight plus a plate weight against the analytic uniaxial solution.

Uniaxial stress of psi = mu/2 (I1 - 3) + mu/(2 beta) (J^(-2 beta) - 1), principal stretches
(lam, t, t): the lateral PK1 stress mu (t - J^(-2 beta) / t) vanishes when t^2 = J^(-2 beta),
J = lam t^2, i.e. t = lam^(-beta / (1 + 2 beta)) = lam^(-nu) (beta = nu / (1 - 2 nu)); then the
nominal axial stress is  P(lam) = mu (lam - lam^(-1 - 2 nu)).
"""
import numpy as np
import pytest
import taichi as ti
from scipy.optimize import brentq

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.model.build import build_model
from taichi_thorax.model.contact import boundary_triangles, mattress_foam, triangle_normals
from taichi_thorax.model.materials import HyperFoam, hyperfoam_pk1, hyperfoam_psi
from taichi_thorax.solver.explicit import Solver, SolverConfig
from taichi_thorax.solver.kernels.tets import pk1_stress, strain_energy_density


def uniaxial_nominal_stress(lam, mu, nu):
    """Analytic nominal (PK1) axial stress [Pa] of HyperFoam under uniaxial stress."""
    return mu * (lam - lam ** (-1.0 - 2.0 * nu))


def stretch_for_stress(p, mu, nu):
    """Axial stretch under nominal stress p [Pa] (compression negative)."""
    return brentq(lambda lam: uniaxial_nominal_stress(lam, mu, nu) - p, 0.05, 5.0, xtol=1e-14)


@pytest.mark.parametrize("nu", [0.0, 0.2, 0.3, 0.45])
def test_small_strain_E_and_nu(nu):
    """Uniaxial stress at 1e-5 strain through the numpy twin recovers E and nu."""
    foam = HyperFoam(E_pa=5e3, nu=nu)
    mu, beta, eps = foam.mu, foam.beta, 1e-5

    def lateral(t):
        return hyperfoam_pk1(np.diag([1 + eps, t, t]), mu, beta)[1, 1]

    t = brentq(lateral, 0.9, 1.1, xtol=1e-15)
    P = hyperfoam_pk1(np.diag([1 + eps, t, t]), mu, beta)
    assert abs(P[2, 2]) < 1e-9 * foam.E_pa
    assert P[0, 0] / eps == pytest.approx(foam.E_pa, rel=1e-4)
    assert -(t - 1) / eps == pytest.approx(nu, abs=1e-4)


@pytest.mark.parametrize("lam", [0.5, 0.8, 1.3])
def test_uniaxial_closed_form(lam):
    """The closed form used below: lateral stretch lam^-nu gives zero lateral stress."""
    foam = HyperFoam(E_pa=5e3, nu=0.3)
    t = lam ** (-foam.nu)
    P = hyperfoam_pk1(np.diag([lam, t, t]), foam.mu, foam.beta)
    assert abs(P[1, 1]) < 1e-10 * foam.mu
    assert P[0, 0] == pytest.approx(uniaxial_nominal_stress(lam, foam.mu, foam.nu), rel=1e-12)


def test_pk1_is_the_gradient_of_psi():
    rng = np.random.default_rng(1)
    foam = HyperFoam(E_pa=5e3, nu=0.3)
    for _ in range(5):
        F = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
        if np.linalg.det(F) < 0.2:
            continue
        P = hyperfoam_pk1(F, foam.mu, foam.beta)
        num = np.zeros((3, 3))
        h = 1e-6
        for i in range(3):
            for j in range(3):
                dF = np.zeros((3, 3))
                dF[i, j] = h
                num[i, j] = (hyperfoam_psi(F + dF, foam.mu, foam.beta) - hyperfoam_psi(F - dF, foam.mu, foam.beta)) / (2 * h)
        np.testing.assert_allclose(P, num, atol=1e-5 * foam.mu)


@ti.kernel
def _eval_law(F: ti.template(), P: ti.template(), psi: ti.template(), mu: ti.f32, beta: ti.f32):
    for k in range(F.shape[0]):
        p, _ = pk1_stress(F[k], mu, 0.0, beta)
        P[k] = p
        psi[k] = strain_energy_density(F[k], mu, 0.0, beta)


def test_kernel_law_matches_numpy_twin():
    """The tet kernel's pk1_stress / strain_energy_density (lam = 0) equal hyperfoam_pk1 / _psi."""
    rng = np.random.default_rng(7)
    n = 64
    Fs = np.eye(3) + 0.35 * rng.standard_normal((n, 3, 3))
    Fs = Fs[np.linalg.det(Fs) > 0.3][:40]
    foam = HyperFoam(E_pa=5e3, nu=0.3)
    F = ti.Matrix.field(3, 3, ti.f32, shape=len(Fs))
    P = ti.Matrix.field(3, 3, ti.f32, shape=len(Fs))
    psi = ti.field(ti.f32, shape=len(Fs))
    F.from_numpy(Fs.astype(np.float32))
    _eval_law(F, P, psi, foam.mu, foam.beta)
    F64 = Fs.astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(P.to_numpy(), hyperfoam_pk1(F64, foam.mu, foam.beta), atol=2e-4 * foam.mu, rtol=1e-4)
    np.testing.assert_allclose(psi.to_numpy(), hyperfoam_psi(F64, foam.mu, foam.beta), atol=1e-4 * foam.mu, rtol=1e-4)


def test_mattress_defaults():
    soft, firm = mattress_foam("soft"), mattress_foam("firm")
    assert (soft.E_pa, firm.E_pa, soft.nu) == (5e3, 15e3, 0.3)
    assert 48 <= soft.rho_kg_m3 <= 72 and len(soft.prony) == 2
    with pytest.raises(ValueError, match="firmness"):
        mattress_foam("medium")


def test_foam_block_under_plate_weight_matches_analytic_strain():
    """A foam block (E 5 kPa, nu 0.3, 60 kg/m^3) on a frictionless base under its own weight and a
    1.5 kPa plate weight compresses as the analytic uniaxial solution integrated over the height
    (nominal stress p + rho g (H - Z) at height Z): within 5% (observed well under 1%)."""
    H, L, g, p = 0.1, 0.1, 9.81, 1500.0
    foam = HyperFoam(E_pa=5e3, nu=0.3, rho_kg_m3=60.0)
    mesh = box_mesh(4, 2, 2, size=(H, L, L), part="foam")
    # the plate weight as dead load: lumped mass p A_i / g on the top nodes (A_i a third of the
    # top triangles' areas, the consistent load of a uniform traction on linear triangles)
    tris = boundary_triangles(mesh.tet_nodes)
    n, area = triangle_normals(mesh.node_x, tris)
    top = n[:, 0] > 0.99
    extra = np.zeros(mesh.n_nodes)
    np.add.at(extra, tris[top].reshape(-1), np.repeat(area[top] / 3.0 * p / g, 3))
    assert extra.sum() * g == pytest.approx(p * L * L)
    fixed = np.zeros((mesh.n_nodes, 3), np.int32)
    fixed[mesh.node_sets["xmin"], 0] = 1   # frictionless rigid base
    fixed[mesh.node_sets["ymin"], 1] = 1   # symmetry planes (the uniaxial state satisfies them)
    fixed[mesh.node_sets["zmin"], 2] = 1
    model = build_model(mesh, {"foam": foam}, fixed_dofs=fixed, extra_node_mass=extra)
    solver = Solver(model, SolverConfig(damping_per_s=30.0, check_every=200))
    solver.advance_to(1.5)
    x = solver.positions()
    top_nodes = mesh.node_sets["xmax"]
    u_top = float(np.mean(x[top_nodes, 0] - mesh.node_x[top_nodes, 0]))
    # analytic: integrate (lam(Z) - 1) over the reference height
    Z = np.linspace(0.0, H, 401)
    lam = np.array([stretch_for_stress(-(p + foam.rho_kg_m3 * g * (H - z)), foam.mu, foam.nu) for z in Z])
    u_exact = float(np.trapezoid(lam - 1.0, Z))
    assert u_exact / H < -0.2  # a large-strain check: over 20% compression
    assert u_top == pytest.approx(u_exact, rel=0.05)
    assert u_top == pytest.approx(u_exact, rel=0.01)
    # lateral expansion of the top: lam^-nu
    ymax = mesh.node_sets["ymax"]
    top_y = np.intersect1d(top_nodes, ymax)
    lam_top = stretch_for_stress(-p, foam.mu, foam.nu)
    assert float(np.mean(x[top_y, 1])) / L == pytest.approx(lam_top ** (-foam.nu), rel=0.01)
