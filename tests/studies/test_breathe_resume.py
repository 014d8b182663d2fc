"""The breathing study end to end on a small synthetic thorax: outputs, bad input, resume."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from taichi_thorax.config import parse_config
from taichi_thorax.io.meshes import save_mesh
from taichi_thorax.studies.assemble import StudyError
from taichi_thorax.studies.breathe import BreatheConfig, Interrupted, run_breathe

HERE = Path(__file__).resolve().parent


def _synthetic(tmp_path):
    spec = importlib.util.spec_from_file_location("syn", HERE.parent / "io" / "test_io_synthetic.py")
    syn = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(syn)
    path = tmp_path / "syn.vtu"
    save_mesh(syn.synthetic_thorax(), path)
    return path


def _cfg(mesh, **protocol):
    p = {"settle_ms": 30.0, "breathe_ms": 30.0, "vtk_frames_settle": 1, "vtk_frames_breathe": 1,
         "checkpoint_every_ms": 10.0, **protocol}
    # the synthetic ribs float free of tissue, so the muscles are weak here (alpha 0.01)
    alpha = {k: [0.01] * 9 for k in ("eic_lateral", "eic_dorsal", "iic_parasternal", "iic_lateral")}
    return parse_config(BreatheConfig, {"mesh": str(mesh), "protocol": p, "muscles": {"alpha": alpha}})


@pytest.fixture(scope="module")
def mesh_path(tmp_path_factory):
    return _synthetic(tmp_path_factory.mktemp("mesh"))


def test_run_writes_every_output(mesh_path, tmp_path):
    s = run_breathe(_cfg(mesh_path), tmp_path / "run")
    out = tmp_path / "run"
    for f in ("config.json", "summary.json", "markers.csv", "checkpoint.npz", "status.json",
              "markers_vs_experiment.png", "marker_histories.png", "state_settled.png",
              "vtk/thorax.pvd"):
        assert (out / f).is_file(), f
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["markers"]) == {str(i) for i in range(1, 9)}
    assert summary["timing"]["steps"] > 0 and summary["mesh"]["n_tets"] > 0
    assert json.loads((out / "status.json").read_text())["state"] == "finished"
    assert len((out / "markers.csv").read_text().splitlines()) == 17


def test_interrupted_run_resumes_to_the_same_result(mesh_path, tmp_path, monkeypatch):
    import types

    import taichi_thorax.studies.runner as runner_mod

    ref = run_breathe(_cfg(mesh_path), tmp_path / "a", write_outputs=False)
    with pytest.raises(Interrupted):
        run_breathe(_cfg(mesh_path), tmp_path / "b", stop_at_step=250, write_outputs=False)
    assert json.loads((tmp_path / "b" / "status.json").read_text())["state"] == "stopped"
    stopped = json.loads(str(np.load(tmp_path / "b" / "checkpoint.npz")["info"]))
    # a clock that stands still in the resumed segment: its wall time is 0, so the run's is the first's
    monkeypatch.setattr(runner_mod, "time", types.SimpleNamespace(perf_counter=lambda: 0.0))
    res = run_breathe(_cfg(mesh_path), tmp_path / "b", resume=True, write_outputs=False)
    for m in ref["markers"]:
        for c in ("normal_mm", "tangential_mm"):
            # parallel atomic sums differ in the last float32 bits between runs; nothing more
            assert res["markers"][m][c] == pytest.approx(ref["markers"][m][c], abs=1e-3)
    # the timing covers the whole run: both segments' steps, and the first segment's wall time
    assert res["timing"]["segments"] == 2 and ref["timing"]["segments"] == 1
    assert res["timing"]["steps"] == ref["timing"]["steps"]
    assert stopped["wall_s"] > 0 and res["timing"]["wall_s"] == pytest.approx(stopped["wall_s"])


def test_missing_mesh_and_missing_parts_are_clear(tmp_path, mesh_path):
    with pytest.raises(Exception, match="no_such_mesh"):
        run_breathe(parse_config(BreatheConfig, {"mesh": str(tmp_path / "no_such_mesh.vtu")}), tmp_path / "x")
    from taichi_thorax.geometry.box import box_mesh
    p = tmp_path / "box.vtu"
    save_mesh(box_mesh(2, 2, 2), p)
    with pytest.raises(StudyError, match="no part"):
        run_breathe(parse_config(BreatheConfig, {"mesh": str(p)}), tmp_path / "y")


def test_boundary_supports_are_built_and_a_missing_bone_is_named(mesh_path, tmp_path):
    from taichi_thorax.io.meshes import load_mesh
    from taichi_thorax.studies.assemble import assemble, cut_face_nodes

    mesh = load_mesh(mesh_path)
    cfg = _cfg(mesh_path)
    asm = assemble(mesh, cfg)
    assert asm.supports is not None and asm.supports.support_on[None] == 0  # engaged after settling
    human = [p for p in mesh.part_names if p != "mattress"]
    low, high = cut_face_nodes(mesh, human, 0.5e-3)
    z = mesh.node_x[:, 2]
    assert len(low) and len(high)
    assert np.allclose(z[low], z[low].min(), atol=0.5e-3) and np.allclose(z[high], z[high].max(), atol=0.5e-3)
    assert asm.info["supports"]["cut_face_nodes"] == len(set(low) | set(high)) - len(
        (set(low) | set(high)) & set(np.concatenate([b.body_nodes for b in mesh.bodies.values()]).tolist()))
    bad = parse_config(BreatheConfig, {**cfg.to_dict(), "boundary": {"anchored_bodies": ["T99"]}})
    with pytest.raises(StudyError, match=r"boundary\.anchored_bodies.*T99"):
        assemble(mesh, bad)


def test_pelvis_end_can_be_softer_than_the_neck_end(mesh_path):
    """Per-end supports: face_hold_caudal scales only the caudal face's node stiffness, and
    anchor_k_by_body_N_mm sets one bone's tie (its nodes share it); unknown bones are named."""
    from taichi_thorax.io.meshes import load_mesh
    from taichi_thorax.studies.assemble import assemble, cut_face_nodes

    mesh = load_mesh(mesh_path)
    base = _cfg(mesh_path).to_dict()

    def supports(boundary):
        asm = assemble(mesh, parse_config(BreatheConfig, {**base, "boundary": boundary}))
        n = asm.supports.n_supports
        nodes, k = asm.supports.support_node.to_numpy()[:n], asm.supports.support_k.to_numpy()[:n].astype(float)
        # the ties on the bones' nodes are applied by the body system, in its joint substeps
        rb = asm.bodies
        on_bones = rb.body_node_idx.to_numpy()[rb.bsup_bnode.to_numpy()[:rb.n_bsup]]
        assert rb.n_bsup > 0 and not np.isin(on_bones, nodes).any()
        return np.r_[nodes, on_bones], np.r_[k, rb.bsup_k.to_numpy()[:rb.n_bsup]]

    human = [p for p in mesh.part_names if p != "mattress"]
    low, high = cut_face_nodes(mesh, human, 0.5e-3)
    n0, k0 = supports({})
    n1, k1 = supports({"face_hold_caudal": 0.001, "anchor_k_by_body_N_mm": {"L5": 5.0}})
    assert np.array_equal(n0, n1)
    l5 = np.isin(n0, mesh.bodies["L5"].body_nodes)
    t1 = np.isin(n0, mesh.bodies["T1"].body_nodes)
    caudal = np.isin(n0, low) & ~l5 & ~t1
    cranial = np.isin(n0, high) & ~l5 & ~t1
    assert caudal.any() and cranial.any()
    assert k1[caudal] == pytest.approx(k0[caudal] * 0.01, rel=1e-5)   # 0.001 / 0.1
    assert k1[cranial] == pytest.approx(k0[cranial], rel=1e-6)
    assert k1[l5].sum() == pytest.approx(5e3, rel=1e-5) and k0[l5].sum() == pytest.approx(1e6, rel=1e-5)
    assert k1[t1].sum() == pytest.approx(1e6, rel=1e-5)
    with pytest.raises(StudyError, match=r"anchor_k_by_body_N_mm.*T7"):
        supports({"anchor_k_by_body_N_mm": {"T7": 5.0}})


