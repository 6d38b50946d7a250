"""Generate ``dem/_fastmath_tables.h``: the lookup tables and polynomial coefficients of ``dem/_fastmath.h``.

Everything is computed with mpmath at 200 bits and rounded to double once (round to nearest), so the output is
exactly reproducible: running this script twice, or on another machine, writes a byte-identical file.

log2 (``x = 2^k z``, ``z`` in ``[OFF, 2 OFF)``, ``OFF = 0x1.5f8p-1 ~ 0.6865``)
    The mantissa range is cut into ``2^LOG2_BITS = 256`` bins of equal width in the bit pattern; the bin containing
    1.0 is centred on it in bit space (it spans ``[1 - 2^-10, 1 + 2^-9)``) and has ``invc = 1``, ``log2(c) = 0``
    exactly, so results near ``x = 1`` keep full relative accuracy with no separate code path. Every other bin
    stores ``invc ~ 1/c`` (``c`` the bin midpoint) rounded to 26 significant bits, which makes ``z_hi * invc`` and
    ``z_lo * invc`` exact for the 26/27-bit split ``z = z_hi + z_lo`` used by the kernel, and ``-log2(invc)`` as
    ``logc_hi + logc_lo`` with ``logc_hi`` a multiple of ``2^-42`` (so ``k + logc_hi`` is exact for every binary
    exponent ``|k| <= 1100``). ``log2(1 + r) = r/ln2 + r^2 P(r)`` with ``P`` of degree 4 approximating
    ``(log2(1 + r) - r/ln2)/r^2`` with the least maximum of ``|r| |error|`` on ``[-R, R]`` (Remez), ``R`` the largest
    ``|r|`` over all bins.

exp2 (``x = m + j/N + r``, ``N = 128``, ``|r| <= 1/(2N)``)
    ``2^(j/N) = s_j (1 + tail_j)`` with ``s_j`` the double nearest ``2^(j/N)``; the table stores
    ``sbits_j = bits(s_j) - (j << 45)`` (so the kernel adds ``k << 45`` to get ``2^m s_j``) and ``tail_j``.
    ``2^r - 1 = r Q(r)``, ``Q`` of degree 4 approximating ``(2^r - 1)/r`` with the least maximum of
    ``|r| |error|`` on ``[-R, R]`` (Remez), ``R = 1/(2N) + 2^-40`` (the margin covers the reduction of the
    double-double argument of ``dem_powr``, whose ``|r|`` exceeds ``1/(2N)`` by at most ``2^-42``).

The header comments record the approximation errors of both polynomials, measured on a dense grid here.

Usage: ``python scripts/gen_fastmath_tables.py [--out dem/_fastmath_tables.h] [--check]``
(``--check`` compares with the existing file instead of writing it, exit code 1 on a difference).
"""
import argparse
import struct
import sys
from pathlib import Path

import mpmath
from mpmath import mp, mpf

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "dem" / "_fastmath_tables.h"

LOG2_BITS = 8              # 256 bins
LOG2_N = 1 << LOG2_BITS
# bit pattern of the lower end of the mantissa range: 0x3fe6000000000000 (0.6875, the ARM optimized-routines choice)
# moved down by half a bin so that 1.0 sits in the middle of its bin (in bit space)
LOG2_OFF = 0x3FE6000000000000 - (1 << (52 - LOG2_BITS - 1))
LOG2_POLY_DEG = 4          # degree of P, so log2(1 + r) is approximated to degree 6
LOG2_LOGC_GRID = -42       # logc_hi is a multiple of 2^-42
INVC_BITS = 26             # significant bits of invc

EXP2_BITS = 7
EXP2_N = 1 << EXP2_BITS
EXP2_POLY_DEG = 4          # degree of Q, so 2^r - 1 is approximated to degree 5
# |r| of the exp2 kernel: 1/(2N) from the rounding of x N, plus a margin for dem_powr (its k is chosen from the
# rounded product y RN(log2 x), within 2^-52 |y log2 x| < 2^-41.9 of the exact one for |y log2 x| < 1100)
EXP2_R = mpf(1) / (2 * EXP2_N) + mpf(2) ** -40


