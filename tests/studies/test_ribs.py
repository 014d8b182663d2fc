"""The musculoskeletal-only rib experiment on the shipped coarse mesh (short ramp)."""
import importlib
import json

import numpy as np
import pytest

from taichi_thorax.config import ConfigError, parse_config
from taichi_thorax.studies.ribs import RibsConfig, run_ribs, rib_angles


def _cfg(**kw):
    return parse_config(RibsConfig, {"protocol": {"ramp_ms": 40.0, "hold_ms": 10.0}, **kw})


@pytest.fixture(scope="module")
def eic(tmp_path_factory):
    out = tmp_path_factory.mktemp("ribs")
    return run_ribs(_cfg(activate="eic_lateral"), out), out


def test_external_intercostals_lift_the_sternum_forward(eic):
    s, out = eic
    st = s["sternum_x_mm"]
    # pump handle: the sternum moves anteriorly (+X); only the sign is asserted, which follows
    # from the antero-inferior fibres and the joint axes
    assert st["manubrium"] > 0 and st["mid"] > 0
    assert set(s["ribs"]) == {str(k) for k in range(1, 11)}
    assert all(np.isfinite(r["pump_deg"]) and np.isfinite(r["bucket_deg"]) for r in s["ribs"].values())
    # the muscles of a space turn its two ribs in opposite senses about the lateral axis
    c = s["force_couples"]["3"]
    assert c["tension_N"] > 0
    assert c["moment_upper_rib_Nm"][1] * c["moment_lower_rib_Nm"][1] < 0
    for f in ("summary.json", "ribs.csv", "histories.csv", "vtk/ribs.pvd", "displacements.png",
              "angles_vs_wilson1987.png", "cartilage_stress.png"):
        assert (out / f).is_file(), f
    assert json.loads((out / "summary.json").read_text())["activate"] == "eic_lateral"
    # the fully resolved config: it parses back to the config that ran
    resolved = json.loads((out / "config.json").read_text())
    assert parse_config(RibsConfig, resolved) == _cfg(activate="eic_lateral")


