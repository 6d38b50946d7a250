"""FitResult.covariance / shape_std: calibration (z-scores of repeated noisy fits), rank deficiency, JSON."""
import json

import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho.fit import COVARIANCE_PARAMETERS, FitResult, align_shape_parameters, fit_points
from morpho.transforms import quaternion_to_matrix

SHAPE = PolySuperellipsoid([1.0, 0.8, 0.7, 0.6, 0.45, 0.5], 0.7, 1.2)
Q = np.array([0.9, 0.2, -0.3, 0.1]) / np.linalg.norm([0.9, 0.2, -0.3, 0.1])


def _truth():
    return np.r_[SHAPE.radii, SHAPE.eps1, SHAPE.eps2]


# ------------------------------------------------------------------ calibration against the truth
#: asymmetric shapes (different +/- half-axes on every axis) over the exponent range of sand grains
CAL_SHAPES = (
    PolySuperellipsoid([1.0, 0.8, 0.7, 0.6, 0.45, 0.5], 0.7, 1.2),
    PolySuperellipsoid([1.2, 0.7, 0.9, 0.55, 0.6, 0.35], 0.4, 1.6),
    PolySuperellipsoid([0.9, 1.1, 0.5, 0.75, 0.7, 0.4], 1.6, 0.5),
    PolySuperellipsoid([0.6, 0.85, 1.0, 0.7, 0.5, 0.65], 1.0, 0.8),
)
CAL_NOISE = (0.005, 0.015, 0.03)  # Gaussian noise per coordinate, fraction of the mean half-axis
CAL_POINTS = (500, 5000)
CAL_POSES = 8
#: accepted RMS of the z-scores around the truth, per parameter (a 2x error of the standard errors either way
#: falls outside: checked in the test)
CAL_BOUNDS = (0.6, 1.6)
CAL_NAMES = COVARIANCE_PARAMETERS[:11]


def _calibration_z(preset="accurate", points=CAL_POINTS, poses=CAL_POSES, seed=0, **options):
    """z = (fit - truth) / std of the 8 shape parameters (relabelled into the true frame) and the centre, for
    every shape x noise x point count x pose: returns (z (m, 11), cell index (m, 3): shape, noise, count)."""
    z, cells = [], []
    for i, shape in enumerate(CAL_SHAPES):
        pool = shape.sample_surface(20000, seed=10 + i)
        truth = shape.params
        scale = float(np.mean(shape.radii))
        for j, noise in enumerate(CAL_NOISE):
            for k, n in enumerate(points):
                rng = np.random.default_rng([seed, i, j, k])
                for _ in range(poses):
                    q = rng.normal(size=4)
                    rot = quaternion_to_matrix(q / np.linalg.norm(q))
                    center = rng.normal(0.0, 1.0, 3)
                    pts = pool[rng.choice(len(pool), n, replace=False)] @ rot.T + center
                    pts = pts + noise * scale * rng.normal(size=pts.shape)
                    res = fit_points(pts, preset, **options)
                    est, cov, ang = align_shape_parameters(res, rot)
                    assert ang < 0.1
                    std = np.r_[np.sqrt(np.diagonal(cov)), np.sqrt(np.diagonal(res.covariance)[8:11])]
                    assert np.all(np.isfinite(std)) and np.all(std > 0)
                    z.append((np.r_[est, res.center] - np.r_[truth, center]) / std)
                    cells.append((i, j, k))
    return np.array(z), np.array(cells)


@pytest.fixture(scope="module")
def calibration():
    return _calibration_z()


def _rms(z):
    return np.sqrt(np.mean(z * z, axis=0))


def _check_calibration(z, cells):
    rms = _rms(z)
    lo, hi = CAL_BOUNDS
    assert np.all((rms > lo) & (rms < hi)), dict(zip(CAL_NAMES, np.round(rms, 2)))
    # the bounds fail a standard error off by 2x either way
    assert not np.all((rms / 2 > lo) & (rms / 2 < hi)) and not np.all((rms * 2 > lo) & (rms * 2 < hi))
    # the mean z (bias in units of the standard error) is small against the spread
    assert np.all(np.abs(z.mean(axis=0)) < 0.5), dict(zip(CAL_NAMES, np.round(z.mean(axis=0), 2)))
    for axis in range(3):
        for v in np.unique(cells[:, axis]):
            sub = _rms(z[cells[:, axis] == v])
            assert np.all((sub > 0.6) & (sub < 1.8)), (axis, v, dict(zip(CAL_NAMES, np.round(sub, 2))))


