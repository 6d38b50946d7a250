"""Triaxial pipeline (dem/geomech, ``dem triaxial``, TOML ``[triaxial]``): expansion packing, consolidation,
shear, log, checkpoints and exact resume after SIGKILL, specimen file, bad input."""
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import dem
from dem import cli
from dem.geomech.config import TriaxialConfig
from dem.geomech.logs import LOG_COLUMNS, read_log
from dem.geomech.specimen import load_specimen, save_specimen
from dem.geomech.stages import consolidate, expansion_packing, shear
from dem.geomech.triaxial import run_triaxial

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# small and fast: dt well below the critical step of the mass-scaled grains (~1.5e-3 s here), short stages
FAST = dict(dt=5e-4, strain=0.02, strain_rate=0.02, log_every=100, checkpoint_every=700,
            expansion_growth_steps=300, expansion_relax_steps=200, consolidation_max_steps=30000)


def _spheres(n=150, seed=1):
    from morpho.library import OTTAWA_20_30, GrainLibrary
    return GrainLibrary.from_distribution(n, seed=seed, eps1=1.0, eps2=1.0, aspect_y=1.0, aspect_z=1.0,
                                          eccentricity=0.5, length_x=1.0, size=OTTAWA_20_30)


@pytest.fixture(scope="module")
def sphere_lib(tmp_path_factory):
    p = tmp_path_factory.mktemp("lib") / "spheres.json"
    _spheres().save(p)
    return str(p)


