"""Accessory inspiratory muscles added to a thorax mesh at assembly: the scalenes.

Why: the scalenes are active in every quiet inspiration of a healthy adult, seated or supine
(De Troyer & Estenne, J Appl Physiol 1984; De Troyer & Boriek, Compr Physiol 2011: "obligatory
inspiratory muscles"). They run from the transverse processes of C3-C7 to the upper face of the
first rib (scalenus anterior and medius) and lift it and, through the sternum, the upper cage.
Without them the first rib has nothing that holds it up: the external intercostals of space 1
(alpha 0.928, the largest) pull it down toward rib 2 as much as they pull rib 2 up. STUDY.md §7
names accessory muscles as a check the paper calls for.

Geometry (the model is cut at the neck base, so the cervical origins are not in the mesh): one
origin per side, a massless node carried by the T1 rigid body at `origin_mm` from T1's centre of
mass (X anterior, |Y| lateral, Z cranial; default (15, 35, 80) mm: the C5-C6 transverse processes
lie about 60-90 mm above T1 and 30-40 mm from the midline). The origin rides on T1 because the
cervical spine between them is stiff next to the muscles (the C7-T1 joint); with the trunk's cut
ends held in X as well (assemble.BoundaryConfig.hold_axes = "xz") T1 stands for the neck resting
on the mattress. Insertions: the rib-1 body nodes nearest to the points `insertions_mm_from_tip`
(straight-line distance from the rib's costochondral tip, default 35 and 70 mm: scalene tubercle
and the medius insertion behind the subclavian groove), each with `bundles_per_insertion`
parallel Hill springs of the intercostals' law and F_max (70 N each; 3 bundles x 2 insertions x
70 mm^2 = 4.2 cm^2 per side, close to the summed PCSA of scalenus anterior and medius).

The springs form the spring set "scalene" (space 0, so their alpha is muscles.alpha_other) and
follow the muscles.curves["scalene"] A(t) (inspiratory by default). The rest length follows the
study's rule: the length at the end of settling.

The scalene set is declared in taichi_thorax.muscle_sets (stage "assemble"): `add_scalenes` is its
builder, a mesh-to-mesh step of the study's mesh preparation, and `add_assembly_sets` runs every
such declared step with its config table.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from ..config import Config
from ..geometry.mesh import MeshError, RigidBodySpec, TetMesh
from ..muscle_sets import muscle_set, muscle_sets

SCALENE_SET = muscle_set("scalene").name


class ScaleneConfig(Config):
    """The scalene muscles (module docstring). `enabled = "auto"` (the default) adds them when
    the mesh has what they attach to (T1, both first ribs and their tip landmarks, as every
    generated model has) and leaves a mesh without those alone; true requires them
    (a clear error names what is missing); false leaves them out. The musculoskeletal-only rib
    experiments (studies.ribs) default to false (STUDY.md §6 keeps only the intercostals)."""

    enabled: bool | Literal["auto"] = Field(default="auto", description="add the scalenes (T1 origin -> "
                                                                       "rib 1): true, false or auto")
    origin_mm: tuple[float, float, float] = Field(
        default=(15.0, 35.0, 80.0),
        description="[mm] origin from T1's centre of mass: (anterior, lateral distance, cranial)")
    insertions_mm_from_tip: tuple[float, ...] = Field(
        default=(35.0, 70.0), min_length=1, max_length=6,
        description="[mm] insertion points on rib 1, straight-line distance from its tip (each 5..150)")
    bundles_per_insertion: int = Field(default=3, ge=1, le=20,
                                       description="parallel Hill springs per insertion (70 mm^2 each)")

    @model_validator(mode="after")
    def _check(self):
        for d in self.insertions_mm_from_tip:
            if not 5.0 <= d <= 150.0:
                raise ValueError(f"insertions_mm_from_tip: {d} mm lies outside 5..150 mm")
        if not (0.0 <= self.origin_mm[1] <= 100.0 and 0.0 < self.origin_mm[2] <= 200.0
                and -100.0 <= self.origin_mm[0] <= 100.0):
            raise ValueError(f"origin_mm {self.origin_mm} outside X -100..100, Y 0..100, Z 0..200 mm")
        return self


def add_scalenes(mesh: TetMesh, cfg: ScaleneConfig) -> TetMesh:
    """`mesh` with the scalene origin nodes (on T1) and springs (set "scalene") added.

    Needs the bodies T1, rib_1_left, rib_1_right and the landmarks rib_1_tip_<side>; with
    `enabled = true` raises MeshError naming what is missing, with "auto" returns the mesh
    unchanged. Node ids of the mesh are kept (new nodes are appended).
    """
    if cfg.enabled is False:
        return mesh
    need = ["T1", "rib_1_left", "rib_1_right"]
    missing = [b for b in need if b not in mesh.bodies] + \
        [f"landmark rib_1_tip_{s}" for s in ("left", "right") if f"rib_1_tip_{s}" not in mesh.landmarks]
    if missing or SCALENE_SET in mesh.spring_set_names:
        if cfg.enabled == "auto":
            return mesh
        if missing:
            raise MeshError(f"scalenes.enabled needs {missing}, which the mesh lacks (bodies: {list(mesh.bodies)})")
        raise MeshError(f"the mesh already has a spring set {SCALENE_SET!r}")
    t1 = mesh.bodies["T1"]
    ox, oy, oz = (v * 1e-3 for v in cfg.origin_mm)
    new_x, springs, sides = [], [], []
    n0 = mesh.n_nodes
    for side, sign in (("left", 1), ("right", -1)):
        origin = n0 + len(new_x)
        new_x.append(np.asarray(t1.body_com, float) + np.array([ox, sign * oy, oz]))
        rib = mesh.bodies[f"rib_1_{side}"]
        ids = np.asarray(rib.body_nodes, np.int64)
        d_tip = np.linalg.norm(mesh.node_x[ids] - mesh.node_x[mesh.landmarks[f"rib_1_tip_{side}"]], axis=1)
        for d in cfg.insertions_mm_from_tip:
            node = int(ids[np.argmin(np.abs(d_tip - d * 1e-3))])
            springs += [(origin, node)] * cfg.bundles_per_insertion
            sides += [sign] * cfg.bundles_per_insertion
    origins = np.arange(n0, n0 + len(new_x), dtype=np.int32)
    bodies = dict(mesh.bodies)
    bodies["T1"] = RigidBodySpec(t1.name, np.concatenate([np.asarray(t1.body_nodes, np.int32), origins]),
                                 t1.body_mass, t1.body_com, t1.body_inertia)
    return mesh.with_spring_set(
        SCALENE_SET, springs, sides, node_x=np.vstack([mesh.node_x, np.array(new_x)]), bodies=bodies,
        landmarks={**mesh.landmarks, "scalene_origin_left": int(origins[0]), "scalene_origin_right": int(origins[1])})


def add_assembly_sets(mesh: TetMesh, cfg) -> TetMesh:
    """`mesh` with every declared assembly-stage muscle set added, in registry order: each set's
    builder is called as builder(mesh, getattr(cfg, set.config_key)) (the scalenes:
    add_scalenes(mesh, cfg.scalenes)). `cfg` is the study's model config; a set whose table the
    config lacks is left out."""
    for ms in muscle_sets(stage="assemble"):
        table = getattr(cfg, ms.config_key, None)
        if table is not None:
            mesh = ms.build_fn()(mesh, table)
    return mesh
