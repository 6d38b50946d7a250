# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled DEM time stepper (private; use :class:`dem.Simulation`).

The compiled State (``dem/_state.pxi``) is structure-of-arrays particles, one wall table, the contact list (its
per-contact fields declared once in the registry ``dem/laws.py``, code generated into ``dem/_contact_fields.pxi``
by ``scripts/gen_engine.py``) and the pair parameters. A step is Fig. 22 of the paper:

* **broad phase** (``dem/_broad.pxi``) -- a cell list on bounding spheres (about the mass centre, hence orientation
  independent; a dense grid over the occupied box, or hashed cells when far grains stretch it: correct for any
  finite positions, non-finite ones stop the run with a ValueError) with a Verlet skin, rebuilt when the largest
  displacement since the last build exceeds half the skin; the persistent contact list is kept sorted by (kind, i, j) and merged with the previous one so that the
  history fields of persisting pairs survive rebuilds;
* **pairs** (``dem/_pair.pxi``) -- per candidate: geometry by kind (sphere-sphere, PSE-PSE with the certified
  Levenberg-Marquardt + GJK narrow phase of ``dem._contact``, particle-plane, particle-facet from the wall table
  ``dem/_walls.pxi``), then the contact law composed from the registry (normal model, Coulomb tangential spring,
  optional rolling model; one ``.pxd`` each, dispatched by ``dem/_laws.pxi``), then one output slot per contact;
  the slots are added to the particles and walls in list order, so results do not depend on the thread count
  and restarts are bit-exact;
* **periodic cell** (``dem/_cell.pxi``, formulation in ``dem/cell.py``) -- optional: minimum-image candidates with
  one image offset per pair, positions wrapped at list rebuilds, the pair paths compiled a second time (fused type
  ``pbc_t``) for a partner that is a shifted image, homogeneous deformation of the cell by a velocity gradient;
* **walls** -- planes and facets in one table, each with a motion mode (fixed, prescribed velocity, driven by an
  updater), carrying force and moment;
* **updaters** (``dem/_updaters.pxi``) -- compiled operations with step triggers (wall servo, strain rate, radius
  growth, velocity reset, cell strain rate, cell stress servo) run at the start of a step, after the forces of the current state are valid;
* **integration** (``dem/_integrate.pxi``) -- kick-drift-kick (velocity Verlet) for translation; for rotation the
  world angular momentum is kicked by the torque and the orientation (quaternion of the *principal* frame) drifts
  by the symmetric splitting of the free-rigid-body Hamiltonian into exact rotations about the principal axes
  (Dullweber, Leimkuhler & McLachlan 1997); YADE-style local non-viscous damping.
