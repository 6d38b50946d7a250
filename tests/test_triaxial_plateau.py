"""The consolidation's plateau rule (``TriaxialConfig.plateau_window``) and resuming a run whose stop rule changed
while it was still consolidating (dem/geomech/stoprules.py, dem/geomech/triaxial.py)."""
import os

import numpy as np
import pytest

from dem.geomech.config import TriaxialConfig
from dem.geomech.stages import consolidate, expansion_packing
from dem.geomech.stoprules import StopRule
from dem.geomech.triaxial import run_triaxial

from test_triaxial import FAST, _spheres, same_run


def _rows(unb, within=None, start=0, confining=1e5):
    """Log rows at steps start, start + 1, ...: wall stresses on target (or 5% off where ``within`` is False)."""
    out = []
    for i, u in enumerate(unb):
        s = confining * (1.0 if within is None or within[i] else 1.05)
        out.append({"step": start + i, "wall_xx": s, "wall_yy": confining, "wall_zz": confining,
                    "sigma_xx": s, "sigma_yy": confining, "sigma_zz": confining, "unbalanced_force": u})
    return out


def _first_stop(cfg, rows):
    rule = StopRule(cfg)
    rule.feed(rows[0], check=False)
    for r in rows[1:]:
        if rule.feed(r):
            return r["step"], rule.reason
    return None, None


def _brute(cfg, rows):
    """The rule written out directly from its docstring, for comparison."""
    w, t0 = cfg.plateau_window, rows[0]["step"]

    def ok(r):
        return all(abs(r[k] / cfg.confining - 1) <= cfg.stress_tolerance for k in ("wall_xx", "wall_yy", "wall_zz"))
    for r in rows[1:]:
        s = r["step"]
        if ok(r) and r["unbalanced_force"] < cfg.unbalanced_tolerance:
            return s, "converged"
        if w is None or s - t0 < 2 * w or not ok(r):
            continue
        rec = [q for q in rows if s - w < q["step"] <= s]
        bef = [q for q in rows if s - 2 * w < q["step"] <= s - w]
        if bef and all(ok(q) for q in rec) and min(q["unbalanced_force"] for q in rec) >= \
                min(q["unbalanced_force"] for q in bef):
            return s, "plateau"
    return None, None


def test_plateau_rule_on_constructed_histories():
    cfg = TriaxialConfig(plateau_window=4, unbalanced_tolerance=1e-3)
    # decreasing to 0.02 at step 8, then flat at 0.03: the last window's minimum (0.03) first fails to beat the
    # window before (0.02 at step 8) at step 12
    unb = [0.1 - 0.01 * i for i in range(9)] + [0.03] * 12
    assert _first_stop(cfg, _rows(unb)) == (12, "plateau")
    # still improving: never
    assert _first_stop(cfg, _rows([0.5 * 0.9 ** i for i in range(40)])) == (None, None)
    # a stress off target inside the window postpones it until the window is clean again
    within = [True] * len(unb)
    within[11] = False
    assert _first_stop(cfg, _rows(unb, within)) == (15, "plateau")
    # the criterion itself wins where it is met; no window: only the criterion
    assert _first_stop(cfg, _rows([0.1, 0.05, 0.0005, 0.0004])) == (2, "converged")
    assert _first_stop(TriaxialConfig(), _rows(unb)) == (None, None)
    # no decision on NaN rows in the windows (e.g. no contacts yet)
    nan = list(unb)
    nan[10] = float("nan")
    assert _first_stop(cfg, _rows(nan)) == (18, "plateau")
    # random wandering histories: the same decision as the rule written out directly
    rng = np.random.default_rng(0)
    for k in range(200):
        n = int(rng.integers(5, 60))
        u = np.exp(rng.normal(-4, 0.5, n)) * np.linspace(1, rng.uniform(0.2, 1.5), n)
        within = rng.uniform(size=n) > 0.1
        c = TriaxialConfig(plateau_window=int(rng.integers(1, 8)), unbalanced_tolerance=float(np.exp(-5.5)))
        start = int(rng.integers(0, 1000))
        rows = _rows(list(u), list(within), start=start)
        assert _first_stop(c, rows) == _brute(c, rows), k
    with pytest.raises((TypeError, ValueError), match="plateau_window"):
        TriaxialConfig(plateau_window=0)
    with pytest.raises(TypeError, match="plateau_window"):
        TriaxialConfig(plateau_window=2.5)


