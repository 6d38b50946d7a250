"""Tests of morpho.export.lammps: the LAMMPS folder (molecule templates, rigid-body infile, walls, run script) and
its command line."""
import os
import subprocess

import numpy as np
import pytest

from morpho._cli_fit import CommandParser
from morpho import _cli_library
from morpho.clump import SphereClump
from morpho.export import export_library
from morpho.library import GrainLibrary
from morpho.transforms import quaternion_to_matrix


@pytest.fixture(scope="module")
def lib():
    return GrainLibrary.from_distribution(3, seed=2, size=(8e-3, 1.2e-2)).with_grid_poses(seed=3)


def _parser():
    p = CommandParser()
    sub = p.add_subparsers(dest="command")
    _cli_library.register(sub)
    return p


def _mol_sections(text):
    """Header keywords and numbered sections of a LAMMPS molecule file."""
    head, sections, cur = {}, {}, None
    for ln in text.splitlines()[1:]:
        ln = ln.strip()
        if not ln:
            continue
        parts = ln.split()
        if parts[0] in ("Coords", "Types", "Diameters", "Masses"):
            cur = parts[0]
            sections[cur] = []
        elif cur is None:
            head[parts[-1]] = [float(x) for x in parts[:-1]]
        else:
            sections[cur].append([float(x) for x in parts[1:]])
    return head, {k: np.array(v) for k, v in sections.items()}


def test_lammps_export_content(tmp_path, lib):
    info = export_library(lib, "lammps", tmp_path / "lmp", n_spheres=5, steps=100, young=2e6, restitution=0.4,
                          friction=0.3)
    folder = tmp_path / "lmp"
    text = (folder / "in.lammps").read_text()
    mp = lib.mass_properties()
    R = quaternion_to_matrix(lib.quaternions)
    assert "fix             bodies all rigid/small molecule infile bodies.rigid gravity gravi" in text
    assert "pair_style      granular" in text and "exclude molecule/intra all" in text
    model = "hertz/material 2000000.0 0.4 0.3 damping coeff_restitution tangential mindlin NULL 1.0 0.3"
    assert f"pair_coeff      * * {model}" in text and text.count(f"wall/gran granular {model}") == 3
    assert "langevin" not in text  # no drag unless asked
    # bodies.rigid: exact mass, mass centre and full world inertia, by molecule ID
    rows = np.loadtxt(folder / "bodies.rigid", skiprows=2)
    assert rows.shape == (3, 20) and open(folder / "bodies.rigid").read().splitlines()[1] == "3"
    np.testing.assert_array_equal(rows[:, 0], [1, 2, 3])
    np.testing.assert_array_equal(rows[:, 1], mp["mass"])
    np.testing.assert_array_equal(rows[:, 2:5], lib.positions)
    for i in range(3):
        Iw = R[i] @ mp["inertia"][i] @ R[i].T
        np.testing.assert_allclose(rows[i, 5:11], [Iw[0, 0], Iw[1, 1], Iw[2, 2], Iw[0, 1], Iw[0, 2], Iw[1, 2]],
                                   rtol=1e-12, atol=1e-12 * np.abs(Iw).max())
        assert abs(Iw[0, 1]) > 0  # the products of inertia are written, not dropped
        head, sec = _mol_sections((folder / f"grain_{i + 1:04d}.mol").read_text())
        k = int(head["atoms"][0])
        assert head["mass"] == [mp["mass"][i]] and head["com"] == [0.0, 0.0, 0.0]
        np.testing.assert_allclose(head["inertia"], rows[i, 5:11], rtol=1e-15)
        assert sec["Coords"].shape == (k, 3) and sec["Masses"].shape == (k, 1)
        np.testing.assert_allclose(sec["Masses"].sum(), mp["mass"][i], rtol=1e-12)
        # template coordinates are world-oriented about the mass centre: the spheres lie inside the posed grain
        world = sec["Coords"] + lib.positions[i]
        assert np.all(lib[i].contains((world - lib.positions[i]) @ R[i] + mp["centroid"][i]))
        # create_atoms places the template's mean sphere centre at the given point
        line = [ln for ln in text.splitlines() if ln.startswith("create_atoms") and f"mol g{i + 1} " in ln][0]
        np.testing.assert_allclose([float(x) for x in line.split()[3:6]], world.mean(axis=0), rtol=1e-14)
    assert text.count("\nmolecule ") == 3
    assert info["n_spheres_total"] == sum(int(_mol_sections((folder / f"grain_{i + 1:04d}.mol").read_text())[0]
                                              ["atoms"][0]) for i in range(3))
    # time step: 0.2 x Rayleigh time of the smallest sphere
    G = 2e6 / 2.6
    rmin = min(float(_mol_sections((folder / f"grain_{i + 1:04d}.mol").read_text())[1]["Diameters"].min()) / 2
               for i in range(3))
    assert info["dt"] == pytest.approx(0.2 * np.pi * rmin * np.sqrt(lib.density / G) / (0.1631 * 0.3 + 0.8766))
    run = folder / "run.sh"
    assert os.access(run, os.X_OK)
    assert subprocess.run(["bash", "-n", str(run)]).returncode == 0
    assert "LD_LIBRARY_PATH" in run.read_text() and "mpirun" in run.read_text()
    drag = export_library(lib, "lammps", tmp_path / "drag", n_spheres=2, steps=10, damping_time=0.02)
    assert "langevin 0.0 0.0 0.02 " in open(drag["input"]).read()


def test_lammps_export_bad_input_and_superellipsoid(tmp_path, lib):
    small = lib.subset([0])
    with pytest.raises(ValueError, match="shape must be"):
        export_library(small, "lammps", tmp_path / "a", shape="cube")
    # the PyPI LAMMPS 22Jul2025 has no granular/superellipsoid (and with no LAMMPS the answer is also a refusal)
    with pytest.raises(ValueError, match="granular/superellipsoid"):
        export_library(small, "lammps", tmp_path / "b", shape="superellipsoid")
    for bad in ({"young": -1.0}, {"poisson": 0.5}, {"restitution": 0.0}, {"steps": 0}, {"dt": -1e-6},
                {"damping_time": 0.0}, {"friction": -0.1}):
        with pytest.raises(ValueError):
            export_library(small, "lammps", tmp_path / "c", n_spheres=2, **bad)
    with pytest.raises(ValueError, match="one clump per grain"):
        export_library(lib, "lammps", tmp_path / "d", clumps=[SphereClump(np.zeros((1, 3)), [1e-3])])
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        export_library(small, "lammps", tmp_path / "file.txt", n_spheres=2)


def test_cli_export_lammps(tmp_path, lib, capsys):
    path = tmp_path / "lib.json"
    lib.subset([0, 1]).save(path)
    p = _parser()
    args = p.parse_args(["export", str(path), "--format", "lammps", "-o", str(tmp_path / "run"), "--n-spheres", "2",
                         "--steps", "20", "--workers", "1", "--no-progress", "--restitution", "0.2"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "run it:" in out and "run.sh" in out
    text = (tmp_path / "run" / "in.lammps").read_text()
    assert "run             20" in text and "hertz/material 10000000.0 0.2 0.3" in text
    args = p.parse_args(["export", str(path), "--format", "lammps", "-o", str(tmp_path / "se"), "--lammps-shape",
                         "superellipsoid"])
    with pytest.raises(ValueError, match="granular/superellipsoid"):
        args.func(args)
