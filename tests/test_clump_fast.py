"""Tests of the fast sphere-clump method (``sphere_clump(method="optimized")``, the default): its compiled kernels
against their NumPy references, the separable grid indicator, the compiled L-BFGS, and the clumps themselves (inscribed,
deterministic, quality against the grid method ``"optimized-grid"``, NumPy fallback)."""
import numpy as np
import pytest

from morpho.clump import fast, gridtools, kernels, reference
from morpho import PolySuperellipsoid
from morpho.clump import clump_quality, sphere_clump

needs_cy = pytest.mark.skipif(kernels.compiled is None, reason="morpho._clump_cy is not built")


@pytest.fixture(scope="module")
def grains():
    from morpho.library import GrainLibrary

    return GrainLibrary.from_distribution(3, seed=2024, preset="packing").shapes


def _toy(seed, k=4):
    rng = np.random.default_rng(seed)
    t = (rng.random((9, 8, 7)) < 0.5).astype(np.uint8)
    origin, sp = np.array([-0.4, -0.35, -0.3]), 0.1
    c = rng.uniform(-0.3, 0.3, (k, 3))
    r = rng.uniform(0.02, 0.35, k)
    return t, origin, sp, c, r


@needs_cy
@pytest.mark.parametrize("zdeep", [np.inf, 3.0, 0.5])
@pytest.mark.parametrize("seed", range(6))
def test_fast_grid_matches_numpy_reference(zdeep, seed):
    t, origin, sp, c, r = _toy(seed, k=1 + seed)
    F = kernels.compiled.FastGrid(t, origin, sp)
    gc, gr = np.empty_like(c), np.empty_like(r)
    v = F(c, r, 0.05, 4.0, gc, gr, zdeep)
    v0, gc0, gr0 = reference.grid_objective(t, origin, sp, c, r, 0.05, 4.0, zdeep)
    assert v == pytest.approx(v0, rel=1e-12)
    np.testing.assert_allclose(gc, gc0, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(gr, gr0, rtol=1e-9, atol=1e-13)
    # scratch arrays reset: the same result again; the same as the grid method's kernel
    assert F(c, r, 0.05, 4.0, gc, gr, zdeep) == v
    G = kernels.compiled.GridObjective(t, origin, sp)
    assert G(c, r, 0.05, 4.0, np.empty_like(c), np.empty_like(r), zdeep) == pytest.approx(v, rel=1e-12)
    assert F.nin == t.sum()
    cnt, owner = F.coverage(c, r)
    cnt0, owner0 = G.coverage(c, r)
    np.testing.assert_array_equal(cnt, cnt0)
    np.testing.assert_array_equal(owner, owner0)


@needs_cy
def test_fast_grid_input_checks():
    t, origin, sp, c, r = _toy(0)
    with pytest.raises(ValueError):
        kernels.compiled.FastGrid(t[0], origin, sp)
    with pytest.raises(ValueError):
        kernels.compiled.FastGrid(t, origin, 0.0)
    F = kernels.compiled.FastGrid(t, origin, sp)
    with pytest.raises(ValueError):
        F(c, r[:2], 0.05, 4.0, np.empty_like(c), np.empty_like(r))


def test_grid_indicator_is_the_exact_indicator():
    # the separable evaluation performs the same operations as shape.contains on every node: identical booleans
    shapes = [PolySuperellipsoid((1.0, 0.6, 0.7, 0.5, 0.4, 0.35), 0.6, 1.3),
              PolySuperellipsoid((0.3, 0.9, 0.5, 0.5, 0.8, 0.2), 0.1, 1.9),
              PolySuperellipsoid((2e-3, 1e-3, 1.5e-3, 1.5e-3, 1e-3, 2e-3), 1.9, 0.1)]
    for s in shapes:
        lo, hi = s.aabb
        mid, L = 0.5 * (lo + hi), float(np.max(hi - lo))
        blo, bhi = (lo - mid) / L - 0.03, (hi - mid) / L + 0.03
        t, origin, sp, X = fast.fast_grid(s, blo, bhi, 3000, L, mid)
        t0, origin0, sp0, X0 = gridtools.grain_grid(s, blo, bhi, 3000, L, mid)
        np.testing.assert_array_equal(t, t0)
        np.testing.assert_array_equal(X, X0)
        assert 0 < t.sum() < t.size


def test_fast_exp_matches_numpy():
    testing = pytest.importorskip("morpho._clump_testing", reason="morpho._clump_testing is not built")
    z = np.concatenate([np.linspace(-60.0, 45.0, 20001), [-700.0, 0.0, 700.0]])
    np.testing.assert_allclose(testing.fast_exp(z), np.exp(z), rtol=2e-15)


def _problem_pair(free, seed=1, k=5):
    t, origin, sp, c, r = _toy(seed, k)
    s = PolySuperellipsoid((0.45, 0.4, 0.4, 0.35, 0.3, 0.3), 0.8, 1.2)
    N, o = gridtools.planes(s, 6)
    h = 0.05
    if free:
        cyp = kernels.compiled.ClumpProblem(kernels.compiled.FastGrid(t, origin, sp), None, k, h, 4.0, 4.0)
        npp = reference.ClumpProblem(reference.GridObjective(t, origin, sp), None, k, h, 4.0, 4.0)
        x = np.concatenate([c.ravel(), r])
    else:
        c = 0.4 * c  # inside the polytope
        sd = kernels.compiled.SoftDepth(N, o, k)
        sd.reset(0.25 * h, 0.5 * h, 40.0)  # wide plane lists: the same soft depth as over every plane
        nsd = reference.SoftDepth(N, o, k)
        nsd.reset(0.25 * h, 0.5 * h, 40.0)
        cyp = kernels.compiled.ClumpProblem(kernels.compiled.FastGrid(t, origin, sp), sd, k, h, 4.0, 4.0)
        npp = reference.ClumpProblem(reference.GridObjective(t, origin, sp), nsd, k, h, 4.0, 4.0)
        x = c.ravel()
    return cyp, npp, x


@needs_cy
@pytest.mark.parametrize("free", [False, True])
def test_clump_problem_matches_numpy_composition(free):
    cyp, npp, x = _problem_pair(free)
    assert cyp.n == npp.n == len(x)
    f, g = cyp(x)
    f0, g0 = npp(x)
    assert f == pytest.approx(f0, rel=1e-12)
    np.testing.assert_allclose(g, g0, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(cyp.radii(x), npp.radii(x), rtol=1e-12)
    assert cyp.nfev == 1
    with pytest.raises(ValueError):
        cyp(x[:-1])


@needs_cy
@pytest.mark.parametrize("free", [False, True])
def test_compiled_lbfgs_follows_the_numpy_reference(free):
    cyp, npp, x0 = _problem_pair(free, seed=2)
    lo, hi = np.full(len(x0), -0.45), np.full(len(x0), 0.45)
    if free:
        lo[-cyp.k:] = 1e-3
    x1, f1, n1 = kernels.compiled.lbfgs_box(cyp, x0, lo, hi, 8, 0.05, 1e-12)
    x2, f2, n2 = gridtools.lbfgs_box(npp, x0, lo, hi, 8, 0.05, 1e-12)
    assert f1 < npp(x0)[0]  # it descends
    assert f1 == pytest.approx(f2, rel=1e-7)
    np.testing.assert_allclose(x1, x2, atol=1e-7)
    assert n1 == n2
    assert np.all(x1 >= lo) and np.all(x1 <= hi)


@needs_cy
def test_compiled_lbfgs_on_a_bounded_quadratic():
    # a quadratic through the objective's interface is not available; the NumPy reference is checked on one in
    # test_clump.py, here the compiled loop must reach the same box minimum on the clump objective from two starts
    cyp, npp, x0 = _problem_pair(False, seed=3)
    lo, hi = np.full(len(x0), -0.45), np.full(len(x0), 0.45)
    x1, f1, _ = kernels.compiled.lbfgs_box(cyp, x0, lo, hi, 200, 0.05, 1e-14)
    x2, f2, _ = kernels.compiled.lbfgs_box(cyp, x1, lo, hi, 200, 0.05, 1e-14)
    assert f2 <= f1 + 1e-12 and f2 == pytest.approx(f1, abs=1e-6)
    with pytest.raises(ValueError):
        kernels.compiled.lbfgs_box(cyp, x0[:-1], lo, hi, 5, 0.05, 1e-9)


@needs_cy
@pytest.mark.parametrize("seed", range(4))
def test_greedy_cover_grid_matches_point_greedy(seed):
    rng = np.random.default_rng(seed)
    t = (rng.random((13, 11, 9)) < 0.6).astype(np.uint8)
    origin, sp = rng.uniform(-1, 0, 3), 0.1
    axes = [origin[a] + sp * np.arange(t.shape[a]) for a in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    cover = np.ascontiguousarray(X[t.reshape(-1) > 0])
    cand = np.ascontiguousarray(cover[rng.choice(len(cover), 60, replace=False)] + rng.normal(0, 0.02, (60, 3)))
    rc = rng.uniform(0.05, 0.4, 60)
    for first, n, min_count in [(0, 12, 0), (-1, 30, 5), (3, 60, 0)]:
        a = kernels.compiled.greedy_cover_grid(cand, rc, t, origin, sp, n, first, min_count)
        b = kernels.compiled.greedy_cover(cand, rc, cover, n, first, min_count)  # lazy greedy on the points (same ties)
        np.testing.assert_array_equal(a, b)
        # the plain NumPy greedy breaks ties between equal gains differently (integer node counts tie often), so
        # the picks may part after a tie; the coverage stays within 1 % (lazy = plain greedy without ties is
        # checked in test_clump.py)
        ref = reference.greedy_cover_grid(cand, rc, t, origin, sp, n, first, min_count)
        covered = [np.any(np.sum((cover[None] - cand[p, None]) ** 2, axis=2) <= (rc[p] ** 2)[:, None], axis=0).sum()
                   for p in (a, ref)]
        assert abs(covered[0] - covered[1]) <= 0.01 * covered[1] and len(a) == len(ref) and a[0] == ref[0]


def test_fast_method_inscribed_deterministic_and_scale_free(grains):
    s = grains[0]
    a = sphere_clump(s, 20, seed=0)
    assert len(a) >= 17
    q = clump_quality(s, a, n_points=2 ** 15, seed=1)
    assert -0.25 < q["volume_error"] < 0.0 and q["max_protrusion"] == 0.0
    d = np.random.default_rng(0).normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = (a.centers[:, None, :] + a.radii[:, None, None] * d[None]).reshape(-1, 3)
    assert np.all(s.inside_outside(pts) <= 1.0 + 1e-9)  # every sphere inscribed
    b = sphere_clump(s, 20, seed=0)
    assert a.centers.tobytes() == b.centers.tobytes() and a.radii.tobytes() == b.radii.tobytes()
    assert sphere_clump(s, 20, seed=1).centers.tobytes() != a.centers.tobytes()
    small = sphere_clump(s.scaled(0.01), 20, seed=0)
    qs = clump_quality(s.scaled(0.01), small, n_points=2 ** 15, seed=1)["iou"]
    assert qs == pytest.approx(q["iou"], abs=0.01)


@pytest.mark.parametrize("free", [False, True])
def test_fast_method_iou_at_least_the_grid_method(grains, free):
    # the benchmark's metric on independent points; the grid method is the previous default
    new, old = [], []
    for i, s in enumerate(grains):
        for method, out in (("optimized", new), ("optimized-grid", old)):
            c = sphere_clump(s, 10, seed=i, allow_protrusion=free, method=method)
            out.append(clump_quality(s, c, n_points=2 ** 15, seed=10000 + i)["iou"])
    assert np.median(new) >= np.median(old) - 0.01
    assert min(new) >= min(old) - 0.02


def test_fast_method_numpy_fallback(grains, monkeypatch, caplog):
    s = grains[2]
    kw = {"n_points": 2 ** 10, "maxiter": 12}
    ref = sphere_clump(s, 4, seed=0, **kw)
    monkeypatch.setattr(kernels, "compiled", None)
    with caplog.at_level("WARNING", logger="morpho.clump"):
        fb = sphere_clump(s, 4, seed=0, **kw)
    assert "not built" in caplog.text
    q0 = clump_quality(s, ref, n_points=2 ** 14, seed=3)
    q1 = clump_quality(s, fb, n_points=2 ** 14, seed=3)
    assert q1["iou"] == pytest.approx(q0["iou"], abs=0.03)
    assert q1["max_protrusion"] == 0.0


def test_fast_method_settings(grains):
    s = grains[1]
    with pytest.raises(ValueError):
        sphere_clump(s, 3, n_points=(2 ** 12, 2 ** 13))  # two grids, one default smoothing stage
    with pytest.raises(ValueError):
        sphere_clump(s, 3, maxiter=(10, 10))
    two = sphere_clump(s, 6, n_points=(2 ** 11, 2 ** 12), smoothing=(0.5, 0.25), maxiter=(10, 10), seed=2)
    assert 1 <= len(two) <= 6
    assert sphere_clump(s, 1).radii[0] == pytest.approx(sphere_clump(s, 1, method="optimized-grid").radii[0], rel=0.05)
