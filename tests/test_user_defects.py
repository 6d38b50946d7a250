"""Issue 13 (morpho side): one output rule for every command (items 8), atomic writes and smaller defects (item 9).

Each test reproduces a defect found by using the toolkit as a new user would; before the fixes every one of them
failed (an input overwritten, a 0600 file, a leftover temporary, a silent unit, ...).
"""
import json
import logging
import os
import stat
import time

import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho import cli as morpho_cli
from morpho._atomic import TMP_TAG, atomic_write_text, output_policy
from morpho.descriptors import read_sand_atlas_csv
from morpho.export import export_library
from morpho.io import write_points
from morpho.library import GrainLibrary

EXPORTS = ("yade", "liggghts-multisphere", "liggghts-superquadric", "sudodem", "stl", "ply", "obj", "vtp", "csv",
           "json", "lammps")


@pytest.fixture
def lib_path(tmp_path):
    lib = GrainLibrary.from_distribution(3, seed=0).with_grid_poses()
    p = tmp_path / "self.json"
    lib.save(p)
    return p


def _run(argv, capsys):
    code = morpho_cli.main([str(a) for a in argv])
    return code, capsys.readouterr().err


def _cloud(tmp_path, name="self.ply"):
    pts = PolySuperellipsoid((1.0, 0.6, 0.8, 0.9, 0.7, 0.4), 0.6, 1.3).sample_surface(300, seed=0)
    write_points(tmp_path / name, pts)
    return tmp_path / name


# ------------------------------------------------------------------------------- item 8: the output rule
@pytest.mark.parametrize("fmt", EXPORTS)
def test_export_never_writes_over_its_input(lib_path, capsys, fmt):
    before = lib_path.read_bytes()
    code, err = _run(["export", lib_path, "--format", fmt, "-o", lib_path, "--force", "--no-progress"], capsys)
    assert code == 1 and lib_path.read_bytes() == before
    assert "input" in err or "existing file" in err


@pytest.mark.parametrize("fmt", ["vtp", "json", "csv", "yade", "sudodem", "liggghts-superquadric"])
def test_single_file_export_refuses_existing_output_without_force(lib_path, tmp_path, capsys, fmt):
    out = tmp_path / f"out.{fmt}.txt"
    out.write_text("precious")
    code, err = _run(["export", lib_path, "--format", fmt, "-o", out], capsys)
    assert code == 1 and "exists; pass --force" in err and out.read_text() == "precious"
    code, _ = _run(["export", lib_path, "--format", fmt, "-o", out, "--force"], capsys)
    assert code == 0 and out.read_text() != "precious"


def test_export_into_a_folder_checks_every_planned_file(lib_path, tmp_path, capsys):
    folder = tmp_path / "meshes"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")  # a folder may hold other files
    assert _run(["export", lib_path, "--format", "stl", "-o", folder], capsys)[0] == 0
    n = len(list(folder.glob("grain_*.stl")))
    assert n == 3
    code, err = _run(["export", lib_path, "--format", "stl", "-o", folder], capsys)
    assert code == 1 and "grain_0.stl exists; pass --force" in err
    assert _run(["export", lib_path, "--format", "stl", "-o", folder, "--force"], capsys)[0] == 0
    assert (folder / "notes.txt").read_text() == "mine"
    # an input inside the output folder is protected even with --force
    inside = tmp_path / "exp"
    inside.mkdir()
    lib_in = inside / "grains.json"
    lib_in.write_bytes(lib_path.read_bytes())
    code, err = _run(["export", lib_in, "--format", "json", "-o", inside, "--force"], capsys)
    assert code == 1 and "it is an input" in err and lib_in.read_bytes() == lib_path.read_bytes()


