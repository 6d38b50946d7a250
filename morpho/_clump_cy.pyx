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
from libc.math cimport sqrt, exp, log, floor, ceil, fabs, INFINITY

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
        if c.shape[0] > self.cnt.shape[0] or D.shape[0] < c.shape[0] or dD.shape[0] < c.shape[0]:
            raise ValueError("SoftDepth: more centres than spheres, or output arrays too short")
        if c.shape[0]:
            self._eval(&c[0, 0], c.shape[0], &D[0], &dD[0, 0])

    cdef void _eval(self, const double* c, Py_ssize_t k, double* D, double* dD) noexcept nogil:
        # c (k, 3), D (k,), dD (k, 3), C-contiguous
        cdef Py_ssize_t i, j, f, jbest
        cdef double cx, cy, cz, ax, ay, az, d, dmin, s, e, gx, gy, gz, tau = self.tau, mv2 = self.move * self.move
        cdef long nreb = 0
        for i in range(k):
            cx = c[3 * i]
            cy = c[3 * i + 1]
            cz = c[3 * i + 2]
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
                dD[3 * i] = -self.N[f, 0]
                dD[3 * i + 1] = -self.N[f, 1]
                dD[3 * i + 2] = -self.N[f, 2]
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
            dD[3 * i] = -gx / s
            dD[3 * i + 1] = -gy / s
            dD[3 * i + 2] = -gz / s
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


# ------------------------------------------------------------------------------------------------------------------
# fast method (method="optimized"): column-run objective, compiled objective composition and projected L-BFGS
# ------------------------------------------------------------------------------------------------------------------

include "_fexp.pxi"


cdef inline double _floor(double x) noexcept nogil:
    # floor for |x| < 2^62 without the libm call (the build has no SSE4.1 rounding instruction)
    cdef double t = <double>(<long long>x)
    return t - 1.0 if t > x else t


cdef inline void _z_range(double zlo, double zhi, double o, double inv_sp, Py_ssize_t n, Py_ssize_t* a,
                          Py_ssize_t* b) noexcept nogil:
    # node indices i with zlo <= o + i sp <= zhi (up to rounding at the ends: the caller tests every node exactly),
    # clipped to [0, n): the half-open range [a, b)
    cdef double lo = -_floor(-(zlo - o) * inv_sp), hi = _floor((zhi - o) * inv_sp)
    if lo < 0:
        lo = 0
    if hi > n - 1:
        hi = n - 1
    a[0] = <Py_ssize_t>lo
    b[0] = <Py_ssize_t>hi + 1
    if b[0] < a[0]:
        b[0] = a[0]


cdef inline void _node_range(double c, double R, double o, double sp, Py_ssize_t n, Py_ssize_t* a,
                             Py_ssize_t* b) noexcept nogil:
    # node indices i with |o + i sp - c| <= R, clipped to [0, n): the half-open range [a, b)
    cdef double lo = ceil((c - R - o) / sp), hi = floor((c + R - o) / sp)
    if lo < 0:
        lo = 0
    if hi > n - 1:
        hi = n - 1
    a[0] = <Py_ssize_t>lo
    b[0] = <Py_ssize_t>hi + 1
    if b[0] < a[0]:
        b[0] = a[0]


cdef inline void _column_range(double cz, double dxy2, double lim2, double oz, double sp, Py_ssize_t nz,
                               Py_ssize_t* a, Py_ssize_t* b) noexcept nogil:
    # the nodes iz of one column with dxy2 + (oz + iz sp - cz)^2 < lim2 (exact test at the ends): [a, b), maybe empty
    cdef double zr, dz
    cdef Py_ssize_t lo, hi
    if dxy2 >= lim2:
        a[0] = 0
        b[0] = 0
        return
    zr = sqrt(lim2 - dxy2)
    _node_range(cz, zr, oz, sp, nz, &lo, &hi)
    hi -= 1  # inclusive
    while lo <= hi:
        dz = oz + lo * sp - cz
        if dxy2 + dz * dz < lim2:
            break
        lo += 1
    while hi >= lo:
        dz = oz + hi * sp - cz
        if dxy2 + dz * dz < lim2:
            break
        hi -= 1
    if lo <= hi:
        while lo > 0:
            dz = oz + (lo - 1) * sp - cz
            if not (dxy2 + dz * dz < lim2):
                break
            lo -= 1
        while hi < nz - 1:
            dz = oz + (hi + 1) * sp - cz
            if not (dxy2 + dz * dz < lim2):
                break
            hi += 1
    a[0] = lo
    b[0] = hi + 1 if hi >= lo else lo


