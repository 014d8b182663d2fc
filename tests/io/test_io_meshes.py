"""save_mesh/load_mesh round trip, manifest checksums and resolve_mesh."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.geometry.mesh import MeshError, TetMesh
from taichi_thorax.io.meshes import (MeshNotFoundError, load_mesh, read_manifest, resolve_mesh, save_mesh,
                                     sidecar_path, write_manifest)

_spec = importlib.util.spec_from_file_location("_io_synth", Path(__file__).with_name("test_io_synthetic.py"))
_syn = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_syn)
synthetic_thorax = _syn.synthetic_thorax


def _eq(a, b, where="meta"):
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        assert np.array_equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), where
        for k in a:
            _eq(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (u, v) in enumerate(zip(a, b)):
            _eq(u, v, f"{where}[{i}]")
    else:
        assert a == b and type(a) is type(b), where


def assert_same_mesh(a: TetMesh, b: TetMesh):
    for name in ("node_x", "tet_nodes", "tet_part", "spring_nodes", "spring_set", "spring_space", "spring_side"):
        _eq(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), name)
    assert b.node_x.dtype == np.float64 and b.tet_nodes.dtype == np.int32
    assert a.part_names == b.part_names and a.spring_set_names == b.spring_set_names
    _eq({k: np.asarray(v, np.int32) for k, v in a.node_sets.items()}, b.node_sets, "node_sets")
    assert list(a.bodies) == list(b.bodies)
    for k in a.bodies:
        p, q = a.bodies[k], b.bodies[k]
        assert p.name == q.name and p.body_mass == q.body_mass
        _eq(np.asarray(p.body_nodes, np.int32), q.body_nodes, f"bodies.{k}.nodes")
        _eq(np.asarray(p.body_com, np.float64), q.body_com, f"bodies.{k}.com")
        _eq(np.asarray(p.body_inertia, np.float64), q.body_inertia, f"bodies.{k}.inertia")
    assert len(a.joints) == len(b.joints)
    for j, k in zip(a.joints, b.joints):
        assert (j.name, j.body_a, j.body_b, j.kind) == (k.name, k.body_a, k.body_b, k.kind)
        _eq(np.asarray(j.joint_origin, np.float64), k.joint_origin, "joint_origin")
        _eq(np.asarray(j.joint_axes, np.float64), k.joint_axes, "joint_axes")
    assert a.landmarks == b.landmarks
    _eq(a.meta, b.meta)


def test_round_trip_keeps_everything(tmp_path):
    m = synthetic_thorax()
    # awkward values: a float that is not exact in decimal, an unsorted node set
    x = m.node_x.copy()
    x[0] += 1e-13 / 3
    sets = dict(m.node_sets, unsorted=np.array([5, 2, 9, 2], np.int32))
    m = TetMesh(**{**m.__dict__, "node_x": x, "node_sets": sets,
                   "meta": dict(m.meta, f32=np.arange(3, dtype=np.float32) / 7, inf=float("inf"))})
    p = save_mesh(m, tmp_path / "syn.vtu")
    assert p.is_file() and sidecar_path(p).is_file() and sidecar_path(p).name == "syn.json"
    r = load_mesh(p)
    assert_same_mesh(m, r)


def test_vtu_holds_cell_tags(tmp_path):
    import meshio

    m = synthetic_thorax()
    p = save_mesh(m, tmp_path / "syn.vtu")
    vm = meshio.read(p)
    types = [c.type for c in vm.cells]
    assert types == ["tetra", "line"]
    assert np.array_equal(vm.cell_data["part"][0], m.tet_part)
    assert np.array_equal(vm.cell_data["spring_set"][1], m.spring_set)
    assert (vm.cell_data["part"][1] == -1).all()
    assert b"vtkZLibDataCompressor" in p.read_bytes()[:400]


def test_manifest_and_checksums(tmp_path):
    m = synthetic_thorax()
    p = save_mesh(m, tmp_path / "coarse.vtu")
    q = save_mesh(box_mesh(1, 1, 1), tmp_path / "box.vtu")
    man_path = write_manifest([p, q])
    man = read_manifest(tmp_path)
    assert man_path.name == "manifest.json"
    e = man["files"]["coarse.vtu"]
    assert e["counts"]["n_tets"] == m.n_tets and e["counts"]["springs"]["eic_lateral"] == len(m.springs_of("eic_lateral"))
    assert e["parameters"]["resolution"] == "synthetic" and e["parameters"]["rib_z_m"]["array"] == [12]
    assert len(e["sha256"]) == 64
    load_mesh(p)  # verifies
    # an edited VTU no longer matches its sidecar or the manifest
    data = bytearray(p.read_bytes())
    data[-30] ^= 1
    p.write_bytes(bytes(data))
    with pytest.raises(MeshError, match="coarse.vtu"):
        load_mesh(p)
    # the sidecar matches (re-saved) but the manifest is stale
    save_mesh(box_mesh(2, 1, 1), tmp_path / "coarse.vtu")
    with pytest.raises(MeshError, match="manifest"):
        load_mesh(p)
    write_manifest([p])  # updates the entry, keeps box.vtu
    assert set(read_manifest(tmp_path)["files"]) == {"coarse.vtu", "box.vtu"}
    assert load_mesh(p).n_tets == 12


def test_missing_sidecar_and_bad_names(tmp_path):
    p = save_mesh(box_mesh(1, 1, 1), tmp_path / "b.vtu")
    sidecar_path(p).unlink()
    with pytest.raises(MeshError, match="thorax import"):
        load_mesh(p)
    with pytest.raises(MeshError, match=".vtu"):
        save_mesh(box_mesh(1, 1, 1), tmp_path / "b.msh")
    with pytest.raises(MeshError, match="reserved"):
        save_mesh(box_mesh(1, 1, 1), tmp_path / "manifest.vtu")


def test_resolve_mesh(tmp_path, monkeypatch):
    monkeypatch.setenv("THORAX_MESH_DIR", str(tmp_path))
    with pytest.raises(MeshNotFoundError) as e:
        resolve_mesh("fine")
    msg = str(e.value)
    assert "fine.vtu" in msg and "thorax mesh --mesh fine" in msg and str(tmp_path) in msg
    with pytest.raises(MeshNotFoundError, match="--no-flare"):
        resolve_mesh("coarse_noflare")
    p = save_mesh(box_mesh(1, 1, 1), tmp_path / "coarse.vtu")
    assert resolve_mesh("coarse") == p
    assert resolve_mesh(str(p)) == p.resolve()
    with pytest.raises(MeshNotFoundError, match="does not exist"):
        resolve_mesh(tmp_path / "nope.vtu")
    monkeypatch.delenv("THORAX_MESH_DIR")
    from taichi_thorax.io.meshes import mesh_dir

    assert mesh_dir() == Path(__file__).resolve().parents[2] / "meshes"
