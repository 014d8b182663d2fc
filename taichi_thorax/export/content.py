"""What an exported deck carries: the breathing study's model as numpy arrays, in SI units.

`deck_content(mesh, cfg, source)` takes the mesh through the study's own mesh preparation
(studies.prepare: the scalenes, the sliding splits, the costochondral weld, the cartilage
segments) and the frozen model builders (model.build for the lumped masses and the mass scaling,
model.bodies for the joints' stiffness and dampers, model.muscles for the Hill springs,
model.contact for the contact surfaces), so that a deck holds the numbers the study's solver runs
with. Nothing here starts Taichi. The writers (febio.py, lsdyna.py) only format this content.

Units: m, kg, s, N, Pa (N/m^2), J; rad for rotations; the study frame (X anterior, Y left,
Z cranial; supine gravity along -X).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ThoraxError
from ..geometry.mesh import TetMesh

UNITS = "SI: length m, mass kg, time s, force N, stress Pa, energy J, angle rad"
FRAME = "X anterior, Y left, Z cranial; supine, gravity along -X"
SPRING_END_MASS_KG = 1e-4  # [kg] the lumped mass of a spring end that no tet or body carries


class ExportError(ThoraxError, ValueError):
    """A deck cannot be written; the message names the file, format, part or key."""


@dataclass(frozen=True)
class DeckSource:
    """Where the content comes from: mesh_path, the sidecar's mesh_sha256 (None without one),
    config_source (a TOML path or '<defaults>'), the --set overrides and the resolved config."""

    mesh_path: Path
    mesh_sha256: str | None
    config_source: str
    overrides: tuple[str, ...]
    config: dict


@dataclass(frozen=True)
class DeckPart:
    """One solid part: its name, its material (a model.materials kind) and tet_ids (k,) i64, the
    indices of its tets in DeckContent.tet_nodes."""

    name: str
    material: object
    tet_ids: np.ndarray


@dataclass(frozen=True)
class DeckSprings:
    """The Hill springs (model.muscles, eqs. (1)-(4)), one row per spring:

    spring_nodes (n, 2) i64 end nodes; spring_set (n,) i64 index into set_names; spring_space (n,)
    i64 intercostal space (0: none); spring_alpha (n,) f64 [-] activation scale alpha;
    spring_rest_length (n,) f64 [m] the mesh length; F_max [N], C_sh [-], C_PE [-], lmax [-]
    (the 1.05 of eq. (4)) and damping [N s/m] of the parallel damper, shared by every spring.
    """

    spring_nodes: np.ndarray
    spring_set: np.ndarray
    spring_space: np.ndarray
    spring_alpha: np.ndarray
    spring_rest_length: np.ndarray
    set_names: tuple[str, ...]
    F_max: float
    C_sh: float
    C_PE: float
    lmax: float
    damping: float

    @property
    def n(self) -> int:
        return int(len(self.spring_nodes))


@dataclass(frozen=True)
class DeckCurve:
    """A(t) of one muscle set: curve_t (k,) f64 [s] simulation time, curve_value (k,) f64 [-] in
    [0, 1], before the study's activation_scale."""

    name: str
    curve_t: np.ndarray
    curve_value: np.ndarray


@dataclass(frozen=True)
class DeckBody:
    """One rigid body (bone or cartilage segment): body_nodes (k,) i64; the spec's own mass [kg],
    centre of mass (3,) [m] and inertia (3, 3) [kg m^2] about it (the bone alone), and the same
    with the physical lumped mass of the tets on its nodes added (the study's bodies.node_mass =
    'add'); clamped: held in all six DOFs."""

    name: str
    body_nodes: np.ndarray
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    mass_with_nodes: float
    com_with_nodes: np.ndarray
    inertia_with_nodes: np.ndarray
    clamped: bool


