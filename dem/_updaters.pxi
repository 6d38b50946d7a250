# Compiled updaters of dem/_engine.pyx (included there; Python classes and validation in dem/updaters.py).
#
# Each row of the Updaters table (dem/_state.pxi) is one operation with a compiled trigger (period, phase, start,
# stop, in steps). ``updaters_run`` is called by ``step`` at ONE point: at the start of the step, after the forces
# of the current state are valid and before the first kick. An updater firing at step t (t steps done) therefore
# sees the positions, velocities and wall forces left by step t - 1 (a servo reads the wall force of the last
# evaluation) and what it writes acts in step t -> t + 1 (a driven wall's new velocity moves it in this step's
# drift; grown grains get their forces recomputed before the kick). No Python runs inside the step loop.
#
# Kinds:
#   UPD_SERVO   one plane in mode "driven": velocity along its inward normal n
#               v = clip(gain (target - stress), -vmax, vmax) n, stress = -F.n / area (compression > 0);
#               area fixed (dpar[3]) or the current face area of its box (ipar[1:5]: the walls bounding the two
#               other axes, lo / hi per axis)
#   UPD_STRAIN  two opposite planes (ipar[0] lo, ipar[1] hi) in mode "driven", moved apart symmetrically so that
#               L(t + p dt) = L(t) exp(rate p dt) over the p = period steps to the next firing (d ln L / dt = rate)
#   UPD_GROWTH  every grain scaled by ``factor`` about its mass centre (dpar[1] > 0: until the cumulative scale
#               reaches it, the last firing clipped); fixed density: m ~ s^3, moments ~ s^5, angular velocity kept
#   UPD_VRESET  linear and angular velocities (momenta) set to zero
#   UPD_CELL    the periodic cell's velocity gradient: diagonal from true strain rates r (dpar[0:3]:
#               L_aa = expm1(r_a dt) / dt, so the cell edge grows by exactly exp(r_a dt) per step), shear
#               entries L_xy, L_xz, L_yz from dpar[3:6]; the particle velocities get the jump (L_new - L_old)(x - o)
#               of the mean field (YADE's PeriTriaxController / homoDeform), set back to L = 0 at the stop step
#   UPD_CELLSERVO the periodic cell's velocity gradient from stress and strain-rate goals per component
#               (c = xx, yy, zz, xy, xz, yz): ipar[c] = 0 stress goal dpar[c] (Pa, compression > 0), 1 rate goal
#               dpar[c] (diagonal: true strain rate, compression > 0; shear: the entry L_ab, 1/s); dpar[6] gain
#               (1/(Pa s)), dpar[7] max strain rate (1/s), dpar[8] tolerance of the done flag. Stress = Love-Weber
#               contact_stress_sum / det(h) (dem/_measure.pxi). Stress components: true strain rate
#               e_c = clip(gain (sigma_c - goal_c), +-max) (expands where the stress is above its goal),
#               L_aa = expm1(e dt) / dt, L_ab = e. State: st[0] done (1: every stress component within
#               tol |goal| -- tol max|goal| for a zero goal -- at the last firing), st[1] cell volume, st[3]
#               released, st[4:10] the stress it read (xx, yy, zz, xy, xz, yz). Set back to L = 0 at the stop step.
# Servo and strain rows stop their walls (velocity 0) once when the trigger's stop step is reached.

from libc.math cimport expm1

cdef enum:
    UPD_SERVO = 1
    UPD_STRAIN = 2
    UPD_GROWTH = 3
    UPD_VRESET = 4
    UPD_CELL = 5
    UPD_CELLSERVO = 6
    UPD_IPAR = 8        # ints of parameters per row
    UPD_DPAR = 12       # doubles of parameters per row
    UPD_STATE = 12      # doubles of state per row


