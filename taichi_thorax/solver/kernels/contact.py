"""Body-to-body node-to-surface penalty contact with Coulomb friction, and its broad phase.

The physics (penalty stiffness from the local element stiffness, the two-pass symmetric scheme,
the time step) is documented in `taichi_thorax.model.contact`; this module holds the kernels.

Broad phase (`BroadPhase`): a uniform spatial hash of the slave nodes. Each slave node falls in
one cell (cell size about one inflated triangle box); a counting sort over a power-of-two hash
table (at least 2 x n_slave buckets, hash of the integer cell coordinates) lays the slaves out
bucket by bucket. Each master triangle, in parallel, then walks the cells its box inflated by
r = margin + depth_max + edge_tolerance * (longest edge + margin) overlaps and appends to the
candidate list of every slave of the right target surface that lies in that box (a slave is
taken only from its own cell, so hash collisions never duplicate a pair). The candidate set is
exactly {(slave, triangle): slave inside the inflated box}, which `tests/contact` checks against
a brute-force numpy search.

Validity: a node in contact lies within depth_max + edge_tolerance x edge of its triangle, so the
list holds every contact as long as no surface node has moved more than margin / 2 since the
build. `BodyContact` checks that (max displacement of every surface node since the build) every
`rebuild_check_every` steps (default every step, one small reduction) and rebuilds when it fails;
so the pair list is refreshed as often as the motion needs and no more (a settled body rebuilds
almost never).

Narrow phase (`BodyContact._narrow`), per slave node in parallel: over its candidates, the
projection on each triangle's plane; among the triangles whose projection holds the node
(barycentric >= -edge_tolerance), the nearest plane (smallest |gap|, ties by triangle index)
decides: the node is in contact when it is behind that face by 0 < d < depth_max. Taking the
nearest face first, whichever its side, is what keeps a node just outside a convex edge (e.g. a
mattress node under the rim of the body) from being caught by the side face it is "behind". Force on the slave f = f_n n + f_t, with
f_n = max(k d - c v_n, 0) (c = 2 zeta sqrt(k m_eff)) and f_t from the elastic stick spring of
the slave (stiffness k_t = ratio x k) returned to the Coulomb cone mu f_n
(`walls.coulomb_return_map`); the master nodes take -w_j f (barycentric w, atomics).

Energy: stored = k d^2 / 2 + k_t |u|^2 / 2 (measured); damping dissipates (k d - f_n) v_n dt per
step; friction dissipates the work of the trapezoidal stick force on the spring increment less
the change of the spring's energy (zero while sticking, mu f_n x slip while sliding), and the
spring's energy when the node leaves contact.
"""

import math

import numpy as np
import taichi as ti

from ...model.contact import ContactModel
from ..errors import BlowUp
from ..term import Term
from .walls import coulomb_return_map

_HASH = (73856093, 19349663, 83492791)
# A triangle whose inflated box spans more hash cells than this along an axis is not a surface of
# the model any more but one that has blown up (cells are about one triangle box wide): its cell
# loop would run for hours, so the build flags it and `BroadPhase.build` raises BlownUpSurface
# instead, which the solver reports as its InstabilityError (Solver.instability).
MAX_CELL_SPAN = 64


@ti.func
def _cell_of(x, inv_cell):
    return ti.Vector([ti.cast(ti.floor(x[0] * inv_cell), ti.i32), ti.cast(ti.floor(x[1] * inv_cell), ti.i32),
                      ti.cast(ti.floor(x[2] * inv_cell), ti.i32)])


@ti.func
def _hash(i, j, k, mask):
    h = (ti.cast(i, ti.u32) * ti.u32(_HASH[0])) ^ (ti.cast(j, ti.u32) * ti.u32(_HASH[1])) \
        ^ (ti.cast(k, ti.u32) * ti.u32(_HASH[2]))
    return ti.cast(h & ti.cast(mask, ti.u32), ti.i32)


