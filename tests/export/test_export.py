"""`thorax export`: the FEBio and LS-DYNA decks of the coarse model, read back with third-party
readers and compared with the model's own numbers (the prepared mesh, the config, the Hill law).

Readers (PyPI):
- lsdyna-mesh-reader: *NODE and *ELEMENT_SOLID;
- dynakw: *PART headings, *DEFINE_CURVE, *SET_NODE_LIST and *SET_SEGMENT (it keeps the other cards
  as unparsed blocks);
- ansys-dyna-core's Deck (`Deck().loads`): every other card (materials, MAT_S15, discrete elements,
  nodal rigid bodies, discrete beams, contact, rigid wall, loads); it reads *NODE and
  *ELEMENT_SOLID too, but at 12 s for the coarse mesh, so those two blocks are left to the others;
- febio-python (Feb40): nodes, element blocks, materials, node sets, mesh domains. It drops each
  material's first parameter (density here) and reads neither <pt> curve points nor Surfaces;
- pyfebio: the Hill discrete materials and discrete sets, the load controllers, each rigid spring
  and each neo-Hookean and rigid-body material, validated against its pydantic model of FEBio 4
  (one element at a time: a whole <Rigid> section takes minutes). It reads no "hyperelastic"
  material, no "body force" load, and refuses the 0/1 flags of <Boundary> and <Contact> read back
  as text, so those two sections are read with xml.etree here.
"""
from __future__ import annotations

import importlib
import copy
import json
import re
import xml.etree.ElementTree as ET
from collections import Counter

import numpy as np
import pytest
from typer.testing import CliRunner

from taichi_thorax.export import DeckSource, ExportError, deck_content, export_deck, render_deck
from taichi_thorax.export.febio import carrier_tet
from taichi_thorax.export.text import real
from taichi_thorax.io.meshes import load_mesh, read_sidecar, resolve_mesh, save_mesh
from taichi_thorax.model.muscles import PE_LMAX
from taichi_thorax.studies.breathe import BreatheConfig
from taichi_thorax.studies.prepare import prepare_mesh
from thorax_cli.main import app


# ----------------------------------------------------------------------------- the decks
@pytest.fixture(scope="module")
def model():
    """(content, prepared mesh, cfg) of the coarse model with the study's defaults."""
    path = resolve_mesh("coarse")
    mesh = load_mesh(path)
    cfg = BreatheConfig(mesh="coarse")
    source = DeckSource(path, read_sidecar(path)["vtu_sha256"], "<defaults>", (), cfg.to_dict())
    return deck_content(mesh, cfg, source), prepare_mesh(mesh, cfg).mesh, cfg


@pytest.fixture(scope="module")
def decks(model, tmp_path_factory):
    """{format: (path, text, counts)} of both decks."""
    content = model[0]
    out = {}
    folder = tmp_path_factory.mktemp("decks")
    for fmt, name in (("lsdyna", "coarse.k"), ("febio", "coarse.feb")):
        text, counts = render_deck(content, fmt)
        path = folder / name
        path.write_text(text, encoding="utf-8")
        out[fmt] = (path, text, counts)
    return out


def _expected_alpha(mesh, cfg) -> np.ndarray:
    return np.array([cfg.muscles.alpha_of(mesh.spring_set_names[s], int(sp))
                     for s, sp in zip(mesh.spring_set, mesh.spring_space)])


def _rest_length(mesh) -> np.ndarray:
    a, b = np.asarray(mesh.spring_nodes).T
    return np.linalg.norm(mesh.node_x[b] - mesh.node_x[a], axis=1)


