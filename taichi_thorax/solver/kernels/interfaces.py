"""A sliding interface (model.interfaces): the `apply_interface` phase, a solver term.

The sliding part's boundary nodes (the copies of `split_interface`, the slaves) are tied to the
surface they slide on (the same triangles on the original nodes, the master surface):

- **sliding** (frictionless, bilateral; node-to-surface): slave s is tied to the point p of the
  master surface nearest to it, p = sum_i w_i x_i on a triangle (barycentric w), by the potential
      E_s = 1/2 k_s |x_s - p|^2,   f_s = -k_s (x_s - p),   f_i = +w_i k_s (x_s - p)         (N)
  p is the nearest point, so x_s - p is normal to the surface (to the face, or to the edge or vertex
  it lies on) and the force is exactly -dE/dx (the variation of p is orthogonal to x_s - p): the
  surfaces neither separate nor interpenetrate and carry no tangential force. Each slave keeps its
  triangle from step to step and walks to a neighbour while the neighbour's nearest point is
  nearer (at most `MAX_WALK` triangles per step; a slave moves far less than an element per step):
  to the edge neighbours and, when the nearest point is a vertex, to every triangle around that
  vertex (from a vertex, the triangles across its two edges have that same vertex as their
  nearest point, so an edge walk alone stops there and the slave stays hooked on the corner, a
  tangential spring: friction in a frictionless interface).
  The nearest point is exact (vertex, edge or face region). Two simpler forms were unstable on the
  coarse viscera, whose top rim is a sharp crease: a point projected on the plane and clamped
  jumps between the two triangles of a convex crease, and a penalty on the gap along a (smoothed)
  normal leaves a rim slave free to drift around the crease;
- **bonded** (`set_sliding(False)`, e.g. during settling): slave and original tied in all three
  directions, f_s = -k_s (x_s - x_orig), f_orig = -f_s.

Penalty: k_s = penalty_scale m_g / dt_ref^2, dt_ref the design step and m_g the mass of the tie's
own mode, 1/m_g = 1/m_s + sum_i w_i^2 / m_i when sliding (1/m_s + 1/m_orig bonded); so the tie
alone oscillates at omega = sqrt(penalty_scale) / dt_ref wherever the slave is, on heavy or light
master nodes (a stiffness from the slave's original alone made a slave that slid onto a light
node unstable).

Stored energy 'interface' = sum 1/2 k_s |x_s - p|^2 (1/2 k_s |x_s - x_orig|^2 when bonded); k_s
changes with w, slowly (it is continuous across edges). Numpy twin:
model.interfaces.sliding_contact_forces (brute-force nearest triangle).
"""

import math

import numpy as np
import taichi as ti

from ...model.interfaces import triangle_neighbours
from ..term import Term

MAX_WALK = 8
SERIAL_BELOW = 2000  # pairs: below this the kernel runs serially (no thread-pool dispatch)