@dataclass(frozen=True)
class DeckJoint:
    """One 6-DOF joint (model.bodies): body_b None is the ground; origin (3,) [m]; axes (3, 3) rows
    = local axes; k_pos, k_neg (6,) [N/m x3, N m/rad x3] for q >= 0 and q < 0; c (6,)
    [N s/m x3, N m s/rad x3] the study's dampers; tables: per DOF None or (k, 2) knots
    (|q| [m or rad], tangent multiplier) of a stiffening table."""

    name: str
    kind: str
    body_a: str
    body_b: str | None
    origin: np.ndarray
    axes: np.ndarray
    k_pos: np.ndarray
    k_neg: np.ndarray
    c: np.ndarray
    tables: tuple

    @property
    def linear(self) -> bool:
        """True when every DOF is one straight line through 0 (same k both ways, no table)."""
        return bool(np.allclose(self.k_pos, self.k_neg, rtol=1e-12, atol=0.0)
                    and all(t is None for t in self.tables))


@dataclass(frozen=True)
class DeckContact:
    """Skin on the mattress top: skin_tris (n, 3) and mattress_tris (m, 3) i64 outward triangles;
    mu [-] Coulomb friction; damping_ratio [-]; penalty_scale [-] (model.contact's s)."""

    skin_tris: np.ndarray
    mattress_tris: np.ndarray
    mu: float
    damping_ratio: float
    penalty_scale: float


@dataclass(frozen=True)
class DeckGround:
    """The rigid ground under the mattress: x [m] of the plane (normal +X), mu [-], nodes (k,) i64
    the nodes it checks (the mattress underside)."""

    x: float
    mu: float
    nodes: np.ndarray


@dataclass(frozen=True)
class DeckTiming:
    """t_settle, t_end [s]; damping_settle, damping_breathe [1/s] mass-proportional damping;
    gravity (3,) [m/s^2]; activation_scale [-]; target_dt [s] of the selective mass scaling (None:
    none); dt_safety [-]."""

    t_settle: float
    t_end: float
    damping_settle: float
    damping_breathe: float
    gravity: np.ndarray
    activation_scale: float
    target_dt: float | None
    dt_safety: float


@dataclass(frozen=True)
class DeckContent:
    """Everything a deck writes (module docstring). node_x (n, 3) f64 [m]; tet_nodes (n_tets, 4)
    i64, positively oriented; spring_end_nodes (k,) i64 the nodes only springs hold, which the
    study gives SPRING_END_MASS_KG each; model_notes: what neither format carries, in words."""

    source: DeckSource
    node_x: np.ndarray
    tet_nodes: np.ndarray
    parts: tuple[DeckPart, ...]
    springs: DeckSprings
    curves: tuple[DeckCurve, ...]
    bodies: tuple[DeckBody, ...]
    joints: tuple[DeckJoint, ...]
    contact: DeckContact | None
    ground: DeckGround | None
    timing: DeckTiming
    spring_end_nodes: np.ndarray
    model_notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def n_nodes(self) -> int:
        return int(len(self.node_x))

    @property
    def n_tets(self) -> int:
        return int(len(self.tet_nodes))


