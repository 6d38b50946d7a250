/* The integration of a scene of spheres only (included by dem/_engine.pyx through dem/_integrate.pxi).
 *
 * dem_sphere_advance: _predict_one then _geometry_one of dem/_integrate.pxi for spheres [i0, i1) (kick, drift,
 * exact sphere rotation sphere_drift of dem/_drift.pxi, motion bound, half-step copies, second kick, angular
 * velocity, the pose copies); dem_sphere_correct: the closing kick and the angular velocity (_correct_one).
 *
 * Every value is computed by the same IEEE operations in the same order as the Cython code (the scalar functions
 * here are its transcription, and the engine is built with -ffp-contract=off): with SSE2 two spheres go through
 * one pass in the two lanes of packed registers (packed add, mul, div and sqrt round exactly as their scalar
 * forms), the per-particle state kept in its row-major layout where an operation is per component (kicks, drift,
 * copies: three registers hold the six components of two spheres) and transposed where it mixes the components of
 * one sphere (rotation, motion bound). A pair whose rotation needs the libm branch (half angle >= 0.05) or a
 * renormalisation of its quaternion gets the scalar rotation (from the quaternions in memory and the first-kick
 * momenta just stored as the half-step copies Lh). */
#ifndef DEM_SPHERE_STEP_H
#define DEM_SPHERE_STEP_H
#include <math.h>
#include <stddef.h>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

typedef struct {
    double *x, *v, *L, *q, *vh, *Lh, *w, *xg, *obc, *qs, *mv;
    const double *F, *T, *im, *Imom, *rad;
    const double* xref; /* positions at the last list build: the largest squared displacement is returned (NULL: 0) */
    char* bod;          /* &bod[0].pos[0] */
    size_t bstride;     /* sizeof(Body) */
} dem_sph_t;

/* sphere_drift of dem/_drift.pxi */
static inline void dem_sphere_drift(double* q, const double* Lw, double Is, double dt) {
    double l2 = ((Lw[0] * Lw[0]) + (Lw[1] * Lw[1])) + (Lw[2] * Lw[2]);
    double hw, t2, ln, th, c, sn, w0, x0, y0, z0, ax, ay, az, n2, nrm;
    if (l2 == 0.0)
        return;
    hw = (0.5 * dt) / Is;
    t2 = (l2 * hw) * hw;
    if (t2 < 0.0025) {
        c = 1.0 - (t2 * (0.5 - (t2 * ((1.0 / 24.0) - (t2 * ((1.0 / 720.0) - (t2 * (1.0 / 40320.0))))))));
        sn = (1.0 - (t2 * ((1.0 / 6.0) - (t2 * ((1.0 / 120.0) - (t2 * ((1.0 / 5040.0) - (t2 * (1.0 / 362880.0)))))))))
             * hw;
    } else {
        ln = sqrt(l2);
        th = ln * hw;
        c = cos(th);
        sn = sin(th) / ln;
    }
    ax = sn * Lw[0];
    ay = sn * Lw[1];
    az = sn * Lw[2];
    w0 = q[0];
    x0 = q[1];
    y0 = q[2];
    z0 = q[3];
    q[0] = (((c * w0) - (ax * x0)) - (ay * y0)) - (az * z0);
    q[1] = (((c * x0) + (ax * w0)) + (ay * z0)) - (az * y0);
    q[2] = (((c * y0) - (ax * z0)) + (ay * w0)) + (az * x0);
    q[3] = (((c * z0) + (ax * y0)) - (ay * x0)) + (az * w0);
    n2 = (((q[0] * q[0]) + (q[1] * q[1])) + (q[2] * q[2])) + (q[3] * q[3]);
    if (fabs(n2 - 1.0) > 1e-13) {
        nrm = sqrt(n2);
        q[0] = q[0] / nrm;
        q[1] = q[1] / nrm;
        q[2] = q[2] / nrm;
        q[3] = q[3] / nrm;
    }
}

