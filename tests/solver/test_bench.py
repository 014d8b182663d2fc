"""`thorax bench`'s problem stays physical for any step count: a supported column under its own
weight, which comes to rest near its static compression instead of inverting."""
import numpy as np
import pytest

from taichi_thorax.studies.bench import COLUMN_SIZE_M, bench_mesh, box_cells_for, run_bench


def test_bench_column_stays_physical_through_its_overshoot():
    """3000 steps of 1 ms: the first oscillations, where the old column inverted, are passed
    (`thorax bench --steps 20000` on 100k tets is the figure in docs/validation.md)."""
    r = run_bench(n_tets=3000, steps=3000, warmup=0)
    assert r["n_tets"] == 6 * np.prod(box_cells_for(3000))
    assert np.isfinite(r["tet_steps_per_s"]) and r["tet_steps_per_s"] > 0
    # self-weight of a clamped column: the top sinks by about the integral of rho g (H - x) / E over
    # the height, rho g H^2 / (2 E) = 21.6 mm for a laterally unconfined linear column; nu 0.45
    # and the clamped base make it stiffer, large strain softer: within a factor 2
    H = COLUMN_SIZE_M[0]
    linear = 1100.0 * 9.81 * H * H / (2 * 1e4) * 1e3
    assert -2.0 * linear < r["top_displacement_mm"] < -0.5 * linear


def test_bench_sizes_keep_the_column():
    """The column's size does not grow with the tet count (the load case stays the same)."""
    small, large = bench_mesh(3000), bench_mesh(100_000)
    assert large.n_tets > 10 * small.n_tets
    for m in (small, large):
        assert np.ptp(m.node_x, axis=0) == pytest.approx((0.2, 0.1, 0.1))