@pytest.fixture(scope="module")
def sphere_run(sphere_lib, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "tri"
    cfg = TriaxialConfig(n=150, **FAST)
    s = run_triaxial(sphere_lib, out, cfg)
    return s, str(out), cfg


def test_config_json_round_trip_and_validation():
    cfg = TriaxialConfig(n=10, confining=50e3, strain=0.1, friction_consolidation=0.2)
    back = TriaxialConfig.from_json(cfg.to_json())
    assert back == cfg
    assert TriaxialConfig.from_dict(cfg.to_dict()) == cfg
    for bad, msg in (({"n": 0}, "n must be >= 1"), ({"strain": 0.0}, "strain must be > 0"),
                     ({"strain": -0.1}, "strain must be > 0"), ({"confining": 0.0}, "confining must be > 0"),
                     ({"confining": -1e3}, "confining must be > 0"), ({"strain_rate": 0.0}, "strain_rate"),
                     ({"boundary": "box"}, "boundary must be"), ({"damping": 1.0}, "damping"),
                     ({"dt": float("nan")}, "dt must be finite"), ({"accuracy": "best"}, "accuracy must be one of")):
        with pytest.raises(ValueError, match=msg):
            TriaxialConfig(**bad)
    with pytest.raises(TypeError, match="n must be an integer"):
        TriaxialConfig(n=2.5)
    with pytest.raises(ValueError, match="unknown triaxial config keys"):
        TriaxialConfig.from_dict({"n": 3, "frobnicate": 1})
    # steps of the shear: strain / (rate dt)
    assert TriaxialConfig(strain=0.02, strain_rate=0.02, dt=5e-4).shear_steps == 2000


def test_bad_input_library_and_cli(tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="grain library not found"):
        run_triaxial(tmp_path / "missing.json", tmp_path / "out", TriaxialConfig(n=5))
    assert not (tmp_path / "out").exists()
    with pytest.raises(TypeError, match="TriaxialConfig"):
        run_triaxial(np.ones((3, 8)), tmp_path / "out", {"n": 5})
    base = ["triaxial", "--library", str(tmp_path / "missing.json"), "--n", "10", "--confining", "1e5",
            "--strain", "0.1", "--out", str(tmp_path / "o")]
    assert cli.main(base) == 2
    assert "grain library not found" in capsys.readouterr().err
    lib = tmp_path / "lib.npy"
    np.save(lib, np.tile([3e-4] * 6 + [1.0, 1.0], (4, 1)))
    for flag, value, msg in (("--n", "0", "--n must be a positive"), ("--strain", "0", "strain must be > 0"),
                             ("--strain", "-0.1", "strain must be > 0"), ("--confining", "0", "confining must be > 0"),
                             ("--confining", "-5", "confining must be > 0")):
        args = list(base)
        args[2] = str(lib)
        args[args.index(flag) + 1] = value
        assert cli.main(args) == 2, flag
        assert msg in capsys.readouterr().err
    # the output folder may not be the library
    assert cli.main(["triaxial", "--library", str(lib), "--n", "4", "--confining", "1e5", "--strain", "0.1",
                     "--out", str(lib)]) == 2
    assert "input" in capsys.readouterr().err


def test_pipeline_log_and_products(sphere_run):
    s, out, cfg = sphere_run
    log = read_log(os.path.join(out, "log.csv"))
    with open(os.path.join(out, "log.csv")) as fh:
        assert fh.readline().strip().split(",") == list(LOG_COLUMNS)
    stages = list(dict.fromkeys(log["stage"].tolist()))
    assert stages == ["expansion", "consolidation", "shear"]
    assert np.all(np.diff(log["step"]) >= 0)
    # consolidation met the criterion: every axis within 1 % of the confining stress, unbalanced force < 1e-3
    cons = s["stages"]["consolidation"]
    assert cons["converged"]
    last = {k: v[log["stage"] == "consolidation"][-1] for k, v in log.items()}
    for k in ("sigma_xx", "sigma_yy", "sigma_zz"):
        assert abs(last[k] / cfg.confining - 1) <= cfg.stress_tolerance
    assert last["unbalanced_force"] < cfg.unbalanced_tolerance
    assert 0.3 < last["void_ratio"] < 1.2 and last["coordination"] > 3.0
    # shear: eps_z follows the prescribed true strain exactly (StrainRate), lateral walls hold the confining stress
    sh = log["stage"] == "shear"
    t = log["time"][sh] - log["time"][sh][0]
    np.testing.assert_allclose(log["eps_z"][sh], cfg.strain_rate * t, rtol=1e-9, atol=1e-12)
    assert log["eps_z"][sh][-1] == pytest.approx(cfg.strain, rel=1e-9)
    lateral = np.concatenate([log["sigma_xx"][sh][1:], log["sigma_yy"][sh][1:]])
    assert np.all(np.abs(lateral / cfg.confining - 1) < 0.05)
    # the deviator builds up: sigma_zz > lateral, q/p peak reported
    assert log["sigma_zz"][sh][-1] > 1.3 * cfg.confining
    assert 0.2 < s["peak_q_over_p"] < 2.0
    for f in ("stress_strain.png", "fabric.png", "summary.json", "specimen.npz", "final.npz", "config.json"):
        assert os.path.getsize(os.path.join(out, f)) > 0, f
    with open(os.path.join(out, "summary.json")) as fh:
        assert json.load(fh)["peak_q_over_p"] == s["peak_q_over_p"]


def test_specimen_file(sphere_run, tmp_path):
    _, out, cfg = sphere_run
    with np.load(os.path.join(out, "specimen.npz")) as z:
        d = {k: z[k] for k in z.files}
    for k, shape in (("positions", (150, 3)), ("quaternions", (150, 4)), ("shapes", (150, 8)), ("radii", (150,)),
                     ("box_lo", (3,)), ("box_hi", (3,)), ("gravity", (3,))):
        assert d[k].shape == shape, k
    for k in ("density", "kn", "kt", "kn_wall", "kt_wall", "friction", "friction_wall", "damping", "restitution",
              "dt", "confining", "strain_rate", "max_strain"):
        assert d[k].shape == (), k
    assert d["friction"] == cfg.friction_shear and d["confining"] == cfg.confining
    assert d["max_strain"] == cfg.strain and d["strain_rate"] == cfg.strain_rate
    # spheres: radius = every half-axis, eps = 1 (the shapes columns are eps1, eps2, rx+, ..., rz-)
    np.testing.assert_array_equal(d["radii"], d["shapes"][:, 2])
    assert np.all(d["shapes"][:, :2] == 1.0)
    assert np.all(d["positions"] > d["box_lo"]) and np.all(d["positions"] < d["box_hi"])
    # kn = kn_over_r * mean radius; walls have the grains' stiffness
    assert d["kn"] == pytest.approx(cfg.kn_over_r * np.mean(d["radii"]), rel=1e-12)
    assert d["kn_wall"] == pytest.approx(d["kn"], rel=1e-12)
    sim = load_specimen(os.path.join(out, "specimen.npz"))
    np.testing.assert_array_equal(sim.positions, d["positions"])
    p2 = tmp_path / "again.npz"
    save_specimen(sim, p2, float(d["confining"]), float(d["strain_rate"]), float(d["max_strain"]))
    with np.load(p2) as z:
        for k in d:
            if k == "quaternions":  # shape frame = principal frame x its inverse offset: rounding only
                np.testing.assert_allclose(z[k], d[k], rtol=0, atol=1e-15)
            else:
                np.testing.assert_array_equal(z[k], d[k], err_msg=k)


def _cli_args(lib, out, extra=()):
    args = ["triaxial", "--library", lib, "--n", "150", "--confining", "1e5", "--strain", "0.02", "--dt", "5e-4",
            "--strain-rate", "0.02", "--log-every", "100", "--checkpoint-every", "700", "-q", "--out", out,
            "--set", "expansion_growth_steps=300", "--set", "expansion_relax_steps=200",
            "--set", "consolidation_max_steps=30000"]
    return args + list(extra)


def test_resume_after_sigkill_is_exact(sphere_lib, sphere_run, tmp_path):
    """Kill the command (SIGKILL) after its first checkpoint and again during the shear, rerun it: log.csv and the
    final state equal the uninterrupted run (sphere_run, same config) bit for bit."""
    _, ref, _ = sphere_run
    out = str(tmp_path / "killed")
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "dem.cli"] + _cli_args(sphere_lib, out)
    killed = 0
    for cond in ("checkpoint", "shear"):
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.time()
        while p.poll() is None and time.time() - t0 < 60:
            log = os.path.join(out, "log.csv")
            if cond == "checkpoint" and os.path.exists(os.path.join(out, "checkpoint.npz")):
                break
            if cond == "shear" and os.path.exists(log):
                with open(log) as fh:
                    if "\nshear," in fh.read():
                        break
            time.sleep(0.002)
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
            killed += 1
        p.wait()
    assert killed >= 1
    assert not os.path.exists(os.path.join(out, "final.npz"))
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    same_run(ref, out)


