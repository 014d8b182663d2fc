"""Assemble a solver for the thorax model: materials per part, rigid bones and joints, Hill
intercostals, body-mattress contact and the rigid ground. Shared by the breathing study and the
musculoskeletal-only rib experiments.

Default materials and why (STUDY.md §2 gives the suggestions; every value is a config key):
- soft_tissue: neo-Hookean mu 3.0 kPa (VIVA+ muscle 3.2 kPa; the trunk envelope is mostly muscle
  and fat), nu 0.45 (bulk modulus 29 kPa: between the pressure-ulcer model's fat K 67 kPa and a
  compressible envelope; a larger K only shortens the step), rho 1100, with Prony terms
  (beta 0.6, 0.1 s; 0.3, 0.01 s), which give the rate stiffening of the VIVA+ cards
  (0.8 -> 1.8 -> 2.2 kPa from 6 to 600 1/s) in ratio.
- viscera: mu 1.0 kPa (VIVA+ abdominal cavity 0.35-1 kPa), nu 0.49 (nearly incompressible), rho 1050.
- lung: hyperfoam E 2 kPa, nu 0.3 (shear modulus 0.77 kPa, bulk modulus 1.7 kPa), rho 300
  kg/m^3 (inflated lung 0.2-0.4 g/cm^3). Breathing loads the lung in situ: air flows in, and a
  quiet breath of about 0.5 L takes about 0.5 kPa of transpulmonary pressure, a bulk modulus of a
  few kPa for a 2.5-3 L lung; MR elastography of human lung in vivo gives a shear stiffness of
  about 1 kPa. The lung foam curve of STUDY.md §2 (1.0 kPa at 3.9 %, secant E about 20 kPa, the
  default until session 6) is a crash-model card for fast compression of the tissue. With the
  lungs filling the pleural cavity (geometry.cavity) the soft lung let the sternum move forward
  (session 6, README).
- abdominal_wall: mu 3.0 kPa, nu 0.45, rho 1100: relaxed muscle, as the envelope (STUDY.md §2:
  VIVA+ muscle 3.2 kPa); the subjects lay at rest. Until session 8 it was a "toned" 10 kPa, meant
  to pass the costal margin's pull on to the abdomen; on coarse the relaxed wall moved every marker
  0.1-0.4 mm toward the measured (docs/exploration.md, session 9). `fibre_E_pa` adds tension-only
  hoop fibres (the aponeuroses; model.fibres), off by default.
- cartilage: E 49 MPa, nu 0.4, rho 1100 (VIVA+ after Iraeus 2020); it sets the smallest step and
  takes most of the mass scaling (reported per part).
- mattress: hyperfoam E 5 kPa ('soft' of STUDY.md §2), nu 0.3, 60 kg/m^3, viscous (model.contact).

Boundary of the trunk (`BoundaryConfig`): the model is the trunk only, cut at the neck base and at
the pelvis (STUDY.md §2), while the subject of the experiment and of the original HUMOS2 model has
a head, neck, arms, pelvis and legs: more than half of the body's mass, lying on the same mattress
and joined to the trunk at those cuts. Left free, the cut ends let the intercostals pull the whole
spine and the first ribs caudally (the muscles' reaction has nothing to push on): in a coarse run
T1 moved 18 mm caudally and the sternum went down instead of up. The missing body is represented
by supports engaged at the end of settling (so that they do not act against the settling, which
bends the trunk into the foam): the soft-tissue nodes of the two cut faces are held in Z
(cranio-caudal) and X (antero-posterior: the head, neck, pelvis and legs rest on the same foam)
with a node penalty 0.1 m/dt^2 (the explicit codes' mass-based stiffness), and T1 and L5 are tied
along the same axes by the axial stiffness of the next intervertebral joint (C7-T1, L5-S1:
1000 N/mm, between Panjabi's 758 N/mm in tension and 1250 N/mm in compression). Y and the
rotations stay free. `hold_axes = "z"` holds Z only (the default until session 6): then the
intercostals' reaction pushed the upper spine 2-3.5 mm into the foam during inspiration (T1 free
in X), which took most of the sternum's forward motion away.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator

from ..config import Config
from ..errors import ThoraxError
from ..geometry.mesh import MeshError, TetMesh
from ..model.accessory import SCALENE_SET, ScaleneConfig, add_scalenes
from ..model.bodies import BodiesConfig, bodies_from_mesh
from ..model.build import Wall, build_model
from ..model.cartilage import segment_cartilage
from ..model.junctions import weld_costochondral
from ..model.contact import ContactConfig, build_contact, mattress_foam, surface_of_parts
from ..model.diaphragm import DiaphragmConfig, dome_faces, insertion_nodes
from ..model.interfaces import split_interface
from ..model.materials import HyperFoam, NeoHookean, PronyTerm
from ..model.muscles import ActivationSchedule, MuscleConfig, muscles_from_mesh
from ..solver.explicit import Solver, SolverConfig

BODY_PARTS = ("soft_tissue", "lung", "viscera", "abdominal_wall", "cartilage")


class StudyError(ThoraxError, ValueError):
    """The study cannot run on this mesh or config; the message names the part, set or key."""


def _soft_tissue() -> NeoHookean:
    return NeoHookean(E_pa=2 * 3.0e3 * 1.45, nu=0.45, rho_kg_m3=1100.0,
                      prony=(PronyTerm(beta=0.6, tau_s=0.1), PronyTerm(beta=0.3, tau_s=0.01)))


class MaterialsConfig(Config):
    """Material per part (see the module docstring for the values and their sources)."""

    soft_tissue: NeoHookean = Field(default_factory=_soft_tissue)
    viscera: NeoHookean = Field(default_factory=lambda: NeoHookean(E_pa=2 * 1.0e3 * 1.49, nu=0.49, rho_kg_m3=1050.0))
    lung: HyperFoam = Field(default_factory=lambda: HyperFoam(E_pa=2e3, nu=0.3, rho_kg_m3=300.0))
    abdominal_wall: NeoHookean = Field(default_factory=lambda: NeoHookean(E_pa=2 * 3.0e3 * 1.45, nu=0.45,
                                                                          rho_kg_m3=1100.0))
    cartilage: NeoHookean = Field(default_factory=lambda: NeoHookean(E_pa=49e6, nu=0.4, rho_kg_m3=1100.0))
    mattress: HyperFoam = Field(default_factory=lambda: mattress_foam("soft"))


class BoundaryConfig(Config):
    """Supports that stand for the body beyond the trunk's cuts (module docstring)."""

    # the key keeps its first name; since session 6 the faces are held along hold_axes (X and Z)
    hold_cut_faces_z: bool = Field(default=True, description="hold the soft tissue of the cranial and caudal "
                                                             "cut faces along hold_axes")
    cut_face_tolerance_mm: float = Field(default=0.5, gt=0.0, le=20.0,
                                         description="[mm] a node within this of the trunk's extreme Z "
                                                     "lies on a cut face")
    face_hold: float = Field(default=0.1, gt=0.0, le=0.5,
                             description="[-] cut-face node stiffness k = face_hold m / face_hold_dt_s^2")
    face_hold_dt_s: float = Field(default=1e-4, ge=1e-6, le=1e-2,
                                  description="[s] time scale of the cut-face stiffness (a fixed value, so "
                                              "the hold does not change with the step; 1e-4 s was the "
                                              "main study's step until session 11)")
    face_hold_caudal: float | None = Field(default=None, gt=0.0, le=0.5,
                                           description="[-] face_hold of the caudal (pelvis) face; "
                                                       "None: face_hold")
    anchored_bodies: tuple[str, ...] = Field(default=("T1", "L5"),
                                             description="bones tied (along hold_axes) at the end of settling")
    anchor_k_N_mm: float = Field(default=1000.0, ge=0.0, le=1e5,
                                 description="[N/mm] stiffness of each anchored bone's tie, per held axis")
    anchor_k_by_body_N_mm: dict[str, Annotated[float, Field(ge=0.0, le=1e5)]] = Field(
        default_factory=dict, description="[N/mm] per-bone tie stiffness (overrides anchor_k_N_mm)")
    hold_axes: Literal["z", "xz"] = Field(default="xz",
                                          description="world axes the supports hold: z (cranio-caudal) or "
                                                      "xz (also antero-posterior: the head and pelvis "
                                                      "resting on the mattress)")

    @property
    def axes(self) -> tuple[int, int, int]:
        """(3,) 0/1 mask of the held world axes."""
        return (1, 0, 1) if self.hold_axes == "xz" else (0, 0, 1)


