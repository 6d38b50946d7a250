/* dem/_pse_support2.h -- the PSE support of two bodies at once, body A in lane 0 and body B in lane 1 of SSE2
 * __m128d vectors, bit-identical to two scalar evaluations (dem/_contact_body.pxi, _pse_support_core).
 *
 *   int dem_pse_support2(sh_a, k1_a, k2_a, n_a, out_a, gthu_a, ok_a, abgc_a, sh_b, ..., ok_b, abgc_b)
 *       0 (nothing written) unless both directions pass _pse_support_regular; otherwise 1, the support points
 *       out_a, out_b (local frames) and the SupInfo fields of each body: gthu = (G, Tt, H, Uu) = (1 + X, X, 1 + Y, Y),
 *       ok (no zero component), abgc = (ab, gc) = (a >= b, lgc <= 0)
 *   int dem_pse_mink2(c, rot_a, pos_a, sh_a, k1_a, k2_a, n_a, x_a, gthu_a, ok_a, abgc_a, <the same of B>, pa, pb,
 *                     d, f)
 *       the PSE-PSE Minkowski support of _mink: local directions, dem_pse_support2, world points, d and c . d
 *   __m128d dem_log2_x2(__m128d x), dem_exp2_x2(__m128d x)
 *       dem_log2 / dem_exp2 of dem/_fastmath.h on both lanes, the same bits per lane (SSE2 only)
 *   void dem_log2_x2_mem(const double *x, double *out), dem_exp2_x2_mem(...)   the same on two doubles in memory
 *
 * Why bit-identical: packed SSE2 add/sub/mul round exactly like the scalar SSE2 instructions, and every formula
 * below performs the operations of the scalar code in the same order (no FMA: the extensions are compiled with
 * -ffp-contract=off and without -march). Selections are comparison masks combined with and/andnot/or, which pick
 * the same operand as the scalar branch (a NaN compares false in both). The integer steps SSE2 lacks are replaced
 * by exact equivalents: the signed exponent k of log2 (an arithmetic shift plus int64 -> double conversion in the
 * scalar code) is formed from the logical shift with the magic number 2^52 + 2^11 (k + 2^11 in [0, 4096) is
 * exactly representable in the low mantissa bits); table offsets are extracted per lane with pextrw (they fit
 * 16 bits), and both table entries are loaded and combined (SSE2 has no gather). When a lane needs the special
 * path of the scalar function (log2: not a positive normal number; exp2: |x| < 2^-54, |x| >= 512 or NaN), both
 * lanes are evaluated by the scalar function, so the results stay identical.
 *
 * Without SSE2 (or with DEM_PSE_SUPPORT2_SCALAR defined) the functions fall back to the scalar code (the same
 * arithmetic, lane by lane).
 */
#ifndef DEM_PSE_SUPPORT2_H
#define DEM_PSE_SUPPORT2_H

#include "_fastmath.h"

#if defined(__GNUC__) || defined(__clang__)
/* the 2-lane kernels are large enough that GCC's inliner declines them (5 call sites of dem_exp2_x2 in _mink),
   which costs calls, constant reloads and spills on the hot path: forced inline */
#define DEM__INLINE static inline __attribute__((always_inline))
#else
#define DEM__INLINE static inline
#endif

/* the table layouts the paired loads rely on (dem/_fastmath_tables.h): log2 entries of 32 bytes starting with invc,
   logc_hi, logc_lo; exp2 entries of 16 bytes (tail, sbits) */
typedef char dem__log2_entry_layout[(sizeof(dem_log2_entry) == 32 && offsetof(dem_log2_entry, logc_hi) == 8
                                     && offsetof(dem_log2_entry, logc_lo) == 16) ? 1 : -1];
typedef char dem__exp2_entry_layout[(sizeof(dem_exp2_entry) == 16 && offsetof(dem_exp2_entry, sbits) == 8) ? 1 : -1];

/* DEM_PSE_SUPPORT2_SCALAR forces the scalar code (to test it on SSE2 targets) */
#if defined(DEM__HAVE_SSE2) && !defined(DEM_PSE_SUPPORT2_SCALAR)

/* The broadcast constants of the 2-lane kernels (doubles, then bit patterns), 16-byte aligned pairs, read through a
   base pointer GCC cannot see through (an empty asm): for a visible constant it rebuilds every broadcast from the
   scalar (movsd + unpcklpd, two instructions per use); opaque, each use is one aligned load or a memory operand of
   the arithmetic. */
#if defined(__GNUC__) || defined(__clang__)
#define DEM__ALIGN16 __attribute__((aligned(16)))
#elif defined(_MSC_VER)
#define DEM__ALIGN16 __declspec(align(16))
#else
#define DEM__ALIGN16
#endif

