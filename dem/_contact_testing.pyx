# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Python entry points to single kernels of the narrow phase, for the tests (private; not used by the library).

The kernels are not copied: this module includes the same source as ``dem._contact`` (``dem/_contact_body.pxi``:
posed bodies, support maps, radial distances and depth certificates), compiled with the same flags.
"""
from libc.math cimport sqrt, fabs, exp, log, log1p, exp2, log2, fmax, fmin, cos, sin, pow, INFINITY
from libc.string cimport memset

from dem._geometry cimport support_local, radial_distance_local, radial_distance_pow, quat_matrix
# inline log2 / exp2 of dem/_fastmath.h (declared in dem/_geometry.pxd)
from dem._geometry cimport _g_log2 as _flog2, _g_exp2 as _fexp2
from dem._contact cimport Body

import numpy as np
cimport numpy as cnp

cnp.import_array()

include "_contact_body.pxi"


def depth_certificate(shape, pos, quat, point):
    """(radial distance, Euclidean depth bound eta, inscribed radius) of a world point against one posed body:
    eta > 0 only for points strictly inside; the ball of radius eta about the point lies in the body."""
    cdef double sh[8]
    cdef double p[3]
    cdef double x[3]
    cdef double q[4]
    cdef Body b
    cdef double r
    cdef int t
    for t in range(8):
        sh[t] = shape[t]
    for t in range(3):
        p[t] = pos[t]
        x[t] = point[t]
    for t in range(4):
        q[t] = quat[t]
    init_body(&b, sh, p, q)
    r = _body_radial(&b, x)
    return r, _depth_bound(&b, x, r), b.rin


def pse_support_points(const double[:, ::1] shapes, const double[:, ::1] dirs, bint paired):
    """(n, 3) local support points of PSE rows in local directions: one row at a time, or rows (2k, 2k + 1)
    through the interleaved two-body kernel where both are regular (odd n: the last row single)."""
    cdef Py_ssize_t n = shapes.shape[0], i
    cdef double k1a, k2a, k1b, k2b
    out = np.zeros((n, 3))
    cdef double[:, ::1] o = out
    cdef SupInfo ia
    cdef SupInfo ib
    i = 0
    while i < n:
        k1a = shapes[i, 6] / (2.0 - shapes[i, 6])
        k2a = shapes[i, 7] / (2.0 - shapes[i, 7])
        if paired and i + 1 < n and _pse_support_regular(&shapes[i, 0], &dirs[i, 0]) and \
                _pse_support_regular(&shapes[i + 1, 0], &dirs[i + 1, 0]):
            k1b = shapes[i + 1, 6] / (2.0 - shapes[i + 1, 6])
            k2b = shapes[i + 1, 7] / (2.0 - shapes[i + 1, 7])
            _pse_support_core2(&shapes[i, 0], k1a, k2a, &dirs[i, 0], &o[i, 0], &ia,
                               &shapes[i + 1, 0], k1b, k2b, &dirs[i + 1, 0], &o[i + 1, 0], &ib)
            i += 2
        else:
            _pse_support_local(&shapes[i, 0], k1a, k2a, &dirs[i, 0], &o[i, 0], &ia)
            i += 1
    return out


def pse_support_info(const double[:, ::1] shapes, const double[:, ::1] dirs, int mode):
    """Local support points and SupInfo fields of PSE rows: (out (n, 3), weights (n, 4) = G, Tt, H, Uu, flags
    (n, 3) = ok, ab, gc). mode 0: one row at a time (_pse_support_local); mode 1: rows (2k, 2k + 1) through the
    interleaved scalar kernel _pse_support_core2, mode 2: through the 2-lane SSE2 kernel _pse_support_pair, where
    both rows are regular (otherwise, and for the last row of odd n, single; mode 2 checks that the pair kernel
    refuses such pairs). Rows that are not regular leave the
    weights and ab, gc at zero."""
    cdef Py_ssize_t n = shapes.shape[0], i, j
    cdef double k1a, k2a, k1b, k2b
    out = np.zeros((n, 3))
    wts = np.zeros((n, 4))
    flg = np.zeros((n, 3), dtype=np.intc)
    cdef double[:, ::1] o = out
    cdef double[:, ::1] w = wts
    cdef int[:, ::1] fl = flg
    cdef SupInfo inf[2]
    cdef int m
    i = 0
    while i < n:
        for j in range(2):
            inf[j].ok = 0
            inf[j].G = 0.0
            inf[j].Tt = 0.0
            inf[j].H = 0.0
            inf[j].Uu = 0.0
            inf[j].ab = 0
            inf[j].gc = 0
        k1a = shapes[i, 6] / (2.0 - shapes[i, 6])
        k2a = shapes[i, 7] / (2.0 - shapes[i, 7])
        m = 1
        if mode != 0 and i + 1 < n and _pse_support_regular(&shapes[i, 0], &dirs[i, 0]) and \
                _pse_support_regular(&shapes[i + 1, 0], &dirs[i + 1, 0]):
            k1b = shapes[i + 1, 6] / (2.0 - shapes[i + 1, 6])
            k2b = shapes[i + 1, 7] / (2.0 - shapes[i + 1, 7])
            if mode == 1:
                _pse_support_core2(&shapes[i, 0], k1a, k2a, &dirs[i, 0], &o[i, 0], &inf[0],
                                   &shapes[i + 1, 0], k1b, k2b, &dirs[i + 1, 0], &o[i + 1, 0], &inf[1])
            else:
                m = _pse_support_pair(&shapes[i, 0], k1a, k2a, &dirs[i, 0], &o[i, 0], &inf[0],
                                      &shapes[i + 1, 0], k1b, k2b, &dirs[i + 1, 0], &o[i + 1, 0], &inf[1])
                if m != 1:
                    raise AssertionError("the pair kernel refused two regular directions")
            m = 2
        elif mode == 2 and i + 1 < n:
            # not both regular: the pair kernel must refuse and leave its outputs untouched
            o[i, 0] = o[i, 1] = o[i, 2] = 7.0
            if _pse_support_pair(&shapes[i, 0], k1a, k2a, &dirs[i, 0], &o[i, 0], &inf[0],
                                 &shapes[i + 1, 0], k1a, k2a, &dirs[i + 1, 0], &o[i + 1, 0], &inf[1]) != 0 or \
                    o[i, 0] != 7.0 or inf[0].G != 0.0:
                raise AssertionError("the pair kernel accepted a direction that is not regular")
            _pse_support_local(&shapes[i, 0], k1a, k2a, &dirs[i, 0], &o[i, 0], &inf[0])
        else:
            _pse_support_local(&shapes[i, 0], k1a, k2a, &dirs[i, 0], &o[i, 0], &inf[0])
        for j in range(m):
            w[i + j, 0] = inf[j].G
            w[i + j, 1] = inf[j].Tt
            w[i + j, 2] = inf[j].H
            w[i + j, 3] = inf[j].Uu
            fl[i + j, 0] = inf[j].ok
            fl[i + j, 1] = inf[j].ab
            fl[i + j, 2] = inf[j].gc
        i += m
    return out, wts, flg


cdef extern from "_pse_support2.h" nogil:
    void _x2_log2 "dem_log2_x2_mem"(const double* x, double* out)
    void _x2_exp2 "dem_exp2_x2_mem"(const double* x, double* out)


def log2_exp2_x2(const double[::1] x):
    """(dem_log2_x2, dem_exp2_x2) of dem/_pse_support2.h over x taken two elements at a time (even length)."""
    cdef Py_ssize_t n = x.shape[0], i
    lg = np.zeros(n)
    ex = np.zeros(n)
    cdef double[::1] l = lg
    cdef double[::1] e = ex
    for i in range(0, n - 1, 2):
        _x2_log2(&x[i], &l[i])
        _x2_exp2(&x[i], &e[i])
    return lg, ex


def mink_pair_support(const double[:, ::1] shapes, const double[:, ::1] pos, const double[:, ::1] quats,
                      const double[:, ::1] dirs, bint pair):
    """Minkowski supports of body pairs (rows 2k, 2k + 1; posed by init_body) in the world directions dirs[k]: with
    pair, through the 2-lane kernel _pse_mink_pair of dem._contact's _mink where it applies (else, and without
    pair, _body_support of A at c and B at -c). Returns (applied (m,), world points and d (m, 9) = pa, pb, d,
    f (m,), local directions and points (m, 12) = n_a, x_a, n_b, x_b, weights (m, 8), flags (m, 6) = ok, ab, gc of
    A then B); fields that a path does not set stay zero."""
    cdef Py_ssize_t m = dirs.shape[0], k, t
    cdef Body A
    cdef Body B
    cdef SupInfo ia
    cdef SupInfo ib
    cdef double nc[3]
    cdef double f
    applied = np.zeros(m, dtype=np.intc)
    pts = np.zeros((m, 9))
    fv = np.zeros(m)
    loc = np.zeros((m, 12))
    wts = np.zeros((m, 8))
    flg = np.zeros((m, 6), dtype=np.intc)
    cdef int[::1] ap = applied
    cdef double[:, ::1] P = pts
    cdef double[::1] F = fv
    cdef double[:, ::1] L = loc
    cdef double[:, ::1] W = wts
    cdef int[:, ::1] G = flg
    for k in range(m):
        init_body(&A, &shapes[2 * k, 0], &pos[2 * k, 0], &quats[2 * k, 0])
        init_body(&B, &shapes[2 * k + 1, 0], &pos[2 * k + 1, 0], &quats[2 * k + 1, 0])
        memset(&ia, 0, sizeof(SupInfo))
        memset(&ib, 0, sizeof(SupInfo))
        if pair and A.kind == K_PSE and B.kind == K_PSE and \
                _pse_mink_pair(&dirs[k, 0], &A, &B, &ia, &ib, &P[k, 0], &P[k, 3], &P[k, 6], &f):
            ap[k] = 1
        else:
            for t in range(3):
                nc[t] = -dirs[k, t]
            _body_support(&A, &dirs[k, 0], &P[k, 0], &ia)
            _body_support(&B, nc, &P[k, 3], &ib)
            for t in range(3):
                P[k, 6 + t] = P[k, t] - P[k, 3 + t]
            f = _dot(&dirs[k, 0], &P[k, 6])
        F[k] = f
        for t in range(3):
            L[k, t] = ia.n[t]
            L[k, 3 + t] = ia.x[t]
            L[k, 6 + t] = ib.n[t]
            L[k, 9 + t] = ib.x[t]
        W[k, 0] = ia.G
        W[k, 1] = ia.Tt
        W[k, 2] = ia.H
        W[k, 3] = ia.Uu
        W[k, 4] = ib.G
        W[k, 5] = ib.Tt
        W[k, 6] = ib.H
        W[k, 7] = ib.Uu
        G[k, 0] = ia.ok
        G[k, 1] = ia.ab
        G[k, 2] = ia.gc
        G[k, 3] = ib.ok
        G[k, 4] = ib.ab
        G[k, 5] = ib.gc
    return applied, pts, fv, loc, wts, flg
