"""Body contact between deformable parts: validated config, surfaces and the contact model arrays.

Node-to-surface penalty contact (STUDY.md §2: body on the foam mattress, penalty with Coulomb
friction 0.3). A *surface* is a set of outward-oriented boundary triangles of some parts. A
*pass* checks the nodes of one surface (slaves) against the triangles of another (master); with
`ContactConfig.symmetric` every pair also gets its reverse pass, so that neither side can push
its nodes through the other (a two-pass, symmetric scheme as LS-DYNA's surface-to-surface
penalty contact).

Penalty stiffness, from the local element stiffness (the LS-DYNA SOFT=0 choice, not mass based):

    k_pair = s * A_slave * min(M_slave / h_slave, M_master / h_master)            [N/m]

with s = `penalty_scale`, A_slave the slave node's tributary surface area (a third of its
triangles' areas), M = lam + 2 mu the small-strain P-wave (constrained) modulus of the element
under the face and h that element's altitude over the face. M / h [N/m^3] is the normal stiffness
per unit area of one element layer, so a slave pressed with pressure p penetrates by about
d = p h / (s M) of the softer side: with s = 5 the penetration is a fifth of the elastic
compression of one foam element layer under the same pressure. This keeps the compliance of the
contact a fixed fraction of the softer body's (independent of the time step and of mass
scaling), which a mass-based k = s m / dt^2 does not: with the mattress foam 20x lighter and
50-100x softer than the trunk's bulk, a mass-based value referenced to the trunk's step would be
either far stiffer than the foam or unstable on the foam nodes.

Time step: the contact adds stiffness to nodes that already carry their elements' stiffness.
`ContactModel.dt_rest` is the combined critical step min over contact nodes of
2 / sqrt(omega_e^2 + omega_c^2), omega_e = 2 / dt of the node's stiffest element (the exact
element step of `build_model`) and omega_c^2 = 2 * roles * s * A * M/h / m, the contact spring
seen by the node (each slave and master role counted once, the factor 2 for the two-body relative
mode, which is bounded by the lighter node). On the block-on-mattress test scene the run stays
stable up to about 1.75x this estimate, so it is conservative. See `BodyContact.stable_dt` for
the runtime value. With s = 5 the contact step of a 2 cm, 5 kPa foam layer is about
h sqrt(rho / (2 s M)) ~ 0.6 ms, well above the trunk tissue's, so contact does not set the step
of the full model.

Mattress defaults (STUDY.md §2): `mattress_foam('soft' | 'firm')` gives the HyperFoam of E 5 or
15 kPa, nu 0.3, 60 kg/m^3 (middle of 48-72 kg/m^3) and two Prony terms (suggested values: memory
foam relaxes over 0.05-1 s; doubled instantaneous shear modulus). `ground_wall` is the rigid
ground plane under it (friction 0.5 suggested, foam on a bed base).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydantic import Field

from ..config import Config
from ..geometry.mesh import boundary_triangles  # noqa: F401 (re-exported for the contact API)
from .build import Model, ModelError, Wall, tet_min_altitude
from .materials import HyperFoam, PronyTerm


class ContactError(ModelError):
    """The contact definition is wrong; the message names the surface, pair or key."""


def triangle_normals(node_x: np.ndarray, tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (n, 3) and areas (n,) [m^2] of triangles."""
    p = np.asarray(node_x, np.float64)[tris]
    c = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    a2 = np.linalg.norm(c, axis=1)
    return c / np.maximum(a2, 1e-300)[:, None], 0.5 * a2


def mattress_foam(firmness: str = "soft", rho_kg_m3: float = 60.0, viscous: bool = True) -> HyperFoam:
    """The documented mattress foam (STUDY.md §2): E 5 kPa ('soft') or 15 kPa ('firm'), nu 0.3.

    Density 60 kg/m^3 (typical memory-foam comfort layers are 48-72). With viscous, two Prony
    terms (beta 0.6 at 0.05 s, 0.4 at 0.5 s: suggested, not fitted; they double the short-time
    shear modulus and relax over the settling stage) give the foam its viscoelastic damping.
    """
    E = {"soft": 5e3, "firm": 15e3}.get(firmness)
    if E is None:
        raise ContactError(f"mattress firmness must be 'soft' (5 kPa) or 'firm' (15 kPa), got {firmness!r}")
    prony = (PronyTerm(beta=0.6, tau_s=0.05), PronyTerm(beta=0.4, tau_s=0.5)) if viscous else ()
    return HyperFoam(E_pa=E, nu=0.3, rho_kg_m3=rho_kg_m3, prony=prony)