def cut_face_nodes(mesh: TetMesh, parts, tol_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(caudal, cranial) node ids of `parts` within tol_m of their lowest and highest Z."""
    tid = np.flatnonzero(np.isin(mesh.tet_part, [mesh.part_id(p) for p in parts]))
    nodes = np.unique(mesh.tet_nodes[tid])
    z = mesh.node_x[nodes, 2]
    return nodes[z <= z.min() + tol_m], nodes[z >= z.max() - tol_m]


def boundary_supports(mesh: TetMesh, model, cfg, rigid) -> tuple[np.ndarray, np.ndarray, int] | None:
    """(nodes, k [N/m], n_face_nodes) of the Z supports of `cfg.boundary`, or None when it asks for none.

    Cut-face soft-tissue nodes get k = face_hold m / face_hold_dt_s^2 (their own step limit is
    2 face_hold_dt_s / sqrt(face_hold), 0.63 ms at the defaults);
    each anchored bone's nodes share anchor_k_N_mm equally (the body system sums them).
    """
    bc = cfg.boundary
    human = [p for p in mesh.part_names if p != "mattress" and np.any(mesh.tet_part == mesh.part_id(p))]
    nodes, ks = [], []
    n_face = 0
    if bc.hold_cut_faces_z and human:
        dt = bc.face_hold_dt_s
        caudal, cranial = cut_face_nodes(mesh, human, bc.cut_face_tolerance_mm * 1e-3)
        for face, hold in ((caudal, bc.face_hold_caudal or bc.face_hold), (cranial, bc.face_hold)):
            if rigid is not None:
                face = face[~np.isin(face, rigid)]
            nodes.append(face)
            ks.append(hold * model.node_mass[face].astype(np.float64) / dt**2)
            n_face += face.size
    unknown = sorted(set(bc.anchor_k_by_body_N_mm) - set(bc.anchored_bodies))
    if unknown:
        raise StudyError(f"boundary.anchor_k_by_body_N_mm: {unknown} are not in boundary.anchored_bodies "
                         f"{list(bc.anchored_bodies)}")
    for name in bc.anchored_bodies:
        if name not in mesh.bodies:
            raise StudyError(f"boundary.anchored_bodies: the mesh has no body {name!r}; bodies are "
                             f"{list(mesh.bodies)}")
        ids = np.asarray(mesh.bodies[name].body_nodes, np.int64)
        nodes.append(ids)
        k_body = bc.anchor_k_by_body_N_mm.get(name, bc.anchor_k_N_mm)
        ks.append(np.full(ids.size, k_body * 1e3 / ids.size))
    if not nodes:
        return None
    return np.concatenate(nodes), np.concatenate(ks), n_face


class InterfaceConfig(Config):
    """Sliding interfaces (model.interfaces): parts that slide, frictionless and bilateral, on the
    parts around them. Off by default (every part bonded to its neighbours)."""

    sliding_parts: tuple[str, ...] = Field(default=(), description="parts that slide, e.g. ['viscera']")
    penalty_scale: float = Field(default=0.3, gt=0.0, le=1.0,
                                 description="[-] tie stiffness k = scale m_red / tie_dt_s^2")
    tie_dt_s: float = Field(default=1e-4, ge=1e-6, le=1e-2,
                            description="[s] time scale of the tie's penalty, k = penalty_scale m_red / t^2: "
                                        "fixed, so the tie does not soften as the step grows (with the "
                                        "4e-4 mass-scaling target as t it was 16x softer than at 1e-4); "
                                        "the tie's own step limit is 2 t / sqrt(penalty_scale), 0.37 ms "
                                        "at the defaults")
    slide_in_settling: bool = Field(default=True,
                                    description="slide from the start (else bonded until the breath starts)")


class ModelConfig(Config):
    """What the solver is built from (beside the mesh)."""

    materials: MaterialsConfig = Field(default_factory=MaterialsConfig)
    muscles: MuscleConfig = Field(default_factory=MuscleConfig)
    bodies: BodiesConfig = Field(default_factory=lambda: BodiesConfig(**ModelConfig.BODIES_DEFAULTS))
    contact: ContactConfig = Field(default_factory=ContactConfig)
    boundary: BoundaryConfig = Field(default_factory=BoundaryConfig)
    scalenes: ScaleneConfig = Field(default_factory=ScaleneConfig)
    ground_mu: float = Field(default=0.5, ge=0.0, le=2.0, description="[-] mattress-ground friction")
    ground_hold_dt_s: float = Field(default=1e-4, ge=1e-6, le=1e-2,
                                    description="[s] time scale of the ground wall's penalty, k = 0.1 m / t^2 "
                                                "(the run's first step when that is shorter): fixed, so the "
                                                "ground does not soften with the step; its own limit is "
                                                "6.3 t")
    target_dt_s: float | None = Field(default=4e-4, gt=0.0, le=1e-3,
                                      description="[s] selective mass scaling target (None: none); the "
                                                  "step also stays below it")
    interfaces: InterfaceConfig = Field(default_factory=InterfaceConfig)
    diaphragm: DiaphragmConfig = Field(default_factory=DiaphragmConfig)
    solver: SolverConfig = Field(default_factory=SolverConfig)

    # The study's own [bodies] defaults, kept when a table sets other keys (the field defaults of
    # BodiesConfig are for bare body systems). node_mass 'add': the generated meshes' body specs
    # carry the bone only, and the soft-tissue and (mass-scaled) cartilage tets lump their mass on
    # the bone nodes (model.bodies); 'ignore' dropped 33 kg of cartilage inertia from the rib tips
    # and the run blew up within 10 steps. Subclasses extend it (RibsConfig).
    BODIES_DEFAULTS: ClassVar[dict] = {"node_mass": "add"}

    @field_validator("bodies", mode="before")
    @classmethod
    def _bodies_study_defaults(cls, v):
        return {**cls.BODIES_DEFAULTS, **v} if isinstance(v, dict) else v


@dataclass
class Assembled:
    """The solver and its parts for one run."""

    mesh: TetMesh
    model: object
    solver: Solver
    muscles: object | None
    contact: object | None
    bodies: object | None
    schedule: ActivationSchedule | None
    info: dict = field(default_factory=dict)
    supports: object | None = None
    interfaces: tuple = ()
    diaphragm: object | None = None
    segmented: object | None = None  # model.cartilage.SegmentedCartilage when the cartilage is segments

    @property
    def cartilage_tets(self) -> np.ndarray:
        """(k, 4) i32 the cartilage tets that model.cartilage replaced by segments: not in the
        solver, but their nodes move with the segments, so the outputs can still draw them."""
        if self.segmented is None:
            return np.zeros((0, 4), np.int32)
        return self.segmented.removed_tet_nodes


def check_parts(mesh: TetMesh, needed, source: str = "mesh") -> None:
    """Clear error when the mesh lacks a part, node set or landmark the study needs."""
    missing = [p for p in needed if p not in mesh.part_names]
    if missing:
        raise StudyError(f"{source}: the mesh has no part(s) {missing}; it has {list(mesh.part_names)}. "
                         "A user mesh needs a part map (thorax import).")


def assemble(mesh: TetMesh, cfg: ModelConfig, *, with_contact: bool = True,
             clamp: tuple[str, ...] = (), activation_max: float = 1.0) -> Assembled:
    """Build model, bodies, muscles, contact and the solver for `mesh` with `cfg`.

    activation_max: the largest muscle activation the run will set (the breathing study's
    activation_scale); the muscles' stable step is bounded at it.

    With `cfg.scalenes.enabled` the mesh is first extended by the scalene origins and springs
    (model.accessory); the returned `Assembled.mesh` is that extended mesh.
    """
    mesh = add_scalenes(mesh, cfg.scalenes)
    splits = []
    for part in cfg.interfaces.sliding_parts:
        if part not in mesh.part_names or part == "mattress":
            raise StudyError(f"interfaces.sliding_parts: {part!r} is not a body part of the mesh; parts are "
                             f"{list(mesh.part_names)}")
        sp = split_interface(mesh, part)
        mesh = sp.mesh
        splits.append(sp)
    mesh, welded = weld_costochondral(mesh, cfg.bodies.costochondral_weld_mm if cfg.bodies.bones == "rigid" else 0.0)
    segmented = None
    want = cfg.bodies.cartilage
    if want == "auto":
        want = "segments" if mesh.meta.get("cartilage_centrelines") and "cartilage" in mesh.part_names else "tets"
    if want == "segments" and cfg.bodies.bones == "rigid" and mesh.bodies:
        c = cfg.materials.cartilage
        try:
            segmented = segment_cartilage(mesh, cfg.bodies.cartilage_segment_mm, c.E_pa, c.nu, c.rho_kg_m3)
        except MeshError as err:
            raise StudyError(str(err)) from None
        mesh = segmented.mesh
    parts = [p for p in mesh.part_names if np.any(mesh.tet_part == mesh.part_id(p))]
    mats_all = cfg.materials.model_dump()
    materials = {}
    for p in parts:
        if not hasattr(cfg.materials, p):
            raise StudyError(f"part {p!r} has tets but materials.{p} is not a known material key; known: "
                             f"{sorted(mats_all)}")
        materials[p] = getattr(cfg.materials, p)
    bodies_cfg = cfg.bodies.model_copy(update={"clamped": tuple(cfg.bodies.clamped) + tuple(clamp)}) if clamp \
        else cfg.bodies
    if segmented is not None:  # the beam joints' own stiffness; a user pattern still comes first
        bodies_cfg = bodies_cfg.model_copy(update={"overrides": {**bodies_cfg.overrides, **segmented.joint_params}})
    rigid_bones = mesh.bodies and bodies_cfg.bones == "rigid"
    rigid = (np.unique(np.concatenate([np.asarray(b.body_nodes) for b in mesh.bodies.values()]))
             if rigid_bones else None)
    walls = ()
    if "mattress" in parts and with_contact:
        ground_x = float(mesh.meta.get("ground_x_m", mesh.node_x[:, 0].min()))
        walls = (Wall(point_m=(ground_x, 0.0, 0.0), normal=(1.0, 0.0, 0.0), mu=cfg.ground_mu),)
    # nodes that belong to no tet and no body (e.g. spring ends) get a small lumped mass
    in_tet = np.zeros(mesh.n_nodes, bool)
    in_tet[mesh.tet_nodes.reshape(-1)] = True
    if rigid is not None:
        in_tet[rigid] = True
    extra = np.where(in_tet, 0.0, 1e-4)
    wall_nodes = None
    if walls:
        # the ground can only meet the block's underside: its node set when the mesh has one
        # (a 4x cheaper wall pass), else every mattress node
        bottom = mesh.node_sets.get("mattress_bottom")
        wall_nodes = (np.asarray(bottom, np.int64) if bottom is not None and len(bottom)
                      else np.unique(mesh.tet_nodes[mesh.tet_part == mesh.part_id("mattress")]))
    # the scalenes, interfaces and welds keep the file's tets and their order; only the cartilage
    # segments remove tets, and an error about a tet names it by its number in the file
    model = build_model(mesh, materials, walls=walls, wall_nodes=wall_nodes, rigid_nodes=rigid, extra_node_mass=extra,
                        target_dt=cfg.target_dt_s, dt_safety=cfg.solver.dt_safety,
                        tet_file_ids=segmented.kept_tets if segmented is not None else None)
    body_model = bodies_from_mesh(mesh, bodies_cfg, node_mass_phys=model.node_mass_phys,
                                  node_mass_inertial=model.node_mass) if rigid_bones else None
    supports = boundary_supports(mesh, model, cfg, rigid) if with_contact and "mattress" in parts else None
    muscles = muscles_from_mesh(mesh, cfg.muscles) if mesh.n_springs else None
    schedule = ActivationSchedule(muscles.set_names, cfg.muscles) if muscles is not None else None
    contact_model = None
    if with_contact and "mattress" in parts:
        body_parts = [p for p in parts if p != "mattress"]
        skin = mesh.node_sets.get("skin")
        surfaces = {"skin": surface_of_parts(model, body_parts, nodes=skin),
                    "mattress_top": surface_of_parts(model, "mattress", facing=(1.0, 0.0, 0.0))}
        contact_model = build_contact(model, surfaces, pairs=[("skin", "mattress_top")], config=cfg.contact)

    from ..solver.kernels.contact import BodyContact
    from ..solver.kernels.diaphragm import DiaphragmLoad
    from ..solver.kernels.interfaces import SlidingInterface
    from ..solver.kernels.muscles import HillMuscles
    from ..solver.kernels.rigid import RigidBodies
    from ..solver.kernels.supports import NodeSupports

    terms = []
    if muscles is not None:
        terms.append(lambda s: HillMuscles(s, muscles, schedule, activation_max=activation_max))
    if contact_model is not None:
        terms.append(lambda s: BodyContact(s, contact_model))
    if supports is not None:
        terms.append(lambda s: NodeSupports(s, supports[0], supports[1], axes=cfg.boundary.axes, bodies=body_model))
    # the tie's time scale is its own key, like the cut faces' and the ground's: tied to the
    # mass-scaling target it softened 16x when the target went from 1e-4 to 4e-4 (session 11)
    tie_dt = cfg.interfaces.tie_dt_s
    for sp in splits:
        terms.append(lambda s, sp=sp: SlidingInterface(s, sp.pair_nodes, sp.master_surface, cfg.interfaces.penalty_scale,
                                                       dt_ref=tie_dt, sliding=cfg.interfaces.slide_in_settling))
    dia = cfg.diaphragm
    if dia.pdi_kPa > 0:
        if dia.dome_part not in mesh.part_names:
            raise StudyError(f"diaphragm.dome_part: the mesh has no part {dia.dome_part!r}")
        faces = dome_faces(mesh, dia.dome_part, dia.dome_min_nz)
        ins, w = insertion_nodes(mesh, dia.insertion_shares)
        terms.append(lambda s: DiaphragmLoad(s, faces, ins, w))
    bodies = (lambda s: RigidBodies(s, body_model)) if body_model is not None else None
    solver_cfg = cfg.solver
    if cfg.target_dt_s is not None and cfg.solver.dt_s is None:
        # never step beyond the step the mass scaling was designed for: the elements scaled to it sit
        # at their limit, and the altitude-based re-estimate is not conservative once they deform
        solver_cfg = solver_cfg.model_copy(update={"dt_max_s": min(cfg.solver.dt_max_s, cfg.target_dt_s)})
    solver = Solver(model, solver_cfg, terms=terms, bodies=bodies)
    # the walls' penalty k = s m / dt_ref^2 (kernels/walls.py): on a fixed time scale, not the
    # step, so the ground holds the mattress as firmly at 0.2 ms steps as at 0.1 ms (with the
    # first step as dt_ref, the 4e-4 target let the mattress sink 2.9 mm into the ground)
    solver.dt_ref = min(solver.dt, cfg.ground_hold_dt_s)
    mus = next((t for t in solver.terms if isinstance(t, HillMuscles)), None)
    con = next((t for t in solver.terms if isinstance(t, BodyContact)), None)
    sup = next((t for t in solver.terms if isinstance(t, NodeSupports)), None)
    ifaces = [t for t in solver.terms if isinstance(t, SlidingInterface)]
    diaphragm = next((t for t in solver.terms if isinstance(t, DiaphragmLoad)), None)
    info = {"n_nodes": model.n_nodes, "n_tets": model.n_tets, "n_springs": mesh.n_springs,
            "n_bodies": len(mesh.bodies), "n_joints": len(mesh.joints), "dt_s": solver.dt,
            "dt_elements_physical_s": model.dt_elements,
            "added_mass_kg": model.added_mass_report(),
            "mass_kg": {p: float((model.material_rho[model.tet_material] * model.tet_rest_volume)
                                 [model.tet_part == i].sum())
                        for i, p in enumerate(model.part_names) if np.any(model.tet_part == i)},
            "bone_mass_kg": float(sum(b.body_mass for b in mesh.bodies.values())),
            "costochondral_weld_nodes": int(sum(welded.values())),
            "cartilage_model": "segments" if segmented is not None else "tets",
            "cartilage_segments": segmented.n_segments if segmented is not None else 0,
            "scalenes": SCALENE_SET in mesh.spring_set_names}
    if ifaces:
        info["interfaces"] = {sp.part: {"pairs": sp.n_pairs, "faces": int(len(sp.surface))} for sp in splits}
    if diaphragm is not None:
        info["diaphragm"] = {"dome_faces": diaphragm.n_faces, "insertions": diaphragm.n_ins}
    if sup is not None:
        info["supports"] = {"cut_face_nodes": int(supports[2]), "anchored_bodies": list(cfg.boundary.anchored_bodies)}
    out = Assembled(mesh, model, solver, mus, con, solver.bodies, schedule, info, supports=sup,
                    interfaces=tuple(ifaces), diaphragm=diaphragm)
    out.segmented = segmented
    return out
