"""LS-DYNA keyword deck of a DeckContent (also for OpenRadioss, whose starter reads LS-DYNA
keyword input), in the standard fixed format: 10-character fields, 8 to a card, *NODE with
16-character coordinates (LS-DYNA Keyword User's Manual, 'General card format').

Card by card (docs/export.md gives the equations and what is not carried):
- *NODE, *ELEMENT_SOLID (tets as N1 N2 N3 N4 N4 N4 N4 N4), one *PART per model part, heading =
  the part name, with *SECTION_SOLID ELFORM 10 (1-point tetrahedron; ELFORM 13, the nodal-pressure
  tetrahedron, for parts with nodal_pressure).
- neo_hookean and mooney_rivlin -> *MAT_HYPERELASTIC_RUBBER (MAT_077_H) with N = 0: C10 = mu/2
  (neo-Hookean) or C10 = c1, C01 = c2, PR the Poisson's ratio of the small-strain moduli, and one
  'Gi BETAi' card per Prony term (Gi = beta_i mu, BETAi = 1/tau_i).
- hyperfoam -> *MAT_HILL_FOAM (MAT_177): C1 = mu, B1 = 2, N = beta = nu/(1 - 2 nu), K the
  small-strain bulk modulus (contact stiffness only).
- each Hill muscle -> its own *PART, *MAT_SPRING_MUSCLE (MAT_S15) and *ELEMENT_DISCRETE on
  *SECTION_DISCRETE (DRO 0): LO the mesh length, FMAX, A = -(the set's A(t) curve, SFO =
  activation_scale), TL = -(f_a(lambda) curve, SFO = alpha), TV = SV = 1, FPE = 0 (the
  exponential passive law) with LMAX and KSH = C_PE.
- rigid bodies -> *SET_NODE_LIST_TITLE (title = body name) and *CONSTRAINED_NODAL_RIGID_BODY_INERTIA.
- joints -> a zero-length discrete beam (*ELEMENT_BEAM on *SECTION_BEAM ELFORM 6 with the joint
  frame as *DEFINE_COORDINATE_SYSTEM) between two new nodes at the joint origin, one on each
  body: *MAT_LINEAR_ELASTIC_DISCRETE_BEAM (MAT_066) for linear joints, *MAT_NONLINEAR_ELASTIC_
  DISCRETE_BEAM (MAT_067) with force-deflection curves where tension and compression differ.
- skin on mattress -> *SET_SEGMENT x2 and *CONTACT_AUTOMATIC_SURFACE_TO_SURFACE (FS = FD = mu,
  VDC = damping ratio in % of critical); the ground -> *RIGIDWALL_PLANAR (FRIC).
- gravity -> *LOAD_BODY_X/Y/Z; the mass damping of settling and breathing -> *DAMPING_GLOBAL with
  a curve; the selective mass scaling -> *CONTROL_TIMESTEP DT2MS < 0; *CONTROL_TERMINATION.
"""
from __future__ import annotations

import numpy as np

from .content import SPRING_END_MASS_KG, DeckContent, DeckJoint
from .text import header_lines, integer, real

MUSCLE_ID0 = 100_000   # muscle i: PID = MID = MUSCLE_ID0 + i + 1
DAMPER_ID = 99_999     # the muscles' parallel dampers (when damping_N_s_m > 0)
JOINT_ID0 = 200_000    # joint j: SECID = PID = MID = JOINT_ID0 + j + 1; CID = j + 1
BODY_ID0 = 300_000     # body b: the nodal rigid body's PID = BODY_ID0 + b + 1; its node set SID = b + 1
SEC_TET, SEC_TET_NODAL, SEC_MUSCLE, SEC_DAMPER = 1, 2, 3, 4
LC_GRAVITY, LC_DAMPING, LC_ACTIVATION0, LC_TL0, LC_JOINT0 = 1, 2, 10, 100, 1000
BEAM_VOLUME_M3, BEAM_INERTIA_KG_M2, BEAM_RHO = 1e-9, 1e-12, 1000.0  # the joints' negligible own mass
TL_STRETCH = np.linspace(0.0, 3.0, 151)  # [-] abscissae of the active force-length curve