# ----------------------------------------------------------------------------- LS-DYNA
def test_lsdyna_nodes_and_tets_read_by_lsdyna_mesh_reader(model, decks):
    reader = importlib.import_module("lsdyna_mesh_reader")
    content, mesh, _ = model
    deck = reader.Deck(str(decks["lsdyna"][0]))
    nodes = deck.node_sections[0]
    n, n_j = mesh.n_nodes, len(mesh.joints)
    assert len(deck.node_sections) == 1 and len(nodes) == n + 2 * n_j
    assert np.array_equal(nodes.nid, np.arange(1, n + 2 * n_j + 1))
    err = np.abs(nodes.coordinates[:n] - mesh.node_x).max()
    assert err < 1e-12, f"max coordinate error {err} m"
    origins = np.repeat([j.joint_origin for j in mesh.joints], 2, axis=0)
    assert np.abs(nodes.coordinates[n:] - origins).max() < 1e-12
    solids = deck.element_solid_sections[0]
    assert len(solids) == mesh.n_tets
    conn = np.asarray(solids.node_ids).reshape(-1, 8)
    assert np.array_equal(conn[:, :4], mesh.tet_nodes + 1)
    assert np.all(conn[:, 4:] == conn[:, 3:4])  # N4 repeated: the tetrahedron format
    kept = [p for p in mesh.part_names if np.any(mesh.tet_part == mesh.part_id(p))]
    names = np.array(kept)[np.asarray(solids.pid) - 1]
    assert np.array_equal(names, np.array(mesh.part_names)[mesh.tet_part])


@pytest.fixture(scope="module")
def dynakw_cards(decks):
    """dynakw's reading of the LS-DYNA deck: {class name: [keywords]}."""
    dynakw = importlib.import_module("dynakw")
    by = {}
    for k in dynakw.DynaKeywordReader(str(decks["lsdyna"][0])).keywords():
        by.setdefault(type(k).__name__, []).append(k)
    return by


def _dynakw_curves(dynakw_cards) -> dict:
    """{LCID: (title, SFO, abscissae, ordinates)} of the deck's *DEFINE_CURVE_TITLE cards."""
    return {int(k.cards["Card 1"]["LCID"][0]): (k.title, float(k.cards["Card 1"]["SFO"][0]),
                                                 np.asarray(k.cards["Card 2"]["A1"], float),
                                                 np.asarray(k.cards["Card 2"]["O1"], float))
            for k in dynakw_cards["DefineCurve"]}


def _dynakw_parts(dynakw_cards) -> dict:
    """{PID: (heading, MID)} of the deck's *PART cards."""
    return {int(k.cards["Card 2"]["PID"][0]): (str(k.cards["Card 1"]["HEADING"][0]), int(k.cards["Card 2"]["MID"][0]))
            for k in dynakw_cards["Part"]}


def test_lsdyna_parts_curves_and_sets_read_by_dynakw(model, decks, dynakw_cards):
    content, mesh, cfg = model
    by = dynakw_cards
    headings = [str(k.cards["Card 1"]["HEADING"][0]) for k in by["Part"]]
    kept = [p for p in mesh.part_names if np.any(mesh.tet_part == mesh.part_id(p))]
    assert headings[:len(kept)] == kept
    assert len(headings) == len(kept) + mesh.n_springs + len(mesh.joints)
    # the activation curves: one per set, its points the set's A(t), SFO the activation scale
    curves = {k.title: k for k in by["DefineCurve"]}
    from taichi_thorax.model.muscles import ActivationSchedule

    sched = ActivationSchedule(mesh.spring_set_names, cfg.muscles)
    for name in mesh.spring_set_names:
        c = curves[f"A(t) {name}"]
        t, a = c.cards["Card 2"]["A1"], c.cards["Card 2"]["O1"]
        assert float(c.cards["Card 1"]["SFO"][0]) == pytest.approx(cfg.protocol.activation_scale)
        assert np.abs(a - sched.value(name, t)).max() < 1e-9
        assert a.max() == pytest.approx(1.0, abs=1e-3) and t[-1] >= cfg.protocol.t_end - 1e-12
    alphas = sorted({round(float(v), 6) for v in _expected_alpha(mesh, cfg)})
    tl = [k for k in by["DefineCurve"] if k.title.startswith("alpha x f_a")]
    assert sorted(round(float(k.cards["Card 1"]["SFO"][0]), 6) for k in tl) == alphas
    assert len(by["DefineCurve"]) == decks["lsdyna"][2]["curves"]
    # node sets: one per body (its nodes and its joint nodes) and the mattress underside
    sets = {k.title: np.concatenate([v for v in k.cards["Card 2"].values()]) for k in by["SetNode"]}
    assert set(sets) == set(mesh.bodies) | {"mattress_bottom"}
    for name, body in mesh.bodies.items():
        ids = sets[name][(sets[name] > 0) & (sets[name] <= mesh.n_nodes)]
        assert np.array_equal(np.sort(ids), np.sort(np.asarray(body.body_nodes) + 1))
    segs = {k.title: k.cards["Card 2"] for k in by["SetSegment"]}
    assert len(segs["skin"]["N1"]) == len(content.contact.skin_tris)
    assert np.array_equal(np.c_[segs["mattress_top"]["N1"], segs["mattress_top"]["N2"], segs["mattress_top"]["N3"]],
                          content.contact.mattress_tris + 1)


