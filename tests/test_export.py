"""Tests of morpho.export across formats (export_library, the lengths written follow the grain size) and of the
``morpho library`` / ``describe`` / ``export`` commands; per-format contents are in tests/test_export_<format>.py."""
import numpy as np
import pytest

from morpho import _cli_library
from morpho._cli_fit import CommandParser
from morpho.clump import SphereClump
from morpho.export import export_library
from morpho.library import GrainLibrary


def _parser():
    p = CommandParser()
    sub = p.add_subparsers(dest="command")
    _cli_library.register(sub)
    return p


def test_cli_library_describe_export(tmp_path, shared_data, capsys):
    p = _parser()
    out = tmp_path / "m.parquet"
    table = shared_data / "sand_atlas" / "hostun-0000005.csv"
    args = p.parse_args(["library", "--match", str(table), "--n", "200", "--seed", "1", "-o", str(out)])
    assert args.func(args) == 0
    assert "KS distances" in capsys.readouterr().out
    assert len(GrainLibrary.load(out)) == 200
    args = p.parse_args(["describe", str(out), "-o", str(tmp_path / "d.csv"), "--zingg", str(tmp_path / "z.png"),
                         "--reference", str(table)])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "flatness" in text and "KS distance flatness" in text
    args = p.parse_args(["library", "--ottawa-20-30", "--preset", "triaxial", "--n", "5", "-o", str(tmp_path / "o.json")])
    assert args.func(args) == 0
    args = p.parse_args(["export", str(tmp_path / "o.json"), "--format", "vtp", "-o", str(tmp_path / "o.vtp"),
                         "--resolution", "4"])
    assert args.func(args) == 0 and (tmp_path / "o.vtp").exists()
    args = p.parse_args(["export", str(tmp_path / "o.json"), "--format", "yade", "-o", str(tmp_path / "y"),
                         "--n-spheres", "3", "--clump", "inscribed", "--workers", "1", "--steps", "5"])
    assert args.func(args) == 0
    out_text = capsys.readouterr()
    assert "allow_protrusion': False" in out_text.out and "sphere clumps" in out_text.err  # progress bar shown
    assert (tmp_path / "y" / "yade_script.py").exists()
    with pytest.raises(SystemExit):
        p.parse_args(["export", str(out), "--format", "bogus", "-o", "x"])
    with pytest.raises(SystemExit):
        p.parse_args(["export", str(out), "--format", "yade", "-o", "x", "--clump", "nope"])


@pytest.mark.parametrize("d", (1e-4, 1.0))
def test_liggghts_and_lammps_lengths_follow_the_grain_size(tmp_path, d):
    """Every length/volume threshold written is derived from the grains (LIGGGHTS' absolute volume limits broke
    sub-millimetre grains)."""
    small = GrainLibrary.from_distribution(2, seed=1, size=(d, 1.2 * d)).with_grid_poses(seed=0)
    mp = small.mass_properties()
    clumps = [SphereClump(mp["centroid"][i][None, :], [0.25 * s.equivalent_diameter]) for i, s in
              enumerate(small.shapes)]
    info = export_library(small, "liggghts-multisphere", tmp_path / "l", clumps=clumps, steps=10)
    text = open(info["input"]).read()
    regions = [ln.split() for ln in text.splitlines() if ln.startswith("region ins")]
    for r in regions:
        vol = np.prod([float(r[4]) - float(r[3]), float(r[6]) - float(r[5]), float(r[8]) - float(r[7])])
        assert 0 < float(r[r.index("volume_limit") + 1]) < 1e-2 * vol
    tmpl = [ln.split() for ln in text.splitlines() if "particletemplate/multisphere" in ln]
    for t in tmpl:
        assert float(t[t.index("volume_limit") + 1]) < 1e-2 * (4 / 3) * np.pi * (0.25 * d) ** 3
    lmp = export_library(small, "lammps", tmp_path / "m", clumps=clumps, steps=10)
    ltext = open(lmp["input"]).read()
    skin = float(next(ln.split()[1] for ln in ltext.splitlines() if ln.startswith("neighbor")))
    cut = float(next(ln.split()[-1] for ln in ltext.splitlines() if ln.startswith("comm_modify")))
    assert 0.01 * d < skin < d and 2 * small.bounding_radii().max() < cut < 10 * d
