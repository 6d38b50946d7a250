# Per contact (included by dem/_engine.pyx, after the law dem/_pair_law.pxi and the kernels dem/_pair_geom.pxi):
# geometry by kind -> law (dem/laws.py registry, dispatched by dem/_laws.pxi) -> record of the outputs the serial
# scatter adds to the particles and walls.


cdef inline double contact_irot(const Sys* s, int i, int j, int pair, const double* ra,
                                const double* rb) noexcept nogil:
    """Rotational inertia of a contact about its point (``ContactKin.irot``; see dem/_law.pxd)."""
    cdef double ia = (s.p.Imom[3 * i] + s.p.Imom[3 * i + 1] + s.p.Imom[3 * i + 2]) / 3.0 + s.p.m[i] * v_dot(ra, ra)
    cdef double ib
    if not pair:
        return ia
    ib = (s.p.Imom[3 * j] + s.p.Imom[3 * j + 1] + s.p.Imom[3 * j + 2]) / 3.0 + s.p.m[j] * v_dot(rb, rb)
    return ia * ib / (ia + ib)


cdef inline void record_contact(Sys* s, int k, int pair, const LawOut* o, double overlap, const double* p,
                                const double* n, const double* ra, const double* rb) noexcept nogil:
    """Outputs of slot k (force on the partner, torques about the mass centres: on i from -f at p, on the partner
    from f at p, plus the rolling torque). In the one-thread pair pass (``s.fuse``) a pair is added to its two
    particles here, in slot order -- the additions and their order are those of the ordered scatter, so the bits
    are the same -- and its scratch torques and dissipation are not stored."""
    cdef int a, i, j
    cdef double ta[3]
    cdef double tb[3]
    s.c.act[k] = 1
    s.c.ov[k] = overlap
    s.c.fnm[k] = o.fn
    s.c.eel[k] = o.e_el
    for a in range(3):
        s.c.cf[3 * k + a] = o.force[a]
        s.c.cp[3 * k + a] = p[a]
        s.c.cn[3 * k + a] = n[a]
    v_cross(ra, o.force, ta)
    for a in range(3):
        ta[a] = -ta[a]
    if pair:
        v_cross(rb, o.force, tb)
    if o.has_torque:
        for a in range(3):
            ta[a] += o.torque[a]
            if pair:
                tb[a] -= o.torque[a]
    if pair and s.fuse:
        s.fdiss += o.diss
        i = s.c.ci[k]
        j = s.c.cj[k]
        for a in range(3):
            s.p.F[3 * i + a] -= o.force[a]
            s.p.T[3 * i + a] += ta[a]
        for a in range(3):
            s.p.F[3 * j + a] += o.force[a]
            s.p.T[3 * j + a] += tb[a]
        return
    s.c.cdis[k] = o.diss
    for a in range(3):
        s.c.ta[3 * k + a] = ta[a]
        if pair:
            s.c.tb[3 * k + a] = tb[a]


# ----------------------------------------------------------------------------------------------- exact rejections
cdef inline double bound_gap(Sys* s, int i, int j, const double* xgj, const double* u) noexcept nogil:
    """Gap between the slabs of the bounds of :func:`support_bound` of i and j (geometric centre ``xgj``: its
    periodic image) along u (A -> B): when positive, a lower bound of the distance of the bodies (exact); -inf for
    u = 0."""
    cdef double m[3]
    cdef double nrm = v_dot(u, u)
    if not nrm > 0.0:
        return -INFINITY
    m[0] = -u[0]
    m[1] = -u[1]
    m[2] = -u[2]
    return -(support_bound(&s.p.shape[8 * i], s.p.sell[i], &s.p.xg[3 * i], &s.p.rot[9 * i], u)
             + support_bound(&s.p.shape[8 * j], s.p.sell[j], xgj, &s.p.rot[9 * j], m)) / sqrt(nrm)


