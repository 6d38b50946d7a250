# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled residuals and analytic Jacobians of the three PSE fitting costs (private to :mod:`morpho.fit`).

The same model, parameters and clamps as the NumPy reference :func:`morpho._fit_model.evaluate` (the oracle the
tests compare this kernel with): ``x = (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2, cx, cy, cz, wx, wy, wz)``, pose
``R0 Exp(w)``, local coordinates ``q = Exp(w)^T R0^T (p - c)``, costs ``radial`` (0), ``solina`` (1),
``inside_outside`` (2). One serial loop over the points without the GIL (no thread pool: a fit has a few hundred
to a few thousand points, far below what pays for threads; batches run grains in parallel instead).

Callers pass validated, C-contiguous float64 arrays: the checked entry point is
:func:`morpho._fit_model.evaluate_compiled`.
"""
from libc.math cimport log, exp, sqrt, fabs, sin, cos, log1p, isfinite

import numpy as np

DEF LMIN = -300.0
DEF GMAX = 60.0

COST_CODES = {"radial": 0, "solina": 1, "inside_outside": 2}


cdef inline double _dmax(double a, double b) noexcept nogil:
    return a if a > b else b


cdef inline double _dmin(double a, double b) noexcept nogil:
    return a if a < b else b


cdef void _so3(const double *w, double *e, double *jl) noexcept nogil:
    """Exp(w) (row-major 3x3) and the left Jacobian Jl(w), with the oracle's series cut-offs."""
    cdef double th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    cdef double k[9]
    cdef double kk[9]
    cdef double a, b, c2, c3, th
    cdef int i, j, m
    k[0] = 0.0; k[1] = -w[2]; k[2] = w[1]
    k[3] = w[2]; k[4] = 0.0; k[5] = -w[0]
    k[6] = -w[1]; k[7] = w[0]; k[8] = 0.0
    for i in range(3):
        for j in range(3):
            kk[3 * i + j] = 0.0
            for m in range(3):
                kk[3 * i + j] += k[3 * i + m] * k[3 * m + j]
    if th2 < 1e-12:
        a = 1.0
        b = 0.5
    else:
        th = sqrt(th2)
        a = sin(th) / th
        b = (1.0 - cos(th)) / th2
    if th2 < 1e-10:
        c2 = 0.5
        c3 = 1.0 / 6.0
    else:
        th = sqrt(th2)
        c2 = (1.0 - cos(th)) / th2
        c3 = (th - sin(th)) / (th2 * th)
    for i in range(9):
        e[i] = a * k[i] + b * kk[i]
        jl[i] = c2 * k[i] + c3 * kk[i]
    e[0] += 1.0; e[4] += 1.0; e[8] += 1.0
    jl[0] += 1.0; jl[4] += 1.0; jl[8] += 1.0


