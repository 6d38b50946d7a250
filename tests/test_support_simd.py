"""The 2-lane SSE2 PSE support kernel (dem/_pse_support2.h, the narrow phase's Minkowski support) and its 2-lane
log2 / exp2 give bit for bit the scalar kernels: support points and every SupInfo field, regular lanes, lanes that
take the scalar special paths (zero components, exp2 arguments beyond 512, exactly equal a and b) next to regular
ones, and rows that are not regular (subnormal or tiny components, zero xy part), which stay single."""
import numpy as np
import pytest

from dem import _contact_testing, _fastmath


def _bits(a):
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _assert_same_bits(a, b):
    np.testing.assert_array_equal(_bits(a), _bits(b))


def _shapes(rng, n):
    s = np.column_stack([np.exp(rng.uniform(-3, 3, (n, 6))), rng.uniform(0.01, 1.99, (n, 2))])
    s[::3, 6:] = [0.05, 1.95]
    s[1::3, 6:] = [1.95, 0.05]
    s[2::9, 6:] = [0.01, 0.01]
    s[5::9, 6:] = [1.99, 1.99]
    s[7::11, 6:] = [1.99, 0.01]
    s[8::11, 6:] = [0.01, 1.99]
    s[4::13, :6] *= np.exp(rng.uniform(-12, 12, (len(s[4::13]), 6)))     # huge aspect ratios
    s[6::15, 6:] = 1.0
    return s


def _dirs(rng, n):
    d = rng.normal(size=(n, 3))
    d[::5, 0] = 0.0
    d[1::6, 1] = -0.0
    d[2::7, 2] = 0.0
    d[::23, 2] = -0.0
    d[3::29, 0] = 1e-310
    d[4::31, 1] = -1e-310
    d[5::37, 2] = 1e-200
    d[6::41, 0] = 1e-149
    d[7::43, :2] = 0.0                                                       # z pole
    d[8::47, 1] = d[8::47, 0]                                                # |nx| = |ny|
    d[9::53, 1] = -d[9::53, 0]
    d[10::59, 1:] = 0.0                                                      # x pole
    d[11::61] *= 1e-12
    d[12::67] *= 1e12
    return d


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_two_lane_support_is_bit_identical_to_the_scalar_kernels(seed):
    rng = np.random.default_rng(seed)
    n = 40000
    s = _shapes(rng, n)
    d = _dirs(rng, n)
    # pair each row with a shuffled partner, so special lanes meet regular ones in both lane positions
    perm = rng.permutation(n)
    s2 = np.empty((2 * n, 8))
    d2 = np.empty((2 * n, 3))
    s2[0::2], s2[1::2] = s, s[perm]
    d2[0::2], d2[1::2] = d, d[perm]
    single = _contact_testing.pse_support_info(s2, d2, 0)
    scalar2 = _contact_testing.pse_support_info(s2, d2, 1)
    simd2 = _contact_testing.pse_support_info(s2, d2, 2)
    for a, b, c in zip(single, scalar2, simd2):
        _assert_same_bits(a, c) if a.dtype == np.float64 else np.testing.assert_array_equal(a, c)
        _assert_same_bits(b, c) if b.dtype == np.float64 else np.testing.assert_array_equal(b, c)
    # the special paths were exercised: zero weights mark rows that were not regular, and pairs with a zero
    # component (log2(0) = -inf in one lane) are among the paired ones
    assert np.isfinite(simd2[0]).all()
    assert (simd2[1][:, 0] == 0.0).any() and (simd2[1][:, 0] != 0.0).mean() > 0.5
    paired_zero = (d2[0::2] == 0.0).any(axis=1) & (simd2[1][0::2, 0] != 0.0)
    assert paired_zero.any()


def test_two_lane_log2_exp2_are_bit_identical_to_the_scalar_functions():
    rng = np.random.default_rng(3)
    x = np.concatenate([
        np.exp2(rng.uniform(-1022, 1023, 20000)),
        1.0 + rng.uniform(-2 ** -8, 2 ** -8, 4000),        # bins next to 1.0 (invc = 1 bin and its neighbours)
        [1.0, 2.0, 0.5, 0.0, -0.0, 1e-310, 5e-324, 2.2250738585072014e-308, np.inf, -np.inf, np.nan, -1.0,
         1.7976931348623157e308, 3.0],
        rng.uniform(-600, 600, 20000),
        rng.uniform(-1, 1, 4000) * 2.0 ** rng.uniform(-60, -50, 4000),   # around the tiny threshold 2^-54
        [2 ** -54, -2 ** -54, np.nextafter(2 ** -54, 0), 512.0, -512.0, np.nextafter(512.0, 0), -1076.5, 1023.9],
    ])
    x = np.concatenate([x, rng.permutation(x)])    # special lanes next to regular ones
    if len(x) % 2:
        x = x[:-1]
    lg, ex = _contact_testing.log2_exp2_x2(np.ascontiguousarray(x))
    with np.errstate(all="ignore"):
        _assert_same_bits(lg, _fastmath.log2(x))
        _assert_same_bits(ex, _fastmath.exp2(x))


def test_two_lane_minkowski_support_is_bit_identical_to_body_support():
    """_mink's pair path (local directions, supports, world points, d and f in the two lanes) against two
    _body_support calls: every output and SupInfo field the same bits; pairs with a non-regular local direction
    (axis-aligned bodies and directions, subnormal components) are refused and go the scalar way."""
    rng = np.random.default_rng(5)
    m = 30000
    s = _shapes(rng, 2 * m)
    s[:, 6:] = np.where(s[:, 6:] == 1.0, 0.7, s[:, 6:])        # PSE only (eps = 1, 1 is an ellipsoid)
    pos = rng.uniform(-5, 5, (2 * m, 3))
    q = rng.normal(size=(2 * m, 4))
    q[::4] = [1.0, 0.0, 0.0, 0.0]                                # unrotated bodies: zero local components
    q[1::9] = [0.5, 0.5, 0.5, 0.5]
    d = rng.normal(size=(m, 3))
    d[::3, 0] = 0.0
    d[1::7, :2] = 0.0
    d[2::11, 1] = 1e-310
    d[3::13, 2] = -1e-200
    d[np.abs(d).max(axis=1) < 1e-100] = [0.0, 0.0, -1.0]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pair = _contact_testing.mink_pair_support(s, pos, q, d, True)
    single = _contact_testing.mink_pair_support(s, pos, q, d, False)
    applied = pair[0].astype(bool)
    assert 0.5 < applied.mean() < 1.0 and not single[0].any()
    for a, b in zip(pair[1:], single[1:]):
        if a.dtype == np.float64:
            _assert_same_bits(a, b)
        else:
            np.testing.assert_array_equal(a, b)
