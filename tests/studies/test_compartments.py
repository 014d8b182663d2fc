"""The chest wall's compartments (studies/compartments.py) against closed forms, without Taichi:
cubes and boxes of tets clipped at any height, the three compartments summing to the trunk,
rigid motions, vertices that share a height on the plane, and a sphere against the cap formula."""
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import Delaunay

from taichi_thorax.geometry.box import box_mesh, merge_meshes
from taichi_thorax.geometry.mesh import orient_tets, tet_signed_volumes
from taichi_thorax.studies.compartments import COSTAL_MARGIN, chest_wall, fraction_below, volume_below
from taichi_thorax.studies.errors import StudyError
from taichi_thorax.studies.markers import lung_volume

CUBE = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)  # corner (i, j, k) at 4i+2j+k
# the cube in five tets: four corner tets and the middle one (no diagonal along Z, unlike the six of box_mesh)
FIVE = np.array([[0, 1, 2, 4], [3, 1, 2, 7], [5, 1, 4, 7], [6, 2, 4, 7], [1, 2, 4, 7]])


def _below(x, tets, z):
    return volume_below(tet_signed_volumes(x, tets), x[tets, 2], z)


@pytest.mark.parametrize("split", ["six", "five"])
def test_a_unit_cube_clipped_at_any_height_keeps_the_slab_below(split):
    if split == "six":
        b = box_mesh(1, 1, 1)
        x, tets = b.node_x, b.tet_nodes
    else:
        x, tets = CUBE, orient_tets(CUBE, FIVE)
    assert tet_signed_volumes(x, tets).sum() == pytest.approx(1.0, abs=1e-15)
    for z in (-0.5, 0.0, 1e-9, 0.1, 1 / 3, 0.5, 0.77, 1.0 - 1e-9, 1.0, 2.0):
        assert _below(x, tets, z) == pytest.approx(min(max(z, 0.0), 1.0), abs=1e-14), z


def test_a_box_of_many_tets_between_two_planes():
    """A 3 x 4 x 7 box of 504 tets, 0.21 x 0.32 x 0.49 m: the slab between any two heights,
    on the node layers (every 70 mm) or between them."""
    size = np.array([0.21, 0.32, 0.49])
    b = box_mesh(3, 4, 7, size=size, origin=(-0.1, 0.05, -0.2))
    area = size[0] * size[1]
    for lo, hi in ((-0.2, 0.29), (-0.13, 0.15), (-0.111, 0.2345), (0.01, 0.01), (-1.0, 1.0)):
        got = _below(b.node_x, b.tet_nodes, hi) - _below(b.node_x, b.tet_nodes, lo)
        want = area * (min(hi, 0.29) - max(lo, -0.2))
        assert got == pytest.approx(want, rel=1e-12, abs=1e-15), (lo, hi)