cdef inline int trigger_fires(const long* tr, long t) noexcept nogil:
    """1 when the trigger (period, phase, start, stop) fires at step ``t``: start <= t, (stop < 0 or t < stop) and
    t = phase (mod period)."""
    cdef long per = tr[0]
    cdef long r
    if per < 1 or t < tr[2] or (tr[3] >= 0 and t >= tr[3]):
        return 0
    r = (t - tr[1]) % per
    if r < 0:
        r += per
    return r == 0


cdef inline double plane_gap(const Sys* s, int lo, int hi) noexcept nogil:
    """Distance from plane ``lo`` to plane ``hi`` along the inward normal of ``lo``."""
    cdef const double* a = &s.wl.geo[WALL_GEO * lo]
    cdef const double* b = &s.wl.geo[WALL_GEO * hi]
    return (b[0] - a[0]) * a[3] + (b[1] - a[1]) * a[4] + (b[2] - a[2]) * a[5]


cdef inline double servo_area(const Sys* s, const int* ip, const double* dp) noexcept nogil:
    if ip[1] < 0:
        return dp[3]
    return plane_gap(s, ip[1], ip[2]) * plane_gap(s, ip[3], ip[4])


cdef inline double plane_stress(const Sys* s, int w, double area) noexcept nogil:
    """Normal stress carried by plane ``w`` (compression > 0): -F.n / area."""
    cdef const double* n = &s.wl.geo[WALL_GEO * w + 3]
    cdef const double* f = &s.wl.F[3 * w]
    return -(f[0] * n[0] + f[1] * n[1] + f[2] * n[2]) / area


cdef void _servo(Sys* s, const int* ip, const double* dp) noexcept nogil:
    cdef int w = ip[0]
    cdef const double* n = &s.wl.geo[WALL_GEO * w + 3]
    cdef double vn = dp[1] * (dp[0] - plane_stress(s, w, servo_area(s, ip, dp)))
    cdef int a
    if vn > dp[2]:
        vn = dp[2]
    elif vn < -dp[2]:
        vn = -dp[2]
    for a in range(3):
        s.wl.vel[3 * w + a] = vn * n[a]


cdef void _strain(Sys* s, const int* ip, const double* dp, long period) noexcept nogil:
    cdef double h = period * s.dt
    # total opening speed of the pair over the next ``period`` steps, shared by the two walls
    cdef double u = 0.5 * plane_gap(s, ip[0], ip[1]) * expm1(dp[0] * h) / h
    cdef const double* nlo = &s.wl.geo[WALL_GEO * ip[0] + 3]
    cdef const double* nhi = &s.wl.geo[WALL_GEO * ip[1] + 3]
    cdef int a
    for a in range(3):
        s.wl.vel[3 * ip[0] + a] = -u * nlo[a]
        s.wl.vel[3 * ip[1] + a] = -u * nhi[a]


