"""Accuracy and special values of the inline math kernels of ``dem/_fastmath.h`` (through ``dem._fastmath``).

References: x87 80-bit long double (``np.log2`` / ``np.exp2`` / ``np.power`` on ``np.longdouble``, 64-bit
significand, about 2^-11 ulp of a double) on the full samples (2.5 * 10^5 - 10^6 seeded points per range), and
mpmath at 200 bits on a 2000-point subsample of every range; the long double reference is itself checked against
mpmath (within 2^-8 ulp). Errors are in ulp of the exact value (``2^(floor(log2 |v|) - 52)``, at least
``2^-1074``). The kernels are also compared with numpy's float64 functions (within 1 ulp; numpy's ``exp2`` and
``power`` reach about 0.75 ulp on this machine).

Maximum errors measured with the seeds below (gcc 12, -O3 -fno-math-errno, x86-64 without FMA; 0.52 asserted
unless stated):

==============================================  ========  ===================================================
range                                           measured  note
==============================================  ========  ===================================================
log2 ratios in (0, 1] (uniform + log-uniform)   0.5015
log2 [1, 2]                                     0.5005
log2 near 1 (1 +- 2^-60 .. 2^-5)                0.5024    relative error, no absolute floor
log2 the 257 bin edges +- 4 ulp, 5 binades      0.5000
log2 1e-300 .. 1e300 (log-uniform)              0.5000
log2 subnormals                                 0.5000
exp2 [-1100, 1030]                              0.5083    overflow to inf checked separately
exp2 [-1075, -1022] (subnormal results)         0.5010
exp2 [-1, 1]                                    0.5063
exp2 reduction edges (j + 1/2)/128 +- 4 ulp     0.5000
powr x in (0, 2], y in [-1, 50]                 0.5068
powr x = 2^-u, |y log2 x| up to 1070            0.5059
powr x near 1, |y| <= 1024                      0.5059
powr x near 1, |y log2 x| up to 1000            3.2896    |y| up to 4e17 (asserted 3.5); 0.5132 where
                                                          |y log2 x| <= 10
powr subnormal x, |y| < 0.95                    0.5083
powr_fast = exp2(y log2 x), any range           1 + 1.25 |y log2 x|  (asserted 1 + 1.4 |y log2 x|)
==============================================  ========  ===================================================
"""
import math

import numpy as np
import pytest

F = pytest.importorskip("dem._fastmath", reason="build it: DEM_EXTENSIONS=_fastmath python setup.py build_ext "
                                                  "--inplace")
mpmath = pytest.importorskip("mpmath")

LD = np.longdouble
HAVE_LD = np.finfo(LD).nmant >= 63
needs_ld = pytest.mark.skipif(not HAVE_LD, reason="needs an extended-precision long double reference")

BOUND = 0.52          # asserted max error of dem_log2, dem_exp2, dem_powr (ulp)
N = 1_000_000          # points per range for the long double reference
N_MP = 2000            # points per range checked against mpmath
TINY = 2.0 ** -1074
DBL_MAX = np.finfo(np.float64).max


# ---------------------------------------------------------------------------------------------------------------
# references and error measures
# ---------------------------------------------------------------------------------------------------------------

def _ulp_err_ld(got, ref):
    """|got - ref| in ulp of ref (long double reference); inf where ref overflows or got is not finite."""
    ref = np.asarray(ref, dtype=LD)
    _, e = np.frexp(ref)
    ulp = np.maximum(np.ldexp(np.ones_like(ref), (e.astype(np.int64) - 53)), LD(TINY))
    with np.errstate(invalid="ignore"):
        return np.asarray(np.abs(np.asarray(got, dtype=LD) - ref) / ulp, dtype=np.float64)


def _mp_ulp_err(got, ref):
    """Error of the double ``got`` in ulp of the mpmath value ``ref``."""
    if ref == 0:
        return 0.0 if got == 0 else math.inf
    _, e = mpmath.frexp(ref)
    ulp = max(mpmath.ldexp(1, int(e) - 53), mpmath.mpf(TINY))
    return float(abs(mpmath.mpf(got) - ref) / ulp)


def _mp_max_err(fun, args, ref_fun):
    """Max error (ulp, mpmath at 200 bits) of ``fun(*args)`` over the first N_MP points."""
    args = [np.asarray(a)[:N_MP] for a in args]
    got = fun(*args)
    worst = 0.0
    with mpmath.workprec(200):
        for i in range(got.shape[0]):
            ref = ref_fun(*[mpmath.mpf(float(a[i])) for a in args])
            worst = max(worst, _mp_ulp_err(float(got[i]), ref))
    return worst


def _mp_log2(x):
    return mpmath.log(x, 2)