def tri_search_radius(depth_max, max_edge, margin, edge_tolerance):
    """Inflation r [m] of a triangle's box in the broad phase (numpy twin of the kernel's)."""
    return margin + depth_max + edge_tolerance * (max_edge + margin)


class BlownUpSurface(BlowUp):
    """A contact surface triangle has non-finite or runaway coordinates (the run blew up)."""

    def __init__(self, tri: int, nodes, x):
        self.tri = int(tri)
        super().__init__(f"contact triangle {self.tri} (nodes {[int(n) for n in nodes]}) is non-finite or spans "
                         f"more than {MAX_CELL_SPAN} broad-phase cells (node positions "
                         f"{np.asarray(x).tolist()} m)", nodes)


@ti.data_oriented
class BroadPhase:
    """Spatial hash of slave nodes queried by inflated triangle boxes; candidates in Taichi fields.

    x: a node position field (n, 3) f32 [m], or with `u` the reference positions (State.node_x0)
    and u the displacement field (State.node_u, any float type): positions x + u;
    slave_node, slave_target (n_slave,) i32;
    tri_nodes (n_tri, 3) i32; tri_surface (n_tri,) i32; tri_depth_max (n_tri,) f32 [m];
    margin [m]; edge_tolerance [-]; max_candidates per slave; cell_size [m] (default: the mean
    inflated triangle box edge at the current positions, fixed afterwards).
    """

    def __init__(self, x, slave_node, slave_target, tri_nodes, tri_surface, tri_depth_max, margin: float,
                 edge_tolerance: float, max_candidates: int = 32, cell_size: float | None = None, u=None):
        self.x, self.u = x, u
        self._has_u = u is not None  # compile-time branch of `_x`
        self.n_slave, self.n_tri = int(len(slave_node)), int(len(tri_nodes))
        self.max_candidates = int(max_candidates)
        self.margin, self.edge_tolerance = float(margin), float(edge_tolerance)
        ns, nt = max(self.n_slave, 1), max(self.n_tri, 1)
        self.table_size = 1 << max(4, int(math.ceil(math.log2(2 * ns))))
        self.slave_node = ti.field(ti.i32, shape=ns)
        self.slave_target = ti.field(ti.i32, shape=ns)
        self.tri_nodes = ti.Vector.field(3, ti.i32, shape=nt)
        self.tri_surface = ti.field(ti.i32, shape=nt)
        self.tri_depth_max = ti.field(ti.f32, shape=nt)
        self.slave_cell = ti.Vector.field(3, ti.i32, shape=ns)
        self.slave_hash = ti.field(ti.i32, shape=ns)
        self.cell_count = ti.field(ti.i32, shape=self.table_size)
        self.cell_start = ti.field(ti.i32, shape=self.table_size)
        self.cell_fill = ti.field(ti.i32, shape=self.table_size)
        self.cell_items = ti.field(ti.i32, shape=ns)
        self.cand = ti.field(ti.i32, shape=(ns, self.max_candidates))
        self.cand_count = ti.field(ti.i32, shape=ns)
        self.max_count = ti.field(ti.i32, shape=())
        self.bad_tri = ti.field(ti.i32, shape=())  # smallest blown-up triangle id (n_tri if none)
        if self.n_slave:
            self.slave_node.from_numpy(np.asarray(slave_node, np.int32))
            self.slave_target.from_numpy(np.asarray(slave_target, np.int32))
        if self.n_tri:
            self.tri_nodes.from_numpy(np.asarray(tri_nodes, np.int32))
            self.tri_surface.from_numpy(np.asarray(tri_surface, np.int32))
            self.tri_depth_max.from_numpy(np.asarray(tri_depth_max, np.float32))
        if cell_size is None:
            xs = self.positions()[np.asarray(tri_nodes, np.int64)]
            ext = (xs.max(axis=1) - xs.min(axis=1)).max(axis=1)
            edge = np.linalg.norm(xs[:, [1, 2, 0]] - xs, axis=2).max(axis=1)
            r = tri_search_radius(np.asarray(tri_depth_max, np.float64), edge, self.margin, self.edge_tolerance)
            cell_size = float(np.mean(ext + 2 * r)) if len(ext) else 1.0
        self.cell_size = float(cell_size)
        self.n_builds = 0

    def positions(self) -> np.ndarray:
        """(n, 3) f64 [m] the positions the broad phase sees."""
        x = self.x.to_numpy().astype(np.float64)
        return x if self.u is None else x + self.u.to_numpy().astype(np.float64)

    @ti.func
    def _x(self, i):
        r = self.x[i]
        if ti.static(self._has_u):
            r = self.x[i] + ti.cast(self.u[i], ti.f32)
        return r

    @ti.kernel
    def _build(self, inv_cell: ti.f32, margin: ti.f32, tol: ti.f32) -> ti.i32:
        mask = self.table_size - 1
        for h in range(self.table_size):
            self.cell_count[h] = 0
            self.cell_fill[h] = 0
        for s in range(self.n_slave):
            c = _cell_of(self._x(self.slave_node[s]), inv_cell)
            h = _hash(c[0], c[1], c[2], mask)
            self.slave_cell[s] = c
            self.slave_hash[s] = h
            ti.atomic_add(self.cell_count[h], 1)
        acc = 0
        ti.loop_config(serialize=True)
        for h in range(self.table_size):
            self.cell_start[h] = acc
            acc += self.cell_count[h]
        for s in range(self.n_slave):
            h = self.slave_hash[s]
            self.cell_items[self.cell_start[h] + ti.atomic_add(self.cell_fill[h], 1)] = s
            self.cand_count[s] = 0
        for t in range(self.n_tri):
            tn = self.tri_nodes[t]
            xa, xb, xc = self._x(tn[0]), self._x(tn[1]), self._x(tn[2])
            emax = ti.max((xb - xa).norm(), (xc - xb).norm(), (xa - xc).norm())
            r = margin + self.tri_depth_max[t] + tol * (emax + margin)
            lo = ti.min(xa, xb, xc) - r
            hi = ti.max(xa, xb, xc) + r
            # tested in floats, before the cast to cell indices overflows; inf (and inf - inf = NaN) by
            # the exponent bits, since comparisons are not reliable under fast-math. A NaN vertex
            # needs no test here: fast-math min/max drop it, and the solver's NaN check stops the run.
            total = lo.sum() + hi.sum()
            if ((ti.bit_cast(total, ti.i32) & 0x7F800000) == 0x7F800000 or ti.abs(total) > 1e30
                    or (hi - lo).max() * inv_cell > MAX_CELL_SPAN):
                ti.atomic_min(self.bad_tri[None], t)
                continue
            clo = _cell_of(lo, inv_cell)
            chi = _cell_of(hi, inv_cell)
            surf = self.tri_surface[t]
            for i in range(clo[0], chi[0] + 1):
                for j in range(clo[1], chi[1] + 1):
                    for k in range(clo[2], chi[2] + 1):
                        h = _hash(i, j, k, mask)
                        for q in range(self.cell_start[h], self.cell_start[h] + self.cell_count[h]):
                            s = self.cell_items[q]
                            c = self.slave_cell[s]
                            if c[0] == i and c[1] == j and c[2] == k and self.slave_target[s] == surf:
                                p = self._x(self.slave_node[s])
                                if (p[0] >= lo[0] and p[1] >= lo[1] and p[2] >= lo[2] and p[0] <= hi[0]
                                        and p[1] <= hi[1] and p[2] <= hi[2]):
                                    slot = ti.atomic_add(self.cand_count[s], 1)
                                    if slot < self.max_candidates:
                                        self.cand[s, slot] = t
        self.max_count[None] = 0
        for s in range(self.n_slave):
            ti.atomic_max(self.max_count[None], self.cand_count[s])
        return self.max_count[None]

    def build(self) -> int:
        """Rebuild the candidate lists at the current positions; returns the largest candidate count
        (more than max_candidates means some were dropped)."""
        self.n_builds += 1
        if self.n_slave == 0 or self.n_tri == 0:
            return 0
        self.bad_tri[None] = self.n_tri
        worst = int(self._build(1.0 / self.cell_size, self.margin, self.edge_tolerance))
        bad = int(self.bad_tri[None])
        if bad < self.n_tri:
            nodes = self.tri_nodes.to_numpy()[bad]
            raise BlownUpSurface(bad, nodes, self.positions()[nodes])
        return worst

    def candidates(self) -> list[set[int]]:
        """Candidate triangle ids per slave entry (numpy, for tests and diagnostics)."""
        cnt = np.minimum(self.cand_count.to_numpy()[: self.n_slave], self.max_candidates)
        cand = self.cand.to_numpy()[: self.n_slave]
        return [set(cand[s, : cnt[s]].tolist()) for s in range(self.n_slave)]


