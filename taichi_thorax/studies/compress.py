"""`thorax compress`: a material block under a plate's dead weight (uniaxial compression test).

The test a mattress maker or a lab runs on a foam sample, and the one case of the model with an
answer in closed form, so parameter studies can be checked against it (tests/params/).

Set-up: a block of H x L x L (X up, like gravity's -X in the supine study) of one material, on a
frictionless rigid base (X = 0 held in X), with symmetry planes Y = 0 and Z = 0 (held in Y and Z:
the uniaxial state satisfies them). A plate of nominal pressure p rests on the top face: its
weight is lumped as extra mass p A_i / g on the top nodes (A_i a third of the top triangles'
areas, the consistent load of a uniform traction on linear triangles). Gravity acts from t = 0
on block and plate; mass damping `damping_per_s` brings them to rest by `duration_ms`.

Recorded: the top face's mean X displacement and the lateral stretch of its Y = L edge, every
`sample_every_ms`. Summary: the final values, the nominal strain u / H, and for HyperFoam the
analytic answer. Under uniaxial stress the foam's lateral stretch is lam^-nu and its nominal axial
stress P(lam) = mu (lam - lam^(-1 - 2 nu)) (Storakers 1986 with n = 1; tests/contact/
test_contact_foam.py); at height Z the block carries p + rho g (H - Z), so the top moves by the
integral of lam(Z) - 1 over the height.
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field

from ..config import Config
from ..io.runs import RunFolder
from ..model.materials import HyperFoam
from ..model.materials.registry import part_material
from ..solver.control import Control
from .runner import Interrupted, Recorder, Stage, StageRunner  # noqa: F401 (Interrupted: API)
from .signals import sigterm_as_interrupt

OUTPUTS = ("summary.json", "history.csv")
G = 9.81  # [m/s^2] standard gravity
Cells = Annotated[int, Field(ge=1, le=64)]


class BlockConfig(Config):
    """The sample: size and mesh (each hexahedral cell is split into 6 tets)."""

    height_mm: float = Field(default=100.0, gt=0.0, le=2000.0, description="[mm] H, along the load (X)")
    width_mm: float = Field(default=100.0, gt=0.0, le=2000.0, description="[mm] L, in Y and Z")
    cells: tuple[Cells, Cells, Cells] = Field(default=(4, 2, 2), description="[-] cells along X, Y, Z")


class CompressConfig(Config):
    """The compression test: material, block, load and recording."""

    material: part_material(HyperFoam) = Field(
        default_factory=lambda: HyperFoam(E_pa=5e3, nu=0.3, rho_kg_m3=60.0),
        description="the block's material (any registered kind; default: the soft mattress foam)")
    block: BlockConfig = Field(default_factory=BlockConfig)
    pressure_Pa: float = Field(default=1500.0, ge=0.0, le=1e7, description="[Pa] the plate's nominal pressure")
    duration_ms: float = Field(default=1500.0, gt=0.0, le=1e5, description="[ms] time to come to rest")
    damping_per_s: float = Field(default=30.0, ge=0.0, le=1e4, description="[1/s] mass damping")
    sample_every_ms: float = Field(default=10.0, gt=0.0, le=1e4, description="[ms] history sampling")
    checkpoint_every_ms: float = Field(default=250.0, gt=0.0, le=1e5, description="[ms] checkpoints")


class CompressRecorder(Recorder):
    """history_t (k,) f64 [s], history_u (k,) f64 [m]: the top face's mean X displacement;
    history_lat (k,) f64 [-]: the Y = L edge of the top face, current over reference Y."""

    def __init__(self, solver, x0: np.ndarray, top: np.ndarray, top_edge: np.ndarray, every_s: float):
        self.s, self.x0, self.top, self.edge = solver, x0, top, top_edge
        self.sample_every_s = every_s
        self.t: list[float] = []
        self.u: list[float] = []
        self.lat: list[float] = []

    def sample(self, t: float, stage: Stage, final: bool = False) -> None:
        x = self.s.positions().astype(np.float64)
        self.t.append(t)
        self.u.append(float(np.mean(x[self.top, 0] - self.x0[self.top, 0])))
        self.lat.append(float(np.mean(x[self.edge, 1] / self.x0[self.edge, 1])))

    def arrays(self) -> dict[str, np.ndarray]:
        return {"history_t": np.asarray(self.t, np.float64), "history_u": np.asarray(self.u, np.float64),
                "history_lat": np.asarray(self.lat, np.float64)}

    def array_spec(self) -> dict:
        return {k: ((None,), "<f8") for k in ("history_t", "history_u", "history_lat")}

    def restore(self, arrays: dict, info: dict) -> None:
        self.t, self.u, self.lat = (list(arrays[k]) for k in ("history_t", "history_u", "history_lat"))


def block_model(cfg: CompressConfig):
    """(mesh, model): the block with its supports and the plate's lumped mass."""
    from ..geometry.box import box_mesh
    from ..model.build import build_model
    from ..model.contact import boundary_triangles, triangle_normals

    b = cfg.block
    H, L = b.height_mm * 1e-3, b.width_mm * 1e-3
    mesh = box_mesh(*b.cells, size=(H, L, L), part="block")
    tris = boundary_triangles(mesh.tet_nodes)
    n, area = triangle_normals(mesh.node_x, tris)
    top = n[:, 0] > 0.99
    extra = np.zeros(mesh.n_nodes)
    np.add.at(extra, tris[top].reshape(-1), np.repeat(area[top] / 3.0 * cfg.pressure_Pa / G, 3))
    fixed = np.zeros((mesh.n_nodes, 3), np.int32)
    fixed[mesh.node_sets["xmin"], 0] = 1
    fixed[mesh.node_sets["ymin"], 1] = 1
    fixed[mesh.node_sets["zmin"], 2] = 1
    return mesh, build_model(mesh, {"block": cfg.material}, fixed_dofs=fixed, extra_node_mass=extra)


