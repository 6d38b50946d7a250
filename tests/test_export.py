"""Tests of morpho.clump, morpho.export file contents and the CLI sub-commands (no external programs)."""
import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho import _cli_library
from morpho._cli_fit import CommandParser
from morpho.clump import clump_quality, sphere_clump
from morpho.export import FORMATS, clump_settings, export_library
from morpho.library import GrainLibrary
from morpho.transforms import quaternion_to_matrix


@pytest.fixture(scope="module")
def lib():
    return GrainLibrary.from_distribution(3, seed=2, size=(8e-3, 1.2e-2)).with_grid_poses(seed=3)


def test_clump_spheres_are_inscribed_and_improve_with_count():
    s = PolySuperellipsoid((1.0, 0.6, 0.7, 0.5, 0.4, 0.35), 0.6, 1.3)
    q = []
    for k in (1, 5, 20):
        c = sphere_clump(s, k, seed=0)
        assert len(c) == k
        # every sphere lies inside the PSE: its surface points are inside (F <= 1)
        d = np.random.default_rng(0).normal(size=(200, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts = (c.centers[:, None, :] + c.radii[:, None, None] * d[None]).reshape(-1, 3)
        assert np.all(s.inside_outside(pts) <= 1.0 + 1e-9)
        q.append(clump_quality(s, c, n_points=2 ** 15))
    ious = [x["iou"] for x in q]
    assert ious[0] < ious[1] < ious[2] <= 1.0
    assert all(x["volume_error"] < 0 for x in q)  # inscribed clumps under-fill
    assert sphere_clump(s, 5, seed=0).centers.tobytes() == sphere_clump(s, 5, seed=0).centers.tobytes()
    with pytest.raises(ValueError):
        sphere_clump(s, 0)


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


def test_clump_modes_and_export_default(tmp_path, lib):
    assert clump_settings("inscribed", 50) == {"method": "optimized", "allow_protrusion": False}
    assert clump_settings("protruding", 3) == {"method": "optimized", "allow_protrusion": True}
    assert clump_settings("greedy", 50) == {"method": "greedy"}
    with pytest.raises(ValueError):
        clump_settings("kmeans", 10)
    with pytest.raises(ValueError):
        clump_settings("inscribed", 0)
    with pytest.raises(ValueError):
        export_library(lib, "yade", tmp_path / "bad", n_spheres=4, clump="bogus")
    small = lib.subset([0, 1])
    a = export_library(small, "yade", tmp_path / "p1", n_spheres=4, clump="protruding", steps=10)
    b = export_library(small, "yade", tmp_path / "p2", n_spheres=4, clump="protruding", steps=10, workers=2)
    text = open(a["script"]).read()
    assert text == open(b["script"]).read()  # the worker count does not change the export
    assert a["clump"] == {"method": "optimized", "allow_protrusion": True}
    assert 0.0 < a["max_protrusion_rel"] < 1.0
    assert 'clump mode "protruding"' in text and "may protrude" in text and "greedy maximum coverage" not in text
    ins = export_library(small, "liggghts-multisphere", tmp_path / "i", n_spheres=4, steps=10)  # default mode
    head = open(ins["input"]).read()
    assert ins["clump"]["allow_protrusion"] is False and ins["max_protrusion_rel"] == 0.0
    assert 'mode "inscribed"' in head and "inscribed spheres" in head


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


def test_sudodem_and_meshes_and_vtp(tmp_path, lib):
    info = export_library(lib, "sudodem", tmp_path / "s")
    text = open(info["script"]).read()
    compile(text, info["script"], "exec")
    assert "NewPolySuperellipsoid" in text
    for fmt in ("stl", "ply", "obj"):
        files = export_library(lib, fmt, tmp_path / fmt, resolution=8)["files"]
        assert len(files) == 3
    import trimesh
    m = trimesh.load(tmp_path / "stl" / "grain_0.stl")
    assert m.is_watertight
    np.testing.assert_allclose(m.center_mass, lib.positions[0], atol=1e-2 * lib.bounding_radii()[0])
    vtp = export_library(lib, "vtp", tmp_path / "g.vtp", resolution=6)["files"][0]
    root = ET.parse(vtp).getroot()
    piece = root.find("PolyData/Piece")
    npolys = int(piece.get("NumberOfPolys"))
    gid = [a for a in piece.iter("DataArray") if a.get("Name") == "grain_id"][0]
    ids = np.array(gid.text.split(), dtype=int)
    assert len(ids) == npolys == 3 * 12 * 36 and set(ids.tolist()) == {0, 1, 2}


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


def _parser():
    p = CommandParser()
    sub = p.add_subparsers(dest="command")
    _cli_library.register(sub)
    return p


def test_cli_library_describe_export(tmp_path, shared_data, capsys):
    p = _parser()
    out = tmp_path / "m.parquet"
    table = shared_data / "sand_atlas" / "hostun-0000005.csv"
    args = p.parse_args(["library", "--match", str(table), "--n", "200", "--seed", "1", "-o", str(out)])
    assert args.func(args) == 0
    assert "KS distances" in capsys.readouterr().out
    assert len(GrainLibrary.load(out)) == 200
    args = p.parse_args(["describe", str(out), "-o", str(tmp_path / "d.csv"), "--zingg", str(tmp_path / "z.png"),
                         "--reference", str(table)])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "flatness" in text and "KS distance flatness" in text
    args = p.parse_args(["library", "--ottawa-20-30", "--preset", "triaxial", "--n", "5", "-o", str(tmp_path / "o.json")])
    assert args.func(args) == 0
    args = p.parse_args(["export", str(tmp_path / "o.json"), "--format", "vtp", "-o", str(tmp_path / "o.vtp"),
                         "--resolution", "4"])
    assert args.func(args) == 0 and (tmp_path / "o.vtp").exists()
    args = p.parse_args(["export", str(tmp_path / "o.json"), "--format", "yade", "-o", str(tmp_path / "y"),
                         "--n-spheres", "3", "--clump", "inscribed", "--workers", "1", "--steps", "5"])
    assert args.func(args) == 0
    out_text = capsys.readouterr()
    assert "allow_protrusion': False" in out_text.out and "sphere clumps" in out_text.err  # progress bar shown
    assert (tmp_path / "y" / "yade_script.py").exists()
    with pytest.raises(SystemExit):
        p.parse_args(["export", str(out), "--format", "bogus", "-o", "x"])
    with pytest.raises(SystemExit):
        p.parse_args(["export", str(out), "--format", "yade", "-o", "x", "--clump", "nope"])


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
    import os
    import subprocess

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
    from morpho.clump import SphereClump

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


def test_given_clumps_are_used_by_every_clump_export(tmp_path, lib):
    from morpho.clump import SphereClump

    clumps = [SphereClump(lib.mass_properties()["centroid"][i][None, :], [0.2 * lib.params[i, :6].min()])
              for i in range(len(lib))]
    for fmt in ("yade", "liggghts-multisphere", "lammps"):
        info = export_library(lib, fmt, tmp_path / fmt.replace("-", "_"), clumps=clumps, steps=10)
        assert info["clump"] == {"method": "given"} and info["n_spheres_total"] == 3
        assert info["max_protrusion_rel"] == 0.0  # one small central sphere stays inside


@pytest.mark.parametrize("d", (1e-4, 1.0))
def test_liggghts_and_lammps_lengths_follow_the_grain_size(tmp_path, d):
    """Every length/volume threshold written is derived from the grains (LIGGGHTS' absolute volume limits broke
    sub-millimetre grains)."""
    from morpho.clump import SphereClump

    small = GrainLibrary.from_distribution(2, seed=1, size=(d, 1.2 * d)).with_grid_poses(seed=0)
    mp = small.mass_properties()
    clumps = [SphereClump(mp["centroid"][i][None, :], [0.25 * s.equivalent_diameter]) for i, s in
              enumerate(small.shapes)]
    info = export_library(small, "liggghts-multisphere", tmp_path / "l", clumps=clumps, steps=10)
    text = open(info["input"]).read()
    regions = [ln.split() for ln in text.splitlines() if ln.startswith("region ins")]
    for r in regions:
        vol = np.prod([float(r[4]) - float(r[3]), float(r[6]) - float(r[5]), float(r[8]) - float(r[7])])
        assert 0 < float(r[r.index("volume_limit") + 1]) < 1e-2 * vol
    tmpl = [ln.split() for ln in text.splitlines() if "particletemplate/multisphere" in ln]
    for t in tmpl:
        assert float(t[t.index("volume_limit") + 1]) < 1e-2 * (4 / 3) * np.pi * (0.25 * d) ** 3
    lmp = export_library(small, "lammps", tmp_path / "m", clumps=clumps, steps=10)
    ltext = open(lmp["input"]).read()
    skin = float(next(ln.split()[1] for ln in ltext.splitlines() if ln.startswith("neighbor")))
    cut = float(next(ln.split()[-1] for ln in ltext.splitlines() if ln.startswith("comm_modify")))
    assert 0.01 * d < skin < d and 2 * small.bounding_radii().max() < cut < 10 * d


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