def ground_wall(x_m: float = 0.0, mu: float = 0.5) -> Wall:
    """The rigid ground under the mattress: the plane X = x_m, free side +X (supine, STUDY.md §1)."""
    return Wall(point_m=(x_m, 0.0, 0.0), normal=(1.0, 0.0, 0.0), mu=mu)


class ContactConfig(Config):
    """Body-to-body penalty contact with regularised Coulomb friction."""

    mu: float = Field(default=0.3, ge=0.0, le=5.0,
                      description="[-] Coulomb friction coefficient (STUDY.md §2: skin-cotton 0.3)")
    penalty_scale: float = Field(default=5.0, gt=0.0, le=100.0,
                                 description="[-] s in k = s A min(M/h) (penetration ~ p h / (s M))")
    tangent_stiffness_ratio: float = Field(default=1.0, gt=0.0, le=10.0,
                                           description="[-] stick spring k_t / k (elastic stick)")
    damping_ratio: float = Field(default=0.2, ge=0.0, le=1.0,
                                 description="[-] normal contact damping, fraction of critical")
    symmetric: bool = Field(default=True, description="add the reverse pass of every pair")
    depth_factor: float = Field(default=0.5, gt=0.0, le=2.0,
                                description="[-] deepest penetration detected, x master element altitude")
    edge_tolerance: float = Field(default=0.02, ge=0.0, le=0.5,
                                  description="[-] barycentric tolerance past triangle edges (seams)")
    search_margin_m: float | None = Field(default=None, gt=0.0, le=1.0,
                                          description="[m] broad-phase margin (default: 0.25 x mean master edge)")
    max_candidates: int = Field(default=64, ge=1, le=1024,
                                description="[-] candidate triangles stored per slave node")
    rebuild_check_every: int = Field(default=1, ge=1, le=10**6,
                                     description="[steps] how often the broad-phase validity is checked")


@dataclass(frozen=True)
class ContactModel:
    """Immutable contact arrays (numpy). Shapes, dtypes and units:

    surface_names:  names of the surfaces, index = surface id
    passes:         ((slave surface id, master surface id), ...)
    slave_node:     (n_slave,) i32 node of each slave entry (one entry per node and pass)
    slave_surface:  (n_slave,) i32 the slave's own surface id
    slave_target:   (n_slave,) i32 surface id whose triangles it is checked against
    slave_area:     (n_slave,) f32 [m^2] tributary area (a third of its surface triangles')
    slave_kpa:      (n_slave,) f32 [N/m^3] M/h of its stiffest adjacent surface element
    tri_nodes:      (n_tri, 3) i32 outward oriented; tri_surface: (n_tri,) i32
    tri_kpa:        (n_tri,) f32 [N/m^3] M/h of the element under the face
    tri_depth_max:  (n_tri,) f32 [m] deepest penetration detected (depth_factor x altitude)
    contact_nodes:  (n_cnodes,) i32 every node of every surface (broad-phase validity check)
    node_area:      (n_nodes,) f32 [m^2] contact area per node (0 off the surfaces)
    node_surface:   (n_nodes,) i32 surface id of the node (-1 off the surfaces; last one wins)
    margin:         f32 [m] broad-phase margin
    dt_rest:        f64 [s] critical step of the contact nodes with their elements, at rest
    dt_elements_rest: f64 [s] min element critical step of the whole model, at rest
    config:         the ContactConfig used
    """

    surface_names: tuple[str, ...]
    passes: tuple[tuple[int, int], ...]
    slave_node: np.ndarray
    slave_surface: np.ndarray
    slave_target: np.ndarray
    slave_area: np.ndarray
    slave_kpa: np.ndarray
    tri_nodes: np.ndarray
    tri_surface: np.ndarray
    tri_kpa: np.ndarray
    tri_depth_max: np.ndarray
    contact_nodes: np.ndarray
    node_area: np.ndarray
    node_surface: np.ndarray
    margin: float
    dt_rest: float
    dt_elements_rest: float
    config: ContactConfig
    meta: dict = field(default_factory=dict)

    @property
    def n_slave(self) -> int:
        return int(self.slave_node.shape[0])

    @property
    def n_tri(self) -> int:
        return int(self.tri_nodes.shape[0])

    def surface_id(self, name: str) -> int:
        try:
            return self.surface_names.index(name)
        except ValueError:
            raise ContactError(f"no contact surface {name!r}; surfaces are {list(self.surface_names)}") from None


