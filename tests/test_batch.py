"""Tests of morpho.batch and the ``morpho fit`` CLI module."""
import argparse
import json

import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho import _cli_fit
from morpho.batch import FORMAT, fit_batch, load_results
from morpho.io import write_mesh, write_points


def _clouds(n=4, pts=400):
    out = []
    for k in range(n):
        s = PolySuperellipsoid.from_elongation_eccentricity([1.0 + 0.2 * k, 0.8, 0.6], [0.4, 0.5, 0.6], 0.8, 1.2)
        out.append(s.sample_surface(pts, seed=k) + k)
    return out


def test_sequential_batch_reports_failures_and_writes_document(tmp_path):
    items = _clouds(3) + [np.full((30, 3), np.nan), {"points": np.zeros((5, 3)), "grain_id": "tiny"}]
    out = tmp_path / "g.json"
    doc = fit_batch(items, preset="fast", output=out)
    assert doc["format"] == FORMAT and doc["version"] == 1
    assert [g["grain_id"] for g in doc["grains"]] == [0, 1, 2]
    assert {f["grain_id"] for f in doc["failures"]} == {3, "tiny"}
    assert all("ValueError" in f["error"] for f in doc["failures"])
    s = doc["summary"]
    assert s["n_total"] == 5 and s["n_fitted"] == 3 and s["n_failed"] == 2
    on_disk = json.loads(out.read_text())
    assert on_disk["grains"] == json.loads(json.dumps(doc["grains"]))
    assert not (tmp_path / "g.json.partial.jsonl").exists()
    results, _ = load_results(out)
    assert len(results) == 3 and results[0].shape.volume > 0


def test_non_converged_counted_in_summary():
    doc = fit_batch(_clouds(2), preset="fast", max_iterations=1, starts=1)
    assert doc["summary"]["n_not_converged"] == 2
    assert doc["summary"]["not_converged"] == [0, 1]


def _interrupt_after(monkeypatch, n):
    """Make the batch die (like a kill) after ``n`` grains were written to the partial file."""
    import morpho.batch as B
    real = B._executor_iter

    def dying(*a, **k):
        for i, rec in enumerate(real(*a, **k)):
            if i == n:
                raise KeyboardInterrupt
            yield rec
    monkeypatch.setattr(B, "_executor_iter", dying)
    return lambda: monkeypatch.setattr(B, "_executor_iter", real)


def test_interrupted_batch_resumes(tmp_path, monkeypatch):
    items = _clouds(4)
    out = tmp_path / "g.json"
    restore = _interrupt_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        fit_batch(items, preset="fast", output=out)
    restore()
    partial = tmp_path / "g.json.partial.jsonl"
    lines = partial.read_text().splitlines()
    assert len(lines) == 3 and json.loads(lines[0])["format"] == "morpho-fit-partial"
    first = [json.loads(x) for x in lines[1:]]
    with open(partial, "a") as fh:
        fh.write('{"status": "ok", "grain_id": 2, "resu')  # a line cut by the interruption
    doc = fit_batch(items, preset="fast", output=out)
    assert doc["summary"]["n_resumed"] == 2
    assert [g["grain_id"] for g in doc["grains"]] == [0, 1, 2, 3]
    assert doc["grains"][0]["time"] == first[0]["result"]["time"]  # not refitted
    assert not partial.exists()


def test_resume_with_other_settings_or_inputs_is_refused(tmp_path, monkeypatch):
    # issue 13 item 2: before, a resumed run silently mixed grains of two settings
    items = _clouds(3)
    out = tmp_path / "g.json"
    restore = _interrupt_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        fit_batch(items, preset="fast", output=out, settings={"voxel_size": 1.0})
    restore()
    with pytest.raises(ValueError, match=r'voxel_size: 1\.0 in the partial file, 2\.0 now.*--no-resume'):
        fit_batch(items, preset="fast", output=out, settings={"voxel_size": 2.0})
    with pytest.raises(ValueError, match=r'preset: "fast" in the partial file, "balanced" now'):
        fit_batch(items, preset="balanced", output=out, settings={"voxel_size": 1.0})
    with pytest.raises(ValueError, match=r"fit_options.cost"):
        fit_batch(items, preset="fast", output=out, settings={"voxel_size": 1.0}, cost="radial")
    moved = [items[0] * 1.01] + items[1:]
    with pytest.raises(ValueError, match=r"input of 1 grain\(s\) changed.*0 \(points or options differ\)"):
        fit_batch(moved, preset="fast", output=out, settings={"voxel_size": 1.0})
    assert (tmp_path / "g.json.partial.jsonl").exists()  # nothing was mixed or lost
    doc = fit_batch(items, preset="fast", output=out, settings={"voxel_size": 2.0}, resume=False)
    assert doc["summary"]["n_resumed"] == 0 and doc["summary"]["n_fitted"] == 3


