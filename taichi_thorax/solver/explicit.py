"""The explicit central-difference (leapfrog) solver: a plain-Python `step()` over small kernels.

Leapfrog (central differences, equivalent to velocity Verlet; the first kick is a half step, so
that an initial velocity is a full-step one):
    a_n       = M^-1 f(x_n, v_{n-1/2}) - alpha v_{n-1/2}
    v_{n+1/2} = v_{n-1/2} + dt a_n
    x_{n+1}   = x_n + dt v_{n+1/2}      (stored as the f64 displacement u = x - x_0: fields.py)
Phases of one step (ARCHITECTURE.md): tet forces -> gather (+ gravity) -> springs -> extra force
terms (muscles, body contact) -> walls -> rigid bodies -> integrate -> checks.

Extension points, so each physics module stays in its own file (solver/term.py): a *term*
(`Term`: forces into state.node_f, its own step limit, energies, checkpoint arrays by name) and
a *body system* (`BodySystem`: the rigid bodies, integrated before the free nodes). The solver
builds both, once, from specs (callables `TermContext -> Term`), and then sets its step itself:
nothing outside writes `dt`. The loads a study changes (gravity, damping, activations, Pdi,
engaged supports, sliding) come as a `Control` (solver/control.py, `set_control`).
A kernel that sees a blow-up raises `errors.BlowUp`; `step()` turns it into the InstabilityError
report (`Solver.instability`) that every blow-up gets, whoever saw it first.
"""

import math
from dataclasses import dataclass, field

import numpy as np
import taichi as ti
from pydantic import Field

from ..config import Config
from ..model.build import Model
from .control import Control
from .clock import PhaseClock
from .errors import BlowUp, InstabilityError
from .fields import DISPLACEMENT_DTYPE, ModelFields, State, serialize_small
from .kernels.springs import SpringForces
from .kernels.tets import TetForces
from .kernels.walls import WallContact
from .term import BodySystem, Term, TermContext

# InstabilityError lives in errors.py (kernels raise through it without importing this driver)
__all__ = ["EnergyReport", "Equilibrium", "InstabilityError", "Solver", "SolverConfig"]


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
    wall_hold_dt_s: float | None = Field(default=None, ge=1e-6, le=1e-2,
                                         description="[s] time scale of the rigid walls' penalty, k = s m / t^2 "
                                                     "(kernels/walls.py), at most the first step; None: the "
                                                     "first step. Fixed for the run, so the walls do not soften "
                                                     "when the step grows")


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


@dataclass
class Equilibrium:
    """How far the state is from static equilibrium (`Solver.equilibrium`), from the forces of the
    last step.

    residual_force_ratio: |f| over the free DOFs (and the free bodies' net forces) divided by |m g|
        over the same DOFs and bodies [-]: 0 in equilibrium; the damping force is not in f.
    support_to_weight: the supports' force along the weight, -S.W / |W|^2 [-]: 1 in equilibrium.
    residual_N: the numerator of the ratio [N]; weight_N (3,) [N] the whole model's weight W;
    support_N (3,) [N] S, the force of every support on the model: held DOFs, walls, support
        terms, clamped bodies and joints to the ground.
    """

    step: int
    time: float
    residual_force_ratio: float
    support_to_weight: float
    residual_N: float
    weight_N: np.ndarray
    support_N: np.ndarray

    def as_dict(self) -> dict:
        """JSON-able: a ratio with no weight to compare with (zero gravity: inf or NaN) is None."""
        def ratio(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"step": self.step, "time_s": self.time, "residual_force_ratio": ratio(self.residual_force_ratio),
                "support_to_weight": ratio(self.support_to_weight), "residual_N": self.residual_N,
                "weight_N": [float(c) for c in self.weight_N], "support_N": [float(c) for c in self.support_N]}