enum {
    DEM__K_ONE,
    DEM__K_KMAGIC,
    DEM__K_INVLN2_HI,
    DEM__K_INVLN2_LO,
    DEM__K_LA0,
    DEM__K_LA1,
    DEM__K_LA2,
    DEM__K_LA3,
    DEM__K_LA4,
    DEM__K_DBL_MIN,
    DEM__K_INF,
    DEM__K_NEG0,
    DEM__K_TINY,
    DEM__K_BIG,
    DEM__K_SHIFT,
    DEM__K_EC1,
    DEM__K_EC2,
    DEM__K_EC3,
    DEM__K_EC4,
    DEM__K_EC5,
    DEM__K_HALF,
    DEM__K_MHALF,
    DEM__K_TINYN,
    DEM__K_NEGHI,
    DEM__K_COUNT
};
enum {
    DEM__KI_LOG2_OFF,
    DEM__KI_OFFMASK,
    DEM__KI_KXOR,
    DEM__KI_TOP12,
    DEM__KI_ONEBIN,
    DEM__KI_HI26,
    DEM__KI_HI21,
    DEM__KI_IDXMASK,
    DEM__KI_COUNT
};
typedef struct {
    DEM__ALIGN16 double d[DEM__K_COUNT][2];
    DEM__ALIGN16 uint64_t i[DEM__KI_COUNT][2];
} dem__x2c_t;

/* byte-offset masks: log2 entry (bin) times 32, exp2 entry (k mod N) times 16 */
#define DEM__X2_OFFMASK ((((uint64_t)1 << DEM_LOG2_TABLE_BITS) - 1) << 5)
#define DEM__X2_IDXMASK ((((uint64_t)1 << DEM_EXP2_TABLE_BITS) - 1) << 4)

/* designated initializers: an entry cannot land under the wrong name */
static const dem__x2c_t dem__x2c = {
    .d = {
        [DEM__K_ONE] = {1.0, 1.0},
        [DEM__K_KMAGIC] = {0x1p52 + 0x1p11, 0x1p52 + 0x1p11},
        [DEM__K_INVLN2_HI] = {DEM_INVLN2_HI, DEM_INVLN2_HI},
        [DEM__K_INVLN2_LO] = {DEM_INVLN2_LO, DEM_INVLN2_LO},
        [DEM__K_LA0] = {DEM_LOG2_A0, DEM_LOG2_A0},
        [DEM__K_LA1] = {DEM_LOG2_A1, DEM_LOG2_A1},
        [DEM__K_LA2] = {DEM_LOG2_A2, DEM_LOG2_A2},
        [DEM__K_LA3] = {DEM_LOG2_A3, DEM_LOG2_A3},
        [DEM__K_LA4] = {DEM_LOG2_A4, DEM_LOG2_A4},
        [DEM__K_DBL_MIN] = {0x1p-1022, 0x1p-1022},
        [DEM__K_INF] = {INFINITY, INFINITY},
        [DEM__K_NEG0] = {-0.0, -0.0},
        [DEM__K_TINY] = {0x1p-54, 0x1p-54},
        [DEM__K_BIG] = {512.0, 512.0},
        [DEM__K_SHIFT] = {DEM_EXP2_SHIFT, DEM_EXP2_SHIFT},
        [DEM__K_EC1] = {DEM_EXP2_C1, DEM_EXP2_C1},
        [DEM__K_EC2] = {DEM_EXP2_C2, DEM_EXP2_C2},
        [DEM__K_EC3] = {DEM_EXP2_C3, DEM_EXP2_C3},
        [DEM__K_EC4] = {DEM_EXP2_C4, DEM_EXP2_C4},
        [DEM__K_EC5] = {DEM_EXP2_C5, DEM_EXP2_C5},
        [DEM__K_HALF] = {0.5, 0.5},
        [DEM__K_MHALF] = {-0.5, -0.5},
        [DEM__K_TINYN] = {1e-150, 1e-150},
        [DEM__K_NEGHI] = {0.0, -0.0},
    },
    .i = {
        [DEM__KI_LOG2_OFF] = {DEM_LOG2_OFF, DEM_LOG2_OFF},
        [DEM__KI_OFFMASK] = {DEM__X2_OFFMASK, DEM__X2_OFFMASK},
        [DEM__KI_KXOR] = {UINT64_C(0x4330000000000800), UINT64_C(0x4330000000000800)},
        [DEM__KI_TOP12] = {(UINT64_C(0xfff) << 52), (UINT64_C(0xfff) << 52)},
        [DEM__KI_ONEBIN] = {((uint64_t)DEM_LOG2_ONE_BIN * 32), ((uint64_t)DEM_LOG2_ONE_BIN * 32)},
        [DEM__KI_HI26] = {DEM__HI26_MASK, DEM__HI26_MASK},
        [DEM__KI_HI21] = {DEM__HI21_MASK, DEM__HI21_MASK},
        [DEM__KI_IDXMASK] = {DEM__X2_IDXMASK, DEM__X2_IDXMASK},
    },
};

/* the table through an opaque pointer; the kernels take it once (one register) and pass it on */
static inline const dem__x2c_t *dem__x2c_base(void) {
    const dem__x2c_t *p = &dem__x2c;
#if defined(__GNUC__) || defined(__clang__)
    __asm__("" : "+r"(p));
#endif
    return p;
}

/* the constant pairs of table K (a variable of that name in scope) */
#define DEM__K(name) _mm_load_pd(K->d[DEM__K_##name])
#define DEM__KI(name) _mm_load_si128((const __m128i *)K->i[DEM__KI_##name])

