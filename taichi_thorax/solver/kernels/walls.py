"""Rigid planar walls: penalty normal force, normal damping and stick-slip Coulomb friction.

Normal: penetration d = (p - x).n > 0 gives f_n = k d - c v_n (never pulling), with a node
stiffness k = s m / dt_ref^2 (the mass-based penalty of explicit codes, LS-DYNA SOFT=1 style),
so that sqrt(k/m) dt_ref = sqrt(s) stays well inside the stable range.
Friction: an elastic tangential spring u_t (per node and wall) with the same stiffness, capped at
mu f_n; when the cap is reached the anchor slides (return mapping), so a body at rest sticks
without creep and slides when the load exceeds mu f_n. Dissipation of each part is accumulated.
"""

import numpy as np
import taichi as ti

from ..fields import ModelFields, State


@ti.func
def coulomb_return_map(u_trial, k_t, fn, mu):
    """Tangential force and updated slip spring for a trial tangential spring u_trial [m].

    Returns (f_t [N], u_t [m], slip [m]): stick when k_t |u_trial| <= mu fn, else slide to the cone.
    Twin: `coulomb_return_map_np`.
    """
    ft = -k_t * u_trial
    cap = mu * fn
    mag = ft.norm()
    u = u_trial
    slip = 0.0
    if mag > cap:
        scale = cap / ti.max(mag, 1e-30)
        ft = ft * scale
        u = u_trial * scale
        slip = (u_trial - u).norm()
    return ft, u, slip


def coulomb_return_map_np(u_trial, k_t, fn, mu):
    """numpy twin of `coulomb_return_map`."""
    u_trial = np.asarray(u_trial, float)
    ft = -k_t * u_trial
    mag = np.linalg.norm(ft)
    if mag > mu * fn:
        u = u_trial * (mu * fn / mag)
        return -k_t * u, u, float(np.linalg.norm(u_trial - u))
    return ft, u_trial, 0.0


@ti.data_oriented
class WallContact:
    """The `apply_walls` phase over every node and wall."""

    def __init__(self, mf: ModelFields, st: State):
        self.mf, self.st = mf, st

    @ti.kernel
    def apply_walls(self, dt: ti.f32, dt_ref: ti.f32, measure: ti.template()):
        # the walls check a few hundred nodes (the mattress's underside): serial beats a dispatch
        ti.loop_config(serialize=True)
        for w in range(self.mf.n_walls):
            self.st.wall_force[w] = ti.Vector([0.0, 0.0, 0.0], ti.f64)
            self.st.wall_contact_count[w] = 0
        ti.loop_config(serialize=True)
        for w, j in ti.ndrange(self.mf.n_walls, self.mf.n_wall_nodes):
            i = self.mf.wall_node[j]
            n = self.mf.wall_normal[w]
            d = (self.mf.wall_point[w] - self.st.x(i)).dot(n)
            m = self.mf.node_mass[i]
            if d > 0.0 and m > 0.0:
                k = self.mf.wall_penalty_scale[w] * m / (dt_ref * dt_ref)
                c = 2.0 * self.mf.wall_damping_ratio[w] * ti.sqrt(k * m)
                v = self.st.node_v[i]
                vn = v.dot(n)
                fn = ti.max(k * d - c * vn, 0.0)
                vt = v - vn * n
                u_old = self.st.wall_slip[w, j]
                u_trial = u_old - u_old.dot(n) * n + vt * dt  # keep the slip spring in the plane
                ft, u, slip = coulomb_return_map(u_trial, k, fn, self.mf.wall_mu[w])
                self.st.wall_slip[w, j] = u
                f = fn * n + ft
                self.st.node_f[i] += f
                self.st.wall_force[w] -= ti.cast(f, ti.f64)
                self.st.wall_contact_count[w] += 1
                # power balance: d/dt(k d^2/2) = -k d vn, so what the clamp and damper remove is (k d - fn) vn
                self.st.energy_wall_damping[None] += ti.cast((k * d - fn) * vn * dt, ti.f64)
                self.st.energy_friction[None] += ti.cast(self.mf.wall_mu[w] * fn * slip, ti.f64)
                if ti.static(measure):
                    self.st.energy_walls[None] += ti.cast(0.5 * k * d * d + 0.5 * k * u.norm_sqr(), ti.f64)
            else:
                self.st.wall_slip[w, j] = ti.Vector([0.0, 0.0, 0.0])
