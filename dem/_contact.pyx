# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled narrow-phase contact kernels for poly-superellipsoid grains (private; use :mod:`dem.contact`).

Notation. For a pair (A, B) and a unit direction ``c`` (world frame, pointing from A to B) the Minkowski-difference
support is ``d(c) = S_A(c) - S_B(-c)`` and ``f(c) = c . d(c) = h_A(c) + h_B(-c)`` is the overlap of the two bodies
measured along ``c``. ``f(c) >= overlap`` for every ``c`` and ``overlap = min_c f(c)`` (the penetration depth when
the bodies overlap, minus the gap when they do not); in particular ``f(c) < 0`` proves separation (the paper's
``d . c > 0`` with the opposite sign convention of ``d``). One *support call* is one evaluation of ``d(c)`` (a
support point of each body), the unit used by the paper.

Paths of ``contact_pse_pse`` (codes in ``dem.contact.METHODS``):

1. sphere-sphere pairs use the analytic formula;
2. the paper's Levenberg-Marquardt iteration on the two-angle normal (a chart re-centred at every iterate, so the
   poles never degenerate) minimises ``|d(c)|`` with the analytic Jacobian of the support maps (formed from the
   quantities of the last support evaluation, no extra support call; finite differences where a local normal
   component is zero or subnormal); it stops when
   ``c . d >= (1 - e_l)|d|`` (collinearity), exits as soon as ``f < 0`` (separation), and stalls when the step is
   below ``e_m`` or the iteration cap is reached;
3. a stalled LM hands over to GJK on the shapes eroded by ``delta_r`` (paper Eqs. 34-36), whose normal
   ``c = -v/|v|`` restarts LM;
4. a candidate contact is accepted only if it is collinear and each contact point lies inside (or within ``e_c``
   times the mean radius of) the other body: a point of A inside B certifies that the bodies overlap;
5. otherwise the robust fallback runs GJK on the exact support functions, which proves separation (a separating
   direction) or intersection (a simplex of support points around the origin); for intersecting pairs the depth is
   the minimum of ``f`` over the normal sphere found by a monotone Newton descent from several seeds.
