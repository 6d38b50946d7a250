"""Run exported inputs in the real DEM programs (Debian yade 2023.02a, liggghts 3.8.0) and check every grain."""
import json
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from morpho.export import export_library
from morpho.library import GrainLibrary

pytestmark = pytest.mark.peers


@pytest.fixture(scope="module")
def small_library():
    # six ~1 cm grains just above the floor: they land within the run
    return GrainLibrary.from_distribution(6, seed=3, size=(8e-3, 1.2e-2)).with_grid_poses(spacing=1.05, seed=1)


def _run(cmd, cwd, timeout=240):
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{cmd[0]} failed ({res.returncode}):\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return res


def test_yade_runs_exported_clumps(tmp_path, small_library):
    if shutil.which("yade") is None:
        pytest.skip("yade is not installed (Debian package 'yade')")
    lib = small_library
    # protruding optimised clumps (the non-default mode; computed in 2 workers) run in YADE too
    info = export_library(lib, "yade", tmp_path / "yade", n_spheres=20, steps=2000, young=1e6, workers=2,
                          clump="protruding")
    assert info["clump"] == {"method": "optimized", "allow_protrusion": True}
    _run(["yade", "-n", "-x", "yade_script.py"], cwd=tmp_path / "yade")
    res = json.load(open(info["result"]))
    assert res["iterations"] == 2000
    assert res["n_clumps"] == len(lib) == res["n_grains"]
    assert res["n_bodies"] == 1 + len(lib) + info["n_spheres_total"]  # floor + clumps + member spheres
    np.testing.assert_allclose(res["masses"], lib.mass_properties()["mass"], rtol=1e-12)  # exact masses kept
    z0 = np.array(res["initial_positions"])[:, 2]
    z1 = np.array(res["positions"])[:, 2]
    assert np.all(z1 < z0)  # fell under gravity
    assert res["members_min_z"] > res["floor_z"] - 0.2 * lib.bounding_radii().min()  # resting on the floor
    assert np.all(np.isfinite(res["positions"]))


def test_liggghts_runs_exported_multisphere(tmp_path, small_library):
    if shutil.which("liggghts") is None:
        pytest.skip("liggghts is not installed (Debian package 'liggghts')")
    lib = small_library
    steps = 400
    # the default mode: inscribed optimised clumps
    info = export_library(lib, "liggghts-multisphere", tmp_path / "lig", n_spheres=8, steps=steps, young=1e6)
    assert info["clump"] == {"method": "optimized", "allow_protrusion": False} and info["max_protrusion_rel"] == 0
    res = _run(["liggghts", "-in", "in.liggghts"], cwd=tmp_path / "lig")
    log = (tmp_path / "lig" / "log.liggghts").read_text()
    inserted = re.findall(r"inserted 1 particle templates \(mass ([0-9.eE+-]+)\)", log)
    assert len(inserted) == len(lib)
    np.testing.assert_allclose(sorted(map(float, inserted)), sorted(lib.mass_properties()["mass"]), rtol=1e-5)
    dump = (tmp_path / "lig" / "post" / f"dump_{steps}.liggghts").read_text().splitlines()
    natoms = int(dump[dump.index("ITEM: NUMBER OF ATOMS") + 1])
    assert natoms == info["n_spheres_total"]  # no sphere (hence no grain) lost
    start = next(i for i, ln in enumerate(dump) if ln.startswith("ITEM: ATOMS")) + 1
    atoms = np.array([ln.split() for ln in dump[start:]], dtype=float)
    assert len(atoms) == natoms
    floor = min(lib.positions[:, 2] - lib.bounding_radii())
    assert np.all(atoms[:, 4] - atoms[:, 8] > floor - 0.2 * lib.bounding_radii().min())
    assert "ERROR" not in res.stdout


# ------------------------------------------------------------------------------------------------ LAMMPS and sizes
def _lammps_or_skip(n_procs):
    from morpho.export import lammps_command

    try:
        return lammps_command(n_procs)
    except FileNotFoundError as exc:
        pytest.skip(f"LAMMPS/MPI not available ({exc}); pip install -e .[peers]")