"""
from cython.parallel cimport prange, parallel, threadid

cdef extern from *:
    """
    static inline int dem_claim(int* p) { return __atomic_fetch_add(p, 1, __ATOMIC_RELAXED); }
    """
    int dem_claim(int* p) noexcept nogil
from libc.math cimport sqrt, fabs, cos, sin, floor, log, INFINITY
from libc.stdlib cimport malloc, realloc, free
from libc.string cimport memcpy, memset
from dem._clock cimport now as _now

import numpy as np
cimport numpy as cnp

from dem._geometry cimport quat_matrix, quat_rotate_inv, support_local
from dem._contact cimport (ContactTol, ContactResult, Body, WarmInfo, default_tolerances, init_body, pose_body,
                           contact_bodies_warm, body_h, contact_sphere_sphere, contact_pse_plane,
                           contact_pse_triangle)
from dem._vec cimport v_dot, v_cross, q_mul, q_rotate, q_rotate_inv
from dem._law cimport ContactKin, NormalOut, LawOut
from dem._law_params cimport PairParams
from dem._law_coulomb cimport coulomb_spring, carry_spring

cnp.import_array()

include "_laws.pxi"
include "_views.pxi"
include "_contact_fields.pxi"
include "_state.pxi"

STAGE_NAMES = ("none", "bounding_sphere", "obb", "cached_direction", "narrow_separated", "narrow_contact",
               "direction_bound", "gap_skip")

MODEL_LINEAR = LAW_LINEAR
MODEL_HERTZ = LAW_HERTZ_MINDLIN


include "_walls.pxi"
include "_measure.pxi"
include "_updaters.pxi"
include "_drift.pxi"
include "_integrate.pxi"
include "_cell.pxi"
include "_pair_law.pxi"
include "_pair_geom.pxi"
include "_predict.pxi"
include "_pair.pxi"
include "_broad.pxi"

# (UPDATER_KINDS, UPDATER_WIDTHS and the row checks: generated in dem/_updaters.pxi from dem/updaters/registry.py)


# ----------------------------------------------------------------------------------------------- forces
cdef int _duplicate_facet_contact(Sys* s, int k) noexcept nogil:
    """1 when an earlier active facet contact of the same particle has the same normal and contact point."""
    cdef int u = k - 1
    cdef int i = s.c.ci[k]
    cdef double d2, tol2, dn
    cdef int a
    tol2 = (1e-6 * s.p.rad[i]) * (1e-6 * s.p.rad[i]) + 1e-30
    while u >= 0 and s.c.ck[u] == KIND_TRI and s.c.ci[u] == i:
        if s.c.act[u]:
            dn = v_dot(&s.c.cn[3 * u], &s.c.cn[3 * k])
            d2 = 0.0
            for a in range(3):
                d2 += (s.c.cp[3 * u + a] - s.c.cp[3 * k + a]) * (s.c.cp[3 * u + a] - s.c.cp[3 * k + a])
            if dn > 1.0 - 1e-9 and d2 < tol2:
                return 1
        u -= 1
    return 0


cdef int build_scatter_index(Sys* s) noexcept nogil:
    """Per-particle list of the contact slots that act on it, in list order (2 k for particle i of slot k, 2 k + 1
    for the partner j of a pair): the parallel scatter then adds each particle's contributions in exactly the
    order of the serial pass over the list, so the sums do not depend on the thread count."""
    cdef int n = s.n
    cdef int nc = s.c.n
    cdef int k, i, need
    cdef void* t
    need = 2 * nc + 1
    if need > s.sc_cap:
        t = realloc(s.sc_idx, need * sizeof(int))
        if t == NULL:
            return -1
        s.sc_idx = <int*> t
        s.sc_cap = need
    if s.sc_off == NULL:
        s.sc_off = <int*> malloc((n + 1) * sizeof(int))
        if s.sc_off == NULL:
            return -1
    memset(s.sc_off, 0, (n + 1) * sizeof(int))
    for k in range(nc):
        s.sc_off[s.c.ci[k] + 1] += 1
        if s.c.ck[k] == KIND_PAIR:
            s.sc_off[s.c.cj[k] + 1] += 1
    for i in range(n):
        s.sc_off[i + 1] += s.sc_off[i]
    # fill in list order with a moving cursor per particle (sc_off shifted by one, restored after)
    for k in range(nc):
        i = s.c.ci[k]
        s.sc_idx[s.sc_off[i]] = 2 * k
        s.sc_off[i] += 1
        if s.c.ck[k] == KIND_PAIR:
            i = s.c.cj[k]
            s.sc_idx[s.sc_off[i]] = 2 * k + 1
            s.sc_off[i] += 1
    for i in range(n, 0, -1):
        s.sc_off[i] = s.sc_off[i - 1]
    s.sc_off[0] = 0
    # the list is sorted by kind: first wall slot, first facet slot
    s.c_wall0 = nc
    s.c_tri0 = nc
    for k in range(nc - 1, -1, -1):
        if s.c.ck[k] == KIND_PAIR:
            break
        s.c_wall0 = k
        if s.c.ck[k] == KIND_TRI:
            s.c_tri0 = k
    return 0


cdef inline void _gather_one(Sys* s, int i) noexcept nogil:
    """Total force and torque of particle i: gravity, then its contacts in list order, then local damping (whose
    dissipation is left in ``ldis`` for the ordered sum)."""
    cdef int e, k, a
    for a in range(3):
        s.p.F[3 * i + a] = s.p.m[i] * s.g[a]
        s.p.T[3 * i + a] = 0.0
    for e in range(s.sc_off[i], s.sc_off[i + 1]):
        k = s.sc_idx[e] >> 1
        if not s.c.act[k]:
            continue
        if s.sc_idx[e] & 1:
            for a in range(3):
                s.p.F[3 * i + a] += s.c.cf[3 * k + a]
                s.p.T[3 * i + a] += s.c.tb[3 * k + a]
        else:
            for a in range(3):
                s.p.F[3 * i + a] -= s.c.cf[3 * k + a]
                s.p.T[3 * i + a] += s.c.ta[3 * k + a]
    if s.use_local:
        _local_damping_one(s, i, &s.ldis[6 * i])


cdef inline void _local_damping_one(Sys* s, int i, double* dis) noexcept nogil:
    """YADE-style local non-viscous damping of particle i's force and torque components against their velocity
    signs; the dissipation of each component goes to ``dis`` (6: force x, torque x, force y, ...), which
    compute_forces adds to the total in that order.

    In a deforming periodic cell the signs are those of the fluctuation about the mean field (as YADE's
    NewtonIntegrator): velocity ``v - L (x - o)`` and spin ``w - W``, ``W`` the vorticity of ``L``. The absolute
    velocity of a grain in a cell compressed quasi-statically has the sign of its affine velocity, and damping it
    would pull every grain against the deformation with 0.3 of its contact force (stresses off their goals by
    several % with the unbalanced force ratio stuck near 0.1)."""
    cdef int a
    cdef double f, vv
    cdef double vf[3]
    cdef double wf[3]
    if s.cell.deform:
        for a in range(3):
            vf[a] = s.p.x[3 * i + a] - s.cell.o[a]
        for a in range(3):
            wf[a] = s.p.v[3 * i + a] - (s.cell.L[3 * a] * vf[0] + s.cell.L[3 * a + 1] * vf[1]
                                        + s.cell.L[3 * a + 2] * vf[2])
        for a in range(3):
            vf[a] = wf[a]
        wf[0] = s.p.w[3 * i] - 0.5 * (s.cell.L[7] - s.cell.L[5])
        wf[1] = s.p.w[3 * i + 1] - 0.5 * (s.cell.L[2] - s.cell.L[6])
        wf[2] = s.p.w[3 * i + 2] - 0.5 * (s.cell.L[3] - s.cell.L[1])
    else:
        for a in range(3):
            vf[a] = s.p.v[3 * i + a]
            wf[a] = s.p.w[3 * i + a]
    for a in range(3):
        f = s.p.F[3 * i + a]
        vv = vf[a]
        if vv > 0.0:
            s.p.F[3 * i + a] = f - s.lam * fabs(f)
        elif vv < 0.0:
            s.p.F[3 * i + a] = f + s.lam * fabs(f)
        dis[2 * a] = s.lam * fabs(f) * fabs(vv) * s.dt
        f = s.p.T[3 * i + a]
        vv = wf[a]
        if vv > 0.0:
            s.p.T[3 * i + a] = f - s.lam * fabs(f)
        elif vv < 0.0:
            s.p.T[3 * i + a] = f + s.lam * fabs(f)
        dis[2 * a + 1] = s.lam * fabs(f) * fabs(vv) * s.dt


cdef enum:
    CBLOCK = 1024       # contact slots per block of the parallel contact loop (large: threads write the slot
                        # arrays, and a cache line shared at a block boundary ping-pongs between them; 64 gave 1.2x on
                        # 2 threads for the 5000-PSE packing, 1024 gives 1.9x)
    NCOUNT = 24         # counters per block: stages of pairs and walls (2 NSTAGE), support calls (2), reuse (3)
    GBLOCK = 256        # particles per block of the parallel gather
    GWEIGHT = 4         # cost of a particle's own terms in the gather (gravity, local damping), in scatter entries


cdef inline void _count_slot(const Sys* s, int k, long* cnt) noexcept nogil:
    """Add slot k's outcome to the counters ``cnt`` (layout of NCOUNT)."""
    cdef int st = s.c.stg[k]
    cnt[(0 if s.c.ck[k] == KIND_PAIR else NSTAGE) + st] += 1
    if s.c.ck[k] == KIND_PAIR and (st == ST_NARROW_SEP or st == ST_NARROW_HIT) and not (
            s.p.sph[s.c.ci[k]] and s.p.sph[s.c.cj[k]]):
        # support calls of the PSE narrow phase: [separated, contact]
        cnt[2 * NSTAGE + st - ST_NARROW_SEP] += s.c.nsc[k]
        if st == ST_NARROW_HIT:
            if s.c.wfl[k] & 1:
                cnt[2 * NSTAGE + 2] += 1
            if s.c.wfl[k] & 2:
                cnt[2 * NSTAGE + 3] += 1
            if s.c.wfl[k] & 4:
                cnt[2 * NSTAGE + 4] += 1


