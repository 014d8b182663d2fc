"""Tetrahedron forces: compressible neo-Hookean or hyperfoam, optional Prony viscoelasticity and
tension-only fibres (materials module docstring).

Assembly is gather-based: one pass writes each tet's four corner forces into `tet_force`, a
second pass sums them per node through the CSR incidence `node_tet_ptr/node_tet_ref`. Neither
pass needs atomics, which on the CPU are compare-and-swap loops.
"""

import numpy as np
import taichi as ti

from ..fields import ModelFields, State


@ti.func
def displacement_gradient(du1, du2, du3, dm_inv):
    """H = F - I = [u1-u0, u2-u0, u3-u0] Dm^-1 (dimensionless), from the corners' displacement
    differences: the same as [x1-x0, x2-x0, x3-x0] Dm^-1 - I, without float32 cancelling the
    reference shape out of a small strain (and exactly 0 at rest)."""
    return ti.Matrix.cols([du1, du2, du3]) @ dm_inv


@ti.func
def cofactor(F):
    """cof(F) = J F^-T, d J / d F (no division, so it is defined for any F)."""
    return ti.Matrix([[F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1], F[1, 2] * F[2, 0] - F[1, 0] * F[2, 2],
                       F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]],
                      [F[0, 2] * F[2, 1] - F[0, 1] * F[2, 2], F[0, 0] * F[2, 2] - F[0, 2] * F[2, 0],
                       F[0, 1] * F[2, 0] - F[0, 0] * F[2, 1]],
                      [F[0, 1] * F[1, 2] - F[0, 2] * F[1, 1], F[0, 2] * F[1, 0] - F[0, 0] * F[1, 2],
                       F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]]])


@ti.func
def _log1p(x):
    """ln(1 + x), keeping x's digits near 0 (series below |x| = 1e-2; 1 + x would round them off)."""
    r = ti.log(1.0 + x)
    if ti.abs(x) < 1e-2:
        r = x * (1.0 - x * (0.5 - x * (1.0 / 3.0 - 0.25 * x)))
    return r


@ti.func
def _expm1(y):
    """exp(y) - 1 without cancellation near 0 (series below |y| = 1e-2)."""
    r = ti.exp(y) - 1.0
    if ti.abs(y) < 1e-2:
        r = y * (1.0 + y * (0.5 + y * (1.0 / 6.0 + y / 24.0)))
    return r


@ti.func
def pk1_stress_h(H, mu, lam, beta):
    """First Piola-Kirchhoff stress [Pa] and J of the unified law
    P = mu F - (mu J^(-2 beta) - lam ln J) F^-T, F = I + H:
    neo-Hookean for beta = 0 (twin: materials.neo_hookean_pk1), hyperfoam for lam = 0
    (twin: materials.hyperfoam_pk1).

    Written in H, so that float32 keeps the stress of a small strain: mu F and mu F^-T are both
    about mu and cancel to mu x strain, which would leave it a noise of mu x 1e-7 (at 1e-4
    strain, 1e-3 of the stress). With c = mu J^(-2 beta) - lam ln J,
        P = (mu - c) I + mu H - c D,   D = F^-T - I = (cof(H) - H^T - (s2 + det H) I) / J,
    from cof(I + H) = (1 + tr H) I - H^T + cof(H) and J = 1 + tr H + s2 + det H (s2 the second
    invariant of H); mu - c = lam ln J - mu expm1(-2 beta ln J), with ln J = log1p(J - 1).
    """
    eye = ti.Matrix.identity(ti.f32, 3)
    cof = cofactor(H)
    tr = H.trace()
    s2 = cof.trace()  # the second invariant: the sum of the principal 2 x 2 minors
    det = H[0, 0] * cof[0, 0] + H[0, 1] * cof[0, 1] + H[0, 2] * cof[0, 2]
    j1 = tr + s2 + det  # J - 1
    J = 1.0 + j1
    safe_j = ti.max(J, 1e-12)
    D = (cof - H.transpose() - (s2 + det) * eye) * (1.0 / safe_j)
    if J < 1e-12:  # inverted or flat (bad_tet flags it): F^-T with the clamped J, as cof(F) / 1e-12
        D = ((1.0 + tr) * eye - H.transpose() + cof) * (1.0 / safe_j) - eye
    lnj = _log1p(ti.max(j1, -1.0 + 1e-12))
    mu_minus_c = lam * lnj
    if beta > 0.0:
        mu_minus_c -= mu * _expm1(-2.0 * beta * lnj)
    return mu_minus_c * eye + mu * H - (mu - mu_minus_c) * D, J


