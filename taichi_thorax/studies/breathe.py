"""The breathing study (STUDY.md §4-§5): settling under gravity, then one chest breath, in one
continuous explicit run; marker amplitudes against the experiment.

Protocol: stage 1 (settling, `settle_ms`, 2000 ms) with gravity along -X and extra mass damping
(`settle_damping_per_s`) so the body comes to rest on the foam; at its end each muscle's rest
length is set to its current length (the rest-length rule of STUDY.md §3) and the cranio-caudal
supports that stand for the body beyond the trunk's cuts are engaged (assemble.BoundaryConfig); stage 2 (breathing,
`breathe_ms`, 1000 ms) drives A(t) of every muscle set (inspiration `inspiratory_fraction` of the
breath, default 0.4) with lighter damping. The run folder gets the resolved config, checkpoints
(atomic, every `checkpoint_every_ms`), the marker history, VTK frames, and at the end markers.csv,
histories.csv (every sample's markers, volumes, energies and forces: studies.histories), the
end-inspiration frame (vtk/end_inspiration.pvd), summary.json (the markers, also relative to the
spine, and the volume changes of the lungs and the chest wall's compartments: breath_report) and
the pictures. `resume=True` continues from the last checkpoint (checked against this run's config
and model, io.checkpoint), `overwrite=True` deletes an earlier run's results first; without
either, a folder that holds a run is refused (io.runs). Ctrl-C and SIGTERM both stop the run
cleanly: a checkpoint, then status 'stopped'.
"""
from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import Field, model_validator

from ..config import Config
from ..io.runs import RunFolder
from ..model.muscles import BreathTiming, GridSchedule, activation_curve
from ..solver.control import Control
from .assemble import assemble, check_parts
from .breathe_record import BreatheRecorder
from .markers import MARKERS, breath_amplitudes, compare, experiment_table, find_experiment_csv, marker_nodes, \
    marker_normals
from .model_config import ModelConfig
from .runner import Interrupted, Stage, StageRunner, report_phase  # noqa: F401 (Interrupted: API)
from .signals import sigterm_as_interrupt

# what the study writes besides config, checkpoint and status (deleted by overwrite=True)
OUTPUTS = ("summary.json", "markers.csv", "histories.csv", "*.png", "vtk")


class ProtocolConfig(Config):
    """The two stages of STUDY.md §4 and what is recorded."""

    settle_ms: float = Field(default=2000.0, ge=0.0, le=1e5, description="[ms] settling under gravity")
    breathe_ms: float = Field(default=1000.0, gt=0.0, le=6e4, description="[ms] one breath")
    inspiratory_fraction: float = Field(default=0.4, gt=0.05, lt=0.95,
                                        description="[-] share of the breath that is inspiration")
    settle_damping_per_s: float = Field(default=15.0, ge=0.0, le=1e3,
                                        description="[1/s] mass damping while settling")
    breathe_damping_per_s: float = Field(default=2.0, ge=0.0, le=1e3,
                                         description="[1/s] mass damping while breathing")
    activation_scale: float = Field(default=0.0552, ge=0.0, le=1.0,
                                    description="[-] quiet-breathing share of maximal activation: every "
                                                "set's A(t) is multiplied by it (calibrated, see README)")
    activation_update_ms: float = Field(default=0.5, gt=0.0, le=10.0,
                                        description="[ms] A(t) is set on this time grid (held between "
                                                    "its points; the solver steps in chunks up to them)")
    history_every_ms: float = Field(default=2.0, gt=0.0, le=100.0, description="[ms] marker sampling")
    checkpoint_every_ms: float = Field(default=100.0, gt=0.0, le=1e5, description="[ms] checkpoints")
    vtk_frames_settle: int = Field(default=4, ge=0, le=1000, description="VTK frames in settling")
    vtk_frames_breathe: int = Field(default=10, ge=0, le=1000, description="VTK frames in breathing")

    @property
    def t_settle(self) -> float:
        return self.settle_ms * 1e-3

    @property
    def t_end(self) -> float:
        return (self.settle_ms + self.breathe_ms) * 1e-3

    @property
    def timing(self) -> BreathTiming:
        """The muscles' breath timing (one source: this table)."""
        return BreathTiming(start_s=self.t_settle, breath_s=self.breathe_ms * 1e-3,
                            inspiratory_fraction=self.inspiratory_fraction)


