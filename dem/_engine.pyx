# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled DEM time stepper (private; use :class:`dem.Simulation`).

Everything inside :meth:`Engine.run` runs without the GIL over structure-of-arrays state:

* **integration** -- kick-drift-kick (velocity Verlet) for translation; for rotation the world angular momentum is
  kicked by the torque and the orientation (quaternion of the *principal* frame) drifts by the symmetric splitting
  of the free-rigid-body Hamiltonian into exact rotations about the principal axes (axis 1, 2 half steps, axis 3
  full step, axis 2, 1 half steps; Dullweber, Leimkuhler & McLachlan 1997).  It is symplectic and time reversible,
  conserves the angular momentum of a free body exactly and its energy up to a bounded O(dt^2) oscillation;
* **broad phase** -- a cell list on bounding spheres (about the mass centre, hence orientation independent) with a
  Verlet skin, rebuilt when the largest displacement since the last build exceeds half the skin; the persistent
  contact list is kept sorted by (kind, i, j) and merged with the previous one so that the per-contact history
  (tangential spring, cached normal for the narrow phase warm start) survives rebuilds;
* **contact laws** -- linear spring-dashpot or Hertz-Mindlin (equivalent curvature radius from the support
  function for non-spherical grains), Coulomb friction with an incremental tangential spring carried in the
  rotating contact frame, YADE-style local non-viscous damping;
* **walls** -- planes and triangles (each with a prescribed velocity), only looped over when present.