/* both lanes by the scalar functions (a lane needs the special path): out of line, off the hot path */
DEM__COLD __m128d dem__log2_x2_scalar(__m128d x) {
    return _mm_set_pd(dem_log2(_mm_cvtsd_f64(_mm_unpackhi_pd(x, x))), dem_log2(_mm_cvtsd_f64(x)));
}

DEM__COLD __m128d dem__exp2_x2_scalar(__m128d x) {
    return _mm_set_pd(dem_exp2(_mm_cvtsd_f64(_mm_unpackhi_pd(x, x))), dem_exp2(_mm_cvtsd_f64(x)));
}

/* m ? a : b per lane (m all ones or all zeros) */
static inline __m128d dem__sel(__m128d m, __m128d a, __m128d b) {
    return _mm_or_pd(_mm_and_pd(m, a), _mm_andnot_pd(m, b));
}

/* dem__log2_core on both lanes (bit patterns of positive normal numbers), returning hi + lo as dem_log2 does */
DEM__INLINE __m128d dem__log2_core_x2(const dem__x2c_t *K, __m128d x) {
    const __m128i ix = _mm_castpd_si128(x);
    const __m128i tmp = _mm_sub_epi64(ix, DEM__KI(LOG2_OFF));
    /* byte offsets of the 32-byte table entries (below 2^13: pextrw reads them) */
    const __m128i offv = _mm_and_si128(_mm_srli_epi64(tmp, 52 - DEM_LOG2_TABLE_BITS - 5),
                                       DEM__KI(OFFMASK));
    const size_t off0 = (size_t)_mm_extract_epi16(offv, 0);
    const size_t off1 = (size_t)_mm_extract_epi16(offv, 4);
    const double *e0 = (const double *)((const char *)dem_log2_table + off0);
    const double *e1 = (const double *)((const char *)dem_log2_table + off1);
    /* (invc, logc_hi) of each entry, transposed */
    const __m128d p0 = _mm_loadu_pd(e0);
    const __m128d p1 = _mm_loadu_pd(e1);
    const __m128d invc = _mm_unpacklo_pd(p0, p1);
    const __m128d logc = _mm_unpackhi_pd(p0, p1);
    const __m128d logclo = _mm_loadh_pd(_mm_load_sd(e0 + 2), e1 + 2);
    /* (double)k, k = tmp >> 52 (arithmetic): u = tmp >> 52 (logical) is k mod 2^12, and u ^ 2^11 = k + 2^11; with
       the exponent field of 2^52 above it, the double 2^52 + k + 2^11 minus (2^52 + 2^11) is k, exactly */
    const __m128d kd = _mm_sub_pd(
        _mm_castsi128_pd(_mm_xor_si128(_mm_srli_epi64(tmp, 52), DEM__KI(KXOR))),
        DEM__K(KMAGIC));
    const __m128i iz = _mm_sub_epi64(ix, _mm_and_si128(tmp, DEM__KI(TOP12)));
    const __m128d z = _mm_castsi128_pd(iz);
    /* zmask: all ones in the bin of 1.0, else the 26-bit split; off < 2^13 so the 32-bit compare of the low dword
       decides, and the shuffle copies that dword's mask into the high one */
    const __m128i one = _mm_cmpeq_epi32(offv, DEM__KI(ONEBIN));
    const __m128i zmask = _mm_or_si128(_mm_shuffle_epi32(one, _MM_SHUFFLE(2, 2, 0, 0)),
                                       DEM__KI(HI26));
    const __m128d zh = _mm_castsi128_pd(_mm_and_si128(iz, zmask));
    const __m128d zl = _mm_sub_pd(z, zh);
    const __m128d rh = _mm_sub_pd(_mm_mul_pd(zh, invc), DEM__K(ONE));
    const __m128d rl = _mm_mul_pd(zl, invc);
    const __m128d r = _mm_add_pd(rh, rl);
    const __m128d rhi = _mm_and_pd(rh, _mm_castsi128_pd(DEM__KI(HI21)));
    const __m128d t1 = _mm_mul_pd(rhi, DEM__K(INVLN2_HI));
    const __m128d t2 = _mm_add_pd(_mm_mul_pd(_mm_add_pd(_mm_sub_pd(rh, rhi), rl), DEM__K(INVLN2_HI)),
                                  _mm_add_pd(_mm_mul_pd(r, DEM__K(INVLN2_LO)), logclo));
    const __m128d t3 = _mm_add_pd(kd, logc);
    const __m128d hi = _mm_add_pd(t3, t1);
    const __m128d lo = _mm_add_pd(_mm_add_pd(_mm_sub_pd(t3, hi), t1), t2);
    const __m128d r2 = _mm_mul_pd(r, r);
    const __m128d r4 = _mm_mul_pd(r2, r2);
    /* r2 (A0 + r A1) + r4 ((A2 + r A3) + r2 A4) */
    const __m128d q = _mm_add_pd(
        _mm_mul_pd(r2, _mm_add_pd(DEM__K(LA0), _mm_mul_pd(r, DEM__K(LA1)))),
        _mm_mul_pd(r4, _mm_add_pd(_mm_add_pd(DEM__K(LA2), _mm_mul_pd(r, DEM__K(LA3))),
                                  _mm_mul_pd(r2, DEM__K(LA4)))));
    return _mm_add_pd(hi, _mm_add_pd(lo, q));
}

