"""Active intercostal muscles: the Hill law (numpy twin), its validated config, alpha and A(t).

The Hill law of STUDY.md §3. Each muscle is a 1-D spring whose tension is
    F_mus = F_CE + F_PE,        F_CE = F_SE                                         (1)
    F_CE  = F_max · A(t) · f_a(λ) · α,    F_max = PCSA · σ_max                    (2)
    f_a(λ) = 1.25 · exp( −((λ − 1) / C_sh)² )                                       (3)
    F_PE  = F_max / (exp(C_PE) − 1) · ( exp( C_PE/1.05 · (λ − 1) ) − 1 )   λ > 1, else 0   (4)
with λ = l / l0. The series element is rigid (F_CE = F_SE), as in LS-DYNA *MAT_SPRING_MUSCLE
(S15, passive law with KSH = C_PE and LMAX = 1.05) and OpenRadioss /PROP/TYPE46. S15 has no
damping, so an optional parallel damper F_d = c dl/dt is added (`HillParams.damping_N_s_m`).
Tension is positive and pulls the two end nodes together. The in-kernel twin is
`taichi_thorax.solver.kernels.muscles.hill_tension`; the tests compare the two.

Rest length rule: l0 of each muscle is its length at the END OF SETTLING (STUDY.md §4 stage 1).
The model arrays carry the mesh (standing-shape) lengths as the initial l0; the study calls
`HillMuscles.set_rest_lengths_from_current()` once, at the end of the posture stage, before any
activation (activation is 0 during settling, so only the passive law acts then, and with the
standing-shape l0 it is nearly slack). From then on λ = 1 at the settled posture, where f_a has
its peak 1.25.

Activation A(t) is Control, not Model: the kernel reads one activation per spring set from a
small field each step; a schedule (`ActivationSchedule`) turns time into those values.

Default A(t) shapes (documented fifth-order polynomials). Times are in *phase time* τ: τ in
[0, 1] is inspiration and τ in [1, 2] is expiration (each mapped linearly onto its duration), so
τ = 0.9 is "90% of inspiratory time" whatever the inspiratory fraction. With the quintic
smoothstep S(s) = 10 s³ − 15 s⁴ + 6 s⁵ (S(0) = 0, S(1) = 1, S' = S'' = 0 at both ends):
    A(t) = a · S((t − t_on) / (t_pk − t_on))            t_on ≤ t ≤ t_pk   (rise)
    A(t) = a · (1 − S((t − t_pk) / (t_end − t_pk)))      t_pk ≤ t ≤ t_end  (relaxation)
    A(t) = 0 elsewhere,  with t_x the time of phase τ_x.
Both pieces are fifth-order polynomials in time, monotone, C² at every joint and between 0 and a.
- inspiratory: τ_on = 0 (start of inspiration), τ_pk = 0.9 (maximum toward end-inspiration),
  τ_end = 1.5 (relaxed by mid-expiration: the post-inspiratory decay of intercostal EMG);
- expiratory: τ_on = 1.0 (start of expiration), τ_pk = 1.5 (maximum at mid-expiration),
  τ_end = 2.0 (relaxed at end-expiration).
Onsets can be delayed per set (STUDY.md §3: dorsal EIC onset ~0.29-0.43 of T_i, parasternals
within 0.1-0.33), by setting `onset`. A user table (CSV with columns time_ms, activation; time
from the start of breathing) replaces the polynomial for a set (`table_csv` or inline `table`).

Per-set defaults (role and onset of A(t), alpha per intercostal space) come from the sets'
declarations (taichi_thorax.muscle_sets): eic_lateral, eic_dorsal (onset 0.29, the 3rd-space
value), iic_parasternal and the scalenes are inspiratory, iic_lateral expiratory. The config's
defaults hold the sets of the default model; a declared set outside it (default False) takes its
declaration's alpha and curve unless the config names it.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from ..config import Config
from ..errors import ThoraxError
# re-exported: the declarations are the one source of set names and per-set tables
from ..muscle_sets import (ALPHA_EIC_DORSAL, ALPHA_EIC_LATERAL, ALPHA_IIC_PARASTERNAL, N_SPACES,  # noqa: F401
                           REGISTRY, SET_NAMES, is_declared, muscle_set, muscle_sets)
PE_LMAX = 1.05  # the 1.05 of eq. (4) (S15's LMAX)


# ----------------------------------------------------------------------------- the law
def hill_active_fl(stretch, C_sh: float = 0.8):
    """f_a(λ) = 1.25 exp(−((λ − 1)/C_sh)²), eq. (3) [-]."""
    lam = np.asarray(stretch, dtype=float)
    return 1.25 * np.exp(-(((lam - 1.0) / C_sh) ** 2))


def hill_passive(stretch, F_max: float = 70.0, C_PE: float = 8.0, lmax: float = PE_LMAX):
    """F_PE(λ), eq. (4) [N]: zero for λ <= 1."""
    lam = np.asarray(stretch, dtype=float)
    arg = np.where(lam > 1.0, C_PE / lmax * (lam - 1.0), 0.0)
    return np.where(lam > 1.0, F_max / np.expm1(C_PE) * np.expm1(arg), 0.0)


def hill_passive_energy(stretch, rest_length, F_max: float = 70.0, C_PE: float = 8.0, lmax: float = PE_LMAX):
    """Stored energy of the passive element [J]: l0 ∫_1^λ F_PE dλ'."""
    lam = np.asarray(stretch, dtype=float)
    b = C_PE / lmax
    d = np.maximum(lam - 1.0, 0.0)
    return np.asarray(rest_length) * F_max / np.expm1(C_PE) * (np.expm1(b * d) / b - d)