cdef class FastGrid:
    """The objective of :class:`GridObjective` (same value and gradient), evaluated with fewer operations.

    * A first pass flags the saturated nodes of every sphere (``|x - c| < r - zdeep h``: ``u = 1``, no gradient), so
      that the second pass (soft union ``S`` and the sphere-node pairs) skips them whichever sphere saturates them
      (:class:`GridObjective` only skips those saturated by an earlier sphere).
    * ``exp`` is an inlined, branch-free polynomial (:func:`fast_exp`, a few ulp from libm).
    * One division per node (``1 / (1 + S)``) instead of two.

    Parameters
    ----------
    t : (nx, ny, nz) uint8
        Grain indicator at the grid nodes ``origin + (i, j, k) spacing``.
    origin : (3,) float
    spacing : float
    """

    cdef Py_ssize_t nx, ny, nz, n
    cdef double ox, oy, oz, sp
    cdef public double nin
    cdef public Py_ssize_t npairs, ntouched
    cdef double[::1] w, S
    cdef unsigned char[::1] mark
    cdef int[::1] touched, pp
    cdef double[::1] pe, px, py, pz
    cdef Py_ssize_t[::1] start
    cdef object _keep

    def __init__(self, t, origin, double spacing):
        tt = np.ascontiguousarray(t, dtype=np.uint8)
        if tt.ndim != 3:
            raise ValueError("t must be a 3-d grid")
        if not spacing > 0:
            raise ValueError(f"spacing must be > 0, got {spacing!r}")
        self._keep = tt
        self.nx, self.ny, self.nz = tt.shape[0], tt.shape[1], tt.shape[2]
        self.n = tt.size
        self.ox, self.oy, self.oz = float(origin[0]), float(origin[1]), float(origin[2])
        self.sp = spacing
        self.nin = float(tt.sum())
        self.w = 1.0 - 2.0 * tt.reshape(-1).astype(np.float64)
        self.S = np.zeros(self.n, dtype=np.float64)
        self.mark = np.zeros(self.n, dtype=np.uint8)
        self.touched = np.zeros(self.n, dtype=np.int32)
        self.start = np.zeros(1, dtype=np.intp)
        self._grow(max(self.n, 1024))

    def _grow(self, Py_ssize_t m):
        self.pp = np.zeros(m, dtype=np.int32)
        self.pe = np.zeros(m, dtype=np.float64)
        self.px = np.zeros(m, dtype=np.float64)
        self.py = np.zeros(m, dtype=np.float64)
        self.pz = np.zeros(m, dtype=np.float64)

    cdef double _eval(self, const double* c, const double* r, Py_ssize_t k, double h, double zcut, double zdeep,
                      double* gc, double* gr) except? -1.0:
        # c (k, 3), r (k,), gc (k, 3), gr (k,), C-contiguous
        cdef Py_ssize_t i, ix, iy, iz, a0, b0, a1, b1, a2, b2, p, q, m, need = 0, ntouch = 0, j
        cdef double R, R2, Rd2, rd, cx, cy, cz, dx, dy, dz, dy2, d2, rho, z, e, s, ri, inv_h = 1.0 / h
        cdef double val = 0.0, wq, scale = 1.0 / (h * self.nin), sgx, sgy, sgz, sgr, g, zr, inv_sp = 1.0 / self.sp
        cdef Py_ssize_t nyz = self.ny * self.nz, nz = self.nz, i0, i1
        cdef double sp = self.sp, ox = self.ox, oy = self.oy, oz = self.oz
        # pass 0: an upper bound of the pair count (bounding blocks)
        for i in range(k):
            R = r[i] + zcut * h
            if R <= 0:
                continue
            _node_range(c[3 * i], R, ox, sp, self.nx, &a0, &b0)
            _node_range(c[3 * i + 1], R, oy, sp, self.ny, &a1, &b1)
            _node_range(c[3 * i + 2], R, oz, sp, nz, &a2, &b2)
            need += (b0 - a0) * (b1 - a1) * (b2 - a2)
        if need > self.pp.shape[0]:
            self._grow(int(1.25 * need) + 16)
        if self.start.shape[0] < k + 1:
            self.start = np.zeros(k + 1, dtype=np.intp)
        cdef double* S = &self.S[0]
        cdef double* W = &self.w[0]
        cdef unsigned char* MK = &self.mark[0]
        cdef int* TO = &self.touched[0]
        cdef int* pp = &self.pp[0]
        cdef double* pe = &self.pe[0]
        cdef double* px = &self.px[0]
        cdef double* py = &self.py[0]
        cdef double* pz = &self.pz[0]
        cdef Py_ssize_t* st = &self.start[0]
        # pass 1a: saturated nodes of every sphere (mark 2); per column only the z range of the ball (exact test per
        # node)
        for i in range(k):
            rd = r[i] - zdeep * h
            if not rd > 0:
                continue
            Rd2 = rd * rd
            cx = c[3 * i]
            cy = c[3 * i + 1]
            cz = c[3 * i + 2]
            _node_range(cx, rd, ox, sp, self.nx, &a0, &b0)
            _node_range(cy, rd, oy, sp, self.ny, &a1, &b1)
            for ix in range(a0, b0):
                dx = ox + ix * sp - cx
                for iy in range(a1, b1):
                    dy = oy + iy * sp - cy
                    dy2 = dx * dx + dy * dy
                    if dy2 >= Rd2:
                        continue
                    zr = sqrt(Rd2 - dy2)
                    _z_range(cz - zr, cz + zr, oz, inv_sp, nz, &a2, &b2)
                    p = ix * nyz + iy * nz
                    for iz in range(a2, b2):
                        dz = oz + iz * sp - cz
                        if dy2 + dz * dz < Rd2:
                            q = p + iz
                            if MK[q] == 0:
                                TO[ntouch] = <int>q
                                ntouch += 1
                            MK[q] = 2
        # pass 1b: soft union S at the unsaturated nodes near a sphere; per pair the node, e and e (x - c) / rho. Per
        # column the z range of the ball of radius r + zcut h, without the part surely inside its own saturated ball
        m = 0
        for i in range(k):
            ri = r[i]
            R = ri + zcut * h
            st[i] = m
            if R <= 0:
                continue
            R2 = R * R
            rd = ri - zdeep * h
            Rd2 = rd * rd if rd > 0 else -1.0
            cx = c[3 * i]
            cy = c[3 * i + 1]
            cz = c[3 * i + 2]
            _node_range(cx, R, ox, sp, self.nx, &a0, &b0)
            _node_range(cy, R, oy, sp, self.ny, &a1, &b1)
            for ix in range(a0, b0):
                dx = ox + ix * sp - cx
                for iy in range(a1, b1):
                    dy = oy + iy * sp - cy
                    dy2 = dx * dx + dy * dy
                    if dy2 >= R2:
                        continue
                    zr = sqrt(R2 - dy2)
                    _z_range(cz - zr, cz + zr, oz, inv_sp, nz, &a2, &b2)
                    # [i0, i1): nodes surely inside the saturated ball (one node of margin at both ends, flagged by 1a)
                    i0 = b2
                    i1 = b2
                    if dy2 < Rd2:
                        zr = sqrt(Rd2 - dy2)
                        _z_range(cz - zr, cz + zr, oz, inv_sp, nz, &i0, &i1)
                        i0 += 1
                        i1 -= 1
                        if i1 <= i0:
                            i0 = b2
                            i1 = b2
                    p = ix * nyz + iy * nz
                    iz = a2
                    while iz < b2:
                        if iz == i0:
                            iz = i1
                            continue
                        dz = oz + iz * sp - cz
                        d2 = dy2 + dz * dz
                        q = p + iz
                        iz += 1
                        if d2 >= R2 or MK[q] == 2:
                            continue
                        if MK[q] == 0:
                            TO[ntouch] = <int>q
                            ntouch += 1
                            MK[q] = 1
                        rho = sqrt(d2) + 1e-12
                        z = (ri - rho) * inv_h
                        if z > 40.0:
                            z = 40.0
                        e = _fexp(z)
                        S[q] += e
                        pp[m] = <int>q
                        pe[m] = e
                        e = e / rho
                        px[m] = e * dx
                        py[m] = e * dy
                        pz[m] = e * dz
                        m += 1
        st[k] = m
        self.npairs = m
        self.ntouched = ntouch
        # value over the touched nodes; S becomes the gradient weight (1 - 2 t) / ((1 + S)^2 h nin), 0 if saturated
        for j in range(ntouch):
            q = TO[j]
            wq = W[q]
            if MK[q] == 2:
                val += wq
                S[q] = 0.0
            else:
                s = S[q]
                e = 1.0 / (1.0 + s)
                val += wq * s * e
                S[q] = wq * scale * e * e
        # pass 2: gradients from the stored pairs
        for i in range(k):
            sgx = 0.0
            sgy = 0.0
            sgz = 0.0
            sgr = 0.0
            for m in range(st[i], st[i + 1]):
                g = S[pp[m]]
                sgr += g * pe[m]
                sgx += g * px[m]
                sgy += g * py[m]
                sgz += g * pz[m]
            gr[i] = sgr
            gc[3 * i] = sgx
            gc[3 * i + 1] = sgy
            gc[3 * i + 2] = sgz
        for j in range(ntouch):
            q = TO[j]
            S[q] = 0.0
            MK[q] = 0
        return 1.0 + val / self.nin

    def __call__(self, const double[:, ::1] c, const double[::1] r, double h, double zcut, double[:, ::1] gc,
                 double[::1] gr, double zdeep=INFINITY):
        """Objective (float); fills ``gc`` (k, 3) and ``gr`` (k,) with its gradients in the centres and radii (the
        same as :class:`GridObjective`, ``zdeep`` included)."""
        cdef Py_ssize_t k = c.shape[0]
        if r.shape[0] != k or gc.shape[0] != k or gr.shape[0] != k:
            raise ValueError("c (k, 3), r (k,), gc (k, 3) and gr (k,) must have the same k")
        if k == 0:
            return 1.0
        return self._eval(&c[0, 0], &r[0], k, h, zcut, zdeep, &gc[0, 0], &gr[0])

    def coverage(self, const double[:, ::1] c, const double[::1] r):
        """Hard union on the grid nodes: ``(count, owner)``, each (nx * ny * nz,) int32 (as
        :meth:`GridObjective.coverage`)."""
        cdef Py_ssize_t k = c.shape[0], i, ix, iy, iz, a0, b0, a1, b1, a2, b2, p
        cdef double R, cx, cy, cz, dx, dy, dz
        cdef Py_ssize_t nyz = self.ny * self.nz
        count_a = np.zeros(self.n, dtype=np.int32)
        owner_a = np.full(self.n, -1, dtype=np.int32)
        cdef int[::1] count = count_a, owner = owner_a
        with nogil:
            for i in range(k):
                R = r[i]
                if R <= 0:
                    continue
                cx = c[i, 0]
                cy = c[i, 1]
                cz = c[i, 2]
                _node_range(cx, R, self.ox, self.sp, self.nx, &a0, &b0)
                _node_range(cy, R, self.oy, self.sp, self.ny, &a1, &b1)
                _node_range(cz, R, self.oz, self.sp, self.nz, &a2, &b2)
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


