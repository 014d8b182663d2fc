"""FEBio 4 input file (febio_spec version 4.0) of a DeckContent.

Section by section (FEBio User Manual 4.x, chapter 'Input File Format': the Control, Material,
Mesh, MeshDomains, Boundary, Rigid, Loads, Contact, Discrete, LoadData and Output sections;
docs/export.md gives the equations and what is not carried):
- Mesh: one <Nodes> block, one tet4 <Elements> block per model part (name = part name) and its
  <SolidDomain> in MeshDomains ('ut4-solid', the nodal-averaged tetrahedron, for parts with
  nodal_pressure); node sets, the contact surfaces (tri3) and the muscles' <DiscreteSet>s.
- Material: neo_hookean -> "neo-Hookean" (E, v: the same coupled law); mooney_rivlin ->
  "Mooney-Rivlin" (c1, c2, k: the same uncoupled law); hyperfoam -> "hyperelastic" (FEBio's generic
  hyperelastic material, W as a math expression in I1, J: the same law); Prony terms -> the
  "viscoelastic" ("uncoupled viscoelastic" for Mooney-Rivlin) wrapper with g0 = 1, gi = beta_i,
  ti = tau_i.
- rigid bodies: a "rigid body" material per bone with one carrier tet (4 nodes of its own) whose
  uniform density gives exactly the bone's mass, centre of mass and inertia tensor, and a "rigid"
  boundary condition that attaches the bone's mesh nodes to it.
- joints: per joint, three "rigid spring" connectors along the joint's axes with its
  translational stiffness (FEBio has no connector with rotational stiffness).
- muscles: Discrete, one "Hill" discrete material (FEBio's FEDiscreteContractileMaterial, the
  parameters of LS-DYNA's MAT_S15) per set and alpha: Fmax, Ksh = C_PE, Lmax, L0 = 0 (the initial
  length), ac = alpha x activation_scale scaled by the set's A(t) load controller, Ftl = f_a.
- contact: "sliding-elastic" between skin and mattress top with fric_coeff; the ground: the
  mattress underside held ("zero displacement"); gravity ("body force") and the mass damping
  ("mass damping" with a load controller) in Loads; load controllers in LoadData.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from .content import DeckContent
from .text import header_lines

SPRING_HALF_M = 5e-3   # [m] half the length of a joint's translational "rigid spring"
STEP_S = 5e-3          # [s] the implicit dynamic step
TL_STRETCH = np.linspace(0.0, 3.0, 61)  # [-] abscissae of the active force-length curve Ftl
# unit vertices of a regular tetrahedron about its centroid: sum e e^T = 4/3 I
_E_TET = np.array([(1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)], float) / np.sqrt(3.0)

CARRIED = [
    "nodes, tets, one Elements block and SolidDomain per model part (name = part name)",
    "materials: neo_hookean -> neo-Hookean, mooney_rivlin -> Mooney-Rivlin, hyperfoam -> hyperelastic "
    "(W expression); Prony terms -> viscoelastic wrapper",
    "Hill muscles -> Discrete 'Hill' materials (one per set and alpha) on DiscreteSets; ac scaled by the "
    "set's A(t) load controller",
    "rigid bodies -> 'rigid body' materials with a carrier tet of the bone's mass, COM and inertia; mesh "
    "nodes attached by 'rigid' boundary conditions",
    "joints -> three 'rigid spring' connectors each (translational stiffness along the joint axes)",
    "skin-mattress sliding-elastic contact with friction; mattress underside held; gravity; mass damping",
]


def not_carried(content: DeckContent) -> list[str]:
    """What this file cannot carry, for the header and the summary."""
    out = list(content.model_notes)
    if content.joints:
        out.append("joint rotational stiffness (FEBio has no rigid connector with a rotational spring) and the "
                   "joints' dampers; a stiffness that differs in tension and compression is written with its "
                   "value for q >= 0 (k_pos), a stiffening table not at all")
    if any(j.body_b is None for j in content.joints):
        out.append("joints to the ground (a rigid spring needs two bodies)")
    if content.springs.n and content.springs.damping > 0:
        out.append("the muscles' parallel damper (the Hill discrete material has none)")
    if content.contact is not None:
        out.append("the study's contact penalty law and contact damping (FEBio's sliding-elastic penalty, "
                   "auto_penalty scaled by penalty_scale, instead)")
    if content.ground is not None:
        out.append("ground friction: the mattress underside is held in x, y and z")
    if content.spring_end_nodes.size:
        out.append("the lumped mass of nodes only springs hold (FEBio nodes have no mass of their own)")
    out.append("the explicit solver's mass scaling (an implicit dynamic analysis needs none)")
    if any(p.material.kind != "mooney_rivlin" and p.material.prony_terms for p in content.parts):
        out.append("Prony terms of coupled materials relax the whole elastic stress in FEBio's viscoelastic "
                   "wrapper, not the shear stress alone")
    return out


def carrier_tet(mass: float, com: np.ndarray, inertia: np.ndarray) -> tuple[np.ndarray, float]:
    """(vertices (4, 3) [m], density [kg/m^3]) of the uniform tet with exactly this mass [kg],
    centre of mass (3,) [m] and inertia (3, 3) [kg m^2] about it.

    A uniform tet's covariance about its centroid is sum_i d_i d_i^T / 20 (d_i = vertex - centroid);
    with d_i = A e_i on the regular unit tet (sum e_i e_i^T = 4/3 I), A = sqrtm(15 C), where
    C = (tr(I)/2 1 - I) / m is the bone's covariance. Its volume is |det A| 8 / (9 sqrt 3).
    """
    I = 0.5 * (np.asarray(inertia, float) + np.asarray(inertia, float).T)
    C = (0.5 * np.trace(I) * np.eye(3) - I) / mass
    w, V = np.linalg.eigh(C)
    A = V @ np.diag(np.sqrt(15.0 * np.maximum(w, 0.0))) @ V.T
    d = _E_TET @ A.T
    vol = abs(np.linalg.det(A)) * 8.0 / (9.0 * np.sqrt(3.0))
    x = np.asarray(com, float) + d
    if np.dot(np.cross(x[1] - x[0], x[2] - x[0]), x[3] - x[0]) < 0:
        x[[1, 2]] = x[[2, 1]]
    return x, mass / vol


def febio_deck(content: DeckContent) -> tuple[str, dict]:
    """(the file's text, its counts) for `content`."""
    c = content
    root = ET.Element("febio_spec", version="4.0")
    ET.SubElement(root, "Module", type="solid")
    _control(root, c)
    _materials(root, c)
    mesh = ET.SubElement(root, "Mesh")
    carriers = _mesh(mesh, c)
    domains = ET.SubElement(root, "MeshDomains")
    for p in c.parts:
        ET.SubElement(domains, "SolidDomain", name=p.name, mat=p.name,
                      **({"type": "ut4-solid"} if p.material.uses_nodal_pressure else {}))
    for b in c.bodies:
        ET.SubElement(domains, "SolidDomain", name=f"rigid_{b.name}", mat=b.name)
    _boundary(root, c)
    _rigid(root, c)
    curves = _loads(root, c)
    _contact(root, c)
    groups = _discrete(root, c, curves)
    out = ET.SubElement(root, "Output")
    plot = ET.SubElement(out, "plotfile", type="febio")
    for var in ("displacement", "stress", "rigid position", "discrete element force"):
        ET.SubElement(plot, "var", type=var)
    ET.indent(root, space="  ")
    head = "\n".join(f"  {line}".replace("--", "- -")
                     for line in header_lines(c, "FEBio 4 (febio_spec 4.0)", CARRIED, not_carried(c)))
    text = ('<?xml version="1.0" encoding="UTF-8"?>\n<!--\n' + head + "\n-->\n"
            + ET.tostring(root, encoding="unicode") + "\n")
    counts = dict(nodes=c.n_nodes + 4 * len(carriers), tets=c.n_tets, parts=len(c.parts),
                  discrete_springs=c.springs.n, rigid_bodies=len(c.bodies), joints=len(c.joints),
                  curves=len(curves), discrete_materials=groups)
    return text, counts


def _num(x: float) -> str:
    return repr(float(x))


def _vec(v) -> str:
    return ",".join(_num(a) for a in v)


def _param(parent, tag: str, value, lc: int | None = None) -> ET.Element:
    el = ET.SubElement(parent, tag, **({"lc": str(lc)} if lc is not None else {}))
    el.text = value if isinstance(value, str) else _num(value)
    return el


def _control(root, c: DeckContent) -> None:
    """Control section: an implicit dynamic analysis over the study's time."""
    t = c.timing
    ctl = ET.SubElement(root, "Control")
    ET.SubElement(ctl, "analysis").text = "DYNAMIC"
    ET.SubElement(ctl, "time_steps").text = str(int(np.ceil(t.t_end / STEP_S)))
    _param(ctl, "step_size", STEP_S)


def _materials(root, c: DeckContent) -> None:
    """The parts' materials (ids 1..n_parts), then one rigid-body material per body."""
    mat = ET.SubElement(root, "Material")
    for k, p in enumerate(c.parts):
        _solid_material(mat, k + 1, p.name, p.material)
    for b, body in enumerate(c.bodies):
        mid = len(c.parts) + b + 1
        _, rho = carrier_tet(body.mass, body.com, body.inertia)
        el = ET.SubElement(mat, "material", id=str(mid), name=body.name, type="rigid body")
        el.append(ET.Comment(f" bone {body.mass:.6g} kg: the carrier tet's density gives its mass, COM and "
                             f"inertia; the tissue on its nodes adds {body.mass_with_nodes - body.mass:.6g} kg "))
        _param(el, "density", rho)
        _param(el, "center_of_mass", _vec(body.com))


def _solid_material(parent, mid: int, name: str, m) -> None:
    """One part's material (module docstring)."""
    _, mu = m.small_strain_lame()
    prony = m.prony_terms
    outer = parent
    attrs = {"id": str(mid), "name": name}
    if prony:
        wrap = "uncoupled viscoelastic" if m.kind == "mooney_rivlin" else "viscoelastic"
        outer = ET.SubElement(parent, "material", **attrs, type=wrap)
        outer.append(ET.Comment(" Prony terms: relaxation 1 + sum g_i exp(-t/t_i), g_i = beta_i "))
        _param(outer, "density", m.rho_kg_m3)
        if m.kind == "mooney_rivlin":
            _param(outer, "k", m.bulk_pa)
        _param(outer, "g0", 1.0)
        for i, term in enumerate(prony, 1):
            _param(outer, f"g{i}", term.beta)
            _param(outer, f"t{i}", term.tau_s)
        el = ET.SubElement(outer, "elastic")
    else:
        el = ET.SubElement(parent, "material", **attrs)
    if m.kind == "neo_hookean":
        el.set("type", "neo-Hookean")
        _param(el, "density", m.rho_kg_m3)
        _param(el, "E", m.E_pa)
        _param(el, "v", m.nu)
    elif m.kind == "mooney_rivlin":
        el.set("type", "Mooney-Rivlin")
        _param(el, "density", m.rho_kg_m3)
        _param(el, "c1", m.c1_pa)
        _param(el, "c2", m.c2_pa)
        _param(el, "k", m.bulk_pa)
    elif m.kind == "hyperfoam":
        el.set("type", "hyperelastic")
        el.append(ET.Comment(f" hyperfoam: W = mu/2 (I1 - 3) + mu/(2 beta) (J^(-2 beta) - 1), mu = {mu!r} Pa, "
                             f"beta = {m.beta!r} "))
        _param(el, "density", m.rho_kg_m3)
        beta = m.beta
        w = (f"{_num(mu)}/2*(I1-3)+{_num(mu)}/(2*{_num(beta)})*(J^(-2*{_num(beta)})-1)" if beta > 0
             else f"{_num(mu)}/2*(I1-3)-{_num(mu)}*ln(J)")
        _param(el, "W", w)
    else:  # pragma: no cover - a newly registered kind needs its mapping here
        raise ValueError(f"material kind {m.kind!r} of part {name!r} has no FEBio mapping")


def _mesh(mesh, c: DeckContent) -> list[np.ndarray]:
    """Nodes, elements, sets, surfaces; returns the carrier tets' vertices per body."""
    nodes = ET.SubElement(mesh, "Nodes", name="all")
    lines = [f'<node id="{i + 1}">{_vec(x)}</node>' for i, x in enumerate(c.node_x)]
    carriers = [carrier_tet(b.mass, b.com, b.inertia)[0] for b in c.bodies]
    nid = c.n_nodes
    for v in carriers:
        lines += [f'<node id="{nid + k + 1}">{_vec(x)}</node>' for k, x in enumerate(v)]
        nid += 4
    _raw(nodes, lines)
    eid = 0
    for p in c.parts:
        el = ET.SubElement(mesh, "Elements", type="tet4", name=p.name)
        t = c.tet_nodes[p.tet_ids] + 1
        _raw(el, [f'<elem id="{eid + k + 1}">{a},{b},{cc},{d}</elem>' for k, (a, b, cc, d) in enumerate(t)])
        eid += len(t)
    for b, v in zip(c.bodies, range(len(carriers))):
        el = ET.SubElement(mesh, "Elements", type="tet4", name=f"rigid_{b.name}")
        first = c.n_nodes + 4 * v + 1
        _raw(el, [f'<elem id="{eid + 1}">{first},{first + 1},{first + 2},{first + 3}</elem>'])
        eid += 1
    for b in c.bodies:
        ET.SubElement(mesh, "NodeSet", name=b.name).text = ",".join(str(int(n) + 1) for n in b.body_nodes)
    if c.ground is not None:
        ET.SubElement(mesh, "NodeSet", name="mattress_bottom").text = ",".join(str(int(n) + 1) for n in c.ground.nodes)
    if c.contact is not None:
        for name, tris in (("skin", c.contact.skin_tris), ("mattress_top", c.contact.mattress_tris)):
            s = ET.SubElement(mesh, "Surface", name=name)
            _raw(s, [f'<tri3 id="{k + 1}">{a},{b},{d}</tri3>' for k, (a, b, d) in enumerate(tris + 1)])
    for name, ids in _groups(c):
        ds = ET.SubElement(mesh, "DiscreteSet", name=name)
        _raw(ds, [f"<delem>{a},{b}</delem>" for a, b in c.springs.spring_nodes[ids] + 1])
    if c.contact is not None:
        sp = ET.SubElement(mesh, "SurfacePair", name="skin_mattress")
        ET.SubElement(sp, "primary").text = "skin"
        ET.SubElement(sp, "secondary").text = "mattress_top"
    return carriers


def _raw(parent, lines: list[str]) -> None:
    """Children from their XML text (fast for tens of thousands of nodes and elements)."""
    for el in ET.fromstring("<r>" + "".join(lines) + "</r>"):
        parent.append(el)


def _groups(c: DeckContent) -> list[tuple[str, np.ndarray]]:
    """[(discrete set name, spring ids)]: one group per muscle set and alpha value."""
    s = c.springs
    out = []
    for k, name in enumerate(s.set_names):
        in_set = s.spring_set == k
        for a in sorted({float(v) for v in s.spring_alpha[in_set]}):
            ids = np.flatnonzero(in_set & (s.spring_alpha == a))
            if ids.size:
                out.append((f"{name}_alpha_{a:.6g}", ids))
    return out


def _boundary(root, c: DeckContent) -> None:
    """Boundary section: the 'rigid' node sets of the bodies, the held mattress underside."""
    bnd = ET.SubElement(root, "Boundary")
    for b in c.bodies:
        el = ET.SubElement(bnd, "bc", name=f"rigid_{b.name}", type="rigid", node_set=b.name)
        ET.SubElement(el, "rb").text = b.name
    if c.ground is not None:
        el = ET.SubElement(bnd, "bc", name="ground", type="zero displacement", node_set="mattress_bottom")
        for dof in ("x_dof", "y_dof", "z_dof"):
            ET.SubElement(el, dof).text = "1"


def _rigid(root, c: DeckContent) -> None:
    """Rigid section: 'rigid_fixed' for clamped bodies, three 'rigid spring' connectors per joint."""
    rig = ET.SubElement(root, "Rigid")
    for b in c.bodies:
        if b.clamped:
            el = ET.SubElement(rig, "rigid_bc", name=f"clamp_{b.name}", type="rigid_fixed")
            ET.SubElement(el, "rb").text = b.name
            for dof in ("Rx_dof", "Ry_dof", "Rz_dof", "Ru_dof", "Rv_dof", "Rw_dof"):
                ET.SubElement(el, dof).text = "1"
    for jt in c.joints:
        if jt.body_b is None:
            continue
        for d in range(3):
            e = jt.axes[d]
            el = ET.SubElement(rig, "rigid_connector", name=f"{jt.name}_axis{d}", type="rigid spring")
            ET.SubElement(el, "body_a").text = jt.body_a
            ET.SubElement(el, "body_b").text = jt.body_b
            _param(el, "k", float(jt.k_pos[d]))
            _param(el, "insertion_a", _vec(jt.origin - SPRING_HALF_M * e))
            _param(el, "insertion_b", _vec(jt.origin + SPRING_HALF_M * e))
            _param(el, "free_length", 2.0 * SPRING_HALF_M)


def _loads(root, c: DeckContent) -> dict[str, int]:
    """Loads and LoadData; returns {curve name: load controller id}."""
    t = c.timing
    curves = {cv.name: k + 1 for k, cv in enumerate(c.curves)}
    curves["mass damping"] = len(curves) + 1
    loads = ET.SubElement(root, "Loads")
    g = ET.SubElement(loads, "body_load", name="gravity", type="body force")
    g.append(ET.Comment(" FEBio applies -density x force, so gravity g is written as -g "))
    _param(g, "force", _vec(-t.gravity))
    damp = ET.SubElement(loads, "body_load", name="mass damping", type="mass damping")
    _param(damp, "C", 1.0, lc=curves["mass damping"])
    data = ET.SubElement(root, "LoadData")
    eps = 1e-6
    series = [(cv.curve_t, cv.curve_value) for cv in c.curves]
    series.append(([0.0, t.t_settle, t.t_settle + eps, t.t_end],
                   [t.damping_settle, t.damping_settle, t.damping_breathe, t.damping_breathe]))
    for lcid, (x, y) in zip(curves.values(), series):
        lc = ET.SubElement(data, "load_controller", id=str(lcid), type="loadcurve")
        ET.SubElement(lc, "interpolate").text = "LINEAR"
        ET.SubElement(lc, "extend").text = "CONSTANT"
        pts = ET.SubElement(lc, "points")
        _raw(pts, [f"<pt>{_num(a)},{_num(b)}</pt>" for a, b in zip(x, y)])
    return curves


def _contact(root, c: DeckContent) -> None:
    """Contact section: 'sliding-elastic' between skin and mattress top, with friction."""
    con = ET.SubElement(root, "Contact")
    if c.contact is None:
        return
    el = ET.SubElement(con, "contact", name="skin_mattress", type="sliding-elastic", surface_pair="skin_mattress")
    for tag, value in (("laugon", "PENALTY"), ("two_pass", "1"), ("auto_penalty", "1"),
                       ("penalty", _num(c.contact.penalty_scale)), ("fric_coeff", _num(c.contact.mu))):
        ET.SubElement(el, tag).text = value


def _discrete(root, c: DeckContent, curves: dict[str, int]) -> int:
    """The Hill materials and their discrete sets; returns the number of materials."""
    s, t = c.springs, c.timing
    dis = ET.SubElement(root, "Discrete")
    groups = _groups(c)
    fa = 1.25 * np.exp(-(((TL_STRETCH - 1.0) / s.C_sh) ** 2))
    for k, (name, ids) in enumerate(groups):
        i0 = int(ids[0])
        set_name, alpha = s.set_names[s.spring_set[i0]], float(s.spring_alpha[i0])
        el = ET.SubElement(dis, "discrete_material", id=str(k + 1), name=name, type="Hill")
        el.append(ET.Comment(f" {set_name}, alpha {alpha:.6g}: F = ac(t) Fmax Ftl(L) + Fp(L), ac = alpha x "
                             f"activation_scale x A(t) "))
        _param(el, "Vmax", 1.0)
        _param(el, "ac", alpha * t.activation_scale, lc=curves[set_name])
        _param(el, "Fmax", s.F_max)
        _param(el, "Ksh", s.C_PE)
        _param(el, "Lmax", s.lmax)
        _param(el, "L0", 0.0)
        ftl = ET.SubElement(el, "Ftl", type="point")
        ET.SubElement(ftl, "interpolate").text = "smooth"
        pts = ET.SubElement(ftl, "points")
        _raw(pts, [f"<pt>{_num(a)},{_num(b)}</pt>" for a, b in zip(TL_STRETCH, fa)])
    for k, (name, _) in enumerate(groups):
        ET.SubElement(dis, "discrete", dmat=str(k + 1), discrete_set=name)
    return len(groups)
