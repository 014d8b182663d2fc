"""The generated coarse model (generated once for this module, ~40 s on 2 cores)."""
import os

import numpy as np
import pytest

from taichi_thorax.geometry.anatomy import HOLCOMBE
from taichi_thorax.geometry.generate import generate_model, min_dihedral_deg
from taichi_thorax.geometry.mesh import tet_signed_volumes

COUNTS = {"eic_lateral": 292, "eic_dorsal": 154, "iic_parasternal": 52, "iic_lateral": 278}


@pytest.fixture(scope="module")
def m():
    if os.environ.get("THORAX_TEST_SHIPPED"):
        from taichi_thorax.io.meshes import load_mesh, mesh_dir
        return load_mesh(mesh_dir() / "coarse.vtu")
    return generate_model("coarse")


def test_parts_and_size(m):
    assert set(m.part_names) >= {"soft_tissue", "lung", "viscera", "abdominal_wall", "cartilage", "mattress"}
    for p in m.part_names:
        assert len(m.tets_of(p)) > 0, p
    assert m.n_tets < 45000  # coarse
    m.validate()


def test_no_inverted_or_degenerate_tets(m):
    v = tet_signed_volumes(m.node_x, m.tet_nodes)
    assert v.min() > 0
    md = min_dihedral_deg(m.node_x, m.tet_nodes)
    print("min dihedral", md)
    assert md > 1.0
    cart = m.tet_nodes[m.tets_of("cartilage")]
    md_c = min_dihedral_deg(m.node_x, cart)
    assert md_c > 5.0, md_c
    assert m.meta["cartilage_min_edge_mm"] > 2.0


def test_cage_from_rib_bodies(m):
    ids = np.unique(np.concatenate([m.bodies[f"rib_{k}_{s}"].body_nodes
                                    for k in range(1, 13) for s in ("left", "right")]))
    e = (m.node_x[ids].max(0) - m.node_x[ids].min(0)) * 1e3
    for got, want in ((e[1], 297), (e[0], 187), (e[2], 322)):
        assert abs(got / want - 1) < 0.10, (got, want)


def test_rib_body_curves_have_holcombe_length(m):
    for k in range(1, 13):
        for s in ("left", "right"):
            a = m.landmarks[f"rib_{k}_head_{s}"]
            b = m.landmarks[f"rib_{k}_tip_{s}"]
            assert a in set(m.bodies[f"rib_{k}_{s}"].body_nodes.tolist())
            assert b in set(m.bodies[f"rib_{k}_{s}"].body_nodes.tolist())
            chord = np.linalg.norm(m.node_x[b] - m.node_x[a]) * 1e3
            assert abs(chord / HOLCOMBE[k][0] - 1) < 0.02  # head-to-tip = Sx


def test_spring_counts_and_records(m):
    for name, n in COUNTS.items():
        idx = m.springs_of(name)
        assert len(idx) == n, name
        assert (m.spring_side[idx] == 1).sum() == (m.spring_side[idx] == -1).sum() == n // 2
    assert m.n_springs == sum(COUNTS.values())
    assert m.spring_space.min() == 1 and m.spring_space.max() == 9


def test_spring_directions(m):
    f = m.node_x[m.spring_nodes[:, 1]] - m.node_x[m.spring_nodes[:, 0]]
    for name in ("eic_lateral", "eic_dorsal"):
        i = m.springs_of(name)
        assert np.all(f[i, 2] < 0) and np.all(f[i, 0] > 0), name  # antero-inferior
    i = m.springs_of("iic_lateral")
    assert np.all(f[i, 2] < 0) and np.all(f[i, 0] < 0)  # postero-inferior
    # parasternal: inferior and away from the midline (posterior along the chest wall)
    i = m.springs_of("iic_parasternal")
    lat = np.abs(m.node_x[m.spring_nodes[i, 1], 1]) - np.abs(m.node_x[m.spring_nodes[i, 0], 1])
    assert np.all(f[i, 2] < 0) and np.all(lat > 0)
    for side in (-1, 1):
        sel = m.spring_side == side
        ends = m.node_x[m.spring_nodes[sel]].reshape(-1, 3)
        assert np.all(ends[:, 1] * side > 0)


def test_spring_ends_belong_to_rib_bodies_or_cartilage(m):
    owner = {}
    for name, b in m.bodies.items():
        for i in b.body_nodes:
            assert int(i) not in owner, "node in two bodies"
            owner[int(i)] = name
    cart = set(m.node_sets["cartilage"].tolist())
    for j, (a, b) in enumerate(m.spring_nodes):
        sp = int(m.spring_space[j])
        if m.spring_set_names[m.spring_set[j]] == "iic_parasternal":
            assert int(a) in cart and int(b) in cart
            assert int(a) not in owner and int(b) not in owner
        else:
            side = "left" if m.spring_side[j] > 0 else "right"
            assert owner[int(a)] == f"rib_{sp}_{side}" and owner[int(b)] == f"rib_{sp + 1}_{side}"


