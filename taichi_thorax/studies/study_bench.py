"""`thorax bench --study MESH`: the breathing study's step, phase by phase.

The real assembly of a preset (physiological by default) on MESH is settled once, as the study
settles it, and the settled state is kept in a checkpoint (`FOLDER/settled.npz`, checked against
the config, the mesh file's content and the arrays on reuse; a stale or damaged one is settled
again). From it the bench runs the first `steps` steps of the breath, each time from the same
settled state:

1. once untimed, to compile every kernel (Taichi compiles at the first launch; the warm-up reaches
   a check and a stable-step re-estimate);
2. as the study runs them (the stage runner, its recorder's samples and the controls), each
   followed by the tets alone for the same number of steps on the same state (their forces, the
   node gather and the integration, as `thorax bench` times them on a box), in `rounds`
   alternating pairs: `step_s` and `tet_pass_s` are the medians, `ratio` the median of the
   pairs' ratios (machines here are noisy: a pair shares its conditions);
3. once more with `Solver.clock` on (solver.clock.PhaseClock): each phase's time per step,
   the host's share (the loop, the samples, the controls) as the rest of that run's time.

The clock synchronises after every phase, so the profiled run (`profiled_step_s`) differs a
little from step 2's; on the CPU backend kernels run synchronously and the difference is the
clock's own overhead and the machine's noise.
"""
from __future__ import annotations

import hashlib
import math
import time
from pathlib import Path

import numpy as np

from ..errors import ThoraxError
from ..io.checkpoint import CheckpointError, array_spec, config_hash, read_checkpoint, write_checkpoint


def _key(cfg, mesh_path: Path) -> str:
    """What a settled checkpoint is valid for: the resolved config and the mesh file's bytes."""
    from .breathe import folder_config

    digest = hashlib.sha256(Path(mesh_path).read_bytes()).hexdigest()
    return config_hash({**folder_config(cfg, mesh_path), "mesh_sha256": digest})


def _recorder(asm, cfg, volumes=None):
    """The study's recorder of `asm` (breathe_record.BreatheRecorder, no VTK frames)."""
    from .breathe_record import BreatheRecorder
    from .markers import MARKERS, marker_nodes, marker_normals

    ids = marker_nodes(asm.mesh)
    return BreatheRecorder(asm, cfg.protocol, marker_normals(asm.mesh), [ids[m] for m in MARKERS], volumes=volumes)


def _settled(asm, cfg, folder: Path, key: str, progress) -> tuple[dict, bool]:
    """The settled solver arrays: from FOLDER/settled.npz when it fits, else by settling now
    (written atomically). Returns (arrays, reused)."""
    from .breathe import breathe_stages
    from .runner import StageRunner

    path = folder / "settled.npz"
    spec = array_spec(asm.solver.checkpoint())
    if path.exists():
        try:
            arrays, _ = read_checkpoint(path, key, spec)
            return arrays, True
        except CheckpointError as err:
            if progress is not None:
                progress(f"{path}: {err}; settling again")
    rec = _recorder(asm, cfg)
    settle = [st for st in breathe_stages(cfg, asm, rec) if st.name == "settle"]
    if settle:
        StageRunner(asm.solver, settle, rec).run()
    arrays = asm.solver.checkpoint()
    folder.mkdir(parents=True, exist_ok=True)
    write_checkpoint(path, arrays, {"time_s": asm.solver.state.time, "step": asm.solver.state.step}, key)
    return arrays, False


def _breath(asm, cfg, settled: dict, steps: int, clock=None, volumes=None) -> tuple[float, int, object]:
    """(wall time [s] per step, steps taken, the recorder's SampleVolumes) of the breath's first
    `steps` steps from the settled state, run by the stage runner with the study's recorder and
    controls (`clock`: time the phases; volumes: an earlier run's, so its kernel is not compiled
    inside the timed steps)."""
    from .breathe import breathe_stages
    from .runner import Stage, StageRunner

    s = asm.solver
    s.restore(settled)
    rec = _recorder(asm, cfg, volumes)
    stage = next(st for st in breathe_stages(cfg, asm, rec) if st.name == "breathe")
    step0, t0 = s.state.step, s.state.time
    # a stage cut to `steps` steps of the current size; the runner lands on its end
    cut = Stage(stage.name, stage.t_start_s, t0 + (steps - 0.5) * s.dt, stage.control, stage.control_every_s,
                stage.on_enter)
    runner = StageRunner(s, [cut], rec)
    # the samples fall on the study's grid from t = 0, as in a run that settled on its own
    runner.n_samples = int(math.ceil(t0 / rec.sample_every_s - 1e-9))
    s.clock = clock
    try:
        wall = time.perf_counter()
        runner.run()
        wall = time.perf_counter() - wall
    finally:
        s.clock = None
    if not np.all(np.isfinite(s.positions())):
        raise ThoraxError(f"bench --study: the state became non-finite within {s.state.step - step0} steps")
    n = s.state.step - step0
    return wall / max(n, 1), n, rec.volumes


