# Time integration (included by dem/_engine.pyx): kick-drift-kick for translation, the free-rigid-body splitting
# for rotation (its drifts in dem/_drift.pxi), the per-step geometry of every particle.


cdef inline void _omega(const double* q, const double* Lw, const double* I, double* w) noexcept nogil:
    cdef double Lb[3]
    q_rotate_inv(q, Lw, Lb)
    Lb[0] /= I[0]
    Lb[1] /= I[1]
    Lb[2] /= I[2]
    q_rotate(q, Lb, w)



# the steps of a scene of spheres only: two spheres per pass in packed registers, the same operations
cdef extern from "_sphere_step.h":
    ctypedef struct dem_sph_t:
        double* x
        double* v
        double* L
        double* q
        double* vh
        double* Lh
        double* w
        double* xg
        double* obc
        double* qs
        double* mv
        const double* F
        const double* T
        const double* im
        const double* Imom
        const double* rad
        const double* xref
        char* bod
        size_t bstride
    double dem_sphere_advance(const dem_sph_t* P, int i0, int i1, double h, double dt, int reuse) noexcept nogil
    void dem_sphere_correct(const dem_sph_t* P, int i0, int i1, double h) noexcept nogil


cdef inline void _sph_arrays(Sys* s, dem_sph_t* P) noexcept nogil:
    P.x = s.p.x
    P.v = s.p.v
    P.L = s.p.L
    P.q = s.p.q
    P.vh = s.p.vh
    P.Lh = s.p.Lh
    P.w = s.p.w
    P.xg = s.p.xg
    P.obc = s.p.obc
    P.qs = s.p.qs
    P.mv = s.p.mv
    P.F = s.p.F
    P.T = s.p.T
    P.im = s.p.im
    P.Imom = s.p.Imom
    P.rad = s.p.rad
    P.xref = NULL
    P.bod = <char*> &s.p.bod[0].pos[0]
    P.bstride = sizeof(Body)


cdef enum:
    SPH_CHUNK = 256     # spheres per chunk of the parallel sphere passes (even: the pairs of a chunk are its own)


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
    q_rotate(&s.p.q[4 * i], &s.p.offp[3 * i], o)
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


cdef inline void _advance_sphere(Sys* s, int i, double h, double dt, int reuse) noexcept nogil:
    """:func:`_predict_one` then :func:`_geometry_one` of sphere i in one pass (the same operations in the same
    order, ``h`` = 0.5 dt), on local copies: the extension is compiled without strict aliasing, so a field read
    through a pointer is reloaded after every store through another, and the state of a sphere is read once and
    written once here."""
    cdef double* x = &s.p.x[3 * i]
    cdef double* v = &s.p.v[3 * i]
    cdef double* L = &s.p.L[3 * i]
    cdef double* q = &s.p.q[4 * i]
    cdef double* vh = &s.p.vh[3 * i]
    cdef double* Lh = &s.p.Lh[3 * i]
    cdef double* w = &s.p.w[3 * i]
    cdef double* xg = &s.p.xg[3 * i]
    cdef double* obc = &s.p.obc[3 * i]
    cdef double* qs = &s.p.qs[4 * i]
    cdef double* bp = s.p.bod[i].pos
    cdef const double* F = &s.p.F[3 * i]
    cdef const double* T = &s.p.T[3 * i]
    cdef double im = s.p.im[i]
    cdef double I = s.p.Imom[3 * i]
    cdef double xl[3]
    cdef double vl[3]
    cdef double Ll[3]
    cdef double Fl[3]
    cdef double Tl[3]
    cdef double ql[4]
    cdef double vv, sn, rad, ii
    cdef int a
    for a in range(3):
        Fl[a] = F[a]
        Tl[a] = T[a]
        vl[a] = v[a]
        Ll[a] = L[a]
        xl[a] = x[a]
    for a in range(4):
        ql[a] = q[a]
    # _predict_first: kick, drift, motion bound
    for a in range(3):
        vl[a] += Fl[a] * im * h
        Ll[a] += Tl[a] * h
    for a in range(3):
        xl[a] += vl[a] * dt
    sphere_drift(ql, Ll, I, dt)
    if reuse:
        vv = sqrt(v_dot(vl, vl)) * dt
        sn = 0.0
        rad = s.p.rad[i]
        s.p.mv[i] += (vv + 2.0 * rad * sn) * (1.0 + 1e-9) + 1e-15 * (fabs(xl[0]) + fabs(xl[1]) + fabs(xl[2]) + rad)
    # _predict_second: half-step copies, second kick
    for a in range(3):
        vh[a] = vl[a]
        Lh[a] = Ll[a]
    for a in range(3):
        vl[a] += Fl[a] * im * h
        Ll[a] += Tl[a] * h
    # _geometry_one
    ii = 1.0 / I
    for a in range(3):
        x[a] = xl[a]
        v[a] = vl[a]
        L[a] = Ll[a]
        w[a] = Ll[a] * ii
        xg[a] = xl[a]
        obc[a] = xl[a]
        bp[a] = xl[a]
    for a in range(4):
        q[a] = ql[a]
        qs[a] = ql[a]