cdef void grow_grains(Sys* s, double f) noexcept nogil:
    """Scale every grain by ``f`` about its mass centre at fixed density (shape radii, bounding radius, offset of
    the geometric centre, box bounds; m ~ f^3, principal moments ~ f^5, angular momentum ~ f^5 so the angular
    velocity is kept) and re-prepare the contact bodies. The derived bounds use the formulas of Engine.__init__, so
    an engine built from the grown state (a checkpoint restart) has bit-identical bounds."""
    cdef double f3 = f * f * f
    cdef double f5 = f3 * f * f
    cdef double qid[4]
    cdef double* sh
    cdef double c0, c1, c2, corner, mx, no
    cdef int i, a
    qid[0] = 1.0
    qid[1] = 0.0
    qid[2] = 0.0
    qid[3] = 0.0
    for i in range(s.n):
        sh = &s.p.shape[8 * i]
        for a in range(6):
            sh[a] *= f
        s.p.rad[i] *= f
        s.p.m[i] *= f3
        s.p.im[i] = 1.0 / s.p.m[i]
        for a in range(3):
            s.p.offp[3 * i + a] *= f
            s.p.Imom[3 * i + a] *= f5
            s.p.L[3 * i + a] *= f5
            s.p.obh[3 * i + a] = 0.5 * (sh[2 * a] + sh[2 * a + 1]) * (1.0 + 1e-9)
        c0 = sh[0] if sh[0] > sh[1] else sh[1]
        c1 = sh[2] if sh[2] > sh[3] else sh[3]
        c2 = sh[4] if sh[4] > sh[5] else sh[5]
        corner = sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        mx = sh[0]
        for a in range(1, 6):
            if sh[a] > mx:
                mx = sh[a]
        if s.p.sell[i] * mx > corner:
            corner = s.p.sell[i] * mx
        corner = corner * (1.0 + 1e-9)
        no = sqrt(s.p.offp[3 * i] * s.p.offp[3 * i] + s.p.offp[3 * i + 1] * s.p.offp[3 * i + 1]
                  + s.p.offp[3 * i + 2] * s.p.offp[3 * i + 2])
        c0 = (no + corner) / s.p.rad[i]
        s.p.kap[i] = (c0 if c0 > 1.0 else 1.0) * (1.0 + 1e-9)
        init_body(&s.p.bod[i], sh, &s.p.x[3 * i], qid)
    # every proof and the candidate list are stale: rebuild, and recompute the forces before the kick
    s.dirty = 1
    s.forces_valid = 0


cdef int _growth(Sys* s, const double* dp, double* st) noexcept nogil:
    """One firing of a growth row; 0 when its cumulative target is already reached (nothing done)."""
    cdef double f = dp[0]
    cdef double total = dp[1]
    cdef double cum = st[0]
    if total > 0.0:
        if (f > 1.0 and cum >= total) or (f < 1.0 and cum <= total):
            return 0
        if (f > 1.0 and cum * f > total) or (f < 1.0 and cum * f < total):
            f = total / cum
            st[0] = total
        else:
            st[0] = cum * f
    else:
        st[0] = cum * f
    grow_grains(s, f)
    return 1


cdef void reset_velocities(Sys* s) noexcept nogil:
    cdef int i
    for i in range(3 * s.n):
        s.p.v[i] = 0.0
        s.p.L[i] = 0.0
        s.p.w[i] = 0.0


cdef void set_cell_gradient(Sys* s, const double* Lnew) noexcept nogil:
    """Velocity gradient of the periodic cell := Lnew (9, row-major), velocities jump by (Lnew - L)(x - o)."""
    cdef double dL[9]
    cdef double d[3]
    cdef int i, a, b, nz = 0
    for a in range(9):
        dL[a] = Lnew[a] - s.cell.L[a]
        s.cell.L[a] = Lnew[a]
        if Lnew[a] != 0.0:
            nz = 1
    for i in range(s.n):
        for a in range(3):
            d[a] = s.p.x[3 * i + a] - s.cell.o[a]
        for a in range(3):
            s.p.v[3 * i + a] += dL[3 * a] * d[0] + dL[3 * a + 1] * d[1] + dL[3 * a + 2] * d[2]
    s.cell.deform = nz
    # the proofs reused across steps assume particle motion alone; a deforming cell moves the images
    if nz:
        s.reuse = 0
    s.forces_valid = 0


cdef void _cell_strain(Sys* s, const double* dp) noexcept nogil:
    cdef double L[9]
    cdef int a
    for a in range(9):
        L[a] = 0.0
    for a in range(3):
        L[4 * a] = expm1(dp[a] * s.dt) / s.dt
    L[1] = dp[3]
    L[2] = dp[4]
    L[5] = dp[5]
    set_cell_gradient(s, L)


cdef inline double _m3_det(const double* h) noexcept nogil:
    return (h[0] * (h[4] * h[8] - h[5] * h[7]) - h[1] * (h[3] * h[8] - h[5] * h[6])
            + h[2] * (h[3] * h[7] - h[4] * h[6]))


