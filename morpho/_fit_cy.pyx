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

# LMIN: floor of the log-space coordinates (log of a zero ratio); GMAX: cap of the radial exponent. Verbatim C macros
# (what the deprecated DEF inlined), so the generated arithmetic is unchanged.
cdef extern from *:
    """
    #define MORPHO_FIT_LMIN (-300.0)
    #define MORPHO_FIT_GMAX 60.0
    #define MORPHO_FIT_ORTHO_STEP 1e-6
    #define MORPHO_FIT_CURV_STEP 1e-3
    """
    const double LMIN "MORPHO_FIT_LMIN"
    const double GMAX "MORPHO_FIT_GMAX"
    const double C_ORTHO_STEP "MORPHO_FIT_ORTHO_STEP"
    const double C_CURV_STEP "MORPHO_FIT_CURV_STEP"

COST_CODES = {"radial": 0, "solina": 1, "inside_outside": 2, "orthogonal": 3}

#: relative step of the forward differences of the gradient norm in the ``orthogonal`` cost
ORTHO_STEP = C_ORTHO_STEP
#: step (normalised units: the fitted cloud has unit RMS radius) of the second differences of :func:`curvature_into`
CURV_STEP = C_CURV_STEP


cdef inline double _dmax(double a, double b) noexcept nogil:
    return a if a > b else b


cdef inline double _dmin(double a, double b) noexcept nogil:
    return a if a < b else b


cdef inline double _lse2(double a, double b, double *wa, double *wb) noexcept nogil:
    # log(e^a + e^b) = max + log1p(u), u = exp(-|a - b|), with the weights of its two terms from the same exponential:
    # 1 / (1 + u) for the larger term and u / (1 + u) for the other
    cdef double u
    if a >= b:
        u = exp(b - a)
        wa[0] = 1.0 / (1.0 + u)
        wb[0] = u * wa[0]
        return a + log1p(u)
    u = exp(a - b)
    wb[0] = 1.0 / (1.0 + u)
    wa[0] = u * wb[0]
    return b + log1p(u)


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


cdef inline void _frame(const double *x, const double *r0, double *mm, double *bb) noexcept nogil:
    """mm = r0 @ Exp(w) and bb = Exp(w)^T @ Jl(w) (row-major 3 x 3) of the parameters ``x``."""
    cdef double e[9]
    cdef double jl[9]
    cdef int i, j, m
    _so3(&x[11], e, jl)
    for i in range(3):
        for j in range(3):
            mm[3 * i + j] = 0.0
            bb[3 * i + j] = 0.0
            for m in range(3):
                mm[3 * i + j] += r0[3 * i + m] * e[3 * m + j]
                bb[3 * i + j] += e[3 * m + i] * jl[3 * m + j]


cdef int _evaluate(const double *x, const double *pts, Py_ssize_t n, const double *r0, int cost,
                   const double *sw, double *res, double *jac, const double *off) noexcept nogil:
    """Residuals ``res`` (n,) and, if ``jac`` is not NULL, the row-major Jacobian (n, 14); ``sw`` optional per-point
    factors (NULL: none); ``off`` optional per-point offsets subtracted from the residuals of the ``orthogonal``
    cost (NULL: none; ignored by the other costs). Returns 1 when every output is finite, 0 otherwise."""
    cdef double mm[9]   # r0 @ e: q_k = sum_i (p_i - c_i) mm[i, k]
    cdef double bb[9]   # e^T @ jl: dr/dw = (dr_q x q) @ bb
    cdef double lr[6]
    cdef double q[3]
    cdef double hg, aq, lq, lx, ly, lz, ax, ay, log_a, t1, t2, g, nq, rho, gc, f, sq, fe, r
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
    if cost == 3:
        return _evaluate_ortho(x, pts, n, r0, sw, res, jac, off)
    _frame(x, r0, mm, bb)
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
        # log-sum-exp with the weights of its two terms (see _lse2)
        log_a = _lse2(ax, ay, &vx, &vy)
        t1 = e12 * log_a
        t2 = c2e2 * lz
        g = _lse2(t1, t2, &w1, &w2)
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


