"""The explicit central-difference (leapfrog) solver: a plain-Python `step()` over small kernels.

Leapfrog (central differences, equivalent to velocity Verlet; the first kick is a half step, so
that an initial velocity is a full-step one):
    a_n       = M^-1 f(x_n, v_{n-1/2}) - alpha v_{n-1/2}
    v_{n+1/2} = v_{n-1/2} + dt a_n
    x_{n+1}   = x_n + dt v_{n+1/2}
Phases of one step (ARCHITECTURE.md): tet forces -> gather (+ gravity) -> springs -> extra force
terms (muscles, body contact) -> walls -> rigid bodies -> integrate -> checks.

Extension points, so each physics module stays in its own file:
- a *term* has `apply(dt, measure)` (adds into state.node_f), `stable_dt()` [s] and
  `energy_stored()` / `energy_dissipated()` (dicts of J), optionally `arrays()` / `load_arrays()`;
- a *body system* has `integrate(dt, measure)` (reduces node forces on its nodes into rigid-body
  force and torque, advances the bodies, writes its nodes' x and v), `stable_dt()` and the same
  energy and checkpoint methods.
"""

import math
from dataclasses import dataclass, field

import numpy as np
import taichi as ti
from pydantic import Field

from ..config import Config
from ..model.build import Model
from .fields import ModelFields, State, serialize_small
from .kernels.springs import SpringForces
from .kernels.tets import TetForces
from .kernels.walls import WallContact


class SolverConfig(Config):
    """Time integration settings."""

    gravity_m_s2: tuple[float, float, float] = Field(
        default=(-9.81, 0.0, 0.0), description="[m/s^2] gravity; supine: along -X (STUDY.md §1)")
    dt_safety: float = Field(default=0.9, gt=0.0, le=1.0, description="[-] fraction of the CFL limit")
    dt_s: float | None = Field(default=None, gt=0.0, le=1e-2, description="[s] fixed step (else CFL)")
    dt_max_s: float = Field(default=1e-3, gt=0.0, le=1e-2, description="[s] upper bound on the step")
    body_substeps_max: int = Field(default=4, ge=1, le=16,
                                   description="[-] most joint substeps per step: the rigid bodies' joints "
                                               "may run n times per step so that they do not set the step "
                                               "(kernels/rigid.py); 1: off")
    dt_update_every: int = Field(default=200, ge=1, le=10**7, description="[steps] CFL re-estimate")
    damping_per_s: float = Field(default=0.0, ge=0.0, le=1e4,
                                 description="[1/s] mass-proportional damping alpha (settling)")
    check_every: int = Field(default=100, ge=1, le=10**7, description="[steps] NaN/inversion/energy checks")
    energy_growth_tol: float = Field(default=0.5, gt=0.0, le=1e3,
                                     description="[-] stop when the energy error exceeds this fraction")
    energy_floor_J: float = Field(default=1e-3, ge=0.0, le=1e6,
                                  description="[J] smallest energy scale for the growth check (noise floor)")


class InstabilityError(RuntimeError):
    """The run blew up; the message names the step, time, element or node, part and a hint."""


@dataclass
class EnergyReport:
    """Energies [J] at one instant; `error` is |E_total - E_total_0| / scale."""

    step: int
    time: float
    stored: dict[str, float] = field(default_factory=dict)
    dissipated: dict[str, float] = field(default_factory=dict)
    total: float = 0.0
    error: float = 0.0

    def as_dict(self) -> dict:
        return {"step": self.step, "time_s": self.time, "stored_J": self.stored,
                "dissipated_J": self.dissipated, "total_J": self.total, "balance_error": self.error}