# the cards dynakw or lsdyna-mesh-reader read, left out of ansys-dyna-core's reading for its time
OTHERS = ("*NODE", "*ELEMENT_SOLID", "*PART", "*DEFINE_CURVE_TITLE", "*SET_SEGMENT_TITLE", "*SECTION_SOLID",
          "*SECTION_DISCRETE", "*SECTION_BEAM", "*DEFINE_COORDINATE_SYSTEM")


@pytest.fixture(scope="module")
def ansys(decks):
    """ansys-dyna-core's reading of the cards of OTHERS' complement: {class name: [cards]}."""
    core = importlib.import_module("ansys.dyna.core")
    blocks = re.split(r"\n(?=\*)", decks["lsdyna"][1])
    text = "\n".join(b for b in blocks if b.split("\n", 1)[0].strip() not in OTHERS)
    deck = core.Deck()
    deck.loads(text)
    out = {}
    for k in deck.keywords:
        out.setdefault(type(k).__name__, []).append(k)
    return out


def test_lsdyna_materials_read_by_ansys_dyna_core(model, ansys, dynakw_cards):
    content, mesh, cfg = model
    parts = _dynakw_parts(dynakw_cards)
    mats = {**{int(k.mid): k for k in ansys["MatHyperelasticRubber"]}, **{int(k.mid): k for k in ansys["MatHillFoam"]}}
    kept = [p for p in mesh.part_names if np.any(mesh.tet_part == mesh.part_id(p))]
    assert len(mats) == len(kept)
    for pid, name in enumerate(kept, 1):
        m = getattr(cfg.materials, name)
        card = mats[parts[pid][1]]
        assert parts[pid][0] == name and card.ro == pytest.approx(m.rho_kg_m3, rel=1e-7)
        mu = m.E_pa / (2 * (1 + m.nu))
        if m.kind == "neo_hookean":
            assert type(card).__name__ == "MatHyperelasticRubber"
            assert card.c10 == pytest.approx(mu / 2, rel=1e-7) and card.c01 == 0 and card.pr == pytest.approx(m.nu)
            rows = card.constants.dropna(subset=["gi"])
            assert len(rows) == len(m.prony)
            for row, term in zip(rows.itertuples(), m.prony):
                assert row.gi == pytest.approx(term.beta * mu, rel=1e-7)
                assert row.betai == pytest.approx(1 / term.tau_s, rel=1e-7)
        else:  # the foam: W = mu/2 [I1 - 3 + (J^(-2 beta) - 1)/beta] = MAT_177 with C1 = mu, B1 = 2, N = beta
            assert m.kind == "hyperfoam" and type(card).__name__ == "MatHillFoam"
            assert card.c1 == pytest.approx(mu, rel=1e-7) and card.b1 == 2.0
            assert card.n == pytest.approx(m.nu / (1 - 2 * m.nu), rel=1e-7)


