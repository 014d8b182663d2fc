"""The musculoskeletal-only rib experiments (STUDY.md §6).

Model: ribs, sternum, costal cartilage, spine and intercostal muscles only (the generator's
soft_tissue=False variant); every vertebra is clamped in all six DOFs. One portion (or all) is
activated from FRC toward TLC: its activation ramps from 0 to 1 over `ramp_ms` with the quintic
smoothstep and is then held for `hold_ms` so the cage reaches its new equilibrium (mass damping
`damping_per_s`). Every other portion stays passive. Nothing here is tuned per portion: the
pattern comes from fibre directions, attachment edges, joint axes and cartilage compliance.

Recorded (landmarks of the mesh): X displacement of the manubrium, mid-sternum and xiphoid
(pump handle); Y displacement of each rib's outermost lateral node, outward positive, mean of
left and right (bucket handle); the pump-handle angle (costovertebral joint -> cartilage tip,
projected on XZ) and the bucket-handle angle (joint -> lateral margin, projected on YZ), each the
largest rotation during the motion, mean of both sides; and per intercostal space the force
couple of the active muscles: their total tension and the moment about each rib's joint.

The run folder gets summary.json, ribs.csv, histories.csv (every sample's landmark
displacements, pump and bucket angles, energies and muscle-set forces: studies.histories), a
VTK series vtk/ribs.pvd over the ramp and the hold, and the pictures.

With a folder, the run is a run folder (io.runs): locked while it runs, status.json, and a folder
that holds an earlier run is refused unless `overwrite=True` (the experiment is short and has no
checkpoint, so there is nothing to resume). Ctrl-C and SIGTERM leave status 'stopped'.
"""
from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import Field

from ..config import Config
from ..io.runs import RunFolder
from ..model.accessory import ScaleneConfig
from ..model.bodies import BodiesConfig
from ..model.muscles import quintic_smoothstep
from ..muscle_sets import rib_portions
from ..solver.control import Control
from .assemble import ModelConfig, StudyError, assemble
from .breathe_record import thorax_frame, thorax_series
from .histories import SolverLog, displacement_columns
from .runner import Recorder, Stage, StageRunner, report_phase
from .signals import sigterm_as_interrupt

# portion -> its muscle sets, from the sets' declarations; "all": every intercostal portion
PORTIONS = rib_portions()
# Wilson et al. 1987, 2 supine men FRC -> TLC (STUDY.md §6): rib -> (pump deg, bucket deg)
WILSON_1987 = {3: (11.0, 13.0), 7: (7.0, 10.0)}
N_RIBS = 10
# [s] largest step of the rib experiments with segmented cartilage: with the joints in substeps
# (kernels/rigid.py) the cage at full activation was stable at 150 us and blew up at 300-353 us,
# where the step is about a whole period of the top joint mode (2/omega = 98 us), the resonance of
# multiple-time-step methods (Biesiadecki & Skeel 1993); the breathing study's 220 us is stable
SEGMENTS_DT_MAX_S = 1.5e-4
STAGE = "activate"  # the experiment's one stage
# what the experiment writes besides config and status (deleted by overwrite=True)
OUTPUTS = ("summary.json", "ribs.csv", "histories.csv", "*.png", "vtk")


class RibsProtocol(Config):
    """Activation ramp and hold."""

    ramp_ms: float = Field(default=300.0, gt=0.0, le=1e4, description="[ms] 0 -> full activation")
    hold_ms: float = Field(default=200.0, ge=0.0, le=1e4, description="[ms] held at full activation")
    damping_per_s: float = Field(default=20.0, ge=0.0, le=1e3, description="[1/s] mass damping")
    sample_every_ms: float = Field(default=2.0, gt=0.0, le=100.0, description="[ms] sampling")
    vtk_frames_ramp: int = Field(default=4, ge=0, le=1000, description="VTK frames over the ramp (with t = 0)")
    vtk_frames_hold: int = Field(default=2, ge=0, le=1000, description="VTK frames over the hold")

    def vtk_times(self) -> list[float]:
        """Frame times [s]: t = 0 and vtk_frames_ramp over the ramp (its end the last), then
        vtk_frames_hold over the hold."""
        t_ramp, t_hold = self.ramp_ms * 1e-3, self.hold_ms * 1e-3
        ts = [t_ramp * k / self.vtk_frames_ramp for k in range(self.vtk_frames_ramp + 1)] if self.vtk_frames_ramp \
            else []
        ts += [t_ramp + t_hold * (k + 1) / self.vtk_frames_hold for k in range(self.vtk_frames_hold)] if t_hold \
            else []
        return sorted(set(round(t, 9) for t in ts))


