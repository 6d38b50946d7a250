"""Tests of morpho.export.liggghts: multisphere templates and superquadrics."""
import numpy as np
import pytest

from morpho.export import export_library
from morpho.library import GrainLibrary


@pytest.fixture(scope="module")
def lib():
    return GrainLibrary.from_distribution(3, seed=2, size=(8e-3, 1.2e-2)).with_grid_poses(seed=3)


def test_liggghts_multisphere_content(tmp_path, lib):
    info = export_library(lib, "liggghts-multisphere", tmp_path / "l", n_spheres=6, steps=50)
    text = open(info["input"]).read()
    assert text.count("particletemplate/multisphere") == 3 and text.count("insert/pack") == 3
    assert "orientation template" in text and "use_volume inertia_tensor" in text
    mp = lib.mass_properties()
    line = [ln for ln in text.splitlines() if ln.startswith("fix pts2 ")][0].split()
    assert float(line[line.index("mass") + 1]) == mp["mass"][1]
    spheres = np.loadtxt(tmp_path / "l" / "clump_0002.txt")
    assert spheres.shape[1] == 4 and len(spheres) == int(line[line.index("nspheres") + 1])


def test_liggghts_superquadric_clamps_eps(tmp_path):
    P = np.array([[1e-3, 1e-3, 8e-4, 8e-4, 6e-4, 6e-4, 0.5, 1.5], [1e-3, 5e-4, 8e-4, 8e-4, 6e-4, 6e-4, 1.2, 0.8]])
    lib = GrainLibrary(P).with_grid_poses(seed=0)
    info = export_library(lib, "liggghts-superquadric", tmp_path / "sq")
    assert info["n_clamped"] == 2 and info["clamped"] == [0, 1]
    text = open(info["input"]).read()
    assert "atom_style      superquadric" in text
    bl = [ln.split() for ln in text.splitlines() if " blockiness " in ln]
    # grain 1: eps1 = 0.5 -> n2 = 4, eps2 = 1.5 clamped to 1 -> n1 = 2 ("blockiness n1 n2")
    assert float(bl[0][-2]) == 2.0 and float(bl[0][-1]) == 4.0
    assert float(bl[1][-2]) == 2.5 and float(bl[1][-1]) == 2.0
    shape = [ln.split() for ln in text.splitlines() if " shape " in ln][1]
    assert float(shape[-3]) == pytest.approx(0.75e-3)  # mean half-length (1 + 0.5) / 2 mm
    assert "quat_direct" in text