def hill_force(stretch, activation, alpha=1.0, F_max: float = 70.0, C_sh: float = 0.8, C_PE: float = 8.0):
    """Muscle tension F_mus = F_max A f_a(λ) α + F_PE(λ) [N], eqs. (1)-(4) (no damper).

    stretch λ = l/l0 [-], activation A in [0, 1] [-], alpha α [-]; arrays broadcast.
    Positive is tension (pulls the end nodes together).
    """
    return (F_max * np.asarray(activation, float) * hill_active_fl(stretch, C_sh) * np.asarray(alpha, float)
            + hill_passive(stretch, F_max, C_PE))


def hill_tangent_bound(stretch, F_max: float, C_sh: float, C_PE: float, alpha_max_activation: float = 1.0,
                       lmax: float = PE_LMAX):
    """An upper bound of |dF_mus/dλ| [N] at stretch λ for any activation <= alpha_max_activation.

    max |f_a'| = 1.25 sqrt(2)/C_sh e^(-1/2); F_PE' = F_max/(e^C - 1) C/lmax e^(C/lmax (λ-1)).
    Used for the explicit stable step (with a margin on λ by the caller).
    """
    lam = np.maximum(np.asarray(stretch, float), 1.0)
    fa = 1.25 * np.sqrt(2.0) / C_sh * np.exp(-0.5)
    return F_max * alpha_max_activation * fa + F_max / np.expm1(C_PE) * C_PE / lmax * np.exp(C_PE / lmax * (lam - 1.0))


# ----------------------------------------------------------------------------- activation A(t)
def quintic_smoothstep(s):
    """S(s) = 10 s³ − 15 s⁴ + 6 s⁵ on [0, 1] (clipped outside)."""
    s = np.clip(np.asarray(s, float), 0.0, 1.0)
    # clipped again: near s = 1 the rounded polynomial exceeds 1 by a few ulp, and 1 - S (the
    # falling piece) would then be a tiny negative activation, which set_activation rejects
    return np.clip(s * s * s * (10.0 + s * (-15.0 + 6.0 * s)), 0.0, 1.0)


