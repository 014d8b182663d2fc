"""A small synthetic thorax-like TetMesh for the io and render tests (no anatomy, no gmsh).

Other test modules load `synthetic_thorax` from this file by path (tests/ has no packages).
It fills every field of TetMesh: parts (soft tissue, lung, viscera, abdominal wall, mattress),
node sets, rib/sternum/vertebra rigid bodies on nodes outside the tets, costovertebral and
intervertebral joints, four intercostal spring sets with spaces and sides, landmarks and meta
with a numpy array and a tuple.
"""
from __future__ import annotations

import numpy as np

from taichi_thorax.geometry.box import box_mesh, merge_meshes
from taichi_thorax.geometry.mesh import JointSpec, RigidBodySpec, TetMesh, orient_tets, tet_signed_volumes

HALF_DEPTH, HALF_WIDTH, HEIGHT = 0.10, 0.16, 0.50
CX = HALF_DEPTH  # the trunk's back touches X = 0, the mattress top


def _trunk(nx=5, ny=7, nz=9):
    b = box_mesh(nx, ny, nz, size=(2.0, 2.0, 1.0), origin=(-1.0, -1.0, 0.0), part="soft_tissue")
    u, w, z = b.node_x.T
    xd = u * np.sqrt(1 - w**2 / 2)  # square -> disc
    yd = w * np.sqrt(1 - u**2 / 2)
    x = np.stack([CX + HALF_DEPTH * xd, HALF_WIDTH * yd, HEIGHT * z], axis=1)
    t = orient_tets(x, b.tet_nodes)
    c = np.stack([xd, yd, z], 1)[t].mean(axis=1)
    r = np.hypot(c[:, 0], c[:, 1])
    names = ("soft_tissue", "lung", "viscera", "abdominal_wall")
    part = np.zeros(len(t), np.int32)
    part[(r < 0.62) & (c[:, 2] > 0.5)] = 1
    part[(r < 0.62) & (c[:, 2] <= 0.5)] = 2
    part[(r >= 0.62) & (c[:, 0] > 0.35) & (c[:, 2] < 0.45)] = 3
    skin = np.flatnonzero(np.isclose(np.hypot(xd, yd), 1.0, atol=1e-9) | (np.abs(np.abs(u) - 1) < 1e-9)
                          | (np.abs(np.abs(w) - 1) < 1e-9)).astype(np.int32)
    return TetMesh(node_x=x, tet_nodes=t, tet_part=part, part_names=names, node_sets={"skin": skin})


