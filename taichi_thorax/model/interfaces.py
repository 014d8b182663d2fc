"""Sliding interfaces: a part that slides inside the others on a frictionless, bilateral surface.

The abdominal viscera are not bonded to the abdominal wall, the cage or the diaphragm: they lie in
the peritoneal cavity and slide against its lining (a serous membrane with a film of fluid), while
the two surfaces never separate (the cavity holds no gas). `split_interface` gives the sliding part
its own copy of every node it shares with another part; the solver term
`taichi_thorax.solver.kernels.interfaces.SlidingInterface` then ties each copy to the nearest
point of the surface on the other side (no tangential stiffness, no friction).

Plain numpy on a `TetMesh`: the split is done once, before the model is built (Model arrays then
hold the copies like any node). Bone (rigid-body) nodes are never split: where the sliding part
touches a bone it stays attached (e.g. the root of the mesentery on the lumbar spine).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..geometry.mesh import MeshError, TetMesh, boundary_triangles


@dataclass(frozen=True)
class SplitInterface:
    """The result of `split_interface`.

    mesh:       the mesh with the copies appended (node ids of the original mesh are unchanged).
    pair_nodes: (n_pairs, 2) i32 [copy in the sliding part, original on the other side].
    surface:    (n_tris, 3) i32 outward boundary triangles of the sliding part in the new mesh
                (on the copies; `master_surface` is the same triangles on the originals).
    part:       the sliding part's name.
    """

    mesh: TetMesh
    pair_nodes: np.ndarray
    surface: np.ndarray
    part: str

    @property
    def n_pairs(self) -> int:
        return int(self.pair_nodes.shape[0])

    @property
    def master_surface(self) -> np.ndarray:
        """(n_tris, 3) i32 the same triangles on the originals: the surface the part slides on
        (same orientation: the normal points out of the sliding part)."""
        orig = np.arange(self.mesh.n_nodes, dtype=np.int64)
        orig[self.pair_nodes[:, 0]] = self.pair_nodes[:, 1]
        return orig[self.surface].astype(np.int32)


def split_interface(mesh: TetMesh, part: str) -> SplitInterface:
    """Duplicate the nodes that `part` shares with any other part (bone nodes excepted).

    The tets of `part` are renumbered to the copies; every other array keeps its node ids (node
    sets, landmarks, springs and bodies refer to the originals, i.e. the side that does not slide).
    Raises MeshError when the part is missing or shares no node with the rest of the mesh.
    """
    pid = mesh.part_id(part)
    own = mesh.tet_part == pid
    if not own.any():
        raise MeshError(f"split_interface: part {part!r} has no tets")
    inside = np.unique(mesh.tet_nodes[own])
    outside = np.unique(mesh.tet_nodes[~own])
    shared = np.intersect1d(inside, outside)
    if mesh.bodies:
        bone = np.unique(np.concatenate([np.asarray(b.body_nodes, np.int64) for b in mesh.bodies.values()]))
        shared = np.setdiff1d(shared, bone)
    # a shared node on no boundary face whose three nodes are all split would have no surface
    # to slide on (its faces touch a bone node): it stays bonded, like the bone nodes; repeat,
    # as dropping it can strand a neighbour
    faces = boundary_triangles(mesh.tet_nodes, np.flatnonzero(own))
    while shared.size:
        on = faces[np.isin(faces, shared).all(axis=1)]
        keep = np.isin(shared, on)
        if keep.all():
            break
        shared = shared[keep]
    if shared.size == 0:
        raise MeshError(f"split_interface: part {part!r} shares no free node with the other parts, "
                        "so it has no interface to slide on")
    n = mesh.n_nodes
    copy_of = np.full(n, -1, np.int64)
    copy_of[shared] = n + np.arange(shared.size)
    tets = np.array(mesh.tet_nodes, np.int32, copy=True)
    sub = tets[own]
    moved = copy_of[sub] >= 0
    sub[moved] = copy_of[sub][moved]
    tets[own] = sub
    node_x = np.concatenate([mesh.node_x, mesh.node_x[shared]])
    meta = {**mesh.meta, "split_interfaces": list(mesh.meta.get("split_interfaces", [])) + [part]}
    new = replace(mesh, node_x=node_x, tet_nodes=tets, meta=meta).validate()
    pairs = np.stack([copy_of[shared], shared], axis=1).astype(np.int32)
    tris = boundary_triangles(new.tet_nodes, np.flatnonzero(own))
    # the tie direction comes from faces on the interface (all three nodes split)
    on = np.isin(tris, pairs[:, 0]).all(axis=1)
    return SplitInterface(new, pairs, tris[on].astype(np.int32), part)


def triangle_neighbours(tris: np.ndarray) -> np.ndarray:
    """(n_tris, 3) i32: the triangle across the edge opposite corner c of each triangle (-1 on an
    open edge). An edge shared by more than two triangles (a non-manifold surface: the lungs,
    whose pleural cavity is tagged tet by tet, touch themselves along edges) links none of them:
    the closest-point walk treats it as open and stops there, and the slave's search starts again
    from the face it reached."""
    tris = np.asarray(tris, np.int64)
    edges = np.stack([np.sort(tris[:, [(c + 1) % 3, (c + 2) % 3]], axis=1) for c in range(3)], axis=1)
    key = edges[..., 0] * (int(tris.max()) + 1 if tris.size else 1) + edges[..., 1]   # (n, 3)
    flat = key.reshape(-1)
    order = np.argsort(flat, kind="stable")
    nbr = np.full(flat.size, -1, np.int64)
    # an edge seen exactly twice links its two triangles; once (open) or three or more times
    # (non-manifold) it links none
    _, first, count = np.unique(flat[order], return_index=True, return_counts=True)
    pair = first[count == 2]
    a, b = order[pair], order[pair + 1]
    nbr[a], nbr[b] = b // 3, a // 3
    return nbr.reshape(-1, 3).astype(np.int32)


def closest_on_triangle(x: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric (u, v, w) (3,) of the point of triangle abc nearest to x (exact, numpy)."""
    best, bw = np.inf, None
    e0, e1 = b - a, c - a
    m = np.array([[e0 @ e0, e0 @ e1], [e0 @ e1, e1 @ e1]])
    vw = np.linalg.solve(m, [e0 @ (x - a), e1 @ (x - a)])
    cand = [np.array([1.0 - vw.sum(), vw[0], vw[1]])]
    for p, q, i, j in ((a, b, 0, 1), (b, c, 1, 2), (c, a, 2, 0)):   # the three edges
        t = np.clip((x - p) @ (q - p) / max((q - p) @ (q - p), 1e-300), 0.0, 1.0)
        w = np.zeros(3)
        w[i], w[j] = 1.0 - t, t
        cand.append(w)
    for w in cand:
        if w.min() < -1e-12:
            continue
        d = np.linalg.norm(w[0] * a + w[1] * b + w[2] * c - x)
        if d < best:
            best, bw = d, w
    return bw


