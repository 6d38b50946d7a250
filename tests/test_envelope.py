"""dem.geomech.envelope: the fits against constructed data (known phi, c, M, lambda, Gamma), a real series of three
small specimens (resumable: a rerun steps nothing), workers=2 and a Dask LocalCluster equal to the serial runs bit
for bit, the CLI's --confining list, bad input."""
import json
import math
import os
import sys

import numpy as np
import pytest

from dem import cli
from dem.geomech.envelope import (envelope_from_runs, fit_critical_state_line, fit_envelope, fit_mohr_coulomb,
                                  parse_stresses, read_run, run_series, series_folder)
from dem.geomech.config import TriaxialConfig

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from test_triaxial import FAST, _spheres  # noqa: E402

STRESSES = [50e3, 100e3, 200e3]
SMALL = dict(FAST, strain=0.006, expansion_growth_steps=200, expansion_relax_steps=100)


def _mc_sigma1(s3, phi_deg, c):
    k = math.tan(math.radians(45 + phi_deg / 2))
    return s3 * k * k + 2 * c * k


def _pq(s1, s3):
    return (s1 + 2 * s3) / 3, s1 - s3


# ------------------------------------------------------------------------------------------ constructed data
def test_mohr_coulomb_recovers_phi_and_c():
    s3 = np.array([50e3, 100e3, 200e3, 400e3])
    fit = fit_mohr_coulomb(_mc_sigma1(s3, 32.0, 15e3), s3)
    assert fit["phi_deg"] == pytest.approx(32.0, abs=1e-9)
    assert fit["cohesion_pa"] == pytest.approx(15e3, rel=1e-9)
    assert fit["residual_pa"] < 1e-6
    # cohesionless fit of cohesionless circles, one circle is enough
    one = fit_mohr_coulomb(_mc_sigma1(s3[:1], 28.0, 0.0), s3[:1], cohesion=False)
    assert one["phi_deg"] == pytest.approx(28.0, abs=1e-9) and one["cohesion_pa"] == 0.0


def test_mohr_coulomb_residual_is_the_circle_gap():
    s3 = np.array([50e3, 100e3, 200e3])
    s1 = _mc_sigma1(s3, 30.0, 0.0)
    s1 = s1 + 2 * np.array([+1.0, -2.0, +1.0]) * 1e3       # circles off a common tangent
    fit = fit_mohr_coulomb(s1, s3)
    s, t = (s1 + s3) / 2, (s1 - s3) / 2
    a = math.sin(math.radians(fit["phi_deg"]))
    b = fit["cohesion_pa"] * math.cos(math.radians(fit["phi_deg"]))
    np.testing.assert_allclose(fit["gaps_pa"], t - (a * s + b), rtol=0, atol=1e-6)
    assert abs(np.sum(fit["gaps_pa"])) < 1e-6               # least squares with an intercept: gaps sum to 0
    assert fit["residual_pa"] == pytest.approx(np.sqrt(np.mean(fit["gaps_pa"] ** 2)), rel=1e-12)
    assert fit["residual_pa"] > 100.0


def test_critical_state_line_recovers_m_lambda_gamma():
    p = np.array([60e3, 120e3, 250e3, 500e3])
    m, lam, gam = 1.25, 0.03, 0.85
    e = gam - lam * np.log(p / 1e3)
    fit = fit_critical_state_line(p, m * p, e)
    assert fit["M"] == pytest.approx(m, rel=1e-12)
    assert fit["lambda"] == pytest.approx(lam, rel=1e-9)
    assert fit["Gamma"] == pytest.approx(gam, rel=1e-12)
    assert fit["M_residual_pa"] < 1e-6 and fit["csl_e_residual"] < 1e-12
    assert fit["phi_cs_from_M_deg"] == pytest.approx(math.degrees(math.asin(3 * m / (6 + m))), rel=1e-12)
    # another reference stress: the same line, Gamma moved along it
    f2 = fit_critical_state_line(p, m * p, e, p_ref=100e3)
    assert f2["Gamma"] == pytest.approx(gam - lam * math.log(100.0), rel=1e-9)
    # noise: the residuals are those of the fitted lines
    e2 = e + np.array([0.002, -0.002, -0.002, 0.002])
    q2 = m * p + np.array([1e3, -1e3, 0.0, 0.0])
    f3 = fit_critical_state_line(p, q2, e2)
    assert f3["csl_e_residual"] == pytest.approx(np.sqrt(np.mean(f3["e_residuals"] ** 2)), rel=1e-12)
    assert 1e-4 < f3["csl_e_residual"] <= 0.002 + 1e-12
    assert f3["M_residual_pa"] == pytest.approx(np.sqrt(np.mean((q2 - f3["M"] * p) ** 2)), rel=1e-12)


