"""The consolidation's creep stop (:class:`dem.geomech.stoprules.StopRule`, on by default:
``TriaxialConfig.creep_tolerance`` / ``creep_window``) and dt "auto" by default: its progress values and time-left
estimate (the ``dem triaxial`` bar), the stop reason in summary.json and the CLI output, and run records written
before the defaults changed resuming with their old meaning (dem/geomech/config.py, dem/geomech/stoprules.py,
dem/cli.py)."""
import json
import math
import os

import numpy as np
import pytest

import dem
from dem import cli
from dem.geomech.boundaries import WallBoundary
from dem.geomech.config import TriaxialConfig, creep_window
from dem.geomech.stoprules import StopRule
from dem.geomech.triaxial import run_triaxial

from test_triaxial import FAST, _spheres
from test_triaxial_plateau import _first_stop


def _rows(eps_v, unb=0.02, within=None, start=0, every=1, confining=1e5):
    """Log rows at steps start, start + every, ...: wall stresses on target (5% off where ``within`` is False),
    unbalanced force ``unb`` (never below the criterion), volumetric strain ``eps_v``."""
    out = []
    for i, e in enumerate(eps_v):
        s = confining * (1.0 if within is None or within[i] else 1.05)
        out.append({"step": start + i * every, "wall_xx": s, "wall_yy": confining, "wall_zz": confining,
                    "sigma_xx": s, "sigma_yy": confining, "sigma_zz": confining, "unbalanced_force": unb,
                    "eps_v": float(e)})
    return out


def _brute(cfg, rows):
    """The creep stop written out from the TriaxialConfig docstring (no plateau rule)."""
    w = creep_window(cfg)
    t0 = rows[0]["step"]

    def ok(r):
        return all(abs(r[k] / cfg.confining - 1) <= cfg.stress_tolerance for k in ("wall_xx", "wall_yy", "wall_zz"))
    for r in rows[1:]:
        s = r["step"]
        if ok(r) and r["unbalanced_force"] < cfg.unbalanced_tolerance:
            return s, "converged"
        if s - t0 < 2 * w or not ok(r):
            continue
        win = [q for q in rows if s - w <= q["step"] <= s]
        ev = [q["eps_v"] for q in win]
        last = min(q["unbalanced_force"] for q in rows if s - w < q["step"] <= s)
        before = [q["unbalanced_force"] for q in rows if s - 2 * w < q["step"] <= s - w]
        if all(ok(q) for q in win) and max(ev) - min(ev) <= cfg.creep_tolerance * cfg.strain_rate * w * cfg.dt \
                and before and last >= min(before):
            return s, "creep"
    return None, None


def test_new_defaults():
    cfg = TriaxialConfig()
    assert cfg.dt == "auto" and cfg.creep_tolerance == 0.01 and cfg.creep_window == "auto"
    assert cfg.drainage == "drained" and cfg.plateau_window is None
    # the window: the steps in which the shear strains by 2%, at least ten log rows
    assert creep_window(TriaxialConfig(dt=1e-4, strain_rate=0.01)) == 20000
    assert creep_window(TriaxialConfig(dt=1e-3, strain_rate=0.1, log_every=100)) == 1000
    assert creep_window(TriaxialConfig(dt=1e-4, creep_window=300)) == 300
    with pytest.raises(ValueError, match="resolved from the grains"):
        creep_window(TriaxialConfig())
    # the consolidation's wall servo is proportional unless servo_integral_steps is given (then PI, T in steps:
    # tests/test_updaters.py::test_pi_servo_removes_the_lag_without_wind_up)
    assert cfg.servo_integral_steps is None
    sim = dem.Simulation(dt=1e-4, gravity=(0, 0, 0), allow_unstable_dt=True)
    sim.add_particle(0.001, (0.05, 0.05, 0.05))
    sim.add_box((0, 0, 0), (0.1, 0.1, 0.1))
    for steps, ti in ((2000, 0.2), (None, None)):
        (servo,) = WallBoundary(sim).consolidation(TriaxialConfig(dt=1e-4, servo_integral_steps=steps), 1e-6)
        assert servo.integral_time == (None if ti is None else pytest.approx(ti, rel=1e-15))
    for bad in ({"creep_tolerance": -1.0}, {"creep_window": 0}, {"creep_window": "soon"}, {"drainage": "wet"},
                {"servo_integral_steps": 0}, {"servo_integral_steps": 1.5}):
        with pytest.raises((TypeError, ValueError)):
            TriaxialConfig(**bad)