/**
 * dem_log2 on both lanes. Lanes that are not positive normal numbers (0, subnormal, negative, inf, NaN) send both
 * lanes to the scalar dem_log2.
 */
DEM__INLINE __m128d dem__log2_x2(const dem__x2c_t *K, __m128d x) {
    /* positive normal <=> DBL_MIN <= x < inf (NaN fails both), the test (ix >> 52) - 1 < 0x7fe of dem_log2 */
    const __m128d ok = _mm_and_pd(_mm_cmpge_pd(x, DEM__K(DBL_MIN)), _mm_cmplt_pd(x, DEM__K(INF)));
    if (DEM__UNLIKELY(_mm_movemask_pd(ok) != 3))
        return dem__log2_x2_scalar(x);
    return dem__log2_core_x2(K, x);
}

DEM__INLINE __m128d dem_log2_x2(__m128d x) { return dem__log2_x2(dem__x2c_base(), x); }

/**
 * dem_exp2 on both lanes. A lane outside 2^-54 <= |x| < 512 (NaN included) sends both lanes to the scalar
 * dem_exp2.
 */
DEM__INLINE __m128d dem__exp2_x2(const dem__x2c_t *K, __m128d x) {
    const __m128d ax = _mm_andnot_pd(DEM__K(NEG0), x);
    /* 2^-54 <= |x| < 2^9: the exponent-field test 0x3c9 <= abstop < 0x408 of dem__exp2_inline */
    const __m128d ok = _mm_and_pd(_mm_cmpge_pd(ax, DEM__K(TINY)), _mm_cmplt_pd(ax, DEM__K(BIG)));
    if (DEM__UNLIKELY(_mm_movemask_pd(ok) != 3))
        return dem__exp2_x2_scalar(x);
    {
        const __m128d shift = DEM__K(SHIFT);
        __m128d kd = _mm_add_pd(x, shift);
        const __m128i ki = _mm_castpd_si128(kd);
        /* byte offsets 16 (k mod N) of the 16-byte entries (tail, sbits), formed in the vector unit (one shift for
           both lanes; pextrw reads the low 16 bits of each lane) */
        const __m128i off = _mm_and_si128(_mm_slli_epi64(ki, 4), DEM__KI(IDXMASK));
        const dem_exp2_entry *e0 = (const dem_exp2_entry *)((const char *)dem_exp2_table + _mm_extract_epi16(off, 0));
        const dem_exp2_entry *e1 = (const dem_exp2_entry *)((const char *)dem_exp2_table + _mm_extract_epi16(off, 4));
        const __m128i p0 = _mm_loadu_si128((const __m128i *)e0);
        const __m128i p1 = _mm_loadu_si128((const __m128i *)e1);
        const __m128d tail = _mm_castsi128_pd(_mm_unpacklo_epi64(p0, p1));
        const __m128i sbits = _mm_add_epi64(_mm_unpackhi_epi64(p0, p1), _mm_slli_epi64(ki, 52 - DEM_EXP2_TABLE_BITS));
        __m128d r, r2, tmp, scale;
        kd = _mm_sub_pd(kd, shift);
        r = _mm_sub_pd(x, kd);
        r2 = _mm_mul_pd(r, r);
        /* ((tail + r C1) + r2 (C2 + r C3)) + (r2 r2) (C4 + r C5) */
        tmp = _mm_add_pd(
            _mm_add_pd(_mm_add_pd(tail, _mm_mul_pd(r, DEM__K(EC1))),
                       _mm_mul_pd(r2, _mm_add_pd(DEM__K(EC2), _mm_mul_pd(r, DEM__K(EC3))))),
            _mm_mul_pd(_mm_mul_pd(r2, r2),
                       _mm_add_pd(DEM__K(EC4), _mm_mul_pd(r, DEM__K(EC5)))));
        scale = _mm_castsi128_pd(sbits);
        return _mm_add_pd(scale, _mm_mul_pd(scale, tmp));
    }
}

DEM__INLINE __m128d dem_exp2_x2(__m128d x) { return dem__exp2_x2(dem__x2c_base(), x); }

/* memory forms of dem_log2_x2 / dem_exp2_x2 (two doubles in, two out) for the tests */
static inline void dem_log2_x2_mem(const double *x, double *out) { _mm_storeu_pd(out, dem_log2_x2(_mm_loadu_pd(x))); }
static inline void dem_exp2_x2_mem(const double *x, double *out) { _mm_storeu_pd(out, dem_exp2_x2(_mm_loadu_pd(x))); }

/* -v where m, else v (m all ones or zeros): a sign flip, the bits of the scalar (-r) p */
static inline __m128d dem__negsel(const dem__x2c_t *K, __m128d m, __m128d v) {
    return _mm_xor_pd(v, _mm_and_pd(m, DEM__K(NEG0)));
}