cdef inline void _advance_one(Sys* s, int i, double h, double dt, int reuse) noexcept nogil:
    if s.p.sph[i]:
        _advance_sphere(s, i, h, dt, reuse)
    else:
        _predict_one(s, i)
        _geometry_one(s, i)


cdef int predict_geometry(Sys* s, double* m2) noexcept nogil:
    """:func:`predict` then :func:`update_geometry`, in one pass over the particles when the cell does not deform
    (the walls' motion between them reads no particle; every particle's geometry reads its own state only).

    Returns 1 when the pass also left in ``m2`` the largest squared displacement since the last list build (the
    one-thread pass of a scene of spheres: :func:`need_rebuild` takes it instead of a pass of its own), else 0."""
    cdef int i
    cdef double h = 0.5 * s.dt
    cdef double dt = s.dt
    cdef int reuse = s.reuse
    cdef dem_sph_t P
    cdef int c, nc
    if s.cell.deform:
        predict(s)
        update_geometry(s)
        return 0
    if s.allsph:
        # dem/_sphere_step.h: dem_sphere_advance is _advance_sphere for every sphere of the range
        _sph_arrays(s, &P)
        if s.nthreads > 1:
            nc = (s.n + SPH_CHUNK - 1) // SPH_CHUNK
            for c in prange(nc, nogil=True, num_threads=s.nthreads, schedule="static"):
                dem_sphere_advance(&P, c * SPH_CHUNK, s.n if (c + 1) * SPH_CHUNK > s.n else (c + 1) * SPH_CHUNK, h,
                                   dt, reuse)
        else:
            P.xref = s.p.xref
            m2[0] = dem_sphere_advance(&P, 0, s.n, h, dt, reuse)
            walls_move(s)
            return 1
    elif s.nthreads > 1:
        for i in prange(s.n, nogil=True, num_threads=s.nthreads, schedule="static"):
            _advance_one(s, i, h, dt, reuse)
    else:
        for i in range(s.n):
            _advance_one(s, i, h, dt, reuse)
    walls_move(s)
    return 0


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
    cdef double ii
    cdef double Ll[3]
    cdef int a
    if s.p.sph[i]:
        # (the sphere branch of _omega_one on the local L)
        for a in range(3):
            v[a] = vh[a] + F[a] * im * h
            Ll[a] = Lh[a] + T[a] * h
        ii = 1.0 / s.p.Imom[3 * i]
        for a in range(3):
            L[a] = Ll[a]
            s.p.w[3 * i + a] = Ll[a] * ii
        return
    for a in range(3):
        v[a] = vh[a] + F[a] * im * h
        L[a] = Lh[a] + T[a] * h
    _omega_one(s, i)


cdef void correct(Sys* s) noexcept nogil:
    """Closing half kick from the half-step momenta with the new forces, and the new angular velocities."""
    cdef int i, c, nc
    cdef dem_sph_t P
    if s.allsph:
        # dem/_sphere_step.h: dem_sphere_correct is _correct_one for every sphere of the range
        _sph_arrays(s, &P)
        if s.nthreads > 1:
            nc = (s.n + SPH_CHUNK - 1) // SPH_CHUNK
            for c in prange(nc, nogil=True, num_threads=s.nthreads, schedule="static"):
                dem_sphere_correct(&P, c * SPH_CHUNK, s.n if (c + 1) * SPH_CHUNK > s.n else (c + 1) * SPH_CHUNK,
                                   0.5 * s.dt)
        else:
            dem_sphere_correct(&P, 0, s.n, 0.5 * s.dt)
        return
    if s.nthreads > 1:
        for i in prange(s.n, nogil=True, num_threads=s.nthreads, schedule="static"):
            _correct_one(s, i)
    else:
        for i in range(s.n):
            _correct_one(s, i)
