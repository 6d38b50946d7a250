"""scripts/bench_dense.py end to end on a tiny configuration: the table's columns, the ratios and speedups computed
from the measured shear timings of the runs' summary.json files, and the volume-equivalent sphere library."""
import json
import os
import sys

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "scripts"))

import bench_dense  # noqa: E402
from morpho.library import GrainLibrary  # noqa: E402
from morpho.mass import mass_properties_batch  # noqa: E402

TINY = ["--rows", "hostun_400", "--n", "12", "--strain", "0.001", "--strain-rate", "0.05", "--threads", "1",
        "--max-consolidation-steps", "100", "--set", "expansion_stages=1", "--set", "expansion_growth_steps=100",
        "--set", "expansion_relax_steps=50", "--set", "log_every=50", "--calibration-repeats", "1"]


@pytest.mark.skipif(not os.path.exists(os.path.join(bench_dense.SAND_ATLAS, "hostun-0000005.csv")),
                    reason="Sand Atlas tables not available")
def test_bench_dense_end_to_end(tmp_path):
    out, work = tmp_path / "out", tmp_path / "work"
    data = bench_dense.main(TINY + ["--out", str(out), "--work", str(work), "--note", "tiny test run"])
    saved = json.loads((out / "dense.json").read_text())
    assert saved["calibration"]["calibration_s"] > 0 and saved["calibration_end"]["calibration_s"] > 0
    assert [(e["row"], e["threads"]) for e in saved["results"]] == [("hostun_400", 1)]
    for e in saved["results"]:
        for kind in ("pse", "sphere"):
            r = e[kind]
            with open(os.path.join(work, "hostun_400", f"{kind}_t{e['threads']}", "summary.json")) as fh:
                s = json.load(fh)
            t = s["timing_this_call"]["shear"]
            # the figure is the run's own measurement: steps x grains / step-loop seconds
            assert r["particle_steps_per_s"] == pytest.approx(t["steps"] * 12 / t["run_s"], rel=1e-12)
            assert r["steps"] == t["steps"] > 0 and r["threads"] == e["threads"] and r["n"] == 12
        assert e["pse_over_sphere_cost"] == pytest.approx(
            e["sphere"]["particle_steps_per_s"] / e["pse"]["particle_steps_per_s"], rel=1e-12)
        assert e["pse"]["cpu_s"] > 0 and e["sphere"]["cpu_share"] > 0
        assert e["pse_over_sphere_cost_cpu"] == pytest.approx(
            e["pse_over_sphere_cost"] * e["pse"]["cpu_share"] / e["sphere"]["cpu_share"], rel=1e-12)
    assert saved["speedups"] == []
    one = saved["results"][0]
    assert data["results"][0]["pse_over_sphere_cost"] == saved["results"][0]["pse_over_sphere_cost"]

    md = (out / "dense.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| row | grains"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    for c in ("PSE particle-steps/s", "sphere particle-steps/s", "PSE / sphere cost", "before: cost", "threads"):
        assert c in cols
    body = [line for line in md.splitlines() if line.startswith("| Hostun")]
    assert len(body) == 1
    cells = [c.strip() for c in body[0].strip("|").split("|")]
    assert cells[cols.index("PSE / sphere cost")] == f"{one['pse_over_sphere_cost']:.2f}x"
    assert "tiny test run" in md
    # the table rewritten from the JSON alone is the same table
    (out / "dense.md").unlink()
    bench_dense.main(["--markdown-only", str(out / "dense.json"), "--out", str(out)])
    assert (out / "dense.md").read_text() == md


def test_speedups_from_measured_entries():
    def entry(row, threads, pse, sphere):
        return {"row": row, "threads": threads, "pse": {"particle_steps_per_s": pse},
                "sphere": {"particle_steps_per_s": sphere}}

    res = [entry("a", 1, 2.0e5, 1.0e6), entry("a", 2, 3.0e5, 1.7e6), entry("b", 2, 1.0, 1.0)]
    sp = bench_dense.speedups(res)
    assert [(r["row"], r["kind"]) for r in sp] == [("a", "pse"), ("a", "sphere")]    # b has no 1-thread run
    assert sp[0]["speedup"] == pytest.approx(1.5) and sp[1]["speedup"] == pytest.approx(1.7)


def test_sphere_library_is_volume_equivalent(tmp_path):
    rng = np.random.default_rng(3)
    rows = np.column_stack([rng.uniform(1e-4, 3e-4, (7, 6)), rng.uniform(0.5, 1.5, (7, 2))])
    src, dst = tmp_path / "pse.json", tmp_path / "sph.json"
    GrainLibrary(rows, density=2500.0).save(str(src))
    bench_dense.sphere_library(str(src), str(dst))
    sph = GrainLibrary.load(str(dst))
    assert sph.density == 2500.0
    assert np.all(sph.params[:, 6:] == 1.0)
    assert np.all(sph.params[:, :6] == sph.params[:, :1])
    v_pse = mass_properties_batch(rows, 1.0)["volume"]
    v_sph = 4.0 / 3.0 * np.pi * sph.params[:, 0] ** 3
    np.testing.assert_allclose(v_sph, v_pse, rtol=1e-6)


def test_bad_arguments():
    with pytest.raises(SystemExit):
        bench_dense.parse_args(["--rows", "nonesuch"])
    with pytest.raises(SystemExit):
        bench_dense.parse_args(["--strain", "0"])


def test_merge_keeps_the_rows_not_rerun(tmp_path, monkeypatch):
    """--merge: a run of one row keeps the other rows of OUT/dense.json with the build and calibration they were
    measured with; the re-run row replaces its old entries."""
    def entry(row, threads, pse, commit=None):
        e = {"row": row, "label": row, "n": 10, "boundary": "walls", "threads": threads,
             "pse_over_sphere_cost": 2.0, "pse_over_sphere_cost_cpu": 2.0}
        for kind, rate in (("pse", pse), ("sphere", 2 * pse)):
            e[kind] = {"particle_steps_per_s": rate, "steps": 5, "coordination": 4.0, "cpu_share": 1.0,
                       "load_before": 0.1}
        if commit:
            e["commit"] = commit
        return e

    old = {"commit": "old1234", "calibration": {"calibration_s": 0.3}, "note": "old note",
           "results": [entry("hostun_400", 1, 10.0), entry("ottawa_500", 1, 20.0)]}
    (tmp_path / "dense.json").write_text(json.dumps(old))
    monkeypatch.setattr(bench_dense, "run_row", lambda name, args, log=print: [entry(name, 1, 99.0)])
    monkeypatch.setattr(bench_dense, "machine_calibration", lambda repeats=7: {"calibration_s": 0.2})
    monkeypatch.setattr(bench_dense, "_commit", lambda: "new5678")
    data = bench_dense.main(["--rows", "ottawa_500", "--threads", "1", "--merge", "--out", str(tmp_path),
                             "--work", str(tmp_path / "w")])
    rows = {(e["row"], e["threads"]): e for e in data["results"]}
    assert set(rows) == {("hostun_400", 1), ("ottawa_500", 1)}
    assert rows[("hostun_400", 1)]["pse"]["particle_steps_per_s"] == 10.0
    assert rows[("hostun_400", 1)]["commit"] == "old1234" and rows[("hostun_400", 1)]["calibration_s"] == 0.3
    assert rows[("ottawa_500", 1)]["pse"]["particle_steps_per_s"] == 99.0
    assert rows[("ottawa_500", 1)]["commit"] == "new5678"
    md = (tmp_path / "dense.md").read_text()
    assert "old1234 (0.300)" in md and "new5678 (0.200)" in md and "old note" in md
    # without --merge the file holds the new rows only
    data = bench_dense.main(["--rows", "ottawa_500", "--threads", "1", "--out", str(tmp_path),
                             "--work", str(tmp_path / "w")])
    assert [e["row"] for e in data["results"]] == ["ottawa_500"]