@ti.data_oriented
class Integrator:
    """The `integrate` phase for free nodes, and the NaN check."""

    def __init__(self, mf: ModelFields, st: State):
        self.mf, self.st = mf, st
        self.bad_node = ti.field(ti.i32, shape=())
        self._serial = serialize_small(mf.n_nodes)  # fields.serialize_small

    @ti.kernel
    def integrate(self, dt: ti.f32, kick: ti.f32, alpha: ti.f32, measure: ti.template()):
        """v += kick a; x += dt v. kick = (dt_prev + dt)/2, except dt/2 on the very first step,
        which turns the initial full-step velocity v_0 into v_{1/2}. The velocity at step n, for the kinetic
        energy, is v_{n+1/2} - dt/2 a_n in both cases."""
        gravity = self.st.gravity[None]
        ti.loop_config(serialize=self._serial)
        for i in range(self.mf.n_nodes):
            if self.mf.node_kind[i] == 0:
                m = self.mf.node_mass[i]
                v_old = self.st.node_v[i]
                a = self.st.node_f[i] / m - alpha * v_old
                fixed = self.mf.node_fixed[i]
                v = v_old + kick * a
                for d in ti.static(range(3)):
                    if fixed[d] != 0:  # a fixed DOF moves with its prescribed velocity (0: held)
                        a[d] = 0.0
                        v[d] = self.st.node_v_prescribed[i][d]
                        v_old[d] = v[d]
                        # the constraint's reaction -f_d does work -f_d v_d dt on the body
                        self.st.energy_constraint[None] += ti.cast(self.st.node_f[i][d] * v[d] * dt, ti.f64)
                v_avg = v - 0.5 * dt * a
                # the damper's work over the step, with the same averaged velocity as the kinetic energy
                self.st.energy_damping[None] += ti.cast(alpha * m * v_old.dot(v_avg) * dt, ti.f64)
                if ti.static(measure):
                    self.st.energy_kinetic[None] += ti.cast(0.5 * m * v_avg.norm_sqr(), ti.f64)
                    self.st.energy_gravity[None] -= ti.cast(self.mf.node_mass_phys[i] * gravity.dot(self.st.node_x[i]), ti.f64)
                self.st.node_v[i] = v
                self.st.node_x[i] += dt * v

    @ti.kernel
    def find_non_finite(self) -> ti.i32:
        """Smallest node index with a non-finite position or velocity (n_nodes if none)."""
        self.bad_node[None] = self.mf.n_nodes
        for i in range(self.mf.n_nodes):
            s = self.st.node_x[i].sum() + self.st.node_v[i].sum()
            # exponent bits all set = inf or NaN; a bit test survives fast-math, (s != s) does not
            if (ti.bit_cast(s, ti.i32) & 0x7F800000) == 0x7F800000 or ti.abs(s) > 1e30:
                ti.atomic_min(self.bad_node[None], i)
        return self.bad_node[None]