cdef int _evaluate(const double *x, const double *pts, Py_ssize_t n, const double *r0, int cost,
                   const double *sw, double *res, double *jac) noexcept nogil:
    """Residuals ``res`` (n,) and, if ``jac`` is not NULL, the row-major Jacobian (n, 14); ``sw`` optional per-point
    factors (NULL: none). Returns 1 when every output is finite, 0 otherwise."""
    cdef double e[9]
    cdef double jl[9]
    cdef double mm[9]   # r0 @ e: q_k = sum_i (p_i - c_i) mm[i, k]
    cdef double bb[9]   # e^T @ jl: dr/dw = (dr_q x q) @ bb
    cdef double lr[6]
    cdef double q[3]
    cdef double u, hg, aq, lq, lx, ly, lz, ax, ay, log_a, t1, t2, g, nq, rho, gc, f, sq, fe, r
    cdef double vx, vy, w1, w2, dlx, dly, dlz, de1, de2, a, e2x, xlr, s, drx, dry, drz, inv
    cdef double dq0, dq1, dq2, cx0, cx1, cx2, lrx, lry, lrz, rx, ry, rz, gmax_s
    cdef double e1 = x[6]
    cdef double e2 = x[7]
    cdef double c2e1 = 2.0 / e1
    cdef double c2e2 = 2.0 / e2
    cdef double e12 = e1 / e2
    cdef int px, py, pz, ok = 1
    cdef Py_ssize_t t, i, j, m
    cdef double *row
    _so3(&x[11], e, jl)
    for i in range(3):
        for j in range(3):
            mm[3 * i + j] = 0.0
            bb[3 * i + j] = 0.0
            for m in range(3):
                mm[3 * i + j] += r0[3 * i + m] * e[3 * m + j]
                bb[3 * i + j] += e[3 * m + i] * jl[3 * m + j]
    for i in range(6):
        lr[i] = log(x[i])
    gmax_s = GMAX / _dmax(e2, 1e-3)
    for t in range(n):
        dq0 = pts[3 * t] - x[8]
        dq1 = pts[3 * t + 1] - x[9]
        dq2 = pts[3 * t + 2] - x[10]
        for m in range(3):
            q[m] = dq0 * mm[m] + dq1 * mm[3 + m] + dq2 * mm[6 + m]
        px = q[0] >= 0.0
        py = q[1] >= 0.0
        pz = q[2] >= 0.0
        rx = x[0] if px else x[1]
        ry = x[2] if py else x[3]
        rz = x[4] if pz else x[5]
        lrx = lr[0] if px else lr[1]
        lry = lr[2] if py else lr[3]
        lrz = lr[4] if pz else lr[5]
        aq = fabs(q[0])
        lq = log(aq) if aq > 0.0 else LMIN
        lx = _dmax(lq - lrx, LMIN)
        aq = fabs(q[1])
        lq = log(aq) if aq > 0.0 else LMIN
        ly = _dmax(lq - lry, LMIN)
        aq = fabs(q[2])
        lq = log(aq) if aq > 0.0 else LMIN
        lz = _dmax(lq - lrz, LMIN)
        ax = c2e1 * lx
        ay = c2e1 * ly
        # log-sum-exp with the weights of its two terms from the same exponential: u = exp(-|a - b|),
        # log(e^a + e^b) = max + log1p(u), weights 1 / (1 + u) (larger term) and u / (1 + u)
        if ax >= ay:
            u = exp(ay - ax)
            log_a = ax + log1p(u)
            vx = 1.0 / (1.0 + u)
            vy = u * vx
        else:
            u = exp(ax - ay)
            log_a = ay + log1p(u)
            vy = 1.0 / (1.0 + u)
            vx = u * vy
        t1 = e12 * log_a
        t2 = c2e2 * lz
        if t1 >= t2:
            u = exp(t2 - t1)
            g = t1 + log1p(u)
            w1 = 1.0 / (1.0 + u)
            w2 = u * w1
        else:
            u = exp(t1 - t2)
            g = t2 + log1p(u)
            w2 = 1.0 / (1.0 + u)
            w1 = u * w2
        nq = 0.0
        rho = 0.0
        f = 0.0
        sq = 0.0
        fe = 0.0
        gc = 0.0
        if cost == 0:
            nq = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
            hg = 0.5 * e2 * g
            if nq > 1e-150 and hg > -600.0:
                rho = nq * exp(-hg)
            else:
                rho = exp(log(_dmax(nq, 1e-300)) - hg)
            r = nq - rho
        elif cost == 2:
            gc = _dmin(g, GMAX)
            f = exp(gc)
            r = f - 1.0
        else:
            gc = _dmin(g, gmax_s)
            sq = sqrt(rx * ry * rz)
            fe = exp(e2 * gc)
            r = sq * (fe - 1.0)
        s = 1.0 if sw == NULL else sw[t]
        res[t] = r * s
        if not isfinite(res[t]):
            ok = 0
        if jac == NULL:
            continue
        dlx = -c2e2 * w1 * vx
        dly = -c2e2 * w1 * vy
        dlz = -c2e2 * w2
        de1 = (w1 / e2) * (log_a - c2e1 * (vx * lx + vy * ly))
        de2 = -(w1 * t1 + w2 * t2) / e2
        if cost == 0:
            a = rho * 0.5 * e2
            e2x = rho * 0.5 * g
            xlr = 0.0
        elif cost == 2:
            a = f if g < GMAX else 0.0
            e2x = 0.0
            xlr = 0.0
        else:
            if g < gmax_s:
                a = sq * fe * e2
                e2x = sq * fe * gc
            else:
                a = 0.0
                e2x = 0.0
            xlr = 0.5 * r
        # dr/dq = a dG/dq (+ the radial term along the ray)
        dq0 = -dlx / q[0] if q[0] != 0.0 else 0.0
        dq1 = -dly / q[1] if q[1] != 0.0 else 0.0
        dq2 = -dlz / q[2] if q[2] != 0.0 else 0.0
        dq0 *= a
        dq1 *= a
        dq2 *= a
        if cost == 0 and nq > 0.0:
            inv = (1.0 - rho / _dmax(nq, 1e-300)) / nq
            dq0 += q[0] * inv
            dq1 += q[1] * inv
            dq2 += q[2] * inv
        row = &jac[14 * t]
        drx = (a * dlx + xlr) / rx
        dry = (a * dly + xlr) / ry
        drz = (a * dlz + xlr) / rz
        row[0] = drx * s if px else 0.0
        row[1] = 0.0 if px else drx * s
        row[2] = dry * s if py else 0.0
        row[3] = 0.0 if py else dry * s
        row[4] = drz * s if pz else 0.0
        row[5] = 0.0 if pz else drz * s
        row[6] = a * de1 * s
        row[7] = (a * de2 + e2x) * s
        # dq/dc = -(r0 e)^T, so dr/dc_i = -sum_k mm[i, k] dr/dq_k
        for i in range(3):
            row[8 + i] = -(mm[3 * i] * dq0 + mm[3 * i + 1] * dq1 + mm[3 * i + 2] * dq2) * s
        # dr/dw = (dr/dq x q) @ e^T Jl(w)
        cx0 = dq1 * q[2] - dq2 * q[1]
        cx1 = dq2 * q[0] - dq0 * q[2]
        cx2 = dq0 * q[1] - dq1 * q[0]
        for j in range(3):
            row[11 + j] = (cx0 * bb[j] + cx1 * bb[3 + j] + cx2 * bb[6 + j]) * s
        for j in range(14):
            if not isfinite(row[j]):
                ok = 0
    return ok


