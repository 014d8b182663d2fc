"""Intervertebral joints in the frame the mesh writes (model/bodies.py, "Axis conventions").

Panjabi 1976 (STUDY.md §2): 758 N/mm in tension, 1250 N/mm in compression along the spine,
100 N/mm in shear. The generator (geometry/landmarks.py) writes iv_<A>_<B> with body_a the upper
vertebra, row 0 anterior and row 2 cranial; build_bodies puts the axial stiffness on the row
along the line between the two vertebrae's centres, tension being the two moving apart. Checked
on the shipped coarse mesh with the numpy twin of the joint law (joint_dof_force) and, once, with
the kernel; then a frame of another convention (body_a the lower vertebra, row 0 cranial) and one
with no row along the spine.
"""
import numpy as np
import pytest

from taichi_thorax.geometry.mesh import JointSpec, RigidBodySpec
from taichi_thorax.io.meshes import load_mesh, resolve_mesh
from taichi_thorax.model.bodies import BodiesConfig, BodyError, build_bodies, bodies_from_mesh, joint_dof_force

from .test_rigid_joints import cross_nodes, make_system

K_TENSION, K_COMPRESSION, K_SHEAR = 758.0, 1250.0, 100.0  # N/mm
MM = 1e-3


@pytest.fixture(scope="module")
def coarse():
    mesh = load_mesh(resolve_mesh("coarse"))
    bm = bodies_from_mesh(mesh)
    iv = [j for j, k in enumerate(bm.joint_kind) if k == "intervertebral"]
    assert len(iv) == 16 and all(bm.joint_names[j].startswith("iv_") for j in iv)
    return mesh, bm, iv


def _line(bm, j) -> np.ndarray:
    """Unit vector from body a's centre to body b's."""
    a, b = bm.joint_body[j]
    u = bm.body_com0[b] - bm.body_com0[a]
    return u / np.linalg.norm(u)


def _axial_row(bm, j) -> int:
    """The translational row with the stiff (axial) law."""
    return int(np.argmax(bm.joint_k_pos[j, :3] + bm.joint_k_neg[j, :3]))


def _axis_apart(bm, j) -> np.ndarray:
    """The axial row, oriented so that moving body b along it moves the two bodies apart."""
    e = bm.joint_axes[j, _axial_row(bm, j)]
    return e * np.sign(e @ _line(bm, j))


def _restoring_force_N(bm, j, disp_m) -> np.ndarray:
    """World force on body b [N] with b moved by disp_m [m] relative to a, both unrotated: the
    kernel's d = A^T (P_b - P_a) = E disp and F_b = -A ∂U/∂d (solver/kernels/joints.py), DOF by
    DOF with the numpy twin of its law."""
    E = bm.joint_axes[j]
    d = E @ disp_m
    g = np.empty(3)
    for k in range(3):
        t = bm.joint_table[j, k]
        g[k] = joint_dof_force(d[k], bm.joint_k_pos[j, k], bm.joint_k_neg[j, k],
                               bm.tables[t] if t >= 0 else None)[0]
    return -E.T @ g


def _ap_shear(bm, j) -> np.ndarray:
    """Anterior (+X) made orthogonal to the axial row."""
    e = _axis_apart(bm, j)
    x = np.array([1.0, 0.0, 0.0])
    x = x - (x @ e) * e
    return x / np.linalg.norm(x)


def test_axial_stiffness_lies_on_the_row_along_the_spine(coarse):
    _, bm, iv = coarse
    for j in iv:
        row = _axial_row(bm, j)
        cos = abs(bm.joint_axes[j, row] @ _line(bm, j))
        assert np.degrees(np.arccos(min(cos, 1.0))) < 30.0, bm.joint_names[j]
        # the stiff row is the only one with different tension and compression
        kp, kn = bm.joint_k_pos[j, :3] * MM, bm.joint_k_neg[j, :3] * MM
        assert sorted((kp[row], kn[row])) == pytest.approx([K_TENSION, K_COMPRESSION], rel=1e-12)
        others = [r for r in range(3) if r != row]
        assert np.allclose(kp[others], K_SHEAR, rtol=1e-12) and np.allclose(kn[others], K_SHEAR, rtol=1e-12)
        assert np.allclose(bm.joint_k_pos[j, 3:], 150.0) and np.allclose(bm.joint_k_neg[j, 3:], 150.0)


def test_one_mm_apart_together_and_in_shear_gives_panjabi_forces(coarse):
    _, bm, iv = coarse
    for j in iv:
        name = bm.joint_names[j]
        e, u = _axis_apart(bm, j), _line(bm, j)
        # along the axial row: exact; along the line between the centres (within a few degrees of
        # it on a spine): within 1 %
        assert -_restoring_force_N(bm, j, MM * e) @ e == pytest.approx(K_TENSION, rel=1e-9), name
        assert _restoring_force_N(bm, j, -MM * e) @ e == pytest.approx(K_COMPRESSION, rel=1e-9), name
        assert -_restoring_force_N(bm, j, MM * u) @ u == pytest.approx(K_TENSION, rel=0.01), name
        assert _restoring_force_N(bm, j, -MM * u) @ u == pytest.approx(K_COMPRESSION, rel=0.01), name
        for s in (_ap_shear(bm, j), np.cross(e, _ap_shear(bm, j))):  # antero-posterior, left-right
            F = _restoring_force_N(bm, j, MM * s)
            assert -F @ s == pytest.approx(K_SHEAR, rel=1e-9), name
            assert np.linalg.norm(F + (-F @ s) * s) < 1e-9 * K_SHEAR, name  # no axial part