def test_fit_never_writes_over_its_input_and_needs_force(tmp_path, capsys):
    cloud = _cloud(tmp_path)
    before = cloud.read_bytes()
    code, err = _run(["fit", cloud, "-o", cloud, "--preset", "fast", "--no-progress", "--force"], capsys)
    assert code == 1 and "it is an input" in err and cloud.read_bytes() == before
    out = tmp_path / "fit.json"
    out.write_text("old")
    code, err = _run(["fit", cloud, "-o", out, "--preset", "fast", "--no-progress"], capsys)
    assert code == 1 and "exists; pass --force" in err and out.read_text() == "old"
    plots = tmp_path / "plots"
    plots.mkdir()
    (plots / "x.png").write_bytes(b"x")
    code, err = _run(["fit", cloud, "-o", tmp_path / "new.json", "--plots", plots, "--preset", "fast",
                      "--no-progress"], capsys)
    assert code == 1 and "not empty; pass --force" in err and not (tmp_path / "new.json").exists()
    assert _run(["fit", cloud, "-o", out, "--preset", "fast", "--no-progress", "--force"], capsys)[0] == 0
    assert json.loads(out.read_text())["format"] == "morpho-fit-results"


def test_library_and_describe_output_rule(lib_path, tmp_path, capsys, repo_root):
    table = tmp_path / "table.csv"
    table.write_bytes((repo_root / "data" / "sand_tables" / "hamburg-0000004_rows1-174.csv").read_bytes())
    before = table.read_bytes()
    code, err = _run(["library", "--match", table, "--n", "5", "-o", tmp_path / "l.json", "--csv", table,
                      "--force"], capsys)
    assert code == 1 and "it is an input" in err and table.read_bytes() == before
    code, err = _run(["library", "--n", "5", "-o", tmp_path / "a.json", "--csv", tmp_path / "a.json"], capsys)
    assert code == 1 and "given twice" in err
    code, err = _run(["library", "--n", "5", "-o", lib_path], capsys)
    assert code == 1 and "exists; pass --force" in err
    assert _run(["library", "--n", "5", "-o", lib_path, "--force"], capsys)[0] == 0
    assert len(GrainLibrary.load(lib_path)) == 5
    lib_before = lib_path.read_bytes()
    code, err = _run(["describe", lib_path, "-o", lib_path, "--force"], capsys)
    assert code == 1 and "it is an input" in err and lib_path.read_bytes() == lib_before
    (tmp_path / "z.png").write_bytes(b"png")
    code, err = _run(["describe", lib_path, "--zingg", tmp_path / "z.png"], capsys)
    assert code == 1 and "exists; pass --force" in err and (tmp_path / "z.png").read_bytes() == b"png"


def test_mass_and_demo_report_folders(tmp_path, capsys, repo_root):
    src = tmp_path / "grains.json"
    text = json.dumps([PolySuperellipsoid((1.0, 0.6, 0.8, 0.9, 0.7, 0.4), 0.6, 1.3).to_dict()])
    src.write_text(text)
    code, err = _run(["mass", src, "-o", src, "--force"], capsys)
    assert code == 1 and "input" in err and src.read_text() == text
    out = tmp_path / "m"
    opts = ["--qmc-points", 4096, "--scrambles", 4]
    assert _run(["mass", src, "-o", out] + opts, capsys)[0] == 0
    code, err = _run(["mass", src, "-o", out] + opts, capsys)
    assert code == 1 and "not empty; pass --force" in err
    assert _run(["mass", src, "-o", out, "--force"] + opts, capsys)[0] == 0
    # the report folder of ``morpho demo`` follows the same rule (checked before any work is done)
    rep = tmp_path / "report"
    rep.mkdir()
    (rep / "index.md").write_text("old")
    code, err = _run(["demo", "--out", rep], capsys)
    assert code == 1 and "not empty; pass --force" in err and (rep / "index.md").read_text() == "old"
    code, err = _run(["demo", "--out", rep, "--workers", -2, "--force"], capsys)
    assert code == 1 and "--workers must be >= 1" in err


