/* The sphere-sphere contact slots of a scene of spheres only (included by dem/_engine.pyx through dem/_pair.pxi).
 *
 * dem_sphere_contacts: sphere_pair_one of dem/_pair.pxi (plain partner, no bond model, no rolling model) with the
 * composed law law_eval of dem/_pair_law.pxi (normal model "linear" or "hertz_mindlin": dem/_law_linear.pxd,
 * dem/_law_hertz.pxd; the Coulomb spring coulomb_spring and carry_spring of dem/_law_coulomb.pxd) and the record
 * record_contact, for the slots [k0, k1), with the gap skip and the stage count of _eval_slots_of
 * (dem/_engine.pyx). The normal model is a compile-time constant of each loop (the model switch is out of the
 * per-contact path), the contact's values stay in registers (no ContactKin / LawOut / NormalOut in memory, the
 * spring loaded once and stored once) and the slot's arrays are read through local pointers.
 *
 * Every value is computed by the same IEEE operations in the same order as the Cython code (this is its
 * transcription, and the engine is built with -ffp-contract=off); stores of independent values are reordered
 * only. tests/test_sphere_contacts.py checks it bit for bit against the generic path: change both or neither. */
#ifndef DEM_SPHERE_CONTACT_H
#define DEM_SPHERE_CONTACT_H
#include <math.h>
#include <stddef.h>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

typedef struct {
    /* particles */
    const double *x, *v, *w, *m, *rad, *shape, *mv;
    const int* mat;
    double *F, *T;      /* the one-thread pass (s.fuse): each pair added to its two particles in slot order */
    /* contact slots */
    const int *ci, *cj;
    int *stg, *act, *nsc, *nag;
    double *gsk, *ov, *fnm, *eel, *cf, *cp, *cn, *ft, *rst, *nrt, *cdis, *ta, *tb;
    /* pair parameters: nmat x nmat records of pp_stride doubles; field offsets in doubles */
    const double* pp;
    int pp_stride, o_kn, o_kt, o_mu, o_damp, o_estar, o_gstar;
    int nmat;
    double dt;
    int gskip;          /* (reuse & REUSE_GAPS) and prefilter: the gap skip is on */
    int reuse_gaps;     /* reuse & REUSE_GAPS: separated pairs get a proved gap */
    int friction, twist, need_rstar, fuse;
    int st_gap, st_sphere, st_hit, st_sep;   /* the stage codes (ST_* of dem/_state.pxi) */
} dem_sc_t;

#if defined(__GNUC__)
#define DEM_SC_INLINE static inline __attribute__((always_inline))
#else
#define DEM_SC_INLINE static inline
#endif

/* the geometry of slot k = (i, j) that the gap skip did not take (the part of sphere_pair_one before the law):
 * stage, count, proved gap; a pair apart ends its history. Returns 1 when the spheres touch: the normal and the
 * overlap are then stored (cn, ov: outputs of the record) for the law stage, which reads them back. */
DEM_SC_INLINE int dem_sphere_geom1(const dem_sc_t* P, int k, int i, int j, double dsum, long* cnt) {
    /* (pointers to the rows: with -fwrapv, int offsets such as 3 * i + 1 are computed and extended one by one) */
    const double* xi = P->x + 3 * (ptrdiff_t) i;
    const double* xj = P->x + 3 * (ptrdiff_t) j;
    double* cn = P->cn + 3 * (ptrdiff_t) k;
    double* ft = P->ft + 3 * (ptrdiff_t) k;
    double* nrt = P->nrt + 3 * (ptrdiff_t) k;
    double d0, d1, d2v, d2, rr, gap, ovl, dist, c0, c1, c2;
    int st;
    d0 = xj[0] - xi[0];
    d1 = xj[1] - xi[1];
    d2v = xj[2] - xi[2];
    d2 = ((d0 * d0) + (d1 * d1)) + (d2v * d2v);
    rr = P->rad[i] + P->rad[j];
    gap = -1.0;
    ovl = 0.0;
    if (d2 >= rr * rr) {
        st = P->st_sphere;
        gap = sqrt(d2) - rr;
    } else {
        dist = sqrt(d2);
        c0 = 1.0;
        c1 = 0.0;
        c2 = 0.0;
        if (dist > 0.0) {
            c0 = d0 / dist;
            c1 = d1 / dist;
            c2 = d2v / dist;
        }
        ovl = (P->shape[8 * (ptrdiff_t) i] + P->shape[8 * (ptrdiff_t) j]) - dist;
        P->nsc[k] = 0;
        if (ovl > 0.0) {
            P->stg[k] = P->st_hit;
            cnt[P->st_hit] += 1;
            P->gsk[k] = -1.0;
            P->ov[k] = ovl;
            cn[0] = c0;
            cn[1] = c1;
            cn[2] = c2;
            return 1;
        }
        st = P->st_sep;
        gap = -ovl;
    }
    P->stg[k] = st;
    cnt[st] += 1;
    if (gap > 0.0 && P->reuse_gaps)
        P->gsk[k] = (dsum + (gap * (1.0 - 1e-9))) - (1e-10 * rr);
    else
        P->gsk[k] = -1.0;
    P->act[k] = 0;
    /* contacts_clear_history (no rolling model: no rolling spring) and the overlap */
    P->rst[k] = 0.0;
    ft[0] = 0.0;
    ft[1] = 0.0;
    ft[2] = 0.0;
    nrt[0] = 0.0;
    nrt[1] = 0.0;
    nrt[2] = 0.0;
    P->nag[k] = 0;
    P->ov[k] = 0.0;
    return 0;
}