# ------------------------------------------------------------------------------------- orthogonal (first-order) cost
cdef double _rad_point(const double *q, const double *rad, double e1, double e2, double *gq,
                       double *gs) noexcept nogil:
    """Radial distance of the local point ``q`` (3,) to the PSE ``rad`` (6 half-axes), ``e1``, ``e2`` (the model of
    cost 0), its gradient ``gq`` = dr/dq (3,) and, unless ``gs`` is NULL, its derivatives (5,) with respect to the
    half-axes of the point's octant (rx, ry, rz) and to eps1, eps2."""
    cdef double rx = rad[0] if q[0] >= 0.0 else rad[1]
    cdef double ry = rad[2] if q[1] >= 0.0 else rad[3]
    cdef double rz = rad[4] if q[2] >= 0.0 else rad[5]
    cdef double c2e1 = 2.0 / e1, c2e2 = 2.0 / e2
    cdef double aq, lq, lx, ly, lz, ax, ay, log_a, t1, t2, g, nq, hg, rho, vx, vy, w1, w2, dlx, dly, dlz, a, inv
    aq = fabs(q[0])
    lq = log(aq) if aq > 0.0 else LMIN
    lx = _dmax(lq - log(rx), LMIN)
    aq = fabs(q[1])
    lq = log(aq) if aq > 0.0 else LMIN
    ly = _dmax(lq - log(ry), LMIN)
    aq = fabs(q[2])
    lq = log(aq) if aq > 0.0 else LMIN
    lz = _dmax(lq - log(rz), LMIN)
    ax = c2e1 * lx
    ay = c2e1 * ly
    log_a = _lse2(ax, ay, &vx, &vy)
    t1 = (e1 / e2) * log_a
    t2 = c2e2 * lz
    g = _lse2(t1, t2, &w1, &w2)
    nq = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
    hg = 0.5 * e2 * g
    if nq > 1e-150 and hg > -600.0:
        rho = nq * exp(-hg)
    else:
        rho = exp(log(_dmax(nq, 1e-300)) - hg)
    dlx = -c2e2 * w1 * vx
    dly = -c2e2 * w1 * vy
    dlz = -c2e2 * w2
    a = rho * 0.5 * e2
    gq[0] = -a * dlx / q[0] if q[0] != 0.0 else 0.0
    gq[1] = -a * dly / q[1] if q[1] != 0.0 else 0.0
    gq[2] = -a * dlz / q[2] if q[2] != 0.0 else 0.0
    if nq > 0.0:
        inv = (1.0 - rho / _dmax(nq, 1e-300)) / nq
        gq[0] += q[0] * inv
        gq[1] += q[1] * inv
        gq[2] += q[2] * inv
    if gs != NULL:
        gs[0] = a * dlx / rx
        gs[1] = a * dly / ry
        gs[2] = a * dlz / rz
        gs[3] = a * (w1 / e2) * (log_a - c2e1 * (vx * lx + vy * ly))
        gs[4] = a * (-(w1 * t1 + w2 * t2) / e2) + rho * 0.5 * g
    return nq - rho


cdef inline double _norm3(const double *v) noexcept nogil:
    return sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


cdef inline double _ortho_point(const double *q, const double *rad, double e1, double e2) noexcept nogil:
    """First-order orthogonal distance ``r / |dr/dq|`` of the local point ``q`` (the residual of cost 3)."""
    cdef double gq[3]
    cdef double r = _rad_point(q, rad, e1, e2, gq, NULL)
    return r / _dmax(_norm3(gq), 1e-300)