def test_output_policy_protects_inputs_even_with_force(tmp_path):
    inp = tmp_path / "in.txt"
    inp.write_text("input")
    link = tmp_path / "link.txt"
    os.symlink(inp, link)
    with output_policy([inp], force=True):
        for target in (inp, link, tmp_path / "." / "in.txt"):
            with pytest.raises(ValueError, match="it is an input"):
                atomic_write_text(target, "x")
        atomic_write_text(tmp_path / "out.txt", "a")
        atomic_write_text(tmp_path / "out.txt", "b")  # the command may rewrite its own output
    assert inp.read_text() == "input" and (tmp_path / "out.txt").read_text() == "b"
    with output_policy([inp], force=False):
        with pytest.raises(FileExistsError, match="pass --force"):
            atomic_write_text(tmp_path / "out.txt", "c")


# ------------------------------------------------------------------------------- item 9: atomic writes
def test_atomic_write_respects_umask_and_existing_mode(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "new.txt", "x")
        assert stat.S_IMODE(os.stat(tmp_path / "new.txt").st_mode) == 0o640  # mkstemp alone gives 0600
    finally:
        os.umask(old)
    p = tmp_path / "kept.txt"
    p.write_text("x")
    os.chmod(p, 0o604)
    atomic_write_text(p, "y")
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o604 and p.read_text() == "y"


def test_leftover_temporaries_of_a_killed_run_are_removed(tmp_path):
    target = tmp_path / "out.json"
    dead = 2 ** 22 + 12345  # above the default pid_max: no such process
    while True:
        try:
            os.kill(dead, 0)
            dead += 1
        except ProcessLookupError:
            break
        except PermissionError:
            dead += 1
    stale = tmp_path / f".out.json{TMP_TAG}{dead}-abcd1234.json"
    mine_old = tmp_path / f".out.json{TMP_TAG}{os.getpid()}-efgh5678.json"
    live = tmp_path / f".out.json{TMP_TAG}1-ijkl9012.json"  # pid 1 is alive: maybe writing right now
    other = tmp_path / f".other.json{TMP_TAG}{dead}-mnop3456.json"
    past = time.time() - 3600
    for f in (stale, mine_old, live, other):
        f.write_text("partial")
        os.utime(f, (past, past))
    atomic_write_text(target, "{}")
    assert target.read_text() == "{}"
    assert not stale.exists() and not mine_old.exists()
    assert live.exists() and other.exists()  # another live writer's file and other targets are left alone
    # a failing write leaves nothing behind, and the names are recognisable
    with pytest.raises(RuntimeError):
        from morpho._atomic import atomic_open
        with atomic_open(tmp_path / "fail.txt") as fh:
            fh.write("half")
            names = [p.name for p in tmp_path.iterdir() if p.name.startswith(".fail.txt" + TMP_TAG)]
            assert len(names) == 1
            raise RuntimeError
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".fail.txt")]


# ------------------------------------------------------------------------------- item 9: smaller defects
def test_workers_negative_refused_by_export(lib_path, tmp_path, capsys):
    for fmt in ("yade", "vtp"):
        code, err = _run(["export", lib_path, "--format", fmt, "-o", tmp_path / f"w_{fmt}", "--workers", -2],
                         capsys)
        assert code == 1 and "--workers must be >= 0" in err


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
    from morpho._cli_library import export_targets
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


def test_library_validation_names_the_bad_grain():
    P = np.tile([1.0, 1, 1, 1, 1, 1, 1.0, 1.0], (4, 1))
    P[2, 3] = -0.5
    with pytest.raises(ValueError, match=r"grain 2 \(id 'c'\): radii must be > 0, got ry-=-0.5"):
        GrainLibrary(P, grain_ids=["a", "b", "c", "d"])
    P[2, 3] = 1.0
    P[3, 7] = 2.5
    with pytest.raises(ValueError, match=r"grain 3 \(id '3'\): eps1 and eps2 .* eps2=2.5"):
        GrainLibrary(P)
    P[3, 7] = 1.0
    q = np.tile([1.0, 0, 0, 0], (4, 1))
    q[1] = [2.0, 0, 0, 0]
    with pytest.raises(ValueError, match=r"grain 1 \(id 'b'\): quaternion must be a unit quaternion"):
        GrainLibrary(P, positions=np.zeros((4, 3)), quaternions=q, grain_ids="abcd")


