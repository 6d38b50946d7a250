"""The timing loops of ``dem._fastmath_bench`` (used by ``scripts/bench_fastmath.py``): every kernel runs in both
loops, and the kernel arguments are checked."""
import numpy as np
import pytest

FB = pytest.importorskip("dem._fastmath_bench", reason="build it: DEM_EXTENSIONS=_fastmath_bench python setup.py "
                                                         "build_ext --inplace")


def test_bench_helpers_run():
    x = np.linspace(0.1, 2.0, 64)
    for k, nargs in FB.KERNELS.items():
        y = np.full_like(x, 1.5) if nargs == 2 else None
        assert FB.bench_throughput(k, x, y, repeat=2) > 0.0
        assert FB.bench_latency(k, x, y, steps=1000) > 0.0
    with pytest.raises(ValueError, match="unknown kernel"):
        FB.bench_throughput("nope", x)
    with pytest.raises(ValueError, match="argument"):
        FB.bench_throughput("dem_powr", x)


def test_apply_runs_the_timed_kernels():
    """``apply`` evaluates the very kernels the loops time: the dem ones give the bits of ``dem._fastmath``'s
    front ends (one inline source, ``dem/_fastmath.h``), the baseline is the identity."""
    F = pytest.importorskip("dem._fastmath")
    rng = np.random.default_rng(3)
    x = rng.uniform(0.01, 2.0, 500)
    y = rng.uniform(-1.0, 50.0, 500)
    np.testing.assert_array_equal(FB.apply("dem_log2", x), F.log2(x))
    np.testing.assert_array_equal(FB.apply("dem_exp2", y), F.exp2(y))
    np.testing.assert_array_equal(FB.apply("dem_powr", x, y), F.powr(x, y))
    np.testing.assert_array_equal(FB.apply("dem_powr_fast", x, y), F.powr_fast(x, y))
    np.testing.assert_array_equal(FB.apply("baseline", x), x)
    assert FB.apply("libm_log2", x[:0]).shape == (0,)