cdef double direction_gap(const Body* a, const Body* b, const double* u) noexcept nogil:
    """Gap -(h_A(u) + h_B(-u)) / |u| between the supporting planes normal to u (A -> B): when positive, a lower
    bound of the distance of the bodies (exact: two support points of the contact kernel); -inf for u = 0."""
    cdef double m[3]
    cdef double nrm = v_dot(u, u)
    if not nrm > 0.0:
        return -INFINITY
    m[0] = -u[0]
    m[1] = -u[1]
    m[2] = -u[2]
    return -(body_h(a, u) + body_h(b, m)) / sqrt(nrm)


# ----------------------------------------------------------------------------------------------- one contact
cdef inline double _set(double* dst, double v) noexcept nogil:
    dst[0] = v
    return v


# the pair paths are compiled twice more (fused type bond_t, a compile-time switch like pbc_t): without a bond model
# (BOND_OFF: not a line of the bond support, the code of a scene without bonds) and with one (BOND_ON: pairs kept
# evaluated while their grains are apart, Law.keeps_separated, and the bond model added to the contact law)
ctypedef unsigned char BOND_OFF
ctypedef unsigned short BOND_ON
ctypedef fused bond_t:
    BOND_OFF
    BOND_ON


cdef inline void carry_direction(double* n, const double* wa, const double* wb, double dt) noexcept nogil:
    """Rotate the unit direction ``n`` with the mean spin of two grains over ``dt`` (first order, renormalised):
    the separating direction of a pair kept while its grains are apart turns with them."""
    cdef double th[3]
    cdef double dn[3]
    cdef double nrm
    cdef int a
    for a in range(3):
        th[a] = 0.5 * dt * (wa[a] + wb[a])
    v_cross(th, n, dn)
    for a in range(3):
        n[a] += dn[a]
    nrm = sqrt(v_dot(n, n))
    if nrm > 0.0:
        for a in range(3):
            n[a] /= nrm


