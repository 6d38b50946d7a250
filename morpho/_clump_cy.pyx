# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled kernels of the grid method of :func:`morpho.clump.sphere_clump` (private).

Every kernel has a NumPy reference in :mod:`morpho.clump` (``_np_*``) that the tests check it against and that
:mod:`morpho.clump` falls back to when this extension is not built.

* :func:`plane_depth`: ``min_f (o_f - n_f . p)`` of many points (depth in the inner mesh polytope).
* :class:`SoftDepth`: soft inscribed radius ``D(c) = -tau log sum_f exp(-(o_f - n_f . c) / tau)`` and its gradient,
  over a per-sphere list of the planes near the closest one, rebuilt for a sphere only when its centre has moved
  farther than ``move`` from where the list was made (the planes left out weigh less than ``exp(-cut)``).
* :class:`GridObjective`: smoothed symmetric difference ``(sum_j t_j + u_j - 2 t_j u_j) / sum_j t_j`` between a
  sphere union and the grain on the nodes of a regular grid, with the soft union ``u_j = S_j / (1 + S_j)``,
  ``S_j = sum_i exp((r_i - |x_j - c_i|) / h)`` over the pairs with ``|x_j - c_i| < r_i + zcut h``, and its analytic
  gradient. The nodes near a sphere are the sub-block of the grid in its bounding box (no neighbour search).
