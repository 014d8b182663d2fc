"""The shipped example part map (examples/part_map.toml): it validates as a PartMap, names what
the breathing study needs, and imports a mesh laid out as its comments describe."""
from __future__ import annotations

import tomllib
from pathlib import Path

import meshio
import numpy as np
import pytest

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.io.meshes import PartMap, import_mesh
from taichi_thorax.studies.breathe import BreatheConfig
from taichi_thorax.studies.markers import MARKERS

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "part_map.toml"
STUDY_PARTS = ("soft_tissue", "mattress")  # what `thorax breathe` checks before it starts
SCALENE_BODIES = ("T1", "rib_1_left", "rib_1_right")
SCALENE_LANDMARKS = ("rib_1_tip_left", "rib_1_tip_right")


@pytest.fixture(scope="module")
def raw() -> dict:
    return tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def pm(raw) -> PartMap:
    return PartMap.model_validate(raw)


def test_example_is_a_valid_part_map(pm):
    assert pm.mesh.units == "mm" and pm.mesh.tag_field == "part"
    assert pm.mesh.snap_tolerance is not None


def test_example_names_what_the_breathing_study_needs(pm):
    cfg = BreatheConfig()
    known = set(cfg.materials.model_dump())  # a part with tets needs a material of its name
    assert set(STUDY_PARTS) <= set(pm.parts)
    assert set(pm.parts) <= known, f"parts without a material: {sorted(set(pm.parts) - known)}"
    assert {f"marker_{m}" for m in MARKERS} <= set(pm.landmarks)
    assert set(cfg.boundary.anchored_bodies) <= set(pm.bodies)  # T1 and L5 are tied after settling
    assert set(SCALENE_BODIES) <= set(pm.bodies) and set(SCALENE_LANDMARKS) <= set(pm.landmarks)
    for name, spring in pm.springs.items():  # every set has the study's alpha for its spaces
        assert spring.space_field or spring.space
        assert 0.0 <= cfg.muscles.alpha_of(name, 3) <= 10.0
    for name, joint in pm.joints.items():
        assert joint.body_a in pm.bodies and (joint.body_b is None or joint.body_b in pm.bodies), name
    for name, body in pm.bodies.items():
        assert body.node_set in pm.node_sets, name
        assert body.mass is not None and body.inertia is not None, name  # node bodies need both
    normals = pm.meta["marker_normals"]
    assert set(normals) == {f"marker_{m}" for m in MARKERS}


def _points(pm: PartMap) -> np.ndarray:
    """(k, 3) [mm] every coordinate of the map that is snapped to a node."""
    return np.array(list(pm.landmarks.values()) + [j.origin for j in pm.joints.values()], float)


def _write_mesh(pm: PartMap, path: Path) -> Path:
    """A tet box in mm spanning the map's points, laid out as the example's comments say: cell data
    'part' (tets 1-6, lines 11-14), 'space' on the lines, point-data masks for the node sets."""
    tags = {name: int(ref) for name, ref in pm.parts.items()}
    spring_tags = {name: int(s.tag) for name, s in pm.springs.items()}
    p = _points(pm)
    lo, hi = p.min(axis=0) - 12.0, p.max(axis=0) + 12.0
    h = 11.0  # [mm] half a cell's diagonal (9.5 mm) stays inside the example's snap tolerance
    n = np.maximum(np.ceil((hi - lo) / h).astype(int), 2)
    b = box_mesh(*n, size=tuple(n * h), origin=tuple(lo))
    x, tets = b.node_x, b.tet_nodes
    # parts in slabs along Z (the mattress the lowest X layer): every part gets tets
    c = x[tets].mean(axis=1)
    names = list(tags)
    slab = np.minimum(((c[:, 2] - lo[2]) / (n[2] * h) * (len(names) - 1)).astype(int), len(names) - 2)
    body_parts = [nm for nm in names if nm != "mattress"]
    tet_tag = np.array([tags[body_parts[k]] for k in slab], np.int32)
    tet_tag[c[:, 0] < lo[0] + h] = tags["mattress"]
    # one line per set per space, along Z on the +X face
    xmax = b.node_sets["xmax"]
    lines, line_tag, line_space = [], [], []
    for k, (name, tag) in enumerate(spring_tags.items()):
        for space in range(1, 10):
            a = xmax[(k * 9 + space) * 3 % len(xmax)]
            lines.append([a, a + 1])  # z is the fastest index: a + 1 is the next node up
            line_tag.append(tag)
            line_space.append(space)
    lines = np.array(lines, np.int64)
    # point-data masks: the nodes nearest each body's centre of mass, the skin on the -X face
    masks = {name: np.zeros(len(x), np.int32) for name in pm.node_sets}
    masks["skin"][b.node_sets["xmin"]] = 1
    masks["mattress_bottom"][b.node_sets["xmin"]] = 1
    taken = np.zeros(len(x), bool)  # a node belongs to one bone at most
    for name, body in pm.bodies.items():
        d = np.linalg.norm(x - np.asarray(body.com), axis=1)
        d[taken] = np.inf
        near = np.argsort(d)[:3]
        masks[body.node_set][near] = 1
        taken[near] = True
    mesh = meshio.Mesh(x, [("tetra", tets), ("line", lines)],
                       cell_data={"part": [tet_tag, np.array(line_tag, np.int32)],
                                  "space": [np.zeros(len(tets), np.int32), np.array(line_space, np.int32)]},
                       point_data=masks)
    meshio.write(path, mesh)
    return path