def test_lsdyna_muscles_read_by_ansys_dyna_core(model, ansys, dynakw_cards):
    content, mesh, cfg = model
    h = cfg.muscles.hill
    muscles = ansys["MatSpringMuscle"]
    assert len(muscles) == mesh.n_springs == 788  # the 776 intercostals and the 12 scalenes
    curves = _dynakw_curves(dynakw_cards)
    mids = np.array([int(k.mid) for k in muscles])
    elements = ansys["ElementDiscrete"][0].elements
    assert len(elements) == mesh.n_springs
    pid = elements["pid"].to_numpy()
    assert set(pid) == set(mids)
    by_mid = {int(k.mid): k for k in muscles}
    alpha, length = _expected_alpha(mesh, cfg), _rest_length(mesh)
    lo = np.array([by_mid[p].lo for p in pid])
    assert np.abs(lo - length).max() < 5.1e-9, "LO is each muscle's mesh length (8 decimals of a metre)"
    assert np.array_equal(np.c_[elements["n1"], elements["n2"]], mesh.spring_nodes + 1)
    for i, p in enumerate(pid):
        k = by_mid[int(p)]
        assert (k.fmax, k.ksh, k.lmax, k.fpe) == (pytest.approx(h.F_max), pytest.approx(h.C_PE), PE_LMAX, 0.0)
        a, tl = curves[int(-k.a)], curves[int(-k.tl)]
        assert a[0] == f"A(t) {mesh.spring_set_names[mesh.spring_set[i]]}"
        assert tl[1] == pytest.approx(alpha[i], rel=1e-6)
    # TL = f_a of eq. (3), 1.25 exp(-((stretch - 1)/C_sh)^2)
    _, _, x, y = tl
    assert np.abs(y - 1.25 * np.exp(-(((x - 1) / h.C_sh) ** 2))).max() < 1e-9


def test_lsdyna_bodies_and_joints_read_by_ansys_dyna_core(model, ansys, dynakw_cards):
    content, mesh, cfg = model
    rigid = ansys["ConstrainedNodalRigidBodyInertia"]
    assert len(rigid) == len(mesh.bodies) == 83  # 43 bones (the manubrium its own) and 40 cartilage segments
    sets = {int(k.sid): k.title for k in ansys["SetNodeList"]}
    for k in rigid:
        body = mesh.bodies[sets[int(k.nsid)]]
        assert k.tm == pytest.approx(body.body_mass, rel=1e-5)  # a 10-character field: 6 digits
        assert np.allclose([k.xc, k.yc, k.zc], body.body_com, rtol=1e-5, atol=1e-9)
        I = body.body_inertia
        assert np.allclose([k.ixx, k.ixy, k.ixz, k.iyy, k.iyz, k.izz],
                           [I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2]], rtol=1e-4, atol=1e-9 * I[0, 0])
    linear = ansys.get("MatLinearElasticDiscreteBeam", [])
    nonlinear = ansys.get("MatNonlinearElasticDiscreteBeam", [])
    assert len(linear) + len(nonlinear) == len(mesh.joints) == 101  # with the manubriosternal hinge
    assert len(ansys["ElementBeam"][0].elements) == len(mesh.joints)
    # the costovertebral joints keep the config's stiffness, row by row of their frame
    cv = cfg.bodies.costovertebral.k6()[0]
    joint_of = {200_000 + j + 1: jt for j, jt in enumerate(mesh.joints)}
    kinds = {joint_of[int(k.mid)].kind for k in linear}
    assert "costovertebral" in kinds
    for k in linear:
        if joint_of[int(k.mid)].kind == "costovertebral":
            assert np.allclose([k.tkr, k.tks, k.tkt, k.rkr, k.rks, k.rkt], cv, rtol=1e-7)
    # the intervertebral joints differ in tension and compression: MAT_067 curves. The axial law is
    # on row 2 (T: the generator's cranial row, body_a the upper vertebra; model/bodies.py), where
    # tension (the lower vertebra moving caudally) is q < 0; rows 0, 1 (R, S) are the shears
    iv = cfg.bodies.intervertebral.k6()
    curves = _dynakw_curves(dynakw_cards)
    assert {joint_of[int(k.mid)].kind for k in nonlinear} == {"intervertebral"}
    _, _, q, f = curves[int(nonlinear[0].lcidtt)]
    slope = np.diff(f) / np.diff(q)
    assert slope[0] == pytest.approx(iv[0][0], rel=1e-9) and slope[-1] == pytest.approx(iv[1][0], rel=1e-9)
    for lc in (nonlinear[0].lcidtr, nonlinear[0].lcidts):
        _, _, q, f = curves[int(lc)]
        assert np.allclose(np.diff(f) / np.diff(q), iv[0][1], rtol=1e-9)


