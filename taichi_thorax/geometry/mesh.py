"""The mesh contract: what geometry hands to the model builder.

`TetMesh` is plain numpy (no Taichi), in SI units, in the study frame of STUDY.md §1
(X anterior, Y lateral with +Y the body's left, Z cranial; supine gravity along -X).

Everything the model builder, the studies and the io layer need travels in this one value:
nodes, tetrahedra with part tags, named node sets, 1-D spring sets (intercostal muscles),
rigid-body definitions (bones), joints (costovertebral, intervertebral) and landmarks
(recording points and skin markers).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ThoraxError


class MeshError(ThoraxError, ValueError):
    """A mesh is malformed: the message names the array, the element or the part."""


@dataclass(frozen=True)
class RigidBodySpec:
    """One bone treated as a rigid body.

    body_nodes: (k,) i32 indices of the mesh nodes that follow the body.
    body_mass: f64 [kg]; body_com: (3,) f64 [m]; body_inertia: (3, 3) f64 [kg m^2] about the
    centre of mass in the global frame. When the bone is resolved by tets these can be computed
    from them; when it is an embedded curve they come from the anatomy (cross-section x density).
    """

    name: str
    body_nodes: np.ndarray
    body_mass: float
    body_com: np.ndarray
    body_inertia: np.ndarray


@dataclass(frozen=True)
class JointSpec:
    """A 6-DOF joint between two rigid bodies (or a body and the ground, body_b = None).

    joint_origin: (3,) f64 [m] joint centre in the rest configuration.
    joint_axes: (3, 3) f64, rows are the local joint axes (orthonormal) in the global frame.
    kind: 'costovertebral' | 'intervertebral' | 'other'.
    """

    name: str
    body_a: str
    body_b: str | None
    joint_origin: np.ndarray
    joint_axes: np.ndarray
    kind: str = "other"


@dataclass(frozen=True)
class TetMesh:
    """A conforming tetrahedral model with its tags, sets and 1-D elements.

    node_x:        (n_nodes, 3) f64 [m] rest (standing-shape) positions.
    tet_nodes:     (n_tets, 4) i32 node indices, positively oriented (det[x1-x0, x2-x0, x3-x0] > 0).
    tet_part:      (n_tets,) i32 index into part_names.
    part_names:    tuple of part names, e.g. 'soft_tissue', 'lung', 'viscera', 'abdominal_wall',
                   'cartilage', 'mattress', 'sternum', 'rib_3_left', 'T5'.
    node_sets:     name -> (k,) i32 node indices (e.g. 'skin', 'mattress_top', 'rib_3_left').
    spring_nodes:  (n_springs, 2) i32 the two end nodes of each 1-D element.
    spring_set:    (n_springs,) i32 index into spring_set_names.
    spring_set_names: tuple, e.g. ('eic_lateral', 'eic_dorsal', 'iic_parasternal', 'iic_lateral').
    spring_space:  (n_springs,) i32 intercostal space 1..9 (0 when not an intercostal).
    spring_side:   (n_springs,) i32 +1 left, -1 right, 0 midline.
    bodies:        rigid bodies (bones), by name.
    joints:        joints between bodies.
    landmarks:     name -> node index, e.g. 'marker_1'..'marker_8', 'manubrium', 'mid_sternum',
                   'xiphoid', 'rib_3_lateral_left', 'rib_3_cartilage_tip_left', 'rib_3_head_left'.
    meta:          free-form generator parameters (resolution, flare, version) for manifests.
    """

    node_x: np.ndarray
    tet_nodes: np.ndarray
    tet_part: np.ndarray
    part_names: tuple[str, ...]
    node_sets: dict[str, np.ndarray] = field(default_factory=dict)
    spring_nodes: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int32))
    spring_set: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    spring_set_names: tuple[str, ...] = ()
    spring_space: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    spring_side: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    bodies: dict[str, RigidBodySpec] = field(default_factory=dict)
    joints: tuple[JointSpec, ...] = ()
    landmarks: dict[str, int] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def n_nodes(self) -> int:
        return int(self.node_x.shape[0])

    @property
    def n_tets(self) -> int:
        return int(self.tet_nodes.shape[0])

    @property
    def n_springs(self) -> int:
        return int(self.spring_nodes.shape[0])

    def part_id(self, name: str) -> int:
        """Index of a part by name, with a clear error listing the parts that exist."""
        try:
            return self.part_names.index(name)
        except ValueError:
            raise MeshError(f"mesh has no part {name!r}; parts are {list(self.part_names)}") from None

    def tets_of(self, name: str) -> np.ndarray:
        """Indices of the tets of one part."""
        return np.flatnonzero(self.tet_part == self.part_id(name))

    def springs_of(self, set_name: str) -> np.ndarray:
        """Indices of the springs of one named set."""
        if set_name not in self.spring_set_names:
            raise MeshError(f"mesh has no spring set {set_name!r}; sets are {list(self.spring_set_names)}")
        return np.flatnonzero(self.spring_set == self.spring_set_names.index(set_name))

    def with_spring_set(self, name: str, springs, sides, **changes) -> "TetMesh":
        """This mesh with one more spring set `name`: springs (k, 2) node ids, sides (k,) (+1 left,
        -1 right), intercostal space 0; `changes` replace other fields (new nodes, bodies,
        landmarks, meta). Validated."""
        from dataclasses import replace

        springs = np.asarray(springs, np.int32).reshape(-1, 2)
        n, set_id = len(springs), len(self.spring_set_names)
        return replace(
            self, spring_nodes=np.vstack([self.spring_nodes, springs]).astype(np.int32),
            spring_set=np.concatenate([self.spring_set, np.full(n, set_id, np.int32)]).astype(np.int32),
            spring_set_names=tuple(self.spring_set_names) + (name,),
            spring_space=np.concatenate([self.spring_space, np.zeros(n, np.int32)]).astype(np.int32),
            spring_side=np.concatenate([self.spring_side, np.asarray(sides, np.int32)]).astype(np.int32),
            **changes).validate()

    def validate(self) -> "TetMesh":
        """Check shapes, index ranges and finiteness; raise MeshError naming the array."""
        x = np.asarray(self.node_x)
        if x.ndim != 2 or x.shape[1] != 3:
            raise MeshError(f"node_x must have shape (n_nodes, 3), got {x.shape}")
        if not np.all(np.isfinite(x)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(x), axis=1))[0])
            raise MeshError(f"node_x has a non-finite value at node {bad}")
        t = np.asarray(self.tet_nodes)
        if t.ndim != 2 or t.shape[1] != 4:
            raise MeshError(f"tet_nodes must have shape (n_tets, 4), got {t.shape}")
        if t.size and (t.min() < 0 or t.max() >= len(x)):
            raise MeshError(f"tet_nodes has node indices outside [0, {len(x)})")
        if np.asarray(self.tet_part).shape != (len(t),):
            raise MeshError(f"tet_part must have shape ({len(t)},), got {np.asarray(self.tet_part).shape}")
        if len(t) and (self.tet_part.min() < 0 or self.tet_part.max() >= len(self.part_names)):
            raise MeshError("tet_part has ids outside part_names")
        s = np.asarray(self.spring_nodes)
        if s.ndim != 2 or s.shape[1] != 2:
            raise MeshError(f"spring_nodes must have shape (n_springs, 2), got {s.shape}")
        if s.size and (s.min() < 0 or s.max() >= len(x)):
            raise MeshError("spring_nodes has node indices outside the mesh")
        for name in ("spring_set", "spring_space", "spring_side"):
            a = np.asarray(getattr(self, name))
            if a.shape != (len(s),):
                raise MeshError(f"{name} must have shape ({len(s)},), got {a.shape}")
        for name, ids in self.node_sets.items():
            ids = np.asarray(ids)
            if ids.size and (ids.min() < 0 or ids.max() >= len(x)):
                raise MeshError(f"node set {name!r} has node indices outside the mesh")
        for name, i in self.landmarks.items():
            if not 0 <= int(i) < len(x):
                raise MeshError(f"landmark {name!r} points at node {i}, outside the mesh")
        return self


def tet_signed_volumes(node_x: np.ndarray, tet_nodes: np.ndarray) -> np.ndarray:
    """Signed volume of each tet [m^3]: det[x1-x0, x2-x0, x3-x0] / 6."""
    p = node_x[tet_nodes]
    a = p[:, 0]
    # the triple product (x1-x0) . ((x2-x0) x (x3-x0)): the determinant, 1.7x faster than np.linalg.det
    # on (n, 3, 3) stacks (5,400 tets, measured) (the breathing study takes the lung volume every 2 ms)
    return np.einsum("ij,ij->i", p[:, 1] - a, np.cross(p[:, 2] - a, p[:, 3] - a)) / 6.0


def orient_tets(node_x: np.ndarray, tet_nodes: np.ndarray) -> np.ndarray:
    """Return tet_nodes with every negatively oriented tet flipped (nodes 1 and 2 swapped)."""
    t = np.array(tet_nodes, dtype=np.int32, copy=True)
    neg = tet_signed_volumes(node_x, t) < 0
    t[neg, 1], t[neg, 2] = tet_nodes[neg, 2], tet_nodes[neg, 1]
    return t


# Outward faces of a positively oriented tet (det[x1-x0, x2-x0, x3-x0] > 0): face opposite
# corner c is TET_FACES[c], ordered so (xb - xa) x (xc - xa) points away from corner c.
TET_FACES = np.array([(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)], np.int64)


def boundary_triangles(tet_nodes: np.ndarray, tet_subset: np.ndarray | None = None,
                       return_tets: bool = False):
    """Boundary faces of a set of tets, outward oriented.

    tet_nodes: (n_tets, 4) i32, positively oriented; tet_subset: (k,) tet indices (None: all).
    A face is on the boundary when no other tet of the subset shares it. Returns tris (n, 3) i32
    with (x1 - x0) x (x2 - x0) pointing out of the subset; with return_tets also (n,) i64, the
    tet each face belongs to. Faces come out sorted by (tet, corner), so the result is
    deterministic.
    """
    tet_nodes = np.asarray(tet_nodes, np.int64)
    ids = np.arange(len(tet_nodes)) if tet_subset is None else np.asarray(tet_subset, np.int64)
    if ids.size == 0:
        empty = np.zeros((0, 3), np.int32)
        return (empty, np.zeros(0, np.int64)) if return_tets else empty
    faces = tet_nodes[ids][:, TET_FACES].reshape(-1, 3)          # (4k, 3) in (tet, corner) order
    owner = np.repeat(ids, 4)
    key = np.sort(faces, axis=1)
    n = int(tet_nodes.max()) + 1
    if n < 2_000_000:  # one int64 key per face: much faster than a row-wise unique
        _, inverse, counts = np.unique((key[:, 0] * n + key[:, 1]) * n + key[:, 2],
                                       return_inverse=True, return_counts=True)
    else:  # pragma: no cover - huge meshes
        _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    once = counts[inverse.reshape(-1)] == 1
    tris = faces[once].astype(np.int32)
    return (tris, owner[once]) if return_tets else tris
