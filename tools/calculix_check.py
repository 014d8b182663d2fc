#!/usr/bin/env python3
"""Cross-check of the solver's static answer against CalculiX on the shipped anatomy.

The case: the soft tissue, lung, viscera and abdominal wall of a shipped mesh as one material
(E 20 kPa, nu 0.3, rho 1000 kg/m^3), its most posterior nodes (smallest X) held, a light gravity
along -Z (default 0.05 m/s^2: a few % strain, so the static answer is nearly linear). CalculiX
(`ccx`, Debian package calculix-ccx) solves it linear and with NLGEOM (its compressible
neo-Hookean, C10 = mu/2, D1 = 2/K, the same small-strain moduli as the solver's law); the solver
finds it by damped dynamic relaxation at its own CFL step with no mass scaling, damped at twice
the first mode's frequency (from the Rayleigh quotient of CalculiX's linear answer).

Reported: the relative L2 difference of the nodal displacements from CalculiX NLGEOM, and from
CalculiX linear once the nonlinearity is extrapolated out (u_lin = 4 u(g/2) - u(g), exact for a
response u = a g + b g^2); the support force against the weight; the residual force of the free
nodes against their weight. Targets: <= 0.3 % from NLGEOM (or <= 0.1 % from linear), support
within 0.1 % of the weight.

    .venv/bin/python tools/calculix_check.py [--mesh coarse] [--out DIR] [--g 0.05] [--fixed 29]

It runs with whatever `taichi_thorax` is importable (so an older checkout on PYTHONPATH gives the
figures before a change); it reads positions through `Solver.positions()` and the last step's
forces from `state.node_f` only. 5 to 12 minutes on 2 cores for the coarse mesh (two relaxations
of 84k steps at 84 us on the generator-5 mesh, 207k at 36 us on the one before).

Measured, CalculiX 2.20, float64 displacements:
- coarse of generator 5 (31,279 tets, 6,305 nodes; omega1 2.83 rad/s): 6.7e-4 from NLGEOM, 1.2e-4
  from linear extrapolated; support 1 - 6e-8 of the weight; residual 9.1e-5; max |u| 8.129 mm
  (CalculiX NLGEOM 8.133 mm);
- the coarse mesh before it (29,638 tets, 6,075 nodes; omega1 2.66 rad/s): 4.8e-4 from NLGEOM,
  1.6e-4 from linear extrapolated; support 1 - 4e-8; residual 9.6e-5. With float32 positions on
  that mesh: 2.6e-2 from NLGEOM, support 0.979 of the weight, residual 5.1e-2, max |u| 8.83 mm
  against 9.07, and 97 % of the free DOFs moving less per step than half their float32 spacing.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

PARTS = ("soft_tissue", "lung", "viscera", "abdominal_wall")
E_PA, NU, RHO = 20e3, 0.3, 1000.0


def select(mesh, parts=PARTS):
    """(node_x (n, 3) f64 [m], tets (k, 4) i64) of the given parts, nodes renumbered compactly."""
    keep = np.isin(mesh.tet_part, [mesh.part_names.index(p) for p in parts])
    tets = np.asarray(mesh.tet_nodes, np.int64)[keep]
    used = np.unique(tets)
    new = np.full(mesh.n_nodes, -1, np.int64)
    new[used] = np.arange(len(used))
    return np.asarray(mesh.node_x, np.float64)[used], new[tets]


# ----------------------------------------------------------------------------- CalculiX
def ccx_input(x, tets, fixed, g, nlgeom: bool) -> str:
    """A CalculiX deck: C3D4 tets (same orientation as the mesh: positive volume), the held
    nodes' three DOFs, gravity g [m/s^2] along -Z, displacements and reactions printed."""
    mu, K = E_PA / (2 * (1 + NU)), E_PA / (3 * (1 - 2 * NU))
    lines = ["*NODE"]
    # CalculiX reads at most 20 characters a field: 13 significant digits, far below the mesh's
    lines += [f"{i + 1},{p[0]:.12e},{p[1]:.12e},{p[2]:.12e}" for i, p in enumerate(x)]
    lines.append("*ELEMENT,TYPE=C3D4,ELSET=EALL")
    lines += [f"{e + 1},{t[0] + 1},{t[1] + 1},{t[2] + 1},{t[3] + 1}" for e, t in enumerate(tets)]
    lines += ["*NSET,NSET=NOUT,GENERATE", f"1,{len(x)},1", "*NSET,NSET=FIX"]
    lines += [f"{int(i) + 1}," for i in fixed]
    lines += ["*BOUNDARY", "FIX,1,3", "*MATERIAL,NAME=TISSUE"]
    if nlgeom:
        lines += ["*HYPERELASTIC,NEO HOOKE", f"{mu / 2:.12e},{2 / K:.12e}"]
    else:
        lines += ["*ELASTIC", f"{E_PA:.12e},{NU:.12e}"]
    lines += ["*DENSITY", f"{RHO:.12e}", "*SOLID SECTION,ELSET=EALL,MATERIAL=TISSUE"]
    lines += ["*STEP,NLGEOM,INC=200" if nlgeom else "*STEP", "*STATIC"]
    if nlgeom:
        lines.append("0.25,1.0,1e-4,0.5")
    lines += ["*DLOAD", f"EALL,GRAV,{g:.12e},0.,0.,-1.", "*NODE PRINT,NSET=NOUT", "U",
              "*NODE PRINT,NSET=FIX,TOTALS=YES", "RF", "*END STEP"]
    return "\n".join(lines) + "\n"