/* the law and the record of touching slot k = (i, j) (the rest of sphere_pair_one, law_eval, record_contact);
 * model 0: linear, 1: hertz_mindlin. Returns the dissipation of the evaluation (the caller adds it in slot
 * order when P->fuse). */
DEM_SC_INLINE double dem_sphere_law1(const dem_sc_t* P, ptrdiff_t k, ptrdiff_t i, ptrdiff_t j, int model) {
    const double xi0 = P->x[3 * i], xi1 = P->x[3 * i + 1], xi2 = P->x[3 * i + 2];
    const double xj0 = P->x[3 * j], xj1 = P->x[3 * j + 1], xj2 = P->x[3 * j + 2];
    const double c0 = P->cn[3 * k], c1 = P->cn[3 * k + 1], c2 = P->cn[3 * k + 2];
    const double ovl = P->ov[k];
    const double r_i = P->shape[8 * i], r_j = P->shape[8 * j];
    double meff, p0, p1, p2, ra0, ra1, ra2, rb0, rb1, rb2, va0, va1, va2, vr0, vr1, vr2;
    double rstar, vn, fel, fd, kt, e_el, fn, diss, f0x, f1x, f2x;
    double t0, t1, t2, ta0, ta1, ta2, tb0, tb1, tb2;
    const double *wa, *wb, *vi, *vj, *pp;
    double* ft;
    int pid;
    pid = P->mat[i] * P->nmat + P->mat[j];
    pp = P->pp + (size_t) pid * (size_t) P->pp_stride;
    meff = (P->m[i] * P->m[j]) / (P->m[i] + P->m[j]);
    wa = P->w + 3 * i;
    wb = P->w + 3 * j;
    vi = P->v + 3 * i;
    vj = P->v + 3 * j;
    p0 = 0.5 * ((xi0 + (r_i * c0)) + (xj0 - (r_j * c0)));
    p1 = 0.5 * ((xi1 + (r_i * c1)) + (xj1 - (r_j * c1)));
    p2 = 0.5 * ((xi2 + (r_i * c2)) + (xj2 - (r_j * c2)));
    ra0 = p0 - xi0;
    ra1 = p1 - xi1;
    ra2 = p2 - xi2;
    rb0 = p0 - xj0;
    rb1 = p1 - xj1;
    rb2 = p2 - xj2;
    /* va = wa x ra + v_i; vrel = wb x rb + (v_j - va) */
    va0 = ((wa[1] * ra2) - (wa[2] * ra1)) + vi[0];
    va1 = ((wa[2] * ra0) - (wa[0] * ra2)) + vi[1];
    va2 = ((wa[0] * ra1) - (wa[1] * ra0)) + vi[2];
    vr0 = ((wb[1] * rb2) - (wb[2] * rb1)) + (vj[0] - va0);
    vr1 = ((wb[2] * rb0) - (wb[0] * rb2)) + (vj[1] - va1);
    vr2 = ((wb[0] * rb1) - (wb[1] * rb0)) + (vj[2] - va2);
    rstar = 0.0;
    if (P->need_rstar) {
        rstar = (r_i * r_j) / (r_i + r_j);
        P->rst[k] = rstar;
    }
    ft = P->ft + 3 * k;
    /* law_eval: the normal model */
    vn = ((vr0 * c0) + (vr1 * c1)) + (vr2 * c2);
    if (model == 0) {
        double kn = pp[P->o_kn];
        fel = kn * ovl;
        fd = ((-pp[P->o_damp]) * sqrt(meff * kn)) * vn;
        kt = pp[P->o_kt];
        e_el = ((0.5 * kn) * ovl) * ovl;
    } else {
        double sd = sqrt(ovl);
        double sr = sqrt(rstar);
        double kh = ((4.0 / 3.0) * pp[P->o_estar]) * sr;
        fel = (kh * ovl) * sd;
        fd = (((-pp[P->o_damp]) * sqrt(meff * kh)) * sqrt(sd)) * vn;
        kt = ((8.0 * pp[P->o_gstar]) * sr) * sd;
        e_el = (((0.4 * kh) * ovl) * ovl) * sd;
    }
    fn = fel + fd;
    diss = ((-fd) * vn) * P->dt;
    f0x = fn * c0;
    f1x = fn * c1;
    f2x = fn * c2;
    if (P->friction) {
        double s0 = ft[0], s1 = ft[1], s2 = ft[2];
        double dt = P->dt;
        /* carry_spring */
        double g0 = ((s0 * s0) + (s1 * s1)) + (s2 * s2);
        if (g0 != 0.0) {
            double fdn = ((s0 * c0) + (s1 * c1)) + (s2 * c2);
            double g1, sc;
            s0 = s0 - (fdn * c0);
            s1 = s1 - (fdn * c1);
            s2 = s2 - (fdn * c2);
            if (P->twist) {
                double om = (0.5 * dt) * ((((wa[0] + wb[0]) * c0) + ((wa[1] + wb[1]) * c1))
                                          + ((wa[2] + wb[2]) * c2));
                double x0 = (c1 * s2) - (c2 * s1);
                double x1 = (c2 * s0) - (c0 * s2);
                double x2 = (c0 * s1) - (c1 * s0);
                s0 = s0 + (om * x0);
                s1 = s1 + (om * x1);
                s2 = s2 + (om * x2);
            }
            g1 = ((s0 * s0) + (s1 * s1)) + (s2 * s2);
            if (g1 > 0.0) {
                sc = sqrt(g0 / g1);
                s0 = s0 * sc;
                s1 = s1 * sc;
                s2 = s2 * sc;
            }
        }
        /* coulomb_spring (law_eval: friction on, mu > 0 and kt > 0) */
        {
            double mu = pp[P->o_mu];
            if (mu > 0.0 && kt > 0.0) {
                double e_old = (0.5 * (((s0 * s0) + (s1 * s1)) + (s2 * s2))) / kt;
                double vt0 = vr0 - (vn * c0);
                double vt1 = vr1 - (vn * c1);
                double vt2 = vr2 - (vn * c2);
                double fmax, n2, f2;
                s0 = s0 - ((kt * vt0) * dt);
                s1 = s1 - ((kt * vt1) * dt);
                s2 = s2 - ((kt * vt2) * dt);
                fmax = mu * (fn > 0.0 ? fn : 0.0);
                n2 = ((s0 * s0) + (s1 * s1)) + (s2 * s2);
                /* v_cap */
                if (n2 > fmax * fmax) {
                    double sc = n2 > 0.0 ? fmax / sqrt(n2) : 0.0;
                    s0 = s0 * sc;
                    s1 = s1 * sc;
                    s2 = s2 * sc;
                    f2 = fmax * fmax;
                } else {
                    f2 = n2;
                }
                diss = diss + (((-(((s0 * vt0) + (s1 * vt1)) + (s2 * vt2))) * dt) - (((0.5 * f2) / kt) - e_old));
                e_el = e_el + ((0.5 * f2) / kt);
                f0x = f0x + s0;
                f1x = f1x + s1;
                f2x = f2x + s2;
            }
        }
        ft[0] = s0;
        ft[1] = s1;
        ft[2] = s2;
    }
    /* record_contact (no rolling torque; the overlap and the normal are stored) */
    P->act[k] = 1;
    P->fnm[k] = fn;
    P->eel[k] = e_el;
    P->cf[3 * k] = f0x;
    P->cf[3 * k + 1] = f1x;
    P->cf[3 * k + 2] = f2x;
    P->cp[3 * k] = p0;
    P->cp[3 * k + 1] = p1;
    P->cp[3 * k + 2] = p2;
    t0 = (ra1 * f2x) - (ra2 * f1x);
    t1 = (ra2 * f0x) - (ra0 * f2x);
    t2 = (ra0 * f1x) - (ra1 * f0x);
    ta0 = -t0;
    ta1 = -t1;
    ta2 = -t2;
    tb0 = (rb1 * f2x) - (rb2 * f1x);
    tb1 = (rb2 * f0x) - (rb0 * f2x);
    tb2 = (rb0 * f1x) - (rb1 * f0x);
    if (P->fuse) {
        double* Fi = P->F + 3 * i;
        double* Ti = P->T + 3 * i;
        double* Fj = P->F + 3 * j;
        double* Tj = P->T + 3 * j;
        Fi[0] = Fi[0] - f0x;
        Ti[0] = Ti[0] + ta0;
        Fi[1] = Fi[1] - f1x;
        Ti[1] = Ti[1] + ta1;
        Fi[2] = Fi[2] - f2x;
        Ti[2] = Ti[2] + ta2;
        Fj[0] = Fj[0] + f0x;
        Tj[0] = Tj[0] + tb0;
        Fj[1] = Fj[1] + f1x;
        Tj[1] = Tj[1] + tb1;
        Fj[2] = Fj[2] + f2x;
        Tj[2] = Tj[2] + tb2;
        return diss;
    }
    P->cdis[k] = diss;
    P->ta[3 * k] = ta0;
    P->ta[3 * k + 1] = ta1;
    P->ta[3 * k + 2] = ta2;
    P->tb[3 * k] = tb0;
    P->tb[3 * k + 1] = tb1;
    P->tb[3 * k + 2] = tb2;
    return diss;
}