def test_study_bodies_carry_the_scaled_inertia_and_only_the_physical_weight():
    """Mass rule of the study on the shipped coarse mesh, whose cartilage is mass-scaled onto rib-tip
    and costal-notch nodes: bodies carry their nodes' inertial (mass-scaled) mass, the weight only
    the physical one, so gravity sums to the physical mass and no bone node is lighter than its
    lumped mass (with the physical mass alone the worst node was ~10x lighter, an unstable step)."""
    from taichi_thorax.studies.assemble import assemble
    from taichi_thorax.studies.breathe import load_study_mesh

    mesh, _ = load_study_mesh("coarse")
    asm = assemble(mesh, BreatheConfig(mesh="coarse", bodies={"cartilage": "tets"}))
    bm, model = asm.bodies.bm, asm.model
    rigid = bm.rigid_nodes()
    assert (model.node_mass[rigid].astype(float) - model.node_mass_phys[rigid]).sum() > 1.0  # the case at stake
    free = np.setdiff1d(np.arange(model.n_nodes), rigid)
    spec_mass = sum(b.body_mass for b in mesh.bodies.values())
    assert bm.weight().sum() + model.node_mass_phys[free].astype(float).sum() == pytest.approx(
        spec_mass + model.node_mass_phys.astype(float).sum(), rel=1e-6)
    assert bm.body_mass.sum() == pytest.approx(spec_mass + model.node_mass[rigid].astype(float).sum(), rel=1e-6)
    for b in range(bm.n_bodies):
        for k in range(bm.body_node_ptr[b], bm.body_node_ptr[b + 1]):
            w_max = np.linalg.eigvalsh(bm.mobility(b, bm.body_node_r0[k]))[-1]
            assert 1.0 / w_max >= model.node_mass[bm.body_node_idx[k]] * (1 - 1e-6)