def analytic_top_displacement(cfg: CompressConfig) -> dict | None:
    """The closed-form answer for HyperFoam (module docstring): top displacement [m] and the
    top's lateral stretch; None for other kinds."""
    from scipy.optimize import brentq

    m = cfg.material
    if not isinstance(m, HyperFoam):
        return None
    H = cfg.block.height_mm * 1e-3

    def stretch(p: float) -> float:
        return brentq(lambda lam: m.mu * (lam - lam ** (-1.0 - 2.0 * m.nu)) + p, 1e-3, 10.0, xtol=1e-14)

    Z = np.linspace(0.0, H, 801)
    lam = np.array([stretch(cfg.pressure_Pa + m.rho_kg_m3 * G * (H - z)) for z in Z])
    return {"top_displacement_m": float(np.trapezoid(lam - 1.0, Z)),
            "top_lateral_stretch": float(stretch(cfg.pressure_Pa) ** (-m.nu))}


def run_compress(cfg: CompressConfig, out: str | Path, *, resume: bool = False, overwrite: bool = False,
                 progress=None, stop_at_step: int | None = None) -> dict:
    """Run the test into folder `out` (a run folder: locked, checkpointed, resumable); returns
    the summary, also written as summary.json."""
    from ..solver.explicit import Solver, SolverConfig

    run = RunFolder(out)
    with sigterm_as_interrupt(), run.open(cfg.to_dict(), resume=resume, overwrite=overwrite, outputs=OUTPUTS):
        mesh, model = block_model(cfg)
        solver = Solver(model, SolverConfig(damping_per_s=cfg.damping_per_s, check_every=200))
        top = mesh.node_sets["xmax"]
        rec = CompressRecorder(solver, mesh.node_x.astype(np.float64), top,
                               np.intersect1d(top, mesh.node_sets["ymax"]), cfg.sample_every_ms * 1e-3)
        stage = Stage("load", 0.0, cfg.duration_ms * 1e-3,
                      lambda t: Control(gravity_m_s2=(-G, 0.0, 0.0), damping_per_s=cfg.damping_per_s))
        runner = StageRunner(solver, [stage], rec, run, checkpoint_every_s=cfg.checkpoint_every_ms * 1e-3,
                             progress=progress, stop_at_step=stop_at_step)
        result = runner.run(resumed=runner.resume() if resume else False)
        summary = _summary(cfg, rec, result, solver, mesh)
        _write_outputs(run, summary, rec)
        run.set_status("finished", step=solver.state.step, time_s=solver.state.time)
        return summary


def _summary(cfg: CompressConfig, rec: CompressRecorder, result, solver, mesh) -> dict:
    H = cfg.block.height_mm * 1e-3
    u = rec.u[-1]
    out = {"material": cfg.material.to_dict(), "pressure_Pa": cfg.pressure_Pa,
           "top_displacement_mm": u * 1e3, "strain": u / H, "lateral_stretch": rec.lat[-1],
           # the last tenth of the run: how far the block still moved, a measure of rest
           "drift_mm": (rec.u[-1] - rec.u[int(0.9 * (len(rec.u) - 1))]) * 1e3,
           "timing": {"wall_s": result.wall_s, "steps": result.steps, "dt_s": solver.dt,
                      "segments": result.segments, "steps_per_s": result.steps / max(result.wall_s, 1e-9)},
           "mesh": {"n_nodes": int(mesh.n_nodes), "n_tets": int(len(mesh.tet_nodes))}}
    exact = analytic_top_displacement(cfg)
    if exact is not None:
        ue = exact["top_displacement_m"]
        out["analytic"] = {"top_displacement_mm": ue * 1e3, "strain": ue / H,
                           "lateral_stretch": exact["top_lateral_stretch"],
                           "relative_error": (u - ue) / abs(ue) if ue else 0.0}
    return out


def _write_outputs(run: RunFolder, summary: dict, rec: CompressRecorder) -> None:
    from ..io.atomic import atomic_write_json, atomic_write_text

    rows = ["time_s,top_displacement_mm,lateral_stretch"]
    rows += [f"{t:.6f},{u * 1e3:.6f},{lat:.8f}" for t, u, lat in zip(rec.t, rec.u, rec.lat)]
    atomic_write_text(run.path / "history.csv", "\n".join(rows) + "\n")
    atomic_write_json(run.path / "summary.json", summary)