static inline __m128d dem__pair(const double *a, const double *b, int i) {
    return _mm_loadh_pd(_mm_load_sd(a + i), b + i);
}

/**
 * The two-body PSE support of _pse_support_core2 (dem/_contact_body.pxi) in the two lanes, same statements in the
 * same order, after the test _pse_support_regular of both directions (0 and nothing written if one fails, else 1).
 * Writes out_a, out_b (local support points) and the SupInfo fields: gthu (G, Tt, H, Uu: four consecutive
 * doubles) = (1 + X, X, 1 + Y, Y), *ok = all components non-zero, abgc (ab, gc: two consecutive ints) =
 * (1 - sw, 1 - zb).
 */
/* the kernel on the direction vectors (nx, ny, nz) = ((n_a[0], n_b[0]), ...), support point vectors to *ox, *oy, *oz */
DEM__INLINE int dem__pse_support2_v(const dem__x2c_t *K, __m128d nx, __m128d ny, __m128d nz, const double *sh_a,
                                    double k1_a, double k2_a, double *gthu_a, int *ok_a, int *abgc_a,
                                    const double *sh_b, double k1_b, double k2_b, double *gthu_b, int *ok_b,
                                    int *abgc_b, __m128d *ox_out, __m128d *oy_out, __m128d *oz_out) {
    const __m128d zero = _mm_setzero_pd();
    const __m128d onev = DEM__K(ONE);
    const __m128d absm = DEM__K(NEG0);
    const __m128d k1 = _mm_set_pd(k1_b, k1_a);
    const __m128d k2 = _mm_set_pd(k2_b, k2_a);
    const __m128d e1 = dem__pair(sh_a, sh_b, 6);
    const __m128d e2 = dem__pair(sh_a, sh_b, 7);
    /* _pse_support_regular of both bodies: no component with n != 0 and |n| < 1e-150 (false for NaN, as in the
       scalar test), and nx != 0 or ny != 0 (cmpneq is true for NaN, like the scalar !=) */
    const __m128d tiny = DEM__K(TINYN);
    const __m128d nzx = _mm_cmpneq_pd(nx, zero);
    const __m128d nzy = _mm_cmpneq_pd(ny, zero);
    const __m128d nzz = _mm_cmpneq_pd(nz, zero);
    const __m128d bad = _mm_or_pd(
        _mm_or_pd(_mm_and_pd(nzx, _mm_cmplt_pd(_mm_andnot_pd(absm, nx), tiny)),
                  _mm_and_pd(nzy, _mm_cmplt_pd(_mm_andnot_pd(absm, ny), tiny))),
        _mm_or_pd(_mm_and_pd(nzz, _mm_cmplt_pd(_mm_andnot_pd(absm, nz), tiny)),
                  _mm_cmpeq_pd(_mm_or_pd(nzx, nzy), zero)));
    if (_mm_movemask_pd(bad) != 0)
        return 0;
    /* n_i >= 0 (false for NaN, like the scalar test) */
    const __m128d gx = _mm_cmpge_pd(nx, zero);
    const __m128d gy = _mm_cmpge_pd(ny, zero);
    const __m128d gz = _mm_cmpge_pd(nz, zero);
    const __m128d rx = dem__sel(gx, dem__pair(sh_a, sh_b, 0), dem__pair(sh_a, sh_b, 1));
    const __m128d ry = dem__sel(gy, dem__pair(sh_a, sh_b, 2), dem__pair(sh_a, sh_b, 3));
    const __m128d rz = dem__sel(gz, dem__pair(sh_a, sh_b, 4), dem__pair(sh_a, sh_b, 5));
    const __m128d a = _mm_mul_pd(_mm_andnot_pd(absm, nx), rx);
    const __m128d b = _mm_mul_pd(_mm_andnot_pd(absm, ny), ry);
    const __m128d c = _mm_mul_pd(_mm_andnot_pd(absm, nz), rz);
    const __m128d sw = _mm_cmplt_pd(a, b);
    const __m128d ma = dem__sel(sw, b, a);
    const __m128d mi = dem__sel(sw, a, b);
    const __m128d la = dem__log2_x2(K, ma);
    const __m128d lt = _mm_sub_pd(dem__log2_x2(K, mi), la);
    const __m128d lc = dem__log2_x2(K, c);
    const __m128d X = dem__exp2_x2(K, _mm_mul_pd(_mm_add_pd(k1, onev), lt));
    const __m128d G = _mm_add_pd(onev, X);
    const __m128d LG = dem__log2_x2(K, G);
    /* lc - (la + (1 - 0.5 e1) LG) */
    const __m128d lgc = _mm_sub_pd(lc, _mm_add_pd(la, _mm_mul_pd(_mm_sub_pd(onev, _mm_mul_pd(DEM__K(HALF), e1)),
                                                                 LG)));
    const __m128d zb = _mm_cmpgt_pd(lgc, zero);
    const __m128d lu = dem__negsel(K, zb, lgc);
    const __m128d Y = dem__exp2_x2(K, _mm_mul_pd(_mm_add_pd(k2, onev), lu));
    const __m128d H = _mm_add_pd(onev, Y);
    const __m128d LH = dem__log2_x2(K, H);
    /* (-0.5 e1) LG - (0.5 e2) LH */
    const __m128d E = _mm_sub_pd(_mm_mul_pd(_mm_mul_pd(DEM__K(MHALF), e1), LG),
                                 _mm_mul_pd(_mm_mul_pd(DEM__K(HALF), e2), LH));
    const __m128d Ul = _mm_mul_pd(k2, lu);
    const __m128d Ls = dem__sel(zb, _mm_add_pd(E, Ul), E);
    /* (-0.5 e2) LH + (zb ? 0 : Ul): the addition of +0.0 is kept (it turns -0.0 into +0.0) */
    const __m128d Lz = _mm_add_pd(_mm_mul_pd(_mm_mul_pd(DEM__K(MHALF), e2), LH), _mm_andnot_pd(zb, Ul));
    const __m128d xM = dem__exp2_x2(K, Ls);
    const __m128d xm = dem__exp2_x2(K, _mm_add_pd(Ls, _mm_mul_pd(k1, lt)));
    const __m128d zz = dem__exp2_x2(K, Lz);
    const __m128d px = dem__sel(sw, xm, xM);
    const __m128d py = dem__sel(sw, xM, xm);
    /* n_i >= 0 ? r p : (-r) p */
    const __m128d ox = dem__negsel(K, _mm_cmpnge_pd(nx, zero), _mm_mul_pd(rx, px));
    const __m128d oy = dem__negsel(K, _mm_cmpnge_pd(ny, zero), _mm_mul_pd(ry, py));
    const __m128d oz = dem__negsel(K, _mm_cmpnge_pd(nz, zero), _mm_mul_pd(rz, zz));
    *ox_out = ox;
    *oy_out = oy;
    *oz_out = oz;
    /* (1 + X, X) and (1 + Y, Y) of each lane */
    _mm_storeu_pd(gthu_a, _mm_unpacklo_pd(G, X));
    _mm_storeu_pd(gthu_a + 2, _mm_unpacklo_pd(H, Y));
    _mm_storeu_pd(gthu_b, _mm_unpackhi_pd(G, X));
    _mm_storeu_pd(gthu_b + 2, _mm_unpackhi_pd(H, Y));
    {
        /* SupInfo.ok (all three components non-zero), ab = 1 - sw, gc = 1 - zb */
        const int oks = _mm_movemask_pd(_mm_and_pd(_mm_and_pd(nzx, nzy), nzz));
        const int sws = _mm_movemask_pd(sw);
        const int zbs = _mm_movemask_pd(zb);
        *ok_a = oks & 1;
        *ok_b = oks >> 1;
        abgc_a[0] = 1 - (sws & 1);
        abgc_b[0] = 1 - (sws >> 1);
        abgc_a[1] = 1 - (zbs & 1);
        abgc_b[1] = 1 - (zbs >> 1);
    }
    return 1;
}

