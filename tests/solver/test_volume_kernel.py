"""The device volume sums of a breathing sample (solver/kernels/volumes.py) against their numpy
twins: the share of a tet below a plane (studies.compartments.fraction_below) point by point,
including ties and vertices on the plane, and the groups' volumes and clipped volumes of a
deformed mesh against ChestWall.volumes' arithmetic (geometry.mesh.tet_signed_volumes and
compartments.volume_below), whatever the chunking."""
import numpy as np
import pytest
import taichi as ti

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.geometry.mesh import tet_signed_volumes
from taichi_thorax.model.build import build_model
from taichi_thorax.model.materials import NeoHookean
from taichi_thorax.solver.explicit import Solver
from taichi_thorax.solver.kernels import volumes as kv
from taichi_thorax.studies.compartments import fraction_below, volume_below


def _fraction_on_device(h: np.ndarray, z: float) -> np.ndarray:
    n = len(h)
    hf = ti.Vector.field(4, ti.f64, shape=n)
    out = ti.field(ti.f64, shape=n)
    hf.from_numpy(h)

    @ti.kernel
    def run(z: ti.f64):
        for i in range(n):
            v = hf[i]
            out[i] = kv.fraction_below(v[0], v[1], v[2], v[3], z)

    run(z)
    return out.to_numpy()


def test_fraction_below_equals_its_numpy_twin():
    rng = np.random.default_rng(3)
    h = rng.uniform(-1.0, 1.0, (4000, 4))
    h[:500] = np.round(h[:500], 1)          # ties, and vertices exactly on the planes below
    h[500:600, 1] = h[500:600, 0]
    for z in (-1.5, -0.3, 0.0, 0.2, 0.5, 1.5):
        np.testing.assert_allclose(_fraction_on_device(h, z), fraction_below(h, z), rtol=1e-12, atol=1e-14)
    # the closed forms: a unit-height corner tet cut at half height keeps 1/8 below (1 vertex
    # below), 7/8 (3 below); the share is 0 and 1 past either end
    corner = np.array([[0.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    got = _fraction_on_device(corner, 0.5)
    assert got[0] == pytest.approx(1 / 8) and got[1] == pytest.approx(7 / 8) and got[2] == 1.0


@pytest.mark.parametrize("chunk", [2048, 7])
def test_group_sums_equal_the_numpy_volumes_of_a_deformed_mesh(monkeypatch, chunk):
    monkeypatch.setattr(kv.TetVolumes, "CHUNK", chunk)
    m = box_mesh(4, 3, 5, (0.1, 0.08, 0.2))
    s = Solver(build_model(m, {"box": NeoHookean(E_pa=1e4, nu=0.3, rho_kg_m3=1000.0)}))
    rng = np.random.default_rng(5)
    x = m.node_x + rng.normal(0.0, 2e-3, m.node_x.shape)  # a rough deformation, no tet inverted
    x[:, 2] *= 1.1
    s.set_positions(x)
    x = s.positions()
    half = m.tet_nodes[: m.n_tets // 2]
    probe = kv.TetVolumes(s.mf, s.state, {"all": m.tet_nodes, "half": half})
    za, zb = 0.13, 0.071
    got = probe.sums(za, zb)
    vol = tet_signed_volumes(x, m.tet_nodes)
    assert vol.min() > 0
    for name, tets in (("all", m.tet_nodes), ("half", half)):
        v = tet_signed_volumes(x, tets)
        h = x[tets][:, :, 2]
        want = [v.sum(), volume_below(v, h, za), volume_below(v, h, zb)]
        np.testing.assert_allclose(got[name], want, rtol=1e-12)
    assert 0.0 < got["all"][2] < got["all"][1] < got["all"][0]
    # no plane: nothing below
    assert np.all(probe.sums()["all"][1:] == 0.0)


def test_bad_node_ids_are_refused():
    m = box_mesh(1, 1, 1, (1.0, 1.0, 1.0))
    s = Solver(build_model(m, {"box": NeoHookean(E_pa=1e4, nu=0.3, rho_kg_m3=1000.0)}))
    with pytest.raises(ValueError, match="outside the mesh"):
        kv.TetVolumes(s.mf, s.state, {"g": np.array([[0, 1, 2, 99]])})