def _rn(x, bits=53):
    """``x`` rounded to nearest with ``bits`` significant bits, as a Python float (exact conversion)."""
    v = mpmath.libmp.mpf_pos(mpf(x)._mpf_, bits, mpmath.libmp.round_nearest)
    f = mpmath.libmp.to_float(v, strict=True)
    if mpf(f) != mpf(v):
        raise ArithmeticError("float conversion is not exact")
    return f


def _bits_to_float(u):
    return struct.unpack("<d", struct.pack("<Q", u))[0]


def _float_to_bits(f):
    return struct.unpack("<Q", struct.pack("<d", f))[0]


def _hex(f):
    """C99 hexadecimal floating literal of a double (exact)."""
    return f.hex()


def _remez(f, R, deg, grid_points=2001, iterations=20):
    """Coefficients (lowest degree first, mpf) of the polynomial ``P`` of degree ``deg`` minimising
    ``max |t (P(t) - f(t))|`` over ``[-R, R]`` (weighted minimax: the kernels need ``r^2 P`` to small error relative
    to ``r``), by the Remez exchange algorithm on a uniform grid, started from the Chebyshev nodes."""
    n = deg + 1                                   # unknown coefficients; n + 1 reference points with the level h
    grid = [-R + 2 * R * i / (grid_points - 1) for i in range(grid_points)]
    fg = [f(t) for t in grid]
    ref = sorted(R * mpmath.cos(mp.pi * (2 * i + 1) / (2 * (n + 1))) for i in range(n + 1))
    for _ in range(iterations):
        A = mpmath.matrix(n + 1, n + 1)
        b = mpmath.matrix(n + 1, 1)
        for i, t in enumerate(ref):
            for j in range(n):
                A[i, j] = t ** j
            A[i, n] = (-1) ** i / abs(t)
            b[i] = f(t)
        sol = mpmath.lu_solve(A, b)
        c = [sol[j] for j in range(n)]
        err = [abs(t) * (_poly(c, t) - ft) for t, ft in zip(grid, fg)]
        # the largest |error| of every run of equal sign, then the n + 1 consecutive ones with the largest ends
        peaks = []
        for i, e in enumerate(err):
            if e == 0:
                continue
            if peaks and (e > 0) == (err[peaks[-1]] > 0):
                if abs(e) > abs(err[peaks[-1]]):
                    peaks[-1] = i
            else:
                peaks.append(i)
        if len(peaks) < n + 1:
            raise ArithmeticError("Remez: the error does not alternate enough")
        while len(peaks) > n + 1:
            peaks.pop(0 if abs(err[peaks[0]]) < abs(err[peaks[-1]]) else -1)
        new_ref = [grid[i] for i in peaks]
        if new_ref == ref:
            break                                 # converged on the grid
        ref = new_ref
    return c


def _poly(c, t):
    acc = mpf(0)
    for a in reversed(c):
        acc = acc * t + a
    return acc


def _log2_series_p(r, terms=24):
    """(log2(1 + r) - r/ln2)/r^2 by its Taylor series (no cancellation), |r| small."""
    s = mpf(0)
    for n in range(2, terms + 2):
        s += (-1) ** (n + 1) * r ** (n - 2) / n
    return s / mp.ln2


def _exp2_series_q(r, terms=20):
    """(2^r - 1)/r by its Taylor series."""
    u = r * mp.ln2
    s = mpf(0)
    term = mp.ln2        # ln2 u^(n-1)/n!, n = 1
    for n in range(1, terms + 1):
        s += term
        term = term * u / (n + 1)
    return s


