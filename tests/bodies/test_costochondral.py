"""The costochondral junction (model.junctions): each rib is bonded to its cartilage, not hinged."""
import numpy as np
import pytest

from taichi_thorax.geometry.mesh import MeshError
from taichi_thorax.model.junctions import weld_costochondral
from taichi_thorax.studies.breathe import load_study_mesh


@pytest.fixture(scope="module")
def coarse():
    return load_study_mesh("coarse")[0]


def _shared(mesh, rib):
    cart = set(np.unique(mesh.tet_nodes[mesh.tet_part == mesh.part_id("cartilage")]).tolist())
    return np.array(sorted(cart & set(mesh.bodies[rib].body_nodes.tolist())))


def _spread_mm(x):
    """Singular values [mm] of the centred point cloud: 3 non-zero values = not on a line or plane."""
    return np.linalg.svd((x - x.mean(0)) * 1e3, compute_uv=False) if len(x) > 1 else np.zeros(3)


def test_the_mesh_alone_hinges_each_rib_on_two_nodes_and_the_weld_bonds_it(coarse):
    welded, added = weld_costochondral(coarse, 6.0)
    assert weld_costochondral(coarse, 0.0)[0] is coarse
    cart = np.unique(coarse.tet_nodes[coarse.tet_part == coarse.part_id("cartilage")])
    owners = {}
    for name, b in welded.bodies.items():
        for i in b.body_nodes.tolist():
            assert owners.setdefault(i, name) == name, f"node {i} in {owners[i]} and {name}"
    for k in range(1, 13):
        for side in ("left", "right"):
            rib = f"rib_{k}_{side}"
            before, after = _shared(coarse, rib), _shared(welded, rib)
            if k >= 11:  # floating ribs have no cartilage
                assert rib not in added and len(after) == 0
                continue
            # the shipped mesh: at most 3 shared nodes close together (a hinge line)
            assert len(before) <= 3 and _spread_mm(coarse.node_x[before])[1] < 4.0
            # bonded: the shared nodes no longer lie on a line (3 non-collinear nodes fix all
            # three relative rotations)
            s = _spread_mm(welded.node_x[after])
            assert added[rib] == len(after) - len(before) and s[1] > 1.0, (rib, s)
            tip = coarse.node_x[coarse.landmarks[f"rib_{k}_tip_{side}"]]
            new = np.setdiff1d(after, before)
            # within the 6 mm weld, or the first ring of tube nodes where none lies that close (one
            # 6 mm coarse cartilage element further at most)
            assert np.all(np.linalg.norm(coarse.node_x[new] - tip, axis=1) <= np.hypot(12e-3, 10e-3) + 1e-9)
            assert np.isin(new, cart).all()


def test_a_rib_without_its_tip_landmark_is_named(coarse):
    from dataclasses import replace
    lm = {k: v for k, v in coarse.landmarks.items() if k != "rib_4_tip_left"}
    with pytest.raises(MeshError, match="rib_4_tip_left"):
        weld_costochondral(replace(coarse, landmarks=lm), 6.0)