def test_segmented_cartilage_study_has_no_added_mass():
    """The breathing study's default on a generated mesh ('auto': segments, model.cartilage): no
    inertia-only mass on the cartilage (it has no tets left), under 0.1 % of the body added by the
    4e-4 s target, a first step far above the light vertebrae's joint limit (about 0.1 ms: the
    joints take substeps), and 300 steps from the standing shape stay finite with a small energy
    error."""
    from taichi_thorax.studies.assemble import assemble
    from taichi_thorax.studies.breathe import load_study_mesh

    mesh, _ = load_study_mesh("coarse")
    cfg = BreatheConfig(mesh="coarse")
    asm = assemble(mesh, cfg, activation_max=cfg.protocol.activation_scale)
    assert asm.info["cartilage_model"] == "segments" and asm.info["cartilage_segments"] > 30
    added = asm.info["added_mass_kg"]
    assert added["cartilage"] == 0.0 and sum(added.values()) < 1e-3 * sum(asm.info["mass_kg"].values())
    s = asm.solver
    assert 2.5e-4 < s.dt <= cfg.target_dt_s and s.bodies.substeps >= 3
    assert s.bodies.stable_dt() / s.bodies.substeps < 1.2e-4
    # the ground's penalty keeps its own time scale (a 2.9 mm sink into the ground at dt_ref = dt)
    assert s.dt_ref == cfg.ground_hold_dt_s < s.dt
    s.damping_per_s = 15.0
    s.advance(300)
    assert np.all(np.isfinite(s.positions()))
    assert s.energy().error < 0.05


def test_segmented_cartilage_run_resumes_to_the_same_result(tmp_path):
    """The default cartilage model (segments) on the coarse mesh: a run stopped in the breath and
    resumed from its checkpoint ends where an uninterrupted one does (the segment bodies are part
    of the checkpoint like every other body)."""
    p = {"settle_ms": 10.0, "breathe_ms": 10.0, "checkpoint_every_ms": 5.0, "vtk_frames_settle": 0,
         "vtk_frames_breathe": 0}
    cfg = parse_config(BreatheConfig, {"mesh": "coarse", "protocol": p})
    ref = run_breathe(cfg, tmp_path / "a", write_outputs=False)
    # about 70 steps of 0.28 ms; step 50 is in the breath, after the supports went to the bodies
    with pytest.raises(Interrupted):
        run_breathe(cfg, tmp_path / "b", stop_at_step=50, write_outputs=False)
    res = run_breathe(cfg, tmp_path / "b", resume=True, write_outputs=False)
    assert res["cartilage"]["model"] == "segments" and res["timing"]["segments"] == 2
    assert res["timing"]["steps"] == ref["timing"]["steps"]
    for m in ref["markers"]:
        for c in ("normal_mm", "tangential_mm"):
            assert res["markers"][m][c] == pytest.approx(ref["markers"][m][c], abs=1e-4)


def test_segmented_cartilage_is_drawn_in_the_vtk_frames(tmp_path):
    """A short study on the coarse mesh: the VTK frames hold the solver's tets plus the replaced
    cartilage tets (part 'cartilage', von Mises 0), whose nodes move with their segments."""
    import meshio

    cfg = parse_config(BreatheConfig, {"mesh": "coarse", "protocol": {
        "settle_ms": 5.0, "breathe_ms": 5.0, "vtk_frames_settle": 1, "vtk_frames_breathe": 1}})
    summary = run_breathe(cfg, tmp_path / "run")
    assert summary["cartilage"]["model"] == "segments"
    frames = sorted((tmp_path / "run" / "vtk").glob("thorax_*.vtu"))
    v = meshio.read(frames[-1])
    part = v.cell_data["part_id"][0]
    from taichi_thorax.studies.breathe import load_study_mesh

    cart_id = load_study_mesh("coarse")[0].part_id("cartilage")
    n_solver = summary["mesh"]["n_tets"]
    assert len(part) > n_solver and np.all(part[n_solver:] == cart_id) and not np.any(part[:n_solver] == cart_id)
    assert np.all(v.cell_data["von_mises_Pa"][0][n_solver:] == 0.0)
    assert np.all(np.isfinite(v.points))


