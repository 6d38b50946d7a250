"""The SudoDEM peer scripts (scripts/peers): the build script's step reporting and the side-by-side plumbing.

SudoDEM itself is not built here (that takes an hour and is not part of CI); these tests check what runs without it.
"""
import importlib.util
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from dem.demo import paper_shapes

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "scripts" / "peers" / "build_sudodem.sh"
SBS = ROOT / "scripts" / "peers" / "sudodem_side_by_side.py"


def _sbs():
    spec = importlib.util.spec_from_file_location("sudodem_side_by_side", SBS)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_build_script_parses():
    subprocess.run(["bash", "-n", str(BUILD)], check=True)


def test_build_script_names_the_failing_step(tmp_path):
    src = tmp_path / "not_sudodem"
    src.mkdir()
    p = subprocess.run(["bash", str(BUILD), str(src)], capture_output=True, text=True, timeout=60,
                       env={"PATH": "/usr/bin:/bin", "SKIP_APT": "1"})
    assert p.returncode != 0
    assert "FAILED at step 'check-source'" in p.stdout
    log = (src / "build-headless" / "build.log").read_text()
    assert "no SudoDEM3D/CMakeLists.txt" in log


def test_build_script_refuses_a_missing_source(tmp_path):
    p = subprocess.run(["bash", str(BUILD), str(tmp_path / "absent")], capture_output=True, text=True, timeout=60)
    assert p.returncode != 0
    assert "is not a directory" in p.stderr


def test_export_round_trip_feeds_both_codes(tmp_path):
    """The grains both codes build are the posed library's: the export's GRAINS parsed back match it, and the
    SudoDEM driver's own pattern finds the same block in the exported text."""
    sbs = _sbs()
    shapes = paper_shapes(3, seed=4)
    rng = np.random.default_rng(1)
    q = rng.normal(size=(3, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    x = np.array([[0.0, 0.0, 0.1], [0.3, 0.0, 0.1], [0.0, 0.3, 0.1]])
    spec = {"shapes": shapes, "positions": x, "quaternions": q}
    path, grains, settings, cmd = sbs.export(spec, tmp_path, check_steps=7)
    assert "--format sudodem" in cmd
    assert settings["steps"] == 7
    assert settings["kn"] == sbs.KN and settings["ks"] == sbs.KS and settings["friction"] == sbs.FRICTION
    np.testing.assert_allclose([g["mass_centre"] for g in grains], x, rtol=0, atol=1e-15)
    np.testing.assert_allclose([g["radii"] + [g["eps1"], g["eps2"]] for g in grains], shapes, rtol=0, atol=1e-15)
    got_q = np.array([g["quaternion"] for g in grains])
    np.testing.assert_allclose(np.abs(np.sum(got_q * q, axis=1)), 1.0, atol=1e-12)   # same rotation (q ~ -q)
    pattern = re.search(r"re\.search\(r'(GRAINS.*?)', text", sbs.SUDODEM_DRIVER).group(1)
    assert re.search(pattern, path.read_text(), re.S) is not None


def test_markdown_reports_ratio_and_failures():
    sbs = _sbs()
    phase = {"particle_steps_per_s": 4.0e5, "particle_steps_per_cpu_s": 5.0e5, "seconds": 3.0, "contacts_per_grain": 5.0,
             "wall_contacts_per_grain": 0.5, "mean_height": 0.1, "x_wall_force": [-1.0, 2.0]}
    slow = dict(phase, particle_steps_per_s=1.6e5, particle_steps_per_cpu_s=2.0e5)
    r = {"date": "d", "machine": {"cpu": "c", "cores": 2, "python": "3", "load_average_at_start": [0.5, 0, 0]},
         "n_grains": 10, "seed": 0, "pack": {"pack_steps": 10, "skin": 0.01, "max_speed_end": 0.1},
         "export_command": "x",
         "settings": {"kn": 1e5, "ks": 7e4, "friction": 0.3, "damping": 0.3, "density": 2650, "dt": 1e-5},
         "warmup": 1, "steps": 2, "wall_speed": 0.1, "shear_strain": 0.05,
         "phases": {"rest": {"dem": phase, "sudodem": slow}, "shear": {"dem": phase}},
         "errors": ["shear in SudoDEM: boom"]}
    md = sbs.markdown(r)
    assert f"**{4.0e5 / 1.6e5:.2f}x**" in md
    assert f"per CPU second **{5.0e5 / 2.0e5:.2f}x**" in md
    assert "shear in SudoDEM: boom" in md
    assert "Not run (no SudoDEM binary)" in md
    with pytest.raises(KeyError):
        sbs.markdown({k: v for k, v in r.items() if k != "settings"})


def test_build_state_reads_the_failing_step_and_errors(tmp_path):
    sbs = _sbs()
    log = tmp_path / "build.log"
    log.write_text("[10:00:00] == step: configure\n[10:00:01] == step: build\n[ 12%] Building CXX object a.o\n"
                   "/x/y.cpp:3:1: error: 'foo' was not declared in this scope\n[10:09:00] FAILED at step 'build'\n")
    st = sbs.build_state(log)
    assert st["last_step"].endswith("== step: build")
    assert st["last_progress"].startswith("[ 12%]")
    assert st["failed"].endswith("FAILED at step 'build'")
    assert st["n_errors"] == 1 and "'foo' was not declared" in st["errors"][0]
    assert sbs.build_state(tmp_path / "absent.log")["readable"] is False
