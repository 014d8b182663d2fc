"""Rigid bones and 6-DOF joints: validated config, mass properties and the frozen arrays.

Bones (vertebrae, ribs, sternum) are rigid bodies by default (STUDY.md §2: elastic bone needs a
~1 µs step). `BodiesConfig.bones = 'elastic'` keeps them as tets instead; `elastic_bone_report`
gives the time-step and mass-scaling consequences.

Mass rule (decided here, tested in tests/bodies): a `RigidBodySpec` carries the WHOLE mass and
inertia of its body. With `node_mass = 'ignore'` (default) the tet-lumped mass that build_model
puts on the body's nodes is not added: when the bone is resolved by tets, compute the spec from
the same tets (`body_from_tets`) and the mass is counted once. With `node_mass = 'add'` the
nodes' lumped masses are added to the body as point masses (mass, centre of mass and inertia):
use it when the spec carries only the bone (an embedded curve, cross-section x density) and the
nodes also carry soft-tissue tets. With mass scaling, the nodes' inertial masses (physical +
added, `node_mass_inertial`) go into the body's mass and inertia while its weight uses only their
physical masses: every body node then has an effective mass at least its lumped mass (the body's
kinetic energy is at least that of the node's own point mass), so the element step of a
mass-scaled tet on a bone node is not undercut by the bone's mobility. In both modes gravity is
counted once: the solver's gather puts m_phys g on every node, and the body system removes those
nodal weights before adding the body's weight W g at its centre of gravity (`body_weight`,
`body_weight_r0`; W = body_mass and the centre of gravity is the COM unless mass scaling added
inertia).

Joints (JointSpec): a 6-DOF spring-damper between body_a and body_b (or the ground when
body_b is None) in a local joint frame whose rows `joint_axes` are attached to body a (and, at
rest, coincide with the frame attached to b). Generalised displacements:
    d = A^T (P_b - P_a)            (3, m)   P the attachment points, A = R_a E^T the frame of a
    θ = log(A^T B)                 (3, rad) rotation vector of b's frame relative to a's
Each of the six DOFs has its own stiffness, separately for q >= 0 and q < 0 (k_pos, k_neg, e.g.
intervertebral tension and compression), an optional stiffening table (tangent stiffness
multiplier s_j from |q| >= q_j on; piecewise-constant tangent, so the force is continuous and
piecewise linear and the energy exact), and a damper c per DOF (absolute, or from a damping
ratio zeta with the effective mass of the DOF at rest: c = 2 zeta sqrt(k m_eff)).

Axis conventions of the default parameters:
- costovertebral (body_a = the rib, body_b = the vertebra or None for ground), in the frame the
  generator writes (geometry.landmarks.costovertebral_joints): row 0 along the rib neck (head ->
  tubercle; roughly transverse, Y-like), row 1 = row 2 x row 0 in the rib's plane (roughly
  sagittal, X-like), row 2 the normal of the rib's own plane (Z-like, "longitudinal").
  STUDY.md §2: translational 20 / 18 / 26 N/mm (longitudinal, sagittal, transverse), so
  26 / 18 / 20 N/mm on rows 0 / 1 / 2. Rotational: 0.9 N m/rad about the neck axis (row 0; the
  13.2° median range of motion under ±0.1 N m). The neck is the axis the rib turns about: the
  costovertebral and costotransverse joints together act as a hinge along the rib neck, and pump
  and bucket handle are the sagittal and coronal projections of that one rotation (De Troyer,
  Kirkwood & Wilson, Physiol Rev 2005). The costotransverse joint and its ligaments resist the
  other rotations: 9 N m/rad about the in-plane axis (row 1, 10x) and 30 N m/rad about the
  rib-plane normal (row 2, "much larger", STUDY.md §2).
  Why the rows matter: with the stiff value on the neck axis the rib cannot turn about its neck
  and folds instead. With the in-plane axis as soft as the neck (0.9 / 0.9 / 9), the upper ribs
  of the musculoskeletal-only cage turn about their head-to-tip chord (bucket handle) while the
  sternum lags: at activation 0.11 of the three inspiratory sets, rib 5's lateral point rises
  23 mm and the mid-sternum 5 mm. With 9 N m/rad in plane they rise 18 and 6 mm, the xiphoid
  moves forward 2.3 instead of 0.4 mm, and on the full coarse model the front markers 1-2 move
  outward more (docs/model.md).
- manubriosternal (body_a the manubrium, body_b the sternum's body): row 0 the hinge axis
  (left-right), row 1 along the sternum, row 2 the plate's normal; `manubriosternal_default`
  gives the estimate and its reasoning.
- intervertebral: the parameters are given along the spine, not by row: DOF 0 axial (positive =
  the two vertebrae moving apart, tension), DOFs 1, 2 the two shears, and the rotations in the
  same order (torsion about the axis, then the two bendings). build_bodies maps them onto the
  frame (`intervertebral_axial_row`): the axial DOF goes to the row most aligned with the line
  from body a's centre to body b's (refused, naming the joint, when that row is more than
  IV_AXIS_MAX_DEG off it), with k_pos and k_neg swapped when that row points from b to a; the
  shears and bendings go to the two other rows in their order. The generator
  (geometry.landmarks.intervertebral_joints) writes body_a = the upper vertebra, row 0 anterior,
  row 1 left and row 2 cranial, so on the generated meshes the axial law is on row 2 with
  tension for d2 < 0 (k_neg) and the shears on rows 0 (antero-posterior) and 1 (left-right).
  Panjabi 1976 (STUDY.md §2): axial 758 N/mm in tension and 1250 N/mm in compression, shear
  100 N/mm (85-110), rotation 150 N m/rad (127-174). Tested in
  tests/bodies/test_intervertebral_frame.py.
"""
from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from ..config import Config
from ..errors import ThoraxError
from ..geometry.mass_properties import tets_mass_properties
from ..geometry.mesh import JointSpec, RigidBodySpec, TetMesh

