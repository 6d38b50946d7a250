# Free-rotation drifts of one body (included by dem/_engine.pyx before dem/_integrate.pxi, which uses them, and by
# the test module dem/_engine_testing.pyx).


# ----------------------------------------------------------------------------------------------- rotation drift
cdef inline void _half_angle_sincos(double x, double* c, double* s) noexcept nogil:
    """cos x and sin x of a half angle x. Below |x| = 0.05 (every practical step: a grain turns by ~1e-6 rad per
    step in a dense shear) by their Taylor series to x^8 / x^9: the first omitted terms (x^10/10!, x^11/11!) are
    below 3e-20 there, far under an ulp of the unit terms, so the pair is as accurate as libm's and costs a few
    multiplications instead of a sincos call."""
    cdef double x2 = x * x
    if x2 < 0.0025:
        c[0] = 1.0 - x2 * (0.5 - x2 * (1.0 / 24.0 - x2 * (1.0 / 720.0 - x2 * (1.0 / 40320.0))))
        s[0] = x * (1.0 - x2 * (1.0 / 6.0 - x2 * (1.0 / 120.0 - x2 * (1.0 / 5040.0 - x2 * (1.0 / 362880.0)))))
    else:
        c[0] = cos(x)
        s[0] = sin(x)


cdef inline void _drift_axis(double* q, double* Lb, const double* I, int k, double h) noexcept nogil:
    """One stage of the splitting: rotate the body by th = Lb[k] / I[k] h about its body axis k (q <- q (c, s e_k),
    half angle th / 2), and the body-frame angular momentum by -th about the same axis. Called with a constant k,
    so after inlining the axis selection and the zero terms of the Hamilton product vanish."""
    cdef double th = Lb[k] / I[k] * h
    cdef double c, s, a, b, w0, x0, y0, z0
    cdef int k1 = 1 if k == 0 else (2 if k == 1 else 0)
    cdef int k2 = 2 if k == 0 else (0 if k == 1 else 1)
    _half_angle_sincos(0.5 * th, &c, &s)
    w0 = q[0]
    x0 = q[1]
    y0 = q[2]
    z0 = q[3]
    # q (c, s e_k): the Hamilton product with the zero components of the axis quaternion left out
    if k == 0:
        q[0] = w0 * c - x0 * s
        q[1] = w0 * s + x0 * c
        q[2] = y0 * c + z0 * s
        q[3] = -y0 * s + z0 * c
    elif k == 1:
        q[0] = w0 * c - y0 * s
        q[1] = x0 * c - z0 * s
        q[2] = w0 * s + y0 * c
        q[3] = x0 * s + z0 * c
    else:
        q[0] = w0 * c - z0 * s
        q[1] = x0 * c + y0 * s
        q[2] = -x0 * s + y0 * c
        q[3] = w0 * s + z0 * c
    # cos th, sin th from the half angle (no second sincos)
    a = c
    c = (a - s) * (a + s)
    s = 2.0 * s * a
    a = Lb[k1]
    b = Lb[k2]
    Lb[k1] = c * a + s * b
    Lb[k2] = -s * a + c * b


cdef void rot_drift(double* q, const double* Lw, const double* I, double dt) noexcept nogil:
    """Free rotation of a rigid body over dt by the symmetric principal-axis splitting (world L is invariant):
    half steps about body x and y, a full step about z, half steps about y and x, then q renormalised."""
    cdef double Lb[3]
    cdef double nrm
    cdef double h = 0.5 * dt
    q_rotate_inv(q, Lw, Lb)           # body-frame angular momentum
    _drift_axis(q, Lb, I, 0, h)
    _drift_axis(q, Lb, I, 1, h)
    _drift_axis(q, Lb, I, 2, dt)
    _drift_axis(q, Lb, I, 1, h)
    _drift_axis(q, Lb, I, 0, h)
    nrm = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    q[0] /= nrm
    q[1] /= nrm
    q[2] /= nrm
    q[3] /= nrm


cdef inline void sphere_drift(double* q, const double* Lw, double I, double dt) noexcept nogil:
    """Free rotation of an isotropic body (sphere) over dt: the exact rotation about the fixed world angular
    momentum by |L| dt / I (one sincos instead of the five of the principal-axis splitting, which is exact only to
    O(dt^3) for an isotropic body), applied on the left (world frame).

    The orientation of a sphere enters no force, so this is kept to its cheapest exact form: one division, no
    square root while the half angle is below 0.05 (the series are in th^2 = |L|^2 (dt / 2I)^2), and the
    quaternion is renormalised only when its squared norm has drifted from 1 by more than 1e-13 (a unit rotation
    changes it by a few ulp per step), which keeps |q| = 1 to 5e-14 without a square root and four divisions
    every step."""
    cdef double l2 = Lw[0] * Lw[0] + Lw[1] * Lw[1] + Lw[2] * Lw[2]
    cdef double hw, t2, ln, th, c, sn, w0, x0, y0, z0, ax, ay, az, n2, nrm
    if l2 == 0.0:
        return
    hw = 0.5 * dt / I
    t2 = l2 * hw * hw
    if t2 < 0.0025:
        # cos and sin(th)/th by their Taylor series: the first omitted terms (th^10/10!, th^10/11!) are below
        # 3e-20 at th = 0.05, far under an ulp of the unit terms; a grain spins this slowly in all practical steps
        c = 1.0 - t2 * (0.5 - t2 * (1.0 / 24.0 - t2 * (1.0 / 720.0 - t2 * (1.0 / 40320.0))))
        sn = (1.0 - t2 * (1.0 / 6.0 - t2 * (1.0 / 120.0 - t2 * (1.0 / 5040.0 - t2 * (1.0 / 362880.0))))) * hw
    else:
        ln = sqrt(l2)
        th = ln * hw
        c = cos(th)
        sn = sin(th) / ln
    ax = sn * Lw[0]
    ay = sn * Lw[1]
    az = sn * Lw[2]
    w0 = q[0]
    x0 = q[1]
    y0 = q[2]
    z0 = q[3]
    q[0] = c * w0 - ax * x0 - ay * y0 - az * z0
    q[1] = c * x0 + ax * w0 + ay * z0 - az * y0
    q[2] = c * y0 - ax * z0 + ay * w0 + az * x0
    q[3] = c * z0 + ax * y0 - ay * x0 + az * w0
    n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    if fabs(n2 - 1.0) > 1e-13:
        nrm = sqrt(n2)
        q[0] /= nrm
        q[1] /= nrm
        q[2] /= nrm
        q[3] /= nrm

