# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Python entry points to single kernels of the compiled engine, for the tests (private; not used by the library).

Each function wraps one kernel of ``dem._engine`` on plain Python/NumPy inputs. The kernels are not copied: this
module includes the same sources as the engine (the State ``dem/_state.pxi``, the contact fields, the law
dispatch ``dem/_laws.pxi``, the composed law ``dem/_pair_law.pxi``, the geometry kernels ``dem/_pair_geom.pxi`` and
the rotation drifts ``dem/_drift.pxi``), compiled with the same flags, so what is tested here is what the engine
runs.
"""
from libc.math cimport sqrt, fabs, cos, sin, INFINITY
from libc.stdlib cimport malloc, realloc, free
from libc.string cimport memcpy, memset

import numpy as np
cimport numpy as cnp

from dem._geometry cimport quat_matrix, quat_rotate_inv, support_local
from dem._contact cimport ContactTol, Body
from dem._vec cimport v_dot, v_cross, q_mul, q_rotate, q_rotate_inv
from dem._law cimport ContactKin, NormalOut, LawOut
from dem._law_params cimport PairParams
from dem._law_coulomb cimport coulomb_spring, carry_spring

cnp.import_array()

include "_laws.pxi"
include "_views.pxi"
include "_contact_fields.pxi"
include "_state.pxi"
include "_drift.pxi"
include "_pair_law.pxi"
include "_pair_geom.pxi"


cdef int obb_separated(const double* ca, const double* Ra, const double* ha,
                       const double* cb, const double* Rb, const double* hb) noexcept nogil:
    """1 when two oriented boxes are disjoint (separating-axis test on the 15 candidate axes), else 0."""
    return 1 if obb_gap(ca, Ra, ha, cb, Rb, hb) > 0.0 else 0


def rot_drift_py(q, L, I, double dt):
    """One free-rotation drift of a single body: returns the new quaternion."""
    cdef double qq[4]
    cdef double LL[3]
    cdef double II[3]
    cdef int a
    for a in range(4):
        qq[a] = q[a]
    for a in range(3):
        LL[a] = L[a]
        II[a] = I[a]
    rot_drift(qq, LL, II, dt)
    return np.array([qq[0], qq[1], qq[2], qq[3]])


def half_angle_sincos_py(double x):
    """(cos x, sin x) of the rotation drift's half angle (series below |x| = 0.05, libm above)."""
    cdef double c, s
    _half_angle_sincos(x, &c, &s)
    return c, s


def sphere_drift_py(q, L, double I, double dt):
    """One free-rotation drift of a sphere (isotropic inertia ``I``): returns the new quaternion."""
    cdef double qq[4]
    cdef double LL[3]
    cdef int a
    for a in range(4):
        qq[a] = q[a]
    for a in range(3):
        LL[a] = L[a]
    sphere_drift(qq, LL, I, dt)
    return np.array([qq[0], qq[1], qq[2], qq[3]])


def contact_law(int model, int friction, double dt, double overlap, normal, vrel, double meff, double rstar,
                double kn, double kt, double mu, double damp, double estar, double gstar, ft, int rolling=0,
                double mu_roll=0.0, wa=(0.0, 0.0, 0.0), wb=(0.0, 0.0, 0.0), roll_spring=(0.0, 0.0, 0.0),
                double irot=0.0):
    """The compiled contact law for one contact: returns (force (3,), ft (3,), fn, e_el, diss), plus
    (rolling torque on i (3,), rolling spring (3,)) when ``rolling`` is a rolling model id."""
    cdef Sys s
    cdef PairParams pp
    cdef LawOut o
    cdef double n[3]
    cdef double vr[3]
    cdef double w1[3]
    cdef double w2[3]
    cdef double t[3]
    cdef double rs[3]
    cdef int a
    memset(&s, 0, sizeof(Sys))
    for a in range(3):
        n[a] = normal[a]
        vr[a] = vrel[a]
        t[a] = ft[a]
        w1[a] = wa[a]
        w2[a] = wb[a]
        rs[a] = roll_spring[a]
    pp.kn = kn
    pp.kt = kt
    pp.mu = mu
    pp.damp = damp
    pp.estar = estar
    pp.gstar = gstar
    pp.mu_roll = mu_roll
    s.model = model
    s.friction = friction
    s.roll = rolling
    s.dt = dt
    s.pp = &pp
    s.c.ft = t
    rolling_history_alias(&s.c, rs)
    law_eval(&s, 0, 0, overlap, n, vr, meff, rstar, w1, w2, irot, &o)
    out = (np.array([o.force[0], o.force[1], o.force[2]]), np.array([t[0], t[1], t[2]]), o.fn, o.e_el, o.diss)
    if rolling:
        tq = np.array([o.torque[0], o.torque[1], o.torque[2]]) if o.has_torque else np.zeros(3)
        out = out + (tq, np.array([rs[0], rs[1], rs[2]]))
    return out