def test_accurate_errors_are_calibrated_against_the_truth(calibration):
    """Preset accurate: RMS of (fit - truth) / std in [0.6, 1.6] for every shape parameter and the centre, over
    4 asymmetric shapes (eps 0.4-1.6) x noise 0.5-3% x 500 and 5000 points x 8 poses (192 fits), pooled; mean z
    below 0.5; and no bias left in a group of cells (per shape, per noise level, per point count: RMS in
    [0.6, 1.8]). Fails with the radial cost (``refine=None``: RMS up to 1.65 pooled, 2.5 per group)."""
    _check_calibration(*calibration)


@pytest.mark.slow
def test_accurate_errors_are_calibrated_against_the_truth_large():
    """The same with 500, 2000 and 5000 points and 16 poses per cell (576 fits), other poses."""
    _check_calibration(*_calibration_z(points=(500, 2000, 5000), poses=16, seed=1))


@pytest.mark.parametrize("preset,noise,n_points", [("balanced", 0.01, 2000), ("fast", 0.02, 1500)])
def test_fast_presets_spread_is_calibrated(preset, noise, n_points):
    """The radial-distance presets: the spread of z = (fit - true) / std is 0.7-1.5 (their covariance is right
    for the scatter); their bias (benchmarks/fit_bias.md: the radial distance is not the orthogonal distance)
    stays below 1.5 standard errors on this shape."""
    rot = quaternion_to_matrix(Q)
    rng = np.random.default_rng(0)
    z = []
    for k in range(40):
        pts = SHAPE.sample_surface(n_points, seed=100 + k) @ rot.T + np.array([0.3, -0.1, 0.2])
        pts = pts + noise * rng.normal(size=pts.shape)
        res = fit_points(pts, preset)
        est, cov, ang = align_shape_parameters(res, rot)
        assert ang < 0.05
        std = np.sqrt(np.diagonal(cov))
        np.testing.assert_array_equal(np.sort(std[:6]), np.sort(res.shape_std[:6]))
        assert np.all(np.isfinite(std)) and np.all(std > 0)
        z.append((est - _truth()) / std)
    z = np.array(z)
    spread = z.std(axis=0, ddof=1)
    assert np.all(spread > 0.7) and np.all(spread < 1.5), spread
    assert np.all(np.abs(z.mean(axis=0)) < 1.5), z.mean(axis=0)


def test_refine_option_and_noise_estimate():
    rot = quaternion_to_matrix(Q)
    pts = SHAPE.sample_surface(2000, seed=7) @ rot.T
    noisy = pts + 0.01 * np.random.default_rng(7).normal(size=pts.shape)
    acc = fit_points(noisy, "accurate")
    assert acc.extra["refine"] == "orthogonal"
    # the orthogonal residuals estimate the noise per coordinate (the radial ones overestimate it)
    assert acc.extra["noise_std"] == pytest.approx(0.01, rel=0.1)
    bal = fit_points(noisy, "balanced")
    assert "refine" not in bal.extra
    both = fit_points(noisy, "balanced", refine="orthogonal")
    assert both.extra["refine"] == "orthogonal" and np.all(np.isfinite(both.shape_std))
    with pytest.raises(ValueError, match="refine"):
        fit_points(noisy, "accurate", refine="geodesic")
    # a clean cloud: the refinement keeps the exact solution
    clean = fit_points(pts, "accurate")
    np.testing.assert_allclose(align_shape_parameters(clean, rot)[0], _truth(), atol=1e-6)