def _read_local_dump(path):
    """Blocks of a LAMMPS local dump: {step: (n, k) array}."""
    lines = open(path).read().splitlines()
    out = {}
    i = 0
    while i < len(lines):
        if lines[i].startswith("ITEM: TIMESTEP"):
            step = int(lines[i + 1])
            n = int(lines[i + 3])
            start = next(j for j in range(i, len(lines)) if lines[j].startswith("ITEM: ENTRIES")) + 1
            out[step] = np.array([ln.split() for ln in lines[start:start + n]], dtype=float).reshape(n, -1)
            i = start + n
        else:
            i += 1
    return out


REF_SIZE = 1e-2  # the size the clumps are computed at; other sizes scale the same shapes and clumps


@pytest.fixture(scope="module")
def sized():
    """Six grains of ~REF_SIZE and their 6-sphere inscribed clumps, computed once and scaled to every size."""
    from morpho.clump import clump_shapes

    lib = GrainLibrary.from_distribution(6, seed=3, size=(0.8 * REF_SIZE, 1.2 * REF_SIZE))
    clumps = clump_shapes(lib.shapes, n_spheres=6, seed=0, workers=2)

    def at(d):
        s = d / REF_SIZE
        from morpho.clump import SphereClump

        lib_d = GrainLibrary.from_distribution(6, seed=3, size=(0.8 * d, 1.2 * d)).with_grid_poses(spacing=1.05,
                                                                                                    seed=1)
        np.testing.assert_allclose(lib_d.params[:, :6], lib.params[:, :6] * s, rtol=1e-12)  # the same shapes, scaled
        return lib_d, [SphereClump(c.centers * s, c.radii * s) for c in clumps]

    return at


def _mpi_grid(log):
    """Number of ranks of the LAMMPS processor grid ("a by b by c MPI processor grid")."""
    m = re.search(r"(\d+) by (\d+) by (\d+) MPI processor grid", log)
    assert m, "no MPI processor grid in the LAMMPS log"
    return int(m.group(1)) * int(m.group(2)) * int(m.group(3))