def gauss_radius_py(shape, qs, normal, double rb):
    """Equivalent curvature radius sqrt(r1 r2) of a PSE at the point with world outward normal."""
    cdef double sh[8]
    cdef double q[4]
    cdef double n[3]
    cdef int a
    for a in range(8):
        sh[a] = shape[a]
    for a in range(4):
        q[a] = qs[a]
    for a in range(3):
        n[a] = normal[a]
    return gauss_radius(sh, q, n, rb)


def obb_separated_py(ca, Ra, ha, cb, Rb, hb):
    """The compiled 15-axis box separating-axis test: R row-major (3, 3), columns = box axes."""
    cdef double a[3]
    cdef double b[3]
    cdef double x[3]
    cdef double y[3]
    cdef double RA[9]
    cdef double RB[9]
    cdef int t
    ra9 = np.ascontiguousarray(Ra, dtype=np.float64).ravel()
    rb9 = np.ascontiguousarray(Rb, dtype=np.float64).ravel()
    for t in range(3):
        a[t] = ha[t]
        b[t] = hb[t]
        x[t] = ca[t]
        y[t] = cb[t]
    for t in range(9):
        RA[t] = ra9[t]
        RB[t] = rb9[t]
    return bool(obb_separated(x, RA, a, y, RB, b))


def support_bound_py(shape, double sell, xg, quat, u):
    """The transcendental-free upper bound of the support function: returns (bound, exact h(u))."""
    cdef double sh[8]
    cdef double q[4]
    cdef double R[9]
    cdef double x[3]
    cdef double uu[3]
    cdef int t
    for t in range(8):
        sh[t] = shape[t]
    for t in range(4):
        q[t] = quat[t]
    for t in range(3):
        x[t] = xg[t]
        uu[t] = u[t]
    quat_matrix(q, R)
    return support_bound(sh, sell, x, R, uu), support_h(sh, x, R, uu)


def quat_matrix_py(quat):
    """The compiled quaternion -> row-major rotation matrix."""
    cdef double q[4]
    cdef double R[9]
    cdef int t
    for t in range(4):
        q[t] = quat[t]
    quat_matrix(q, R)
    return np.array([R[t] for t in range(9)]).reshape(3, 3)


def bond_law(double dt, normal, vrel, wa, wb, hist, double sigma_c, double tau_c, int model=BOND_PARALLEL):
    """The compiled bond model ``model`` (dem/laws.py BOND_LAWS) for one evaluation of one contact with history
    ``hist`` (11,): returns ``(force (3,), torque on i (3,), fn, e_el, diss, hist)``, what it adds to a zeroed law
    output."""
    cdef PairParams pp
    cdef ContactKin c
    cdef LawOut o
    cdef double n[3]
    cdef double vr[3]
    cdef double w1[3]
    cdef double w2[3]
    cdef double h[11]
    cdef int a
    memset(&pp, 0, sizeof(PairParams))
    pp.bond_sigma_c = sigma_c
    pp.bond_tau_c = tau_c
    for a in range(3):
        n[a] = normal[a]
        vr[a] = vrel[a]
        w1[a] = wa[a]
        w2[a] = wb[a]
    for a in range(11):
        h[a] = hist[a]
    c.dt = dt
    c.overlap = 0.0
    c.n = n
    c.vrel = vr
    c.vn = v_dot(vr, n)
    c.meff = 0.0
    c.rstar = 0.0
    c.wa = w1
    c.wb = w2
    c.irot = 0.0
    memset(&o, 0, sizeof(LawOut))
    bond_dispatch(model, &pp, &c, h, &o)
    tq = np.array([o.torque[0], o.torque[1], o.torque[2]]) if o.has_torque else np.zeros(3)
    return (np.array([o.force[0], o.force[1], o.force[2]]), tq, o.fn, o.e_el, o.diss,
            np.array([h[a] for a in range(11)]))
