"""Costal cartilage as rigid segments with beam joints (model.cartilage), against beam theory."""
import numpy as np
import pytest

from taichi_thorax.geometry.mesh import JointSpec, MeshError, RigidBodySpec
from taichi_thorax.model.bodies import BodiesConfig, JointParams, build_bodies
from taichi_thorax.model.cartilage import _frame, beam_section_von_mises, beam_stiffness, segment_cartilage

E, NU, R = 49e6, 0.4, 7e-3
I = np.pi * R**4 / 4


def _chain(n_seg: int, h: float, axis=(1.0, 0.0, 0.0)):
    """A clamped root body and n_seg segment bodies with centres h apart along `axis`, joined by
    beam joints at the midpoints; returns the BodyModel."""
    ax = np.asarray(axis, float) / np.linalg.norm(axis)
    centres = [i * h * ax for i in range(n_seg + 1)]
    x = np.array(centres)
    specs = {f"b{i}": RigidBodySpec(f"b{i}", np.array([i], np.int32), 0.01, c, 1e-6 * np.eye(3))
             for i, c in enumerate(centres)}
    joints, over = [], {}
    kt, kr = beam_stiffness(E, NU, R, h)
    for i in range(n_seg):
        name = f"j{i}"
        joints.append(JointSpec(name, f"b{i}", f"b{i + 1}", 0.5 * (centres[i] + centres[i + 1]), _frame(ax)))
        over[name] = JointParams(k_trans_N_mm=tuple(kt * 1e-3), k_rot_Nm_rad=tuple(kr), damping_ratio=0.0)
    return build_bodies(specs, joints, x, BodiesConfig(clamped=("b0",), overrides=over))


@pytest.mark.parametrize("n_seg", [1, 3, 8])
def test_segment_chain_is_an_exact_cantilever(n_seg):
    """A cantilever of n_seg beam joints (length L = 0.1 m, tilted in space): the linearised tip
    response to a tip force across it, along it and a twisting moment is P L^3 / (3 EI), P L / (EA)
    and T L / (GJ), to round-off, for any number of segments (the midpoint spring is the exact
    Euler-Bernoulli element between two rigid ends)."""
    L = 0.1
    ax = np.array([1.0, 0.4, -0.3]) / np.linalg.norm([1.0, 0.4, -0.3])
    bm = _chain(n_seg, L / n_seg, ax)
    K, _ = bm.linear_stiffness()
    n1 = _frame(ax)[1]
    tip = 6 * (n_seg - 1)
    G = E / (2 * (1 + NU))
    for load, rows, want in (("shear", slice(tip, tip + 3), 1.0 * L**3 / (3 * E * I)),
                             ("axial", slice(tip, tip + 3), 1.0 * L / (E * np.pi * R**2)),
                             ("torsion", slice(tip + 3, tip + 6), 1.0 * L / (G * 2 * I))):
        f = np.zeros(K.shape[0])
        f[rows] = n1 if load == "shear" else ax
        u = np.linalg.solve(K, f)
        got = u[rows] @ (n1 if load == "shear" else ax)
        assert got == pytest.approx(want, rel=1e-7), load


def test_beam_stiffness_formulae():
    kt, kr = beam_stiffness(E, NU, R, 0.02)
    A = np.pi * R**2
    assert kt == pytest.approx([E * A / 0.02, 12 * E * I / 0.02**3, 12 * E * I / 0.02**3])
    assert kr == pytest.approx([E / (2 * 1.4) * 2 * I / 0.02, E * I / 0.02, E * I / 0.02])
    f = _frame(np.array([0.2, -0.5, 0.9]))
    assert np.allclose(f @ f.T, np.eye(3)) and np.linalg.det(f) == pytest.approx(1.0)