def test_creep_stop_on_constructed_histories():
    """A creeping specimen (unbalanced force never below 1e-3, eps_v approaching its limit exponentially) stops
    where its creep rate falls below creep_tolerance x strain_rate over the window; never without the rule."""
    cfg = TriaxialConfig(dt=1e-3, strain_rate=0.02, log_every=10, creep_window=100)
    t = np.arange(0, 3000, 10)
    rows = _rows(0.01 * (1 - np.exp(-t / 300.0)), every=10)
    stop = _first_stop(cfg, rows)
    assert stop[1] == "creep" and stop == _brute(cfg, rows)
    # the analytic stop: span over [s - W, s] = 0.01 (exp(-(s - W)/300) - exp(-s/300)) <= 0.01 x 0.02 x W dt
    s = stop[0]
    span = lambda s: 0.01 * (math.exp(-(s - 100) / 300) - math.exp(-s / 300))
    assert span(s) <= 2e-5 < span(s - 10)
    # off: the creeping specimen runs to the step cap (the endless wait of the old default)
    assert _first_stop(TriaxialConfig(dt=1e-3, strain_rate=0.02, creep_tolerance=None), rows) == (None, None)
    # a stress off target inside the window postpones the stop by a window
    within = [True] * len(rows)
    k = s // 10 - 2
    within[k] = False
    late = _first_stop(cfg, _rows(0.01 * (1 - np.exp(-t / 300.0)), within=within, every=10))
    assert late == (rows[k]["step"] + 110, "creep")     # (the window [s - W, s] holds the bad row until then)
    # the unbalanced-force criterion still wins where it is met; a specimen whose unbalanced force is still
    # improving is left to converge, however still its volume
    conv = _rows(np.zeros(50), unb=1e-4, every=10)
    assert _first_stop(cfg, conv) == (10, "converged")
    improving = _rows(np.zeros(100), every=10)
    for i, r in enumerate(improving):
        r["unbalanced_force"] = 0.5 * 0.9 ** i
    assert _first_stop(cfg, improving) == (improving[[r["unbalanced_force"] < 1e-3 for r in improving].index(True)]
                                           ["step"], "converged")
    # random histories: the same decision as the rule written out directly
    rng = np.random.default_rng(1)
    for i in range(150):
        n = int(rng.integers(5, 80))
        ev = np.cumsum(np.abs(rng.normal(0, 10 ** rng.uniform(-7, -4), n)))
        within = list(rng.uniform(size=n) > 0.08)
        c = TriaxialConfig(dt=1e-3, strain_rate=0.02, log_every=1, creep_window=int(rng.integers(10, 200)))
        rows = _rows(ev, within=within, start=int(rng.integers(0, 500)), every=int(rng.integers(1, 20)))
        for r, u in zip(rows, np.exp(rng.normal(-4, 0.5, n)) * np.linspace(1, rng.uniform(0.2, 1.5), n)):
            r["unbalanced_force"] = float(u)
        assert _first_stop(c, rows) == _brute(c, rows), i


def test_progress_estimate_on_exponential_creep():
    """status(): the criterion's current values, and an estimated stop (exponential decay of the creep rate
    extrapolated) that lands on the step where the rule then stops."""
    cfg = TriaxialConfig(dt=1e-3, strain_rate=0.02, log_every=10, creep_window=100)
    t = np.arange(0, 3000, 10)
    rows = _rows(0.01 * (1 - np.exp(-t / 300.0)), every=10)
    rule = StopRule(cfg)
    rule.feed(rows[0], check=False)
    est = None
    for r in rows[1:]:
        if r["step"] == 500:
            st = rule.status()
            assert st["unbalanced"] == 0.02 and st["unbalanced_tolerance"] == 1e-3
            assert st["stress_error"] == 0.0 and st["stress_tolerance"] == 0.01
            assert st["creep_limit"] == pytest.approx(2e-4) and st["creep_rate"] > st["creep_limit"]
            est = st["estimated_stop"]
        if rule.feed(r):
            break
    assert rule.reason == "creep"
    assert est is not None and abs(est - r["step"]) <= 20


def test_bar_shows_criterion_and_time_left(capsys):
    bar = cli._triaxial_bar(enabled=True)
    crit = {"unbalanced": 0.023, "unbalanced_tolerance": 1e-3, "stress_error": 0.004, "stress_tolerance": 0.01,
            "creep_rate": 3e-4, "creep_limit": 1e-4, "earliest_stop": 1500, "estimated_stop": 9000}
    row = {"p": 1e5, "q": 3.8e3, "void_ratio": 0.51, "coordination": 8.0, "unbalanced_force": 0.023, "eps_z": 0.0}
    bar({"stage": "consolidation", "step": 2000, "done": 1000, "end": 2001000, "row": row, "criterion": crit})
    # the bar's end is the estimated stop (not the cap), so tqdm's time left is an estimate of the real wait
    assert bar.bar.total == 9000 - 1000
    text = str(bar.bar)
    assert "consolidation" in text and "unb=0.023/0.001" in text and "creep=0.0003/0.0001/s" in text
    assert "stress err=0.40%/1%" in text
    bar.close()