/* _advance_sphere of dem/_integrate.pxi for sphere i */
static inline void dem_sphere_advance1(const dem_sph_t* P, int i, double h, double dt, int reuse) {
    double xl[3], vl[3], Ll[3], Fl[3], Tl[3], ql[4];
    double im = P->im[i], Is = P->Imom[3 * i], vv, sn, rad, ii;
    double* bp = (double*) (P->bod + (size_t) i * P->bstride);
    int a;
    for (a = 0; a < 3; a++) {
        Fl[a] = P->F[3 * i + a];
        Tl[a] = P->T[3 * i + a];
        vl[a] = P->v[3 * i + a];
        Ll[a] = P->L[3 * i + a];
        xl[a] = P->x[3 * i + a];
    }
    for (a = 0; a < 4; a++)
        ql[a] = P->q[4 * i + a];
    for (a = 0; a < 3; a++) {
        vl[a] = vl[a] + ((Fl[a] * im) * h);
        Ll[a] = Ll[a] + (Tl[a] * h);
    }
    for (a = 0; a < 3; a++)
        xl[a] = xl[a] + (vl[a] * dt);
    dem_sphere_drift(ql, Ll, Is, dt);
    if (reuse) {
        vv = sqrt(((vl[0] * vl[0]) + (vl[1] * vl[1])) + (vl[2] * vl[2])) * dt;
        sn = 0.0;
        rad = P->rad[i];
        P->mv[i] = P->mv[i] + (((vv + ((2.0 * rad) * sn)) * (1.0 + 1e-9))
                               + (1e-15 * (((fabs(xl[0]) + fabs(xl[1])) + fabs(xl[2])) + rad)));
    }
    for (a = 0; a < 3; a++) {
        P->vh[3 * i + a] = vl[a];
        P->Lh[3 * i + a] = Ll[a];
    }
    for (a = 0; a < 3; a++) {
        vl[a] = vl[a] + ((Fl[a] * im) * h);
        Ll[a] = Ll[a] + (Tl[a] * h);
    }
    ii = 1.0 / Is;
    for (a = 0; a < 3; a++) {
        P->x[3 * i + a] = xl[a];
        P->v[3 * i + a] = vl[a];
        P->L[3 * i + a] = Ll[a];
        P->w[3 * i + a] = Ll[a] * ii;
        P->xg[3 * i + a] = xl[a];
        P->obc[3 * i + a] = xl[a];
        bp[a] = xl[a];
    }
    for (a = 0; a < 4; a++) {
        P->q[4 * i + a] = ql[a];
        P->qs[4 * i + a] = ql[a];
    }
}

/* the sphere branch of _correct_one of dem/_integrate.pxi for sphere i */
static inline void dem_sphere_correct1(const dem_sph_t* P, int i, double h) {
    double Ll[3];
    double im = P->im[i], ii;
    int a;
    for (a = 0; a < 3; a++) {
        P->v[3 * i + a] = P->vh[3 * i + a] + ((P->F[3 * i + a] * im) * h);
        Ll[a] = P->Lh[3 * i + a] + (P->T[3 * i + a] * h);
    }
    ii = 1.0 / P->Imom[3 * i];
    for (a = 0; a < 3; a++) {
        P->L[3 * i + a] = Ll[a];
        P->w[3 * i + a] = Ll[a] * ii;
    }
}

#if defined(__SSE2__)
/* (a0, a1) -> the per-component factors of the row-major pair: (a0, a0), (a0, a1), (a1, a1) */
#define DEM_SPREAD(a, r0, r1, r2) do { r0 = _mm_unpacklo_pd(a, a); r1 = a; r2 = _mm_unpackhi_pd(a, a); } while (0)

