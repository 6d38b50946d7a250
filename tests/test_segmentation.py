"""CT segmentation (:mod:`morpho.segmentation`): label images are recognised and greyscale scans (windowed uint8
with half zeros included) segmented at the midpoint threshold; a masked field of view is found and its grains kept;
bad or overflowing voxel sizes are clear errors, and label ids up to 2**31 are renumbered, not a MemoryError."""
import json
import time

import numpy as np
import pytest
from scipy import ndimage as ndi

from morpho import cli as morpho_cli
from morpho.cli import build_parser
from morpho.ct import field_of_view_mask, is_label_image, load_volume, save_volume, segment
from morpho.descriptors import voxel_descriptors

from _morpho_helpers import balls, run_morpho


@pytest.fixture(scope="module")
def synthetic(repo_root):
    folder = repo_root / "data" / "synthetic_ct"
    return load_volume(folder / "volume.tif"), json.loads((folder / "truth.json").read_text())


def _window_uint8(vol, lo=8000.0, hi=30000.0):
    """A scan windowed to uint8 as a viewer exports it: the pores (grey ~8000) clipped to 0 (about half the voxels)."""
    return np.clip((vol.astype(np.float64) - lo) / (hi - lo) * 255, 0, 255).round().astype(np.uint8)


def _cylinder_mask(shape, frac=0.45):
    """Outside a cylinder along axis 0: the masked field of view of a micro-CT reconstruction."""
    n = shape[1]
    y, x = np.mgrid[:shape[1], :shape[2]] - (n - 1) / 2
    return np.broadcast_to((x ** 2 + y ** 2) > (frac * n) ** 2, shape)