#if defined(__SSE2__)
/* two touching slots ka < kb through dem_sphere_law1's operations in the two lanes of packed registers (packed
 * add, sub, mul, div and sqrt round exactly as their scalar forms; the branches of one contact are masks that
 * select, per lane, the value its branch computes); the particles get ka's additions, then kb's, and ``acc`` ka's
 * dissipation, then kb's (P->fuse). */
#define DEM_L2(a, b) _mm_loadh_pd(_mm_load_sd(a), (b))
#define DEM_S2(a, b, v) do { __m128d v_ = (v); _mm_storel_pd((a), v_); _mm_storeh_pd((b), v_); } while (0)
#define DEM_M(a, b) _mm_mul_pd((a), (b))
#define DEM_A(a, b) _mm_add_pd((a), (b))
#define DEM_S(a, b) _mm_sub_pd((a), (b))
#define DEM_DOT(a0, a1, a2, b0, b1, b2) DEM_A(DEM_A(DEM_M(a0, b0), DEM_M(a1, b1)), DEM_M(a2, b2))

DEM_SC_INLINE __m128d dem_sel2(__m128d m, __m128d a, __m128d b) {
    return _mm_or_pd(_mm_and_pd(m, a), _mm_andnot_pd(m, b));
}

DEM_SC_INLINE void dem_sphere_law2(const dem_sc_t* P, ptrdiff_t ka, ptrdiff_t ia, ptrdiff_t ja, ptrdiff_t kb,
                                   ptrdiff_t ib, ptrdiff_t jb, int model,
                                   double* acc) {
    const double *xa = P->x + 3 * ia, *xb = P->x + 3 * ib, *ya = P->x + 3 * ja, *yb = P->x + 3 * jb;
    const double *na = P->cn + 3 * ka, *nb = P->cn + 3 * kb;
    const double* ppa = P->pp + (size_t) (P->mat[ia] * P->nmat + P->mat[ja]) * (size_t) P->pp_stride;
    const double* ppb = P->pp + (size_t) (P->mat[ib] * P->nmat + P->mat[jb]) * (size_t) P->pp_stride;
    const double *waa = P->w + 3 * ia, *wab = P->w + 3 * ib, *wba = P->w + 3 * ja, *wbb = P->w + 3 * jb;
    const double *vaa = P->v + 3 * ia, *vab = P->v + 3 * ib, *vba = P->v + 3 * ja, *vbb = P->v + 3 * jb;
    const __m128d half = _mm_set1_pd(0.5);
    const __m128d zero = _mm_setzero_pd();
    const __m128d sgn = _mm_set1_pd(-0.0);
    const __m128d dt = _mm_set1_pd(P->dt);
    __m128d xi0, xi1, xi2, xj0, xj1, xj2, c0, c1, c2, ovl, r_i, r_j, mi, mj, meff;
    __m128d p0, p1, p2, ra0, ra1, ra2, rb0, rb1, rb2, va0, va1, va2, vr0, vr1, vr2;
    __m128d rstar, vn, fel, fd, kt, e_el, fn, diss, f0, f1, f2, t0, t1, t2, u0, u1, u2;
    xi0 = DEM_L2(xa, xb);
    xi1 = DEM_L2(xa + 1, xb + 1);
    xi2 = DEM_L2(xa + 2, xb + 2);
    xj0 = DEM_L2(ya, yb);
    xj1 = DEM_L2(ya + 1, yb + 1);
    xj2 = DEM_L2(ya + 2, yb + 2);
    c0 = DEM_L2(na, nb);
    c1 = DEM_L2(na + 1, nb + 1);
    c2 = DEM_L2(na + 2, nb + 2);
    ovl = DEM_L2(P->ov + ka, P->ov + kb);
    r_i = DEM_L2(P->shape + 8 * ia, P->shape + 8 * ib);
    r_j = DEM_L2(P->shape + 8 * ja, P->shape + 8 * jb);
    mi = DEM_L2(P->m + ia, P->m + ib);
    mj = DEM_L2(P->m + ja, P->m + jb);
    meff = _mm_div_pd(DEM_M(mi, mj), DEM_A(mi, mj));
    p0 = DEM_M(half, DEM_A(DEM_A(xi0, DEM_M(r_i, c0)), DEM_S(xj0, DEM_M(r_j, c0))));
    p1 = DEM_M(half, DEM_A(DEM_A(xi1, DEM_M(r_i, c1)), DEM_S(xj1, DEM_M(r_j, c1))));
    p2 = DEM_M(half, DEM_A(DEM_A(xi2, DEM_M(r_i, c2)), DEM_S(xj2, DEM_M(r_j, c2))));
    DEM_S2(P->cp + 3 * ka, P->cp + 3 * kb, p0);
    DEM_S2(P->cp + 3 * ka + 1, P->cp + 3 * kb + 1, p1);
    DEM_S2(P->cp + 3 * ka + 2, P->cp + 3 * kb + 2, p2);
    ra0 = DEM_S(p0, xi0);
    ra1 = DEM_S(p1, xi1);
    ra2 = DEM_S(p2, xi2);
    rb0 = DEM_S(p0, xj0);
    rb1 = DEM_S(p1, xj1);
    rb2 = DEM_S(p2, xj2);
    {
        const __m128d wa0 = DEM_L2(waa, wab), wa1 = DEM_L2(waa + 1, wab + 1), wa2 = DEM_L2(waa + 2, wab + 2);
        const __m128d wb0 = DEM_L2(wba, wbb), wb1 = DEM_L2(wba + 1, wbb + 1), wb2 = DEM_L2(wba + 2, wbb + 2);
        va0 = DEM_A(DEM_S(DEM_M(wa1, ra2), DEM_M(wa2, ra1)), DEM_L2(vaa, vab));
        va1 = DEM_A(DEM_S(DEM_M(wa2, ra0), DEM_M(wa0, ra2)), DEM_L2(vaa + 1, vab + 1));
        va2 = DEM_A(DEM_S(DEM_M(wa0, ra1), DEM_M(wa1, ra0)), DEM_L2(vaa + 2, vab + 2));
        vr0 = DEM_A(DEM_S(DEM_M(wb1, rb2), DEM_M(wb2, rb1)), DEM_S(DEM_L2(vba, vbb), va0));
        vr1 = DEM_A(DEM_S(DEM_M(wb2, rb0), DEM_M(wb0, rb2)), DEM_S(DEM_L2(vba + 1, vbb + 1), va1));
        vr2 = DEM_A(DEM_S(DEM_M(wb0, rb1), DEM_M(wb1, rb0)), DEM_S(DEM_L2(vba + 2, vbb + 2), va2));
    }
    rstar = zero;
    if (P->need_rstar) {
        rstar = _mm_div_pd(DEM_M(r_i, r_j), DEM_A(r_i, r_j));
        DEM_S2(P->rst + ka, P->rst + kb, rstar);
    }
    vn = DEM_DOT(vr0, vr1, vr2, c0, c1, c2);
    if (model == 0) {
        const __m128d kn = DEM_L2(ppa + P->o_kn, ppb + P->o_kn);
        const __m128d damp = DEM_L2(ppa + P->o_damp, ppb + P->o_damp);
        fel = DEM_M(kn, ovl);
        fd = DEM_M(DEM_M(_mm_xor_pd(damp, sgn), _mm_sqrt_pd(DEM_M(meff, kn))), vn);
        kt = DEM_L2(ppa + P->o_kt, ppb + P->o_kt);
        e_el = DEM_M(DEM_M(DEM_M(half, kn), ovl), ovl);
    } else {
        const __m128d estar = DEM_L2(ppa + P->o_estar, ppb + P->o_estar);
        const __m128d gstar = DEM_L2(ppa + P->o_gstar, ppb + P->o_gstar);
        const __m128d damp = DEM_L2(ppa + P->o_damp, ppb + P->o_damp);
        const __m128d sd = _mm_sqrt_pd(ovl);
        const __m128d sr = _mm_sqrt_pd(rstar);
        const __m128d kh = DEM_M(DEM_M(_mm_set1_pd(4.0 / 3.0), estar), sr);
        fel = DEM_M(DEM_M(kh, ovl), sd);
        fd = DEM_M(DEM_M(DEM_M(_mm_xor_pd(damp, sgn), _mm_sqrt_pd(DEM_M(meff, kh))), _mm_sqrt_pd(sd)), vn);
        kt = DEM_M(DEM_M(DEM_M(_mm_set1_pd(8.0), gstar), sr), sd);
        e_el = DEM_M(DEM_M(DEM_M(DEM_M(_mm_set1_pd(0.4), kh), ovl), ovl), sd);
    }
    fn = DEM_A(fel, fd);
    diss = DEM_M(DEM_M(_mm_xor_pd(fd, sgn), vn), dt);
    f0 = DEM_M(fn, c0);
    f1 = DEM_M(fn, c1);
    f2 = DEM_M(fn, c2);
    if (P->friction) {
        double* fta = P->ft + 3 * ka;
        double* ftb = P->ft + 3 * kb;
        __m128d s0 = DEM_L2(fta, ftb), s1 = DEM_L2(fta + 1, ftb + 1), s2 = DEM_L2(fta + 2, ftb + 2);
        __m128d mu, mc;
        int bc;
        /* carry_spring: lanes with g0 == 0 keep their spring, lanes with g1 > 0 rescale (the masks select only
         * when the lanes differ) */
        const __m128d g0 = DEM_DOT(s0, s1, s2, s0, s1, s2);
        const int b0 = _mm_movemask_pd(_mm_cmpneq_pd(g0, zero));
        if (b0) {
            const __m128d fdn = DEM_DOT(s0, s1, s2, c0, c1, c2);
            __m128d g1, sc, m1, m0;
            int b1;
            t0 = DEM_S(s0, DEM_M(fdn, c0));
            t1 = DEM_S(s1, DEM_M(fdn, c1));
            t2 = DEM_S(s2, DEM_M(fdn, c2));
            if (P->twist) {
                const __m128d wa0 = DEM_L2(waa, wab), wa1 = DEM_L2(waa + 1, wab + 1);
                const __m128d wa2 = DEM_L2(waa + 2, wab + 2);
                const __m128d wb0 = DEM_L2(wba, wbb), wb1 = DEM_L2(wba + 1, wbb + 1);
                const __m128d wb2 = DEM_L2(wba + 2, wbb + 2);
                const __m128d om = DEM_M(_mm_set1_pd(0.5 * P->dt),
                                         DEM_A(DEM_A(DEM_M(DEM_A(wa0, wb0), c0), DEM_M(DEM_A(wa1, wb1), c1)),
                                               DEM_M(DEM_A(wa2, wb2), c2)));
                const __m128d x0 = DEM_S(DEM_M(c1, t2), DEM_M(c2, t1));
                const __m128d x1 = DEM_S(DEM_M(c2, t0), DEM_M(c0, t2));
                const __m128d x2 = DEM_S(DEM_M(c0, t1), DEM_M(c1, t0));
                t0 = DEM_A(t0, DEM_M(om, x0));
                t1 = DEM_A(t1, DEM_M(om, x1));
                t2 = DEM_A(t2, DEM_M(om, x2));
            }
            g1 = DEM_DOT(t0, t1, t2, t0, t1, t2);
            m1 = _mm_cmpgt_pd(g1, zero);
            b1 = _mm_movemask_pd(m1);
            if (b1) {
                sc = _mm_sqrt_pd(_mm_div_pd(g0, g1));
                if (b1 == 3) {
                    t0 = DEM_M(t0, sc);
                    t1 = DEM_M(t1, sc);
                    t2 = DEM_M(t2, sc);
                } else {
                    t0 = dem_sel2(m1, DEM_M(t0, sc), t0);
                    t1 = dem_sel2(m1, DEM_M(t1, sc), t1);
                    t2 = dem_sel2(m1, DEM_M(t2, sc), t2);
                }
            }
            if (b0 == 3) {
                s0 = t0;
                s1 = t1;
                s2 = t2;
            } else {
                m0 = _mm_cmpneq_pd(g0, zero);
                s0 = dem_sel2(m0, t0, s0);
                s1 = dem_sel2(m0, t1, s1);
                s2 = dem_sel2(m0, t2, s2);
            }
        }
        /* coulomb_spring in the lanes with mu > 0 and kt > 0 */
        mu = DEM_L2(ppa + P->o_mu, ppb + P->o_mu);
        mc = _mm_and_pd(_mm_cmpgt_pd(mu, zero), _mm_cmpgt_pd(kt, zero));
        bc = _mm_movemask_pd(mc);
        if (bc) {
            const __m128d e_old = _mm_div_pd(DEM_M(half, DEM_DOT(s0, s1, s2, s0, s1, s2)), kt);
            const __m128d vt0 = DEM_S(vr0, DEM_M(vn, c0));
            const __m128d vt1 = DEM_S(vr1, DEM_M(vn, c1));
            const __m128d vt2 = DEM_S(vr2, DEM_M(vn, c2));
            const __m128d fmax = DEM_M(mu, _mm_max_pd(fn, zero));   /* fn > 0 ? fn : 0 (maxpd: the second) */
            const __m128d fm2 = DEM_M(fmax, fmax);
            __m128d n2, mcap, sc, q2, hf;
            int bcap;
            u0 = DEM_S(s0, DEM_M(DEM_M(kt, vt0), dt));
            u1 = DEM_S(s1, DEM_M(DEM_M(kt, vt1), dt));
            u2 = DEM_S(s2, DEM_M(DEM_M(kt, vt2), dt));
            n2 = DEM_DOT(u0, u1, u2, u0, u1, u2);
            /* v_cap: in a capped lane n2 > fmax^2 >= 0, so its scale is fmax / sqrt(n2) (the n2 > 0 branch) */
            mcap = _mm_cmpgt_pd(n2, fm2);
            bcap = _mm_movemask_pd(mcap);
            q2 = n2;
            if (bcap) {
                sc = _mm_div_pd(fmax, _mm_sqrt_pd(n2));
                if (bcap == 3) {
                    u0 = DEM_M(u0, sc);
                    u1 = DEM_M(u1, sc);
                    u2 = DEM_M(u2, sc);
                    q2 = fm2;
                } else {
                    u0 = dem_sel2(mcap, DEM_M(u0, sc), u0);
                    u1 = dem_sel2(mcap, DEM_M(u1, sc), u1);
                    u2 = dem_sel2(mcap, DEM_M(u2, sc), u2);
                    q2 = dem_sel2(mcap, fm2, n2);
                }
            }
            hf = _mm_div_pd(DEM_M(half, q2), kt);
            if (bc == 3) {
                diss = DEM_A(diss, DEM_S(DEM_M(_mm_xor_pd(DEM_DOT(u0, u1, u2, vt0, vt1, vt2), sgn), dt),
                                         DEM_S(hf, e_old)));
                e_el = DEM_A(e_el, hf);
                f0 = DEM_A(f0, u0);
                f1 = DEM_A(f1, u1);
                f2 = DEM_A(f2, u2);
                s0 = u0;
                s1 = u1;
                s2 = u2;
            } else {
                diss = dem_sel2(mc, DEM_A(diss, DEM_S(DEM_M(_mm_xor_pd(DEM_DOT(u0, u1, u2, vt0, vt1, vt2), sgn),
                                                            dt), DEM_S(hf, e_old))), diss);
                e_el = dem_sel2(mc, DEM_A(e_el, hf), e_el);
                f0 = dem_sel2(mc, DEM_A(f0, u0), f0);
                f1 = dem_sel2(mc, DEM_A(f1, u1), f1);
                f2 = dem_sel2(mc, DEM_A(f2, u2), f2);
                s0 = dem_sel2(mc, u0, s0);
                s1 = dem_sel2(mc, u1, s1);
                s2 = dem_sel2(mc, u2, s2);
            }
        }
        DEM_S2(fta, ftb, s0);
        DEM_S2(fta + 1, ftb + 1, s1);
        DEM_S2(fta + 2, ftb + 2, s2);
    }
    /* record_contact (no rolling torque) */
    P->act[ka] = 1;
    P->act[kb] = 1;
    DEM_S2(P->fnm + ka, P->fnm + kb, fn);
    DEM_S2(P->eel + ka, P->eel + kb, e_el);
    DEM_S2(P->cf + 3 * ka, P->cf + 3 * kb, f0);
    DEM_S2(P->cf + 3 * ka + 1, P->cf + 3 * kb + 1, f1);
    DEM_S2(P->cf + 3 * ka + 2, P->cf + 3 * kb + 2, f2);
    /* torques: on i -(ra x f), on the partner rb x f */
    t0 = _mm_xor_pd(DEM_S(DEM_M(ra1, f2), DEM_M(ra2, f1)), sgn);
    t1 = _mm_xor_pd(DEM_S(DEM_M(ra2, f0), DEM_M(ra0, f2)), sgn);
    t2 = _mm_xor_pd(DEM_S(DEM_M(ra0, f1), DEM_M(ra1, f0)), sgn);
    u0 = DEM_S(DEM_M(rb1, f2), DEM_M(rb2, f1));
    u1 = DEM_S(DEM_M(rb2, f0), DEM_M(rb0, f2));
    u2 = DEM_S(DEM_M(rb0, f1), DEM_M(rb1, f0));
    if (P->fuse) {
        /* slot ka (low lanes), then kb (high lanes): the order of the ordered scatter; the x and y components of
         * one vector in one register (the same additions, two at a time) */
        const __m128d fxa = _mm_unpacklo_pd(f0, f1), fxb = _mm_unpackhi_pd(f0, f1);
        const __m128d txa = _mm_unpacklo_pd(t0, t1), txb = _mm_unpackhi_pd(t0, t1);
        const __m128d uxa = _mm_unpacklo_pd(u0, u1), uxb = _mm_unpackhi_pd(u0, u1);
        double* Fi = P->F + 3 * ia;
        double* Ti = P->T + 3 * ia;
        double* Fj = P->F + 3 * ja;
        double* Tj = P->T + 3 * ja;
        acc[0] = acc[0] + _mm_cvtsd_f64(diss);
        _mm_storeu_pd(Fi, _mm_sub_pd(_mm_loadu_pd(Fi), fxa));
        Fi[2] = Fi[2] - _mm_cvtsd_f64(f2);
        _mm_storeu_pd(Ti, _mm_add_pd(_mm_loadu_pd(Ti), txa));
        Ti[2] = Ti[2] + _mm_cvtsd_f64(t2);
        _mm_storeu_pd(Fj, _mm_add_pd(_mm_loadu_pd(Fj), fxa));
        Fj[2] = Fj[2] + _mm_cvtsd_f64(f2);
        _mm_storeu_pd(Tj, _mm_add_pd(_mm_loadu_pd(Tj), uxa));
        Tj[2] = Tj[2] + _mm_cvtsd_f64(u2);
        Fi = P->F + 3 * ib;
        Ti = P->T + 3 * ib;
        Fj = P->F + 3 * jb;
        Tj = P->T + 3 * jb;
        acc[0] = acc[0] + _mm_cvtsd_f64(_mm_unpackhi_pd(diss, diss));
        _mm_storeu_pd(Fi, _mm_sub_pd(_mm_loadu_pd(Fi), fxb));
        Fi[2] = Fi[2] - _mm_cvtsd_f64(_mm_unpackhi_pd(f2, f2));
        _mm_storeu_pd(Ti, _mm_add_pd(_mm_loadu_pd(Ti), txb));
        Ti[2] = Ti[2] + _mm_cvtsd_f64(_mm_unpackhi_pd(t2, t2));
        _mm_storeu_pd(Fj, _mm_add_pd(_mm_loadu_pd(Fj), fxb));
        Fj[2] = Fj[2] + _mm_cvtsd_f64(_mm_unpackhi_pd(f2, f2));
        _mm_storeu_pd(Tj, _mm_add_pd(_mm_loadu_pd(Tj), uxb));
        Tj[2] = Tj[2] + _mm_cvtsd_f64(_mm_unpackhi_pd(u2, u2));
        return;
    }
    DEM_S2(P->cdis + ka, P->cdis + kb, diss);
    DEM_S2(P->ta + 3 * ka, P->ta + 3 * kb, t0);
    DEM_S2(P->ta + 3 * ka + 1, P->ta + 3 * kb + 1, t1);
    DEM_S2(P->ta + 3 * ka + 2, P->ta + 3 * kb + 2, t2);
    DEM_S2(P->tb + 3 * ka, P->tb + 3 * kb, u0);
    DEM_S2(P->tb + 3 * ka + 1, P->tb + 3 * kb + 1, u1);
    DEM_S2(P->tb + 3 * ka + 2, P->tb + 3 * kb + 2, u2);
}
#define LAW_PAIR(P, ka, ia, ja, kb, ib, jb, model, acc) dem_sphere_law2(P, ka, ia, ja, kb, ib, jb, model, &(acc))
#else
/* two touching slots in slot order (scalar) */
#define LAW_PAIR(P, ka, ia, ja, kb, ib, jb, model, acc) do { \
        double da_ = dem_sphere_law1(P, ka, ia, ja, model); \
        double db_; \
        if ((P)->fuse) acc = acc + da_; \
        db_ = dem_sphere_law1(P, kb, ib, jb, model); \
        if ((P)->fuse) acc = acc + db_; \
    } while (0)