/* lane 0 of the three component vectors to a[0..2], lane 1 to b[0..2] */
DEM__INLINE void dem__store_lanes3(double *a, double *b, __m128d x, __m128d y, __m128d z) {
    _mm_storel_pd(a, x);
    _mm_storeh_pd(b, x);
    _mm_storel_pd(a + 1, y);
    _mm_storeh_pd(b + 1, y);
    _mm_storel_pd(a + 2, z);
    _mm_storeh_pd(b + 2, z);
}

DEM__INLINE int dem_pse_support2(const double *sh_a, double k1_a, double k2_a, const double *n_a, double *out_a,
                                 double *gthu_a, int *ok_a, int *abgc_a, const double *sh_b, double k1_b,
                                 double k2_b, const double *n_b, double *out_b, double *gthu_b, int *ok_b,
                                 int *abgc_b) {
    __m128d ox, oy, oz;
    if (!dem__pse_support2_v(dem__x2c_base(), dem__pair(n_a, n_b, 0), dem__pair(n_a, n_b, 1),
                             dem__pair(n_a, n_b, 2), sh_a, k1_a, k2_a, gthu_a, ok_a, abgc_a, sh_b, k1_b, k2_b,
                             gthu_b, ok_b, abgc_b, &ox, &oy, &oz))
        return 0;
    dem__store_lanes3(out_a, out_b, ox, oy, oz);
    return 1;
}

/**
 * The PSE-PSE Minkowski support of _mink (dem/_contact.pyx) for bodies without erosion: the local directions
 * n_a = R_a^T c and n_b = R_b^T (-c) (mt_vec), written to n_a, n_b; then, if both are regular (else 0 and nothing
 * more written), the support points x_a, x_b and SupInfo fields of dem_pse_support2, the world points
 * pa = R_a x_a + pos_a, pb = R_b x_b + pos_b (m_vec, then the position added), d = pa - pb and *f = c . d; 1.
 * Body A in lane 0, body B in lane 1 throughout, every operation in the order of the scalar code.
 */