static inline void dem_sphere_advance2(const dem_sph_t* P, int i, double h, double dt, int reuse, const double* xref,
                                       __m128d* mx, __m128d* nan) {
    /* (the pointers first: an intrinsic store may alias anything, a field of P read after it is reloaded) */
    double *x_ = P->x + 3 * i, *v_ = P->v + 3 * i, *L_ = P->L + 3 * i, *q_ = P->q + 4 * i, *vh_ = P->vh + 3 * i;
    double *Lh_ = P->Lh + 3 * i, *w_ = P->w + 3 * i, *xg_ = P->xg + 3 * i, *obc_ = P->obc + 3 * i, *qs_ = P->qs + 4 * i;
    double* mv_ = P->mv + i;
    const double *F_ = P->F + 3 * i, *T_ = P->T + 3 * i, *im_ = P->im + i, *Imom_ = P->Imom + 3 * i, *rad_ = P->rad + i;
    /* (stored as soon as computed, to keep few registers live: translation, motion bound, half-step copies, second
       kick, angular velocity, then the rotation) */
    __m128d hh = _mm_set1_pd(h), dd = _mm_set1_pd(dt), one = _mm_set1_pd(1.0);
    __m128d im = _mm_loadu_pd(im_);
    __m128d Iv = _mm_set_pd(Imom_[3], Imom_[0]);
    __m128d m0, m1, m2, f0, f1, f2, v0, v1, v2, x0, x1, x2, l0, l1, l2, t0, t1, t2;
    __m128d Lx, Ly, Lz, qa, qb, qc, qd, W, X, Y, Z, ll, hw, tt, c, sn, ax, ay, az, nw, nx, ny, nz, n2, z0;
    double* b0 = (double*) (P->bod + (size_t) i * P->bstride);
    double* b1 = (double*) (P->bod + (size_t) (i + 1) * P->bstride);
    int bad;
    /* translation: F im h (the same product in both kicks), first kick, drift */
    DEM_SPREAD(im, m0, m1, m2);
    f0 = _mm_mul_pd(_mm_mul_pd(_mm_loadu_pd(F_), m0), hh);
    f1 = _mm_mul_pd(_mm_mul_pd(_mm_loadu_pd(F_ + 2), m1), hh);
    f2 = _mm_mul_pd(_mm_mul_pd(_mm_loadu_pd(F_ + 4), m2), hh);
    v0 = _mm_add_pd(_mm_loadu_pd(v_), f0);
    v1 = _mm_add_pd(_mm_loadu_pd(v_ + 2), f1);
    v2 = _mm_add_pd(_mm_loadu_pd(v_ + 4), f2);
    x0 = _mm_add_pd(_mm_loadu_pd(x_), _mm_mul_pd(v0, dd));
    x1 = _mm_add_pd(_mm_loadu_pd(x_ + 2), _mm_mul_pd(v1, dd));
    x2 = _mm_add_pd(_mm_loadu_pd(x_ + 4), _mm_mul_pd(v2, dd));
    _mm_storeu_pd(x_, x0);
    _mm_storeu_pd(x_ + 2, x1);
    _mm_storeu_pd(x_ + 4, x2);
    _mm_storeu_pd(xg_, x0);
    _mm_storeu_pd(xg_ + 2, x1);
    _mm_storeu_pd(xg_ + 4, x2);
    _mm_storeu_pd(obc_, x0);
    _mm_storeu_pd(obc_ + 2, x1);
    _mm_storeu_pd(obc_ + 4, x2);
    _mm_storeu_pd(b0, x0);
    _mm_storel_pd(b0 + 2, x1);
    _mm_storeh_pd(b1, x1);
    _mm_storeu_pd(b1 + 1, x2);
    if (xref) {
        /* the squared displacement since the list build (_max_disp2 of dem/_broad.pxi: 0 + dx^2 = dx^2) */
        __m128d d0 = _mm_sub_pd(x0, _mm_loadu_pd(xref + 3 * i));
        __m128d d1 = _mm_sub_pd(x1, _mm_loadu_pd(xref + 3 * i + 2));
        __m128d d2 = _mm_sub_pd(x2, _mm_loadu_pd(xref + 3 * i + 4)), D;
        d0 = _mm_mul_pd(d0, d0);
        d1 = _mm_mul_pd(d1, d1);
        d2 = _mm_mul_pd(d2, d2);
        D = _mm_add_pd(_mm_add_pd(_mm_shuffle_pd(d0, d1, 2), _mm_shuffle_pd(d0, d2, 1)), _mm_shuffle_pd(d1, d2, 2));
        *nan = _mm_or_pd(*nan, _mm_cmpunord_pd(D, D));
        *mx = _mm_max_pd(*mx, D);
    }
    if (reuse) {
        __m128d Vx = _mm_shuffle_pd(v0, v1, 2), Vy = _mm_shuffle_pd(v0, v2, 1), Vz = _mm_shuffle_pd(v1, v2, 2);
        __m128d ab = _mm_set1_pd(-0.0), rad = _mm_loadu_pd(rad_), vv, b;
        vv = _mm_mul_pd(_mm_sqrt_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(Vx, Vx), _mm_mul_pd(Vy, Vy)), _mm_mul_pd(Vz, Vz))),
                        dd);
        /* |x| per component, then per lane */
        x0 = _mm_andnot_pd(ab, x0);
        x1 = _mm_andnot_pd(ab, x1);
        x2 = _mm_andnot_pd(ab, x2);
        b = _mm_add_pd(_mm_add_pd(_mm_add_pd(_mm_shuffle_pd(x0, x1, 2), _mm_shuffle_pd(x0, x2, 1)),
                                  _mm_shuffle_pd(x1, x2, 2)), rad);
        b = _mm_add_pd(_mm_mul_pd(_mm_add_pd(vv, _mm_mul_pd(_mm_mul_pd(_mm_set1_pd(2.0), rad), _mm_setzero_pd())),
                                  _mm_set1_pd(1.0 + 1e-9)), _mm_mul_pd(_mm_set1_pd(1e-15), b));
        _mm_storeu_pd(mv_, _mm_add_pd(_mm_loadu_pd(mv_), b));
    }
    _mm_storeu_pd(vh_, v0);
    _mm_storeu_pd(vh_ + 2, v1);
    _mm_storeu_pd(vh_ + 4, v2);
    _mm_storeu_pd(v_, _mm_add_pd(v0, f0));
    _mm_storeu_pd(v_ + 2, _mm_add_pd(v1, f1));
    _mm_storeu_pd(v_ + 4, _mm_add_pd(v2, f2));
    /* angular momentum: first kick, half-step copy, second kick, angular velocity */
    t0 = _mm_mul_pd(_mm_loadu_pd(T_), hh);
    t1 = _mm_mul_pd(_mm_loadu_pd(T_ + 2), hh);
    t2 = _mm_mul_pd(_mm_loadu_pd(T_ + 4), hh);
    l0 = _mm_add_pd(_mm_loadu_pd(L_), t0);
    l1 = _mm_add_pd(_mm_loadu_pd(L_ + 2), t1);
    l2 = _mm_add_pd(_mm_loadu_pd(L_ + 4), t2);
    _mm_storeu_pd(Lh_, l0);
    _mm_storeu_pd(Lh_ + 2, l1);
    _mm_storeu_pd(Lh_ + 4, l2);
    Lx = _mm_shuffle_pd(l0, l1, 2);
    Ly = _mm_shuffle_pd(l0, l2, 1);
    Lz = _mm_shuffle_pd(l1, l2, 2);
    l0 = _mm_add_pd(l0, t0);
    l1 = _mm_add_pd(l1, t1);
    l2 = _mm_add_pd(l2, t2);
    _mm_storeu_pd(L_, l0);
    _mm_storeu_pd(L_ + 2, l1);
    _mm_storeu_pd(L_ + 4, l2);
    DEM_SPREAD(_mm_div_pd(one, Iv), m0, m1, m2);
    _mm_storeu_pd(w_, _mm_mul_pd(l0, m0));
    _mm_storeu_pd(w_ + 2, _mm_mul_pd(l1, m1));
    _mm_storeu_pd(w_ + 4, _mm_mul_pd(l2, m2));
    /* rotation (sphere_drift) of the quaternions, components per lane */
    qa = _mm_loadu_pd(q_);
    qb = _mm_loadu_pd(q_ + 2);
    qc = _mm_loadu_pd(q_ + 4);
    qd = _mm_loadu_pd(q_ + 6);
    W = _mm_unpacklo_pd(qa, qc);
    X = _mm_unpackhi_pd(qa, qc);
    Y = _mm_unpacklo_pd(qb, qd);
    Z = _mm_unpackhi_pd(qb, qd);
    ll = _mm_add_pd(_mm_add_pd(_mm_mul_pd(Lx, Lx), _mm_mul_pd(Ly, Ly)), _mm_mul_pd(Lz, Lz));
    hw = _mm_div_pd(_mm_mul_pd(_mm_set1_pd(0.5), dd), Iv);
    tt = _mm_mul_pd(_mm_mul_pd(ll, hw), hw);
    z0 = _mm_cmpeq_pd(ll, _mm_setzero_pd());        /* l2 == 0: q unchanged */
    /* the two series, innermost term first (the nesting of the scalar expressions) */
    c = _mm_sub_pd(_mm_set1_pd(1.0 / 720.0), _mm_mul_pd(tt, _mm_set1_pd(1.0 / 40320.0)));
    c = _mm_sub_pd(_mm_set1_pd(1.0 / 24.0), _mm_mul_pd(tt, c));
    c = _mm_sub_pd(_mm_set1_pd(0.5), _mm_mul_pd(tt, c));
    c = _mm_sub_pd(one, _mm_mul_pd(tt, c));
    sn = _mm_sub_pd(_mm_set1_pd(1.0 / 5040.0), _mm_mul_pd(tt, _mm_set1_pd(1.0 / 362880.0)));
    sn = _mm_sub_pd(_mm_set1_pd(1.0 / 120.0), _mm_mul_pd(tt, sn));
    sn = _mm_sub_pd(_mm_set1_pd(1.0 / 6.0), _mm_mul_pd(tt, sn));
    sn = _mm_mul_pd(_mm_sub_pd(one, _mm_mul_pd(tt, sn)), hw);
    ax = _mm_mul_pd(sn, Lx);
    ay = _mm_mul_pd(sn, Ly);
    az = _mm_mul_pd(sn, Lz);
    nw = _mm_sub_pd(_mm_sub_pd(_mm_sub_pd(_mm_mul_pd(c, W), _mm_mul_pd(ax, X)), _mm_mul_pd(ay, Y)), _mm_mul_pd(az, Z));
    nx = _mm_sub_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(c, X), _mm_mul_pd(ax, W)), _mm_mul_pd(ay, Z)), _mm_mul_pd(az, Y));
    ny = _mm_add_pd(_mm_add_pd(_mm_sub_pd(_mm_mul_pd(c, Y), _mm_mul_pd(ax, Z)), _mm_mul_pd(ay, W)), _mm_mul_pd(az, X));
    nz = _mm_add_pd(_mm_sub_pd(_mm_add_pd(_mm_mul_pd(c, Z), _mm_mul_pd(ax, Y)), _mm_mul_pd(ay, X)), _mm_mul_pd(az, W));
    n2 = _mm_add_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(nw, nw), _mm_mul_pd(nx, nx)), _mm_mul_pd(ny, ny)),
                    _mm_mul_pd(nz, nz));
    /* the scalar rotation where a lane (with L != 0) takes the libm branch (not t2 < 0.0025, NaN included) or
       renormalises (|n2 - 1| > 1e-13): from the stored quaternions and the first-kick momenta (Lh) */
    bad = _mm_movemask_pd(_mm_andnot_pd(z0, _mm_or_pd(
              _mm_cmpnlt_pd(tt, _mm_set1_pd(0.0025)),
              _mm_cmpgt_pd(_mm_andnot_pd(_mm_set1_pd(-0.0), _mm_sub_pd(n2, one)), _mm_set1_pd(1e-13)))));
    if (bad) {
        double* q = q_;
        double* qs = qs_;
        int a;
        dem_sphere_drift(q, Lh_, Imom_[0], dt);
        dem_sphere_drift(q + 4, Lh_ + 3, Imom_[3], dt);
        for (a = 0; a < 8; a++)
            qs[a] = q[a];
        return;
    }
    W = _mm_or_pd(_mm_and_pd(z0, W), _mm_andnot_pd(z0, nw));
    X = _mm_or_pd(_mm_and_pd(z0, X), _mm_andnot_pd(z0, nx));
    Y = _mm_or_pd(_mm_and_pd(z0, Y), _mm_andnot_pd(z0, ny));
    Z = _mm_or_pd(_mm_and_pd(z0, Z), _mm_andnot_pd(z0, nz));
    qa = _mm_unpacklo_pd(W, X);
    qb = _mm_unpacklo_pd(Y, Z);
    qc = _mm_unpackhi_pd(W, X);
    qd = _mm_unpackhi_pd(Y, Z);
    _mm_storeu_pd(q_, qa);
    _mm_storeu_pd(q_ + 2, qb);
    _mm_storeu_pd(q_ + 4, qc);
    _mm_storeu_pd(q_ + 6, qd);
    _mm_storeu_pd(qs_, qa);
    _mm_storeu_pd(qs_ + 2, qb);
    _mm_storeu_pd(qs_ + 4, qc);
    _mm_storeu_pd(qs_ + 6, qd);
}