def test_lsdyna_contact_loads_and_control_read_by_ansys_dyna_core(model, ansys, dynakw_cards):
    content, mesh, cfg = model
    (contact,) = ansys["ContactAutomaticSurfaceToSurface"]
    assert contact.fs == contact.fd == pytest.approx(cfg.contact.mu)
    assert contact.vdc == pytest.approx(100 * cfg.contact.damping_ratio)
    (wall,) = ansys["RigidwallPlanar"]
    assert wall.fric == pytest.approx(cfg.ground_mu) and wall.xh - wall.xt == pytest.approx(1.0)
    (gravity,) = ansys["LoadBodyX"]
    assert gravity.sf == pytest.approx(-cfg.solver.gravity_m_s2[0])
    (term,) = ansys["ControlTermination"]
    assert term.endtim == pytest.approx(cfg.protocol.t_end)
    (step,) = ansys["ControlTimestep"]
    assert step.tssfac * -step.dt2ms == pytest.approx(cfg.target_dt_s, rel=1e-4)  # 5 digits in 10 columns
    (damping,) = ansys["DampingGlobal"]
    _, _, _, d = _dynakw_curves(dynakw_cards)[int(damping.lcid)]
    assert (d[0], d[-1]) == (cfg.protocol.settle_damping_per_s, cfg.protocol.breathe_damping_per_s)


# ----------------------------------------------------------------------------- FEBio
def test_febio_mesh_and_materials_read_by_febio_python(model, decks):
    feb_mod = importlib.import_module("febio_python.feb")
    content, mesh, cfg = model
    feb = feb_mod.Feb(filepath=str(decks["febio"][0]))
    (nodes,) = feb.get_nodes(dtype=np.float64)
    assert nodes.coordinates.shape == (mesh.n_nodes + 4 * len(mesh.bodies), 3)
    err = np.abs(nodes.coordinates[:mesh.n_nodes] - mesh.node_x).max()
    assert err == 0.0, f"max coordinate error {err} m"
    blocks = {e.name: e for e in feb.get_elements()}
    kept = [p for p in mesh.part_names if np.any(mesh.tet_part == mesh.part_id(p))]
    for p in kept:
        assert blocks[p].type == "tet4"
        assert np.array_equal(blocks[p].connectivity, mesh.tet_nodes[mesh.tet_part == mesh.part_id(p)])
    assert sum(len(b.connectivity) for b in blocks.values()) == mesh.n_tets + len(mesh.bodies)
    mats = {m.name: m for m in feb.get_materials()}
    for p in kept:
        m, got = getattr(cfg.materials, p), mats[p]
        if m.prony:  # the viscoelastic wrapper: g_i = beta_i, t_i = tau_i
            assert got.type == "viscoelastic"
            for i, term in enumerate(m.prony, 1):
                assert (got.parameters[f"g{i}"], got.parameters[f"t{i}"]) == (term.beta, term.tau_s)
        elif m.kind == "neo_hookean":
            assert got.type == "neo-Hookean" and (got.parameters["E"], got.parameters["v"]) == (m.E_pa, m.nu)
        else:
            mu, beta = m.E_pa / (2 * (1 + m.nu)), m.nu / (1 - 2 * m.nu)
            assert got.type == "hyperelastic" and repr(mu) in got.parameters["W"] and repr(beta) in got.parameters["W"]
    assert sum(m.type == "rigid body" for m in mats.values()) == len(mesh.bodies)
    sets = {s.name: s.ids for s in feb.get_nodesets()}
    for name, body in mesh.bodies.items():
        assert np.array_equal(np.sort(sets[name]), np.sort(body.body_nodes))
    domains = {d.name: d.mat for d in feb.get_mesh_domains()}
    assert all(domains[p] == p for p in kept) and len(domains) == len(kept) + len(mesh.bodies)


def _section(root, tag: str, children):
    el = ET.Element(tag)
    for c in children:
        el.append(copy.deepcopy(c))
    return ET.tostring(el)


