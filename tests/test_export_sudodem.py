"""Tests of morpho.export.sudodem: the SudoDEM script and its time step."""
import json

import numpy as np
import pytest

from morpho.export import export_library
from morpho.library import GrainLibrary


@pytest.fixture(scope="module")
def lib():
    return GrainLibrary.from_distribution(3, seed=2, size=(8e-3, 1.2e-2)).with_grid_poses(seed=3)


def test_sudodem_script_content(tmp_path, lib):
    info = export_library(lib, "sudodem", tmp_path / "s")
    text = open(info["script"]).read()
    compile(text, info["script"], "exec")
    # the orientation goes into the constructor (_rot sets the shape's rotation matrices that SudoDEM's contact
    # geometry reads); a state.ori set afterwards left them at the identity for the first step (found in SudoDEM)
    assert "NewPolySuperellipsoid_rot(" in text and "*g[\"quaternion\"]" in text
    assert "state.ori" not in text.split("for g in GRAINS:")[1]
    grains = json.loads(text.split('GRAINS = json.loads(r"""')[1].split('""")')[0])
    assert np.allclose([g["quaternion"] for g in grains], lib.quaternions)
    assert not np.allclose(lib.quaternions, [1.0, 0.0, 0.0, 0.0])  # posed grains: the test sees rotations


def test_sudodem_time_step_follows_the_grain_mass(tmp_path):
    a = GrainLibrary.from_distribution(3, seed=1, size=(1e-2, 1.2e-2)).with_grid_poses(seed=0)
    b = GrainLibrary.from_distribution(3, seed=1, size=(1e-4, 1.2e-4)).with_grid_poses(seed=0)
    da = export_library(a, "sudodem", tmp_path / "a")
    db = export_library(b, "sudodem", tmp_path / "b")
    assert da["dt"] == pytest.approx(0.07 * np.sqrt(a.mass_properties()["mass"].min() / 1e5))
    assert db["dt"] / da["dt"] == pytest.approx(1e-3, rel=1e-9)  # sqrt(m / kn): mass ~ d^3 -> dt ~ d^1.5
    text = open(db["script"]).read()
    assert json.loads(text.split('SETTINGS = json.loads(r"""')[1].split('""")')[0])["dt"] == db["dt"]
    assert export_library(a, "sudodem", tmp_path / "c", dt=1e-5)["dt"] == 1e-5
    with pytest.raises(ValueError):
        export_library(a, "sudodem", tmp_path / "d", dt=-1.0)