def same_run(a, b):
    """The runs in folders ``a`` and ``b`` have the same log.csv and final state, bit for bit."""
    with open(os.path.join(a, "log.csv")) as fa, open(os.path.join(b, "log.csv")) as fb:
        assert fa.read() == fb.read()
    with np.load(os.path.join(a, "final.npz")) as za, np.load(os.path.join(b, "final.npz")) as zb:
        assert set(za.files) == set(zb.files)
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k], err_msg=k)


def test_rerun_finished_and_config_mismatch(sphere_lib, sphere_run, tmp_path, capsys):
    import shutil
    _, ref, _ = sphere_run
    out = str(tmp_path / "copy")
    shutil.copytree(ref, out)
    with open(os.path.join(out, "log.csv")) as fh:
        before = fh.read()
    # the same command on a finished folder: nothing recomputed, the log unchanged
    assert cli.main(_cli_args(sphere_lib, out)) == 0
    with open(os.path.join(out, "log.csv")) as fh:
        assert fh.read() == before
    capsys.readouterr()
    # another config on it: a clear error naming the difference, unless --force
    args = _cli_args(sphere_lib, out)
    args[args.index("--strain") + 1] = "0.01"
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert "different configuration" in err and "strain" in err and "--force" in err
    # threads and checkpoint_every do not change results: accepted on resume
    assert cli.main(_cli_args(sphere_lib, out, ["--threads", "2"])) == 0


def test_force_restarts(sphere_lib, tmp_path):
    out = tmp_path / "f"
    cfg = TriaxialConfig(n=20, **dict(FAST, strain=0.002))
    run_triaxial(sphere_lib, out, cfg)
    cfg2 = TriaxialConfig(n=20, **dict(FAST, strain=0.004))
    with pytest.raises(ValueError, match="different configuration"):
        run_triaxial(sphere_lib, out, cfg2)
    events = []
    s = run_triaxial(sphere_lib, out, cfg2, force=True, progress=events.append)
    assert s["final_eps_z"] == pytest.approx(0.004, rel=1e-9)
    # progress events: every stage in order, steps increasing, the shear ending at its last step
    assert list(dict.fromkeys(e["stage"] for e in events)) == ["expansion", "consolidation", "shear"]
    assert all(b["step"] > a["step"] for a, b in zip(events, events[1:]))
    assert events[-1]["step"] == events[-1]["end"] and events[-1]["row"]["eps_z"] == s["final_eps_z"]
    assert s["timing_this_call"]["shear"]["steps"] == cfg2.shear_steps