@ti.data_oriented
class Integrator:
    """The `integrate` phase for free nodes, and the NaN check."""

    def __init__(self, mf: ModelFields, st: State):
        self.mf, self.st = mf, st
        self.bad_node = ti.field(ti.i32, shape=())
        self._serial = serialize_small(mf.n_nodes)  # fields.serialize_small

    @ti.kernel
    def integrate(self, dt: ti.f32, kick: ti.f32, alpha: ti.f32, measure: ti.template()):
        """v += kick a; u += dt v (u the f64 displacement: the fields module says why). kick =
        (dt_prev + dt)/2, except dt/2 on the very first step, which turns the initial full-step
        velocity v_0 into v_{1/2}. The velocity at step n, for the kinetic energy, is
        v_{n+1/2} - dt/2 a_n in both cases."""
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
                    x = ti.cast(self.mf.node_x0[i], ti.f64) + ti.cast(self.st.node_u[i], ti.f64)
                    self.st.energy_gravity[None] -= ti.cast(self.mf.node_mass_phys[i], ti.f64) * ti.cast(gravity, ti.f64).dot(x)
                self.st.node_v[i] = v
                self.st.node_u[i] += ti.cast(dt * v, DISPLACEMENT_DTYPE)

    @ti.kernel
    def find_non_finite(self) -> ti.i32:
        """Smallest node index with a non-finite position or velocity (n_nodes if none)."""
        self.bad_node[None] = self.mf.n_nodes
        for i in range(self.mf.n_nodes):
            # the f64 displacement cast to f32 is inf beyond 3e38, so one f32 test covers both
            s = ti.cast(self.st.node_u[i].sum(), ti.f32) + self.st.node_v[i].sum()
            # exponent bits all set = inf or NaN; a bit test survives fast-math, (s != s) does not
            if (ti.bit_cast(s, ti.i32) & 0x7F800000) == 0x7F800000 or ti.abs(s) > 1e30:
                ti.atomic_min(self.bad_node[None], i)
        return self.bad_node[None]


