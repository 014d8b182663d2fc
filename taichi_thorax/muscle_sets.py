"""The muscle sets: one declaration per set, read by the generator, the model, the studies, the
renderer and the CLI.

A muscle set is a group of 1-D Hill springs (STUDY.md §3) that share one activation A(t) and one
alpha per intercostal space. Its `MuscleSet` declaration in `REGISTRY` below carries everything
the code needs to know about it:
- how its fibres are made: `builder`, a "module:function" reference resolved on use, so that this
  module imports nothing of the package and every layer (the generator included) can read it.
  - stage "generate": `geometry.generate` calls `builder(ctx, ms, side)` with a `FibreContext`
    (the anatomy in mm and the mesh nodes) and gets `Fibre`s whose ends are mesh node ids
    (`attach = "nodes"`) or exact points on a bone (`BodyPoint`, `attach = "points"`), which
    become extra nodes of that bone's rigid body, so the geometry does not follow the mesh size;
  - stage "assemble": a mesh-to-mesh step `builder(mesh, table)` of the study's mesh preparation,
    with `table` the study config's `config_key` table (the scalenes: `ModelConfig.scalenes`);
- `count`: springs in the whole model (both sides) of a generated set;
- `alpha`: the activation scale of spaces 1..9 (None: the set's springs carry space 0 and take
  `muscles.alpha_other`), and `curve`: the default A(t) (model.muscles.ActivationCurve);
- `portion`: the rib experiments' portion it belongs to (studies.ribs; None: none), `family`
  ("all" activates the intercostal family, STUDY.md §6);
- `colour` (render) and `description` (CLI and docs);
- `default`: whether the default model has it (generated into the shipped meshes, or added at
  assembly by default). Sets with default False are generated or added only when asked for.

Adding a set takes its declaration here and its builder, nothing else. The order of `REGISTRY`
gives SET_NAMES, the order of the sets in the shipped meshes (their spring_set_names).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Mapping

N_SPACES = 9  # intercostal spaces 1..9 (rib 1 - rib 10) carry muscles (STUDY.md §2)

# --------------------------------------------------------------------------- alpha per space
# STUDY.md §3: lateral external intercostals, spaces 1..6; spaces 7..9 are a study setting and
# keep the paper's last value (0.001).
ALPHA_EIC_LATERAL = (0.928, 0.697, 0.464, 0.232, 0.001, 0.001, 0.001, 0.001, 0.001)
# The other portions (a study setting, STUDY.md §3) follow the inspiratory neural drive measured in
# resting human breathing, with alpha proportional to the peak motor-unit discharge frequency and
# anchored on the paper's lateral value of space 3 (0.464 <-> the 6.0 Hz of the ventrolateral
# external intercostal of the 3rd space): 0.464 / 6.0 Hz = 0.0773 per Hz.
# - Dorsal external intercostals (De Troyer, Gorman & Gandevia, J Physiol 2002, 546:943): 3rd space
#   11.9 Hz -> 0.920, 5th 6.7 Hz -> 0.518, 7th almost always silent -> 0.001; the 4th and 6th
#   interpolated (0.719, 0.259); spaces 1-2 (not recorded) hold the 3rd's value, as the drive falls
#   only caudally.
# - Parasternal intercostals (Gandevia et al., J Physiol 2006, 573:263; every one of spaces 1-5
#   active in every breath): the 3rd space's 8.9 Hz (De Troyer 2002, same protocol) -> 0.688, and
#   Gandevia's gradient 13.4 Hz (1st) to 8.0 Hz (5th), taken linear and extended to the 6th:
#   x (13.4, 12.05, 10.7, 9.35, 8.0, 6.65) / 10.7.
# Discharge frequency stands in for the share of force (force also grows by recruitment), so these
# are a documented approximation, not a fit to the markers.
ALPHA_EIC_DORSAL = (0.920, 0.920, 0.920, 0.719, 0.518, 0.259, 0.001, 0.001, 0.001)
ALPHA_IIC_PARASTERNAL = (0.862, 0.775, 0.688, 0.601, 0.514, 0.428, 0.001, 0.001, 0.001)


@dataclass(frozen=True)
class Curve:
    """The default A(t) of a set: the role's quintic (model.muscles), with phase-time overrides."""

    role: Literal["inspiratory", "expiratory"] = "inspiratory"
    onset: float | None = None
    peak: float | None = None
    end: float | None = None

    def kwargs(self) -> dict[str, Any]:
        """The keys of model.muscles.ActivationCurve this curve sets (None: the role's default)."""
        return {k: v for k, v in (("role", self.role), ("onset", self.onset), ("peak", self.peak),
                                  ("end", self.end)) if v is not None}