class RibsConfig(ModelConfig):
    """The rib experiment: which portion, flare, mesh and protocol."""

    activate: str = Field(default="eic_lateral", pattern=f"^({'|'.join(PORTIONS)})$",
                          description="portion activated from FRC toward TLC")
    flare: bool = Field(default=True, description="lower-rib flare geometry (ribs 8-10)")
    mesh: str | None = Field(default=None, description="mesh file; default: the shipped ribs mesh")
    resolution: str = Field(default="coarse", pattern="^(coarse|default|fine)$")
    protocol: RibsProtocol = Field(default_factory=RibsProtocol)
    target_dt_s: float | None = Field(default=2e-5, gt=0.0, le=1e-3,
                                      description="[s] mass scaling target for the cartilage")
    # STUDY.md §6: the musculoskeletal-only model keeps only the intercostals (a [scalenes] table
    # in the config turns them on)
    scalenes: ScaleneConfig = Field(default_factory=lambda: ScaleneConfig(enabled=False))
    # the rib experiments keep the cartilage as tets: they run at a near-physical 20 µs step (about
    # 1 kg of added mass). With [bodies] cartilage = "segments" (the breathing study's beams) this
    # musculoskeletal-only cage moves 2-3 times more (README "Rib experiments"), the stress
    # picture comes from the beams' sections, and the step is capped at SEGMENTS_DT_MAX_S
    BODIES_DEFAULTS: ClassVar[dict] = {**ModelConfig.BODIES_DEFAULTS, "cartilage": "tets"}
    bodies: BodiesConfig = Field(default_factory=lambda: BodiesConfig(**RibsConfig.BODIES_DEFAULTS))


def ribs_mesh(cfg: RibsConfig):
    """The musculoskeletal-only mesh: a given file, the shipped one, or generated now."""
    from ..io.meshes import default_mesh_path, load_mesh

    if cfg.mesh:
        return load_mesh(cfg.mesh)
    p = default_mesh_path(cfg.resolution, flare=cfg.flare, soft_tissue=False)
    if Path(p).is_file():
        return load_mesh(p)
    from ..geometry.generate import generate_model

    return generate_model(cfg.resolution, flare=cfg.flare, soft_tissue=False)


def _landmark(mesh, name: str) -> int:
    if name not in mesh.landmarks:
        raise StudyError(f"the ribs mesh has no landmark {name!r} (STUDY.md §6 recording points)")
    return int(mesh.landmarks[name])


def _cv_origin(mesh, k: int, side: str) -> np.ndarray:
    for j in mesh.joints:
        if j.name == f"cv_{k}_{side}":
            return np.asarray(j.joint_origin, float)
    return mesh.node_x[_landmark(mesh, f"rib_{k}_head_{side}")]


def _angle(v: np.ndarray, a: int, b: int) -> np.ndarray:
    """Angle [deg] of vectors v (..., 3) projected on the (a, b) plane."""
    return np.degrees(np.arctan2(v[..., b], v[..., a]))


def _angle_changes(mesh, x_hist: np.ndarray, ids: dict, k: int):
    """Per side of rib k: (pump, bucket) angle changes [deg] (n_samples,) from the first sample."""
    out = []
    for side, sgn in (("left", 1.0), ("right", -1.0)):
        c = _cv_origin(mesh, k, side)
        tip = x_hist[:, ids[f"rib_{k}_cartilage_tip_{side}"]] - c
        lat = x_hist[:, ids[f"rib_{k}_lateral_{side}"]] - c
        pa = _angle(tip, 0, 2)
        ba = _angle(lat * [1, sgn, 1], 1, 2)
        out.append((pa - pa[0], ba - ba[0]))
    return out