class BreathTiming(Config):
    """Timing of the breathing stage (STUDY.md §4 stage 2)."""

    start_s: float = Field(default=2.0, ge=0.0, le=1e3,
                           description="[s] simulation time at which breathing starts (end of the 2000 ms settling)")
    breath_s: float = Field(default=1.0, gt=0.0, le=60.0, description="[s] duration of the breath (1000 ms)")
    inspiratory_fraction: float = Field(
        default=0.4, gt=0.05, lt=0.95,
        description="[-] T_i / T; default 0.4 (at rest inspiration takes 1/3 to 2/5 of a breath)")

    @property
    def t_insp_s(self) -> float:
        return self.breath_s * self.inspiratory_fraction

    @property
    def t_exp_s(self) -> float:
        return self.breath_s - self.t_insp_s

    def phase_time(self, t) -> np.ndarray:
        """τ(t): 0..1 over inspiration, 1..2 over expiration; < 0 before, > 2 after the breath."""
        u = np.asarray(t, float) - self.start_s
        ti, te = self.t_insp_s, self.t_exp_s
        return np.where(u <= ti, u / ti, 1.0 + (u - ti) / te)

    def time_of_phase(self, tau) -> np.ndarray:
        """Inverse of `phase_time` [s]."""
        tau = np.asarray(tau, float)
        ti, te = self.t_insp_s, self.t_exp_s
        return self.start_s + np.where(tau <= 1.0, tau * ti, ti + (tau - 1.0) * te)


_ROLE_DEFAULTS = {"inspiratory": (0.0, 0.9, 1.5), "expiratory": (1.0, 1.5, 2.0)}


class ActivationCurve(Config):
    """A(t) of one spring set: a documented quintic (see the module docstring) or a table."""

    role: Literal["inspiratory", "expiratory"] = Field(
        default="inspiratory", description="sets the default onset/peak/end of the quintic")
    shape: Literal["quintic", "table", "off"] = Field(default="quintic", description="quintic | table | off")
    amplitude: float = Field(default=1.0, ge=0.0, le=1.0, description="[-] maximum activation a")
    onset: float | None = Field(default=None, ge=0.0, le=2.0, description="[phase] τ_on (0..1 insp, 1..2 exp)")
    peak: float | None = Field(default=None, ge=0.0, le=2.0, description="[phase] τ_pk")
    end: float | None = Field(default=None, ge=0.0, le=2.0, description="[phase] τ_end")
    table_csv: str | None = Field(default=None, description="CSV with columns time_ms, activation (from breath start)")
    table: tuple[tuple[float, float], ...] | None = Field(
        default=None, description="inline (time_ms, activation) pairs, time from the breath start")

    @model_validator(mode="after")
    def _check(self):
        on, pk, end = self.phases
        if self.shape == "quintic" and not on < pk < end:
            raise ValueError(f"need onset < peak < end in phase time, got {on}, {pk}, {end}")
        if self.shape == "table":
            if (self.table_csv is None) == (self.table is None):
                raise ValueError("shape 'table' needs exactly one of table_csv or table")
            if self.table is not None:
                _check_table(np.array(self.table, float), "table")
        return self

    @property
    def phases(self) -> tuple[float, float, float]:
        d = _ROLE_DEFAULTS[self.role]
        return (d[0] if self.onset is None else self.onset, d[1] if self.peak is None else self.peak,
                d[2] if self.end is None else self.end)

    def table_array(self, base_dir: str | Path | None = None) -> np.ndarray:
        """(k, 2) [ms, -] the table of a 'table' curve (reads the CSV)."""
        if self.table is not None:
            return np.array(self.table, float)
        path = Path(self.table_csv)
        if base_dir is not None and not path.is_absolute():
            path = Path(base_dir) / path
        return read_activation_csv(path)


def _check_table(a: np.ndarray, where: str) -> np.ndarray:
    if a.ndim != 2 or a.shape[1] != 2 or len(a) < 2:
        raise MuscleError(f"{where}: an activation table needs at least two (time_ms, activation) rows")
    if not np.all(np.isfinite(a)):
        raise MuscleError(f"{where}: non-finite value in the activation table")
    if np.any(np.diff(a[:, 0]) <= 0):
        i = int(np.flatnonzero(np.diff(a[:, 0]) <= 0)[0]) + 1
        raise MuscleError(f"{where}: time_ms must increase strictly (row {i}: {a[i, 0]} after {a[i - 1, 0]})")
    if np.any(a[:, 1] < 0) or np.any(a[:, 1] > 1):
        i = int(np.flatnonzero((a[:, 1] < 0) | (a[:, 1] > 1))[0])
        raise MuscleError(f"{where}: activation must lie in [0, 1] (row {i}: {a[i, 1]})")
    return a