def test_coarse_cartilage_becomes_segments_with_its_mass_and_every_node_owned():
    from taichi_thorax.studies.breathe import load_study_mesh

    mesh, _ = load_study_mesh("coarse")
    ct = mesh.tets_of("cartilage")
    p = mesh.node_x[mesh.tet_nodes[ct]]
    vol = np.abs(np.linalg.det(np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], -1))).sum() / 6
    seg = segment_cartilage(mesh, 20.0, E, NU, 1100.0)
    out = seg.mesh
    assert len(out.tets_of("cartilage")) == 0 and seg.removed_tets == len(ct)
    segs = {n: b for n, b in out.bodies.items() if n.startswith("cartilage_")}
    assert len(segs) == seg.n_segments > 40
    assert sum(b.body_mass for b in segs.values()) == pytest.approx(1100.0 * vol, rel=1e-9)
    owners = np.concatenate([np.asarray(b.body_nodes) for b in out.bodies.values()])
    assert len(owners) == len(np.unique(owners))  # no node in two bodies
    assert set(np.unique(mesh.tet_nodes[ct]).tolist()) <= set(owners.tolist())
    cc = [j for j in out.joints if j.kind == "cartilage"]
    assert len(cc) == seg.n_segments + 20  # one joint more than segments per cartilage
    lines = mesh.meta["cartilage_centrelines"]
    for name, line in lines.items():
        chain = [j for j in cc if j.name.startswith(f"cc_{name}_")]
        assert chain[0].body_a == line["rib"]
        end = chain[-1].body_b
        if line["joins"] == "sternum":  # cartilage 1 on the manubrium, 2-7 on the sternum's body
            assert end == ("manubrium" if name.startswith("cartilage_1_") else "sternum"), (name, end)
        else:
            assert end.startswith(line["joins"] + "_s") or end == lines[line["joins"]]["rib"], (name, end)
    for j in cc:
        kt = seg.joint_params[j.name].k_trans_N_mm
        assert kt[1] == pytest.approx(kt[2]) and kt[0] > 0
    # the stress map: one beam per cartilage joint, every removed tet in the span of a beam of its
    # own cartilage whose two body centres bracket the tet's centroid along the centreline
    assert set(seg.beam_joints) == {j.name for j in cc} and len(seg.beam_length_m) == len(cc)
    assert len(seg.removed_tet_beam) == len(ct) and np.all(np.bincount(seg.removed_tet_beam) > 0)
    names = [j.name for j in out.joints]
    load = np.zeros((len(names), 6))
    load[names.index(seg.beam_joints[3]), 0] = 10.0  # 10 N of tension in one beam only
    vm = seg.tet_von_mises(names, load)
    hit = seg.removed_tet_beam == 3
    assert np.allclose(vm[hit], 10.0 / (np.pi * seg.radius_m**2)) and np.all(vm[~hit] == 0.0)


def test_beam_section_stress_against_the_formulae():
    """Circular section r = 7 mm, beam L = 40 mm; loads in the joint frame (N, V1, V2, T, M1, M2)."""
    r, L = 7e-3, 0.04
    A, I = np.pi * r**2, np.pi * r**4 / 4
    J = 2 * I
    cases = {
        "tension": ([100.0, 0, 0, 0, 0, 0], 100.0 / A),
        "bending": ([0, 0, 0, 0, 0.3, 0.4], 0.5 * r / I),                      # |M| = 0.5 N m
        "torsion": ([0, 0, 0, 0.2, 0, 0], np.sqrt(3) * 0.2 * r / J),
        # a shear force: the end moment V L/2 at the fibre beats 4V/(3A) at the axis here
        "shear": ([0, 3.0, 4.0, 0, 0, 0], 5.0 * L / 2 * r / I),
        "combined": ([50.0, 0, 0, 0.1, 0.2, 0], np.sqrt((50 / A + 0.2 * r / I) ** 2 + 3 * (0.1 * r / J) ** 2)),
    }
    for name, (load, expect) in cases.items():
        assert beam_section_von_mises(np.array(load), r, L) == pytest.approx(expect, rel=1e-12), name
    # a short stubby beam under pure shear: the neutral axis (4V/3A) governs
    V = 10.0
    assert beam_section_von_mises(np.array([0, V, 0, 0, 0, 0]), r, 1e-4) == pytest.approx(np.sqrt(3) * 4 * V / (3 * A))


def test_segments_need_the_centrelines():
    from dataclasses import replace

    from taichi_thorax.studies.breathe import load_study_mesh

    mesh, _ = load_study_mesh("coarse")
    meta = {k: v for k, v in mesh.meta.items() if k != "cartilage_centrelines"}
    with pytest.raises(MeshError, match="cartilage_centrelines"):
        segment_cartilage(replace(mesh, meta=meta), 20.0, E, NU, 1100.0)
    with pytest.raises(ValueError):
        BodiesConfig(cartilage="beams")
