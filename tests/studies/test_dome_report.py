"""The diaphragm's report (studies.dome): dome excursion and abdominal pressure against closed forms."""
import math

import numpy as np
import pytest

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.model.materials import NeoHookean
from taichi_thorax.studies.dome import dome_excursion_mm, mean_pressure_pa


def _box():
    m = box_mesh(3, 3, 3, size=(0.1, 0.1, 0.1))
    return m.node_x.astype(np.float64), m.tet_nodes


def test_pressure_of_a_uniform_dilatation_is_the_neo_hookean_closed_form():
    x0, tets = _box()
    mat = NeoHookean(E_pa=3000.0, nu=0.49, rho_kg_m3=1050.0)
    for s in (0.99, 1.0, 1.02):
        J = s**3
        # F = s I: sigma = (mu (s^2 - 1) + lam ln J) / J I, p = -sigma
        p = -(mat.mu * (s * s - 1.0) + mat.lam * math.log(J)) / J
        assert mean_pressure_pa(s * x0, x0, tets, mat) == pytest.approx(p, rel=1e-9, abs=1e-9)


def test_rigid_motion_gives_no_pressure_and_the_dome_follows_a_translation():
    x0, tets = _box()
    mat = NeoHookean(E_pa=3000.0, nu=0.49, rho_kg_m3=1050.0)
    c, s = math.cos(0.4), math.sin(0.4)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    x = x0 @ R.T + [0.01, -0.02, 0.03]
    assert abs(mean_pressure_pa(x, x0, tets, mat)) < 1e-6
    top = np.flatnonzero(x0[:, 2] > 0.099)
    assert dome_excursion_mm(x0, x0 + [0.0, 0.0, -0.012], top) == pytest.approx(12.0)
    assert dome_excursion_mm(x0, x0, np.zeros(0, np.int64)) is None