def test_fit_envelope_from_constructed_runs():
    s3 = np.array([50e3, 100e3, 200e3])
    pp, qp = _pq(_mc_sigma1(s3, 36.0, 5e3), s3)          # peak: phi 36, c 5 kPa
    pc, qc = _pq(_mc_sigma1(s3, 30.0, 0.0), s3)          # critical state: phi 30, no cohesion
    ec = 0.9 - 0.04 * np.log(pc / 1e3)
    runs = [dict(confining=float(s3[i]), peak_q=float(qp[i]), peak_p=float(pp[i]), cs_q=float(qc[i]),
                 cs_p=float(pc[i]), cs_e=float(ec[i])) for i in (2, 0, 1)]
    env = fit_envelope(runs)
    assert env["phi_peak_deg"] == pytest.approx(36.0, abs=1e-9)
    assert env["cohesion_pa"] == pytest.approx(5e3, rel=1e-7)
    assert env["phi_cs_deg"] == pytest.approx(30.0, abs=1e-9)
    assert abs(env["cohesion_cs_pa"]) < 1e-6
    # cohesionless phi_cs 30 deg in compression: M = 6 sin / (3 - sin) = 1.2 exactly
    assert env["M"] == pytest.approx(1.2, rel=1e-12)
    assert env["phi_cs_from_M_deg"] == pytest.approx(30.0, abs=1e-9)
    assert env["lambda"] == pytest.approx(0.04, rel=1e-9) and env["Gamma"] == pytest.approx(0.9, rel=1e-12)
    assert [r["confining"] for r in env["runs"]] == sorted(s3.tolist())
    assert env["n_runs"] == 3


@pytest.mark.parametrize("runs, match", [
    ([], "at least two"),
    ([dict(confining=1.0, peak_q=1.0, peak_p=1.0, cs_q=1.0, cs_p=1.0, cs_e=0.5)], "at least two"),
    ([dict(confining=1.0, peak_q=1.0, peak_p=1.0, cs_q=1.0, cs_p=1.0)] * 2, "cs_e"),
    ([dict(confining=1.0, peak_q=1.0, peak_p=1.0, cs_q=math.nan, cs_p=1.0, cs_e=0.5)] * 2, "not a finite"),
])
def test_fit_envelope_bad_input(runs, match):
    with pytest.raises(ValueError, match=match):
        fit_envelope(runs)


