"""Tests of morpho.export.neutral: the neutral JSON and CSV tables."""
import json

import pytest

from morpho.export import FORMATS, export_library
from morpho.library import GrainLibrary


@pytest.fixture(scope="module")
def lib():
    return GrainLibrary.from_distribution(3, seed=2, size=(8e-3, 1.2e-2)).with_grid_poses(seed=3)


def test_neutral_csv_json(tmp_path, lib):
    j = export_library(lib, "json", tmp_path / "g.json")["files"][0]
    doc = json.load(open(j))
    assert doc["format"] == "morpho-grains" and len(doc["grains"]) == 3
    g = doc["grains"][1]
    assert g["mass_centre"] == lib.positions[1].tolist() and g["quaternion"] == lib.quaternions[1].tolist()
    c = export_library(lib, "csv", tmp_path / "g.csv")["files"][0]
    assert open(c).readline().startswith("grain_id,source,rx_plus")
    with pytest.raises(ValueError):
        export_library(lib, "nope", tmp_path)
    assert "vtp" in FORMATS