def test_vertices_on_the_plane_and_sharing_a_height():
    # heights 0, 0.5, 0.5, 1 cut at 0.5: two vertices on the plane, the part below a tet of half the volume
    p = np.array([[0, 0, 0], [1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
    assert fraction_below(p[None, :, 2], 0.5)[0] == pytest.approx(0.5, abs=1e-15)
    # on each side of the plane the share changes continuously
    for z in (0.5 - 1e-12, 0.5 + 1e-12):
        assert fraction_below(p[None, :, 2], z)[0] == pytest.approx(0.5, abs=1e-11)
    h = np.array([[0.2, 0.2, 0.2, 0.2],   # flat: nothing below at its own height, all above it
                  [0.0, 0.0, 1.0, 1.0],   # two and two: 3 s^2 - 2 s^3 (the cross-section s (1 - s))
                  [0.0, 1.0, 1.0, 1.0],   # one corner below: s^3
                  [0.0, 0.0, 0.0, 1.0]])  # one corner above: 1 - (1 - s)^3
    for s in (0.0, 0.2, 0.5, 1.0):
        want = [float(s > 0.2), 3 * s**2 - 2 * s**3, s**3, 1 - (1 - s) ** 3]
        assert fraction_below(h, s) == pytest.approx(want, abs=1e-15), s
    assert np.all(np.isfinite(fraction_below(h, 0.2))) and fraction_below(h, 0.2)[0] == 0.0


def test_random_tets_against_the_truncated_power_formula():
    """With four distinct heights the share below z is -sum_i (z - h_i)_+^3 / prod_{j != i}(h_i - h_j),
    the distribution of the height of a uniform point in a tet (Curry and Schoenberg's B-spline):
    an independent formula for the generic case."""
    rng = np.random.default_rng(3)
    h, z = rng.random((500, 4)), rng.random(500)
    want = np.zeros(500)
    for i in range(4):
        den = np.prod([h[:, i] - h[:, j] for j in range(4) if j != i], axis=0)
        want -= np.maximum(z - h[:, i], 0.0) ** 3 / den
    got = np.array([fraction_below(h[k:k + 1], z[k])[0] for k in range(500)])
    assert np.allclose(got, want, rtol=0, atol=1e-9)


def test_a_sphere_against_the_spherical_cap():
    """A Delaunay ball (1,600 points on the sphere of radius 0.1 m and 4 inner shells): the volume
    below each plane is the cap pi h^2 (3 r - h) / 3, to the polyhedron's own volume error."""
    r, n = 0.1, 1600
    k = np.arange(n) + 0.5
    polar, azim = np.arccos(1 - 2 * k / n), np.pi * (1 + 5**0.5) * k
    unit = np.stack([np.sin(polar) * np.cos(azim), np.sin(polar) * np.sin(azim), np.cos(polar)], 1)
    pts = np.concatenate([unit * r * s for s in (1.0, 0.8, 0.6, 0.4, 0.2)] + [np.zeros((1, 3))])
    tets = orient_tets(pts, Delaunay(pts).simplices)
    total = tet_signed_volumes(pts, tets).sum()
    ball = 4 / 3 * np.pi * r**3
    err = abs(total - ball) / ball
    assert err < 1e-2  # an inscribed polyhedron: its volume is a little short of the ball's
    for h in (0.0, 0.013, 0.05, 0.1, 0.171, 0.2):
        cap = np.pi * h**2 * (3 * r - h) / 3
        assert _below(pts, tets, h - r) == pytest.approx(cap, abs=1.5 * err * ball), h


def _trunk(nz=5):
    """A 0.2 x 0.3 x 0.5 m box trunk (node layers every 0.1 m) on a mattress box, with a xiphoid at
    Z = 0.3 and costal-margin landmarks at 0.2 (the lowest) and 0.25 m."""
    trunk = box_mesh(2, 3, nz, size=(0.2, 0.3, 0.5), part="soft_tissue")
    mat = box_mesh(2, 2, 2, size=(0.05, 0.4, 0.6), origin=(-0.05, -0.05, -0.05), part="mattress")
    m = merge_meshes(trunk, mat)
    x = m.node_x[:trunk.n_nodes]

    def node(p):
        return int(np.argmin(np.linalg.norm(x - p, axis=1)))

    lm = {"xiphoid": node([0.2, 0.1, 0.3]), "rib_10_tip_left": node([0.1, 0.3, 0.2]),
          "rib_9_cartilage_tip_right": node([0.2, 0.0, 0.25])}
    return replace(m, landmarks=lm)


def test_the_compartments_are_the_slabs_between_the_landmarks_and_sum_to_the_trunk():
    m = _trunk(10)  # layers every 50 mm: the second costal landmark lies at 0.25 m, above the lowest
    cw = chest_wall(m)
    area = 0.2 * 0.3
    v = cw.volumes(m.node_x)
    assert v == pytest.approx([area * 0.2, area * 0.1, area * 0.2], rel=1e-12)
    trunk_tets = m.tet_nodes[m.tet_part == m.part_id("soft_tissue")]
    assert v.sum() == pytest.approx(lung_volume(m.node_x, trunk_tets), rel=1e-14)  # the mattress is left out
    # the planes follow their landmarks: a cranio-caudal stretch of 10 % about Z = 0 moves them with the tissue
    x = m.node_x * [1.0, 1.0, 1.1]
    assert cw.volumes(x) == pytest.approx(1.1 * v, rel=1e-12)


def test_a_rigid_translation_leaves_the_compartments_unchanged():
    m = _trunk()
    cw = chest_wall(m)
    rng = np.random.default_rng(5)
    x = m.node_x + rng.normal(0, 2e-3, m.node_x.shape)  # a deformed state, so every plane cuts tets
    v = cw.volumes(x)
    for shift in ([0.03, -0.07, 0.0], [0.0, 0.0, 0.123], [-0.2, 0.4, -0.031]):
        assert cw.volumes(x + shift) == pytest.approx(v, rel=1e-9, abs=1e-15), shift
    # a plane held still while the body moves along Z would change them: the planes move
    lo_z = cw.planes(x)[1]
    assert volume_below(tet_signed_volumes(x, cw.tets), x[cw.tets, 2] + 0.05, lo_z) != pytest.approx(v[2], rel=1e-3)


def test_missing_landmarks_give_none_and_a_margin_above_the_xiphoid_is_named():
    m = _trunk()
    assert chest_wall(replace(m, landmarks={"xiphoid": 0})) is None
    assert chest_wall(replace(m, landmarks={k: v for k, v in m.landmarks.items() if k != "xiphoid"})) is None
    assert "rib_10_tip_left" in COSTAL_MARGIN and "rib_10_cartilage_tip_right" in COSTAL_MARGIN
    high = {**m.landmarks, "xiphoid": m.landmarks["rib_10_tip_left"]}
    with pytest.raises(StudyError, match=r"syn\.vtu.*costal margin.*xiphoid"):
        chest_wall(replace(m, landmarks=high), source="syn.vtu")
