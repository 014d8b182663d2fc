"""The breathing study from Python: load a mesh, edit the config, run it, read the results.

    python examples/api.py                      # the coarse mesh, a short settle and breath
    python examples/api.py MESH OUT             # any mesh file, any run folder

Every key of the config can be set this way (the same dotted keys as `thorax breathe --set`), and
each value is validated by the study's own model: a misspelt key or a value out of range raises
`ConfigError` naming the key. The run folder is a normal one (config.json, summary.json,
markers.csv, PNGs, VTK; `resume=True` continues it after a stop).
"""
from __future__ import annotations

import sys
from pathlib import Path

from taichi_thorax.config import with_values
from taichi_thorax.io.meshes import load_mesh, resolve_mesh
from taichi_thorax.solver import init_taichi
from taichi_thorax.studies.breathe import BreatheConfig, run_breathe


def main(mesh: str = "coarse", out: str = "runs/api-example", settle_ms: float = 500.0,
         breathe_ms: float = 600.0, **values) -> dict:
    init_taichi("cpu")  # once per process, at the entry point
    m = load_mesh(resolve_mesh(mesh))
    print(f"{mesh}: {m.n_nodes} nodes, {m.n_tets} tets, parts {list(m.part_names)}")
    cfg = with_values(BreatheConfig(), {
        "mesh": str(mesh),
        "protocol.settle_ms": settle_ms,            # [ms] shorter than the study's 2000 ms
        "protocol.breathe_ms": breathe_ms,          # [ms]
        "protocol.vtk_frames_settle": 1,
        "protocol.vtk_frames_breathe": 2,
        "materials.soft_tissue.E_pa": 9.0e3,        # [Pa] any material parameter
        **values,
    }, "examples/api.py")
    summary = run_breathe(cfg, Path(out), overwrite=True)
    print(f"{summary['timing']['steps']} steps in {summary['timing']['wall_s']:.1f} s; "
          f"lung volume rise {summary['lung_volume_rise_ml'] or 0:.1f} mL")
    for name, amp in summary["markers"].items():
        print(f"marker {name}: normal {amp['normal_mm']:+.2f} mm, tangential {amp['tangential_mm']:+.2f} mm")
    return summary


if __name__ == "__main__":
    main(*sys.argv[1:3])