def rib_angle_series(mesh, x_hist: np.ndarray, ids: dict) -> dict:
    """{rib: (pump (n,), bucket (n,))} [deg]: each sample's angle change, mean of both sides
    (the signs of rib_angles)."""
    out = {}
    for k in range(1, N_RIBS + 1):
        (pl, bl), (pr, br) = _angle_changes(mesh, x_hist, ids, k)
        out[k] = (0.5 * (pl + pr), 0.5 * (bl + br))
    return out


def rib_angles(mesh, x_hist: np.ndarray, ids: dict) -> dict:
    """Pump (XZ) and bucket (YZ) angle changes per rib [deg], the largest rotation, mean of sides.

    The costovertebral joint is clamped with the spine, so the joint centre stays at its rest place.
    Sign: pump positive when the anterior end rises (rotation toward +Z in the XZ plane); bucket
    positive when the lateral margin rises (rotation toward +Z in the YZ plane, mirrored right).
    """
    out = {}
    for k in range(1, N_RIBS + 1):
        pump, bucket, pump_f, bucket_f = [], [], [], []
        for dp, db in _angle_changes(mesh, x_hist, ids, k):
            pump.append(dp[np.argmax(np.abs(dp))])
            bucket.append(db[np.argmax(np.abs(db))])
            pump_f.append(dp[-1])
            bucket_f.append(db[-1])
        out[k] = (float(np.mean(pump)), float(np.mean(bucket)), float(np.mean(pump_f)), float(np.mean(bucket_f)))
    return out


def run_ribs(cfg: RibsConfig, out: str | Path | None = None, progress=None, write_outputs: bool = True,
             overwrite: bool = False) -> dict:
    """Run one rib experiment; returns the summary (and writes it with CSV and PNGs into out).

    overwrite: delete an earlier run's results in `out` first (without it such a folder is refused).
    """
    mesh = ribs_mesh(cfg)
    if not (write_outputs and out is not None):
        return _run_ribs(cfg, mesh, None, progress)
    run = RunFolder(out)
    # the fully resolved config goes in before the run (as breathe)
    with sigterm_as_interrupt(), run.open(cfg.to_dict(), overwrite=overwrite, outputs=OUTPUTS, resumable=False):
        summary = _run_ribs(cfg, mesh, run, progress)
        run.set_status("finished")
        return summary


class RibsRecorder(Recorder):
    """times (k,) [s] and hist (k, n_watch, 3) f64 [m]: the landmarks `watch` every
    sample_every_ms (and at the end); log: the rest of each sample's row of histories.csv
    (histories.SolverLog); vtk: the series the frames at `frame_times` go to (or None). The
    experiment has no checkpoints, so the recorder keeps nothing in them."""

    def __init__(self, asm, watch: np.ndarray, every_s: float, vtk=None, frame_times=()):
        self.asm, self.s, self.watch, self.sample_every_s = asm, asm.solver, watch, every_s
        self.vtk, self.frame_times = vtk, tuple(frame_times) if vtk is not None else ()
        self.log = SolverLog(asm, (STAGE,))
        self.times: list[float] = []
        self.hist: list[np.ndarray] = []
        self.x0 = asm.model.node_x0.astype(np.float64)  # (n_nodes, 3) [m] the reference

    def sample(self, t: float, stage: Stage, final: bool = False) -> None:
        x = self.s.positions()
        self.times.append(float(t))
        self.hist.append(x[self.watch].astype(np.float64))
        self.log.sample(stage.name, x)

    def frame(self, t: float) -> None:
        if self.vtk is not None:
            thorax_frame(self.vtk, self.asm, self.x0)

    def frames_written(self) -> int:
        return len(self.vtk.frames) if self.vtk is not None else 0

    def prepare_frames(self, t_resume: float | None) -> None:
        if self.vtk is not None:
            self.vtk.truncate_after(-np.inf)  # every run writes its frames anew (no resume)


