"""The breathing study (STUDY.md §4-§5): settling under gravity, then one chest breath, in one
continuous explicit run; marker amplitudes against the experiment.

Protocol: stage 1 (settling, `settle_ms`, 2000 ms) with gravity along -X and extra mass damping
(`settle_damping_per_s`) so the body comes to rest on the foam; at its end each muscle's rest
length is set to its current length (the rest-length rule of STUDY.md §3) and the cranio-caudal
supports that stand for the body beyond the trunk's cuts are engaged (assemble.BoundaryConfig); stage 2 (breathing,
`breathe_ms`, 1000 ms) drives A(t) of every muscle set (inspiration `inspiratory_fraction` of the
breath, default 0.4) with lighter damping. The run folder gets the resolved config, checkpoints
(atomic, every `checkpoint_every_ms`), the marker history, VTK frames, and at the end markers.csv,
summary.json and the pictures. `resume=True` continues from the last checkpoint (checked
against this run's config and model, io.checkpoint), `overwrite=True` deletes an earlier run's
results first; without either, a folder that holds a run is refused (io.runs). Ctrl-C and
SIGTERM both stop the run cleanly: a checkpoint, then status 'stopped'.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from pydantic import Field, model_validator

from ..config import Config
from ..io.checkpoint import array_spec
from ..io.runs import RunFolder
from ..model.muscles import BreathTiming, activation_curve
from .assemble import BODY_PARTS, ModelConfig, StudyError, assemble, check_parts
from .markers import (MARKERS, breath_amplitudes, compare, experiment_table, find_experiment_csv,
                      lung_volume, marker_nodes, marker_normals)
from .signals import sigterm_as_interrupt

# what the study writes besides config, checkpoint and status (deleted by overwrite=True)
OUTPUTS = ("summary.json", "markers.csv", "*.png", "vtk")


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


class BreatheConfig(ModelConfig):
    """The whole breathing study. The muscles' breath timing follows `protocol` (one source)."""

    mesh: str = Field(default="default", description="coarse | default | fine | path to a mesh file")
    protocol: ProtocolConfig = Field(default_factory=ProtocolConfig)

    @model_validator(mode="after")
    def _timing_from_protocol(self):
        timing = BreathTiming(start_s=self.protocol.t_settle, breath_s=self.protocol.breathe_ms * 1e-3,
                              inspiratory_fraction=self.protocol.inspiratory_fraction)
        if self.muscles.timing != timing:
            if self.muscles.timing != BreathTiming():
                raise ValueError("set the breath timing under [protocol] (settle_ms, breathe_ms, "
                                 "inspiratory_fraction), not under [muscles.timing]")
            object.__setattr__(self, "muscles", self.muscles.model_copy(update={"timing": timing}))
        return self


class Interrupted(RuntimeError):
    """The run was stopped on purpose (stop_at_step) after writing a checkpoint."""


def _vtk_times(p: ProtocolConfig) -> list[float]:
    ts = [p.t_settle * (k + 1) / p.vtk_frames_settle for k in range(p.vtk_frames_settle)] if p.settle_ms else []
    ts = ([0.0] if p.vtk_frames_settle else []) + ts
    tb = p.breathe_ms * 1e-3
    ts += [p.t_settle + tb * (k + 1) / p.vtk_frames_breathe for k in range(p.vtk_frames_breathe)]
    return sorted(set(round(t, 9) for t in ts))


def load_study_mesh(name: str):
    """The mesh of the study: a shipped resolution or a file (clear error if missing)."""
    from ..io.meshes import load_mesh, resolve_mesh

    path = resolve_mesh(name)
    return load_mesh(path), Path(path)


def run_breathe(cfg: BreatheConfig, out: str | Path, *, resume: bool = False, overwrite: bool = False,
                progress=None, stop_at_step: int | None = None, write_outputs: bool = True) -> dict:
    """Run the study into folder `out`; returns the summary (also written as summary.json).

    resume: continue from the folder's checkpoint; overwrite: delete the folder's old results
    first (a folder that holds a run takes one of the two). The folder is locked for the run.
    progress: optional callable(dict) called every check with time, step, stage, steps/s, energy.
    stop_at_step: for tests, raise Interrupted after checkpointing at this step.
    """
    mesh, mesh_path = load_study_mesh(cfg.mesh)
    check_parts(mesh, ["soft_tissue", "mattress"], str(mesh_path))
    run = RunFolder(out)
    with sigterm_as_interrupt(), run.open({**cfg.to_dict(), "mesh_file": str(mesh_path)}, resume=resume,
                                          overwrite=overwrite, outputs=OUTPUTS):
        return _run_study(cfg, mesh, run, resume, progress, stop_at_step, write_outputs)


