"""Oedometric compression (dem/geomech/oedometer.py, ``dem oedometer``): zero lateral strain, stage servo and
equilibrium, K0, compression and swelling indices, exact resume after an interruption, bad options."""
import json
import math
import os

import numpy as np
import pytest

from dem import cli
from dem.geomech.oedometer import LOG_COLUMNS, OedometerConfig, compression_index, read_log, run_oedometer

# small and fast: 120 spheres, dt below half the critical step of the mass-scaled grains (~8e-4 s), short stages
FAST = dict(n=120, stresses=(50e3, 100e3, 200e3, 400e3), unload=(200e3, 100e3, 50e3), dt=3e-4, log_every=100,
            checkpoint_every=700, expansion_growth_steps=300, expansion_relax_steps=200,
            consolidation_max_steps=30000, stage_max_steps=20000, plateau_window=2000,
            friction_consolidation=0.3, friction=0.3)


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
def oed_run(sphere_lib, tmp_path_factory):
    out = tmp_path_factory.mktemp("oed") / "run"
    cfg = OedometerConfig(**FAST)
    s = run_oedometer(sphere_lib, out, cfg)
    return s, str(out), cfg


def test_log_columns_and_zero_lateral_strain(oed_run):
    s, out, cfg = oed_run
    assert LOG_COLUMNS[:7] == ("stage", "step", "sigma_v", "sigma_h", "K0", "void_ratio", "eps_lateral")
    log = read_log(os.path.join(out, "log.csv"))
    oed = np.array([st.startswith(("load_", "unload_")) for st in log["stage"]])
    assert oed.sum() > 20
    # the lateral walls never move in the oedometric stages: exactly zero lateral strain, constant lx, ly
    assert np.all(np.abs(log["eps_lateral"][oed]) <= 1e-9)
    assert np.all(log["lx"][oed] == log["lx"][oed][0]) and np.all(log["ly"][oed] == log["ly"][oed][0])
    # while the z walls move (the vertical stress is servoed)
    assert np.ptp(log["lz"][oed]) > 1e-3 * log["lz"][oed][0]
    assert np.all(np.isnan(log["eps_lateral"][~oed]))
    assert s["max_abs_eps_lateral"] <= 1e-9
    assert os.path.getsize(os.path.join(out, "compression.png")) > 1000


def test_stages_reach_their_stress_and_stop_with_a_reason(oed_run):
    s, out, cfg = oed_run
    st = s["stages"]["oedometer"]
    assert [x["name"] for x in st] == [n for n, _ in cfg.stages()]
    for x, (_, target) in zip(st, cfg.stages()):
        assert x["stop_reason"] in ("converged", "plateau", "max_steps")
        assert x["stop_reason"] != "max_steps", x
        assert abs(x["sigma_v"] / target - 1.0) <= cfg.stress_tolerance
    assert s["stages"]["consolidation"]["stop_reason"] in ("converged", "plateau")
    with open(os.path.join(out, "summary.json")) as fh:
        disk = json.load(fh)
    assert disk["Cc"] == s["Cc"] and disk["K0"] == s["K0"]


def test_compression_curve_k0_and_indices(oed_run):
    s, out, cfg = oed_run
    st = s["stages"]["oedometer"]
    load = [x for x in st if x["name"].startswith("load_")]
    unl = [x for x in st if x["name"].startswith("unload_")]
    e_load = [x["void_ratio"] for x in load]
    # e decreases with sigma_v on loading, rises on unloading but less than it fell (irrecoverable compaction)
    assert all(b < a for a, b in zip(e_load, e_load[1:]))
    e_unl = [load[-1]["void_ratio"]] + [x["void_ratio"] for x in unl]
    assert all(b > a for a, b in zip(e_unl, e_unl[1:]))
    assert e_unl[-1] < load[0]["void_ratio"]
    assert s["Cc"] > 0 and s["Cs"] > 0 and s["Cs"] < s["Cc"]
    assert 0 <= s["Cc_residual"] < 0.2 * s["Cc"] * math.log10(8.0)
    # K0 on virgin loading (stages past the isotropic consolidation stress) of frictional spheres: Jaky's
    # 1 - sin(phi) order of magnitude; K0 grows on unloading (overconsolidation)
    for x in load[1:]:
        assert 0.3 <= x["K0"] <= 0.8, x
        assert x["K0"] == pytest.approx(x["sigma_h"] / x["sigma_v"], rel=1e-12)
    assert unl[-1]["K0"] > load[-1]["K0"]


def test_compression_index_fit():
    s = np.array([50e3, 100e3, 200e3, 400e3])
    e = 0.9 - 0.1 * np.log10(s / 50e3)
    cc, res = compression_index(s, e)
    assert cc == pytest.approx(0.1, rel=1e-9) and res < 1e-12
    e2 = e + np.array([0.01, -0.01, -0.01, 0.01])
    cc2, res2 = compression_index(s, e2)
    assert cc2 == pytest.approx(0.1, rel=1e-9) and res2 == pytest.approx(0.01, rel=1e-9)
    assert compression_index([1e5], [0.5]) == (None, None)