cdef class ClumpProblem:
    """The objective of the fast method as a function of the optimisation vector, with its gradient.

    Inscribed spheres (``depth`` given): ``x`` = the centres (3 k,), radii = the soft depth ``D(c)``, gradient
    ``gc + gr dD/dc``. Free radii (``depth=None``): ``x`` = centres then radii (4 k,), gradient ``(gc, gr)``.
    Calling it from Python (``f, g = problem(x)``) is the NumPy-visible form used by the reference optimiser
    :func:`morpho.clump._lbfgs_box`; :func:`lbfgs_box` calls the same evaluation without Python in the loop.

    Parameters
    ----------
    grid : FastGrid
    depth : SoftDepth or None
    k : int
        Number of spheres.
    h, zcut, zdeep : float
        Smoothing width and cut-offs of :class:`FastGrid`.
    """

    cdef FastGrid F
    cdef SoftDepth depth
    cdef public Py_ssize_t k, nfev
    cdef public double h, zcut, zdeep
    cdef double[::1] rr, D, gr, dD, gc

    def __init__(self, FastGrid grid, SoftDepth depth, Py_ssize_t k, double h, double zcut, double zdeep):
        if k < 1:
            raise ValueError("k must be >= 1")
        self.F = grid
        self.depth = depth
        self.k = k
        self.h, self.zcut, self.zdeep = h, zcut, zdeep
        self.rr = np.zeros(k)
        self.D = np.zeros(k)
        self.gr = np.zeros(k)
        self.dD = np.zeros(3 * k)
        self.gc = np.zeros(3 * k)
        self.nfev = 0

    @property
    def n(self):
        """Length of the optimisation vector: 3 k (inscribed) or 4 k (free radii)."""
        return 3 * self.k if self.depth is not None else 4 * self.k

    cdef double evaluate(self, const double* x, double* g) except? -1.0:
        cdef Py_ssize_t k = self.k, i, a
        cdef double v
        self.nfev += 1
        if self.depth is None:
            v = self.F._eval(x, x + 3 * k, k, self.h, self.zcut, self.zdeep, g, g + 3 * k)
            return v
        self.depth._eval(x, k, &self.D[0], &self.dD[0])
        v = self.F._eval(x, &self.D[0], k, self.h, self.zcut, self.zdeep, &self.gc[0], &self.gr[0])
        for i in range(k):
            for a in range(3):
                g[3 * i + a] = self.gc[3 * i + a] + self.gr[i] * self.dD[3 * i + a]
        return v

    def __call__(self, x):
        """``(f, g)``: the objective and its gradient (n,) at ``x`` (n,)."""
        cdef double[::1] xv = np.ascontiguousarray(x, dtype=np.float64)
        if xv.shape[0] != self.n:
            raise ValueError(f"x must have {self.n} entries, got {xv.shape[0]}")
        g = np.empty(self.n)
        cdef double[::1] gv = g
        f = self.evaluate(&xv[0], &gv[0])
        return f, g

    def radii(self, x):
        """(k,) radii of the clump ``x``: the soft depths (inscribed) or the last k entries (free)."""
        xv = np.ascontiguousarray(x, dtype=np.float64)
        if self.depth is None:
            return xv[3 * self.k:].copy()
        c = np.ascontiguousarray(xv[:3 * self.k].reshape(self.k, 3))
        D, dD = np.empty(self.k), np.empty((self.k, 3))
        self.depth(c, D, dD)
        return D