def test_resume_checks_file_identity(tmp_path, monkeypatch):
    paths = []
    for k, c in enumerate(_clouds(2)):
        paths.append(str(tmp_path / f"c{k}.xyz"))
        write_points(paths[-1], c)
    out = tmp_path / "f.json"
    restore = _interrupt_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        fit_batch(paths, preset="fast", output=out)
    restore()
    done = json.loads((tmp_path / "f.json.partial.jsonl").read_text().splitlines()[1])["grain_id"]
    with open(done, "a") as fh:
        fh.write("0 0 0\n")
    with pytest.raises(ValueError, match=r"input of 1 grain\(s\) changed.*c[01]\.xyz \(size \d+ -> \d+ bytes\)"):
        fit_batch(paths, preset="fast", output=out)


def test_legacy_partial_without_settings_is_refused(tmp_path):
    out = tmp_path / "g.json"
    g = fit_batch(_clouds(1), preset="fast")["grains"][0]
    (tmp_path / "g.json.partial.jsonl").write_text(json.dumps({"status": "ok", "grain_id": 0, "result": g}) + "\n")
    with pytest.raises(ValueError, match="records no settings.*--no-resume"):
        fit_batch(_clouds(2), preset="fast", output=out)


@pytest.mark.parametrize("workers", [0, -2, 1.5])
def test_bad_worker_counts_rejected(workers):
    with pytest.raises((ValueError, TypeError), match="workers"):
        fit_batch(_clouds(1), workers=workers)


def test_cli_fit_refuses_bad_workers(tmp_path):
    write_points(tmp_path / "a.xyz", _clouds(1)[0])
    for w in ("0", "-2"):
        args = _parser().parse_args(["fit", str(tmp_path / "a.xyz"), "-o", str(tmp_path / "o.json"),
                                     "--workers", w])
        with pytest.raises(ValueError, match="--workers must be >= 1"):
            args.func(args)


def test_process_pool_matches_sequential():
    items = _clouds(3)
    a = fit_batch(items, preset="fast")
    b = fit_batch(items, preset="fast", workers=2)
    assert [g["grain_id"] for g in b["grains"]] == [0, 1, 2]
    for ga, gb in zip(a["grains"], b["grains"]):
        np.testing.assert_allclose(ga["shape"]["radii"], gb["shape"]["radii"], rtol=1e-9)


def test_dask_local_cluster():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        doc = fit_batch(_clouds(2) + [np.zeros((3, 3))], preset="fast", scheduler=client)
    assert doc["summary"]["n_fitted"] == 2 and doc["summary"]["n_failed"] == 1


def test_duplicate_ids_rejected():
    c = _clouds(1)[0]
    with pytest.raises(ValueError, match="duplicate"):
        fit_batch([{"points": c, "grain_id": "a"}, {"points": c, "grain_id": "a"}])


def _parser():
    p = argparse.ArgumentParser(prog="morpho")
    _cli_fit.register(p.add_subparsers(dest="command"))
    return p


def test_cli_fit_files_with_plots(tmp_path, capsys):
    s = PolySuperellipsoid((1.0, 0.6, 0.8, 0.9, 0.7, 0.4), 0.6, 1.3)
    write_points(tmp_path / "a.xyz", s.sample_surface(500, seed=0) * 1e3)
    write_mesh(tmp_path / "b.stl", s.mesh(16), units="mm")
    (tmp_path / "broken.xyz").write_text("1 2 3\n")
    out = tmp_path / "res" / "grains.json"
    args = _parser().parse_args(["fit", str(tmp_path / "a.xyz"), str(tmp_path / "b.stl"),
                                 str(tmp_path / "broken.xyz"), "-o", str(out), "--preset", "fast",
                                 "--units", "mm", "--plots", str(tmp_path / "plots"), "--no-progress"])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "fitted 2 of 3 grains (1 failed" in text
    doc = json.loads(out.read_text())
    stl = [g for g in doc["grains"] if g["grain_id"].endswith("b.stl")][0]
    assert stl["iou"] > 0.9  # a closed mesh is scored against itself
    xyz = [g for g in doc["grains"] if g["grain_id"].endswith("a.xyz")][0]
    assert max(xyz["shape"]["radii"]) == pytest.approx(1.0, rel=0.05)  # read in mm, fitted in metres
    assert (tmp_path / "plots" / "summary.png").stat().st_size > 1000
    assert len(list((tmp_path / "plots").glob("grain_*.png"))) == 2


def test_cli_fit_ct(tmp_path, repo_root):
    out = tmp_path / "ct.json"
    args = _parser().parse_args(["fit", str(repo_root / "data" / "synthetic_ct" / "volume.tif"), "--ct",
                                 "--voxel-size", "1e-5", "-o", str(out), "--preset", "fast", "--no-progress"])
    assert args.func(args) == 0
    doc = json.loads(out.read_text())
    truth = json.loads((repo_root / "data" / "synthetic_ct" / "truth.json").read_text())
    assert doc["summary"]["n_fitted"] == len(truth["grains"])
    args = _parser().parse_args(["fit", "x.tif", "--ct", "-o", str(out)])
    with pytest.raises(ValueError, match="voxel-size"):
        args.func(args)
