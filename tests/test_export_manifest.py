"""The files an export writes (:mod:`morpho.export`, manifests in :mod:`morpho.export.manifest`): the planned
files are those written, per-grain files go to their own folder, ``--force`` removes the stale files of the previous
export of the same format (and only those), earlier files stay tracked without it, and clashing mesh file names
are refused."""
import json
import os

import pytest

from morpho._cli_library import export_targets
from morpho.cli import main as morpho_main
from morpho.export import export_library
from morpho.library import GrainLibrary


EXPORTS = ("yade", "liggghts-multisphere", "liggghts-superquadric", "sudodem", "stl", "ply", "obj", "vtp", "csv",
           "json", "lammps")


@pytest.fixture
def lib_path(tmp_path):
    lib = GrainLibrary.from_distribution(3, seed=0).with_grid_poses()
    p = tmp_path / "self.json"
    lib.save(p)
    return p


def test_liggghts_multisphere_clump_files_in_their_own_folder(lib_path, tmp_path):
    lib = GrainLibrary.load(lib_path)
    out = tmp_path / "run" / "in.grains"
    info = export_library(lib, "liggghts-multisphere", out, n_spheres=4)
    clumps = tmp_path / "run" / "in_clumps"
    assert sorted(p.name for p in clumps.iterdir() if not p.name.startswith(".morpho-export-")) == \
        [f"clump_{i:04d}.txt" for i in (1, 2, 3)]  # (the export's manifest of its per-grain files aside)
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["in.grains", "in_clumps", "post"]
    text = out.read_text()
    assert "spheres file in_clumps/clump_0001.txt" in text
    assert info["files"][1:] == [str(clumps / f"clump_{i:04d}.txt") for i in (1, 2, 3)]
    # with a folder the sphere files stay in that folder (the folder is the export's own)
    info = export_library(lib, "liggghts-multisphere", tmp_path / "lig", n_spheres=4)
    assert (tmp_path / "lig" / "clump_0001.txt").exists() and "spheres file clump_0001.txt" in \
        (tmp_path / "lig" / "in.liggghts").read_text()


def test_planned_export_files_match_what_is_written(lib_path, tmp_path):
    lib = GrainLibrary.load(lib_path)
    for fmt in EXPORTS:
        for out in (tmp_path / f"f_{fmt}", tmp_path / "files" / f"o_{fmt}.out"):
            if fmt in ("stl", "ply", "obj", "lammps") and out.suffix:
                continue
            files, folders = export_targets(lib, fmt, out)
            info = export_library(lib, fmt, out, **({"n_spheres": 3} if fmt in ("yade", "liggghts-multisphere", "lammps")
                                                   else {}))
            assert sorted(map(os.path.abspath, files)) == sorted(map(os.path.abspath, info["files"])), fmt
            assert folders == []


@pytest.mark.parametrize("fmt, pattern", [("stl", "grain_*.stl"), ("lammps", "grain_*.mol"),
                                          ("liggghts-multisphere", "clump_*.txt")])
def test_force_removes_the_stale_files_of_the_previous_export(tmp_path, fmt, pattern, capsys):
    big = GrainLibrary.from_distribution(20, seed=2, size=(1e-3, 2e-3))
    small = big.subset([0, 1, 2])
    big.save(tmp_path / "big.json")
    small.save(tmp_path / "small.json")
    out = tmp_path / "out"
    opts = ["--resolution", "4"] if fmt == "stl" else ["--n-spheres", "2", "--steps", "5", "--no-progress",
                                                        "--workers", "1"]
    assert morpho_main(["export", str(tmp_path / "big.json"), "--format", fmt, "-o", str(out)] + opts) == 0
    assert len(list(out.glob(pattern))) == 20
    (out / "my_notes.txt").write_text("the user's own file")
    (out / "grain_user.stl.bak").write_text("not from an export")
    outside = tmp_path / "outside.txt"
    outside.write_text("keep me")
    man = out / f".morpho-export-{fmt}.json"
    doc = json.loads(man.read_text())
    doc["files"] += ["../outside.txt", str(outside)]  # a tampered manifest never reaches outside its folder
    man.write_text(json.dumps(doc))
    capsys.readouterr()
    assert morpho_main(["export", str(tmp_path / "small.json"), "--format", fmt, "-o", str(out)] + opts) == 1
    assert "pass --force" in capsys.readouterr().err  # same names: refused without --force
    assert morpho_main(["export", str(tmp_path / "small.json"), "--format", fmt, "-o", str(out), "--force"]
                       + opts) == 0
    assert "removed 17 file(s) of the previous" in capsys.readouterr().out
    assert len(list(out.glob(pattern))) == 3
    assert (out / "my_notes.txt").exists() and (out / "grain_user.stl.bak").exists() and outside.exists()
    assert (tmp_path / "big.json").exists() and (tmp_path / "small.json").exists()
    assert len(json.loads(man.read_text())["files"]) >= 3


def test_without_force_earlier_files_stay_tracked(tmp_path):
    """Exports with other ids into the same folder keep the earlier files; a later --force removes them."""
    a = GrainLibrary.from_distribution(4, seed=2)
    b = GrainLibrary(a.params[:2], grain_ids=["x", "y"])
    export_library(a, "obj", tmp_path / "m", resolution=3)
    export_library(b, "obj", tmp_path / "m", resolution=3)
    assert len(list((tmp_path / "m").glob("grain_*.obj"))) == 6
    info = export_library(b, "obj", tmp_path / "m", resolution=3, replace=True)
    assert sorted(os.path.basename(p) for p in info["removed_stale"]) == [f"grain_{i}.obj" for i in range(4)]
    assert sorted(p.name for p in (tmp_path / "m").glob("grain_*.obj")) == ["grain_x.obj", "grain_y.obj"]


def test_mesh_file_name_clash_is_refused(tmp_path):
    a = GrainLibrary.from_distribution(2, seed=2)
    b = GrainLibrary(a.params, grain_ids=["a\nb", "a_b"])
    with pytest.raises(ValueError, match="give the same mesh file name 'grain_a_b.stl'"):
        export_library(b, "stl", tmp_path / "m", resolution=3)