def brute_force_candidates(node_x, slave_node, slave_target, tri_nodes, tri_surface, tri_depth_max,
                           margin, edge_tolerance) -> list[set[int]]:
    """The broad phase's pair set by brute force (numpy, O(n_slave n_tri)): for each slave entry,
    the triangles of its target surface whose inflated box (`tri_search_radius`) contains it."""
    x = np.asarray(node_x, np.float64)
    p = x[np.asarray(tri_nodes, np.int64)]
    edge = np.linalg.norm(p[:, [1, 2, 0]] - p, axis=2).max(axis=1)
    r = tri_search_radius(np.asarray(tri_depth_max, np.float64), edge, margin, edge_tolerance)
    lo = p.min(axis=1) - r[:, None]
    hi = p.max(axis=1) + r[:, None]
    out = []
    for s, i in enumerate(slave_node):
        inside = np.all((x[i] >= lo) & (x[i] <= hi), axis=1) & (tri_surface == slave_target[s])
        out.append(set(np.flatnonzero(inside).tolist()))
    return out


@ti.data_oriented
class BodyContact(Term):
    """The body-contact force term of `Solver` (see the module and `model.contact` docs), built
    by the solver from its TermContext and a `ContactModel`:
    `Solver(model, terms=[lambda ctx: BodyContact(ctx, contact_model)])`.
    """

    name = "contact"

    def __init__(self, ctx, contact: ContactModel):
        self.ctx = ctx
        self.mf, self.st = ctx.mf, ctx.state
        self.cm = contact
        cfg = contact.config
        self.cfg = cfg
        self.n_slave, self.n_tri = contact.n_slave, contact.n_tri
        self.n_surfaces = len(contact.surface_names)
        self.n_cnodes = int(len(contact.contact_nodes))
        ns, nt, nc = max(self.n_slave, 1), max(self.n_tri, 1), max(self.n_cnodes, 1)
        f32 = ti.f32
        self.slave_node = ti.field(ti.i32, shape=ns)
        self.slave_surface = ti.field(ti.i32, shape=ns)
        self.slave_area = ti.field(f32, shape=ns)
        self.slave_kpa = ti.field(f32, shape=ns)
        self.tri_nodes = ti.Vector.field(3, ti.i32, shape=nt)
        self.tri_surface = ti.field(ti.i32, shape=nt)
        self.tri_kpa = ti.field(f32, shape=nt)
        self.tri_depth_max = ti.field(f32, shape=nt)
        self.contact_nodes = ti.field(ti.i32, shape=nc)
        self.x_build = ti.Vector.field(3, f32, shape=nc)       # [m] positions at the last build
        # State of the contact (history and last-step outputs).
        self.slave_u = ti.Vector.field(3, f32, shape=ns)       # [m] stick spring (friction history)
        self.slave_k = ti.field(f32, shape=ns)                 # [N/m] penalty of the last step
        self.slave_gap = ti.field(f32, shape=ns)               # [m] penetration (0 if none)
        self.slave_fn = ti.field(f32, shape=ns)                # [N] normal force
        self.slave_tri = ti.field(ti.i32, shape=ns)            # active triangle (-1 none)
        self.node_fn = ti.field(f32, shape=max(self.mf.n_nodes, 1))  # [N] normal force per node
        self.surface_force = ti.Vector.field(3, ti.f64, shape=max(self.n_surfaces, 1))  # [N] on surface
        self.e_stored = ti.field(ti.f64, shape=())             # [J] measured
        self.e_damping = ti.field(ti.f64, shape=())            # [J] accumulated
        self.e_friction = ti.field(ti.f64, shape=())           # [J] accumulated
        self.max_disp2 = ti.field(f32, shape=())
        if self.n_slave:
            for name in ("slave_node", "slave_surface", "slave_area", "slave_kpa"):
                getattr(self, name).from_numpy(getattr(contact, name))
        if self.n_tri:
            for name in ("tri_nodes", "tri_surface", "tri_kpa", "tri_depth_max"):
                getattr(self, name).from_numpy(getattr(contact, name))
        if self.n_cnodes:
            self.contact_nodes.from_numpy(contact.contact_nodes)
        self.slave_tri.fill(-1)
        self.broad = BroadPhase(self.st.node_x0, contact.slave_node, contact.slave_target, contact.tri_nodes,
                                contact.tri_surface, contact.tri_depth_max, contact.margin,
                                cfg.edge_tolerance, cfg.max_candidates, u=self.st.node_u)
        self._need_build = True
        self._steps_since_check = 0
        self.max_candidates_seen = 0

    # ------------------------------------------------------------- broad phase upkeep
    @ti.kernel
    def _snapshot(self):
        for c in range(self.n_cnodes):
            self.x_build[c] = self.st.x(self.contact_nodes[c])

    @ti.kernel
    def _max_displacement2(self) -> ti.f32:
        self.max_disp2[None] = 0.0
        ti.loop_config(serialize=True)  # a cheap pass over the contact nodes, every step: no thread-pool dispatch
        for c in range(self.n_cnodes):
            ti.atomic_max(self.max_disp2[None], (self.st.x(self.contact_nodes[c]) - self.x_build[c]).norm_sqr())
        return self.max_disp2[None]

    def rebuild(self) -> None:
        """Rebuild the broad phase now. Raises BlownUpSurface (a BlowUp, which the solver reports as
        its InstabilityError) when a surface has blown up, and when a slave has more candidates
        than it can keep: a BlowUp too if the solver's checks find the run has blown up, else a
        RuntimeError that names the config keys."""
        worst = self.broad.build()
        self._snapshot()
        self._need_build = False
        self.max_candidates_seen = max(self.max_candidates_seen, worst)
        if worst > self.cfg.max_candidates:
            m = self.ctx.model
            if not np.isfinite(self.ctx.displacements()).all() or int(self.st.bad_tet[None]) < m.n_tets:
                raise BlowUp(f"a contact node has {worst} candidate triangles")
            raise RuntimeError(f"body contact: a slave node has {worst} candidate triangles, more than "
                               f"max_candidates = {self.cfg.max_candidates}; raise contact.max_candidates "
                               "or lower contact.search_margin_m")

    def _update_broad_phase(self) -> None:
        if self._need_build:
            self.rebuild()
            return
        self._steps_since_check += 1
        if self._steps_since_check >= self.cfg.rebuild_check_every:
            self._steps_since_check = 0
            if float(self._max_displacement2()) > (0.5 * self.cm.margin) ** 2:
                self.rebuild()

    # ------------------------------------------------------------- the term protocol
    def apply(self, dt: float, measure: bool) -> None:
        """Add the contact forces of this step into state.node_f."""
        if self.n_slave == 0 or self.n_tri == 0:
            return
        self._update_broad_phase()
        if measure:
            self.e_stored[None] = 0.0
        c = self.cfg
        self._clear()
        self._narrow(dt, c.penalty_scale, c.tangent_stiffness_ratio, c.damping_ratio, c.mu, c.edge_tolerance,
                     measure)

    @ti.kernel
    def _clear(self):
        ti.loop_config(serialize=True)
        for c in range(self.n_cnodes):
            self.node_fn[self.contact_nodes[c]] = 0.0
        ti.loop_config(serialize=True)
        for s in range(self.n_surfaces):
            self.surface_force[s] = ti.Vector([0.0, 0.0, 0.0], ti.f64)

    @ti.kernel
    def _narrow(self, dt: ti.f32, s_pen: ti.f32, kt_ratio: ti.f32, zeta: ti.f32, mu: ti.f32, tol: ti.f32,
                measure: ti.template()):
        for s in range(self.n_slave):
            i = self.slave_node[s]
            best_t = -1
            best_g = 0.0
            best_n = ti.Vector([0.0, 0.0, 0.0])
            best_w = ti.Vector([0.0, 0.0, 0.0])
            n_cand = ti.min(self.broad.cand_count[s], self.broad.max_candidates)
            for q in range(n_cand):
                t = self.broad.cand[s, q]
                tn = self.tri_nodes[t]
                if tn[0] != i and tn[1] != i and tn[2] != i:
                    # in the frame of the triangle's first node (State.dx keeps the gap's precision)
                    xb, xc, x = self.st.dx(tn[0], tn[1]), self.st.dx(tn[0], tn[2]), self.st.dx(tn[0], i)
                    cr = xb.cross(xc)
                    a2 = cr.norm()
                    if a2 > 1e-20:
                        nrm = cr / a2
                        g = x.dot(nrm)  # signed gap: < 0 behind the face
                        p = x - g * nrm
                        wa = (xb - p).cross(xc - p).dot(nrm) / a2
                        wb = (xc - p).cross(-p).dot(nrm) / a2
                        wc = 1.0 - wa - wb
                        if wa >= -tol and wb >= -tol and wc >= -tol:
                            ag = ti.abs(g)
                            if best_t < 0 or ag < ti.abs(best_g) or (ag == ti.abs(best_g) and t < best_t):
                                best_t = t
                                best_g = g
                                best_n = nrm
                                best_w = ti.Vector([wa, wb, wc])
            # the nearest face decides: in contact only when the node is behind it, not too deep
            best_d = -best_g
            if best_t >= 0:
                if best_d <= 0.0 or best_d >= self.tri_depth_max[best_t]:
                    best_t = -1
            u_old = self.slave_u[s]
            k_old = self.slave_k[s]
            if best_t >= 0:
                tn = self.tri_nodes[best_t]
                w = ti.max(best_w, 0.0)
                w = w / w.sum()
                nrm = best_n
                k = s_pen * self.slave_area[s] * ti.min(self.slave_kpa[s], self.tri_kpa[best_t])
                kt = kt_ratio * k
                m_s = self.mf.node_mass[i]
                m_m = w[0] * self.mf.node_mass[tn[0]] + w[1] * self.mf.node_mass[tn[1]] + w[2] * self.mf.node_mass[tn[2]]
                m_eff = m_s
                if m_m > 0.0:
                    m_eff = m_s * m_m / (m_s + m_m)
                cdamp = 2.0 * zeta * ti.sqrt(k * m_eff)
                v_m = (w[0] * self.st.node_v[tn[0]] + w[1] * self.st.node_v[tn[1]] + w[2] * self.st.node_v[tn[2]])
                v_rel = self.st.node_v[i] - v_m
                vn = v_rel.dot(nrm)
                fn = ti.max(k * best_d - cdamp * vn, 0.0)
                u_proj = u_old - u_old.dot(nrm) * nrm
                u_trial = u_proj + (v_rel - vn * nrm) * dt
                ft, u, slip = coulomb_return_map(u_trial, kt, fn, mu)
                f = fn * nrm + ft
                self.st.node_f[i] += f
                for a in ti.static(range(3)):
                    self.st.node_f[tn[a]] -= w[a] * f
                    self.node_fn[tn[a]] += w[a] * fn
                self.node_fn[i] += fn
                f64 = ti.cast(f, ti.f64)
                self.surface_force[self.slave_surface[s]] += f64
                self.surface_force[self.tri_surface[best_t]] -= f64
                self.e_damping[None] += ti.cast((k * best_d - fn) * vn * dt, ti.f64)
                # friction work over the step with the trapezoidal force -kt (u_proj + u) / 2 on the
                # spring increment, less the change of the spring's energy (0 in stick, cap x slip
                # in steady sliding), plus what re-projecting on the turned tangent plane removed
                lost = 0.5 * kt * (u_proj + u).dot(u_trial - u_proj) - 0.5 * kt * (u.norm_sqr() - u_proj.norm_sqr()) \
                    + 0.5 * k_old * (u_old.norm_sqr() - u_proj.norm_sqr())
                self.e_friction[None] += ti.cast(lost, ti.f64)
                self.slave_u[s] = u
                self.slave_k[s] = kt
                self.slave_gap[s] = best_d
                self.slave_fn[s] = fn
                self.slave_tri[s] = best_t
                if ti.static(measure):
                    self.e_stored[None] += ti.cast(0.5 * k * best_d * best_d + 0.5 * kt * u.norm_sqr(), ti.f64)
            else:
                # release: the stick spring's energy (if any) is lost to friction
                self.e_friction[None] += ti.cast(0.5 * k_old * u_old.norm_sqr(), ti.f64)
                self.slave_u[s] = ti.Vector([0.0, 0.0, 0.0])
                self.slave_k[s] = 0.0
                self.slave_gap[s] = 0.0
                self.slave_fn[s] = 0.0
                self.slave_tri[s] = -1

    def stable_dt(self) -> float:
        """Critical step [s] of the contact nodes with their elements and the contact springs
        (before the solver's safety factor): ContactModel.dt_rest, scaled down with the elements'
        current shapes as the solver's own element estimate shrinks (min(1, now / rest))."""
        dt = self.cm.dt_rest
        if self.ctx.model.n_tets and math.isfinite(self.cm.dt_elements_rest):
            ratio = float(self.ctx.tets.min_stable_dt()) / self.cm.dt_elements_rest
            dt *= min(1.0, ratio)
        return float(dt)

    def energy_stored(self) -> dict:
        """{'contact': penalty + stick-spring energy [J]} at the last measured step."""
        return {"contact": float(self.e_stored[None])}

    def energy_dissipated(self) -> dict:
        """{'contact_damping', 'contact_friction'} [J] accumulated since the start."""
        return {"contact_damping": float(self.e_damping[None]), "contact_friction": float(self.e_friction[None])}

    def rebase_energy(self) -> None:
        """Zero the dissipation accumulators (Solver.rebase_energy calls it after a load change)."""
        self.e_damping[None] = 0.0
        self.e_friction[None] = 0.0

    def arrays(self) -> dict:
        """Friction history and energy accumulators (checkpoints)."""
        return {"slave_u": self.slave_u.to_numpy(), "slave_k": self.slave_k.to_numpy(),
                "e_damping": np.array(self.e_damping[None]), "e_friction": np.array(self.e_friction[None])}

    def load_arrays(self, d: dict) -> None:
        self.slave_u.from_numpy(np.asarray(d["slave_u"], np.float32))
        self.slave_k.from_numpy(np.asarray(d["slave_k"], np.float32))
        self.e_damping[None] = float(d["e_damping"])
        self.e_friction[None] = float(d["e_friction"])
        self._need_build = True

    # ------------------------------------------------------------- outputs (numpy)
    def _surface_nodes(self, surface) -> np.ndarray:
        sid = self.cm.surface_id(surface) if isinstance(surface, str) else int(surface)
        return np.flatnonzero(self.cm.node_surface == sid)

    def node_contact_area(self, x: np.ndarray | None = None, fn: np.ndarray | None = None) -> np.ndarray:
        """(n_nodes,) f64 [m^2] contact area per node at the last step: a third of the current area
        of each surface triangle whose three nodes all carry a normal force (so the side faces
        of a body's rim do not count); a node in contact with no such triangle keeps its full
        tributary area. x (n_nodes, 3) [m], fn (n_nodes,) [N]: the positions and the normal
        forces when the caller has read them already."""
        fn = self.node_fn.to_numpy()[: self.mf.n_nodes] if fn is None else fn
        on = fn > 0
        tris = self.cm.tri_nodes
        full = on[tris].all(axis=1)
        x = self.ctx.positions() if x is None else x
        p = x[tris[full]]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        a = np.zeros(self.mf.n_nodes)
        np.add.at(a, tris[full].reshape(-1), np.repeat(area / 3.0, 3))
        lone = on & (a == 0)
        a[lone] = self.cm.node_area[lone]
        return a

    def node_pressure(self) -> np.ndarray:
        """(n_nodes,) f32 [Pa] contact pressure per node at the last step: normal force / contact
        area (`node_contact_area`), 0 where no contact; for the VTK output."""
        fn = self.node_fn.to_numpy()[: self.mf.n_nodes]
        a = self.node_contact_area()
        return np.where(a > 0, fn / np.maximum(a, 1e-30), 0.0).astype(np.float32)

    def node_normal_force(self) -> np.ndarray:
        """(n_nodes,) f32 [N] contact normal force per node at the last step."""
        return self.node_fn.to_numpy()[: self.mf.n_nodes]

    def reaction(self, surface) -> np.ndarray:
        """(3,) f64 [N] total contact force on the nodes of one surface at the last step."""
        sid = self.cm.surface_id(surface) if isinstance(surface, str) else int(surface)
        return self.surface_force.to_numpy()[sid]

    def _in_contact(self, surface, x: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(normal force [N], contact area [m^2]) of the surface's nodes that carry a normal force
        at the last step (x: the positions, when the caller has them)."""
        nodes = self._surface_nodes(surface)
        fn_all = self.node_fn.to_numpy()[: self.mf.n_nodes]
        fn = fn_all[nodes].astype(np.float64)
        on = fn > 0
        return fn[on], self.node_contact_area(x, fn_all)[nodes][on]

    def force_and_area(self, surface, x: np.ndarray | None = None) -> tuple[float, float]:
        """(normal force [N], contact area [m^2]) of one surface at the last step, as
        `pressure_stats` gives them, for a sample of the histories (x: the positions, when the
        caller has them)."""
        fn, area = self._in_contact(surface, x)
        return float(fn.sum()), float(area.sum())

    def pressure_stats(self, surface) -> dict:
        """Contact outputs of one surface at the last step: reaction (3,) [N], normal force [N],
        contact area [m^2] (sum of `node_contact_area`), peak and mean pressure [Pa],
        active nodes and the deepest slave penetration [m]."""
        fn, area = self._in_contact(surface)
        f_n, a_c = float(fn.sum()), float(area.sum())
        p = fn / np.maximum(area, 1e-30)
        return {"reaction_N": self.reaction(surface), "normal_force_N": f_n, "contact_area_m2": a_c,
                "peak_pressure_Pa": float(p.max()) if p.size else 0.0,
                "mean_pressure_Pa": f_n / a_c if a_c > 0 else 0.0,
                "active_nodes": int(fn.size), "max_penetration_m": self.max_penetration(surface)}

    def max_penetration(self, surface=None) -> float:
        """Deepest penetration [m] of the slave nodes (of one surface, or all) at the last step."""
        gap = self.slave_gap.to_numpy()[: self.n_slave]
        if surface is not None:
            sid = self.cm.surface_id(surface) if isinstance(surface, str) else int(surface)
            gap = gap[self.cm.slave_surface == sid]
        return float(gap.max()) if gap.size else 0.0

    def stats(self) -> dict:
        """Broad-phase figures: builds so far, largest candidate count, cell size [m], margin [m]."""
        return {"builds": self.broad.n_builds, "max_candidates_seen": self.max_candidates_seen,
                "cell_size_m": self.broad.cell_size, "margin_m": self.cm.margin,
                "n_slave": self.n_slave, "n_tri": self.n_tri}