def read_activation_csv(path: str | Path) -> np.ndarray:
    """Read a CSV with a header `time_ms,activation` into (k, 2) float; clear errors."""
    path = Path(path)
    if not path.is_file():
        raise MuscleError(f"{path}: activation table not found")
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except UnicodeDecodeError as err:
        raise MuscleError(f"{path}: not a CSV activation table: the file is not UTF-8 text "
                          f"(byte {err.start})") from None
    if not rows:
        raise MuscleError(f"{path}: empty activation table")
    head = [h.strip().lower() for h in rows[0]]
    if "time_ms" not in head or "activation" not in head:
        raise MuscleError(f"{path}: header must name the columns time_ms and activation, got {rows[0]}")
    it, ia = head.index("time_ms"), head.index("activation")
    try:
        a = np.array([[float(r[it]), float(r[ia])] for r in rows[1:] if r and any(c.strip() for c in r)])
    except (ValueError, IndexError) as err:
        raise MuscleError(f"{path}: unreadable row ({err})") from None
    return _check_table(a, str(path))


def activation_curve(curve: ActivationCurve, timing: BreathTiming, t, base_dir=None) -> np.ndarray:
    """A(t) [-] of one curve at simulation times t [s] (0 before breathing starts)."""
    t = np.asarray(t, float)
    if curve.shape == "off":
        return np.zeros_like(t)
    if curve.shape == "table":
        tab = curve.table_array(base_dir)
        u_ms = (t - timing.start_s) * 1e3
        return np.where(u_ms < tab[0, 0], 0.0, np.interp(u_ms, tab[:, 0], tab[:, 1]))
    # the phase times fix the three instants; each piece is a quintic in real time (C2 even
    # where a piece crosses the end of inspiration)
    t_on, t_pk, t_end = (float(timing.time_of_phase(p)) for p in curve.phases)
    rise = quintic_smoothstep((t - t_on) / (t_pk - t_on))
    fall = 1.0 - quintic_smoothstep((t - t_pk) / (t_end - t_pk))
    a = np.where(t < t_on, 0.0, np.where(t <= t_pk, rise, np.where(t <= t_end, fall, 0.0)))
    return curve.amplitude * a


def quintic_coefficients(t0: float, t1: float, rising: bool = True) -> np.ndarray:
    """Power-series coefficients c0..c5 in t [s] of one piece (S((t - t0)/(t1 - t0)) or 1 - S).

    For documentation and for users who want the polynomial in absolute time.
    """
    d = t1 - t0
    # S(s) with s = (t - t0)/d: expand 10 s^3 - 15 s^4 + 6 s^5 into powers of t.
    ps = np.polynomial.Polynomial([-t0 / d, 1.0 / d])
    S = 10 * ps**3 - 15 * ps**4 + 6 * ps**5
    P = S if rising else 1 - S
    c = np.zeros(6)
    c[: len(P.coef)] = P.coef
    return c


# ----------------------------------------------------------------------------- config
class HillParams(Config):
    """Hill-law parameters (STUDY.md §3)."""

    pcsa_mm2: float = Field(default=70.0, gt=0.0, le=1e5, description="[mm^2] physiological cross-section")
    sigma_max_MPa: float = Field(default=1.0, gt=0.0, le=10.0, description="[MPa] maximum isometric stress")
    C_sh: float = Field(default=0.8, gt=0.05, le=10.0, description="[-] width of the active force-length curve")
    C_PE: float = Field(default=8.0, gt=0.1, le=50.0, description="[-] passive exponential shape (S15 KSH)")
    damping_N_s_m: float = Field(default=0.0, ge=0.0, le=1e4,
                                 description="[N s/m] parallel damper per spring (S15 has none)")

    @property
    def F_max(self) -> float:
        """PCSA sigma_max [N] (70 mm^2 x 1 MPa = 70 N)."""
        return self.pcsa_mm2 * self.sigma_max_MPa


def _default_alpha() -> dict[str, tuple[float, ...]]:
    """alpha per space of the default model's sets that have one (the declarations)."""
    return {ms.name: ms.alpha for ms in muscle_sets(default=True) if ms.alpha is not None}


def _declared_curve(name: str) -> ActivationCurve:
    return ActivationCurve(**muscle_set(name).curve.kwargs())


def _default_curves() -> dict[str, ActivationCurve]:
    """The default A(t) of the default model's sets (the declarations)."""
    return {ms.name: _declared_curve(ms.name) for ms in muscle_sets(default=True)}