cdef inline double _dot(const double* a, const double* b, Py_ssize_t n) noexcept nogil:
    cdef double s = 0.0
    cdef Py_ssize_t i
    for i in range(n):
        s += a[i] * b[i]
    return s


def lbfgs_box(ClumpProblem problem, x0, lo, hi, int maxiter, double step0, double ftol, int m=8):
    """Projected L-BFGS on ``problem`` in the box ``[lo, hi]``: the algorithm of :func:`morpho.clump._lbfgs_box`
    (its NumPy reference) with the evaluations and the vector algebra compiled.

    Returns
    -------
    x : (n,) float
    f : float
    nfev : int
    """
    cdef Py_ssize_t n = problem.n, i, j, it, ls, nh = 0, head = 0, slot
    xa = np.clip(np.ascontiguousarray(x0, dtype=np.float64), lo, hi)
    loa = np.ascontiguousarray(lo, dtype=np.float64)
    hia = np.ascontiguousarray(hi, dtype=np.float64)
    if xa.shape[0] != n or loa.shape[0] != n or hia.shape[0] != n:
        raise ValueError(f"x0, lo and hi must have {n} entries")
    if m < 1:
        raise ValueError("m must be >= 1")
    cdef double[::1] x = xa, L = loa, H = hia
    cdef double[::1] g = np.empty(n), q = np.empty(n), d = np.empty(n), xn = np.empty(n), gn = np.empty(n)
    cdef double[:, ::1] Sh = np.empty((m, n)), Yh = np.empty((m, n))
    cdef double[::1] RHO = np.empty(m), ALPHA = np.empty(m)
    cdef unsigned char[::1] fr = np.empty(n, dtype=np.uint8)
    cdef double f, fn, a, b, mx, gd, t, sy, yy, dec
    cdef int nfev = 1
    cdef bint ok, anyq, done
    f = problem.evaluate(&x[0], &g[0])
    for it in range(maxiter):
        anyq = False
        for i in range(n):
            fr[i] = not ((x[i] <= L[i] and g[i] > 0.0) or (x[i] >= H[i] and g[i] < 0.0))
            q[i] = g[i] if fr[i] else 0.0
            if q[i] != 0.0:
                anyq = True
        if not anyq:
            break
        # two-loop recursion, newest to oldest then back
        for j in range(nh):
            slot = (head - 1 - j + m) % m
            a = RHO[slot] * _dot(&Sh[slot, 0], &q[0], n)
            ALPHA[slot] = a
            for i in range(n):
                q[i] -= a * Yh[slot, i]
        if nh > 0:
            slot = (head - 1 + m) % m
            a = _dot(&Sh[slot, 0], &Yh[slot, 0], n) / _dot(&Yh[slot, 0], &Yh[slot, 0], n)
        else:
            mx = 0.0
            for i in range(n):
                if fabs(q[i]) > mx:
                    mx = fabs(q[i])
            a = step0 / mx
        for i in range(n):
            q[i] *= a
        for j in range(nh):
            slot = (head - nh + j + m) % m
            b = RHO[slot] * _dot(&Yh[slot, 0], &q[0], n)
            for i in range(n):
                q[i] += (ALPHA[slot] - b) * Sh[slot, i]
        gd = 0.0
        for i in range(n):
            d[i] = -q[i] if fr[i] else 0.0
            gd += g[i] * d[i]
        if gd >= 0.0:  # not a descent direction: restart from the scaled gradient
            nh = 0
            head = 0
            mx = 0.0
            for i in range(n):
                d[i] = -g[i] if fr[i] else 0.0
                if fabs(d[i]) > mx:
                    mx = fabs(d[i])
            for i in range(n):
                d[i] *= step0 / mx
        t = 1.0
        ok = False
        for ls in range(20):
            dec = 0.0
            for i in range(n):
                xn[i] = x[i] + t * d[i]
                if xn[i] < L[i]:
                    xn[i] = L[i]
                elif xn[i] > H[i]:
                    xn[i] = H[i]
                dec += g[i] * (xn[i] - x[i])
            fn = problem.evaluate(&xn[0], &gn[0])
            nfev += 1
            if fn <= f + 1e-4 * dec:
                ok = True
                break
            t *= 0.3
        if not ok:
            break
        sy = 0.0
        yy = 0.0
        for i in range(n):
            q[i] = xn[i] - x[i]  # s
            d[i] = gn[i] - g[i]  # y
            sy += q[i] * d[i]
            yy += d[i] * d[i]
        if sy > 1e-12 * yy:
            slot = head
            for i in range(n):
                Sh[slot, i] = q[i]
                Yh[slot, i] = d[i]
            RHO[slot] = 1.0 / sy
            head = (head + 1) % m
            if nh < m:
                nh += 1
        done = f - fn < ftol * max(fabs(f), fabs(fn), 1e-12)
        for i in range(n):
            x[i] = xn[i]
            g[i] = gn[i]
        f = fn
        if done:
            break
    return xa, f, nfev


