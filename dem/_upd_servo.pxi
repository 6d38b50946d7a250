# Compiled updater "servo" (dem/updaters/wall_servo.py; registry dem/updaters/registry.py): one plane in mode
# "driven", velocity along its inward normal n: v = clip(gain (e + I / T), -vmax, vmax) n with e = target - stress,
# stress = -F.n / area (compression > 0); area fixed (dpar[3]) or the current face area of its box (ipar[1:5]: the
# walls bounding the two other axes, lo / hi per axis). dpar: target, gain, vmax, area, 1 / T (0: proportional
# only), band. State st[0] = I, the integral of e over time (Pa s), accumulated only while |e| <= band |target|
# and the output is not at the cap (conditional integration: no wind-up on the approach to the target).

cdef inline double servo_area(const Sys* s, const int* ip, const double* dp) noexcept nogil:
    if ip[1] < 0:
        return dp[3]
    return plane_gap(s, ip[1], ip[2]) * plane_gap(s, ip[3], ip[4])


cdef inline double plane_stress(const Sys* s, int w, double area) noexcept nogil:
    """Normal stress carried by plane ``w`` (compression > 0): -F.n / area."""
    cdef const double* n = &s.wl.geo[WALL_GEO * w + 3]
    cdef const double* f = &s.wl.F[3 * w]
    return -(f[0] * n[0] + f[1] * n[1] + f[2] * n[2]) / area


cdef void _servo(Sys* s, const int* ip, const double* dp, double* st, long period) noexcept nogil:
    cdef int w = ip[0]
    cdef const double* n = &s.wl.geo[WALL_GEO * w + 3]
    cdef double e = dp[0] - plane_stress(s, w, servo_area(s, ip, dp))
    cdef double vn, vi, integ
    cdef int a
    if dp[4] > 0.0:
        integ = st[0]
        if fabs(e) <= dp[5] * fabs(dp[0]):
            integ = integ + e * (period * s.dt)
        vi = dp[1] * (e + dp[4] * integ)
        if -dp[2] <= vi <= dp[2]:
            st[0] = integ
            vn = vi
        else:
            vn = dp[1] * (e + dp[4] * st[0])
    else:
        vn = dp[1] * e
    if vn > dp[2]:
        vn = dp[2]
    elif vn < -dp[2]:
        vn = -dp[2]
    for a in range(3):
        s.wl.vel[3 * w + a] = vn * n[a]


cdef int upd_servo(Sys* s, const long* tr, const int* ip, const double* dp, double* st) noexcept nogil:
    _servo(s, ip, dp, st, tr[0])
    return 1


cdef void release_servo(Sys* s, const int* ip) noexcept nogil:
    """Stop the servoed wall."""
    cdef int a
    for a in range(3):
        s.wl.vel[3 * ip[0] + a] = 0.0
