"""scripts/bench_accuracy_shear.py end to end on a tiny specimen: one consolidated state sheared on each preset,
the repeats of a preset on the same bits, the costs and differences computed against the precise run."""
import json
import os
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "scripts"))

import bench_accuracy_shear as bas  # noqa: E402


@pytest.mark.skipif(not os.path.exists(os.path.join(bas.SAND_ATLAS, "ottawa-0000009.csv")),
                    reason="Sand Atlas tables not available (../shared/data/sand_atlas)")
def test_bench_accuracy_shear_end_to_end(tmp_path, monkeypatch):
    monkeypatch.setattr(bas, "machine_calibration",
                        lambda: {"calibration_s": 1.0, "calibration_runs_s": [1.0], "calibration_workload": "test"})
    stem = str(tmp_path / "acc")
    assert bas.main(["--n", "24", "--strain", "0.001", "--repeats", "2", "--out", stem]) == 0
    out = json.loads(open(stem + ".json").read())
    rows = {r["accuracy"]: r for r in out["rows"]}
    assert sorted(rows) == ["balanced", "fast", "precise"]
    assert rows["precise"]["cost_vs_precise"] == 1.0 and rows["precise"]["peak_diff_vs_precise"] == 0.0
    for r in rows.values():
        assert r["same_bits_across_repeats"] is True and len(r["runs"]) == 2
        assert r["runs"][0]["steps"] == r["runs"][1]["steps"] > 0
        assert r["support_calls_per_eval"] is None or r["support_calls_per_eval"] >= 1.0
    # a looser preset never takes more support calls per evaluation than the precise one
    if rows["precise"]["support_calls_per_eval"] is not None:
        assert rows["fast"]["support_calls_per_eval"] <= rows["precise"]["support_calls_per_eval"]
    assert os.path.exists(stem + ".png") and "time / precise" in open(stem + ".md").read()
