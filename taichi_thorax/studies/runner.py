"""The stage runner: one loop for every study (breathe, ribs, and what calls them: convergence,
parameter studies).

A study is a list of `Stage`s on one time line, each with the `Control` it sets (on a fixed time
grid, once, or every step) and its one-off actions on entry, plus a `Recorder` that samples,
writes frames and keeps its own state in the checkpoints. The runner steps the solver in chunks
up to the next event (a stage's end, a control grid point, a sample, a frame, a checkpoint, the
solver's next step re-estimate), so that dt is constant inside a chunk; every event time lies on
a fixed grid from t = 0 (k * interval), so a resumed run samples, checkpoints and sets controls at
the same steps as an uninterrupted one. The run folder (io.runs.RunFolder) gets the checkpoints
and the status: running, then stopped (Ctrl-C, SIGTERM, `stop_at_step`), failed or finished.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..io.checkpoint import array_spec
from ..solver.control import Control

EPS_T = 1e-12  # [s] two times closer than this are the same instant


class Interrupted(RuntimeError):
    """The run was stopped on purpose (stop_at_step) after writing a checkpoint."""


@dataclass(frozen=True)
class Stage:
    """One stage from t_start_s to t_end_s [s].

    control(t) -> Control: what the stage sets, evaluated at the start of each control cell.
    control_every_s: the control grid [s] from t_start_s (the control is held between its
        points); None: set once, on entering the stage (and again on resuming inside it);
        0: every step.
    on_enter(): one-off actions when the run first reaches the stage (not when it resumes
        inside it); they run before the stage's first control.
    """

    name: str
    t_start_s: float
    t_end_s: float
    control: Callable[[float], Control]
    control_every_s: float | None = None
    on_enter: Callable[[], None] | None = None


class Recorder:
    """What a study records; the default records nothing. sample(t, stage) runs at every
    multiple of `sample_every_s` and once more at the end (final=True); frame(t) at each of `frame_times`;
    `arrays()`/`info()` go into each checkpoint and come back through `restore` on resume, with
    `array_spec()` the names, shapes and dtypes a checkpoint must have (io.checkpoint)."""

    sample_every_s: float = math.inf
    frame_times: tuple[float, ...] = ()

    def sample(self, t: float, stage: Stage, final: bool = False) -> None:
        pass

    def frame(self, t: float) -> None:
        pass

    def frames_written(self) -> int:
        return 0

    def prepare_frames(self, t_resume: float | None) -> None:
        """Drop the frames after a resumed run's checkpoint time (None: a fresh run, drop all)."""

    def arrays(self) -> dict[str, np.ndarray]:
        return {}

    def info(self) -> dict:
        return {}

    def array_spec(self) -> dict:
        return {}

    def optional_arrays(self) -> tuple[str, ...]:
        return ()

    def restore(self, arrays: dict[str, np.ndarray], info: dict) -> None:
        pass


def report_phase(progress, name: str) -> None:
    """Tell a `progress` callable (as StageRunner calls it) which set-up phase runs now, so a
    progress bar names it during the seconds before the first step (assembling, compiling)."""
    if progress is not None:
        progress({"time_s": 0.0, "t_end_s": 0.0, "step": 0, "stage": name, "steps_per_s": 0.0,
                  "energy_error": 0.0})


@dataclass
class RunResult:
    """wall_s: compute time of the whole run over its segments [s]; steps: the steps they took;
    segments: 1 + the number of resumes."""

    wall_s: float
    steps: int
    segments: int


