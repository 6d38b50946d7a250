# Compiled updater "cell_strain" (dem/updaters/cell_strain.py): the periodic cell's velocity gradient: diagonal from
# true strain rates r (dpar[0:3]: L_aa = expm1(r_a dt) / dt, so the cell edge grows by exactly exp(r_a dt) per
# step), shear entries L_xy, L_xz, L_yz from dpar[3:6]; the particle velocities get the jump (L_new - L_old)(x - o)
# of the mean field (YADE's PeriTriaxController / homoDeform), set back to L = 0 at the stop step (release_cell).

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


cdef int upd_cell_strain(Sys* s, const long* tr, const int* ip, const double* dp, double* st) noexcept nogil:
    _cell_strain(s, dp)
    return 1