static inline void dem_sphere_correct2(const dem_sph_t* P, int i, double h) {
    double *v_ = P->v + 3 * i, *L_ = P->L + 3 * i, *vh_ = P->vh + 3 * i, *Lh_ = P->Lh + 3 * i, *w_ = P->w + 3 * i;
    const double *F_ = P->F + 3 * i, *T_ = P->T + 3 * i, *im_ = P->im + i, *Imom_ = P->Imom + 3 * i;
    __m128d hh = _mm_set1_pd(h), m0, m1, m2, w0, w1, w2, l0, l1, l2, ii;
    __m128d im = _mm_loadu_pd(im_);
    DEM_SPREAD(im, m0, m1, m2);
    _mm_storeu_pd(v_, _mm_add_pd(_mm_loadu_pd(vh_),
                                          _mm_mul_pd(_mm_mul_pd(_mm_loadu_pd(F_), m0), hh)));
    _mm_storeu_pd(v_ + 2, _mm_add_pd(_mm_loadu_pd(vh_ + 2),
                                              _mm_mul_pd(_mm_mul_pd(_mm_loadu_pd(F_ + 2), m1), hh)));
    _mm_storeu_pd(v_ + 4, _mm_add_pd(_mm_loadu_pd(vh_ + 4),
                                              _mm_mul_pd(_mm_mul_pd(_mm_loadu_pd(F_ + 4), m2), hh)));
    l0 = _mm_add_pd(_mm_loadu_pd(Lh_), _mm_mul_pd(_mm_loadu_pd(T_), hh));
    l1 = _mm_add_pd(_mm_loadu_pd(Lh_ + 2), _mm_mul_pd(_mm_loadu_pd(T_ + 2), hh));
    l2 = _mm_add_pd(_mm_loadu_pd(Lh_ + 4), _mm_mul_pd(_mm_loadu_pd(T_ + 4), hh));
    ii = _mm_div_pd(_mm_set1_pd(1.0), _mm_set_pd(Imom_[3], Imom_[0]));
    DEM_SPREAD(ii, w0, w1, w2);
    _mm_storeu_pd(L_, l0);
    _mm_storeu_pd(L_ + 2, l1);
    _mm_storeu_pd(L_ + 4, l2);
    _mm_storeu_pd(w_, _mm_mul_pd(l0, w0));
    _mm_storeu_pd(w_ + 2, _mm_mul_pd(l1, w1));
    _mm_storeu_pd(w_ + 4, _mm_mul_pd(l2, w2));
}
#endif