def surface_of_parts(model: Model, parts, facing=None, min_cos: float = 0.5,
                     nodes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Outward boundary triangles of the tets of some parts, and the tet of each.

    parts: part names; facing: optional (3,) direction, keeps faces whose rest normal n has
    n . facing >= min_cos (e.g. (1, 0, 0) for the mattress top); nodes: optional node ids, keeps
    faces whose three nodes are all in it (e.g. the mesh's 'skin' set).
    """
    parts = [parts] if isinstance(parts, str) else list(parts)
    pid = []
    for p in parts:
        if p not in model.part_names:
            raise ContactError(f"contact surface names part {p!r}, which the model does not have; "
                               f"parts are {list(model.part_names)}")
        pid.append(model.part_names.index(p))
    subset = np.flatnonzero(np.isin(model.tet_part, pid))
    if subset.size == 0:
        raise ContactError(f"parts {parts} have no tets, so no contact surface")
    tris, tets = boundary_triangles(model.tet_nodes, subset, return_tets=True)
    keep = np.ones(len(tris), bool)
    if facing is not None:
        d = np.asarray(facing, np.float64)
        d = d / np.linalg.norm(d)
        n, _ = triangle_normals(model.node_x0, tris)
        keep &= n @ d >= min_cos
    if nodes is not None:
        keep &= np.all(np.isin(tris, np.asarray(nodes)), axis=1)
    if not keep.any():
        raise ContactError(f"the surface of parts {parts} is empty after the facing/nodes filters")
    return tris[keep], tets[keep]


def _element_kpa(model: Model, tets: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """M / h [N/m^3] of the element under each face: P-wave modulus over its altitude on the face."""
    mat = model.tet_material[tets]
    mu = model.material_mu.astype(np.float64)[mat]
    lam_lin = (model.material_lam.astype(np.float64) + 2.0 * model.material_mu * model.material_foam_beta)[mat]
    M = lam_lin + 2.0 * mu
    _, area = triangle_normals(model.node_x0, tris)
    vol = np.abs(model.tet_rest_volume.astype(np.float64)[tets])
    h = 3.0 * vol / np.maximum(area, 1e-300)
    return M / np.maximum(h, 1e-300), h


def build_contact(model: Model, surfaces: dict, pairs, config: ContactConfig | None = None) -> ContactModel:
    """Build and validate the contact model.

    surfaces: name -> either a part name / list of part names (whole boundary of those tets) or a
              (tris (n, 3), tets (n,)) tuple from `surface_of_parts` (filtered surfaces).
    pairs:    ((slave surface, master surface), ...); with config.symmetric the reverse of each is
              added. A surface may appear in several pairs.
    """
    cfg = config or ContactConfig()
    if not surfaces:
        raise ContactError("no contact surfaces given")
    names = list(surfaces)
    tris_l, tets_l = [], []
    for name in names:
        spec = surfaces[name]
        if isinstance(spec, (str, list)) or (isinstance(spec, tuple) and all(isinstance(s, str) for s in spec)):
            tris, tets = surface_of_parts(model, spec)
        else:
            tris, tets = spec
            tris = np.asarray(tris, np.int64)
            tets = np.asarray(tets, np.int64)
            if tris.ndim != 2 or tris.shape[1] != 3 or len(tets) != len(tris):
                raise ContactError(f"surface {name!r}: give (tris (n, 3), tets (n,)), got shapes "
                                   f"{tris.shape}, {tets.shape}")
            if tris.size and (tris.min() < 0 or tris.max() >= model.n_nodes):
                raise ContactError(f"surface {name!r} has node ids outside the model")
            if tets.size and (tets.min() < 0 or tets.max() >= model.n_tets):
                raise ContactError(f"surface {name!r} has tet ids outside the model")
        if len(tris) == 0:
            raise ContactError(f"surface {name!r} has no triangles")
        tris_l.append(np.asarray(tris, np.int64))
        tets_l.append(np.asarray(tets, np.int64))

    passes: list[tuple[int, int]] = []
    for pair in pairs:
        if len(pair) != 2:
            raise ContactError(f"a contact pair is (slave, master), got {pair!r}")
        a, b = pair
        for s in (a, b):
            if s not in names:
                raise ContactError(f"contact pair {pair!r} names surface {s!r}; surfaces are {names}")
        if a == b:
            raise ContactError(f"contact pair {pair!r}: self contact is not supported")
        for p in ((names.index(a), names.index(b)),) + (((names.index(b), names.index(a)),) if cfg.symmetric else ()):
            if p not in passes:
                passes.append(p)
    if not passes:
        raise ContactError("no contact pairs given")

    x0 = model.node_x0.astype(np.float64)
    n_nodes = model.n_nodes
    node_area = np.zeros(n_nodes)
    node_surface = np.full(n_nodes, -1, np.int32)
    surf_nodes, surf_area, surf_kpa = [], [], []
    tri_kpa_l, tri_depth_l = [], []
    for sid, (tris, tets) in enumerate(zip(tris_l, tets_l)):
        kpa, h = _element_kpa(model, tets, tris)
        _, area = triangle_normals(x0, tris)
        a = np.zeros(n_nodes)
        np.add.at(a, tris.reshape(-1), np.repeat(area / 3.0, 3))
        kmax = np.zeros(n_nodes)
        np.maximum.at(kmax, tris.reshape(-1), np.repeat(kpa, 3))
        nodes = np.unique(tris)
        surf_nodes.append(nodes)
        surf_area.append(a[nodes])
        surf_kpa.append(kmax[nodes])
        node_area[nodes] += a[nodes]
        node_surface[nodes] = sid
        tri_kpa_l.append(kpa)
        tri_depth_l.append(cfg.depth_factor * h)

    slave_node, slave_surface, slave_target, slave_area, slave_kpa = [], [], [], [], []
    for s, m in passes:
        k = len(surf_nodes[s])
        slave_node.append(surf_nodes[s])
        slave_surface.append(np.full(k, s))
        slave_target.append(np.full(k, m))
        slave_area.append(surf_area[s])
        slave_kpa.append(surf_kpa[s])
    cat = np.concatenate
    slave_node, slave_surface, slave_target = cat(slave_node), cat(slave_surface), cat(slave_target)
    slave_area, slave_kpa = cat(slave_area), cat(slave_kpa)
    tri_nodes = cat(tris_l)
    tri_surface = cat([np.full(len(t), i) for i, t in enumerate(tris_l)])
    tri_kpa, tri_depth = cat(tri_kpa_l), cat(tri_depth_l)
    contact_nodes = np.unique(cat(surf_nodes))

    # Time step: node contact stiffness per role (slave: k <= s A M/h; master: the slaves that
    # cover its area, about s A M/h again), combined with its stiffest element.
    s_pen = cfg.penalty_scale
    k_node = np.zeros(n_nodes)
    np.add.at(k_node, slave_node, s_pen * slave_area * slave_kpa)
    for s, m in passes:
        nodes = surf_nodes[m]
        k_node[nodes] += s_pen * surf_area[m] * surf_kpa[m]
    mass = model.node_mass.astype(np.float64)
    h_tet = tet_min_altitude(x0, model.tet_nodes.astype(np.int64)) if model.n_tets else np.zeros(0)
    dt_tet = h_tet / np.maximum(model.tet_wave_speed.astype(np.float64), 1e-30)
    w_e = np.zeros(n_nodes)
    if model.n_tets:
        np.maximum.at(w_e, model.tet_nodes.reshape(-1), np.repeat(2.0 / np.maximum(dt_tet, 1e-300), 4))
    cn = contact_nodes
    free = model.node_kind[cn] == 0
    w_c2 = 2.0 * k_node[cn] / np.maximum(mass[cn], 1e-300)
    dt_nodes = 2.0 / np.sqrt(w_e[cn] ** 2 + w_c2)
    dt_rest = float(dt_nodes[free].min()) if free.any() else float("inf")
    dt_contact_only = float((2.0 / np.sqrt(np.maximum(w_c2[free], 1e-300))).min()) if free.any() else float("inf")

    if cfg.search_margin_m is not None:
        margin = float(cfg.search_margin_m)
    else:
        master = np.isin(tri_surface, [m for _, m in passes])
        p = x0[tri_nodes[master]]
        edges = np.linalg.norm(p[:, [1, 2, 0]] - p, axis=2)
        margin = 0.25 * float(edges.mean())
    i32, f32 = np.int32, np.float32
    return ContactModel(
        surface_names=tuple(names),
        passes=tuple(passes),
        slave_node=slave_node.astype(i32),
        slave_surface=slave_surface.astype(i32),
        slave_target=slave_target.astype(i32),
        slave_area=slave_area.astype(f32),
        slave_kpa=slave_kpa.astype(f32),
        tri_nodes=tri_nodes.astype(i32),
        tri_surface=tri_surface.astype(i32),
        tri_kpa=tri_kpa.astype(f32),
        tri_depth_max=tri_depth.astype(f32),
        contact_nodes=contact_nodes.astype(i32),
        node_area=node_area.astype(f32),
        node_surface=node_surface,
        margin=margin,
        dt_rest=dt_rest,
        dt_elements_rest=float(dt_tet.min()) if model.n_tets else float("inf"),
        config=cfg,
        meta={"dt_contact_only": dt_contact_only,
              "n_tri_per_surface": {n: int(len(t)) for n, t in zip(names, tris_l)},
              "n_nodes_per_surface": {n: int(len(v)) for n, v in zip(names, surf_nodes)}},
    )