#endif

/* the laws of one model, each compiled once (own register allocation: out of the slot loop) */
#if defined(__GNUC__)
#define DEM_SC_NOINLINE static __attribute__((noinline))
#else
#define DEM_SC_NOINLINE static
#endif
/* GCC: the pressure-aware scheduling before register allocation (fewer spills of the packed law: -1% of the
 * instructions of the dense drop; scheduling moves no floating-point operation across another it depends on) */
#if defined(__GNUC__) && !defined(__clang__)
#define DEM_SC_SCHED __attribute__((optimize("schedule-insns", "sched-pressure")))
#else
#define DEM_SC_SCHED
#endif
DEM_SC_NOINLINE double dem_sphere_law1_m0(const dem_sc_t* P, int k) {
    return dem_sphere_law1(P, k, P->ci[k], P->cj[k], 0);
}
DEM_SC_NOINLINE double dem_sphere_law1_m1(const dem_sc_t* P, int k) {
    return dem_sphere_law1(P, k, P->ci[k], P->cj[k], 1);
}
DEM_SC_SCHED DEM_SC_NOINLINE void dem_sphere_law2_m0(const dem_sc_t* P, int ka, int kb, double* acc) {
    double a = *acc;
    LAW_PAIR(P, ka, P->ci[ka], P->cj[ka], kb, P->ci[kb], P->cj[kb], 0, a);
    *acc = a;
}
DEM_SC_SCHED DEM_SC_NOINLINE void dem_sphere_law2_m1(const dem_sc_t* P, int ka, int kb, double* acc) {
    double a = *acc;
    LAW_PAIR(P, ka, P->ci[ka], P->cj[ka], kb, P->ci[kb], P->cj[kb], 1, a);
    *acc = a;
}

