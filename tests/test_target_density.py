"""Target density (dem.geomech.density): specimen limits, preparation to a void ratio / relative density, the
range check, the CLI, the record and the resume of a killed run."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dem import cli
from dem.geomech import density
from dem.geomech.config import TriaxialConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# small and fast: short expansion, servo consolidation to 100 kPa with the plateau rule as a backstop
FAST = dict(dt=5e-4, strain=0.01, strain_rate=0.02, log_every=100, checkpoint_every=700,
            expansion_growth_steps=300, expansion_relax_steps=200, consolidation_max_steps=30000,
            plateau_window=2000)
N = 150


def _spheres(n=N, seed=1):
    from morpho.library import OTTAWA_20_30, GrainLibrary
    return GrainLibrary.from_distribution(n, seed=seed, eps1=1.0, eps2=1.0, aspect_y=1.0, aspect_z=1.0,
                                          eccentricity=0.5, length_x=1.0, size=OTTAWA_20_30)


@pytest.fixture(scope="module")
def sphere_lib(tmp_path_factory):
    p = tmp_path_factory.mktemp("lib") / "spheres.json"
    _spheres().save(p)
    return str(p)


@pytest.fixture(scope="module")
def limits(sphere_lib, tmp_path_factory):
    """``dem specimen-limits`` on the sphere library (its JSON, and the -o file)."""
    out = tmp_path_factory.mktemp("lim") / "limits.json"
    args = ["specimen-limits", "--library", sphere_lib, "--n", str(N), "--confining", "1e5", "-q", "-o", str(out)]
    for k, v in FAST.items():
        if k not in ("strain", "strain_rate", "checkpoint_every"):
            args += ["--set", f"{k}={v}"]
    return args, str(out)


@pytest.fixture(scope="module")
def api_limits(sphere_lib, tmp_path_factory):
    """specimen_limits of the sphere library (FAST config) and its trial record (copied into run folders, where
    the calibration reads the two limit trials back instead of running them again)."""
    rec = tmp_path_factory.mktemp("rec") / "density.json"
    lim = density.specimen_limits(sphere_lib, N, TriaxialConfig(n=N, **FAST), record_path=rec)
    return lim, rec.read_text()


def _cli_args(lib, out, extra=()):
    args = ["triaxial", "--library", lib, "--n", str(N), "--confining", "1e5", "--strain", str(FAST["strain"]),
            "--strain-rate", str(FAST["strain_rate"]), "--dt", str(FAST["dt"]), "--log-every", "100",
            "--checkpoint-every", "700", "-q", "--out", out]
    for k in ("expansion_growth_steps", "expansion_relax_steps", "consolidation_max_steps", "plateau_window"):
        args += ["--set", f"{k}={FAST[k]}"]
    return args + list(extra)


def test_specimen_limits_cli(limits, capsys):
    args, path = limits
    assert cli.main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    with open(path) as fh:
        written = json.load(fh)
    assert printed == written
    assert 0.0 < written["e_min"] < written["e_max"]
    assert written["friction_dense"] == 0.0 and written["friction_loose"] == 1.0
    assert [t["friction"] for t in written["trials"]] == [0.0, 1.0]
    # an existing -o file is not replaced without --force
    assert cli.main(args) == 2
    assert "exists" in capsys.readouterr().err


def test_target_void_ratio_reached_and_recorded(sphere_lib, api_limits, tmp_path):
    """A target inside the range: after consolidation e is within 0.005 of it; summary.json and density.json
    record the achieved e, the friction and the trials; the run's specimen is its calibration trial's."""
    cfg = TriaxialConfig(n=N, **FAST)
    lim, rec_text = api_limits
    target = 0.5 * (lim["e_min"] + lim["e_max"])
    out = tmp_path / "run"
    out.mkdir()
    (out / "density.json").write_text(rec_text)
    s = density.run_triaxial_at_density(sphere_lib, out, cfg, void_ratio=target)
    c = s["stages"]["consolidation"]
    assert abs(c["void_ratio"] - target) <= 0.005
    assert c["target_void_ratio"] == target and c["density_iterations"] >= 3
    with open(out / "summary.json") as fh:
        disk = json.load(fh)
    assert disk["stages"]["consolidation"]["void_ratio"] == c["void_ratio"]
    assert disk["stages"]["consolidation"]["preparation_friction"] == c["preparation_friction"]
    assert 0.0 < c["preparation_friction"] < 1.0
    with open(out / "density.json") as fh:
        rec = json.load(fh)
    by_mu = {t["friction"]: t["void_ratio"] for t in rec["trials"]}
    # the sheared specimen is the chosen trial's (deterministic preparation), and the limits are the measured ones
    assert by_mu[c["preparation_friction"]] == c["void_ratio"]
    assert by_mu[0.0] == lim["e_min"] and by_mu[1.0] == lim["e_max"]
    with open(out / "config.json") as fh:
        assert json.load(fh)["config"]["friction_consolidation"] == c["preparation_friction"]
    # a rerun reads the trials back (no new trial) and finds the finished run
    calls = []
    s2 = density.run_triaxial_at_density(sphere_lib, out, cfg, void_ratio=target, trial_progress=calls.append)
    assert s2["stages"]["consolidation"]["void_ratio"] == c["void_ratio"]
    assert len(calls) == c["density_iterations"]
    # another specimen in the same folder is refused, naming the difference
    with pytest.raises(ValueError, match="another specimen.*seed"):
        density.run_triaxial_at_density(sphere_lib, out, TriaxialConfig(n=N, seed=5, **FAST), void_ratio=target)


def test_target_outside_range_names_it(sphere_lib, api_limits, tmp_path):
    cfg = TriaxialConfig(n=N, **FAST)
    lim, rec_text = api_limits
    (tmp_path / "density.json").write_text(rec_text)
    for target in (lim["e_min"] - 0.05, lim["e_max"] + 0.05):
        with pytest.raises(ValueError, match="outside the range") as err:
            density.calibrate_friction(sphere_lib, cfg, target, record_path=tmp_path / "density.json")
        assert f"{lim['e_min']:.4f}" in str(err.value) and f"{lim['e_max']:.4f}" in str(err.value)
    with pytest.raises(ValueError, match="relative_density"):
        density.void_ratio_from_relative_density(1.5, 0.5, 0.7)
    with pytest.raises(ValueError, match="e_min must be below e_max"):
        density.void_ratio_from_relative_density(0.5, 0.7, 0.5)
    with pytest.raises(ValueError, match="exactly one"):
        density.run_triaxial_at_density(sphere_lib, tmp_path / "x", cfg)
    assert density.void_ratio_from_relative_density(0.25, 0.5, 0.9) == pytest.approx(0.8)


def test_pse_target_void_ratio():
    """PSE grains (the section 6.1 shape ranges): a target between the limits is met within 0.005."""
    from morpho.library import GrainLibrary
    lib = GrainLibrary.from_distribution(60, seed=3, preset="triaxial")
    cfg = TriaxialConfig(n=60, **dict(FAST, dt="auto", log_every=200))
    lim = density.specimen_limits(lib, 60, cfg)
    assert lim["e_min"] < lim["e_max"]
    target = lim["e_min"] + 0.4 * (lim["e_max"] - lim["e_min"])
    cal = density.calibrate_friction(lib, cfg, target)
    assert abs(cal["void_ratio"] - target) <= 0.005
    assert cal["e_min"] == lim["e_min"] and cal["iterations"] == len(cal["trials"])


def _run_killed(cmd, out, conditions, env):
    """Start ``cmd`` once per condition and SIGKILL it when the condition holds (or let it end)."""
    killed = 0
    for cond in conditions:
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.time()
        while p.poll() is None and time.time() - t0 < 120:
            if cond():
                break
            time.sleep(0.002)
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
            killed += 1
        p.wait()
    return killed


def test_cli_relative_density_and_resume_after_kill(sphere_lib, limits, api_limits, tmp_path, capsys):
    """``dem triaxial --relative-density`` with given limits; killed during the calibration and during the shear,
    rerun: log.csv, final.npz and the trials equal the uninterrupted run's bit for bit."""
    args, lim_path = limits
    if not os.path.exists(lim_path):
        assert cli.main(args) == 0
    with open(lim_path) as fh:
        lim = json.load(fh)
    extra = ["--relative-density", "0.6", "--e-min", repr(lim["e_min"]), "--e-max", repr(lim["e_max"])]
    ref = str(tmp_path / "ref")
    out = str(tmp_path / "killed")
    for d in (ref, out):        # (the limit trials read back from the record)
        os.makedirs(d)
        with open(os.path.join(d, "density.json"), "w") as fh:
            fh.write(api_limits[1])
    capsys.readouterr()
    assert cli.main(_cli_args(sphere_lib, ref, extra)) == 0
    s = json.loads(capsys.readouterr().out)
    target = lim["e_max"] - 0.6 * (lim["e_max"] - lim["e_min"])
    assert s["density"]["relative_density"] == 0.6
    assert s["stages"]["consolidation"]["target_void_ratio"] == pytest.approx(target, abs=1e-12)
    assert abs(s["stages"]["consolidation"]["void_ratio"] - target) <= 0.005

    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "dem.cli"] + _cli_args(sphere_lib, out, extra)

    def calibrating():
        try:
            with open(os.path.join(out, "density.json")) as fh:
                return len(json.load(fh)["trials"]) >= 3
        except (OSError, ValueError, KeyError):
            return False

    def shearing():
        try:
            with open(os.path.join(out, "log.csv")) as fh:
                return "\nshear," in fh.read()
        except OSError:
            return False
    killed = _run_killed(cmd, out, (calibrating, shearing), env)
    assert killed >= 1
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    with open(os.path.join(ref, "log.csv")) as fa, open(os.path.join(out, "log.csv")) as fb:
        assert fa.read() == fb.read()
    with np.load(os.path.join(ref, "final.npz")) as za, np.load(os.path.join(out, "final.npz")) as zb:
        assert set(za.files) == set(zb.files)
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k], err_msg=k)
    for name in ("density.json",):
        with open(os.path.join(ref, name)) as fa, open(os.path.join(out, name)) as fb:
            assert json.load(fa)["trials"] == json.load(fb)["trials"]
    # --void-ratio with a series, or both targets, is refused
    assert cli.main(_cli_args(sphere_lib, str(tmp_path / "bad"), ["--void-ratio", "0.8", "--relative-density",
                                                                  "0.5"])) == 2
    assert "not both" in capsys.readouterr().err