def log2_table():
    """Rows (invc, logc_hi, logc_lo) of the log2 table, the index of the bin of 1.0 and the largest |r|."""
    rows = []
    rmax = mpf(0)
    one_bin = (0x3FF0000000000000 - LOG2_OFF) >> (52 - LOG2_BITS)
    width = 1 << (52 - LOG2_BITS)
    for i in range(LOG2_N):
        lo = _bits_to_float(LOG2_OFF + i * width)
        hi = _bits_to_float(LOG2_OFF + (i + 1) * width)   # supremum of the bin
        if i == one_bin:
            invc = 1.0
        else:
            invc = _rn(2 / (mpf(lo) + mpf(hi)), INVC_BITS)
        logc = -mpmath.log(mpf(invc), 2)
        grid = mpf(2) ** LOG2_LOGC_GRID
        logc_hi = _rn(mpmath.nint(logc / grid) * grid)
        logc_lo = _rn(logc - mpf(logc_hi))
        rows.append((invc, logc_hi, logc_lo))
        rmax = max(rmax, abs(mpf(lo) * mpf(invc) - 1), abs(mpf(hi) * mpf(invc) - 1))
    return rows, one_bin, rmax


def exp2_table():
    """Rows (tail, sbits) of the exp2 table."""
    rows = []
    for j in range(EXP2_N):
        s = mpf(2) ** (mpf(j) / EXP2_N)
        scale = _rn(s)
        tail = _rn((s - mpf(scale)) / mpf(scale))
        sbits = (_float_to_bits(scale) - (j << (52 - EXP2_BITS))) % (1 << 64)
        rows.append((tail, sbits))
    return rows


def _max_err(f, c, R, weight, npts=2001):
    """max |weight(t) (f(t) - poly(t))| on a uniform grid of [-R, R], with the coefficients rounded to double."""
    cd = [mpf(_rn(a)) for a in c]
    m = mpf(0)
    for i in range(npts):
        t = -R + 2 * R * i / (npts - 1)
        m = max(m, abs(weight(t) * (f(t) - _poly(cd, t))))
    return m


