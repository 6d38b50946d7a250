"""Mass report and the ``morpho mass`` command."""
import argparse
import json

import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho import _cli_mass
from morpho.reports import load_shapes, mass_report


def test_load_shapes_formats(tmp_path, repo_root):
    shapes, rho = load_shapes(repo_root / "data" / "sample_grains.json")
    assert len(shapes) == 6 and rho == 2650.0
    s = PolySuperellipsoid((1, 2, 3, 4, 5, 6), 0.5, 1.5)
    (tmp_path / "fit.json").write_text(json.dumps({"format": "morpho-fit-results", "grains": [{"shape": s.to_dict()}]}))
    assert load_shapes(tmp_path / "fit.json")[0] == [s]
    (tmp_path / "list.json").write_text(json.dumps([s.to_dict()]))
    assert load_shapes(tmp_path / "list.json")[0] == [s]


def test_load_shapes_bad_input(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_shapes(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{oops")
    with pytest.raises(ValueError, match="readable"):
        load_shapes(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text(json.dumps({"foo": 1}))
    with pytest.raises(ValueError, match="unknown"):
        load_shapes(tmp_path / "other.json")
    (tmp_path / "empty.json").write_text(json.dumps({"shapes": []}))
    with pytest.raises(ValueError, match="no shapes"):
        load_shapes(tmp_path / "empty.json")
    (tmp_path / "eps.json").write_text(json.dumps({"shapes": [{"radii": [1] * 6, "eps1": 2.5, "eps2": 1}]}))
    with pytest.raises(ValueError, match="eps1"):
        load_shapes(tmp_path / "eps.json")


def test_mass_report_files_and_agreement(tmp_path):
    shapes = [PolySuperellipsoid.sphere(1e-3), PolySuperellipsoid((1e-3, 0.5e-3, 0.8e-3, 0.4e-3, 0.6e-3, 0.3e-3),
                                                                    0.7, 1.3)]
    s = mass_report(shapes, tmp_path / "r", density=2650.0, n_points=2 ** 16, n_scrambles=16, seed=1)
    for f in ("mass_properties.csv", "mass_properties.json", "mass_report.md", "mass_vs_qmc.png"):
        assert (tmp_path / "r" / f).stat().st_size > 100
    data = json.loads((tmp_path / "r" / "mass_properties.json").read_text())
    assert data["grains"][1]["mass"] == pytest.approx(2650.0 * shapes[1].volume)
    assert s["max_abs_z"] < 6.0
    csv = np.genfromtxt(tmp_path / "r" / "mass_properties.csv", delimiter=",", names=True)
    assert np.allclose(csv["volume"], [g.volume for g in shapes], rtol=1e-15)
    with pytest.raises(ValueError):
        mass_report([], tmp_path / "x")
    with pytest.raises(TypeError):
        mass_report([1.0], tmp_path / "x")


def test_mass_command(tmp_path, repo_root, capsys):
    ap = argparse.ArgumentParser()
    _cli_mass.register(ap.add_subparsers())
    args = ap.parse_args(["mass", str(repo_root / "data" / "sample_grains.json"), "-o", str(tmp_path / "m"),
                          "--qmc-points", str(2 ** 14)])
    assert args.func(args) == 0
    assert "6 grains" in capsys.readouterr().out
    assert (tmp_path / "m" / "mass_vs_qmc.png").exists()


def test_mass_report_tiny_qmc_run_has_no_division_by_zero(tmp_path, repo_root):
    # a tiny QMC run can give a zero standard error (both scrambles count the same points inside: seen on the
    # sample grains at 1024 points); that entry is NaN instead of a ZeroDivisionError, the others stay z-scores
    shapes, rho = load_shapes(repo_root / "data" / "sample_grains.json")
    summary = mass_report(shapes, tmp_path / "r", density=rho, n_points=1024, n_scrambles=2, seed=0)
    assert np.isfinite(summary["max_abs_z"])
    report = json.loads((tmp_path / "r" / "mass_properties.json").read_text())
    z = np.array([g["z_scores"] for g in report["grains"]], dtype=float)
    assert z.shape == (len(shapes), 10) and np.isfinite(z).sum() > z.size // 2
    se = np.array([g["qmc_volume_se"] for g in report["grains"]])
    assert np.all(np.isnan(z[se == 0, 0]))