def sliding_contact_forces(node_x: np.ndarray, slaves: np.ndarray, master: np.ndarray,
                           node_mass: np.ndarray, k_scale: float) -> tuple[np.ndarray, float, np.ndarray]:
    """Numpy twin of the sliding tie: each slave s is tied to its nearest point p = sum w_i x_i of
    the master surface (brute force over its triangles) by E = 1/2 k |x_s - p|^2:
        f_s = -k (x_s - p),  f_i = +w_i k (x_s - p) on the triangle's nodes,
    k = k_scale m_g with 1/m_g = 1/m_s + sum w_i^2 / m_i (k_scale = penalty_scale / dt^2 [1/s^2]).
    Returns forces (n_nodes, 3) [N], energy [J] and the chosen triangle per slave."""
    x = np.asarray(node_x, np.float64)
    f = np.zeros_like(x)
    e = 0.0
    chosen = np.zeros(len(slaves), np.int64)
    for n, s in enumerate(slaves):
        best = (np.inf, None, None)
        for t, tri in enumerate(master):
            w = closest_on_triangle(x[s], *x[tri])
            d = np.linalg.norm(w @ x[tri] - x[s])
            if d < best[0] - 1e-12:
                best = (d, t, w)
        _, t, w = best
        tri = master[t]
        r = x[s] - w @ x[tri]
        kp = k_scale / (1.0 / node_mass[s] + np.sum(w * w / node_mass[tri]))
        f[s] -= kp * r
        for i in range(3):
            f[tri[i]] += w[i] * kp * r
        e += 0.5 * kp * (r @ r)
        chosen[n] = t
    return f, e, chosen