DEM__INLINE int dem_pse_mink2(const double *c, const double *rot_a, const double *pos_a, const double *sh_a,
                              double k1_a, double k2_a, double *n_a, double *x_a, double *gthu_a, int *ok_a,
                              int *abgc_a, const double *rot_b, const double *pos_b, const double *sh_b, double k1_b,
                              double k2_b, double *n_b, double *x_b, double *gthu_b, int *ok_b, int *abgc_b,
                              double *pa, double *pb, double *d, double *f) {
    const dem__x2c_t *K = dem__x2c_base();
    __m128d ox, oy, oz, wx, wy, wz, nx, ny, nz;
    /* (c_i, -c_i): the directions of A and B (the scalar -c is the same sign flip) */
    const __m128d c0 = _mm_load_sd(c), c1 = _mm_load_sd(c + 1), c2 = _mm_load_sd(c + 2);
    const __m128d v0 = _mm_xor_pd(_mm_unpacklo_pd(c0, c0), DEM__K(NEGHI));
    const __m128d v1 = _mm_xor_pd(_mm_unpacklo_pd(c1, c1), DEM__K(NEGHI));
    const __m128d v2 = _mm_xor_pd(_mm_unpacklo_pd(c2, c2), DEM__K(NEGHI));
    /* n_i = (R[i] v0 + R[3 + i] v1) + R[6 + i] v2 */
    nx = _mm_add_pd(_mm_add_pd(_mm_mul_pd(dem__pair(rot_a, rot_b, 0), v0), _mm_mul_pd(dem__pair(rot_a, rot_b, 3), v1)),
                    _mm_mul_pd(dem__pair(rot_a, rot_b, 6), v2));
    ny = _mm_add_pd(_mm_add_pd(_mm_mul_pd(dem__pair(rot_a, rot_b, 1), v0), _mm_mul_pd(dem__pair(rot_a, rot_b, 4), v1)),
                    _mm_mul_pd(dem__pair(rot_a, rot_b, 7), v2));
    nz = _mm_add_pd(_mm_add_pd(_mm_mul_pd(dem__pair(rot_a, rot_b, 2), v0), _mm_mul_pd(dem__pair(rot_a, rot_b, 5), v1)),
                    _mm_mul_pd(dem__pair(rot_a, rot_b, 8), v2));
    dem__store_lanes3(n_a, n_b, nx, ny, nz);
    if (!dem__pse_support2_v(K, nx, ny, nz, sh_a, k1_a, k2_a, gthu_a, ok_a, abgc_a, sh_b, k1_b, k2_b, gthu_b, ok_b,
                             abgc_b, &ox, &oy, &oz))
        return 0;
    dem__store_lanes3(x_a, x_b, ox, oy, oz);
    /* w_i = ((R[3i] x + R[3i + 1] y) + R[3i + 2] z) + pos[i] */
    wx = _mm_add_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(dem__pair(rot_a, rot_b, 0), ox),
                                          _mm_mul_pd(dem__pair(rot_a, rot_b, 1), oy)),
                               _mm_mul_pd(dem__pair(rot_a, rot_b, 2), oz)), dem__pair(pos_a, pos_b, 0));
    wy = _mm_add_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(dem__pair(rot_a, rot_b, 3), ox),
                                          _mm_mul_pd(dem__pair(rot_a, rot_b, 4), oy)),
                               _mm_mul_pd(dem__pair(rot_a, rot_b, 5), oz)), dem__pair(pos_a, pos_b, 1));
    wz = _mm_add_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(dem__pair(rot_a, rot_b, 6), ox),
                                          _mm_mul_pd(dem__pair(rot_a, rot_b, 7), oy)),
                               _mm_mul_pd(dem__pair(rot_a, rot_b, 8), oz)), dem__pair(pos_a, pos_b, 2));
    dem__store_lanes3(pa, pb, wx, wy, wz);
    {
        /* d = pa - pb (lane 0 minus lane 1), f = (c0 d0 + c1 d1) + c2 d2 */
        const __m128d d0 = _mm_sub_sd(wx, _mm_unpackhi_pd(wx, wx));
        const __m128d d1 = _mm_sub_sd(wy, _mm_unpackhi_pd(wy, wy));
        const __m128d d2 = _mm_sub_sd(wz, _mm_unpackhi_pd(wz, wz));
        _mm_store_sd(d, d0);
        _mm_store_sd(d + 1, d1);
        _mm_store_sd(d + 2, d2);
        *f = _mm_cvtsd_f64(_mm_add_sd(_mm_add_sd(_mm_mul_sd(c0, d0), _mm_mul_sd(c1, d1)), _mm_mul_sd(c2, d2)));
    }
    return 1;
}

#else /* no SSE2: the scalar statements, lane by lane */

static inline void dem_log2_x2_mem(const double *x, double *out) {
    out[0] = dem_log2(x[0]);
    out[1] = dem_log2(x[1]);
}
static inline void dem_exp2_x2_mem(const double *x, double *out) {
    out[0] = dem_exp2(x[0]);
    out[1] = dem_exp2(x[1]);
}