cdef void sphere_pair_one(Sys* s, int k, int i, int j, const double* sh, pbc_t img, bond_t bnd) noexcept nogil:
    """Sphere-sphere candidate ``k`` = (i, j): the path of :func:`contact_one` for a pair of spheres without the
    generic contact record (same stages, same arithmetic: the forces are those of the general path bit for bit).
    Compiled twice (``pbc_t``, dem/_cell.pxi): plain, and for a periodic image of j shifted by ``sh``."""
    cdef int a, pid
    cdef double dv[3]
    cdef double d[3]
    cdef double c[3]
    cdef double xi[3]
    cdef double xj[3]
    cdef double p[3]
    cdef double ra[3]
    cdef double rb[3]
    cdef double va[3]
    cdef double vrel[3]
    cdef double d2, rr, dist, dsum, gap, r_i, r_j, ovl, meff, rstar
    cdef LawOut o
    cdef const double* wa
    cdef const double* wb
    cdef int engaged
    dsum = s.p.mv[i] + s.p.mv[j]
    if pbc_t is PBC_IMAGE:
        # the image also moves with the cell (dem/_cell.pxi: cell_image_motion)
        dsum = dsum + cell_image_motion(s, k)
    if (s.reuse & REUSE_GAPS) and s.prefilter and dsum < s.c.gsk[k]:
        # (nothing else to write: the evaluation that proved the gap ended the history and cleared the flag and
        # the overlap, and a list rebuild resets the proof; writing the same zeros again costs a store stream)
        s.c.stg[k] = ST_GAP
        return
    # a pair a model keeps evaluated while the grains are apart (an intact bond: never gap-skipped, gsk = -1)
    if bond_t is BOND_ON:
        engaged = contacts_engaged(&s.c, k)
    else:
        engaged = 0
    s.c.act[k] = 0
    for a in range(3):
        xi[a] = s.p.x[3 * i + a]
        if pbc_t is PBC_IMAGE:
            xj[a] = s.p.x[3 * j + a] + sh[a]
        else:
            xj[a] = s.p.x[3 * j + a]
        d[a] = xj[a] - xi[a]
    d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    rr = s.p.rad[i] + s.p.rad[j]
    gap = -1.0
    ovl = 0.0
    if d2 >= rr * rr and not engaged:
        s.c.stg[k] = ST_SPHERE
        gap = sqrt(d2) - rr
    else:
        # contact_sphere_sphere of dem._contact, inline (xg = x for spheres)
        r_i = s.p.shape[8 * i]
        r_j = s.p.shape[8 * j]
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
        s.c.nsc[k] = 0
        if ovl > 0.0:
            s.c.stg[k] = ST_NARROW_HIT
        else:
            s.c.stg[k] = ST_NARROW_SEP
            gap = -ovl
    if gap > 0.0 and (s.reuse & REUSE_GAPS) and not engaged:
        s.c.gsk[k] = dsum + gap * (1.0 - 1e-9) - 1e-10 * rr
    else:
        s.c.gsk[k] = -1.0
    if not (ovl > 0.0):
        contacts_clear_history(&s.c, k)
        s.c.ov[k] = 0.0
        if not engaged:
            return
    pid = s.p.mat[i] * s.nmat + s.p.mat[j]
    meff = s.p.m[i] * s.p.m[j] / (s.p.m[i] + s.p.m[j])
    wa = &s.p.w[3 * i]
    wb = &s.p.w[3 * j]
    for a in range(3):
        p[a] = 0.5 * ((xi[a] + r_i * c[a]) + (xj[a] - r_j * c[a]))
        ra[a] = p[a] - xi[a]
        rb[a] = p[a] - xj[a]
    v_cross(wa, ra, va)
    v_cross(wb, rb, vrel)
    for a in range(3):
        va[a] += s.p.v[3 * i + a]
        vrel[a] += s.p.v[3 * j + a] - va[a]
    if pbc_t is PBC_IMAGE:
        # the image moves with v_j + L h n (dem/_cell.pxi)
        cell_image_velocity(s, sh, dv)
        for a in range(3):
            vrel[a] += dv[a]
    if not (ovl > 0.0):
        # apart and engaged: the centre line is the normal, the midpoint of the surface points the point
        law_out_zero(&o)
        bond_eval(s, k, pid, ovl, c, vrel, meff, wa, wb, &o)
        record_contact(s, k, 1, &o, ovl, p, c, ra, rb)
        return
    rstar = 0.0
    if s.need_rstar:
        # the same history as the general path keeps (R* of the contact; exact and constant for two spheres)
        rstar = r_i * r_j / (r_i + r_j)
        s.c.rst[k] = rstar
    if s.friction:
        carry_spring(&s.c.ft[3 * k], c, wa, wb, s.dt, s.twist)
    law_eval(s, k, pid, ovl, c, vrel, meff, rstar, wa, wb, contact_irot(s, i, j, 1, ra, rb) if s.roll else 0.0,
             &o)
    if bond_t is BOND_ON:
        bond_eval(s, k, pid, ovl, c, vrel, meff, wa, wb, &o)
    record_contact(s, k, 1, &o, ovl, p, c, ra, rb)


# the sphere pair slots of a scene of spheres only (no periodic cell, no bond model, no rolling model): the C
# transcription of sphere_pair_one, law_eval and record_contact with the normal model out of the per-contact path
cdef extern from "_sphere_contact.h":
    ctypedef struct dem_sc_t:
        const double* x
        const double* v
        const double* w
        const double* m
        const double* rad
        const double* shape
        const double* mv
        const int* mat
        double* F
        double* T
        const int* ci
        const int* cj
        int* stg
        int* act
        int* nsc
        int* nag
        double* gsk
        double* ov
        double* fnm
        double* eel
        double* cf
        double* cp
        double* cn
        double* ft
        double* rst
        double* nrt
        double* cdis
        double* ta
        double* tb
        const double* pp
        int pp_stride
        int o_kn
        int o_kt
        int o_mu
        int o_damp
        int o_estar
        int o_gstar
        int nmat
        double dt
        int gskip
        int reuse_gaps
        int friction
        int twist
        int need_rstar
        int fuse
        int st_gap
        int st_sphere
        int st_hit
        int st_sep
    void dem_sphere_contacts(const dem_sc_t* P, int k0, int k1, int model, long* cnt, double* fdiss) noexcept nogil