MAX_KNOTS = 8  # knots per stiffening table
GROUND = -1
IV_AXIS_MAX_DEG = 45.0  # [deg] largest angle between an intervertebral axial row and the spine


class BodyError(ThoraxError, ValueError):
    """Bodies or joints cannot be built; the message names the body, joint or key."""


# ----------------------------------------------------------------------------- config
class JointParams(Config):
    """Stiffness and damping of a 6-DOF joint in its local frame (axis order: rows of joint_axes;
    for intervertebral joints axial first, then the shears, mapped onto the rows by build_bodies:
    module docstring)."""

    k_trans_N_mm: tuple[float, float, float] = Field(description="[N/mm] translational stiffness, q >= 0")
    k_trans_neg_N_mm: tuple[float, float, float] | None = Field(
        default=None, description="[N/mm] translational stiffness for q < 0 (default: same)")
    k_rot_Nm_rad: tuple[float, float, float] = Field(description="[N m/rad] rotational stiffness, q >= 0")
    k_rot_neg_Nm_rad: tuple[float, float, float] | None = Field(
        default=None, description="[N m/rad] rotational stiffness for q < 0 (default: same)")
    damping_ratio: float = Field(default=0.1, ge=0.0, le=10.0,
                                 description="[-] per-DOF damping ratio (used where c is not given)")
    c_trans_N_s_m: tuple[float, float, float] | None = Field(default=None, description="[N s/m] absolute")
    c_rot_Nm_s_rad: tuple[float, float, float] | None = Field(default=None, description="[N m s/rad] absolute")
    stiffening_trans_mm: tuple[tuple[float, float], ...] = Field(
        default=(), description="(|d| [mm], multiplier) knots: tangent stiffness x multiplier from |d| on")
    stiffening_rot_deg: tuple[tuple[float, float], ...] = Field(
        default=(), description="(|θ| [deg], multiplier) knots: tangent stiffness x multiplier from |θ| on")

    @model_validator(mode="after")
    def _check(self):
        for name in ("k_trans_N_mm", "k_trans_neg_N_mm", "k_rot_Nm_rad", "k_rot_neg_Nm_rad",
                     "c_trans_N_s_m", "c_rot_Nm_s_rad"):
            v = getattr(self, name)
            if v is not None and any((not np.isfinite(x)) or x < 0 for x in v):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        for name in ("stiffening_trans_mm", "stiffening_rot_deg"):
            tab = getattr(self, name)
            if len(tab) > MAX_KNOTS - 1:
                raise ValueError(f"{name} has more than {MAX_KNOTS - 1} knots")
            q = [t[0] for t in tab]
            if any(x <= 0 for x in q) or any(b <= a for a, b in zip(q, q[1:])):
                raise ValueError(f"{name}: knots must be > 0 and strictly increasing, got {q}")
            if any(t[1] <= 0 for t in tab):
                raise ValueError(f"{name}: multipliers must be > 0")
        return self

    def k6(self) -> tuple[np.ndarray, np.ndarray]:
        """(k_pos, k_neg) (6,) in SI: N/m for DOFs 0-2, N m/rad for 3-5."""
        kp = np.r_[np.array(self.k_trans_N_mm) * 1e3, self.k_rot_Nm_rad]
        kn = np.r_[np.array(self.k_trans_neg_N_mm or self.k_trans_N_mm) * 1e3,
                   self.k_rot_neg_Nm_rad or self.k_rot_Nm_rad]
        return kp.astype(float), kn.astype(float)


def costovertebral_default() -> JointParams:
    # rows: neck (the hinge axis), in-plane (sagittal-like), rib-plane normal (module docstring)
    return JointParams(k_trans_N_mm=(26.0, 18.0, 20.0), k_rot_Nm_rad=(0.9, 9.0, 30.0), damping_ratio=0.2)