def ribs_stage(cfg: RibsConfig, asm, active) -> Stage:
    """One stage: no gravity (the experiment isolates the muscles' action), mass damping, the
    active sets' A(t) ramped with the quintic smoothstep and held, set every step; on entry every
    rest length is set at FRC (the unloaded cage)."""
    p, mus = cfg.protocol, asm.muscles
    t_ramp, t_end = p.ramp_ms * 1e-3, (p.ramp_ms + p.hold_ms) * 1e-3

    def control(t: float) -> Control:
        a = np.zeros(mus.n_sets)
        a[active] = float(quintic_smoothstep(min(t / t_ramp, 1.0)))
        return Control(gravity_m_s2=(0.0, 0.0, 0.0), damping_per_s=p.damping_per_s, muscle_activation=a)

    return Stage(STAGE, 0.0, t_end, control, control_every_s=0.0, on_enter=mus.set_rest_lengths_from_current)


def _run_ribs(cfg: RibsConfig, mesh, run: RunFolder | None, progress) -> dict:
    """The experiment; results are written into the run folder unless it is None."""
    if any(p in mesh.part_names for p in ("soft_tissue", "mattress")):
        raise StudyError("the rib experiments need the musculoskeletal-only mesh (soft_tissue=False); "
                         f"this mesh has parts {list(mesh.part_names)}")
    report_phase(progress, "assembling the model")
    asm = assemble(mesh, cfg, with_contact=False, clamp=("T*", "L*"), segments_dt_max_s=SEGMENTS_DT_MAX_S)
    s, mus = asm.solver, asm.muscles
    if mus is None:
        raise StudyError("the ribs mesh has no intercostal springs")
    active = [mus.mus.set_names.index(n) for n in PORTIONS[cfg.activate] if n in mus.mus.set_names]
    if not active:
        raise StudyError(f"activate = {cfg.activate!r}: the mesh has none of its sets {list(PORTIONS[cfg.activate])}; "
                         f"its sets are {list(mus.mus.set_names)}")
    names = ["manubrium", "mid_sternum", "xiphoid"] + [f"rib_{k}_{w}_{side}" for k in range(1, N_RIBS + 1)
                                                       for w in ("lateral", "cartilage_tip")
                                                       for side in ("left", "right")]
    ids = {n: _landmark(mesh, n) for n in names}
    watch = np.array(sorted(set(ids.values())))
    col = {n: int(np.searchsorted(watch, i)) for n, i in ids.items()}
    vtk = thorax_series(asm, run.path / "vtk", "ribs") if run is not None else None
    rec = RibsRecorder(asm, watch, cfg.protocol.sample_every_ms * 1e-3, vtk=vtk, frame_times=cfg.protocol.vtk_times())
    report_phase(progress, "compiling kernels")
    result = StageRunner(s, [ribs_stage(cfg, asm, active)], rec, run, progress=progress).run()
    summary = _ribs_summary(cfg, asm, np.asarray(rec.hist), watch, ids, col, active, result)
    if run is not None:
        from .ribs_outputs import write_ribs_outputs

        write_ribs_outputs(run.path, summary, asm, histories=ribs_history(asm.mesh, rec, names, ids, col))
    return summary


def ribs_history(mesh, rec: RibsRecorder, names: list[str], ids: dict, col: dict):
    """(times, stages, {column: (k,)}) of histories.csv: each recorded landmark's displacement
    from the reference configuration [mm], each rib's pump and bucket angle change from the
    first sample [deg] (mean of both sides), and the solver's figures (histories.SolverLog)."""
    H = np.asarray(rec.hist, np.float64).reshape(-1, len(rec.watch), 3)
    at = [col[n] for n in names]
    cols = displacement_columns(names, H[:, at], rec.x0[rec.watch][at])
    xh = np.zeros((len(H), mesh.n_nodes, 3))  # sparse view by landmark id, as _ribs_summary
    xh[:, rec.watch] = H
    for k, (pump, bucket) in rib_angle_series(mesh, xh, ids).items():
        cols[f"rib_{k}_pump_deg"], cols[f"rib_{k}_bucket_deg"] = pump, bucket
    return np.asarray(rec.times), rec.log.stages(), {**cols, **rec.log.table()}