cdef inline int sphere_kernel_model(const Sys* s) noexcept nogil:
    """The normal model of the C sphere kernel (0 linear, 1 hertz_mindlin) when it applies to the sphere pair
    slots of this scene (no rolling model; the caller checks: all spheres, no periodic cell, no bond model), else
    -1 (the slots take sphere_pair_one)."""
    if s.roll != ROLL_NONE or s.c.roll != ROLL_NONE:
        return -1
    if s.model == LAW_LINEAR:
        return 0
    if s.model == LAW_HERTZ_MINDLIN:
        return 1
    return -1


cdef void sphere_contacts(Sys* s, int k0, int k1, int model, long* cnt) noexcept nogil:
    """Sphere pair slots [k0, k1) by dem_sphere_contacts (dem/_sphere_contact.h): the results of
    :func:`sphere_pair_one` for each slot bit for bit, the gap skip and the stage counts of _eval_slots_of, and
    (``s.fuse``) the additions to the particles and to ``s.fdiss`` in slot order."""
    cdef dem_sc_t P
    cdef double scratch = 0.0
    cdef const double* pp0 = <const double*> s.pp
    P.x = s.p.x
    P.v = s.p.v
    P.w = s.p.w
    P.m = s.p.m
    P.rad = s.p.rad
    P.shape = s.p.shape
    P.mv = s.p.mv
    P.mat = s.p.mat
    P.F = s.p.F
    P.T = s.p.T
    P.ci = s.c.ci
    P.cj = s.c.cj
    P.stg = s.c.stg
    P.act = s.c.act
    P.nsc = s.c.nsc
    P.nag = s.c.nag
    P.gsk = s.c.gsk
    P.ov = s.c.ov
    P.fnm = s.c.fnm
    P.eel = s.c.eel
    P.cf = s.c.cf
    P.cp = s.c.cp
    P.cn = s.c.cn
    P.ft = s.c.ft
    P.rst = s.c.rst
    P.nrt = s.c.nrt
    P.cdis = s.c.cdis
    P.ta = s.c.ta
    P.tb = s.c.tb
    P.pp = pp0
    P.pp_stride = <int> (sizeof(PairParams) // sizeof(double))
    P.o_kn = <int> (&s.pp[0].kn - pp0)
    P.o_kt = <int> (&s.pp[0].kt - pp0)
    P.o_mu = <int> (&s.pp[0].mu - pp0)
    P.o_damp = <int> (&s.pp[0].damp - pp0)
    P.o_estar = <int> (&s.pp[0].estar - pp0)
    P.o_gstar = <int> (&s.pp[0].gstar - pp0)
    P.nmat = s.nmat
    P.dt = s.dt
    P.gskip = 1 if ((s.reuse & REUSE_GAPS) and s.prefilter) else 0
    P.reuse_gaps = 1 if (s.reuse & REUSE_GAPS) else 0
    P.friction = s.friction
    P.twist = s.twist
    P.need_rstar = s.need_rstar
    P.fuse = s.fuse
    P.st_gap = ST_GAP
    P.st_sphere = ST_SPHERE
    P.st_hit = ST_NARROW_HIT
    P.st_sep = ST_NARROW_SEP
    if s.fuse:
        dem_sphere_contacts(&P, k0, k1, model, cnt, &s.fdiss)
    else:
        dem_sphere_contacts(&P, k0, k1, model, cnt, &scratch)


cdef inline const double* _xg_of(Sys* s, int j, const double* xgs, pbc_t img) noexcept nogil:
    """Geometric centre of the partner: its own, or of its periodic image (``xgs``)."""
    if pbc_t is PBC_IMAGE:
        return xgs
    else:
        return &s.p.xg[3 * j]


cdef inline const double* _obc_of(Sys* s, int j, const double* obs, pbc_t img) noexcept nogil:
    """Box centre of the partner, or of its periodic image (``obs``)."""
    if pbc_t is PBC_IMAGE:
        return obs
    else:
        return &s.p.obc[3 * j]


cdef inline const Body* _bod_of(Sys* s, int j, const Body* bimg, pbc_t img) noexcept nogil:
    """Posed body of the partner, or of its periodic image (``bimg``)."""
    if pbc_t is PBC_IMAGE:
        return bimg
    else:
        return &s.p.bod[j]


cdef inline void contact_slot(Sys* s, int k, bond_t bnd) noexcept nogil:
    """Slot ``k`` without a periodic cell: a pair of spheres goes straight to :func:`sphere_pair_one` (the big
    general function is not entered for it), everything else to :func:`contact_one`."""
    cdef int i = s.c.ci[k]
    cdef int j = s.c.cj[k]
    if s.c.ck[k] == KIND_PAIR and s.p.sph[i] and s.p.sph[j]:
        sphere_pair_one(s, k, i, j, NULL, <PBC_PLAIN> 0, bnd)
    else:
        contact_one(s, k, NULL, <PBC_PLAIN> 0, bnd)


cdef void contact_one_periodic(Sys* s, int k, bond_t bnd) noexcept nogil:
    """Candidate ``k`` in a periodic cell (dem/_cell.pxi): the image path when the partner is a shifted image."""
    cdef double sh[3]
    if s.c.ck[k] == KIND_PAIR and cell_image(s, k, sh):
        contact_one(s, k, sh, <PBC_IMAGE> 0, bnd)
    else:
        contact_one(s, k, NULL, <PBC_PLAIN> 0, bnd)


cdef void contact_one(Sys* s, int k, const double* sh, pbc_t img, bond_t bnd) noexcept nogil:
    """Candidate ``k``, compiled twice (``pbc_t``, dem/_cell.pxi): plain (``sh`` unused: NULL), and with the
    partner j replaced by its periodic image shifted by ``sh`` (centre, box, posed body, velocity v_j + L sh)."""
    cdef int i = s.c.ci[k]
    cdef int j = s.c.cj[k]
    cdef int kind = s.c.ck[k]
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
    cdef double d2, rr, dist, meff, rstar, r_a, r_b, dsum, gap
    cdef LawOut o
    cdef const double* wb
    cdef ContactResult res
    cdef WarmInfo warm
    cdef Body bimg
    cdef double xgs[3]
    cdef double obs[3]
    cdef int engaged = 0
    cdef int apart = 0
    cdef int pf = s.prefilter
    cdef int pred = 0
    cdef double cpred[3]
    if kind == KIND_PAIR and s.p.sph[i] and s.p.sph[j]:
        sphere_pair_one(s, k, i, j, sh, img, bnd)
        return
    wz[0] = 0.0
    wz[1] = 0.0
    wz[2] = 0.0
    wb = wz
    mj = 0
    meff = 0.0
    d2 = 0.0
    rr = 0.0
    s.c.act[k] = 0
    if kind == KIND_PAIR:
        dsum = s.p.mv[i] + s.p.mv[j]
        if pbc_t is PBC_IMAGE:
            # the image also moves with the cell (dem/_cell.pxi: cell_image_motion)
            dsum = dsum + cell_image_motion(s, k)
        gap = -1.0
        if (s.reuse & REUSE_GAPS) and s.prefilter and dsum < s.c.gsk[k]:
            # separated at an earlier evaluation by a proved gap larger than the motion of both bodies since
            # (that evaluation ended the history and cleared the overlap: see sphere_pair_one)
            s.c.stg[k] = ST_GAP
            return
        # a pair a model keeps evaluated while the grains are apart (an intact bond): no rejection stage, the
        # narrow phase decides, and when it finds the grains apart its separating direction and support points
        # (warm-started from the last normal carried with the grains' mean spin) are the bond's normal and point
        if bond_t is BOND_ON:
            engaged = contacts_engaged(&s.c, k)
            if engaged:
                pf = 0
        if pbc_t is PBC_IMAGE:
            bimg = s.p.bod[j]
            for a in range(3):
                xgs[a] = s.p.xg[3 * j + a] + sh[a]
                obs[a] = s.p.obc[3 * j + a] + sh[a]
                bimg.pos[a] = bimg.pos[a] + sh[a]
                d[a] = (s.p.x[3 * j + a] + sh[a]) - s.p.x[3 * i + a]
        else:
            for a in range(3):
                d[a] = s.p.x[3 * j + a] - s.p.x[3 * i + a]
        d2 = v_dot(d, d)
        rr = s.p.rad[i] + s.p.rad[j]
        if d2 >= rr * rr and not engaged:
            stage = ST_SPHERE
            gap = sqrt(d2) - rr
        elif s.p.sph[i] and s.p.sph[j]:
            hit = contact_sphere_sphere(s.p.shape[8 * i], &s.p.xg[3 * i], s.p.shape[8 * j], _xg_of(s, j, xgs, img),
                                        &res)
            s.c.nsc[k] = 0
            stage = ST_NARROW_HIT if hit else ST_NARROW_SEP
            if not hit:
                gap = -res.overlap
        # (the rejections are skipped for pairs in contact at the last evaluation: they almost never separate
        # within a step, and the narrow phase decides them exactly anyway). Order by measured payoff: the bound
        # along the cached separating direction (~100 instructions) first: it takes 11% of the rejections
        # the oriented boxes (~330 instructions) made when they ran first; then the boxes, the centre-direction bound and
        # the exact cached direction (2 support calls).
        elif pf and s.c.hc[k] and s.c.stg[k] != ST_NARROW_HIT and _set(&gap, bound_gap(
                s, i, j, _xg_of(s, j, xgs, img), &s.c.ncache[3 * k])) > 1e-12 * rr:
            stage = ST_BOUND
            # the bound shapes lie in the boxes, whose points move up to kap times the motion bound: with the gap
            # divided by kap, the same test still rejects whenever the skip holds (bit-identical skips)
            gap = gap / (s.p.kap[i] if s.p.kap[i] > s.p.kap[j] else s.p.kap[j])
        elif pf and s.c.stg[k] != ST_NARROW_HIT and _set(&gap, obb_gap(
                &s.p.obc[3 * i], &s.p.rot[9 * i], &s.p.obh[3 * i], _obc_of(s, j, obs, img), &s.p.rot[9 * j], &s.p.obh[3 * j])) > 0.0:
            stage = ST_OBB
            gap = gap / (s.p.kap[i] if s.p.kap[i] > s.p.kap[j] else s.p.kap[j])
        elif pf and s.c.stg[k] != ST_NARROW_HIT and _set(&gap, bound_gap(s, i, j, _xg_of(s, j, xgs, img), d)) > 1e-12 * rr:
            # the centre line changes from step to step. A pair without a cached direction keeps it as its cached
            # separating direction, so that the next evaluation tests the same direction first and the skip stays
            # bit-identical; a pair with one keeps that (it is what a later narrow phase starts from) and gets no
            # skip from this stage
            stage = ST_BOUND
            if s.c.hc[k]:
                gap = -1.0
            else:
                dist = sqrt(d2)
                for a in range(3):
                    s.c.ncache[3 * k + a] = d[a] / dist
                s.c.hc[k] = 1
                gap = gap / (s.p.kap[i] if s.p.kap[i] > s.p.kap[j] else s.p.kap[j])
        elif (pf and s.c.hc[k] and s.c.stg[k] != ST_NARROW_HIT
              and _set(&gap, direction_gap(&s.p.bod[i], _bod_of(s, j, &bimg, img), &s.c.ncache[3 * k])) > 1e-12 * rr):
            stage = ST_SEP
        else:
            gap = -1.0
            warm.known_overlap = 0
            warm.skip_global = 0
            warm.f_max = 0.0
            if s.reuse and s.c.stg[k] == ST_NARROW_HIT:
                # persistent contact: its certificate holds while the motion since stays below its depth; the
                # depth along the warm normal can have grown by at most the motion since the last evaluation
                warm.known_overlap = 1 if ((s.reuse & REUSE_CERTS) and dsum < s.c.cth[k]) else 0
                warm.f_max = s.c.ov[k] + (dsum - s.c.dlast[k]) + 1e-12 * rr
                warm.skip_global = 1 if ((s.reuse & REUSE_SEARCHES) and s.c.dgl[k] >= 0.0
                                         and 2.0 * (dsum - s.c.dgl[k]) <= GLOBAL_TOL * s.c.ov[k]) else 0
            elif engaged and s.c.hc[k]:
                carry_direction(&s.c.ncache[3 * k], &s.p.w[3 * i], &s.p.w[3 * j], s.dt)
            pred = 0
            if ((s.reuse & REUSE_NORMALS) and s.c.stg[k] == ST_NARROW_HIT and s.c.nag[k] > 0
                    and not warm.skip_global):
                # warm start from the normal extrapolated with its rate (dem/_predict.pxi); the seed-search reuse,
                # whose proof is about the previous normal itself, keeps that one
                pred = predict_normal(&s.c.ncache[3 * k], &s.c.nrt[3 * k], cpred)
            hit = contact_bodies_warm(&s.p.bod[i], _bod_of(s, j, &bimg, img), &s.c.ncache[3 * k], s.c.hc[k], &s.tol, &warm, &res)
            s.c.hc[k] = 1
            s.c.nsc[k] = res.support_calls
            stage = ST_NARROW_HIT if hit and res.overlap > 0.0 else ST_NARROW_SEP
            if stage == ST_NARROW_HIT:
                if warm.eta > 0.0:
                    s.c.cth[k] = dsum + warm.eta
                elif not warm.reused:
                    s.c.cth[k] = -1.0
                s.c.dlast[k] = dsum
                if warm.global_done:
                    s.c.dgl[k] = dsum
                elif not warm.skip_global:
                    s.c.dgl[k] = -1.0
                # (counted in compute_forces from the per-slot flags)
                s.c.wfl[k] = warm.reused + 2 * warm.global_skipped + 4 * warm.global_done
                if s.reuse & REUSE_NORMALS:
                    track_normal(&s.c, k, &res, pred, cpred, warm.global_done or warm.global_skipped)
            else:
                s.c.cth[k] = -1.0
                s.c.dgl[k] = -1.0
                forget_normal(&s.c, k)
                if res.overlap < 0.0:
                    gap = -res.overlap
        if stage != ST_NARROW_HIT:
            # a proved gap (any rejection stage): skip the pair until the bodies may have closed it. Margins:
            # 1e-9 relative and 1e-10 of the pair's size (rounding, and the 1e-12 tolerances of the tests, which
            # must still reject while the skip holds)
            s.c.gsk[k] = (dsum + gap * (1.0 - 1e-9) - 1e-10 * rr) if ((s.reuse & REUSE_GAPS) and gap > 0.0
                                                                     and not engaged) else -1.0
        else:
            s.c.gsk[k] = -1.0
        if not (hit and res.overlap > 0.0):
            hit = 0
            apart = engaged
        if hit or apart:
            mj = s.p.mat[j]
            for a in range(3):
                vb[a] = s.p.v[3 * j + a]
            if pbc_t is PBC_IMAGE:
                cell_image_velocity(s, sh, xgs)
                for a in range(3):
                    vb[a] = vb[a] + xgs[a]
            wb = &s.p.w[3 * j]
            meff = s.p.m[i] * s.p.m[j] / (s.p.m[i] + s.p.m[j])
    else:
        # walls (dem/_walls.pxi): geometry of the wall type, and the partner velocity of its motion mode (never a
        # periodic image: walls and cells exclude each other)
        if pbc_t is PBC_PLAIN:
            hit = wall_geometry(s, kind, i, j, &stage, &res)
            if hit:
                mj = s.wl.mat[j]
                wall_velocity(s, j, vb)
                meff = s.p.m[i]
    s.c.stg[k] = stage
    if not hit:
        contacts_clear_history(&s.c, k)
        s.c.ov[k] = 0.0
        if not apart:
            return
    mi = s.p.mat[i]
    pid = mi * s.nmat + mj
    for a in range(3):
        p[a] = 0.5 * (res.point_a[a] + res.point_b[a])
        ra[a] = p[a] - s.p.x[3 * i + a]
    v_cross(&s.p.w[3 * i], ra, va)
    for a in range(3):
        va[a] += s.p.v[3 * i + a]
    if kind == KIND_PAIR:
        for a in range(3):
            if pbc_t is PBC_IMAGE:
                rb[a] = p[a] - (s.p.x[3 * j + a] + sh[a])
            else:
                rb[a] = p[a] - s.p.x[3 * j + a]
        v_cross(wb, rb, vrel)
        for a in range(3):
            vrel[a] += vb[a] - va[a]
    else:
        for a in range(3):
            vrel[a] = vb[a] - va[a]
    if apart:
        law_out_zero(&o)
        bond_eval(s, k, pid, res.overlap, res.normal, vrel, meff, &s.p.w[3 * i], wb, &o)
        record_contact(s, k, 1, &o, res.overlap, p, res.normal, ra, rb)
        return
    # equivalent curvature radius (the models that need it), frozen at first touch: the Hertz force kh(R*) d^1.5 is
    # then the gradient of the reported elastic energy 0.4 kh d^2.5 for the whole contact (a radius re-evaluated at
    # every step at the moving contact point makes the law non-conservative on PSEs: +2.6% energy at eps 0.5, +48%
    # at 1.9)
    rstar = s.c.rst[k]
    if s.need_rstar and not (rstar > 0.0):
        if s.p.sph[i]:
            r_a = s.p.shape[8 * i]
        else:
            r_a = gauss_radius(&s.p.shape[8 * i], &s.p.qs[4 * i], res.normal, s.p.rad[i])
        if kind == KIND_PAIR:
            if s.p.sph[j]:
                r_b = s.p.shape[8 * j]
            else:
                for a in range(3):
                    nb[a] = -res.normal[a]
                r_b = gauss_radius(&s.p.shape[8 * j], &s.p.qs[4 * j], nb, s.p.rad[j])
            rstar = r_a * r_b / (r_a + r_b)
        else:
            rstar = r_a
        s.c.rst[k] = rstar
    if s.friction:
        carry_spring(&s.c.ft[3 * k], res.normal, &s.p.w[3 * i], wb, s.dt, s.twist)
    law_eval(s, k, pid, res.overlap, res.normal, vrel, meff, rstar, &s.p.w[3 * i], wb,
             contact_irot(s, i, j, kind == KIND_PAIR, ra, rb) if s.roll else 0.0, &o)
    if bond_t is BOND_ON:
        if kind == KIND_PAIR:
            bond_eval(s, k, pid, res.overlap, res.normal, vrel, meff, &s.p.w[3 * i], wb, &o)
    record_contact(s, k, kind == KIND_PAIR, &o, res.overlap, p, res.normal, ra, rb)

