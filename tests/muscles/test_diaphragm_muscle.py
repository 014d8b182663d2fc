"""The diaphragm muscle (model.diaphragm_muscle): its fibres against the Laplace law in the Hill
kernel, and its chains on the shipped coarse mesh's dome."""
import math

import numpy as np
import pytest

from taichi_thorax.geometry.mesh import MeshError, TetMesh, boundary_triangles
from taichi_thorax.io.meshes import load_mesh, resolve_mesh
from taichi_thorax.model.build import build_model
from taichi_thorax.model.diaphragm_muscle import (DIAPHRAGM_SET, TENDON, DiaphragmMuscleConfig, add_diaphragm,
                                                  diaphragm_chains)
from taichi_thorax.model.muscles import HillParams, MuscleConfig, build_muscles
from taichi_thorax.solver.explicit import Solver, SolverConfig
from taichi_thorax.solver.kernels.muscles import HillMuscles


def test_fibres_over_a_sphere_press_it_by_the_laplace_law():
    """n meridian fibres of tension T over a sphere of radius R carry the membrane tension
    N(phi) = n T / (2 pi R sin phi) and no hoop tension, so the surface is pressed inward by
    p = N / R (the Laplace law with one principal tension). The kernel's nodal forces at the
    inner nodes of each chain, over their share of the area, must give that p, directed at the
    centre; the chain's ends take the rest."""
    R, n_mer, k = 0.1, 24, 16
    phi = np.linspace(math.radians(30.0), math.radians(80.0), k + 1)   # polar angle from the pole
    th = np.arange(n_mer) * 2 * math.pi / n_mer
    x = np.array([[R * math.sin(p) * math.cos(t), R * math.sin(p) * math.sin(t), R * math.cos(p)]
                  for t in th for p in phi])
    ids = np.arange(len(x)).reshape(n_mer, k + 1)
    nodes = np.concatenate([np.c_[row[:-1], row[1:]] for row in ids])
    mesh = TetMesh(node_x=x, tet_nodes=np.zeros((0, 4), np.int32), tet_part=np.zeros(0, np.int32), part_names=())
    model = build_model(mesh, {}, fixed_nodes=np.arange(len(x)), extra_node_mass=np.ones(len(x)))
    cfg = MuscleConfig(alpha_other=1.0, hill=HillParams(), curves={})
    mus = build_muscles(x, nodes, np.zeros(len(nodes)), ("diaphragm",), None, None, cfg)
    s = Solver(model, SolverConfig(gravity_m_s2=(0, 0, 0)), terms=[lambda c: HillMuscles(c, mus)])
    m = s.terms[0]
    a = 0.05
    m.set_activation_values(np.array([a], np.float32))
    s.state.node_f.fill(0.0)
    m.apply(s.dt, True)
    f = s.state.node_f.to_numpy().astype(np.float64)
    T = 70.0 * a * 1.25  # l = l0: f_a = 1.25, no passive force
    assert np.allclose(m.outputs()["muscle_force"], T, rtol=1e-5)
    dphi = phi[1] - phi[0]
    inner = ids[:, 1:-1].ravel()
    p_node = phi[1:-1][None].repeat(n_mer, 0).ravel()
    area = (2 * math.pi * R * np.sin(p_node) / n_mer) * R * dphi   # each node's share of the sphere
    normal = -x[inner] / R                                           # toward the centre
    p_sim = np.einsum("ij,ij->i", f[inner], normal) / area
    p_laplace = n_mer * T / (2 * math.pi * R * np.sin(p_node)) / R
    # the chord of a bend carries 2 T sin(dphi / 2), the arc T dphi: 1 - dphi^2 / 24
    assert np.allclose(p_sim, p_laplace * 2 * math.sin(dphi / 2) / dphi, rtol=1e-4)
    assert np.allclose(p_sim, p_laplace, rtol=2e-3)
    tang = f[inner] - np.einsum("ij,ij->i", f[inner], normal)[:, None] * normal
    assert np.abs(tang).max() < 1e-4 * T
    # each end is pulled by T along its chord toward the next node: the chain pulls its ends together
    for end, nxt in ((ids[:, 0], ids[:, 1]), (ids[:, -1], ids[:, -2])):
        chord = (x[nxt] - x[end]) / np.linalg.norm(x[nxt] - x[end], axis=1, keepdims=True)
        assert np.allclose(f[end], T * chord, rtol=1e-5, atol=1e-5 * T)