CARRIED = [
    "nodes, tets, one *PART per model part (heading = part name)",
    "materials: neo_hookean, mooney_rivlin -> *MAT_HYPERELASTIC_RUBBER (MAT_077_H, Prony as Gi/BETAi); "
    "hyperfoam -> *MAT_HILL_FOAM (MAT_177)",
    "Hill muscles -> *MAT_SPRING_MUSCLE (MAT_S15) on *ELEMENT_DISCRETE, one part each; A(t) of each set "
    "as *DEFINE_CURVE_TITLE",
    "rigid bodies -> *CONSTRAINED_NODAL_RIGID_BODY_INERTIA (TM, XC-ZC, IXX-IZZ of the bone alone)",
    "joints -> zero-length discrete beams (ELFORM 6) with MAT_066 / MAT_067 in the joint frame",
    "skin-mattress contact with friction; ground -> *RIGIDWALL_PLANAR; gravity; mass damping; "
    "selective mass scaling",
]


def lsdyna_deck(content: DeckContent) -> tuple[str, dict]:
    """(the deck's text, its counts) for `content`."""
    w = _Deck(content)
    return w.text(), w.counts


def not_carried(content: DeckContent) -> list[str]:
    """What this deck cannot carry, for the header and the summary."""
    out = list(content.model_notes)
    if any(m.material.prony_terms for m in content.parts if m.material.kind == "hyperfoam"):
        out.append("Prony terms of hyperfoam parts (MAT_177 has no viscoelastic terms; the foam is elastic)")
    out.append("contact penalty: LS-DYNA's SOFT = 0 segment stiffness (SFSA = SFSB = 1), not the study's "
               "penalty_scale law")
    out.append("rigid bodies: TM and the inertia are the bone's own; the tissue lumped on the body's nodes is "
               "added by the solver from the tets' density (the $ line above each card gives the sum)")
    return out