cdef long _ball_nodes(unsigned char* mask, Py_ssize_t nx, Py_ssize_t ny, Py_ssize_t nz, double ox, double oy,
                      double oz, double sp, double cx, double cy, double cz, double r, bint clear) noexcept nogil:
    # number of nodes with mask 1 within |x - c| <= r (and set them to 0 when clear)
    cdef Py_ssize_t a0, b0, a1, b1, a2, b2, ix, iy, iz, p
    cdef double dx, dy, dz, dy2, r2 = r * r
    cdef long count = 0
    _node_range(cx, r, ox, sp, nx, &a0, &b0)
    _node_range(cy, r, oy, sp, ny, &a1, &b1)
    _node_range(cz, r, oz, sp, nz, &a2, &b2)
    for ix in range(a0, b0):
        dx = ox + ix * sp - cx
        for iy in range(a1, b1):
            dy = oy + iy * sp - cy
            dy2 = dx * dx + dy * dy
            if dy2 > r2:
                continue
            p = (ix * ny + iy) * nz
            for iz in range(a2, b2):
                if mask[p + iz]:
                    dz = oz + iz * sp - cz
                    if dy2 + dz * dz <= r2:
                        count += 1
                        if clear:
                            mask[p + iz] = 0
    return count


def greedy_cover_grid(const double[:, ::1] cand, const double[::1] rc, t, origin, double spacing, int n_pick,
                      int first, long min_count):
    """:func:`greedy_cover` with the grain nodes of a grid as the points to cover: indices (m,) int64.

    The points are the nodes ``origin + (i, j, k) spacing`` with ``t`` (nx, ny, nz) = 1; a candidate's coverage is
    counted over the nodes of its bounding block only (no all-pairs distances). The same picks as
    ``greedy_cover(cand, rc, nodes[t > 0], ...)``.
    """
    tt = np.ascontiguousarray(t, dtype=np.uint8)
    if tt.ndim != 3:
        raise ValueError("t must be a 3-d grid")
    if not spacing > 0:
        raise ValueError(f"spacing must be > 0, got {spacing!r}")
    cdef Py_ssize_t nc = cand.shape[0], i, best, picked = 0
    cdef Py_ssize_t nx = tt.shape[0], ny = tt.shape[1], nz = tt.shape[2]
    cdef double ox = float(origin[0]), oy = float(origin[1]), oz = float(origin[2]), other
    mask_a = (tt != 0).astype(np.uint8).reshape(-1)
    cdef unsigned char[::1] mask = mask_a
    gain_a = np.zeros(nc, dtype=np.float64)
    out_a = np.zeros(max(n_pick, 0), dtype=np.int64)
    fresh_a = np.zeros(nc, dtype=np.uint8)
    cdef double[::1] gain = gain_a
    cdef unsigned char[::1] fresh = fresh_a
    cdef long[::1] out = out_a
    if mask_a.size == 0 or nc == 0:
        return out_a[:0]
    cdef unsigned char* mk = &mask[0]
    with nogil:
        for i in range(nc):
            gain[i] = _ball_nodes(mk, nx, ny, nz, ox, oy, oz, spacing, cand[i, 0], cand[i, 1], cand[i, 2], rc[i], 0)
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
                    gain[best] = _ball_nodes(mk, nx, ny, nz, ox, oy, oz, spacing, cand[best, 0], cand[best, 1],
                                             cand[best, 2], rc[best], 0)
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
            _ball_nodes(mk, nx, ny, nz, ox, oy, oz, spacing, cand[best, 0], cand[best, 1], cand[best, 2], rc[best], 1)
            for i in range(nc):
                fresh[i] = 0
    return out_a[:picked]