@pytest.mark.parametrize("kill_stage", ["consolidation", "load_3"])
def test_resume_after_interruption_is_bit_identical(sphere_lib, oed_run, tmp_path, kill_stage):
    s_ref, out_ref, cfg = oed_run
    out = tmp_path / "killed"

    class Kill(Exception):
        pass

    def killer(ev):
        # stop (as a kill would) inside the consolidation or the third loading stage, after a checkpoint; rows
        # after the last checkpoint are in the log and must be dropped on the resume
        if ev["stage"] == kill_stage and ev["step"] % cfg.checkpoint_every == 300 and \
                ev["step"] > cfg.triaxial_config().expansion_steps + 2 * cfg.checkpoint_every:
            raise Kill

    with pytest.raises(Kill):
        run_oedometer(sphere_lib, out, cfg, progress=killer)
    assert not os.path.exists(out / "final.npz")
    with pytest.raises(ValueError, match="different configuration"):
        run_oedometer(sphere_lib, out, OedometerConfig(**dict(FAST, friction=0.4)))
    s = run_oedometer(sphere_lib, out, OedometerConfig(**FAST))
    with open(os.path.join(out_ref, "log.csv"), "rb") as a, open(out / "log.csv", "rb") as b:
        assert a.read() == b.read()
    ref, new = s_ref["simulation"], s["simulation"]
    assert ref.step == new.step
    assert np.array_equal(ref.positions, new.positions) and np.array_equal(ref.quaternions, new.quaternions)
    assert s["Cc"] == s_ref["Cc"] and s["Cs"] == s_ref["Cs"] and s["K0"] == s_ref["K0"]
    # force starts over
    cfg2 = OedometerConfig(**dict(FAST, stresses=(50e3, 100e3), unload=()))
    s2 = run_oedometer(sphere_lib, out, cfg2, force=True)
    assert [x["name"] for x in s2["stages"]["oedometer"]] == ["load_1", "load_2"] and s2["Cs"] is None


@pytest.mark.parametrize("bad, exc, msg", [
    ({"stresses": (100e3, 50e3)}, ValueError, "strictly increasing"),
    ({"stresses": (100e3, 100e3)}, ValueError, "strictly increasing"),
    ({"stresses": (-50e3, 100e3)}, ValueError, r"stresses\[0\] must be > 0"),
    ({"stresses": (50e3, float("nan"))}, ValueError, r"stresses\[1\] must be finite"),
    ({"stresses": ()}, ValueError, "at least one stress"),
    ({"stresses": ("a",)}, TypeError, "must be a number"),
    ({"unload": (50e3, 100e3)}, ValueError, "strictly decreasing"),
    ({"unload": (400e3,)}, ValueError, "below the last loading stress"),
    ({"unload": (0.0,)}, ValueError, r"unload\[0\] must be > 0"),
    ({"preparation": "dense"}, ValueError, "preparation must be"),
    ({"preparation": "k0", "consolidation_stress": 1e3}, ValueError, "isotropic.? only"),
    ({"stage_max_steps": 0}, ValueError, "stage_max_steps must be >= 1"),
    ({"max_strain_rate": -1.0}, ValueError, "max_strain_rate must be > 0"),
    ({"damping": 1.5}, ValueError, "damping"),
    ({"boundary": "box"}, ValueError, "boundary must be"),
])
def test_bad_options_refused(bad, exc, msg):
    with pytest.raises(exc, match=msg):
        OedometerConfig(**dict(FAST, **bad))


def test_config_round_trip_and_unknown_keys():
    cfg = OedometerConfig(**FAST)
    assert OedometerConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ValueError, match="unknown oedometer config keys"):
        OedometerConfig.from_dict({"n": 3, "frobnicate": 1})


