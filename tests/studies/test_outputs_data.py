"""Results as data: histories.csv of the breathing study (its columns, its end-inspiration row
against summary.json, a resumed run's file against an uninterrupted run's) and the VTK files a
ParaView user opens (the part names as field data, read back by meshio and by VTK's own XML
reader; the end-inspiration frame at the summary's time). The rib experiment's files are tested
in test_ribs.py, on its own mesh.

The synthetic thorax (tests/io/test_io_synthetic.py) does not breathe: its ribs float free of
tissue and it sinks into the foam the whole run, so its largest lung volume is the settled state
itself, where every amplitude is 0 and a comparison with the summary proves nothing. With gravity
turned to +X the body rises off the foam once settled, and end-inspiration is a later sample
with amplitudes that are not 0.
"""
import importlib
import csv
import json
import math
import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from taichi_thorax.config import parse_config
from taichi_thorax.io.meshes import load_mesh
from taichi_thorax.io.runs import RunFolder
from taichi_thorax.studies.breathe import BreatheConfig, Interrupted, run_breathe
from taichi_thorax.studies.markers import MARKERS, TANGENT, marker_nodes, marker_normals

ALPHA = {k: [0.01] * 9 for k in ("eic_lateral", "eic_dorsal", "iic_parasternal", "iic_lateral")}
# checkpoints every 4 ms lie on the 2 ms sample grid: a run stopped at one resumes with a sample
# taken before its first step (where the muscle and contact forces of the last step are not in
# the solver's state); about 170 steps, energy checks at steps 0 and 100
PROTOCOL = {"settle_ms": 10.0, "breathe_ms": 20.0, "checkpoint_every_ms": 4.0, "vtk_frames_settle": 1,
            "vtk_frames_breathe": 2}
UNITS = ("_s", "_mm", "_ml", "_J", "_N", "_m2")


def _cfg(mesh):
    return parse_config(BreatheConfig, {"mesh": str(mesh), "protocol": PROTOCOL, "muscles": {"alpha": ALPHA},
                                        "solver": {"gravity_m_s2": [9.81, 0.0, 0.0]}})


def _history(path) -> tuple[list[str], list[dict]]:
    with open(path, newline="") as f:
        r = csv.DictReader(f)
        return list(r.fieldnames), list(r)


def _value(row: dict, col: str) -> float:
    return float(row[col]) if row[col] != "" else math.nan


def _pvd(path) -> list[tuple[float, str]]:
    return [(float(d.get("timestep")), d.get("file")) for d in ET.parse(path).getroot().iter("DataSet")]