@dataclass(frozen=True)
class MuscleSet:
    """One muscle set (module docstring)."""

    name: str
    description: str
    family: Literal["intercostal", "accessory"]
    stage: Literal["generate", "assemble"]
    builder: str  # "module:function"
    colour: str
    curve: Curve = field(default_factory=Curve)
    alpha: tuple[float, ...] | None = None
    portion: str | None = None
    default: bool = True
    attach: Literal["points", "nodes"] | None = None  # stage "generate"
    count: int = 0                                   # stage "generate"
    config_key: str | None = None                    # stage "assemble"
    params: Mapping[str, Any] = field(default_factory=dict, hash=False)  # for the builder

    def __post_init__(self):
        if self.stage == "generate" and (self.attach is None or self.count <= 0 or self.count % 2):
            raise ValueError(f"muscle set {self.name!r}: a generated set needs attach and an even count")
        if self.stage == "assemble" and not self.config_key:
            raise ValueError(f"muscle set {self.name!r}: an assembly step needs the config_key it reads")
        if self.alpha is not None and len(self.alpha) != N_SPACES:
            raise ValueError(f"muscle set {self.name!r}: alpha needs {N_SPACES} values (spaces 1..{N_SPACES})")

    def build_fn(self) -> Callable:
        """The builder function (imported now: the reference is resolved on use)."""
        module, _, attr = self.builder.partition(":")
        return getattr(importlib.import_module(module), attr)


_RIBS = "taichi_thorax.geometry.intercostals"

# The registry. Counts and rib ranges: geometry/intercostals.py (module docstring) gives the
# portions' layout and why; the roles: model/muscles.py (the default A(t) shapes).
REGISTRY: tuple[MuscleSet, ...] = (
    MuscleSet("eic_lateral", "external intercostals, lateral portion (rib angle + 0.17 to 0.93 of the "
              "upper rib)", family="intercostal", stage="generate", builder=f"{_RIBS}:rib_fibres",
              colour="#d62728", curve=Curve("inspiratory"), alpha=ALPHA_EIC_LATERAL, portion="eic_lateral",
              attach="points", count=292,
              params={"layer": "external", "s_from": ("angle", 0.17), "s_to": ("head", 0.93)}),
    # STUDY.md §3: dorsal EIC onset at about 0.29 of T_i in the 3rd space (0.43 in the 5th)
    MuscleSet("eic_dorsal", "external intercostals, dorsal portion (rib angle + 0.02 to + 0.17)",
              family="intercostal", stage="generate", builder=f"{_RIBS}:rib_fibres", colour="#ff7f0e",
              curve=Curve("inspiratory", onset=0.29), alpha=ALPHA_EIC_DORSAL, portion="eic_dorsal",
              attach="points", count=154,
              params={"layer": "external", "s_from": ("angle", 0.02), "s_to": ("angle", 0.17)}),
    MuscleSet("iic_parasternal", "internal intercostals between the costal cartilages of spaces 1-6",
              family="intercostal", stage="generate", builder=f"{_RIBS}:parasternal_fibres",
              colour="#1f77b4", curve=Curve("inspiratory"), alpha=ALPHA_IIC_PARASTERNAL, portion="iic",
              attach="nodes", count=52),
    # the expiratory lateral internal intercostals (no drive in quiet breathing to measure) keep
    # the paper's lateral profile
    MuscleSet("iic_lateral", "internal intercostals, interosseous (rib angle + 0.12 to 0.97), expiratory",
              family="intercostal", stage="generate", builder=f"{_RIBS}:rib_fibres", colour="#17becf",
              curve=Curve("expiratory"), alpha=ALPHA_EIC_LATERAL, portion="iic", attach="points", count=278,
              params={"layer": "internal", "s_from": ("angle", 0.12), "s_to": ("head", 0.97)}),
    MuscleSet("scalene", "scalenes, T1 origin (the neck) to rib 1 (model.accessory)", family="accessory",
              stage="assemble", builder="taichi_thorax.model.accessory:add_scalenes", colour="#9467bd",
              curve=Curve("inspiratory"), config_key="scalenes"),
    # The diaphragm (STUDY.md §4.2): chains of Hill springs from ribs 7-12, the xiphoid and L1-L3
    # over the generated dome to a rigid central tendon (model.diaphragm_muscle). Not in the
    # paper's drive: added when [diaphragm_muscle] enabled (the physiological preset).
    MuscleSet("diaphragm", "diaphragm: costal (ribs 7-12), sternal and crural (L1-L3) fibres over the dome "
              "to the central tendon (model.diaphragm_muscle)", family="accessory", stage="assemble",
              builder="taichi_thorax.model.diaphragm_muscle:add_diaphragm", colour="#e377c2",
              curve=Curve("inspiratory"), config_key="diaphragm_muscle"),
    # Levatores costarum (breves): from the tip of the transverse process of T(k-1) to the upper edge
    # of rib k between its tubercle and angle, obliquely down and lateral; active in quiet
    # inspiration in humans (Goldman, Loh & Sears, J Physiol 1985, 362:189). Not in the shipped
    # meshes: generate_model(..., muscle_sets=SET_NAMES + ("levatores_costarum",)) adds them.
    MuscleSet("levatores_costarum", "levatores costarum breves, transverse process of T(k-1) to rib k "
              "(k = 2-10)", family="accessory", stage="generate", builder=f"{_RIBS}:levator_fibres",
              colour="#8c564b", curve=Curve("inspiratory"), portion="levatores", default=False,
              attach="points", count=18, params={"ribs": tuple(range(2, 11))}),
)