cdef inline void _eval_slots(Sys* s, int k0, int k1, long* cnt) noexcept nogil:
    """Evaluate slots [k0, k1) in list order and count their outcomes into ``cnt`` (layout of NCOUNT): the pair
    paths compiled with the bond support when a bond model is active (``bond_t``, dem/_pair.pxi), else without."""
    if s.c.bond:
        _eval_slots_of(s, k0, k1, cnt, <BOND_ON> 0)
    else:
        _eval_slots_of(s, k0, k1, cnt, <BOND_OFF> 0)


cdef inline void _eval_slots_of(Sys* s, int k0, int k1, long* cnt, bond_t bnd) noexcept nogil:
    """:func:`_eval_slots` for one specialisation of the pair paths.

    With a periodic cell every slot takes the image path. In a scene of spheres only (``s.allsph``) the pair slots
    (all before ``c_wall0``) go to the C kernel of dem/_sphere_contact.h when no bond and no rolling model is on
    (:func:`sphere_contacts`, the same bits), else straight to :func:`sphere_pair_one`, and their only count is the
    stage (all that :func:`_count_slot` counts for a sphere pair); every other slot is dispatched by
    :func:`contact_slot`."""
    cdef int k = k0
    cdef int kp = k1 if k1 < s.c_wall0 else s.c_wall0
    cdef int i, j, model
    cdef int gskip = (s.reuse & REUSE_GAPS) and s.prefilter
    cdef const double* mv = s.p.mv
    cdef const double* gsk = s.c.gsk
    cdef const int* ci = s.c.ci
    cdef const int* cj = s.c.cj
    if s.cell.periodic:
        while k < k1:
            contact_one_periodic(s, k, bnd)     # dem/_cell.pxi: the pair path with the periodic image
            _count_slot(s, k, cnt)
            k += 1
        return
    if s.allsph:
        if bond_t is BOND_OFF:
            model = sphere_kernel_model(s)
            if model >= 0 and k < kp:
                # dem/_sphere_contact.h: sphere_pair_one and the gap skip below for every pair slot of the range
                sphere_contacts(s, k, kp, model, cnt)
                k = kp
        while k < kp:
            i = ci[k]
            j = cj[k]
            if gskip and mv[i] + mv[j] < gsk[k]:
                # the gap skip of sphere_pair_one (its first test, the same sum and comparison) without the call
                s.c.stg[k] = ST_GAP
                cnt[ST_GAP] += 1
            else:
                sphere_pair_one(s, k, i, j, NULL, <PBC_PLAIN> 0, bnd)
                cnt[s.c.stg[k]] += 1
            k += 1
    while k < k1:
        contact_slot(s, k, bnd)
        _count_slot(s, k, cnt)
        k += 1


cdef inline void _contact_block(Sys* s, int b) noexcept nogil:
    """Evaluate the slots of block b and count their outcomes into the block's own counters."""
    cdef int k1 = (b + 1) * CBLOCK
    cdef long* cnt = &s.bcnt[NCOUNT * b]
    if k1 > s.c.n:
        k1 = s.c.n
    memset(cnt, 0, NCOUNT * sizeof(long))
    _eval_slots(s, b * CBLOCK, k1, cnt)


cdef void _partition_blocks(Sys* s, int nb) noexcept nogil:
    """Split the nb blocks into s.nthreads contiguous ranges of about equal cost (``s.bpart``).

    Contiguous ranges keep each thread on the grains it owns in the particle loops (the list is sorted by the first
    grain, and those loops split the grains statically), so the bodies a thread reads were last written by its own
    core; the dynamic schedule this replaces sent every other block to the other core (1.4x on 2 threads against
    1.7x for the 5000-PSE packing). The cost of a block is its wall time at the last step (the list changes slowly
    between rebuilds); without times for this list length the split is by slot count. The partition only decides
    which thread evaluates a slot: every slot's result and every sum are independent of it."""
    cdef int t, b, nt = s.nthreads
    cdef double tot = 0.0, acc = 0.0, goal
    s.bpart[0] = 0
    s.bpart[nt] = nb
    if s.bnb != nb:
        for t in range(1, nt):
            s.bpart[t] = (nb * t) // nt
        return
    for b in range(nb):
        tot += s.btime[b]
    b = 0
    for t in range(1, nt):
        goal = tot * t / nt
        while b < nb and acc + 0.5 * s.btime[b] < goal:
            acc += s.btime[b]
            b += 1
        s.bpart[t] = b


cdef inline int _claim_block(int* front, const int* part, int nt, int t, int* r) noexcept nogil:
    """The next block for thread t of ranges ``part`` (nt + 1 bounds) with front counters ``front``: from its own
    range first, then from the ranges after it in turn (``r``, from 0: how many ranges it has emptied), claimed one
    at a time (a thread the machine slows down does not hold up the step: the others take over the rest of its
    range); -1 when every range is empty. Each block is handed out exactly once."""
    cdef int u, b
    while r[0] < nt:
        u = (t + r[0]) % nt
        b = dem_claim(&front[u])
        if b < part[u + 1]:
            return b
        r[0] += 1
    return -1


cdef void _contact_worker(Sys* s, int t) noexcept nogil:
    """Thread t's share of the parallel contact loop (:func:`_claim_block` over ``s.bpart``): every block is
    evaluated exactly once and timed for the next partition."""
    cdef int r = 0, b
    cdef double t0
    while True:
        b = _claim_block(s.bfront, s.bpart, s.nthreads, t, &r)
        if b < 0:
            break
        t0 = _now()
        _contact_block(s, b)
        s.btime[b] = _now() - t0


