"""scripts/bench_threads_falling.py end to end on a tiny drop: the window checkpoint is made once and reused, both
thread counts run the same steps to the same bits, and the table's speedup and CPU growth are the ratios of the
recorded medians."""
import json
import os
import statistics
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "scripts"))

import bench_threads_falling  # noqa: E402


def test_bench_threads_falling_end_to_end(tmp_path, monkeypatch):
    monkeypatch.setattr(bench_threads_falling, "machine_calibration",
                        lambda: {"calibration_s": 1.0, "calibration_runs_s": [1.0], "calibration_workload": "test"})
    stem, cache = str(tmp_path / "tf"), str(tmp_path / "cache")
    args = ["--n", "40", "--windows", "400:30", "--repeats", "2", "--out", stem, "--cache", cache]
    assert bench_threads_falling.main(args) == 0
    assert os.listdir(cache) == ["pse_40_s0_step400.npz"]
    out = json.loads(open(stem + ".json").read())
    (row,) = out["rows"]
    assert (row["kind"], row["n"], row["start"], row["steps"]) == ("pse", 40, 400, 30)
    assert row["same_bits"] is True
    runs = row["runs"]
    assert [len(runs["1"]), len(runs["2"])] == [2, 2]
    w1 = statistics.median(r["wall_s"] for r in runs["1"])
    w2 = statistics.median(r["wall_s"] for r in runs["2"])
    assert row["speedup"] == pytest.approx(w1 / w2)
    assert row["particle_steps_per_s_1"] == pytest.approx(40 * 30 / w1)
    md = open(stem + ".md").read()
    assert f"**{row['speedup']:.2f}x**" in md and "--windows 400:30" in md
    # a second run reuses the checkpoint (the drop is not run again)
    mtime = os.path.getmtime(os.path.join(cache, "pse_40_s0_step400.npz"))
    assert bench_threads_falling.main(args) == 0
    assert os.path.getmtime(os.path.join(cache, "pse_40_s0_step400.npz")) == mtime


def test_bench_threads_falling_refuses_bad_windows(tmp_path, capsys):
    with pytest.raises(SystemExit):
        bench_threads_falling.main(["--windows", "9000", "--out", str(tmp_path / "x")])
    assert "START:STEPS" in capsys.readouterr().err
