"""Tet volumes at the current state, on the device: what a breathing study's sample measures.

Each sample of the breath (every 2 ms of simulated time) takes the lungs' and the viscera's
volumes and the chest wall's three compartments (studies.compartments: the trunk's volume below
two moving planes, exact per tet). On the host that was a gather of every trunk tet's corners
and the clipping of the cut ones, 20-40 ms a sample; here one kernel writes, per tet, its signed
volume and its shares below the two planes, and the host sums them (a fixed order, so a run and
its resume sum alike). The numpy twins are studies.compartments.fraction_below and
geometry.mesh.tet_signed_volumes.
"""

import numpy as np
import taichi as ti


@ti.func
def sorted4(a: ti.f64, b: ti.f64, c: ti.f64, d: ti.f64):
    """The four values in ascending order (a sorting network of five compare-exchanges)."""
    lo1, hi1 = ti.min(a, b), ti.max(a, b)
    lo2, hi2 = ti.min(c, d), ti.max(c, d)
    h0, h3 = ti.min(lo1, lo2), ti.max(hi1, hi2)
    m1, m2 = ti.max(lo1, lo2), ti.min(hi1, hi2)
    return h0, ti.min(m1, m2), ti.max(m1, m2), h3


@ti.func
def fraction_below(a: ti.f64, b: ti.f64, c: ti.f64, d: ti.f64, z: ti.f64) -> ti.f64:
    """[-] the share of a tet's volume below Z = z from its vertices' heights a-d [m]: the closed
    forms of studies.compartments.fraction_below (0-4 vertices below; no denominator vanishes)."""
    h0, h1, h2, h3 = sorted4(a, b, c, d)
    n = ti.cast(h0 < z, ti.i32) + ti.cast(h1 < z, ti.i32) + ti.cast(h2 < z, ti.i32) + ti.cast(h3 < z, ti.i32)
    f = ti.cast(0.0, ti.f64)
    if n == 4:
        f = 1.0
    elif n == 1:
        f = (z - h0) ** 3 / ((h1 - h0) * (h2 - h0) * (h3 - h0))
    elif n == 2:
        t02, t03 = (z - h0) / (h2 - h0), (z - h0) / (h3 - h0)
        t12, t13 = (z - h1) / (h2 - h1), (z - h1) / (h3 - h1)
        f = t02 * t03 + t03 * t12 * (1.0 - t02) + t12 * t13 * (1.0 - t03)
    elif n == 3:
        f = 1.0 - (h3 - z) ** 3 / ((h3 - h0) * (h3 - h1) * (h3 - h2))
    return f


@ti.data_oriented
class TetVolumes:
    """Summed volumes of groups of tets at the solver's current positions.

    groups: {name: (m, 4) node ids}. Each group's rows are cut into chunks of at most
    CHUNK tets; a chunk is summed serially by one thread, the chunks in parallel, so the sums do
    not depend on the thread count. probe_w: (n_chunks, 3) f64 [m^3] each chunk's signed volume
    and its volume below the planes Z = z_a and Z = z_b (`sums`).
    """

    CHUNK = 2048

    def __init__(self, mf, st, groups: dict):
        self.mf, self.st, self.names = mf, st, tuple(groups)
        blocks = [np.asarray(t, np.int64).reshape(-1, 4) for t in groups.values()]
        tets = np.concatenate(blocks) if blocks else np.zeros((0, 4), np.int64)
        if len(tets) and (tets.min() < 0 or tets.max() >= mf.n_nodes):
            raise ValueError("TetVolumes: tet node ids outside the mesh")
        starts, ends, group, row = [], [], [], 0
        for g, b in enumerate(blocks):
            for c in range(0, len(b), self.CHUNK):
                starts.append(row + c)
                ends.append(row + min(c + self.CHUNK, len(b)))
                group.append(g)
            row += len(b)
        self.chunk_group = np.asarray(group, np.int64)
        self.n, self.n_chunks = len(tets), len(starts)
        self.probe_tets = ti.Vector.field(4, ti.i32, shape=max(self.n, 1))
        self.chunk_start = ti.field(ti.i32, shape=max(self.n_chunks, 1))
        self.chunk_end = ti.field(ti.i32, shape=max(self.n_chunks, 1))
        self.probe_w = ti.Vector.field(3, ti.f64, shape=max(self.n_chunks, 1))
        if self.n:
            self.probe_tets.from_numpy(np.ascontiguousarray(tets, np.int32))
            self.chunk_start.from_numpy(np.asarray(starts, np.int32))
            self.chunk_end.from_numpy(np.asarray(ends, np.int32))

    @ti.kernel
    def _volumes(self, z_a: ti.f64, z_b: ti.f64):
        for k in range(self.n_chunks):
            acc = ti.Vector([0.0, 0.0, 0.0], ti.f64)
            for t in range(self.chunk_start[k], self.chunk_end[k]):  # serial within the chunk
                ids = self.probe_tets[t]
                p = ti.Matrix.zero(ti.f64, 4, 3)
                for j in ti.static(range(4)):
                    x = ti.cast(self.mf.node_x0[ids[j]], ti.f64) + ti.cast(self.st.node_u[ids[j]], ti.f64)
                    for d in ti.static(range(3)):
                        p[j, d] = x[d]
                a = ti.Vector([p[1, 0] - p[0, 0], p[1, 1] - p[0, 1], p[1, 2] - p[0, 2]])
                b = ti.Vector([p[2, 0] - p[0, 0], p[2, 1] - p[0, 1], p[2, 2] - p[0, 2]])
                c = ti.Vector([p[3, 0] - p[0, 0], p[3, 1] - p[0, 1], p[3, 2] - p[0, 2]])
                v = a.dot(b.cross(c)) / 6.0
                fa = fraction_below(p[0, 2], p[1, 2], p[2, 2], p[3, 2], z_a)
                fb = fraction_below(p[0, 2], p[1, 2], p[2, 2], p[3, 2], z_b)
                acc += ti.Vector([v, v * fa, v * fb])
            self.probe_w[k] = acc

    def sums(self, z_a: float = -np.inf, z_b: float = -np.inf) -> dict[str, np.ndarray]:
        """{group: (3,) f64 [m^3]} each group's signed volume and its volume below Z = z_a and
        Z = z_b [m] at the current positions (-inf: nothing below)."""
        out = {n: np.zeros(3) for n in self.names}
        if self.n_chunks == 0:
            return out
        self._volumes(max(float(z_a), -1e300), max(float(z_b), -1e300))
        w = self.probe_w.to_numpy()[: self.n_chunks]
        for k, g in enumerate(self.chunk_group):  # in chunk order: the same sum on every machine
            out[self.names[g]] += w[k]
        return out