cdef int _evaluate_ortho(const double *x, const double *pts, Py_ssize_t n, const double *r0, const double *sw,
                         double *res, double *jac, const double *off) noexcept nogil:
    """Cost 3 (``orthogonal``): residual ``r / |grad_q r| - off`` with ``r`` the radial distance (the first-order
    orthogonal distance: its gradient has unit length on the surface). Jacobian: the exact derivative of the
    radial distance divided by ``|g|``, minus ``r / |g|^2`` times the derivative of ``|g|`` (one forward
    difference of the analytic derivatives along ``g``: see the loop)."""
    cdef double mm[9]
    cdef double bb[9]
    cdef double rad[6]
    cdef double q[3]
    cdef double qp[3]
    cdef double gq[3]
    cdef double gp[3]
    cdef double gs[5]
    cdef double gsp[5]
    cdef double dn[8]
    cdef double dq[3]
    cdef double r, ng, h, s, rs, c, dq0, dq1, dq2, cx0, cx1, cx2
    cdef double e1 = x[6]
    cdef double e2 = x[7]
    cdef int ok = 1, k, ko
    cdef int oc[3]
    cdef Py_ssize_t t, i, j
    cdef double *row
    _frame(x, r0, mm, bb)
    for i in range(6):
        rad[i] = x[i]
    for t in range(n):
        dq0 = pts[3 * t] - x[8]
        dq1 = pts[3 * t + 1] - x[9]
        dq2 = pts[3 * t + 2] - x[10]
        for k in range(3):
            q[k] = dq0 * mm[k] + dq1 * mm[3 + k] + dq2 * mm[6 + k]
        r = _rad_point(q, rad, e1, e2, gq, gs if jac != NULL else NULL)
        ng = _dmax(_norm3(gq), 1e-300)
        rs = r / ng
        s = 1.0 if sw == NULL else sw[t]
        res[t] = (rs - (0.0 if off == NULL else off[t])) * s
        if not isfinite(res[t]):
            ok = 0
        if jac == NULL:
            continue
        # derivatives of |g| = |grad_q r|: d|g|/dq = H u and d|g|/dtheta = u . d(grad_q r)/dtheta with u = g / |g|,
        # i.e. the derivatives of (grad_q r, dr/dtheta) along u: one forward difference of the analytic gradient
        h = C_ORTHO_STEP * _dmax(_norm3(q), 1e-3)
        for k in range(3):
            qp[k] = q[k] + h * gq[k] / ng
        _rad_point(qp, rad, e1, e2, gp, gsp)
        for k in range(3):
            dn[k] = (gp[k] - gq[k]) / h
        for k in range(5):
            dn[3 + k] = (gsp[k] - gs[k]) / h
        oc[0] = 0 if q[0] >= 0.0 else 1
        oc[1] = 2 if q[1] >= 0.0 else 3
        oc[2] = 4 if q[2] >= 0.0 else 5
        c = rs / ng  # d(r / |g|) = dr / |g| - (r / |g|^2) d|g|
        for k in range(3):
            dq[k] = gq[k] / ng - c * dn[k]
        row = &jac[14 * t]
        for i in range(14):
            row[i] = 0.0
        for k in range(3):
            row[oc[k]] = (gs[k] / ng - c * dn[3 + k]) * s
        row[6] = (gs[3] / ng - c * dn[6]) * s
        row[7] = (gs[4] / ng - c * dn[7]) * s
        for i in range(3):
            row[8 + i] = -(mm[3 * i] * dq[0] + mm[3 * i + 1] * dq[1] + mm[3 * i + 2] * dq[2]) * s
        cx0 = dq[1] * q[2] - dq[2] * q[1]
        cx1 = dq[2] * q[0] - dq[0] * q[2]
        cx2 = dq[0] * q[1] - dq[1] * q[0]
        for j in range(3):
            row[11 + j] = (cx0 * bb[j] + cx1 * bb[3 + j] + cx2 * bb[6 + j]) * s
        for j in range(14):
            if not isfinite(row[j]):
                ok = 0
    return ok