def intervertebral_default() -> JointParams:
    # along the spine (module docstring): axial (tension for q >= 0), shear, shear
    return JointParams(k_trans_N_mm=(758.0, 100.0, 100.0), k_trans_neg_N_mm=(1250.0, 100.0, 100.0),
                       k_rot_Nm_rad=(150.0, 150.0, 150.0), damping_ratio=0.2)


def manubriosternal_default() -> JointParams:
    # rows (geometry.landmarks.manubriosternal_joint): the hinge axis (left-right), along the
    # sternum, the plate's normal. No measured stiffness exists (PHYSIOLOGY.md): the Panjabi disc
    # (150 N m/rad over a 40 mm disc 10 mm high) scaled by the section's I/h for a 25 x 10 mm
    # fibrocartilage pad about 3 mm thick gives about 8 N m/rad about the hinge and about 50 about
    # the two other axes; compression of the pad (E about 10 MPa) about 800 N/mm, taken as 500 in
    # every direction. docs/model.md gives the runs that test the sensitivity.
    return JointParams(k_trans_N_mm=(500.0, 500.0, 500.0), k_rot_Nm_rad=(8.0, 50.0, 50.0), damping_ratio=0.2)


def other_default() -> JointParams:
    return JointParams(k_trans_N_mm=(100.0, 100.0, 100.0), k_rot_Nm_rad=(10.0, 10.0, 10.0))


class BodiesConfig(Config):
    """Rigid bones and joints.

    bones: 'rigid' (default) or 'elastic' (no body system; bone tets with mass scaling, see
      `elastic_bone_report`).
    clamped: body-name patterns (fnmatch, e.g. 'T*', 'L*') held fixed in all six DOFs (the
      musculoskeletal-only study clamps the spine).
    node_mass: 'ignore' | 'add', the mass rule of the module docstring.
    costochondral_weld_mm: the free cartilage nodes of the first weld_mm of the tube beyond a rib's
      tip join the rib's body (model.junctions: the bonded costochondral junction; 0 leaves the
      2-node hinge of the mesh).
    overrides: joint-name patterns -> JointParams (the first matching pattern wins).
    intervertebral (and an override matching an intervertebral joint): given along the spine,
      axial first with q >= 0 = tension; build_bodies finds the row (module docstring).
    cartilage: 'tets' (an elastic tube, mass-scaled to the study's step), 'segments' (rigid
      segments of cartilage_segment_mm joined by the joints of an elastic beam, model.cartilage;
      their stiffness comes from materials.cartilage and the tube radius) or 'auto' (segments when
      the mesh meta has the centrelines, as generated meshes do, else tets).
    """

    bones: Literal["rigid", "elastic"] = "rigid"
    clamped: tuple[str, ...] = ()
    node_mass: Literal["ignore", "add"] = "ignore"
    costochondral_weld_mm: float = Field(default=6.0, ge=0.0, le=30.0,
                                         description="[mm] bonded length of cartilage at each costochondral junction")
    cartilage: Literal["auto", "tets", "segments"] = Field(
        default="auto", description="costal cartilage as elastic tets, or rigid segments with beam joints "
                                    "(model.cartilage: no inertia-only mass); auto: segments when the mesh "
                                    "carries the cartilage centrelines")
    cartilage_segment_mm: float = Field(default=40.0, ge=4.0, le=200.0,
                                        description="[mm] segment length along the cartilage (segments)")
    costovertebral: JointParams = Field(default_factory=costovertebral_default)
    intervertebral: JointParams = Field(default_factory=intervertebral_default)
    manubriosternal: JointParams = Field(default_factory=manubriosternal_default)
    other: JointParams = Field(default_factory=other_default)
    overrides: dict[str, JointParams] = Field(default_factory=dict)

    def params_for(self, joint: JointSpec) -> JointParams:
        for pat, p in self.overrides.items():
            if fnmatch.fnmatchcase(joint.name, pat):
                return p
        if joint.kind == "costovertebral":
            return self.costovertebral
        if joint.kind == "intervertebral":
            return self.intervertebral
        if joint.kind == "manubriosternal":
            return self.manubriosternal
        return self.other


# ----------------------------------------------------------------------------- mass properties
def body_from_tets(name: str, mesh: TetMesh, parts, rho, nodes=None) -> RigidBodySpec:
    """A RigidBodySpec whose mass, COM and inertia are those of the tets of `parts`.

    rho [kg/m^3] (e.g. 2000 for bone, STUDY.md §2); nodes default to the nodes of those tets.
    """
    parts = [parts] if isinstance(parts, str) else list(parts)
    tid = np.concatenate([mesh.tets_of(p) for p in parts])
    if tid.size == 0:
        raise BodyError(f"body {name!r}: parts {parts} have no tets")
    M, com, inertia = tets_mass_properties(mesh.node_x, mesh.tet_nodes[tid], rho)
    ids = np.unique(mesh.tet_nodes[tid]) if nodes is None else np.asarray(nodes)
    return RigidBodySpec(name=name, body_nodes=ids.astype(np.int32), body_mass=M, body_com=com, body_inertia=inertia)