class MuscleConfig(Config):
    """Intercostal muscles: Hill parameters, alpha per set and space, A(t) per set, timing.

    alpha: set name -> 9 values, for intercostal spaces 1..9 (defaults: the sets' declarations in
    taichi_thorax.muscle_sets). eic_lateral: the paper's values (0.928, 0.697, 0.464, 0.232, 0.001,
    0.001) for spaces 1-6 and 0.001 for 7-9; eic_dorsal and iic_parasternal: the measured human
    inspiratory drive (ALPHA_EIC_DORSAL, ALPHA_IIC_PARASTERNAL, with their sources); iic_lateral:
    the paper's lateral profile.
    alpha_other: alpha of springs with space 0 (not in an intercostal space: the scalenes, the
    levatores costarum, synthetic models).
    A config that names only some sets in `alpha` or `curves` keeps the defaults of the others.
    Roles (default curves): external intercostals and the parasternal internal intercostals are
    inspiratory (STUDY.md §3 gives parasternal onsets within inspiration); the lateral
    (interosseous) internal intercostals are expiratory.
    """

    hill: HillParams = Field(default_factory=HillParams)
    alpha: dict[str, tuple[float, ...]] = Field(default_factory=_default_alpha)
    alpha_other: float = Field(default=1.0, ge=0.0, le=10.0, description="[-] alpha of springs with space 0")
    curves: dict[str, ActivationCurve] = Field(default_factory=_default_curves)
    timing: BreathTiming = Field(default_factory=BreathTiming)

    @field_validator("alpha", "curves", mode="before")
    @classmethod
    def _keep_unnamed_defaults(cls, v, info):
        # a config that sets alpha or a curve for one set keeps the defaults of the sets it does
        # not name (a partial [muscles.alpha] table must not leave the other sets without alpha)
        if isinstance(v, dict):
            return {**(_default_alpha() if info.field_name == "alpha" else _default_curves()), **v}
        return v

    @field_validator("alpha")
    @classmethod
    def _alpha(cls, v):
        for name, vals in v.items():
            if len(vals) != N_SPACES:
                raise ValueError(f"alpha.{name} needs {N_SPACES} values (spaces 1..{N_SPACES}), got {len(vals)}")
            for i, a in enumerate(vals):
                if not (np.isfinite(a) and 0.0 <= a <= 10.0):
                    raise ValueError(f"alpha.{name}[space {i + 1}] must lie in [0, 10], got {a}")
        return v

    def alpha_of(self, set_name: str, space: int) -> float:
        """alpha of one set and space (space 0: alpha_other)."""
        if space == 0:
            return self.alpha_other
        row = self.alpha.get(set_name)
        if row is None and is_declared(set_name):  # a declared set outside the default model
            row = muscle_set(set_name).alpha
        if row is None:
            raise ValueError(f"no alpha for spring set {set_name!r}; configured sets: {sorted(self.alpha)}")
        if not 1 <= space <= N_SPACES:
            raise ValueError(f"intercostal space {space} outside 1..{N_SPACES}")
        return float(row[space - 1])

    def curve_of(self, set_name: str) -> ActivationCurve | None:
        """A(t) of one set: the config's, else a declared set's default, else None (held at 0)."""
        c = self.curves.get(set_name)
        if c is None and is_declared(set_name):
            c = _declared_curve(set_name)
        return c


def unknown_set_keys(cfg: MuscleConfig, set_names=()) -> tuple[list[str], list[str]]:
    """(keys, valid names): the keys 'alpha.NAME' / 'curves.NAME' of `cfg` whose NAME is neither a
    declared set (taichi_thorax.muscle_sets) nor one of `set_names` (the mesh's spring sets), and
    the names that are valid.

    The config itself cannot reject them, as a user mesh may name its sets freely; a misspelled
    `[muscles.alpha] eic_laterl` was silently ignored, leaving eic_lateral at its default.
    """
    valid = list(dict.fromkeys([*(ms.name for ms in REGISTRY), *set_names]))
    keys = [f"{what}.{name}" for what, table in (("alpha", cfg.alpha), ("curves", cfg.curves))
            for name in table if name not in valid]
    return keys, valid


# ----------------------------------------------------------------------------- model arrays
class MuscleError(ThoraxError, ValueError):
    """The muscle arrays cannot be built; the message names the set, spring or key."""


