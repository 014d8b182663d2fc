"""A dome of Hill fibres pushing a nearly incompressible block (the diaphragm on the abdominal
contents, STUDY.md §4.2, in a box): the volume the dome's descent sweeps equals the volume the
block's free face bulges out, the block's volume does not change, and the push is downward.

The block's top is an arch; chains of Hill springs of the 'diaphragm' set run over it from one held
side to the other, like the diaphragm's fibres over the dome, and pull it down when activated (the
Laplace law with one principal tension: tests/muscles/test_diaphragm_muscle.py). The bottom and
three sides are held; the fourth side is free. Swept volumes are exact for the piecewise-linear
surface (see `_swept`), so the face groups add up to the block's volume change."""
import math
from dataclasses import replace

import numpy as np
import pytest

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.geometry.mesh import boundary_triangles, tet_signed_volumes
from taichi_thorax.model.build import build_model
from taichi_thorax.model.diaphragm_muscle import DIAPHRAGM_SET
from taichi_thorax.model.materials import NeoHookean
from taichi_thorax.model.muscles import HillParams, MuscleConfig, build_muscles
from taichi_thorax.solver.explicit import Solver, SolverConfig
from taichi_thorax.solver.kernels.muscles import HillMuscles

L, D, RISE = 0.08, 0.04, 0.016   # [m] the block is L x L, D high at its sides, the arch rises RISE more
NX, NY, NZ = 6, 6, 3             # cells
ACTIVATION = 0.01                # [-] of the 'diaphragm' set: T = 70 N x 0.01 x 1.25 = 0.875 N per fibre
E = 5e3                          # [Pa] Young's modulus of the block (mu 1.7 kPa, the viscera's order)


def _swept(x0, x, tris):
    """Volume [m^3] swept by the triangles `tris` (outward oriented) as their nodes move from x0 to
    x along straight lines: sum over triangles of u_mean . integral_0^1 a(t) dt, a(t) the area
    vector (quadratic in t, so Simpson's rule is exact). Exact for a moving piecewise-linear
    surface: over a closed surface it is the enclosed volume's change; outward motion counts +."""
    u = (x - x0)[tris].mean(axis=1)

    def area(t):
        p = x0[tris] + t * (x - x0)[tris]
        return 0.5 * np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])

    return float(np.einsum("ij,ij->", u, (area(0.0) + 4 * area(0.5) + area(1.0)) / 6))


def _dome_block(nu):
    """The block (an arched box: z -> z (1 + RISE/D sin(pi y / L))), held at z = 0, x = 0, y = 0 and
    y = L, free at x = L; the 'diaphragm' chains over the top, one per row of top nodes at x > 0,
    from y = 0 to y = L (their ends on the held sides). NeoHookean with nodal pressure (no
    volumetric locking near nu = 0.5), mass damping 30/s (the lowest modes are ~30-60 rad/s)."""
    mesh = box_mesh(NX, NY, NZ, (L, L, D), part="viscera")
    x = mesh.node_x.copy()
    x[:, 2] *= 1 + RISE / D * np.sin(np.pi * x[:, 1] / L)
    mesh = replace(mesh, node_x=x)
    sets = mesh.node_sets
    held = np.unique(np.concatenate([sets["zmin"], sets["xmin"], sets["ymin"], sets["ymax"]]))
    ids = np.arange(mesh.n_nodes).reshape(NX + 1, NY + 1, NZ + 1)   # box_mesh numbers z fastest
    chains = [ids[i, :, NZ] for i in range(1, NX + 1)]
    springs = np.concatenate([np.c_[c[:-1], c[1:]] for c in chains])
    mus = build_muscles(x, springs, np.zeros(len(springs)), (DIAPHRAGM_SET,), None, None,
                        MuscleConfig(alpha_other=1.0, hill=HillParams(), curves={}))
    mat = NeoHookean(E_pa=E, nu=nu, rho_kg_m3=1000.0, nodal_pressure=True)
    model = build_model(mesh, {"viscera": mat}, fixed_nodes=held)
    s = Solver(model, SolverConfig(gravity_m_s2=(0.0, 0.0, 0.0), damping_per_s=30.0, check_every=100),
               terms=[lambda c: HillMuscles(c, mus, activation_max=ACTIVATION)])
    tris = boundary_triangles(mesh.tet_nodes)
    faces = {name: tris[np.all(np.isin(tris, sets[key]), axis=1)] for name, key in (("top", "zmax"), ("free", "xmax"))}
    return mesh, s, s.term("muscles"), chains, tris, faces


