# Geometry kernels of the pair stage that need no State (included by dem/_engine.pyx before dem/_pair.pxi, and by
# the test module dem/_engine_testing.pyx): the equivalent curvature radius of a PSE, the separating-axis gap of
# two oriented boxes and the support-function bounds.


# ----------------------------------------------------------------------------------------------- curvature radius
cdef double gauss_radius(const double* shape, const double* qs, const double* n_world, double rb) noexcept nogil:
    """sqrt(r1 r2) of the principal curvature radii of a PSE where its outward normal is n_world.

    The differential of the support map p(n) is the inverse Weingarten map, whose determinant is r1 r2; it is
    taken by central differences of the support function in two tangent directions.  Clamped to
    [1e-3, 10] x the bounding radius ``rb`` (edges and flat faces).
    """
    cdef double n[3]
    cdef double t1[3]
    cdef double t2[3]
    cdef double d[3]
    cdef double pp[3]
    cdef double pm[3]
    cdef double dp1[3]
    cdef double dp2[3]
    cdef double h = 1e-4
    cdef double nrm, m11, m12, m21, m22, det, r
    cdef int k
    quat_rotate_inv(qs, n_world, n)
    if fabs(n[0]) < 0.8:
        t1[0] = 0.0
        t1[1] = n[2]
        t1[2] = -n[1]
    else:
        t1[0] = -n[2]
        t1[1] = 0.0
        t1[2] = n[0]
    nrm = sqrt(v_dot(t1, t1))
    for k in range(3):
        t1[k] /= nrm
    v_cross(n, t1, t2)
    for k in range(3):
        d[k] = n[k] + h * t1[k]
    support_local(shape, d, pp)
    for k in range(3):
        d[k] = n[k] - h * t1[k]
    support_local(shape, d, pm)
    for k in range(3):
        dp1[k] = (pp[k] - pm[k]) / (2.0 * h)
    for k in range(3):
        d[k] = n[k] + h * t2[k]
    support_local(shape, d, pp)
    for k in range(3):
        d[k] = n[k] - h * t2[k]
    support_local(shape, d, pm)
    for k in range(3):
        dp2[k] = (pp[k] - pm[k]) / (2.0 * h)
    m11 = v_dot(t1, dp1)
    m12 = v_dot(t1, dp2)
    m21 = v_dot(t2, dp1)
    m22 = v_dot(t2, dp2)
    det = fabs(m11 * m22 - m12 * m21)
    r = sqrt(det)
    if r < 1e-3 * rb:
        r = 1e-3 * rb
    if r > 10.0 * rb:
        r = 10.0 * rb
    return r


