"""Body-mattress contact: test scenes and the contact-cost benchmark (`thorax bench --contact`).

Frame of STUDY.md §1: the mattress lies in X in [0, thickness] on the rigid ground X = 0, its
free top at X = thickness; gravity along -X (supine).

`run_contact_bench` measures what the contact costs per step on a mattress of realistic size
(0.5 m wide (Y) x 1.0 m long (Z) x 0.1 m thick foam, default 2 cm elements) with a trunk-like
skin surface resting on it: a half elliptic-cylinder shell (semi-axes 0.17 m lateral, 0.11 m
antero-posterior, 0.6 m long, one element layer) whose outer surface is the skin, about 12k skin
nodes at the default 5 mm spacing. The figure is the time of the contact term (broad-phase
upkeep and rebuilds amortised, narrow phase, friction) per step, beside the whole step's time.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..geometry.box import box_mesh, merge_meshes
from ..geometry.mesh import TetMesh, orient_tets


def block_on_mattress(mattress_cells=(4, 8, 8), mattress_size=(0.05, 0.16, 0.16), block_cells=(3, 3, 3),
                      block_size=(0.06, 0.06, 0.06), gap_m: float = 0.002, block_offset=(0.003, 0.002)) -> TetMesh:
    """A foam mattress ('mattress', X in [0, t]) and a block ('block') above it by gap_m.

    The block is centred over the mattress in Y and Z, shifted by block_offset [m] so that its
    nodes do not line up with the mattress's (a generic non-matching interface). Node sets
    'mattress/xmin' (the ground side), 'mattress/xmax', 'block/xmin' (the block's bottom), ...
    """
    t, ly, lz = mattress_size
    m = box_mesh(*mattress_cells, size=mattress_size, part="mattress")
    bx, by, bz = block_size
    origin = (t + gap_m, 0.5 * (ly - by) + block_offset[0], 0.5 * (lz - bz) + block_offset[1])
    b = box_mesh(*block_cells, size=block_size, origin=origin, part="block")
    return merge_meshes(m, b)


def trunk_shell_mesh(spacing_m: float = 0.005, length_m: float = 0.6, semi_y_m: float = 0.17,
                     semi_x_m: float = 0.11, thickness_m: float = 0.01, layers: int = 1,
                     base_x_m: float = 0.1, z0_m: float = 0.2, y0_m: float = 0.25) -> TetMesh:
    """The back half of an elliptic-cylinder shell (axis along Z): a trunk-like skin for the bench.

    Outer surface x = base + a_x (1 - cos th) ... lies with its lowest line on X = base_x_m; the
    node set 'skin' is its outer (mattress-facing) surface.
    """
    perim = math.pi * math.sqrt(0.5 * (semi_x_m ** 2 + semi_y_m ** 2))
    n_th = max(4, round(perim / spacing_m))
    n_z = max(2, round(length_m / spacing_m))
    box = box_mesh(layers, n_th, n_z, size=(1.0, 1.0, 1.0))
    u = box.node_x  # u0 radial (0 outer .. 1 inner), u1 angle, u2 along Z
    th = math.pi * (u[:, 1] - 0.5)                    # -pi/2 .. pi/2, 0 at the bottom
    shrink = 1.0 - (thickness_m / min(semi_x_m, semi_y_m)) * u[:, 0]
    ax, ay = semi_x_m * shrink, semi_y_m * shrink
    x = np.stack([base_x_m + semi_x_m - ax * np.cos(th), y0_m + ay * np.sin(th), z0_m + length_m * u[:, 2]], axis=1)
    tets = orient_tets(x, box.tet_nodes)
    skin = np.flatnonzero(np.isclose(u[:, 0], 0.0)).astype(np.int32)
    return TetMesh(node_x=x, tet_nodes=tets, tet_part=np.zeros(len(tets), np.int32), part_names=("body",),
                   node_sets={"skin": skin})


def run_contact_bench(mattress_cell_m: float = 0.02, skin_spacing_m: float = 0.005, steps: int = 200,
                      warmup: int = 20, mattress_size=(0.1, 0.5, 1.0)) -> dict:
    """Contact cost per step on a realistic mattress; returns the figures (Taichi initialised by
    the caller). The skin starts 1 mm into the foam and settles under gravity while timing.
    """
    import taichi as ti

    from ..model.build import build_model
    from ..model.contact import ContactConfig, build_contact, ground_wall, mattress_foam, surface_of_parts
    from ..model.materials import NeoHookean
    from ..solver.explicit import Solver, SolverConfig
    from ..solver.kernels.contact import BodyContact

    t, ly, lz = mattress_size
    cells = tuple(max(1, round(s / mattress_cell_m)) for s in mattress_size)
    mat = box_mesh(*cells, size=mattress_size, part="mattress")
    body = trunk_shell_mesh(spacing_m=skin_spacing_m, base_x_m=t - 0.001, y0_m=0.5 * ly, z0_m=0.5 * (lz - 0.6))
    mesh = merge_meshes(mat, body)
    skin = mesh.node_sets["body/skin"]
    model = build_model(mesh, {"mattress": mattress_foam("soft"),
                               "body": NeoHookean(E_pa=20e3, nu=0.45, rho_kg_m3=1100.0)},
                        walls=(ground_wall(0.0),), target_dt=2e-4)
    t0 = time.perf_counter()
    contact = build_contact(model, {"skin": surface_of_parts(model, "body", nodes=skin),
                                    "mattress_top": surface_of_parts(model, "mattress", facing=(1, 0, 0))},
                            pairs=[("skin", "mattress_top")], config=ContactConfig())
    solver = Solver(model, SolverConfig(damping_per_s=5.0, check_every=10**6))
    term = BodyContact.attach(solver, contact)
    setup_s = time.perf_counter() - t0
    from .bench import time_steps

    step_s = time_steps(solver, steps, warmup) / steps  # whole steps
    # the contact term alone (same state, its forces go into node_f and are then overwritten)
    builds0 = term.broad.n_builds
    t0 = time.perf_counter()
    for _ in range(steps):
        term.apply(solver.dt, False)
    ti.sync()
    contact_s = (time.perf_counter() - t0) / steps
    builds_in_timing = term.broad.n_builds - builds0
    # one broad-phase rebuild
    t0 = time.perf_counter()
    n_rb = 5
    for _ in range(n_rb):
        term.rebuild()
    ti.sync()
    rebuild_s = (time.perf_counter() - t0) / n_rb
    stats = term.pressure_stats("skin")
    cfg = ti.lang.impl.current_cfg()
    return {
        "arch": str(cfg.arch).split(".")[-1],
        "threads": int(cfg.cpu_max_num_threads),
        "mattress_size_m": list(mattress_size),
        "mattress_cells": list(cells),
        "n_nodes": model.n_nodes,
        "n_tets": model.n_tets,
        "n_skin_nodes": int(len(skin)),
        "n_mattress_top_nodes": int(contact.meta["n_nodes_per_surface"]["mattress_top"]),
        "n_slave_entries": contact.n_slave,
        "n_triangles": contact.n_tri,
        "steps": steps,
        "dt_s": solver.dt,
        "us_per_step": step_s * 1e6,
        "contact_us_per_step": contact_s * 1e6,
        "contact_fraction": contact_s / step_s if step_s > 0 else float("nan"),
        "rebuild_us": rebuild_s * 1e6,
        "rebuilds_in_contact_timing": builds_in_timing,
        "setup_s": setup_s,
        "active_skin_nodes": stats["active_nodes"],
        "contact_area_m2": stats["contact_area_m2"],
        "broad_phase": term.stats(),
    }