def test_covariance_shape_symmetry_and_units():
    rot = quaternion_to_matrix(Q)
    pts = SHAPE.sample_surface(2000, seed=1) @ rot.T
    pts = pts + 0.01 * np.random.default_rng(1).normal(size=pts.shape)
    res = fit_points(pts, "balanced")
    c = res.covariance
    assert c.shape == (14, 14) and len(COVARIANCE_PARAMETERS) == 14
    np.testing.assert_allclose(c, c.T, rtol=0, atol=1e-12 * np.abs(c).max())
    assert np.min(np.linalg.eigvalsh(c)) > -1e-12 * np.abs(c).max()
    np.testing.assert_allclose(res.shape_std, np.sqrt(np.diagonal(c)[:8]), rtol=1e-12)
    assert res.extra["covariance_rank"] == 14
    # scaling the cloud by 1000 scales length standard errors by 1000, leaves eps and angles alone
    big = fit_points(pts * 1000.0, "balanced")
    np.testing.assert_allclose(big.shape_std[:6], 1000.0 * res.shape_std[:6], rtol=1e-3)
    np.testing.assert_allclose(big.shape_std[6:], res.shape_std[6:], rtol=1e-3)
    np.testing.assert_allclose(np.sqrt(np.diagonal(big.covariance)[8:11]),
                               1000.0 * np.sqrt(np.diagonal(c)[8:11]), rtol=1e-3)
    np.testing.assert_allclose(np.sqrt(np.diagonal(big.covariance)[11:]), np.sqrt(np.diagonal(c)[11:]), rtol=1e-3)


def test_sphere_rotation_is_undetermined_and_json_roundtrip():
    sphere = PolySuperellipsoid([1.0] * 6, 1.0, 1.0)
    # a noisy sphere: its rotation is fixed only by the noise-level asymmetry of the fit (large, finite error)
    noisy = sphere.sample_surface(1500, seed=2) + 0.005 * np.random.default_rng(2).normal(size=(1500, 3))
    res = fit_points(noisy, "balanced", duality=False)
    assert np.all(np.sqrt(np.diagonal(res.covariance)[11:]) > 0.02)
    assert np.all(np.isfinite(res.covariance))
    # a clean sphere fitted to ~1e-11: the rotation is not determined at all
    res = fit_points(sphere.sample_surface(1500, seed=2), "accurate", duality=False)
    std_rot = np.sqrt(np.diagonal(res.covariance)[11:])
    assert np.all(np.isinf(std_rot))
    assert np.all(np.isnan(res.covariance[11:, :11]))
    assert np.all(np.isfinite(res.shape_std)) and np.all(res.shape_std < 1e-6)
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert d["covariance"][11][11] is None and d["shape_std"] == [float(v) for v in res.shape_std]
    back = FitResult.from_dict(d)
    np.testing.assert_array_equal(back.shape_std, res.shape_std)
    np.testing.assert_array_equal(np.isinf(np.diagonal(back.covariance)), np.isinf(np.diagonal(res.covariance)))
    fin = np.isfinite(res.covariance)
    np.testing.assert_array_equal(back.covariance[fin], res.covariance[fin])
    assert np.all(np.isnan(back.covariance[~fin & ~np.eye(14, dtype=bool)]))
    # results written before the covariance existed still load
    d.pop("covariance")
    d.pop("shape_std")
    old = FitResult.from_dict(d)
    assert old.covariance is None and old.shape_std is None


def test_align_shape_parameters_relabels_permuted_frames():
    rot = quaternion_to_matrix(Q)
    pts = SHAPE.sample_surface(1500, seed=3) @ rot.T
    res = fit_points(pts, "balanced")
    p, cov, ang = align_shape_parameters(res, rot)
    assert ang < 0.02
    np.testing.assert_allclose(p, _truth(), atol=0.02)
    # the same solid described in a frame turned by 90 degrees about z (x -> y) relabels back to the truth
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    p2, cov2, ang2 = align_shape_parameters(res, rot @ turn)
    assert ang2 < 0.02
    # reference x' = true y, reference y' = true -x: (rx'+, rx'-, ry'+, ry'-) = (ry+, ry-, rx-, rx+)
    idx = [3, 2, 0, 1, 4, 5, 6, 7]
    np.testing.assert_array_equal(p2[idx], p)
    np.testing.assert_array_equal(cov2[np.ix_(idx, idx)], cov)


