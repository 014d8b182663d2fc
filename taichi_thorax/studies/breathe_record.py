"""What the breathing study records while it runs (a studies.runner.Recorder): the 16 markers,
the chest wall's three compartments (studies.compartments), the centre of the T8 vertebra (the
spine reference of the markers) and the parts' volumes on a fixed time grid with the solver's
energies, contact and muscle forces (histories.SolverLog), the settled and end-inspiration
states, the equilibrium at the end of settling, and the VTK frames. Everything is in the
checkpoints, so a resumed run ends with the same records as an uninterrupted one.

`thorax_series` and `thorax_frame` make the VTK frames of a thorax solver; the rib experiments
write theirs with them too.
"""
from __future__ import annotations

import numpy as np

from .compartments import CHEST_WALL, chest_wall
from .histories import SolverLog, compartment_tets, displacement_columns
from .markers import MARKERS, TANGENT
from .runner import EPS_T, Recorder, Stage

STAGES = ("settle", "breathe")
SPINE_BODY = "T8"  # the vertebra the markers are also reported from (mid-thoracic, STUDY.md §4.3)


def spine_reference(asm, body: str = SPINE_BODY):
    """(position(x) -> (3,) f64 [m], reference (3,) f64 [m]) of the vertebra `body`'s centre, or
    None when the mesh has no such body. With rigid bones it is the body's centre of mass as the
    body system moves it (its translation exactly); otherwise the mean of the body's nodes in x
    (n_nodes, 3) [m]."""
    rb = asm.bodies
    if rb is not None and body in rb.bm.body_names:
        b = rb.bm.body_names.index(body)
        return (lambda x: rb.poses()[0][b].astype(np.float64)), np.asarray(rb.bm.body_com0[b], np.float64)
    if body in asm.mesh.bodies:
        ids = np.asarray(asm.mesh.bodies[body].body_nodes, np.int64)
        x0 = asm.model.node_x0[ids].astype(np.float64).mean(axis=0)
        return (lambda x: np.asarray(x[ids], np.float64).mean(axis=0)), x0
    return None


class SampleVolumes:
    """A sample's volumes in one device pass (solver.kernels.volumes.TetVolumes): the parts'
    (histories.COMPARTMENTS) and the chest wall's compartments (studies.compartments, whose
    ChestWall.volumes is the numpy twin)."""

    TRUNK = "_trunk"  # the chest wall's group (not a part name: parts have no leading underscore)

    def __init__(self, solver, chest, parts: dict[str, np.ndarray]):
        from ..solver.kernels.volumes import TetVolumes

        self.chest, self.parts = chest, tuple(parts)
        groups = ({self.TRUNK: chest.tets} if chest is not None else {}) | dict(parts)
        self.probe = TetVolumes(solver.mf, solver.state, groups)

    def measure(self, x: np.ndarray) -> tuple[dict[str, float], np.ndarray]:
        """({part: [m^3]}, (3,) [m^3] RCp, RCa, abdomen (NaN without the chest wall)) at the
        solver's positions (x (n_nodes, 3) [m], the same positions: for the planes' landmarks)."""
        planes = self.chest.planes(x) if self.chest is not None else (-np.inf, -np.inf)
        w = self.probe.sums(*planes)
        parts = {p: float(w[p][0]) for p in self.parts}
        if self.chest is None:
            return parts, np.full(3, np.nan)
        total, below_xi, below_cm = w[self.TRUNK]
        return parts, np.array([total - below_xi, below_xi - below_cm, below_cm])


def vtk_times(p) -> list[float]:
    """Frame times [s] of a ProtocolConfig: vtk_frames_settle over settling (with t = 0) and
    vtk_frames_breathe over the breath."""
    ts = [p.t_settle * (k + 1) / p.vtk_frames_settle for k in range(p.vtk_frames_settle)] if p.settle_ms else []
    ts = ([0.0] if p.vtk_frames_settle else []) + ts
    tb = p.breathe_ms * 1e-3
    ts += [p.t_settle + tb * (k + 1) / p.vtk_frames_breathe for k in range(p.vtk_frames_breathe)]
    return sorted(set(round(t, 9) for t in ts))


def thorax_series(asm, folder, name: str):
    """A VTK series (io.vtk.VtkSeries) `<folder>/<name>.pvd` of the assembled run: every tet, with
    the segmented cartilage's (part 'cartilage', von Mises 0: they move rigidly with their
    segments; the beam joints carry the cartilage's stress), the muscle springs as lines, and
    the part names as field data."""
    from ..io.vtk import VtkSeries

    mesh = asm.mesh
    n_cart = len(asm.cartilage_tets)
    cart_id = mesh.part_id("cartilage") if n_cart else 0
    return VtkSeries(folder, name, np.concatenate([asm.model.tet_nodes, asm.cartilage_tets]),
                     cell_data={"part_id": np.r_[asm.model.tet_part, np.full(n_cart, cart_id)].astype(np.int32)},
                     line_nodes=mesh.spring_nodes if mesh.n_springs else None, part_names=mesh.part_names)