class Solver:
    """Explicit dynamics of one model. `step()` advances one time step; `advance(t)` many."""

    def __init__(self, model: Model, config: SolverConfig | None = None, terms=(), bodies=None):
        self.model = model
        self.cfg = config or SolverConfig()
        self.mf = ModelFields(model)
        self.state = State(model)
        self.tets = TetForces(self.mf, self.state)
        self.springs = SpringForces(self.mf, self.state)
        self.walls = WallContact(self.mf, self.state)
        self.integrator = Integrator(self.mf, self.state)
        self.gravity = tuple(float(c) for c in self.cfg.gravity_m_s2)  # [m/s^2] (Control: set_gravity)
        self.state.gravity[None] = self.gravity
        self.damping_per_s = self.cfg.damping_per_s  # Control: the study may change it per stage
        # terms and bodies may be given as factories solver -> object, for modules that need the
        # solver's state to exist first; they are built before the first step estimate
        self.terms = []
        self.bodies = None
        self.dt = float(self.cfg.dt_s or self.cfg.dt_max_s)
        self.dt_ref = self.dt
        self._dt_last = self.dt
        self.kick_dt = 0.5 * self.dt
        for t in terms:
            self.terms.append(t if hasattr(t, "apply") else t(self))
        if bodies is not None:
            self.bodies = bodies if hasattr(bodies, "integrate") else bodies(self)
        self.dt = self.stable_dt()
        self.dt_ref = self.dt  # wall penalty stiffness reference (kept fixed for the run)
        self._e0: float | None = None
        self._g0 = 0.0  # gravity potentials at the energy reference [J]
        self._e_scale = 0.0
        self.last_energy: EnergyReport | None = None

    def set_gravity(self, g) -> None:
        """Change the gravity vector [m/s^2] (a load control). The gravity potential's reference
        changes with it, so the energy balance starts again from the next check."""
        self.gravity = tuple(float(c) for c in g)
        self.state.gravity[None] = self.gravity
        self.rebase_energy()

    def rebase_energy(self) -> None:
        """Start the energy balance again at the next check (after a change of loads)."""
        self._e0 = None
        self._e_scale = 0.0
        for k in State.ACCUMULATED:
            self.state.energy[k][None] = 0.0
        for t in list(self.terms) + ([self.bodies] if self.bodies is not None else []):
            if hasattr(t, "rebase_energy"):
                t.rebase_energy()

    def set_prescribed_velocity(self, nodes, velocity) -> None:
        """Prescribe the velocity [m/s] of the fixed DOFs of `nodes` (a Control; 0 holds them)."""
        v = self.state.node_v_prescribed.to_numpy()
        nodes = np.asarray(nodes, np.int64)
        if nodes.size and (nodes.min() < 0 or nodes.max() >= self.model.n_nodes):
            raise ValueError("set_prescribed_velocity: node ids outside the mesh")
        v[nodes] = np.asarray(velocity, np.float32)
        self.state.node_v_prescribed.from_numpy(v)

    # ----------------------------------------------------------------- time step
    def stable_dt(self) -> float:
        """Stable step [s]: safety x min over tets (current shape), springs, terms and bodies."""
        if self.cfg.dt_s is not None:
            if self.bodies is not None and hasattr(self.bodies, "choose_substeps"):
                self.bodies.choose_substeps(self.cfg.dt_s / self.cfg.dt_safety, self.cfg.body_substeps_max)
            return float(self.cfg.dt_s)
        limits = [self.springs.stable_dt(self.model)]
        if self.model.n_tets:
            limits.append(float(self.tets.min_stable_dt()))
        limits += [t.stable_dt() for t in self.terms]
        if self.bodies is not None:
            if hasattr(self.bodies, "choose_substeps"):
                # the joints get as many substeps as it takes to leave the step to the other limits
                others = min(limits + [self.cfg.dt_max_s / self.cfg.dt_safety])
                self.bodies.choose_substeps(others, self.cfg.body_substeps_max)
            limits.append(self.bodies.stable_dt())
        dt = self.cfg.dt_safety * min(limits)
        if not math.isfinite(dt) or dt <= 0:
            raise InstabilityError(f"no finite stable time step (limits {limits} s); the model has no "
                                   "stiffness or a zero mass")
        return min(dt, self.cfg.dt_max_s)

    # ----------------------------------------------------------------- one step
    def step(self, measure: bool = False) -> None:
        """Advance one step of size self.dt. With measure, energies are recomputed at x_n."""
        st, dt = self.state, self.dt
        if measure:
            for k in State.MEASURED:
                st.energy[k][None] = 0.0
            st.min_j[None] = 1e30
        if self.model.n_tets:
            self.tets.forces(dt, measure)
        self.tets.gather_node_forces()
        if self.model.n_springs:
            self.springs.compute_spring_forces(dt, measure)
        for t in self.terms:
            t.apply(dt, measure)
        if self.model.n_walls:
            self.walls.apply_walls(dt, self.dt_ref, measure)
        # leapfrog with a varying step: v_{n+1/2} = v_{n-1/2} + (dt_{n-1} + dt_n)/2 a_n; the first
        # kick is dt/2 (bodies read solver.kick_dt too)
        self.kick_dt = 0.5 * dt if st.step == 0 else 0.5 * (self._dt_last + dt)
        if self.bodies is not None:
            self.bodies.integrate(dt, measure)
        self.integrator.integrate(dt, self.kick_dt, self.damping_per_s, measure)
        self._dt_last = dt
        st.time += dt
        st.step += 1
        if measure:
            self._energy_check()

    def advance(self, n_steps: int, on_check=None) -> None:
        """Take n_steps steps, with the checks and the CFL re-estimate at their intervals."""
        cfg = self.cfg
        for _ in range(int(n_steps)):
            s = self.state.step
            measure = (s % cfg.check_every) == 0
            if measure:
                self.state.bad_tet[None] = self.model.n_tets
            self.step(measure)
            if measure:
                self.check()
                if on_check is not None:
                    on_check(self)
            if cfg.dt_s is None and (s + 1) % cfg.dt_update_every == 0:
                self.dt = self.stable_dt()

    def advance_to(self, t_end: float, on_check=None) -> None:
        """Step until state.time >= t_end [s] (the last step is shortened to land on t_end)."""
        while self.state.time < t_end - 1e-12:
            remaining = t_end - self.state.time
            if remaining < self.dt:
                saved = self.dt
                self.dt = remaining
                self.advance(1, on_check)
                self.dt = saved
            else:
                self.advance(min(int(remaining / self.dt), self.cfg.check_every) or 1, on_check)

    # ----------------------------------------------------------------- checks
    def check(self) -> None:
        """Raise InstabilityError on a NaN, an inverted tet or a growing energy error."""
        st, m = self.state, self.model
        where = f"step {st.step} (t = {st.time * 1e3:.3f} ms, dt = {self.dt * 1e6:.3g} us)"
        bad = int(self.integrator.find_non_finite())
        if bad < m.n_nodes:
            raise InstabilityError(f"{where}: node {bad} has a non-finite position or velocity. "
                                   "Hint: the time step is too large for a stiffness (lower dt_safety, check "
                                   "moduli and penalty scales) or a load is unbounded.")
        e = int(st.bad_tet[None])
        if e < m.n_tets:
            part = m.part_names[int(m.tet_part[e])]
            raise InstabilityError(f"{where}: tet {e} (part {part!r}) is inverted (J <= 0). Hint: the "
                                   "part is too soft for its load, the step is too large, or contact lets "
                                   "a body pass through it.")
        rep = self.last_energy
        # the growth check measures against at least energy_floor_J, so float noise on a system
        # that holds almost no energy (the first steps of a gentle load) is not taken for a blow-up
        err = abs(rep.total - self._e0) / max(self._e_scale, self.cfg.energy_floor_J) if rep is not None \
            and self._e0 is not None else 0.0
        if rep is not None and self._e_scale > 0 and not err <= self.cfg.energy_growth_tol:
            raise InstabilityError(f"{where}: energy error {err:.1%} exceeds "
                                   f"{self.cfg.energy_growth_tol:.0%} (total {rep.total:.4g} J). Hint: "
                                   "the step is too large or a term adds energy.")

    def _energy_check(self) -> None:
        st = self.state
        stored = {k: float(st.energy[k][None]) for k in State.MEASURED}
        dissipated = {k: float(st.energy[k][None]) for k in State.ACCUMULATED}
        parts = list(self.terms) + ([self.bodies] if self.bodies is not None else [])
        for t in parts:
            stored.update(t.energy_stored())
            dissipated.update(t.energy_dissipated())
        total = sum(stored.values()) + sum(dissipated.values())
        # gravity potentials ('gravity', 'body_gravity') have an arbitrary origin: only their change moves
        gravity = sum(v for k, v in stored.items() if "gravity" in k)
        if self._e0 is None:
            self._e0 = total
            self._g0 = gravity
        moving = (sum(abs(v) for k, v in stored.items() if "gravity" not in k)
                  + sum(abs(v) for v in dissipated.values()) + abs(gravity - self._g0))
        self._e_scale = max(self._e_scale, moving)
        err = abs(total - self._e0) / self._e_scale if self._e_scale > 0 else 0.0
        self.last_energy = EnergyReport(st.step, st.time, stored, dissipated, total, err)

    def energy(self) -> EnergyReport:
        """The energies measured at the last check (every check_every steps)."""
        if self.last_energy is None:
            raise RuntimeError("no energy measured yet; take at least one step")
        return self.last_energy

    # ----------------------------------------------------------------- io helpers
    def tet_forces_at(self, x: np.ndarray, measure: bool = False) -> np.ndarray:
        """node_f (n_nodes, 3) f32 [N] of the tet phase alone (internal forces plus gravity on the
        physical mass) with the nodes moved to x (n_nodes, 3) [m]; with measure the strain energy
        is added to state.energy['strain']. For checks of the element law on a given shape."""
        self.state.node_x.from_numpy(np.asarray(x, np.float32))
        self.tets.forces(self.dt, measure)
        self.tets.gather_node_forces()
        return self.state.node_f.to_numpy()[: self.model.n_nodes]

    def positions(self) -> np.ndarray:
        """node_x as numpy (n_nodes, 3) [m]."""
        return self.state.node_x.to_numpy()[: self.model.n_nodes]

    def velocities(self) -> np.ndarray:
        """node_v as numpy (n_nodes, 3) [m/s] (at the last half step)."""
        return self.state.node_v.to_numpy()[: self.model.n_nodes]

    def wall_reaction(self) -> np.ndarray:
        """(n_walls, 3) f64 [N] total force of the nodes on each wall at the last step."""
        return self.state.wall_force.to_numpy()[: self.model.n_walls]

    def checkpoint(self) -> dict[str, np.ndarray]:
        """Everything needed to resume bit-for-bit: state, dt, energy bookkeeping, terms, bodies."""
        out = self.state.arrays()
        out["solver_dt"] = np.array(self.dt)
        out["solver_dt_ref"] = np.array(self.dt_ref)
        out["solver_dt_last"] = np.array(self._dt_last)
        out["solver_e0"] = np.array(np.nan if self._e0 is None else self._e0)
        out["solver_g0"] = np.array(self._g0)
        out["solver_e_scale"] = np.array(self._e_scale)
        out["solver_damping_per_s"] = np.array(self.damping_per_s)
        for i, t in enumerate(self.terms):
            if hasattr(t, "arrays"):
                out.update({f"term{i}_{k}": v for k, v in t.arrays().items()})
        if self.bodies is not None and hasattr(self.bodies, "arrays"):
            out.update({f"bodies_{k}": v for k, v in self.bodies.arrays().items()})
        return out

    def restore(self, data: dict[str, np.ndarray]) -> None:
        """Load a checkpoint written by `checkpoint()`."""
        self.state.load_arrays(data)
        self.dt = float(data["solver_dt"])
        self.dt_ref = float(data["solver_dt_ref"])
        self._dt_last = float(data["solver_dt_last"])
        e0 = float(data["solver_e0"])
        self._e0 = None if math.isnan(e0) else e0
        self._g0 = float(data["solver_g0"])
        self._e_scale = float(data["solver_e_scale"])
        self.damping_per_s = float(data["solver_damping_per_s"])
        for i, t in enumerate(self.terms):
            if hasattr(t, "load_arrays"):
                pre = f"term{i}_"
                t.load_arrays({k[len(pre):]: v for k, v in data.items() if k.startswith(pre)})
        if self.bodies is not None and hasattr(self.bodies, "load_arrays"):
            self.bodies.load_arrays({k[7:]: v for k, v in data.items() if k.startswith("bodies_")})