def test_library_matched_to_sand_atlas(shared_data, tmp_path, capsys):
    """specimen-limits and --void-ratio on a library matched to a Sand Atlas table (morpho library --match)."""
    from morpho.cli import main as morpho_main
    lib = str(tmp_path / "ottawa.json")
    assert morpho_main(["library", "--match", str(shared_data / "sand_atlas" / "ottawa-0000009.csv"), "--n", "40",
                        "--seed", "0", "-o", lib]) == 0
    capsys.readouterr()
    sets = ["--set", "expansion_growth_steps=300", "--set", "expansion_relax_steps=200", "--set",
            "consolidation_max_steps=20000", "--set", "plateau_window=2000", "--set", "log_every=200"]
    assert cli.main(["specimen-limits", "--library", lib, "--n", "40", "--dt", "auto", "-q"] + sets) == 0
    lim = json.loads(capsys.readouterr().out)
    assert lim["e_min"] < lim["e_max"]
    target = 0.5 * (lim["e_min"] + lim["e_max"])
    out = str(tmp_path / "tri")
    assert cli.main(["triaxial", "--library", lib, "--n", "40", "--confining", "1e5", "--strain", "0.002",
                     "--strain-rate", "0.05", "--dt", "auto", "--out", out, "-q", "--void-ratio", repr(target)]
                    + sets) == 0
    s = json.loads(capsys.readouterr().out)
    assert abs(s["stages"]["consolidation"]["void_ratio"] - target) <= 0.005
    assert s["density"]["e_min"] == lim["e_min"] and s["density"]["e_max"] == lim["e_max"]