def deck_content(mesh: TetMesh, cfg, source: DeckSource, curve_dt_s: float = 2e-3) -> DeckContent:
    """The content of a deck for `mesh` with the breathing study's config `cfg`
    (studies.breathe.BreatheConfig). curve_dt_s [s]: the sampling step of the activation curves
    over the breath (their pieces are quintics; linear interpolation at 2 ms errs by < 2e-4)."""
    # export is the layer after studies (docs/architecture.md): the study's own mesh preparation
    # and model builders make the deck's content, so the deck is the model the study runs
    from ..model.build import build_model
    from ..model.contact import surface_of_parts
    from ..studies.errors import StudyError
    from ..studies.prepare import prepare_mesh

    try:
        prep = prepare_mesh(mesh, cfg)
    except StudyError as err:
        raise ExportError(f"{source.mesh_path}: {err}") from None
    mesh = prep.mesh
    parts = [p for p in mesh.part_names if np.any(mesh.tet_part == mesh.part_id(p))]
    known = sorted(cfg.materials.model_dump())
    missing = [p for p in parts if p not in known]
    if missing:
        raise ExportError(f"{source.mesh_path}: part {missing[0]!r} has tets but materials.{missing[0]} is not a "
                          f"material key of the config; the keys are {known} (a user mesh needs a part map: "
                          f"thorax import)")
    materials = {p: getattr(cfg.materials, p) for p in parts}
    rigid_bones = bool(mesh.bodies) and cfg.bodies.bones == "rigid"
    rigid = (np.unique(np.concatenate([np.asarray(b.body_nodes) for b in mesh.bodies.values()]))
             if rigid_bones else None)
    in_tet = np.zeros(mesh.n_nodes, bool)
    in_tet[mesh.tet_nodes.reshape(-1)] = True
    if rigid is not None:
        in_tet[rigid] = True
    model = build_model(mesh, materials, rigid_nodes=rigid,
                        extra_node_mass=np.where(in_tet, 0.0, SPRING_END_MASS_KG),
                        target_dt=cfg.target_dt_s, dt_safety=cfg.solver.dt_safety,
                        tet_file_ids=prep.segmented.kept_tets if prep.segmented is not None else None)
    deck_parts = tuple(DeckPart(p, materials[p], np.flatnonzero(mesh.tet_part == mesh.part_id(p)))
                       for p in parts)
    springs, curves = _springs(mesh, cfg, curve_dt_s)
    bodies, joints = _bodies(mesh, cfg, prep, model) if rigid_bones else ((), ())
    contact = ground = None
    if "mattress" in parts:
        human = [p for p in parts if p != "mattress"]
        skin, _ = surface_of_parts(model, human, nodes=mesh.node_sets.get("skin"))
        top, _ = surface_of_parts(model, "mattress", facing=(1.0, 0.0, 0.0))
        cc = cfg.contact
        contact = DeckContact(skin.astype(np.int64), top.astype(np.int64), cc.mu, cc.damping_ratio, cc.penalty_scale)
        bottom = mesh.node_sets.get("mattress_bottom")
        nodes = (np.asarray(bottom, np.int64) if bottom is not None and len(bottom)
                 else np.unique(mesh.tet_nodes[mesh.tet_part == mesh.part_id("mattress")]).astype(np.int64))
        ground = DeckGround(float(mesh.meta.get("ground_x_m", mesh.node_x[:, 0].min())), cfg.ground_mu, nodes)
    p = cfg.protocol
    timing = DeckTiming(p.t_settle, p.t_end, p.settle_damping_per_s, p.breathe_damping_per_s,
                        np.asarray(cfg.solver.gravity_m_s2, float), p.activation_scale, cfg.target_dt_s,
                        cfg.solver.dt_safety)
    return DeckContent(source=source, node_x=np.asarray(mesh.node_x, float),
                       tet_nodes=np.asarray(mesh.tet_nodes, np.int64), parts=deck_parts, springs=springs,
                       curves=curves, bodies=bodies, joints=joints, contact=contact, ground=ground, timing=timing,
                       spring_end_nodes=np.flatnonzero(~in_tet).astype(np.int64),
                       model_notes=_model_notes(cfg, prep, materials))


def _springs(mesh: TetMesh, cfg, curve_dt_s: float):
    """(DeckSprings, DeckCurves) of the mesh's springs and of every spring set's A(t)."""
    from ..model.muscles import PE_LMAX, ActivationSchedule, muscles_from_mesh

    mm = muscles_from_mesh(mesh, cfg.muscles)
    x = np.asarray(mesh.node_x, float)
    nodes = np.asarray(mesh.spring_nodes, np.int64).reshape(-1, 2)
    length = np.linalg.norm(x[nodes[:, 1]] - x[nodes[:, 0]], axis=1) if len(nodes) else np.zeros(0)
    h = cfg.muscles.hill
    springs = DeckSprings(nodes, np.asarray(mesh.spring_set, np.int64), np.asarray(mesh.spring_space, np.int64),
                          mm.muscle_alpha.astype(np.float64), length, tuple(mesh.spring_set_names), float(h.F_max),
                          float(h.C_sh), float(h.C_PE), PE_LMAX, float(h.damping_N_s_m))
    timing = cfg.muscles.timing
    sched = ActivationSchedule(mesh.spring_set_names, cfg.muscles)
    t0, t1, t_end = timing.start_s, timing.start_s + timing.breath_s, cfg.protocol.t_end
    t = np.unique(np.r_[0.0, np.arange(t0, t1, curve_dt_s), t1, max(t_end, t1)])
    curves = []
    for name in mesh.spring_set_names:
        c = cfg.muscles.curve_of(name)
        ts = t
        if c is not None and c.shape == "table":  # the table's own knots, so none is cut off
            tab = c.table_array()
            ts = np.unique(np.r_[t, timing.start_s + tab[:, 0] * 1e-3])
        curves.append(DeckCurve(name, ts, np.clip(np.asarray(sched.value(name, ts), float), 0.0, 1.0)))
    return springs, tuple(curves)


