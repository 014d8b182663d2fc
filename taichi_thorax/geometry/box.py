"""Structured tetrahedral boxes: the test and benchmark geometry (no anatomy)."""
from __future__ import annotations

import numpy as np

from .mesh import TetMesh

# Kuhn split of a hexahedron into 6 tets around the 0-7 diagonal; corners are numbered
# c = 4*a + 2*b + c_ for offsets (a, b, c_) in x, y, z. All six are positively oriented.
_KUHN = np.array([(0, 3, 1, 7), (0, 1, 5, 7), (0, 2, 3, 7), (0, 6, 2, 7), (0, 5, 4, 7), (0, 4, 6, 7)])


def box_mesh(
    nx: int, ny: int, nz: int, size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0), part: str = "box"
) -> TetMesh:
    """A box of nx*ny*nz hexahedra, each split into 6 tets (6*nx*ny*nz tets).

    size: (3,) [m] edge lengths; origin: (3,) [m] the minimum corner. Node sets 'xmin', 'xmax',
    'ymin', 'ymax', 'zmin', 'zmax' hold the nodes on each face. Nodes are numbered with z fastest,
    which keeps neighbouring tets close in memory.
    """
    if min(nx, ny, nz) < 1:
        raise ValueError(f"box_mesh needs at least one cell per axis, got {(nx, ny, nz)}")
    size = np.asarray(size, float)
    origin = np.asarray(origin, float)
    i, j, k = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), np.arange(nz + 1), indexing="ij")
    grid = np.stack([i, j, k], -1).reshape(-1, 3)
    node_x = origin + grid * (size / [nx, ny, nz])

    def nid(a, b, c):
        return (a * (ny + 1) + b) * (nz + 1) + c

    ci, cj, ck = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    ci, cj, ck = ci.ravel(), cj.ravel(), ck.ravel()
    corners = np.stack(
        [nid(ci + a, cj + b, ck + c) for a in (0, 1) for b in (0, 1) for c in (0, 1)], axis=1
    )
    tets = corners[:, _KUHN].reshape(-1, 4).astype(np.int32)
    sets = {}
    for axis, name in enumerate("xyz"):
        sets[f"{name}min"] = np.flatnonzero(grid[:, axis] == 0).astype(np.int32)
        sets[f"{name}max"] = np.flatnonzero(grid[:, axis] == [nx, ny, nz][axis]).astype(np.int32)
    return TetMesh(
        node_x=node_x,
        tet_nodes=tets,
        tet_part=np.zeros(len(tets), np.int32),
        part_names=(part,),
        node_sets=sets,
        meta={"kind": "box", "cells": (nx, ny, nz), "size_m": size.tolist()},
    )


def merge_meshes(*meshes: TetMesh) -> TetMesh:
    """Concatenate meshes without merging nodes; parts with the same name share an id.

    Node sets are kept under their names prefixed by the part name of each mesh's first part
    ('<part>/<set>'), so tests can assemble, e.g., a block above a mattress.
    """
    names: list[str] = []
    xs, ts, ps, sets = [], [], [], {}
    off = 0
    for m in meshes:
        remap = []
        for p in m.part_names:
            if p not in names:
                names.append(p)
            remap.append(names.index(p))
        xs.append(m.node_x)
        ts.append(m.tet_nodes + off)
        ps.append(np.asarray(remap, np.int32)[m.tet_part])
        for s, ids in m.node_sets.items():
            sets[f"{m.part_names[0]}/{s}"] = (np.asarray(ids) + off).astype(np.int32)
        off += m.n_nodes
    return TetMesh(
        node_x=np.concatenate(xs),
        tet_nodes=np.concatenate(ts).astype(np.int32),
        tet_part=np.concatenate(ps),
        part_names=tuple(names),
        node_sets=sets,
    )
