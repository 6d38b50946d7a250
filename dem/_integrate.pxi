# Time integration (included by dem/_engine.pyx): kick-drift-kick for translation, the free-rigid-body splitting
# for rotation, the per-step geometry of every particle.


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


cdef inline void _omega(const double* q, const double* Lw, const double* I, double* w) noexcept nogil:
    cdef double Lb[3]
    quat_rotate_inv(q, Lw, Lb)
    Lb[0] /= I[0]
    Lb[1] /= I[1]
    Lb[2] /= I[2]
    quat_rotate(q, Lb, w)



# ----------------------------------------------------------------------------------------------- step pieces
cdef inline void _omega_one(Sys* s, int i) noexcept nogil:
    cdef double ii
    if s.p.sph[i]:
        # isotropic inertia: w = L / I without the two quaternion rotations
        ii = 1.0 / s.p.Imom[3 * i]
        s.p.w[3 * i] = s.p.L[3 * i] * ii
        s.p.w[3 * i + 1] = s.p.L[3 * i + 1] * ii
        s.p.w[3 * i + 2] = s.p.L[3 * i + 2] * ii
    else:
        _omega(&s.p.q[4 * i], &s.p.L[3 * i], &s.p.Imom[3 * i], &s.p.w[3 * i])


cdef inline void _geometry_one(Sys* s, int i) noexcept nogil:
    """Once per step and particle: angular velocity, shape-frame quaternion and rotation matrix, geometric centre
    and the world centre of the oriented bounding box (nothing is recomputed per pair)."""
    cdef int a
    cdef double o[3]
    cdef double* R = &s.p.rot[9 * i]
    cdef const double* sh
    cdef double ii
    if s.p.sph[i]:
        ii = 1.0 / s.p.Imom[3 * i]
        s.p.w[3 * i] = s.p.L[3 * i] * ii
        s.p.w[3 * i + 1] = s.p.L[3 * i + 1] * ii
        s.p.w[3 * i + 2] = s.p.L[3 * i + 2] * ii
        # spheres: the orientation is irrelevant to every geometric test (cube box, isotropic support), so the
        # frame stays the identity set at engine creation and the body (prepared there) only moves
        for a in range(3):
            s.p.xg[3 * i + a] = s.p.x[3 * i + a]
            s.p.obc[3 * i + a] = s.p.x[3 * i + a]
            s.p.bod[i].pos[a] = s.p.x[3 * i + a]
        s.p.qs[4 * i] = s.p.q[4 * i]
        s.p.qs[4 * i + 1] = s.p.q[4 * i + 1]
        s.p.qs[4 * i + 2] = s.p.q[4 * i + 2]
        s.p.qs[4 * i + 3] = s.p.q[4 * i + 3]
        return
    _omega(&s.p.q[4 * i], &s.p.L[3 * i], &s.p.Imom[3 * i], &s.p.w[3 * i])
    quat_rotate(&s.p.q[4 * i], &s.p.offp[3 * i], o)
    for a in range(3):
        s.p.xg[3 * i + a] = s.p.x[3 * i + a] + o[a]
    q_mul(&s.p.q[4 * i], &s.p.qrt[4 * i], &s.p.qs[4 * i])
    quat_matrix(&s.p.qs[4 * i], R)
    # box centre in the shape frame: midpoints of [-r-, r+] per axis
    sh = &s.p.shape[8 * i]
    o[0] = 0.5 * (sh[0] - sh[1])
    o[1] = 0.5 * (sh[2] - sh[3])
    o[2] = 0.5 * (sh[4] - sh[5])
    for a in range(3):
        s.p.obc[3 * i + a] = s.p.xg[3 * i + a] + R[3 * a] * o[0] + R[3 * a + 1] * o[1] + R[3 * a + 2] * o[2]
    # the body's shape constants were prepared once at engine creation: only the pose changes
    pose_body(&s.p.bod[i], &s.p.xg[3 * i], R)


cdef void update_geometry(Sys* s) noexcept nogil:
    cdef int i
    if s.nthreads > 1:
        for i in prange(s.n, nogil=True, num_threads=s.nthreads, schedule="static"):
            _geometry_one(s, i)
    else:
        for i in range(s.n):
            _geometry_one(s, i)


cdef inline double _rot_vec_norm(const double* a, const double* b) noexcept nogil:
    """|vector part of conj(a) b| = |sin(theta / 2)| of the rotation taking unit quaternion a to b."""
    cdef double x = a[0] * b[1] - a[1] * b[0] - a[2] * b[3] + a[3] * b[2]
    cdef double y = a[0] * b[2] + a[1] * b[3] - a[2] * b[0] - a[3] * b[1]
    cdef double z = a[0] * b[3] - a[1] * b[2] + a[2] * b[1] - a[3] * b[0]
    return sqrt(x * x + y * y + z * z)