class _Interrupt(Exception):
    pass


def _stop_after(step):
    def progress(ev):
        if ev["stage"] == "consolidation" and ev["step"] > step:
            raise _Interrupt
    return progress


@pytest.fixture(scope="module")
def plateau_case(tmp_path_factory):
    lib = _spheres(60)
    base = dict(FAST, strain=0.002, unbalanced_tolerance=1e-12, consolidation_max_steps=8000)
    cfg = TriaxialConfig(n=60, plateau_window=500, **base)
    out = tmp_path_factory.mktemp("plateau") / "ref"
    s = run_triaxial(lib, out, cfg)
    return lib, base, cfg, str(out), s


def test_plateau_run_reported(plateau_case):
    lib, base, cfg, ref, s = plateau_case
    c = s["stages"]["consolidation"]
    assert c["stop_reason"] == "plateau" and c["converged"] is False
    assert 2 * cfg.plateau_window <= c["steps"] < cfg.consolidation_max_steps
    # the standalone stage functions take the same decision at the same step
    sim = expansion_packing(lib, 60, cfg)
    sim, res = consolidate(sim, cfg)
    assert res["stop_reason"] == "plateau" and res["steps"] == c["steps"]


def test_stop_rule_added_during_consolidation_resumes_exactly(plateau_case, tmp_path):
    """A run without the plateau rule, interrupted in its consolidation, resumed with it: the log and the final
    state equal those of the run that had the rule from the start, bit for bit; also when the rule stops right at
    the checkpoint (checkpoint_every does not change results)."""
    lib, base, cfg, ref, s = plateau_case
    start = s["stages"]["expansion"]["steps"]
    stop = start + s["stages"]["consolidation"]["steps"]
    every = base["checkpoint_every"]
    plain = TriaxialConfig(n=60, **base)
    for name, ck, at in (("before", every, (stop // every) * every), ("at", stop, stop)):
        assert start < at <= stop
        out = str(tmp_path / name)
        with pytest.raises(_Interrupt):
            run_triaxial(lib, out, TriaxialConfig(n=60, **dict(base, checkpoint_every=ck)), progress=_stop_after(at))
        r = run_triaxial(lib, out, cfg)
        assert r["stages"]["consolidation"]["stop_reason"] == "plateau"
        same_run(ref, out)
    # a rule that would have stopped before the checkpoint is refused, naming the step; so is a changed rule on a
    # run past its consolidation
    out = str(tmp_path / "late")
    late = (stop // every + 1) * every
    with pytest.raises(_Interrupt):
        run_triaxial(lib, out, plain, progress=_stop_after(late))
    with pytest.raises(ValueError, match=f"stops at step {stop}, before the checkpoint"):
        run_triaxial(lib, out, cfg)
    r = run_triaxial(lib, out, TriaxialConfig(n=60, **dict(base, consolidation_max_steps=late - start + 700)))
    assert r["stages"]["consolidation"]["stop_reason"] == "max_steps"
    with pytest.raises(ValueError, match="finished its consolidation under another stop rule"):
        run_triaxial(lib, out, cfg)
    assert plain.plateau_window is None


def test_cli_set_plateau_window(plateau_case, tmp_path, capsys):
    """``dem triaxial --set plateau_window=...`` on the same grains: the same stop as the API run."""
    import json

    from dem import cli

    lib, base, cfg, ref, s = plateau_case
    path = str(tmp_path / "lib.json")
    lib.save(path)
    out = str(tmp_path / "cli")
    args = ["triaxial", "--library", path, "--n", "60", "--confining", "1e5", "--strain", "0.002", "--dt", "5e-4",
            "--strain-rate", "0.02", "--log-every", "100", "--checkpoint-every", "700", "-q", "--out", out,
            "--set", "expansion_growth_steps=300", "--set", "expansion_relax_steps=200",
            "--set", "consolidation_max_steps=8000", "--set", "unbalanced_tolerance=1e-12",
            "--set", "plateau_window=500"]
    assert cli.main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["stages"]["consolidation"]["stop_reason"] == "plateau"
    same_run(ref, out)
