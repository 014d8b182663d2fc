"""The configuration of the model a study builds (beside the mesh): materials per part, muscles,
rigid bones, contact, the supports at the trunk's cuts, sliding interfaces, the diaphragm load
and the solver. Every value is a config key; docs/model.md gives the choices and their sources.

Default materials (docs/model.md gives the sources and the evidence for each choice):
- soft_tissue: neo-Hookean mu 3.0 kPa (VIVA+ muscle 3.2 kPa), nu 0.45, rho 1100, with Prony
  terms (beta 0.6, 0.1 s; 0.3, 0.01 s), the rate stiffening of the VIVA+ cards in ratio;
- viscera: mu 1.0 kPa (VIVA+ abdominal cavity 0.35-1 kPa), nu 0.49, rho 1050;
- lung: hyperfoam E 2 kPa, nu 0.3, rho 300 kg/m^3: a quiet breath of about 0.5 L takes about
  0.5 kPa of transpulmonary pressure (a bulk modulus of a few kPa for a 2.5-3 L lung), and MR
  elastography gives a shear stiffness of about 1 kPa in vivo; the crash-model foam curve of the
  study (secant E about 20 kPa) is for fast compression of the tissue;
- abdominal_wall: relaxed muscle as the envelope (the subjects lay at rest); `fibre_E_pa` adds
  tension-only hoop fibres (the aponeuroses; model.fibres), off by default;
- cartilage: E 49 MPa, nu 0.4, rho 1100 (VIVA+ after Iraeus 2020);
- mattress: hyperfoam E 5 kPa (the study's 'soft'), nu 0.3, 60 kg/m^3, viscous (model.contact).

Boundary of the trunk (`BoundaryConfig`): the model is the trunk only, cut at the neck base and at
the pelvis, while the subject has a head, neck, arms, pelvis and legs, more than half of the
body's mass, lying on the same mattress and joined to the trunk at those cuts. Left free, the cut
ends let the intercostals pull the whole spine and the first ribs caudally (in a coarse run T1
moves 18 mm caudally and the sternum goes down instead of up). The missing body is represented by
supports engaged at the end of settling: the soft-tissue nodes of the two cut faces are held in Z
(cranio-caudal) and X (antero-posterior: the head and pelvis rest on the same foam) with a node
penalty 0.1 m / t^2, and T1 and L5 are tied along the same axes by the axial stiffness of the next
intervertebral joint (C7-T1, L5-S1: 1000 N/mm, between Panjabi's 758 N/mm in tension and
1250 N/mm in compression). Y and the rotations stay free. With `hold_axes = "z"` the intercostals'
reaction pushes the upper spine 2-3.5 mm into the foam during inspiration, which takes most of
the sternum's forward motion away.
"""
from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import Field, field_validator

from ..config import Config
from ..model.accessory import ScaleneConfig
from ..model.diaphragm_muscle import DiaphragmMuscleConfig
from ..model.bodies import BodiesConfig
from ..model.contact import ContactConfig, mattress_foam
from ..model.diaphragm import DiaphragmConfig
from ..model.materials import HyperFoam, NeoHookean, PronyTerm, part_material
from ..model.muscles import MuscleConfig
from ..solver.explicit import SolverConfig


def _soft_tissue() -> NeoHookean:
    return NeoHookean(E_pa=2 * 3.0e3 * 1.45, nu=0.45, rho_kg_m3=1100.0,
                      prony=(PronyTerm(beta=0.6, tau_s=0.1), PronyTerm(beta=0.3, tau_s=0.01)))


class MaterialsConfig(Config):
    """Material per part (see the module docstring for the values and their sources)."""

    soft_tissue: part_material(NeoHookean) = Field(default_factory=_soft_tissue)
    viscera: part_material(NeoHookean) = Field(default_factory=lambda: NeoHookean(E_pa=2 * 1.0e3 * 1.49, nu=0.49, rho_kg_m3=1050.0))
    lung: part_material(HyperFoam) = Field(default_factory=lambda: HyperFoam(E_pa=2e3, nu=0.3, rho_kg_m3=300.0))
    abdominal_wall: part_material(NeoHookean) = Field(default_factory=lambda: NeoHookean(E_pa=2 * 3.0e3 * 1.45, nu=0.45,
                                                                          rho_kg_m3=1100.0))
    cartilage: part_material(NeoHookean) = Field(default_factory=lambda: NeoHookean(E_pa=49e6, nu=0.4, rho_kg_m3=1100.0))
    mattress: part_material(HyperFoam) = Field(default_factory=lambda: mattress_foam("soft"))


class BoundaryConfig(Config):
    """Supports that stand for the body beyond the trunk's cuts (module docstring)."""

    # the name says z, but the faces are held along hold_axes (X and Z by default)
    hold_cut_faces_z: bool = Field(default=True, description="hold the soft tissue of the cranial and caudal "
                                                             "cut faces along hold_axes")
    cut_face_tolerance_mm: float = Field(default=0.5, gt=0.0, le=20.0,
                                         description="[mm] a node within this of the trunk's extreme Z "
                                                     "lies on a cut face")
    face_hold: float = Field(default=0.1, gt=0.0, le=0.5,
                             description="[-] cut-face node stiffness k = face_hold m / face_hold_dt_s^2")
    face_hold_dt_s: float = Field(default=1e-4, ge=1e-6, le=1e-2,
                                  description="[s] time scale of the cut-face stiffness (a fixed value, so "
                                              "the hold does not change with the step)")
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
    diaphragm_muscle: DiaphragmMuscleConfig = Field(default_factory=DiaphragmMuscleConfig)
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
