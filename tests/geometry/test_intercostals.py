"""Intercostal spring layout on the anatomy (rib-to-rib portions)."""
import collections

import numpy as np
import pytest

from taichi_thorax.geometry.anatomy import build_anatomy
from taichi_thorax.geometry.intercostals import COUNTS, largest_remainder, rib_springs


@pytest.fixture(scope="module")
def springs():
    return rib_springs(build_anatomy(True))


def test_largest_remainder_exact():
    for total in (0, 1, 77, 146):
        n = largest_remainder(total, np.array([3.0, 1.0, 2.5, 0.0, 7.0]))
        assert n.sum() == total and n[3] == 0


def test_counts_per_portion_and_side(springs):
    c = collections.Counter((s.set_name, s.side) for s in springs)
    for name in ("eic_lateral", "eic_dorsal", "iic_lateral"):
        assert c[(name, 1)] == c[(name, -1)] == COUNTS[name] // 2


def test_spaces_1_to_9_adjacent_ribs(springs):
    for s in springs:
        assert 1 <= s.space <= 9
        ku, kl = int(s.upper_rib.split("_")[1]), int(s.lower_rib.split("_")[1])
        assert ku == s.space and kl == s.space + 1
        assert s.upper_rib.endswith("left") == (s.side > 0)


def test_fibre_directions(springs):
    for s in springs:
        f = s.lower_x - s.upper_x
        assert f[2] < 0, s
        if s.set_name.startswith("eic"):
            assert f[0] > 0, s  # antero-inferior
        else:
            assert f[0] < 0, s  # postero-inferior


def test_dorsal_eic_denser_than_lateral(springs):
    def spacing(name):
        out = []
        for side in (-1, 1):
            for k in range(1, 10):
                p = np.array([s.upper_x for s in springs if s.set_name == name and s.side == side and s.space == k])
                if len(p) > 1:
                    out.append(np.median(np.linalg.norm(np.diff(p, axis=0), axis=1)))
        return np.median(out)
    assert spacing("eic_dorsal") < 0.8 * spacing("eic_lateral")


def test_attachments_near_their_ribs(springs):
    anat = build_anatomy(True)
    for s in springs[::7]:
        for rib, p in ((s.upper_rib, s.upper_x), (s.lower_rib, s.lower_x)):
            d = np.linalg.norm(anat.ribs[rib].points - p, axis=1).min()
            assert 2.0 < d <= 9.01  # rib edge (6 mm) plus layer (3 mm) offsets