def test_cartilage_connects_ribs_and_sternum(m):
    cart_nodes = set(np.unique(m.tet_nodes[m.tets_of("cartilage")]).tolist())
    st = set(m.bodies["sternum"].body_nodes.tolist())
    for k in range(1, 11):
        for s in ("left", "right"):
            rib = set(m.bodies[f"rib_{k}_{s}"].body_nodes.tolist())
            assert len(rib & cart_nodes) >= 1, (k, s)
    assert len(st & cart_nodes) >= 14
    for k in (11, 12):
        tip = m.landmarks[f"rib_{k}_tip_left"]
        assert tip not in cart_nodes  # floating ribs


def test_abdominal_wall_attached_to_costal_margin(m):
    wall = set(np.unique(m.tet_nodes[m.tets_of("abdominal_wall")]).tolist())
    cart_t = m.tet_nodes[m.tets_of("cartilage")]
    cart = set(np.unique(cart_t).tolist())
    shared = np.array(sorted(wall & cart))
    assert len(shared) > 20
    # shared nodes lie along the lower margin on both sides
    assert (m.node_x[shared, 1] > 0.04).any() and (m.node_x[shared, 1] < -0.04).any()


def test_mattress_separate_and_touching(m):
    mat = np.unique(m.tet_nodes[m.tets_of("mattress")])
    human = np.unique(m.tet_nodes[np.flatnonzero(m.tet_part != m.part_id("mattress"))])
    assert len(np.intersect1d(mat, human)) == 0
    top = m.node_sets["mattress_top"]
    assert np.allclose(m.node_x[top, 0], m.meta["mattress_top_x_m"])
    skin = m.node_sets["skin"]
    assert np.isclose(m.node_x[skin, 0].min(), m.meta["mattress_top_x_m"])
    assert np.allclose(m.node_x[m.node_sets["mattress_bottom"], 0], m.meta["ground_x_m"])
    back = m.node_sets["back_skin"]
    assert np.median(m.node_x[back, 0]) < np.median(m.node_x[skin, 0])
    tris = m.meta["mattress_top_tris"]
    assert tris.dtype == np.int32 and np.all(np.isin(tris, top))
    st = m.meta["skin_tris"]
    assert np.all(np.isin(st, skin))
    # outward orientation of the skin: normals point away from the centroid
    c = m.node_x[skin].mean(0)
    p = m.node_x[st]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert (np.einsum("ij,ij->i", n, p.mean(1) - c) > 0).mean() > 0.95


def test_landmarks_and_markers(m):
    for k in range(1, 11):
        for s in ("left", "right"):
            for what in ("lateral", "cartilage_tip", "head"):
                assert f"rib_{k}_{what}_{s}" in m.landmarks
        lat = m.node_x[m.landmarks[f"rib_{k}_lateral_left"]]
        rib = m.node_x[m.bodies[f"rib_{k}_left"].body_nodes]
        assert lat[1] >= rib[:, 1].max() - 0.01
    for n, body in (("manubrium", "manubrium"), ("mid_sternum", "sternum"), ("xiphoid", "sternum")):
        assert m.landmarks[n] in set(m.bodies[body].body_nodes.tolist())
    # the manubrium hinges on the sternum's body at the sternal angle, about the left-right axis
    ms = next(j for j in m.joints if j.kind == "manubriosternal")
    assert (ms.body_a, ms.body_b) == ("manubrium", "sternum")
    assert abs(ms.joint_axes[0] @ np.array([0.0, 1.0, 0.0])) == pytest.approx(1.0)
    top = m.node_x[m.bodies["manubrium"].body_nodes, 2].min()
    assert top > ms.joint_origin[2] > m.node_x[m.bodies["sternum"].body_nodes, 2].max() - 1e-3
    z = [m.node_x[m.landmarks[n], 2] for n in ("manubrium", "mid_sternum", "xiphoid")]
    assert z[0] > z[1] > z[2]
    skin = set(m.node_sets["skin"].tolist())
    mk = {i: m.node_x[m.landmarks[f"marker_{i}"]] for i in range(1, 9)}
    for i in range(1, 9):
        assert m.landmarks[f"marker_{i}"] in skin
        assert len(m.meta["marker_normals"][f"marker_{i}"]) == 3
    for i in (1, 2, 3, 4):
        assert abs(mk[i][1]) < 0.04 and mk[i][0] > 0.05
        assert mk[i + 4][1] > 0.12 and abs(mk[i + 4][2] - mk[i][2]) < 0.04
    assert mk[1][2] > mk[2][2] > mk[3][2] > mk[4][2]