class BreatheConfig(ModelConfig):
    """The whole breathing study. The muscles' breath timing follows `protocol` (one source)."""

    mesh: str = Field(default="default", description="coarse | default | fine | path to a mesh file")
    protocol: ProtocolConfig = Field(default_factory=ProtocolConfig)
    DERIVED_KEYS: ClassVar[tuple[str, ...]] = ("muscles.timing",)

    @model_validator(mode="before")
    @classmethod
    def _timing_from_protocol(cls, data):
        """[muscles.timing] follows [protocol]: derived here, before validation, so the resolved
        config holds the timing the run uses; a [muscles.timing] table of its own is refused."""
        if not isinstance(data, dict):
            return data
        prot, mus = data.get("protocol", {}), data.get("muscles", {})
        try:
            timing = (prot if isinstance(prot, ProtocolConfig) else ProtocolConfig.model_validate(prot)).timing
        except (ValueError, TypeError):
            return data  # the field validation reports the bad [protocol] table
        if not isinstance(mus, (dict, Config)):
            return data
        given = mus.timing if isinstance(mus, Config) else mus.get("timing")
        try:
            given = BreathTiming.model_validate(given) if given is not None else None
        except (ValueError, TypeError):
            return data  # the field validation reports the bad [muscles.timing] table
        if given is not None and given not in (timing, BreathTiming()):
            raise ValueError("set the breath timing under [protocol] (settle_ms, breathe_ms, "
                             "inspiratory_fraction), not under [muscles.timing]")
        if isinstance(mus, Config):
            mus = mus.model_copy(update={"timing": timing})
        else:
            mus = {**mus, "timing": timing}
        return {**data, "muscles": mus}


def load_study_mesh(name: str):
    """The mesh of the study: a shipped resolution or a file (clear error if missing)."""
    from ..io.meshes import load_mesh, resolve_mesh

    path = resolve_mesh(name)
    return load_mesh(path), Path(path)


def folder_config(cfg: BreatheConfig, mesh_path: str | Path) -> dict:
    """What a run of `cfg` writes as its folder's config.json (and resumes against)."""
    return {**cfg.to_dict(), "mesh_file": str(mesh_path)}


def run_breathe(cfg: BreatheConfig, out: str | Path, *, resume: bool = False, overwrite: bool = False,
                progress=None, stop_at_step: int | None = None, write_outputs: bool = True,
                preset: str | None = None) -> dict:
    """Run the study into folder `out`; returns the summary (also written as summary.json).

    resume: continue from the folder's checkpoint; overwrite: delete the folder's old results
    first (a folder that holds a run takes one of the two). The folder is locked for the run.
    progress: optional callable(dict) called every check with time, step, stage, steps/s, energy.
    stop_at_step: for tests, raise Interrupted after checkpointing at this step.
    preset: the name of the preset `cfg` was read from (studies.presets), recorded in the summary
    (None: a config file or the defaults); it is not part of the config, so a run resumes by
    either.
    """
    mesh, mesh_path = load_study_mesh(cfg.mesh)
    check_parts(mesh, ["soft_tissue", "mattress"], str(mesh_path))
    run = RunFolder(out)
    with sigterm_as_interrupt(), run.open(folder_config(cfg, mesh_path), resume=resume,
                                          overwrite=overwrite, outputs=OUTPUTS):
        return _run_study(cfg, mesh, run, resume, progress, stop_at_step, write_outputs, preset)