@dataclass(frozen=True)
class MuscleModel:
    """Immutable arrays of the Hill springs (numpy). Shapes, dtypes and units:

    muscle_nodes:       (n_muscles, 2) i32 end nodes
    muscle_set:         (n_muscles,) i32 index into set_names
    muscle_space:       (n_muscles,) i32 intercostal space 1..9 (0: none)
    muscle_side:        (n_muscles,) i32 +1 left, -1 right, 0 midline
    muscle_alpha:       (n_muscles,) f32 [-] activation scale alpha
    muscle_F_max:       (n_muscles,) f32 [N]
    muscle_C_sh, muscle_C_PE: (n_muscles,) f32 [-]
    muscle_c:           (n_muscles,) f32 [N s/m] parallel damper
    muscle_rest_length: (n_muscles,) f32 [m] initial l0 (mesh lengths; reset at end of settling)
    set_names:          tuple of set names (the control field has one activation per set)
    """

    muscle_nodes: np.ndarray
    muscle_set: np.ndarray
    muscle_space: np.ndarray
    muscle_side: np.ndarray
    muscle_alpha: np.ndarray
    muscle_F_max: np.ndarray
    muscle_C_sh: np.ndarray
    muscle_C_PE: np.ndarray
    muscle_c: np.ndarray
    muscle_rest_length: np.ndarray
    set_names: tuple[str, ...]
    meta: dict = field(default_factory=dict)

    @property
    def n_muscles(self) -> int:
        return int(self.muscle_nodes.shape[0])

    @property
    def n_sets(self) -> int:
        return len(self.set_names)


def build_muscles(node_x: np.ndarray, spring_nodes, spring_set, set_names, spring_space=None, spring_side=None,
                  config: MuscleConfig | None = None, rest_length=None) -> MuscleModel:
    """Validate and build the Hill spring arrays from spring data (all springs are muscles).

    Every set in set_names needs an alpha row in the config when it has springs in spaces 1..9.
    rest_length: (n,) [m] initial l0 (default: the distance in node_x).
    """
    cfg = config or MuscleConfig()
    unknown, valid = unknown_set_keys(cfg, set_names)
    if unknown:
        raise MuscleError(f"muscles.{unknown[0]}: no muscle set of that name (unknown: "
                          f"{', '.join(unknown)}); valid names: {', '.join(valid)}")
    node_x = np.asarray(node_x, float)
    nodes = np.asarray(spring_nodes, np.int64).reshape(-1, 2)
    n = len(nodes)
    if n and (nodes.min() < 0 or nodes.max() >= len(node_x)):
        raise MuscleError("muscle nodes outside the mesh")
    if n and np.any(nodes[:, 0] == nodes[:, 1]):
        raise MuscleError(f"muscle {int(np.flatnonzero(nodes[:, 0] == nodes[:, 1])[0])} joins a node to itself")
    sset = np.asarray(spring_set, np.int64).reshape(-1)
    space = np.zeros(n, np.int64) if spring_space is None else np.asarray(spring_space, np.int64).reshape(-1)
    side = np.zeros(n, np.int64) if spring_side is None else np.asarray(spring_side, np.int64).reshape(-1)
    for name, a in (("spring_set", sset), ("spring_space", space), ("spring_side", side)):
        if a.shape != (n,):
            raise MuscleError(f"{name} must have shape ({n},), got {a.shape}")
    set_names = tuple(set_names)
    if n and (sset.min() < 0 or sset.max() >= len(set_names)):
        raise MuscleError("spring_set has ids outside set_names")
    if n and (space.min() < 0 or space.max() > N_SPACES):
        raise MuscleError(f"spring_space must lie in 0..{N_SPACES}")
    alpha = np.empty(n)
    for i in range(n):
        try:
            alpha[i] = cfg.alpha_of(set_names[sset[i]], int(space[i]))
        except ValueError as err:
            raise MuscleError(f"muscle {i}: {err}") from None
    length = np.linalg.norm(node_x[nodes[:, 1]] - node_x[nodes[:, 0]], axis=1) if n else np.zeros(0)
    rest = length if rest_length is None else np.asarray(rest_length, float).reshape(-1)
    if rest.shape != (n,) or np.any(~np.isfinite(rest)) or np.any(rest <= 0):
        bad = np.flatnonzero(~(rest > 0)) if rest.shape == (n,) else [0]
        raise MuscleError(f"muscle rest length must be positive (muscle {int(bad[0]) if len(bad) else '?'})")
    h = cfg.hill
    f32, i32 = np.float32, np.int32
    return MuscleModel(
        muscle_nodes=nodes.astype(i32), muscle_set=sset.astype(i32), muscle_space=space.astype(i32),
        muscle_side=side.astype(i32), muscle_alpha=alpha.astype(f32),
        muscle_F_max=np.full(n, h.F_max, f32), muscle_C_sh=np.full(n, h.C_sh, f32),
        muscle_C_PE=np.full(n, h.C_PE, f32), muscle_c=np.full(n, h.damping_N_s_m, f32),
        muscle_rest_length=rest.astype(f32), set_names=set_names,
        meta={"config": cfg.to_dict()},
    )