@pytest.fixture(scope="module")
def coarse():
    return load_mesh(resolve_mesh("coarse"))


def test_chains_run_from_the_insertions_over_the_dome_to_the_tendon(coarse):
    cfg = DiaphragmMuscleConfig(enabled=True)
    chains, tendon, ins = diaphragm_chains(coarse, cfg)
    assert len(chains) == len(ins) == 2 * (6 * 2 + 1 + 3)
    tris = boundary_triangles(coarse.tet_nodes, coarse.tets_of("viscera"))
    surf = set(np.unique(tris).tolist())
    edges = {tuple(sorted(e)) for t in tris for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    x = coarse.node_x
    z_top = x[list(surf), 2].max()
    assert np.all(x[tendon, 2] >= z_top - cfg.tendon_depth_mm * 1e-3)
    rising = 0
    for c, (label, node, side) in zip(chains, ins):
        assert c[0] == node and c[-1] in set(tendon.tolist()), label
        assert all(n in surf for n in c[1:]), label
        assert all(tuple(sorted(e)) in edges for e in zip(c[1:-1], c[2:])), label
        assert len(set(c)) == len(c), label  # a path: no node twice
        assert x[c[1], 1] * side >= -1e-3, label  # it enters the dome on its own side
        if label.startswith("rib"):  # and a costal bundle stays there up to the tendon's edge
            assert np.all(x[c[1:], 1] * side >= -0.02), label
        first = x[c[1]] - x[c[0]]
        rising += label.startswith("rib") and first[2] >= 0.7 * np.linalg.norm(first)
    assert rising >= 12  # most costal bundles leave the rib cranially (the zone of apposition)
    # the dome's top is where the generator put the central tendon
    assert z_top == pytest.approx(coarse.meta["diaphragm"]["dome_top_z_m"], abs=2e-3)


def test_equal_tension_pushes_the_viscera_down_and_lifts_the_lower_ribs(coarse):
    """With every spring at one tension the forces on the dome's nodes (the chains' inner nodes
    and the tendon) point caudally and those on the costal insertions cranially: the mechanics
    of STUDY.md §4.2 in the fibre layout alone."""
    cfg = DiaphragmMuscleConfig(enabled=True)
    m = add_diaphragm(coarse, cfg)
    sel = m.spring_set == m.spring_set_names.index(DIAPHRAGM_SET)
    sp = m.spring_nodes[sel]
    x = m.node_x
    e = x[sp[:, 1]] - x[sp[:, 0]]
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    f = np.zeros_like(x)
    np.add.at(f, sp[:, 0], e)     # unit tension pulls each end toward the other
    np.add.at(f, sp[:, 1], -e)
    ribs = {n for b, body in m.bodies.items() if b.startswith("rib_") for n in body.body_nodes.tolist()}
    bone = {n for b, body in m.bodies.items() if b != TENDON for n in body.body_nodes.tolist()}
    dome = sorted(set(sp.ravel().tolist()) - bone)
    assert f[dome, 2].sum() < 0.0
    assert f[sorted(set(sp[:, 0].tolist()) & ribs), 2].sum() > 0.0
    assert f.sum(axis=0) == pytest.approx(np.zeros(3), abs=1e-9)  # internal forces
    assert m.bodies[TENDON].body_nodes.size >= 3 and DIAPHRAGM_SET in m.spring_set_names
    assert m.meta["diaphragm_muscle"]["bundles"] == 32


def test_config_and_missing_anatomy(coarse):
    assert add_diaphragm(coarse, DiaphragmMuscleConfig()) is coarse  # off by default
    bare = TetMesh(node_x=coarse.node_x, tet_nodes=coarse.tet_nodes, tet_part=coarse.tet_part,
                   part_names=coarse.part_names)
    assert add_diaphragm(bare, DiaphragmMuscleConfig(enabled="auto")) is bare
    with pytest.raises(MeshError, match="rib_7_left"):
        add_diaphragm(bare, DiaphragmMuscleConfig(enabled=True))
    with pytest.raises(MeshError, match="no part 'liver'"):
        add_diaphragm(coarse, DiaphragmMuscleConfig(enabled=True, part="liver"))
    for bad in ({"tendon_depth_mm": 0.0}, {"costal_ribs": (6, 13)}, {"insertions_mm_from_tip": (0.0, 150.0)}):
        with pytest.raises(ValueError):
            DiaphragmMuscleConfig(**bad)
