"""Tests of morpho.export.yade: the YADE script (clumps in world coordinates, exact mass and inertia)."""
import json

import numpy as np
import pytest

from morpho.export import export_library
from morpho.library import GrainLibrary
from morpho.transforms import quaternion_to_matrix


@pytest.fixture(scope="module")
def lib():
    return GrainLibrary.from_distribution(3, seed=2, size=(8e-3, 1.2e-2)).with_grid_poses(seed=3)


def test_yade_script_content(tmp_path, lib):
    info = export_library(lib, "yade", tmp_path / "y", n_spheres=6, steps=50)
    text = open(info["script"]).read()
    compile(text, info["script"], "exec")
    assert "appendClumped" in text and "state.mass" in text and "state.inertia" in text
    grains = json.loads(text.split('GRAINS = json.loads(r"""')[1].split('""")')[0])
    mp = lib.mass_properties()
    for i, g in enumerate(grains):
        assert g["mass"] == mp["mass"][i]
        R = quaternion_to_matrix(lib.quaternions[i])
        np.testing.assert_allclose(np.reshape(g["inertia_world"], (3, 3)), R @ mp["inertia"][i] @ R.T, rtol=1e-12)
        # clump centres in world coordinates lie inside the posed grain
        local = (np.array(g["centers"]) - lib.positions[i]) @ R + mp["centroid"][i]
        assert np.all(lib[i].contains(local))