cdef inline void _predict_first(Sys* s, int i) noexcept nogil:
    """Kick (half step with the last forces) and drift (position, exact free rotation, motion bound)."""
    # (local pointers: the extension is compiled without strict aliasing, so fields read through ``s`` would be
    # reloaded after every store)
    cdef double* x = &s.p.x[3 * i]
    cdef double* v = &s.p.v[3 * i]
    cdef double* L = &s.p.L[3 * i]
    cdef double* q = &s.p.q[4 * i]
    cdef const double* F = &s.p.F[3 * i]
    cdef const double* T = &s.p.T[3 * i]
    cdef double im = s.p.im[i]
    cdef double h = 0.5 * s.dt
    cdef double dt = s.dt
    cdef double q0[4]
    cdef double sn, vv, rad
    cdef int a, sph = s.p.sph[i]
    for a in range(3):
        v[a] += F[a] * im * h
        L[a] += T[a] * h
    for a in range(3):
        x[a] += v[a] * dt
    if sph:
        sphere_drift(q, L, s.p.Imom[3 * i], dt)
    else:
        q0[0] = q[0]
        q0[1] = q[1]
        q0[2] = q[2]
        q0[3] = q[3]
        rot_drift(q, L, &s.p.Imom[3 * i], dt)
    if s.reuse:
        # motion bound of every point of the body: |v| dt for the mass centre, plus the chord 2 R sin(theta/2)
        # of the rotation (theta/2 from the vector part of conj(q0) q, R the bounding radius about the mass
        # centre; spheres: rotation moves no point of the set), plus rounding of the positions
        vv = sqrt(v_dot(v, v)) * dt
        sn = 0.0
        if not sph:
            sn = _rot_vec_norm(q0, q)
        rad = s.p.rad[i]
        s.p.mv[i] += (vv + 2.0 * rad * sn) * (1.0 + 1e-9) + 1e-15 * (fabs(x[0]) + fabs(x[1]) + fabs(x[2]) + rad)


cdef inline void _predict_second(Sys* s, int i) noexcept nogil:
    """Keep the half-step momenta and kick again with the same forces: the velocities predicted at the next force
    time (v_half + F_old dt / 2m), used by the velocity-dependent forces; the closing kick restarts from the
    half-step copies."""
    cdef double* v = &s.p.v[3 * i]
    cdef double* L = &s.p.L[3 * i]
    cdef double* vh = &s.p.vh[3 * i]
    cdef double* Lh = &s.p.Lh[3 * i]
    cdef const double* F = &s.p.F[3 * i]
    cdef const double* T = &s.p.T[3 * i]
    cdef double im = s.p.im[i]
    cdef double h = 0.5 * s.dt
    cdef int a
    for a in range(3):
        vh[a] = v[a]
        Lh[a] = L[a]
    for a in range(3):
        v[a] += F[a] * im * h
        L[a] += T[a] * h


cdef inline void _predict_one(Sys* s, int i) noexcept nogil:
    _predict_first(s, i)
    _predict_second(s, i)


cdef void predict(Sys* s) noexcept nogil:
    """First half of a step for every particle (one pass, parallel), the walls move; with a deforming periodic
    cell the homogeneous deformation (dem/_cell.pxi) comes between the drift and the half-step copies."""
    cdef int i
    if s.cell.deform:
        if s.nthreads > 1:
            for i in prange(s.n, nogil=True, num_threads=s.nthreads, schedule="static"):
                _predict_first(s, i)
        else:
            for i in range(s.n):
                _predict_first(s, i)
        walls_move(s)
        cell_advance(s)     # h <- (I + dt L) h, v += dt L v
        if s.nthreads > 1:
            for i in prange(s.n, nogil=True, num_threads=s.nthreads, schedule="static"):
                _predict_second(s, i)
        else:
            for i in range(s.n):
                _predict_second(s, i)
        return
    if s.nthreads > 1:
        for i in prange(s.n, nogil=True, num_threads=s.nthreads, schedule="static"):
            _predict_one(s, i)
    else:
        for i in range(s.n):
            _predict_one(s, i)
    walls_move(s)


cdef inline void _correct_one(Sys* s, int i) noexcept nogil:
    cdef double* v = &s.p.v[3 * i]
    cdef double* L = &s.p.L[3 * i]
    cdef const double* vh = &s.p.vh[3 * i]
    cdef const double* Lh = &s.p.Lh[3 * i]
    cdef const double* F = &s.p.F[3 * i]
    cdef const double* T = &s.p.T[3 * i]
    cdef double im = s.p.im[i]
    cdef double h = 0.5 * s.dt
    cdef int a
    for a in range(3):
        v[a] = vh[a] + F[a] * im * h
        L[a] = Lh[a] + T[a] * h
    _omega_one(s, i)


cdef void correct(Sys* s) noexcept nogil:
    """Closing half kick from the half-step momenta with the new forces, and the new angular velocities."""
    cdef int i
    if s.nthreads > 1:
        for i in prange(s.n, nogil=True, num_threads=s.nthreads, schedule="static"):
            _correct_one(s, i)
    else:
        for i in range(s.n):
            _correct_one(s, i)