def test_febio_muscles_and_curves_read_by_pyfebio(model, decks):
    pyfebio = importlib.import_module("pyfebio")
    from pyfebio import discrete, loaddata, mesh as febmesh

    content, mesh, cfg = model
    root = ET.parse(decks["febio"][0]).getroot()
    # each Hill material with pyfebio's HillElement: its Discrete union reads any discrete material as a
    # "linear spring" (that model's type is a plain string)
    xml_mats = root.find("Discrete").findall("discrete_material")
    hill = [discrete.HillElement.from_xml(ET.tostring(el)) for el in xml_mats]
    entries = [discrete.DiscreteEntry.from_xml(ET.tostring(el)) for el in root.find("Discrete").findall("discrete")]
    sets = febmesh.Mesh.from_xml(_section(root, "Mesh", root.find("Mesh").findall("DiscreteSet")))
    data = loaddata.LoadData.from_xml(ET.tostring(root.find("LoadData")))
    assert pyfebio is not None
    alpha, h = _expected_alpha(mesh, cfg), cfg.muscles.hill
    groups = {(mesh.spring_set_names[s], round(float(a), 6)) for s, a in zip(mesh.spring_set, alpha)}
    assert len(hill) == len(entries) == len(groups) == len(sets.discrete_sets)
    curve_of = {name: k + 1 for k, name in enumerate(mesh.spring_set_names)}
    members = {s.name: np.array([[int(v) for v in e.text.split(",")] for e in s.elements]) for s in sets.discrete_sets}
    rows_of = {}  # end nodes -> the springs between them (the scalenes' bundles share their ends)
    for r, (a, b) in enumerate(mesh.spring_nodes):
        rows_of.setdefault((int(a), int(b)), []).append(r)
    seen = Counter()
    for m, el, entry in zip(hill, xml_mats, entries):
        assert m.type == "Hill" and (m.Fmax, m.Ksh, m.Lmax, m.L0) == (h.F_max, h.C_PE, PE_LMAX, 0)
        ends = [tuple(int(v) for v in e) for e in members[entry.discrete_set] - 1]
        rows = [r for e in dict.fromkeys(ends) for r in rows_of[e]]
        set_name = {mesh.spring_set_names[mesh.spring_set[r]] for r in rows}
        assert len(set_name) == 1 and np.ptp(alpha[rows]) < 1e-6
        assert m.ac == pytest.approx(alpha[rows[0]] * cfg.protocol.activation_scale, rel=1e-6)
        assert int(el.find("ac").get("lc")) == curve_of[set_name.pop()]
        pts = np.array([[float(v) for v in p.split(",")] for p in m.Ftl.points.pt])
        assert np.abs(pts[:, 1] - 1.25 * np.exp(-(((pts[:, 0] - 1) / h.C_sh) ** 2))).max() < 1e-12
        seen.update(ends)
    assert seen == Counter((int(a), int(b)) for a, b in mesh.spring_nodes)
    from taichi_thorax.model.muscles import ActivationSchedule

    sched = ActivationSchedule(mesh.spring_set_names, cfg.muscles)
    assert len(data.load_controllers) == len(mesh.spring_set_names) + 1  # the sets' A(t) and the damping
    for name, lc in zip(mesh.spring_set_names, data.load_controllers):
        pts = np.array([[float(v) for v in p.split(",")] for p in lc.points.points])
        assert np.abs(pts[:, 1] - sched.value(name, pts[:, 0])).max() < 1e-12


