"""Costal cartilage as chains of rigid segments joined by beam joints (`bodies.cartilage = "segments"`).

Why: the cartilage is a tube of stiff tets (E 49 MPa) whose own step is 3-5 µs; at a 100 µs step
mass scaling gives it 33 kg (coarse) to 48 kg (default) of inertia-only mass, which makes the
front of the chest lag and ring (docs/exploration.md), and the step cannot grow further without
more of it. Over a 400 ms breath the cartilage deforms as a beam (it bends and twists
between the rib and the sternum), so a beam representation carries its mechanics without its
waves: each cartilage is cut into segments of about `segment_mm` along its centreline, each
segment is a rigid body (mass and inertia of its tets, plus the soft-tissue mass its nodes carry),
and consecutive bodies (rib, segments, sternum or the cartilage above) are joined by a 6-DOF joint
at the midpoint between their centres with the stiffness of the beam between them:

    axial EA/L, shear 12 EI/L^3 (both transverse axes), torsion GJ/L, bending EI/L,
    A = pi r^2, I = pi r^4 / 4, J = 2 I, G = E / (2 (1 + nu)),

which is exact for an Euler-Bernoulli beam of length L between two rigid ends (a spring at the
midpoint: a relative translation gives 12 EI/L^3 and the end moments 6 EI/L^2; a relative rotation
about the midpoint gives EI/L and no shear). L is the arc length between the two centres: half a
segment at the rib and at the sternum (the bodies' rigid ends), a whole one between segments.

The cartilage tets are removed from the mesh (their mass is in the segments); the soft tissue and
the abdominal wall keep their shared nodes, which now move with the segments. The segments' step
is set by their beams against their mass (7-39 g with the tissue their nodes carry): on the coarse
model the top mode, in the segments of cartilages 8-9, allows about 175 µs with 40 mm segments
(150 µs with the joints' damping) and 51 µs with 20 mm ones.

Data: the generator writes each cartilage's centreline into the mesh meta
(`cartilage_centrelines`: name -> points [m] from the rib tip, the rib body, and what it joins:
'sternum' or the cartilage above). A mesh without it cannot use this option (clear error).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.mesh import JointSpec, MeshError, RigidBodySpec, TetMesh
from .bodies import JointParams, tets_mass_properties

MIN_BEAM_M = 2e-3  # shortest beam between two body centres (a joint's stiffness grows as 1/L^3)


@dataclass(frozen=True)
class SegmentedCartilage:
    """The result: the mesh with segment bodies and beam joints, and each joint's parameters."""

    mesh: TetMesh
    joint_params: dict  # joint name -> JointParams
    n_segments: int
    removed_tet_nodes: np.ndarray  # (k, 4) i32: the cartilage tets (for outputs; rigid now)
    radius_m: float = 7e-3         # [m] the beams' section radius
    beam_joints: tuple = ()        # (n_beams,) joint names, in chain order per cartilage
    beam_length_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (n_beams,) f64 [m] L
    removed_tet_beam: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    # (k,) i64: the beam (index into beam_joints) whose span, between its two bodies' centres
    # along the centreline, holds each removed tet's centroid
    kept_tets: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    # (n_tets of mesh,) i64: each remaining tet's index in the input mesh, so that an error about
    # a tet names it as numbered in the user's file, not after the cartilage tets were removed

    def tet_von_mises(self, joint_names, joint_load: np.ndarray) -> np.ndarray:
        """(k,) [Pa] each removed cartilage tet's stress: the largest von Mises stress of the beam
        that spans it (`beam_section_von_mises`), from the joints' loads (n_joints, 6) in the
        joint frames (kernels/joints.py `joint_load`) listed by name in joint_names."""
        index = {n: i for i, n in enumerate(joint_names)}
        load = np.asarray(joint_load, float)[[index[n] for n in self.beam_joints]]
        vm = beam_section_von_mises(load, self.radius_m, self.beam_length_m)
        return vm[self.removed_tet_beam]

    @property
    def removed_tets(self) -> int:
        return len(self.removed_tet_nodes)