def point_mass_properties(x: np.ndarray, m: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, COM and inertia (about the COM) of point masses."""
    x, m = np.asarray(x, float).reshape(-1, 3), np.asarray(m, float).reshape(-1)
    M = m.sum()
    if not M > 0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    com = (m[:, None] * x).sum(0) / M
    r = x - com
    S = np.einsum("n,ni,nj->ij", m, r, r)
    return float(M), com, np.trace(S) * np.eye(3) - S


def combine_mass_properties(parts) -> tuple[float, np.ndarray, np.ndarray]:
    """Combine (mass, com, inertia about own com) tuples by the parallel-axis theorem."""
    parts = [p for p in parts if p[0] > 0]
    M = sum(p[0] for p in parts)
    com = sum(p[0] * np.asarray(p[1]) for p in parts) / M
    inertia = np.zeros((3, 3))
    for m, c, I in parts:
        r = np.asarray(c) - com
        inertia += I + m * (r @ r * np.eye(3) - np.outer(r, r))
    return float(M), com, inertia


# ----------------------------------------------------------------------------- stiffening tables
def stiffening_table(knots) -> np.ndarray:
    """(MAX_KNOTS, 4) rows (q_j, s_j, G_j, H_j) from [(q_j, s_j)] (q in SI), with q_0 = 0, s_0 = 1.

    The tangent stiffness multiplier is s_j on [q_j, q_j+1); G(q) = ∫_0^q s, H(q) = ∫_0^q G.
    Rows past the last knot repeat q = inf.
    """
    rows = [(0.0, 1.0)] + [(float(q), float(s)) for q, s in knots]
    out = np.zeros((MAX_KNOTS, 4))
    out[:, 0] = np.inf
    G = H = 0.0
    for j, (q, s) in enumerate(rows):
        if j:
            dq = q - rows[j - 1][0]
            s_prev = rows[j - 1][1]
            H += G * dq + 0.5 * s_prev * dq * dq
            G += s_prev * dq
        out[j] = (q, s, G, H)
    return out


def joint_dof_force(q, k_pos: float, k_neg: float, table: np.ndarray | None = None):
    """numpy twin of the kernel's DOF law: (generalised force dU/dq, energy U) at q.

    F = sign(q) k G(|q|), U = k H(|q|) with k = k_pos for q >= 0 and k_neg below.
    """
    q = np.asarray(q, float)
    x = np.abs(q)
    if table is None:
        G, H = x, 0.5 * x * x
    else:
        j = np.clip(np.searchsorted(table[:, 0], x, side="right") - 1, 0, MAX_KNOTS - 1)
        q0, s, G0, H0 = table[j, 0], table[j, 1], table[j, 2], table[j, 3]
        dx = x - q0
        G, H = G0 + s * dx, H0 + G0 * dx + 0.5 * s * dx * dx
    k = np.where(q >= 0, k_pos, k_neg)
    return np.sign(q) * k * G, k * H


def table_max_multiplier(table: np.ndarray | None) -> float:
    return 1.0 if table is None else float(table[np.isfinite(table[:, 0]), 1].max())


# ----------------------------------------------------------------------------- intervertebral axis
def intervertebral_axial_row(name: str, axes: np.ndarray, centre_a: np.ndarray, centre_b: np.ndarray,
                             body_a: str = "a", body_b: str = "b") -> tuple[int, float]:
    """(row, sign) of an intervertebral joint: the row of `axes` (rows = the frame) most aligned
    with the line from body a's centre to body b's, and sign = +1 when that row points from a to b
    (d_row > 0 is then the two bodies moving apart), -1 when it points from b to a.

    Raises BodyError naming the joint when the centres coincide or the nearest row is more than
    IV_AXIS_MAX_DEG off the line.
    """
    u = np.asarray(centre_b, float) - np.asarray(centre_a, float)
    n = float(np.linalg.norm(u))
    if not n > 1e-9:
        raise BodyError(f"joint {name!r}: the centres of {body_a!r} and {body_b!r} coincide, so the "
                        f"intervertebral axial direction is undefined")
    c = np.asarray(axes, float) @ (u / n)
    row = int(np.argmax(np.abs(c)))
    angle = float(np.degrees(np.arccos(min(abs(c[row]), 1.0))))
    if angle > IV_AXIS_MAX_DEG:
        raise BodyError(f"joint {name!r}: no row of joint_axes lies within {IV_AXIS_MAX_DEG:g}° of the line "
                        f"between the centres of {body_a!r} and {body_b!r} (the nearest, row {row}, is "
                        f"{angle:.1f}° off it), so the intervertebral axial stiffness has no row")
    return row, (1.0 if c[row] > 0 else -1.0)


def place_intervertebral(v_pos: np.ndarray, v_neg: np.ndarray, row: int, sign: float
                         ) -> tuple[np.ndarray, np.ndarray]:
    """(6,) values along the spine (axial, shear, shear, torsion, bending, bending; `pos` for the
    axial DOF apart) -> the joint's rows (q_row >= 0, q_row < 0), for intervertebral_axial_row's
    (row, sign)."""
    rows = [row] + [r for r in range(3) if r != row]
    out_p, out_n = np.empty(6), np.empty(6)
    for off in (0, 3):
        for i, r in enumerate(rows):
            p, q = v_pos[off + i], v_neg[off + i]
            if i == 0 and sign < 0:
                p, q = q, p
            out_p[off + r], out_n[off + r] = p, q
    return out_p, out_n


# ----------------------------------------------------------------------------- frozen arrays
def _skew(r):
    return np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]], float)


@dataclass(frozen=True)
class BodyModel:
    """Immutable arrays of rigid bodies and joints (numpy, f64 unless noted). Shapes and units:

    body_mass:      (n_bodies,) [kg] inertial       body_com0: (n_bodies, 3) [m] (of the inertial mass)
    body_inertia0:  (n_bodies, 3, 3) [kg m^2] about the COM, world frame at rest (R = I)
    body_clamped:   (n_bodies,) i32 1: held fixed
    body_node_ptr:  (n_bodies + 1,) i32 CSR offsets;  body_node_idx: (k,) i32 mesh node ids
    body_node_r0:   (k, 3) [m] node offsets from the COM at rest (body frame)
    joint_body:     (n_joints, 2) i32 (a, b); -1 is the ground
    joint_origin:   (n_joints, 3) [m];  joint_axes: (n_joints, 3, 3) rows = local axes at rest
    joint_k_pos, joint_k_neg: (n_joints, 6) [N/m x3, N m/rad x3];  joint_c: (n_joints, 6) [N s/m, N m s/rad]
    joint_table:    (n_joints, 6) i32 stiffening table id (-1: linear)
    tables:         (n_tables, MAX_KNOTS, 4) rows (q, s, G, H) (see stiffening_table)
    body_weight:    (n_bodies,) [kg] gravitational mass (None: body_mass)
    body_weight_r0: (n_bodies, 3) [m] centre of gravity minus COM at rest, body frame (None: 0)
    """

    body_names: tuple[str, ...]
    body_mass: np.ndarray
    body_com0: np.ndarray
    body_inertia0: np.ndarray
    body_clamped: np.ndarray
    body_node_ptr: np.ndarray
    body_node_idx: np.ndarray
    body_node_r0: np.ndarray
    joint_names: tuple[str, ...]
    joint_kind: tuple[str, ...]
    joint_body: np.ndarray
    joint_origin: np.ndarray
    joint_axes: np.ndarray
    joint_k_pos: np.ndarray
    joint_k_neg: np.ndarray
    joint_c: np.ndarray
    joint_table: np.ndarray
    tables: np.ndarray
    meta: dict = field(default_factory=dict)
    body_weight: np.ndarray | None = None
    body_weight_r0: np.ndarray | None = None

    def weight(self) -> np.ndarray:
        """(n_bodies,) [kg] gravitational mass of each body."""
        return self.body_mass if self.body_weight is None else self.body_weight

    def weight_offset(self) -> np.ndarray:
        """(n_bodies, 3) [m] centre of gravity minus COM at rest (body frame)."""
        return np.zeros((self.n_bodies, 3)) if self.body_weight_r0 is None else self.body_weight_r0

    @property
    def n_bodies(self) -> int:
        return len(self.body_names)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def body_id(self, name: str) -> int:
        try:
            return self.body_names.index(name)
        except ValueError:
            raise BodyError(f"no body {name!r}; bodies are {list(self.body_names)}") from None

    def rigid_nodes(self) -> np.ndarray:
        """All body nodes (pass as build_model(rigid_nodes=...))."""
        return np.unique(self.body_node_idx)

    # ---- mechanics at rest (stable step, effective masses)
    def mobility(self, b: int, r: np.ndarray) -> np.ndarray:
        """(3, 3) [1/kg] point mobility W = I/m - [r]x I^-1 [r]x of body b at offset r (0 if clamped)."""
        if b < 0 or self.body_clamped[b]:
            return np.zeros((3, 3))
        S = _skew(r)
        return np.eye(3) / self.body_mass[b] - S @ np.linalg.inv(self.body_inertia0[b]) @ S

    def inv_inertia(self, b: int) -> np.ndarray:
        if b < 0 or self.body_clamped[b]:
            return np.zeros((3, 3))
        return np.linalg.inv(self.body_inertia0[b])

    def node_inverse_mass(self) -> dict[int, float]:
        """{node id: largest eigenvalue of its point mobility [1/kg]} for body nodes."""
        out = {}
        for b in range(self.n_bodies):
            for k in range(self.body_node_ptr[b], self.body_node_ptr[b + 1]):
                W = self.mobility(b, self.body_node_r0[k])
                out[int(self.body_node_idx[k])] = float(np.linalg.eigvalsh(W)[-1])
        return out

    def stable_dt(self) -> float:
        """2/ω (√(1+ζ²) − ζ) of the top mode of the joints linearised at rest, with each DOF's
        largest tangent stiffness (before the solver's safety factor) [s]."""
        free = [b for b in range(self.n_bodies) if not self.body_clamped[b]]
        if not free or self.n_joints == 0:
            return float("inf")
        K, C = self.linear_stiffness(free)
        n = 6 * len(free)
        Minv_half = np.zeros((n, n))
        for i6, b in enumerate(free):
            i = 6 * i6
            Minv_half[i:i + 3, i:i + 3] = np.eye(3) / np.sqrt(self.body_mass[b])
            w, V = np.linalg.eigh(self.body_inertia0[b])
            Minv_half[i + 3:i + 6, i + 3:i + 6] = V @ np.diag(1 / np.sqrt(w)) @ V.T
        A = Minv_half @ K @ Minv_half
        w2, V = np.linalg.eigh(0.5 * (A + A.T))
        if w2[-1] <= 0:
            return float("inf")
        om = float(np.sqrt(w2[-1]))
        phi = V[:, -1]
        zeta = float(phi @ Minv_half @ C @ Minv_half @ phi) / (2 * om)
        return 2.0 / om * (np.sqrt(1 + zeta * zeta) - zeta)

    def linear_stiffness(self, free=None) -> tuple[np.ndarray, np.ndarray]:
        """(K, C) (6n, 6n) of the joints linearised at rest, each DOF at its largest tangent
        stiffness [N/m, N m/rad] and its damper, over the bodies `free` (default: the unclamped
        ones) in order, 6 generalised coordinates each: COM translation [m], then rotation [rad]."""
        if free is None:
            free = [b for b in range(self.n_bodies) if not self.body_clamped[b]]
        pos = {b: i for i, b in enumerate(free)}
        n = 6 * len(free)
        K, C = np.zeros((n, n)), np.zeros((n, n))
        for j in range(self.n_joints):
            E = self.joint_axes[j]
            G = np.zeros((6, n))
            for sign, b in ((-1.0, self.joint_body[j, 0]), (1.0, self.joint_body[j, 1])):
                if b < 0 or self.body_clamped[b]:
                    continue
                i = 6 * pos[b]
                r = self.joint_origin[j] - self.body_com0[b]
                G[0:3, i:i + 3] += sign * E
                G[0:3, i + 3:i + 6] += sign * E @ (-_skew(r))
                G[3:6, i + 3:i + 6] += sign * E
            kmax = np.array([max(self.joint_k_pos[j, d], self.joint_k_neg[j, d])
                             * table_max_multiplier(self.tables[self.joint_table[j, d]] if self.joint_table[j, d] >= 0 else None)
                             for d in range(6)])
            K += G.T @ np.diag(kmax) @ G
            C += G.T @ np.diag(self.joint_c[j]) @ G
        return K, C


def build_bodies(bodies, joints, node_x: np.ndarray, config: BodiesConfig | None = None,
                 node_mass_phys: np.ndarray | None = None,
                 node_mass_inertial: np.ndarray | None = None) -> BodyModel | None:
    """Validate RigidBodySpecs and JointSpecs into a BodyModel (None when bones are elastic).

    bodies: dict name -> RigidBodySpec (or a sequence); joints: sequence of JointSpec.
    node_mass_phys: (n_nodes,) [kg] lumped physical node masses, needed for node_mass = 'add'.
    node_mass_inertial: (n_nodes,) [kg] lumped inertial masses (physical + mass scaling) for the
      body's mass and inertia with node_mass = 'add' (default: node_mass_phys); the weight always
      uses the physical masses (module docstring).
    """
    cfg = config or BodiesConfig()
    if cfg.bones == "elastic":
        return None
    specs = list(bodies.values()) if isinstance(bodies, dict) else list(bodies)
    node_x = np.asarray(node_x, float)
    n_nodes = len(node_x)
    names = tuple(s.name for s in specs)
    if len(set(names)) != len(names):
        raise BodyError(f"duplicate body names in {names}")
    for pat in cfg.clamped:
        if not any(fnmatch.fnmatchcase(n, pat) for n in names):
            raise BodyError(f"clamped pattern {pat!r} matches no body; bodies are {list(names)}")
    owner = np.full(n_nodes, -1)
    mass, com, inertia, clamped, ptr, idx, r0 = [], [], [], [], [0], [], []
    weight, weight_r0 = [], []
    for b, s in enumerate(specs):
        ids = np.asarray(s.body_nodes, np.int64).reshape(-1)
        if ids.size == 0:
            raise BodyError(f"body {s.name!r} has no nodes")
        if ids.min() < 0 or ids.max() >= n_nodes:
            raise BodyError(f"body {s.name!r} has node ids outside the mesh")
        if len(np.unique(ids)) != len(ids):
            raise BodyError(f"body {s.name!r} lists a node twice")
        dup = ids[owner[ids] >= 0]
        if dup.size:
            raise BodyError(f"node {int(dup[0])} belongs to bodies {names[owner[dup[0]]]!r} and {s.name!r}")
        owner[ids] = b
        I = np.asarray(s.body_inertia, float)
        c = np.asarray(s.body_com, float)
        M = float(s.body_mass)
        if not (np.isfinite(M) and M > 0):
            raise BodyError(f"body {s.name!r}: body_mass must be > 0 kg, got {M}")
        if I.shape != (3, 3) or not np.all(np.isfinite(I)) or c.shape != (3,) or not np.all(np.isfinite(c)):
            raise BodyError(f"body {s.name!r}: body_com must be (3,) and body_inertia (3, 3), finite")
        W, cw = M, c
        if cfg.node_mass == "add":
            if node_mass_phys is None:
                raise BodyError("node_mass = 'add' needs node_mass_phys (the model's lumped masses)")
            spec = (M, c, I)
            W, cw, _ = combine_mass_properties([spec, point_mass_properties(node_x[ids], node_mass_phys[ids])])
            m_in = node_mass_phys if node_mass_inertial is None else node_mass_inertial
            M, c, I = combine_mass_properties([spec, point_mass_properties(node_x[ids], m_in[ids])])
        weight.append(W)
        weight_r0.append(np.asarray(cw, float) - c)
        I = 0.5 * (I + I.T)
        w = np.linalg.eigvalsh(I)
        if w[0] <= 0 or w[2] > w[0] + w[1] + 1e-9 * w[2]:
            raise BodyError(f"body {s.name!r}: inertia is not positive definite or breaks the triangle "
                            f"inequality (principal moments {w})")
        mass.append(M)
        com.append(c)
        inertia.append(I)
        clamped.append(int(any(fnmatch.fnmatchcase(s.name, p) for p in cfg.clamped)))
        idx.append(ids)
        r0.append(node_x[ids] - c)
        ptr.append(ptr[-1] + len(ids))

    tables: list[np.ndarray] = []
    table_key: dict = {}

    def table_id(knots) -> int:
        if not knots:
            return -1
        key = tuple(knots)
        if key not in table_key:
            table_key[key] = len(tables)
            tables.append(stiffening_table(knots))
        return table_key[key]

    jn, jk, jb, jo, ja, kp_all, kn_all, c_all, jt = [], [], [], [], [], [], [], [], []
    # a body-only view for the point mobilities (effective masses of the joint DOFs)
    tmp = BodyModel(names, np.array(mass), np.array(com).reshape(-1, 3), np.array(inertia).reshape(-1, 3, 3),
                    np.array(clamped, np.int32), np.zeros(1, np.int32), np.zeros(0, np.int32), np.zeros((0, 3)),
                    (), (), np.zeros((0, 2), np.int32), np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 6)),
                    np.zeros((0, 6)), np.zeros((0, 6)), np.zeros((0, 6), np.int32), np.zeros((0, MAX_KNOTS, 4)))
    for j in joints:
        if j.body_a not in names:
            raise BodyError(f"joint {j.name!r}: body_a {j.body_a!r} is not a body; bodies are {list(names)}")
        if j.body_b is not None and j.body_b not in names:
            raise BodyError(f"joint {j.name!r}: body_b {j.body_b!r} is not a body; bodies are {list(names)}")
        E = np.asarray(j.joint_axes, float)
        o = np.asarray(j.joint_origin, float)
        if E.shape != (3, 3) or not np.allclose(E @ E.T, np.eye(3), atol=1e-6) or np.linalg.det(E) < 0:
            raise BodyError(f"joint {j.name!r}: joint_axes must be a right-handed orthonormal (3, 3) (rows = axes)")
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise BodyError(f"joint {j.name!r}: joint_origin must be a finite (3,)")
        p = cfg.params_for(j)
        kp, kn = p.k6()
        a, b = names.index(j.body_a), (GROUND if j.body_b is None else names.index(j.body_b))
        if a == b:
            raise BodyError(f"joint {j.name!r} joins body {j.body_a!r} to itself")
        iv_axis = None
        if j.kind == "intervertebral":  # parameters along the spine -> rows (module docstring)
            iv_axis = intervertebral_axial_row(j.name, E, com[a], o if b == GROUND else com[b], j.body_a,
                                               "the joint origin" if b == GROUND else j.body_b)
            kp, kn = place_intervertebral(kp, kn, *iv_axis)
        # damping per DOF: absolute, else from the damping ratio and the DOF's effective mass
        c = np.zeros(6)
        Wt = sum(tmp.mobility(x, o - (com[x] if x >= 0 else 0)) for x in (a, b))
        Wr = tmp.inv_inertia(a) + tmp.inv_inertia(b)
        for d in range(6):
            e = E[d % 3]
            w = float(e @ (Wt if d < 3 else Wr) @ e)
            kd = max(kp[d], kn[d])
            c[d] = 2 * p.damping_ratio * np.sqrt(kd / w) if w > 0 else 0.0
        if p.c_trans_N_s_m is not None or p.c_rot_Nm_s_rad is not None:
            given = np.r_[p.c_trans_N_s_m if p.c_trans_N_s_m is not None else (0.0, 0.0, 0.0),
                          p.c_rot_Nm_s_rad if p.c_rot_Nm_s_rad is not None else (0.0, 0.0, 0.0)]
            if iv_axis is not None:  # absolute dampers are given along the spine too
                given = place_intervertebral(given, given, *iv_axis)[0]
            if p.c_trans_N_s_m is not None:
                c[:3] = given[:3]
            if p.c_rot_Nm_s_rad is not None:
                c[3:] = given[3:]
        tt = table_id(tuple((q * 1e-3, s) for q, s in p.stiffening_trans_mm))
        tr = table_id(tuple((np.deg2rad(q), s) for q, s in p.stiffening_rot_deg))
        jn.append(j.name)
        jk.append(j.kind)
        jb.append((a, b))
        jo.append(o)
        ja.append(E)
        kp_all.append(kp)
        kn_all.append(kn)
        c_all.append(c)
        jt.append((tt, tt, tt, tr, tr, tr))
    if len(set(jn)) != len(jn):
        raise BodyError(f"duplicate joint names in {jn}")
    f64, i32 = np.float64, np.int32
    return BodyModel(
        body_names=names, body_mass=np.array(mass, f64), body_com0=np.array(com, f64).reshape(-1, 3),
        body_inertia0=np.array(inertia, f64).reshape(-1, 3, 3), body_clamped=np.array(clamped, i32),
        body_node_ptr=np.array(ptr, i32), body_node_idx=(np.concatenate(idx) if idx else np.zeros(0)).astype(i32),
        body_node_r0=(np.concatenate(r0) if r0 else np.zeros((0, 3))).astype(f64),
        joint_names=tuple(jn), joint_kind=tuple(jk), joint_body=np.array(jb, i32).reshape(-1, 2),
        joint_origin=np.array(jo, f64).reshape(-1, 3), joint_axes=np.array(ja, f64).reshape(-1, 3, 3),
        joint_k_pos=np.array(kp_all, f64).reshape(-1, 6), joint_k_neg=np.array(kn_all, f64).reshape(-1, 6),
        joint_c=np.array(c_all, f64).reshape(-1, 6), joint_table=np.array(jt, i32).reshape(-1, 6),
        tables=(np.array(tables) if tables else np.zeros((0, MAX_KNOTS, 4))).astype(f64),
        meta={"config": cfg.to_dict()},
        body_weight=np.array(weight, f64), body_weight_r0=np.array(weight_r0, f64).reshape(-1, 3),
    )


