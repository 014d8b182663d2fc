"""Throughput benchmark: tet force + gather + integration on a structured box under gravity.

The box is a column 0.2 m tall (X) and 0.1 m wide, clamped at its base, of soft-tissue-like
solid (E 10 kPa, nu 0.45, 1100 kg/m^3), whatever its tet count: its own weight compresses the
base by about 22 % (rho g H / E), and the first oscillation by at most twice that, so the
problem stays physical for any number of steps (a column that grew with the tet count, 0.38 m
of 10 mm cells at 100k tets, was compressed 41 % and inverted in the first overshoot).

The figure is tet-steps per second: tetrahedron force updates per second, the node gather and
integration of the same steps included. Quote it as a ratio against
../shared/tools/naive_tet_reference.py run in the same shell (machines here are noisy).
"""
from __future__ import annotations

import resource
import time

import numpy as np


COLUMN_SIZE_M = (0.2, 0.1, 0.1)  # [m] X (up), Y, Z


def box_cells_for(n_tets: int) -> tuple[int, int, int]:
    """Cells (nx, ny, nz) with aspect 2:1:1 giving about n_tets tets (6 per cell)."""
    c = max(1, round((n_tets / 12) ** (1 / 3)))
    return 2 * c, c, c


def peak_memory_mb() -> float:
    """Peak resident memory of this process [MB] (ru_maxrss is in kB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_mesh(n_tets: int):
    """The benchmark's column: about n_tets tets, always COLUMN_SIZE_M in size."""
    from ..geometry.box import box_mesh

    return box_mesh(*box_cells_for(n_tets), COLUMN_SIZE_M)


def time_steps(solver, steps: int, warmup: int = 0) -> float:
    """Wall time [s] of `steps` solver steps after `warmup` untimed ones (kernels synchronised)."""
    import taichi as ti

    for _ in range(warmup):
        solver.step()
    ti.sync()
    t0 = time.perf_counter()
    for _ in range(steps):
        solver.step()
    ti.sync()
    return time.perf_counter() - t0


def run_bench(n_tets: int = 100_000, steps: int = 500, warmup: int = 20) -> dict:
    """Run the benchmark and return its figures (the caller has initialised Taichi with its arch
    and threads)."""
    import taichi as ti

    from ..model.build import build_model
    from ..model.materials import NeoHookean
    from ..solver.explicit import Solver, SolverConfig

    mesh = bench_mesh(n_tets)
    # Soft-tissue-like solid (E 10 kPa, nu 0.45), clamped at x = 0, gravity along -X.
    model = build_model(mesh, {"box": NeoHookean(E_pa=1e4, nu=0.45, rho_kg_m3=1100.0)},
                        fixed_nodes=mesh.node_sets["xmin"])
    solver = Solver(model, SolverConfig(damping_per_s=1.0, check_every=10**6))
    elapsed = time_steps(solver, steps, warmup)
    x = solver.positions()
    if not np.all(np.isfinite(x)):
        from ..errors import ThoraxError

        raise ThoraxError(f"bench: the box's state became non-finite within {steps} steps (dt {solver.dt:.3g} s)")
    top = mesh.node_sets["xmax"]
    rate = model.n_tets * steps / elapsed
    cfg = ti.lang.impl.current_cfg()
    return {
        "arch": str(cfg.arch).split(".")[-1],
        "threads": int(cfg.cpu_max_num_threads),
        "n_nodes": model.n_nodes,
        "n_tets": model.n_tets,
        "steps": steps,
        "wall_s": elapsed,
        "tet_steps_per_s": rate,
        "M_tet_steps_per_s": rate / 1e6,
        "us_per_step": elapsed / steps * 1e6,
        "dt_s": solver.dt,
        "peak_memory_mb": peak_memory_mb(),
        "top_displacement_mm": float(np.mean(x[top, 0] - mesh.node_x[top, 0]) * 1e3),
    }