def beam_stiffness(E: float, nu: float, radius_m: float, length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(k_trans (3,) [N/m], k_rot (3,) [N m/rad]) of a circular beam in the joint frame (rows:
    tangent, two normals): (EA/L, 12EI/L^3, 12EI/L^3) and (GJ/L, EI/L, EI/L)."""
    L = max(float(length_m), MIN_BEAM_M)
    A = np.pi * radius_m**2
    I = np.pi * radius_m**4 / 4.0
    G = E / (2.0 * (1.0 + nu))
    return (np.array([E * A / L, 12 * E * I / L**3, 12 * E * I / L**3]),
            np.array([G * 2 * I / L, E * I / L, E * I / L]))


def beam_section_von_mises(load: np.ndarray, radius_m: float, length_m) -> np.ndarray:
    """Largest von Mises stress [Pa] in a circular beam of radius r and length L from its joint's
    load (..., 6) = (N, V1, V2, T, M1, M2) [N, N m] in the joint frame (tangent first), the joint
    at the beam's midpoint (`segment_cartilage`).

    Beam theory: the bending moment grows linearly from the midpoint, so its largest value is at
    an end, |M| + |V| L/2. On the surface at the extreme fibre the normal stress is |N|/A +
    M_end r/I and torsion adds tau = |T| r/J; at the neutral axis the normal stress is |N|/A and
    the shear is |T| r/J + 4|V|/(3A) (the transverse shear of a solid circle). The result is the
    larger of sqrt(sigma^2 + 3 tau^2) at the two points.
    """
    q = np.asarray(load, float)
    N, V = np.abs(q[..., 0]), np.hypot(q[..., 1], q[..., 2])
    T, M = np.abs(q[..., 3]), np.hypot(q[..., 4], q[..., 5])
    A = np.pi * radius_m**2
    I = np.pi * radius_m**4 / 4.0
    J = 2.0 * I
    m_end = M + V * np.asarray(length_m, float) / 2.0
    fibre = np.sqrt((N / A + m_end * radius_m / I) ** 2 + 3.0 * (T * radius_m / J) ** 2)
    axis = np.sqrt((N / A) ** 2 + 3.0 * (T * radius_m / J + 4.0 * V / (3.0 * A)) ** 2)
    return np.maximum(fibre, axis)


def _frame(t: np.ndarray) -> np.ndarray:
    """Right-handed rows (t, n1, n2) with t the unit tangent."""
    t = t / np.linalg.norm(t)
    ref = np.array([0.0, 0.0, 1.0]) if abs(t[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n1 = np.cross(t, ref)
    n1 /= np.linalg.norm(n1)
    return np.stack([t, n1, np.cross(t, n1)])


def _arc(points: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]


def _at(points: np.ndarray, s_all: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit tangent of a polyline at arc length s."""
    s = float(np.clip(s, 0.0, s_all[-1]))
    i = int(np.clip(np.searchsorted(s_all, s) - 1, 0, len(points) - 2))
    u = (s - s_all[i]) / max(s_all[i + 1] - s_all[i], 1e-12)
    d = points[i + 1] - points[i]
    return points[i] + u * d, d / np.linalg.norm(d)


def segment_cartilage(mesh: TetMesh, segment_mm: float, E_pa: float, nu: float, rho_kg_m3: float,
                      radius_mm: float | None = None, damping_ratio: float = 0.1) -> SegmentedCartilage:
    """Replace the 'cartilage' tets of `mesh` by rigid segments and beam joints (module docstring).

    Nodes already in a body (rib tips, the welded costochondral ring, costal notches) stay there.
    Raises MeshError when the mesh lacks the centrelines, a rib body or the sternum.
    """
    if "cartilage" not in mesh.part_names or not len(mesh.tets_of("cartilage")):
        raise MeshError("bodies.cartilage = 'segments': the mesh has no 'cartilage' tets")
    lines = mesh.meta.get("cartilage_centrelines")
    if not lines:
        raise MeshError("bodies.cartilage = 'segments': the mesh meta has no 'cartilage_centrelines' "
                        "(regenerate it with `thorax mesh`, generator version 4 or later)")
    radius = float(radius_mm if radius_mm is not None else mesh.meta.get("cartilage_radius_mm", 7.0)) * 1e-3
    names = sorted(lines)
    for n in names:
        for need in (lines[n]["rib"], "sternum" if lines[n]["joins"] == "sternum" else None):
            if need is not None and need not in mesh.bodies:
                raise MeshError(f"bodies.cartilage = 'segments': cartilage {n!r} needs body {need!r}")
    pts = {n: np.asarray(lines[n]["points_m"], float) for n in names}
    arc = {n: _arc(pts[n]) for n in names}
    nseg = {n: max(1, int(round(arc[n][-1] / (segment_mm * 1e-3)))) for n in names}
    seg_len = {n: arc[n][-1] / nseg[n] for n in names}
    # dense samples of every centreline, for the nearest (cartilage, arc length) of a point
    d_c, d_s, d_x = [], [], []
    for ci, n in enumerate(names):
        s = np.linspace(0.0, arc[n][-1], max(2, int(arc[n][-1] / 0.5e-3)))
        d_c.append(np.full(len(s), ci))
        d_s.append(s)
        d_x.append(np.array([_at(pts[n], arc[n], v)[0] for v in s]))
    tree = cKDTree(np.concatenate(d_x))
    d_c, d_s = np.concatenate(d_c), np.concatenate(d_s)

    def locate(x, with_arc=False):
        _, i = tree.query(x)
        c = d_c[i]
        seg = np.minimum((d_s[i] / np.array([seg_len[names[k]] for k in c])).astype(int),
                         np.array([nseg[names[k]] - 1 for k in c]))
        return (c, seg, d_s[i]) if with_arc else (c, seg)

    ct = mesh.tets_of("cartilage")
    owned = np.full(mesh.n_nodes, False)
    for b in mesh.bodies.values():
        owned[np.asarray(b.body_nodes, np.int64)] = True
    cart_nodes = np.unique(mesh.tet_nodes[ct])
    free = cart_nodes[~owned[cart_nodes]]
    nc, ns = locate(mesh.node_x[free])
    tc, tsg, tarc = locate(mesh.node_x[mesh.tet_nodes[ct]].mean(axis=1), with_arc=True)
    bodies = dict(mesh.bodies)
    joints = list(mesh.joints)
    params: dict[str, JointParams] = {}
    seg_body: dict[tuple[int, int], str] = {}
    for ci, n in enumerate(names):
        # a segment is kept when it has free nodes and tets of its own; the nodes and tets of the
        # others join the nearest kept segment of the same cartilage (so every tet's mass counts)
        mine_n, mine_t = nc == ci, tc == ci
        kept = [i for i in range(nseg[n]) if np.any(ns[mine_n] == i) and np.any(tsg[mine_t] == i)]
        if not kept:
            raise MeshError(f"bodies.cartilage = 'segments': cartilage {n!r} has no segment with both free "
                            f"nodes and tets (segment_mm {segment_mm} is too short for this mesh)")
        lut = np.array([min(kept, key=lambda k: abs(k - i)) for i in range(nseg[n])])
        node_seg, tet_seg = lut[ns[mine_n]], lut[tsg[mine_t]]
        for i in kept:
            nodes = free[mine_n][node_seg == i]
            tets = ct[mine_t][tet_seg == i]
            m, com, inertia = tets_mass_properties(mesh.node_x, mesh.tet_nodes[tets], rho_kg_m3)
            name = f"{n}_s{i}"
            bodies[name] = RigidBodySpec(name, nodes.astype(np.int32), m, com, inertia)
            seg_body[(ci, i)] = name
    owner = {}
    for b in bodies.values():
        for i in np.asarray(b.body_nodes):
            owner[int(i)] = b.name
    # the chains: rib -> segments -> sternum or the body holding the join on the cartilage above
    beam_joints, beam_len = [], []
    tet_beam = np.zeros(len(ct), np.int64)
    for ci, n in enumerate(names):
        kept = sorted(i for (c, i) in seg_body if c == ci)
        centre = [0.0] + [(i + 0.5) * seg_len[n] for i in kept] + [arc[n][-1]]
        chain = [lines[n]["rib"]] + [seg_body[(ci, i)] for i in kept]
        if lines[n]["joins"] == "sternum":  # the sternal body holding the costal notch (manubrium or body)
            ids = np.concatenate([np.asarray(mesh.bodies[b].body_nodes, np.int64)
                                  for b in ("manubrium", "sternum") if b in mesh.bodies])
            chain.append(owner[int(ids[np.argmin(np.linalg.norm(mesh.node_x[ids] - pts[n][-1], axis=1))])])
        else:  # the body that holds the node of the cartilage above nearest this one's end
            above = lines[n]["joins"]
            cand = np.array([i for i in cart_nodes if int(i) in owner
                             and (owner[int(i)] == lines[above]["rib"] or owner[int(i)].startswith(above + "_s"))])
            if not len(cand):
                raise MeshError(f"bodies.cartilage = 'segments': no body of {above!r} near the end of {n!r}")
            end = pts[n][-1]
            chain.append(owner[int(cand[np.argmin(np.linalg.norm(mesh.node_x[cand] - end, axis=1))])])
        first = len(beam_joints)
        for a, b, s0, s1 in zip(chain[:-1], chain[1:], centre[:-1], centre[1:]):
            p, t = _at(pts[n], arc[n], 0.5 * (s0 + s1))
            kt, kr = beam_stiffness(E_pa, nu, radius, s1 - s0)
            jn = f"cc_{n}_{a}_{b}"
            joints.append(JointSpec(jn, a, b, p, _frame(t), "cartilage"))
            params[jn] = JointParams(k_trans_N_mm=tuple(kt * 1e-3), k_rot_Nm_rad=tuple(kr), damping_ratio=damping_ratio)
            beam_joints.append(jn)
            beam_len.append(max(s1 - s0, MIN_BEAM_M))
        # each tet of this cartilage lies in the span [centre_k, centre_k+1] of beam k
        mine_t = tc == ci
        k = np.clip(np.searchsorted(np.asarray(centre), tarc[mine_t], side="right") - 1, 0, len(centre) - 2)
        tet_beam[mine_t] = first + k
    keep = np.ones(mesh.n_tets, bool)
    keep[ct] = False
    out = replace(mesh, tet_nodes=mesh.tet_nodes[keep], tet_part=mesh.tet_part[keep], bodies=bodies,
                  joints=tuple(joints))
    return SegmentedCartilage(out, params, len(seg_body), mesh.tet_nodes[ct].astype(np.int32), radius,
                              tuple(beam_joints), np.asarray(beam_len), tet_beam, np.flatnonzero(keep))