def evaluate_into(const double[::1] x, const double[:, ::1] points, const double[:, ::1] r0, int cost,
                  const double[::1] sw, double[::1] res, double[::1] jac):
    """Fill ``res`` (n,) and, unless ``jac`` is None, ``jac`` (n * 14, row-major) without the GIL.

    No validation (the caller guarantees shapes: ``x`` (14,), ``points`` (n, 3), ``r0`` (3, 3), ``sw`` (n,) or
    None, ``res`` (n,), ``jac`` (14 n,) or None). Returns True when every output is finite.
    """
    cdef Py_ssize_t n = points.shape[0]
    cdef const double *psw = NULL
    cdef double *pjac = NULL
    cdef int ok
    if sw is not None:
        psw = &sw[0]
    if jac is not None:
        pjac = &jac[0]
    if n == 0:
        return True
    with nogil:
        ok = _evaluate(&x[0], &points[0, 0], n, &r0[0, 0], cost, psw, &res[0], pjac)
    return ok == 1


def normal_matrix(const double[:, ::1] jac, double[:, ::1] out):
    """``out = jac^T jac`` (p, p) of a row-major (n, p) Jacobian, serial and without the GIL (no BLAS threads)."""
    cdef Py_ssize_t n = jac.shape[0], p = jac.shape[1], t, i, j
    cdef double v
    with nogil:
        for i in range(p):
            for j in range(p):
                out[i, j] = 0.0
        for t in range(n):
            for i in range(p):
                v = jac[t, i]
                if v == 0.0:
                    continue
                for j in range(i, p):
                    out[i, j] += v * jac[t, j]
        for i in range(p):
            for j in range(i):
                out[i, j] = out[j, i]
    return np.asarray(out)