def test_the_experiment_writes_histories_and_a_vtk_series(eic):
    """histories.csv: one row per sample, its last row the summary's final motion; vtk/ribs.pvd:
    frames over the ramp and the hold that meshio and VTK's own reader read, with the part names
    as field data and the summary's sternum motion in the last frame."""
    import csv
    import xml.etree.ElementTree as ET

    import meshio

    s, out = eic
    cfg = _cfg(activate="eic_lateral")
    with open(out / "histories.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    cols = list(rows[0])
    assert cols[:5] == ["time_s", "stage", "manubrium_dx_mm", "manubrium_dy_mm", "manubrium_dz_mm"]
    for c in ("rib_10_cartilage_tip_right_dz_mm", "rib_3_pump_deg", "rib_7_bucket_deg", "energy_total_J",
              "energy_balance_error", "muscle_eic_lateral_force_N"):
        assert c in cols, c
    p = cfg.protocol
    t_end = (p.ramp_ms + p.hold_ms) * 1e-3
    t = np.array([float(r["time_s"]) for r in rows])
    # a sample every sample_every_ms from t = 0, and one more at the end
    assert len(rows) == int(round(t_end / (p.sample_every_ms * 1e-3))) + 1 and t[0] == 0.0
    assert t[-1] == pytest.approx(t_end, abs=1e-9) and {r["stage"] for r in rows} == {"activate"}
    last = rows[-1]
    assert float(last["manubrium_dx_mm"]) == pytest.approx(s["sternum_x_mm"]["manubrium"], abs=1e-6)
    for k in ("3", "7"):
        assert float(last[f"rib_{k}_pump_deg"]) == pytest.approx(s["ribs"][k]["pump_final_deg"], abs=1e-6)
        assert float(last[f"rib_{k}_bucket_deg"]) == pytest.approx(s["ribs"][k]["bucket_final_deg"], abs=1e-6)
    force = np.array([float(r["muscle_eic_lateral_force_N"]) for r in rows])
    assert force[0] == 0.0 and force.max() > 0  # the ramp from rest
    assert float(rows[0]["muscle_iic_parasternal_force_N"]) == 0.0

    frames = [(float(d.get("timestep")), out / "vtk" / d.get("file"))
              for d in ET.parse(out / "vtk" / "ribs.pvd").getroot().iter("DataSet")]
    # each frame at the first step at or after its time (the control is set every step, so the
    # steps do not land on the frame times); the stable step is re-estimated as the cage moves
    # (SolverConfig.dt_update_every), so an earlier step may be a few % longer than the last one
    assert len(frames) == len(p.vtk_times()) == p.vtk_frames_ramp + 1 + p.vtk_frames_hold
    for (tf, _), want in zip(frames, p.vtk_times()):
        assert want - 1e-9 <= tf < want + 1.05 * s["timing"]["dt_s"]
    from taichi_thorax.studies.ribs import ribs_mesh

    mesh = ribs_mesh(cfg)
    names = {f"part_id:{n}": i for i, n in enumerate(mesh.part_names)}
    for tf, f in frames:
        m = meshio.read(f)
        assert {k: int(v[0]) for k, v in m.field_data.items() if k.startswith("part_id:")} == names
        assert float(m.field_data["TimeValue"][0]) == tf and np.all(np.isfinite(m.points))
    x = meshio.read(frames[-1][1]).point_data["displacement_m"][mesh.landmarks["manubrium"], 0]
    assert x * 1e3 == pytest.approx(s["sternum_x_mm"]["manubrium"], abs=1e-6)
    vtk = importlib.import_module("vtk")
    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(str(frames[-1][1]))
    r.Update()
    g = r.GetOutput()
    fd = g.GetFieldData()
    got = {fd.GetAbstractArray(i).GetName(): fd.GetAbstractArray(i).GetVariantValue(0).ToInt()
           for i in range(fd.GetNumberOfArrays()) if fd.GetAbstractArray(i).GetName().startswith("part_id:")}
    assert got == names and g.GetNumberOfPoints() == mesh.n_nodes
    assert g.GetNumberOfCells() == s["mesh"]["n_tets"] + s["mesh"]["n_springs"]


def test_rib_angle_geometry_against_a_hand_rotation():
    """Rotate a rib's tip about the lateral axis through its joint by 5 deg: pump angle 5, bucket 0."""
    from types import SimpleNamespace
    th = np.radians(5.0)
    R = np.array([[np.cos(th), 0, -np.sin(th)], [0, 1, 0], [np.sin(th), 0, np.cos(th)]])
    x0 = np.zeros((4, 3))
    x0[1] = [0.1, 0.05, -0.02]   # cartilage tip
    x0[2] = [0.0, 0.12, -0.05]   # lateral point
    x1 = x0 @ R.T
    mesh = SimpleNamespace(joints=(), node_x=x0, landmarks={})
    ids = {}
    for k in range(1, 11):
        for side in ("left", "right"):
            mesh.landmarks[f"rib_{k}_head_{side}"] = 0
            ids[f"rib_{k}_cartilage_tip_{side}"] = 1
            ids[f"rib_{k}_lateral_{side}"] = 2
    ang = rib_angles(mesh, np.stack([x0, x1]), ids)
    assert ang[3][0] == pytest.approx(5.0, abs=1e-9)


def test_bad_rib_options_are_config_errors():
    with pytest.raises(ConfigError, match="activate"):
        parse_config(RibsConfig, {"activate": "diaphragm"})
    with pytest.raises(ConfigError, match="unknown key"):
        parse_config(RibsConfig, {"protocol": {"ramp": 3}})


def test_rib_experiment_with_segmented_cartilage(tmp_path):
    """The breathing study's cartilage model in the rib experiment ([bodies] cartilage =
    "segments"): no tets are left, the step is capped (ribs.SEGMENTS_DT_MAX_S, the joints in
    substeps), the external intercostals still move the sternum forward, and the stress picture
    comes from the beams' sections."""
    from taichi_thorax.studies.ribs import SEGMENTS_DT_MAX_S

    s = run_ribs(_cfg(activate="eic_lateral", bodies={"cartilage": "segments"}), tmp_path)
    assert s["mesh"]["n_tets"] == 0 and sum(s["added_mass_kg"].values()) == 0.0
    assert 0.5 * SEGMENTS_DT_MAX_S < s["timing"]["dt_s"] <= SEGMENTS_DT_MAX_S
    assert s["sternum_x_mm"]["manubrium"] > 0 and s["sternum_x_mm"]["mid"] > 0
    assert s["cartilage_von_mises_kPa"]["from"] == "beam sections of the segments"
    assert s["cartilage_von_mises_kPa"]["max"] > s["cartilage_von_mises_kPa"]["mean"] > 0
    assert (tmp_path / "cartilage_stress.png").is_file()


def test_a_folder_with_an_earlier_experiment_needs_overwrite(tmp_path):
    """The rib experiment's folder is a run folder: an earlier run there is refused by name (the
    experiment has no checkpoint, so only --overwrite is offered), and nothing of it is touched."""
    from taichi_thorax.io.runs import RunError, RunFolder

    with RunFolder(tmp_path).open({"earlier": True}) as run:
        run.set_status("finished")
    with pytest.raises(RunError, match="finished run") as err:
        run_ribs(_cfg(activate="iic"), tmp_path)
    assert str(tmp_path) in str(err.value) and "--overwrite" in str(err.value)
    assert "--resume" not in str(err.value)
    assert json.loads((tmp_path / "config.json").read_text()) == {"earlier": True}