class _Deck:
    """Builds the deck card by card (the module docstring gives the mapping)."""

    def __init__(self, content: DeckContent):
        self.c = content
        self.lines: list[str] = []
        self.curves: dict = {}      # dedupe key -> LCID of the MAT_067 curves
        self.curve_cards: list[str] = []
        self.n_curves = 0
        self.counts: dict = {}
        n = content.n_nodes
        self.joint_nodes = np.arange(n + 1, n + 1 + 2 * len(content.joints)).reshape(-1, 2)  # (n_joints, 2) NIDs

    # ------------------------------------------------------------------ primitives
    def kw(self, name: str, title: str | None = None) -> None:
        self.lines.append(name)
        if title is not None:
            self.lines.append(title[:80])

    def card(self, *fields) -> None:
        """One card of 10-character fields: int, float, None (blank) or a ready string."""
        out = []
        for f in fields:
            if f is None:
                out.append(" " * 10)
            elif isinstance(f, str):
                out.append(f.rjust(10))
            elif isinstance(f, (int, np.integer)):
                out.append(integer(f))
            else:
                out.append(real(f))
        self.lines.append("".join(out))

    def comment(self, text: str) -> None:
        self.lines.append(f"$ {text}")

    def curve(self, lcid: int, title: str, x, y, sfo: float = 1.0, into=None) -> None:
        """*DEFINE_CURVE_TITLE: card 1 LCID SIDR SFA SFO, then (A1, O1) pairs of 20 characters."""
        lines = self.lines if into is None else into
        lines += ["*DEFINE_CURVE_TITLE", title[:80],
                  integer(lcid) + integer(0) + real(1.0) + real(sfo) + real(0.0) + real(0.0)]
        lines += [real(a, 20) + real(o, 20) for a, o in zip(x, y)]
        self.n_curves += 1

    # ------------------------------------------------------------------ the deck
    def text(self) -> str:
        c = self.c
        for line in header_lines(c, "LS-DYNA keyword (OpenRadioss reads it too)", CARRIED, not_carried(c)):
            self.lines.append(f"$ {line}".rstrip())
        self.kw("*KEYWORD")
        self.kw("*TITLE", f"taichi-thorax breathing model ({c.source.mesh_path.stem})")
        self.control()
        self.nodes()
        self.solids()
        self.muscles()
        self.bodies()
        self.joints()
        self.contact()
        self.lines += self.curve_cards
        self.kw("*END")
        self.counts.update(nodes=c.n_nodes + 2 * len(c.joints), tets=c.n_tets, parts=len(c.parts),
                           discrete_springs=c.springs.n, rigid_bodies=len(c.bodies), joints=len(c.joints),
                           curves=self.n_curves)
        return "\n".join(self.lines) + "\n"

    def control(self) -> None:
        t = self.c.timing
        self.comment(f"end of the breath: {t.t_end} s (settling until {t.t_settle} s)")
        self.kw("*CONTROL_TERMINATION")
        self.card(t.t_end)
        if t.target_dt is not None:
            self.comment(f"selective mass scaling: TSSFAC x |DT2MS| = the study's target step {t.target_dt} s")
            self.kw("*CONTROL_TIMESTEP")
            self.card(0.0, t.dt_safety, 0, 0.0, -t.target_dt / t.dt_safety)
        self.comment("gravity: LOAD_BODY gives the acceleration of the frame, so SF = -g (component)")
        for axis, g in zip("XYZ", t.gravity):
            if g != 0.0:
                self.kw(f"*LOAD_BODY_{axis}")
                self.card(LC_GRAVITY, -float(g))
        self.curve(LC_GRAVITY, "gravity multiplier", [0.0, t.t_end], [1.0, 1.0])
        self.comment("mass damping d(t) [1/s], f = -d m v: settling, then breathing")
        self.kw("*DAMPING_GLOBAL")
        self.card(LC_DAMPING, 0.0)
        eps = 1e-6
        self.curve(LC_DAMPING, "mass damping [1/s]", [0.0, t.t_settle, t.t_settle + eps, t.t_end],
                   [t.damping_settle, t.damping_settle, t.damping_breathe, t.damping_breathe])

    def nodes(self) -> None:
        c = self.c
        self.kw("*NODE")
        self.lines += [integer(i + 1, 8) + real(x, 16) + real(y, 16) + real(z, 16) + integer(0, 8) + integer(0, 8)
                       for i, (x, y, z) in enumerate(c.node_x)]
        if len(c.joints):
            self.comment("joint nodes: two per joint at its origin, one on each body")
            for j, jt in enumerate(c.joints):
                for nid in self.joint_nodes[j]:
                    x, y, z = jt.origin
                    self.lines.append(integer(nid, 8) + real(x, 16) + real(y, 16) + real(z, 16)
                                      + integer(0, 8) + integer(0, 8))
        if len(c.spring_end_nodes):
            self.comment(f"the study's lumped mass of the nodes only springs hold: {SPRING_END_MASS_KG} kg")
            self.kw("*ELEMENT_MASS")
            base = c.n_tets + 3 * c.springs.n + len(c.joints)
            for k, n in enumerate(c.spring_end_nodes):
                self.lines.append(integer(base + k + 1, 8) + integer(n + 1, 8) + real(SPRING_END_MASS_KG, 16))

    def solids(self) -> None:
        c = self.c
        if not c.parts:
            return
        nodal = any(p.material.uses_nodal_pressure for p in c.parts)
        self.kw("*SECTION_SOLID")
        self.card(SEC_TET, 10)
        if nodal:
            self.kw("*SECTION_SOLID")
            self.card(SEC_TET_NODAL, 13)
        for k, p in enumerate(c.parts):
            self.kw("*PART", p.name)
            self.card(k + 1, SEC_TET_NODAL if p.material.uses_nodal_pressure else SEC_TET, k + 1)
            self.material(k + 1, p.name, p.material)
        self.kw("*ELEMENT_SOLID")
        pid = np.zeros(c.n_tets, np.int64)
        for k, p in enumerate(c.parts):
            pid[p.tet_ids] = k + 1
        t = c.tet_nodes + 1
        self.lines += [integer(e + 1, 8) + integer(pid[e], 8) + integer(a, 8) + integer(b, 8) + integer(cc, 8)
                       + integer(d, 8) * 5 for e, (a, b, cc, d) in enumerate(t)]

    def material(self, mid: int, part: str, m) -> None:
        """One part's material card (module docstring)."""
        lam, mu = m.small_strain_lame()
        if m.kind in ("neo_hookean", "mooney_rivlin"):
            if m.kind == "neo_hookean":
                c10, c01, pr = mu / 2.0, 0.0, m.nu
            else:
                K = m.bulk_pa
                c10, c01, pr = m.c1_pa, m.c2_pa, (3 * K - 2 * mu) / (2 * (3 * K + mu))
            self.comment(f"{part}: {m.kind}, mu = {mu:.6g} Pa, K = {lam + 2 * mu / 3:.6g} Pa -> MAT_077_H "
                         f"C10 = {c10:.6g}, C01 = {c01:.6g}, PR = {pr:.6g}; Prony Gi = beta_i mu, BETAi = 1/tau_i")
            self.kw("*MAT_HYPERELASTIC_RUBBER")
            self.card(mid, m.rho_kg_m3, pr, 0)
            self.card(c10, c01, 0.0, 0.0, 0.0, 0.0)
            for term in m.prony_terms:
                self.card(term.beta * mu, 1.0 / term.tau_s)
        elif m.kind == "hyperfoam":
            n = max(m.beta, 1e-6)  # MAT_177 divides by N; nu = 0 is its limit N -> 0
            K = lam + 2.0 * mu / 3.0
            self.comment(f"{part}: hyperfoam mu = {mu:.6g} Pa, beta = {m.beta:.6g} -> MAT_177 C1 = mu, B1 = 2, "
                         f"N = beta, K = {K:.6g} Pa (contact only)")
            self.kw("*MAT_HILL_FOAM")
            self.card(mid, m.rho_kg_m3, K, n, 0.0, 0, 1, 0)
            self.card(mu, *([0.0] * 7))
            self.card(2.0, *([0.0] * 7))
            self.card(0.0, 0.0)
        else:  # pragma: no cover - a newly registered kind needs its mapping here
            raise ValueError(f"material kind {m.kind!r} of part {part!r} has no LS-DYNA mapping")

    def muscles(self) -> None:
        c, s = self.c, self.c.springs
        if not s.n:
            return
        t = c.timing
        self.comment(f"Hill muscles (model.muscles): F = A(t) FMAX TL(l/LO) + F_PE; A = activation_scale "
                     f"{t.activation_scale} x the set's A(t); TL = alpha x f_a; F_PE exponential (FPE = 0)")
        self.kw("*SECTION_DISCRETE")
        self.card(SEC_MUSCLE, 0)
        self.card(0.0, 0.0)
        for k, cv in enumerate(c.curves):
            self.curve(LC_ACTIVATION0 + k, f"A(t) {cv.name}", cv.curve_t, cv.curve_value, sfo=t.activation_scale,
                       into=self.curve_cards)
        fa = 1.25 * np.exp(-(((TL_STRETCH - 1.0) / s.C_sh) ** 2))
        alphas = sorted({float(a) for a in s.spring_alpha})
        tl = {a: LC_TL0 + i for i, a in enumerate(alphas)}
        for a, lcid in tl.items():
            self.curve(lcid, f"alpha x f_a(stretch) alpha {a:.6g}", TL_STRETCH, fa, sfo=a, into=self.curve_cards)
        for i in range(s.n):
            pid = MUSCLE_ID0 + i + 1
            name = s.set_names[s.spring_set[i]]
            self.kw("*PART", f"{name} {i} space {int(s.spring_space[i])}")
            self.card(pid, SEC_MUSCLE, pid)
            self.kw("*MAT_SPRING_MUSCLE")
            self.card(pid, float(s.spring_rest_length[i]), 1.0, 1.0, -(LC_ACTIVATION0 + int(s.spring_set[i])),
                      s.F_max, -tl[float(s.spring_alpha[i])], 1.0)
            self.card(0.0, s.lmax, s.C_PE)
        self.kw("*ELEMENT_DISCRETE")
        for i, (a, b) in enumerate(s.spring_nodes + 1):
            self.lines.append(integer(c.n_tets + i + 1, 8) + integer(MUSCLE_ID0 + i + 1, 8) + integer(a, 8)
                              + integer(b, 8) + integer(0, 8) + real(1.0, 16) + integer(0, 8) + real(0.0, 16))
        if s.damping > 0:
            self.comment(f"the muscles' parallel dampers: {s.damping} N s/m each")
            self.kw("*SECTION_DISCRETE")
            self.card(SEC_DAMPER, 0)
            self.card(0.0, 0.0)
            self.kw("*PART", "muscle dampers")
            self.card(DAMPER_ID, SEC_DAMPER, DAMPER_ID)
            self.kw("*MAT_DAMPER_VISCOUS")
            self.card(DAMPER_ID, s.damping)
            self.kw("*ELEMENT_DISCRETE")
            for i, (a, b) in enumerate(s.spring_nodes + 1):
                self.lines.append(integer(c.n_tets + s.n + i + 1, 8) + integer(DAMPER_ID, 8) + integer(a, 8)
                                  + integer(b, 8) + integer(0, 8) + real(1.0, 16) + integer(0, 8) + real(0.0, 16))

    def bodies(self) -> None:
        c = self.c
        index = {b.name: k for k, b in enumerate(c.bodies)}
        extra: dict[int, list[int]] = {k: [] for k in range(len(c.bodies))}
        for j, jt in enumerate(c.joints):
            extra[index[jt.body_a]].append(int(self.joint_nodes[j, 0]))
            if jt.body_b is not None:
                extra[index[jt.body_b]].append(int(self.joint_nodes[j, 1]))
        for k, b in enumerate(c.bodies):
            nids = [int(n) + 1 for n in b.body_nodes] + extra[k]
            self.kw("*SET_NODE_LIST_TITLE", b.name)
            self.card(k + 1, 0.0, 0.0, 0.0, 0.0)
            for i in range(0, len(nids), 8):
                self.card(*nids[i:i + 8])
            self.comment(f"{b.name}: bone {b.mass:.6g} kg; with the tissue lumped on its nodes "
                         f"{b.mass_with_nodes:.6g} kg at ({', '.join(f'{v:.6g}' for v in b.com_with_nodes)}) m")
            self.kw("*CONSTRAINED_NODAL_RIGID_BODY_INERTIA")
            self.card(BODY_ID0 + k + 1, 0, k + 1, 0)
            self.card(*[float(v) for v in b.com], b.mass, 0, 0)
            I = b.inertia
            self.card(I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2])
            self.card(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            if b.clamped:
                self.comment(f"{b.name} is clamped (bodies.clamped)")
                self.kw("*BOUNDARY_SPC_SET")
                self.card(k + 1, 0, 1, 1, 1, 1, 1, 1)

    def joints(self) -> None:
        c = self.c
        if not c.joints:
            return
        self.comment("joints: zero-length discrete beams; local r, s, t = the rows of the joint frame; "
                     "translations [N/m], rotations [N m/rad]; dampers [N s/m], [N m s/rad]")
        for j, jt in enumerate(c.joints):
            jid = JOINT_ID0 + j + 1
            o, e = jt.origin, jt.axes
            self.kw("*DEFINE_COORDINATE_SYSTEM")
            self.card(j + 1, *[float(v) for v in o], *[float(v) for v in o + e[0]], 0)
            self.card(*[float(v) for v in o + e[1]])
            self.kw("*SECTION_BEAM")
            self.card(jid, 6, 0.0, 0, 0.0, 2.0, 0.0)
            self.card(BEAM_VOLUME_M3, BEAM_INERTIA_KG_M2, j + 1, 0.0, 0.0, 0.0, 0.0, 0.0)
            self.kw("*PART", f"joint {jt.name} ({jt.kind}): {jt.body_a} - {jt.body_b or 'ground'}")
            self.card(jid, jid, jid)
            self.joint_material(jid, jt)
        self.kw("*ELEMENT_BEAM")
        base = c.n_tets + 2 * c.springs.n
        for j in range(len(c.joints)):
            a, b = self.joint_nodes[j]
            self.lines.append(integer(base + j + 1, 8) + integer(JOINT_ID0 + j + 1, 8) + integer(a, 8) + integer(b, 8)
                              + integer(0, 8) * 6)
        ground = [j for j, jt in enumerate(c.joints) if jt.body_b is None]
        if ground:
            self.comment("joints to the ground: their second node is held")
            self.kw("*BOUNDARY_SPC_NODE")
            for j in ground:
                self.card(int(self.joint_nodes[j, 1]), 0, 1, 1, 1, 1, 1, 1)

    def joint_material(self, mid: int, jt: DeckJoint) -> None:
        if jt.linear:
            self.kw("*MAT_LINEAR_ELASTIC_DISCRETE_BEAM")
            self.card(mid, BEAM_RHO, *[float(v) for v in jt.k_pos])
            self.card(*[float(v) for v in jt.c])
            self.card(*([0.0] * 6))
            return
        from ..model.bodies import joint_dof_force, stiffening_table

        ids = []
        for d in range(6):
            qmax = 0.05 if d < 3 else 1.0  # [m], [rad]: beyond, LS-DYNA extrapolates the last segment
            knots = [] if jt.tables[d] is None else [float(q) for q in jt.tables[d][:, 0] if q < qmax]
            q = np.unique(np.r_[-qmax, [-k for k in knots], 0.0, knots, qmax])
            table = None if jt.tables[d] is None else stiffening_table(jt.tables[d])
            f, _ = joint_dof_force(q, float(jt.k_pos[d]), float(jt.k_neg[d]), table)
            ids.append(self.joint_curve(f"joint force-deflection DOF {d}", q, f))
        damp = [self.joint_curve(f"joint damper DOF {d}", [-1.0, 0.0, 1.0], [-float(jt.c[d]), 0.0, float(jt.c[d])])
                for d in range(6)]
        self.kw("*MAT_NONLINEAR_ELASTIC_DISCRETE_BEAM")
        self.card(mid, BEAM_RHO, *ids)
        self.card(*damp)
        for _ in range(3):
            self.card(*([0.0] * 6))

    def joint_curve(self, title: str, x, y) -> int:
        """LCID of a MAT_067 curve, one per distinct set of points."""
        key = (tuple(np.round(np.asarray(x, float), 15)), tuple(np.round(np.asarray(y, float), 9)))
        if key not in self.curves:
            lcid = LC_JOINT0 + len(self.curves)
            self.curves[key] = lcid
            self.curve(lcid, title, x, y, into=self.curve_cards)
        return self.curves[key]

    def contact(self) -> None:
        c = self.c
        nb = len(c.bodies)
        if c.contact is not None:
            ct = c.contact
            self.comment(f"skin on the mattress top: Coulomb friction {ct.mu}, contact damping "
                         f"{100 * ct.damping_ratio:g} % of critical")
            for sid, title, tris in ((1, "skin", ct.skin_tris), (2, "mattress_top", ct.mattress_tris)):
                self.kw("*SET_SEGMENT_TITLE", title)
                self.card(sid, 0.0, 0.0, 0.0, 0.0)
                for a, b, d in tris + 1:
                    self.card(int(a), int(b), int(d), int(d))
            self.kw("*CONTACT_AUTOMATIC_SURFACE_TO_SURFACE")
            self.card(1, 2, 0, 0, 0, 0, 0, 0)
            self.card(ct.mu, ct.mu, 0.0, 0.0, 100.0 * ct.damping_ratio, 0, 0.0, 1e20)
            self.card(1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0)
        if c.ground is not None:
            g = c.ground
            self.comment(f"the rigid ground under the mattress: X = {g.x:.6g} m, normal +X, friction {g.mu}")
            nids = [int(n) + 1 for n in g.nodes]
            self.kw("*SET_NODE_LIST_TITLE", "mattress_bottom")
            self.card(nb + 1, 0.0, 0.0, 0.0, 0.0)
            for i in range(0, len(nids), 8):
                self.card(*nids[i:i + 8])
            self.kw("*RIGIDWALL_PLANAR")
            self.card(nb + 1, 0, 0, 0.0, 0.0, 1e20, 1.0)
            # FRIC: 0 < FRIC < 1 is Coulomb's coefficient, 1 no sliding (a coefficient >= 1 sticks anyway)
            self.card(g.x, 0.0, 0.0, g.x + 1.0, 0.0, 0.0, min(g.mu, 1.0), 0.0)