cdef double obb_gap(const double* ca, const double* Ra, const double* ha,
                    const double* cb, const double* Rb, const double* hb) noexcept nogil:
    """Separating-axis test of two oriented boxes on the 15 candidate axes: > 0 when they are disjoint, and then a
    lower bound of their distance (the excess |t.L| - r_A - r_B on the first separating axis L found, |L| <= 1);
    -1 when no axis separates them.

    Boxes: world centre ``c``, rotation ``R`` (row-major, columns = box axes), half extents ``h``. Exact for boxes;
    the half extents are given slightly inflated by the caller so that touching boxes are never rejected.
    """
    cdef double C[3][3]
    cdef double A[3][3]
    cdef double t[3]
    cdef double d[3]
    cdef double ra, rb, e
    cdef int i, j, k
    for k in range(3):
        d[k] = cb[k] - ca[k]
    for i in range(3):
        t[i] = d[0] * Ra[i] + d[1] * Ra[3 + i] + d[2] * Ra[6 + i]
        for j in range(3):
            C[i][j] = Ra[i] * Rb[j] + Ra[3 + i] * Rb[3 + j] + Ra[6 + i] * Rb[6 + j]
            A[i][j] = fabs(C[i][j]) + 1e-12
    # axes of A
    for i in range(3):
        rb = hb[0] * A[i][0] + hb[1] * A[i][1] + hb[2] * A[i][2]
        e = fabs(t[i])
        if e > ha[i] + rb:
            return e - ha[i] - rb
    # axes of B
    for j in range(3):
        ra = ha[0] * A[0][j] + ha[1] * A[1][j] + ha[2] * A[2][j]
        e = fabs(t[0] * C[0][j] + t[1] * C[1][j] + t[2] * C[2][j])
        if e > ra + hb[j]:
            return e - ra - hb[j]
    # cross products a_i x b_j
    ra = ha[1] * A[2][0] + ha[2] * A[1][0]
    rb = hb[1] * A[0][2] + hb[2] * A[0][1]
    e = fabs(t[2] * C[1][0] - t[1] * C[2][0])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[1] * A[2][1] + ha[2] * A[1][1]
    rb = hb[0] * A[0][2] + hb[2] * A[0][0]
    e = fabs(t[2] * C[1][1] - t[1] * C[2][1])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[1] * A[2][2] + ha[2] * A[1][2]
    rb = hb[0] * A[0][1] + hb[1] * A[0][0]
    e = fabs(t[2] * C[1][2] - t[1] * C[2][2])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[2][0] + ha[2] * A[0][0]
    rb = hb[1] * A[1][2] + hb[2] * A[1][1]
    e = fabs(t[0] * C[2][0] - t[2] * C[0][0])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[2][1] + ha[2] * A[0][1]
    rb = hb[0] * A[1][2] + hb[2] * A[1][0]
    e = fabs(t[0] * C[2][1] - t[2] * C[0][1])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[2][2] + ha[2] * A[0][2]
    rb = hb[0] * A[1][1] + hb[1] * A[1][0]
    e = fabs(t[0] * C[2][2] - t[2] * C[0][2])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[1][0] + ha[1] * A[0][0]
    rb = hb[1] * A[2][2] + hb[2] * A[2][1]
    e = fabs(t[1] * C[0][0] - t[0] * C[1][0])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[1][1] + ha[1] * A[0][1]
    rb = hb[0] * A[2][2] + hb[2] * A[2][0]
    e = fabs(t[1] * C[0][1] - t[0] * C[1][1])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[1][2] + ha[1] * A[0][2]
    rb = hb[0] * A[2][1] + hb[1] * A[2][0]
    e = fabs(t[1] * C[0][2] - t[0] * C[1][2])
    if e > ra + rb:
        return e - ra - rb
    return -1.0


cdef inline double support_h(const double* shape, const double* xg, const double* R, const double* u) noexcept nogil:
    """Support function h(u) = max_{p in body} p.u of a PSE (u world, any length): one support call."""
    cdef double ul[3]
    cdef double p[3]
    ul[0] = R[0] * u[0] + R[3] * u[1] + R[6] * u[2]
    ul[1] = R[1] * u[0] + R[4] * u[1] + R[7] * u[2]
    ul[2] = R[2] * u[0] + R[5] * u[1] + R[8] * u[2]
    support_local(shape, ul, p)
    return p[0] * ul[0] + p[1] * ul[1] + p[2] * ul[2] + v_dot(xg, u)


cdef inline double support_bound(const double* sh, double sell, const double* xg, const double* R,
                                 const double* u) noexcept nogil:
    """Upper bound of h(u) without transcendental functions: the smaller of the support functions of the
    shape-frame box (octant radii) and of the octant ellipsoid scaled by ``sell`` (which contains the PSE)."""
    cdef double a, b, c, hb, he
    cdef double u0 = R[0] * u[0] + R[3] * u[1] + R[6] * u[2]
    cdef double u1 = R[1] * u[0] + R[4] * u[1] + R[7] * u[2]
    cdef double u2 = R[2] * u[0] + R[5] * u[1] + R[8] * u[2]
    a = (sh[0] * u0) if u0 >= 0.0 else (-sh[1] * u0)
    b = (sh[2] * u1) if u1 >= 0.0 else (-sh[3] * u1)
    c = (sh[4] * u2) if u2 >= 0.0 else (-sh[5] * u2)
    hb = a + b + c
    he = sell * sqrt(a * a + b * b + c * c)
    return (hb if hb < he else he) + v_dot(xg, u)
