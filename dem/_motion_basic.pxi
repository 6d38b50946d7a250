# The built-in wall motions (registry dem/motions.py; dispatch generated in dem/_motions.pxi): "fixed" never moves;
# a mode without a function of its own ("velocity", "driven") moves with the velocity in the table (prescribed, or
# written by a compiled updater).

cdef inline void motion_fixed(const Sys* s, int w, const double* p, double* out) noexcept nogil:
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0


cdef inline void motion_table(const Sys* s, int w, const double* p, double* out) noexcept nogil:
    out[0] = s.wl.vel[3 * w]
    out[1] = s.wl.vel[3 * w + 1]
    out[2] = s.wl.vel[3 * w + 2]