@ti.data_oriented
class SlidingInterface(Term):
    """Slaves `pair_nodes[:, 0]` sliding on the master triangles `master` (m, 3) i32; the pairs'
    originals `pair_nodes[:, 1]` (bonded mode, and each slave's first triangle). Built by the
    solver from its TermContext; dt_ref [s] is the time scale of the tie's penalty
    k = penalty_scale m_red / dt_ref^2 (a fixed value, so the tie does not soften when the step
    grows); name: unique per solver (one interface per sliding part)."""

    def __init__(self, ctx, pair_nodes, master, penalty_scale: float = 0.1, dt_ref: float = 1e-4,
                 sliding: bool = True, name: str = "interface"):
        model = ctx.model
        self.name = name
        pair_nodes = np.asarray(pair_nodes, np.int32).reshape(-1, 2)
        master = np.asarray(master, np.int32).reshape(-1, 3)
        for name, a in (("pair", pair_nodes), ("master surface", master)):
            if a.size and (a.min() < 0 or a.max() >= model.n_nodes):
                raise ValueError(f"interface {name} nodes outside the mesh")
        if not 0.0 < penalty_scale <= 1.0:
            raise ValueError(f"interface penalty_scale must be in (0, 1], got {penalty_scale}")
        dt_ref = float(dt_ref)
        if not (math.isfinite(dt_ref) and dt_ref > 0):
            raise ValueError(f"interface dt_ref must be a positive time [s], got {dt_ref}")
        self.dt_ref = dt_ref  # [s] the design step of the penalty
        m = model.node_mass.astype(np.float64)
        ma, mb = m[pair_nodes[:, 0]], m[pair_nodes[:, 1]]
        m_red = ma * mb / np.maximum(ma + mb, 1e-30)
        k = penalty_scale * m_red / dt_ref**2
        # each slave starts on a master triangle that has its original as a corner
        first = np.full(model.n_nodes, -1, np.int64)
        for c in range(3):
            first[master[:, c]] = np.arange(len(master))
        start = first[pair_nodes[:, 1]]
        if len(master) and np.any(start < 0):
            bad = int(pair_nodes[np.flatnonzero(start < 0)[0], 1])
            raise ValueError(f"interface: node {bad} is on no master triangle")
        self.ctx, self.st, self.mf = ctx, ctx.state, ctx.mf
        self.n_pairs, self.n_tris = int(len(pair_nodes)), int(len(master))
        n, t = max(self.n_pairs, 1), max(self.n_tris, 1)
        self.pair_a = ti.field(ti.i32, shape=n)                   # (n_pairs,) slave (sliding copy)
        self.pair_b = ti.field(ti.i32, shape=n)                   # (n_pairs,) its original
        self.pair_k = ti.field(ti.f32, shape=n)                   # (n_pairs,) [N/m] bonded stiffness
        self.k_scale = ti.field(ti.f32, shape=())                 # [1/s^2] penalty_scale / dt_ref^2
        self.k_scale[None] = float(penalty_scale) / dt_ref**2
        self.pair_tri = ti.field(ti.i32, shape=n)                 # (n_pairs,) State: master triangle
        self.pair_w = ti.Vector.field(3, ti.f32, shape=n)         # (n_pairs, 3) barycentric (output)
        self.pair_g = ti.field(ti.f32, shape=n)                   # (n_pairs,) [m] signed gap (output)
        self.tri_nodes = ti.Vector.field(3, ti.i32, shape=t)      # (n_tris, 3) master triangles
        self.tri_nbr = ti.Vector.field(3, ti.i32, shape=t)        # (n_tris, 3) across edge opposite c
        # the triangles around each node (CSR): fan_ptr (n_nodes + 1,), fan_tri (3 n_tris,)
        corner = master.reshape(-1).astype(np.int64)
        fan_ptr = np.zeros(model.n_nodes + 1, np.int64)
        np.add.at(fan_ptr, corner + 1, 1)
        self.fan_ptr = ti.field(ti.i32, shape=model.n_nodes + 1)
        self.fan_tri = ti.field(ti.i32, shape=max(corner.size, 1))
        self.fan_ptr.from_numpy(np.cumsum(fan_ptr).astype(np.int32))
        if corner.size:
            self.fan_tri.from_numpy((np.argsort(corner, kind="stable") // 3).astype(np.int32))
        self.sliding = ti.field(ti.i32, shape=())                 # Control: 1 sliding, 0 bonded
        self.e_pot = ti.field(ti.f64, shape=())
        if self.n_pairs:
            self.pair_a.from_numpy(pair_nodes[:, 0].copy())
            self.pair_b.from_numpy(pair_nodes[:, 1].copy())
            self.pair_k.from_numpy(k.astype(np.float32))
            self.pair_tri.from_numpy(start.astype(np.int32))
        if self.n_tris:
            self.tri_nodes.from_numpy(master)
            self.tri_nbr.from_numpy(triangle_neighbours(master))
        self.slave_nodes, self.original_nodes = pair_nodes[:, 0].copy(), pair_nodes[:, 1].copy()  # numpy
        # each tie's own mode is at omega = sqrt(penalty_scale) / dt_ref (module docstring)
        self._dt = 2.0 * dt_ref / np.sqrt(penalty_scale) if self.n_pairs else float("inf")
        self.set_sliding(sliding)

    def set_control(self, control) -> None:
        """Control.interfaces_sliding: slide (True) or bond (False) from the next step."""
        if control.interfaces_sliding is not None:
            self.set_sliding(control.interfaces_sliding)

    def set_sliding(self, on: bool) -> None:
        """Frictionless sliding (True) or a bonded interface (False), from the next step."""
        self.sliding[None] = int(bool(on))

    @ti.func
    def _closest(self, s, t):
        """Barycentric weights (3,) of the point of triangle t nearest to node s (Ericson 2005,
        Real-Time Collision Detection §5.1.5: the Voronoi regions of the vertices, edges and face).
        In the frame of s (State.dx), so a slave a few um off its surface keeps its precision."""
        a = self.st.dx(s, self.tri_nodes[t][0])
        b = self.st.dx(s, self.tri_nodes[t][1])
        c = self.st.dx(s, self.tri_nodes[t][2])
        x = ti.Vector([0.0, 0.0, 0.0])
        ab, ac, ap = b - a, c - a, x - a
        d1, d2 = ab.dot(ap), ac.dot(ap)
        bp, cp = x - b, x - c
        d3, d4 = ab.dot(bp), ac.dot(bp)
        d5, d6 = ab.dot(cp), ac.dot(cp)
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        w = ti.Vector([0.0, 0.0, 0.0])
        if d1 <= 0.0 and d2 <= 0.0:
            w = ti.Vector([1.0, 0.0, 0.0])
        elif d3 >= 0.0 and d4 <= d3:
            w = ti.Vector([0.0, 1.0, 0.0])
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            v = d1 / (d1 - d3)
            w = ti.Vector([1.0 - v, v, 0.0])
        elif d6 >= 0.0 and d5 <= d6:
            w = ti.Vector([0.0, 0.0, 1.0])
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            u = d2 / (d2 - d6)
            w = ti.Vector([1.0 - u, 0.0, u])
        elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
            u = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            w = ti.Vector([0.0, 1.0 - u, u])
        else:
            den = 1.0 / (va + vb + vc)
            w = ti.Vector([1.0 - (vb + vc) * den, vb * den, vc * den])
        return w

    @ti.func
    def _dist2(self, s, t, w):
        """|x_s - p|^2 [m^2], p the point of triangle t with barycentric weights w."""
        p = (w[0] * self.st.dx(s, self.tri_nodes[t][0]) + w[1] * self.st.dx(s, self.tri_nodes[t][1])
             + w[2] * self.st.dx(s, self.tri_nodes[t][2]))
        return p.norm_sqr()

    @ti.kernel
    def apply_interface(self, measure: ti.template(), serial: ti.template()):
        # a few hundred slaves (coarse viscera: 318) cost less serially than on the thread pool
        ti.loop_config(serialize=serial)
        for p in range(self.n_pairs):
            s = self.pair_a[p]
            if self.sliding[None] == 0:
                d = self.st.dx(self.pair_b[p], s)  # the slave from its original (coincident at rest)
                f = -self.pair_k[p] * d
                self.st.node_f[s] += f
                self.st.node_f[self.pair_b[p]] -= f
                if ti.static(measure):
                    self.e_pot[None] += ti.cast(-0.5 * f.dot(d), ti.f64)
            else:
                t = self.pair_tri[p]
                w = self._closest(s, t)
                d = self._dist2(s, t, w)
                for _ in range(MAX_WALK):  # walk to a neighbour while it is nearer
                    best, wb, db = -1, w, d
                    vertex = -1
                    for c in ti.static(range(3)):
                        nb = self.tri_nbr[t][c]
                        if nb >= 0:
                            wn = self._closest(s, nb)
                            dn = self._dist2(s, nb, wn)
                            if dn < db * (1.0 - 1e-6):
                                best, wb, db = nb, wn, dn
                        if w[c] >= 1.0:  # _closest gives exactly 1 in a vertex's region
                            vertex = self.tri_nodes[t][c]
                    if best < 0 and vertex >= 0:  # at a corner: the triangles around it
                        for q in range(self.fan_ptr[vertex], self.fan_ptr[vertex + 1]):
                            nb = self.fan_tri[q]
                            if nb != t:
                                wn = self._closest(s, nb)
                                dn = self._dist2(s, nb, wn)
                                if dn < db * (1.0 - 1e-6):
                                    best, wb, db = nb, wn, dn
                    if best < 0:
                        break
                    t, w, d = best, wb, db
                self.pair_tri[p] = t
                i, j, k = self.tri_nodes[t][0], self.tri_nodes[t][1], self.tri_nodes[t][2]
                xi, xj, xk = self.st.dx(s, i), self.st.dx(s, j), self.st.dx(s, k)  # in the frame of s
                r = -(w[0] * xi + w[1] * xj + w[2] * xk)   # to the nearest point: normal to the surface
                inv_m = (1.0 / self.mf.node_mass[s] + w[0] * w[0] / self.mf.node_mass[i]
                         + w[1] * w[1] / self.mf.node_mass[j] + w[2] * w[2] / self.mf.node_mass[k])
                kp = self.k_scale[None] / inv_m
                f = -kp * r
                g = r.norm()
                if r.dot((xj - xi).cross(xk - xi)) < 0.0:
                    g = -g  # inside the sliding part's side of the master surface
                self.st.node_f[s] += f
                self.st.node_f[i] -= w[0] * f
                self.st.node_f[j] -= w[1] * f
                self.st.node_f[k] -= w[2] * f
                self.pair_w[p] = w
                self.pair_g[p] = g
                if ti.static(measure):
                    self.e_pot[None] += ti.cast(0.5 * kp * r.norm_sqr(), ti.f64)

    def apply(self, dt: float, measure: bool) -> None:
        if measure:
            self.e_pot[None] = 0.0
        if self.n_pairs:
            self.apply_interface(measure, self.n_pairs < SERIAL_BELOW)

    def gaps(self) -> np.ndarray:
        """(n_pairs,) [m] each slave's signed distance to the master surface at the last sliding step."""
        return self.pair_g.to_numpy()[: self.n_pairs].astype(np.float64)

    def slip(self) -> np.ndarray:
        """(n_pairs, 3) [m] x_slave - x_original now: how far each slave has slid from its original."""
        x = self.ctx.positions()
        return x[self.slave_nodes] - x[self.original_nodes]

    def triangles(self) -> np.ndarray:
        """(n_pairs,) i32 the master triangle of each slave."""
        return self.pair_tri.to_numpy()[: self.n_pairs]

    def stable_dt(self) -> float:
        return self._dt

    def energy_stored(self) -> dict[str, float]:
        return {"interface": float(self.e_pot[None])}

    def energy_dissipated(self) -> dict[str, float]:
        return {}

    def arrays(self) -> dict[str, np.ndarray]:
        return {"sliding": np.array(self.sliding[None]), "e_pot": np.array(self.e_pot[None]),
                "pair_tri": self.pair_tri.to_numpy()}

    def load_arrays(self, d: dict[str, np.ndarray]) -> None:
        self.set_sliding(bool(int(d["sliding"])))
        self.e_pot[None] = float(d["e_pot"])
        self.pair_tri.from_numpy(np.asarray(d["pair_tri"], np.int32))