def bodies_from_mesh(mesh: TetMesh, config: BodiesConfig | None = None, node_mass_phys=None,
                     node_mass_inertial=None) -> BodyModel | None:
    """build_bodies on a TetMesh's bodies and joints."""
    return build_bodies(mesh.bodies, mesh.joints, mesh.node_x, config, node_mass_phys, node_mass_inertial)


# ----------------------------------------------------------------------------- elastic option
def elastic_bone_report(h_min_m: float, target_dt_s: float | None = None, E_pa: float = 14.7e9,
                        nu: float = 0.3, rho_kg_m3: float = 2000.0, bone_mass_kg: float | None = None) -> dict:
    """Time-step consequences of elastic bone (STUDY.md §2: cortical E 14.7 GPa, ν 0.3, ρ 2000).

    dt ≈ h / c_d with the dilatational wave speed c_d = sqrt((λ + 2μ)/ρ) (an estimate; the exact
    element step of the Kuhn tet is ~0.6 h/c, build_model computes it). With a target step the
    density must be scaled by (target/dt)^2, and the added mass is reported when bone_mass_kg is
    given.
    """
    lam = E_pa * nu / ((1 + nu) * (1 - 2 * nu))
    mu = E_pa / (2 * (1 + nu))
    c = float(np.sqrt((lam + 2 * mu) / rho_kg_m3))
    dt = h_min_m / c
    out = {"wave_speed_m_s": c, "dt_elastic_s": dt}
    if target_dt_s is not None:
        f = max((target_dt_s / dt) ** 2, 1.0)
        out["mass_scale_factor"] = f
        if bone_mass_kg is not None:
            out["added_mass_kg"] = (f - 1.0) * bone_mass_kg
    return out
