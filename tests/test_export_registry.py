"""Tests of morpho.export.registry: a format added by one registry entry is exported by the API and by
``morpho export --format``, with the planned outputs, manifest and --force handling the entry declares."""
import os

import pytest

from morpho import _cli_library
from morpho.atomic import atomic_write_text
from morpho.cli import build_parser, main as morpho_main
from morpho.export import (FORMATS, ExportFormat, export_library, format_names, get_format, register_format,
                           unregister_format)
from morpho.export.registry import CLI_OPTIONS
from morpho.library import GrainLibrary

NAME = "xyz-test"


def _export_xyz(library, output, steps=1, seed=0):
    """A throw-away format: one ``grain_<i>.xyz`` per grain (mass centre repeated ``steps`` times)."""
    lib = library if library.has_poses else library.with_grid_poses(seed=seed)
    os.makedirs(output, exist_ok=True)
    files = []
    for i, p in enumerate(lib.positions):
        path = os.path.join(os.fspath(output), f"grain_{i}.xyz")
        atomic_write_text(path, "".join(f"{p[0]!r} {p[1]!r} {p[2]!r}\n" for _ in range(steps)))
        files.append(path)
    return {"files": files, "n_grains": len(lib)}


def _xyz_targets(library, output):
    return [os.path.join(os.fspath(output), f"grain_{i}.xyz") for i in range(len(library))], []


@pytest.fixture
def xyz_format():
    entry = register_format(ExportFormat(NAME, _export_xyz, description="test format", options=("steps", "seed"),
                                         extensions=(".xyz",), targets=_xyz_targets, manifest_folder=os.fspath))
    try:
        yield entry
    finally:
        unregister_format(NAME)
    assert NAME not in format_names()


@pytest.fixture(scope="module")
def lib_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("lib") / "lib.json"
    GrainLibrary.from_distribution(4, seed=1, size=(5e-3, 8e-3)).save(path)
    return path


def test_a_registered_format_exports_through_the_api_and_the_cli(tmp_path, lib_file, xyz_format, capsys):
    lib = GrainLibrary.load(lib_file)
    assert NAME in format_names() and NAME not in FORMATS  # FORMATS: the built-in formats
    assert get_format(NAME) is xyz_format
    api = export_library(lib, NAME, tmp_path / "api", steps=3, seed=2)
    assert len(api["files"]) == 4 and api["n_grains"] == 4
    assert api["manifest"] == str(tmp_path / "api" / f".morpho-export-{NAME}.json")
    # the command fills the options the entry asks for (--steps, --seed) and claims the planned outputs
    assert _cli_library.export_targets(lib, NAME, tmp_path / "cli") == (
        [str(tmp_path / "cli" / f"grain_{i}.xyz") for i in range(4)], [])
    assert morpho_main(["export", str(lib_file), "--format", NAME, "-o", str(tmp_path / "cli"), "--steps", "3",
                        "--seed", "2"]) == 0
    assert f"exported 4 grains as {NAME}: 4 file(s)" in capsys.readouterr().out
    for i in range(4):
        a = (tmp_path / "api" / f"grain_{i}.xyz").read_bytes()
        assert a == (tmp_path / "cli" / f"grain_{i}.xyz").read_bytes()
        assert len(a.splitlines()) == 3
    assert (tmp_path / "cli" / f".morpho-export-{NAME}.json").is_file()
    # the output rule applies: a second export refuses existing files unless --force
    assert morpho_main(["export", str(lib_file), "--format", NAME, "-o", str(tmp_path / "cli")]) == 1
    assert "exists; pass --force" in capsys.readouterr().err


def test_force_removes_the_stale_files_of_a_registered_format(tmp_path, lib_file, xyz_format, capsys):
    out = tmp_path / "o"
    assert morpho_main(["export", str(lib_file), "--format", NAME, "-o", str(out)]) == 0
    small = tmp_path / "small.json"
    GrainLibrary.load(lib_file).subset([0, 1]).save(small)
    assert morpho_main(["export", str(small), "--format", NAME, "-o", str(out), "--force"]) == 0
    assert "removed 2 file(s) of the previous" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == [f".morpho-export-{NAME}.json", "grain_0.xyz", "grain_1.xyz"]


def test_the_cli_offers_only_registered_formats(tmp_path, lib_file, xyz_format, capsys):
    unregister_format(NAME)
    try:
        with pytest.raises(SystemExit):
            morpho_main(["export", str(lib_file), "--format", NAME, "-o", str(tmp_path / "x")])
        assert "invalid choice" in capsys.readouterr().err
        with pytest.raises(ValueError, match=f"unknown export format '{NAME}'; choose from yade, "):
            export_library(GrainLibrary.load(lib_file), NAME, tmp_path / "x")
    finally:
        register_format(xyz_format)


def test_registry_entries_are_checked(xyz_format):
    with pytest.raises(ValueError, match="already registered"):
        register_format(ExportFormat(NAME, _export_xyz))
    assert register_format(ExportFormat(NAME, _export_xyz), replace=True).options == ()
    with pytest.raises(ValueError, match=r"options \['colour'\] are not offered by 'morpho export'"):
        ExportFormat("x", _export_xyz, options=("colour",))
    with pytest.raises(TypeError, match="writer must be callable"):
        ExportFormat("x", "not a function")
    with pytest.raises(ValueError, match="non-empty name"):
        ExportFormat(" x", _export_xyz)
    with pytest.raises(TypeError, match="needs an ExportFormat"):
        register_format({"name": "x"})
    with pytest.raises(ValueError, match="unknown export format 'nope'"):
        unregister_format("nope")


def test_builtin_formats_are_registry_entries():
    assert format_names()[:len(FORMATS)] == FORMATS
    assert FORMATS == ("yade", "liggghts-multisphere", "liggghts-superquadric", "lammps", "sudodem", "stl", "ply",
                       "obj", "vtp", "csv", "json")
    # per-grain formats keep a manifest, single-file formats do not
    with_manifest = {f for f in FORMATS if get_format(f).manifest_path("out") is not None}
    assert with_manifest == {"liggghts-multisphere", "lammps", "stl", "ply", "obj"}
    assert get_format("liggghts-multisphere").manifest_path("run/in.grains") == os.path.join(
        os.path.abspath("run/in_clumps"), ".morpho-export-liggghts-multisphere.json")


def test_the_cli_help_names_the_formats_taking_an_option(xyz_format, monkeypatch, capsys):
    register_format(ExportFormat(NAME, _export_xyz, options=("n_spheres", "steps")), replace=True)
    monkeypatch.setenv("COLUMNS", "1000")  # one help line per option
    with pytest.raises(SystemExit) as e:
        morpho_main(["export", "--help"])
    assert e.value.code == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(f"spheres per clump (yade, liggghts-multisphere, lammps, {NAME})" in ln for ln in lines)
    assert any("mesh resolution (stl/ply/obj/vtp): intervals" in ln for ln in lines)


def test_every_cli_option_of_the_registry_is_filled_by_the_command(xyz_format):
    register_format(ExportFormat(NAME, lambda library, output, **kw: kw, options=CLI_OPTIONS), replace=True)
    args = build_parser().parse_args(["export", "lib.json", "--format", NAME, "-o", "out", "--no-progress",
                                      "--lammps-shape", "superellipsoid", "--n-spheres", "7"])
    opts = _cli_library.export_options(args)
    assert set(opts) == set(CLI_OPTIONS)
    assert opts["progress"] is False and opts["shape"] == "superellipsoid" and opts["n_spheres"] == 7
