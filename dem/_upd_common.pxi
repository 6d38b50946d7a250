# Helpers shared by the compiled updaters (included by the generated dem/_updaters.pxi; registry:
# dem/updaters/registry.py, Python classes: dem/updaters/).
#
# Each row of the Updaters table (dem/_state.pxi) is one operation with a compiled trigger (period, phase, start,
# stop, in steps). ``updaters_run`` is called by ``step`` at ONE point: at the start of the step, after the forces
# of the current state are valid and before the first kick. An updater firing at step t (t steps done) therefore
# sees the positions, velocities and wall forces left by step t - 1 (a servo reads the wall force of the last
# evaluation) and what it writes acts in step t -> t + 1 (a driven wall's new velocity moves it in this step's
# drift; grown grains get their forces recomputed before the kick). No Python runs inside the step loop.

from libc.math cimport expm1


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
    # YADE's order (PeriTriaxController after the interaction loop, the velocity jump in NewtonIntegrator): the new
    # gradient and the jump act from this step's kick and drift on, and the forces of the last evaluation stay
    # valid (the geometry has not changed). Evaluating the contacts again here would apply a second tangential
    # spring increment (-kt vt dt) and a second dissipation sum in the same step. The proofs reused across steps
    # stay valid: the images' motion with the cell is bounded by ``cell.cmv`` (dem/_cell.pxi: cell_advance).


cdef void release_cell(Sys* s, const int* ip) noexcept nogil:
    """The cell's velocity gradient back to 0 (a cell strain rate or cell servo row has ended)."""
    cdef int a
    cdef double Lz[9]
    for a in range(9):
        Lz[a] = 0.0
    set_cell_gradient(s, Lz)
