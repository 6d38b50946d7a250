"""Tests of morpho.descriptors: definitions on shapes with known answers, raw-grain paths, Sand Atlas reader (units
refused when implausible, Latin-1 tables and dropped rows reported)."""
import logging

import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho import cli as morpho_cli
from morpho import descriptors as D
from morpho.descriptors import read_sand_atlas_csv
from morpho.library import GrainLibrary


def test_sphere_descriptors_are_exact():
    t = D.pse_descriptors([PolySuperellipsoid.sphere(0.5)])
    assert t["equivalent_diameter"][0] == pytest.approx(1.0, rel=1e-12)
    for c in ("major_axis_length", "middle_axis_length", "minor_axis_length"):
        assert t[c][0] == pytest.approx(1.0, rel=1e-12)
    assert t["flatness"][0] == pytest.approx(1.0) and t["elongation"][0] == pytest.approx(1.0)
    assert t["sphericity"][0] == pytest.approx(1.0, abs=1e-4)
    assert t["convexity"][0] == 1.0
    assert t["zingg_class"][0] == "sphere"
    assert t["kf_flatness"][0] == pytest.approx(0.0, abs=1e-12)
    assert t["potticary_elongation"][0] == pytest.approx(0.0, abs=1e-12)


def test_ellipsoid_inertia_equivalent_axes_and_indices():
    # a solid ellipsoid is its own inertia-equivalent ellipsoid
    t = D.pse_descriptors([PolySuperellipsoid.ellipsoid(3.0, 2.0, 1.0)])
    assert t["major_axis_length"][0] == pytest.approx(6.0, rel=1e-12)
    assert t["middle_axis_length"][0] == pytest.approx(4.0, rel=1e-12)
    assert t["minor_axis_length"][0] == pytest.approx(2.0, rel=1e-12)
    assert t["obb_l"][0] == pytest.approx(6.0, rel=1e-12)
    assert t["flatness"][0] == pytest.approx(0.5) and t["elongation"][0] == pytest.approx(2 / 3)
    assert t["potticary_flatness"][0] == pytest.approx(2 * (4 - 2) / 12)
    assert t["potticary_elongation"][0] == pytest.approx((6 - 4) / 12)
    assert t["kf_elongation"][0] == pytest.approx(1 - 4 / 6)
    assert t["krumbein_sphericity"][0] == pytest.approx((4 * 2 / 36) ** (1 / 3))
    # Wadell sphericity against the known ellipsoid surface area (Legendre form, numerical quadrature)
    from scipy import integrate
    a, b, c = 3.0, 2.0, 1.0
    area = integrate.dblquad(lambda t_, p: np.sin(t_) * np.sqrt(
        (b * c * np.sin(t_) * np.cos(p)) ** 2 + (a * c * np.sin(t_) * np.sin(p)) ** 2
        + (a * b * np.cos(t_)) ** 2), 0, 2 * np.pi, 0, np.pi, epsabs=1e-11)[0]
    assert t["surface_area"][0] == pytest.approx(area, rel=2e-4)


def test_asymmetry_and_squareness_columns():
    s = PolySuperellipsoid((1.0, 0.5, 0.8, 0.8, 0.6, 0.3), 0.7, 1.2)
    t = D.pse_descriptors(s)
    assert t["asymmetry_x"][0] == pytest.approx(1 / 1.5) and t["asymmetry_y"][0] == pytest.approx(0.5)
    assert t["eps1"][0] == 0.7 and t["eps2"][0] == 1.2
    assert t["zingg_class"][0] in ("sphere", "disc", "rod", "blade")


def test_zingg_classes():
    z = D.zingg_class([0.9, 0.3, 0.9, 0.3], [0.9, 0.9, 0.3, 0.3])
    assert z.tolist() == ["sphere", "disc", "rod", "blade"]


def test_mesh_descriptors_agree_with_exact_pse():
    s = PolySuperellipsoid((1.0, 0.6, 0.8, 0.7, 0.6, 0.4), 0.8, 1.1)
    exact = D.pse_descriptors(s)
    m = D.mesh_descriptors(s.mesh(48))
    assert m["volume"] == pytest.approx(exact["volume"][0], rel=2e-3)
    assert m["flatness"] == pytest.approx(exact["flatness"][0], rel=5e-3)
    assert m["elongation"] == pytest.approx(exact["elongation"][0], rel=5e-3)
    assert m["convexity"] == pytest.approx(1.0, abs=1e-5)


def test_point_cloud_and_voxels():
    s = PolySuperellipsoid.ellipsoid(3.0, 2.0, 1.5)
    pc = D.point_cloud_descriptors(s.sample_surface(3000, seed=1))
    assert pc["elongation"] == pytest.approx(2 / 3, rel=0.02)
    # voxelised ellipsoid: label image with two grains
    g = np.mgrid[-20:21, -20:21, -20:21].astype(float)
    lab = np.zeros(g.shape[1:], dtype=np.int32)
    lab[(g[0] / 16) ** 2 + (g[1] / 10) ** 2 + (g[2] / 6) ** 2 <= 1] = 1
    lab[:3, :3, :3] = 2  # 27 voxels: a tiny cube
    t = D.voxel_descriptors(lab, voxel_size=1e-5, min_voxels=27)
    assert t["label"].tolist() == [1, 2]
    assert t["volume"][0] == pytest.approx(4 / 3 * np.pi * 16 * 10 * 6 * 1e-15, rel=0.02)
    assert t["elongation"][0] == pytest.approx(10 / 16, rel=0.02)
    assert t["flatness"][0] == pytest.approx(6 / 10, rel=0.03)
    assert 0.9 < t["convexity"][0] <= 1.0
    with pytest.raises(ValueError):
        D.voxel_descriptors(np.zeros((3, 3)), 1.0)