@pytest.fixture(scope="module")
def incompressible():
    """The nu = 0.4998 block, built once (its kernels take seconds to build) and checkpointed at
    rest: each test starts from `Solver.restore` of it."""
    mesh, s, m, chains, tris, faces = _dome_block(0.4998)
    return mesh, s, m, chains, tris, faces, s.checkpoint()


def _at_rest(block):
    mesh, s, m, chains, tris, faces, rest = block
    s.restore(rest)
    return mesh, s, m, chains, tris, faces


def _muscle_forces(s, m):
    """(n_nodes, 3) [N] the muscle term's forces alone at the current positions."""
    s.state.node_f.fill(0.0)
    m.apply(s.dt, False)
    return s.state.node_f.to_numpy()[: s.model.n_nodes].astype(np.float64)


def _contract(s, m):
    """Activation ramped to ACTIVATION over 0.15 s (15 steps), then held; settled at 0.45 s."""
    for c in range(15):
        m.set_activation_values([ACTIVATION * (c + 1) / 15])
        s.advance_to((c + 1) * 0.01)
    s.advance_to(0.45)


def test_the_fibres_push_the_dome_down(incompressible):
    """Statics of a chain of tension T with its ends held: its inner nodes carry the resultant
    -T (e_first + e_last), e the end chords' directions from the held ends, i.e. 2 T sin(beta)
    downward (beta = the end chord's rise, 31 deg here), nothing along X or Y, and every inner node
    is pulled down (a convex arch). T = F_max A f_a(1) = 70 N x 0.01 x 1.25 at the rest length:
    0.875 N; the six chains' 5.4 N over the top's L x L is a mean pressure of 0.84 kPa (8.6 cmH2O,
    a quiet-breathing Pdi)."""
    mesh, s, m, chains, _, _ = _at_rest(incompressible)
    m.set_activation_values({DIAPHRAGM_SET: ACTIVATION})
    f = _muscle_forces(s, m)
    T = 70.0 * ACTIVATION * 1.25
    np.testing.assert_allclose(m.outputs()["muscle_force"], T, rtol=1e-5)
    x = mesh.node_x
    inner = np.concatenate([c[1:-1] for c in chains])
    chord = x[chains[0][1]] - x[chains[0][0]]
    sin_beta = chord[2] / np.linalg.norm(chord)
    assert math.degrees(math.asin(sin_beta)) == pytest.approx(31.0, abs=0.5)
    total = f[inner].sum(axis=0)
    assert total[2] == pytest.approx(-2 * T * sin_beta * len(chains), rel=1e-4)
    assert np.abs(total[:2]).max() < 1e-4 * T
    assert np.all(f[inner, 2] < 0)


def test_incompressible_block_bulges_out_the_volume_of_the_domes_descent(incompressible):
    """nu = 0.4998 (bulk modulus K = 830 E = 4.2 MPa). The dome descends, sweeping V_top < 0 (measured 3.07 %
    of the block's 0.32 l); the block cannot change volume (Delta V / V ~ -p / K = -2e-4 for p ~ 1 kPa),
    so the free face bulges out by V_free = -V_top: measured V_free / -V_top = 0.9942 and
    Delta V = 0.58 % of -V_top (asserted within 2 % and 1 %). The fibres still push down at the end."""
    mesh, s, m, chains, tris, faces = _at_rest(incompressible)
    x0 = mesh.node_x
    v0 = tet_signed_volumes(x0, mesh.tet_nodes).sum()
    _contract(s, m)
    x = s.positions()
    dv = tet_signed_volumes(x, mesh.tet_nodes).sum() - v0
    assert _swept(x0, x, tris) == pytest.approx(dv, rel=1e-6)   # the face sums close: the helper is exact
    v_top, v_free = _swept(x0, x, faces["top"]), _swept(x0, x, faces["free"])
    assert v_top < -0.02 * v0
    assert v_free == pytest.approx(-v_top, rel=0.02)
    assert abs(dv) < 0.01 * -v_top
    inner = np.concatenate([c[1:-1] for c in chains])
    assert _muscle_forces(s, m)[inner, 2].sum() < 0
    assert np.abs(s.velocities()).max() < 1e-3   # [m/s] settled (measured 0.16 mm/s; the top moved 5 mm)


def test_compressible_block_takes_the_descent_in_its_volume():
    """The contrast: nu = 0.3 (K = 0.83 E). Confined on five sides, the block is compressed rather
    than pushed out: measured V_free / -V_top = 0.14 and Delta V = -0.86 V_top (asserted < 0.5)."""
    mesh, s, m, _, tris, faces = _dome_block(0.3)
    x0 = mesh.node_x
    _contract(s, m)
    x = s.positions()
    v_top, v_free = _swept(x0, x, faces["top"]), _swept(x0, x, faces["free"])
    assert v_top < 0
    assert v_free < 0.5 * -v_top