def test_kernel_gives_the_same_axial_and_shear_forces(coarse):
    """One solver on the coarse mesh's T6-T7 pair (T6 clamped): the kernel's joint load for the
    lower vertebra moved 1 mm caudally, 1 mm cranially and 1 mm anteriorly."""
    mesh, bm_full, _ = coarse
    spec = next(jt for jt in mesh.joints if jt.name == "iv_T6_T7")
    assert (spec.body_a, spec.body_b) == ("T6", "T7")
    j_full = bm_full.joint_names.index("iv_T6_T7")
    com = {n: np.asarray(mesh.bodies[n].body_com, float) for n in ("T6", "T7")}
    x = np.concatenate([cross_nodes(com["T6"], 0.01), cross_nodes(com["T7"], 0.01)])
    specs = {n: RigidBodySpec(n, np.arange(6) + 6 * i, float(mesh.bodies[n].body_mass), com[n],
                              np.asarray(mesh.bodies[n].body_inertia, float)) for i, n in enumerate(("T6", "T7"))}
    s, rb, bm = make_system(x, specs, (spec,), BodiesConfig(clamped=("T6",)), dt=1e-5, check_every=10**6)
    assert np.array_equal(bm.joint_k_pos[0], bm_full.joint_k_pos[j_full])
    assert np.array_equal(bm.joint_k_neg[0], bm_full.joint_k_neg[j_full])
    E = bm.joint_axes[0]
    u = _line(bm, 0)  # from T6 to T7: caudal, the two apart
    assert u[2] < -0.9
    x = np.array([1.0, 0.0, 0.0])
    ap = (x - (x @ u) * u) / np.linalg.norm(x - (x @ u) * u)
    for disp, k_expect, direction in ((MM * u, K_TENSION, u), (-MM * u, K_COMPRESSION, -u), (MM * ap, K_SHEAR, ap)):
        rb.set_pose("T7", x=com["T7"] + disp, R=np.eye(3))
        rb.joints.apply(1e-5, 0)
        out = rb.joints.outputs()
        assert np.allclose(out["joint_q"][0, :3], E @ disp, rtol=1e-6, atol=1e-12)
        F = E.T @ out["joint_load"][0, :3]  # frame of a = T6, clamped and unrotated
        assert -F @ direction == pytest.approx(k_expect, rel=0.01)
        assert np.allclose(F, _restoring_force_N(bm, 0, disp), rtol=1e-6, atol=1e-6)


def _pair(E, upper_is_a: bool, z_sep=0.025):
    """Two synthetic vertebrae along Z (upper at +z_sep) and one intervertebral joint between."""
    com = {"up": np.array([0.0, 0.0, z_sep]), "lo": np.zeros(3)}
    x = np.concatenate([cross_nodes(com["up"], 0.01), cross_nodes(com["lo"], 0.01)])
    specs = {n: RigidBodySpec(n, np.arange(6) + 6 * i, 0.05, com[n], np.eye(3) * 1e-5)
             for i, n in enumerate(("up", "lo"))}
    a, b = ("up", "lo") if upper_is_a else ("lo", "up")
    joint = JointSpec("iv_test", a, b, np.array([0.0, 0.0, 0.5 * z_sep]), E, "intervertebral")
    return build_bodies(specs, (joint,), x, BodiesConfig())


def test_another_frame_convention_gives_the_same_spine():
    """body_a the lower vertebra and row 0 cranial (rows 1, 2 = Y, -X): the axial law moves to
    row 0 with tension for d0 > 0, and the physical answer is the same."""
    gen = _pair(np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]), upper_is_a=True)
    other = _pair(np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]]), upper_is_a=False)
    assert _axial_row(gen, 0) == 2 and _axial_row(other, 0) == 0
    assert gen.joint_k_neg[0, 2] == other.joint_k_pos[0, 0] == K_TENSION / MM
    assert gen.joint_k_pos[0, 2] == other.joint_k_neg[0, 0] == K_COMPRESSION / MM
    apart = np.array([0.0, 0.0, 1.0])  # the upper vertebra up, relative to the lower one
    for bm, sign in ((gen, -1.0), (other, 1.0)):  # body b: the lower one in gen, the upper in other
        assert -_restoring_force_N(bm, 0, sign * MM * apart) @ (sign * apart) == pytest.approx(K_TENSION)
        assert _restoring_force_N(bm, 0, -sign * MM * apart) @ (sign * apart) == pytest.approx(K_COMPRESSION)
    assert np.allclose(gen.joint_c[0, [0, 1, 2]], other.joint_c[0, [2, 1, 0]], rtol=1e-12)


def test_a_frame_with_no_row_along_the_spine_is_refused_naming_the_joint():
    # a frame in which Z (the line between the centres) is (1, 1, 1)/√3: every row is 54.7° off it
    n = np.array([1.0, 1.0, 1.0]) / np.sqrt(3)
    e0 = np.array([1.0, -1.0, 0.0]) / np.sqrt(2)
    E = np.stack([e0, np.cross(n, e0), n]).T  # right-handed, E @ Z = n
    assert np.allclose(E @ [0, 0, 1.0], n) and np.linalg.det(E) > 0
    with pytest.raises(BodyError, match=r"joint 'iv_test'.*line between the centres of 'up' and 'lo'"):
        _pair(E, upper_is_a=True)