class StageRunner:
    """Run `stages` on `solver` with `recorder`, checkpointing into `run` every checkpoint_every_s
    (None: no checkpoints; run None: no folder). progress(dict) is called about 4 times a second;
    stop_at_step (tests): checkpoint and raise Interrupted at that step."""

    def __init__(self, solver, stages: list[Stage], recorder: Recorder | None = None, run=None, *,
                 checkpoint_every_s: float | None = None, progress=None, stop_at_step: int | None = None):
        if not stages:
            raise ValueError("StageRunner needs at least one stage")
        self.s, self.stages = solver, list(stages)
        self.rec = recorder or Recorder()
        self.run_folder, self.ck_every = run, checkpoint_every_s
        self.progress, self.stop_at_step = progress, stop_at_step
        self.t_end = self.stages[-1].t_end_s
        self.entered = -1          # the last stage whose on_enter ran
        self.n_samples = 0
        self.final_sampled = False  # the end's sample is taken once, also over a resume
        self.prior_wall, self.prior_steps, self.segments = 0.0, 0, 1

    # ----------------------------------------------------------------- checkpoints
    def checkpoint_spec(self) -> dict:
        spec = array_spec(self.s.checkpoint())
        spec.update(self.rec.array_spec())
        return spec

    def resume(self) -> bool:
        """Load the folder's checkpoint if it has one (checked against the run's config and
        shapes); returns whether it did."""
        ck = self.run_folder.load_checkpoint(self.checkpoint_spec(), optional=self.rec.optional_arrays())
        if ck is None:
            return False
        arrays, info = ck
        self.s.restore(arrays)
        self.entered = int(info["stage_entered"])
        self.n_samples = int(info["samples"])
        # compute time of the earlier segments, up to their last checkpoint (work done after it
        # is repeated now, so it is not counted twice)
        self.prior_wall, self.prior_steps = float(info["wall_s"]), int(info["steps_run"])
        self.segments = int(info["segments"]) + 1
        self.final_sampled = bool(info.get("final_sampled", False))
        self.rec.restore(arrays, info)
        return True

    def checkpoint(self) -> None:
        if self.run_folder is None or self.ck_every is None:
            return
        s = self.s
        info = {"stage": self.stages[max(self.entered, 0)].name, "stage_entered": self.entered,
                "step": s.state.step, "time_s": s.state.time, "samples": self.n_samples,
                "wall_s": self.prior_wall + time.perf_counter() - self._wall0,
                "steps_run": self.prior_steps + s.state.step - self._step0, "segments": self.segments,
                "final_sampled": self.final_sampled,
                **self.rec.info()}
        self.run_folder.save_checkpoint({**s.checkpoint(), **self.rec.arrays()}, info)

    def _status(self, state: str, **extra) -> None:
        if self.run_folder is not None:
            self.run_folder.set_status(state, step=self.s.state.step, time_s=self.s.state.time, **extra)

    # ----------------------------------------------------------------- the loop
    def run(self, resumed: bool = False) -> RunResult:
        """Step to the last stage's end. Ctrl-C/SIGTERM: checkpoint, status 'stopped', re-raise."""
        s = self.s
        self.rec.prepare_frames(s.state.time if resumed else None)
        self._frames = self._frames_left(resumed)
        self._wall0, self._step0 = time.perf_counter(), s.state.step
        self._status("running")
        try:
            self._loop()
            if not self.final_sampled:  # a finished run resumed again has it already
                self.rec.sample(s.state.time, self._stage_at(s.state.time)[1], final=True)
                self.final_sampled = True
            if self._frames:
                self.rec.frame(s.state.time)
        except KeyboardInterrupt as err:  # Ctrl-C, or SIGTERM (signals.Terminated)
            self.checkpoint()
            self._status("stopped", by=getattr(err, "signal_name", "SIGINT"))
            raise
        except Interrupted:
            self._status("stopped")
            raise
        except Exception as err:
            self._status("failed", error=str(err))
            raise
        wall = time.perf_counter() - self._wall0
        self.checkpoint()
        return RunResult(self.prior_wall + wall, self.prior_steps + s.state.step - self._step0, self.segments)

    def _frames_left(self, resumed: bool) -> list[float]:
        """The frame times still to write. Frame k of a series is the k-th frame time, so those
        still due follow the ones kept; times more than a step before a checkpoint were due
        before it and are not made up now (an earlier segment without outputs)."""
        times = list(self.rec.frame_times)[self.rec.frames_written():]
        t = self.s.state.time
        return [f for f in times if f >= t - (1.5 * self.s.dt if resumed else 1e-9)]

    def _stage_at(self, t: float) -> tuple[int, Stage]:
        k = max([i for i, st in enumerate(self.stages) if t >= st.t_start_s - EPS_T], default=0)
        return k, self.stages[k]

    def _loop(self) -> None:
        s, every_ck = self.s, self.ck_every
        next_ck = (math.floor(s.state.time / every_ck + 1e-9) + 1) * every_ck if every_ck else math.inf
        last_cell, last_report = None, time.perf_counter()
        while s.state.time < self.t_end - EPS_T:
            t = s.state.time
            k, st = self._stage_at(t)
            self._events(t, st)
            for j in range(self.entered + 1, k + 1):
                if self.stages[j].on_enter is not None:
                    self.stages[j].on_enter()
                self.entered = j
            cell, t_cell, next_cell = self._control_cell(st, t)
            if (k, cell) != last_cell:
                s.set_control(st.control(t_cell))
                last_cell = (k, cell)
            self._advance(t, st, next_cell, next_ck)
            if self.stop_at_step is not None and s.state.step >= self.stop_at_step:
                self.checkpoint()
                raise Interrupted(f"stopped at step {s.state.step} (t = {s.state.time * 1e3:.2f} ms)")
            if s.state.time >= next_ck - EPS_T:
                self.checkpoint()
                next_ck += every_ck
            now = time.perf_counter()
            if self.progress is not None and (now - last_report > 0.25 or s.state.time >= self.t_end - EPS_T):
                last_report = now
                self._report(st, now)

    def _events(self, t: float, st: Stage) -> None:
        """The frame and the sample due at t, in that order."""
        if self._frames and t >= self._frames[0] - 1e-9:
            self.rec.frame(t)
            self._frames.pop(0)
        if t >= self.n_samples * self.rec.sample_every_s - EPS_T:
            self.rec.sample(t, st)
            self.n_samples += 1

    def _control_cell(self, st: Stage, t: float) -> tuple[float, float, float]:
        """(cell id, its start time, the next cell's start) of the stage's control grid at t."""
        if st.control_every_s is None:
            return 0.0, st.t_start_s, math.inf
        if st.control_every_s == 0:
            return float(self.s.state.step), t, math.inf
        cell = math.floor((t - st.t_start_s) / st.control_every_s + 1e-9)
        return float(cell), st.t_start_s + cell * st.control_every_s, st.t_start_s + (cell + 1) * st.control_every_s

    def _advance(self, t: float, st: Stage, next_cell: float, next_ck: float) -> None:
        """One chunk of steps up to the next event (one step when the control is set every step;
        a shortened step to land on the stage's end)."""
        s = self.s
        if t + s.dt > st.t_end_s:
            s.advance(1, dt=max(st.t_end_s - t, 1e-9))
            return
        if st.control_every_s == 0:
            s.advance(1)
            return
        horizon = min(st.t_end_s, self.n_samples * self.rec.sample_every_s, next_ck,
                      self._frames[0] if self._frames else math.inf, next_cell)
        every = s.cfg.dt_update_every
        n = max(1, min(int((horizon - t) / s.dt + 1e-9), every - s.state.step % every))
        if self.stop_at_step is not None:
            n = max(1, min(n, self.stop_at_step - s.state.step))
        s.advance(n)

    def _report(self, st: Stage, now: float) -> None:
        s = self.s
        rep = s.last_energy
        self.progress({"time_s": s.state.time, "t_end_s": self.t_end, "step": s.state.step, "stage": st.name,
                       "steps_per_s": (s.state.step - self._step0) / max(now - self._wall0, 1e-9),
                       "energy_error": rep.error if rep else 0.0})