# ------------------------------------------------------------------ propagation into descriptors and libraries
def test_descriptor_std_matches_monte_carlo():
    from morpho.descriptors import pse_descriptor_std, pse_descriptors

    p = np.array([1.0, 0.8, 0.7, 0.6, 0.5, 0.45, 0.7, 1.2])
    std = np.r_[np.full(6, 0.01), 0.02, 0.02]
    rng = np.random.default_rng(0)
    a = rng.normal(size=(8, 8))
    corr = np.corrcoef(a @ a.T + 8 * np.eye(8))
    cov = corr * np.outer(std, std)
    lin = pse_descriptor_std(p[None, :], cov[None])
    draws = rng.multivariate_normal(p, cov, size=600)
    mc = pse_descriptors(draws, area_resolution=24)
    for k in ("flatness", "elongation", "sphericity"):
        ratio = lin[f"{k}_std"][0] / np.std(mc[k], ddof=1)
        assert 0.85 < ratio < 1.15, (k, ratio)
    # standard errors alone = a diagonal covariance
    d1 = pse_descriptor_std(p[None, :], std[None, :], sphericity=False)
    d2 = pse_descriptor_std(p[None, :], np.diag(std ** 2)[None], sphericity=False)
    np.testing.assert_allclose(d1["flatness_std"], d2["flatness_std"], rtol=1e-12)
    # an undetermined parameter that the descriptor depends on gives inf
    c = np.diag(std ** 2)
    c[0, 0] = np.inf
    assert np.isinf(pse_descriptor_std(p[None, :], c[None], sphericity=False)["elongation_std"][0])
    with pytest.raises(ValueError, match="shape_cov"):
        pse_descriptor_std(p[None, :], np.ones((1, 7)))
    t = pse_descriptors(p[None, :], shape_cov=cov[None])
    np.testing.assert_allclose(t["flatness_std"], lin["flatness_std"], rtol=1e-12)


def test_fit_uncertainty_reaches_batch_output_and_library(tmp_path):
    from morpho.batch import fit_batch, load_results
    from morpho.library import PARAM_NAMES, GrainLibrary

    rot = quaternion_to_matrix(Q)
    rng = np.random.default_rng(5)
    items = [SHAPE.sample_surface(800, seed=k) @ rot.T + k + 0.01 * rng.normal(size=(800, 3)) for k in range(3)]
    out = tmp_path / "fits.json"
    doc = fit_batch(items, preset="fast", output=out)
    on_disk = json.loads(out.read_text())
    for g, r in zip(on_disk["grains"], doc["grains"]):
        assert len(g["shape_std"]) == 8 and len(g["covariance"]) == 14
        assert g["shape_std"] == r["shape_std"]
    results, _ = load_results(out)
    assert results[0].covariance.shape == (14, 14) and np.all(np.isfinite(results[0].shape_std))
    lib = GrainLibrary.from_fit_results(str(out))
    std = lib.shape_std
    np.testing.assert_array_equal(std, np.array([g["shape_std"] for g in on_disk["grains"]]))
    d = lib.descriptors()
    for k in ("flatness_std", "elongation_std", "sphericity_std"):
        assert np.all(np.isfinite(d[k])) and np.all(d[k] > 0)
    assert "flatness_std" in lib.descriptors(surface_area=False)
    for ext in ("json", "parquet"):
        lib.save(tmp_path / f"lib.{ext}")
        back = GrainLibrary.load(tmp_path / f"lib.{ext}")
        np.testing.assert_array_equal(back.shape_std, std)
        np.testing.assert_array_equal(back.attributes["sphericity_std"], lib.attributes["sphericity_std"])
    assert [f"shape_std_{p}" for p in PARAM_NAMES][0] in lib.attributes
    # fits without uncertainty (older files) give a library without it
    for g in on_disk["grains"]:
        g.pop("covariance")
        g.pop("shape_std")
    assert GrainLibrary.from_fit_results(on_disk).shape_std is None
