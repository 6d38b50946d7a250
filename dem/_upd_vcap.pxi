# Compiled updater "velocity_cap" (dem/updaters/velocity_cap.py): every grain with |v| > dpar[0] gets v scaled to
# dpar[0], every grain with |w| > dpar[1] gets L (and w) scaled by dpar[1] / |w| (an inf cap never scales; a
# grain within 1e-12 (relative, squared) of a cap -- e.g. capped before, to rounding -- is left alone); w is
# computed from the current L and orientation (the stored one may date from the last force evaluation). State:
# st[0] grains capped at the last firing, st[1] kinetic energy removed (J, cumulative), st[2] caps summed.

cdef int upd_vcap(Sys* s, const long* tr, const int* ip, const double* dp, double* st) noexcept nogil:
    cdef double vmax = dp[0]
    cdef double wmax = dp[1]
    cdef double v2, w2, f, ii, removed = 0.0
    cdef double w[3]
    cdef double* v
    cdef double* L
    cdef int i, a, hit, count = 0
    for i in range(s.n):
        hit = 0
        v = &s.p.v[3 * i]
        v2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        if v2 > vmax * vmax * (1.0 + 1e-12):
            f = vmax / sqrt(v2)
            for a in range(3):
                v[a] *= f
            removed += 0.5 * s.p.m[i] * (v2 - vmax * vmax)
            hit = 1
        L = &s.p.L[3 * i]
        if s.p.sph[i]:
            ii = 1.0 / s.p.Imom[3 * i]
            for a in range(3):
                w[a] = L[a] * ii
        else:
            _omega(&s.p.q[4 * i], L, &s.p.Imom[3 * i], w)
        w2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
        if w2 > wmax * wmax * (1.0 + 1e-12):
            f = wmax / sqrt(w2)
            removed += 0.5 * (w[0] * L[0] + w[1] * L[1] + w[2] * L[2]) * (1.0 - f * f)
            for a in range(3):
                L[a] *= f
                s.p.w[3 * i + a] = w[a] * f
            hit = 1
        count += hit
    st[0] = count
    st[1] += removed
    st[2] += count
    return 1