cdef inline long _gather_block_weight(const Sys* s, int b) noexcept nogil:
    """Cost of gather block b: GWEIGHT per particle plus its scatter entries (the contact slots it sums)."""
    cdef int i0 = b * GBLOCK
    cdef int i1 = i0 + GBLOCK
    if i1 > s.n:
        i1 = s.n
    return GWEIGHT * (i1 - i0) + s.sc_off[i1] - s.sc_off[i0]


cdef void _partition_gather(Sys* s, int nb) noexcept nogil:
    """Split the nb gather blocks into s.nthreads contiguous ranges of about equal cost (``s.gpart``) and reset
    their front counters. The cost of a particle is its scatter entries plus GWEIGHT: where the contacts sit in one
    end of the particle range (grains falling onto a bed, the drop grid sorted by height) a static split by
    particle count gave one thread seven times the other's work. Which thread sums a particle changes no bit."""
    cdef int t, b = 0, nt = s.nthreads
    cdef long tot = GWEIGHT * <long> s.n + s.sc_off[s.n]
    cdef long acc = 0, goal, w
    s.gpart[0] = 0
    s.gpart[nt] = nb
    for t in range(1, nt):
        goal = (tot * t) // nt
        while b < nb:
            w = _gather_block_weight(s, b)
            if acc + w // 2 >= goal:
                break
            acc += w
            b += 1
        s.gpart[t] = b
    for t in range(nt):
        s.gfront[t] = s.gpart[t]


cdef void _gather_worker(Sys* s, int t) noexcept nogil:
    """Thread t's share of the gather (:func:`_claim_block` over ``s.gpart``): every particle is summed exactly
    once."""
    cdef int r = 0, b, i, i1
    while True:
        b = _claim_block(s.gfront, s.gpart, s.nthreads, t, &r)
        if b < 0:
            break
        i1 = (b + 1) * GBLOCK
        if i1 > s.n:
            i1 = s.n
        for i in range(b * GBLOCK, i1):
            _gather_one(s, i)


cdef inline void _add_counts(Sys* s, const long* cnt) noexcept nogil:
    cdef int t
    for t in range(2 * NSTAGE):
        s.cnt[t] += cnt[t]
    s.ncalls[0] += cnt[2 * NSTAGE]
    s.ncalls[1] += cnt[2 * NSTAGE + 1]
    s.nreuse[0] += cnt[2 * NSTAGE + 2]
    s.nreuse[1] += cnt[2 * NSTAGE + 3]
    s.nreuse[2] += cnt[2 * NSTAGE + 4]


cdef inline void _init_forces(Sys* s) noexcept nogil:
    """F = m g and T = 0 for every particle (local pointers and gravity: one load of each per particle)."""
    cdef double* F = s.p.F
    cdef double* T = s.p.T
    cdef const double* m = s.p.m
    cdef double g0 = s.g[0], g1 = s.g[1], g2 = s.g[2]
    cdef int i
    for i in range(s.n):
        F[3 * i] = m[i] * g0
        F[3 * i + 1] = m[i] * g1
        F[3 * i + 2] = m[i] * g2
        T[3 * i] = 0.0
        T[3 * i + 1] = 0.0
        T[3 * i + 2] = 0.0