/* spheres [i0, i1); returns the largest squared displacement of their positions from P->xref, as _max_disp2 of
   dem/_broad.pxi (at least 0, infinite when one is NaN), or 0 without xref */
static double dem_sphere_advance(const dem_sph_t* P, int i0, int i1, double h, double dt, int reuse) {
    const double* xref = P->xref;
    double m2 = 0.0, d2, dx;
    int i = i0, a, bad = 0;
#if defined(__SSE2__)
    __m128d mx = _mm_setzero_pd(), nan = _mm_setzero_pd();
    double lane[2];
    for (; i + 1 < i1; i += 2)
        dem_sphere_advance2(P, i, h, dt, reuse, xref, &mx, &nan);
    bad = _mm_movemask_pd(nan);
    _mm_storeu_pd(lane, mx);
    m2 = lane[0] > lane[1] ? lane[0] : lane[1];
#endif
    for (; i < i1; i++) {
        dem_sphere_advance1(P, i, h, dt, reuse);
        if (xref) {
            d2 = 0.0;
            for (a = 0; a < 3; a++) {
                dx = P->x[3 * i + a] - xref[3 * i + a];
                d2 += dx * dx;
            }
            if (d2 > m2)
                m2 = d2;
            else if (d2 != d2)
                bad = 1;
        }
    }
    return bad ? INFINITY : m2;
}

static void dem_sphere_correct(const dem_sph_t* P, int i0, int i1, double h) {
    int i = i0;
#if defined(__SSE2__)
    for (; i + 1 < i1; i += 2)
        dem_sphere_correct2(P, i, h);
#endif
    for (; i < i1; i++)
        dem_sphere_correct1(P, i, h);
}
#endif