def test_febio_rigid_bodies_and_joints_read_by_pyfebio(model, decks):
    importlib.import_module("pyfebio")
    from pyfebio import material, rigid

    content, mesh, cfg = model
    root = ET.parse(decks["febio"][0]).getroot()
    coords = {int(n.get("id")): np.array([float(v) for v in n.text.split(",")]) for n in root.iter("node")}
    carriers = {e.get("name")[len("rigid_"):]: [int(v) for v in e.find("elem").text.split(",")]
                for e in root.find("Mesh").findall("Elements") if e.get("name", "").startswith("rigid_")}
    worst = 0.0
    for el in root.find("Material").findall("material"):
        if el.get("type") not in ("rigid body", "neo-Hookean"):
            continue
        (got,) = material.Material.from_xml(_section(root, "Material", [el])).all_materials
        if got.type == "neo-Hookean":
            m = getattr(cfg.materials, got.name)
            assert (got.E.text, got.v.text, got.density.text) == (m.E_pa, m.nu, m.rho_kg_m3)
            continue
        # the carrier tet's uniform density gives the bone's mass, centre of mass and inertia
        body = mesh.bodies[got.name]
        x = np.array([coords[i] for i in carriers[got.name]])
        d = x - x.mean(axis=0)
        vol = abs(np.linalg.det(d[1:] - d[0])) / 6.0
        mass = got.density.text * vol
        S = mass * (d.T @ d) / 20.0
        inertia = np.trace(S) * np.eye(3) - S
        assert mass == pytest.approx(body.body_mass, rel=1e-9)
        assert np.allclose(x.mean(axis=0), body.body_com, rtol=0, atol=1e-12)
        worst = max(worst, np.abs(inertia - body.body_inertia).max() / np.abs(body.body_inertia).max())
    assert worst < 1e-9
    springs = root.find("Rigid").findall("rigid_connector")
    assert len(springs) == 3 * sum(j.body_b is not None for j in mesh.joints)
    cv = cfg.bodies.costovertebral.k6()[0]
    joints = {j.name: j for j in mesh.joints}
    for el in springs:
        (s,) = rigid.Rigid.from_xml(_section(root, "Rigid", [el])).all_rigid_connectors
        name, axis = s.name.rsplit("_axis", 1)
        jt = joints[name]
        assert (s.type, s.body_a, s.body_b) == ("rigid spring", jt.body_a, jt.body_b)
        ia, ib = (np.array([float(v) for v in p.split(",")]) for p in (s.insertion_a, s.insertion_b))
        assert np.allclose((ib - ia) / np.linalg.norm(ib - ia), jt.joint_axes[int(axis)], atol=1e-12)
        if jt.kind == "costovertebral":
            assert s.k == pytest.approx(cv[int(axis)])


def test_febio_rigid_nodes_contact_and_loads(model, decks):
    """<Boundary>, <Contact> and <Loads>, which pyfebio does not read back (module docstring)."""
    content, mesh, cfg = model
    root = ET.parse(decks["febio"][0]).getroot()
    bcs = root.find("Boundary").findall("bc")
    rigid = {b.get("node_set"): b.find("rb").text for b in bcs if b.get("type") == "rigid"}
    assert rigid == {name: name for name in mesh.bodies}
    (contact,) = root.find("Contact").findall("contact")
    assert contact.get("type") == "sliding-elastic" and float(contact.find("fric_coeff").text) == cfg.contact.mu
    pair = root.find("Mesh").find("SurfacePair")
    assert (pair.find("primary").text, pair.find("secondary").text) == ("skin", "mattress_top")
    surfaces = {s.get("name"): len(s) for s in root.find("Mesh").findall("Surface")}
    assert surfaces == {"skin": len(content.contact.skin_tris), "mattress_top": len(content.contact.mattress_tris)}
    (g,) = [b for b in root.find("Loads") if b.get("type") == "body force"]
    assert np.allclose([float(v) for v in g.find("force").text.split(",")], -np.asarray(cfg.solver.gravity_m_s2))


# ----------------------------------------------------------------------------- the header, the command
def test_headers_name_the_mesh_its_checksum_the_config_and_the_units(model, decks):
    content, mesh, cfg = model
    sha = read_sidecar(resolve_mesh("coarse"))["vtu_sha256"]
    for fmt in ("lsdyna", "febio"):
        text = decks[fmt][1]
        head = text[:text.index("*KEYWORD") if fmt == "lsdyna" else text.index("<febio_spec")]
        assert str(resolve_mesh("coarse")) in head and f"sha256: {sha}" in head
        assert "units: SI: length m, mass kg, time s" in head and "config: <defaults>" in head
        assert f"protocol.activation_scale = {cfg.protocol.activation_scale}" in head
        assert "not carried:" in head