def test_example_imports_a_mesh_laid_out_as_described(pm, tmp_path):
    m = import_mesh(_write_mesh(pm, tmp_path / "my_thorax.vtu"), EXAMPLE)
    assert m.part_names == tuple(pm.parts)
    assert all(np.any(m.tet_part == m.part_id(p)) for p in STUDY_PARTS)
    # lengths in mm became metres; every landmark and joint origin snapped within the tolerance
    assert m.node_x[:, 2].min() < -0.39
    snaps = m.meta["import"]["snap_distance_m"]
    assert max(snaps.values()) <= pm.mesh.snap_tolerance * 1e-3
    assert {f"marker_{k}" for k in MARKERS} <= set(m.landmarks)
    assert np.allclose(m.node_x[m.landmarks["marker_4"]], np.array(pm.landmarks["marker_4"]) * 1e-3, atol=0.01)
    for name, body in pm.bodies.items():
        assert m.bodies[name].body_mass == pytest.approx(body.mass)
        assert np.allclose(m.bodies[name].body_com, np.array(body.com) * 1e-3)
    assert {j.name: j.kind for j in m.joints} == {k: j.kind for k, j in pm.joints.items()}
    assert m.spring_set_names == tuple(pm.springs)
    assert sorted(set(m.spring_space.tolist())) == list(range(1, 10))
    assert m.meta["ground_x_m"] == pm.meta["ground_x_m"]
    assert m.meta["marker_normals"]["marker_5"] == [0.0, 1.0, 0.0]


@pytest.mark.parametrize("spec, command", [("screening.toml", "sensitivity"), ("sweep_activation.toml", "sweep"),
                                           ("calibrate_volume.toml", "calibrate")])
def test_shipped_study_specs_load(spec, command):
    """Every key of the shipped parameter-study specs is a key of the study's config, at both
    bounds of each range (params.spec.load_study checks them all)."""
    from taichi_thorax.params.spec import load_study

    study = load_study(EXAMPLE.parents[1] / "runs" / spec, command)
    assert study.base.mesh == "coarse"


def test_api_example_runs(synthetic_study_mesh, tmp_path, capsys):
    """examples/api.py runs a study from Python (here on the small synthetic thorax, with a very
    short protocol) and prints each marker."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("api_example", EXAMPLE.parent / "api.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    # the synthetic ribs float free of tissue, so the muscles are weak (as tests/studies do)
    alpha = {k: [0.01] * 9 for k in ("eic_lateral", "eic_dorsal", "iic_parasternal", "iic_lateral")}
    s = mod.main(str(synthetic_study_mesh), str(tmp_path / "run"), settle_ms=30.0, breathe_ms=30.0,
                 **{"muscles.alpha": alpha})
    assert set(s["markers"]) == set(MARKERS)
    assert (tmp_path / "run" / "summary.json").is_file()
    out = capsys.readouterr().out
    assert "marker 8: normal" in out and "steps in" in out