def run_ccx(folder: Path, name: str, deck: str, n_nodes: int) -> np.ndarray:
    """Run `ccx name` in folder; the last printed displacements (n_nodes, 3) [m]."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.inp").write_text(deck)
    with open(folder / f"{name}.log", "w") as log:
        subprocess.run(["ccx", name], cwd=folder, stdout=log, stderr=subprocess.STDOUT, check=True)
    u = np.full((n_nodes, 3), np.nan)
    block = False
    for line in (folder / f"{name}.dat").read_text().splitlines():
        if line.strip().startswith("displacements"):
            block = True  # a later increment's block overwrites an earlier one's
            continue
        if block:
            parts = line.split()
            if len(parts) == 4:
                u[int(parts[0]) - 1] = [float(v) for v in parts[1:]]
            elif parts:
                block = False
    if not np.all(np.isfinite(u)):
        raise RuntimeError(f"CalculiX {name}: no complete displacement block in {folder / (name + '.dat')}")
    return u


# ----------------------------------------------------------------------------- the solver
def balance(solver, fixed_mask: np.ndarray, g_vec: np.ndarray) -> dict:
    """Residual of the free nodes against their weight, and the support force (the reaction of
    the held nodes, -sum of their last-step forces) against the weight, from state.node_f."""
    m = solver.model
    n = m.n_nodes
    f = solver.state.node_f.to_numpy()[:n].astype(np.float64)
    w = m.node_mass_phys.astype(np.float64)[:, None] * g_vec
    free = ~fixed_mask
    W = w.sum(axis=0)
    S = -f[fixed_mask].sum(axis=0)
    return {"residual_force_ratio": float(np.linalg.norm(f[free]) / np.linalg.norm(w[free])),
            "support_to_weight": float(-(S @ W) / (W @ W)), "support_N": S.tolist(), "weight_N": W.tolist()}


def relax(x, tets, fixed, g, omega1, t_min_w=12.0, t_max_w=24.0, tol=1e-6):
    """Damped dynamic relaxation at the physical step (alpha = 2 omega1); stops once past
    t_min_w / omega1 when the displacement changes by less than tol (relative) over 1/omega1, or
    at t_max_w / omega1. Returns (u (n, 3) f64 [m], figures)."""
    from taichi_thorax.geometry.mesh import TetMesh
    from taichi_thorax.model.build import build_model
    from taichi_thorax.model.materials import NeoHookean
    from taichi_thorax.solver.explicit import Solver, SolverConfig

    mesh = TetMesh(node_x=x, tet_nodes=tets.astype(np.int32), tet_part=np.zeros(len(tets), np.int32),
                   part_names=("tissue",))
    model = build_model(mesh, {"tissue": NeoHookean(E_pa=E_PA, nu=NU, rho_kg_m3=RHO)},
                        fixed_nodes=np.asarray(fixed, np.int64))
    g_vec = np.array([0.0, 0.0, -g])
    s = Solver(model, SolverConfig(gravity_m_s2=tuple(g_vec), dt_max_s=1e-2, check_every=1000,
                                   damping_per_s=2.0 * omega1))
    assert np.array_equal(model.node_mass, model.node_mass_phys)  # no mass scaling
    x0 = model.node_x0.astype(np.float64)
    fixed_mask = np.zeros(model.n_nodes, bool)
    fixed_mask[fixed] = True
    t0 = time.perf_counter()
    chunk = 1.0 / omega1
    u_prev = None
    change = math.nan
    while True:
        s.advance_to(s.state.time + chunk)
        u = s.positions().astype(np.float64) - x0
        if u_prev is not None:
            change = float(np.linalg.norm(u - u_prev) / max(np.linalg.norm(u), 1e-300))
        u_prev = u
        t = s.state.time * omega1
        if (t >= t_min_w and change < tol) or t >= t_max_w:
            break
    fig = balance(s, fixed_mask, g_vec)
    v = s.velocities().astype(np.float64)
    dt = float(s.dt)
    # how many free DOFs move less per step than half the float32 spacing of their coordinate
    xf = (x0 + u)[~fixed_mask]
    frozen = np.abs(dt * v[~fixed_mask]) < 0.5 * np.spacing(np.abs(xf).astype(np.float32)).astype(np.float64)
    fig.update({"dt_s": dt, "steps": int(s.state.step), "time_s": float(s.state.time),
                "wall_s": time.perf_counter() - t0, "last_change_per_1_over_omega1": change,
                "max_u_mm": float(np.linalg.norm(u, axis=1).max() * 1e3),
                "frozen_dof_fraction_f32_positions": float(frozen.mean())})
    return u, fig


def rel_l2(a, b) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mesh", default="coarse", help="shipped mesh name or path")
    ap.add_argument("--out", default="/tmp/calculix_check", help="folder for the CalculiX decks and results")
    ap.add_argument("--g", type=float, default=0.05, help="[m/s^2] gravity along -Z")
    ap.add_argument("--fixed", type=int, default=29, help="how many of the most posterior nodes are held")
    ap.add_argument("--threads", type=int, default=0, help="CPU threads (0: all)")
    ap.add_argument("--no-extrapolate", action="store_true", help="skip the run at g/2")
    ap.add_argument("--json", default=None, help="also write the figures to this file")
    args = ap.parse_args()
    if shutil.which("ccx") is None:
        raise SystemExit("ccx not found: apt-get install -y calculix-ccx")

    from taichi_thorax.io.meshes import load_mesh, resolve_mesh
    from taichi_thorax.solver import init_taichi

    mesh = load_mesh(resolve_mesh(args.mesh))
    x, tets = select(mesh)
    fixed = np.argsort(x[:, 0], kind="stable")[: args.fixed]
    out = Path(args.out)
    u_lin = run_ccx(out, "linear", ccx_input(x, tets, fixed, args.g, nlgeom=False), len(x))
    u_nl = run_ccx(out, "nlgeom", ccx_input(x, tets, fixed, args.g, nlgeom=True), len(x))

    # lumped masses and the Rayleigh quotient of the linear answer: omega1^2 ~ f.u / (u.M.u)
    p = x[tets]
    vol = np.abs(np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))) / 6
    m = np.zeros(len(x))
    np.add.at(m, tets.reshape(-1), np.repeat(RHO * vol / 4, 4))
    omega1 = math.sqrt(float((m * args.g * -u_lin[:, 2]).sum() / (m[:, None] * u_lin**2).sum()))

    init_taichi("cpu", args.threads or None)
    u, fig = relax(x, tets, fixed, args.g, omega1)
    print(f"g = {args.g}: rel L2 {rel_l2(u, u_nl):.3e} from CalculiX NLGEOM, {rel_l2(u, u_lin):.3e} from linear; "
          f"{json.dumps(fig)}", flush=True)
    res = {"mesh": str(args.mesh), "n_nodes": int(len(x)), "n_tets": int(len(tets)), "n_fixed": int(args.fixed),
           "g_m_s2": args.g, "omega1_rad_s": omega1, "ccx_max_u_mm": float(np.linalg.norm(u_nl, axis=1).max() * 1e3),
           "ccx_nlgeom_vs_linear_rel_l2": rel_l2(u_nl, u_lin), "solver": fig,
           "rel_l2_vs_ccx_nlgeom": rel_l2(u, u_nl), "rel_l2_vs_ccx_linear_raw": rel_l2(u, u_lin)}
    if not args.no_extrapolate:
        u_half, fig_half = relax(x, tets, fixed, 0.5 * args.g, omega1)
        res["solver_half_load"] = fig_half
        res["rel_l2_vs_ccx_linear_extrapolated"] = rel_l2(4.0 * u_half - u, u_lin)
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