def _run_study(cfg: BreatheConfig, mesh, run: RunFolder, resume: bool, progress, stop_at_step,
               write_outputs: bool, preset: str | None = None) -> dict:
    """The study in an opened (locked) run folder."""
    mk_nodes, normals = marker_nodes(mesh), marker_normals(mesh)
    report_phase(progress, "assembling the model")
    asm = assemble(mesh, cfg, activation_max=cfg.protocol.activation_scale)  # A(t) <= 1, times the scale
    rec = BreatheRecorder(asm, cfg.protocol, normals, [mk_nodes[m] for m in MARKERS],
                          vtk=_vtk_series(asm, run) if write_outputs else None)
    runner = StageRunner(asm.solver, breathe_stages(cfg, asm, rec), rec, run,
                         checkpoint_every_s=cfg.protocol.checkpoint_every_ms * 1e-3, progress=progress,
                         stop_at_step=stop_at_step)
    report_phase(progress, "compiling kernels")  # Taichi compiles each kernel at its first launch
    result = runner.run(resumed=runner.resume() if resume else False)
    times, history = np.array(rec.hist_t), np.array(rec.hist_x)
    summary = summarise(cfg, asm, times, history, normals, result.wall_s, result.steps,
                        lung_v=np.array(rec.hist_v) if len(rec.lung_tets) else None,
                        chest_v=rec.chest_volumes(), spine_x=rec.spine_positions(), preset=preset)
    from .control import existing_control

    # the drift of a finished control run of this config beside it (studies.control), or None
    summary["control"] = existing_control(cfg, run.path, summary["end_inspiration_ms"])
    summary["diaphragm"] = _diaphragm_summary(cfg, asm, rec, summary.get("diaphragm"))
    summary["timing"]["segments"] = result.segments  # 1, or 1 + the number of resumes
    summary["settling"] = rec.settling  # residual_force_ratio, support_to_weight, ...
    if summary["settling"] is not None:  # the sinkage under the sternum and the umbilicus (studies.posture)
        from .posture import settled_posture

        summary["settling"] = {**summary["settling"], "posture": settled_posture(
            asm.mesh, asm.model.node_x0.astype(np.float64), rec.snap["settled"])}
    if summary["energy"] is None:  # resumed with no energy check since: the checkpoint's report
        summary["energy"] = rec.log.last_energy
    if write_outputs:
        from .outputs import write_breathe_outputs

        write_breathe_outputs(run, summary, times, history, asm, rec.snap, histories=rec.history_columns(),
                              ei_time_s=rec.ei_time_s)
    run.set_status("finished", step=asm.solver.state.step, time_s=asm.solver.state.time)
    return summary


def _diaphragm_summary(cfg: BreatheConfig, asm, rec: BreatheRecorder, load: dict | None) -> dict:
    """summary.json `diaphragm`: the dome's excursion and the abdominal pressure from the settled
    state to end-inspiration (studies.dome), the muscle's layout when it has one
    (model.diaphragm_muscle) and the equivalent load's figures when it is on (`load`)."""
    from .dome import diaphragm_report

    out = diaphragm_report(asm.mesh, cfg.materials, asm.model.node_x0, rec.snap["settled"],
                           rec.snap["end_inspiration"])
    info = asm.mesh.meta.get("diaphragm_muscle")
    if info:
        pcsa_mm2 = cfg.muscles.hill.pcsa_mm2
        out["muscle"] = {"bundles": info["bundles"], "springs": info["springs"],
                         "tendon_nodes": info["tendon_nodes"], "pcsa_cm2": info["bundles"] * pcsa_mm2 / 100.0,
                         "mean_fibre_length_mm": float(np.mean(info["fibre_length_mm"]))}
    if load:
        out["load"] = load
    return out


def breathe_stages(cfg: BreatheConfig, asm, rec: BreatheRecorder) -> list[Stage]:
    """Settling (gravity, heavy damping, no drive) and the breath (A(t) of every muscle set times
    activation_scale and the diaphragm's Pdi on the activation grid, light damping, the supports
    engaged, the interfaces sliding). Entering the breath: the static balance and the settled
    state are recorded, every muscle's rest length becomes its current length (STUDY.md §3) and
    the energy balance starts again."""
    p, dia, timing = cfg.protocol, cfg.diaphragm, cfg.muscles.timing
    n_sets = asm.muscles.n_sets if asm.muscles is not None else 0

    def settle(t: float) -> Control:
        return Control(damping_per_s=p.settle_damping_per_s, muscle_activation=np.zeros(n_sets),
                       diaphragm_pdi_Pa=0.0, supports_engaged=False,
                       interfaces_sliding=cfg.interfaces.slide_in_settling)

    every = p.activation_update_ms * 1e-3
    # A(t) on the breath's control grid, once (a control cell is 0.5 ms: 2000 cells a breath)
    grid = GridSchedule(asm.schedule, p.t_settle, p.t_end, every) if asm.schedule is not None else None

    def breathe(t: float) -> Control:
        a = grid.values(t) * p.activation_scale if grid is not None else None
        pdi = float(activation_curve(dia.curve, timing, t)) * dia.pdi_kPa * 1e3 if asm.diaphragm is not None else None
        return Control(damping_per_s=p.breathe_damping_per_s, muscle_activation=a, diaphragm_pdi_Pa=pdi,
                       supports_engaged=True, interfaces_sliding=True)

    def end_settling() -> None:
        rec.end_settling()
        if asm.muscles is not None:
            asm.muscles.set_rest_lengths_from_current()
        asm.solver.rebase_energy()

    stages = [Stage("settle", 0.0, p.t_settle, settle)] if p.settle_ms > 0 else []
    return stages + [Stage("breathe", p.t_settle, p.t_end, breathe, control_every_s=every,
                           on_enter=end_settling)]