def _tet_pass(asm, settled: dict, steps: int) -> float:
    """Wall time [s] per step of the tets alone on the settled state: forces, node gather and
    integration (the passes `thorax bench` times on a box)."""
    import taichi as ti

    s = asm.solver
    s.restore(settled)
    dt, alpha = s.dt, s.damping_per_s

    def one():
        s.tets.forces(dt, False)
        s.tets.gather_node_forces()
        s.integrator.integrate(dt, dt, alpha, False)

    for _ in range(3):  # compiled already, but the first launches warm the caches
        one()
    ti.sync()
    t0 = time.perf_counter()
    for _ in range(steps):
        one()
    ti.sync()
    wall = time.perf_counter() - t0
    s.restore(settled)
    return wall / steps


def run_study_bench(cfg, folder: str | Path, steps: int = 1000, progress=None, rounds: int = 3) -> dict:
    """Profile `steps` breath steps of the study of `cfg` (a BreatheConfig) on its mesh; the
    settled state is kept in `folder`. step_s and tet_pass_s are the medians of `rounds`
    alternating pairs, ratio the median of the pairs' ratios. Returns the figures (the caller
    has initialised Taichi)."""
    import taichi as ti

    from ..solver.clock import PhaseClock
    from .assemble import assemble
    from .breathe import load_study_mesh

    if steps < 10:
        raise ThoraxError(f"bench --study: steps must be at least 10, got {steps}")
    mesh, mesh_path = load_study_mesh(cfg.mesh)
    folder = Path(folder)
    say = progress or (lambda msg: None)
    say(f"assembling {mesh_path.name}")
    asm = assemble(mesh, cfg, activation_max=cfg.protocol.activation_scale)
    say(f"settled state: {folder / 'settled.npz'}")
    settled, reused = _settled(asm, cfg, folder, _key(cfg, mesh_path), progress)
    sc = asm.solver.cfg  # the warm-up reaches a check and a step re-estimate: all kernels compiled
    warm = max(sc.check_every, sc.dt_update_every) + 1
    say(f"compiling and warming up ({warm} steps)")
    _, _, volumes = _breath(asm, cfg, settled, warm)
    pairs = []  # (step_s, tet_pass_s) in alternating pairs: the ratio holds on a noisy machine
    for r in range(rounds):
        say(f"timing {steps} breath steps and the tets alone ({r + 1}/{rounds})")
        step_r, taken, _ = _breath(asm, cfg, settled, steps, volumes=volumes)
        pairs.append((step_r, _tet_pass(asm, settled, taken)))
    say("timing the phases")
    clock = PhaseClock()
    profiled_s, n_profiled, _ = _breath(asm, cfg, settled, steps, clock, volumes)
    step_s, tet_s = (float(np.median([p[k] for p in pairs])) for k in (0, 1))
    phases = {k: v / n_profiled for k, v in clock.seconds.items()}
    phases["host"] = max(profiled_s - sum(phases.values()), 0.0)
    cfg_ti = ti.lang.impl.current_cfg()
    return {
        "study": str(cfg.mesh), "mesh_file": str(mesh_path), "arch": str(cfg_ti.arch).split(".")[-1],
        "threads": int(cfg_ti.cpu_max_num_threads), "n_nodes": int(asm.model.n_nodes),
        "n_tets": int(asm.model.n_tets), "steps": int(taken), "dt_s": float(asm.solver.dt),
        "step_s": step_s, "tet_pass_s": tet_s, "ratio": float(np.median([a / b for a, b in pairs])),
        "pairs_s": [list(p) for p in pairs], "profiled_step_s": profiled_s,
        "phases_s": dict(sorted(phases.items(), key=lambda kv: -kv[1])),
        "settled_checkpoint": str(folder / "settled.npz"), "settled_reused": reused,
    }
