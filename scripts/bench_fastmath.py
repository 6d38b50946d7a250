"""Speed and accuracy of the inline math kernels of ``dem/_fastmath.h`` against the C library (glibc libm).

Timing, in C loops without the GIL (``dem._fastmath_bench.bench_throughput`` / ``bench_latency``), for log2, exp2
and x^y as libm ``pow``, libm ``exp2(y * log2(x))``, ``dem_powr`` (accurate) and ``dem_powr_fast``
(``dem_exp2(y * dem_log2(x))``):

* throughput: ns per call of ``out[i] = f(x[i] [, y[i]])`` over 2048 independent arguments (L1-resident);
* latency: ns per step of the dependent chain ``v <- a[j] + eps * f(v [, b[j]])``; the glue (one multiply, one
  add, the loop) is timed by the identity kernel ``baseline`` and subtracted in the "net" columns.

Each number is the median of ``--repeats`` (default 7) repeats, interleaved: every repeat times every kernel once.
The inline kernels are compiled with the flags of setup.py (``-O3 -fno-math-errno``, no ``-mfma``); libm is called
through the PLT (glibc picks its FMA variants at run time where the CPU has FMA).

Accuracy: the maximum error in ulp of the exact value over seeded random samples (``--n-acc`` points per range),
against the x87 long double versions (``np.log2`` etc. on ``np.longdouble``), which are checked against mpmath
(200 bits) on a subsample; libm's functions are measured the same way, through the same C loops.

Writes ``benchmarks/fastmath.json`` and ``benchmarks/fastmath.md``.

Usage: ``python scripts/bench_fastmath.py [--repeats 7] [--n-acc 1000000] [--out benchmarks]``
(needs the compiled module: ``DEM_EXTENSIONS=_fastmath_bench python setup.py build_ext --inplace``).
"""
import argparse
import json
import os
import platform
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from morpho._atomic import atomic_write_text  # noqa: E402

try:
    from dem import _fastmath_bench as F  # noqa: E402
except ImportError as exc:          # pragma: no cover - build hint
    raise SystemExit(f"dem._fastmath_bench is not built ({exc}); run: "
                     "DEM_EXTENSIONS=_fastmath_bench python setup.py build_ext --inplace") from exc

LD = np.longdouble
TINY = 2.0 ** -1074
N_TIME = 2048

# timing sets: name -> (kernels, argument generator, latency coupling eps)
TIMING_SETS = {
    "log2, x in [0.01, 2]": (("dem_log2", "libm_log2"), lambda r: (r.uniform(0.01, 2.0, N_TIME), None), 2.0 ** -40),
    "log2, x in [1, 1 + 2^-5]": (("dem_log2", "libm_log2"),
                                 lambda r: (r.uniform(1.0, 1.0 + 2.0 ** -5, N_TIME), None), 2.0 ** -50),
    "exp2, x in [-20, 20]": (("dem_exp2", "libm_exp2"), lambda r: (r.uniform(-20.0, 20.0, N_TIME), None),
                             2.0 ** -40),
    "x^y, x in [0.01, 2], y in [-1, 50]": (("dem_powr", "dem_powr_fast", "libm_pow", "libm_exp2_log2"),
                                           lambda r: (r.uniform(0.01, 2.0, N_TIME), r.uniform(-1.0, 50.0, N_TIME)),
                                           2.0 ** -60),
}

LABELS = {
    "dem_log2": "dem_log2", "libm_log2": "libm log2", "dem_exp2": "dem_exp2", "libm_exp2": "libm exp2",
    "dem_powr": "dem_powr", "dem_powr_fast": "dem_powr_fast = dem_exp2(y dem_log2 x)", "libm_pow": "libm pow",
    "libm_exp2_log2": "libm exp2(y log2 x)",
}


def _time_once(kernel, x, y, eps, tp_repeat, lat_steps):
    tp = F.bench_throughput(kernel, x, y, repeat=tp_repeat)
    lat = F.bench_latency(kernel, x, y, steps=lat_steps, eps=eps)
    return tp, lat