def synthetic_thorax(n_rib_pts: int = 14) -> TetMesh:
    trunk = _trunk()
    mat = box_mesh(6, 6, 8, size=(0.06, 0.5, 0.7), origin=(-0.06, -0.25, -0.1), part="mattress")
    m = merge_meshes(trunk, mat)
    x = [m.node_x]
    n0 = m.n_nodes
    extra: list[np.ndarray] = []

    def add(p) -> np.ndarray:
        nonlocal n0
        p = np.atleast_2d(np.asarray(p, float))
        ids = np.arange(n0, n0 + len(p), dtype=np.int32)
        x.append(p)
        n0 += len(p)
        extra.append(ids)
        return ids

    bodies, joints, node_sets = {}, [], {"skin": m.node_sets["soft_tissue/skin"],
                                         "mattress_top": m.node_sets["mattress/xmax"]}
    a, b = 0.85 * HALF_DEPTH, 0.85 * HALF_WIDTH

    def body(name, ids, mass=0.1):
        p = np.concatenate(x)[ids]
        bodies[name] = RigidBodySpec(name, ids, mass, p.mean(0), np.diag([1e-4, 2e-4, 3e-4]))
        node_sets[name] = ids

    ribs = {}
    for k in range(1, 13):
        zk = 0.46 - 0.032 * (k - 1)
        for side, s in (("left", 1), ("right", -1)):
            th = np.linspace(0.95 * np.pi, 0.28 * np.pi, n_rib_pts)  # back to front
            rx = CX + a * np.cos(th)
            ry = s * b * np.sin(th) * (1 + 0.02 * k)
            rz = zk - 0.05 * (1 - np.cos(np.pi - th)) / 2
            ids = add(np.stack([rx, ry, rz], 1))
            body(f"rib_{k}_{side}", ids)
            ribs[(k, side)] = ids
            if k <= 10:
                th2 = np.linspace(0.26 * np.pi, 0.05 * np.pi, 5)
                cz = rz[-1] - 0.01 * np.arange(1, 6) * (1 if k > 6 else 0.3)
                c = add(np.stack([CX + a * np.cos(th2), s * b * np.sin(th2), cz], 1))
                node_sets[f"cartilage_{k}_{side}"] = c
    stern = add(np.stack([np.full(12, CX + a), np.zeros(12), np.linspace(0.47, 0.22, 12)], 1))
    body("sternum", stern, 0.2)
    verts = [f"T{i}" for i in range(1, 13)] + [f"L{i}" for i in range(1, 6)]
    for i, v in enumerate(verts):
        zc = 0.49 - 0.028 * i
        ids = add([[CX - a - 0.01, 0.0, zc + dz] for dz in (-0.008, 0.0, 0.008)])
        body(v, ids, 0.05)
    X = np.concatenate(x)
    for (k, side), ids in ribs.items():
        joints.append(JointSpec(f"cv_rib_{k}_{side}", f"rib_{k}_{side}", f"T{k}", X[ids[0]].copy(),
                                np.eye(3), "costovertebral"))
    for v1, v2 in zip(verts[:-1], verts[1:]):
        joints.append(JointSpec(f"iv_{v1}_{v2}", v1, v2, X[bodies[v1].body_nodes[0]].copy(), np.eye(3),
                                "intervertebral"))
    sets = ("eic_lateral", "eic_dorsal", "iic_parasternal", "iic_lateral")
    sn, ss, sp, sd = [], [], [], []
    for k in range(1, 10):
        for side, s in (("left", 1), ("right", -1)):
            up, lo = ribs[(k, side)], ribs[(k + 1, side)]
            for i in range(n_rib_pts - 1):
                if i < 4:
                    sn.append((up[i], lo[i + 1])); ss.append(1)  # dorsal, antero-inferior
                else:
                    sn.append((up[i], lo[i + 1])); ss.append(0)  # lateral
                if i >= 3:
                    sn.append((up[i + 1], lo[i])); ss.append(3)  # internal, postero-inferior
                sp += [k] * (2 if i >= 3 else 1)
                sd += [s] * (2 if i >= 3 else 1)
            cu, cl = node_sets[f"cartilage_{k}_{side}"], node_sets[f"cartilage_{k + 1}_{side}"]
            for i in range(4):
                sn.append((cu[i], cl[i])); ss.append(2); sp.append(k); sd.append(s)
    lm = {}
    skin = node_sets["skin"]
    for i, (p) in enumerate([(CX + HALF_DEPTH, 0, 0.35), (CX + HALF_DEPTH, 0, 0.24),
                             (CX + HALF_DEPTH, 0, 0.17), (CX + HALF_DEPTH, 0, 0.10)]):
        for j, q in enumerate([p, (CX, HALF_WIDTH, p[2])]):
            d = ((X[skin] - np.asarray(q)) ** 2).sum(1)
            lm[f"marker_{i + 1 + 4 * j}"] = int(skin[np.argmin(d)])
    lm.update(manubrium=int(stern[0]), mid_sternum=int(stern[6]), xiphoid=int(stern[-1]))
    for k in range(1, 11):
        for side in ("left", "right"):
            ids = ribs[(k, side)]
            lm[f"rib_{k}_lateral_{side}"] = int(ids[np.argmax(np.abs(X[ids, 1]))])
    for side in ("left", "right"):  # the costal margin's lowest point (studies.compartments): rib 10's front end
        lm[f"rib_10_tip_{side}"] = int(ribs[(10, side)][-1])
    mesh = TetMesh(
        node_x=X, tet_nodes=m.tet_nodes, tet_part=m.tet_part, part_names=m.part_names,
        node_sets=node_sets, spring_nodes=np.array(sn, np.int32), spring_set=np.array(ss, np.int32),
        spring_set_names=sets, spring_space=np.array(sp, np.int32), spring_side=np.array(sd, np.int32),
        bodies=bodies, joints=tuple(joints), landmarks=lm,
        meta={"resolution": "synthetic", "flare": True, "version": 1, "cells": (5, 7, 9),
              "rib_z_m": np.linspace(0.46, 0.1, 12), "nested": {"a": [1, 2.5, None], "b": "x"}},
    )
    return mesh.validate()


def test_synthetic_thorax_is_valid():
    m = synthetic_thorax()
    assert (tet_signed_volumes(m.node_x, m.tet_nodes) > 0).all()
    assert set(m.spring_set_names) == {"eic_lateral", "eic_dorsal", "iic_parasternal", "iic_lateral"}
    assert len(m.bodies) == 24 + 1 + 17
    for name in m.spring_set_names:
        assert len(m.springs_of(name)) > 0
