"""scripts/peers_spheres.py: the scene every code gets, the dem run, and (where installed) the LAMMPS deck."""
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import peers_spheres as ps  # noqa: E402


def test_scene_is_deterministic_inside_the_box_and_without_overlaps():
    a = ps.make_scene(500, 2000)
    b = ps.make_scene(500, 2000)
    for k in ("x", "r", "v"):
        np.testing.assert_array_equal(a[k], b[k])
    lo, hi = a["box"]
    assert np.all(a["x"] - a["r"][:, None] > lo) and np.all(a["x"] + a["r"][:, None] < hi)
    from scipy.spatial import cKDTree
    pairs = cKDTree(a["x"]).query_pairs(2 * a["r"].max(), output_type="ndarray")
    d = np.linalg.norm(a["x"][pairs[:, 0]] - a["x"][pairs[:, 1]], axis=1)
    assert np.all(d > a["r"][pairs[:, 0]] + a["r"][pairs[:, 1]])
    # in the full scene the lowest layer reaches the floor at mid-run
    f = ps.make_scene(4000, 20000)
    t_fall = math.sqrt(2 * (f["x"][:, 2].min() - f["r"].max()) / ps.G)
    assert abs(t_fall - 0.5 * 20000 * ps.DT) < 0.05 * 20000 * ps.DT


def test_damping_mapping_is_the_restitution_of_the_mean_pair():
    sc = ps.make_scene(500, 2000)
    dc = ps.damping_constants(sc)
    xi = dc["xi"]
    assert math.exp(-math.pi * xi / math.sqrt(1 - xi * xi)) == pytest.approx(ps.RESTITUTION, rel=1e-12)
    m = dc["m_mean"]
    # LAMMPS: c = m_eff gamma_n; YADE series value: the pair and wall c of the mean sphere
    assert dc["gamma_n_pair"] * m / 2 == pytest.approx(dc["c_pair"], rel=1e-12)
    assert dc["gamma_n_wall"] * m == pytest.approx(dc["c_wall"], rel=1e-12)


def test_dem_quick_run_reports_both_phases():
    res = ps.run_sphere_peers(n=300, steps=400, codes=("dem",))
    assert not res["errors"]
    r = res["results"]["dem"]
    for ph in ("dilute", "dense"):
        assert r[ph]["particle_steps_per_s"] > 0 and r[ph]["particle_steps_per_cpu_s"] > 0
    assert res["scene"]["n"] == 300 and res["calibration"]["calibration_s"] > 0
    md = ps.markdown(res)
    assert "dem (this repository)" in md and "Machine calibration" in md


def test_unknown_code_is_rejected():
    with pytest.raises(ValueError, match="unknown codes"):
        ps.run_sphere_peers(n=10, steps=10, codes=("dem", "liggghts"))


def test_lammps_log_parsing():
    log = """LAMMPS (22 Jul 2025 - Update 4)
Loop time of 1.5 on 1 procs for 100 steps with 4000 atoms
98.5% CPU use with 1 MPI tasks x 1 OpenMP threads
Section |  min time  |  avg time  |  max time  |%varavg| %total
---------------------------------------------------------------
Pair    | 0.5        | 0.6        | 0.7        |   0.0 | 40.00
Neigh   | 0.1        | 0.1        | 0.1        |   0.0 |  6.67
Modify  | 0.7        | 0.7        | 0.7        |   0.0 | 46.67
Neighbor list builds = 3
"""
    loops, bds, rows, cpu = ps._parse_lammps(log)
    assert loops == [1.5] and cpu == [98.5]
    assert bds[0]["Pair"] == 0.6 and bds[0]["Modify"] == 0.7 and bds[0]["list_builds"] == 3


@pytest.mark.peers
def test_lammps_runs_the_same_scene():
    if ps.lammps_exe() is None:
        pytest.skip("lmp is not installed (pip install lammps mpich)")
    res = ps.run_sphere_peers(n=300, steps=400, codes=("lammps",))
    if "lammps" in res["errors"]:
        pytest.fail(res["errors"]["lammps"])
    r = res["results"]["lammps"]
    assert r["dilute"]["particle_steps_per_s"] > 0 and r["dense"]["seconds"] > 0
    assert r["code"].startswith("LAMMPS")
