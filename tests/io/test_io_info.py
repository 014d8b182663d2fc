"""mesh_info against hand-computed values."""
import json

import numpy as np
import pytest

from taichi_thorax.geometry.box import box_mesh, merge_meshes
from taichi_thorax.geometry.mesh import RigidBodySpec, TetMesh
from taichi_thorax.io.info import mesh_info, part_density, tet_quality


def test_regular_tet_quality():
    x = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    q = tet_quality(x, np.array([[0, 2, 1, 3]]))
    assert q["volume_m3"][0] == pytest.approx(8 / 3)
    assert q["min_dihedral_deg"][0] == pytest.approx(np.degrees(np.arccos(1 / 3)))  # 70.53
    assert q["max_dihedral_deg"][0] == pytest.approx(np.degrees(np.arccos(1 / 3)))
    assert q["aspect"][0] == pytest.approx(1.0)
    # scale invariance, and a flat tet has an unbounded aspect
    assert tet_quality(1e-3 * x, np.array([[0, 2, 1, 3]]))["aspect"][0] == pytest.approx(1.0)
    flat = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 0.0]])
    assert np.isinf(tet_quality(flat, np.array([[0, 1, 2, 3]]))["aspect"][0])


def test_box_info():
    # unit-cube Kuhn tets are path tetrahedra: dihedral angles 45, 60 and 90 deg, aspect 2
    a = box_mesh(2, 3, 4, size=(0.2, 0.3, 0.4), part="lung")
    b = box_mesh(1, 1, 1, size=(1.0, 0.5, 0.1), origin=(-1.0, 0, 0), part="mattress")
    c = box_mesh(1, 1, 1, size=(0.1, 0.1, 0.1), origin=(0.5, 0, 0), part="soft_tissue")
    m = merge_meshes(a, b, c)
    info = mesh_info(m)
    json.dumps(info)  # JSON-ready
    assert info["n_nodes"] == m.n_nodes and info["n_tets"] == 6 * 24 + 6 + 6
    assert info["parts"]["lung"]["n_tets"] == 144
    assert info["parts"]["lung"]["volume_m3"] == pytest.approx(0.024)
    assert info["parts"]["lung"]["mass_kg"] == pytest.approx(0.024 * 300)
    assert info["parts"]["mattress"]["mass_kg"] == pytest.approx(0.05 * 60)
    assert info["parts"]["soft_tissue"]["mass_kg"] == pytest.approx(1e-3 * 1100)
    assert info["mass_body_kg"] == pytest.approx(0.024 * 300 + 1.1)
    assert info["mass_mattress_kg"] == pytest.approx(3.0)
    q = info["quality"]
    assert q["min_volume_m3"] == pytest.approx(1e-3 / 6)
    assert q["n_inverted"] == 0
    # the lung box cells are 0.1 cubes: min 45 deg; the flat mattress cell is worse
    qa = mesh_info(a)["quality"]
    assert qa["min_dihedral_deg"] == pytest.approx(45.0) and qa["max_dihedral_deg"] == pytest.approx(90.0)
    assert qa["max_aspect"] == pytest.approx(2.0)
    assert q["min_dihedral_deg"] < 45.0 and q["max_aspect"] > 2.0
    assert info["cage"] == {"width_mm": None, "depth_mm": None, "height_mm": None, "n_ribs": 0}


def test_bodies_springs_cage_markers():
    m = box_mesh(2, 2, 2, size=(0.2, 0.2, 0.2), part="soft_tissue")
    x = np.vstack([m.node_x, [[0.0, -0.15, 0.3], [0.187, 0.147, 0.3], [0.1, 0.0, -0.022]]])
    n = m.n_nodes
    bodies = {
        "rib_1_left": RigidBodySpec("rib_1_left", np.array([n + 1, n + 2], np.int32), 0.12, np.zeros(3), np.eye(3)),
        "rib_1_right": RigidBodySpec("rib_1_right", np.array([n], np.int32), 0.13, np.zeros(3), np.eye(3)),
        "soft_tissue": RigidBodySpec("soft_tissue", np.array([0], np.int32), 5.0, np.zeros(3), np.eye(3)),
    }
    m = TetMesh(node_x=x, tet_nodes=m.tet_nodes, tet_part=m.tet_part, part_names=m.part_names, bodies=bodies,
                spring_nodes=np.array([[0, 1], [1, 2], [2, 3]], np.int32), spring_set=np.array([1, 1, 0], np.int32),
                spring_set_names=("eic_lateral", "eic_dorsal"), spring_space=np.array([1, 2, 2], np.int32),
                spring_side=np.array([1, -1, 1], np.int32), landmarks={"marker_1": 3, "xiphoid": n})
    info = mesh_info(m)
    assert info["springs"] == {"eic_lateral": 1, "eic_dorsal": 2}
    assert info["springs_detail"]["eic_dorsal"] == {"left": 1, "right": 1, "midline": 0, "by_space": {"1": 1, "2": 1}}
    cg = info["cage"]
    assert cg["width_mm"] == pytest.approx(297.0) and cg["depth_mm"] == pytest.approx(187.0)
    assert cg["height_mm"] == pytest.approx(322.0) and cg["n_ribs"] == 2
    # a part with a rigid body of its name takes the body's mass; bodies without a part add theirs
    assert info["parts"]["soft_tissue"]["mass_kg"] == 5.0 and info["parts"]["soft_tissue"]["rigid"]
    assert info["mass_body_kg"] == pytest.approx(5.25)
    assert info["bodies"]["rib_1_left"] == {"n_nodes": 2, "mass_kg": 0.12, "com_mm": [0.0, 0.0, 0.0]}
    assert info["markers"] == {"marker_1": pytest.approx(list(m.node_x[3] * 1e3))}
    assert set(info["landmarks"]) == {"marker_1", "xiphoid"}
    assert info["joints"] == 0


def test_densities():
    assert part_density("lung") == part_density("lung_left") == 300
    assert part_density("mattress") == 60
    assert part_density("cartilage") == part_density("viscera") == part_density("abdominal_wall") == 1100
    assert part_density("rib_3_left") == part_density("T5") == part_density("sternum") == 2000
    assert part_density("something_else") == 1100
