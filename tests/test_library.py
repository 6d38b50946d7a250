"""Tests of morpho.library.GrainLibrary: storage round trips, generation, fit results, resampling, matching."""
import json

import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho.library import OTTAWA_20_30, GrainLibrary, SieveCurve
from morpho.transforms import quaternion_to_matrix, random_quaternions

HAMBURG = "hamburg-0000004_rows1-174.csv"


@pytest.fixture
def posed_library():
    lib = GrainLibrary.from_distribution(12, seed=5, size=(1e-3, 2e-3))
    return lib.with_grid_poses(seed=7)


@pytest.mark.parametrize("ext", ["json", "parquet"])
def test_round_trip_is_bit_exact(tmp_path, posed_library, ext):
    lib = GrainLibrary(posed_library.params, 2650.0, posed_library.positions, posed_library.quaternions,
                       [f"g{i}" for i in range(12)], ["src"] * 12, {"rms": np.linspace(0, 1, 12) / 3},
                       {"note": "test"})
    path = tmp_path / f"lib.{ext}"
    lib.save(path)
    back = GrainLibrary.load(path)
    assert back == lib
    assert back.params.tobytes() == lib.params.tobytes()
    assert back.positions.tobytes() == lib.positions.tobytes()
    assert back.quaternions.tobytes() == lib.quaternions.tobytes()
    assert back.attributes["rms"].tobytes() == lib.attributes["rms"].tobytes()
    assert back.grain_ids == lib.grain_ids and back.metadata == {"note": "test"}
    assert not list(tmp_path.glob(".tmp_*"))  # atomic write leaves no temporary file


def test_round_trip_without_poses(tmp_path):
    lib = GrainLibrary.from_distribution(5, seed=1)
    lib.save(tmp_path / "a.json")
    back = GrainLibrary.load(tmp_path / "a.json")
    assert not back.has_poses and back.params.tobytes() == lib.params.tobytes()


def test_access_and_validation(posed_library):
    lib = posed_library
    assert len(lib) == 12 and isinstance(lib[0], PolySuperellipsoid)
    assert len(lib.shapes) == 12 and [s for s in lib][3] == lib[3]
    assert len(lib[2:5]) == 3 and lib[2:5].positions.shape == (3, 3)
    assert lib.params.shape == (12, 8) and lib.density == 2650.0
    with pytest.raises(ValueError):
        lib.params[0, 0] = 1.0
    with pytest.raises(ValueError):
        GrainLibrary(np.ones((3, 7)))
    with pytest.raises(ValueError):
        GrainLibrary(np.ones((2, 8)), positions=np.zeros((2, 3)))
    with pytest.raises(ValueError):
        GrainLibrary(np.ones((2, 8)), density=-1.0)
    with pytest.raises(FileNotFoundError):
        GrainLibrary.load("/nonexistent/lib.json")
    with pytest.raises(ValueError):
        GrainLibrary.load(__file__)  # an existing file of an unknown type


def test_mass_properties_and_frames(posed_library):
    lib = posed_library
    mp = lib.mass_properties()
    for i in (0, 5):
        ref = lib[i].mass_properties(lib.density)
        assert mp["mass"][i] == pytest.approx(ref.mass, rel=1e-13)
        np.testing.assert_allclose(mp["principal_moments"][i], ref.principal_moments, rtol=1e-12)
    # geometric centre = mass centre - R(q) centroid, and the principal world frame diagonalises the inertia
    R = quaternion_to_matrix(lib.quaternions)
    gc = lib.geometric_centers()
    np.testing.assert_allclose(gc + np.einsum("nij,nj->ni", R, mp["centroid"]), lib.positions, atol=1e-15)
    Rp = quaternion_to_matrix(lib.principal_quaternions_world())
    Iw = np.einsum("nij,njk,nlk->nil", R, mp["inertia"], R)
    D = np.einsum("nji,njk,nkl->nil", Rp, Iw, Rp)
    np.testing.assert_allclose(D[:, [0, 1, 2], [0, 1, 2]], mp["principal_moments"], rtol=1e-10)
    assert np.all(lib.bounding_radii() > 0)


