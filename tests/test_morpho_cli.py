"""The ``morpho`` command line (:mod:`morpho.cli`) and its output rule: no command writes over one of its inputs,
an existing output file or a non-empty report folder is refused without ``--force``, a folder export checks every
planned file; bad ``--workers`` and ``--scale`` are refused, ``describe`` reads point clouds strictly and ``mass``
reads grain libraries and refuses a zero density."""
import json

import pytest

from morpho import PolySuperellipsoid, cli as morpho_cli
from morpho.cli import main as morpho_main
from morpho.export import export_library
from morpho.io import write_points
from morpho.library import GrainLibrary
from morpho.reports import load_shapes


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


def test_workers_negative_refused_by_export(lib_path, tmp_path, capsys):
    for fmt in ("yade", "vtp"):
        code, err = _run(["export", lib_path, "--format", fmt, "-o", tmp_path / f"w_{fmt}", "--workers", -2],
                         capsys)
        assert code == 1 and "--workers must be >= 0" in err


def test_describe_point_cloud_uses_the_strict_reader(tmp_path, capsys):
    p = tmp_path / "cut.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 10\nproperty float x\nproperty float y\n"
                 "property float z\nend_header\n1 2 3\n")
    code, err = _run(["describe", p], capsys)
    assert code == 1 and "header declares 10 vertices" in err


@pytest.fixture(scope="module")
def lib8():
    return GrainLibrary.from_distribution(8, seed=4, size=(1e-3, 2e-3), density=2400.0)


def _write(path, doc):
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("fmt", ["json", "parquet", "neutral"])
def test_morpho_mass_reads_libraries(tmp_path, lib8, fmt, capsys):
    lib = lib8.subset([0, 1])
    if fmt == "neutral":
        path = export_library(lib, "json", tmp_path / "n.json")["files"][0]
    else:
        path = tmp_path / f"lib.{fmt}"
        lib.save(path)
    shapes, density = load_shapes(path)
    assert density == 2400.0 and [s.params.tolist() for s in shapes] == lib.params.tolist()
    rc = morpho_main(["mass", str(path), "-o", str(tmp_path / "rep"), "--qmc-points", "256", "--scrambles", "2"])
    assert rc == 0, capsys.readouterr().err
    summary = json.loads((tmp_path / "rep" / "mass_properties.json").read_text())["summary"]
    assert summary["grains"] == 2 and summary["density"] == 2400.0  # the library's density, not 2650


def test_morpho_mass_refuses_a_zero_density(tmp_path, lib8, capsys):
    path = tmp_path / "lib.json"
    lib8.subset([0]).save(path)
    rc = morpho_main(["mass", str(path), "-o", str(tmp_path / "rep"), "--density", "0", "--qmc-points", "256"])
    assert rc == 1 and "--density (kg/m^3) must be finite and > 0, got 0.0" in capsys.readouterr().err
    assert not (tmp_path / "rep" / "mass_properties.json").exists()
    shapes = _write(tmp_path / "s.json", {"shapes": [lib8[0].to_dict()], "density": 0})
    with pytest.raises(ValueError, match="density .* must be finite and > 0, got 0"):
        load_shapes(shapes)


def _argparse_error(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        morpho_cli.main([str(a) for a in argv])
    assert exc.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("value", ["nan", "-2", "0", "inf"])
def test_bad_scale_is_a_clear_error(value, tmp_path, capsys):
    err = _argparse_error(["fit", "a.xyz", "--scale", value, "-o", tmp_path / "x.json"], capsys)
    assert "scale must be finite and positive" in err and "JSON" not in err