def _checkpoint_spec(s) -> dict:
    """Names, shapes and dtypes a checkpoint of this run must have: the solver's (from a fresh
    checkpoint of it) and the study's marker histories and node snapshots."""
    spec = array_spec(s.checkpoint())
    spec.update({"history_t": ((None,), "<f8"), "history_x": ((None, len(MARKERS), 3), "<f8"),
                 "history_v": ((None,), "<f8")})
    x = s.positions()
    for k in ("settled", "end_inspiration"):
        spec[f"snap_{k}"] = (x.shape, x.dtype.str)
    return spec


def _run_study(cfg: BreatheConfig, mesh, run: RunFolder, resume: bool, progress, stop_at_step,
               write_outputs: bool) -> dict:
    """The study in an opened (locked) run folder."""
    mk_nodes = marker_nodes(mesh)
    normals = marker_normals(mesh)
    asm = assemble(mesh, cfg, activation_max=cfg.protocol.activation_scale)  # A(t) <= 1, times the scale
    mesh = asm.mesh  # with the accessory muscles when configured (appended nodes and springs)
    s, p = asm.solver, cfg.protocol
    ids = np.array([mk_nodes[m] for m in MARKERS])
    hist_t: list[float] = []
    hist_x: list[np.ndarray] = []
    hist_v: list[float] = []  # lung volume [m^3], NaN while settling (end-inspiration: its maximum)
    lung_tets = (mesh.tet_nodes[mesh.tet_part == mesh.part_id("lung")] if "lung" in mesh.part_names
                 else np.zeros((0, 4), np.int64))
    rest_set = False
    snap = {"settled": None, "end_inspiration": None, "ei_key": -np.inf}  # key: lung volume (or marker 1)
    vtk = None
    if write_outputs:
        from ..io.vtk import VtkSeries

        # the segmented cartilage's tets are drawn too (part 'cartilage', von Mises 0: they move
        # rigidly with their segments; the beam joints carry the cartilage's stress)
        n_cart = len(asm.cartilage_tets)
        cart_id = mesh.part_id("cartilage") if n_cart else 0
        vtk = VtkSeries(run.path / "vtk", "thorax", np.concatenate([asm.model.tet_nodes, asm.cartilage_tets]),
                        cell_data={"part_id": np.r_[asm.model.tet_part, np.full(n_cart, cart_id)].astype(np.int32)},
                        line_nodes=mesh.spring_nodes if mesh.n_springs else None)
    ck = (run.load_checkpoint(_checkpoint_spec(s), optional=("snap_settled", "snap_end_inspiration"))
          if resume else None)
    prior_wall, prior_steps, segments = 0.0, 0, 1
    if ck is not None:
        arrays, info = ck
        s.restore(arrays)
        hist_t = list(arrays["history_t"])
        hist_x = list(arrays["history_x"])
        hist_v = list(arrays["history_v"]) if "history_v" in arrays else []
        rest_set = bool(info["rest_set"])
        for k in ("settled", "end_inspiration"):
            if f"snap_{k}" in arrays:
                snap[k] = arrays[f"snap_{k}"]
        snap["ei_key"] = float(info.get("ei_key", -np.inf))
        snap["settling"] = info.get("settling")
        # compute time of the earlier segments, up to their last checkpoint (work done after it is
        # repeated here, so it is not counted twice)
        prior_wall, prior_steps = float(info.get("wall_s", 0.0)), int(info.get("steps_run", s.state.step))
        segments = int(info.get("segments", 1)) + 1
        if vtk is not None:
            # the frames up to the checkpoint stay (the one at its very time included: the
            # resumed run does not rewrite it); later ones were written after the checkpoint
            vtk.truncate_after(s.state.time, tol_s=0.25 * s.dt)
    elif vtk is not None:
        vtk.truncate_after(-np.inf)  # a fresh run writes every frame anew
    run.set_status("running", step=s.state.step, time_s=s.state.time)
    x0 = asm.model.node_x0.astype(np.float64)

    def checkpoint():
        info = {"stage": "breathe" if rest_set else "settle", "step": s.state.step, "time_s": s.state.time,
                "rest_set": rest_set, "ei_key": float(snap["ei_key"]),
                "wall_s": prior_wall + time.perf_counter() - wall0,
                "steps_run": prior_steps + s.state.step - step0, "segments": segments,
                "settling": snap.get("settling")}
        arrays = s.checkpoint()
        for k in ("settled", "end_inspiration"):
            if snap[k] is not None:
                arrays[f"snap_{k}"] = snap[k]
        arrays["history_t"] = np.asarray(hist_t, np.float64)
        arrays["history_x"] = np.asarray(hist_x, np.float64).reshape(-1, len(MARKERS), 3)
        arrays["history_v"] = np.asarray(hist_v, np.float64)
        run.save_checkpoint(arrays, info)

    def write_frame():
        if vtk is None:
            return
        x = s.positions().astype(np.float64)
        pd = {"displacement_m": x - x0, "velocity_m_s": s.velocities().astype(np.float64)}
        if asm.contact is not None:
            pd["contact_pressure_Pa"] = asm.contact.node_pressure()
        for iface in asm.interfaces:  # how far each sliding node has slid from its partner
            slip = np.zeros_like(x)
            slip[iface.slave_nodes] = iface.slip()
            pd["interface_slip_m"] = slip
        cd = {"von_mises_Pa": np.r_[s.tets.von_mises(), np.zeros(n_cart, np.float32)]}
        ld = {}
        if asm.muscles is not None:
            o = asm.muscles.outputs()
            ld = {"muscle_activation": o["muscle_activation"], "muscle_force_N": o["muscle_force"]}
        vtk.write(s.state.time, x, pd, cell_data=cd, line_data=ld)

    # frame k of the series is the k-th frame time, so the frames still to write follow the ones
    # kept. (Matching times instead lost a frame: the frame due at a grid time is written up to a
    # step later, at the checkpoint's time, which then lies past the grid time.) Frame times more
    # than a step before the checkpoint were due before it: a series that lacks them was not
    # written then (an earlier segment without outputs), and they are not made up now.
    frames = _vtk_times(p)[len(vtk.frames):] if vtk is not None else _vtk_times(p)
    frames = [t for t in frames if t >= s.state.time - (1.5 * s.dt if ck is not None else 1e-9)]
    # marker samples on the fixed grid k * history_every_ms: a resumed run then samples at the same
    # steps as an uninterrupted one (the last sample's time + the interval lands a step later when
    # the sample was taken just past its grid point)
    hist_every = p.history_every_ms * 1e-3
    next_hist = len(hist_t) * hist_every
    # checkpoints on the grid k * checkpoint_every_ms too: a resumed run checkpoints where an
    # uninterrupted one does, and with the frames, which share the grid points
    ck_every = p.checkpoint_every_ms * 1e-3
    next_ck = (np.floor(s.state.time / ck_every + 1e-9) + 1) * ck_every
    act_dt = p.activation_update_ms * 1e-3
    act_cell = None  # the activation grid cell last set
    if not rest_set:
        s.damping_per_s = p.settle_damping_per_s
    wall0, step0 = time.perf_counter(), s.state.step
    last_report = wall0
    try:
        while s.state.time < p.t_end - 1e-12:
            t = s.state.time
            breathing = t >= p.t_settle - 1e-12
            if frames and t >= frames[0] - 1e-9:
                write_frame()
                frames.pop(0)
            if t >= next_hist - 1e-12:
                xs = s.positions()
                hist_t.append(t)
                hist_x.append(xs[ids].astype(np.float64))
                # the lung volume only picks end-inspiration (markers.breath_amplitudes), so the
                # settling samples skip it (NaN): 1000 fewer volume sums, about 0.4 s on coarse
                vol = lung_volume(xs, lung_tets) if breathing else float("nan")
                hist_v.append(vol)
                next_hist = len(hist_t) * hist_every
                if rest_set and snap["settled"] is not None:  # keep the state at end-inspiration
                    key = vol if np.isfinite(vol) else float((xs[ids[0]] - snap["settled"][ids[0]]) @ normals["1"])
                    if key > snap["ei_key"]:
                        snap["ei_key"], snap["end_inspiration"] = key, xs.copy()
            if breathing and not rest_set:
                # static balance at the end of settling, from its last step (Solver.equilibrium)
                snap["settling"] = s.equilibrium().as_dict()
                if asm.muscles is not None:
                    asm.muscles.set_rest_lengths_from_current()
                if asm.supports is not None:  # the body beyond the cuts (assemble.BoundaryConfig)
                    asm.supports.engage()
                for iface in asm.interfaces:  # a bonded settling: the interfaces slide from now
                    iface.set_sliding(True)
                rest_set = True
                snap["settled"] = s.positions().copy()
                s.damping_per_s = p.breathe_damping_per_s
                s.rebase_energy()
            # A(t) on a fixed grid (independent of how the run is chunked, so a resumed run sets the
            # same values): the value at the start of the grid cell that holds t, set when the cell
            # changes (settling is cell -1: no activation)
            cell = np.floor((t - p.t_settle) / act_dt + 1e-9) if breathing else -1.0
            if cell != act_cell:
                t_cell = p.t_settle + cell * act_dt
                if asm.muscles is not None:
                    a = (asm.schedule.values(t_cell) * p.activation_scale if breathing
                         else np.zeros(asm.muscles.n_sets))
                    asm.muscles.set_activation_values(a)
                if asm.diaphragm is not None:  # Pdi on the same grid (model.diaphragm)
                    asm.diaphragm.set_pdi(float(activation_curve(cfg.diaphragm.curve, cfg.muscles.timing, t_cell))
                                          * cfg.diaphragm.pdi_kPa * 1e3 if breathing else 0.0)
            act_cell = cell
            stage_end = p.t_settle if not breathing else p.t_end
            if t + s.dt > stage_end:
                saved = s.dt
                s.dt = max(stage_end - t, 1e-9)
                s.advance(1)
                s.dt = saved
            else:
                # step in chunks up to the next event (frame, sample, checkpoint, activation grid
                # point, stage end); a chunk ends at the solver's next step re-estimate at the
                # latest, so dt is constant inside it and the chunk cannot pass its horizon
                horizon = min(stage_end, next_hist, next_ck, frames[0] if frames else np.inf,
                              p.t_settle + (cell + 1) * act_dt if breathing else np.inf)
                every = s.cfg.dt_update_every
                n = max(1, min(int((horizon - t) / s.dt + 1e-9), every - s.state.step % every))
                if stop_at_step is not None:
                    n = max(1, min(n, stop_at_step - s.state.step))
                s.advance(n)
            if stop_at_step is not None and s.state.step >= stop_at_step:
                checkpoint()
                raise Interrupted(f"stopped at step {s.state.step} (t = {s.state.time * 1e3:.2f} ms)")
            if s.state.time >= next_ck - 1e-12:
                checkpoint()
                next_ck += ck_every
            now = time.perf_counter()
            if progress is not None and (now - last_report > 0.25 or s.state.time >= p.t_end - 1e-12):
                last_report = now
                rep = s.last_energy
                progress({"time_s": s.state.time, "t_end_s": p.t_end, "step": s.state.step,
                          "stage": "breathe" if rest_set else "settle",
                          "steps_per_s": (s.state.step - step0) / max(now - wall0, 1e-9),
                          "energy_error": rep.error if rep else 0.0})
        # the final sample and frame
        hist_t.append(s.state.time)
        hist_x.append(s.positions()[ids].astype(np.float64))
        hist_v.append(lung_volume(s.positions(), lung_tets))
        if frames:
            write_frame()
    except KeyboardInterrupt as err:  # Ctrl-C, or SIGTERM (signals.Terminated)
        checkpoint()
        run.set_status("stopped", step=s.state.step, time_s=s.state.time,
                       by=getattr(err, "signal_name", "SIGINT"))
        raise
    except Interrupted:
        run.set_status("stopped", step=s.state.step, time_s=s.state.time)
        raise
    except Exception as err:
        run.set_status("failed", step=s.state.step, time_s=s.state.time, error=str(err))
        raise
    wall = time.perf_counter() - wall0
    checkpoint()
    summary = summarise(cfg, asm, np.array(hist_t), np.array(hist_x), normals, prior_wall + wall,
                        prior_steps + s.state.step - step0, lung_v=np.array(hist_v) if len(lung_tets) else None)
    summary["timing"]["segments"] = segments  # 1, or 1 + the number of resumes
    summary["settling"] = snap.get("settling")  # residual_force_ratio, support_to_weight, ...
    if write_outputs:
        from .outputs import write_breathe_outputs

        write_breathe_outputs(run, summary, np.array(hist_t), np.array(hist_x), asm, snap)
    run.set_status("finished", step=s.state.step, time_s=s.state.time)
    return summary


def summarise(cfg: BreatheConfig, asm, times, history, normals, wall_s: float, steps: int,
              lung_v=None) -> dict:
    """summary.json content: markers, comparison, timing, energy, mesh counts, mass scaling."""
    p = cfg.protocol
    amps, t_ei = breath_amplitudes(times, history, normals, p.t_settle, lung_volume=lung_v)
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
        "t_settle_s": p.t_settle,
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
