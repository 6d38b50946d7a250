# Wall motion "sine" (dem/motions.py): mpar = direction (3), amplitude A, omega, phase. The velocity is the mean over
# the step [t, t + dt] of A omega cos(omega t + phase) direction, so the wall follows
# A (sin(omega t + phase) - sin(phase)) exactly.

cdef inline void motion_sine(const Sys* s, int w, const double* p, double* out) noexcept nogil:
    cdef double u = p[3] * (sin(p[4] * (s.time + s.dt) + p[5]) - sin(p[4] * s.time + p[5])) / s.dt
    out[0] = u * p[0]
    out[1] = u * p[1]
    out[2] = u * p[2]
