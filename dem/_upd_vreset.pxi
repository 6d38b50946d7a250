# Compiled updater "velocity_reset" (dem/updaters/velocity_reset.py): linear and angular velocities (momenta) set to
# zero.

cdef void reset_velocities(Sys* s) noexcept nogil:
    cdef int i
    for i in range(3 * s.n):
        s.p.v[i] = 0.0
        s.p.L[i] = 0.0
        s.p.w[i] = 0.0


cdef int upd_vreset(Sys* s, const long* tr, const int* ip, const double* dp, double* st) noexcept nogil:
    reset_velocities(s)
    return 1