def generate():
    """The text of ``dem/_fastmath_tables.h``."""
    mp.prec = 200
    logrows, one_bin, rmax = log2_table()
    # invariants the kernel relies on: |r| below 2^-(BITS+1) (exact zh invc - 1, Fast2Sum of k + logc and r/ln2),
    # invc = 1 and logc = 0 in the bin of 1.0
    assert rmax < mpf(2) ** -(LOG2_BITS + 1) * (1 + mpf(2) ** -10)
    assert logrows[one_bin] == (1.0, 0.0, 0.0)
    R = rmax * (1 + mpf(2) ** -20)
    pc = _remez(_log2_series_p, R, LOG2_POLY_DEG)
    # error of r^2 P relative to r/ln2 (the size of log2(1 + r) in the bin of 1.0)
    log_err = _max_err(_log2_series_p, pc, R, lambda t: t * mp.ln2)
    exprows = exp2_table()
    qc = _remez(_exp2_series_q, EXP2_R, EXP2_POLY_DEG)
    exp_err = _max_err(_exp2_series_q, qc, EXP2_R, lambda t: t)
    inv_ln2 = 1 / mp.ln2
    inv_ln2_hi = _rn(inv_ln2, 32)
    inv_ln2_lo = _rn(inv_ln2 - mpf(inv_ln2_hi))

    L = []
    w = L.append
    w("/* dem/_fastmath_tables.h -- GENERATED by scripts/gen_fastmath_tables.py (mpmath %s); do not edit. */"
      % mpmath.__version__)
    w("/* Tables and polynomial coefficients of dem/_fastmath.h; see the generator for their construction. */")
    w("#ifndef DEM_FASTMATH_TABLES_H")
    w("#define DEM_FASTMATH_TABLES_H")
    w("")
    w("#include <stdint.h>")
    w("")
    w("/* ---- log2 ---- */")
    w("#define DEM_LOG2_TABLE_BITS %d" % LOG2_BITS)
    w("#define DEM_LOG2_OFF UINT64_C(0x%016x)  /* %s: lower end of the mantissa range */"
      % (LOG2_OFF, _hex(_bits_to_float(LOG2_OFF))))
    w("#define DEM_LOG2_ONE_BIN %d  /* bin of 1.0: invc = 1, logc = 0 */" % one_bin)
    w("#define DEM_LOG2_POLY_DEG %d" % LOG2_POLY_DEG)
    w("/* 1/ln2 = DEM_INVLN2_HI + DEM_INVLN2_LO, DEM_INVLN2_HI with 32 significant bits */")
    w("#define DEM_INVLN2_HI %s" % _hex(inv_ln2_hi))
    w("#define DEM_INVLN2_LO %s" % _hex(inv_ln2_lo))
    w("/* log2(1 + r) ~ r/ln2 + r^2 (A0 + A1 r + ... + A%d r^%d) for |r| <= %s;"
      % (LOG2_POLY_DEG, LOG2_POLY_DEG, _hex(_rn(R))))
    w("   max |r^2 (P(r) - exact)| / |r/ln2| = %s (coefficients rounded to double) */" % mpmath.nstr(log_err, 3))
    for j, a in enumerate(pc):
        w("#define DEM_LOG2_A%d %s" % (j, _hex(_rn(a))))
    w("/* 32-byte entries (the kernel indexes them by a shifted and masked byte offset) */")
    w("typedef struct { double invc, logc_hi, logc_lo, pad; } dem_log2_entry;")
    w("/* {invc, log2(1/invc) high part (multiple of 2^%d), low part, 0} */" % LOG2_LOGC_GRID)
    w("static const dem_log2_entry dem_log2_table[%d] = {" % LOG2_N)
    for i, (invc, hi, lo) in enumerate(logrows):
        w("    {%s, %s, %s, 0.0},  /* %d */" % (_hex(invc), _hex(hi), _hex(lo), i))
    w("};")
    w("")
    w("/* ---- exp2 ---- */")
    w("#define DEM_EXP2_TABLE_BITS %d" % EXP2_BITS)
    w("#define DEM_EXP2_POLY_DEG %d  /* of 2^r - 1 */" % (EXP2_POLY_DEG + 1))
    w("#define DEM_EXP2_SHIFT %s  /* 1.5 2^52 / N: x + SHIFT rounds x to a multiple of 1/N */"
      % _hex(1.5 * 2.0 ** (52 - EXP2_BITS)))
    w("/* 2^r - 1 ~ C1 r + C2 r^2 + ... + C%d r^%d for |r| <= %s;"
      % (EXP2_POLY_DEG + 1, EXP2_POLY_DEG + 1, _hex(_rn(EXP2_R))))
    w("   max |r (Q(r) - exact)| = %s (coefficients rounded to double) */" % mpmath.nstr(exp_err, 3))
    for j, a in enumerate(qc):
        w("#define DEM_EXP2_C%d %s" % (j + 1, _hex(_rn(a))))
    w("typedef struct { double tail; uint64_t sbits; } dem_exp2_entry;")
    w("/* 2^(j/N) = s_j (1 + tail_j), s_j = double nearest 2^(j/N); sbits_j = bits(s_j) - (j << %d) */"
      % (52 - EXP2_BITS))
    w("static const dem_exp2_entry dem_exp2_table[%d] = {" % EXP2_N)
    for j, (tail, sbits) in enumerate(exprows):
        w("    {%s, UINT64_C(0x%016x)},  /* %d */" % (_hex(tail), sbits, j))
    w("};")
    w("")
    w("#endif /* DEM_FASTMATH_TABLES_H */")
    return "\n".join(L) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--check", action="store_true", help="compare with the existing file, do not write")
    args = ap.parse_args(argv)
    text = generate()
    if args.check:
        same = args.out.is_file() and args.out.read_text(encoding="utf-8") == text
        print(("up to date: " if same else "DIFFERS: ") + str(args.out))
        return 0 if same else 1
    sys.path.insert(0, str(ROOT))
    from morpho._atomic import atomic_write_text
    atomic_write_text(args.out, text)
    print("wrote " + str(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
