"""The settled posture's figures (studies.posture) against a rigid motion of known tilt and sinkage."""
import math
from dataclasses import replace

import numpy as np
import pytest

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.studies.posture import settled_posture


def _trunk():
    """A box standing for the trunk: X 0..0.2 (back at X 0), Z -0.5..0; markers 1 and 4 on the front."""
    m = box_mesh(2, 2, 10, size=(0.2, 0.2, 0.5), origin=(0.0, -0.1, -0.5))
    x = m.node_x
    back = np.flatnonzero(np.isclose(x[:, 0], 0.0))
    front = np.flatnonzero(np.isclose(x[:, 0], 0.2) & np.isclose(x[:, 1], 0.0))
    m1 = int(front[np.argmin(np.abs(x[front, 2] + 0.1))])
    m4 = int(front[np.argmin(np.abs(x[front, 2] + 0.4))])
    return replace(m, node_sets={**m.node_sets, "back_skin": back.astype(np.int32)},
                   landmarks={"marker_1": m1, "marker_4": m4})


def test_a_rigid_sinking_and_tilt_are_recovered():
    m = _trunk()
    x0 = m.node_x.astype(float)
    a = math.radians(2.0)  # the caudal end goes down (toward -X) about the Y axis through Z = -0.1
    rel = x0 - [0.0, 0.0, -0.1]
    x = x0.copy()
    x[:, 0] = rel[:, 0] * math.cos(a) + rel[:, 2] * math.sin(a) - 0.03
    x[:, 2] = -rel[:, 0] * math.sin(a) + rel[:, 2] * math.cos(a) - 0.1
    p = settled_posture(m, x0, x)
    assert p["sinkage_mm"]["sternum"] == pytest.approx(30.0, abs=1e-9)
    assert p["sinkage_mm"]["umbilicus"] == pytest.approx(30.0 + 300.0 * math.sin(a), abs=1e-9)
    assert p["tilt_deg"] == pytest.approx(math.degrees(math.atan(math.sin(a))), rel=1e-9)
    assert settled_posture(m, x0, None) is None
    assert settled_posture(replace(m, node_sets={}), x0, x) is None
