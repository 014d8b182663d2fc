"""A lung block between two walls (the pleural / peritoneal sliding tie, model/interfaces.py and
solver/kernels/interfaces.py) against analytic answers: a wall that slides past the lung carries
no shear (frictionless), a wall that moves away pulls the lung after it (bilateral) into the
homogeneous uniaxial-stress state, and the contrasts: a bonded lung moves with the wall and cannot
contract on it, a contact that can separate (BodyContact) lets the wall go. Last, the tie's
closest-point walk against the exact nearest point, also past a vertex of a slave's triangle."""
import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.optimize import brentq

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.geometry.mesh import TetMesh, boundary_triangles, tet_signed_volumes
from taichi_thorax.model.build import build_model
from taichi_thorax.model.interfaces import split_interface
from taichi_thorax.model.materials import NeoHookean
from taichi_thorax.solver.explicit import Solver, SolverConfig
from taichi_thorax.solver.kernels.interfaces import SlidingInterface

H = 0.02  # [m] cell size: the lung is 4 x 4 x 2 cells (80 x 80 x 40 mm), each wall a 6 x 6 x 1 slab
LUNG = NeoHookean(E_pa=5e3, nu=0.3, rho_kg_m3=1000.0)
T_RAMP = 0.15  # [s] the wall's motion: a quintic smoothstep over this time
DAMPING = 30.0  # [1/s] mass damping (the slab's lowest mode is ~50 rad/s): settled by 0.35 s


def _sandwich():
    """The lung (part 'lung', z in [H, 3H], x and y in [H, 5H]) between a bottom and a top wall slab
    (part 'wall', z in [0, H] and [3H, 4H], x and y in [0, 6H]): each wall reaches one cell past the
    lung all round, so a slave that slides by less than H stays over it. The lung's four sides are
    free. Split: the lung's faces on the walls slide (split_interface(mesh, 'lung')).

    Returns the split, the master surface (the walls' inner faces, oriented as the split's: the
    normal points out of the lung), and the node ids of the walls, the top wall and the lung."""
    box = box_mesh(6, 6, 4, (6 * H, 6 * H, 4 * H))
    cell = np.floor(box.node_x[box.tet_nodes].mean(axis=1) / H).astype(int)
    i, j, k = cell.T
    wall = (k == 0) | (k == 3)
    lung = ~wall & (i >= 1) & (i <= 4) & (j >= 1) & (j <= 4)
    keep = wall | lung
    tets = box.tet_nodes[keep]
    used = np.unique(tets)
    renum = np.full(box.n_nodes, -1, np.int64)
    renum[used] = np.arange(used.size)
    mesh = TetMesh(node_x=box.node_x[used], tet_nodes=renum[tets].astype(np.int32),
                   tet_part=wall[keep].astype(np.int32), part_names=("lung", "wall"))
    sp = split_interface(mesh, "lung")
    m = sp.mesh
    wall_tets = np.flatnonzero(m.tet_part == 1)
    tris = boundary_triangles(m.tet_nodes, wall_tets)
    z = m.node_x[tris][:, :, 2]
    inner = np.all(np.isclose(z, H), axis=1) | np.all(np.isclose(z, 3 * H), axis=1)
    master = tris[inner][:, [0, 2, 1]]  # the walls' outward faces, turned to face out of the lung
    assert len(master) == 2 * 2 * 36 and sp.n_pairs == 2 * 25
    wall_nodes = np.unique(m.tet_nodes[wall_tets])
    lung_nodes = np.unique(m.tet_nodes[m.tet_part == 0])
    top_wall = wall_nodes[m.node_x[wall_nodes, 2] > 3 * H - 1e-9]
    return sp, master, wall_nodes, top_wall, lung_nodes