def test_joints(m):
    cv = [j for j in m.joints if j.kind == "costovertebral"]
    iv = [j for j in m.joints if j.kind == "intervertebral"]
    assert len(cv) == 24 and len(iv) == 16
    for j in m.joints:
        assert np.allclose(j.joint_axes @ j.joint_axes.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(j.joint_axes) > 0
        assert j.body_a in m.bodies and j.body_b in m.bodies
    j = next(j for j in cv if j.name == "cv_5_left")
    assert j.body_a == "rib_5_left" and j.body_b == "T5"
    assert np.allclose(j.joint_origin, m.node_x[m.landmarks["rib_5_head_left"]])


def test_costovertebral_defaults_put_the_stiff_axis_on_the_rib_plane_normal(m):
    """STUDY.md §2: the joint is much stiffer about the normal of the rib's own plane than about
    the in-plane axes, and the rib turns about its neck (the hinge of the costovertebral and
    costotransverse joints, model.bodies). The default stiffness is written per row of joint_axes,
    so check it against the frame the generator writes: the axis with the largest default k_rot
    must be the one nearest the normal of the plane of the rib's nodes (fitted here independently
    by SVD), and the softest must be the neck (row 0, head -> tubercle: checked against the rib's
    own nodes near its head). Putting the stiff value on the neck axis fails this."""
    from taichi_thorax.model.bodies import BodiesConfig

    k = np.array(BodiesConfig().costovertebral.k_rot_Nm_rad)
    stiff = int(np.argmax(k))
    assert int(np.argmin(k)) == 0 and k[stiff] >= 3 * np.sort(k)[1] and k[stiff] >= 10 * k[0]
    for j in (j for j in m.joints if j.kind == "costovertebral"):
        _, rib_k, side = j.body_a.split("_")
        pts = m.node_x[np.asarray(m.bodies[j.body_a].body_nodes)]
        pts = pts[np.linalg.norm(pts - m.node_x[m.landmarks[f"rib_{rib_k}_head_{side}"]], axis=1) < 0.25]
        normal = np.linalg.svd(pts - pts.mean(0))[2][2]
        align = np.abs(j.joint_axes @ normal)
        assert int(np.argmax(align)) == stiff, (j.name, align.round(2))
        assert align[stiff] > 0.9, (j.name, align.round(2))
        near = pts[np.linalg.norm(pts - m.node_x[m.landmarks[f"rib_{rib_k}_head_{side}"]], axis=1) < 0.03]
        neck = np.linalg.svd(near - near.mean(0))[2][0]  # the first 30 mm of the rib: its neck
        assert abs(j.joint_axes[0] @ neck) > 0.8, (j.name, abs(j.joint_axes[0] @ neck))


def test_plausible_masses(m):
    pm = m.meta["part_mass_kg"]
    assert 25 < m.meta["human_mass_kg"] < 50
    assert 0.3 < pm["lung"] < 2.0
    assert 2 < pm["viscera"] < 15
    assert 0.5 < pm["abdominal_wall"] < 6
    assert 1.0 < m.meta["bone_mass_kg"] < 4.0
    assert 1 < pm["mattress"] < 10
    for b in m.bodies.values():
        assert b.body_mass > 0 and np.all(np.linalg.eigvalsh(b.body_inertia) > 0)
        assert len(b.body_nodes) >= 3


def test_musculoskeletal_only_and_determinism(m):
    if os.environ.get("THORAX_TEST_SHIPPED"):
        pytest.skip("needs generation")
    msk = generate_model("coarse", soft_tissue=False)
    assert msk.part_names == ("cartilage",)
    assert msk.n_springs == m.n_springs
    assert set(msk.bodies) == set(m.bodies)
    assert "skin" not in msk.node_sets and "marker_1" not in msk.landmarks
    # same geometry as the full model: rib bodies have the same coordinates
    for name in ("rib_3_left", "sternum", "T5"):
        a = np.sort(m.node_x[m.bodies[name].body_nodes], axis=0)
        b = np.sort(msk.node_x[msk.bodies[name].body_nodes], axis=0)
        assert np.array_equal(a, b)
    # determinism: the cartilage tets of both runs are the same set of coordinates
    ca = np.sort(m.node_x[m.tet_nodes[m.tets_of("cartilage")]].reshape(-1, 12), axis=0)
    cb = np.sort(msk.node_x[msk.tet_nodes].reshape(-1, 12), axis=0)
    assert np.array_equal(ca, cb)


def test_deterministic_and_matches_shipped(m):
    """A fresh coarse generation equals the shipped meshes/coarse.vtu array for array (the
    generator is deterministic and the shipped file is current)."""
    from taichi_thorax.io.meshes import load_mesh, mesh_dir
    path = mesh_dir() / "coarse.vtu"
    if not path.exists():
        pytest.skip("no shipped coarse mesh")
    s = load_mesh(path)
    assert np.array_equal(s.node_x, m.node_x)
    assert np.array_equal(s.tet_nodes, m.tet_nodes)
    assert np.array_equal(s.tet_part, m.tet_part)
    assert np.array_equal(s.spring_nodes, m.spring_nodes)
    assert s.landmarks == m.landmarks
    assert set(s.node_sets) == set(m.node_sets)
    for k in m.node_sets:
        assert np.array_equal(s.node_sets[k], m.node_sets[k]), k
    # the checksum the generator records, and the try of the gmsh ladder that meshed
    from taichi_thorax.geometry.generate import geometry_sha256
    assert geometry_sha256(s) == geometry_sha256(m) == s.meta["geometry_sha256"]
    assert s.meta["mesh_options"]["attempt"] == m.meta["mesh_options"]["attempt"]