def curvature_into(const double[::1] x, const double[:, ::1] points, const double[:, ::1] r0, double[::1] out,
                   double step=0.0):
    """Second-order noise term of the ``orthogonal`` residual ``d`` at each point, without the GIL:
    ``out = lap d + 2 d_nn`` (the Laplacian of ``d`` in the point plus twice its second derivative along the
    gradient direction, central second differences of step ``step``, default (0) :data:`CURV_STEP`). With isotropic noise of variance
    ``s2`` the expected residual at the true parameters plus its covariance with the Jacobian shift the normal
    equations by ``0.5 s2 out`` per point (to second order); subtracting ``0.5 s2 out`` from the residuals
    (``off``) removes that bias of the fit. No validation (``x`` (14,), ``points`` (n, 3), ``r0`` (3, 3), ``out``
    (n,)). Returns True when every output is finite."""
    cdef Py_ssize_t n = points.shape[0], t
    cdef double mm[9]
    cdef double bb[9]
    cdef double rad[6]
    cdef double q[3]
    cdef double qp[3]
    cdef double gq[3]
    cdef double d0, lap, h = step if step > 0.0 else C_CURV_STEP, ng, dnn
    cdef int k, ok = 1
    if n == 0:
        return True
    with nogil:
        _frame(&x[0], &r0[0, 0], mm, bb)
        for k in range(6):
            rad[k] = x[k]
        for t in range(n):
            for k in range(3):
                q[k] = ((points[t, 0] - x[8]) * mm[k] + (points[t, 1] - x[9]) * mm[3 + k]
                        + (points[t, 2] - x[10]) * mm[6 + k])
            d0 = _rad_point(q, rad, x[6], x[7], gq, NULL)
            ng = _dmax(_norm3(gq), 1e-300)
            d0 = d0 / ng
            lap = -6.0 * d0
            for k in range(3):
                qp[0] = q[0]; qp[1] = q[1]; qp[2] = q[2]
                qp[k] = q[k] + h
                lap += _ortho_point(qp, rad, x[6], x[7])
                qp[k] = q[k] - h
                lap += _ortho_point(qp, rad, x[6], x[7])
            for k in range(3):
                qp[k] = q[k] + h * gq[k] / ng
            dnn = _ortho_point(qp, rad, x[6], x[7])
            for k in range(3):
                qp[k] = q[k] - h * gq[k] / ng
            dnn += _ortho_point(qp, rad, x[6], x[7]) - 2.0 * d0
            out[t] = (lap + 2.0 * dnn) / (h * h)
            if not isfinite(out[t]):
                ok = 0
    return ok == 1


def evaluate_into(const double[::1] x, const double[:, ::1] points, const double[:, ::1] r0, int cost,
                  const double[::1] sw, double[::1] res, double[::1] jac, const double[::1] off=None):
    """Fill ``res`` (n,) and, unless ``jac`` is None, ``jac`` (n * 14, row-major) without the GIL.

    No validation (the caller guarantees shapes: ``x`` (14,), ``points`` (n, 3), ``r0`` (3, 3), ``sw`` (n,) or
    None, ``res`` (n,), ``jac`` (14 n,) or None, ``off`` (n,) or None: offsets of the ``orthogonal`` cost).
    Returns True when every output is finite.
    """
    cdef Py_ssize_t n = points.shape[0]
    cdef const double *psw = NULL
    cdef const double *poff = NULL
    cdef double *pjac = NULL
    cdef int ok
    if sw is not None:
        psw = &sw[0]
    if off is not None and n > 0:
        poff = &off[0]
    if jac is not None:
        pjac = &jac[0]
    if n == 0:
        return True
    with nogil:
        ok = _evaluate(&x[0], &points[0, 0], n, &r0[0, 0], cost, psw, &res[0], pjac, poff)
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


# ------------------------------------------------------------------------------------------------ compiled LM
LOSS_CODES = {"trivial": 0, "huber": 1, "cauchy": 2, "soft_l1": 3}
cdef enum:
    NP = 14  # parameters of the LM state


cdef inline void _loss(int code, double s, double a2, double *rho, double *rho1) noexcept nogil:
    """Robust loss rho(s) of a squared residual s with scale a (a2 = a^2), Ceres' conventions, and rho'(s)."""
    cdef double u
    if code == 0:
        rho[0] = s
        rho1[0] = 1.0
    elif code == 1:  # huber
        if s <= a2:
            rho[0] = s
            rho1[0] = 1.0
        else:
            u = sqrt(s)
            rho[0] = 2.0 * sqrt(a2) * u - a2
            rho1[0] = sqrt(a2) / u
    elif code == 2:  # cauchy
        rho[0] = a2 * log1p(s / a2)
        rho1[0] = 1.0 / (1.0 + s / a2)
    else:  # soft_l1
        u = sqrt(1.0 + s / a2)
        rho[0] = 2.0 * a2 * (u - 1.0)
        rho1[0] = 1.0 / u


cdef double _robustify(Py_ssize_t n, double *r, double *jac, int loss, double a2) noexcept nogil:
    """Total cost 0.5 sum rho(r^2); with a loss, r and J rows become sqrt(rho') r and sqrt(rho') J (IRLS, the
    Ceres corrector for losses with rho'' <= 0). ``jac`` may be NULL."""
    cdef double cost = 0.0, rho, rho1, w
    cdef Py_ssize_t t, k
    for t in range(n):
        _loss(loss, r[t] * r[t], a2, &rho, &rho1)
        cost += 0.5 * rho
        if loss != 0:
            w = sqrt(rho1)
            r[t] *= w
            if jac != NULL:
                for k in range(NP):
                    jac[NP * t + k] *= w
    return cost