def _solver(sp, master, wall_nodes, mode="sliding"):
    """Every wall node is held (its motion prescribed); the lung is tied to the walls by the
    sliding tie (mode 'sliding' or 'bonded') or touches them through a frictionless BodyContact
    ('contact', which can separate). The tie's penalty is set on 1/20 of the elements' step (and
    penalty_scale 1): the gap under the lung's tension is then ~1e-3 of the motion."""
    model = build_model(sp.mesh, {"lung": LUNG, "wall": LUNG}, fixed_nodes=wall_nodes)
    cfg = SolverConfig(gravity_m_s2=(0.0, 0.0, 0.0), damping_per_s=DAMPING, check_every=50)
    if mode == "contact":
        from taichi_thorax.model.contact import ContactConfig, build_contact
        from taichi_thorax.solver.kernels.contact import BodyContact

        tris, tets = boundary_triangles(model.tet_nodes, np.flatnonzero(model.tet_part == 1), return_tets=True)
        z = model.node_x0[tris][:, :, 2]
        inner = np.all(np.isclose(z, H), axis=1) | np.all(np.isclose(z, 3 * H), axis=1)
        cm = build_contact(model, {"lung": "lung", "wall": (tris[inner], tets[inner])}, [("lung", "wall")],
                           ContactConfig(mu=0.0, symmetric=False))
        s = Solver(model, cfg, terms=[lambda c: BodyContact(c, cm)])
        return s, None, model
    dt_ref = model.dt_elements / 20
    s = Solver(model, cfg, terms=[lambda c: SlidingInterface(c, sp.pair_nodes, master, penalty_scale=1.0,
                                                             dt_ref=dt_ref, sliding=mode == "sliding")])
    return s, s.term("interface"), model


@pytest.fixture(scope="module")
def scene():
    """The sandwich with its sliding tie, built once (the kernels take seconds to build) and
    checkpointed at rest: each test starts from `_fresh`."""
    sp, master, wall, top, lung = _sandwich()
    s, tie, model = _solver(sp, master, wall)
    return SimpleNamespace(sp=sp, master=master, wall=wall, top=top, lung=lung, s=s, tie=tie, model=model,
                           rest=s.checkpoint())


def _fresh(scene, sliding=True):
    """The scene's solver back at rest (Solver.restore), the tie sliding or bonded."""
    scene.s.restore(scene.rest)
    scene.tie.set_sliding(sliding)
    return scene.s


def _move(s, nodes, displacement, t_end=0.35, chunks=15):
    """Move `nodes` (held DOFs) by `displacement` (3,) [m] along a quintic smoothstep over T_RAMP
    (velocity 30 tau^2 (1 - tau)^2 d / T_RAMP, piecewise constant over `chunks`), then hold them
    and let the lung settle until t_end [s]. Each change of the prescribed velocity changes the
    driven nodes' kinetic energy outside the energy balance, so the balance restarts there."""
    d = np.asarray(displacement, float)
    for c in range(chunks):
        tau = (c + 0.5) / chunks
        s.set_prescribed_velocity(nodes, 30 * tau**2 * (1 - tau) ** 2 / T_RAMP * d)
        s.rebase_energy()
        s.advance_to((c + 1) * T_RAMP / chunks)
    s.set_prescribed_velocity(nodes, (0.0, 0.0, 0.0))
    s.rebase_energy()
    s.advance_to(t_end)


def _lung_centre(s, model, lung):
    m = model.node_mass_phys[lung].astype(float)
    return (s.positions()[lung] * m[:, None]).sum(axis=0) / m.sum()


D_SLIDE = 0.01  # [m] half a cell