def _argparse_error(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        morpho_cli.main([str(a) for a in argv])
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_windowed_uint8_scan_with_half_zeros_is_greyscale_and_segments_like_the_scan(synthetic):
    vol, truth = synthetic
    u8 = _window_uint8(vol)
    assert np.mean(u8 == 0) > 0.4  # the old rule (integer dtype, > 20% zeros) took it as labels: "fitted 1 of 1"
    flag, why = is_label_image(u8, return_reason=True)
    assert not flag and "grey ramps" in why
    grains = segment(u8, voxel_size=truth["voxel_size"])
    assert len(grains) == len(truth["grains"])
    ref = segment(vol, voxel_size=truth["voxel_size"])
    # the same grains as from the uint16 scan, to a few per cent in voxel volume
    for g in grains:
        r = min(ref, key=lambda h: np.linalg.norm(h.centroid - g.centroid))
        assert np.linalg.norm(r.centroid - g.centroid) < 0.5 * truth["voxel_size"]
        assert g.voxel_volume == pytest.approx(r.voxel_volume, rel=0.05)


def test_default_threshold_is_the_midpoint_the_help_names(synthetic):
    vol, truth = synthetic
    u8 = _window_uint8(vol)
    default = segment(u8, voxel_size=1.0)
    midpoint = segment(u8, voxel_size=1.0, threshold="midpoint")
    assert [g.n_voxels for g in default] == [g.n_voxels for g in midpoint] and len(default) == len(truth["grains"])
    fit = next(a for a in build_parser()._subparsers._group_actions[0].choices["fit"]._actions
               if "--threshold" in a.option_strings)
    assert "'midpoint' (default" in fit.help


@pytest.mark.parametrize("kind", ["balls", "balls_uint16_huge_ids", "tessellation", "watershed_of_scan"])
def test_label_images_are_recognised(kind, synthetic):
    if kind == "balls":
        lab = balls()
    elif kind == "balls_uint16_huge_ids":
        lab = balls(ids=(65535, 7), dtype=np.uint16)
    elif kind == "tessellation":
        # every voxel in a grain (no background), ids shuffled: not "mostly zeros" at all
        rng = np.random.default_rng(0)
        seeds = rng.integers(0, 40, (150, 3))
        mk = np.zeros((40, 40, 40), np.int32)
        mk[tuple(seeds.T)] = rng.permutation(np.arange(1, 151))
        _, ind = ndi.distance_transform_edt(mk == 0, return_indices=True)
        lab = mk[tuple(ind)]
    else:
        _, lab = segment(synthetic[0], voxel_size=1.0, return_labels=True)
    flag, why = is_label_image(lab, return_reason=True)
    assert flag, why
    # the default of segment follows the recognition
    auto = segment(lab, voxel_size=1.0, min_voxels=20)
    forced = segment(lab, voxel_size=1.0, min_voxels=20, labelled=True)
    assert [g.label for g in auto] == [g.label for g in forced] and len(auto) >= 2


@pytest.mark.parametrize("kind", ["uint16_scan", "float_scan", "binary", "constant"])
def test_non_label_volumes_are_greyscale(kind, synthetic):
    vol = {"uint16_scan": synthetic[0], "float_scan": synthetic[0].astype(np.float32),
           "binary": (synthetic[0] > 19000).astype(np.uint8), "constant": np.zeros((8, 8, 8), np.int32)}[kind]
    assert not is_label_image(vol)


def test_field_of_view_mask_is_found_and_a_clipped_phase_is_not(synthetic):
    vol, _ = synthetic
    cyl = _cylinder_mask(vol.shape)
    masked = np.where(cyl, 0, vol).astype(vol.dtype)
    found = field_of_view_mask(masked)
    assert found is not None and np.array_equal(found, cyl)
    assert field_of_view_mask(vol) is None
    assert field_of_view_mask(_window_uint8(vol)) is None  # zeros there are the pores, clipped by the window


def test_masked_scan_keeps_the_grains_inside_the_field_of_view(synthetic):
    vol, truth = synthetic
    vs = truth["voxel_size"]
    cyl = _cylinder_mask(vol.shape, frac=0.36)
    masked = np.where(cyl, 0, vol).astype(vol.dtype)
    assert np.mean(masked == 0) > 0.2
    full = segment(vol, voxel_size=vs)
    grains = segment(masked, voxel_size=vs)  # before: taken as labels, one "grain" of every non-zero voxel
    # the grains of the full scan that lie wholly inside the field of view (one voxel of margin), no others
    near_mask = ndi.binary_dilation(cyl, iterations=2)
    inside = [g for g in full if not near_mask[tuple(np.argwhere(g.mask).T + (g.origin / vs).round().astype(int)[:, None])].any()]
    assert 0 < len(inside) < len(full)
    assert len(grains) >= len(inside)
    for g in inside:
        h = min(grains, key=lambda x: np.linalg.norm(x.centroid - g.centroid))
        assert np.linalg.norm(h.centroid - g.centroid) < 0.5 * vs
        assert h.voxel_volume == pytest.approx(g.voxel_volume, rel=0.02)
    # and no grain is cut by the mask
    for h in grains:
        idx = np.argwhere(h.mask) + (h.origin / vs).round().astype(int)
        assert not cyl[tuple(idx.T)].any()


def test_masked_snow_scan_finds_its_grains(shared_data):
    vol = load_volume(shared_data / "ct" / "snow.tif")
    cyl = _cylinder_mask(vol.shape)
    masked = np.where(cyl, 0, vol).astype(vol.dtype)
    assert not is_label_image(masked)  # before: labelled, then "no grains found"
    t0 = time.perf_counter()
    grains = segment(masked, voxel_size=1.0)
    full = segment(vol, voxel_size=1.0)
    assert time.perf_counter() - t0 < 60
    assert 60 <= len(grains) < len(full)
    cen = np.array([g.centroid for g in full])
    vox = np.array([g.n_voxels for g in full])
    same = 0
    for g in grains:
        k = int(np.argmin(np.linalg.norm(cen - g.centroid, axis=1)))
        same += np.linalg.norm(cen[k] - g.centroid) < 0.5 and abs(g.n_voxels / vox[k] - 1) < 0.05
        idx = np.argwhere(g.mask) + np.round(g.origin).astype(int)
        assert not cyl[tuple(idx.T)].any()
    assert same >= 0.9 * len(grains)  # the watershed may split a few grains differently


def test_cli_labelled_and_greyscale_flags(tmp_path, capsys, synthetic):
    lab = tmp_path / "balls.tif"
    save_volume(lab, balls())
    grey = tmp_path / "u8.tif"
    save_volume(grey, _window_uint8(synthetic[0]))
    code, out, _ = run_morpho(["describe", lab, "--voxel-size", "1e-5"], capsys)
    assert code == 0 and "read as a label image" in out and "2 grains" in out
    code, out, _ = run_morpho(["describe", grey, "--voxel-size", "1e-5"], capsys)
    assert code == 0 and "read as grey values" in out and "7 grains" in out
    small = tmp_path / "u8_crop.tif"  # a crop: every grey value taken as a grain is a lot of grains
    save_volume(small, _window_uint8(synthetic[0])[:16, :16, :16])
    code, out, _ = run_morpho(["describe", small, "--voxel-size", "1e-5", "--labelled"], capsys)
    assert code == 0 and "read as a label image (labelled=True)" in out
    code, out, _ = run_morpho(["describe", lab, "--voxel-size", "1e-5", "--greyscale"], capsys)
    assert code == 0 and "read as grey values" in out
    code, _, err = run_morpho(["fit", lab, "--ct", "--voxel-size", "1e-5", "--labelled", "--threshold", "otsu",
                         "-o", tmp_path / "x.json"], capsys)
    assert code == 1 and "a --labelled volume is not thresholded" in err
    assert "--greyscale" in _argparse_error(["fit", lab, "--ct", "--voxel-size", "1", "--labelled", "--greyscale",
                                             "-o", tmp_path / "x.json"], capsys)


@pytest.mark.parametrize("value", ["-1", "-1e-5", "-.5", "0", "nan", "inf", "-inf", "x"])
def test_bad_voxel_size_is_a_clear_error(value, tmp_path, capsys):
    err = _argparse_error(["fit", "v.tif", "--ct", "--voxel-size", value, "-o", tmp_path / "x.json"], capsys)
    assert "voxel size must be" in err and value in err and "expected one argument" not in err
    err = _argparse_error(["describe", "v.tif", "--voxel-size", value], capsys)
    assert "voxel size must be" in err


def test_overflowing_voxel_size_names_the_product(tmp_path, capsys):
    vol = tmp_path / "balls.tif"
    save_volume(vol, balls())
    code, _, err = run_morpho(["fit", vol, "--ct", "--voxel-size", "1e300", "-o", tmp_path / "x.json"], capsys)
    assert code == 1 and "voxel_size**3" in err and "overflows" in err  # before: OverflowError traceback
    with pytest.raises(ValueError, match=r"voxel_size\*\*3 \(the voxel volume\) underflows"):
        segment(balls(), voxel_size=1e-300)
    with pytest.raises(ValueError, match="float32 range"):
        segment(balls(), voxel_size=1e60)
    code, _, err = run_morpho(["fit", vol, "--ct", "--voxel-size", "1e300", "--units", "nm", "-o", tmp_path / "x.json"],
                        capsys)
    assert code == 1 and "voxel_size" in err


def test_label_id_two_to_the_31_is_renumbered(tmp_path, capsys):
    big = 2 ** 31
    lab = balls(ids=(5, big), dtype=np.uint32)
    p = tmp_path / "big.tif"
    save_volume(p, lab)
    t = voxel_descriptors(lab, voxel_size=1e-5)  # before: MemoryError (find_objects sized by the largest id)
    assert sorted(t["label"].tolist()) == [5, big]
    code, out, err = run_morpho(["describe", p, "--voxel-size", "1e-5"], capsys)
    assert code == 0 and "2 grains" in out, err
    grains, labels = segment(lab, voxel_size=1e-5, min_voxels=20, return_labels=True)
    assert sorted(g.label for g in grains) == [5, big]
    assert labels.dtype == np.int64 and set(np.unique(labels).tolist()) == {0, 5, big}
    out = tmp_path / "big.json"
    code, _, err = run_morpho(["fit", p, "--ct", "--voxel-size", "1e-5", "--min-voxels", "20", "--preset", "fast",
                         "--no-progress", "-o", out], capsys)
    assert code == 0, err
    assert sorted(g["grain_id"] for g in json.loads(out.read_text())["grains"]) == [5, big]