cdef void _normal(Py_ssize_t n, const double *jac, const double *r, double *a, double *g) noexcept nogil:
    """a = J^T J (NP x NP, full), g = J^T r."""
    cdef Py_ssize_t t, i, j
    cdef double v
    cdef const double *row
    for i in range(NP * NP):
        a[i] = 0.0
    for i in range(NP):
        g[i] = 0.0
    for t in range(n):
        row = &jac[NP * t]
        for i in range(NP):
            v = row[i]
            if v == 0.0:
                continue
            g[i] += v * r[t]
            for j in range(i, NP):
                a[NP * i + j] += v * row[j]
    for i in range(NP):
        for j in range(i):
            a[NP * i + j] = a[NP * j + i]


cdef int _cholesky_solve(double *m, double *b) noexcept nogil:
    """Solve m x = b in place (b <- x) by Cholesky; m (NP x NP) is overwritten. Returns 0 if not positive."""
    cdef Py_ssize_t i, j, k
    cdef double s
    for j in range(NP):
        s = m[NP * j + j]
        for k in range(j):
            s -= m[NP * j + k] * m[NP * j + k]
        if not (s > 0.0):
            return 0
        m[NP * j + j] = sqrt(s)
        for i in range(j + 1, NP):
            s = m[NP * i + j]
            for k in range(j):
                s -= m[NP * i + k] * m[NP * j + k]
            m[NP * i + j] = s / m[NP * j + j]
    for i in range(NP):
        s = b[i]
        for k in range(i):
            s -= m[NP * i + k] * b[k]
        b[i] = s / m[NP * i + i]
    for i in range(NP - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, NP):
            s -= m[NP * k + i] * b[k]
        b[i] = s / m[NP * i + i]
    return 1


cdef inline double _clip(double v, double lo, double hi) noexcept nogil:
    return lo if v < lo else (hi if v > hi else v)