def _run_lammps(folder, n_procs, timeout=600):
    argv, env = _lammps_or_skip(n_procs)
    res = subprocess.run(argv, cwd=folder, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"lmp failed ({res.returncode}):\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return res


def _check_lammps_bed(folder, info, lib, d):
    bodies = _read_local_dump(folder / "bodies.dump")
    last = bodies[max(bodies)]
    last = last[np.argsort(last[:, 1])]  # by molecule ID = grain order
    assert len(last) == len(lib) == info["n_grains"]  # every grain is still a body
    # LAMMPS's own body masses and principal moments are our exact values (to the printed rounding)
    np.testing.assert_allclose(last[:, 2], info["masses"], rtol=1e-12)
    np.testing.assert_allclose(np.sort(last[:, 6:9], axis=1), info["principal_moments"], rtol=1e-8)
    np.testing.assert_allclose(last[:, 2].sum(), lib.mass_properties()["mass"].sum(), rtol=1e-12)
    ke = np.loadtxt(folder / "thermo_ke.txt")
    total = ke[:, 1] + ke[:, 2]
    e_ref = float(np.sum(info["masses"])) * 9.81 * d  # potential energy of lifting every grain by one size
    assert total.max() > 1e-2 * e_ref  # the grains fell ...
    assert total[-1] < 2e-3 * e_ref and total[-1] < 1e-2 * total.max()  # ... and the bed settled
    floor = float(np.min(lib.positions[:, 2] - lib.bounding_radii()))
    assert np.all(last[:, 5] > floor) and np.all(last[:, 5] < lib.positions[:, 2].max())  # on the floor, none lost


def test_lammps_export_runs_on_two_mpi_ranks(tmp_path, sized):
    """The issue's acceptance run: mpirun -np 2 lmp -in in.lammps (domain decomposition over 2 ranks)."""
    argv, _ = _lammps_or_skip(2)
    d = REF_SIZE
    lib, clumps = sized(d)
    folder = tmp_path / "lmp"
    # damping_time: a background drag (like YADE's global damping) so the bed settles within the short run
    info = export_library(lib, "lammps", folder, clumps=clumps, steps=4000, young=1e6, restitution=0.3,
                          damping_time=0.05 * np.sqrt(d / REF_SIZE))
    assert argv[:3] == [argv[0], "-np", "2"]
    res = _run_lammps(folder, 2)
    log = (folder / "log.lammps").read_text()
    assert _mpi_grid(log) == 2 and "with 2 MPI tasks" in log
    assert f"{len(lib)} rigid bodies with {info['n_spheres_total']} atoms" in log
    assert f"Reading rigid body data for {len(lib)} bodies" in log  # the exact values were read in
    assert "ERROR" not in res.stdout
    _check_lammps_bed(folder, info, lib, d)
    # the run script does the same from a shell (library path of the mpich wheel set by run.sh itself)
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    res = subprocess.run(["./run.sh", "2", "-log", "log_sh.lammps", "-skiprun"], cwd=folder, env=env,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert _mpi_grid((folder / "log_sh.lammps").read_text()) == 2  # -skiprun: set up on 2 ranks, no time steps


SIZES = (1e-4, 1e-3, 1e-2, 1.0)


@pytest.mark.parametrize("d", SIZES, ids=lambda d: f"{d * 1e3:g}mm")
@pytest.mark.parametrize("code", ("yade", "liggghts", "lammps"))
def test_exports_run_at_every_size(tmp_path, sized, code, d):
    """0.1 mm to 1 m grains in YADE, LIGGGHTS and LAMMPS. Stiffness scales with size (E = 1 MPa x d / 1 cm), so
    rho g d / E, the settling overlap and the number of steps to settle are the same at every size; the time step
    (Rayleigh / P-wave time ~ d sqrt(rho / E)) then scales as sqrt(d), like the time to fall one size."""
    lib, clumps = sized(d)
    young = 1e6 * d / REF_SIZE
    rb = lib.bounding_radii()
    floor = float(np.min(lib.positions[:, 2] - rb))
    if code == "yade":
        if shutil.which("yade") is None:
            pytest.skip("yade is not installed (Debian package 'yade')")
        info = export_library(lib, "yade", tmp_path / "y", clumps=clumps, steps=1500, young=young)
        _run(["yade", "-n", "-x", "yade_script.py"], cwd=tmp_path / "y")
        res = json.load(open(info["result"]))
        assert res["n_clumps"] == len(lib) and res["iterations"] == 1500
        np.testing.assert_allclose(res["masses"], lib.mass_properties()["mass"], rtol=1e-12)
        z0 = np.array(res["initial_positions"])[:, 2]
        z1 = np.array(res["positions"])[:, 2]
        assert np.all(np.isfinite(res["positions"])) and np.all(z1 <= z0 + 1e-9 * d)
        assert res["members_min_z"] > res["floor_z"] - 0.2 * rb.min()
    elif code == "liggghts":
        if shutil.which("liggghts") is None:
            pytest.skip("liggghts is not installed (Debian package 'liggghts')")
        steps = 400
        info = export_library(lib, "liggghts-multisphere", tmp_path / "l", clumps=clumps, steps=steps, young=young)
        res = _run(["liggghts", "-in", "in.liggghts"], cwd=tmp_path / "l")
        log = (tmp_path / "l" / "log.liggghts").read_text()
        inserted = re.findall(r"inserted 1 particle templates \(mass ([0-9.eE+-]+)\)", log)
        assert len(inserted) == len(lib)  # no "Unable to calculate region volume" at any size
        np.testing.assert_allclose(sorted(map(float, inserted)), sorted(lib.mass_properties()["mass"]), rtol=1e-5)
        dump = (tmp_path / "l" / "post" / f"dump_{steps}.liggghts").read_text().splitlines()
        natoms = int(dump[dump.index("ITEM: NUMBER OF ATOMS") + 1])
        assert natoms == info["n_spheres_total"]
        start = next(i for i, ln in enumerate(dump) if ln.startswith("ITEM: ATOMS")) + 1
        atoms = np.array([ln.split() for ln in dump[start:]], dtype=float)
        assert np.all(np.isfinite(atoms)) and np.all(atoms[:, 4] - atoms[:, 8] > floor - 0.2 * rb.min())
        assert "ERROR" not in res.stdout
    else:
        # one rank here (the MPI run is test_lammps_export_runs_on_two_mpi_ranks): on a loaded 2-core machine
        # busy-polling MPI ranks can slow a short run down 50x
        folder = tmp_path / "m"
        info = export_library(lib, "lammps", folder, clumps=clumps, steps=4000, young=young, restitution=0.3,
                              damping_time=0.05 * np.sqrt(d / REF_SIZE))
        _run_lammps(folder, 1)
        _check_lammps_bed(folder, info, lib, d)