* :func:`greedy_cover`: lazy greedy maximum coverage of points by candidate spheres.
"""
from libc.math cimport sqrt, exp, log, floor, ceil, INFINITY

import numpy as np
cimport numpy as cnp

cnp.import_array()


def plane_depth(const double[:, ::1] normals, const double[::1] offsets, const double[:, ::1] points):
    """(n,) float: ``min_f (offsets_f - normals_f . points_i)`` for every point (n, 3)."""
    cdef Py_ssize_t n = points.shape[0], F = normals.shape[0], i, f
    cdef double px, py, pz, d, best
    out = np.empty(n, dtype=np.float64)
    cdef double[::1] o = out
    with nogil:
        for i in range(n):
            px = points[i, 0]
            py = points[i, 1]
            pz = points[i, 2]
            best = INFINITY
            for f in range(F):
                d = offsets[f] - normals[f, 0] * px - normals[f, 1] * py - normals[f, 2] * pz
                if d < best:
                    best = d
            o[i] = best
    return out


cdef class SoftDepth:
    """Soft inscribed radius of sphere centres in a polytope ``normals . x <= offsets``, with its gradient.

    Parameters
    ----------
    normals : (F, 3) float
    offsets : (F,) float
    k : int
        Number of spheres.
    """

    cdef double[:, ::1] N
    cdef double[::1] o
    cdef int[:, ::1] idx
    cdef int[::1] cnt
    cdef double[:, ::1] anchor
    cdef double tau, move, cut
    cdef public long rebuilds
    cdef object _keep

    def __init__(self, normals, offsets, int k):
        self._keep = (np.ascontiguousarray(normals, dtype=np.float64), np.ascontiguousarray(offsets, dtype=np.float64))
        self.N = self._keep[0]
        self.o = self._keep[1]
        self.idx = np.zeros((k, self.N.shape[0]), dtype=np.int32)
        self.cnt = np.zeros(k, dtype=np.int32)
        self.anchor = np.full((k, 3), np.inf)
        self.tau = 1.0
        self.move = 0.0
        self.cut = 12.0
        self.rebuilds = 0

    def reset(self, double tau, double move, double cut):
        """New softness ``tau``; every plane list is rebuilt at the next call (valid for moves up to ``move``)."""
        self.tau = tau
        self.move = move
        self.cut = cut
        self.anchor[:, :] = INFINITY

    cdef void _rebuild(self, Py_ssize_t i, double cx, double cy, double cz) noexcept nogil:
        cdef Py_ssize_t F = self.N.shape[0], f
        cdef double d, dmin = INFINITY, lim
        cdef int m = 0
        for f in range(F):
            d = self.o[f] - self.N[f, 0] * cx - self.N[f, 1] * cy - self.N[f, 2] * cz
            if d < dmin:
                dmin = d
        lim = dmin + self.cut * self.tau + 2.0 * self.move
        for f in range(F):
            d = self.o[f] - self.N[f, 0] * cx - self.N[f, 1] * cy - self.N[f, 2] * cz
            if d <= lim:
                self.idx[i, m] = <int>f
                m += 1
        self.cnt[i] = m
        self.anchor[i, 0] = cx
        self.anchor[i, 1] = cy
        self.anchor[i, 2] = cz

    def __call__(self, const double[:, ::1] c, double[::1] D, double[:, ::1] dD):
        """Fill ``D`` (k,) with the soft depths of the centres ``c`` (k, 3) and ``dD`` (k, 3) with their gradients."""
        cdef Py_ssize_t k = c.shape[0], i, j, f, jbest
        cdef double cx, cy, cz, ax, ay, az, d, dmin, s, e, gx, gy, gz, tau = self.tau, mv2 = self.move * self.move
        cdef long nreb = 0
        with nogil:
            for i in range(k):
                cx = c[i, 0]
                cy = c[i, 1]
                cz = c[i, 2]
                ax = cx - self.anchor[i, 0]
                ay = cy - self.anchor[i, 1]
                az = cz - self.anchor[i, 2]
                if not (ax * ax + ay * ay + az * az <= mv2):
                    self._rebuild(i, cx, cy, cz)
                    nreb += 1
                dmin = INFINITY
                jbest = 0
                for j in range(self.cnt[i]):
                    f = self.idx[i, j]
                    d = self.o[f] - self.N[f, 0] * cx - self.N[f, 1] * cy - self.N[f, 2] * cz
                    if d < dmin:
                        dmin = d
                        jbest = j
                if tau <= 0.0:  # hard minimum: the nearest plane
                    D[i] = dmin
                    f = self.idx[i, jbest]
                    dD[i, 0] = -self.N[f, 0]
                    dD[i, 1] = -self.N[f, 1]
                    dD[i, 2] = -self.N[f, 2]
                    continue
                s = 0.0
                gx = 0.0
                gy = 0.0
                gz = 0.0
                for j in range(self.cnt[i]):
                    f = self.idx[i, j]
                    d = self.o[f] - self.N[f, 0] * cx - self.N[f, 1] * cy - self.N[f, 2] * cz
                    e = exp((dmin - d) / tau)
                    s += e
                    gx += e * self.N[f, 0]
                    gy += e * self.N[f, 1]
                    gz += e * self.N[f, 2]
                D[i] = dmin - tau * log(s)
                dD[i, 0] = -gx / s
                dD[i, 1] = -gy / s
                dD[i, 2] = -gz / s
        self.rebuilds += nreb


cdef class GridObjective:
    """Smoothed symmetric difference of a sphere union and a voxelised grain on a regular grid, with its gradient.

    Parameters
    ----------
    t : (nx, ny, nz) uint8
        Grain indicator at the grid nodes ``origin + (i, j, k) spacing``.
    origin : (3,) float
    spacing : float
    """

    cdef const unsigned char[::1] t
    cdef Py_ssize_t nx, ny, nz
    cdef double ox, oy, oz, sp
    cdef public double nin
    cdef public Py_ssize_t npairs, ntouched
    cdef double[::1] S
    cdef int[::1] touched
    cdef int[::1] pp
    cdef double[::1] pe, px, py, pz
    cdef unsigned char[::1] mark
    cdef Py_ssize_t[::1] start
    cdef object _keep

    def __init__(self, t, origin, double spacing):
        tt = np.ascontiguousarray(t, dtype=np.uint8)
        if tt.ndim != 3:
            raise ValueError("t must be a 3-d grid")
        self._keep = tt
        self.nx, self.ny, self.nz = tt.shape[0], tt.shape[1], tt.shape[2]
        self.t = tt.reshape(-1)
        self.ox, self.oy, self.oz = float(origin[0]), float(origin[1]), float(origin[2])
        self.sp = spacing
        self.nin = float(tt.sum())
        n = tt.size
        self.S = np.zeros(n, dtype=np.float64)
        self.touched = np.zeros(n, dtype=np.int32)
        self.mark = np.zeros(n, dtype=np.uint8)
        self.start = np.zeros(1, dtype=np.intp)
        self._grow(max(n, 1024))

    def _grow(self, Py_ssize_t m):
        self.pp = np.zeros(m, dtype=np.int32)
        self.pe = np.zeros(m, dtype=np.float64)
        self.px = np.zeros(m, dtype=np.float64)
        self.py = np.zeros(m, dtype=np.float64)
        self.pz = np.zeros(m, dtype=np.float64)

    cdef inline void _block(self, double c, double R, double o, Py_ssize_t n, Py_ssize_t* a,
                            Py_ssize_t* b) noexcept nogil:
        # node indices i with |o + i sp - c| <= R, clipped to [0, n): the half-open range [a, b)
        cdef double lo = ceil((c - R - o) / self.sp), hi = floor((c + R - o) / self.sp)
        if lo < 0:
            lo = 0
        if hi > n - 1:
            hi = n - 1
        a[0] = <Py_ssize_t>lo
        b[0] = <Py_ssize_t>hi + 1
        if b[0] < a[0]:
            b[0] = a[0]

    def __call__(self, const double[:, ::1] c, const double[::1] r, double h, double zcut, double[:, ::1] gc,
                 double[::1] gr, double zdeep=INFINITY):
        """Objective (float); fills ``gc`` (k, 3) and ``gr`` (k,) with its gradients in the centres and radii.

        Nodes with ``z > zdeep`` for some sphere are saturated: ``u = 1`` there, and no gradient flows through them
        (their weight ``1 / (1 + S)^2 < exp(-2 zdeep)``).
        """
        cdef Py_ssize_t k = c.shape[0], i, ix, iy, iz, a0, b0, a1, b1, a2, b2, p, q, m, need = 0, ntouch = 0
        cdef double R, R2, Rd2, cx, cy, cz, dx, dy, dz, dy2, d2, rho, z, e, w, s, u, val = 0.0, inv_h = 1.0 / h
        cdef double g, sgx, sgy, sgz, sgr, rd, ri
        cdef Py_ssize_t nyz = self.ny * self.nz
        # pass 0: an upper bound of the pair count (bounding blocks)
        for i in range(k):
            R = r[i] + zcut * h
            if R <= 0:
                continue
            self._block(c[i, 0], R, self.ox, self.nx, &a0, &b0)
            self._block(c[i, 1], R, self.oy, self.ny, &a1, &b1)
            self._block(c[i, 2], R, self.oz, self.nz, &a2, &b2)
            need += (b0 - a0) * (b1 - a1) * (b2 - a2)
        if need > self.pp.shape[0]:
            self._grow(int(1.25 * need) + 16)
        if self.start.shape[0] < k + 1:
            self.start = np.zeros(k + 1, dtype=np.intp)
        with nogil:
            # pass 1: soft union S at every node near a sphere; per pair the node, e and e (x - c) / rho
            m = 0
            for i in range(k):
                ri = r[i]
                R = ri + zcut * h
                self.start[i] = m
                if R <= 0:
                    continue
                R2 = R * R
                rd = ri - zdeep * h
                Rd2 = rd * rd if rd > 0 else -1.0
                cx = c[i, 0]
                cy = c[i, 1]
                cz = c[i, 2]
                self._block(cx, R, self.ox, self.nx, &a0, &b0)
                self._block(cy, R, self.oy, self.ny, &a1, &b1)
                self._block(cz, R, self.oz, self.nz, &a2, &b2)
                for ix in range(a0, b0):
                    dx = self.ox + ix * self.sp - cx
                    for iy in range(a1, b1):
                        dy = self.oy + iy * self.sp - cy
                        dy2 = dx * dx + dy * dy
                        if dy2 >= R2:
                            continue
                        p = ix * nyz + iy * self.nz
                        for iz in range(a2, b2):
                            dz = self.oz + iz * self.sp - cz
                            d2 = dy2 + dz * dz
                            if d2 >= R2:
                                continue
                            q = p + iz
                            if self.mark[q] == 0:
                                self.touched[ntouch] = <int>q
                                ntouch += 1
                                self.mark[q] = 1
                            if d2 < Rd2:
                                self.mark[q] = 2  # saturated
                                continue
                            if self.mark[q] == 2:
                                continue
                            rho = sqrt(d2) + 1e-12
                            z = (ri - rho) * inv_h
                            if z > 40.0:
                                z = 40.0
                            e = exp(z)
                            self.S[q] += e
                            self.pp[m] = <int>q
                            self.pe[m] = e
                            e = e / rho
                            self.px[m] = e * dx
                            self.py[m] = e * dy
                            self.pz[m] = e * dz
                            m += 1
            self.start[k] = m
            self.npairs = m
            self.ntouched = ntouch
            # value over the touched nodes; S becomes the gradient weight (1 - 2 t) / ((1 + S)^2 h nin)
            for p in range(ntouch):
                q = self.touched[p]
                w = 1.0 - 2.0 * self.t[q]
                if self.mark[q] == 2:
                    val += w
                    self.S[q] = 0.0
                else:
                    s = self.S[q]
                    u = s / (1.0 + s)
                    val += u * w
                    self.S[q] = w / ((1.0 + s) * (1.0 + s) * h * self.nin)
            # pass 2: gradients from the stored pairs
            for i in range(k):
                sgx = 0.0
                sgy = 0.0
                sgz = 0.0
                sgr = 0.0
                for m in range(self.start[i], self.start[i + 1]):
                    g = self.S[self.pp[m]]
                    sgr += g * self.pe[m]
                    sgx += g * self.px[m]
                    sgy += g * self.py[m]
                    sgz += g * self.pz[m]
                gr[i] = sgr
                gc[i, 0] = sgx
                gc[i, 1] = sgy
                gc[i, 2] = sgz
            for p in range(ntouch):
                q = self.touched[p]
                self.S[q] = 0.0
                self.mark[q] = 0
        return 1.0 + val / self.nin

    def coverage(self, const double[:, ::1] c, const double[::1] r):
        """Hard union on the grid nodes: ``(count, owner)``, each (nx * ny * nz,) int32 (spheres containing a node,
        and the last of them, -1 for none)."""
        cdef Py_ssize_t k = c.shape[0], i, ix, iy, iz, a0, b0, a1, b1, a2, b2, p
        cdef double R, cx, cy, cz, dx, dy, dz
        cdef Py_ssize_t nyz = self.ny * self.nz
        count_a = np.zeros(self.nx * nyz, dtype=np.int32)
        owner_a = np.full(self.nx * nyz, -1, dtype=np.int32)
        cdef int[::1] count = count_a, owner = owner_a
        with nogil:
            for i in range(k):
                R = r[i]
                if R <= 0:
                    continue
                cx = c[i, 0]
                cy = c[i, 1]
                cz = c[i, 2]
                self._block(cx, R, self.ox, self.nx, &a0, &b0)
                self._block(cy, R, self.oy, self.ny, &a1, &b1)
                self._block(cz, R, self.oz, self.nz, &a2, &b2)
                for ix in range(a0, b0):
                    dx = self.ox + ix * self.sp - cx
                    for iy in range(a1, b1):
                        dy = self.oy + iy * self.sp - cy
                        p = ix * nyz + iy * self.nz
                        for iz in range(a2, b2):
                            dz = self.oz + iz * self.sp - cz
                            if dx * dx + dy * dy + dz * dz <= R * R:
                                count[p + iz] += 1
                                owner[p + iz] = <int>i
        return count_a, owner_a


def greedy_cover(const double[:, ::1] cand, const double[::1] rc, const double[:, ::1] cover, int n_pick,
                 int first, long min_count):
    """Lazy greedy maximum coverage: indices (m,) int64 of at most ``n_pick`` candidate spheres ``(cand, rc)``.

    Each pick adds the candidate covering the most not-yet-covered points of ``cover`` (n, 3); ``first`` >= 0 is
    picked first. Stops early when the best gain is ``<= min_count`` points. Gains only shrink (the objective is
    submodular), so a candidate whose refreshed gain still beats every stale gain is the true best.
    """
    cdef Py_ssize_t nc = cand.shape[0], ncov = cover.shape[0], i, j, best, picked = 0
    cdef double cx, cy, cz, r2, dx, dy, dz, other
    gain_a = np.zeros(nc, dtype=np.float64)
    covered_a = np.zeros(ncov, dtype=np.uint8)
    out_a = np.zeros(max(n_pick, 0), dtype=np.int64)
    fresh_a = np.zeros(nc, dtype=np.uint8)
    cdef double[::1] gain = gain_a
    cdef unsigned char[::1] covered = covered_a, fresh = fresh_a
    cdef long[::1] out = out_a
    cdef long g
    with nogil:
        for i in range(nc):
            cx = cand[i, 0]
            cy = cand[i, 1]
            cz = cand[i, 2]
            r2 = rc[i] * rc[i]
            g = 0
            for j in range(ncov):
                dx = cover[j, 0] - cx
                dy = cover[j, 1] - cy
                dz = cover[j, 2] - cz
                if dx * dx + dy * dy + dz * dz <= r2:
                    g += 1
            gain[i] = g
        while picked < n_pick:
            if picked == 0 and first >= 0:
                best = first
            else:
                while True:
                    best = -1
                    for i in range(nc):
                        if gain[i] >= 0 and (best < 0 or gain[i] > gain[best]):
                            best = i
                    if best < 0 or fresh[best]:
                        break
                    # refresh the stale gain of the leader
                    cx = cand[best, 0]
                    cy = cand[best, 1]
                    cz = cand[best, 2]
                    r2 = rc[best] * rc[best]
                    g = 0
                    for j in range(ncov):
                        if covered[j]:
                            continue
                        dx = cover[j, 0] - cx
                        dy = cover[j, 1] - cy
                        dz = cover[j, 2] - cz
                        if dx * dx + dy * dy + dz * dz <= r2:
                            g += 1
                    gain[best] = g
                    fresh[best] = 1
                    other = -1.0
                    for i in range(nc):
                        if i != best and gain[i] >= 0 and gain[i] > other:
                            other = gain[i]
                    if gain[best] >= other:
                        break
                if best < 0 or gain[best] <= min_count:
                    break
            out[picked] = best
            picked += 1
            gain[best] = -1.0
            cx = cand[best, 0]
            cy = cand[best, 1]
            cz = cand[best, 2]
            r2 = rc[best] * rc[best]
            for j in range(ncov):
                if covered[j]:
                    continue
                dx = cover[j, 0] - cx
                dy = cover[j, 1] - cy
                dz = cover[j, 2] - cz
                if dx * dx + dy * dy + dz * dz <= r2:
                    covered[j] = 1
            for i in range(nc):
                fresh[i] = 0
    return out_a[:picked]
