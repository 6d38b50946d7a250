"""Tests of morpho.export.meshes and morpho.export.vtp: per-grain meshes and the merged VTP."""
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from morpho.export import export_library
from morpho.library import GrainLibrary


@pytest.fixture(scope="module")
def lib():
    return GrainLibrary.from_distribution(3, seed=2, size=(8e-3, 1.2e-2)).with_grid_poses(seed=3)


def test_meshes_and_vtp(tmp_path, lib):
    for fmt in ("stl", "ply", "obj"):
        files = export_library(lib, fmt, tmp_path / fmt, resolution=8)["files"]
        assert len(files) == 3
    import trimesh
    m = trimesh.load(tmp_path / "stl" / "grain_0.stl")
    assert m.is_watertight
    np.testing.assert_allclose(m.center_mass, lib.positions[0], atol=1e-2 * lib.bounding_radii()[0])
    vtp = export_library(lib, "vtp", tmp_path / "g.vtp", resolution=6)["files"][0]
    root = ET.parse(vtp).getroot()
    piece = root.find("PolyData/Piece")
    npolys = int(piece.get("NumberOfPolys"))
    gid = [a for a in piece.iter("DataArray") if a.get("Name") == "grain_id"][0]
    ids = np.array(gid.text.split(), dtype=int)
    assert len(ids) == npolys == 3 * 12 * 36 and set(ids.tolist()) == {0, 1, 2}
