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

/* one slot k = (i, j) that the gap skip did not take; model 0: linear, 1: hertz_mindlin */
DEM_SC_INLINE void dem_sphere_contact1(const dem_sc_t* P, int k, int i, int j, double dsum, int model,
                                       long* cnt, double* fdiss) {
    /* (fdiss: a local accumulator of the loop) */
    const double xi0 = P->x[3 * i], xi1 = P->x[3 * i + 1], xi2 = P->x[3 * i + 2];
    const double xj0 = P->x[3 * j], xj1 = P->x[3 * j + 1], xj2 = P->x[3 * j + 2];
    double d0, d1, d2v, d2, rr, gap, ovl, r_i, r_j, dist, c0, c1, c2;
    double meff, p0, p1, p2, ra0, ra1, ra2, rb0, rb1, rb2, va0, va1, va2, vr0, vr1, vr2;
    double rstar, vn, fel, fd, kt, e_el, fn, diss, f0x, f1x, f2x;
    double t0, t1, t2, ta0, ta1, ta2, tb0, tb1, tb2;
    const double *wa, *wb, *vi, *vj, *pp;
    double* ft;
    int st, pid;
    d0 = xj0 - xi0;
    d1 = xj1 - xi1;
    d2v = xj2 - xi2;
    d2 = ((d0 * d0) + (d1 * d1)) + (d2v * d2v);
    rr = P->rad[i] + P->rad[j];
    gap = -1.0;
    ovl = 0.0;
    r_i = 0.0;
    r_j = 0.0;
    c0 = 1.0;
    c1 = 0.0;
    c2 = 0.0;
    if (d2 >= rr * rr) {
        st = P->st_sphere;
        gap = sqrt(d2) - rr;
    } else {
        r_i = P->shape[8 * i];
        r_j = P->shape[8 * j];
        dist = sqrt(d2);
        if (dist > 0.0) {
            c0 = d0 / dist;
            c1 = d1 / dist;
            c2 = d2v / dist;
        }
        ovl = (r_i + r_j) - dist;
        P->nsc[k] = 0;
        if (ovl > 0.0) {
            st = P->st_hit;
        } else {
            st = P->st_sep;
            gap = -ovl;
        }
    }
    P->stg[k] = st;
    cnt[st] += 1;
    if (!(ovl > 0.0)) {
        if (gap > 0.0 && P->reuse_gaps)
            P->gsk[k] = (dsum + (gap * (1.0 - 1e-9))) - (1e-10 * rr);
        else
            P->gsk[k] = -1.0;
        P->act[k] = 0;
        /* contacts_clear_history (no rolling model: no rolling spring) and the overlap */
        P->rst[k] = 0.0;
        P->ft[3 * k] = 0.0;
        P->ft[3 * k + 1] = 0.0;
        P->ft[3 * k + 2] = 0.0;
        P->nrt[3 * k] = 0.0;
        P->nrt[3 * k + 1] = 0.0;
        P->nrt[3 * k + 2] = 0.0;
        P->nag[k] = 0;
        P->ov[k] = 0.0;
        return;
    }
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
    /* (touching: no proved gap) */
    P->gsk[k] = -1.0;
    /* record_contact (no rolling torque) */
    P->act[k] = 1;
    P->ov[k] = ovl;
    P->fnm[k] = fn;
    P->eel[k] = e_el;
    P->cf[3 * k] = f0x;
    P->cf[3 * k + 1] = f1x;
    P->cf[3 * k + 2] = f2x;
    P->cp[3 * k] = p0;
    P->cp[3 * k + 1] = p1;
    P->cp[3 * k + 2] = p2;
    P->cn[3 * k] = c0;
    P->cn[3 * k + 1] = c1;
    P->cn[3 * k + 2] = c2;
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
        *fdiss = *fdiss + diss;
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
        return;
    }
    P->cdis[k] = diss;
    P->ta[3 * k] = ta0;
    P->ta[3 * k + 1] = ta1;
    P->ta[3 * k + 2] = ta2;
    P->tb[3 * k] = tb0;
    P->tb[3 * k + 1] = tb1;
    P->tb[3 * k + 2] = tb2;
}

/* the slots [k0, k1) of one normal model (a constant: the loop is compiled once per model) */
DEM_SC_INLINE void dem_sphere_contacts_of(const dem_sc_t* P, int k0, int k1, int model, long* cnt,
                                          double* fdiss) {
    /* a local copy of the parameters: the stores to the slots cannot alias it (no reloads) */
    const dem_sc_t L = *P;
    const double* mv = L.mv;
    const double* gsk = L.gsk;
    const int* ci = L.ci;
    const int* cj = L.cj;
    int k, i, j;
    double dsum;
    double acc = *fdiss;
    for (k = k0; k < k1; k++) {
        i = ci[k];
        j = cj[k];
        dsum = mv[i] + mv[j];
        if (L.gskip && dsum < gsk[k]) {
            L.stg[k] = L.st_gap;
            cnt[L.st_gap] += 1;
            continue;
        }
        dem_sphere_contact1(&L, k, i, j, dsum, model, cnt, &acc);
    }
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
