"""The costochondral junctions: each rib is bonded to its costal cartilage (moment-carrying).

Why: a rib is a rigid body whose nodes are the mesh nodes of its centreline curve (geometry.generate);
the cartilage is a tube of tets that starts at the rib's tip. The two share only the curve nodes that
lie inside the tube: 2 nodes (3 for rib 9) about 5 mm apart on the shipped meshes. Two shared nodes
make a hinge: the rib turns freely about the line through them relative to its cartilage, a line that
runs roughly left-right at ribs 3-7, i.e. the pump-handle axis. Measured on the musculoskeletal-only
coarse cage (spine clamped, no gravity, eic_lateral + eic_dorsal + iic_parasternal at A 0.15), with
the costovertebral stiffness on its proper axes (model.bodies): hinged, the cage was very compliant
(mid-sternum X 14.5, Z 27.4 mm); bonded, the sternum moves X 7.3 / 4.2 / 0.9 and Z 8.5 / 6.9 / 6.0 mm
(manubrium / mid / xiphoid). With the old joint axes as well, the hinged ribs folded up toward rib 1
(rib 5's lateral point +26.8 mm, the mid-sternum +2.2 mm).

Anatomically the costochondral junction is a primary cartilaginous joint with no motion: the rib's
periosteum is continuous with the cartilage's perichondrium, and the end of the rib is cupped around
the cartilage. The model bonds them: the cartilage-tet nodes (not already in a body) of the first `weld_mm` of
the tube beyond the rib's tip landmark (rib_<k>_tip_<side>, the costochondral point) join that rib's
rigid body. "First weld_mm": axial distance from the tip in [-2 mm, weld_mm] along the cartilage's
direction there (tip -> centroid of the cartilage nodes 10-25 mm from the tip) and radial distance
at most the 7 mm tube radius + 3 mm. With the default 6 mm (one coarse cartilage element) the first
ring of tube nodes is held by the rib (where the mesh has no tube node that close, the nearest ring,
RING_M deep), so the shared nodes no longer lie on a line and bending and
twisting moments pass into the cartilage, which bends and twists over its remaining length as
the real cartilage does (its torsion is part of the inspiratory work).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..geometry.mesh import MeshError, RigidBodySpec, TetMesh

TUBE_REACH_M = 10e-3  # the 7 mm cartilage-tube radius (geometry.mesher) + 3 mm
RING_M = 3e-3  # axial depth of the first ring of tube nodes taken when none lies within weld_mm


def weld_costochondral(mesh: TetMesh, weld_mm: float) -> tuple[TetMesh, dict[str, int]]:
    """`mesh` with each rib's body extended by the free cartilage nodes of the first weld_mm of its tube.

    Returns (mesh, {rib body name: number of nodes added}). weld_mm = 0 returns the mesh unchanged.
    A mesh without a 'cartilage' part or without rib bodies is returned unchanged; a rib body
    without its tip landmark is an error naming the landmark.
    """
    if weld_mm <= 0 or "cartilage" not in mesh.part_names:
        return mesh, {}
    cart = np.unique(mesh.tet_nodes[mesh.tet_part == mesh.part_id("cartilage")])
    owned = np.zeros(mesh.n_nodes, bool)
    for b in mesh.bodies.values():
        owned[np.asarray(b.body_nodes, np.int64)] = True
    free = cart[~owned[cart]]
    bodies, added = dict(mesh.bodies), {}
    taken = np.zeros(mesh.n_nodes, bool)
    for name in sorted(n for n in mesh.bodies if n.startswith("rib_")):
        _, k, side = name.split("_")
        lm = f"rib_{k}_tip_{side}"
        if lm not in mesh.landmarks:
            raise MeshError(f"bodies.costochondral_weld_mm: body {name!r} has no landmark {lm!r}")
        r = mesh.node_x[free] - mesh.node_x[mesh.landmarks[lm]]
        d = np.linalg.norm(r, axis=1)
        seg = r[(d > 10e-3) & (d < 25e-3)]
        if len(seg) == 0:
            continue  # a floating rib (11, 12) has no cartilage
        u = seg.mean(axis=0)
        u /= np.linalg.norm(u)
        axial = r @ u
        radial = np.linalg.norm(r - np.outer(axial, u), axis=1)
        cand = (axial >= -2e-3) & (radial <= TUBE_REACH_M) & ~taken[free]
        new = free[cand & (axial <= weld_mm * 1e-3)]
        if new.size == 0 and int(k) <= 10 and cand.any():
            # at least the first ring of tube nodes: where the mesh puts it beyond weld_mm
            # (coarse cartilage elements are about 6 mm long), the nodes within RING_M of the
            # nearest one; else the junction stays a hinge on the two shared curve nodes
            new = free[cand & (axial <= float(axial[cand].min()) + RING_M)]
        if new.size == 0:
            continue
        taken[new] = True
        b = bodies[name]
        bodies[name] = RigidBodySpec(b.name, np.concatenate([np.asarray(b.body_nodes, np.int32),
                                                             new.astype(np.int32)]),
                                     b.body_mass, b.body_com, b.body_inertia)
        added[name] = int(new.size)
    return replace(mesh, bodies=bodies), added
