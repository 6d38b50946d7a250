"""Undrained (constant-volume) triaxial compression: ``TriaxialConfig.drainage = "undrained"`` and
``dem triaxial --drainage undrained``, box walls and periodic cell: the volume stays constant through the shear,
the effective mean stress falls in a loose specimen and rises in a dense one, a killed run resumes bit for bit
(dem/geomech/boundaries.py)."""
import json
import os

import numpy as np
import pytest

from dem import cli
from dem.geomech.config import TriaxialConfig
from dem.geomech.logs import read_log
from dem.geomech.triaxial import run_triaxial, undrained_path

from test_triaxial import FAST, _spheres, same_run

#: dense: frictionless preparation; loose: preparation at friction 0.6; both sheared at friction 0.5
PREP = {"dense": 0.0, "loose": 0.6}


def _cfg(n, boundary, state, **kw):
    return TriaxialConfig(n=n, boundary=boundary, drainage="undrained", friction_consolidation=PREP[state],
                          friction_shear=0.5, **dict(FAST, strain=0.02, consolidation_max_steps=20000, **kw))


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    p = tmp_path_factory.mktemp("lib") / "spheres100.json"
    _spheres(100).save(p)
    return str(p)


@pytest.fixture(scope="module")
def runs(lib, tmp_path_factory):
    out = {}
    for boundary in ("walls", "periodic"):
        for state in PREP:
            d = tmp_path_factory.mktemp("und") / f"{boundary}_{state}"
            s = run_triaxial(lib, d, _cfg(100, boundary, state))
            out[boundary, state] = (s, str(d))
    return out


@pytest.mark.parametrize("boundary", ["walls", "periodic"])
def test_constant_volume_and_effective_stress_path(runs, boundary):
    e = {}
    for state in PREP:
        s, d = runs[boundary, state]
        log = read_log(os.path.join(d, "log.csv"))
        sh = log["stage"] == "shear"
        assert s["status"] == "complete" and np.sum(sh) >= 10
        # constant volume throughout the shear: eps_v and the boundary's own product of lengths
        assert np.max(np.abs(log["eps_v"][sh])) <= 1e-5
        v = log["lx"][sh] * log["ly"][sh] * log["lz"][sh]
        assert np.max(np.abs(v / v[0] - 1.0)) <= 1e-5
        # ... while the axial strain is applied
        assert log["eps_z"][sh][-1] == pytest.approx(0.02, rel=1e-3)
        if boundary == "walls":
            lat = log["lx"][sh] / log["lx"][sh][0]
            assert lat[-1] == pytest.approx(np.exp(0.01), rel=1e-3)     # each lateral pair at half the rate
        u = s["undrained"]
        assert u == pytest.approx(undrained_path(log))
        p = log["p"][sh]
        assert u["p0"] == p[0] and u["p_final"] == p[-1]
        # excess pore pressure of a conventional test: u = p0 + q/3 - p'
        assert u["pore_pressure_final"] == pytest.approx(p[0] + log["q"][sh][-1] / 3 - p[-1])
        e[state] = s["stages"]["consolidation"]["void_ratio"]
    assert e["loose"] > e["dense"] + 0.05
    # a loose specimen contracts in p' (positive excess pore pressure), a dense one dilates in p'
    loose, dense = runs[boundary, "loose"][0]["undrained"], runs[boundary, "dense"][0]["undrained"]
    assert loose["p_final"] < 0.9 * loose["p0"] and loose["pore_pressure_final"] > 0
    assert dense["p_final"] > 1.1 * dense["p0"]


def test_drained_run_has_no_undrained_block(lib, tmp_path):
    s = run_triaxial(lib, tmp_path / "d", TriaxialConfig(n=100, **dict(FAST, strain=0.002)))
    assert "undrained" not in s
    assert abs(s["final_eps_v"]) > 1e-7       # the drained specimen's volume is free


class _Interrupt(Exception):
    pass


def test_killed_undrained_run_resumes_bit_identical(lib, runs, tmp_path, capsys):
    """Interrupted in the shear, resumed by the command with --drainage undrained: log and final state equal the
    uninterrupted run's, bit for bit (walls; the periodic cell also, from its consolidation)."""
    for boundary, stage, at in (("walls", "shear", 12), ("periodic", "consolidation", 5)):
        _, ref = runs[boundary, "loose"]
        out = str(tmp_path / boundary)
        cfg = _cfg(100, boundary, "loose")
        seen = []

        def progress(ev, stage=stage, at=at):
            # (the at-th piece of the stage: past a checkpoint of the shear, or inside the consolidation)
            if ev["stage"] == stage:
                seen.append(ev["step"])
                if len(seen) == at:
                    raise _Interrupt
        with pytest.raises(_Interrupt):
            run_triaxial(lib, out, cfg, progress=progress)
        assert not os.path.exists(os.path.join(out, "final.npz"))
        args = ["triaxial", "--library", lib, "--n", "100", "--confining", "1e5", "--strain", "0.02", "--out", out,
                "--drainage", "undrained", "--boundary", boundary, "--dt", str(FAST["dt"]), "--strain-rate", "0.02",
                "--log-every", "100", "--checkpoint-every", "700", "--friction-consolidation", "0.6",
                "--friction-shear", "0.5", "-q", "--set", "expansion_growth_steps=300",
                "--set", "expansion_relax_steps=200", "--set", "consolidation_max_steps=20000"]
        assert cli.main(args) == 0, capsys.readouterr().err
        s = json.loads(capsys.readouterr().out)
        assert s["undrained"]["max_abs_eps_v"] <= 1e-5
        same_run(ref, out)