cdef int _lm(double *x, const double *lo, const double *hi, const double *pts, Py_ssize_t n, const double *r0,
             int cost_code, const double *sw, int loss, double a2, int max_iter, double ftol, double xtol,
             double gtol, double *r, double *jac, double *rt, double *jt, double *out,
             const double *off) noexcept nogil:
    """Levenberg-Marquardt with box bounds (steps projected onto the box), Ceres-like defaults: initial trust
    radius 1e4 (mu = 1e-4), diagonal D = clamp(diag J^T J, 1e-6, 1e32), (J^T J + mu D) dx = -J^T r, steps
    limited to 1 per parameter, ratio test 1e-3, mu update of Nielsen. out = (cost, iterations, successful, status); status 1 function tolerance,
    2 parameter tolerance, 3 gradient tolerance, 0 iteration limit, -1 non-finite start, -2 no progress."""
    cdef double a[NP * NP]
    cdef double m[NP * NP]
    cdef double g[NP]
    cdef double dx[NP]
    cdef double xn[NP]
    cdef double dg[NP]
    cdef double cost, cost_n, mu = 1e-4, nu = 2.0, pred, rho, gmax, xn2, dn2, v, t3, max_step = 1.0
    cdef int it = 0, succ = 0, status = 0, ok, tries
    cdef Py_ssize_t i, j
    cdef double *tmp
    for i in range(NP):
        x[i] = _clip(x[i], lo[i], hi[i])
    ok = _evaluate(x, pts, n, r0, cost_code, sw, r, jac, off)
    if not ok:
        out[0] = 0.0; out[1] = 0.0; out[2] = 0.0; out[3] = -1.0
        return -1
    cost = _robustify(n, r, jac, loss, a2)
    _normal(n, jac, r, a, g)
    while it < max_iter:
        # projected gradient: |x - P(x - g)|_inf
        gmax = 0.0
        for i in range(NP):
            v = fabs(x[i] - _clip(x[i] - g[i], lo[i], hi[i]))
            if v > gmax:
                gmax = v
        if gmax <= gtol:
            status = 3
            break
        for i in range(NP):
            dg[i] = _clip(a[NP * i + i], 1e-6, 1e32)
        tries = 0
        while True:
            it += 1
            tries += 1
            for i in range(NP * NP):
                m[i] = a[i]
            for i in range(NP):
                m[NP * i + i] += mu * dg[i]
                dx[i] = -g[i]
            if not _cholesky_solve(m, dx):
                mu *= nu
                nu *= 2.0
                if it >= max_iter:
                    break
                continue
            # no step longer than 1 in any parameter (the normalised cloud has unit RMS radius; rotations in
            # radians): a parameter the points hardly see (the half-axis of an unobserved side of a partial
            # view) would otherwise take a huge, barely damped step
            v = 0.0
            for i in range(NP):
                if fabs(dx[i]) > v:
                    v = fabs(dx[i])
            if v > max_step:
                for i in range(NP):
                    dx[i] *= max_step / v
            xn2 = 0.0
            dn2 = 0.0
            for i in range(NP):
                xn[i] = _clip(x[i] + dx[i], lo[i], hi[i])
                dx[i] = xn[i] - x[i]
                xn2 += x[i] * x[i]
                dn2 += dx[i] * dx[i]
            if sqrt(dn2) <= xtol * (sqrt(xn2) + xtol):
                status = 2
                break
            # predicted decrease of the quadratic model for the projected step
            pred = 0.0
            for i in range(NP):
                v = 0.0
                for j in range(NP):
                    v += a[NP * i + j] * dx[j]
                pred -= g[i] * dx[i] + 0.5 * dx[i] * v
            ok = _evaluate(xn, pts, n, r0, cost_code, sw, rt, jt, off)
            cost_n = _robustify(n, rt, jt, loss, a2) if ok else 0.0
            if ok and pred > 0.0 and cost_n < cost and (cost - cost_n) / pred > 1e-3:
                rho = (cost - cost_n) / pred
                for i in range(NP):
                    x[i] = xn[i]
                tmp = r; r = rt; rt = tmp
                tmp = jac; jac = jt; jt = tmp
                succ += 1
                t3 = 2.0 * rho - 1.0
                t3 = 1.0 - t3 * t3 * t3
                mu *= t3 if t3 > 1.0 / 3.0 else 1.0 / 3.0
                nu = 2.0
                if (cost - cost_n) <= ftol * cost:
                    cost = cost_n
                    status = 1
                    break
                cost = cost_n
                _normal(n, jac, r, a, g)
                break
            mu *= nu
            nu *= 2.0
            if mu > 1e32:
                status = -2
                break
            if it >= max_iter:
                break
        if status != 0:
            break
    out[0] = cost
    out[1] = it
    out[2] = succ
    out[3] = status
    return status


def lm_solve(double[::1] x, const double[::1] lower, const double[::1] upper, const double[:, ::1] points,
             const double[:, ::1] r0, int cost, const double[::1] sw, int loss, double loss_scale, int max_iter,
             double ftol, double xtol, double gtol, const double[::1] off=None):
    """Compiled bounded Levenberg-Marquardt of the 14-parameter fit; ``x`` (14,) is updated in place.

    No validation (see :func:`morpho._fit_solvers.solve_lm`); ``off`` (n,) or None: offsets of the
    ``orthogonal`` cost. Returns ``(cost, iterations, successful_steps, status)``.
    """
    cdef Py_ssize_t n = points.shape[0]
    cdef const double *psw = NULL
    cdef const double *poff = NULL
    r_a = np.empty(n)
    r_b = np.empty(n)
    j_a = np.empty(n * NP)
    j_b = np.empty(n * NP)
    cdef double[::1] ra = r_a, rb = r_b, ja = j_a, jb = j_b
    cdef double out[4]
    cdef double a2 = loss_scale * loss_scale
    if sw is not None:
        psw = &sw[0]
    if off is not None and n > 0:
        poff = &off[0]
    with nogil:
        _lm(&x[0], &lower[0], &upper[0], &points[0, 0], n, &r0[0, 0], cost, psw, loss, a2, max_iter, ftol,
            xtol, gtol, &ra[0], &ja[0], &rb[0], &jb[0], out, poff)
    return out[0], int(out[1]), int(out[2]), int(out[3])