def test_cli_oedometer(sphere_lib, tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["oedometer", "--library", sphere_lib, "--n", "60", "--stress", "50e3,100e3", "--unload", "--out",
            str(out), "--dt", "3e-4", "--log-every", "100", "--friction-consolidation", "0.3",
            "--set", "expansion_growth_steps=300", "--set", "expansion_relax_steps=200",
            "--set", "plateau_window=2000", "-q"]
    assert cli.main(argv) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["status"] == "complete"
    assert [x["name"] for x in s["stages"]["oedometer"]] == ["load_1", "load_2", "unload_1"]
    assert s["stages"]["oedometer"][2]["target"] == 50e3
    # the same command resumes (here: the finished run, same results, its final state kept as it is); another
    # config is refused
    final = (out / "final.npz").read_bytes()
    assert cli.main(argv) == 0
    assert json.loads(capsys.readouterr().out)["K0"] == s["K0"]
    assert (out / "final.npz").read_bytes() == final
    assert cli.main(argv[:-1] + ["--friction", "0.5", "-q"]) == 2
    assert "different configuration" in capsys.readouterr().err
    for bad, msg in ((["--stress", "100e3,50e3"], "strictly increasing"),
                     (["--stress=-1e3,5e3"], "must be > 0"), (["--stress", "nan,1e5"], "must be finite")):
        assert cli.main(["oedometer", "--library", sphere_lib, "--n", "10", "--out", str(tmp_path / "b")]
                        + bad) == 2
        assert msg in capsys.readouterr().err


@pytest.mark.parametrize("extra", [{"boundary": "periodic"}, {"preparation": "k0"}])
def test_periodic_cell_and_k0_preparation(sphere_lib, tmp_path, extra):
    # periodic cell: the cell servo holds the lateral strain rates at 0 (exactly fixed lateral lengths);
    # k0 preparation: no consolidation, the first stage loads the expanded packing oedometrically
    cfg = OedometerConfig(**dict(FAST, n=80, stresses=(50e3, 100e3), unload=(50e3,), **extra))
    s = run_oedometer(sphere_lib, tmp_path / "o", cfg)
    log = read_log(tmp_path / "o" / "log.csv")
    oed = np.array([st.startswith(("load_", "unload_")) for st in log["stage"]])
    assert np.all(np.abs(log["eps_lateral"][oed]) <= 1e-9)
    assert np.ptp(log["lz"][oed]) > 0
    assert ("consolidation" in s["stages"]) == (cfg.preparation == "isotropic")
    assert np.any(log["stage"] == "consolidation") == (cfg.preparation == "isotropic")
    for x in s["stages"]["oedometer"]:
        assert x["stop_reason"] != "max_steps" and abs(x["sigma_v"] / x["target"] - 1) <= cfg.stress_tolerance
    e = [x["void_ratio"] for x in s["stages"]["oedometer"]]
    assert e[1] < e[0] and e[2] > e[1]


def test_stage_rule_converged_plateau_and_none():
    from dem.geomech.stoprules import StageRule

    def rows(unb, sv=100e3, every=100):
        return [{"step": i * every, "sigma_v": sv, "unbalanced_force": u} for i, u in enumerate(unb)]

    # converged: stress within 1% and unbalanced force below 1e-3
    r = StageRule(100e3, 0.01, 1e-3, 500)
    out = [r.feed(x, check=i > 0) for i, x in enumerate(rows([0.5, 0.01, 5e-4]))]
    assert out == [False, False, True] and r.reason == "converged"
    # plateau: stresses within tolerance, the unbalanced force no better over the last window than the one before
    r = StageRule(100e3, 0.01, 1e-3, 500)
    out = [r.feed(x, check=i > 0) for i, x in enumerate(rows([0.01] * 12))]
    assert out[:10] == [False] * 10 and out[10] and r.reason == "plateau"
    # still improving, or the stress off its goal: no stop
    r = StageRule(100e3, 0.01, 1e-3, 500)
    assert not any(r.feed(x) for x in rows(list(np.geomspace(0.1, 0.002, 30))))
    r = StageRule(100e3, 0.01, 1e-3, 500)
    assert not any(r.feed(x) for x in rows([1e-4] * 30, sv=90e3)) and r.reason is None
    # the state is JSON-exact: a rule rebuilt from it decides as the original
    r = StageRule(100e3, 0.01, 1e-3, 500)
    for x in rows([0.01] * 6):
        r.feed(x)
    r2 = StageRule(100e3, 0.01, 1e-3, 500, state=json.loads(json.dumps(r.state())))
    nxt = rows([0.01] * 12)[6:]
    assert [r.feed(x) for x in nxt] == [r2.feed(x) for x in nxt]


def test_stage_step_cap_is_reported(sphere_lib, tmp_path, caplog):
    # a stage cap far too small: the stage stops at it (reason max_steps, a warning), the run goes on
    cfg = OedometerConfig(**dict(FAST, n=60, stresses=(50e3, 400e3), unload=(), stage_max_steps=100))
    with caplog.at_level("WARNING", logger="dem.geomech.oedometer"):
        s = run_oedometer(sphere_lib, tmp_path / "o", cfg)
    st = s["stages"]["oedometer"]
    assert st[1]["stop_reason"] == "max_steps" and st[1]["steps"] == 100 and not st[1]["converged"]
    assert abs(st[1]["sigma_v"] / 400e3 - 1) > cfg.stress_tolerance
    assert "load_2" in caplog.text and "max_steps" in caplog.text


def test_progress_bar_shows_the_stage_goal_and_k0():
    """The ``dem oedometer`` bar (the one stage bar of dem/cli.py with the oedometer's postfix): one bar per stage,
    postfix the vertical stress and its goal, K0, e and the unbalanced force; it closes at the stage's cap."""
    bar = cli._StageBar(cli._oedometer_postfix)
    row = {"sigma_v": 99.5e3, "target": 100e3, "K0": 0.42, "void_ratio": 0.61, "unbalanced_force": 0.004}
    bar({"stage": "load_1", "step": 3000, "done": 1000, "end": 12000, "row": {}, "oedometer_row": row})
    assert bar.bar.total == 12000 - 2000
    text = str(bar.bar)
    assert "load_1" in text and "sigma_v=9.95e+04" in text and "goal=1e+05" in text and "K0=0.420" in text
    bar({"stage": "load_1", "step": 12000, "done": 9000, "end": 12000, "row": None, "oedometer_row": None})
    assert bar.bar is None
    bar.close()