def _ribs_summary(cfg: RibsConfig, asm, H: np.ndarray, watch, ids: dict, col: dict, active, result) -> dict:
    """summary.json: sternum X motion, each rib's lateral motion and pump/bucket angles, force couples."""
    mesh, s = asm.mesh, asm.solver
    xh = np.zeros((len(H), mesh.n_nodes, 3))  # sparse view by landmark id
    xh[:, watch] = H
    d = H[-1] - H[0]
    sternum = {k: 1e3 * float(d[col[n], 0]) for k, n in (("manubrium", "manubrium"), ("mid", "mid_sternum"),
                                                          ("xiphoid", "xiphoid"))}
    angles = rib_angles(mesh, xh, ids)
    ribs = {}
    for k in range(1, N_RIBS + 1):
        yl = d[col[f"rib_{k}_lateral_left"], 1]
        yr = -d[col[f"rib_{k}_lateral_right"], 1]
        ribs[str(k)] = {"y_mm": 1e3 * float(0.5 * (yl + yr)), "y_left_mm": 1e3 * float(yl),
                        "y_right_mm": 1e3 * float(yr), "pump_deg": angles[k][0], "bucket_deg": angles[k][1],
                        "pump_final_deg": angles[k][2], "bucket_final_deg": angles[k][3]}
    return {"activate": cfg.activate, "flare": cfg.flare, "sternum_x_mm": sternum, "ribs": ribs,
            "force_couples": force_couples(mesh, asm, active),
            "wilson_1987": {str(k): {"pump_deg": v[0], "bucket_deg": v[1]} for k, v in WILSON_1987.items()},
            "timing": {"wall_s": result.wall_s, "steps": result.steps, "dt_s": s.dt,
                       "steps_per_s": result.steps / max(result.wall_s, 1e-9)},
            "mesh": {k: asm.info[k] for k in ("n_nodes", "n_tets", "n_springs", "n_bodies", "n_joints")},
            "added_mass_kg": asm.info["added_mass_kg"]}


def force_couples(mesh, asm, active_sets) -> dict:
    """Per intercostal space: total tension of its muscles [N] and their moments about the
    costovertebral joints of the upper and lower rib [N m] (the couple that turns the pair)."""
    o = asm.muscles.outputs()
    x = asm.solver.positions().astype(np.float64)
    out = {}
    for space in range(1, 10):
        sel = np.flatnonzero(mesh.spring_space == space)
        if not sel.size:
            continue
        total = 0.0
        m_up = np.zeros(3)
        m_lo = np.zeros(3)
        for side in ("left", "right"):
            ss = sel[mesh.spring_side[sel] == (1 if side == "left" else -1)]
            if not ss.size:
                continue
            a, b = mesh.spring_nodes[ss, 0], mesh.spring_nodes[ss, 1]
            # node a lies on the upper rib, node b on the lower one (the generator's convention)
            e = x[b] - x[a]
            e /= np.linalg.norm(e, axis=1, keepdims=True)
            T = o["muscle_force"][ss][:, None]
            f_up, f_lo = T * e, -T * e  # tension pulls each end toward the other
            c_up, c_lo = _cv_origin(mesh, space, side), _cv_origin(mesh, space + 1, side)
            m_up += np.cross(x[a] - c_up, f_up).sum(axis=0)
            m_lo += np.cross(x[b] - c_lo, f_lo).sum(axis=0)
            total += float(T.sum())
        out[str(space)] = {"tension_N": total, "moment_upper_rib_Nm": m_up.tolist(),
                           "moment_lower_rib_Nm": m_lo.tolist()}
    return out