cdef int compute_forces(Sys* s, int have_m2, double m2) noexcept nogil:
    """Forces and torques of the current state: broad phase if due, every contact slot, the walls, every
    particle's sum.

    One thread: one pass over the slots (evaluate), one ordered pass (counters, duplicate facet contacts,
    dissipation, scatter to particles and walls). Several threads: blocks of slots evaluated and counted in
    parallel (integer counters summed per block), the ordered serial parts reduced to what needs the list order
    (facet duplicates, the dissipation sum, the wall slots), then every particle's sum in parallel over a
    list-ordered index. Both give the same bits."""
    cdef int i, k, a, b, nb, t
    cdef double t0, t1, diss = 0.0
    cdef long cnt[NCOUNT]
    cdef double ld[6]
    cdef void* tmp
    t0 = _now()
    if s.dirty or s.nbuild == 0 or need_rebuild(s, have_m2, m2):
        if rebuild(s) < 0:
            return -1
        if build_scatter_index(s) < 0:
            return -1
    t1 = _now()
    s.t_broad += t1 - t0
    for k in range(3 * s.wl.n):
        s.wl.F[k] = 0.0
        s.wl.M[k] = 0.0
    if s.nthreads <= 1:
        # one thread: each slot is added to its particles in list order (the order of the gather)
        _init_forces(s)
        memset(cnt, 0, NCOUNT * sizeof(long))
        # the pair slots (the list starts with them): evaluated and added to their particles in one pass
        s.fuse = 1
        s.fdiss = 0.0
        _eval_slots(s, 0, s.c_wall0, cnt)
        s.fuse = 0
        diss = s.fdiss
        # the wall and facet slots: evaluated, then the ordered pass (facet duplicates, walls' own sums)
        for k in range(s.c_wall0, s.c.n):
            # (walls and a periodic cell exclude each other; walls are never bonded)
            contact_one(s, k, NULL, <PBC_PLAIN> 0, <BOND_OFF> 0)
        for k in range(s.c_wall0, s.c.n):
            _count_slot(s, k, cnt)
            if not s.c.act[k]:
                continue
            if s.c.ck[k] == KIND_TRI and _duplicate_facet_contact(s, k):
                # the same contact reported by two facets sharing an edge or a vertex: count it once
                s.c.act[k] = 0
                contacts_clear_history(&s.c, k)
                continue
            diss += s.c.cdis[k]
            i = s.c.ci[k]
            for a in range(3):
                s.p.F[3 * i + a] -= s.c.cf[3 * k + a]
                s.p.T[3 * i + a] += s.c.ta[3 * k + a]
            if s.c.ck[k] == KIND_PAIR:
                i = s.c.cj[k]
                for a in range(3):
                    s.p.F[3 * i + a] += s.c.cf[3 * k + a]
                    s.p.T[3 * i + a] += s.c.tb[3 * k + a]
            else:
                wall_scatter(s, k)
        _add_counts(s, cnt)
        if s.use_local:
            # (one thread: the dissipation is summed on the fly, in the order of the ordered sum below)
            for i in range(s.n):
                _local_damping_one(s, i, ld)
                for a in range(6):
                    diss += ld[a]
    else:
        nb = (s.c.n + CBLOCK - 1) // CBLOCK
        if nb > s.bcap:
            tmp = realloc(s.bcnt, (NCOUNT * nb + 1) * sizeof(long))
            if tmp == NULL:
                return -1
            s.bcnt = <long*> tmp
            tmp = realloc(s.btime, (nb + 1) * sizeof(double))
            if tmp == NULL:
                return -1
            s.btime = <double*> tmp
            s.bcap = nb
        if s.bpart == NULL:
            s.bpart = <int*> malloc((4 * s.nthreads + 2) * sizeof(int))
            if s.bpart == NULL:
                return -1
            s.bfront = s.bpart + s.nthreads + 1
            s.gpart = s.bfront + s.nthreads
            s.gfront = s.gpart + s.nthreads + 1
        _partition_blocks(s, nb)
        for t in range(s.nthreads):
            s.bfront[t] = s.bpart[t]
        with parallel(num_threads=s.nthreads):
            _contact_worker(s, threadid())
        s.bnb = nb
        for b in range(nb):
            _add_counts(s, &s.bcnt[NCOUNT * b])
        # facet slots (the list ends with them): duplicates in list order, before the sums read the flags
        for k in range(s.c_tri0, s.c.n):
            if s.c.act[k] and _duplicate_facet_contact(s, k):
                s.c.act[k] = 0
                contacts_clear_history(&s.c, k)
        for k in range(s.c.n):
            if s.c.act[k]:
                diss += s.c.cdis[k]
        for k in range(s.c_wall0, s.c.n):
            if s.c.act[k]:
                wall_scatter(s, k)
        _partition_gather(s, (s.n + GBLOCK - 1) // GBLOCK)
        with parallel(num_threads=s.nthreads):
            _gather_worker(s, threadid())
    if s.use_local and s.nthreads > 1:
        for i in range(s.n):
            for a in range(3):
                diss += s.ldis[6 * i + 2 * a]
                diss += s.ldis[6 * i + 2 * a + 1]
    s.diss += diss
    s.t_contact += _now() - t1
    s.forces_valid = 1
    return 0


cdef int step(Sys* s) noexcept nogil:
    """One kick-drift-kick step. Velocity-dependent forces (dashpots, friction, local damping) are evaluated
    with the velocities predicted at the force time, ``v_half + F_old dt / 2m`` (second order)."""
    cdef double t0, m2 = 0.0
    cdef int have_m2
    if not s.forces_valid:
        update_geometry(s)
        if compute_forces(s, 0, 0.0) < 0:
            return -1
    if s.up.n > 0:
        # the one point where compiled updaters run (dem/_updaters.pxi): start of the step, forces valid
        updaters_run(s)
        if not s.forces_valid:
            update_geometry(s)
            if compute_forces(s, 0, 0.0) < 0:
                return -1
    t0 = _now()
    have_m2 = predict_geometry(s, &m2)      # predict(s) then update_geometry(s)
    s.t_integrate += _now() - t0
    if compute_forces(s, have_m2, m2) < 0:
        return -1
    t0 = _now()
    correct(s)
    s.t_integrate += _now() - t0
    s.step += 1
    # (tbase = 0, sbase = 0 unless dt changed during the run: then time = step dt, the same bits as always)
    s.time = s.tbase + (s.step - s.sbase) * s.dt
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


_PAIR_KEYS = PAIR_PARAM_NAMES   # PairParams field order (generated in dem/_laws.pxi from dem/laws.py)


def pair_param_array(dict tables):
    """(M * M, P) float: the pair tables as the rows of the compiled ``PairParams`` structs (P fields)."""
    nm = int(np.asarray(tables["kn"]).shape[0])
    cols = []
    for key in _PAIR_KEYS:
        t = tables.get(key)
        cols.append(np.zeros(nm * nm) if t is None else _f64(t, (nm, nm)).ravel())
    return np.ascontiguousarray(np.stack(cols, axis=1))


def wall_table(dict planes, dict tris):
    """The compiled wall table from the plane and facet rows (planes first): dict of arrays."""
    npl = int(planes["p"].shape[0])
    nt = int(tris["tri"].shape[0])
    nw = npl + nt
    geo = np.zeros((nw, WALL_GEO))
    geo[:npl, 0:3] = _f64(planes["p"], (npl, 3))
    geo[:npl, 3:6] = _f64(planes["n"], (npl, 3))
    geo[npl:, 0:9] = _f64(tris["tri"], (nt, 9))
    out = {"wall_geo": geo,
           "wall_typ": np.array([WALL_PLANE] * npl + [WALL_FACET] * nt, np.int32),
           "wall_v": np.ascontiguousarray(np.vstack([_f64(planes["v"], (npl, 3)), _f64(tris["v"], (nt, 3))])),
           "wall_mat": np.ascontiguousarray(np.concatenate([_i32(planes["mat"], (npl,)), _i32(tris["mat"], (nt,))])),
           "wall_F": np.ascontiguousarray(np.vstack([_f64(planes.get("F", np.zeros((npl, 3))), (npl, 3)),
                                                     _f64(tris.get("F", np.zeros((nt, 3))), (nt, 3))])),
           "wall_M": np.ascontiguousarray(np.vstack([_f64(planes.get("M", np.zeros((npl, 3))), (npl, 3)),
                                                     _f64(tris.get("M", np.zeros((nt, 3))), (nt, 3))])),
           "wall_disp": np.ascontiguousarray(np.vstack([_f64(planes.get("disp", np.zeros((npl, 3))), (npl, 3)),
                                                        _f64(tris.get("disp", np.zeros((nt, 3))), (nt, 3))])),
           "wall_mode": np.ascontiguousarray(np.concatenate([
               _i32(planes.get("mode", np.full(npl, MOTION_VELOCITY)), (npl,)),
               _i32(tris.get("mode", np.full(nt, MOTION_VELOCITY)), (nt,))])),
           "wall_mpar": np.ascontiguousarray(np.vstack([
               _f64(planes.get("mpar", np.zeros((npl, WALL_MPAR))), (npl, WALL_MPAR)),
               _f64(tris.get("mpar", np.zeros((nt, WALL_MPAR))), (nt, WALL_MPAR))]))}
    return out, npl


cdef class Engine:
    """Owner of the compiled state. Constructed by :class:`dem.Simulation`; arrays are shared with it.

    Parameters are dictionaries of NumPy arrays (see ``Simulation._ensure_engine``); the engine keeps references to
    them and mutates them in place while stepping. The wall table is ``arrays["wall_*"]``; ``pl_*`` and ``tri_*``
    are views of its plane and facet rows.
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
        arr["ldis"] = np.zeros((n, 6))
        nm = int(tables["kn"].shape[0])
        arr["pair_params"] = pair_param_array(tables)
        wt, npl = wall_table(planes, tris)
        arr.update(wt)
        # the historical per-type names are views of the wall table's rows
        arr["pl_p"] = wt["wall_geo"][:npl, 0:3]
        arr["pl_n"] = wt["wall_geo"][:npl, 3:6]
        arr["pl_v"] = wt["wall_v"][:npl]
        arr["pl_mat"] = wt["wall_mat"][:npl]
        arr["pl_F"] = wt["wall_F"][:npl]
        arr["pl_disp"] = wt["wall_disp"][:npl]
        arr["tri"] = wt["wall_geo"][npl:, 0:9]
        arr["tri_v"] = wt["wall_v"][npl:]
        arr["tri_mat"] = wt["wall_mat"][npl:]
        arr["tri_F"] = wt["wall_F"][npl:]
        arr["tri_disp"] = wt["wall_disp"][npl:]
        self.arrays = arr
        s = &self.s
        s.n = n
        s.nmat = nm
        s.model = int(config["model"])
        if s.model not in NORMAL_IDS.values():
            raise ValueError(f"unknown contact law id {s.model}")
        s.roll = int(config.get("rolling", ROLL_NONE))
        if s.roll != ROLL_NONE and s.roll not in ROLLING_IDS.values():
            raise ValueError(f"unknown rolling model id {s.roll}")
        s.c.roll = s.roll
        s.c.bond = int(config.get("bond", BOND_NONE))
        if s.c.bond != BOND_NONE and s.c.bond not in BOND_IDS.values():
            raise ValueError(f"unknown bond model id {s.c.bond}")
        # the frozen curvature radius R* is computed when a model of the registry needs it (Law.needs_curvature)
        s.need_rstar = 1 if (s.model in NEEDS_CURVATURE_NORMAL or s.roll in NEEDS_CURVATURE_ROLLING) else 0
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
        s.p.x = _ptr(arr["x"])
        s.p.v = _ptr(arr["v"])
        s.p.L = _ptr(arr["L"])
        s.p.w = _ptr(arr["w"])
        s.p.vh = _ptr(arr["vh"])
        s.p.Lh = _ptr(arr["Lh"])
        s.p.q = _ptr(arr["q"])
        s.p.F = _ptr(arr["F"])
        s.p.T = _ptr(arr["T"])
        s.p.m = _ptr(arr["m"])
        s.p.im = _ptr(arr["im"])
        s.p.Imom = _ptr(arr["I"])
        s.p.shape = _ptr(arr["shape"])
        s.p.offp = _ptr(arr["offp"])
        s.p.qrt = _ptr(arr["qrt"])
        s.p.rad = _ptr(arr["rad"])
        s.p.sph = _iptr(arr["sph"])
        s.p.mat = _iptr(arr["mat"])
        s.p.xg = _ptr(arr["xg"])
        s.p.qs = _ptr(arr["qs"])
        s.p.rot = _ptr(arr["rot"])
        s.p.obc = _ptr(arr["obc"])
        s.p.obh = _ptr(arr["obh"])
        s.p.sell = _ptr(arr["sell"])
        s.p.kap = _ptr(arr["kap"])
        s.prefilter = int(config.get("prefilter", 1))
        s.p.xref = _ptr(arr["xref"])
        s.p.mv = _ptr(arr["mv"])
        s.ldis = _ptr(arr["ldis"])
        s.reuse = int(config.get("reuse", 15))
        s.pp = <PairParams*> _ptr(arr["pair_params"])
        s.wl.n = int(wt["wall_geo"].shape[0])
        s.wl.npl = npl
        s.wl.typ = _iptr(wt["wall_typ"])
        s.wl.geo = _ptr(wt["wall_geo"])
        s.wl.vel = _ptr(wt["wall_v"])
        s.wl.mode = _iptr(wt["wall_mode"])
        s.wl.mpar = _ptr(wt["wall_mpar"])
        s.wl.mat = _iptr(wt["wall_mat"])
        s.wl.F = _ptr(wt["wall_F"])
        s.wl.M = _ptr(wt["wall_M"])
        s.wl.disp = _ptr(wt["wall_disp"])
        s.forces_valid = int(config.get("forces_valid", 0))
        s.time = float(config.get("time", 0.0))
        s.step = int(config.get("step", 0))
        s.tbase = float(config.get("time_base", 0.0))
        s.sbase = int(config.get("step_base", 0))
        s.diss = float(config.get("dissipated", 0.0))
        s.wall_work = float(config.get("wall_work", 0.0))
        s.nbuild = int(config.get("nbuild", 0))
        s.dirty = 0
        cell_configure(s, config)
        self._configure_domain(config)
        s.p.bod = <Body*> malloc((n + 1) * sizeof(Body))
        qid[0] = 1.0
        qid[1] = 0.0
        qid[2] = 0.0
        qid[3] = 0.0
        if s.p.bod == NULL:
            raise MemoryError("cannot allocate the particle bodies")
        s.allsph = 1
        for i in range(n):
            # every body is prepared once here (shape constants); update_geometry only poses it. Spheres keep the
            # identity frame (update_geometry only moves them)
            init_body(&s.p.bod[i], &s.p.shape[8 * i], &s.p.x[3 * i], qid)
            if s.p.sph[i]:
                for a in range(9):
                    s.p.rot[9 * i + a] = 1.0 if a % 4 == 0 else 0.0
            else:
                s.allsph = 0
        with nogil:
            update_geometry(s)

    def _configure_domain(self, dict config):
        """The declared domain (``config["domain"]``: (2, 3) lo, hi) and its per-particle flags
        (``config["domain_left"]``: (n,) int32, mutated in place: 1 once a grain was found outside)."""
        cdef int a
        dom = config.get("domain")
        if dom is None:
            self.s.dom.on = 0
            self.s.dom.left = NULL
            self.s.dom.nleft = 0
            self.arrays.pop("domain_left", None)
            return
        lohi = np.asarray(dom, dtype=np.float64)
        left = config.get("domain_left")
        if not (isinstance(left, np.ndarray) and left.dtype == np.int32 and left.shape == (self.s.n,)
                and left.flags.c_contiguous and left.flags.writeable):
            raise ValueError("domain_left must be a writeable C-contiguous (n,) int32 array (mutated in place)")
        if lohi.shape != (2, 3) or not np.all(np.isfinite(lohi)) or not np.all(lohi[0] < lohi[1]):
            raise ValueError(f"domain must be (lo, hi), finite, lo < hi on every axis, got {dom!r}")
        self.arrays["domain_left"] = left
        self.s.dom.on = 1
        for a in range(3):
            self.s.dom.lo[a] = lohi[0, a]
            self.s.dom.hi[a] = lohi[1, a]
        self.s.dom.left = _iptr(left)
        self.s.dom.nleft = int(np.count_nonzero(left))

    def set_domain(self, dict config):
        """Declare (``config`` with ``domain`` and ``domain_left``, as at construction) or drop (``{}``) the
        domain, in place (no list rebuild)."""
        self._configure_domain(config)

    cdef object _step_error(self):
        """The exception of a failed step or force evaluation."""
        if self.s.bad:
            i = self.s.bad - 1
            x = tuple(float(v) for v in self.arrays["x"][i])
            return ValueError(
                f"particle {i} has a non-finite position {x} at step {self.s.step} (t = {self.s.time:.6g} s): the "
                "state has blown up (a time step too large for the contact stiffness, or a non-finite input "
                "value); the run stopped there")
        if self.s.cell.err:
            return cell_error(&self.s)
        return MemoryError("out of memory while building the contact list")

    def __dealloc__(self):
        free(self.s.p.bod)
        free(self.s.sc_off)
        free(self.s.sc_idx)
        free(self.s.bcnt)
        free(self.s.btime)
        free(self.s.bpart)
        free(self.s.cell.boff)
        contacts_free(&self.s.c)

    def run(self, long nsteps):
        """Advance ``nsteps`` steps without the GIL."""
        cdef long t
        cdef int err = 0
        with nogil:
            for t in range(nsteps):
                if step(&self.s) < 0:
                    err = 1
                    break
            if not err:
                domain_flag(&self.s)
        if err:
            raise self._step_error()

    def prepare(self):
        """Compute the forces of the current state if they are not valid yet (no time advance)."""
        cdef int err = 0
        with nogil:
            if not self.s.forces_valid:
                update_geometry(&self.s)
                err = compute_forces(&self.s, 0, 0.0)
        if err:
            raise self._step_error()

    def set_updaters(self, dict table):
        """Point the compiled updater table at ``table`` (arrays ``kind`` (U,) int32, ``trig`` (U, 4) int64,
        ``ipar`` (U, UPD_IPAR) int32, ``dpar`` (U, UPD_DPAR), ``state`` (U, UPD_STATE), ``fired`` (U,) int64),
        mutated in place while stepping; the engine keeps references to them."""
        cdef int nu = int(len(table["kind"]))
        kind = _i32(table["kind"], (nu,))
        trig = np.ascontiguousarray(table["trig"], dtype=np.int64)
        ipar = _i32(table["ipar"], (nu, UPD_IPAR))
        dpar = _f64(table["dpar"], (nu, UPD_DPAR))
        state = _f64(table["state"], (nu, UPD_STATE))
        fired = np.ascontiguousarray(table["fired"], dtype=np.int64)
        if trig.shape != (nu, 4) or fired.shape != (nu,):
            raise ValueError("updater table: trig must be (U, 4) and fired (U,) int64")
        for a, name in ((state, "state"), (fired, "fired")):
            if a is not table[name]:
                raise ValueError(f"updater table: {name} must be a C-contiguous array of its dtype (it is "
                                 "mutated in place)")
        for u in range(nu):
            k = int(kind[u])
            if k not in UPDATER_IDS:
                raise ValueError(f"unknown updater kind {k}")
            if k in UPDATER_NEEDS_CELL and not self.s.cell.periodic:
                raise ValueError(f"updater row {u}: {UPDATER_NEEDS_CELL[k]} needs a periodic cell")
            slots, optional = UPDATER_PLANES.get(k, ((), ()))
            walls = [ipar[u, a] for a in slots] + ([ipar[u, a] for a in optional]
                                                   if optional and ipar[u, optional[0]] >= 0 else [])
            for w in walls:
                if not 0 <= w < self.s.wl.npl:
                    raise ValueError(f"updater row {u}: wall {w} is not a plane of the wall table")
        self.arrays["upd_kind"] = kind
        self.arrays["upd_trig"] = trig
        self.arrays["upd_ipar"] = ipar
        self.arrays["upd_dpar"] = dpar
        self.arrays["upd_state"] = state
        self.arrays["upd_fired"] = fired
        self.s.up.n = nu
        self.s.up.kind = _iptr(kind)
        self.s.up.trig = <long*> (cnp.PyArray_DATA(trig) if nu else NULL)
        self.s.up.ipar = _iptr(ipar)
        self.s.up.dpar = _ptr(dpar)
        self.s.up.state = _ptr(state)
        self.s.up.fired = <long*> (cnp.PyArray_DATA(fired) if nu else NULL)

    def request_rebuild(self):
        """Rebuild the candidate list at the next force evaluation (history of persisting pairs is kept)."""
        self.s.dirty = 1

    def set_threads(self, int n):
        self.s.nthreads = max(1, n)
        free(self.s.bpart)          # sized by the thread count: allocated again at the next parallel step
        self.s.bpart = NULL
        self.s.bfront = NULL
        self.s.gpart = NULL
        self.s.gfront = NULL

    def invalidate_forces(self):
        self.s.forces_valid = 0

    def set_pair_tables(self, dict tables, int friction):
        """Replace the pair parameters (same number of materials) and the friction switch in place, keeping the
        contact list and its history; the forces are evaluated again at the next step."""
        pp = pair_param_array(tables)
        if pp.shape != self.arrays["pair_params"].shape:
            raise ValueError(f"pair tables of shape {pp.shape} do not replace those of shape "
                             f"{self.arrays['pair_params'].shape} (the number of materials is fixed)")
        self.arrays["pair_params"][...] = pp
        self.s.friction = 1 if friction else 0
        self.s.forces_valid = 0

    def refresh_geometry(self):
        with nogil:
            update_geometry(&self.s)

    def cell_state(self):
        """dict of the periodic cell (matrix, origin, velocity_gradient, href; copies), or None (dem/_cell.pxi)."""
        return cell_export(&self.s)

    @property
    def rolling(self):
        """int: the rolling model id (0: off)."""
        return int(self.s.roll)

    @property
    def bond(self):
        """int: the bond model id (0: off)."""
        return int(self.s.c.bond)

    def bond_counts(self):
        """(intact, broken): the bonds of the contact list by state (dem/bonds.py; (0, 0) without a bond model)."""
        cdef int k, intact = 0, broken = 0
        cdef double st
        if self.s.c.bond == BOND_NONE:
            return 0, 0
        for k in range(self.s.c.n):
            st = bond_history(&self.s.c, self.s.c.bond, k)[0]
            if st == 1.0:
                intact += 1
            elif st == 2.0:
                broken += 1
        return intact, broken

    def scalars(self):
        """dict of the scalar state (time, step, accumulators, timers)."""
        return {"time": self.s.time, "step": int(self.s.step), "time_base": self.s.tbase,
                "step_base": int(self.s.sbase), "dissipated": self.s.diss,
                "wall_work": self.s.wall_work, "nbuild": int(self.s.nbuild),
                "forces_valid": int(self.s.forces_valid), "skin": self.s.skin, "t_broad": self.s.t_broad,
                "t_contact": self.s.t_contact, "t_integrate": self.s.t_integrate, "n_candidates": int(self.s.c.n)}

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

    def _export(self, bint active_only, bint proofs):
        cdef int nc = self.s.c.n
        act = _view_i(self.s.c.act, nc, 1)
        idx = np.nonzero(act != 0)[0] if active_only else np.arange(nc)
        out = contacts_export(&self.s.c, idx, proofs)
        # public partner index: the facet index for facet contacts (the wall table puts the planes first)
        tri = out["kind"] == KIND_TRI
        out["j"][tri] -= self.s.wl.npl
        narrow = (out["stage"] == ST_NARROW_SEP) | (out["stage"] == ST_NARROW_HIT)
        out["support_calls"] = np.where(narrow, out["support_calls"], 0).astype(np.int32)
        return out

    def get_contacts(self, bint active_only=True):
        """Copy of the contact list: dict of arrays (see :meth:`dem.Simulation.contacts`); the fields are those
        of the registry ``dem/laws.py``."""
        return self._export(active_only, False)

    def measure_sums(self, bint pairs=False):
        """Contact and particle sums of :mod:`dem.measure` over the engine's own arrays (``dem/_measure.pxi``):
        ``stress_sum`` (3, 3) = sum f (x) l over the active contacts (:func:`contact_stress_sum`, not divided by the
        volume; ``pair_stress_sum`` + ``wall_stress_sum``), ``fabric_sum`` (3, 3), normal and contact force sums,
        per-particle ``coordination`` (n,) and ``net_force`` (n, 3), kinetic energies; ``pairs`` adds the (m, 2)
        particle indices of the active pairs. Evaluates the forces first when they are not valid."""
        self.prepare()
        return measure_sums_py(&self.s, pairs)

    def elastic_energy(self):
        cdef double e = 0.0
        cdef int k
        for k in range(self.s.c.n):
            if self.s.c.act[k]:
                e += self.s.c.eel[k]
        return e

    def export_list(self):
        """Candidate list with history and the Verlet reference (for checkpoints), plus the last contact outputs."""
        d = self._export(False, True)
        d["xref"] = self.arrays["xref"].copy()
        d["motion"] = self.arrays["mv"].copy()
        if self.s.cell.periodic:
            d["cell_motion"] = np.array([self.s.cell.cmv[0], self.s.cell.cmv[1], self.s.cell.cmv[2]])
        d["pl_disp"] = self.arrays["pl_disp"].copy()
        d["tri_disp"] = self.arrays["tri_disp"].copy()
        return d

    def import_list(self, dict d):
        """Restore a candidate list exported by :meth:`export_list` (bit-exact restart)."""
        cdef int m = len(d["i"])
        cdef int k
        d = dict(d)
        j = np.asarray(d["j"]).astype(np.int64).copy()
        j[np.asarray(d["kind"]) == KIND_TRI] += self.s.wl.npl
        d["j"] = j
        contacts_import(&self.s.c, d)
        for k in range(m):
            self.s.c.cdis[k] = 0.0
        self.arrays["xref"][...] = d["xref"]
        if "motion" in d and len(d["motion"]) == len(self.arrays["mv"]) and "gap_bound" in d and (
                not self.s.cell.periodic or "cell_motion" in d):
            self.arrays["mv"][...] = d["motion"]
            if self.s.cell.periodic:
                for k in range(3):
                    self.s.cell.cmv[k] = float(d["cell_motion"][k])
        else:
            # (a periodic list without the cell's motion bound: written when a deforming cell had no proofs)
            # (older checkpoints) no proofs carried: every pair is evaluated afresh once
            self.arrays["mv"][...] = 0.0
            for k in range(m):
                self.s.c.gsk[k] = -1.0
                self.s.c.cth[k] = -1.0
                self.s.c.dgl[k] = -1.0
                self.s.c.dlast[k] = 0.0
        self.arrays["pl_disp"][...] = d["pl_disp"]
        self.arrays["tri_disp"][...] = d["tri_disp"]
        if build_scatter_index(&self.s) < 0:
            raise MemoryError("cannot allocate the scatter index")
        self.s.dirty = 0