def test_from_distribution_is_seeded_and_respects_ranges():
    a = GrainLibrary.from_distribution(200, seed=3, preset="packing")
    b = GrainLibrary.from_distribution(200, seed=3, preset="packing")
    c = GrainLibrary.from_distribution(200, seed=4, preset="packing")
    assert a == b and a != c
    P = a.params
    assert np.all((P[:, 6:] >= 0.4) & (P[:, 6:] <= 1.6))
    lx = P[:, 0] + P[:, 1]
    np.testing.assert_allclose(lx, 0.1)
    ecc = P[:, 0] / lx
    assert ecc.min() >= 0.2 and ecc.max() <= 0.8
    ly = P[:, 2] + P[:, 3]
    assert ly.min() >= 0.02 - 1e-15 and ly.max() <= 0.1 + 1e-15


def test_sieve_curve_and_ottawa_grading():
    lib = GrainLibrary.from_distribution(400, seed=1, preset="triaxial")
    d = lib.descriptors(surface_area=False)["equivalent_diameter"]
    assert d.min() >= 0.6e-3 * (1 - 1e-12) and d.max() <= 0.85e-3 * (1 + 1e-12)
    # number-weighted from a mass-based curve: smaller grains are more frequent than in the mass curve
    rng = np.random.default_rng(0)
    dn = OTTAWA_20_30.sample(20000, rng)
    assert np.median(dn) < np.exp(np.mean(np.log([0.6e-3, 0.85e-3])))
    with pytest.raises(ValueError):
        SieveCurve((1e-3, 0.5e-3), (0, 100))


def _fit_doc(n, seed):
    rng = np.random.default_rng(seed)
    grains = []
    for k in range(n):
        r = rng.uniform(0.5e-3, 1.5e-3, 6)
        r[1] = 0.6 * r[0] + 0.1e-3 * rng.random()  # correlated radii, r- < r+ (already canonical)
        r[2:4] = rng.uniform(0.2e-3, 0.4e-3, 2)  # ly < lx: no x/y swap in canonicalisation
        grains.append({"shape": {"type": "PolySuperellipsoid", "radii": r.tolist(), "eps1": float(rng.uniform(0.5, 1.5)),
                                 "eps2": float(rng.uniform(0.5, 1.5))},
                       "center": rng.uniform(0, 0.01, 3).tolist(), "quaternion": random_quaternions(1, k)[0].tolist(),
                       "rms": 1e-5, "converged": k != 0, "grain_id": f"ct{k}", "source": "snow.tif"})
    return {"format": "morpho-fit-results", "version": 1, "grains": grains, "failures": [], "summary": {}}


def test_from_fit_results_poses(tmp_path):
    doc = _fit_doc(30, 2)
    p = tmp_path / "fits.json"
    p.write_text(json.dumps(doc))
    lib = GrainLibrary.from_fit_results(str(p))
    assert len(lib) == 29 and lib.grain_ids[0] == "ct1"  # the unconverged fit is skipped
    g = doc["grains"][1]
    s = PolySuperellipsoid.from_dict(g["shape"])
    expect = np.array(g["center"]) + quaternion_to_matrix(np.array(g["quaternion"])) @ s.centroid
    np.testing.assert_allclose(lib.positions[0], expect, rtol=1e-13)
    np.testing.assert_allclose(lib.geometric_centers()[0], g["center"], atol=1e-16)
    assert len(GrainLibrary.from_fit_results(doc["grains"], include_unconverged=True)) == 30
    assert GrainLibrary.load(p) == lib  # load() accepts fit results too