#define DEM_SC_CHUNK 256

/* the slots [k0, k1) of one normal model (a constant: the loop is compiled once per model), by chunks of slots:
 * the gap skip over the chunk, the geometry of the slots it left (list order), then the touching ones through
 * the law two at a time (dem_sphere_law2: the two lanes of packed registers; an odd one waits for the next
 * chunk), so that the additions to the particles and the dissipation sum keep the slot order. */
DEM_SC_INLINE void dem_sphere_contacts_of(const dem_sc_t* P, int k0, int k1, int model, long* cnt,
                                          double* fdiss) {
    /* a local copy of the parameters: the stores to the slots cannot alias it (no reloads) */
    const dem_sc_t L = *P;
    const double* mv = L.mv;
    const double* gsk = L.gsk;
    const int* ci = L.ci;
    const int* cj = L.cj;
    int q[DEM_SC_CHUNK];
    int t[DEM_SC_CHUNK + 1];
    int k, kc, ke, nq, nt = 0, a, b, i, j;
    long nskip = 0;
    double d, acc = *fdiss;
    for (kc = k0; kc < k1; kc = ke) {
        ke = kc + DEM_SC_CHUNK < k1 ? kc + DEM_SC_CHUNK : k1;
        nq = 0;
        if (L.gskip) {
            int* stg = L.stg;
            const int stgap = L.st_gap;
            for (k = kc; k < ke; k++) {
                if (mv[ci[k]] + mv[cj[k]] < gsk[k]) {
                    stg[k] = stgap;
                } else {
                    q[nq++] = k;
                }
            }
            nskip += (ke - kc) - nq;
        } else {
            for (k = kc; k < ke; k++)
                q[nq++] = k;
        }
        for (a = 0; a < nq; a++) {
            k = q[a];
            i = ci[k];
            j = cj[k];
            if (dem_sphere_geom1(&L, k, i, j, mv[i] + mv[j], cnt))
                t[nt++] = k;
        }
        for (b = 0; b + 1 < nt; b += 2) {
            if (model == 0)
                dem_sphere_law2_m0(&L, t[b], t[b + 1], &acc);
            else
                dem_sphere_law2_m1(&L, t[b], t[b + 1], &acc);
        }
        if (b < nt) {
            t[0] = t[b];
            nt = 1;
        } else {
            nt = 0;
        }
    }
    if (nt) {
        d = model == 0 ? dem_sphere_law1_m0(&L, t[0]) : dem_sphere_law1_m1(&L, t[0]);
        if (L.fuse)
            acc = acc + d;
    }
    cnt[L.st_gap] += nskip;
    *fdiss = acc;
}

/* the sphere pair slots [k0, k1) (model 0: linear, 1: hertz_mindlin); ``fdiss`` gets the dissipation of each
 * contact added in slot order when ``P->fuse`` (the one-thread pass), else each slot's is stored in cdis */
static void dem_sphere_contacts(const dem_sc_t* P, int k0, int k1, int model, long* cnt, double* fdiss) {
    if (model == 0)
        dem_sphere_contacts_of(P, k0, k1, 0, cnt, fdiss);
    else
        dem_sphere_contacts_of(P, k0, k1, 1, cnt, fdiss);
}
#endif
