"""Tests of morpho.clump: greedy and optimised sphere clumps, quality and protrusion measures, input checks."""
import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho.clump import SphereClump, clump_protrusion, clump_quality, clump_shapes, sphere_clump

FAST = {"n_points": 2 ** 13}  # a coarse objective keeps the tests fast; the benchmark uses the defaults


@pytest.fixture(scope="module")
def shape():
    return PolySuperellipsoid((1.0, 0.6, 0.7, 0.5, 0.4, 0.35), 0.6, 1.3)


def _q(shape, clump):
    # validation points independent of the optimisation points (different seed and stream)
    return clump_quality(shape, clump, n_points=2 ** 15, seed=12345)


@pytest.fixture(scope="module")
def clumps(shape):
    out = {}
    for k in (2, 5, 12):
        out["free", k] = sphere_clump(shape, k, seed=0, allow_protrusion=True, **FAST)
    out["greedy", 12] = sphere_clump(shape, 12, seed=0, method="greedy")
    out["inscribed", 12] = sphere_clump(shape, 12, seed=0, **FAST)
    return out


def test_iou_improves_with_sphere_count(shape, clumps):
    ious = [_q(shape, clumps["free", k])["iou"] for k in (2, 5, 12)]
    assert ious[0] < ious[1] < ious[2] <= 1.0
    assert ious[2] > 0.85
    assert all(len(clumps["free", k]) == k for k in (2, 5, 12))  # the requested count is used


def test_optimized_beats_greedy_at_equal_count(shape, clumps):
    g = _q(shape, clumps["greedy", 12])["iou"]
    ins = _q(shape, clumps["inscribed", 12])["iou"]
    free = _q(shape, clumps["free", 12])["iou"]
    assert ins > g + 0.02
    assert free > g + 0.08


def test_volume_error_and_protrusion_bounds(shape, clumps):
    ins = clumps["inscribed", 12]
    q = _q(shape, ins)
    assert -0.25 < q["volume_error"] < 0.0 and q["max_protrusion"] == 0.0
    # inscribed: every sphere surface point is inside the PSE
    d = np.random.default_rng(0).normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = (ins.centers[:, None, :] + ins.radii[:, None, None] * d[None]).reshape(-1, 3)
    assert np.all(shape.inside_outside(pts) <= 1.0 + 1e-9)
    qf = _q(shape, clumps["free", 12])
    assert abs(qf["volume_error"]) < 0.06  # near-zero union volume error once radii are free
    assert qf["max_protrusion_rel"] < 0.1


def test_deterministic_and_seeded(shape):
    a = sphere_clump(shape, 4, seed=3, allow_protrusion=True, **FAST)
    b = sphere_clump(shape, 4, seed=3, allow_protrusion=True, **FAST)
    assert a.centers.tobytes() == b.centers.tobytes() and a.radii.tobytes() == b.radii.tobytes()
    c = sphere_clump(shape, 4, seed=4, allow_protrusion=True, **FAST)
    assert c.centers.tobytes() != a.centers.tobytes()
    g1, g2 = sphere_clump(shape, 4, method="greedy"), sphere_clump(shape, 4, method="greedy")
    assert g1.centers.tobytes() == g2.centers.tobytes()


def test_single_sphere_and_sphere_grain():
    ball = PolySuperellipsoid.sphere(0.5)
    c = sphere_clump(ball, 1)
    assert len(c) == 1 and c.radii[0] == pytest.approx(0.5, rel=0.02)
    assert clump_quality(ball, c, n_points=2 ** 14)["iou"] > 0.95


def test_clump_protrusion_exact_on_a_ball():
    ball = PolySuperellipsoid.sphere(1.0)
    cl = SphereClump([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.2, 0.0]], [1.1, 0.6, 0.3])
    np.testing.assert_allclose(clump_protrusion(ball, cl), [0.1, 0.1, 0.0], atol=2e-3)
    with pytest.raises(TypeError):
        clump_protrusion(ball, "not a clump")


@pytest.mark.parametrize("n, exc", [(0, ValueError), (-3, ValueError), (2.5, TypeError), ("4", TypeError),
                                    (True, TypeError), (None, TypeError)])
def test_bad_sphere_count(shape, n, exc):
    with pytest.raises(exc):
        sphere_clump(shape, n)


def test_bad_options(shape):
    with pytest.raises(TypeError):
        sphere_clump("not a shape", 3)
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, method="kmeans")
    with pytest.raises(TypeError):
        sphere_clump(shape, 3, allow_protrusion=0.02)
    with pytest.raises(TypeError):
        sphere_clump(shape, 3, allow_protrusion="yes")
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, smoothing=())


