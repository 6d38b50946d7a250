# Free-rotation drifts of one body (included by dem/_engine.pyx before dem/_integrate.pxi, which uses them, and by
# the test module dem/_engine_testing.pyx).


# ----------------------------------------------------------------------------------------------- rotation drift
cdef void rot_drift(double* q, const double* Lw, const double* I, double dt) noexcept nogil:
    """Free rotation of a rigid body over dt by the symmetric principal-axis splitting (world L is invariant)."""
    cdef double Lb[3]
    cdef double qa[4]
    cdef double qn[4]
    cdef double h, th, c, s, a, b, nrm
    cdef int stage, k, k1, k2
    quat_rotate_inv(q, Lw, Lb)
    for stage in range(5):
        if stage == 0 or stage == 4:
            k = 0
            h = 0.5 * dt
        elif stage == 1 or stage == 3:
            k = 1
            h = 0.5 * dt
        else:
            k = 2
            h = dt
        th = Lb[k] / I[k] * h
        c = cos(0.5 * th)
        s = sin(0.5 * th)
        qa[0] = c
        qa[1] = 0.0
        qa[2] = 0.0
        qa[3] = 0.0
        qa[k + 1] = s
        q_mul(q, qa, qn)
        q[0] = qn[0]
        q[1] = qn[1]
        q[2] = qn[2]
        q[3] = qn[3]
        # body-frame angular momentum rotates by -th about axis k (cos th, sin th from the half angle: one sincos)
        k1 = (k + 1) % 3
        k2 = (k + 2) % 3
        a = c
        c = (a - s) * (a + s)
        s = 2.0 * s * a
        a = Lb[k1]
        b = Lb[k2]
        Lb[k1] = c * a + s * b
        Lb[k2] = -s * a + c * b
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