def test_resample_fitted_keeps_correlations():
    lib = GrainLibrary.from_fit_results(_fit_doc(80, 3))
    new = lib.resample_fitted(3000, seed=1)
    again = lib.resample_fitted(3000, seed=1)
    assert new == again and len(new) == 3000 and not new.has_poses
    from morpho.library import _canonicalize
    P0 = _canonicalize(lib.params)
    from scipy.stats import spearmanr
    r0 = spearmanr(P0[:, 0], P0[:, 1]).statistic
    r1 = spearmanr(new.params[:, 0], new.params[:, 1]).statistic
    assert r0 > 0.8 and abs(r1 - r0) < 0.05  # the copula keeps the rank correlation
    # marginals stay within the fitted range (empirical quantile functions)
    assert new.params[:, 6].min() >= P0[:, 6].min() - 1e-12 and new.params[:, 6].max() <= P0[:, 6].max() + 1e-12
    with pytest.raises(ValueError):
        lib.subset([0, 1]).resample_fitted(10)


def test_match_ottawa_ks_below_0_1(shared_data):
    table = shared_data / "sand_atlas" / "ottawa-0000009.csv"
    lib = GrainLibrary.match_descriptors(str(table), 1500, seed=0)
    ks = lib.metadata["ks_distances"]
    assert ks["flatness"] < 0.1 and ks["elongation"] < 0.1 and ks["equivalent_diameter"] < 0.1
    assert lib.metadata["shape_max_relative_error"] < 1e-6
    # the descriptors recomputed independently (a new library from the saved params) give the same KS
    again = GrainLibrary(lib.params, lib.density)
    assert again.ks_distances(str(table)) == pytest.approx(ks)
    d = lib.descriptors()
    for c in ("flatness", "elongation", "equivalent_diameter", "sphericity"):
        assert np.all(np.isfinite(d[c]))


def test_match_second_sand_not_in_shared(repo_root):
    table = repo_root / "data" / "sand_tables" / HAMBURG
    lib = GrainLibrary.match_descriptors(table, 1500, seed=1)
    ks = lib.metadata["ks_distances"]
    assert ks["flatness"] < 0.1 and ks["elongation"] < 0.1
    assert lib.metadata["n_table_rows"] == 174


def test_match_accepts_a_table_with_only_three_columns():
    rng = np.random.default_rng(0)
    t = {"flatness": rng.uniform(0.5, 0.9, 300), "elongation": rng.uniform(0.6, 0.95, 300),
         "equivalent_diameter": rng.uniform(1e-4, 3e-4, 300)}
    lib = GrainLibrary.match_descriptors(t, 400, seed=2)
    assert max(lib.metadata["ks_distances"].values()) < 0.1
    with pytest.raises(ValueError):
        GrainLibrary.match_descriptors({"flatness": [0.5]}, 10)


def test_to_csv(tmp_path, posed_library):
    text = posed_library.to_csv()
    header = text.splitlines()[0].split(",")
    for c in ("rx_plus", "eps2", "mass", "I1", "position_x", "quaternion_w", "flatness", "sphericity"):
        assert c in header
    assert len(text.splitlines()) == 13
    posed_library.to_csv(tmp_path / "l.csv")
    assert (tmp_path / "l.csv").read_text() == text


def test_library_validation_names_the_bad_grain():
    P = np.tile([1.0, 1, 1, 1, 1, 1, 1.0, 1.0], (4, 1))
    P[2, 3] = -0.5
    with pytest.raises(ValueError, match=r"grain 2 \(id 'c'\): radii must be > 0, got ry-=-0.5"):
        GrainLibrary(P, grain_ids=["a", "b", "c", "d"])
    P[2, 3] = 1.0
    P[3, 7] = 2.5
    with pytest.raises(ValueError, match=r"grain 3 \(id '3'\): eps1 and eps2 .* eps2=2.5"):
        GrainLibrary(P)
    P[3, 7] = 1.0
    q = np.tile([1.0, 0, 0, 0], (4, 1))
    q[1] = [2.0, 0, 0, 0]
    with pytest.raises(ValueError, match=r"grain 1 \(id 'b'\): quaternion must be a unit quaternion"):
        GrainLibrary(P, positions=np.zeros((4, 3)), quaternions=q, grain_ids="abcd")
