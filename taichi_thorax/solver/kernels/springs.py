"""Linear spring-dampers between two nodes (the `compute_spring_forces` phase)."""

import numpy as np
import taichi as ti

from ..fields import ModelFields, State


@ti.func
def spring_force(xa, xb, va, vb, k, c, rest):
    """Force on node b [N] and the spring's elastic energy [J] and damper power [W].

    f_b = -(k (l - l0) + c dl/dt) e, e = (xb - xa)/l, f_a = -f_b. Twin: `spring_force_np`.
    """
    d = xb - xa
    length = ti.max(d.norm(), 1e-12)
    e = d / length
    rate = (vb - va).dot(e)
    fb = -(k * (length - rest) + c * rate) * e
    return fb, 0.5 * k * (length - rest) ** 2, c * rate * rate


def spring_force_np(xa, xb, va, vb, k, c, rest):
    """numpy twin of `spring_force`: the force on node b [N]."""
    d = np.asarray(xb, float) - np.asarray(xa, float)
    length = np.linalg.norm(d)
    e = d / length
    rate = np.dot(np.asarray(vb, float) - np.asarray(va, float), e)
    return -(k * (length - rest) + c * rate) * e


@ti.data_oriented
class SpringForces:
    """Linear springs of the model; adds into node_f with atomics (few springs, scattered)."""

    def __init__(self, mf: ModelFields, st: State):
        self.mf, self.st = mf, st

    @ti.kernel
    def compute_spring_forces(self, dt: ti.f32, measure: ti.template()):
        for s in range(self.mf.n_springs):
            a, b = self.mf.spring_nodes[s][0], self.mf.spring_nodes[s][1]
            # in the frame of node a (State.dx: the length keeps its precision far from the origin)
            fb, energy, power = spring_force(ti.Vector([0.0, 0.0, 0.0]), self.st.dx(a, b), self.st.node_v[a], self.st.node_v[b],
                                             self.mf.spring_k[s], self.mf.spring_c[s], self.mf.spring_rest_length[s])
            self.st.node_f[a] -= fb
            self.st.node_f[b] += fb
            self.st.energy_spring_damping[None] += ti.cast(power * dt, ti.f64)
            if ti.static(measure):
                self.st.energy_springs[None] += ti.cast(energy, ti.f64)

    def stable_dt(self, model) -> float:
        """min over springs of 2 / omega, omega^2 = k (1/m_a + 1/m_b) [s] (before the safety factor)."""
        if model.n_springs == 0:
            return float("inf")
        m = model.node_mass.astype(np.float64)
        a, b = model.spring_nodes[:, 0], model.spring_nodes[:, 1]
        inv = np.where(m[a] > 0, 1 / np.maximum(m[a], 1e-30), 0) + np.where(m[b] > 0, 1 / np.maximum(m[b], 1e-30), 0)
        w2 = model.spring_k * inv
        w2 = w2[w2 > 0]
        return float(2.0 / np.sqrt(w2.max())) if w2.size else float("inf")
