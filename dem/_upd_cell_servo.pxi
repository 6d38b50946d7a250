# Compiled updater "cell_servo" (dem/updaters/cell_servo.py): the periodic cell's velocity gradient from stress and
# strain-rate goals per component (c = xx, yy, zz, xy, xz, yz): ipar[c] = 0 stress goal dpar[c] (Pa, compression
# > 0), 1 rate goal dpar[c] (diagonal: true strain rate, compression > 0; shear: the entry L_ab, 1/s); dpar[6]
# gain (1/(Pa s)), dpar[7] max strain rate (1/s), dpar[8] tolerance of the done flag. Stress = Love-Weber
# contact_stress_sum / det(h) (dem/_measure.pxi). Stress components: true strain rate
# e_c = clip(gain (sigma_c - goal_c), +-max) (expands where the stress is above its goal),
# L_aa = expm1(e dt) / dt, L_ab = e. State: st[0] done (1: every stress component within
# tol |goal| -- tol max|goal| for a zero goal -- at the last firing), st[1] cell volume, st[3]
# released, st[4:10] the stress it read (xx, yy, zz, xy, xz, yz). Set back to L = 0 at the stop step.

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


cdef int upd_cell_servo(Sys* s, const long* tr, const int* ip, const double* dp, double* st) noexcept nogil:
    _cell_servo(s, ip, dp, st)
    return 1