def muscles_from_mesh(mesh, config: MuscleConfig | None = None) -> MuscleModel:
    """The Hill springs of a TetMesh: every spring of mesh.spring_* is an intercostal muscle."""
    return build_muscles(mesh.node_x, mesh.spring_nodes, mesh.spring_set, mesh.spring_set_names,
                         mesh.spring_space, mesh.spring_side, config)


class ActivationSchedule:
    """A(t) per set from a MuscleConfig: `values(t)` -> (n_sets,) activations in set order.

    A set without a curve in the config takes its declaration's default (MuscleConfig.curve_of);
    an undeclared one is held at 0. base_dir resolves relative CSV paths.
    """

    def __init__(self, set_names, config: MuscleConfig | None = None, base_dir=None):
        self.cfg = config or MuscleConfig()
        self.set_names = tuple(set_names)
        self.base_dir = base_dir
        self._tables = {}
        for name, c in self.cfg.curves.items():
            if c.shape == "table":  # read once, validate now (clear error before the run)
                self._tables[name] = c.table_array(base_dir)

    def value(self, set_name: str, t) -> np.ndarray:
        c = self.cfg.curve_of(set_name)
        if c is None:
            return np.zeros_like(np.asarray(t, float))
        if c.shape == "table":
            tab = self._tables[set_name]
            u_ms = (np.asarray(t, float) - self.cfg.timing.start_s) * 1e3
            return np.where(u_ms < tab[0, 0], 0.0, np.interp(u_ms, tab[:, 0], tab[:, 1]))
        return activation_curve(c, self.cfg.timing, t)

    def values(self, t: float) -> np.ndarray:
        """(n_sets,) f32 activations at time t [s]."""
        return np.array([float(self.value(n, t)) for n in self.set_names], np.float32)

    def values_on(self, times) -> np.ndarray:
        """(k, n_sets) f32 activations at times (k,) [s]: `values` at each, in one numpy pass."""
        times = np.asarray(times, float).reshape(-1)
        out = np.zeros((len(times), len(self.set_names)), np.float32)
        for j, n in enumerate(self.set_names):
            out[:, j] = self.value(n, times)
        return out


class GridSchedule:
    """An ActivationSchedule's values on a stage's control grid t_k = t0 + k every (the cell
    starts of studies.runner.StageRunner, the same float expression), computed once: `values(t)`
    at a grid time is a lookup, anywhere else the schedule's own."""

    def __init__(self, schedule: ActivationSchedule, t0: float, t1: float, every: float):
        n = int(np.floor((t1 - t0) / every + 1e-9)) + 1
        self.schedule, self.t0, self.every = schedule, float(t0), float(every)
        self.times = [self.t0 + k * self.every for k in range(n)]
        self.table = schedule.values_on(self.times)

    def values(self, t: float) -> np.ndarray:
        k = int(round((t - self.t0) / self.every))
        if 0 <= k < len(self.times) and self.times[k] == t:
            return self.table[k].copy()
        return self.schedule.values(t)


def alpha_table(config: MuscleConfig | None = None) -> tuple[list[str], list[list[float]]]:
    """(set names, rows of 9 alphas) for display."""
    cfg = config or MuscleConfig()
    names = list(cfg.alpha)
    return names, [list(cfg.alpha[n]) for n in names]