def test_stage_settings_checked(shape):
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, n_points=(2 ** 10, 2 ** 12, 2 ** 13))  # three sets, two smoothing stages
    with pytest.raises(TypeError):
        sphere_clump(shape, 3, n_points=(2 ** 10, 4096.0))
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, n_points=16)
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, smoothing=(0.5, -1.0))


def test_clump_shapes_cache_workers_and_progress(shape, capsys):
    other = PolySuperellipsoid((0.8, 0.8, 0.5, 0.6, 0.4, 0.4), 1.0, 0.8)
    shapes = [shape, other, shape, PolySuperellipsoid(shape.params[:6], shape.eps1, shape.eps2)]
    kw = {"allow_protrusion": True, "n_points": 2 ** 11}
    one = clump_shapes(shapes, 3, seed=1, workers=1, **kw)
    two = clump_shapes(shapes, 3, seed=1, workers=2, progress=True, **kw)
    assert "sphere clumps" in capsys.readouterr().err  # the tqdm bar (stderr), shown only when asked
    for a, b in zip(one, two):  # independent of the worker count, bit for bit
        assert a.centers.tobytes() == b.centers.tobytes() and a.radii.tobytes() == b.radii.tobytes()
    assert one[0] is one[2] is one[3]  # identical shapes computed once and shared
    direct = sphere_clump(other, 3, seed=1, **kw)
    assert direct.centers.tobytes() == one[1].centers.tobytes()  # same as a single call
    assert clump_shapes([], 3) == []
    with pytest.raises(TypeError):
        clump_shapes(shapes, 3, workers=1.5)
    with pytest.raises(ValueError):
        clump_shapes(shapes, 3, workers=-1)
    with pytest.raises(TypeError):
        clump_shapes(shapes, 3, progress="yes")
    with pytest.raises(TypeError):
        clump_shapes(["not a shape"], 3)
    with pytest.raises(ValueError):
        clump_shapes(shapes, 0)