def _vtk_read(path):
    """(field data {name: list of values}, cell data {name: array}, point data {name: array},
    cell types (n_cells,)) of a .vtu, read by VTK's own XML reader."""
    vtk = importlib.import_module("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(str(path))
    r.Update()
    g = r.GetOutput()
    fd = g.GetFieldData()
    field = {}
    for i in range(fd.GetNumberOfArrays()):
        a = fd.GetAbstractArray(i)
        field[a.GetName()] = [a.GetVariantValue(k).ToDouble() for k in range(a.GetNumberOfTuples())]
    cd, pd = g.GetCellData(), g.GetPointData()
    cells = {cd.GetArrayName(i): vtk_to_numpy(cd.GetArray(i)) for i in range(cd.GetNumberOfArrays())}
    points = {pd.GetArrayName(i): vtk_to_numpy(pd.GetArray(i)) for i in range(pd.GetNumberOfArrays())}
    types = np.array([g.GetCellType(i) for i in range(g.GetNumberOfCells())])
    return field, cells, points, types


@pytest.fixture(scope="module")
def ref(synthetic_study_mesh, tmp_path_factory):
    """An uninterrupted run with every output: (summary, run folder)."""
    out = tmp_path_factory.mktemp("ref") / "run"
    return run_breathe(_cfg(synthetic_study_mesh), out), out


def test_histories_columns_and_the_end_inspiration_row_match_the_summary(ref, synthetic_study_mesh):
    s, out = ref
    cols, rows = _history(out / "histories.csv")
    marker_cols = [f"marker_{m}_{c}" for m in MARKERS
                   for c in ("dx_mm", "dy_mm", "dz_mm", "normal_mm", "tangential_mm")]
    mesh = load_mesh(synthetic_study_mesh)
    assert cols[:2 + len(marker_cols)] == ["time_s", "stage", *marker_cols]
    for c in ("lung_volume_ml", "viscera_volume_ml", "energy_time_s", "energy_kinetic_J", "energy_strain_J",
              "energy_contact_J", "dissipated_damping_J", "energy_total_J", "energy_balance_error",
              "contact_normal_force_N", "contact_area_m2", *(f"muscle_{n}_force_N" for n in mesh.spring_set_names)):
        assert c in cols, c
    assert all(c.endswith(UNITS) for c in cols[2:] if c != "energy_balance_error"), cols
    # one row per sample, at the samples' times (the checkpoint at the end holds them all)
    with np.load(out / "checkpoint.npz") as z:
        t_ck = z["history_t"]
    t = np.array([float(r["time_s"]) for r in rows])
    assert np.array_equal(t, t_ck)
    t_settle = PROTOCOL["settle_ms"] * 1e-3
    assert [r["stage"] for r in rows] == ["breathe" if x >= t_settle - 1e-12 else "settle" for x in t]
    # end-inspiration: the breath's largest lung volume, a sample after the settled state
    t_ei = s["end_inspiration_ms"] * 1e-3
    k = int(np.flatnonzero(np.abs(t - t_ei) < 1e-12)[0])
    lung = np.array([_value(r, "lung_volume_ml") for r in rows])
    breath = t >= t_settle - 1e-12
    assert np.all(np.isnan(lung[~breath])) and np.all(np.isfinite(lung[breath]))
    assert k == np.flatnonzero(breath)[np.argmax(lung[breath])] and t[k] > t_settle
    assert max(abs(s["markers"][m]["normal_mm"]) for m in MARKERS) > 0.05  # not the trivial 0 == 0
    # the end-inspiration row holds the summary's 16 amplitudes (both from the same samples; the
    # file keeps 8 significant digits: 1e-6 mm)
    for m in MARKERS:
        for c in ("normal_mm", "tangential_mm"):
            assert _value(rows[k], f"marker_{m}_{c}") == pytest.approx(s["markers"][m][c], abs=1e-6), (m, c)
    # the normal and tangential columns are the x, y, z columns' motion since the settled state
    normals = marker_normals(mesh)
    k0 = int(np.flatnonzero(breath)[0])
    for m in MARKERS:
        d = np.array([_value(rows[k], f"marker_{m}_d{a}_mm") - _value(rows[k0], f"marker_{m}_d{a}_mm") for a in "xyz"])
        assert d @ normals[m] == pytest.approx(s["markers"][m]["normal_mm"], abs=1e-5)
        assert d @ TANGENT == pytest.approx(s["markers"][m]["tangential_mm"], abs=1e-5)
    # the last row's energies are the summary's (the report of the last energy check)
    last = rows[-1]
    assert _value(last, "energy_total_J") == pytest.approx(s["energy"]["total_J"], rel=1e-7)
    assert _value(last, "energy_balance_error") == pytest.approx(s["energy"]["balance_error"], rel=1e-7, abs=1e-12)
    assert _value(last, "energy_time_s") == pytest.approx(s["energy"]["time_s"], rel=1e-7)
    assert _value(rows[0], "energy_total_J") != _value(rows[0], "energy_total_J")  # no check before step 0
    # the muscles pull and the body meets the foam in the breath
    assert max(_value(r, "muscle_eic_lateral_force_N") for r in rows) > 0.1
    contact = np.array([_value(r, "contact_normal_force_N") for r in rows])
    assert np.all(contact >= 0) and contact.max() > 0.1


def test_the_volumes_and_the_spine_frame_in_the_summary_are_the_recorded_samples(ref, synthetic_study_mesh):
    """summary.json's volumes_ml and markers_spine come from the samples of histories.csv (and
    of the final checkpoint, which holds them at full precision): the settled state (the first
    breathing sample) and end-inspiration; the compartments sum to the trunk's volume; a run from
    a config file records no preset, and no control run lies beside it."""
    from taichi_thorax.studies.markers import lung_volume

    s, out = ref
    cols, rows = _history(out / "histories.csv")
    n_marker = 2 + 5 * len(MARKERS)
    assert cols[n_marker:n_marker + 6] == ["rcp_volume_ml", "rca_volume_ml", "abdomen_volume_ml",
                                           "T8_dx_mm", "T8_dy_mm", "T8_dz_mm"]
    with np.load(out / "checkpoint.npz") as z:
        t, cw, spine, lung, snap = (z["history_t"], z["history_chest_wall"], z["history_spine"], z["history_v"],
                                    z["snap_settled"])
    t_settle = PROTOCOL["settle_ms"] * 1e-3
    breath = t >= t_settle - 1e-12
    k0, k = int(np.flatnonzero(breath)[0]), int(np.flatnonzero(np.abs(t - s["end_inspiration_ms"] * 1e-3) < 1e-12)[0])
    assert np.all(np.isnan(cw[~breath])) and np.all(np.isfinite(cw[breath])) and np.all(np.isfinite(spine))
    v = s["volumes_ml"]
    for j, c in enumerate(("rcp", "rca", "abdomen")):
        assert v[c] == pytest.approx((cw[k, j] - cw[k0, j]) * 1e6, abs=1e-6), c
        # the file keeps 8 significant digits of each volume (about 25 L here: 1e-3 mL)
        assert _value(rows[k], f"{c}_volume_ml") - _value(rows[k0], f"{c}_volume_ml") == pytest.approx(v[c], abs=2e-3)
    assert v["lung"] == pytest.approx((lung[k] - lung[k0]) * 1e6, abs=1e-9) == s["lung_volume_rise_ml"]
    assert v["chest_wall"] == pytest.approx(v["rcp"] + v["rca"] + v["abdomen"], abs=1e-9)
    assert abs(v["rcp"]) + abs(v["rca"]) + abs(v["abdomen"]) > 1e-4  # the planes moved through the tissue
    assert v["rib_cage_share"] is None if abs(v["chest_wall"]) < 1.0 else \
        v["rib_cage_share"] == pytest.approx((v["rcp"] + v["rca"]) / v["chest_wall"])
    # the first breathing sample is the settled state: its three compartments are the whole trunk
    mesh = load_mesh(synthetic_study_mesh)
    trunk = mesh.tet_nodes[mesh.tet_part != mesh.part_id("mattress")]
    assert cw[k0].sum() == pytest.approx(lung_volume(snap, trunk), rel=1e-12)
    # relative to the spine: the markers' motion less T8's, on each marker's normal and the tangent
    d_t8 = (spine[k] - spine[k0]) * 1e3
    assert np.linalg.norm(d_t8) > 0.01  # the whole body moves, T8 with it
    normals = marker_normals(mesh)
    for m in MARKERS:
        lab, rel = s["markers"][m], s["markers_spine"][m]
        assert rel["normal_mm"] == pytest.approx(lab["normal_mm"] - d_t8 @ normals[m], abs=1e-9), m
        assert rel["tangential_mm"] == pytest.approx(lab["tangential_mm"] - d_t8 @ TANGENT, abs=1e-9), m
    d_csv = np.array([_value(rows[k], f"T8_d{a}_mm") - _value(rows[k0], f"T8_d{a}_mm") for a in "xyz"])
    assert d_csv == pytest.approx(d_t8, abs=1e-5)
    assert s["preset"] is None and s["control"] is None
    assert json.loads((out / "summary.json").read_text())["volumes_ml"] == v


def test_a_resumed_run_writes_the_histories_of_an_uninterrupted_one(ref, synthetic_study_mesh, tmp_path,
                                                                    monkeypatch):
    """Stopped twice: by Ctrl-C right after the checkpoint at 16 ms (a sample time: the resumed
    run's first sample comes before its first step), then at a step between two energy checks
    (the resumed run has no energy report of its own until the next check, which never comes);
    resumed each time, it writes the same histories.csv as the uninterrupted run, to 0.1 % of
    each column's largest value (parallel sums differ in their last float32 bits between runs)."""
    s_ref, ref_out = ref
    cfg, out = _cfg(synthetic_study_mesh), tmp_path / "run"
    save = RunFolder.save_checkpoint
    stopped = []

    def save_then_stop(self, arrays, info):
        save(self, arrays, info)
        if not stopped and info["time_s"] >= 0.016 - 1e-9:
            stopped.append(info["step"])
            raise KeyboardInterrupt

    monkeypatch.setattr(RunFolder, "save_checkpoint", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        run_breathe(cfg, out)
    with pytest.raises(Interrupted):
        run_breathe(cfg, out, resume=True, stop_at_step=stopped[0] + 37)
    s = run_breathe(cfg, out, resume=True)
    assert s["timing"]["segments"] == 3 and s["timing"]["steps"] == s_ref["timing"]["steps"]
    assert stopped[0] + 37 > 100  # the second stop is after the last energy check
    cols_ref, rows_ref = _history(ref_out / "histories.csv")
    cols, rows = _history(out / "histories.csv")
    assert cols == cols_ref and len(rows) == len(rows_ref)
    assert [r["stage"] for r in rows] == [r["stage"] for r in rows_ref]
    for c in cols[2:]:
        a = np.array([_value(r, c) for r in rows])
        b = np.array([_value(r, c) for r in rows_ref])
        assert np.array_equal(np.isnan(a), np.isnan(b)), c
        ok = ~np.isnan(b)
        scale = np.abs(b[ok]).max() if ok.any() else 0.0
        assert np.allclose(a[ok], b[ok], rtol=0, atol=1e-3 * scale + 1e-12), c
    t, t_ref = (np.array([float(r["time_s"]) for r in x]) for x in (rows, rows_ref))
    assert np.allclose(t, t_ref, rtol=0, atol=1e-12)
    # and the same volume changes and markers relative to the spine (to the same float32 noise)
    for key in ("volumes_ml", "markers_spine"):
        flat = {k: v for k, v in s[key].items()} if key == "volumes_ml" else \
            {(m, c): s[key][m][c] for m in MARKERS for c in ("normal_mm", "tangential_mm")}
        flat_ref = {k: v for k, v in s_ref[key].items()} if key == "volumes_ml" else \
            {(m, c): s_ref[key][m][c] for m in MARKERS for c in ("normal_mm", "tangential_mm")}
        assert flat.keys() == flat_ref.keys()
        for name, val in flat.items():
            if flat_ref[name] is None:
                assert val is None, (key, name)
            else:
                assert val == pytest.approx(flat_ref[name], abs=1e-3 * max(abs(x) for x in flat_ref.values() if x)), \
                    (key, name)


def test_a_checkpoint_written_without_the_log_still_resumes(ref, synthetic_study_mesh, tmp_path):
    """A checkpoint of the same format without the log's arrays and records (as written before
    histories.csv existed) is resumed: the earlier samples' rows keep their markers and stages,
    and the values only the log held are empty."""
    import shutil

    from taichi_thorax.io.checkpoint import write_checkpoint

    s, out = ref
    old = tmp_path / "old"
    shutil.copytree(out, old)
    with np.load(old / "checkpoint.npz") as z:
        arrays = {k: z[k] for k in z.files}
    info = json.loads(str(arrays.pop("info")))
    for k in ("history_stage", "history_values", "history_chest_wall", "history_spine"):
        del arrays[k]
    head = {k: v for k, v in info.items()
            if k not in ("format_version", "config_hash", "history_energy", "history_forces", "final_sampled")}
    write_checkpoint(old / "checkpoint.npz", arrays, head, info["config_hash"])
    # at the run's end; a checkpoint that does not say the end was sampled samples it once more
    run_breathe(_cfg(synthetic_study_mesh), old, resume=True)
    cols, rows = _history(old / "histories.csv")
    _, rows_ref = _history(out / "histories.csv")
    assert len(rows) == len(rows_ref) + 1
    for r, r_ref in zip(rows, rows_ref):
        assert r["stage"] == r_ref["stage"] and r["marker_3_normal_mm"] == r_ref["marker_3_normal_mm"]
        assert r["energy_total_J"] == r["muscle_eic_lateral_force_N"] == r["viscera_volume_ml"] == ""
        assert r["rcp_volume_ml"] == r["abdomen_volume_ml"] == r["T8_dz_mm"] == ""
    assert rows[-1]["muscle_eic_lateral_force_N"] != "" and rows[-1]["rca_volume_ml"] != "" != rows[-1]["T8_dx_mm"]
    # the summary has no compartments or spine at the settled state to measure from
    again = json.loads((old / "summary.json").read_text())
    assert again["volumes_ml"]["rcp"] is None and again["volumes_ml"]["lung"] is not None
    assert again["markers_spine"] is None and again["markers"] == s["markers"]


def _frames(out):
    """Every .vtu of the run: the series' frames and the end-inspiration frame, with their times."""
    vtk_dir = out / "vtk"
    return [(t, vtk_dir / f) for name in ("thorax.pvd", "end_inspiration.pvd") for t, f in _pvd(vtk_dir / name)]


def test_meshio_reads_the_part_names_and_times_of_every_frame(ref, synthetic_study_mesh):
    s, out = ref
    names = load_mesh(synthetic_study_mesh).part_names
    frames = _frames(out)
    assert len(frames) == 1 + 1 + 2 + 1  # t = 0, settling, breath, end-inspiration
    for t, f in frames:
        m = meshio.read(f)
        assert {k: int(v[0]) for k, v in m.field_data.items() if k.startswith("part_id:")} == \
            {f"part_id:{p}": i for i, p in enumerate(names)}
        assert float(m.field_data["TimeValue"][0]) == t
        part = np.concatenate(m.cell_data["part_id"])
        assert set(np.unique(part)) <= set(range(len(names))) | {-1}


def test_vtk_reads_the_part_names_of_every_frame(ref, synthetic_study_mesh):
    """VTK's own XML reader (the one ParaView uses) sees the part names and each cell's part."""
    s, out = ref
    mesh = load_mesh(synthetic_study_mesh)
    for t, f in _frames(out):
        field, cells, points, types = _vtk_read(f)
        assert {k: v for k, v in field.items() if k.startswith("part_id:")} == \
            {f"part_id:{p}": [float(i)] for i, p in enumerate(mesh.part_names)}
        assert field["TimeValue"] == [t]
        tets, lines = types == 10, types == 3  # VTK_TETRA, VTK_LINE
        assert lines.sum() == s["mesh"]["n_springs"] and tets.sum() + lines.sum() == len(types)
        part = cells["part_id"]
        assert np.all(part[lines] == -1) and set(np.unique(part[tets])) <= set(range(len(mesh.part_names)))
        # every part that has tets is in the frame
        assert set(np.unique(part[tets])) == set(np.unique(mesh.tet_part))
        assert "displacement_m" in points


def test_the_end_inspiration_frame_is_the_state_at_the_summary_time(ref, synthetic_study_mesh):
    s, out = ref
    rows = _pvd(out / "vtk" / "end_inspiration.pvd")
    assert len(rows) == 1 and rows[0][0] == pytest.approx(s["end_inspiration_ms"] * 1e-3, abs=1e-12)
    m = meshio.read(out / "vtk" / rows[0][1])
    assert float(m.field_data["TimeValue"][0]) == rows[0][0]
    # its breath displacement at the markers gives the summary's amplitudes
    mesh = load_mesh(synthetic_study_mesh)
    ids, normals = marker_nodes(mesh), marker_normals(mesh)
    d = m.point_data["breath_displacement_m"]
    for mk in MARKERS:
        assert d[ids[mk]] @ normals[mk] * 1e3 == pytest.approx(s["markers"][mk]["normal_mm"], abs=1e-6)
        assert d[ids[mk]] @ TANGENT * 1e3 == pytest.approx(s["markers"][mk]["tangential_mm"], abs=1e-6)
    # the points are the deformed coordinates: reference plus displacement
    assert np.allclose(m.points, mesh.node_x + m.point_data["displacement_m"], rtol=0, atol=1e-6)


@pytest.mark.parametrize("study", ["breathe", "ribs"])
def test_overwrite_deletes_histories_and_vtk(tmp_path, study):
    from taichi_thorax.studies import breathe, ribs

    outputs = {"breathe": breathe.OUTPUTS, "ribs": ribs.OUTPUTS}[study]
    with RunFolder(tmp_path).open({"earlier": True}) as run:
        run.set_status("finished")
    (tmp_path / "histories.csv").write_text("time_s,stage\n")
    (tmp_path / "vtk").mkdir()
    (tmp_path / "vtk" / "x.pvd").write_text("")
    with RunFolder(tmp_path).open({"later": True}, overwrite=True, outputs=outputs):
        pass
    assert not (tmp_path / "histories.csv").exists() and not (tmp_path / "vtk").exists()
    assert json.loads((tmp_path / "config.json").read_text()) == {"later": True}


def test_a_finished_run_resumed_again_keeps_its_summary(ref, synthetic_study_mesh, tmp_path):
    """`--resume` on a finished run steps no further: the histories keep one row per sample and
    summary.json keeps its markers and its energy report (the one saved with the checkpoint:
    no energy check falls after the resume)."""
    import shutil

    s, out = ref
    again = tmp_path / "again"
    shutil.copytree(out, again)
    s2 = run_breathe(_cfg(synthetic_study_mesh), again, resume=True)
    assert (again / "histories.csv").read_text() == (out / "histories.csv").read_text()
    assert s2["markers"] == s["markers"] and s2["markers_spine"] == s["markers_spine"]
    assert s2["volumes_ml"] == s["volumes_ml"]
    assert s2["energy"] is not None and s2["energy"]["total_J"] == pytest.approx(s["energy"]["total_J"], rel=1e-9)
