"""The breath pictures' geometry (render.breath_plots): the section of a tet mesh by a plane."""
import numpy as np
import pytest

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.render.breath_plots import section_polygons


def _area(p):  # a planar polygon's area in the X-Z plane (shoelace)
    x, z = p[:, 0], p[:, 2]
    return 0.5 * abs(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1)))


@pytest.mark.parametrize("at", [0.13, 0.5, 0.71])
def test_the_section_of_a_box_covers_its_cross_section_and_interpolates_a_linear_field(at):
    m = box_mesh(3, 4, 5, size=(0.3, 1.0, 0.5))
    x = m.node_x.astype(float)
    value = 2.0 * x[:, 0] - 3.0 * x[:, 2] + 7.0 * x[:, 1]
    polys, vals, cut = section_polygons(x, m.tet_nodes, value, axis=1, at=at)
    assert sum(_area(p) for p in polys) == pytest.approx(0.3 * 0.5, rel=1e-9)
    assert all(np.allclose(p[:, 1], at) for p in polys)
    # a linear field is exact at the corners, so its mean over each polygon's corners is too
    assert np.allclose(vals, [np.mean(2.0 * p[:, 0] - 3.0 * p[:, 2] + 7.0 * at) for p in polys])
    assert len(set(cut.tolist())) == len(cut)