cdef void _cell_servo(Sys* s, const int* ip, const double* dp, double* st) noexcept nogil:
    """One firing of a cell servo row: read the Love-Weber stress, set the velocity gradient."""
    cdef double sums[9]
    cdef double sig[6]
    cdef double L[9]
    cdef double vol = _m3_det(s.cell.h)
    cdef double gain = dp[6], emax = dp[7], tol = dp[8], e, ref = 0.0
    cdef int c, a, done = 1
    # the entry of L and the symmetric stress component of each controlled component c
    cdef int row[6]
    cdef int col[6]
    row[0] = 0; col[0] = 0
    row[1] = 1; col[1] = 1
    row[2] = 2; col[2] = 2
    row[3] = 0; col[3] = 1
    row[4] = 0; col[4] = 2
    row[5] = 1; col[5] = 2
    contact_stress_sum(s, sums)
    for c in range(6):
        sig[c] = 0.5 * (sums[3 * row[c] + col[c]] + sums[3 * col[c] + row[c]]) / vol
        st[4 + c] = sig[c]
        if ip[c] == 0 and fabs(dp[c]) > ref:
            ref = fabs(dp[c])
    for a in range(9):
        L[a] = 0.0
    for c in range(6):
        if ip[c] == 0:
            e = gain * (sig[c] - dp[c])
            if e > emax:
                e = emax
            elif e < -emax:
                e = -emax
            if fabs(sig[c] - dp[c]) > tol * (fabs(dp[c]) if dp[c] != 0.0 else ref):
                done = 0
        elif c < 3:
            e = -dp[c]
        else:
            e = dp[c]
        if c < 3:
            L[4 * c] = expm1(e * s.dt) / s.dt
        else:
            L[3 * row[c] + col[c]] = e
    st[0] = done
    st[1] = vol
    set_cell_gradient(s, L)


cdef void _release(Sys* s, int kind, const int* ip) noexcept nogil:
    """Stop the walls of a servo or strain row (its trigger window has ended)."""
    cdef int a
    cdef double Lz[9]
    if kind == UPD_CELL or kind == UPD_CELLSERVO:
        for a in range(9):
            Lz[a] = 0.0
        set_cell_gradient(s, Lz)
        return
    for a in range(3):
        s.wl.vel[3 * ip[0] + a] = 0.0
        if kind == UPD_STRAIN:
            s.wl.vel[3 * ip[1] + a] = 0.0


cdef void updaters_run(Sys* s) noexcept nogil:
    """Fire the updaters whose trigger matches the current step, in table order."""
    cdef int u, kind
    cdef long t = s.step
    cdef const long* tr
    cdef const int* ip
    cdef const double* dp
    cdef double* st
    for u in range(s.up.n):
        kind = s.up.kind[u]
        tr = &s.up.trig[4 * u]
        ip = &s.up.ipar[UPD_IPAR * u]
        dp = &s.up.dpar[UPD_DPAR * u]
        st = &s.up.state[UPD_STATE * u]
        if (kind == UPD_SERVO or kind == UPD_STRAIN or kind == UPD_CELL or kind == UPD_CELLSERVO) and tr[3] >= 0 \
                and t >= tr[3]:
            if st[3] == 0.0:
                _release(s, kind, ip)
                st[3] = 1.0
            continue
        if not trigger_fires(tr, t):
            continue
        if kind == UPD_SERVO:
            _servo(s, ip, dp)
        elif kind == UPD_STRAIN:
            _strain(s, ip, dp, tr[0])
        elif kind == UPD_GROWTH:
            if not _growth(s, dp, st):
                continue
        elif kind == UPD_VRESET:
            reset_velocities(s)
        elif kind == UPD_CELL:
            _cell_strain(s, dp)
        elif kind == UPD_CELLSERVO:
            _cell_servo(s, ip, dp, st)
        s.up.fired[u] += 1