@pytest.fixture(scope="module")
def lib60(tmp_path_factory):
    p = tmp_path_factory.mktemp("lib") / "spheres60.json"
    _spheres(60).save(p)
    return str(p)


def _args(lib, out, *extra, cap=30000):
    return ["triaxial", "--library", lib, "--n", "60", "--confining", "1e5", "--strain", "0.002", "--out", out,
            "--strain-rate", "0.02", "--log-every", "100", "--checkpoint-every", "700", "-q",
            "--set", "expansion_growth_steps=300", "--set", "expansion_relax_steps=200", "--set",
            f"consolidation_max_steps={cap}", "--set", "unbalanced_tolerance=1e-12"] + list(extra)


def test_command_with_defaults_ends_on_creep(lib60, tmp_path, capsys):
    """Required options only (plus an unreachable unbalanced criterion, as a creeping assembly): dt auto, the
    creep stop ends the consolidation long before the step cap, the stop reason is in summary.json and printed."""
    out = str(tmp_path / "a")
    assert cli.main(_args(lib60, out)) == 0
    cap = capsys.readouterr()
    assert "consolidation: stop reason creep" in cap.err
    s = json.loads(cap.out)
    cons = s["stages"]["consolidation"]
    assert cons["stop_reason"] == "creep" and cons["converged"] is False
    assert 0.3 < cons["void_ratio"] < 1.5 and cons["steps"] < 30000
    with open(os.path.join(out, "summary.json")) as fh:
        assert json.load(fh)["stages"]["consolidation"]["stop_reason"] == "creep"
    with open(os.path.join(out, "config.json")) as fh:
        rec = json.load(fh)
    assert rec["config"]["dt"] == "auto" and rec["dt"] > 0
    assert cons["steps"] >= creep_window(TriaxialConfig(**dict(rec["config"], dt=rec["dt"])))


def _strip(out, fields):
    """Make the run in ``out`` look as if written before ``fields`` existed (config.json and the checkpoints'
    records)."""
    from dem.simulation import _atomic_savez
    p = os.path.join(out, "config.json")
    with open(p) as fh:
        rec = json.load(fh)
    for k in fields:
        rec["config"].pop(k)
    with open(p, "w") as fh:
        json.dump(rec, fh)
    for name in ("checkpoint.npz", "checkpoint.prev.npz"):
        path = os.path.join(out, name)
        if not os.path.exists(path):
            continue
        with np.load(path) as z:
            d = {k: z[k] for k in z.files}
        meta = json.loads(str(d["triaxial_meta"]))
        for k in fields:
            meta["record"]["config"].pop(k)
        d["triaxial_meta"] = np.array(json.dumps(meta))
        _atomic_savez(path, **d)


def test_old_record_resumes_with_its_old_meaning(lib60, tmp_path, capsys):
    """A run made before the defaults changed (explicit dt, no creep fields in its record: the creep stop did not
    exist) is resumed by the same command without --dt: it keeps its dt and no creep stop (a record without the
    field reads it as off), instead of refusing the folder as another run."""
    out = str(tmp_path / "old")
    old = TriaxialConfig(n=60, creep_tolerance=None, **dict(FAST, strain=0.002, unbalanced_tolerance=1e-12,
                                                            consolidation_max_steps=3000))
    ref = run_triaxial(lib60, out, old)
    assert ref["stages"]["consolidation"]["stop_reason"] == "max_steps"
    _strip(out, ("creep_tolerance", "creep_window", "drainage"))
    with open(os.path.join(out, "log.csv")) as fh:
        log = fh.read()
    # the library call with the new defaults is another stop rule for a finished run: refused, nothing changed
    with pytest.raises(ValueError, match="another stop rule"):
        run_triaxial(lib60, out, TriaxialConfig(n=60, **dict(FAST, strain=0.002, unbalanced_tolerance=1e-12,
                                                              consolidation_max_steps=3000)))
    # the command without --dt and creep options resumes it with the record's meaning
    assert cli.main(_args(lib60, out, cap=3000)) == 0, capsys.readouterr().err
    s = json.loads(capsys.readouterr().out)
    assert s["stages"]["consolidation"]["stop_reason"] == "max_steps" and s["dt"] == FAST["dt"]
    with open(os.path.join(out, "log.csv")) as fh:
        assert fh.read() == log
