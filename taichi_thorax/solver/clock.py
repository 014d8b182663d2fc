"""Per-phase wall time of the explicit step (`Solver.clock`), for `thorax bench --study`."""
from __future__ import annotations

import time

import taichi as ti


class PhaseClock:
    """Wall time [s] per phase of the step (`Solver.clock`; thorax bench --study). Each mark
    synchronises the device and charges the time since the last start or mark to its phase, so a
    phase holds its kernels' launches, their execution and the host work between them. Off
    (Solver.clock None) the step makes no synchronisation of its own."""

    def __init__(self):
        self.seconds: dict[str, float] = {}  # phase -> total [s]
        self._t = 0.0

    def start(self) -> None:
        ti.sync()
        self._t = time.perf_counter()

    def mark(self, phase: str) -> None:
        ti.sync()
        t = time.perf_counter()
        self.seconds[phase] = self.seconds.get(phase, 0.0) + t - self._t
        self._t = t
