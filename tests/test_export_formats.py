"""What the export formats write (:mod:`morpho.export`): the JSON export is a loadable grain library, empty
libraries and mesh resolutions beyond memory are refused, and grain ids are escaped in LIGGGHTS and LAMMPS comments
(the programs read such files)."""
import json
import os
import re
import subprocess

import numpy as np
import pytest

from morpho import cli as morpho_cli
import morpho.export as E
import morpho.export.meshes as mesh_export
from morpho.cli import main as morpho_main
from morpho.export import FORMATS, export_library, lammps_command
from morpho.library import GrainLibrary


@pytest.fixture
def lib_path(tmp_path):
    lib = GrainLibrary.from_distribution(3, seed=0).with_grid_poses()
    p = tmp_path / "self.json"
    lib.save(p)
    return p


def _run(argv, capsys):
    code = morpho_cli.main([str(a) for a in argv])
    return code, capsys.readouterr().err


def test_json_export_is_a_loadable_library(lib_path, tmp_path, capsys):
    lib = GrainLibrary.load(lib_path)
    j = tmp_path / "neutral.json"
    export_library(lib, "json", j)
    back = GrainLibrary.load(j)  # before: "not a morpho-grain-library document"
    np.testing.assert_array_equal(back.params, lib.params)
    np.testing.assert_array_equal(back.positions, lib.positions)
    np.testing.assert_array_equal(back.quaternions, lib.quaternions)
    assert back.grain_ids == lib.grain_ids and back.density == lib.density
    assert _run(["export", j, "--format", "vtp", "-o", tmp_path / "v.vtp"], capsys)[0] == 0
    (tmp_path / "other.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(ValueError, match=r"other\.json: not a grain library \(format 'something-else'\)"):
        GrainLibrary.load(tmp_path / "other.json")


@pytest.fixture(scope="module")
def lib8():
    return GrainLibrary.from_distribution(8, seed=4, size=(1e-3, 2e-3), density=2400.0)


@pytest.mark.parametrize("fmt", FORMATS)
def test_exporting_an_empty_library_is_refused(tmp_path, lib8, fmt):
    empty = lib8.subset([])
    with pytest.raises(ValueError, match="library has no grains"):
        export_library(empty, fmt, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_mesh_resolution_beyond_memory_is_refused(tmp_path, lib8, monkeypatch, capsys):
    lib = lib8.subset([0, 1, 2])
    for fmt in ("vtp", "stl"):
        with pytest.raises(ValueError, match=r"resolution must be <= 1024, got 100000.*GiB"):
            export_library(lib, fmt, tmp_path / f"o_{fmt}", resolution=100000)
    with pytest.raises(ValueError, match="resolution must be >= 2"):
        export_library(lib, "stl", tmp_path / "o", resolution=1)
    monkeypatch.setattr(mesh_export, "available_memory", lambda: 2 ** 30)  # 1 GiB available
    est = E.mesh_memory_estimate(3, 300, "vtp") / 2 ** 30
    with pytest.raises(ValueError) as e:
        export_library(lib, "vtp", tmp_path / "o.vtp", resolution=300)
    assert f"would need about {est:.3g} GiB" in str(e.value) and "1 GiB available" in str(e.value)
    assert not (tmp_path / "o.vtp").exists()
    assert export_library(lib, "vtp", tmp_path / "ok.vtp", resolution=4)["files"]  # a sane resolution still works
    monkeypatch.undo()
    src = tmp_path / "l.json"
    lib.save(src)
    assert morpho_main(["export", str(src), "--format", "vtp", "-o", str(tmp_path / "c.vtp"),
                        "--resolution", "100000"]) == 1
    assert "would need about" in capsys.readouterr().err


BAD_IDS = ["grain\nwith newline", "tab\there", "cr\rlf", "nul\x00x", "quote\"and'apostrophe", "dollar$x & amp",
           "unicode\u2028sep é"]


def _bad_id_library(lib8):
    lib = lib8.subset(range(len(BAD_IDS)))
    return GrainLibrary(lib.params, lib.density, grain_ids=BAD_IDS).with_grid_poses(spacing=1.3, seed=2)


def _control_free(text):
    return not re.search(r"[\x00-\x08\x0b-\x1f\x7f\u0080-\uffff]", text)


def test_grain_ids_are_escaped_in_liggghts_and_lammps_comments(tmp_path, lib8):
    lib = _bad_id_library(lib8)
    lig = export_library(lib, "liggghts-multisphere", tmp_path / "lig", n_spheres=3, steps=5, young=1e6)
    lam = export_library(lib, "lammps", tmp_path / "lam", n_spheres=3, steps=5, young=1e6)
    clump_files = [f for f in lig["files"] if os.path.basename(f).startswith("clump_")]
    mol_files = [f for f in lam["files"] if f.endswith(".mol")]
    assert len(clump_files) == len(mol_files) == len(BAD_IDS)
    for k, (cf, mf) in enumerate(zip(clump_files, mol_files)):
        ctext = open(cf, encoding="utf-8", newline="").read()
        mtext = open(mf, encoding="utf-8", newline="").read()
        assert _control_free(ctext) and _control_free(mtext)
        want = json.dumps(BAD_IDS[k])[1:-1]
        assert ctext.startswith(f"# grain {want}: ") and mtext.startswith(f"# grain {want}: ")
        rows = ctext.splitlines()[1:]  # every line after the comment is "x y z r"
        assert rows and all(len(r.split()) == 4 for r in rows) and not any("#" in r for r in rows)
        lines = mtext.splitlines()
        assert lines[1] == "" and lines[2].endswith(" atoms")  # header keywords where LAMMPS expects them
    for f in lig["files"] + lam["files"]:
        assert _control_free(open(f, encoding="utf-8").read()), f


def test_liggghts_reads_the_file_with_such_ids(tmp_path, lib8):
    if not os.path.exists("/usr/bin/liggghts"):
        pytest.skip("liggghts is not installed at /usr/bin/liggghts (Debian package 'liggghts')")
    lib = _bad_id_library(lib8).subset([0, 3])  # a newline and a NUL in the ids
    info = export_library(lib, "liggghts-multisphere", tmp_path / "lig", n_spheres=3, steps=5, young=1e6,
                          workers=1)
    res = subprocess.run(["/usr/bin/liggghts", "-in", "in.liggghts"], cwd=tmp_path / "lig", capture_output=True,
                         text=True, timeout=120)
    log = (tmp_path / "lig" / "log.liggghts").read_text(errors="replace")
    assert res.returncode == 0 and "ERROR" not in log, res.stdout[-2000:] + res.stderr[-2000:]
    assert len(re.findall(r"inserted 1 particle templates", log)) == info["n_grains"] == 2


def test_lammps_reads_the_files_with_such_ids(tmp_path, lib8):
    try:
        argv, env = lammps_command(1)
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    lib = _bad_id_library(lib8).subset([0, 3])
    export_library(lib, "lammps", tmp_path / "lam", n_spheres=3, steps=5, young=1e6, workers=1)
    res = subprocess.run(argv, cwd=tmp_path / "lam", env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "ERROR" not in res.stdout, res.stdout[-2000:] + res.stderr[-2000:]
