"""scripts/triaxial_target_e.py --collect: shapes run in other processes merged into one table and one set of
figures, each run's files kept beside them (also when its run folder is gone)."""
import json
import os
import sys

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "scripts"))

import triaxial_target_e  # noqa: E402
from dem.geomech.logs import LOG_COLUMNS  # noqa: E402


def _run_files(folder, peak):
    os.makedirs(folder, exist_ok=True)
    rows = [",".join(LOG_COLUMNS)]
    for k, ez in enumerate(np.linspace(0.0, 0.4, 9)):
        vals = {c: 1.0 for c in LOG_COLUMNS}
        vals.update(stage="shear", step=100 * k, eps_z=ez, p=1e5, q=1e5 * peak * (1 - 0.2 * ez), eps_v=-0.1 * ez)
        rows.append(",".join(str(vals[c]) for c in LOG_COLUMNS))
    with open(os.path.join(folder, "log.csv"), "w") as fh:
        fh.write("\n".join(rows) + "\n")
    for name in ("summary.json", "density.json"):
        with open(os.path.join(folder, name), "w") as fh:
            json.dump({"file": name}, fh)


def _result(shape, folder, threads, achieved):
    return {"shape": shape, "target": triaxial_target_e.PAPER_E[shape], "folder": os.path.relpath(folder, REPO),
            "status": "complete", "threads": threads, "achieved": achieved, "friction": 0.01, "iterations": 3,
            "e_min": 0.45, "e_max": 0.95, "coordination": 8.0, "peak_q_over_p": 1.3, "peak_eps_z": 0.07,
            "final_q_over_p": 1.1, "final_eps_v": -0.1, "max_eps_v": 0.003, "softens": True, "dilates": True,
            "wall_s": 10.0, "trials": [[0.0, 0.45], [1.0, 0.95]]}


def test_collect_merges_runs_of_other_processes(tmp_path):
    # shape A: its run folder exists; shape B: its folder is gone, its files sit beside its results.json
    run_a = tmp_path / "work" / "ellipsoid_run"
    _run_files(str(run_a), 1.1)
    b_dir = tmp_path / "kept_b"
    _run_files(str(b_dir), 1.3)
    for path, shape, folder, threads in ((tmp_path / "a.json", "ellipsoid", run_a, 1),
                                         (b_dir / "results.json", "pse", tmp_path / "gone", 2)):
        path.write_text(json.dumps({"meta": {"threads": threads},
                                    "results": {shape: _result(shape, str(folder), threads, 0.58)}}))
    out = tmp_path / "out"
    triaxial_target_e.main(["--n", "10", "--strain", "0.4", "--out", str(out),
                            "--collect", str(tmp_path / "a.json"), str(b_dir / "results.json")])
    saved = json.loads((out / "results.json").read_text())
    assert set(saved["results"]) == {"ellipsoid", "pse"}
    for shape in ("ellipsoid", "pse"):
        r = saved["results"][shape]
        assert os.path.normpath(os.path.join(REPO, r["folder"])) == os.path.normpath(str(out / shape))
        for name in ("log.csv", "summary.json", "density.json"):
            assert (out / shape / name).is_file()
    assert saved["results"]["pse"]["threads"] == 2 and saved["results"]["ellipsoid"]["threads"] == 1
    for fig in ("triaxial_fig24_stress_ratio.png", "triaxial_fig25_volumetric.png", "triaxial_fig26_fabric.png"):
        assert (out / fig).stat().st_size > 1000
    md = (out / "README.md").read_text()
    assert "| ellipsoid |" in md and "| pse |" in md
    # collecting again from OUT alone keeps both shapes (their files are now in OUT)
    triaxial_target_e.main(["--n", "10", "--strain", "0.4", "--out", str(out), "--collect"])
    assert set(json.loads((out / "results.json").read_text())["results"]) == {"ellipsoid", "pse"}