def test_bad_fit_input():
    with pytest.raises(ValueError, match="smaller"):
        fit_mohr_coulomb([1.0, 2.0], [2.0, 1.0])
    with pytest.raises(ValueError, match="same length"):
        fit_mohr_coulomb([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="positive"):
        fit_critical_state_line([-1.0, 2.0], [1.0, 1.0], [0.5, 0.4])
    with pytest.raises(ValueError, match="lambda is undefined"):
        fit_critical_state_line([1.0, 1.0], [1.0, 1.0], [0.5, 0.4])
    with pytest.raises(ValueError, match="p_ref"):
        fit_critical_state_line([1.0, 2.0], [1.0, 1.0], [0.5, 0.4], p_ref=0.0)


def test_parse_stresses_and_folders():
    assert parse_stresses("50e3, 100e3,200000") == [50e3, 100e3, 200e3]
    assert [series_folder(s) for s in (50e3, 1.5e6, 12345.5)] == ["p50000", "p1500000", "p12345.5"]
    for bad, match in (("50e3,,1", "empty"), ("50e3,abc", "not a stress"), ("50e3,-1", "positive"),
                       ("5e4,50e3", "twice"), ("", "empty")):
        with pytest.raises(ValueError, match=match):
            parse_stresses(bad)


# ------------------------------------------------------------------------------------------ real series
@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    p = tmp_path_factory.mktemp("lib") / "spheres.json"
    _spheres(60).save(p)
    return str(p)


@pytest.fixture(scope="module")
def serial(lib, tmp_path_factory):
    out = tmp_path_factory.mktemp("ser") / "series"
    env = run_series(lib, out, TriaxialConfig(n=60, **SMALL), STRESSES)
    return str(out), env


def _same_runs(a, b):
    from dem.state import read_checkpoint
    for s in STRESSES:
        da, db = os.path.join(a, series_folder(s)), os.path.join(b, series_folder(s))
        with open(os.path.join(da, "log.csv"), "rb") as fa, open(os.path.join(db, "log.csv"), "rb") as fb:
            assert fa.read() == fb.read(), s
        fa, fb = read_checkpoint(os.path.join(da, "final.npz")), read_checkpoint(os.path.join(db, "final.npz"))
        assert sorted(fa) == sorted(fb)
        for k in fa:
            np.testing.assert_array_equal(fa[k], fb[k], err_msg=f"{s} {k}")


def test_series_writes_envelope(serial):
    out, env = serial
    doc = json.loads(open(os.path.join(out, "envelope.json")).read())
    for k in ("phi_peak_deg", "phi_cs_deg", "cohesion_pa", "M", "lambda", "Gamma", "runs"):
        assert k in doc
    assert [r["confining"] for r in doc["runs"]] == STRESSES
    assert [r["dir"] for r in doc["runs"]] == ["p50000", "p100000", "p200000"]
    for r in doc["runs"]:
        for k in ("peak_q", "peak_p", "cs_q", "cs_p", "cs_e"):
            assert isinstance(r[k], float)
        assert r["peak_q"] / r["peak_p"] >= r["cs_q"] / r["cs_p"] - 1e-12 or r["cs_rows"] >= 1
        # each run is an ordinary triaxial folder
        assert json.loads(open(os.path.join(out, r["dir"], "summary.json")).read())["status"] == "complete"
    # the envelope is the fit of the runs read back from their folders
    again = envelope_from_runs([os.path.join(out, r["dir"]) for r in doc["runs"]])
    assert again["M"] == doc["M"] and again["phi_peak_deg"] == doc["phi_peak_deg"]
    assert fit_envelope(doc["runs"])["lambda"] == doc["lambda"]
    # more stress, more strength; denser at critical state
    q = [r["cs_q"] for r in doc["runs"]]
    e = [r["cs_e"] for r in doc["runs"]]
    assert q == sorted(q) and e == sorted(e, reverse=True)
    assert doc["phi_peak_residual_pa"] >= 0 and doc["csl_e_residual"] >= 0
    assert os.path.getsize(os.path.join(out, "envelope.png")) > 10000


def test_critical_state_window(serial):
    out, _ = serial
    d = os.path.join(out, "p100000")
    from dem.geomech.logs import read_log
    log = read_log(os.path.join(d, "log.csv"))
    sh = log["stage"] == "shear"
    ez, q = log["eps_z"][sh], log["q"][sh]
    r = read_run(d, cs_fraction=0.5)
    w = ez >= ez[-1] - 0.5 * (ez[-1] - ez[0])
    assert r["cs_rows"] == np.count_nonzero(w) and 1 < r["cs_rows"] < len(ez)
    assert r["cs_q"] == pytest.approx(np.mean(q[w]), rel=1e-12)
    assert r["cs_q_std"] == pytest.approx(np.std(q[w]), rel=1e-12)
    assert r["peak_q"] == q[np.argmax(q / log["p"][sh])]
    with pytest.raises(ValueError, match="cs_fraction"):
        read_run(d, cs_fraction=0.0)


def test_series_rerun_steps_nothing(serial, lib):
    out, env = serial
    mt = {s: os.path.getmtime(os.path.join(out, series_folder(s), "final.npz")) for s in STRESSES}
    env2 = run_series(lib, out, TriaxialConfig(n=60, **SMALL), STRESSES)
    for name, s in env2["summaries"].items():
        assert s["timing_this_call"] == {}, name           # no step of any stage was run again
    assert {s: os.path.getmtime(os.path.join(out, series_folder(s), "final.npz")) for s in STRESSES} == mt
    assert env2["M"] == env["M"] and env2["runs"] == env["runs"]


def test_workers_equal_serial(serial, lib, tmp_path):
    out, env = serial
    env2 = run_series(lib, tmp_path / "w2", TriaxialConfig(n=60, **SMALL), STRESSES, workers=2)
    _same_runs(out, str(tmp_path / "w2"))
    assert env2["runs"] == [dict(r) for r in env["runs"]]


def test_dask_local_cluster(serial, lib, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    out, env = serial
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        env2 = run_series(lib, tmp_path / "dask", TriaxialConfig(n=60, **SMALL), STRESSES, scheduler=client)
    _same_runs(out, str(tmp_path / "dask"))
    assert env2["phi_cs_deg"] == env["phi_cs_deg"]


def test_series_failure_named(lib, tmp_path):
    # a run that cannot consolidate (step cap far too small): the series names it, the other runs are kept
    cfg = TriaxialConfig(n=60, **dict(SMALL, consolidation_max_steps=100))
    with pytest.raises(ValueError, match="series runs failed.*50000 Pa"):
        run_series(lib, tmp_path / "f", cfg, [50e3, 100e3])
    assert not os.path.exists(tmp_path / "f" / "envelope.json")


def test_run_series_bad_input(lib, tmp_path):
    cfg = TriaxialConfig(n=60, **SMALL)
    with pytest.raises(ValueError, match="at least two"):
        run_series(lib, tmp_path, cfg, [50e3])
    with pytest.raises(ValueError, match="workers"):
        run_series(lib, tmp_path, cfg, STRESSES, workers=0)
    with pytest.raises(TypeError, match="TriaxialConfig"):
        run_series(lib, tmp_path, {"n": 60}, STRESSES)
    with pytest.raises(ValueError, match="twice"):
        run_series(lib, tmp_path, cfg, [50e3, 50e3])


def test_cli_series(serial, lib, tmp_path, capsys):
    out, env = serial
    args = ["triaxial", "--library", lib, "--n", "60", "--confining", "50e3,100e3,200e3", "--out", str(out), "-q"]
    for k, v in SMALL.items():
        if k in ("dt", "strain", "strain_rate", "log_every", "checkpoint_every"):
            args += [f"--{k.replace('_', '-')}", str(v)]
        else:
            args += ["--set", f"{k}={v}"]
    assert cli.main(args) == 0          # the series made above: resumed, nothing to run
    printed = json.loads(capsys.readouterr().out)
    assert printed["M"] == env["M"] and [r["dir"] for r in printed["runs"]] == ["p50000", "p100000", "p200000"]
    capsys.readouterr()
    assert cli.main(args[:5] + ["--confining", "50e3", "--strain", "0.01", "--workers", "2", "--out",
                                str(tmp_path / "x"), "-q"]) == 2
    assert "two or more stresses" in capsys.readouterr().err and not os.path.exists(tmp_path / "x")
    with pytest.raises(SystemExit):
        cli.main(args[:5] + ["--confining", "50e3,abc", "--strain", "0.01", "--out", str(tmp_path / "y")])
    assert cli.main(args[:5] + ["--confining", "50e3,0", "--strain", "0.01", "--out", str(tmp_path / "z"),
                                "-q"]) == 2
    assert "positive" in capsys.readouterr().err