def run_timing(repeats, seed=2025):
    """Median throughput and latency (ns) per timing set and kernel, ``repeats`` interleaved repeats."""
    rng = np.random.default_rng(seed)
    args = {name: gen(rng) for name, (_, gen, _) in TIMING_SETS.items()}
    samples = {name: {k: ([], []) for k in kernels} for name, (kernels, _, _) in TIMING_SETS.items()}
    base = ([], [])
    xb = rng.uniform(0.5, 1.0, N_TIME)
    for _ in range(repeats):
        tp, lat = _time_once("baseline", xb, None, 0.5, 20000, 4_000_000)
        base[0].append(tp)
        base[1].append(lat)
        for name, (kernels, _, eps) in TIMING_SETS.items():
            x, y = args[name]
            for k in kernels:
                tp, lat = _time_once(k, x, y, eps, 2000, 1_500_000)
                samples[name][k][0].append(tp)
                samples[name][k][1].append(lat)
    glue = float(np.median(base[1]))
    out = {"baseline": {"throughput_ns": float(np.median(base[0])), "latency_ns": glue}, "sets": {}}
    for name, ks in samples.items():
        out["sets"][name] = {
            k: {"throughput_ns": float(np.median(tp)), "latency_ns": float(np.median(lat)),
                "latency_net_ns": float(np.median(lat)) - glue,
                "throughput_spread_ns": [float(min(tp)), float(max(tp))],
                "latency_spread_ns": [float(min(lat)), float(max(lat))]}
            for k, (tp, lat) in ks.items()}
    return out


# ----------------------------------------------------------------------------------------------------------------
# accuracy
# ----------------------------------------------------------------------------------------------------------------

def _ulp_err(got, ref):
    """|got - ref| in ulp of the long double reference (2^(floor(log2|ref|) - 52), at least 2^-1074)."""
    ref = np.asarray(ref, dtype=LD)
    _, e = np.frexp(ref)
    ulp = np.maximum(np.ldexp(np.ones_like(ref), e.astype(np.int64) - 53), LD(TINY))
    return np.asarray(np.abs(np.asarray(got, dtype=LD) - ref) / ulp, dtype=np.float64)


def _mp_check(args, ref_ld, mp_fun, n=300):
    """Largest difference (ulp of a double) between the long double reference and mpmath on ``n`` points."""
    import mpmath
    worst = 0.0
    with mpmath.workprec(200):
        for i in range(min(n, ref_ld.shape[0])):
            ref = mp_fun(*[mpmath.mpf(float(a[i])) for a in args])
            if ref == 0 or not mpmath.isfinite(ref) or abs(ref) > np.finfo(np.float64).max:
                continue
            _, e = mpmath.frexp(ref)
            ulp = max(mpmath.ldexp(1, int(e) - 53), mpmath.mpf(TINY))
            v = mpmath.mpf(np.format_float_scientific(ref_ld[i], unique=True))
            worst = max(worst, float(abs(v - ref) / ulp))
    return worst


def _subnormals(rng, n):
    return rng.integers(1, 2 ** 52, n, dtype=np.uint64).view(np.float64)