def _bodies(mesh: TetMesh, cfg, prep, model):
    """(DeckBodies, DeckJoints): the specs and the study's BodyModel (joint stiffness and dampers)."""
    from ..model.bodies import bodies_from_mesh, combine_mass_properties, point_mass_properties

    bodies_cfg = cfg.bodies
    if prep.segmented is not None:  # the beam joints' own stiffness, as studies.assemble sets it
        bodies_cfg = bodies_cfg.model_copy(update={"overrides": {**bodies_cfg.overrides,
                                                                 **prep.segmented.joint_params}})
    bm = bodies_from_mesh(mesh, bodies_cfg, node_mass_phys=model.node_mass_phys.astype(np.float64),
                          node_mass_inertial=model.node_mass.astype(np.float64))
    x = np.asarray(mesh.node_x, float)
    m_phys = model.node_mass_phys.astype(np.float64)
    bodies = []
    for b, spec in enumerate(mesh.bodies.values()):
        ids = np.asarray(spec.body_nodes, np.int64)
        own = (float(spec.body_mass), np.asarray(spec.body_com, float), np.asarray(spec.body_inertia, float))
        M, c, inertia = combine_mass_properties([own, point_mass_properties(x[ids], m_phys[ids])])
        bodies.append(DeckBody(spec.name, ids, *own, M, np.asarray(c), 0.5 * (inertia + inertia.T),
                               bool(bm.body_clamped[b])))
    joints = []
    for j, spec in enumerate(mesh.joints):
        p = bodies_cfg.params_for(spec)
        tables = []
        for d in range(6):
            knots = p.stiffening_trans_mm if d < 3 else p.stiffening_rot_deg
            scale = 1e-3 if d < 3 else np.pi / 180.0
            tables.append(np.array([(q * scale, s) for q, s in knots], float) if knots else None)
        joints.append(DeckJoint(spec.name, spec.kind, spec.body_a, spec.body_b, np.asarray(spec.joint_origin, float),
                                np.asarray(spec.joint_axes, float), bm.joint_k_pos[j].astype(float),
                                bm.joint_k_neg[j].astype(float), bm.joint_c[j].astype(float), tuple(tables)))
    return tuple(bodies), tuple(joints)


def _model_notes(cfg, prep, materials) -> tuple[str, ...]:
    """What the study does that a keyword deck of either format cannot say."""
    notes = [
        "muscle rest lengths: the study resets l0 to each muscle's length at the end of settling; "
        "the deck's l0 is the mesh length (no keyword redefines it at a time)",
        "supports at the trunk's cuts (boundary.*: cut-face and T1/L5 penalty ties engaged at the end of "
        "settling) are study devices for the missing body and are not written",
    ]
    if prep.splits:
        notes.append(f"sliding interfaces ({', '.join(sp.part for sp in prep.splits)}): the split nodes are "
                     "written, their frictionless ties are not")
    if cfg.diaphragm.pdi_kPa > 0:
        notes.append("the diaphragm load (diaphragm.pdi_kPa) is not written")
    fib = [p for p, m in materials.items() if getattr(m, "fibre_E_pa", 0.0) > 0]
    if fib:
        notes.append(f"tension-only fibres of {fib} (fibre_E_pa) are not written")
    return tuple(notes)