def test_cli_writes_both_decks_of_a_synthetic_mesh(synthetic_study_mesh, tmp_path):
    cfg = BreatheConfig(mesh=str(synthetic_study_mesh))
    mesh = load_mesh(synthetic_study_mesh)
    prepared = prepare_mesh(mesh, cfg).mesh
    for fmt in ("lsdyna", "febio"):
        out = tmp_path / f"syn.{fmt}"
        r = CliRunner().invoke(app, ["export", str(synthetic_study_mesh), "--format", fmt, "--out", str(out),
                                     "--set", "protocol.activation_scale=0.05", "--json"])
        assert r.exit_code == 0, r.output
        summary = json.loads(r.output)
        assert summary["file"] == str(out) and out.stat().st_size == summary["bytes"]
        assert summary["mesh_sha256"] == read_sidecar(synthetic_study_mesh)["vtu_sha256"]
        assert (summary["tets"], summary["discrete_springs"], summary["rigid_bodies"], summary["joints"]) == \
            (prepared.n_tets, prepared.n_springs, len(prepared.bodies), len(prepared.joints))
        assert summary["parts"] == len(set(prepared.tet_part.tolist()))
        text = out.read_text(encoding="utf-8")
        assert "overrides: protocol.activation_scale=0.05" in text
    assert not list(tmp_path.glob(".*.tmp*"))  # written atomically: no temporary file left


def _fails(result, *words):
    assert result.exit_code == 1, result.output
    assert isinstance(result.exception, SystemExit) and "Traceback" not in result.output
    for w in words:
        assert str(w) in result.output, (w, result.output)


def test_cli_errors_name_the_format_the_part_and_the_file(tmp_path):
    from taichi_thorax.geometry.box import box_mesh

    run = CliRunner().invoke
    _fails(run(app, ["export", "coarse", "--format", "abaqus", "--out", str(tmp_path / "x.inp")]),
           "abaqus", "febio", "lsdyna")
    path = save_mesh(box_mesh(1, 1, 1, size=(0.1, 0.1, 0.1), part="tumour"), tmp_path / "tumour.vtu")
    _fails(run(app, ["export", str(path), "--format", "lsdyna", "--out", str(tmp_path / "t.k")]),
           "tumour", str(path))
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    _fails(run(app, ["export", "coarse", "--format", "febio", "--out", str(blocker / "deck.feb")]), str(blocker))
    _fails(run(app, ["export", "--mesh", "coarse", "--format", "febio", "-o", str(tmp_path)]), str(tmp_path), "folder")
    two = run(app, ["export", "coarse", "-m", "default", "--format", "febio", "-o", str(tmp_path / "x.feb")])
    assert two.exit_code == 2 and "two meshes" in two.output
    with pytest.raises(ExportError, match="lsdyna"):
        export_deck("coarse", "LS-DYNA", tmp_path / "x.k", BreatheConfig())


# ----------------------------------------------------------------------------- helpers
def test_carrier_tet_has_the_mass_centre_and_inertia_asked_for():
    rng = np.random.default_rng(3)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    inertia = R @ np.diag([2e-5, 3e-5, 4.5e-5]) @ R.T
    x, rho = carrier_tet(0.05, np.array([0.1, -0.2, 0.3]), inertia)
    d = x - x.mean(axis=0)
    vol = np.linalg.det(np.c_[x[1] - x[0], x[2] - x[0], x[3] - x[0]]) / 6.0
    assert vol > 0 and rho * vol == pytest.approx(0.05)
    S = rho * vol * d.T @ d / 20.0
    assert np.allclose(np.trace(S) * np.eye(3) - S, inertia, rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("x", [0.004906927890141901, -0.2189572245943087, 7.00925275e-06, -2.6e-300, 1e20,
                               769.2307692307692, 123456789012.0, 3.0])
def test_real_fields_fit_and_keep_the_digits_that_fit(x):
    for width in (10, 16, 20):
        text = real(x, width)
        assert len(text) == width and ("." in text or "e" in text)
        assert float(text) == pytest.approx(x, rel=10.0 ** -(width - 7 if width < 16 else 12))
