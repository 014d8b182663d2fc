"""Hill muscle springs (STUDY.md §3, eqs. (1)-(4)): a solver force term.

One compiled kernel serves every activation pattern: activation is Control, a small field
`muscle_set_activation` (n_sets,) f32 that the study sets each step (`set_activation(t)` from an
`ActivationSchedule`, or `set_activation_values(...)`); the per-spring alpha is Model.

Per spring s with end nodes a, b: d = x_b - x_a, l = |d|, e = d/l, λ = l / l0,
    T = F_max A_set α f_a(λ) + F_PE(λ) + c (v_b - v_a)·e          (tension, N)
    f_a += T e,  f_b -= T e                                        (pulls the ends together)
The numpy twin of the elastic part is `taichi_thorax.model.muscles.hill_force`.

Energy bookkeeping (the solver's balance): the passive element is conservative and stored
('muscle_passive', measured); the contractile element's work is not: the work the body does on
it, ∫ F_CE dl, is reported as 'muscle_active' among the dissipated terms (negative when the
muscle does net positive work, i.e. shortens under tension); the damper's ∫ c (dl/dt)^2 dt is
'muscle_damping'. KE + stored + dissipated is then constant.

Rest length: `set_rest_lengths_from_current()` at the end of settling (the documented rule of
`taichi_thorax.model.muscles`).
"""

from collections.abc import Mapping

import numpy as np
import taichi as ti

from ...model.muscles import ActivationSchedule, MuscleModel
from ..fields import serialize_small
from ..term import Term

_EXP_CAP = 80.0  # exp() argument cap (f32 overflows near 88.7)


@ti.func
def hill_tension(lam, act, alpha, F_max, C_sh, C_PE):
    """F_max act f_a(λ) α + F_PE(λ) [N], eqs. (1)-(4); returns (tension, F_CE). Twin: hill_force."""
    u = (lam - 1.0) / C_sh
    f_ce = F_max * act * alpha * 1.25 * ti.exp(-u * u)
    f_pe = 0.0
    if lam > 1.0:
        f_pe = F_max / (ti.exp(C_PE) - 1.0) * (ti.exp(ti.min(C_PE / 1.05 * (lam - 1.0), _EXP_CAP)) - 1.0)
    return f_ce + f_pe, f_ce


@ti.func
def hill_passive_energy(lam, l0, F_max, C_PE):
    """l0 ∫_1^λ F_PE dλ' [J] (twin: model.muscles.hill_passive_energy)."""
    e = 0.0
    if lam > 1.0:
        b = C_PE / 1.05
        d = lam - 1.0
        e = l0 * F_max / (ti.exp(C_PE) - 1.0) * ((ti.exp(ti.min(b * d, _EXP_CAP)) - 1.0) / b - d)
    return e


