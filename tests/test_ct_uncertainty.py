"""fit_ct(..., uncertainty="reimage"): error bars of CT grain fits calibrated against the truth (synthetic CT)."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho._reimage import check_uncertainty, estimate_imaging, render_occupancy
from morpho.ct import fit_ct
from morpho.fit import FitResult, align_shape_parameters
from morpho.transforms import quaternion_to_matrix

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import make_synthetic_ct  # noqa: E402

# (grain_scale, volume size, grains, seed): equivalent diameters about 7-14 and 11-25 voxels
VOLUMES = [(8.0, 72, 6, 31), (8.0, 72, 6, 32), (8.0, 72, 6, 33), (8.0, 72, 6, 34),
           (15.0, 100, 5, 12), (15.0, 100, 5, 14), (15.0, 100, 5, 15)]
# the slow variant: equivalent diameters about 8-19 and 13-34 voxels
VOLUMES_SLOW = [(11.0, 88, 6, 41), (11.0, 96, 6, 42), (11.0, 96, 6, 43), (11.0, 96, 6, 44),
                (20.0, 120, 4, 51), (20.0, 128, 4, 52), (20.0, 128, 4, 53), (20.0, 128, 4, 54)]
#: band of the pooled RMS z: inside the goal 0.6-1.7, and narrow enough that error bars 2x too small or too
#: large leave it (checked below for every group)
BAND = (0.65, 1.45)
SEGMENT = {"min_voxels": 8}


def _z_scores(vol, truth, uncertainty):
    """z = (fit - truth) / std of the grains fitted in the true frame (within 20 degrees), and the docs."""
    doc = fit_ct(vol, 1.0, segment_options=SEGMENT, uncertainty=uncertainty)
    z, status = [], []
    for g in doc["grains"]:
        res = FitResult.from_dict(g)
        t = min(truth["grains"], key=lambda tg: np.linalg.norm(np.asarray(tg["center"]) - res.center))
        shape = PolySuperellipsoid.from_dict(t["shape"])
        est, cov, ang = align_shape_parameters(res, np.asarray(t["rotation"]))
        status.append(g["extra"].get("reimage", {}).get("status"))
        if ang > np.radians(20) or status[-1] == "failed":
            continue
        z.append((est - np.r_[shape.radii, shape.eps1, shape.eps2]) / np.sqrt(np.diagonal(cov)))
    return np.array(z), doc, status


def _calibrate(volumes):
    out = {}
    for scale, size, n, seed in volumes:
        vol, truth = make_synthetic_ct.make_volume(size=size, n_grains=n, voxel_size=1.0, seed=seed,
                                                   grain_scale=scale, supersample=4)
        zb, _, _ = _z_scores(vol, truth, "asymptotic")
        za, doc, status = _z_scores(vol, truth, "reimage")
        d = out.setdefault(scale, {"before": [], "after": [], "status": [], "cpu": []})
        d["before"].append(zb)
        d["after"].append(za)
        d["status"] += status
        d["cpu"].append(doc["summary"]["uncertainty"]["cpu_s_per_grain_median"])
    return out


@pytest.fixture(scope="module")
def calibration():
    return _calibrate(VOLUMES)


def _rms(z):
    return float(np.sqrt(np.mean(np.square(z))))


def _check_calibration(calibration):
    for scale, d in calibration.items():
        za = np.concatenate(d["after"])
        zb = np.concatenate(d["before"])
        assert len(za) >= 6, (scale, len(za))
        # nearly every grain is calibrated (a failure says so and leaves its error bars undetermined)
        assert sum(s == "ok" for s in d["status"]) >= 0.75 * len(d["status"]), d["status"]
        for name, cols in (("radii", slice(0, 6)), ("exponents", slice(6, 8))):
            r = _rms(za[:, cols])
            lo, hi = BAND
            assert lo <= r <= hi, (scale, name, r)
            # a 2x miscalibration either way leaves the band (std x 2: z / 2; std x 0.5: z x 2)
            assert not lo <= _rms(za[:, cols] / 2.0) <= hi, (scale, name, r)
            assert not lo <= _rms(za[:, cols] * 2.0) <= hi, (scale, name, r)
            assert _rms(zb[:, cols]) > hi, (scale, name, _rms(zb[:, cols]))


def test_reimage_error_bars_hold_against_the_truth(calibration):
    """Pooled RMS z around the truth within BAND (inside 0.6-1.7) for radii and exponents at both resolutions;
    the same check fails for error bars 2x too small or too large, and for the asymptotic error bars."""
    _check_calibration(calibration)


@pytest.mark.slow
def test_reimage_error_bars_hold_at_more_resolutions():
    """The same at about 8-19 and 13-34 voxels per equivalent diameter (about 2 minutes on one core)."""
    _check_calibration(_calibrate(VOLUMES_SLOW))


def test_reimage_records_the_uncorrected_fit_and_the_cost():
    vol, truth = make_synthetic_ct.make_volume(size=60, n_grains=2, voxel_size=1e-5, seed=5, grain_scale=8.0,
                                               supersample=2)
    doc = fit_ct(vol, 1e-5, segment_options=SEGMENT, uncertainty="reimage", reimage_k=16)
    u = doc["summary"]["uncertainty"]
    assert u["method"] == "reimage" and u["k"] == 16 and u["cpu_s_per_grain_median"] > 0
    ok = [g for g in doc["grains"] if g["extra"]["reimage"]["status"] == "ok"]
    assert ok
    for g in ok:
        info = g["extra"]["reimage"]
        assert info["bias_corrected"] is True and info["k_used"] >= 8
        fitted = PolySuperellipsoid.from_dict(info["fitted_shape"])
        now = PolySuperellipsoid.from_dict(g["shape"])
        bias = np.asarray(info["bias"])
        np.testing.assert_allclose(np.r_[fitted.radii, fitted.eps1, fitted.eps2] - bias[:8],
                                   np.r_[now.radii, now.eps1, now.eps2], rtol=1e-9, atol=1e-15)
        # the imaging model of the generator: blur 0.7 voxel, noise 500, grey levels 8000 / 30000
        assert 0.45 < info["psf_sigma_vox"] < 0.95 and 350 < info["noise"] < 650
        assert abs(info["grey_pore"] - 8000) < 600 and abs(info["grey_grain"] - 30000) < 2500
        # lengths in the unit of the voxel size
        assert np.all(np.asarray(g["shape_std"][:6]) < 5e-6) and np.all(np.asarray(g["shape_std"][:6]) > 0)
        assert np.asarray(g["covariance"]).shape == (14, 14)
    json.dumps(doc, allow_nan=False)
    # a library built from the fits carries the calibrated error bars, and its descriptor errors follow them
    from morpho.descriptors import pse_descriptor_std
    from morpho.library import GrainLibrary

    lib = GrainLibrary.from_fit_results(doc)
    conv = [g for g in doc["grains"] if g["converged"]]
    np.testing.assert_allclose(lib.shape_std, np.array([g["shape_std"][:8] for g in conv]), rtol=1e-12)
    params = np.array([np.r_[PolySuperellipsoid.from_dict(g["shape"]).radii, g["shape"]["eps1"], g["shape"]["eps2"]]
                       for g in conv])
    cov = np.array([np.asarray(g["covariance"], dtype=float)[:8, :8] for g in conv])
    want = pse_descriptor_std(params, cov)
    table = lib.descriptors()
    np.testing.assert_allclose(np.asarray(table["flatness_std"]), want["flatness_std"], rtol=1e-6)
    for g in conv:
        if g["extra"]["reimage"]["status"] == "ok":
            asym = np.asarray(g["extra"]["reimage"]["asymptotic_shape_std"])
            assert np.all(np.asarray(g["shape_std"][:8]) > asym)  # the calibrated bars are the wider ones


def test_reimage_output_file_and_workers(tmp_path):
    """With ``output`` the written batch JSON holds the calibrated results; two workers give the same numbers."""
    vol, _ = make_synthetic_ct.make_volume(size=56, n_grains=2, voxel_size=1.0, seed=5, grain_scale=7.0,
                                           supersample=2)
    out = tmp_path / "fit.json"
    doc = fit_ct(vol, 1.0, segment_options=SEGMENT, uncertainty="reimage", reimage_k=8, output=str(out))
    disk = json.loads(out.read_text())
    assert disk["summary"]["uncertainty"]["k"] == 8
    assert [g["shape_std"] for g in disk["grains"]] == [g["shape_std"] for g in doc["grains"]]
    assert not (tmp_path / "fit.json.partial.jsonl").exists()
    doc2 = fit_ct(vol, 1.0, segment_options=SEGMENT, uncertainty="reimage", reimage_k=8, workers=2)
    for a, b in zip(doc["grains"], doc2["grains"]):
        np.testing.assert_allclose(np.asarray(a["shape_std"], dtype=float), np.asarray(b["shape_std"], dtype=float),
                                   rtol=1e-9)


def test_default_uncertainty_leaves_the_fit_alone():
    vol, _ = make_synthetic_ct.make_volume(size=40, n_grains=1, voxel_size=1.0, seed=3, grain_scale=7.0,
                                           supersample=2)
    doc = fit_ct(vol, 1.0, segment_options=SEGMENT)
    assert "uncertainty" not in doc["summary"]
    assert all("reimage" not in g["extra"] for g in doc["grains"])


def test_render_occupancy_is_the_supersampled_indicator():
    shape = PolySuperellipsoid([4.0, 3.0, 3.5, 2.5, 3.0, 2.0], 0.6, 1.3)
    rot = quaternion_to_matrix(np.array([0.9, 0.2, -0.3, 0.1]) / np.linalg.norm([0.9, 0.2, -0.3, 0.1]))
    c = np.array([10.3, 9.8, 10.1])
    occ = render_occupancy(shape, rot, c, (21, 21, 21), np.zeros(3), 1.0, 4)
    assert occ.min() >= 0 and occ.max() <= 1
    assert abs(occ.sum() / shape.volume - 1.0) < 0.02
    # brute force: 4^3 samples in every voxel (the generator's rendering)
    offs = (np.arange(4) + 0.5) / 4 - 0.5
    sub = np.stack(np.meshgrid(offs, offs, offs, indexing="ij"), -1).reshape(-1, 3)
    idx = np.stack(np.meshgrid(*[np.arange(21)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = (idx[:, None, :] + sub[None]).reshape(-1, 3)
    ref = shape.contains((pts - c) @ rot).reshape(len(idx), -1).mean(axis=1).reshape(21, 21, 21)
    assert np.abs(occ - ref).max() <= 2.0 / 64 and np.abs(occ - ref).mean() < 1e-3


def test_estimate_imaging_recovers_blur_noise_and_levels():
    from scipy import ndimage as ndi

    shape = PolySuperellipsoid([8.0, 7.0, 7.5, 6.5, 7.0, 6.0], 0.8, 1.1)
    rot = np.eye(3)
    c = np.array([17.2, 16.9, 17.4])
    occ = render_occupancy(shape, rot, c, (35, 35, 35), np.zeros(3), 1.0, 4)
    rng = np.random.default_rng(0)
    for sigma in (0.5, 1.2):
        raw = 1000.0 + 4000.0 * ndi.gaussian_filter(occ, sigma) + rng.normal(0, 100.0, occ.shape)
        res = FitResult(shape=shape, center=c, rotation=rot, quaternion=np.array([1.0, 0, 0, 0]), centroid=c,
                        principal_rotation=rot, principal_quaternion=np.array([1.0, 0, 0, 0]), cost=0.0, rms=0.0,
                        p95=0.0, converged=True, termination="", iterations=0, time=0.0, n_points=0)
        im = estimate_imaging(raw, res, np.zeros(3), 1.0)
        assert abs(im["psf_sigma"] - sigma) < 0.1, im
        assert abs(im["noise"] / 100.0 - 1.0) < 0.15, im
        assert abs(im["pore"] - 1000.0) < 30 and abs(im["grain"] - 5000.0) < 60, im


def test_failed_reimage_leaves_the_error_bars_undetermined():
    """Too few usable refits: the fit is kept, flagged, and its error bars are infinite (None in JSON), never the
    asymptotic ones that are far too small for CT."""
    from morpho._reimage import _corrected_result

    shape = PolySuperellipsoid([5.0, 4.0, 4.5, 3.5, 4.0, 3.0], 1.0, 1.05)
    rot, c = np.eye(3), np.zeros(3)
    res = FitResult(shape=shape, center=c, rotation=rot, quaternion=np.array([1.0, 0, 0, 0]), centroid=c,
                    principal_rotation=rot, principal_quaternion=np.array([1.0, 0, 0, 0]), cost=0.0, rms=0.0,
                    p95=0.0, converged=True, termination="", iterations=0, time=0.0, n_points=0,
                    covariance=np.eye(14) * 1e-6, shape_std=np.full(8, 1e-3))
    boot = {"covariance": None, "n_ok": 3, "n_frame_miss": 29, "n_lost": 0, "estimator": "failed"}
    imaging = {"psf_sigma": 0.7, "noise": 500.0, "pore": 8000.0, "grain": 30000.0, "rms_misfit": 600.0}
    out = _corrected_result(res, boot, 32, imaging, 19000.0, 0.1, 0.1)
    assert out.extra["reimage"]["status"] == "failed" and out.extra["reimage"]["bias_corrected"] is False
    assert np.all(np.isinf(out.shape_std)) and out.shape is shape
    assert out.extra["reimage"]["asymptotic_shape_std"] == [1e-3] * 8
    d = json.loads(json.dumps(out.to_dict(), allow_nan=False))
    assert d["shape_std"] == [None] * 8
    assert np.all(np.isinf(FitResult.from_dict(d).shape_std))


def test_bad_uncertainty_options():
    with pytest.raises(ValueError, match="uncertainty"):
        check_uncertainty("bootstrap", 32)
    with pytest.raises(ValueError, match="reimage_k"):
        check_uncertainty("reimage", 2)
    with pytest.raises(TypeError, match="reimage_k"):
        check_uncertainty("reimage", 8.5)
    vol = np.zeros((20, 20, 20), dtype=np.uint16)
    with pytest.raises(ValueError, match="uncertainty"):
        fit_ct(vol, 1.0, uncertainty="exact")


def test_cli_reimage_option(tmp_path):
    from morpho.cli import main
    from morpho.ct import save_volume

    vol, _ = make_synthetic_ct.make_volume(size=40, n_grains=1, voxel_size=1.0, seed=3, grain_scale=7.0,
                                           supersample=2)
    path = tmp_path / "v.npy"
    save_volume(path, vol)
    out = tmp_path / "fit.json"
    rc = main(["fit", str(path), "--ct", "--voxel-size", "1", "--min-voxels", "8", "--uncertainty", "reimage",
               "--reimage-k", "8", "-o", str(out), "--no-progress"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["summary"]["uncertainty"]["k"] == 8
    assert doc["grains"][0]["extra"]["reimage"]["k"] == 8
    # not a CT run: refused with an error naming the option
    assert main(["fit", str(path), "-o", str(tmp_path / "x.json"), "--uncertainty", "reimage"]) == 1
    assert not (tmp_path / "x.json").exists()