def test_stage_functions_pse(tmp_path):
    """The stage functions on their own, on poly-superellipsoids (friction 0.2 in the preparation, paper)."""
    from morpho.library import GrainLibrary
    lib = GrainLibrary.from_distribution(60, seed=3, preset="triaxial")
    cfg = TriaxialConfig(n=60, **dict(FAST, friction_consolidation=0.2, strain=0.005,
                                      consolidation_max_steps=6000))
    sim = expansion_packing(lib, 60, cfg)
    assert sim.step == cfg.expansion_steps
    assert not np.any(sim.is_sphere)
    # the grains are back to full size: bounding radii of the library rows
    rad0 = sim.bounding_radii.copy()
    sim2, res = consolidate(sim, cfg)
    assert sim.step == cfg.expansion_steps       # the input simulation is left as it was
    np.testing.assert_array_equal(sim2.bounding_radii, rad0)
    assert sim2.materials[0].friction == 0.2
    assert res["steps"] > 0 and res["row"]["p"] > 0.5 * cfg.confining
    sim3, res3 = shear(sim2, cfg)
    assert sim3.materials[0].friction == cfg.friction_shear
    assert res3["steps"] == cfg.shear_steps
    assert res3["row"]["eps_z"] == pytest.approx(cfg.strain, rel=1e-9)
    assert sim3.accuracy == sim2.accuracy == "precise"
    # accuracy_shear: the shear stage on another narrow-phase preset (the consolidation keeps ``accuracy``),
    # kept across a checkpoint
    sim4, res4 = shear(sim2, dataclasses.replace(cfg, accuracy_shear="balanced"))
    assert sim2.accuracy == "precise" and sim4.accuracy == "balanced" and sim4.tolerances["e_l"] == 1e-4
    assert res4["steps"] == cfg.shear_steps
    assert res4["row"]["q"] != res3["row"]["q"]
    assert res4["row"]["q"] == pytest.approx(res3["row"]["q"], rel=0.2)
    sim4.save_checkpoint(tmp_path / "c.npz")
    assert dem.Simulation.load_checkpoint(tmp_path / "c.npz").accuracy == "balanced"
    with pytest.raises(ValueError, match="accuracy_shear"):
        TriaxialConfig(accuracy_shear="exact")


def test_toml_scene_same_as_command(sphere_lib, tmp_path, capsys):
    """``dem run scene.toml`` with a ``[triaxial]`` table does what ``dem triaxial`` does (same log)."""
    scene = tmp_path / "tri.toml"
    fast = dict(FAST, strain=0.004)
    lines = ["[triaxial]", f'library = "{sphere_lib}"', "n = 20", "confining = 1e5"]
    lines += [f"{k} = {v!r}" for k, v in fast.items()]
    lines += ["", "[output]", 'dir = "scene_out"']
    scene.write_text("\n".join(lines) + "\n")
    assert cli.main(["run", str(scene), "-q"]) == 0
    args = ["triaxial", "--library", sphere_lib, "--n", "20", "--confining", "1e5", "--strain", "0.004",
            "--out", str(tmp_path / "cmd_out"), "-q"]
    for k, v in fast.items():
        if k != "strain":
            args += ["--set", f"{k}={v!r}"]
    assert cli.main(args) == 0
    capsys.readouterr()
    a = (tmp_path / "scene_out" / "log.csv").read_text()
    assert a == (tmp_path / "cmd_out" / "log.csv").read_text()
    assert "\nshear," in a
    # bad [triaxial] tables: clear errors
    scene.write_text('[triaxial]\nn = 5\nconfining = 1e5\nstrain = 0.1\n[output]\ndir = "x"\n')
    assert cli.main(["run", str(scene)]) == 2
    assert "needs library" in capsys.readouterr().err
    scene.write_text(f'[triaxial]\nlibrary = "{sphere_lib}"\nn = 5\nconfining = -1\nstrain = 0.1\n'
                     '[output]\ndir = "x"\n')
    assert cli.main(["run", str(scene)]) == 2
    assert "confining must be > 0" in capsys.readouterr().err


def test_periodic_cell_pipeline(sphere_lib, tmp_path):
    """boundary='periodic': the cell servo (dem.updaters.CellServo) consolidates the Love-Weber stress to the
    confining one and holds the lateral components in shear; the specimen file records the cell."""
    cfg = TriaxialConfig(n=80, boundary="periodic", **dict(FAST, strain=0.006))
    out = tmp_path / "peri"
    s = run_triaxial(sphere_lib, out, cfg)
    assert s["stages"]["consolidation"]["converged"]
    log = read_log(out / "log.csv")
    assert np.all(np.isnan(log["wall_xx"])) and np.all(log["n_wall_contacts"] == 0)
    last = {k: v[log["stage"] == "consolidation"][-1] for k, v in log.items()}
    for k in ("sigma_xx", "sigma_yy", "sigma_zz"):
        assert abs(last[k] / cfg.confining - 1) <= cfg.stress_tolerance
    sh = log["stage"] == "shear"
    assert log["eps_z"][sh][-1] == pytest.approx(cfg.strain, rel=1e-9)
    lateral = np.concatenate([log["sigma_xx"][sh][1:], log["sigma_yy"][sh][1:]])
    assert np.all(np.abs(lateral / cfg.confining - 1) < 0.05)
    assert log["sigma_zz"][sh][-1] > 1.2 * cfg.confining
    with np.load(out / "specimen.npz") as z:
        assert bool(z["periodic"])
        lo, hi = z["box_lo"], z["box_hi"]
    sim = load_specimen(out / "specimen.npz")
    np.testing.assert_allclose(np.diag(sim.cell.matrix), hi - lo, rtol=1e-15)