def test_table_csv_round_trip(tmp_path):
    t = D.pse_descriptors([PolySuperellipsoid.sphere(1.0), PolySuperellipsoid.ellipsoid(2, 1, 1)])
    p = tmp_path / "d.csv"
    t.to_csv(p)
    back = D.DescriptorTable.from_csv(p)
    assert back.columns == t.columns
    np.testing.assert_array_equal(back["flatness"], t["flatness"])
    assert back["zingg_class"].tolist() == t["zingg_class"].tolist()


def test_sand_atlas_reader_units(shared_data):
    t = D.read_sand_atlas_csv(shared_data / "sand_atlas" / "ottawa-0000009.csv")
    assert len(t) == 3367
    # micrometres -> metres; the Ottawa 20-30 median is about half a millimetre
    assert 3e-4 < np.median(t["equivalent_diameter"]) < 7e-4
    # the inertia-equivalent ellipsoid of the tabulated axes has the tabulated volume (definition check)
    v_ell = np.pi / 6 * t["major_axis_length"] * t["middle_axis_length"] * t["minor_axis_length"]
    assert np.median(v_ell / t["volume"]) == pytest.approx(1.0, abs=0.02)
    with pytest.raises(FileNotFoundError):
        D.read_sand_atlas_csv(shared_data / "nope.csv")


def test_figures(tmp_path, shared_data):
    ref = D.read_sand_atlas_csv(shared_data / "sand_atlas" / "hostun-0000005.csv")
    t = D.pse_descriptors(np.array([[1, 1, .8, .8, .5, .5, 1, 1], [1, .5, .5, .5, .2, .3, .5, 1.5]]))
    D.zingg_diagram(t, tmp_path / "z.png", reference=ref)
    D.descriptor_histograms(t, tmp_path / "h.png", reference=ref)
    assert (tmp_path / "z.png").stat().st_size > 1000 and (tmp_path / "h.png").stat().st_size > 1000


def test_sand_atlas_without_units_is_refused_when_implausible(tmp_path, caplog):
    p = tmp_path / "nounits.csv"
    p.write_text("Particle ID,Equivalent Diameter,Flatness (-),Elongation (-)\n"
                 "1,347.2,0.7,0.8\n2,512.9,0.6,0.9\n3,401.0,0.8,0.7\n")
    with pytest.raises(ValueError, match=r"nounits\.csv: column 'Equivalent Diameter' has no unit.*347.2 - 512.9 m"
                                         r".*units='um'"):
        read_sand_atlas_csv(p)  # before: read as metres, a 347 m grain
    t = read_sand_atlas_csv(p, units="um")
    np.testing.assert_allclose(t["equivalent_diameter"], [347.2e-6, 512.9e-6, 401.0e-6])
    lib = GrainLibrary.match_descriptors(p, 10, seed=0, units="um")
    assert 3e-4 < np.median(lib.descriptors()["equivalent_diameter"]) < 6e-4
    # plausible values in metres (e.g. a table written by DescriptorTable.to_csv) are read as they are
    p.write_text("equivalent_diameter,flatness,elongation\n0.0004,0.7,0.8\n0.0005,0.6,0.9\n")
    np.testing.assert_allclose(read_sand_atlas_csv(p)["equivalent_diameter"], [4e-4, 5e-4])


def test_latin1_table_and_dropped_rows_are_reported(tmp_path, caplog, capsys):
    p = tmp_path / "latin.csv"
    rows = ["1,300,0.7,0.8", "2,350,0.6,0.9", "3,,0.8,0.7", "4,400,1.7,0.7", "5,380,0.6,0.6", "6,320,bad,0.8"]
    p.write_bytes(("Particle ID,Equivalent Diameter (\xb5m),Flatness (-),Elongation (-)\n"
                   + "\n".join(rows) + "\n").encode("latin-1"))
    with caplog.at_level(logging.WARNING):
        t = read_sand_atlas_csv(p)  # before: "'utf-8' codec can't decode byte 0xb5" without the file name
    np.testing.assert_allclose(t["equivalent_diameter"][:2], [300e-6, 350e-6])
    assert "latin.csv is not UTF-8" in caplog.text and "Latin-1" in caplog.text
    assert "1 cell(s) in 1 row(s) are not numbers" in caplog.text
    with pytest.raises(ValueError, match=r"latin\.csv: not utf-8 text"):
        read_sand_atlas_csv(p, encoding="utf-8")
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        lib = GrainLibrary.match_descriptors(p, 20, seed=0)
    assert lib.metadata["n_table_rows"] == 3 and lib.metadata["n_table_rows_dropped"] == 3
    assert "3 of 6 table rows dropped" in caplog.text
    code = morpho_cli.main(["library", "--match", str(p), "--n", "5", "-o", str(tmp_path / "m.json")])
    assert code == 0 and "3 of 6 rows used (3 dropped" in capsys.readouterr().out
    bad = tmp_path / "few.csv"
    bad.write_text("flatness,elongation,equivalent_diameter\n0.5,0.5,1e-4\n2,0.5,1e-4\n")
    with pytest.raises(ValueError, match=r"1 valid row\(s\) of 2 \(1 dropped"):
        GrainLibrary.match_descriptors(bad, 5)