static inline int dem__pse_regular1(const double *n) {
    if ((n[0] != 0.0 && fabs(n[0]) < 1e-150) || (n[1] != 0.0 && fabs(n[1]) < 1e-150)
        || (n[2] != 0.0 && fabs(n[2]) < 1e-150))
        return 0;
    return n[0] != 0.0 || n[1] != 0.0;
}

static inline void dem__pse_support1(const double *sh, double k1, double k2, const double *n, double *out,
                                     double *gthu, int *ok, int *abgc) {
    double rx = n[0] >= 0.0 ? sh[0] : sh[1];
    double ry = n[1] >= 0.0 ? sh[2] : sh[3];
    double rz = n[2] >= 0.0 ? sh[4] : sh[5];
    double a = fabs(n[0]) * rx, b = fabs(n[1]) * ry, c = fabs(n[2]) * rz;
    int sw = a < b;
    double ma = sw ? b : a, mi = sw ? a : b;
    double la = dem_log2(ma);
    double lt = dem_log2(mi) - la;
    double lc = dem_log2(c);
    double X = dem_exp2((k1 + 1.0) * lt);
    double LG = dem_log2(1.0 + X);
    double lgc = lc - (la + (1.0 - 0.5 * sh[6]) * LG);
    int zb = lgc > 0.0;
    double lu = zb ? -lgc : lgc;
    double Y = dem_exp2((k2 + 1.0) * lu);
    double LH = dem_log2(1.0 + Y);
    double E = (-0.5 * sh[6]) * LG - (0.5 * sh[7]) * LH;
    double Ul = k2 * lu;
    double Ls = zb ? E + Ul : E;
    double Lz = (-0.5 * sh[7]) * LH + (zb ? 0.0 : Ul);
    double xM = dem_exp2(Ls);
    double xm = dem_exp2(Ls + k1 * lt);
    double zz = dem_exp2(Lz);
    double px = sw ? xm : xM, py = sw ? xM : xm;
    out[0] = n[0] >= 0.0 ? rx * px : (-rx) * px;
    out[1] = n[1] >= 0.0 ? ry * py : (-ry) * py;
    out[2] = n[2] >= 0.0 ? rz * zz : (-rz) * zz;
    gthu[0] = 1.0 + X;
    gthu[1] = X;
    gthu[2] = 1.0 + Y;
    gthu[3] = Y;
    *ok = n[0] != 0.0 && n[1] != 0.0 && n[2] != 0.0;
    abgc[0] = 1 - sw;
    abgc[1] = 1 - zb;
}

static inline int dem_pse_support2(const double *sh_a, double k1_a, double k2_a, const double *n_a, double *out_a,
                                   double *gthu_a, int *ok_a, int *abgc_a, const double *sh_b, double k1_b,
                                   double k2_b, const double *n_b, double *out_b, double *gthu_b, int *ok_b,
                                   int *abgc_b) {
    if (!dem__pse_regular1(n_a) || !dem__pse_regular1(n_b))
        return 0;
    dem__pse_support1(sh_a, k1_a, k2_a, n_a, out_a, gthu_a, ok_a, abgc_a);
    dem__pse_support1(sh_b, k1_b, k2_b, n_b, out_b, gthu_b, ok_b, abgc_b);
    return 1;
}

static inline int dem_pse_mink2(const double *c, const double *rot_a, const double *pos_a, const double *sh_a,
                                double k1_a, double k2_a, double *n_a, double *x_a, double *gthu_a, int *ok_a,
                                int *abgc_a, const double *rot_b, const double *pos_b, const double *sh_b,
                                double k1_b, double k2_b, double *n_b, double *x_b, double *gthu_b, int *ok_b,
                                int *abgc_b, double *pa, double *pb, double *d, double *f) {
    double nc[3];
    int i;
    nc[0] = -c[0];
    nc[1] = -c[1];
    nc[2] = -c[2];
    for (i = 0; i < 3; i++) {
        n_a[i] = rot_a[i] * c[0] + rot_a[3 + i] * c[1] + rot_a[6 + i] * c[2];
        n_b[i] = rot_b[i] * nc[0] + rot_b[3 + i] * nc[1] + rot_b[6 + i] * nc[2];
    }
    if (!dem_pse_support2(sh_a, k1_a, k2_a, n_a, x_a, gthu_a, ok_a, abgc_a, sh_b, k1_b, k2_b, n_b, x_b, gthu_b,
                          ok_b, abgc_b))
        return 0;
    for (i = 0; i < 3; i++) {
        pa[i] = rot_a[3 * i] * x_a[0] + rot_a[3 * i + 1] * x_a[1] + rot_a[3 * i + 2] * x_a[2];
        pa[i] += pos_a[i];
        pb[i] = rot_b[3 * i] * x_b[0] + rot_b[3 * i + 1] * x_b[1] + rot_b[3 * i + 2] * x_b[2];
        pb[i] += pos_b[i];
        d[i] = pa[i] - pb[i];
    }
    *f = c[0] * d[0] + c[1] * d[1] + c[2] * d[2];
    return 1;
}

#endif /* DEM__HAVE_SSE2 && !DEM_PSE_SUPPORT2_SCALAR */

#endif /* DEM_PSE_SUPPORT2_H */
