# Compiled updater "radius_growth" (dem/updaters/radius_growth.py): every grain scaled by ``factor`` (dpar[0]) about
# its mass centre (dpar[1] > 0: until the cumulative scale st[0] reaches it, the last firing clipped); fixed
# density: m ~ s^3, moments ~ s^5, angular velocity kept.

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


cdef int upd_growth(Sys* s, const long* tr, const int* ip, const double* dp, double* st) noexcept nogil:
    return _growth(s, dp, st)
