# The composed contact law of one contact slot (included by dem/_engine.pyx before dem/_pair.pxi, and by the test
# module dem/_engine_testing.pyx): needs the State (dem/_state.pxi), the contact fields and the law dispatch.


cdef inline void law_eval(Sys* s, int k, int pid, double overlap, const double* n, const double* vrel, double meff,
                          double rstar, const double* wa, const double* wb, double irot, LawOut* o) noexcept nogil:
    """Contact force of slot k: the normal model of the simulation, the Coulomb tangential spring (when friction
    is on) and the rolling model (when one is on), composed as in LIGGGHTS' contact_models.h."""
    cdef ContactKin c
    cdef NormalOut no
    cdef const PairParams* p = &s.pp[pid]
    cdef double fn
    cdef int a
    c.dt = s.dt
    c.overlap = overlap
    c.n = n
    c.vrel = vrel
    c.vn = v_dot(vrel, n)
    c.meff = meff
    c.rstar = rstar
    c.wa = wa
    c.wb = wb
    c.irot = irot
    normal_dispatch(s.model, p, &c, &no)
    fn = no.fel + no.fd
    o.diss = -no.fd * c.vn * c.dt
    o.fn = fn
    o.e_el = no.e_el
    o.has_torque = 0
    for a in range(3):
        o.force[a] = fn * n[a]
    if s.friction and p.mu > 0.0 and no.kt > 0.0:
        coulomb_spring(p.mu, no.kt, fn, &c, &s.c.ft[3 * k], o)
    if s.roll:
        rolling_dispatch(s.roll, p, &c, &no, rolling_history(&s.c, s.roll, k), o)


cdef inline void law_out_zero(LawOut* o) noexcept nogil:
    """No force (the law output of a slot whose grains are apart, before a bond model adds its own)."""
    cdef int a
    o.diss = 0.0
    o.fn = 0.0
    o.e_el = 0.0
    o.has_torque = 0
    for a in range(3):
        o.force[a] = 0.0


cdef inline void bond_eval(Sys* s, int k, int pid, double overlap, const double* n, const double* vrel,
                           double meff, const double* wa, const double* wb, LawOut* o) noexcept nogil:
    """Add the bond model of the simulation (dem/laws.py BOND_LAWS, dispatched by dem/_laws.pxi) to the output
    ``o`` of slot k: after :func:`law_eval` while the grains touch, alone (``o`` zeroed) while they are apart."""
    cdef ContactKin c
    c.dt = s.dt
    c.overlap = overlap
    c.n = n
    c.vrel = vrel
    c.vn = v_dot(vrel, n)
    c.meff = meff
    c.rstar = 0.0
    c.wa = wa
    c.wb = wb
    c.irot = 0.0
    bond_dispatch(s.c.bond, &s.pp[pid], &c, bond_history(&s.c, s.c.bond, k), o)