def test_sliding_viscera_and_diaphragm_resume_to_the_same_result(synthetic_study_mesh_with_rib_tips, tmp_path):
    """The optional sliding viscera and diaphragm load (README 'Diaphragm'): built into the study,
    the diaphragm moves the viscera down, and a stopped run resumes to the uninterrupted result
    (the slaves' triangles and the load's work history are in the checkpoint)."""
    path = synthetic_study_mesh_with_rib_tips
    extra = {"interfaces": {"sliding_parts": ["viscera"]}, "diaphragm": {"pdi_kPa": 2.0}}

    def cfg():
        return parse_config(BreatheConfig, {**_cfg(path).to_dict(), **extra})

    ref = run_breathe(cfg(), tmp_path / "a", write_outputs=False)
    assert ref["interfaces"]["viscera"]["pairs"] > 0 and ref["interfaces"]["viscera"]["slip_max_mm"] > 0
    assert ref["interfaces"]["viscera"]["gap_max_mm"] < 0.1 * ref["interfaces"]["viscera"]["slip_max_mm"]
    assert ref["diaphragm"]["load"]["work_J"] > 0 and ref["diaphragm"]["load"]["dome_faces"] > 0
    assert ref["energy"]["dissipated_J"]["diaphragm_active"] < 0  # the diaphragm did work
    with pytest.raises(Interrupted):
        run_breathe(cfg(), tmp_path / "b", stop_at_step=300, write_outputs=False)
    res = run_breathe(cfg(), tmp_path / "b", resume=True)  # the resumed run writes the outputs
    for m in ref["markers"]:
        for c in ("normal_mm", "tangential_mm"):
            assert res["markers"][m][c] == pytest.approx(ref["markers"][m][c], abs=1e-3)
    assert res["energy"]["dissipated_J"]["diaphragm_active"] == pytest.approx(
        ref["energy"]["dissipated_J"]["diaphragm_active"], rel=1e-3, abs=1e-9)
    import meshio

    last = sorted((tmp_path / "b" / "vtk").glob("*.vtu"))[-1]
    slip = meshio.read(last).point_data["interface_slip_m"]
    assert np.linalg.norm(slip, axis=1).max() * 1e3 == pytest.approx(res["interfaces"]["viscera"]["slip_max_mm"],
                                                                     rel=1e-3)


def test_bad_interface_and_diaphragm_config_is_named(mesh_path, tmp_path):
    from taichi_thorax.io.meshes import load_mesh
    from taichi_thorax.studies.assemble import assemble

    mesh = load_mesh(mesh_path)
    base = _cfg(mesh_path).to_dict()
    with pytest.raises(StudyError, match=r"interfaces\.sliding_parts.*'liver'"):
        assemble(mesh, parse_config(BreatheConfig, {**base, "interfaces": {"sliding_parts": ["liver"]}}))
    # the tie's time scale is its own key: neither the mass-scaling target nor the solver's first
    # estimate (dt_max) changes its stiffness
    slide = {**base, "interfaces": {"sliding_parts": ["viscera"]}}
    for target in (1e-4, 4e-4, None):
        asm = assemble(mesh, parse_config(BreatheConfig, {**slide, "target_dt_s": target}))
        assert asm.interfaces[0].dt_ref == pytest.approx(1e-4)
    asm = assemble(mesh, parse_config(BreatheConfig, {**base, "interfaces": {"sliding_parts": ["viscera"],
                                                                             "tie_dt_s": 5e-5}}))
    assert asm.interfaces[0].dt_ref == pytest.approx(5e-5)
    with pytest.raises(Exception, match="tie_dt_s"):
        parse_config(BreatheConfig, {**base, "interfaces": {"tie_dt_s": 0.5}})
    with pytest.raises(Exception, match="rib_7_tip_left"):  # the synthetic mesh has rib 10's tips alone
        assemble(mesh, parse_config(BreatheConfig, {**base, "diaphragm": {"pdi_kPa": 1.0}}))
    with pytest.raises(Exception, match="pdi_kPa"):
        parse_config(BreatheConfig, {**base, "diaphragm": {"pdi_kPa": 50.0}})