def test_sand_atlas_without_units_is_refused_when_implausible(tmp_path, caplog):
    p = tmp_path / "nounits.csv"
    p.write_text("Particle ID,Equivalent Diameter,Flatness (-),Elongation (-)\n"
                 "1,347.2,0.7,0.8\n2,512.9,0.6,0.9\n3,401.0,0.8,0.7\n")
    with pytest.raises(ValueError, match=r"nounits\.csv: column 'Equivalent Diameter' has no unit.*347.2 - 512.9 m"
                                         r".*units='um'"):
        read_sand_atlas_csv(p)  # before: read as metres, a 347 m grain
    t = read_sand_atlas_csv(p, units="um")
    np.testing.assert_allclose(t["equivalent_diameter"], [347.2e-6, 512.9e-6, 401.0e-6])
    lib = GrainLibrary.match_descriptors(p, 10, seed=0, units="um")
    assert 3e-4 < np.median(lib.descriptors()["equivalent_diameter"]) < 6e-4
    # plausible values in metres (e.g. a table written by DescriptorTable.to_csv) are read as they are
    p.write_text("equivalent_diameter,flatness,elongation\n0.0004,0.7,0.8\n0.0005,0.6,0.9\n")
    np.testing.assert_allclose(read_sand_atlas_csv(p)["equivalent_diameter"], [4e-4, 5e-4])


def test_latin1_table_and_dropped_rows_are_reported(tmp_path, caplog, capsys):
    p = tmp_path / "latin.csv"
    rows = ["1,300,0.7,0.8", "2,350,0.6,0.9", "3,,0.8,0.7", "4,400,1.7,0.7", "5,380,0.6,0.6", "6,320,bad,0.8"]
    p.write_bytes(("Particle ID,Equivalent Diameter (\xb5m),Flatness (-),Elongation (-)\n"
                   + "\n".join(rows) + "\n").encode("latin-1"))
    with caplog.at_level(logging.WARNING):
        t = read_sand_atlas_csv(p)  # before: "'utf-8' codec can't decode byte 0xb5" without the file name
    np.testing.assert_allclose(t["equivalent_diameter"][:2], [300e-6, 350e-6])
    assert "latin.csv is not UTF-8" in caplog.text and "Latin-1" in caplog.text
    assert "1 cell(s) in 1 row(s) are not numbers" in caplog.text
    with pytest.raises(ValueError, match=r"latin\.csv: not utf-8 text"):
        read_sand_atlas_csv(p, encoding="utf-8")
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        lib = GrainLibrary.match_descriptors(p, 20, seed=0)
    assert lib.metadata["n_table_rows"] == 3 and lib.metadata["n_table_rows_dropped"] == 3
    assert "3 of 6 table rows dropped" in caplog.text
    code = morpho_cli.main(["library", "--match", str(p), "--n", "5", "-o", str(tmp_path / "m.json")])
    assert code == 0 and "3 of 6 rows used (3 dropped" in capsys.readouterr().out
    bad = tmp_path / "few.csv"
    bad.write_text("flatness,elongation,equivalent_diameter\n0.5,0.5,1e-4\n2,0.5,1e-4\n")
    with pytest.raises(ValueError, match=r"1 valid row\(s\) of 2 \(1 dropped"):
        GrainLibrary.match_descriptors(bad, 5)


def test_describe_point_cloud_uses_the_strict_reader(tmp_path, capsys):
    p = tmp_path / "cut.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 10\nproperty float x\nproperty float y\n"
                 "property float z\nend_header\n1 2 3\n")
    code, err = _run(["describe", p], capsys)
    assert code == 1 and "header declares 10 vertices" in err