@pytest.mark.parametrize("direction", [
    (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.6, 0.8, 0.0),
    (0.0, 1.0, 0.0),
], ids=["+x", "-x", "oblique", "+y"])
def test_wall_sliding_past_the_lung_carries_no_shear(scene, direction):
    """Both walls slide by D = 10 mm along an in-plane direction d. The tie is frictionless and the
    lung's sides are free, so no force acts on the lung along d: its centre of mass stays at rest
    (measured |motion| <= 7e-4 D; asserted < 2e-3 D), every slave slides by -D d relative to its
    original, and the slaves stay on the walls (gap < 1e-4 D)."""
    s, tie, model, wall, lung = _fresh(scene), scene.tie, scene.model, scene.wall, scene.lung
    d = np.asarray(direction)
    c0 = _lung_centre(s, model, lung)
    _move(s, wall, D_SLIDE * d, t_end=0.25)
    moved = (s.displacements()[wall] @ d).mean()
    assert moved == pytest.approx(D_SLIDE, rel=1e-3)
    assert abs((_lung_centre(s, model, lung) - c0) @ d) < 2e-3 * D_SLIDE
    np.testing.assert_allclose(tie.slip() @ d, -D_SLIDE, rtol=0.01)
    assert np.abs(tie.gaps()).max() < 1e-4 * D_SLIDE


def test_bonded_lung_moves_with_the_sliding_wall(scene):
    """The contrast: with the tie bonded (sliding=False) the lung is carried by the walls; at rest
    its centre has moved by D (measured 0.998 D; asserted within 2 %)."""
    s, model, wall, lung = _fresh(scene, sliding=False), scene.model, scene.wall, scene.lung
    c0 = _lung_centre(s, model, lung)
    _move(s, wall, (D_SLIDE, 0.0, 0.0), t_end=0.25)
    assert (_lung_centre(s, model, lung) - c0)[0] == pytest.approx(D_SLIDE, rel=0.02)


DELTA = 0.004  # [m] the top wall's outward (+Z) motion: 10 % of the lung's 40 mm height


def _uniaxial_stress():
    """(lambda_z, lambda_t): the stretches of a neo-Hookean block in uniaxial stress with
    lambda_z = 1 + DELTA / (2H) and free sides, sigma_t = mu (lambda_t - 1/lambda_t)
    + lam ln(lambda_z lambda_t^2) / lambda_t = 0 (the deviatoric and volumetric parts of
    P = mu (F - F^-T) + lam ln J F^-T on the lateral faces)."""
    lz = 1.0 + DELTA / (2 * H)
    lt = brentq(lambda t: LUNG.mu * (t - 1 / t) + LUNG.lam * math.log(lz * t * t) / t, 0.5, 1.0, xtol=1e-14)
    return lz, lt


def _pull_top(scene, mode):
    if mode == "contact":
        s, tie, model = _solver(scene.sp, scene.master, scene.wall, mode=mode)
    else:
        s, tie, model = _fresh(scene, sliding=mode == "sliding"), scene.tie, scene.model
    top, lung = scene.top, scene.lung
    x0 = model.node_x0.astype(float)
    lung_tets = model.tet_nodes[model.tet_part == 0]
    v0 = tet_signed_volumes(x0, lung_tets).sum()
    _move(s, top, (0.0, 0.0, DELTA))
    x = s.positions()
    assert s.displacements()[top, 2] == pytest.approx(DELTA, rel=1e-3)
    return x0, x, lung, v0, tet_signed_volumes(x, lung_tets).sum(), tie