@ti.func
def pk1_stress(F, mu, lam, beta):
    """`pk1_stress_h` of a deformation gradient F (for checks on a given F; the kernels pass H)."""
    return pk1_stress_h(F - ti.Matrix.identity(ti.f32, 3), mu, lam, beta)


@ti.func
def fibre_stress_h(H, a, k):
    """Fibre PK1 stress 2 k (I4 - 1) F a (x) a [Pa] and energy density k/2 (I4 - 1)^2 [J/m^3],
    both 0 when I4 = |F a|^2 <= 1 (twins: materials.fibre_pk1, fibre_psi); F = I + H, a unit,
    I4 - 1 = 2 a.Ha + |Ha|^2 (no cancellation, and exactly 0 at rest)."""
    Ha = H @ a
    d = 2.0 * a.dot(Ha) + Ha.dot(Ha)
    P = ti.Matrix.zero(ti.f32, 3, 3)
    psi = 0.0
    if d > 0.0:
        P = 2.0 * k * d * (a + Ha).outer_product(a)
        psi = 0.5 * k * d * d
    return P, psi


@ti.func
def fibre_stress(F, a, k):
    """`fibre_stress_h` of a deformation gradient F."""
    return fibre_stress_h(F - ti.Matrix.identity(ti.f32, 3), a, k)


@ti.func
def _x_minus_log1p(x):
    """x - ln(1 + x), without cancellation near 0 (series below |x| = 1e-2)."""
    r = x - ti.log(1.0 + x)
    if ti.abs(x) < 1e-2:
        r = x * x * (0.5 - x * (1.0 / 3.0 - 0.25 * x))
    return r


@ti.func
def strain_energy_density_h(H, mu, lam, beta):
    """psi [J/m^3] of the unified law at F = I + H (twins: materials.neo_hookean_psi, hyperfoam_psi).

    Written in H so that float32 does not cancel: with J - 1 = tr H + s2 + det H
    (s2 the second invariant of H), mu/2 (I1 - 3) - mu ln J = mu/2 |H|^2 - mu (s2 + det H)
    + mu (j1 - ln(1 + j1)). The foam's extra term mu/(2 beta) (J^-2beta - 1) + mu ln J is
    mu (expm1(-2 beta L) + 2 beta L) / (2 beta) with L = ln J, again by a series when small.
    """
    cof = cofactor(H)
    tr = H.trace()
    s2 = cof.trace()  # the second invariant of H
    det = H[0, 0] * cof[0, 0] + H[0, 1] * cof[0, 1] + H[0, 2] * cof[0, 2]
    j1 = ti.max(tr + s2 + det, -1.0 + 1e-12)
    lnj = _log1p(j1)
    psi = 0.5 * mu * (H * H).sum() - mu * (s2 + det) + mu * _x_minus_log1p(j1)
    psi += 0.5 * lam * lnj * lnj
    if beta > 0.0:
        y = -2.0 * beta * lnj
        e = ti.exp(y) - 1.0 - y
        if ti.abs(y) < 1e-2:
            e = y * y * (0.5 + y / 6.0)
        psi += mu * e / (2.0 * beta)
    return psi


@ti.func
def strain_energy_density(F, mu, lam, beta):
    """`strain_energy_density_h` of a deformation gradient F."""
    return strain_energy_density_h(F - ti.Matrix.identity(ti.f32, 3), mu, lam, beta)