def accuracy_ranges(n, seed=7):
    """Seeded sample ranges: {function: {range name: (x,) or (x, y)}}."""
    rng = np.random.default_rng(seed)
    lu = lambda lo, hi, m: np.exp(rng.uniform(np.log(lo), np.log(hi), m))  # noqa: E731
    r01 = np.concatenate([rng.uniform(0.0, 1.0, n // 2), lu(1e-300, 1.0, n - n // 2)])
    r01[r01 == 0.0] = 0.5
    near1 = 1.0 + rng.choice([-1.0, 1.0], n) * np.ldexp(rng.uniform(1.0, 2.0, n), -rng.integers(6, 61, n))
    x1 = rng.uniform(0.0, 2.0, n)
    x1[x1 == 0.0] = 1.0
    u = rng.uniform(0.0, 1000.0, n)
    yw = rng.uniform(-1.0, 50.0, n)
    keep = np.abs(yw * u) <= 1000.0
    return {
        "log2": {
            "ratios (0, 1]": (r01,),
            "[1, 2]": (rng.uniform(1.0, 2.0, n),),
            "near 1 (1 +- 2^-60 .. 2^-5)": (near1,),
            "1e-300 .. 1e300": (lu(1e-300, 1e300, n),),
            "subnormals": (_subnormals(rng, n // 4),),
        },
        "exp2": {
            "[-1, 1]": (rng.uniform(-1.0, 1.0, n),),
            "[-60, 60]": (rng.uniform(-60.0, 60.0, n),),
            "[-1075, -1022] (subnormal results)": (rng.uniform(-1075.0, -1022.0, n // 2),),
            "[-1022, 1023.99]": (rng.uniform(-1022.0, 1023.99, n),),
        },
        "pow": {
            "x in (0, 2], y in [-1, 50]": (x1, rng.uniform(-1.0, 50.0, n)),
            "x = 2^-u, u in [0, 1000], y in [-1, 50], |y log2 x| <= 1000": (np.exp2(-u)[keep], yw[keep]),
        },
    }


ACC_KERNELS = {
    "log2": (("dem_log2", "libm_log2"), lambda x: np.log2(x.astype(LD)), "log2"),
    "exp2": (("dem_exp2", "libm_exp2"), lambda x: np.exp2(x.astype(LD)), "exp2"),
    "pow": (("dem_powr", "dem_powr_fast", "libm_pow", "libm_exp2_log2"),
            lambda x, y: np.power(x.astype(LD), y.astype(LD)), "pow"),
}


def run_accuracy(n):
    import mpmath
    mp_funs = {"log2": lambda x: mpmath.log(x, 2), "exp2": lambda x: mpmath.power(2, x),
               "pow": lambda x, y: mpmath.power(x, y)}
    out = {}
    for fam, ranges in accuracy_ranges(n).items():
        kernels, ref_fun, _ = ACC_KERNELS[fam]
        out[fam] = {}
        for rname, args in ranges.items():
            ref = ref_fun(*args)
            row = {"points": int(args[0].shape[0]),
                   "long_double_vs_mpmath_ulp": _mp_check(args, ref, mp_funs[fam])}
            for k in kernels:
                with np.errstate(all="ignore"):
                    got = F.apply(k, *args)
                row[k] = float(_ulp_err(got, ref).max())
            out[fam][rname] = row
    return out


# ----------------------------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------------------------

def _cpu_model():
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine_info():
    import sysconfig
    return {"python": platform.python_version(), "numpy": np.__version__, "machine": platform.machine(),
            "processor": _cpu_model(), "cpus": os.cpu_count(), "libc": " ".join(platform.libc_ver()),
            "cc": sysconfig.get_config_var("CC"), "kernel_flags": "-O3 -fno-math-errno (setup.py; no -mfma)"}


def render(res):
    t = res["timing"]
    L = ["# Inline log2 / exp2 / powr (dem/_fastmath.h) against libm", "",
         f"Python {res['machine']['python']}, {res['machine']['machine']} ({res['machine']['processor']}), "
         f"{res['machine']['libc']}, kernels built with {res['machine']['kernel_flags']}. "
         "Written by `scripts/bench_fastmath.py`.", "",
         f"## Time per call (ns), median of {res['repeats']} interleaved repeats", "",
         "Throughput: `out[i] = f(x[i])` over 2048 independent arguments. Latency: dependent chain "
         "`v <- a[j] + eps f(v)`; net = minus the glue (one multiply, one add, the loop: "
         f"{t['baseline']['latency_ns']:.2f} ns per step).", "",
         "| arguments | function | throughput | latency | latency net |", "|---|---|---|---|---|"]
    for name, ks in t["sets"].items():
        for k, v in ks.items():
            L.append(f"| {name} | {LABELS[k]} | {v['throughput_ns']:.2f} | {v['latency_ns']:.2f} | "
                     f"{v['latency_net_ns']:.2f} |")
    L += ["", "Notes: libm is glibc's run-time selected variant (the FMA one on a CPU with FMA); the inline kernels "
          "are compiled without FMA. glibc's log2 has a separate polynomial path for x within about 0.04 of 1 "
          "behind a branch (fast when the branch predicts well, as in the uniform sets here); dem_log2 has no "
          "such branch. In a real kernel the inline versions also save the call and the spilling of live SSE "
          "registers around it (all of them are caller-saved in the SysV ABI), which these loops do not show.",
          "", "## Maximum error (ulp of the exact value)", "",
          "Reference: x87 long double (`np.log2` etc. on `np.longdouble`), itself within the given distance of "
          "mpmath (200 bits) on a 300-point subsample.", ""]
    for fam, ranges in res["accuracy"].items():
        kernels = ACC_KERNELS[fam][0]
        L += [f"### {fam}", "", "| range | points | " + " | ".join(LABELS[k] for k in kernels)
              + " | long double vs mpmath |", "|---|---|" + "---|" * (len(kernels) + 1)]
        for rname, row in ranges.items():
            cell = rname.replace("|", "\\|")
            L.append(f"| {cell} | {row['points']} | " + " | ".join(f"{row[k]:.4f}" for k in kernels)
                     + f" | {row['long_double_vs_mpmath_ulp']:.1e} |")
        L.append("")
    return "\n".join(L)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--n-acc", type=int, default=1_000_000, help="points per accuracy range")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks")
    args = ap.parse_args(argv)
    if np.finfo(LD).nmant < 63:
        raise SystemExit("needs an extended-precision long double for the accuracy reference")
    res = {"machine": machine_info(), "repeats": args.repeats, "n_timing": N_TIME,
           "timing": run_timing(args.repeats), "accuracy": run_accuracy(args.n_acc)}
    text = render(res)
    atomic_write_text(args.out / "fastmath.json", json.dumps(res, indent=1, default=float) + "\n")
    atomic_write_text(args.out / "fastmath.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
