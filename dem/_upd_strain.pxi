# Compiled updater "strain_rate" (dem/updaters/strain_rate.py): two opposite planes (ipar[0] lo, ipar[1] hi) in mode
# "driven", moved apart symmetrically so that L(t + p dt) = L(t) exp(rate p dt) over the p = period steps to the
# next firing (d ln L / dt = rate, dpar[0]).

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


cdef int upd_strain(Sys* s, const long* tr, const int* ip, const double* dp, double* st) noexcept nogil:
    _strain(s, ip, dp, tr[0])
    return 1


cdef void release_strain(Sys* s, const int* ip) noexcept nogil:
    """Stop both walls of the pair."""
    cdef int a
    for a in range(3):
        s.wl.vel[3 * ip[0] + a] = 0.0
        s.wl.vel[3 * ip[1] + a] = 0.0