@ti.data_oriented
class TetForces:
    """The `compute_tet_forces` phase for one model/state pair."""

    def __init__(self, mf: ModelFields, st: State):
        self.mf, self.st = mf, st
        # (n_materials, N_PRONY) [exp(-dt/tau), exp(-dt/(2 tau))] for the dt of `_decay_dt`
        self.prony_decay = ti.Vector.field(2, ti.f32, shape=mf.material_prony_tau.shape)
        self._prony_tau = mf.material_prony_tau.to_numpy().astype(np.float64)  # [s]
        self._decay_dt = None

    def forces(self, dt: float, measure: bool) -> None:
        """The whole tet phase: nodal pressures (when a material uses them), then corner forces."""
        if self.mf.n_prony and dt != self._decay_dt:  # dt changes every few hundred steps at most
            tau = self._prony_tau
            self.prony_decay.from_numpy(np.stack([np.exp(-dt / tau), np.exp(-0.5 * dt / tau)], -1).astype(np.float32))
            self._decay_dt = dt
        if self.mf.has_nodal_pressure:
            self.compute_tet_volumes()
            self.compute_node_pressure(measure)
        self.compute_tet_forces(measure)

    @ti.kernel
    def compute_tet_volumes(self):
        """tet_volume [m^3] of the nodal-pressure tets (materials module docstring)."""
        for e in range(self.mf.n_tets):
            if self.mf.material_nodal_pressure[self.mf.tet_material[e]] != 0:
                n = self.mf.tet_nodes[e]
                self.st.tet_volume[e] = self.st.dx(n[0], n[1]).dot(
                    self.st.dx(n[0], n[2]).cross(self.st.dx(n[0], n[3]))) / 6.0

    @ti.kernel
    def compute_node_pressure(self, measure: ti.template()):
        """node_pressure p_a = lam_a ln J_a / J_a [Pa], J_a = sum v_e/4 / node_pressure_volume; with
        measure, adds the nodal volumetric energy V_a lam_a/2 (ln J_a)^2 to the strain energy."""
        for i in range(self.mf.n_nodes):
            V = self.mf.node_pressure_volume[i]
            p = 0.0
            if V > 0.0:
                v = 0.0
                for r in range(self.mf.node_tet_ptr[i], self.mf.node_tet_ptr[i + 1]):
                    e = self.mf.node_tet_ref[r] // 4
                    if self.mf.material_nodal_pressure[self.mf.tet_material[e]] != 0:
                        v += 0.25 * self.st.tet_volume[e]
                J = ti.max(v / V, 1e-12)
                lnj = ti.log(J)
                lam = self.mf.node_pressure_lam[i]
                p = lam * lnj / J
                if J <= 1e-12:
                    ti.atomic_min(self.st.bad_tet[None], self.mf.node_tet_ref[self.mf.node_tet_ptr[i]] // 4)
                if ti.static(measure):
                    self.st.energy_strain[None] += ti.cast(0.5 * V * lam * lnj * lnj, ti.f64)
            self.st.node_pressure[i] = p

    @ti.kernel
    def compute_tet_forces(self, measure: ti.template()):
        """Corner forces f = -V P Dm^-T into tet_force; with measure, strain energy and min J.

        A nodal-pressure tet takes its volumetric stress J pbar F^-T = pbar cof(F) from the mean of
        its nodes' node_pressure (computed first by `forces`) instead of lam ln J F^-T."""
        for e in range(self.mf.n_tets):
            n = self.mf.tet_nodes[e]
            dm_inv = self.mf.tet_dm_inv[e]
            H = displacement_gradient(self.st.du(n[0], n[1]), self.st.du(n[0], n[2]), self.st.du(n[0], n[3]), dm_inv)
            F = ti.Matrix.identity(ti.f32, 3) + H
            mat = self.mf.tet_material[e]
            mu = self.mf.material_mu[mat]
            lam = self.mf.material_lam[mat]
            beta = self.mf.material_foam_beta[mat]
            nodal = 0
            if ti.static(self.mf.has_nodal_pressure):
                nodal = self.mf.material_nodal_pressure[mat]
                if nodal != 0:
                    lam = 0.0
            P, J = pk1_stress_h(H, mu, lam, beta)
            if ti.static(self.mf.has_nodal_pressure):
                if nodal != 0:
                    pbar = 0.25 * (self.st.node_pressure[n[0]] + self.st.node_pressure[n[1]]
                                   + self.st.node_pressure[n[2]] + self.st.node_pressure[n[3]])
                    P += pbar * cofactor(F)
            if J <= 0.0:
                ti.atomic_min(self.st.bad_tet[None], e)
            psi_f = 0.0
            if ti.static(self.mf.has_fibres):
                kf = self.mf.material_fibre_k[mat]
                if kf > 0.0:
                    Pf, psi_f = fibre_stress_h(H, self.mf.tet_fibre[e], kf)
                    P += Pf
            if ti.static(self.mf.n_prony > 0):
                if self.mf.material_n_prony[mat] > 0:  # elastic materials skip the history entirely
                    P += self._prony(e, F, mat, mu)
            vol = self.mf.tet_rest_volume[e]
            C = -vol * P @ dm_inv.transpose()  # columns: the forces on corners 1..3
            f1 = ti.Vector([C[0, 0], C[1, 0], C[2, 0]])
            f2 = ti.Vector([C[0, 1], C[1, 1], C[2, 1]])
            f3 = ti.Vector([C[0, 2], C[1, 2], C[2, 2]])
            self.st.tet_force[4 * e + 0] = -(f1 + f2 + f3)
            self.st.tet_force[4 * e + 1] = f1
            self.st.tet_force[4 * e + 2] = f2
            self.st.tet_force[4 * e + 3] = f3
            if ti.static(measure):
                self.st.energy_strain[None] += ti.cast(vol * (strain_energy_density_h(H, mu, lam, beta) + psi_f), ti.f64)
                ti.atomic_min(self.st.min_j[None], J)

    @ti.func
    def _H(self, e):
        """Displacement gradient H = F - I of tet e at the current displacements."""
        n = self.mf.tet_nodes[e]
        return displacement_gradient(self.st.du(n[0], n[1]), self.st.du(n[0], n[2]), self.st.du(n[0], n[3]),
                                     self.mf.tet_dm_inv[e])

    @ti.func
    def _prony(self, e, F, mat, mu):
        """Simo's recursive Prony update on S_mu = mu (I - C^-1); returns the viscous P = F sum Q.

        The decay factors exp(-dt/tau), exp(-dt/(2 tau)) come from `prony_decay` (set by `forces`
        for this step's dt). Also accumulates the work done on the viscous branches,
        V sum Q : dE (dE = dC / 2).
        """
        C = F.transpose() @ F
        s_mu = mu * (ti.Matrix.identity(ti.f32, 3) - C.inverse())
        s_prev = self.st.tet_s_mu_prev[e]
        dC = C - self.st.tet_c_prev[e]
        s_visc = ti.Matrix.zero(ti.f32, 3, 3)
        work = 0.0
        for i in ti.static(range(self.mf.n_prony)):
            beta = self.mf.material_prony_beta[mat, i]
            decay = self.prony_decay[mat, i]
            q_old = self.st.tet_prony_q[e, i]
            q = decay[0] * q_old + beta * decay[1] * (s_mu - s_prev)
            self.st.tet_prony_q[e, i] = q
            s_visc += q
            work += 0.25 * ((q + q_old) * dC).sum()
        self.st.tet_s_mu_prev[e] = s_mu
        self.st.tet_c_prev[e] = C
        self.st.energy_viscous[None] += ti.cast(self.mf.tet_rest_volume[e] * work, ti.f64)
        return F @ s_visc

    @ti.kernel
    def gather_node_forces(self):
        """node_f = m_phys g + sum of the corner forces of the node's tets (no atomics)."""
        gravity = self.st.gravity[None]
        for i in range(self.mf.n_nodes):
            f = self.mf.node_mass_phys[i] * gravity
            for r in range(self.mf.node_tet_ptr[i], self.mf.node_tet_ptr[i + 1]):
                f += self.st.tet_force[self.mf.node_tet_ref[r]]
            self.st.node_f[i] = f

    @ti.kernel
    def min_stable_dt(self) -> ti.f32:
        """min over tets of (current smallest altitude) / (wave speed) [s], before the safety factor."""
        self.st.scratch_min[None] = 1e30
        for e in range(self.mf.n_tets):
            n = self.mf.tet_nodes[e]
            ab, ac, ad = self.st.dx(n[0], n[1]), self.st.dx(n[0], n[2]), self.st.dx(n[0], n[3])
            vol6 = ti.abs(ab.dot(ac.cross(ad)))
            amax2 = ti.max(ti.max((ac - ab).cross(ad - ab).norm(), ac.cross(ad).norm()),
                           ti.max(ab.cross(ad).norm(), ab.cross(ac).norm()))
            h = vol6 / ti.max(amax2, 1e-30)  # 3V / A_max with V = vol6/6 and A = amax2/2
            ti.atomic_min(self.st.scratch_min[None], h / self.mf.tet_wave_speed[e])
        return self.st.scratch_min[None]

    def von_mises(self) -> np.ndarray:
        """(n_tets,) f32 [Pa] von Mises Cauchy stress per tet (elastic part), as numpy.

        The output field is made once: a new field per call would be a new template argument,
        so Taichi would recompile the kernel (re-reading this file) at every output frame."""
        if not hasattr(self, "_von_mises_out"):
            self._von_mises_out = ti.field(ti.f32, shape=max(self.mf.n_tets, 1))
        self.tet_von_mises(self._von_mises_out)
        return self._von_mises_out.to_numpy()[: self.mf.n_tets]

    @ti.kernel
    def tet_von_mises(self, out: ti.template()):
        """Von Mises Cauchy stress per tet [Pa] (elastic part) into out (n_tets,) f32."""
        for e in range(self.mf.n_tets):
            H = self._H(e)
            F = ti.Matrix.identity(ti.f32, 3) + H
            mat = self.mf.tet_material[e]
            P, J = pk1_stress_h(H, self.mf.material_mu[mat], self.mf.material_lam[mat],
                                self.mf.material_foam_beta[mat])
            if ti.static(self.mf.has_fibres):
                if self.mf.material_fibre_k[mat] > 0.0:
                    Pf, _ = fibre_stress_h(H, self.mf.tet_fibre[e], self.mf.material_fibre_k[mat])
                    P += Pf
            sig = P @ F.transpose() / ti.max(J, 1e-12)
            s = sig - sig.trace() / 3.0 * ti.Matrix.identity(ti.f32, 3)
            out[e] = ti.sqrt(1.5 * (s * s).sum())