def test_lung_follows_the_wall_outward_in_uniaxial_stress(scene):
    """The top wall moves out (+Z) by DELTA = 4 mm. The tie is bilateral, so the lung's top face
    follows it (its displacement is DELTA: measured 0.9991-0.9997 DELTA, gaps <= 4 um), and frictionless, so
    the lung's faces contract freely on both walls: the lung is in homogeneous uniaxial stress,
    which the linear tets represent exactly. Analytic: lambda_z = 1.1, lambda_t = 0.97149 from
    sigma_t = 0 (neo-Hookean, E 5 kPa, nu 0.3), V / V0 = lambda_z lambda_t^2 = 1.03818. Measured:
    lambda_t 0.97153, V / V0 1.03812 (0.15 % of the change)."""
    x0, x, lung, v0, v, tie = _pull_top(scene, "sliding")
    lz, lt = _uniaxial_stress()
    top = lung[np.isclose(x0[lung, 2], 3 * H)]
    np.testing.assert_allclose(x[top, 2] - x0[top, 2], DELTA, rtol=5e-3)
    assert np.abs(tie.gaps()).max() < 5e-3 * DELTA
    for axis in (0, 1):  # the lung's side faces x, y = H and 5H, about the centre 3H
        side = lung[np.isclose(np.abs(x0[lung, axis] - 3 * H), 2 * H)]
        stretch = np.abs(x[side, axis] - 3 * H) / (2 * H)
        np.testing.assert_allclose(1 - stretch, 1 - lt, rtol=0.02)
    assert v / v0 - 1 == pytest.approx(lz * lt * lt - 1, rel=0.02)


def test_bonded_lung_cannot_contract_on_the_walls(scene):
    """The contrast: bonded, the lung's top and bottom faces cannot contract, so its volume grows
    by more than in uniaxial stress (V/V0 - 1 = 0.0382) and less than in uniaxial strain (no
    contraction anywhere: V/V0 - 1 = DELTA / 2H = 0.1). Measured 0.0771."""
    x0, x, lung, v0, v, _ = _pull_top(scene, "bonded")
    lz, lt = _uniaxial_stress()
    assert 1.5 * (lz * lt * lt - 1) < v / v0 - 1 < 0.9 * (lz - 1)


def test_a_contact_that_can_separate_lets_the_wall_go(scene):
    """The contrast: a frictionless BodyContact (unilateral) instead of the tie. Nothing pulls the
    lung after the wall (no gravity), so it separates: its top face stays where it was (measured
    0) and its volume is unchanged, where the bilateral tie gave V/V0 - 1 = 0.038."""
    x0, x, lung, v0, v, _ = _pull_top(scene, "contact")
    lz, lt = _uniaxial_stress()
    top = lung[np.isclose(x0[lung, 2], 3 * H)]
    assert np.abs(x[top, 2] - x0[top, 2]).max() < 0.01 * DELTA
    assert abs(v / v0 - 1) < 0.01 * (lz * lt * lt - 1)


def test_the_walk_reaches_the_nearest_point_past_a_vertex(scene):
    """The lung shifted rigidly in the walls' planes by 0.2 mm (1 % of a cell) in eight directions,
    each from the slaves' first triangles: the slaves are still on the walls, so their nearest point
    on the master surface is at distance 0 (the wall's plane right under them), and so must the
    kernel's gaps be (asserted < 1e-3 of the shift). At 135 and 315 deg slaves point past a vertex
    of their first triangle into a triangle that is not its edge neighbour: a walk over the edge
    neighbours alone stopped on the vertex there, with the whole shift (0.2 mm) as its gap."""
    s, tie, model, lung = _fresh(scene), scene.tie, scene.model, scene.lung
    start = scene.rest["term_interface_pair_tri"]  # each slave's first triangle
    x0 = model.node_x0.astype(float)
    slaves = scene.sp.pair_nodes[:, 0]
    eps = 0.01 * H
    worst = {}
    for a in np.arange(8) * math.pi / 4:
        x = x0.copy()
        x[lung] += eps * np.array([math.cos(a), math.sin(a), 0.0])
        s.set_positions(x)
        tie.pair_tri.from_numpy(start)
        s.state.node_f.fill(0.0)
        tie.apply(s.dt, False)
        z = s.positions()[slaves, 2]  # the exact nearest distance: to the wall's plane, z = H or 3H
        assert np.minimum(np.abs(z - H), np.abs(z - 3 * H)).max() < 1e-8  # (f32 positions)
        worst[round(math.degrees(a))] = float(np.abs(tie.gaps()).max())
    assert max(worst.values()) < 1e-3 * eps, worst