class Solver:
    """Explicit dynamics of one model. `step()` advances one time step; `advance(t)` many."""

    def __init__(self, model: Model, config: SolverConfig | None = None, terms=(), bodies=None):
        """terms: specs `TermContext -> Term`; bodies: a spec `TermContext -> BodySystem` or None.
        The body system is built first, so that the terms see it (the muscles' step uses the
        bones' point mobility); then the stable step and the walls' reference step."""
        self.model = model
        self.cfg = config or SolverConfig()
        self.mf = ModelFields(model)
        self.state = State(model, self.mf)
        self.tets = TetForces(self.mf, self.state)
        self.springs = SpringForces(self.mf, self.state)
        self.walls = WallContact(self.mf, self.state)
        self.integrator = Integrator(self.mf, self.state)
        self.gravity = tuple(float(c) for c in self.cfg.gravity_m_s2)  # [m/s^2] (Control)
        self.state.gravity[None] = self.gravity
        self.damping_per_s = self.cfg.damping_per_s  # [1/s] (Control)
        ctx = TermContext(model, self.mf, self.state, self.tets)
        self.bodies = _built(bodies(ctx), BodySystem, "bodies") if bodies is not None else None
        ctx = TermContext(model, self.mf, self.state, self.tets, self.bodies)
        self.terms = tuple(_built(spec(ctx), Term, f"terms[{i}]") for i, spec in enumerate(terms))
        names = [t.name for t in self.terms]
        dup = sorted({n for n in names if names.count(n) > 1} | ({"bodies"} & set(names)))
        if dup:
            raise ValueError(f"Solver: term names must be unique (they key the checkpoint); repeated: {dup}")
        self._dt_last = 0.0
        self.kick_dt = 0.0
        self.dt = self.stable_dt()
        self._dt_last = self.dt
        self.kick_dt = 0.5 * self.dt
        # the walls' penalty k = s m / dt_ref^2 (kernels/walls.py) on a fixed time scale
        self.dt_ref = min(self.dt, self.cfg.wall_hold_dt_s) if self.cfg.wall_hold_dt_s else self.dt
        self._e0: float | None = None
        self._g0 = 0.0  # gravity potentials at the energy reference [J]
        self._e_scale = 0.0
        self.last_energy: EnergyReport | None = None
        self.clock: PhaseClock | None = None  # set to time the step's phases (thorax bench --study)

    def term(self, name: str) -> Term | None:
        """The term called `name` (None when the solver has none)."""
        return next((t for t in self.terms if t.name == name), None)

    def terms_of(self, kind: type) -> list:
        """The terms that are instances of `kind`, in their order."""
        return [t for t in self.terms if isinstance(t, kind)]

    def _parts(self) -> list:
        return list(self.terms) + ([self.bodies] if self.bodies is not None else [])

    def set_control(self, control: Control) -> None:
        """Apply `control` from the next step (fields left None keep their values): gravity
        (which restarts the energy balance), damping, then every term and the body system."""
        if control.gravity_m_s2 is not None:
            g = tuple(float(c) for c in control.gravity_m_s2)
            if len(g) != 3 or not all(math.isfinite(c) for c in g):
                raise ValueError(f"Control.gravity_m_s2 must be 3 finite numbers, got {control.gravity_m_s2}")
            if g != self.gravity:
                self.set_gravity(g)
        if control.damping_per_s is not None:
            if not (math.isfinite(control.damping_per_s) and control.damping_per_s >= 0):
                raise ValueError(f"Control.damping_per_s must be finite and >= 0, got {control.damping_per_s}")
            self.damping_per_s = float(control.damping_per_s)
        for t in self._parts():
            t.set_control(control)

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
        for t in self._parts():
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
            if self.bodies is not None:
                self.bodies.choose_substeps(self.cfg.dt_s / self.cfg.dt_safety, self.cfg.body_substeps_max,
                                            self._dt_last if self.state.step > 0 else 0.0)
            return float(self.cfg.dt_s)
        limits = [self.springs.stable_dt(self.model)]
        if self.model.n_tets:
            limits.append(float(self.tets.min_stable_dt()))
        limits += [t.stable_dt() for t in self.terms]
        if self.bodies is not None:
            # the joints get as many substeps as it takes to leave the step to the other limits
            others = min(limits + [self.cfg.dt_max_s / self.cfg.dt_safety])
            self.bodies.choose_substeps(others, self.cfg.body_substeps_max,
                                        self._dt_last if self.state.step > 0 else 0.0)
            limits.append(self.bodies.stable_dt())
        dt = self.cfg.dt_safety * min(limits)
        if not math.isfinite(dt) or dt <= 0:
            if self.state.step > 0:  # the shapes that went into the estimate have blown up
                raise self.instability(f"the stable step estimate is not finite (limits {limits} s)")
            raise InstabilityError(f"no finite stable time step (limits {limits} s); the model has no "
                                   "stiffness or a zero mass", step=0, time_s=0.0, cause="no stable step")
        return min(dt, self.cfg.dt_max_s)

    # ----------------------------------------------------------------- one step
    def step(self, measure: bool = False) -> None:
        """Advance one step of size self.dt. With measure, energies are recomputed at x_n."""
        try:
            self._step(measure)
        except BlowUp as err:  # a kernel saw the blow-up before the check did: the same report
            raise self.instability(err.what, err.nodes) from None

    def _step(self, measure: bool) -> None:
        st, dt, clock = self.state, self.dt, self.clock
        if clock is not None:
            clock.start()
        if measure:
            for k in State.MEASURED:
                st.energy[k][None] = 0.0
            st.min_j[None] = 1e30
        if self.model.n_tets:
            self.tets.forces(dt, measure)
        if clock is not None:
            clock.mark("tets")
        self.tets.gather_node_forces()
        if clock is not None:
            clock.mark("gather")
        if self.model.n_springs:
            self.springs.compute_spring_forces(dt, measure)
            if clock is not None:
                clock.mark("springs")
        for t in self.terms:
            t.apply(dt, measure)
            if clock is not None:
                clock.mark(t.name)
        if self.model.n_walls:
            self.walls.apply_walls(dt, self.dt_ref, measure)
            if clock is not None:
                clock.mark("walls")
        # leapfrog with a varying step: v_{n+1/2} = v_{n-1/2} + (dt_{n-1} + dt_n)/2 a_n; the first
        # kick is dt/2 (bodies read solver.kick_dt too)
        self.kick_dt = 0.5 * dt if st.step == 0 else 0.5 * (self._dt_last + dt)
        if self.bodies is not None:
            self.bodies.integrate(dt, self.kick_dt, measure)
            if clock is not None:
                clock.mark("bodies")
        self.integrator.integrate(dt, self.kick_dt, self.damping_per_s, measure)
        if clock is not None:
            clock.mark("integrate")
        self._dt_last = dt
        st.time += dt
        st.step += 1
        if measure:
            self._energy_check()

    def advance(self, n_steps: int, on_check=None, dt: float | None = None) -> None:
        """Take n_steps steps, with the checks and the CFL re-estimate at their intervals.

        dt: take these steps with this size [s] instead of the solver's (to land on a stage's
        end); it must not exceed the stable step. The solver's own step is kept for later steps,
        and a re-estimate due within these steps still updates it."""
        cfg = self.cfg
        if dt is not None and not (0.0 < dt <= self.dt * (1 + 1e-9)):
            raise ValueError(f"advance: dt = {dt!r} s must lie in (0, {self.dt:.6g}] (the stable step)")
        for _ in range(int(n_steps)):
            s = self.state.step
            measure = (s % cfg.check_every) == 0
            if measure:
                self.state.bad_tet[None] = self.model.n_tets
            own = self.dt
            if dt is not None:
                self.dt = dt
            try:
                self.step(measure)
            finally:
                self.dt = own
            if measure:
                if self.clock is not None:
                    self.clock.start()
                self.check()
                if on_check is not None:
                    on_check(self)
                if self.clock is not None:
                    self.clock.mark("checks")
            if cfg.dt_s is None and (s + 1) % cfg.dt_update_every == 0:
                if self.clock is not None:
                    self.clock.start()
                self.dt = self.stable_dt()
                if self.clock is not None:
                    self.clock.mark("stable_dt")

    def advance_to(self, t_end: float, on_check=None) -> None:
        """Step until state.time >= t_end [s] (the last step is shortened to land on t_end)."""
        while self.state.time < t_end - 1e-12:
            remaining = t_end - self.state.time
            if remaining < self.dt:
                self.advance(1, on_check, dt=remaining)
            else:
                self.advance(min(int(remaining / self.dt), self.cfg.check_every) or 1, on_check)

    # ----------------------------------------------------------------- checks
    def check(self) -> None:
        """Raise InstabilityError on a NaN, an inverted tet or a growing energy error."""
        st, m = self.state, self.model
        if int(self.integrator.find_non_finite()) < m.n_nodes or int(st.bad_tet[None]) < m.n_tets:
            raise self.instability()
        rep = self.last_energy
        # the growth check measures against at least energy_floor_J, so float noise on a system
        # that holds almost no energy (the first steps of a gentle load) is not taken for a blow-up
        err = abs(rep.total - self._e0) / max(self._e_scale, self.cfg.energy_floor_J) if rep is not None \
            and self._e0 is not None else 0.0
        if rep is not None and self._e_scale > 0 and not err <= self.cfg.energy_growth_tol:
            raise self.instability(f"the energy error {err:.1%} exceeds {self.cfg.energy_growth_tol:.0%} "
                                   f"(total {rep.total:.4g} J)")

    def instability(self, cause: str | None = None, nodes=()) -> InstabilityError:
        """The one report of a blow-up, whoever found it: step, time and step size, the tet or
        node and its part, and the `dt_s` hint (returned, for the caller to raise).

        What it names, in this order: the first node with a non-finite position or velocity;
        among `nodes` (those a kernel saw running away) the one that moved most; the first
        inverted tet (J <= 0) since the last check; else the fastest node. An inverted tet is
        named besides a node found first. `cause`: what the kernel or check saw, for the message."""
        st, m = self.state, self.model
        where = f"step {st.step} (t = {st.time * 1e3:.3f} ms, dt = {self.dt * 1e6:.4g} us)"
        bad = int(self.integrator.find_non_finite())
        e = int(st.bad_tet[None])
        inverted = e if e < m.n_tets else None
        cand = np.asarray([n for n in nodes if 0 <= n < m.n_nodes], np.int64)
        tet = node = None
        if bad < m.n_nodes:
            node, found = bad, "has a non-finite position or velocity"
        elif cand.size:
            u = st.node_u.to_numpy()[: m.n_nodes].astype(np.float64)
            node = int(cand[np.argmax(np.linalg.norm(u[cand], axis=1))])
            found = f"has run away (|u| = {np.linalg.norm(u[node]):.3g} m)"
        elif inverted is not None:
            tet, found = inverted, "is inverted (J <= 0)"
        else:
            v = self.velocities()
            node = int(np.argmax(np.linalg.norm(v, axis=1))) if m.n_nodes else 0
            found = f"moves fastest (|v| = {np.linalg.norm(v[node]):.3g} m/s)"
        if tet is not None:
            number, part = self._tet_label(tet)
            subject, tet = f"tet {number} (part {part!r})", number
        else:
            part = self.node_part(node)
            subject = f"node {node} (part {part!r})"
        also = ""
        if inverted is not None and tet is None:
            number, tpart = self._tet_label(inverted)
            also = f"; tet {number} (part {tpart!r}) is inverted (J <= 0)"
        dt_now = (f"[solver] dt_s = {self.cfg.dt_s:.3g} s" if self.cfg.dt_s is not None
                  else f"the CFL step x dt_safety {self.cfg.dt_safety:g}")
        msg = (f"{where}: the run blew up: {subject} {found}{also}" + (f"; {cause}" if cause else "")
               + f". Hint: the time step is too large for a stiffness or a mass (now {dt_now}): set a smaller "
               "dt_s under [solver] (or leave it out, for the stable step estimate) or lower dt_safety; also check "
               "the part's moduli, the penalty scales and the loads.")
        return InstabilityError(msg, step=st.step, time_s=st.time, dt_s=self.dt, tet=tet, node=node, part=part,
                                cause=cause or found)

    def _tet_label(self, tet: int) -> tuple[int, str]:
        """(number, part) of model tet `tet`: numbered as in the mesh file the user gave
        (model.build's meta 'tet_file_id', else the mesh's order 'tet_order'; the model's own
        order is sorted for locality)."""
        m = self.model
        meta = m.meta if isinstance(m.meta, dict) else {}
        order = meta.get("tet_file_id", meta.get("tet_order"))
        number = int(order[tet]) if order is not None and tet < len(order) else int(tet)
        return number, m.part_names[int(m.tet_part[tet])]

    def node_part(self, node: int) -> str:
        """The part of a node: that of its first tet, else its rigid body's name, else 'none'."""
        m = self.model
        lo, hi = int(m.node_tet_ptr[node]), int(m.node_tet_ptr[node + 1])
        if hi > lo:
            return m.part_names[int(m.tet_part[int(m.node_tet_ref[lo]) // 4])]
        bm = self.bodies.bm if self.bodies is not None else None
        if bm is not None:
            owner = np.searchsorted(bm.body_node_ptr, np.flatnonzero(bm.body_node_idx == node), side="right") - 1
            if owner.size:
                return f"body {bm.body_names[int(owner[0])]}"
        return "none"

    def _energy_check(self) -> None:
        st = self.state
        stored = {k: float(st.energy[k][None]) for k in State.MEASURED}
        dissipated = {k: float(st.energy[k][None]) for k in State.ACCUMULATED}
        for t in self._parts():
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

    def equilibrium(self) -> Equilibrium:
        """How far the state is from static equilibrium (`Equilibrium`), from the forces of the
        last step (those at x_n, before the mass damping): no force pass of its own, so nothing
        changes (the friction and viscous histories are left alone).

        Free DOFs are those of free nodes (node_kind 0) that are not held; the bodies' share
        (free bodies' net forces, clamps and ground joints) comes from the body system's
        `static_balance()`, the support terms' from their `support_force()`, the walls' from
        `wall_reaction()`. Over the free DOFs the forces sum to W + S (internal forces cancel),
        so support_to_weight = 1 once the residual vanishes."""
        if self.state.step == 0:
            raise RuntimeError("equilibrium: take at least one step first (it reads the last step's forces)")
        m, n = self.model, self.model.n_nodes
        f = self.state.node_f.to_numpy()[:n].astype(np.float64)
        g = np.asarray(self.gravity, np.float64)
        w_node = m.node_mass_phys.astype(np.float64)[:, None] * g
        own = (m.node_kind == 0)[:, None]                 # nodes the integrator moves
        free = own & (m.node_fixed == 0)
        held = own & (m.node_fixed != 0)
        r2, w2 = float((f[free] ** 2).sum()), float((w_node[free] ** 2).sum())
        weight = w_node[own[:, 0]].sum(axis=0)
        support = -np.where(held, f, 0.0).sum(axis=0)     # the reactions of the held DOFs
        if m.n_walls:
            support -= self.wall_reaction().sum(axis=0)   # wall_force is the nodes' force on the wall
        for t in self.terms:
            f_t = t.support_force()
            if f_t is not None:
                support += np.asarray(f_t, np.float64)
        b = self.bodies.static_balance() if self.bodies is not None else None
        if b is not None:
            r2 += float((b["residual_N"] ** 2).sum())
            w2 += float((b["free_weight_N"] ** 2).sum())
            weight = weight + b["weight_N"]
            support = support + b["support_N"]
        ww = float(weight @ weight)
        return Equilibrium(step=self.state.step, time=self.state.time,
                           residual_force_ratio=math.sqrt(r2 / w2) if w2 > 0 else (0.0 if r2 == 0 else math.inf),
                           support_to_weight=float(-(support @ weight) / ww) if ww > 0 else math.nan,
                           residual_N=math.sqrt(r2), weight_N=weight, support_N=support)

    # ----------------------------------------------------------------- io helpers
    def tet_forces_at(self, x: np.ndarray, measure: bool = False) -> np.ndarray:
        """node_f (n_nodes, 3) f32 [N] of the tet phase alone (internal forces plus gravity on the
        physical mass) with the nodes moved to x (n_nodes, 3) [m]; with measure the strain energy
        is added to state.energy['strain']. For checks of the element law on a given shape."""
        self.state.set_positions(x)
        self.tets.forces(self.dt, measure)
        self.tets.gather_node_forces()
        return self.state.node_f.to_numpy()[: self.model.n_nodes]

    def positions(self) -> np.ndarray:
        """(n_nodes, 3) f64 [m] node positions, reference + displacement."""
        return self.state.positions(self.model.n_nodes)

    def displacements(self) -> np.ndarray:
        """(n_nodes, 3) f64 [m] node displacements from the reference model.node_x0."""
        return self.state.node_u.to_numpy()[: self.model.n_nodes].astype(np.float64)

    def set_positions(self, x: np.ndarray) -> None:
        """Move the nodes to x (n_nodes, 3) [m] (before a run, or for checks of the forces)."""
        self.state.set_positions(x)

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
        for t in self._parts():
            pre = "bodies_" if t is self.bodies else f"term_{t.name}_"
            out.update({pre + k: v for k, v in t.arrays().items()})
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
        for t in self._parts():
            pre = "bodies_" if t is self.bodies else f"term_{t.name}_"
            t.load_arrays({k[len(pre):]: v for k, v in data.items() if k.startswith(pre)})


def _built(obj, kind: type, where: str):
    """The object a spec built, checked to be a `kind` (Term or BodySystem)."""
    if not isinstance(obj, kind):
        raise TypeError(f"Solver: {where} must be a spec (a callable TermContext -> {kind.__name__}); it built "
                        f"a {type(obj).__name__}")
    return obj