def test_clump_spheres_are_inscribed_and_improve_with_count():
    s = PolySuperellipsoid((1.0, 0.6, 0.7, 0.5, 0.4, 0.35), 0.6, 1.3)
    q = []
    for k in (1, 5, 20):
        c = sphere_clump(s, k, seed=0)
        assert len(c) == k
        # every sphere lies inside the PSE: its surface points are inside (F <= 1)
        d = np.random.default_rng(0).normal(size=(200, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts = (c.centers[:, None, :] + c.radii[:, None, None] * d[None]).reshape(-1, 3)
        assert np.all(s.inside_outside(pts) <= 1.0 + 1e-9)
        q.append(clump_quality(s, c, n_points=2 ** 15))
    ious = [x["iou"] for x in q]
    assert ious[0] < ious[1] < ious[2] <= 1.0
    assert all(x["volume_error"] < 0 for x in q)  # inscribed clumps under-fill
    assert sphere_clump(s, 5, seed=0).centers.tobytes() == sphere_clump(s, 5, seed=0).centers.tobytes()
    with pytest.raises(ValueError):
        sphere_clump(s, 0)


# ---------------------------------------------------------------------------------------------------------------
# grid method (method="optimized-grid", the previous default; its kernels are shared with the fast default
# "optimized", tests/test_clump_fast.py): compiled kernels against their NumPy references, quality against the
# Sobol optimiser (method="optimized-sobol"), determinism, scale, fallback
# ---------------------------------------------------------------------------------------------------------------
from morpho.clump import _common as clump_common, gridtools, kernels, reference  # noqa: E402

needs_cy = pytest.mark.skipif(kernels.compiled is None, reason="morpho._clump_cy is not built")


def _toy_grid(seed=0):
    rng = np.random.default_rng(seed)
    t = (rng.random((9, 8, 7)) < 0.5).astype(np.uint8)
    origin, sp = np.array([-0.4, -0.35, -0.3]), 0.1
    c = rng.uniform(-0.2, 0.2, (4, 3))
    r = rng.uniform(0.05, 0.25, 4)
    return t, origin, sp, c, r


@needs_cy
@pytest.mark.parametrize("zdeep", [np.inf, 3.0, 0.5])
def test_grid_objective_matches_numpy_reference(zdeep):
    t, origin, sp, c, r = _toy_grid()
    F = kernels.compiled.GridObjective(t, origin, sp)
    gc, gr = np.empty((4, 3)), np.empty(4)
    v = F(c, r, 0.05, 4.0, gc, gr, zdeep)
    v0, gc0, gr0 = reference.grid_objective(t, origin, sp, c, r, 0.05, 4.0, zdeep)
    assert v == pytest.approx(v0, rel=1e-12)
    np.testing.assert_allclose(gc, gc0, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(gr, gr0, rtol=1e-9, atol=1e-14)
    # the scratch arrays are reset: a second call gives the same result
    assert F(c, r, 0.05, 4.0, gc, gr, zdeep) == pytest.approx(v, rel=1e-14)
    assert F.nin == t.sum()


def test_grid_objective_gradient_is_the_derivative():
    # central differences of the NumPy reference (no cut-off inside the step: pairs far from the cut)
    t, origin, sp, c, r = _toy_grid(1)
    h, zcut = 0.05, 40.0
    _, gc, gr = reference.grid_objective(t, origin, sp, c, r, h, zcut)
    eps = 1e-6
    for i, a in [(0, 0), (1, 2), (3, 1)]:
        cp, cm = c.copy(), c.copy()
        cp[i, a] += eps
        cm[i, a] -= eps
        num = (reference.grid_objective(t, origin, sp, cp, r, h, zcut)[0]
               - reference.grid_objective(t, origin, sp, cm, r, h, zcut)[0]) / (2 * eps)
        assert gc[i, a] == pytest.approx(num, rel=1e-5, abs=1e-9)
    rp, rm = r.copy(), r.copy()
    rp[2] += eps
    rm[2] -= eps
    num = (reference.grid_objective(t, origin, sp, c, rp, h, zcut)[0]
           - reference.grid_objective(t, origin, sp, c, rm, h, zcut)[0]) / (2 * eps)
    assert gr[2] == pytest.approx(num, rel=1e-5, abs=1e-9)


@needs_cy
def test_polytope_kernels_match_numpy(shape):
    N, o = gridtools.planes(shape, 24)
    poly = clump_common.Polytope(shape, 24)  # the trimesh-based polytope of the previous method: the same planes
    assert len(N) == len(poly.normals)
    pts = np.random.default_rng(2).uniform(-0.6, 0.6, (300, 3))
    np.testing.assert_allclose(kernels.compiled.plane_depth(N, o, pts), poly.depth(pts), atol=1e-12)
    np.testing.assert_allclose(kernels.compiled.plane_depth(N, o, pts), reference.plane_depth(N, o, pts), atol=1e-14)
    # inner polytope: every point of positive depth is inside the PSE
    inside = reference.plane_depth(N, o, pts) > 0
    assert inside.any() and np.all(shape.contains(pts[inside]))
    # soft depth (plane lists, rebuilt when a centre moves) against every plane; hard minimum at tau = 0
    c = np.ascontiguousarray(pts[inside][:6])
    sd = kernels.compiled.SoftDepth(N, o, len(c))
    D, dD = np.empty(len(c)), np.empty((len(c), 3))
    for tau in (0.02, 0.005):
        sd.reset(tau, 0.05, 30.0)
        sd(c, D, dD)
        D0, dD0 = reference.soft_depth(N, o, c, tau)
        np.testing.assert_allclose(D, D0, atol=1e-12)
        np.testing.assert_allclose(dD, dD0, atol=1e-9)
        assert np.all(D <= reference.plane_depth(N, o, c) + 1e-15)  # soft depth <= exact depth
    moved = np.ascontiguousarray(c + 0.2)
    before = sd.rebuilds
    sd(moved, D, dD)
    assert sd.rebuilds > before  # lists rebuilt after a move beyond 0.05
    np.testing.assert_allclose(D, reference.soft_depth(N, o, moved, 0.005)[0], atol=1e-12)
    sd.reset(0.0, 0.05, 30.0)
    sd(c, D, dD)
    np.testing.assert_allclose(D, reference.plane_depth(N, o, c), atol=1e-15)


@needs_cy
def test_lazy_greedy_matches_plain_greedy():
    rng = np.random.default_rng(5)
    cand = rng.uniform(-1, 1, (80, 3))
    rc = rng.uniform(0.1, 0.6, 80)
    cover = rng.uniform(-1, 1, (3000, 3))
    for first, n, min_count in [(0, 12, 0), (-1, 30, 5)]:
        a = kernels.compiled.greedy_cover(cand, rc, cover, n, first, min_count)
        b = reference.greedy_cover(cand, rc, cover, n, first, min_count)
        np.testing.assert_array_equal(a, b)
    assert len(kernels.compiled.greedy_cover(cand, rc, cover, 30, -1, 60)) < 30  # stopped by min_count


def test_lbfgs_box_minimises_a_bounded_quadratic():
    A = np.linspace(1.0, 50.0, 12)
    target = np.linspace(-2.0, 2.0, 12)

    def fun(x):
        return 0.5 * float(np.sum(A * (x - target) ** 2)), A * (x - target)

    lo, hi = np.full(12, -1.0), np.full(12, 1.0)
    x, f, nfev = gridtools.lbfgs_box(fun, np.zeros(12), lo, hi, 200, 0.5, 1e-15)
    np.testing.assert_allclose(x, np.clip(target, -1.0, 1.0), atol=1e-5)
    assert nfev < 200


@pytest.fixture(scope="module")
def grains():
    from morpho.library import GrainLibrary

    return GrainLibrary.from_distribution(3, seed=2024, preset="packing").shapes


@pytest.mark.slow
@pytest.mark.parametrize("free", [False, True])
def test_grid_method_iou_at_least_the_previous_one(grains, free):
    # same metric and independent points as the benchmark; the previous optimiser at its defaults (slow: 1-5 s per
    # grain, hence two grains)
    new, old = [], []
    for i, s in enumerate(grains[:2]):
        q = clump_quality(s, sphere_clump(s, 10, seed=i, allow_protrusion=free), n_points=2 ** 15, seed=10000 + i)
        new.append(q["iou"])
        q = clump_quality(s, sphere_clump(s, 10, seed=i, allow_protrusion=free, method="optimized-sobol"),
                          n_points=2 ** 15, seed=10000 + i)
        old.append(q["iou"])
    assert np.median(new) >= np.median(old) - 0.01
    assert min(new) >= min(old) - 0.02


def test_grid_method_volume_mass_and_inscribed(grains):
    s = grains[0]
    ins = sphere_clump(s, 20, seed=0)
    assert len(ins) == 20 or len(ins) >= 17  # exactly 20 unless some spheres add nothing (then logged)
    q = clump_quality(s, ins, n_points=2 ** 15, seed=1)
    # inscribed: the union is inside the PSE (volume below it, no protrusion); mass of the union within 25 %
    assert -0.25 < q["volume_error"] < 0.0 and q["max_protrusion"] == 0.0
    d = np.random.default_rng(0).normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = (ins.centers[:, None, :] + ins.radii[:, None, None] * d[None]).reshape(-1, 3)
    assert np.all(s.inside_outside(pts) <= 1.0 + 1e-9)
    free = sphere_clump(s, 20, seed=0, allow_protrusion=True)
    qf = clump_quality(s, free, n_points=2 ** 15, seed=1)
    assert abs(qf["volume_error"]) < 0.06 and qf["iou"] > q["iou"]
    # the union's mass at the PSE density is close to the exact PSE mass (exports use the exact one)
    rho = 2650.0
    assert qf["clump_volume"] * rho == pytest.approx(s.volume * rho, rel=0.06)


def test_grid_method_deterministic_and_scale_free(grains):
    s = grains[1]
    a = sphere_clump(s, 12, seed=3)
    b = sphere_clump(s, 12, seed=3)
    assert a.centers.tobytes() == b.centers.tobytes() and a.radii.tobytes() == b.radii.tobytes()
    c = sphere_clump(s, 12, seed=4)
    assert c.centers.tobytes() != a.centers.tobytes()
    # sand-sized copy (x 0.01): the same clump in relative terms (the method works in box-scaled coordinates)
    small = s.scaled(0.01)
    cs = sphere_clump(small, 12, seed=3)
    qa = clump_quality(s, a, n_points=2 ** 15, seed=7)["iou"]
    qs = clump_quality(small, cs, n_points=2 ** 15, seed=7)["iou"]
    assert qs == pytest.approx(qa, abs=0.01)
    assert np.max(cs.radii) == pytest.approx(0.01 * np.max(a.radii), rel=0.05)


def test_grid_method_numpy_fallback(grains, monkeypatch, caplog):
    # without the compiled kernels the NumPy references run (slowly) and give a valid clump of similar quality
    s = grains[2]
    kw = {"n_points": (512, 1024), "maxiter": (15, 10), "method": "optimized-grid"}
    ref = sphere_clump(s, 4, seed=0, **kw)
    monkeypatch.setattr(kernels, "compiled", None)
    with caplog.at_level("WARNING", logger="morpho.clump"):
        fb = sphere_clump(s, 4, seed=0, **kw)
    assert "not built" in caplog.text
    q0 = clump_quality(s, ref, n_points=2 ** 14, seed=3)["iou"]
    q1 = clump_quality(s, fb, n_points=2 ** 14, seed=3)["iou"]
    assert q1 == pytest.approx(q0, abs=0.03)
    assert clump_quality(s, fb, n_points=2 ** 14, seed=3)["max_protrusion"] == 0.0


def test_grid_method_bad_settings(shape):
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, maxiter=(10, 10, 10))  # three entries, two stages
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, maxiter=0)
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, maxiter=(10, 2.5))
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, method="optimized-sobol", maxiter=(10, 10))
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, n_points=(2 ** 12,), method="optimized-grid")  # one entry, two smoothing stages
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, n_candidates=0)
    with pytest.raises(ValueError):
        sphere_clump(shape, 3, method="optimised")