def _vtk_series(asm, run: RunFolder):
    """The run's VTK series vtk/thorax.pvd (breathe_record.thorax_series)."""
    from .breathe_record import thorax_series

    return thorax_series(asm, run.path / "vtk", "thorax")


def summarise(cfg: BreatheConfig, asm, times, history, normals, wall_s: float, steps: int,
              lung_v=None, chest_v=None, spine_x=None, preset: str | None = None) -> dict:
    """summary.json content: markers (in the laboratory and relative to the spine), comparison,
    volume changes, timing, energy, mesh counts, mass scaling. lung_v (k,) [m^3], chest_v (k, 3)
    [m^3] (RCp, RCa, abdomen) and spine_x (k, 3) [m] (the T8 centre) at the samples `times`, or
    None where the run has none."""
    from .breath_report import breath_samples, markers_from_spine, volume_changes

    p = cfg.protocol
    amps, t_ei = breath_amplitudes(times, history, normals, p.t_settle, lung_volume=lung_v)
    k0, k_ei = breath_samples(times, p.t_settle, t_ei)
    csv = find_experiment_csv()
    exp = experiment_table(csv) if csv else None
    rows = compare(amps, exp)
    rep = asm.solver.last_energy
    within = sum(1 for r in rows if r.get("within_1sd"))
    signs = sum(1 for r in rows if r.get("same_sign"))
    out = {
        "markers": {m: {"normal_mm": amps[m]["normal_mm"], "tangential_mm": amps[m]["tangential_mm"]}
                    for m in MARKERS},
        "comparison": rows,
        "n_within_1sd": within,
        "n_same_sign": signs,
        "end_inspiration_ms": t_ei * 1e3,
        "lung_volume_rise_ml": _volume_rise_ml(times, lung_v, p.t_settle),
        # the same two samples as the markers (studies.breath_report)
        "volumes_ml": volume_changes(k0, k_ei, lung_v, chest_v),
        "markers_spine": markers_from_spine(history, spine_x, normals, k0, k_ei),
        "preset": preset,
        "control": None,  # run_breathe: a finished control run's drift (studies.control)
        "t_settle_s": p.t_settle,
        "activation_scale": p.activation_scale,
        "timing": {"wall_s": wall_s, "steps": int(steps), "dt_s": asm.solver.dt,
                   "steps_per_s": steps / max(wall_s, 1e-9), "simulated_ms": p.settle_ms + p.breathe_ms},
        "energy": rep.as_dict() if rep else None,
        "mesh": {k: asm.info[k] for k in ("n_nodes", "n_tets", "n_springs", "n_bodies", "n_joints")},
        "mass_kg": asm.info["mass_kg"],
        "bone_mass_kg": asm.info["bone_mass_kg"],
        "added_mass_kg": asm.info["added_mass_kg"],
        # bodies.cartilage: 'segments' (model.cartilage) or 'tets'
        "cartilage": {"model": asm.info["cartilage_model"], "segments": asm.info["cartilage_segments"]},
        "scalenes": asm.info["scalenes"],  # whether the accessory scalenes were added (model.accessory)
    }
    if asm.contact is not None:
        out["contact"] = {k: (float(v) if np.isscalar(v) else v) for k, v in
                          asm.contact.pressure_stats("skin").items()}
    if asm.interfaces:
        out["interfaces"] = {name: {**info, "slip_max_mm": float(np.linalg.norm(t.slip(), axis=1).max() * 1e3),
                                    "gap_max_mm": float(np.abs(t.gaps()).max() * 1e3)}
                             for (name, info), t in zip(asm.info["interfaces"].items(), asm.interfaces)}
    if asm.diaphragm is not None:
        out["diaphragm"] = {**asm.info["diaphragm"], "pdi_peak_kPa": cfg.diaphragm.pdi_kPa,
                            "work_J": -float(asm.diaphragm.energy_dissipated()["diaphragm_active"])}
    return out


def _volume_rise_ml(times, lung_v, t_start: float) -> float | None:
    """Largest lung-volume rise over the breath [mL] (the model's tidal volume), or None."""
    if lung_v is None or len(lung_v) != len(times):
        return None
    v = np.asarray(lung_v)[np.asarray(times) >= t_start - 1e-12]
    return float((v.max() - v[0]) * 1e6) if len(v) else None