def _mp_exp2(x):
    return mpmath.power(2, x)


def _mp_powr(x, y):
    return mpmath.power(x, y)


def _check_ld_reference(args, ref_ld, ref_fun):
    """The long double reference agrees with mpmath to 2^-8 ulp of a double on the subsample."""
    args = [np.asarray(a)[:200] for a in args]
    with mpmath.workprec(200):
        for i in range(args[0].shape[0]):
            ref = ref_fun(*[mpmath.mpf(float(a[i])) for a in args])
            if ref == 0 or not mpmath.isfinite(ref) or abs(ref) > DBL_MAX:
                continue
            _, e = mpmath.frexp(ref)
            ulp = max(mpmath.ldexp(1, int(e) - 53), mpmath.mpf(TINY))
            # the shortest repr that round-trips the long double: within 2^-64 relative of it
            v = mpmath.mpf(np.format_float_scientific(ref_ld[i], unique=True))
            assert abs(v - ref) / ulp < 2.0 ** -8, (args, i)


def _loguniform(rng, lo, hi, n):
    return np.exp(rng.uniform(np.log(lo), np.log(hi), n))


def _subnormals(rng, n):
    return rng.integers(1, 2 ** 52, n, dtype=np.uint64).view(np.float64)


# ---------------------------------------------------------------------------------------------------------------
# log2
# ---------------------------------------------------------------------------------------------------------------