def test_aspect_lattice_and_periodic_strain_limit(sphere_lib):
    """aspect sets the lattice (nz / nx); a periodic shear that would squeeze the cell below the minimum-image
    limit stops with a ValueError before its first step, naming the reachable strain."""
    import dataclasses

    from dem.geomech.grains import load_grains
    from dem.geomech.stages import build_expansion

    rows, density = load_grains(sphere_lib, 100, 0, 1.0)
    cfg = TriaxialConfig(n=100, aspect=2.0, **FAST)
    _, info = build_expansion(rows, density, cfg)
    assert info["lattice"] == [4, 4, 7]
    assert info["box_hi"][2] / info["box_hi"][0] == pytest.approx(7 / 4)
    assert build_expansion(rows, density, TriaxialConfig(n=100, **FAST))[1]["lattice"] == [5, 5, 4]
    for bad in (0.0, -1.0, 20.0, float("nan")):
        with pytest.raises(ValueError, match="aspect"):
            TriaxialConfig(aspect=bad)
    # an older run record without the field reads as the default (the run resumes, no spurious mismatch)
    from dem.geomech.records import differences
    rec = {"config": TriaxialConfig(n=100, **FAST).to_dict()}
    old = {"config": {k: v for k, v in rec["config"].items() if k != "aspect"}}
    assert differences(rec, old) == []
    assert differences({"config": dict(rec["config"], aspect=1.5)}, old) == ["aspect"]

    pcfg = TriaxialConfig(n=80, boundary="periodic", **FAST)
    sim = expansion_packing(sphere_lib, 80, pcfg)
    sim, _ = consolidate(sim, pcfg)
    step = sim.step
    with pytest.raises(ValueError, match=r"cannot be sheared to eps_z = 0.9: .* reaches eps_z = "):
        shear(sim, dataclasses.replace(pcfg, strain=0.9))
    assert sim.step == step


def test_library_matched_to_sand_atlas(shared_data, tmp_path, capsys):
    """The one command on a library matched to a real Sand Atlas table (morpho library --match)."""
    from morpho.cli import main as morpho_main
    lib = str(tmp_path / "ottawa.json")
    assert morpho_main(["library", "--match", str(shared_data / "sand_atlas" / "ottawa-0000009.csv"), "--n", "40",
                        "--seed", "0", "-o", lib]) == 0
    out = str(tmp_path / "tri")
    args = ["triaxial", "--library", lib, "--n", "40", "--confining", "1e5", "--strain", "0.002", "--out", out,
            "--dt", "2e-4", "--strain-rate", "0.05", "--log-every", "100", "-q",
            "--set", "expansion_growth_steps=300", "--set", "expansion_relax_steps=200",
            "--set", "consolidation_max_steps=4000"]
    assert cli.main(args) == 0
    capsys.readouterr()
    log = read_log(os.path.join(out, "log.csv"))
    sh = log["stage"] == "shear"
    assert log["eps_z"][sh][-1] == pytest.approx(0.002, rel=1e-9)
    assert np.all(log["p"][sh] > 0.5e5)
    with np.load(os.path.join(out, "specimen.npz")) as z:
        assert np.all(np.isnan(z["radii"]))       # PSEs


def test_dt_auto(sphere_lib):
    """dt = "auto": a fifth of the critical-step estimate of the lightest grains; resolved before the steps."""
    from dem.geomech.grains import AUTO_DT_FRACTION, load_grains, resolve_dt
    cfg = TriaxialConfig(n=50, dt="auto")
    with pytest.raises(ValueError, match="resolved from the grains"):
        cfg.shear_steps
    rows, density = load_grains(sphere_lib, 50)
    got = resolve_dt(cfg, rows, density)
    # mass-scaled Ottawa spheres: sqrt(m / kn) of the lightest grain bounds the critical step
    from dem.geomech.grains import specimen_materials
    grains, _, _, vol = specimen_materials(cfg, rows, density)
    m = grains.density * vol.min()
    assert 0.0 < got.dt < AUTO_DT_FRACTION * 2.0 * np.sqrt(m / grains.kn)
    assert TriaxialConfig.from_json(cfg.to_json()).dt == "auto"
    assert resolve_dt(got, rows, density) is got