def _check_registry(sets: tuple[MuscleSet, ...]) -> None:
    names = [s.name for s in sets]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"muscle sets declared twice: {dup}")
    portions = {s.portion for s in sets}
    if "all" in portions:
        raise ValueError("'all' is the rib experiments' name for every intercostal portion")


_check_registry(REGISTRY)
_BY_NAME = {s.name: s for s in REGISTRY}


def muscle_sets(stage: str | None = None, default: bool | None = None) -> tuple[MuscleSet, ...]:
    """The declared sets in registry order, optionally only those of one stage / default flag."""
    return tuple(s for s in REGISTRY if (stage is None or s.stage == stage)
                 and (default is None or s.default == default))


def muscle_set(name: str) -> MuscleSet:
    """The declaration of one set; KeyError naming the declared sets."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise KeyError(f"no muscle set {name!r} is declared; declared: {', '.join(_BY_NAME)}") from None


def is_declared(name: str) -> bool:
    return name in _BY_NAME


# the generator's default sets, in the order of the shipped meshes' spring_set_names
SET_NAMES: tuple[str, ...] = tuple(s.name for s in muscle_sets("generate", default=True))


def rib_portions() -> dict[str, tuple[str, ...]]:
    """The rib experiments' portions: name -> its sets (registry order), then "all": every set of
    the intercostal family that is a portion (STUDY.md §6)."""
    out: dict[str, tuple[str, ...]] = {}
    for s in REGISTRY:
        if s.portion is not None:
            out[s.portion] = out.get(s.portion, ()) + (s.name,)
    out["all"] = tuple(s.name for s in REGISTRY if s.portion is not None and s.family == "intercostal")
    return out


def colours() -> dict[str, str]:
    """Set name -> colour (matplotlib colour string)."""
    return {s.name: s.colour for s in REGISTRY}


# --------------------------------------------------------------------------- generated fibres
@dataclass(frozen=True)
class BodyPoint:
    """A fibre end at an exact point [mm] that becomes a new (massless) node of a rigid body."""

    body: str
    x_mm: Any  # (3,) float


@dataclass(frozen=True)
class Fibre:
    """One spring of a generated set: ends a, b (a mesh node id or a BodyPoint; a is the upper or
    origin end), intercostal space (0: none) and side (+1 left, -1 right)."""

    a: int | BodyPoint
    b: int | BodyPoint
    space: int
    side: int


@dataclass(frozen=True)
class FibreContext:
    """What a generate-stage builder reads: the anatomy [mm] (geometry.anatomy.Anatomy), the trunk
    mesh's node positions [mm], the mesh nodes of each cartilage centreline, and the node ids that
    belong to rigid bodies (not free for a spring between mesh nodes)."""

    anat: Any
    node_x: Any = None
    cart_nodes: Mapping[str, Any] = field(default_factory=dict)
    exclude: frozenset[int] | set[int] = frozenset()


def generated_fibres(ctx: FibreContext, names=None) -> list[tuple[int, Fibre]]:
    """[(index of its set in `names`, fibre)] of the generated sets `names` (default SET_NAMES).

    The order is the mesh's spring numbering, and the extra nodes are numbered as they come:
    the sets whose ends are exact points first, then those on mesh nodes; within each, side -1
    (right) before +1 (left); within a side, the order of `names`.
    """
    sets = [muscle_set(n) for n in (SET_NAMES if names is None else names)]
    wrong = [s.name for s in sets if s.stage != "generate"]
    if wrong:
        raise ValueError(f"muscle sets {wrong} are not generated (stage 'assemble': added at assembly)")
    out = []
    for attach in ("points", "nodes"):
        for side in (-1, 1):
            for i, s in enumerate(sets):
                if s.attach != attach:
                    continue
                fibres = s.build_fn()(ctx, s, side)
                for f in fibres:
                    if isinstance(f.a, BodyPoint) != (attach == "points") or \
                            isinstance(f.b, BodyPoint) != (attach == "points"):
                        raise ValueError(f"muscle set {s.name!r} (attach {attach!r}) built a fibre with "
                                         f"ends {type(f.a).__name__}, {type(f.b).__name__}")
                if len(fibres) != s.count // 2:
                    raise ValueError(f"muscle set {s.name!r}: {len(fibres)} springs on side {side}, "
                                     f"declared {s.count // 2}")
                out += [(i, f) for f in fibres]
    return out