The contact loop writes one slot per contact (``prange``, OpenMP when compiled with it) and a serial pass adds the
slots to the particles in list order, so results do not depend on the thread count and restarts are bit-exact.
"""
from cython.parallel cimport prange
from libc.math cimport sqrt, fabs, cos, sin, floor, log, INFINITY
from libc.stdlib cimport malloc, realloc, free
from libc.string cimport memcpy, memset
from posix.time cimport clock_gettime, timespec, CLOCK_MONOTONIC

import numpy as np
cimport numpy as cnp

from dem._geometry cimport quat_matrix, quat_rotate, quat_rotate_inv, support_local
from dem._contact cimport (ContactTol, ContactResult, Body, WarmInfo, default_tolerances, init_body, pose_body,
                           contact_bodies_warm, body_h, contact_sphere_sphere, contact_pse_plane,
                           contact_pse_triangle)

cnp.import_array()

cdef enum:
    KIND_PAIR = 0
    KIND_PLANE = 1
    KIND_TRI = 2

# outcome of a candidate at one force evaluation (per contact slot, summed serially into Sys.cnt)
cdef enum:
    ST_NONE = 0         # not evaluated yet
    ST_SPHERE = 1       # rejected by the bounding spheres (or the wall plane / triangle plane test)
    ST_OBB = 2          # rejected by the oriented bounding boxes (15-axis SAT; box-plane for walls)
    ST_SEP = 3          # rejected by the cached separating direction (two support calls)
    ST_NARROW_SEP = 4   # narrow phase called, separated
    ST_NARROW_HIT = 5   # narrow phase called, contact
    ST_BOUND = 6        # rejected along the cached direction (or the centre line) by the box/ellipsoid bounds
    ST_GAP = 7          # skipped: the gap proved at an earlier evaluation exceeds the motion of both bodies since
    NSTAGE = 8

STAGE_NAMES = ("none", "bounding_sphere", "obb", "cached_direction", "narrow_separated", "narrow_contact",
               "direction_bound", "gap_skip")

# a deep contact (narrow-phase seed search) keeps its normal without a new search while twice the motion of its
# bodies since the last search stays below this fraction of its depth (the tracked and any other local minimum of
# the depth can each have moved by at most the motion)
DEF GLOBAL_TOL = 0.001

# proofs reused across steps (Sys.reuse bit flags)
DEF REUSE_GAPS = 1      # separated pairs skipped while their proved gap exceeds the motion since
DEF REUSE_CERTS = 2     # contacts accepted without re-certification while their certificate depth exceeds it
DEF REUSE_SEARCHES = 4  # deep contacts keep a recent seed search's normal (GLOBAL_TOL)

MODEL_LINEAR = 0
MODEL_HERTZ = 1


cdef struct Sys:
    int n
    int nmat
    int model
    int friction
    int use_local
    int nthreads
    int twist
    double dt
    double lam
    double skin
    double g[3]
    # particles (SoA, row-major)
    double* x
    double* v
    double* L
    double* vh
    double* Lh
    double* w
    double* q
    double* F
    double* T
    double* m
    double* im
    double* Imom
    double* shape
    double* offp
    double* qrt
    double* rad
    int* sph
    int* mat
    double* xg
    double* qs
    double* rot
    double* obc
    double* obh
    double* sell
    double* kap         # box motion factor: a point of the shape-frame box moves at most kap x (the motion bound)
    double* xref
    Body* bod           # posed bodies of the contact kernel (once per particle and step)
    double* mv          # accumulated motion bound since the last list build: no point of particle i has moved
                        # farther (sum over steps of |v| dt + 2 R |sin(dtheta / 2)|, plus rounding)
    # pair tables (nmat * nmat)
    double* p_kn
    double* p_kt
    double* p_mu
    double* p_damp
    double* p_estar
    double* p_gstar
    # planes
    int npl
    double* pl_p
    double* pl_n
    double* pl_v
    int* pl_mat
    double* pl_F
    double* pl_disp
    # triangles
    int ntri
    double* tri
    double* tri_v
    int* tri_mat
    double* tri_F
    double* tri_disp
    # contacts
    int nc
    int cap
    int* ci
    int* cj
    int* ck
    double* ft
    double* ncache
    int* hc
    int* act
    double* ov
    double* cf
    double* cp
    double* cn
    double* ta
    double* tb
    double* eel
    double* cdis
    double* fnm
    int* stg
    int* nsc
    double* gsk         # separated pairs: skip while mv[i] + mv[j] < gsk (proved gap + motion sums at the proof)
    double* cth         # contacts: overlap certified while mv[i] + mv[j] < cth (certificate depth + motion sum)
    double* dlast       # contacts: mv[i] + mv[j] at the last evaluation
    double* dgl         # deep contacts: mv[i] + mv[j] at the last seed search (< 0: none)
    int* wfl            # contacts: what the last evaluation reused (1 certificate, 2 seed search skipped, 4 run)
    double* rst         # contacts (Hertz): equivalent curvature radius R* frozen at first touch (0: not touching);
                        # with R* constant during a contact the Hertz force is the gradient of its elastic energy
    ContactTol tol
    int prefilter
    int reuse           # proofs reused across steps with the motion bounds, bit flags: REUSE_GAPS, REUSE_CERTS,
                        # REUSE_SEARCHES
    long nreuse[4]      # [certificates reused, seed searches skipped, seed searches run, unused]
    long cnt[2 * NSTAGE]
    long ncalls[4]
    # accumulators
    double time
    long step
    long nbuild
    double diss
    double wall_work
    int forces_valid
    int dirty
    double t_broad
    double t_contact
    double t_integrate


# ----------------------------------------------------------------------------------------------- small vector math
cdef inline double _dot(const double* a, const double* b) noexcept nogil:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


cdef inline void _cross(const double* a, const double* b, double* out) noexcept nogil:
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


cdef inline void _qmul(const double* a, const double* b, double* out) noexcept nogil:
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]


cdef inline double _now() noexcept nogil:
    cdef timespec ts
    clock_gettime(CLOCK_MONOTONIC, &ts)
    return ts.tv_sec + 1e-9 * ts.tv_nsec


# ----------------------------------------------------------------------------------------------- rotation drift
cdef void rot_drift(double* q, const double* Lw, const double* I, double dt) noexcept nogil:
    """Free rotation of a rigid body over dt by the symmetric principal-axis splitting (world L is invariant)."""
    cdef double Lb[3]
    cdef double qa[4]
    cdef double qn[4]
    cdef double h, th, c, s, a, b, nrm
    cdef int stage, k, k1, k2
    quat_rotate_inv(q, Lw, Lb)
    for stage in range(5):
        if stage == 0 or stage == 4:
            k = 0
            h = 0.5 * dt
        elif stage == 1 or stage == 3:
            k = 1
            h = 0.5 * dt
        else:
            k = 2
            h = dt
        th = Lb[k] / I[k] * h
        c = cos(0.5 * th)
        s = sin(0.5 * th)
        qa[0] = c
        qa[1] = 0.0
        qa[2] = 0.0
        qa[3] = 0.0
        qa[k + 1] = s
        _qmul(q, qa, qn)
        q[0] = qn[0]
        q[1] = qn[1]
        q[2] = qn[2]
        q[3] = qn[3]
        # body-frame angular momentum rotates by -th about axis k (cos th, sin th from the half angle: one sincos)
        k1 = (k + 1) % 3
        k2 = (k + 2) % 3
        a = c
        c = (a - s) * (a + s)
        s = 2.0 * s * a
        a = Lb[k1]
        b = Lb[k2]
        Lb[k1] = c * a + s * b
        Lb[k2] = -s * a + c * b
    nrm = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    q[0] /= nrm
    q[1] /= nrm
    q[2] /= nrm
    q[3] /= nrm


cdef void sphere_drift(double* q, const double* Lw, double I, double dt) noexcept nogil:
    """Free rotation of an isotropic body (sphere) over dt: the exact rotation about the fixed world angular
    momentum by |L| dt / I (one sincos instead of the five of the principal-axis splitting, which is exact only to
    O(dt^3) for an isotropic body), applied on the left (world frame), then renormalised."""
    cdef double l2 = Lw[0] * Lw[0] + Lw[1] * Lw[1] + Lw[2] * Lw[2]
    cdef double ln, th, c, sn, w0, x0, y0, z0, ax, ay, az, nrm
    if l2 == 0.0:
        return
    ln = sqrt(l2)
    th = 0.5 * ln * dt / I
    if th < 0.05:
        # cos and sin(th)/th by their Taylor series: the first omitted terms (th^10/10!, th^10/11!) are below
        # 3e-20 at th = 0.05, far under an ulp of the unit terms; a grain spins this slowly in all practical steps
        l2 = th * th
        c = 1.0 - l2 * (0.5 - l2 * (1.0 / 24.0 - l2 * (1.0 / 720.0 - l2 * (1.0 / 40320.0))))
        sn = (1.0 - l2 * (1.0 / 6.0 - l2 * (1.0 / 120.0 - l2 * (1.0 / 5040.0 - l2 * (1.0 / 362880.0))))) * (
            0.5 * dt / I)
    else:
        c = cos(th)
        sn = sin(th) / ln
    ax = sn * Lw[0]
    ay = sn * Lw[1]
    az = sn * Lw[2]
    w0 = q[0]
    x0 = q[1]
    y0 = q[2]
    z0 = q[3]
    q[0] = c * w0 - ax * x0 - ay * y0 - az * z0
    q[1] = c * x0 + ax * w0 + ay * z0 - az * y0
    q[2] = c * y0 - ax * z0 + ay * w0 + az * x0
    q[3] = c * z0 + ax * y0 - ay * x0 + az * w0
    nrm = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    q[0] /= nrm
    q[1] /= nrm
    q[2] /= nrm
    q[3] /= nrm


cdef inline void _omega(const double* q, const double* Lw, const double* I, double* w) noexcept nogil:
    cdef double Lb[3]
    quat_rotate_inv(q, Lw, Lb)
    Lb[0] /= I[0]
    Lb[1] /= I[1]
    Lb[2] /= I[2]
    quat_rotate(q, Lb, w)


# ----------------------------------------------------------------------------------------------- curvature radius
cdef double gauss_radius(const double* shape, const double* qs, const double* n_world, double rb) noexcept nogil:
    """sqrt(r1 r2) of the principal curvature radii of a PSE where its outward normal is n_world.

    The differential of the support map p(n) is the inverse Weingarten map, whose determinant is r1 r2; it is
    taken by central differences of the support function in two tangent directions.  Clamped to
    [1e-3, 10] x the bounding radius ``rb`` (edges and flat faces).
    """
    cdef double n[3]
    cdef double t1[3]
    cdef double t2[3]
    cdef double d[3]
    cdef double pp[3]
    cdef double pm[3]
    cdef double dp1[3]
    cdef double dp2[3]
    cdef double h = 1e-4
    cdef double nrm, m11, m12, m21, m22, det, r
    cdef int k
    quat_rotate_inv(qs, n_world, n)
    if fabs(n[0]) < 0.8:
        t1[0] = 0.0
        t1[1] = n[2]
        t1[2] = -n[1]
    else:
        t1[0] = -n[2]
        t1[1] = 0.0
        t1[2] = n[0]
    nrm = sqrt(_dot(t1, t1))
    for k in range(3):
        t1[k] /= nrm
    _cross(n, t1, t2)
    for k in range(3):
        d[k] = n[k] + h * t1[k]
    support_local(shape, d, pp)
    for k in range(3):
        d[k] = n[k] - h * t1[k]
    support_local(shape, d, pm)
    for k in range(3):
        dp1[k] = (pp[k] - pm[k]) / (2.0 * h)
    for k in range(3):
        d[k] = n[k] + h * t2[k]
    support_local(shape, d, pp)
    for k in range(3):
        d[k] = n[k] - h * t2[k]
    support_local(shape, d, pm)
    for k in range(3):
        dp2[k] = (pp[k] - pm[k]) / (2.0 * h)
    m11 = _dot(t1, dp1)
    m12 = _dot(t1, dp2)
    m21 = _dot(t2, dp1)
    m22 = _dot(t2, dp2)
    det = fabs(m11 * m22 - m12 * m21)
    r = sqrt(det)
    if r < 1e-3 * rb:
        r = 1e-3 * rb
    if r > 10.0 * rb:
        r = 10.0 * rb
    return r


# ----------------------------------------------------------------------------------------------- contact law
cdef void contact_law(int model, int friction, double dt, double overlap, const double* n, const double* vrel,
                      double meff, double rstar, double kn_lin, double kt_lin, double mu, double damp,
                      double estar, double gstar, double* ft, double* force, double* fn_out, double* e_el,
                      double* diss) noexcept nogil:
    """Force on B (``force``, 3) of one contact; ``ft`` (3) is the tangential spring, already in the tangent plane.

    linear: Fn = kn d - 2 xi sqrt(m kn) vn (``damp`` = 2 xi), kt constant.
    hertz : Fn = kh d^1.5 - alpha sqrt(m kh) d^0.25 vn, kh = 4/3 E* sqrt(R*) (``damp`` = alpha),
            kt = 8 G* sqrt(R* d).
    vn = vrel . n (> 0 separating).  The tangential spring is incremented by -kt vt dt and capped at
    mu max(Fn, 0) (Coulomb).  ``e_el`` returns the stored elastic energy, ``diss`` the energy dissipated this step.
    """
    cdef double vn = _dot(vrel, n)
    cdef double fel, fd, fn, ktc, kh, sd, f2, fmax, fmag, sc, e_old
    cdef double vt[3]
    cdef int k
    if model == 0:
        fel = kn_lin * overlap
        fd = -damp * sqrt(meff * kn_lin) * vn
        ktc = kt_lin
        e_el[0] = 0.5 * kn_lin * overlap * overlap
    else:
        sd = sqrt(overlap)
        kh = (4.0 / 3.0) * estar * sqrt(rstar)
        fel = kh * overlap * sd
        fd = -damp * sqrt(meff * kh) * sqrt(sd) * vn
        ktc = 8.0 * gstar * sqrt(rstar) * sd
        e_el[0] = 0.4 * kh * overlap * overlap * sd
    fn = fel + fd
    diss[0] = -fd * vn * dt
    fn_out[0] = fn
    for k in range(3):
        force[k] = fn * n[k]
    if friction and mu > 0.0 and ktc > 0.0:
        # spring energy before this step's increment (the spring was carried into this tangent plane already)
        e_old = 0.5 * _dot(ft, ft) / ktc
        for k in range(3):
            vt[k] = vrel[k] - vn * n[k]
            ft[k] -= ktc * vt[k] * dt
        f2 = _dot(ft, ft)
        fmax = mu * (fn if fn > 0.0 else 0.0)
        if f2 > fmax * fmax:
            fmag = sqrt(f2)
            sc = fmax / fmag if fmag > 0.0 else 0.0
            for k in range(3):
                ft[k] *= sc
            f2 = fmax * fmax
        # dissipated = -(work of the applied tangential force) - (change of the spring energy): closes the energy
        # balance of the discrete update exactly (Coulomb slip and the O(kt vt^2 dt^2) loss of the explicit spring)
        diss[0] += -_dot(ft, vt) * dt - (0.5 * f2 / ktc - e_old)
        e_el[0] += 0.5 * f2 / ktc
        for k in range(3):
            force[k] += ft[k]


cdef inline void rotate_spring(double* ft, const double* n, const double* wa, const double* wb, double dt,
                               int twist) noexcept nogil:
    """Carry the tangential spring into the current tangent plane (projection keeping its length; optional twist
    about the normal by the mean spin)."""
    cdef double f0 = _dot(ft, ft)
    cdef double fdn, f1, sc, om
    cdef double c[3]
    cdef int k
    if f0 == 0.0:
        return
    fdn = _dot(ft, n)
    for k in range(3):
        ft[k] -= fdn * n[k]
    if twist:
        om = 0.5 * dt * ((wa[0] + wb[0]) * n[0] + (wa[1] + wb[1]) * n[1] + (wa[2] + wb[2]) * n[2])
        _cross(n, ft, c)
        for k in range(3):
            ft[k] += om * c[k]
    f1 = _dot(ft, ft)
    if f1 > 0.0:
        sc = sqrt(f0 / f1)
        for k in range(3):
            ft[k] *= sc


cdef inline void _tri_normal(const double* t, double* nout) noexcept nogil:
    cdef double e1[3]
    cdef double e2[3]
    cdef double nrm
    cdef int a
    for a in range(3):
        e1[a] = t[3 + a] - t[a]
        e2[a] = t[6 + a] - t[a]
    _cross(e1, e2, nout)
    nrm = sqrt(_dot(nout, nout))
    if nrm > 0.0:
        for a in range(3):
            nout[a] /= nrm


# ----------------------------------------------------------------------------------------------- exact rejections
cdef int obb_separated(const double* ca, const double* Ra, const double* ha,
                       const double* cb, const double* Rb, const double* hb) noexcept nogil:
    """1 when two oriented boxes are disjoint (separating-axis test on the 15 candidate axes), else 0."""
    return 1 if obb_gap(ca, Ra, ha, cb, Rb, hb) > 0.0 else 0


cdef double obb_gap(const double* ca, const double* Ra, const double* ha,
                    const double* cb, const double* Rb, const double* hb) noexcept nogil:
    """Separating-axis test of two oriented boxes on the 15 candidate axes: > 0 when they are disjoint, and then a
    lower bound of their distance (the excess |t.L| - r_A - r_B on the first separating axis L found, |L| <= 1);
    -1 when no axis separates them.

    Boxes: world centre ``c``, rotation ``R`` (row-major, columns = box axes), half extents ``h``. Exact for boxes;
    the half extents are given slightly inflated by the caller so that touching boxes are never rejected.
    """
    cdef double C[3][3]
    cdef double A[3][3]
    cdef double t[3]
    cdef double d[3]
    cdef double ra, rb, e
    cdef int i, j, k
    for k in range(3):
        d[k] = cb[k] - ca[k]
    for i in range(3):
        t[i] = d[0] * Ra[i] + d[1] * Ra[3 + i] + d[2] * Ra[6 + i]
        for j in range(3):
            C[i][j] = Ra[i] * Rb[j] + Ra[3 + i] * Rb[3 + j] + Ra[6 + i] * Rb[6 + j]
            A[i][j] = fabs(C[i][j]) + 1e-12
    # axes of A
    for i in range(3):
        rb = hb[0] * A[i][0] + hb[1] * A[i][1] + hb[2] * A[i][2]
        e = fabs(t[i])
        if e > ha[i] + rb:
            return e - ha[i] - rb
    # axes of B
    for j in range(3):
        ra = ha[0] * A[0][j] + ha[1] * A[1][j] + ha[2] * A[2][j]
        e = fabs(t[0] * C[0][j] + t[1] * C[1][j] + t[2] * C[2][j])
        if e > ra + hb[j]:
            return e - ra - hb[j]
    # cross products a_i x b_j
    ra = ha[1] * A[2][0] + ha[2] * A[1][0]
    rb = hb[1] * A[0][2] + hb[2] * A[0][1]
    e = fabs(t[2] * C[1][0] - t[1] * C[2][0])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[1] * A[2][1] + ha[2] * A[1][1]
    rb = hb[0] * A[0][2] + hb[2] * A[0][0]
    e = fabs(t[2] * C[1][1] - t[1] * C[2][1])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[1] * A[2][2] + ha[2] * A[1][2]
    rb = hb[0] * A[0][1] + hb[1] * A[0][0]
    e = fabs(t[2] * C[1][2] - t[1] * C[2][2])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[2][0] + ha[2] * A[0][0]
    rb = hb[1] * A[1][2] + hb[2] * A[1][1]
    e = fabs(t[0] * C[2][0] - t[2] * C[0][0])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[2][1] + ha[2] * A[0][1]
    rb = hb[0] * A[1][2] + hb[2] * A[1][0]
    e = fabs(t[0] * C[2][1] - t[2] * C[0][1])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[2][2] + ha[2] * A[0][2]
    rb = hb[0] * A[1][1] + hb[1] * A[1][0]
    e = fabs(t[0] * C[2][2] - t[2] * C[0][2])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[1][0] + ha[1] * A[0][0]
    rb = hb[1] * A[2][2] + hb[2] * A[2][1]
    e = fabs(t[1] * C[0][0] - t[0] * C[1][0])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[1][1] + ha[1] * A[0][1]
    rb = hb[0] * A[2][2] + hb[2] * A[2][0]
    e = fabs(t[1] * C[0][1] - t[0] * C[1][1])
    if e > ra + rb:
        return e - ra - rb
    ra = ha[0] * A[1][2] + ha[1] * A[0][2]
    rb = hb[0] * A[2][1] + hb[1] * A[2][0]
    e = fabs(t[1] * C[0][2] - t[0] * C[1][2])
    if e > ra + rb:
        return e - ra - rb
    return -1.0


cdef inline double support_h(const double* shape, const double* xg, const double* R, const double* u) noexcept nogil:
    """Support function h(u) = max_{p in body} p.u of a PSE (u world, any length): one support call."""
    cdef double ul[3]
    cdef double p[3]
    ul[0] = R[0] * u[0] + R[3] * u[1] + R[6] * u[2]
    ul[1] = R[1] * u[0] + R[4] * u[1] + R[7] * u[2]
    ul[2] = R[2] * u[0] + R[5] * u[1] + R[8] * u[2]
    support_local(shape, ul, p)
    return p[0] * ul[0] + p[1] * ul[1] + p[2] * ul[2] + _dot(xg, u)


cdef inline double support_bound(const double* sh, double sell, const double* xg, const double* R,
                                 const double* u) noexcept nogil:
    """Upper bound of h(u) without transcendental functions: the smaller of the support functions of the
    shape-frame box (octant radii) and of the octant ellipsoid scaled by ``sell`` (which contains the PSE)."""
    cdef double a, b, c, hb, he
    cdef double u0 = R[0] * u[0] + R[3] * u[1] + R[6] * u[2]
    cdef double u1 = R[1] * u[0] + R[4] * u[1] + R[7] * u[2]
    cdef double u2 = R[2] * u[0] + R[5] * u[1] + R[8] * u[2]
    a = (sh[0] * u0) if u0 >= 0.0 else (-sh[1] * u0)
    b = (sh[2] * u1) if u1 >= 0.0 else (-sh[3] * u1)
    c = (sh[4] * u2) if u2 >= 0.0 else (-sh[5] * u2)
    hb = a + b + c
    he = sell * sqrt(a * a + b * b + c * c)
    return (hb if hb < he else he) + _dot(xg, u)


cdef inline double bound_gap(Sys* s, int i, int j, const double* u) noexcept nogil:
    """Gap between the slabs of the bounds of :func:`support_bound` of i and j along u (A -> B): when positive, a
    lower bound of the distance of the bodies (exact); -inf for u = 0."""
    cdef double m[3]
    cdef double nrm = _dot(u, u)
    if not nrm > 0.0:
        return -INFINITY
    m[0] = -u[0]
    m[1] = -u[1]
    m[2] = -u[2]
    return -(support_bound(&s.shape[8 * i], s.sell[i], &s.xg[3 * i], &s.rot[9 * i], u)
             + support_bound(&s.shape[8 * j], s.sell[j], &s.xg[3 * j], &s.rot[9 * j], m)) / sqrt(nrm)


cdef double direction_gap(const Body* a, const Body* b, const double* u) noexcept nogil:
    """Gap -(h_A(u) + h_B(-u)) / |u| between the supporting planes normal to u (A -> B): when positive, a lower
    bound of the distance of the bodies (exact: two support points of the contact kernel); -inf for u = 0."""
    cdef double m[3]
    cdef double nrm = _dot(u, u)
    if not nrm > 0.0:
        return -INFINITY
    m[0] = -u[0]
    m[1] = -u[1]
    m[2] = -u[2]
    return -(body_h(a, u) + body_h(b, m)) / sqrt(nrm)


cdef inline int _obb_above_plane(Sys* s, int i, const double* pp, const double* pn) noexcept nogil:
    """1 when the oriented bounding box of particle i lies entirely on the domain side of a wall plane."""
    cdef const double* R = &s.rot[9 * i]
    cdef const double* h = &s.obh[3 * i]
    cdef double d[3]
    cdef double r
    cdef int a
    for a in range(3):
        d[a] = s.obc[3 * i + a] - pp[a]
    r = (h[0] * fabs(R[0] * pn[0] + R[3] * pn[1] + R[6] * pn[2])
         + h[1] * fabs(R[1] * pn[0] + R[4] * pn[1] + R[7] * pn[2])
         + h[2] * fabs(R[2] * pn[0] + R[5] * pn[1] + R[8] * pn[2]))
    return _dot(d, pn) > r


# ----------------------------------------------------------------------------------------------- one contact
cdef inline double _set(double* dst, double v) noexcept nogil:
    dst[0] = v
    return v


cdef void sphere_pair_one(Sys* s, int k, int i, int j) noexcept nogil:
    """Sphere-sphere candidate ``k`` = (i, j): the path of :func:`contact_one` for a pair of spheres without the
    generic contact record (same stages, same arithmetic: the forces are those of the general path bit for bit)."""
    cdef int a, pid
    cdef double d[3]
    cdef double c[3]
    cdef double xi[3]
    cdef double xj[3]
    cdef double p[3]
    cdef double ra[3]
    cdef double rb[3]
    cdef double va[3]
    cdef double vrel[3]
    cdef double f[3]
    cdef double d2, rr, dist, dsum, gap, r_i, r_j, ovl, meff, rstar, fnm, eel, dis
    cdef const double* wa
    cdef const double* wb
    s.act[k] = 0
    dsum = s.mv[i] + s.mv[j]
    if (s.reuse & REUSE_GAPS) and s.prefilter and dsum < s.gsk[k]:
        s.stg[k] = ST_GAP
        s.ft[3 * k] = 0.0
        s.ft[3 * k + 1] = 0.0
        s.ft[3 * k + 2] = 0.0
        s.ov[k] = 0.0
        return
    for a in range(3):
        xi[a] = s.x[3 * i + a]
        xj[a] = s.x[3 * j + a]
        d[a] = xj[a] - xi[a]
    d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    rr = s.rad[i] + s.rad[j]
    gap = -1.0
    ovl = 0.0
    if d2 >= rr * rr:
        s.stg[k] = ST_SPHERE
        gap = sqrt(d2) - rr
    else:
        # contact_sphere_sphere of dem._contact, inline (xg = x for spheres)
        r_i = s.shape[8 * i]
        r_j = s.shape[8 * j]
        dist = sqrt(d2)
        if not (dist > 0.0):
            c[0] = 1.0
            c[1] = 0.0
            c[2] = 0.0
        else:
            c[0] = d[0] / dist
            c[1] = d[1] / dist
            c[2] = d[2] / dist
        ovl = r_i + r_j - dist
        s.nsc[k] = 0
        if ovl > 0.0:
            s.stg[k] = ST_NARROW_HIT
        else:
            s.stg[k] = ST_NARROW_SEP
            gap = -ovl
    if gap > 0.0 and (s.reuse & REUSE_GAPS):
        s.gsk[k] = dsum + gap * (1.0 - 1e-9) - 1e-10 * rr
    else:
        s.gsk[k] = -1.0
    if not (ovl > 0.0):
        s.ft[3 * k] = 0.0
        s.ft[3 * k + 1] = 0.0
        s.ft[3 * k + 2] = 0.0
        s.ov[k] = 0.0
        s.rst[k] = 0.0
        return
    pid = s.mat[i] * s.nmat + s.mat[j]
    meff = s.m[i] * s.m[j] / (s.m[i] + s.m[j])
    wa = &s.w[3 * i]
    wb = &s.w[3 * j]
    for a in range(3):
        p[a] = 0.5 * ((xi[a] + r_i * c[a]) + (xj[a] - r_j * c[a]))
        ra[a] = p[a] - xi[a]
        rb[a] = p[a] - xj[a]
    _cross(wa, ra, va)
    _cross(wb, rb, vrel)
    for a in range(3):
        va[a] += s.v[3 * i + a]
        vrel[a] += s.v[3 * j + a] - va[a]
    rstar = 0.0
    if s.model == 1:
        # the same history as the general path keeps (R* of the contact; exact and constant for two spheres)
        rstar = r_i * r_j / (r_i + r_j)
        s.rst[k] = rstar
    if s.friction:
        rotate_spring(&s.ft[3 * k], c, wa, wb, s.dt, s.twist)
    contact_law(s.model, s.friction, s.dt, ovl, c, vrel, meff, rstar, s.p_kn[pid], s.p_kt[pid],
                s.p_mu[pid], s.p_damp[pid], s.p_estar[pid], s.p_gstar[pid], &s.ft[3 * k], f, &fnm, &eel, &dis)
    s.act[k] = 1
    s.ov[k] = ovl
    s.fnm[k] = fnm
    s.eel[k] = eel
    s.cdis[k] = dis
    for a in range(3):
        s.cf[3 * k + a] = f[a]
        s.cp[3 * k + a] = p[a]
        s.cn[3 * k + a] = c[a]
    _cross(ra, f, &s.ta[3 * k])
    for a in range(3):
        s.ta[3 * k + a] = -s.ta[3 * k + a]
    _cross(rb, f, &s.tb[3 * k])


cdef void contact_one(Sys* s, int k) noexcept nogil:
    cdef int i = s.ci[k]
    cdef int j = s.cj[k]
    cdef int kind = s.ck[k]
    cdef int hit = 0
    cdef int stage = ST_NONE
    cdef int a, mi, mj, pid
    cdef double d[3]
    cdef double p[3]
    cdef double ra[3]
    cdef double rb[3]
    cdef double va[3]
    cdef double vb[3]
    cdef double vrel[3]
    cdef double wz[3]
    cdef double nb[3]
    cdef double f[3]
    cdef double d2, rr, dist, meff, rstar, r_a, r_b, fnm, eel, dis, dsum, gap
    cdef const double* wb
    cdef ContactResult res
    cdef WarmInfo warm
    if kind == KIND_PAIR and s.sph[i] and s.sph[j]:
        sphere_pair_one(s, k, i, j)
        return
    wz[0] = 0.0
    wz[1] = 0.0
    wz[2] = 0.0
    wb = wz
    mj = 0
    meff = 0.0
    d2 = 0.0
    rr = 0.0
    s.act[k] = 0
    if kind == KIND_PAIR:
        dsum = s.mv[i] + s.mv[j]
        gap = -1.0
        if (s.reuse & REUSE_GAPS) and s.prefilter and dsum < s.gsk[k]:
            # separated at an earlier evaluation by a proved gap larger than the motion of both bodies since
            s.stg[k] = ST_GAP
            s.ft[3 * k] = 0.0
            s.ft[3 * k + 1] = 0.0
            s.ft[3 * k + 2] = 0.0
            s.ov[k] = 0.0
            s.rst[k] = 0.0
            return
        for a in range(3):
            d[a] = s.x[3 * j + a] - s.x[3 * i + a]
        d2 = _dot(d, d)
        rr = s.rad[i] + s.rad[j]
        if d2 >= rr * rr:
            stage = ST_SPHERE
            gap = sqrt(d2) - rr
        elif s.sph[i] and s.sph[j]:
            hit = contact_sphere_sphere(s.shape[8 * i], &s.xg[3 * i], s.shape[8 * j], &s.xg[3 * j], &res)
            s.nsc[k] = 0
            stage = ST_NARROW_HIT if hit else ST_NARROW_SEP
            if not hit:
                gap = -res.overlap
        # (the rejections are skipped for pairs in contact at the last evaluation: they almost never separate
        # within a step, and the narrow phase decides them exactly anyway). Order by measured payoff: the bound
        # along the cached separating direction (~100 instructions) first: it takes 11% of the rejections
        # the oriented boxes (~330 instructions) made when they ran first; then the boxes, the centre-direction bound and
        # the exact cached direction (2 support calls).
        elif s.prefilter and s.hc[k] and s.stg[k] != ST_NARROW_HIT and _set(&gap, bound_gap(
                s, i, j, &s.ncache[3 * k])) > 1e-12 * rr:
            stage = ST_BOUND
            # the bound shapes lie in the boxes, whose points move up to kap times the motion bound: with the gap
            # divided by kap, the same test still rejects whenever the skip holds (bit-identical skips)
            gap = gap / (s.kap[i] if s.kap[i] > s.kap[j] else s.kap[j])
        elif s.prefilter and s.stg[k] != ST_NARROW_HIT and _set(&gap, obb_gap(
                &s.obc[3 * i], &s.rot[9 * i], &s.obh[3 * i], &s.obc[3 * j], &s.rot[9 * j], &s.obh[3 * j])) > 0.0:
            stage = ST_OBB
            gap = gap / (s.kap[i] if s.kap[i] > s.kap[j] else s.kap[j])
        elif s.prefilter and s.stg[k] != ST_NARROW_HIT and _set(&gap, bound_gap(s, i, j, d)) > 1e-12 * rr:
            # the centre line changes from step to step. A pair without a cached direction keeps it as its cached
            # separating direction, so that the next evaluation tests the same direction first and the skip stays
            # bit-identical; a pair with one keeps that (it is what a later narrow phase starts from) and gets no
            # skip from this stage
            stage = ST_BOUND
            if s.hc[k]:
                gap = -1.0
            else:
                dist = sqrt(d2)
                for a in range(3):
                    s.ncache[3 * k + a] = d[a] / dist
                s.hc[k] = 1
                gap = gap / (s.kap[i] if s.kap[i] > s.kap[j] else s.kap[j])
        elif (s.prefilter and s.hc[k] and s.stg[k] != ST_NARROW_HIT
              and _set(&gap, direction_gap(&s.bod[i], &s.bod[j], &s.ncache[3 * k])) > 1e-12 * rr):
            stage = ST_SEP
        else:
            gap = -1.0
            warm.known_overlap = 0
            warm.skip_global = 0
            warm.f_max = 0.0
            if s.reuse and s.stg[k] == ST_NARROW_HIT:
                # persistent contact: its certificate holds while the motion since stays below its depth; the
                # depth along the warm normal can have grown by at most the motion since the last evaluation
                warm.known_overlap = 1 if ((s.reuse & REUSE_CERTS) and dsum < s.cth[k]) else 0
                warm.f_max = s.ov[k] + (dsum - s.dlast[k]) + 1e-12 * rr
                warm.skip_global = 1 if ((s.reuse & REUSE_SEARCHES) and s.dgl[k] >= 0.0
                                         and 2.0 * (dsum - s.dgl[k]) <= GLOBAL_TOL * s.ov[k]) else 0
            hit = contact_bodies_warm(&s.bod[i], &s.bod[j], &s.ncache[3 * k], s.hc[k], &s.tol, &warm, &res)
            s.hc[k] = 1
            s.nsc[k] = res.support_calls
            stage = ST_NARROW_HIT if hit and res.overlap > 0.0 else ST_NARROW_SEP
            if stage == ST_NARROW_HIT:
                if warm.eta > 0.0:
                    s.cth[k] = dsum + warm.eta
                elif not warm.reused:
                    s.cth[k] = -1.0
                s.dlast[k] = dsum
                if warm.global_done:
                    s.dgl[k] = dsum
                elif not warm.skip_global:
                    s.dgl[k] = -1.0
                # (counted in compute_forces from the per-slot flags)
                s.wfl[k] = warm.reused + 2 * warm.global_skipped + 4 * warm.global_done
            else:
                s.cth[k] = -1.0
                s.dgl[k] = -1.0
                if res.overlap < 0.0:
                    gap = -res.overlap
        if stage != ST_NARROW_HIT:
            # a proved gap (any rejection stage): skip the pair until the bodies may have closed it. Margins:
            # 1e-9 relative and 1e-10 of the pair's size (rounding, and the 1e-12 tolerances of the tests, which
            # must still reject while the skip holds)
            s.gsk[k] = (dsum + gap * (1.0 - 1e-9) - 1e-10 * rr) if ((s.reuse & REUSE_GAPS) and gap > 0.0) else -1.0
        else:
            s.gsk[k] = -1.0
        if hit and res.overlap > 0.0:
            mj = s.mat[j]
            for a in range(3):
                vb[a] = s.v[3 * j + a]
            wb = &s.w[3 * j]
            meff = s.m[i] * s.m[j] / (s.m[i] + s.m[j])
        else:
            hit = 0
    elif kind == KIND_PLANE:
        for a in range(3):
            d[a] = s.x[3 * i + a] - s.pl_p[3 * j + a]
        dist = _dot(d, &s.pl_n[3 * j])
        if dist >= s.rad[i]:
            stage = ST_SPHERE
        elif s.prefilter and not s.sph[i] and _obb_above_plane(s, i, &s.pl_p[3 * j], &s.pl_n[3 * j]):
            stage = ST_OBB
        else:
            if s.sph[i]:
                for a in range(3):
                    d[a] = s.xg[3 * i + a] - s.pl_p[3 * j + a]
                dist = _dot(d, &s.pl_n[3 * j])
                res.overlap = s.shape[8 * i] - dist
                for a in range(3):
                    res.normal[a] = -s.pl_n[3 * j + a]
                    res.point_a[a] = s.xg[3 * i + a] - s.shape[8 * i] * s.pl_n[3 * j + a]
                    res.point_b[a] = s.xg[3 * i + a] - dist * s.pl_n[3 * j + a]
                hit = res.overlap > 0.0
            else:
                hit = contact_pse_plane(&s.shape[8 * i], &s.xg[3 * i], &s.qs[4 * i], &s.pl_p[3 * j],
                                        &s.pl_n[3 * j], &res)
            stage = ST_NARROW_HIT if hit and res.overlap > 0.0 else ST_NARROW_SEP
        if hit and res.overlap > 0.0:
            mj = s.pl_mat[j]
            for a in range(3):
                vb[a] = s.pl_v[3 * j + a]
            meff = s.m[i]
        else:
            hit = 0
    else:
        # cheap rejection by the triangle plane
        _tri_normal(&s.tri[9 * j], nb)
        for a in range(3):
            d[a] = s.x[3 * i + a] - s.tri[9 * j + a]
        dist = fabs(_dot(d, nb))
        if dist >= s.rad[i]:
            stage = ST_SPHERE
        else:
            hit = contact_pse_triangle(&s.shape[8 * i], &s.xg[3 * i], &s.qs[4 * i], &s.tri[9 * j], &s.tol, &res)
            stage = ST_NARROW_HIT if hit and res.overlap > 0.0 else ST_NARROW_SEP
        if hit and res.overlap > 0.0:
            mj = s.tri_mat[j]
            for a in range(3):
                vb[a] = s.tri_v[3 * j + a]
            meff = s.m[i]
        else:
            hit = 0
    s.stg[k] = stage
    if not hit:
        s.ft[3 * k] = 0.0
        s.ft[3 * k + 1] = 0.0
        s.ft[3 * k + 2] = 0.0
        s.ov[k] = 0.0
        s.rst[k] = 0.0
        return
    mi = s.mat[i]
    pid = mi * s.nmat + mj
    for a in range(3):
        p[a] = 0.5 * (res.point_a[a] + res.point_b[a])
        ra[a] = p[a] - s.x[3 * i + a]
    _cross(&s.w[3 * i], ra, va)
    for a in range(3):
        va[a] += s.v[3 * i + a]
    if kind == KIND_PAIR:
        for a in range(3):
            rb[a] = p[a] - s.x[3 * j + a]
        _cross(wb, rb, vrel)
        for a in range(3):
            vrel[a] += vb[a] - va[a]
    else:
        for a in range(3):
            vrel[a] = vb[a] - va[a]
    # equivalent curvature radius (Hertz only), frozen at first touch: the force kh(R*) d^1.5 is then the gradient of
    # the reported elastic energy 0.4 kh d^2.5 for the whole contact (a radius re-evaluated at every step at the
    # moving contact point makes the law non-conservative on PSEs: +2.6% energy at eps 0.5, +48% at 1.9)
    rstar = s.rst[k]
    if s.model == 1 and not (rstar > 0.0):
        if s.sph[i]:
            r_a = s.shape[8 * i]
        else:
            r_a = gauss_radius(&s.shape[8 * i], &s.qs[4 * i], res.normal, s.rad[i])
        if kind == KIND_PAIR:
            if s.sph[j]:
                r_b = s.shape[8 * j]
            else:
                for a in range(3):
                    nb[a] = -res.normal[a]
                r_b = gauss_radius(&s.shape[8 * j], &s.qs[4 * j], nb, s.rad[j])
            rstar = r_a * r_b / (r_a + r_b)
        else:
            rstar = r_a
        s.rst[k] = rstar
    if s.friction:
        rotate_spring(&s.ft[3 * k], res.normal, &s.w[3 * i], wb, s.dt, s.twist)
    contact_law(s.model, s.friction, s.dt, res.overlap, res.normal, vrel, meff, rstar, s.p_kn[pid], s.p_kt[pid],
                s.p_mu[pid], s.p_damp[pid], s.p_estar[pid], s.p_gstar[pid], &s.ft[3 * k], f, &fnm, &eel, &dis)
    s.act[k] = 1
    s.ov[k] = res.overlap
    s.fnm[k] = fnm
    s.eel[k] = eel
    s.cdis[k] = dis
    for a in range(3):
        s.cf[3 * k + a] = f[a]
        s.cp[3 * k + a] = p[a]
        s.cn[3 * k + a] = res.normal[a]
    # torques: on A from -f at p, on B from f at p
    _cross(ra, f, &s.ta[3 * k])
    for a in range(3):
        s.ta[3 * k + a] = -s.ta[3 * k + a]
    if kind == KIND_PAIR:
        _cross(rb, f, &s.tb[3 * k])


# ----------------------------------------------------------------------------------------------- broad phase
cdef struct Buf:
    int n
    int cap
    int* i
    int* j
    int* k


cdef int _buf_push(Buf* b, int i, int j, int kind) noexcept nogil:
    cdef int newcap
    if b.n == b.cap:
        newcap = 2 * b.cap + 64
        b.i = <int*> realloc(b.i, newcap * sizeof(int))
        b.j = <int*> realloc(b.j, newcap * sizeof(int))
        b.k = <int*> realloc(b.k, newcap * sizeof(int))
        if b.i == NULL or b.j == NULL or b.k == NULL:
            return -1
        b.cap = newcap
    b.i[b.n] = i
    b.j[b.n] = j
    b.k[b.n] = kind
    b.n += 1
    return 0


cdef int _candidates(Sys* s, Buf* b) noexcept nogil:
    """All (kind, i, j) candidates sorted by kind, then i, then j."""
    cdef int n = s.n
    cdef double lo[3]
    cdef double hi[3]
    cdef double rmax = 0.0
    cdef double cs, rr, d2, dx, dy, dz, dist, skin = s.skin
    cdef long nx, ny, nz, ncell, cx, cy, cz, c, cc, ix, iy, iz
    cdef int i, j, a, t, start, first, u, tmp
    cdef long* cell_of
    cdef long* head
    cdef int* order
    cdef double tlo, thi, xa
    b.n = 0
    if n > 1:
        for a in range(3):
            lo[a] = s.x[a]
            hi[a] = s.x[a]
        for i in range(n):
            if s.rad[i] > rmax:
                rmax = s.rad[i]
            for a in range(3):
                if s.x[3 * i + a] < lo[a]:
                    lo[a] = s.x[3 * i + a]
                if s.x[3 * i + a] > hi[a]:
                    hi[a] = s.x[3 * i + a]
        cs = 2.0 * rmax + skin
        while True:
            nx = <long> floor((hi[0] - lo[0]) / cs) + 1
            ny = <long> floor((hi[1] - lo[1]) / cs) + 1
            nz = <long> floor((hi[2] - lo[2]) / cs) + 1
            if nx * ny * nz <= 4 * n + 64:
                break
            cs *= 1.26
        ncell = nx * ny * nz
        cell_of = <long*> malloc(n * sizeof(long))
        head = <long*> malloc((ncell + 1) * sizeof(long))
        order = <int*> malloc(n * sizeof(int))
        if cell_of == NULL or head == NULL or order == NULL:
            free(cell_of)
            free(head)
            free(order)
            return -1
        memset(head, 0, (ncell + 1) * sizeof(long))
        for i in range(n):
            cx = <long> floor((s.x[3 * i] - lo[0]) / cs)
            cy = <long> floor((s.x[3 * i + 1] - lo[1]) / cs)
            cz = <long> floor((s.x[3 * i + 2] - lo[2]) / cs)
            if cx >= nx:
                cx = nx - 1
            if cy >= ny:
                cy = ny - 1
            if cz >= nz:
                cz = nz - 1
            cell_of[i] = (cz * ny + cy) * nx + cx
            head[cell_of[i] + 1] += 1
        for c in range(ncell):
            head[c + 1] += head[c]
        # stable counting sort (particles inside a cell in increasing index)
        for i in range(n):
            order[head[cell_of[i]]] = i
            head[cell_of[i]] += 1
        for c in range(ncell, 0, -1):
            head[c] = head[c - 1]
        head[0] = 0
        for i in range(n):
            c = cell_of[i]
            cz = c // (nx * ny)
            cy = (c // nx) % ny
            cx = c % nx
            first = b.n
            for iz in range(cz - 1, cz + 2):
                if iz < 0 or iz >= nz:
                    continue
                for iy in range(cy - 1, cy + 2):
                    if iy < 0 or iy >= ny:
                        continue
                    for ix in range(cx - 1, cx + 2):
                        if ix < 0 or ix >= nx:
                            continue
                        cc = (iz * ny + iy) * nx + ix
                        for t in range(head[cc], head[cc + 1]):
                            j = order[t]
                            if j <= i:
                                continue
                            dx = s.x[3 * j] - s.x[3 * i]
                            dy = s.x[3 * j + 1] - s.x[3 * i + 1]
                            dz = s.x[3 * j + 2] - s.x[3 * i + 2]
                            d2 = dx * dx + dy * dy + dz * dz
                            rr = s.rad[i] + s.rad[j] + skin
                            if d2 < rr * rr:
                                if _buf_push(b, i, j, KIND_PAIR) < 0:
                                    free(cell_of)
                                    free(head)
                                    free(order)
                                    return -1
            # insertion sort of this particle's partners
            for t in range(first + 1, b.n):
                tmp = b.j[t]
                u = t - 1
                while u >= first and b.j[u] > tmp:
                    b.j[u + 1] = b.j[u]
                    u -= 1
                b.j[u + 1] = tmp
        free(cell_of)
        free(head)
        free(order)
    # planes
    if s.npl > 0:
        for i in range(n):
            for j in range(s.npl):
                dist = ((s.x[3 * i] - s.pl_p[3 * j]) * s.pl_n[3 * j]
                        + (s.x[3 * i + 1] - s.pl_p[3 * j + 1]) * s.pl_n[3 * j + 1]
                        + (s.x[3 * i + 2] - s.pl_p[3 * j + 2]) * s.pl_n[3 * j + 2])
                if dist < s.rad[i] + skin:
                    if _buf_push(b, i, j, KIND_PLANE) < 0:
                        return -1
    # triangles: expanded bounding box test
    if s.ntri > 0:
        for i in range(n):
            rr = s.rad[i] + skin
            for j in range(s.ntri):
                u = 1
                for a in range(3):
                    tlo = s.tri[9 * j + a]
                    thi = tlo
                    for t in range(1, 3):
                        xa = s.tri[9 * j + 3 * t + a]
                        if xa < tlo:
                            tlo = xa
                        if xa > thi:
                            thi = xa
                    if s.x[3 * i + a] < tlo - rr or s.x[3 * i + a] > thi + rr:
                        u = 0
                        break
                if u:
                    if _buf_push(b, i, j, KIND_TRI) < 0:
                        return -1
    return 0


cdef inline int _cmp(int ka, int ia, int ja, int kb, int ib, int jb) noexcept nogil:
    if ka != kb:
        return -1 if ka < kb else 1
    if ia != ib:
        return -1 if ia < ib else 1
    if ja != jb:
        return -1 if ja < jb else 1
    return 0


cdef int _ensure_cap(Sys* s, int cap) noexcept nogil:
    if cap <= s.cap:
        return 0
    cap = cap + cap // 2 + 64
    s.ci = <int*> realloc(s.ci, cap * sizeof(int))
    s.cj = <int*> realloc(s.cj, cap * sizeof(int))
    s.ck = <int*> realloc(s.ck, cap * sizeof(int))
    s.hc = <int*> realloc(s.hc, cap * sizeof(int))
    s.act = <int*> realloc(s.act, cap * sizeof(int))
    s.ft = <double*> realloc(s.ft, 3 * cap * sizeof(double))
    s.ncache = <double*> realloc(s.ncache, 3 * cap * sizeof(double))
    s.ov = <double*> realloc(s.ov, cap * sizeof(double))
    s.cf = <double*> realloc(s.cf, 3 * cap * sizeof(double))
    s.cp = <double*> realloc(s.cp, 3 * cap * sizeof(double))
    s.cn = <double*> realloc(s.cn, 3 * cap * sizeof(double))
    s.ta = <double*> realloc(s.ta, 3 * cap * sizeof(double))
    s.tb = <double*> realloc(s.tb, 3 * cap * sizeof(double))
    s.eel = <double*> realloc(s.eel, cap * sizeof(double))
    s.cdis = <double*> realloc(s.cdis, cap * sizeof(double))
    s.fnm = <double*> realloc(s.fnm, cap * sizeof(double))
    s.stg = <int*> realloc(s.stg, cap * sizeof(int))
    s.nsc = <int*> realloc(s.nsc, cap * sizeof(int))
    s.gsk = <double*> realloc(s.gsk, cap * sizeof(double))
    s.cth = <double*> realloc(s.cth, cap * sizeof(double))
    s.dlast = <double*> realloc(s.dlast, cap * sizeof(double))
    s.dgl = <double*> realloc(s.dgl, cap * sizeof(double))
    s.wfl = <int*> realloc(s.wfl, cap * sizeof(int))
    s.rst = <double*> realloc(s.rst, cap * sizeof(double))
    if (s.rst == NULL or s.gsk == NULL or s.cth == NULL or s.dlast == NULL or s.dgl == NULL or s.wfl == NULL
            or s.stg == NULL or s.nsc == NULL or s.ci == NULL or s.cj == NULL or s.ck == NULL or s.hc == NULL or s.act == NULL
            or s.ft == NULL or s.ncache == NULL or s.ov == NULL or s.cf == NULL or s.cp == NULL or s.cn == NULL or s.ta == NULL
            or s.tb == NULL or s.eel == NULL or s.cdis == NULL or s.fnm == NULL):
        return -1
    s.cap = cap
    return 0


cdef int rebuild(Sys* s) noexcept nogil:
    """New candidate list merged with the old one (history of persisting pairs kept)."""
    cdef Buf b
    cdef int nold = s.nc
    cdef int* oi
    cdef int* oj
    cdef int* ok
    cdef int* ohc
    cdef int* ost
    cdef double* oft
    cdef double* onc
    cdef double* ors
    cdef int t, u, c, a
    b.n = 0
    b.cap = 0
    b.i = NULL
    b.j = NULL
    b.k = NULL
    if _candidates(s, &b) < 0:
        free(b.i)
        free(b.j)
        free(b.k)
        return -1
    # copy the old history
    oi = <int*> malloc((nold + 1) * sizeof(int))
    oj = <int*> malloc((nold + 1) * sizeof(int))
    ok = <int*> malloc((nold + 1) * sizeof(int))
    ohc = <int*> malloc((nold + 1) * sizeof(int))
    ost = <int*> malloc((nold + 1) * sizeof(int))
    oft = <double*> malloc((3 * nold + 1) * sizeof(double))
    onc = <double*> malloc((3 * nold + 1) * sizeof(double))
    ors = <double*> malloc((nold + 1) * sizeof(double))
    if (oi == NULL or oj == NULL or ok == NULL or ohc == NULL or ost == NULL or oft == NULL or onc == NULL
            or ors == NULL):
        return -1
    if nold > 0:
        memcpy(oi, s.ci, nold * sizeof(int))
        memcpy(oj, s.cj, nold * sizeof(int))
        memcpy(ok, s.ck, nold * sizeof(int))
        memcpy(ohc, s.hc, nold * sizeof(int))
        memcpy(ost, s.stg, nold * sizeof(int))
        memcpy(oft, s.ft, 3 * nold * sizeof(double))
        memcpy(onc, s.ncache, 3 * nold * sizeof(double))
        memcpy(ors, s.rst, nold * sizeof(double))
    if _ensure_cap(s, b.n) < 0:
        return -1
    u = 0
    for t in range(b.n):
        s.ci[t] = b.i[t]
        s.cj[t] = b.j[t]
        s.ck[t] = b.k[t]
        while u < nold and _cmp(ok[u], oi[u], oj[u], b.k[t], b.i[t], b.j[t]) < 0:
            u += 1
        if u < nold and _cmp(ok[u], oi[u], oj[u], b.k[t], b.i[t], b.j[t]) == 0:
            s.hc[t] = ohc[u]
            s.stg[t] = ost[u]
            s.rst[t] = ors[u]
            for a in range(3):
                s.ft[3 * t + a] = oft[3 * u + a]
                s.ncache[3 * t + a] = onc[3 * u + a]
        else:
            s.hc[t] = 0
            s.stg[t] = ST_NONE
            s.rst[t] = 0.0
            for a in range(3):
                s.ft[3 * t + a] = 0.0
                s.ncache[3 * t + a] = 0.0
        s.act[t] = 0
        s.gsk[t] = -1.0
        s.cth[t] = -1.0
        s.dlast[t] = 0.0
        s.dgl[t] = -1.0
        s.wfl[t] = 0
        s.nsc[t] = 0
    s.nc = b.n
    # the motion bounds restart with the new list (every proof above is dropped with them)
    for t in range(s.n):
        s.mv[t] = 0.0
    free(oi)
    free(oj)
    free(ok)
    free(ohc)
    free(ost)
    free(oft)
    free(onc)
    free(ors)
    free(b.i)
    free(b.j)
    free(b.k)
    memcpy(s.xref, s.x, 3 * s.n * sizeof(double))
    for t in range(3 * s.npl):
        s.pl_disp[t] = 0.0
    for t in range(3 * s.ntri):
        s.tri_disp[t] = 0.0
    s.nbuild += 1
    s.dirty = 0
    return 0


cdef int need_rebuild(Sys* s) noexcept nogil:
    cdef double m2 = 0.0, d2, dx, dmax, wmax2 = 0.0
    cdef int i, a
    for i in range(s.n):
        d2 = 0.0
        for a in range(3):
            dx = s.x[3 * i + a] - s.xref[3 * i + a]
            d2 += dx * dx
        if d2 > m2:
            m2 = d2
    dmax = sqrt(m2)
    if 2.0 * dmax > s.skin:
        return 1
    for i in range(s.npl + s.ntri):
        if i < s.npl:
            d2 = _dot(&s.pl_disp[3 * i], &s.pl_disp[3 * i])
        else:
            d2 = _dot(&s.tri_disp[3 * (i - s.npl)], &s.tri_disp[3 * (i - s.npl)])
        if d2 > wmax2:
            wmax2 = d2
    if dmax + sqrt(wmax2) > s.skin:
        return 1
    return 0


# ----------------------------------------------------------------------------------------------- step pieces
cdef void update_omega(Sys* s) noexcept nogil:
    cdef int i
    cdef double ii
    for i in range(s.n):
        if s.sph[i]:
            # isotropic inertia: w = L / I without the two quaternion rotations
            ii = 1.0 / s.Imom[3 * i]
            s.w[3 * i] = s.L[3 * i] * ii
            s.w[3 * i + 1] = s.L[3 * i + 1] * ii
            s.w[3 * i + 2] = s.L[3 * i + 2] * ii
        else:
            _omega(&s.q[4 * i], &s.L[3 * i], &s.Imom[3 * i], &s.w[3 * i])


cdef void update_geometry(Sys* s) noexcept nogil:
    """Once per step and particle: angular velocity, shape-frame quaternion and rotation matrix, geometric centre
    and the world centre of the oriented bounding box (nothing is recomputed per pair)."""
    cdef int i, a
    cdef double o[3]
    cdef double* R
    cdef const double* sh
    cdef double ii
    for i in range(s.n):
        R = &s.rot[9 * i]
        if s.sph[i]:
            ii = 1.0 / s.Imom[3 * i]
            s.w[3 * i] = s.L[3 * i] * ii
            s.w[3 * i + 1] = s.L[3 * i + 1] * ii
            s.w[3 * i + 2] = s.L[3 * i + 2] * ii
            # spheres: the orientation is irrelevant to every geometric test (cube box, isotropic support), so the
            # frame stays the identity set at engine creation and the body (prepared there) only moves
            for a in range(3):
                s.xg[3 * i + a] = s.x[3 * i + a]
                s.obc[3 * i + a] = s.x[3 * i + a]
                s.bod[i].pos[a] = s.x[3 * i + a]
            s.qs[4 * i] = s.q[4 * i]
            s.qs[4 * i + 1] = s.q[4 * i + 1]
            s.qs[4 * i + 2] = s.q[4 * i + 2]
            s.qs[4 * i + 3] = s.q[4 * i + 3]
            continue
        else:
            _omega(&s.q[4 * i], &s.L[3 * i], &s.Imom[3 * i], &s.w[3 * i])
            quat_rotate(&s.q[4 * i], &s.offp[3 * i], o)
            for a in range(3):
                s.xg[3 * i + a] = s.x[3 * i + a] + o[a]
            _qmul(&s.q[4 * i], &s.qrt[4 * i], &s.qs[4 * i])
            quat_matrix(&s.qs[4 * i], R)
        # box centre in the shape frame: midpoints of [-r-, r+] per axis
        sh = &s.shape[8 * i]
        o[0] = 0.5 * (sh[0] - sh[1])
        o[1] = 0.5 * (sh[2] - sh[3])
        o[2] = 0.5 * (sh[4] - sh[5])
        for a in range(3):
            s.obc[3 * i + a] = s.xg[3 * i + a] + R[3 * a] * o[0] + R[3 * a + 1] * o[1] + R[3 * a + 2] * o[2]
        # the body's shape constants were prepared once at engine creation: only the pose changes
        pose_body(&s.bod[i], &s.xg[3 * i], R)


cdef int _duplicate_facet_contact(Sys* s, int k) noexcept nogil:
    """1 when an earlier active facet contact of the same particle has the same normal and contact point."""
    cdef int u = k - 1
    cdef int i = s.ci[k]
    cdef double d2, tol2, dn
    cdef int a
    tol2 = (1e-6 * s.rad[i]) * (1e-6 * s.rad[i]) + 1e-30
    while u >= 0 and s.ck[u] == KIND_TRI and s.ci[u] == i:
        if s.act[u]:
            dn = _dot(&s.cn[3 * u], &s.cn[3 * k])
            d2 = 0.0
            for a in range(3):
                d2 += (s.cp[3 * u + a] - s.cp[3 * k + a]) * (s.cp[3 * u + a] - s.cp[3 * k + a])
            if dn > 1.0 - 1e-9 and d2 < tol2:
                return 1
        u -= 1
    return 0


cdef int compute_forces(Sys* s) noexcept nogil:
    cdef int i, k, a, j
    cdef double t0, t1, f, vv, diss = 0.0
    t0 = _now()
    if s.dirty or s.nbuild == 0 or need_rebuild(s):
        if rebuild(s) < 0:
            return -1
    t1 = _now()
    s.t_broad += t1 - t0
    for i in range(s.n):
        for a in range(3):
            s.F[3 * i + a] = s.m[i] * s.g[a]
            s.T[3 * i + a] = 0.0
    for j in range(3 * s.npl):
        s.pl_F[j] = 0.0
    for j in range(3 * s.ntri):
        s.tri_F[j] = 0.0
    if s.nthreads > 1:
        for k in prange(s.nc, nogil=True, num_threads=s.nthreads, schedule="dynamic", chunksize=64):
            contact_one(s, k)
    else:
        for k in range(s.nc):
            contact_one(s, k)
    for k in range(s.nc):
        s.cnt[(0 if s.ck[k] == KIND_PAIR else NSTAGE) + s.stg[k]] += 1
        if s.ck[k] == KIND_PAIR and (s.stg[k] == ST_NARROW_SEP or s.stg[k] == ST_NARROW_HIT) and not (
                s.sph[s.ci[k]] and s.sph[s.cj[k]]):
            # support calls of the PSE narrow phase: [separated, contact]
            s.ncalls[s.stg[k] - ST_NARROW_SEP] += s.nsc[k]
            if s.stg[k] == ST_NARROW_HIT:
                if s.wfl[k] & 1:
                    s.nreuse[0] += 1
                if s.wfl[k] & 2:
                    s.nreuse[1] += 1
                if s.wfl[k] & 4:
                    s.nreuse[2] += 1
        if not s.act[k]:
            continue
        i = s.ci[k]
        j = s.cj[k]
        if s.ck[k] == KIND_TRI and _duplicate_facet_contact(s, k):
            # the same contact reported by two facets sharing an edge or a vertex: count it once
            s.act[k] = 0
            s.ft[3 * k] = 0.0
            s.ft[3 * k + 1] = 0.0
            s.ft[3 * k + 2] = 0.0
            s.rst[k] = 0.0
            continue
        diss += s.cdis[k]
        for a in range(3):
            s.F[3 * i + a] -= s.cf[3 * k + a]
            s.T[3 * i + a] += s.ta[3 * k + a]
        if s.ck[k] == KIND_PAIR:
            for a in range(3):
                s.F[3 * j + a] += s.cf[3 * k + a]
                s.T[3 * j + a] += s.tb[3 * k + a]
        elif s.ck[k] == KIND_PLANE:
            for a in range(3):
                s.pl_F[3 * j + a] += s.cf[3 * k + a]
        else:
            for a in range(3):
                s.tri_F[3 * j + a] += s.cf[3 * k + a]
    if s.use_local:
        for i in range(s.n):
            for a in range(3):
                f = s.F[3 * i + a]
                vv = s.v[3 * i + a]
                if vv > 0.0:
                    s.F[3 * i + a] = f - s.lam * fabs(f)
                elif vv < 0.0:
                    s.F[3 * i + a] = f + s.lam * fabs(f)
                diss += s.lam * fabs(f) * fabs(vv) * s.dt
                f = s.T[3 * i + a]
                vv = s.w[3 * i + a]
                if vv > 0.0:
                    s.T[3 * i + a] = f - s.lam * fabs(f)
                elif vv < 0.0:
                    s.T[3 * i + a] = f + s.lam * fabs(f)
                diss += s.lam * fabs(f) * fabs(vv) * s.dt
    s.diss += diss
    s.t_contact += _now() - t1
    s.forces_valid = 1
    return 0


cdef inline double _rot_vec_norm(const double* a, const double* b) noexcept nogil:
    """|vector part of conj(a) b| = |sin(theta / 2)| of the rotation taking unit quaternion a to b."""
    cdef double x = a[0] * b[1] - a[1] * b[0] - a[2] * b[3] + a[3] * b[2]
    cdef double y = a[0] * b[2] + a[1] * b[3] - a[2] * b[0] - a[3] * b[1]
    cdef double z = a[0] * b[3] - a[1] * b[2] + a[2] * b[1] - a[3] * b[0]
    return sqrt(x * x + y * y + z * z)


cdef void kick(Sys* s) noexcept nogil:
    cdef int i, a
    cdef double h = 0.5 * s.dt
    for i in range(s.n):
        for a in range(3):
            s.v[3 * i + a] += s.F[3 * i + a] * s.im[i] * h
            s.L[3 * i + a] += s.T[3 * i + a] * h


cdef void drift(Sys* s) noexcept nogil:
    cdef int i, a
    cdef double dt = s.dt
    cdef double pw = 0.0
    cdef double q0[4]
    cdef double sn, vv
    for i in range(s.n):
        for a in range(3):
            s.x[3 * i + a] += s.v[3 * i + a] * dt
        if s.sph[i]:
            sphere_drift(&s.q[4 * i], &s.L[3 * i], s.Imom[3 * i], dt)
        else:
            q0[0] = s.q[4 * i]
            q0[1] = s.q[4 * i + 1]
            q0[2] = s.q[4 * i + 2]
            q0[3] = s.q[4 * i + 3]
            rot_drift(&s.q[4 * i], &s.L[3 * i], &s.Imom[3 * i], dt)
        if s.reuse:
            # motion bound of every point of the body: |v| dt for the mass centre, plus the chord 2 R sin(theta/2)
            # of the rotation (theta/2 from the vector part of conj(q0) q, R the bounding radius about the mass
            # centre; spheres: rotation moves no point of the set), plus rounding of the positions
            vv = sqrt(_dot(&s.v[3 * i], &s.v[3 * i])) * dt
            sn = 0.0
            if not s.sph[i]:
                sn = _rot_vec_norm(q0, &s.q[4 * i])
            s.mv[i] += (vv + 2.0 * s.rad[i] * sn) * (1.0 + 1e-9) + 1e-15 * (
                fabs(s.x[3 * i]) + fabs(s.x[3 * i + 1]) + fabs(s.x[3 * i + 2]) + s.rad[i])
    for i in range(s.npl):
        pw += _dot(&s.pl_F[3 * i], &s.pl_v[3 * i])
        for a in range(3):
            s.pl_p[3 * i + a] += s.pl_v[3 * i + a] * dt
            s.pl_disp[3 * i + a] += s.pl_v[3 * i + a] * dt
    for i in range(s.ntri):
        pw += _dot(&s.tri_F[3 * i], &s.tri_v[3 * i])
        for a in range(3):
            s.tri[9 * i + a] += s.tri_v[3 * i + a] * dt
            s.tri[9 * i + 3 + a] += s.tri_v[3 * i + a] * dt
            s.tri[9 * i + 6 + a] += s.tri_v[3 * i + a] * dt
            s.tri_disp[3 * i + a] += s.tri_v[3 * i + a] * dt
    # work done on the particles by moving walls (force on the wall is -force on the particles)
    s.wall_work -= pw * dt


cdef int step(Sys* s) noexcept nogil:
    """One kick-drift-kick step. Velocity-dependent forces (dashpots, friction, local damping) are evaluated
    with the velocities predicted at the force time, ``v_half + F_old dt / 2m`` (second order)."""
    cdef double t0
    cdef int i, a
    cdef double h = 0.5 * s.dt
    if not s.forces_valid:
        update_geometry(s)
        if compute_forces(s) < 0:
            return -1
    t0 = _now()
    kick(s)
    drift(s)
    for i in range(3 * s.n):
        s.vh[i] = s.v[i]
        s.Lh[i] = s.L[i]
    kick(s)
    update_geometry(s)
    s.t_integrate += _now() - t0
    if compute_forces(s) < 0:
        return -1
    t0 = _now()
    for i in range(s.n):
        for a in range(3):
            s.v[3 * i + a] = s.vh[3 * i + a] + s.F[3 * i + a] * s.im[i] * h
            s.L[3 * i + a] = s.Lh[3 * i + a] + s.T[3 * i + a] * h
    update_omega(s)
    s.t_integrate += _now() - t0
    s.step += 1
    s.time = s.step * s.dt
    return 0


# ----------------------------------------------------------------------------------------------- Python wrapper
cdef double* _ptr(cnp.ndarray a):
    if a is None or a.size == 0:
        return NULL
    return <double*> cnp.PyArray_DATA(a)


cdef int* _iptr(cnp.ndarray a):
    if a is None or a.size == 0:
        return NULL
    return <int*> cnp.PyArray_DATA(a)


def _f64(a, shape):
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"array of shape {a.shape}, expected {shape}")
    return a


def _i32(a, shape):
    a = np.ascontiguousarray(a, dtype=np.int32)
    if a.shape != shape:
        raise ValueError(f"array of shape {a.shape}, expected {shape}")
    return a


def ellipsoid_scale(eps1, eps2):
    """Smallest s such that the unit PSE octant {(a^(2/e1) + b^(2/e1))^(e1/e2) + c^(2/e2) <= 1, a, b, c >= 0}
    lies in the ball of radius s, i.e. the PSE lies in its octant ellipsoid scaled by s (closed form, Lagrange).

    a^2 + b^2 <= k rho^2 with rho = (a^(2/e1) + b^(2/e1))^(e1/2), k = max(1, 2^(1 - e1)); then the maximum of
    k rho^2 + c^2 on rho^p + c^p = 1 (p = 2/e2) is max(1, k) for p <= 2, else also the interior stationary point
    c = rho k^(1/(2-p)), rho^p (1 + k^(p/(2-p))) = 1.
    """
    e1 = np.asarray(eps1, dtype=np.float64)
    e2 = np.asarray(eps2, dtype=np.float64)
    if np.any(~(e1 > 0)) or np.any(~(e1 < 2)) or np.any(~(e2 > 0)) or np.any(~(e2 < 2)):
        raise ValueError("eps1, eps2 must lie in (0, 2)")
    k2 = np.maximum(1.0, 2.0 ** (1.0 - e1))
    p = 2.0 / e2
    best = np.maximum(1.0, k2)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inner = p > 2.0 + 1e-12
        ex = np.where(inner, 1.0 / (2.0 - p), 0.0)
        rho = np.where(inner, (1.0 + k2 ** (p * ex)) ** (-1.0 / p), 0.0)
        val = np.where(inner, rho ** 2 * (k2 + k2 ** (2.0 * ex)), 0.0)
    best = np.maximum(best, np.nan_to_num(val, nan=0.0))
    return np.sqrt(best)


cdef class Engine:
    """Owner of the compiled state. Constructed by :class:`dem.Simulation`; arrays are shared with it.

    Parameters are dictionaries of NumPy arrays (see ``Simulation._build_engine``); the engine keeps references to
    them and mutates them in place while stepping.
    """
    cdef Sys s
    cdef public dict arrays

    def __cinit__(self):
        memset(&self.s, 0, sizeof(Sys))

    def __init__(self, dict particles, dict tables, dict planes, dict tris, dict config):
        cdef int n = int(particles["x"].shape[0])
        cdef int nm
        cdef int i, a
        cdef double qid[4]
        arr = {}
        arr["x"] = _f64(particles["x"], (n, 3))
        arr["v"] = _f64(particles["v"], (n, 3))
        arr["L"] = _f64(particles["L"], (n, 3))
        arr["q"] = _f64(particles["q"], (n, 4))
        arr["F"] = _f64(particles.get("F", np.zeros((n, 3))), (n, 3))
        arr["T"] = _f64(particles.get("T", np.zeros((n, 3))), (n, 3))
        arr["m"] = _f64(particles["m"], (n,))
        arr["im"] = 1.0 / arr["m"]
        arr["I"] = _f64(particles["I"], (n, 3))
        arr["shape"] = _f64(particles["shape"], (n, 8))
        arr["offp"] = _f64(particles["offp"], (n, 3))
        arr["qrt"] = _f64(particles["qrt"], (n, 4))
        arr["rad"] = _f64(particles["rad"], (n,))
        arr["sph"] = _i32(particles["sph"], (n,))
        arr["mat"] = _i32(particles["mat"], (n,))
        arr["w"] = np.zeros((n, 3))
        arr["vh"] = np.zeros((n, 3))
        arr["Lh"] = np.zeros((n, 3))
        arr["xg"] = np.zeros((n, 3))
        arr["qs"] = np.zeros((n, 4))
        arr["rot"] = np.zeros((n, 9))
        arr["obc"] = np.zeros((n, 3))
        # half extents of the exact shape-frame box [-r-, r+]^3, inflated by 1e-9 relative (never reject a touch)
        sh = arr["shape"]
        arr["obh"] = np.ascontiguousarray(0.5 * (sh[:, 0:6:2] + sh[:, 1:6:2]) * (1.0 + 1e-9))
        arr["sell"] = ellipsoid_scale(sh[:, 6], sh[:, 7]) * (1.0 + 1e-9)
        # the motion bound counts rotation with the bounding radius of the grain; the corners of its box and the
        # points of its scaled octant ellipsoid (the two support bounds) sit up to |offp| + max(corner radius,
        # sell x largest half-axis) from the mass centre, so their motion is bounded by kap times the motion bound
        corner = np.maximum(np.sqrt(np.maximum(sh[:, 0], sh[:, 1]) ** 2 + np.maximum(sh[:, 2], sh[:, 3]) ** 2
                                    + np.maximum(sh[:, 4], sh[:, 5]) ** 2),
                            arr["sell"] * sh[:, :6].max(axis=1)) * (1.0 + 1e-9)
        arr["kap"] = np.maximum(1.0, (np.linalg.norm(arr["offp"], axis=1) + corner) / arr["rad"]) * (1.0 + 1e-9)
        arr["xref"] = _f64(particles.get("xref", arr["x"].copy()), (n, 3)).copy()
        arr["mv"] = np.zeros(n)
        nm = int(tables["kn"].shape[0])
        for key in ("kn", "kt", "mu", "damp", "estar", "gstar"):
            arr["p_" + key] = _f64(tables[key], (nm, nm))
        npl = int(planes["p"].shape[0])
        arr["pl_p"] = _f64(planes["p"], (npl, 3))
        arr["pl_n"] = _f64(planes["n"], (npl, 3))
        arr["pl_v"] = _f64(planes["v"], (npl, 3))
        arr["pl_mat"] = _i32(planes["mat"], (npl,))
        arr["pl_F"] = _f64(planes.get("F", np.zeros((npl, 3))), (npl, 3))
        arr["pl_disp"] = _f64(planes.get("disp", np.zeros((npl, 3))), (npl, 3)).copy()
        nt = int(tris["tri"].shape[0])
        arr["tri"] = _f64(tris["tri"], (nt, 9))
        arr["tri_v"] = _f64(tris["v"], (nt, 3))
        arr["tri_mat"] = _i32(tris["mat"], (nt,))
        arr["tri_F"] = _f64(tris.get("F", np.zeros((nt, 3))), (nt, 3))
        arr["tri_disp"] = _f64(tris.get("disp", np.zeros((nt, 3))), (nt, 3)).copy()
        self.arrays = arr
        s = &self.s
        s.n = n
        s.nmat = nm
        s.model = int(config["model"])
        s.friction = int(config["friction"])
        s.lam = float(config["local_damping"])
        s.use_local = 1 if s.lam > 0.0 else 0
        s.nthreads = max(1, int(config.get("threads", 1)))
        s.twist = int(config.get("twist", 1))
        s.dt = float(config["dt"])
        s.skin = float(config["skin"])
        g = np.asarray(config["gravity"], dtype=np.float64)
        s.g[0] = g[0]
        s.g[1] = g[1]
        s.g[2] = g[2]
        default_tolerances(&s.tol)
        for key, val in config.get("tolerances", {}).items():
            if key == "e_l":
                s.tol.e_l = val
            elif key == "e_m":
                s.tol.e_m = val
            elif key == "e_c":
                s.tol.e_c = val
            elif key == "max_iter":
                s.tol.max_iter = val
            elif key == "gjk_max_iter":
                s.tol.gjk_max_iter = val
            else:
                raise ValueError(f"unknown contact tolerance {key!r}")
        s.x = _ptr(arr["x"])
        s.v = _ptr(arr["v"])
        s.L = _ptr(arr["L"])
        s.w = _ptr(arr["w"])
        s.vh = _ptr(arr["vh"])
        s.Lh = _ptr(arr["Lh"])
        s.q = _ptr(arr["q"])
        s.F = _ptr(arr["F"])
        s.T = _ptr(arr["T"])
        s.m = _ptr(arr["m"])
        s.im = _ptr(arr["im"])
        s.Imom = _ptr(arr["I"])
        s.shape = _ptr(arr["shape"])
        s.offp = _ptr(arr["offp"])
        s.qrt = _ptr(arr["qrt"])
        s.rad = _ptr(arr["rad"])
        s.sph = _iptr(arr["sph"])
        s.mat = _iptr(arr["mat"])
        s.xg = _ptr(arr["xg"])
        s.qs = _ptr(arr["qs"])
        s.rot = _ptr(arr["rot"])
        s.obc = _ptr(arr["obc"])
        s.obh = _ptr(arr["obh"])
        s.sell = _ptr(arr["sell"])
        s.kap = _ptr(arr["kap"])
        s.prefilter = int(config.get("prefilter", 1))
        s.xref = _ptr(arr["xref"])
        s.mv = _ptr(arr["mv"])
        s.reuse = int(config.get("reuse", 7))
        s.p_kn = _ptr(arr["p_kn"])
        s.p_kt = _ptr(arr["p_kt"])
        s.p_mu = _ptr(arr["p_mu"])
        s.p_damp = _ptr(arr["p_damp"])
        s.p_estar = _ptr(arr["p_estar"])
        s.p_gstar = _ptr(arr["p_gstar"])
        s.npl = npl
        s.pl_p = _ptr(arr["pl_p"])
        s.pl_n = _ptr(arr["pl_n"])
        s.pl_v = _ptr(arr["pl_v"])
        s.pl_mat = _iptr(arr["pl_mat"])
        s.pl_F = _ptr(arr["pl_F"])
        s.pl_disp = _ptr(arr["pl_disp"])
        s.ntri = nt
        s.tri = _ptr(arr["tri"])
        s.tri_v = _ptr(arr["tri_v"])
        s.tri_mat = _iptr(arr["tri_mat"])
        s.tri_F = _ptr(arr["tri_F"])
        s.tri_disp = _ptr(arr["tri_disp"])
        s.forces_valid = int(config.get("forces_valid", 0))
        s.time = float(config.get("time", 0.0))
        s.step = int(config.get("step", 0))
        s.diss = float(config.get("dissipated", 0.0))
        s.wall_work = float(config.get("wall_work", 0.0))
        s.nbuild = int(config.get("nbuild", 0))
        s.dirty = 0
        s.bod = <Body*> malloc((n + 1) * sizeof(Body))
        qid[0] = 1.0
        qid[1] = 0.0
        qid[2] = 0.0
        qid[3] = 0.0
        if s.bod == NULL:
            raise MemoryError("cannot allocate the particle bodies")
        for i in range(n):
            # every body is prepared once here (shape constants); update_geometry only poses it. Spheres keep the
            # identity frame (update_geometry only moves them)
            init_body(&s.bod[i], &s.shape[8 * i], &s.x[3 * i], qid)
            if s.sph[i]:
                for a in range(9):
                    s.rot[9 * i + a] = 1.0 if a % 4 == 0 else 0.0
        with nogil:
            update_geometry(s)

    def __dealloc__(self):
        free(self.s.bod)
        free(self.s.ci)
        free(self.s.cj)
        free(self.s.ck)
        free(self.s.hc)
        free(self.s.act)
        free(self.s.ft)
        free(self.s.ncache)
        free(self.s.ov)
        free(self.s.cf)
        free(self.s.cp)
        free(self.s.cn)
        free(self.s.ta)
        free(self.s.tb)
        free(self.s.eel)
        free(self.s.cdis)
        free(self.s.fnm)
        free(self.s.stg)
        free(self.s.nsc)
        free(self.s.gsk)
        free(self.s.cth)
        free(self.s.dlast)
        free(self.s.dgl)
        free(self.s.wfl)
        free(self.s.rst)

    def run(self, long nsteps):
        """Advance ``nsteps`` steps without the GIL."""
        cdef long t
        cdef int err = 0
        with nogil:
            for t in range(nsteps):
                if step(&self.s) < 0:
                    err = 1
                    break
        if err:
            raise MemoryError("out of memory while building the contact list")

    def prepare(self):
        """Compute the forces of the current state if they are not valid yet (no time advance)."""
        cdef int err = 0
        with nogil:
            if not self.s.forces_valid:
                update_geometry(&self.s)
                err = compute_forces(&self.s)
        if err:
            raise MemoryError("out of memory while building the contact list")

    def request_rebuild(self):
        """Rebuild the candidate list at the next force evaluation (history of persisting pairs is kept)."""
        self.s.dirty = 1

    def set_threads(self, int n):
        self.s.nthreads = max(1, n)

    def invalidate_forces(self):
        self.s.forces_valid = 0

    def refresh_geometry(self):
        with nogil:
            update_geometry(&self.s)

    def scalars(self):
        """dict of the scalar state (time, step, accumulators, timers)."""
        return {"time": self.s.time, "step": int(self.s.step), "dissipated": self.s.diss,
                "wall_work": self.s.wall_work, "nbuild": int(self.s.nbuild),
                "forces_valid": int(self.s.forces_valid), "t_broad": self.s.t_broad,
                "t_contact": self.s.t_contact, "t_integrate": self.s.t_integrate, "n_candidates": int(self.s.nc)}

    def stage_counts(self):
        """Candidate evaluations by outcome since the last :meth:`reset_timers`: dict ``{"pair": {...},
        "wall": {...}}`` keyed by :data:`STAGE_NAMES` (bounding sphere, oriented box, cached separating
        direction, narrow phase separated / contact)."""
        out = {kind: {name: int(self.s.cnt[off + t]) for t, name in enumerate(STAGE_NAMES)}
               for kind, off in (("pair", 0), ("wall", NSTAGE))}
        out["pair"]["support_calls_separated"] = int(self.s.ncalls[0])
        out["pair"]["support_calls_contact"] = int(self.s.ncalls[1])
        out["pair"]["certificates_reused"] = int(self.s.nreuse[0])
        out["pair"]["seed_searches_skipped"] = int(self.s.nreuse[1])
        out["pair"]["seed_searches_run"] = int(self.s.nreuse[2])
        return out

    def reset_timers(self):
        cdef int t
        for t in range(2 * NSTAGE):
            self.s.cnt[t] = 0
        for t in range(4):
            self.s.ncalls[t] = 0
            self.s.nreuse[t] = 0
        self.s.t_broad = 0.0
        self.s.t_contact = 0.0
        self.s.t_integrate = 0.0

    def get_contacts(self, bint active_only=True):
        """Copy of the contact list: dict of arrays (see :meth:`dem.Simulation.contacts`)."""
        cdef int nc = self.s.nc
        cdef int k, a, c = 0
        sel = np.zeros(nc, dtype=bool)
        for k in range(nc):
            sel[k] = (self.s.act[k] != 0) or (not active_only)
        idx = np.nonzero(sel)[0]
        m = len(idx)
        out = {"i": np.empty(m, np.int64), "j": np.empty(m, np.int64), "kind": np.empty(m, np.int64),
               "active": np.empty(m, bool), "overlap": np.empty(m), "normal_force": np.empty(m),
               "force": np.empty((m, 3)), "point": np.empty((m, 3)), "normal": np.empty((m, 3)),
               "tangential_spring": np.empty((m, 3)), "normal_cache": np.empty((m, 3)),
               "have_cache": np.empty(m, np.int32), "stage": np.empty(m, np.int32), "elastic_energy": np.empty(m),
               "support_calls": np.empty(m, np.int32), "curvature_radius": np.empty(m)}
        for c in range(m):
            k = idx[c]
            out["i"][c] = self.s.ci[k]
            out["j"][c] = self.s.cj[k]
            out["kind"][c] = self.s.ck[k]
            out["active"][c] = self.s.act[k] != 0
            out["have_cache"][c] = self.s.hc[k]
            out["stage"][c] = self.s.stg[k]
            out["curvature_radius"][c] = self.s.rst[k]
            out["support_calls"][c] = self.s.nsc[k] if (self.s.stg[k] == ST_NARROW_SEP or
                                                         self.s.stg[k] == ST_NARROW_HIT) else 0
            if self.s.act[k]:
                out["overlap"][c] = self.s.ov[k]
                out["normal_force"][c] = self.s.fnm[k]
                out["elastic_energy"][c] = self.s.eel[k]
            else:
                out["overlap"][c] = 0.0
                out["normal_force"][c] = 0.0
                out["elastic_energy"][c] = 0.0
            for a in range(3):
                out["tangential_spring"][c, a] = self.s.ft[3 * k + a]
                out["normal_cache"][c, a] = self.s.ncache[3 * k + a]
                if self.s.act[k]:
                    out["force"][c, a] = self.s.cf[3 * k + a]
                    out["point"][c, a] = self.s.cp[3 * k + a]
                    out["normal"][c, a] = self.s.cn[3 * k + a]
                else:
                    out["force"][c, a] = 0.0
                    out["point"][c, a] = 0.0
                    out["normal"][c, a] = 0.0
        return out

    def elastic_energy(self):
        cdef double e = 0.0
        cdef int k
        for k in range(self.s.nc):
            if self.s.act[k]:
                e += self.s.eel[k]
        return e

    def export_list(self):
        """Candidate list with history and the Verlet reference (for checkpoints), plus the last contact outputs."""
        cdef int k
        d = self.get_contacts(active_only=False)
        d["xref"] = self.arrays["xref"].copy()
        d["motion"] = self.arrays["mv"].copy()
        nc = self.s.nc
        d["gap_bound"] = np.array([self.s.gsk[k] for k in range(nc)], dtype=np.float64)
        d["cert_bound"] = np.array([self.s.cth[k] for k in range(nc)], dtype=np.float64)
        d["eval_mark"] = np.array([self.s.dlast[k] for k in range(nc)], dtype=np.float64)
        d["search_mark"] = np.array([self.s.dgl[k] for k in range(nc)], dtype=np.float64)
        d["pl_disp"] = self.arrays["pl_disp"].copy()
        d["tri_disp"] = self.arrays["tri_disp"].copy()
        return d

    def import_list(self, dict d):
        """Restore a candidate list exported by :meth:`export_list` (bit-exact restart)."""
        cdef int m = len(d["i"])
        cdef int k, a
        if _ensure_cap(&self.s, m) < 0:
            raise MemoryError("cannot allocate the contact list")
        for k in range(m):
            self.s.ci[k] = d["i"][k]
            self.s.cj[k] = d["j"][k]
            self.s.ck[k] = d["kind"][k]
            self.s.hc[k] = d["have_cache"][k]
            self.s.stg[k] = d["stage"][k] if "stage" in d else ST_NONE
            self.s.act[k] = 1 if d["active"][k] else 0
            self.s.ov[k] = d["overlap"][k]
            self.s.fnm[k] = d["normal_force"][k]
            self.s.eel[k] = d["elastic_energy"][k]
            self.s.cdis[k] = 0.0
            self.s.wfl[k] = 0
            self.s.nsc[k] = 0
            # (older checkpoints have no frozen radius: it is taken afresh at the next evaluation)
            self.s.rst[k] = d["curvature_radius"][k] if "curvature_radius" in d else 0.0
            if "gap_bound" in d:
                self.s.gsk[k] = d["gap_bound"][k]
                self.s.cth[k] = d["cert_bound"][k]
                self.s.dlast[k] = d["eval_mark"][k]
                self.s.dgl[k] = d["search_mark"][k]
            else:
                # (older checkpoints) no proofs carried: every pair is evaluated afresh once
                self.s.gsk[k] = -1.0
                self.s.cth[k] = -1.0
                self.s.dlast[k] = 0.0
                self.s.dgl[k] = -1.0
            for a in range(3):
                self.s.ft[3 * k + a] = d["tangential_spring"][k, a]
                self.s.ncache[3 * k + a] = d["normal_cache"][k, a]
                self.s.cf[3 * k + a] = d["force"][k, a]
                self.s.cp[3 * k + a] = d["point"][k, a]
                self.s.cn[3 * k + a] = d["normal"][k, a]
                self.s.ta[3 * k + a] = 0.0
                self.s.tb[3 * k + a] = 0.0
        self.s.nc = m
        self.arrays["xref"][...] = d["xref"]
        if "motion" in d and len(d["motion"]) == len(self.arrays["mv"]):
            self.arrays["mv"][...] = d["motion"]
        else:
            self.arrays["mv"][...] = 0.0
            for k in range(m):
                self.s.gsk[k] = -1.0
                self.s.cth[k] = -1.0
                self.s.dgl[k] = -1.0
        self.arrays["pl_disp"][...] = d["pl_disp"]
        self.arrays["tri_disp"][...] = d["tri_disp"]
        self.s.dirty = 0


# ----------------------------------------------------------------------------------------------- test entry points
def _rot_drift(q, L, I, double dt):
    """One free-rotation drift of a single body (for tests): returns the new quaternion."""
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


def _sphere_drift(q, L, double I, double dt):
    """One free-rotation drift of a sphere (isotropic inertia ``I``; for tests): returns the new quaternion."""
    cdef double qq[4]
    cdef double LL[3]
    cdef int a
    for a in range(4):
        qq[a] = q[a]
    for a in range(3):
        LL[a] = L[a]
    sphere_drift(qq, LL, I, dt)
    return np.array([qq[0], qq[1], qq[2], qq[3]])


def _contact_law(int model, int friction, double dt, double overlap, normal, vrel, double meff, double rstar,
                 double kn, double kt, double mu, double damp, double estar, double gstar, ft):
    """The compiled contact law for one contact (for tests): returns (force (3,), ft (3,), fn, e_el, diss)."""
    cdef double n[3]
    cdef double vr[3]
    cdef double f[3]
    cdef double t[3]
    cdef double fn, eel, dis
    cdef int a
    for a in range(3):
        n[a] = normal[a]
        vr[a] = vrel[a]
        t[a] = ft[a]
    contact_law(model, friction, dt, overlap, n, vr, meff, rstar, kn, kt, mu, damp, estar, gstar, t, f, &fn,
                &eel, &dis)
    return np.array([f[0], f[1], f[2]]), np.array([t[0], t[1], t[2]]), fn, eel, dis


def _gauss_radius(shape, qs, normal, double rb):
    """Equivalent curvature radius sqrt(r1 r2) of a PSE at the point with world outward normal (for tests)."""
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


def _obb_separated(ca, Ra, ha, cb, Rb, hb):
    """The compiled 15-axis box separating-axis test (for tests): R row-major (3, 3), columns = box axes."""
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


def _support_bound(shape, double sell, xg, quat, u):
    """The transcendental-free upper bound of the support function (for tests): returns (bound, exact h(u))."""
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


def _quat_matrix_py(quat):
    """The compiled quaternion -> row-major rotation matrix (for tests)."""
    cdef double q[4]
    cdef double R[9]
    cdef int t
    for t in range(4):
        q[t] = quat[t]
    quat_matrix(q, R)
    return np.array([R[t] for t in range(9)]).reshape(3, 3)