@ti.data_oriented
class HillMuscles(Term):
    """The Hill springs as a solver term (`apply`, `stable_dt`, energies, checkpoints).

    ctx: the solver's TermContext (solver/term.py): the state the forces go into (node_u,
        node_v, node_f) and the body system, if any.
    muscles: MuscleModel arrays (taichi_thorax.model.muscles.build_muscles / muscles_from_mesh).
    schedule: optional ActivationSchedule for `set_activation(t)`.
    node_inv_mass: optional (n_nodes,) [1/kg] inverse effective node masses for the stable step;
        default: from the body system if the solver has one (`node_inverse_mass()`: a muscle on
        a light bone or cartilage segment sees the bone's point mobility, not the tissue mass
        lumped at the node), else 1/model.node_mass (0 where the mass is 0).
    Build it through the solver: `Solver(model, terms=[lambda ctx: HillMuscles(ctx, muscles)])`.
    """

    name = "muscles"

    def __init__(self, ctx, muscles: MuscleModel, schedule: ActivationSchedule | None = None,
                 node_inv_mass: np.ndarray | None = None, activation_max: float = 1.0):
        self.ctx, self.st, self.mus = ctx, ctx.state, muscles
        self.schedule = schedule
        if not 0.0 <= activation_max <= 1.0:
            raise ValueError(f"activation_max must lie in [0, 1], got {activation_max}")
        # the largest activation this run will set: the stable step bounds the contractile
        # element's tangent at it (quiet breathing drives ~7 % of maximum), set_activation_values
        # refuses more
        self.activation_max = float(activation_max)
        n = muscles.n_muscles
        self.n_muscles, self.n_sets = n, max(muscles.n_sets, 1)
        self._serial = serialize_small(n, weight=5.0)  # a Hill law and two node updates per spring
        sz = max(n, 1)
        self.muscle_nodes = ti.Vector.field(2, ti.i32, shape=sz)     # (n, 2) i32
        self.muscle_set = ti.field(ti.i32, shape=sz)                 # (n,) i32
        self.muscle_alpha = ti.field(ti.f32, shape=sz)               # (n,) [-]
        self.muscle_F_max = ti.field(ti.f32, shape=sz)               # (n,) [N]
        self.muscle_C_sh = ti.field(ti.f32, shape=sz)                # (n,) [-]
        self.muscle_C_PE = ti.field(ti.f32, shape=sz)                # (n,) [-]
        self.muscle_c = ti.field(ti.f32, shape=sz)                   # (n,) [N s/m]
        self.muscle_rest_length = ti.field(ti.f32, shape=sz)         # (n,) [m] State (reset once)
        self.muscle_set_activation = ti.field(ti.f32, shape=self.n_sets)  # (n_sets,) Control [-]
        self._uploaded: np.ndarray | None = None  # the activations last written to the device
        self.muscle_force = ti.field(ti.f32, shape=sz)               # (n,) [N] output: tension
        self.muscle_activation = ti.field(ti.f32, shape=sz)          # (n,) [-] output: A alpha
        self.muscle_stretch = ti.field(ti.f32, shape=sz)             # (n,) [-] output: λ
        self.node_inv_mass = ti.field(ti.f32, shape=max(ctx.model.n_nodes, 1))
        self.e_passive = ti.field(ti.f64, shape=())
        self.e_active = ti.field(ti.f64, shape=())
        self.e_damping = ti.field(ti.f64, shape=())
        self.scratch = ti.field(ti.f32, shape=())
        if n:
            for name in ("muscle_nodes", "muscle_set", "muscle_alpha", "muscle_F_max", "muscle_C_sh",
                         "muscle_C_PE", "muscle_c", "muscle_rest_length"):
                getattr(self, name).from_numpy(getattr(muscles, name))
        if node_inv_mass is None:
            node_inv_mass = self._default_inverse_mass()
        if ctx.model.n_nodes:
            self.node_inv_mass.from_numpy(np.asarray(node_inv_mass, np.float32))

    def _default_inverse_mass(self) -> np.ndarray:
        """From the body system when there is one, else 1/node_mass (0 where the mass is 0)."""
        if self.ctx.bodies is not None:
            return self.ctx.bodies.node_inverse_mass()
        m = self.ctx.model.node_mass.astype(np.float64)
        return np.where(m > 0, 1.0 / np.maximum(m, 1e-30), 0.0)

    # ----------------------------------------------------------------- control
    def set_activation_values(self, values) -> None:
        """Activation per set [-], in [0, 1]: a (n_sets,) array or {set name: value} (others kept)."""
        if isinstance(values, Mapping):
            cur = self.muscle_set_activation.to_numpy()
            for k, v in values.items():
                if k not in self.mus.set_names:
                    raise KeyError(f"no muscle set {k!r}; sets are {list(self.mus.set_names)}")
                cur[self.mus.set_names.index(k)] = v
            values = cur
        a = np.asarray(values, np.float32).reshape(-1)
        if a.shape != (self.n_sets,):
            raise ValueError(f"need {self.n_sets} activations (one per set {self.mus.set_names}), got {a.shape}")
        if np.any(~np.isfinite(a)) or np.any(a < 0) or np.any(a > 1):
            raise ValueError(f"activations must lie in [0, 1], got {a}")
        if np.any(a > self.activation_max * (1 + 1e-6) + 1e-9):
            raise ValueError(f"activations {a} exceed activation_max = {self.activation_max}, the ceiling the "
                             "stable step was computed for")
        if self._uploaded is not None and np.array_equal(a, self._uploaded):
            return  # as on the device already (a plateau, or no drive): no upload
        self.muscle_set_activation.from_numpy(a)
        self._uploaded = a.copy()

    def set_control(self, control) -> None:
        """Control.muscle_activation: the sets' activations from the next step."""
        if control.muscle_activation is not None:
            self.set_activation_values(control.muscle_activation)

    def set_activation(self, t: float) -> np.ndarray:
        """Set A(t) of every set from the schedule; returns the values."""
        if self.schedule is None:
            raise RuntimeError("HillMuscles has no ActivationSchedule; pass schedule= or use set_activation_values")
        a = self.schedule.values(t)
        self.set_activation_values(a)
        return a

    # ----------------------------------------------------------------- rest length rule
    @ti.kernel
    def _rest_from_current(self):
        for s in range(self.n_muscles):
            a, b = self.muscle_nodes[s][0], self.muscle_nodes[s][1]
            self.muscle_rest_length[s] = self.st.dx(a, b).norm()

    def set_rest_lengths_from_current(self) -> None:
        """l0 := current length of every muscle. Call once at the end of settling (the rule)."""
        if self.n_muscles:
            self._rest_from_current()

    def rest_lengths(self) -> np.ndarray:
        return self.muscle_rest_length.to_numpy()[: self.n_muscles]

    # ----------------------------------------------------------------- force term
    @ti.kernel
    def _apply(self, dt: ti.f32, measure: ti.template()):
        ti.loop_config(serialize=self._serial)
        for s in range(self.n_muscles):
            a, b = self.muscle_nodes[s][0], self.muscle_nodes[s][1]
            d = self.st.dx(a, b)
            length = ti.max(d.norm(), 1e-12)
            e = d / length
            l0 = self.muscle_rest_length[s]
            lam = length / l0
            act = self.muscle_set_activation[self.muscle_set[s]]
            alpha = self.muscle_alpha[s]
            F_max, C_PE = self.muscle_F_max[s], self.muscle_C_PE[s]
            t_el, f_ce = hill_tension(lam, act, alpha, F_max, self.muscle_C_sh[s], C_PE)
            rate = (self.st.node_v[b] - self.st.node_v[a]).dot(e)
            c = self.muscle_c[s]
            tension = t_el + c * rate
            self.st.node_f[a] += tension * e
            self.st.node_f[b] -= tension * e
            self.muscle_force[s] = tension
            self.muscle_activation[s] = act * alpha
            self.muscle_stretch[s] = lam
            self.e_active[None] += ti.cast(f_ce * rate * dt, ti.f64)
            self.e_damping[None] += ti.cast(c * rate * rate * dt, ti.f64)
            if ti.static(measure):
                self.e_passive[None] += ti.cast(hill_passive_energy(lam, l0, F_max, C_PE), ti.f64)

    def apply(self, dt: float, measure: bool) -> None:
        if self.n_muscles == 0:
            return
        if measure:
            self.e_passive[None] = 0.0
        self._apply(dt, measure)

    @ti.kernel
    def _stable_dt(self, margin: ti.f32, a_max: ti.f32) -> ti.f32:
        self.scratch[None] = 1e30
        for s in range(self.n_muscles):
            a, b = self.muscle_nodes[s][0], self.muscle_nodes[s][1]
            l0 = self.muscle_rest_length[s]
            lam = ti.max(self.st.dx(a, b).norm() / l0, 1.0) + margin
            F_max, C_PE, C_sh = self.muscle_F_max[s], self.muscle_C_PE[s], self.muscle_C_sh[s]
            # |dT/dλ| bound for any activation in [0, a_max] (see model.muscles.hill_tangent_bound)
            k = (a_max * F_max * self.muscle_alpha[s] * 1.25 * ti.sqrt(2.0) / C_sh * ti.exp(-0.5)
                 + F_max / (ti.exp(C_PE) - 1.0) * C_PE / 1.05 * ti.exp(ti.min(C_PE / 1.05 * (lam - 1.0), _EXP_CAP))) / l0
            w = self.node_inv_mass[a] + self.node_inv_mass[b]
            if w > 0 and k > 0:
                om = ti.sqrt(k * w)
                z = self.muscle_c[s] * w / (2.0 * om)
                ti.atomic_min(self.scratch[None], 2.0 / om * (ti.sqrt(1.0 + z * z) - z))
        return self.scratch[None]

    def stable_dt(self, margin: float = 0.05) -> float:
        """min over springs of 2/ω (√(1+ζ²) − ζ) with the tangent-stiffness bound at λ + margin [s]."""
        if self.n_muscles == 0:
            return float("inf")
        v = float(self._stable_dt(margin, self.activation_max))
        return v if v < 1e29 else float("inf")

    def rebase_energy(self) -> None:
        """Restart the contractile-work and damper accounts (Solver.rebase_energy calls it)."""
        self.e_active[None] = 0.0
        self.e_damping[None] = 0.0

    def energy_stored(self) -> dict[str, float]:
        return {"muscle_passive": float(self.e_passive[None])}

    def energy_dissipated(self) -> dict[str, float]:
        return {"muscle_active": float(self.e_active[None]), "muscle_damping": float(self.e_damping[None])}

    # ----------------------------------------------------------------- output and checkpoints
    def outputs(self) -> dict[str, np.ndarray]:
        """Per-spring cell data for VTK (of the last force pass): tension [N] (with damper),
        activation A·α [-], stretch λ [-], and rest length [m]."""
        n = self.n_muscles
        return {"muscle_force": self.muscle_force.to_numpy()[:n],
                "muscle_activation": self.muscle_activation.to_numpy()[:n],
                "muscle_stretch": self.muscle_stretch.to_numpy()[:n],
                "muscle_rest_length": self.rest_lengths()}

    def arrays(self) -> dict[str, np.ndarray]:
        return {"muscle_rest_length": self.muscle_rest_length.to_numpy(),
                "muscle_set_activation": self.muscle_set_activation.to_numpy(),
                "e_passive": np.array(self.e_passive[None]), "e_active": np.array(self.e_active[None]),
                "e_damping": np.array(self.e_damping[None])}

    def load_arrays(self, d: dict[str, np.ndarray]) -> None:
        self.muscle_rest_length.from_numpy(np.asarray(d["muscle_rest_length"], np.float32))
        self.muscle_set_activation.from_numpy(np.asarray(d["muscle_set_activation"], np.float32))
        self._uploaded = None
        self.e_passive[None] = float(d["e_passive"])
        self.e_active[None] = float(d["e_active"])
        self.e_damping[None] = float(d["e_damping"])