def _log2_ranges():
    rng = np.random.default_rng(101)
    r01 = np.concatenate([rng.uniform(0.0, 1.0, N // 2), _loguniform(rng, 1e-300, 1.0, N // 2)])
    r01[r01 == 0.0] = 0.5
    near1 = 1.0 + rng.choice([-1.0, 1.0], N) * np.ldexp(rng.uniform(1.0, 2.0, N), -rng.integers(6, 61, N))
    edges = []
    off, width = 0x3FE5F80000000000, 1 << 44          # DEM_LOG2_OFF, 2^(52 - 8)
    for k in (-1000, -1, 0, 1, 1000):
        for i in range(257):
            b = off + i * width + (k << 52)
            edges.append(np.arange(b - 4, b + 5, dtype=np.uint64))
    edges = np.concatenate(edges).view(np.float64)
    return {
        "ratios (0, 1]": r01,
        "[1, 2]": rng.uniform(1.0, 2.0, N),
        "near 1": near1,
        "bin edges": edges,
        "1e-300 .. 1e300": _loguniform(rng, 1e-300, 1e300, N),
        "subnormals": _subnormals(rng, N // 4),
    }


LOG2_RANGES = _log2_ranges()


@needs_ld
@pytest.mark.parametrize("name", list(LOG2_RANGES))
def test_log2_accuracy(name):
    x = LOG2_RANGES[name]
    got = F.log2(x)
    ref = np.log2(x.astype(LD))
    err = _ulp_err_ld(got, ref)
    assert err.max() <= BOUND, (name, err.max(), x[err.argmax()])
    # numpy float64 is within 1 ulp of us
    with np.errstate(divide="ignore"):
        npv = np.log2(x)
    assert np.all(np.abs(got - npv) <= np.spacing(np.abs(npv)) * 1.0 + TINY), name


@pytest.mark.parametrize("name", list(LOG2_RANGES))
def test_log2_against_mpmath(name):
    x = LOG2_RANGES[name]
    sub = x[np.random.default_rng(7).permutation(x.shape[0])[:N_MP]]
    assert _mp_max_err(F.log2, [sub], _mp_log2) <= BOUND
    if HAVE_LD:
        _check_ld_reference([sub], np.log2(sub.astype(LD)), _mp_log2)


def test_log2_special_values():
    with np.errstate(all="ignore"):
        x = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, -np.nan, -1.0, -5e-324, -1e300, 1.0])
        y = F.log2(x)
    assert y[0] == -np.inf and y[1] == -np.inf and y[2] == np.inf
    assert np.all(np.isnan(y[3:9]))
    assert y[9] == 0.0 and not np.signbit(y[9])
    n = np.arange(-1074, 1024)
    assert np.array_equal(F.log2(np.ldexp(1.0, n)), n.astype(np.float64))
    assert F.log2(np.array([5e-324]))[0] == -1074.0
    # shapes are kept, lists accepted
    assert F.log2([[1.0, 2.0], [4.0, 8.0]]).tolist() == [[0.0, 1.0], [2.0, 3.0]]


# ---------------------------------------------------------------------------------------------------------------
# exp2
# ---------------------------------------------------------------------------------------------------------------

def _exp2_ranges():
    rng = np.random.default_rng(202)
    j = rng.integers(-128 * 30, 128 * 30, N // 4)
    edge = (j + 0.5) / 128.0 + rng.integers(-4, 5, N // 4) * 2.0 ** -44
    return {
        "[-1100, 1030]": rng.uniform(-1100.0, 1030.0, N),
        "subnormal results [-1075, -1022]": rng.uniform(-1075.0, -1022.0, N // 2),
        "[-1, 1]": rng.uniform(-1.0, 1.0, N),
        "reduction edges": edge,
    }


EXP2_RANGES = _exp2_ranges()


@needs_ld
@pytest.mark.parametrize("name", list(EXP2_RANGES))
def test_exp2_accuracy(name):
    x = EXP2_RANGES[name]
    got = F.exp2(x)
    ref = np.exp2(x.astype(LD))
    over = ref >= LD(DBL_MAX) * (1 + LD(2.0) ** -54)          # rounds to +inf
    assert np.all(got[over] == np.inf)
    assert np.all(np.isfinite(got[~over]))
    err = _ulp_err_ld(got[~over], ref[~over])
    assert err.max() <= BOUND, (name, err.max(), x[~over][err.argmax()])
    with np.errstate(over="ignore"):
        npv = np.exp2(x)
    fin = np.isfinite(npv)
    assert np.all(np.abs(got[fin] - npv[fin]) <= np.spacing(npv[fin]) + TINY), name


@pytest.mark.parametrize("name", list(EXP2_RANGES))
def test_exp2_against_mpmath(name):
    x = EXP2_RANGES[name]
    sub = x[np.random.default_rng(8).permutation(x.shape[0])[:N_MP]]
    sub = sub[sub < 1024.0]
    assert _mp_max_err(F.exp2, [sub], _mp_exp2) <= BOUND
    if HAVE_LD:
        _check_ld_reference([sub], np.exp2(sub.astype(LD)), _mp_exp2)


def test_exp2_special_values():
    x = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1024.0, 1e300, -1075.0, -1e300, -1074.0, 1e-300, -1e-300,
                  -1074.5, -1075.0 + 2.0 ** -40])
    y = F.exp2(x)
    assert y[0] == 1.0 and y[1] == 1.0 and y[2] == np.inf and y[3] == 0.0 and np.isnan(y[4])
    assert y[5] == np.inf and y[6] == np.inf and y[7] == 0.0 and y[8] == 0.0
    assert y[9] == TINY and y[10] == 1.0 and y[11] == 1.0
    assert y[12] == TINY and y[13] == TINY       # 2^-1074.5 and just above 2^-1075 round up to 2^-1074
    n = np.arange(-1074, 1024)
    assert np.array_equal(F.exp2(n.astype(np.float64)), np.ldexp(1.0, n))
    big = np.nextafter(1024.0, 0.0)
    assert np.isfinite(F.exp2(np.array([big]))[0])
    assert F.exp2(np.array([big]))[0] == np.exp2(big)


# ---------------------------------------------------------------------------------------------------------------
# powr
# ---------------------------------------------------------------------------------------------------------------

def _powr_ranges():
    rng = np.random.default_rng(303)
    x1 = rng.uniform(0.0, 2.0, N)
    x1[x1 == 0.0] = 1.0
    u = rng.uniform(0.0, 1000.0, N)
    xw = np.exp2(-u)
    yw = rng.uniform(-1.0, 50.0, N)
    keep = np.abs(yw * u) <= 1070.0
    xn = 1.0 + rng.choice([-1.0, 1.0], N // 2) * np.ldexp(rng.uniform(1.0, 2.0, N // 2),
                                                             -rng.integers(8, 50, N // 2))
    tn = rng.uniform(-1000.0, 1000.0, N // 2)
    xm = 1.0 + rng.choice([-1.0, 1.0], N // 2) * np.ldexp(rng.uniform(1.0, 2.0, N // 2),
                                                             -rng.integers(8, 50, N // 2))
    xs = _subnormals(rng, N // 4)
    ys = rng.uniform(-0.95, 0.95, N // 4)
    return {
        "x in (0, 2], y in [-1, 50]": (x1, rng.uniform(-1.0, 50.0, N)),
        "|y log2 x| up to 1070": (xw[keep], yw[keep]),
        "x near 1, |y| <= 1024": (xm, rng.uniform(-1024.0, 1024.0, N // 2)),
        "x near 1, |y log2 x| up to 1000": (xn, tn / np.log2(xn)),
        "subnormal x": (xs, ys),
    }


POWR_RANGES = _powr_ranges()


# x within 2^-8 of 1 with |y| > 2^15 and |y log2 x| in [100, 1000]: the relative error of log2 x near 1 (about
# 2^-61.5, mostly the polynomial) times |y log2 x| ln2 shows; everywhere else the 0.52 bound holds
POWR_BOUND = {"x near 1, |y log2 x| up to 1000": 3.5}


@needs_ld
@pytest.mark.parametrize("name", list(POWR_RANGES))
def test_powr_accuracy(name):
    x, y = POWR_RANGES[name]
    got = F.powr(x, y)
    ref = np.power(x.astype(LD), y.astype(LD))
    assert np.all(np.isfinite(got))
    err = _ulp_err_ld(got, ref)
    assert err.max() <= POWR_BOUND.get(name, BOUND), (name, err.max(), x[err.argmax()], y[err.argmax()])
    small = np.abs(y * np.log2(x)) <= 10.0
    if np.any(small):
        assert err[small].max() <= BOUND
    npv = np.power(x, y)
    ulps = math.ceil(POWR_BOUND.get(name, BOUND) + 0.75)      # numpy's own error is up to ~0.75 ulp
    assert np.all(np.abs(got - npv) <= ulps * np.spacing(npv) + TINY), name


@needs_ld
@pytest.mark.parametrize("name", list(POWR_RANGES))
def test_powr_fast_error_grows_with_exponent(name):
    x, y = POWR_RANGES[name]
    got = F.powr_fast(x, y)
    ref = np.power(x.astype(LD), y.astype(LD))
    err = _ulp_err_ld(got, ref)
    t = np.abs(y * np.log2(x))
    # the rounding of y log2 x (<= 2^-53 |y log2 x|) and of log2 x times y (same): 2^-52 |y log2 x| ln2 relative,
    # i.e. up to 1.39 |y log2 x| ulp
    assert np.all(err <= 1.0 + 1.4 * t), (name, ((err - 1.0) / t).max())


@pytest.mark.parametrize("name", list(POWR_RANGES))
def test_powr_against_mpmath(name):
    x, y = POWR_RANGES[name]
    p = np.random.default_rng(9).permutation(x.shape[0])[:N_MP]
    assert _mp_max_err(F.powr, [x[p], y[p]], _mp_powr) <= POWR_BOUND.get(name, BOUND)
    if HAVE_LD:
        _check_ld_reference([x[p], y[p]], np.power(x[p].astype(LD), y[p].astype(LD)), _mp_powr)


def test_powr_special_values():
    x = np.array([1.0, 1.0, 2.0, 0.3, 0.0, 0.0, 0.0, -0.0, np.inf, np.inf, np.inf, -1.0, np.nan, 2.0, 1.0, 2.0,
                  0.5, 1.0, 2.0, 2.0, 5e-324, 4.0])
    y = np.array([3.7, -1e300, 0.0, -0.0, 2.0, -1.0, 0.0, 2.0, 1.0, -1.0, 0.0, 2.0, 1.0, np.nan, np.inf, np.inf,
                  np.inf, np.nan, 1024.0, -1074.0, 1.0, 0.5])
    with np.errstate(all="ignore"):
        z = F.powr(x, y)
    expect = [1.0, 1.0, 1.0, 1.0, 0.0, np.inf, np.nan, 0.0, np.inf, 0.0, np.nan, np.nan, np.nan, np.nan, np.nan,
              np.inf, 0.0, np.nan, np.inf, TINY, 5e-324, 2.0]
    np.testing.assert_array_equal(z, np.array(expect))
    # integer powers of 2 are exact, x^1 = x (error < 1 ulp of an exact double)
    n = np.arange(-1074, 1024).astype(np.float64)
    assert np.array_equal(F.powr(np.full_like(n, 2.0), n), np.ldexp(1.0, n.astype(np.int64)))  # exact, not libm
    xs = np.random.default_rng(4).uniform(1e-3, 2.0, 10000)
    assert np.array_equal(F.powr(xs, np.ones_like(xs)), xs)
    assert np.array_equal(F.powr(xs, np.zeros_like(xs)), np.ones_like(xs))


def test_wrappers_validate_shapes():
    with pytest.raises(ValueError, match="same shape"):
        F.powr(np.ones(3), np.ones(4))
    with pytest.raises(ValueError, match="same shape"):
        F.powr_fast(np.ones((2, 2)), np.ones(4))
    assert F.powr([[4.0]], [[0.5]]).shape == (1, 1)
    assert F.exp2(np.float64(3.0)).shape == ()


def test_tables_are_reproducible(repo_root):
    import importlib.util
    spec = importlib.util.spec_from_file_location("gen_fastmath_tables",
                                                  repo_root / "scripts" / "gen_fastmath_tables.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert gen.generate() == (repo_root / "dem" / "_fastmath_tables.h").read_text(encoding="utf-8")