"""
from cython.parallel cimport prange
from libc.math cimport sqrt, fabs, exp, log, log1p, exp2, log2, fmax, fmin, cos, sin, pow, INFINITY

from dem._geometry cimport support_local, radial_distance_local, radial_distance_pow, quat_matrix
# inline log2 / exp2 of dem/_fastmath.h (declared in dem/_geometry.pxd)
from dem._geometry cimport _g_log2 as _flog2, _g_exp2 as _fexp2

import numpy as np
cimport numpy as cnp

cnp.import_array()

# method codes (kept in sync with dem.contact.METHODS)
cdef enum _Method:
    M_NONE = 0
    M_SPHERE = 1
    M_LM_SEPARATED = 2
    M_LM = 3
    M_GJK_ERODED = 4
    M_FALLBACK_SEPARATED = 5
    M_FALLBACK_CONTACT = 6
    M_FALLBACK_TOUCH = 7
    M_PLANE = 8
    M_FACET_FACE = 9
    M_FACET_EDGE = 10
    M_DESCENT = 11
    M_GLOBAL = 12

# Floating-point constants as verbatim C macros (what the deprecated DEF inlined), so the generated arithmetic is
# unchanged: FD_STEP (finite-difference step of the chart), STEP_MAX (LM step cap, radians), DEEP_FRAC (an accepted
# overlap above DEEP_FRAC times the smaller inscribed half-axis triggers the global seed search), BARY_TOL
# (barycentric tolerance of the facet face test).
cdef extern from *:
    """
    #define DEM_CONTACT_FD_STEP 1e-6
    #define DEM_CONTACT_STEP_MAX 0.8
    #define DEM_CONTACT_DEEP_FRAC 0.1
    #define DEM_CONTACT_BARY_TOL 1e-10
    """
    const double FD_STEP "DEM_CONTACT_FD_STEP"
    const double STEP_MAX "DEM_CONTACT_STEP_MAX"
    const double DEEP_FRAC "DEM_CONTACT_DEEP_FRAC"
    const double BARY_TOL "DEM_CONTACT_BARY_TOL"

# LM stalls when |d| has not halved over the last LM_SLOW_SPAN iterations (after LM_SLOW_START iterations): flat
# faces make d(c) jump across the face, LM then crawls and the descent of f takes over
cdef enum:
    LM_SLOW_START = 8
    LM_SLOW_SPAN = 4

METHOD_NAMES = ("none", "sphere", "lm_separated", "lm", "gjk_eroded", "fallback_separated",
                "fallback_contact", "fallback_touch", "plane", "facet_face", "facet_edge", "descent", "global")


include "_contact_body.pxi"


cdef struct Pair:
    const Body* a       # the two bodies (not copied: the engine's posed bodies are shared by all pairs)
    const Body* b
    Body ta             # storage for bodies owned by the pair (one-off kernels) and the eroded copies of GJK
    Body tb
    SupInfo ia          # last support evaluation of A (direction c)
    SupInfo ib          # last support evaluation of B (direction -c)
    int calls
    int iters
    double scale        # length scale of the pair (sum of mean radii)


cdef inline double _mink(Pair* P, const double* c, double* d, double* pa, double* pb) noexcept nogil:
    # d = S_A(c) - S_B(-c); returns f = c . d (c unit)
    cdef double nc[3]
    cdef double f
    if P.a.kind == K_PSE and P.b.kind == K_PSE and P.a.erode == 0.0 and P.b.erode == 0.0:
        # both supports at once where both local directions are regular, in the two lanes of SSE2 vectors
        # (dem/_pse_support2.h, bit-identical to _body_support): local directions and support points go straight
        # into the SupInfo records (what _body_support leaves there; it overwrites both when the pair path does not
        # apply)
        if _pse_mink_pair(c, P.a, P.b, &P.ia, &P.ib, pa, pb, d, &f):
            P.calls += 1
            return f
    nc[0] = -c[0]
    nc[1] = -c[1]
    nc[2] = -c[2]
    _body_support(P.a, c, pa, &P.ia)
    _body_support(P.b, nc, pb, &P.ib)
    d[0] = pa[0] - pb[0]
    d[1] = pa[1] - pb[1]
    d[2] = pa[2] - pb[2]
    P.calls += 1
    return _dot(c, d)


# --------------------------------------------------------------------------- analytic Jacobian of the support map
cdef void _jac_add(const Body* b, const SupInfo* I, const double* w, double* out) noexcept nogil:
    """out += J w, J = dS/dn of body b at the direction of its last support evaluation (unit world direction;
    J n = 0 as S is homogeneous of degree 0). PSE (local, from the log form of the support point
    x = rx (a/g)^k1 (g/h)^k2, y = ry (b/g)^k1 (g/h)^k2, z = rz (c/h)^k2, a = |nx| rx, ...):
    dx_i/dn_j = x_i M_ij / n_j with M = [[k1 wb + k2 wa wc, -k1 wb + k2 wb wc, -k2 wc],
    [-k1 wa + k2 wa wc, k1 wa + k2 wb wc, -k2 wc], [-k2 wg wa, -k2 wg wb, k2 wg]], wa = a^p1/(a^p1 + b^p1),
    wb = 1 - wa, wg = g^p2/(g^p2 + c^p2), wc = 1 - wg. Ellipsoid: J = (D^2 - x x^T)/|D n|. Sphere: r (I - n n^T)."""
    cdef double wl[3]
    cdef double y[3]
    cdef double yw[3]
    cdef double t, k1, k2, rx, ry, rz, q0, q1, q2, wa, wb, wg, wc
    cdef int k
    if b.kind == K_SPHERE:
        t = _dot(I.n, w)
        for k in range(3):
            out[k] += b.shape[0] * (w[k] - t * I.n[k]) / I.s
        return
    _rot_t(b.rot, w, wl)
    if b.kind == K_ELLIPSOID:
        rx = b.shape[0] if I.n[0] >= 0.0 else b.shape[1]
        ry = b.shape[2] if I.n[1] >= 0.0 else b.shape[3]
        rz = b.shape[4] if I.n[2] >= 0.0 else b.shape[5]
        t = _dot(I.x, wl)
        q0 = _dot(I.x, I.n)      # = |D n| for the unit direction n
        y[0] = (rx * rx * wl[0] - I.x[0] * t) / q0
        y[1] = (ry * ry * wl[1] - I.x[1] * t) / q0
        y[2] = (rz * rz * wl[2] - I.x[2] * t) / q0
    else:
        k1 = b.k1
        k2 = b.k2
        if I.ab:
            wa = 1.0 / I.G
            wb = I.Tt / I.G
        else:
            wa = I.Tt / I.G
            wb = 1.0 / I.G
        if I.gc:
            wg = 1.0 / I.H
            wc = I.Uu / I.H
        else:
            wg = I.Uu / I.H
            wc = 1.0 / I.H
        q0 = wl[0] / I.n[0]
        q1 = wl[1] / I.n[1]
        q2 = wl[2] / I.n[2]
        y[0] = I.x[0] * ((k1 * wb + k2 * wa * wc) * q0 + (-k1 * wb + k2 * wb * wc) * q1 - k2 * wc * q2)
        y[1] = I.x[1] * ((-k1 * wa + k2 * wa * wc) * q0 + (k1 * wa + k2 * wb * wc) * q1 - k2 * wc * q2)
        y[2] = I.x[2] * k2 * wg * (q2 - wa * q0 - wb * q1)
    _rot(b.rot, y, yw)
    out[0] += yw[0]
    out[1] += yw[1]
    out[2] += yw[2]


cdef inline void _jac_dir(const Pair* P, const double* w, double* out) noexcept nogil:
    # derivative of d(c) = S_A(c) - S_B(-c) along the tangent w at the last evaluated c: (J_A(c) + J_B(-c)) w
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    _jac_add(P.a, &P.ia, w, out)
    _jac_add(P.b, &P.ib, w, out)


# --------------------------------------------------------------------------- Levenberg-Marquardt (paper 5.2)
cdef enum _LMStatus:
    LM_CONVERGED = 0
    LM_SEPARATED = 1
    LM_STALLED = 2


cdef inline int _collinear(const Pair* P, const double* d, double f, double e_l, double e_c) noexcept nogil:
    # paper criterion c . d >= (1 - e_l)|d|, or the tangential mismatch |d - f c| of the two contact points below
    # e_c times the mean radius (decides touching pairs, where |d| -> 0 makes the angle meaningless)
    cdef double dd = _dot(d, d)
    cdef double t2 = dd - f * f
    if f >= (1.0 - e_l) * sqrt(dd):
        return 1
    return 1 if (f > 0.0 and t2 <= (e_c * 0.5 * P.scale) * (e_c * 0.5 * P.scale)) else 0


cdef int _lm_fd(Pair* P, double* c, const double* u, const double* v, double* d, double* pa, double* pb,
                double* j1, double* j2, double* f_out) noexcept nogil:
    """Finite-difference Jacobian of d along the two chart angles (2 support calls). Returns 1 (c, d, pa, pb, f_out
    set to the evaluated point) when one of the evaluations proves separation."""
    cdef double cu[3]
    cdef double du[3]
    cdef double dv[3]
    cdef double pan[3]
    cdef double pbn[3]
    cdef double fn
    cdef int k
    _chart(c, u, v, FD_STEP, 0.0, cu)
    fn = _mink(P, cu, du, pan, pbn)
    if fn < 0.0:
        _copy3(cu, c)
        _copy3(du, d)
        _copy3(pan, pa)
        _copy3(pbn, pb)
        f_out[0] = fn
        return 1
    _chart(c, u, v, 0.0, FD_STEP, cu)
    fn = _mink(P, cu, dv, pan, pbn)
    if fn < 0.0:
        _copy3(cu, c)
        _copy3(dv, d)
        _copy3(pan, pa)
        _copy3(pbn, pb)
        f_out[0] = fn
        return 1
    for k in range(3):
        j1[k] = (du[k] - d[k]) / FD_STEP
        j2[k] = (dv[k] - d[k]) / FD_STEP
    return 0


cdef int _lm(Pair* P, double* c, double* d, double* pa, double* pb, double* f_out, double e_l, double e_m,
             double e_c, int max_iter) noexcept nogil:
    """LM on the re-centred two-angle chart minimising |d(c)|; c, d, pa, pb hold the current iterate
    (d, pa, pb already evaluated at c on entry)."""
    cdef double u[3]
    cdef double v[3]
    cdef double cu[3]
    cdef double du[3]
    cdef double dv[3]
    cdef double cn[3]
    cdef double dn[3]
    cdef double pan[3]
    cdef double pbn[3]
    cdef double j1[3]
    cdef double j2[3]
    cdef double f, nd, fn, ndn, a11, a12, a22, g1, g2, lam, m11, m22, det, s1, s2, sn, tr
    cdef double hist[LM_SLOW_SPAN]
    cdef int it, k, tries, accepted
    f = _dot(c, d)
    if f < 0.0:
        f_out[0] = f
        return LM_SEPARATED
    lam = 1e-3
    for it in range(max_iter):
        nd = _norm(d)
        if _collinear(P, d, f, e_l, e_c) or nd <= 1e-15 * P.scale:
            f_out[0] = f
            return LM_CONVERGED
        if it >= LM_SLOW_START and nd > 0.5 * hist[it % LM_SLOW_SPAN]:
            f_out[0] = f
            return LM_STALLED
        hist[it % LM_SLOW_SPAN] = nd
        P.iters += 1
        _tangent_frame(c, u, v)
        if P.ia.ok and P.ib.ok:
            # analytic Jacobian from the last evaluation, which is the current iterate (entry or accepted step)
            _jac_dir(P, u, j1)
            _jac_dir(P, v, j2)
        else:
            if _lm_fd(P, c, u, v, d, pa, pb, j1, j2, f_out):
                return LM_SEPARATED
        a11 = _dot(j1, j1)
        a12 = _dot(j1, j2)
        a22 = _dot(j2, j2)
        g1 = _dot(j1, d)
        g2 = _dot(j2, d)
        tr = a11 + a22
        if not (tr > 0.0):
            f_out[0] = f
            return LM_STALLED
        accepted = 0
        for tries in range(10):
            m11 = a11 + lam * a11 + 1e-14 * tr
            m22 = a22 + lam * a22 + 1e-14 * tr
            det = m11 * m22 - a12 * a12
            if not (det > 0.0):
                lam *= 10.0
                continue
            s1 = -(m22 * g1 - a12 * g2) / det
            s2 = -(m11 * g2 - a12 * g1) / det
            sn = sqrt(s1 * s1 + s2 * s2)
            if sn > STEP_MAX:
                s1 *= STEP_MAX / sn
                s2 *= STEP_MAX / sn
                sn = STEP_MAX
            if sn < e_m:
                f_out[0] = f
                return LM_STALLED
            _chart(c, u, v, s1, s2, cn)
            fn = _mink(P, cn, dn, pan, pbn)
            if fn < 0.0:
                _copy3(cn, c)
                _copy3(dn, d)
                _copy3(pan, pa)
                _copy3(pbn, pb)
                f_out[0] = fn
                return LM_SEPARATED
            ndn = _norm(dn)
            if ndn < nd:
                _copy3(cn, c)
                _copy3(dn, d)
                _copy3(pan, pa)
                _copy3(pbn, pb)
                f = fn
                lam = fmax(lam * 0.2, 1e-12)
                accepted = 1
                break
            lam *= 8.0
        if not accepted:
            f_out[0] = f
            return LM_STALLED
    f_out[0] = f
    if _collinear(P, d, f, e_l, e_c):
        return LM_CONVERGED
    return LM_STALLED


# --------------------------------------------------------------------------- GJK (distance of origin to A - B)
cdef enum _GJKStatus:
    GJK_SEPARATED = 0
    GJK_INTERSECT = 1
    GJK_TOUCH = 2


cdef int _simplex_closest(double* W, int* n, double* v) noexcept nogil:
    """Closest point v of conv(W[0..n-1]) (rows of 3) to the origin; W is reduced to the supporting subset.
    Returns 1 when the origin lies inside a (non-degenerate) tetrahedron."""
    cdef int mask, m, i, j, k, best_mask = 0, idx[4]
    cdef double best = INFINITY, lam[4], e[9], p0[3], g11, g12, g22, b1, b2, det, s, t, x[3], nrm2
    cdef double scale = 0.0
    cdef double Wc[12]
    for i in range(n[0]):
        scale = fmax(scale, _dot(&W[3 * i], &W[3 * i]))
    for mask in range(1, 1 << n[0]):
        m = 0
        for i in range(n[0]):
            if mask & (1 << i):
                idx[m] = i
                m += 1
        _copy3(&W[3 * idx[0]], p0)
        if m == 1:
            lam[0] = 1.0
            _copy3(p0, x)
        else:
            for j in range(m - 1):
                for k in range(3):
                    e[3 * j + k] = W[3 * idx[j + 1] + k] - p0[k]
            if m == 2:
                g11 = _dot(&e[0], &e[0])
                if not (g11 > 1e-28 * scale):
                    continue
                t = -_dot(p0, &e[0]) / g11
                if not (t > 0.0 and t < 1.0):
                    continue
                lam[0] = 1.0 - t
                lam[1] = t
            elif m == 3:
                g11 = _dot(&e[0], &e[0])
                g12 = _dot(&e[0], &e[3])
                g22 = _dot(&e[3], &e[3])
                b1 = -_dot(p0, &e[0])
                b2 = -_dot(p0, &e[3])
                det = g11 * g22 - g12 * g12
                if not (det > 1e-24 * g11 * g22) or not (det > 0.0):
                    continue
                s = (g22 * b1 - g12 * b2) / det
                t = (g11 * b2 - g12 * b1) / det
                if not (s > 0.0 and t > 0.0 and s + t < 1.0):
                    continue
                lam[0] = 1.0 - s - t
                lam[1] = s
                lam[2] = t
            else:
                # solve [e0 e1 e2] l = -p0 by Cramer's rule
                _cross(&e[3], &e[6], x)
                det = _dot(&e[0], x)
                if not (fabs(det) > 1e-12 * _norm(&e[0]) * _norm(&e[3]) * _norm(&e[6])):
                    continue
                lam[1] = -_dot(p0, x) / det
                _cross(&e[6], &e[0], x)
                lam[2] = -_dot(p0, x) / det
                _cross(&e[0], &e[3], x)
                lam[3] = -_dot(p0, x) / det
                lam[0] = 1.0 - lam[1] - lam[2] - lam[3]
                if lam[0] > 0.0 and lam[1] > 0.0 and lam[2] > 0.0 and lam[3] > 0.0:
                    v[0] = 0.0
                    v[1] = 0.0
                    v[2] = 0.0
                    return 1
                continue
            for k in range(3):
                x[k] = 0.0
                for j in range(m):
                    x[k] += lam[j] * W[3 * idx[j] + k]
        nrm2 = _dot(x, x)
        if nrm2 < best:
            best = nrm2
            best_mask = mask
            _copy3(x, v)
    # reduce the simplex to the supporting subset
    m = 0
    for i in range(n[0]):
        if best_mask & (1 << i):
            _copy3(&W[3 * i], &Wc[3 * m])
            m += 1
    for i in range(3 * m):
        W[i] = Wc[i]
    n[0] = m
    return 0


cdef int _gjk(Pair* P, double* c, int max_iter, double rel_tol, double* lower_out) noexcept nogil:
    """GJK distance between the origin and A - B, starting from direction c (unit, A->B).

    On return c is the unit normal -v/|v| of the last closest point v (A->B). lower_out is the proven lower
    bound of the gap (> 0 proves separation). Returns GJK_SEPARATED, GJK_INTERSECT or GJK_TOUCH."""
    cdef double W[12]
    cdef double v[3]
    cdef double w[3]
    cdef double nv[3]
    cdef double pa[3]
    cdef double pb[3]
    cdef double vv, vw, lower = -INFINITY, dmin
    cdef int n = 1, it, i, dup
    _mink(P, c, v, pa, pb)
    # first point: the support point itself (a point of A - B)
    _copy3(v, W)
    for it in range(max_iter):
        P.iters += 1
        vv = _dot(v, v)
        if vv <= (1e-15 * P.scale) * (1e-15 * P.scale):
            lower_out[0] = lower
            return GJK_TOUCH
        nv[0] = -v[0]
        nv[1] = -v[1]
        nv[2] = -v[2]
        _normalize(nv)
        _mink(P, nv, w, pa, pb)
        # support of A - B in direction -v is d(c) for c = -v/|v|: min over K of v.x is v.w
        vw = _dot(v, w)
        if vw / sqrt(vv) > lower:
            lower = vw / sqrt(vv)
            _copy3(nv, c)
        if vv - vw <= rel_tol * vv:
            break
        dup = 0
        for i in range(n):
            dmin = (W[3 * i] - w[0]) ** 2 + (W[3 * i + 1] - w[1]) ** 2 + (W[3 * i + 2] - w[2]) ** 2
            if dmin <= 1e-26 * vv:
                dup = 1
        if dup:
            break
        _copy3(w, &W[3 * n])
        n += 1
        if _simplex_closest(W, &n, v):
            lower_out[0] = lower
            return GJK_INTERSECT
    lower_out[0] = lower
    if lower > 0.0:
        return GJK_SEPARATED
    if _dot(v, v) <= (1e-9 * P.scale) * (1e-9 * P.scale):
        return GJK_TOUCH
    return GJK_TOUCH


# --------------------------------------------------------------------------- robust depth (min of f on the sphere)
cdef double _descend(Pair* P, double* c, double* d, double* pa, double* pb, int max_iter) noexcept nogil:
    """Monotone damped Newton descent of f(c) = c . d(c) on the unit sphere (Riemannian gradient = tangential
    part of d, Hessian from finite differences minus f I). d, pa, pb are evaluated at c on entry and exit."""
    cdef double u[3]
    cdef double v[3]
    cdef double cu[3]
    cdef double du[3]
    cdef double dv[3]
    cdef double cn[3]
    cdef double dn[3]
    cdef double pan[3]
    cdef double pbn[3]
    cdef double j1[3]
    cdef double j2[3]
    cdef double f, fn, g1, g2, h11, h12, h22, mu, det, s1, s2, sn, gn, lmin, tr
    cdef int it, k, tries, accepted
    f = _dot(c, d)
    mu = 0.0
    for it in range(max_iter):
        P.iters += 1
        _tangent_frame(c, u, v)
        g1 = _dot(d, u)
        g2 = _dot(d, v)
        gn = sqrt(g1 * g1 + g2 * g2)
        if gn <= 1e-12 * P.scale:
            break
        _chart(c, u, v, FD_STEP, 0.0, cu)
        _mink(P, cu, du, pan, pbn)
        _chart(c, u, v, 0.0, FD_STEP, cu)
        _mink(P, cu, dv, pan, pbn)
        for k in range(3):
            j1[k] = (du[k] - d[k]) / FD_STEP
            j2[k] = (dv[k] - d[k]) / FD_STEP
        h11 = _dot(j1, u) - f
        h22 = _dot(j2, v) - f
        h12 = 0.5 * (_dot(j1, v) + _dot(j2, u))
        tr = fabs(h11) + fabs(h22) + 1e-12 * P.scale
        # smallest eigenvalue of the symmetric 2x2 Hessian
        lmin = 0.5 * (h11 + h22) - sqrt(0.25 * (h11 - h22) ** 2 + h12 * h12)
        mu = fmax(mu, fmax(0.0, -lmin) + 1e-6 * tr)
        accepted = 0
        for tries in range(30):
            det = (h11 + mu) * (h22 + mu) - h12 * h12
            if not (det > 0.0):
                mu = 2.0 * mu + 1e-6 * tr
                continue
            s1 = -((h22 + mu) * g1 - h12 * g2) / det
            s2 = -((h11 + mu) * g2 - h12 * g1) / det
            sn = sqrt(s1 * s1 + s2 * s2)
            if sn > 0.5:
                s1 *= 0.5 / sn
                s2 *= 0.5 / sn
                sn = 0.5
            if sn < 1e-14:
                break
            _chart(c, u, v, s1, s2, cn)
            fn = _mink(P, cn, dn, pan, pbn)
            if fn < f:
                _copy3(cn, c)
                _copy3(dn, d)
                _copy3(pan, pa)
                _copy3(pbn, pb)
                f = fn
                mu *= 0.25
                accepted = 1
                break
            mu = 4.0 * mu + 1e-6 * tr
        if not accepted:
            break
    return f


# --------------------------------------------------------------------------- result helpers
cdef inline void _fill(ContactResult* out, double overlap, const double* c, const double* pa, const double* pb,
                       int method, const Pair* P) noexcept nogil:
    out.overlap = overlap
    _copy3(c, out.normal)
    _copy3(pa, out.point_a)
    _copy3(pb, out.point_b)
    out.iterations = P.iters
    out.support_calls = P.calls
    out.method = method


cdef inline int _certified(const Pair* P, const double* pa, const double* pb, WarmInfo* w) noexcept nogil:
    # a support point of one body strictly inside the other proves that the bodies overlap (w: its depth bound)
    cdef double tiny = 1e-12 * (P.scale + fmax(_norm(pa), _norm(pb)))
    cdef double r = _body_radial(P.b, pa)
    if r < -tiny:
        if w != NULL:
            w.eta = _depth_bound(P.b, pa, r)
        return 1
    if P.a.kind != K_TRIANGLE:
        r = _body_radial(P.a, pb)
        if r < -tiny:
            if w != NULL:
                w.eta = _depth_bound(P.a, pb, r)
            return 1
    return 0


cdef inline int _centre_inside(const Pair* P, WarmInfo* w) noexcept nogil:
    """Coincident and nearly coincident centres: the geometric centre of one body within the inscribed ball about
    the other's centre (radius ``rin``) proves the overlap. GJK cannot prove it there: for symmetric pairs its first
    two support points are opposite (d(-c) = -d(c)) and the segment through the origin reads as touching. ``w``
    gets the Euclidean depth of that centre inside the other body, ``rin - s`` (less a relative margin)."""
    cdef double d[3]
    cdef double s, r
    if P.a.kind == K_TRIANGLE or P.b.kind == K_TRIANGLE:
        return 0
    d[0] = P.b.pos[0] - P.a.pos[0]
    d[1] = P.b.pos[1] - P.a.pos[1]
    d[2] = P.b.pos[2] - P.a.pos[2]
    s = _norm(d)
    r = fmax(P.a.rin, P.b.rin) * (1.0 - 1e-12)
    if not (s < r):
        return 0
    if w != NULL:
        w.eta = (r - s) * (1.0 - 1e-9)
    return 1


cdef inline int _near_coincident(const Pair* P) noexcept nogil:
    """Centres within 1e-6 of the pair's size (not triangles): the centre direction and the principal axes are
    then stationary points of the depth by symmetry (saddles as often as minima), so the seed search descends
    from every seed, whatever its depth."""
    cdef double d[3]
    if P.a.kind == K_TRIANGLE or P.b.kind == K_TRIANGLE:
        return 0
    d[0] = P.b.pos[0] - P.a.pos[0]
    d[1] = P.b.pos[1] - P.a.pos[1]
    d[2] = P.b.pos[2] - P.a.pos[2]
    return 1 if _norm(d) <= 1e-6 * P.scale else 0


cdef int _accept(Pair* P, const double* c, const double* d, const double* pa, const double* pb, double f,
                 const ContactTol* tol, WarmInfo* w) noexcept nogil:
    """Acceptance check of a candidate contact: positive and collinear (or laterally consistent within e_c), each
    contact point inside or within e_c times the mean radius of the other body, and the overlap certified (one
    contact point strictly inside the other body, or exact GJK finds a simplex of support points enclosing the
    origin: at sharp edges a point of one body may lie just outside the other)."""
    cdef double ra, rb, lower, tiny
    cdef double cg[3]
    if not (f > 0.0):
        return 0
    if not _collinear(P, d, f, tol.e_l, tol.e_c):
        return 0
    rb = _body_radial(P.b, pa)
    ra = _body_radial(P.a, pb) if P.a.kind != K_TRIANGLE else INFINITY
    tiny = 1e-12 * (P.scale + fmax(_norm(pa), _norm(pb)))
    # (the same test as _certified, on the radial distances already computed)
    if rb <= tol.e_c * P.b.rmean and (P.a.kind == K_TRIANGLE or ra <= tol.e_c * P.a.rmean) and \
            (rb < -tiny or ra < -tiny):
        if w != NULL:
            # certificate for the next evaluations: the deeper of the two interior points
            w.eta = fmax(_depth_bound(P.b, pa, rb) if rb < -tiny else 0.0,
                         _depth_bound(P.a, pb, ra) if ra < -tiny else 0.0)
        return 1
    _copy3(c, cg)
    if _gjk(P, cg, tol.gjk_max_iter, 1e-12, &lower) == GJK_INTERSECT:
        return 1
    return _centre_inside(P, w)


cdef void _face_points(const Pair* P, const double* c, double f, double* pa, double* pb) noexcept nogil:
    # flat-face contacts: the support point on a face is ill-conditioned; use the point of the other body that
    # lies inside, and its projection along the normal onto the supporting plane of the face
    cdef double t2 = (pa[0] - pb[0] - f * c[0]) ** 2 + (pa[1] - pb[1] - f * c[1]) ** 2 + \
        (pa[2] - pb[2] - f * c[2]) ** 2
    cdef double tiny = 1e-12 * (P.scale + fmax(_norm(pa), _norm(pb)))
    cdef int k
    if t2 <= (1e-6 * P.scale) ** 2:
        return
    if P.a.kind != K_TRIANGLE and _body_radial(P.a, pb) < -tiny:
        for k in range(3):
            pa[k] = pb[k] + f * c[k]
    elif _body_radial(P.b, pa) < -tiny:
        for k in range(3):
            pb[k] = pa[k] - f * c[k]


cdef enum:
    MAX_SEEDS = 32


cdef int _seed_dirs(const Pair* P, const double* lead, int n_lead, double* seeds) noexcept nogil:
    """Candidate normals of the depth search: the n_lead given directions, then +-principal axes and the eight
    diagonals (+-1, +-1, +-1)/sqrt(3) of the frames of A and B (PSE and ellipsoid bodies). Returns the count."""
    cdef int ns = 0, i, k, sx, sy, sz
    cdef const Body* b
    cdef double t[3]
    for i in range(n_lead):
        _copy3(&lead[3 * i], &seeds[3 * ns])
        ns += 1
    for i in range(2):
        b = P.a if i == 0 else P.b
        if b.kind == K_TRIANGLE or b.kind == K_SPHERE:
            continue
        for k in range(3):
            seeds[3 * ns] = b.rot[k]
            seeds[3 * ns + 1] = b.rot[3 + k]
            seeds[3 * ns + 2] = b.rot[6 + k]
            seeds[3 * ns + 3] = -b.rot[k]
            seeds[3 * ns + 4] = -b.rot[3 + k]
            seeds[3 * ns + 5] = -b.rot[6 + k]
            ns += 2
        for sx in range(2):
            for sy in range(2):
                for sz in range(2):
                    t[0] = 1.0 - 2.0 * sx
                    t[1] = 1.0 - 2.0 * sy
                    t[2] = 1.0 - 2.0 * sz
                    _rot(b.rot, t, &seeds[3 * ns])
                    ns += 1
    for i in range(ns):
        _normalize(&seeds[3 * i])
    return ns


cdef double _seed_search(Pair* P, double* seeds, int ns, int n_desc, double f_cap, double* cbest, double* dbest,
                         double* pab, double* pbb) noexcept nogil:
    """f at every seed, then the monotone descent from the n_desc seeds of lowest f (only seeds with f < f_cap); the
    best result (lowest f) is returned with its normal, d and support points (INFINITY when none qualifies)."""
    cdef double fvals[MAX_SEEDS]
    cdef double cs[3]
    cdef double ds[3]
    cdef double pas[3]
    cdef double pbs[3]
    cdef double fbest = INFINITY, fs
    cdef int used[MAX_SEEDS]
    cdef int i, k, pick
    for i in range(ns):
        fvals[i] = _mink(P, &seeds[3 * i], ds, pas, pbs)
        used[i] = 0
    for k in range(n_desc):
        pick = -1
        for i in range(ns):
            if not used[i] and (pick < 0 or fvals[i] < fvals[pick]):
                pick = i
        if pick < 0 or not (fvals[pick] < f_cap):
            break
        used[pick] = 1
        _copy3(&seeds[3 * pick], cs)
        fs = _mink(P, cs, ds, pas, pbs)
        fs = _descend(P, cs, ds, pas, pbs, 60)
        if fs < fbest:
            fbest = fs
            _copy3(cs, cbest)
            _copy3(ds, dbest)
            _copy3(pas, pab)
            _copy3(pbs, pbb)
    return fbest


cdef int _finish_contact(Pair* P, double* c, double* d, double* pa, double* pb, double f, const double* c_centre,
                         int method, int force, ContactResult* out, WarmInfo* w) noexcept nogil:
    """Report a certified contact of depth f. Deep overlaps (f above DEEP_FRAC times the smaller inscribed
    half-axis) may sit in a worse local minimum of f: f is evaluated at the global seeds (centre direction,
    principal axes and diagonals of both bodies) and the descent runs from the (at most two) best seeds that are
    already below the current f; a lower result replaces the answer (method "global" when it is lower by more
    than 1e-6 relative). force != 0 runs the search whatever the depth (answers of the descent stage, which starts
    from wherever LM stalled). The pair is
    certified intersecting, so every f(c) is >= the true depth > 0: the sign cannot change. With w.skip_global the
    caller vouches that the warm normal came from a recent search (the depth of the tracked minimum and of any other
    can each have moved by at most the motion since), and the search is skipped."""
    cdef double seeds[3 * MAX_SEEDS]
    cdef double cb[3]
    cdef double db[3]
    cdef double pab[3]
    cdef double pbb[3]
    cdef double fb
    cdef int ns
    if not force and w != NULL and w.skip_global and f > DEEP_FRAC * fmin(P.a.rmin, P.b.rmin):
        w.global_skipped = 1
    elif force or f > DEEP_FRAC * fmin(P.a.rmin, P.b.rmin):
        if w != NULL:
            w.global_done = 1
        ns = _seed_dirs(P, c_centre, 1, seeds)
        if _near_coincident(P):
            fb = _seed_search(P, seeds, ns, ns, INFINITY, cb, db, pab, pbb)
        else:
            fb = _seed_search(P, seeds, ns, 3, f, cb, db, pab, pbb)
        if fb < f:
            if fb < f * (1.0 - 1e-6):
                method = M_GLOBAL
            f = fb
            _copy3(cb, c)
            _copy3(db, d)
            _copy3(pab, pa)
            _copy3(pbb, pb)
            _face_points(P, c, f, pa, pb)
    _fill(out, f, c, pa, pb, method, P)
    return 1


cdef int _robust(Pair* P, double* c, double* d, double* pa, double* pb, const double* c_centre,
                 const ContactTol* tol, ContactResult* out, int contact_method, int sep_method) noexcept nogil:
    """Robust fallback: exact GJK decides the sign; the depth of intersecting pairs is the minimum of f (descent
    from the three best of the seed directions)."""
    cdef double lower, f, fbest
    cdef double cbest[3]
    cdef double dbest[3]
    cdef double pab[3]
    cdef double pbb[3]
    cdef double seeds[3 * MAX_SEEDS]
    cdef double lead[9]
    cdef int status, ns
    cdef double cg[3]
    _copy3(c, cg)
    status = _gjk(P, cg, 4 * tol.gjk_max_iter, 1e-12, &lower)
    if status == GJK_SEPARATED:
        f = _mink(P, cg, d, pa, pb)
        _copy3(cg, c)
        _fill(out, fmin(f, -lower), c, pa, pb, sep_method, P)
        return 0
    _copy3(c, &lead[0])
    _copy3(cg, &lead[3])
    _copy3(c_centre, &lead[6])
    ns = _seed_dirs(P, lead, 3, seeds)
    fbest = _seed_search(P, seeds, ns, ns if _near_coincident(P) else 3, INFINITY, cbest, dbest, pab, pbb)
    if fbest == INFINITY:
        _copy3(c, cbest)
        fbest = _mink(P, cbest, dbest, pab, pbb)
    _copy3(cbest, c)
    _copy3(dbest, d)
    _copy3(pab, pa)
    _copy3(pbb, pb)
    if fbest < 0.0:
        _fill(out, fbest, c, pa, pb, sep_method, P)
        return 0
    if fbest > 0.0 and (status == GJK_INTERSECT or _certified(P, pa, pb, NULL) or _centre_inside(P, NULL)):
        _face_points(P, c, fbest, pa, pb)
        _fill(out, fbest, c, pa, pb, contact_method, P)
        return 1
    # touching within tolerance (neither separation nor overlap proven): no contact
    _fill(out, 0.0, c, pa, pb, M_FALLBACK_TOUCH, P)
    return 0


# --------------------------------------------------------------------------- facets: exact minimum of f
cdef enum:
    ARC_SAMPLES = 8
    GOLDEN_ITERS = 26


cdef inline double _arc_eval(Pair* P, const double* n0, const double* m, double phi, double* c, double* d,
                             double* pa, double* pb) noexcept nogil:
    cdef double cp = cos(phi)
    cdef double sp = sin(phi)
    c[0] = cp * n0[0] + sp * m[0]
    c[1] = cp * n0[1] + sp * m[1]
    c[2] = cp * n0[2] + sp * m[2]
    _normalize(c)
    return _mink(P, c, d, pa, pb)


cdef double _facet_min(Pair* P, const double* nf, double* c, double* d, double* pa, double* pb) noexcept nogil:
    """Minimum over the normal sphere of f(c) = h_A(c) + max_i(-c . v_i) for a grain A and a triangle (v_0, v_1,
    v_2); nf is the unit facet normal on the side of the grain. f is the maximum of the smooth g_i = h_A(c) - c . v_i,
    so its minimiser is (KKT) the face normal -nf (all three tie), a minimiser of f on the half circle c(phi) =
    cos(phi)(-nf) + sin(phi) m_e, phi in [0, pi], of directions where edge e supports the triangle (two tie; m_e
    in-plane, perpendicular to e, towards the third vertex), or a minimiser of one g_i (vertex contact, only for
    vertices inside A). Each candidate is minimised (edge arcs: 8 samples and golden-section refinement; vertices:
    the monotone descent of g_i) and f is evaluated there: the smallest value is the depth. On return c, d, pa, pb
    belong to the best candidate."""
    cdef double n0[3]
    cdef double m[3]
    cdef double e[3]
    cdef double cc[3]
    cdef double dc[3]
    cdef double pac[3]
    cdef double pbc[3]
    cdef double best, fv, a, b, x1, x2, f1, f2, step, phib, fphi, t
    cdef double x[3]
    cdef double GR = 0.6180339887498949
    cdef int i, j, k, q, ibest
    cdef Pair Q
    n0[0] = -nf[0]
    n0[1] = -nf[1]
    n0[2] = -nf[2]
    best = _mink(P, n0, d, pa, pb)
    _copy3(n0, c)
    step = 3.141592653589793 / ARC_SAMPLES
    for i in range(3):
        j = (i + 1) % 3
        k = (i + 2) % 3
        for q in range(3):
            e[q] = P.b.tri[3 * j + q] - P.b.tri[3 * i + q]
            m[q] = P.b.tri[3 * k + q] - P.b.tri[3 * i + q]
        if not _normalize(e):
            continue
        t = _dot(m, e)
        for q in range(3):
            m[q] -= t * e[q]
        t = _dot(m, nf)
        for q in range(3):
            m[q] -= t * nf[q]
        if not _normalize(m):
            continue
        # samples phi = step, ..., pi (phi = 0 is the face normal, value `best` at entry of the edge loop)
        ibest = 0
        fphi = INFINITY
        phib = 0.0
        for q in range(1, ARC_SAMPLES + 1):
            fv = _arc_eval(P, n0, m, q * step, cc, dc, pac, pbc)
            if fv < fphi:
                fphi = fv
                ibest = q
        a = fmax(0.0, (ibest - 1) * step)
        b = fmin(3.141592653589793, (ibest + 1) * step)
        x1 = b - GR * (b - a)
        x2 = a + GR * (b - a)
        f1 = _arc_eval(P, n0, m, x1, cc, dc, pac, pbc)
        f2 = _arc_eval(P, n0, m, x2, cc, dc, pac, pbc)
        for q in range(GOLDEN_ITERS):
            if f1 <= f2:
                b = x2
                x2 = x1
                f2 = f1
                x1 = b - GR * (b - a)
                f1 = _arc_eval(P, n0, m, x1, cc, dc, pac, pbc)
            else:
                a = x1
                x1 = x2
                f1 = f2
                x2 = a + GR * (b - a)
                f2 = _arc_eval(P, n0, m, x2, cc, dc, pac, pbc)
        phib = x1 if f1 <= f2 else x2
        fv = _arc_eval(P, n0, m, phib, cc, dc, pac, pbc)
        if fphi < fv:
            fv = _arc_eval(P, n0, m, ibest * step, cc, dc, pac, pbc)
        if fv < best:
            best = fv
            _copy3(cc, c)
            _copy3(dc, d)
            _copy3(pac, pa)
            _copy3(pbc, pb)
    # vertex contacts: minimise g_i alone (B reduced to the vertex), then evaluate f there
    for i in range(3):
        if not (_body_radial(P.a, &P.b.tri[3 * i]) < 0.0):
            continue
        Q = P[0]
        Q.calls = 0
        Q.iters = 0
        # B reduced to the vertex: a degenerate triangle in Q's own storage
        Q.tb = P.b[0]
        for q in range(3):
            Q.tb.tri[q] = P.b.tri[3 * i + q]
            Q.tb.tri[3 + q] = P.b.tri[3 * i + q]
            Q.tb.tri[6 + q] = P.b.tri[3 * i + q]
            cc[q] = P.b.tri[3 * i + q] - P.a.pos[q]
        Q.b = &Q.tb
        if P.a == &P.ta:
            Q.a = &Q.ta
        if not _normalize(cc):
            _copy3(n0, cc)
        fv = _mink(&Q, cc, dc, pac, pbc)
        f1 = _mink(&Q, n0, e, m, x)
        if f1 < fv:
            _copy3(n0, cc)
            fv = _mink(&Q, cc, dc, pac, pbc)
        _descend(&Q, cc, dc, pac, pbc, 40)
        P.calls += Q.calls
        P.iters += Q.iters
        fv = _mink(P, cc, dc, pac, pbc)
        if fv < best:
            best = fv
            _copy3(cc, c)
            _copy3(dc, d)
            _copy3(pac, pa)
            _copy3(pbc, pb)
    return best


# --------------------------------------------------------------------------- public cdef kernels
cdef void default_tolerances(ContactTol* tol) noexcept nogil:
    tol.e_l = 1e-3
    tol.e_m = 1e-9
    tol.e_c = 1e-6
    tol.max_iter = 30
    tol.gjk_max_iter = 64


cdef int contact_sphere_sphere(double ra, const double* pa, double rb, const double* pb,
                               ContactResult* out) noexcept nogil:
    cdef double c[3]
    cdef double dist
    c[0] = pb[0] - pa[0]
    c[1] = pb[1] - pa[1]
    c[2] = pb[2] - pa[2]
    dist = _norm(c)
    if not (dist > 0.0):
        c[0] = 1.0
        c[1] = 0.0
        c[2] = 0.0
    else:
        c[0] /= dist
        c[1] /= dist
        c[2] /= dist
    out.overlap = ra + rb - dist
    _copy3(c, out.normal)
    out.point_a[0] = pa[0] + ra * c[0]
    out.point_a[1] = pa[1] + ra * c[1]
    out.point_a[2] = pa[2] + ra * c[2]
    out.point_b[0] = pb[0] - rb * c[0]
    out.point_b[1] = pb[1] - rb * c[1]
    out.point_b[2] = pb[2] - rb * c[2]
    out.iterations = 0
    out.support_calls = 0
    out.method = M_SPHERE
    return 1 if out.overlap > 0.0 else 0


cdef int contact_pse_pse(const double* shape_a, const double* pos_a, const double* quat_a,
                         const double* shape_b, const double* pos_b, const double* quat_b,
                         double* normal_cache, int have_cache,
                         const ContactTol* tol, ContactResult* out) noexcept nogil:
    cdef Pair P
    cdef double c[3]
    cdef double c_centre[3]
    cdef double d[3]
    cdef double pa[3]
    cdef double pb[3]
    cdef double f, delta, lower, f2
    cdef int status, hit
    init_body(&P.ta, shape_a, pos_a, quat_a)
    init_body(&P.tb, shape_b, pos_b, quat_b)
    P.a = &P.ta
    P.b = &P.tb
    P.calls = 0
    P.iters = 0
    P.scale = P.a.rmean + P.b.rmean
    if P.a.kind == K_SPHERE and P.b.kind == K_SPHERE:
        hit = contact_sphere_sphere(shape_a[0], pos_a, shape_b[0], pos_b, out)
        if normal_cache != NULL:
            _copy3(out.normal, normal_cache)
        return hit
    c_centre[0] = pos_b[0] - pos_a[0]
    c_centre[1] = pos_b[1] - pos_a[1]
    c_centre[2] = pos_b[2] - pos_a[2]
    _normalize(c_centre)
    if have_cache and normal_cache != NULL:
        _copy3(normal_cache, c)
        if not _normalize(c):
            _copy3(c_centre, c)
    else:
        _copy3(c_centre, c)
    hit = _pair_solve(&P, c, c_centre, tol, out, NULL)
    if normal_cache != NULL:
        _copy3(out.normal, normal_cache)
    return hit


cdef int contact_bodies(const Body* a, const Body* b, double* normal_cache, int have_cache,
                        const ContactTol* tol, ContactResult* out) noexcept nogil:
    """contact_pse_pse on bodies prepared once per particle and step by init_body (not both spheres)."""
    return contact_bodies_warm(a, b, normal_cache, have_cache, tol, NULL, out)


cdef int contact_bodies_warm(const Body* a, const Body* b, double* normal_cache, int have_cache,
                             const ContactTol* tol, WarmInfo* w, ContactResult* out) noexcept nogil:
    """contact_bodies with the warm-start information ``w`` of a persistent contact (NULL: none). Outputs in w are
    reset here."""
    cdef Pair P
    cdef double c[3]
    cdef double c_centre[3]
    cdef int hit
    P.a = a
    P.b = b
    P.calls = 0
    P.iters = 0
    P.scale = P.a.rmean + P.b.rmean
    c_centre[0] = b.pos[0] - a.pos[0]
    c_centre[1] = b.pos[1] - a.pos[1]
    c_centre[2] = b.pos[2] - a.pos[2]
    _normalize(c_centre)
    if have_cache and normal_cache != NULL:
        _copy3(normal_cache, c)
        if not _normalize(c):
            _copy3(c_centre, c)
    else:
        _copy3(c_centre, c)
    if w != NULL:
        w.eta = 0.0
        w.global_done = 0
        w.global_skipped = 0
        w.reused = 0
    hit = _pair_solve(&P, c, c_centre, tol, out, w)
    if normal_cache != NULL:
        _copy3(out.normal, normal_cache)
    return hit


cdef double body_h(const Body* b, const double* u) noexcept nogil:
    """Support function h(u) = max over the body of p . u (u world, non-zero, any length): one support point."""
    cdef double p[3]
    _body_support(b, u, p, NULL)
    return _dot(p, u)


cdef int _pair_solve(Pair* P, double* c, const double* c_centre, const ContactTol* tol,
                     ContactResult* out, WarmInfo* w) noexcept nogil:
    cdef double d[3]
    cdef double pa[3]
    cdef double pb[3]
    cdef double cg[3]
    cdef double f, lower, delta
    cdef int status
    cdef const Body* pa0
    cdef const Body* pb0
    f = _mink(P, c, d, pa, pb)
    if w != NULL and w.known_overlap and w.skip_global and f > 0.0 and f <= w.f_max:
        # a persistent deep contact whose warm normal came from a recent seed search (and is certified): the depth
        # along it is within twice the motion since the search of the minimum (the caller keeps that below
        # GLOBAL_TOL of the depth), so it is the answer, with the contact points of the flat-face rule
        w.reused = 1
        w.global_skipped = 1
        _face_points(P, c, f, pa, pb)
        _fill(out, f, c, pa, pb, M_DESCENT, P)
        return 1
    status = _lm(P, c, d, pa, pb, &f, tol.e_l, tol.e_m, tol.e_c, tol.max_iter)
    if status == LM_SEPARATED:
        _fill(out, f, c, pa, pb, M_LM_SEPARATED, P)
        return 0
    if status == LM_CONVERGED and w != NULL and w.known_overlap and f > 0.0 and f <= w.f_max:
        # the caller has proved the overlap: no certification by radial distances; the depth bound f <= f_max
        # (the depth along the warm normal grows by at most the motion) keeps LM from jumping to another branch
        w.reused = 1
        return _finish_contact(P, c, d, pa, pb, f, c_centre, M_LM, 0, out, w)
    if status == LM_CONVERGED and _accept(P, c, d, pa, pb, f, tol, w):
        return _finish_contact(P, c, d, pa, pb, f, c_centre, M_LM, 0, out, w)
    if status == LM_STALLED:
        # paper Eqs. 34-36: GJK on the eroded shapes gives the normal, LM polishes it
        delta = 0.1 * fmin(P.a.rmean if P.a.kind != K_TRIANGLE else INFINITY,
                           P.b.rmean if P.b.kind != K_TRIANGLE else INFINITY)
        # eroded copies in the pair's own storage (the bodies themselves are shared and const)
        pa0 = P.a
        pb0 = P.b
        if pa0 != &P.ta:
            P.ta = pa0[0]
        if pb0 != &P.tb:
            P.tb = pb0[0]
        if P.ta.kind != K_TRIANGLE:
            P.ta.erode = delta
        if P.tb.kind != K_TRIANGLE:
            P.tb.erode = delta
        P.a = &P.ta
        P.b = &P.tb
        _copy3(c, cg)
        status = _gjk(P, cg, tol.gjk_max_iter, 1e-10, &lower)
        P.a = pa0
        P.b = pb0
        P.ta.erode = 0.0
        P.tb.erode = 0.0
        if status != GJK_INTERSECT:
            _copy3(cg, c)
            f = _mink(P, c, d, pa, pb)
            status = _lm(P, c, d, pa, pb, &f, tol.e_l, tol.e_m, tol.e_c, tol.max_iter)
            if status == LM_SEPARATED:
                _fill(out, f, c, pa, pb, M_LM_SEPARATED, P)
                return 0
            if status == LM_CONVERGED and _accept(P, c, d, pa, pb, f, tol, w):
                return _finish_contact(P, c, d, pa, pb, f, c_centre, M_GJK_ERODED, 0, out, w)
    # LM failed (typically flat faces, where d(c) jumps across a face while f stays smooth): the monotone descent
    # of f from the last LM iterate; accepted when a contact point lies strictly inside the other body
    if f > 0.0:
        f = _descend(P, c, d, pa, pb, 40)
        if f < 0.0:
            _fill(out, f, c, pa, pb, M_LM_SEPARATED, P)
            return 0
        if f > 0.0 and _certified(P, pa, pb, w):
            _face_points(P, c, f, pa, pb)
            return _finish_contact(P, c, d, pa, pb, f, c_centre, M_DESCENT, 1, out, w)
    return _robust(P, c, d, pa, pb, c_centre, tol, out, M_FALLBACK_CONTACT, M_FALLBACK_SEPARATED)


cdef int contact_pse_plane(const double* shape, const double* pos, const double* quat,
                           const double* plane_point, const double* plane_normal,
                           ContactResult* out) noexcept nogil:
    cdef Body b
    cdef double n[3]
    cdef double m[3]
    cdef double pa[3]
    cdef double s
    init_body(&b, shape, pos, quat)
    _copy3(plane_normal, n)
    _normalize(n)
    m[0] = -n[0]
    m[1] = -n[1]
    m[2] = -n[2]
    _body_support(&b, m, pa, NULL)
    s = (plane_point[0] - pa[0]) * n[0] + (plane_point[1] - pa[1]) * n[1] + (plane_point[2] - pa[2]) * n[2]
    out.overlap = s
    _copy3(m, out.normal)
    _copy3(pa, out.point_a)
    out.point_b[0] = pa[0] + s * n[0]
    out.point_b[1] = pa[1] + s * n[1]
    out.point_b[2] = pa[2] + s * n[2]
    out.iterations = 0
    out.support_calls = 1
    out.method = M_PLANE
    return 1 if s > 0.0 else 0


cdef int contact_pse_triangle(const double* shape, const double* pos, const double* quat,
                              const double* tri, const ContactTol* tol, ContactResult* out) noexcept nogil:
    cdef Pair P
    cdef double e1[3]
    cdef double e2[3]
    cdef double nf[3]
    cdef double m[3]
    cdef double pa[3]
    cdef double q[3]
    cdef double w[3]
    cdef double c[3]
    cdef double d[3]
    cdef double pb[3]
    cdef double ntri[3]
    cdef double s, d00, d01, d11, d20, d21, den, bv, bw, area, f, lower
    cdef int k, status
    init_body(&P.ta, shape, pos, quat)
    _init_triangle(&P.tb, tri)
    P.a = &P.ta
    P.b = &P.tb
    P.calls = 0
    P.iters = 0
    P.scale = P.a.rmean
    for k in range(3):
        e1[k] = tri[3 + k] - tri[k]
        e2[k] = tri[6 + k] - tri[k]
    _cross(e1, e2, nf)
    area = _norm(nf)
    if area > 1e-300:
        _normalize(nf)
        w[0] = pos[0] - tri[0]
        w[1] = pos[1] - tri[1]
        w[2] = pos[2] - tri[2]
        if _dot(w, nf) < 0.0:
            nf[0] = -nf[0]
            nf[1] = -nf[1]
            nf[2] = -nf[2]
        m[0] = -nf[0]
        m[1] = -nf[1]
        m[2] = -nf[2]
        _body_support(P.a, m, pa, NULL)
        P.calls += 1
        s = (tri[0] - pa[0]) * nf[0] + (tri[1] - pa[1]) * nf[1] + (tri[2] - pa[2]) * nf[2]
        if s <= 0.0:
            # the facet plane separates
            _fill(out, s, m, pa, pa, M_FACET_FACE, &P)
            out.point_b[0] = pa[0] + s * nf[0]
            out.point_b[1] = pa[1] + s * nf[1]
            out.point_b[2] = pa[2] + s * nf[2]
            return 0
        for k in range(3):
            q[k] = pa[k] + s * nf[k]
            w[k] = q[k] - tri[k]
        d00 = _dot(e1, e1)
        d01 = _dot(e1, e2)
        d11 = _dot(e2, e2)
        d20 = _dot(w, e1)
        d21 = _dot(w, e2)
        den = d00 * d11 - d01 * d01
        bv = (d11 * d20 - d01 * d21) / den
        bw = (d00 * d21 - d01 * d20) / den
        # (a projection on a shared edge must not fall out of both facets by rounding)
        if bv >= -BARY_TOL and bw >= -BARY_TOL and bv + bw <= 1.0 + BARY_TOL:
            _fill(out, s, m, pa, q, M_FACET_FACE, &P)
            return 1
    # edge or vertex contact: exact GJK decides the sign, the depth is the exact minimum of f (_facet_min)
    _copy3(nf, ntri)
    if not (area > 1e-300):
        ntri[0] = 0.0
        ntri[1] = 0.0
        ntri[2] = 1.0
    w[0] = P.b.pos[0] - pos[0]
    w[1] = P.b.pos[1] - pos[1]
    w[2] = P.b.pos[2] - pos[2]
    _normalize(w)
    _copy3(w, c)
    status = _gjk(&P, c, 4 * tol.gjk_max_iter, 1e-12, &lower)
    if status == GJK_SEPARATED:
        f = _mink(&P, c, d, pa, pb)
        _fill(out, fmin(f, -lower), c, pa, pb, M_FACET_EDGE, &P)
        return 0
    f = _facet_min(&P, ntri, c, d, pa, pb)
    for k in range(3):
        pb[k] = pa[k] - f * c[k]
    if f > 0.0 and (status == GJK_INTERSECT or _certified(&P, pa, pb, NULL)):
        _fill(out, f, c, pa, pb, M_FACET_EDGE, &P)
        return 1
    _fill(out, fmin(f, 0.0), c, pa, pb, M_FACET_EDGE, &P)
    return 0


# --------------------------------------------------------------------------- exact bounding radius
cdef inline double _max_pair(double a, double b, double e, double* p_out) noexcept nogil:
    """max over p in [0, 1] of a^2 p^e + b^2 (1 - p)^e (a, b > 0); p_out receives the maximiser."""
    cdef double L, lp, lq
    if e >= 1.0:
        if a >= b:
            p_out[0] = 1.0
            return a * a
        p_out[0] = 0.0
        return b * b
    # interior maximiser p/(1-p) = (a/b)^(2/(1-e)), evaluated as a logistic of L
    L = (2.0 / (1.0 - e)) * (log(a) - log(b))
    if L >= 0.0:
        lp = -log1p(exp(-L))
        lq = -L + lp
    else:
        lq = -log1p(exp(L))
        lp = L + lq
    p_out[0] = exp(lp)
    return a * a * exp(e * lp) + b * b * exp(e * lq)


cdef double bounding_radius_centre(const double* shape) noexcept nogil:
    """Exact radius of the smallest sphere about the geometric centre enclosing the PSE (closed form per octant:
    the squared distance separates into a function of the longitude and one of the latitude)."""
    cdef double best = 0.0, a2, r2, p, q
    cdef int ix, iy, iz
    for ix in range(2):
        for iy in range(2):
            a2 = _max_pair(shape[ix], shape[2 + iy], shape[6], &p)
            for iz in range(2):
                r2 = _max_pair(sqrt(a2), shape[4 + iz], shape[7], &q)
                if r2 > best:
                    best = r2
    return sqrt(best)


cdef double bounding_radius_about(const double* shape, const double* about) noexcept nogil:
    """Exact maximum distance from the shape-frame point ``about`` to the surface: the maximum over unit u of
    h(u) - u . about, by the monotone ascent u <- (S(u) - about)/|S(u) - about| from the octant extreme points."""
    cdef double best = 0.0, a2, r2, p, q, val, nv, prev, sx, sy, sz
    cdef double x[3]
    cdef double u[3]
    cdef double s[3]
    cdef double cand[3 * 14]
    cdef double cval[14]
    cdef int ix, iy, iz, k, it, nc = 0, used[14], pick, rep
    for ix in range(2):
        for iy in range(2):
            a2 = _max_pair(shape[ix], shape[2 + iy], shape[6], &p)
            for iz in range(2):
                r2 = _max_pair(sqrt(a2), shape[4 + iz], shape[7], &q)
                sx = 1.0 if ix == 0 else -1.0
                sy = 1.0 if iy == 0 else -1.0
                sz = 1.0 if iz == 0 else -1.0
                # extreme point: x = rx q^(e2/2) p^(e1/2), y = ry q^(e2/2) (1-p)^(e1/2), z = rz (1-q)^(e2/2)
                cand[3 * nc] = sx * shape[ix] * q ** (0.5 * shape[7]) * p ** (0.5 * shape[6])
                cand[3 * nc + 1] = sy * shape[2 + iy] * q ** (0.5 * shape[7]) * (1.0 - p) ** (0.5 * shape[6])
                cand[3 * nc + 2] = sz * shape[4 + iz] * (1.0 - q) ** (0.5 * shape[7])
                nc += 1
    for k in range(3):
        for ix in range(2):
            cand[3 * nc] = 0.0
            cand[3 * nc + 1] = 0.0
            cand[3 * nc + 2] = 0.0
            cand[3 * nc + k] = shape[2 * k + ix] * (1.0 if ix == 0 else -1.0)
            nc += 1
    for k in range(nc):
        x[0] = cand[3 * k] - about[0]
        x[1] = cand[3 * k + 1] - about[1]
        x[2] = cand[3 * k + 2] - about[2]
        cval[k] = _norm(x)
        used[k] = 0
        if cval[k] > best:
            best = cval[k]
    for rep in range(4):
        pick = -1
        for k in range(nc):
            if not used[k] and (pick < 0 or cval[k] > cval[pick]):
                pick = k
        used[pick] = 1
        u[0] = cand[3 * pick] - about[0]
        u[1] = cand[3 * pick + 1] - about[1]
        u[2] = cand[3 * pick + 2] - about[2]
        if not _normalize(u):
            continue
        prev = -INFINITY
        for it in range(500):
            support_local(shape, u, s)
            val = (s[0] - about[0]) * u[0] + (s[1] - about[1]) * u[1] + (s[2] - about[2]) * u[2]
            x[0] = s[0] - about[0]
            x[1] = s[1] - about[1]
            x[2] = s[2] - about[2]
            nv = _norm(x)
            if nv > best:
                best = nv
            if val > best:
                best = val
            if nv - prev <= 1e-16 * nv:
                break
            prev = nv
            u[0] = x[0] / nv
            u[1] = x[1] / nv
            u[2] = x[2] / nv
    return best


# --------------------------------------------------------------------------- batch wrappers (private)
cdef inline void _tol_from(ContactTol* tol, double e_l, double e_m, double e_c, int max_iter,
                           int gjk_max_iter) noexcept nogil:
    tol.e_l = e_l
    tol.e_m = e_m
    tol.e_c = e_c
    tol.max_iter = max_iter
    tol.gjk_max_iter = gjk_max_iter


cdef inline void _store(const ContactResult* r, Py_ssize_t i, double[::1] overlap, double[:, ::1] normal,
                        double[:, ::1] point_a, double[:, ::1] point_b, int[::1] iterations, int[::1] calls,
                        int[::1] method) noexcept nogil:
    cdef int k
    overlap[i] = r.overlap
    for k in range(3):
        normal[i, k] = r.normal[k]
        point_a[i, k] = r.point_a[k]
        point_b[i, k] = r.point_b[k]
    iterations[i] = r.iterations
    calls[i] = r.support_calls
    method[i] = r.method


def tolerance_defaults():
    """Default tolerances as a dict (e_l, e_m, e_c, max_iter, gjk_max_iter)."""
    cdef ContactTol t
    default_tolerances(&t)
    return dict(e_l=t.e_l, e_m=t.e_m, e_c=t.e_c, max_iter=t.max_iter, gjk_max_iter=t.gjk_max_iter)


cdef void _pair_into(Py_ssize_t i, const double[:, ::1] shape_a, const double[:, ::1] pos_a,
                     const double[:, ::1] quat_a, const double[:, ::1] shape_b, const double[:, ::1] pos_b,
                     const double[:, ::1] quat_b, double[:, ::1] cache, const unsigned char[::1] have_cache,
                     const ContactTol* tol, double[::1] overlap, double[:, ::1] normal, double[:, ::1] point_a,
                     double[:, ::1] point_b, int[::1] iterations, int[::1] calls, int[::1] method) noexcept nogil:
    cdef ContactResult r
    contact_pse_pse(&shape_a[i, 0], &pos_a[i, 0], &quat_a[i, 0], &shape_b[i, 0], &pos_b[i, 0], &quat_b[i, 0],
                    &cache[i, 0], have_cache[i], tol, &r)
    _store(&r, i, overlap, normal, point_a, point_b, iterations, calls, method)


def pairs_batch(const double[:, ::1] shape_a, const double[:, ::1] pos_a, const double[:, ::1] quat_a,
                const double[:, ::1] shape_b, const double[:, ::1] pos_b, const double[:, ::1] quat_b,
                double[:, ::1] cache, const unsigned char[::1] have_cache,
                double e_l, double e_m, double e_c, int max_iter, int gjk_max_iter,
                double[::1] overlap, double[:, ::1] normal, double[:, ::1] point_a, double[:, ::1] point_b,
                int[::1] iterations, int[::1] calls, int[::1] method, int threads=0):
    cdef Py_ssize_t i, n = pos_a.shape[0]
    cdef ContactTol tol
    _tol_from(&tol, e_l, e_m, e_c, max_iter, gjk_max_iter)
    if threads == 1:
        with nogil:
            for i in range(n):
                _pair_into(i, shape_a, pos_a, quat_a, shape_b, pos_b, quat_b, cache, have_cache, &tol, overlap,
                           normal, point_a, point_b, iterations, calls, method)
    else:
        for i in prange(n, nogil=True, schedule="dynamic", chunksize=64):
            _pair_into(i, shape_a, pos_a, quat_a, shape_b, pos_b, quat_b, cache, have_cache, &tol, overlap,
                       normal, point_a, point_b, iterations, calls, method)


cdef void _wall_into(Py_ssize_t i, const double[:, ::1] shape, const double[:, ::1] pos, const double[:, ::1] quat,
                     const double[:, ::1] plane_point, const double[:, ::1] plane_normal, double[::1] overlap,
                     double[:, ::1] normal, double[:, ::1] point_a, double[:, ::1] point_b, int[::1] iterations,
                     int[::1] calls, int[::1] method) noexcept nogil:
    cdef ContactResult r
    contact_pse_plane(&shape[i, 0], &pos[i, 0], &quat[i, 0], &plane_point[i, 0], &plane_normal[i, 0], &r)
    _store(&r, i, overlap, normal, point_a, point_b, iterations, calls, method)


def walls_batch(const double[:, ::1] shape, const double[:, ::1] pos, const double[:, ::1] quat,
                const double[:, ::1] plane_point, const double[:, ::1] plane_normal,
                double[::1] overlap, double[:, ::1] normal, double[:, ::1] point_a, double[:, ::1] point_b,
                int[::1] iterations, int[::1] calls, int[::1] method):
    cdef Py_ssize_t i, n = pos.shape[0]
    for i in prange(n, nogil=True, schedule="static"):
        _wall_into(i, shape, pos, quat, plane_point, plane_normal, overlap, normal, point_a, point_b, iterations,
                   calls, method)


cdef void _facet_into(Py_ssize_t i, const double[:, ::1] shape, const double[:, ::1] pos, const double[:, ::1] quat,
                      const double[:, ::1] tri, const ContactTol* tol, double[::1] overlap, double[:, ::1] normal,
                      double[:, ::1] point_a, double[:, ::1] point_b, int[::1] iterations, int[::1] calls,
                      int[::1] method) noexcept nogil:
    cdef ContactResult r
    contact_pse_triangle(&shape[i, 0], &pos[i, 0], &quat[i, 0], &tri[i, 0], tol, &r)
    _store(&r, i, overlap, normal, point_a, point_b, iterations, calls, method)


def facets_batch(const double[:, ::1] shape, const double[:, ::1] pos, const double[:, ::1] quat,
                 const double[:, ::1] tri, double e_l, double e_m, double e_c, int max_iter, int gjk_max_iter,
                 double[::1] overlap, double[:, ::1] normal, double[:, ::1] point_a, double[:, ::1] point_b,
                 int[::1] iterations, int[::1] calls, int[::1] method):
    cdef Py_ssize_t i, n = pos.shape[0]
    cdef ContactTol tol
    _tol_from(&tol, e_l, e_m, e_c, max_iter, gjk_max_iter)
    for i in prange(n, nogil=True, schedule="dynamic", chunksize=16):
        _facet_into(i, shape, pos, quat, tri, &tol, overlap, normal, point_a, point_b, iterations, calls, method)


def bounding_radius_batch(const double[:, ::1] shapes, const double[:, ::1] about, int have_about,
                          double[::1] out):
    cdef Py_ssize_t i, n = shapes.shape[0]
    for i in prange(n, nogil=True, schedule="static"):
        if have_about:
            out[i] = bounding_radius_about(&shapes[i, 0], &about[i, 0])
        else:
            out[i] = bounding_radius_centre(&shapes[i, 0])
