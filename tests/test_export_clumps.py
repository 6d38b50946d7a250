"""Tests of morpho.export.clumps: the clump modes of the DEM exports and precomputed clumps."""
import pytest

from morpho.clump import SphereClump
from morpho.export import clump_settings, export_library
from morpho.library import GrainLibrary


@pytest.fixture(scope="module")
def lib():
    return GrainLibrary.from_distribution(3, seed=2, size=(8e-3, 1.2e-2)).with_grid_poses(seed=3)


def test_clump_modes_and_export_default(tmp_path, lib):
    assert clump_settings("inscribed", 50) == {"method": "optimized", "allow_protrusion": False}
    assert clump_settings("protruding", 3) == {"method": "optimized", "allow_protrusion": True}
    assert clump_settings("greedy", 50) == {"method": "greedy"}
    with pytest.raises(ValueError):
        clump_settings("kmeans", 10)
    with pytest.raises(ValueError):
        clump_settings("inscribed", 0)
    with pytest.raises(ValueError):
        export_library(lib, "yade", tmp_path / "bad", n_spheres=4, clump="bogus")
    small = lib.subset([0, 1])
    a = export_library(small, "yade", tmp_path / "p1", n_spheres=4, clump="protruding", steps=10)
    b = export_library(small, "yade", tmp_path / "p2", n_spheres=4, clump="protruding", steps=10, workers=2)
    text = open(a["script"]).read()
    assert text == open(b["script"]).read()  # the worker count does not change the export
    assert a["clump"] == {"method": "optimized", "allow_protrusion": True}
    assert 0.0 < a["max_protrusion_rel"] < 1.0
    assert 'clump mode "protruding"' in text and "may protrude" in text and "greedy maximum coverage" not in text
    ins = export_library(small, "liggghts-multisphere", tmp_path / "i", n_spheres=4, steps=10)  # default mode
    head = open(ins["input"]).read()
    assert ins["clump"]["allow_protrusion"] is False and ins["max_protrusion_rel"] == 0.0
    assert 'mode "inscribed"' in head and "inscribed spheres" in head


def test_given_clumps_are_used_by_every_clump_export(tmp_path, lib):
    clumps = [SphereClump(lib.mass_properties()["centroid"][i][None, :], [0.2 * lib.params[i, :6].min()])
              for i in range(len(lib))]
    for fmt in ("yade", "liggghts-multisphere", "lammps"):
        info = export_library(lib, fmt, tmp_path / fmt.replace("-", "_"), clumps=clumps, steps=10)
        assert info["clump"] == {"method": "given"} and info["n_spheres_total"] == 3
        assert info["max_protrusion_rel"] == 0.0  # one small central sphere stays inside
