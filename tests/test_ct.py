"""Tests of morpho.ct: loading, segmentation, surface extraction, the shipped synthetic volume, the snow scan; the
units of ``--ct`` fits (``--units``, ``--scale``, the voxel size's unit) and ``morpho describe`` of greyscale
scans."""
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho.ct import extract_grain, fit_ct, load_volume, midpoint_threshold, save_volume, segment
from morpho.descriptors import volume_descriptors
from morpho.fit import fit_points, solid_iou

from _morpho_helpers import balls, run_morpho


@pytest.fixture(scope="module")
def synthetic(repo_root):
    folder = repo_root / "data" / "synthetic_ct"
    vol = load_volume(folder / "volume.tif")
    truth = json.loads((folder / "truth.json").read_text())
    return vol, truth


def _match(truth, point):
    return min(truth["grains"], key=lambda g: np.linalg.norm(np.array(g["center"]) - point))


def _assert_same_json(a, b, path="truth", rel=1e-12):
    """Structure, strings, integers and booleans exact; floats (results of library maths) to ``rel``."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), path
        for k in a:
            _assert_same_json(a[k], b[k], f"{path}.{k}", rel)
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same_json(x, y, f"{path}[{i}]", rel)
    elif isinstance(a, float) or isinstance(b, float):
        assert not isinstance(a, bool) and not isinstance(b, bool), path
        assert b == pytest.approx(a, rel=rel, abs=1e-300), path
    else:
        assert a == b and type(a) is type(b), path


def test_synthetic_volume_is_what_the_generator_makes(synthetic, tmp_path):
    # The generator uses library maths (numpy powers inside PolySuperellipsoid.contains, scipy's Gaussian filter
    # and beta functions), whose last bits may change between numpy/scipy releases: the grain table is compared to
    # 1e-12 relative, and the grey values up to the few voxels that a sub-voxel sample on the very surface of a
    # grain (1/64 of a voxel's partial volume, ~350 grey levels before the blur) or a rounding at .5 can move.
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import make_synthetic_ct
    vol, truth = synthetic
    v2, t2 = make_synthetic_ct.make_volume()
    assert vol.dtype == np.uint16 and vol.shape == v2.shape
    diff = np.abs(vol.astype(np.int64) - v2.astype(np.int64))
    assert diff.max() <= 400
    assert np.count_nonzero(diff > 1) <= 1e-3 * diff.size
    assert np.count_nonzero(diff) <= 1e-2 * diff.size
    _assert_same_json(json.loads(json.dumps(truth["grains"])), t2["grains"])
    assert [g["id"] for g in t2["grains"]] == list(range(len(truth["grains"])))


def test_json_comparison_tolerates_last_bit_only():
    a = {"id": 3, "volume": 9.042659163781955e-13, "shape": {"type": "PolySuperellipsoid", "radii": [1.0, 2.0]}}
    _assert_same_json(a, {"id": 3, "volume": 9.042659163781954e-13,
                          "shape": {"type": "PolySuperellipsoid", "radii": [1.0, 2.0]}})
    for bad in ({**a, "id": 4}, {**a, "volume": 9.05e-13}, {**a, "shape": {"type": "X", "radii": [1.0, 2.0]}},
                {**a, "shape": {"type": "PolySuperellipsoid", "radii": [1.0]}}):
        with pytest.raises(AssertionError):
            _assert_same_json(a, bad)


def test_segment_synthetic_and_fit_against_truth(synthetic):
    vol, truth = synthetic
    vs = truth["voxel_size"]
    grains = segment(vol, voxel_size=vs)
    assert len(grains) == len(truth["grains"])
    ious = []
    for g in grains:
        assert g.points.shape[1] == 3 and len(g.points) > 100
        assert g.voxel_volume == pytest.approx(g.n_voxels * vs ** 3)
        # the sub-voxel surface and the voxel count agree
        assert g.mesh_volume == pytest.approx(g.voxel_volume, rel=0.08)
        t = _match(truth, g.centroid)
        shape = PolySuperellipsoid.from_dict(t["shape"])
        res = fit_points(g.points, "balanced", reference=g)
        assert abs(res.volume_error) < 0.05
        ious.append(solid_iou(res, (shape, np.array(t["rotation"]), np.array(t["center"]))))
    # the scan's own blur (0.7 voxel) shrinks these small grains by 5-10% in volume
    assert np.median(ious) > 0.88


def test_fit_ct_convenience(synthetic):
    vol, truth = synthetic
    doc = fit_ct(vol, voxel_size=truth["voxel_size"], preset="fast")
    assert doc["format"] == "morpho-fit-results"
    assert doc["summary"]["n_fitted"] == len(truth["grains"]) and not doc["failures"]
    assert all(g["iou"] is not None and g["volume_error"] is not None for g in doc["grains"])


def test_labelled_volume_and_boundary_and_specks():
    lab = np.zeros((40, 40, 40), dtype=np.int32)
    z, y, x = np.mgrid[:40, :40, :40]
    lab[(z - 20) ** 2 + (y - 20) ** 2 + (x - 12) ** 2 <= 36] = 1   # interior ball
    lab[(z - 20) ** 2 + (y - 20) ** 2 + (x - 28) ** 2 <= 36] = 2   # touching neighbour region
    lab[(z - 2) ** 2 + (y - 20) ** 2 + (x - 20) ** 2 <= 16] = 3    # cut by the boundary
    lab[30, 30, 30] = 4                                               # speck
    grains = segment(lab, voxel_size=0.5, labelled=True, min_voxels=20)
    assert sorted(g.label for g in grains) == [1, 2]
    g = grains[0]
    r = 6 * 0.5
    assert g.mesh_volume == pytest.approx(4 / 3 * np.pi * r ** 3, rel=0.1)
    assert np.allclose(np.linalg.norm(g.points - g.points.mean(0), axis=1), r, atol=0.5)


def test_extract_grain_rejects_empty_and_one_voxel_labels():
    lab = np.zeros((10, 10, 10), dtype=np.int32)
    lab[5, 5, 5] = 7
    with pytest.raises(ValueError, match="empty"):
        extract_grain(lab, 3)
    with pytest.raises(ValueError, match="1 voxel"):
        extract_grain(lab, 7)


def test_segment_bad_input():
    with pytest.raises(ValueError, match="3-D"):
        segment(np.zeros((10, 10)))
    with pytest.raises(ValueError, match="NaN"):
        segment(np.full((10, 10, 10), np.nan))
    with pytest.raises(ValueError, match="voxel_size"):
        segment(np.zeros((10, 10, 10)), voxel_size=-1)
    with pytest.raises(ValueError, match="above the threshold"):
        segment(np.zeros((10, 10, 10)), threshold=1.0)


def test_midpoint_threshold_between_phases():
    rng = np.random.default_rng(0)
    v = np.where(rng.random((30, 30, 30)) < 0.1, 30000.0, 8000.0) + rng.normal(0, 300, (30, 30, 30))
    assert midpoint_threshold(v) == pytest.approx(19000, abs=400)


@pytest.mark.parametrize("ext", [".tif", ".npy", ".npz"])
def test_volume_roundtrip(tmp_path, ext):
    v = np.random.default_rng(1).integers(0, 60000, (5, 6, 7)).astype(np.uint16)
    p = tmp_path / f"v{ext}"
    save_volume(p, v)
    np.testing.assert_array_equal(load_volume(p), v)
    with pytest.raises(FileNotFoundError):
        load_volume(tmp_path / "missing.tif")
    with pytest.raises(ValueError, match="format"):
        load_volume(__file__)


def test_snow_scan_segments_about_180_interior_grains(shared_data):
    vol = load_volume(shared_data / "ct" / "snow.tif")
    grains = segment(vol, voxel_size=1.0)
    assert 150 <= len(grains) <= 220
    assert min(g.n_voxels for g in grains) >= 150
    # a few fits: the volume error is small
    errs = [fit_points(g.points, "fast", reference=g).volume_error for g in grains[:15]]
    assert np.median(np.abs(errs)) < 0.08



def test_units_apply_to_ct_and_the_library_is_in_metres(tmp_path, capsys, synthetic, repo_root):
    vol, truth = synthetic
    out = tmp_path / "fit.json"
    code, text, err = run_morpho(["fit", repo_root / "data" / "synthetic_ct" / "volume.tif", "--ct", "--voxel-size", "10",
                            "--units", "um", "--preset", "fast", "--no-progress", "-o", out], capsys)
    assert code == 0, err
    assert "volume.tif: read as grey values" in text and "--labelled to override" in text
    doc = json.loads(out.read_text())
    conv = doc["summary"]["settings"]["unit_conversion"]
    assert conv["units_input"] == "um" and conv["length_unit"] == "m"
    assert conv["unit_factor"] == pytest.approx(1e-6) and conv["voxel_size_m"] == pytest.approx(1e-5)
    assert doc["summary"]["n_fitted"] == len(truth["grains"])
    for g in doc["grains"]:
        t = min(truth["grains"], key=lambda x: np.linalg.norm(np.array(x["center"]) - g["center"]))
        assert np.linalg.norm(np.array(t["center"]) - g["center"]) < 2e-5  # metres (was 1e6 times larger)
        assert max(g["shape"]["radii"]) == pytest.approx(max(t["shape"]["radii"]), rel=0.2)
    lib = tmp_path / "lib.json"
    code, _, err = run_morpho(["library", "--from-fits", out, "-o", lib], capsys)
    assert code == 0, err
    from morpho.library import GrainLibrary
    d = GrainLibrary.load(lib).descriptors()["equivalent_diameter"]
    d_true = np.sort([(6 * g["volume"] / np.pi) ** (1 / 3) for g in truth["grains"]])
    assert len(d) >= len(d_true) - 1
    assert 0.8 * d_true.min() < d.min() and d.max() < 1.2 * d_true.max() and d.max() < 1e-3  # ~0.1 mm, not 109 m


def test_scale_applies_to_ct(tmp_path, capsys):
    vol = tmp_path / "balls.tif"
    save_volume(vol, balls())
    radii = {}
    for scale in ("1", "1000"):
        out = tmp_path / f"s{scale}.json"
        code, _, err = run_morpho(["fit", vol, "--ct", "--voxel-size", "10", "--units", "um", "--scale", scale,
                             "--min-voxels", "20", "--preset", "fast", "--no-progress", "-o", out], capsys)
        assert code == 0, err
        doc = json.loads(out.read_text())
        assert doc["summary"]["settings"]["unit_conversion"]["scale"] == float(scale)
        radii[scale] = np.array([g["shape"]["radii"] for g in doc["grains"]])
    assert radii["1"].max() == pytest.approx(6e-5, rel=0.15)  # the 6-voxel ball at 10 um
    np.testing.assert_allclose(radii["1000"], 1000 * radii["1"], rtol=1e-3)


def test_fit_ct_takes_the_unit_of_the_voxel_size():
    from morpho.ct import fit_ct

    opts = {"preset": "fast", "segment_options": {"min_voxels": 20}}
    doc = fit_ct(balls(), voxel_size=10, units="um", **opts)
    s = doc["summary"]["settings"]
    assert s["units"] == "um" and s["unit_factor"] == pytest.approx(1e-6) and s["length_unit"] == "m"
    assert s["voxel_size"] == pytest.approx(1e-5)
    ref = fit_ct(balls(), voxel_size=1e-5, **opts)
    np.testing.assert_allclose([g["shape"]["radii"] for g in doc["grains"]],
                               [g["shape"]["radii"] for g in ref["grains"]], rtol=1e-6)
    with pytest.raises(ValueError, match="unknown length unit"):
        fit_ct(balls(), voxel_size=10, units="furlong", **opts)


def test_describe_greyscale_scan_segments_it(tmp_path, capsys, synthetic):
    vol, truth = synthetic
    p = tmp_path / "scan.tif"
    save_volume(p, vol)
    code, out, err = run_morpho(["describe", p, "--voxel-size", "1e-5", "-o", tmp_path / "d.csv"], capsys)
    assert code == 0, err
    assert f"{len(truth['grains'])} grains" in out  # before: "2340 grains", one per grey value
    table, info = volume_descriptors(vol, voxel_size=1e-5, return_info=True)
    assert not info["labelled"] and len(table) == len(truth["grains"])
    d_true = np.sort([(6 * g["volume"] / np.pi) ** (1 / 3) for g in truth["grains"]])
    np.testing.assert_allclose(np.sort(table["equivalent_diameter"]), d_true, rtol=0.1)


def test_describe_snow_scan_in_bounded_time(shared_data, tmp_path):
    # in a subprocess with a timeout: before the fix it treated the 28000 grey values as grains for minutes
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "morpho", "describe", str(shared_data / "ct" / "snow.tif"),
                          "-o", str(tmp_path / "snow.csv")], capture_output=True, text=True, timeout=90,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr
    n = int(res.stdout.split(" grains")[0].split()[-1])
    assert 150 <= n <= 220 and time.perf_counter() - t0 < 90
