"""Sliding interfaces (model/interfaces.py, solver/kernels/interfaces.py) against analytic answers:
the split, the numpy twin, a frictionless slide (free acceleration F/m), a bilateral tie (the
blocks do not separate under tension: the bonded answer), energy conservation."""
import numpy as np
import pytest

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.geometry.mesh import MeshError, RigidBodySpec, boundary_triangles
from taichi_thorax.model.build import build_model
from taichi_thorax.model.interfaces import sliding_contact_forces, split_interface, triangle_neighbours
from taichi_thorax.model.materials import NeoHookean
from taichi_thorax.solver.explicit import Solver, SolverConfig
from taichi_thorax.solver.kernels.interfaces import SlidingInterface

H = 0.1  # [m] the block is H x H x H: bottom half 'base', top half 'slider'


def _two_blocks():
    from dataclasses import replace

    m = box_mesh(2, 2, 4, (H, H, H))
    zc = m.node_x[m.tet_nodes][:, :, 2].mean(axis=1)
    part = (zc > H / 2).astype(np.int32)
    return replace(m, tet_part=part, part_names=("base", "slider"))


def _wide_base():
    """A slider (H x H x H/2) on the middle of a base twice as long in X (2H x H x H/2): the
    surface it slides on extends H/2 beyond it on either side."""
    from taichi_thorax.geometry.box import merge_meshes

    base = box_mesh(4, 2, 1, (2 * H, H, H / 2), part="base")
    top = box_mesh(2, 2, 1, (H, H, H / 2), origin=(H / 2, 0.0, H / 2), part="slider")
    m = merge_meshes(base, top)
    key = np.round(m.node_x / (H / 1e4)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    keep = np.sort(first)
    new_id = np.empty(len(first), np.int64)
    new_id[np.argsort(first)] = np.arange(len(first))   # unique rows renumbered in node order
    remap = new_id[inverse.reshape(-1)]
    from dataclasses import replace

    sets = {"zmin": np.unique(remap[m.node_sets["base/zmin"]]).astype(np.int32)}
    return replace(m, node_x=m.node_x[keep], tet_nodes=remap[m.tet_nodes].astype(np.int32), node_sets=sets)


def _solver(split, gravity, damping=0.0, E=2e5, sliding=True, dt=None, master=None):
    mats = {p: NeoHookean(E_pa=E, nu=0.3, rho_kg_m3=1000.0) for p in ("base", "slider")}
    mesh = split.mesh
    model = build_model(mesh, mats, fixed_nodes=mesh.node_sets["zmin"])
    cfg = SolverConfig(gravity_m_s2=gravity, damping_per_s=damping, check_every=20, dt_s=dt)
    dt_ref = Solver(model, cfg).dt  # the tie's time scale: the elements' own step
    s = Solver(model, cfg, terms=[lambda c: SlidingInterface(c, split.pair_nodes,
                                                             split.master_surface if master is None else master,
                                                             penalty_scale=0.1, dt_ref=dt_ref, sliding=sliding)])
    return s, s.term("interface"), model


def test_split_copies_the_shared_nodes_and_renumbers_only_the_sliding_part():
    mesh = _two_blocks()
    sp = split_interface(mesh, "slider")
    shared = np.flatnonzero(np.isclose(mesh.node_x[:, 2], H / 2))
    assert sp.n_pairs == shared.size == 9
    assert sorted(sp.pair_nodes[:, 1]) == sorted(shared)
    assert np.all(sp.pair_nodes[:, 0] >= mesh.n_nodes)
    np.testing.assert_array_equal(sp.mesh.node_x[sp.pair_nodes[:, 0]], sp.mesh.node_x[sp.pair_nodes[:, 1]])
    top = sp.mesh.tet_part == 1
    assert not np.isin(sp.mesh.tet_nodes[top], shared).any()        # the slider uses its copies
    np.testing.assert_array_equal(sp.mesh.tet_nodes[~top], mesh.tet_nodes[~top])  # the base is unchanged
    # the tie surface is the slider's underside (8 triangles), facing -Z
    x = sp.mesh.node_x
    n = np.cross(x[sp.surface[:, 1]] - x[sp.surface[:, 0]], x[sp.surface[:, 2]] - x[sp.surface[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert len(sp.surface) == 8
    np.testing.assert_allclose(n, np.tile([0.0, 0.0, -1.0], (8, 1)), atol=1e-12)


def test_split_keeps_bone_nodes_and_names_bad_parts():
    from dataclasses import replace

    mesh = _two_blocks()
    shared = np.flatnonzero(np.isclose(mesh.node_x[:, 2], H / 2))
    bone = RigidBodySpec("bone", shared[:3].astype(np.int32), 1.0, np.zeros(3), np.eye(3))
    sp = split_interface(replace(mesh, bodies={"bone": bone}), "slider")
    assert sp.n_pairs == 6 and not np.isin(sp.pair_nodes[:, 1], shared[:3]).any()
    with pytest.raises(MeshError, match="no part 'liver'"):
        split_interface(mesh, "liver")
    lone = box_mesh(1, 1, 1, part="slider")
    with pytest.raises(MeshError, match="shares no free node"):
        split_interface(lone, "slider")


def test_every_split_node_lies_on_the_surface_it_slides_on():
    """A shared node whose faces all touch a bone node would have no face to slide on: it stays
    bonded like the bone nodes. The shipped coarse lungs, tagged tet by tet, have 164 such nodes
    (the kernel refused them: "node ... is on no master triangle")."""
    from taichi_thorax.io.meshes import load_mesh, resolve_mesh

    coarse = load_mesh(resolve_mesh("coarse"))
    for part in ("lung", "viscera"):
        sp = split_interface(coarse, part)
        assert sp.n_pairs > 100 and np.isin(sp.pair_nodes[:, 1], sp.master_surface.ravel()).all(), part
        triangle_neighbours(sp.master_surface)  # the lungs' surface is not manifold: no error


def test_triangle_neighbours_leave_a_non_manifold_edge_open():
    # triangles 0-2 share the edge (0, 1); 0 and 3 share (1, 2)
    nb = triangle_neighbours(np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [2, 1, 5]]))
    assert nb.tolist() == [[3, -1, -1], [-1, -1, -1], [-1, -1, -1], [-1, -1, 0]]


def test_triangle_neighbours_of_a_closed_surface():
    sp = split_interface(_two_blocks(), "slider")
    nb = triangle_neighbours(sp.master_surface)
    assert (nb[nb >= 0] < len(sp.master_surface)).all()
    # an open 2x2 patch of 8 triangles has 8 boundary edges; each interior edge is seen from both sides
    assert (nb < 0).sum() == 8
    for t in range(len(nb)):
        for c in range(3):
            if nb[t, c] >= 0:
                assert t in nb[nb[t, c]]


def test_kernel_equals_the_numpy_twin():
    """Slaves displaced by up to 3/4 of an element in-plane (they walk to other triangles) and
    off the surface: forces and energy equal the brute-force nearest-triangle twin."""
    sp = split_interface(_two_blocks(), "slider")
    s, tie, model = _solver(sp, (0.0, 0.0, 0.0))
    rng = np.random.default_rng(3)
    x = model.node_x0.copy()
    x += rng.normal(scale=2e-4, size=x.shape)
    top = np.unique(sp.mesh.tet_nodes[sp.mesh.tet_part == 1])
    x[top, 0] += 0.75 * H / 2 * 0.5   # the slider shifted by 3/8 of a cell in X, 1/4 in Y
    x[top, 1] += 0.25 * H / 2 * 0.5
    s.set_positions(x)
    x_now = s.positions()
    for _ in range(2):  # the first call walks, the second starts from the found triangles
        s.state.node_f.fill(0.0)
        tie.apply(s.dt, measure=True)
    f = s.state.node_f.to_numpy().astype(np.float64)
    mass = model.node_mass.astype(np.float64)
    ks = float(tie.k_scale[None])
    f_ref, e_ref, tri_ref = sliding_contact_forces(x_now, sp.pair_nodes[:, 0], sp.master_surface, mass, ks)
    # slaves pushed past the patch's open edge are clamped (the kernel projects, the twin takes the
    # nearest point): compare the slaves whose nearest point is inside the patch
    slaves = sp.pair_nodes[:, 0]
    inside = (x_now[slaves, 0] < H - 1e-6) & (x_now[slaves, 1] < H - 1e-6)
    assert inside.sum() >= 4
    np.testing.assert_allclose(f[slaves[inside]], f_ref[slaves[inside]], rtol=1e-3,
                               atol=1e-4 * np.abs(f_ref).max())
    assert np.abs(f_ref[slaves[inside]]).max() > 0
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-5 * np.abs(f_ref).max())  # action = reaction
    # the energy of the inside slaves, 1/2 k |x_s - p|^2 from the kernel's gap, weights and triangles
    w = tie.pair_w.to_numpy()[: tie.n_pairs].astype(np.float64)
    tri = sp.master_surface[tie.triangles()]
    kp = ks / (1.0 / mass[slaves] + np.sum(w * w / mass[tri], axis=1))
    e_in = np.sum((0.5 * kp * tie.gaps() ** 2)[inside])
    _, e_ref_in, _ = sliding_contact_forces(x_now, slaves[inside], sp.master_surface, mass, ks)
    assert e_in == pytest.approx(e_ref_in, rel=1e-3)
    assert e_ref > e_ref_in  # the slaves past the open edge are pulled back: a closed surface has none
    assert ks == pytest.approx(0.1 / tie.dt_ref**2, rel=1e-6)
    # k = scale m_red / dt_ref^2, so the pair alone allows 2 sqrt(m_red / k) = 2 dt_ref / sqrt(scale)
    assert tie.stable_dt() == pytest.approx(2.0 * tie.dt_ref / np.sqrt(0.1), rel=1e-6)


def test_frictionless_interface_lets_the_slider_accelerate_freely():
    """Gravity g along X on a base held at its bottom: the slider carries no shear from the base,
    so its centre moves 1/2 g t^2 (a free body); bonded, it moves with the stiff base (far less)."""
    g, t = 1.0, 0.05
    mesh = _wide_base()
    base = np.flatnonzero(mesh.tet_part == mesh.part_id("base"))
    tris = boundary_triangles(mesh.tet_nodes, base)
    top_faces = tris[np.all(np.isclose(mesh.node_x[tris][:, :, 2], H / 2), axis=1)]
    assert len(top_faces) == 16
    for sliding, expect in ((True, 0.5 * g * t * t), (False, None)):
        sp = split_interface(mesh, "slider")
        s, tie, model = _solver(sp, (g, 0.0, 0.0), sliding=sliding, E=2e6, master=top_faces)
        top = np.unique(sp.mesh.tet_nodes[sp.mesh.tet_part == 1])
        m = model.node_mass_phys[top].astype(float)
        x0 = (model.node_x0[top, 0] * m).sum() / m.sum()
        s.advance_to(t)
        x = (s.positions()[top, 0] * m).sum() / m.sum() - x0
        if sliding:
            assert x == pytest.approx(expect, rel=0.01)
            slip = tie.slip()
            assert np.abs(tie.gaps()).max() < 1e-2 * np.abs(slip[:, 0]).max()  # it slides, it does not lift
            assert s.energy().error < 2e-3
        else:
            assert x < 0.2 * 0.5 * g * t * t


def test_bilateral_interface_holds_in_tension_like_a_bonded_one():
    """Gravity pulling +Z: the slider hangs on the base (no separation). Damped to rest, its centre
    sits where the bonded blocks' does, and the tie's gap is a small fraction of the stretch (the
    step, and so the penalty, is set well below the block's own limit, as the cartilage sets it in
    the study)."""
    out = {}
    for sliding in (True, False):
        sp = split_interface(_two_blocks(), "slider")
        s, tie, model = _solver(sp, (0.0, 0.0, 50.0), damping=150.0, E=2e4, sliding=sliding, dt=2e-4)
        top = np.unique(sp.mesh.tet_nodes[sp.mesh.tet_part == 1])
        s.advance_to(0.3)
        out[sliding] = (s.positions()[top, 2] - model.node_x0[top, 2]).mean()
        if sliding:
            gap_n = np.abs(tie.gaps()).max()
    assert out[True] > 0
    assert out[True] == pytest.approx(out[False], rel=0.03)
    assert gap_n < 0.02 * out[True]


def test_bad_penalty_scale_is_an_error():
    sp = split_interface(_two_blocks(), "slider")
    s, _, _ = _solver(sp, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="penalty_scale"):
        SlidingInterface(s, sp.pair_nodes, sp.master_surface, penalty_scale=2.0)