def thorax_frame(series, asm, x0: np.ndarray) -> None:
    """Write the solver's current state as a frame of `series` (thorax_series): displacement
    from x0 (n_nodes, 3) f64 [m] the reference, velocity, contact pressure, interface slip, von
    Mises stress per tet, each spring's activation and tension."""
    s = asm.solver
    x = s.positions().astype(np.float64)
    n_cart = len(asm.cartilage_tets)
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
    series.write(s.state.time, x, pd, cell_data=cd, line_data=ld)


class BreatheRecorder(Recorder):
    """hist_t (k,) [s], hist_x (k, 8, 3) f64 [m] the markers, hist_v (k,) [m^3] the lung volume
    (NaN while settling: it only picks end-inspiration), hist_cw (k, 3) f64 [m^3] the RCp, RCa and
    abdomen volumes (NaN while settling; absent, chest None, when the mesh lacks their
    landmarks), hist_spine (k, 3) f64 [m] the T8 centre (absent, spine None, without a T8 body),
    log: the rest of each sample's row of histories.csv (histories.SolverLog); snap {'settled',
    'end_inspiration': (n_nodes, 3) f64 [m] or None}; ei_key: the largest lung volume (or marker
    1's normal motion) seen in the breath, at ei_time_s [s]; settling: Solver.equilibrium at the
    end of settling (a dict)."""

    def __init__(self, asm, protocol, normals, marker_ids, vtk=None, volumes: SampleVolumes | None = None):
        self.asm, self.s = asm, asm.solver
        self.sample_every_s = protocol.history_every_ms * 1e-3
        self.t_settle = protocol.t_settle
        self.frame_times = tuple(vtk_times(protocol)) if vtk is not None else ()
        self.normals, self.ids, self.vtk = normals, np.asarray(marker_ids), vtk
        mesh = asm.mesh
        self.lung_tets = (mesh.tet_nodes[mesh.tet_part == mesh.part_id("lung")] if "lung" in mesh.part_names
                          else np.zeros((0, 4), np.int64))
        self.log = SolverLog(asm, STAGES, compartment_tets(mesh))
        self.chest = chest_wall(mesh, asm.cartilage_tets)
        # volumes: another recorder's of the same solver (its kernel compiled once: thorax bench --study)
        self.volumes = volumes or SampleVolumes(asm.solver, self.chest, self.log.compartments)
        self.spine = spine_reference(asm)
        self.hist_t, self.hist_x, self.hist_v, self.hist_cw, self.hist_spine = [], [], [], [], []
        self.snap = {"settled": None, "end_inspiration": None}
        self.ei_key, self.ei_time_s = -np.inf, None
        self.settling = None
        self._x0 = asm.model.node_x0.astype(np.float64)

    # ----------------------------------------------------------------- records
    def sample(self, t: float, stage: Stage, final: bool = False) -> None:
        xs = self.s.positions()
        breathing = stage.name == "breathe"
        self.hist_t.append(t)
        self.hist_x.append(xs[self.ids].astype(np.float64))
        # settling samples skip the volumes (NaN), which the breath's samples sum on the device
        parts, cw = self.volumes.measure(xs) if breathing or final else (False, np.full(3, np.nan))
        vols = self.log.sample(stage.name, xs, volumes=parts)
        vol = vols["lung"] if "lung" in vols else float("nan")
        self.hist_v.append(vol)
        if self.chest is not None:
            self.hist_cw.append(cw)
        if self.spine is not None:
            self.hist_spine.append(self.spine[0](xs))
        if breathing:  # keep the state at end-inspiration, by the rule of markers.breath_amplitudes
            # the first breathing sample is the settled state itself (taken before the stage's
            # entry records it): marker 1 has not moved from it yet
            settled = self.snap["settled"]
            n1 = 0.0 if settled is None else float((xs[self.ids[0]] - settled[self.ids[0]]) @ self.normals["1"])
            key = vol if np.isfinite(vol) else n1
            if key > self.ei_key:
                self.ei_key, self.ei_time_s, self.snap["end_inspiration"] = key, float(t), xs.copy()

    def end_settling(self) -> None:
        """At the end of settling: the static balance (from the last step), the settled state."""
        self.settling = self.s.equilibrium().as_dict()
        self.snap["settled"] = self.s.positions().copy()

    def frame(self, t: float) -> None:
        if self.vtk is not None:
            thorax_frame(self.vtk, self.asm, self._x0)

    def frames_written(self) -> int:
        return len(self.vtk.frames) if self.vtk is not None else 0

    def prepare_frames(self, t_resume: float | None) -> None:
        if self.vtk is None:
            return
        if t_resume is None:
            self.vtk.truncate_after(-np.inf)  # a fresh run writes every frame anew
        else:
            # the frames up to the checkpoint stay (the one at its very time included: the resumed
            # run does not rewrite it); later ones were written after the checkpoint
            self.vtk.truncate_after(t_resume, tol_s=0.25 * self.s.dt)

    # ----------------------------------------------------------------- results
    def history_columns(self) -> tuple[np.ndarray, list[str], dict[str, np.ndarray]]:
        """(times (k,) [s], stages, {column: (k,)}) of histories.csv: each marker's displacement
        from the reference configuration, its normal and tangential displacement from the settled
        state (the first breathing sample, as summary.json's markers: they are these columns'
        values at end_inspiration_ms), the chest wall's compartments (rcp, rca, abdomen volume
        [mL]), the T8 centre's displacement from the reference configuration, the lung volume and
        the solver's figures (SolverLog)."""
        t = np.asarray(self.hist_t, np.float64)
        h = np.asarray(self.hist_x, np.float64).reshape(-1, len(MARKERS), 3)
        names = [f"marker_{m}" for m in MARKERS]
        cols = displacement_columns(names, h, self._x0[self.ids])
        breath = np.flatnonzero(t >= self.t_settle - EPS_T)
        ref = h[breath[0]] if breath.size else np.full((len(MARKERS), 3), np.nan)
        d = (h - ref) * 1e3
        for i, m in enumerate(MARKERS):
            cols[f"marker_{m}_normal_mm"] = d[:, i] @ np.asarray(self.normals[m], np.float64)
            cols[f"marker_{m}_tangential_mm"] = d[:, i] @ TANGENT
        order = [f"marker_{m}_{c}" for m in MARKERS for c in ("dx_mm", "dy_mm", "dz_mm", "normal_mm", "tangential_mm")]
        out = {k: cols[k] for k in order}
        if self.chest is not None:
            cw = self.chest_volumes() * 1e6
            out.update({f"{c}_volume_ml": cw[:, j] for j, c in enumerate(CHEST_WALL)})
        if self.spine is not None:
            out.update(displacement_columns([SPINE_BODY], self.spine_positions()[:, None], self.spine[1][None]))
        return t, self.log.stages(), {**out, **self.log.table()}

    def chest_volumes(self) -> np.ndarray | None:
        """(k, 3) f64 [m^3] RCp, RCa, abdomen at each sample (NaN where not taken), or None."""
        return np.asarray(self.hist_cw, np.float64).reshape(-1, 3) if self.chest is not None else None

    def spine_positions(self) -> np.ndarray | None:
        """(k, 3) f64 [m] the T8 centre at each sample (NaN before a checkpoint without it), or None."""
        return np.asarray(self.hist_spine, np.float64).reshape(-1, 3) if self.spine is not None else None

    # ----------------------------------------------------------------- checkpoints
    def arrays(self) -> dict[str, np.ndarray]:
        out = {f"snap_{k}": v for k, v in self.snap.items() if v is not None}
        out["history_t"] = np.asarray(self.hist_t, np.float64)
        out["history_x"] = np.asarray(self.hist_x, np.float64).reshape(-1, len(MARKERS), 3)
        out["history_v"] = np.asarray(self.hist_v, np.float64)
        if self.chest is not None:
            out["history_chest_wall"] = self.chest_volumes()
        if self.spine is not None:
            out["history_spine"] = self.spine_positions()
        out.update(self.log.arrays())
        return out

    def info(self) -> dict:
        return {"ei_key": float(self.ei_key), "ei_time_s": self.ei_time_s, "settling": self.settling,
                **self.log.info()}

    def array_spec(self) -> dict:
        spec = {"history_t": ((None,), "<f8"), "history_x": ((None, len(MARKERS), 3), "<f8"),
                "history_v": ((None,), "<f8"), **self.log.array_spec()}
        if self.chest is not None:
            spec["history_chest_wall"] = ((None, 3), "<f8")
        if self.spine is not None:
            spec["history_spine"] = ((None, 3), "<f8")
        x = self.s.positions()
        for k in self.snap:
            spec[f"snap_{k}"] = (x.shape, x.dtype.str)
        return spec

    def optional_arrays(self) -> tuple[str, ...]:
        # checkpoints written before the compartments and the spine were recorded resume too
        # (their earlier samples' values stay NaN)
        return tuple(f"snap_{k}" for k in self.snap) + ("history_chest_wall", "history_spine") + \
            self.log.optional_arrays()

    def restore(self, arrays: dict, info: dict) -> None:
        self.hist_t = list(arrays["history_t"])
        self.hist_x = list(arrays["history_x"])
        self.hist_v = list(arrays["history_v"])
        nan_rows = [np.full(3, np.nan) for _ in self.hist_t]
        self.hist_cw = list(arrays["history_chest_wall"]) if "history_chest_wall" in arrays else nan_rows
        self.hist_spine = list(arrays["history_spine"]) if "history_spine" in arrays else list(nan_rows)
        for k in self.snap:
            self.snap[k] = arrays.get(f"snap_{k}")
        self.ei_key = float(info.get("ei_key", -np.inf))
        self.ei_time_s = info.get("ei_time_s")
        self.settling = info.get("settling")
        self.log.restore(arrays, info, [STAGES[int(t >= self.t_settle - EPS_T)] for t in self.hist_t])
