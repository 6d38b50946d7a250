"""Sphere clumps, the fast default vs the grid method (the previous default), side by side in one run: IoU and cost.

For every grain of two sets and every sphere count, the new default ``sphere_clump(method="optimized")`` (fast
method: one fine grid, compiled objective and L-BFGS loop) and the previous default ``method="optimized-grid"`` (grid
method) are run back to back (same grain, same seed, so both see the same machine load), for inscribed spheres (the
export default) and for free radii (``allow_protrusion=True``). Quality is measured by
:func:`morpho.clump.clump_quality` on an independent scrambled-Sobol set (seed ``10000 + i``; the clumps are built
with seed ``i``), the same metric and points as before. Times are per grain: wall clock and process CPU time (the
machine is shared; CPU time is less sensitive to the load), medians over the grains; the speedup is the ratio of the
medians measured in this run. The target of the fast method is 50 ms of CPU time per grain or less.

Grain sets: ``packing`` = the 8 random PSEs of the previous benchmark (paper packing ranges, seed 2024, 0.1 m
grains); ``triaxial`` = 8 PSEs of the paper's triaxial preset (Table 2 / Ottawa 20-30 sand sizes, seed 2025).

A batch timing clumps a 1000-grain library with :func:`morpho.clump.clump_library` (new method, inscribed, 10 spheres)
with 1 and 2 worker processes and checks that the clumps are identical.

Writes benchmarks/clump.json, benchmarks/clump.md and benchmarks/clump.png, with ``machine_calibration()``.
Usage: python scripts/bench_clump.py [--shapes 8] [--counts 10 20 50] [--points 17] [--batch 1000]
"""
import argparse
import json
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from morpho.clump import clump_library, clump_quality, sphere_clump  # noqa: E402
from morpho.library import GrainLibrary  # noqa: E402
from _common import machine, machine_calibration, write_json  # noqa: E402
from morpho.atomic import atomic_write_text  # noqa: E402

NEW, OLD = "optimized", "optimized-grid"
MODES = {"inscribed": False, "free": True}
SETS = {"packing": {"seed": 2024, "preset": "packing"}, "triaxial": {"seed": 2025, "preset": "triaxial"}}


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def _summary(recs):
    iou = np.array([r["iou"] for r in recs])
    verr = np.array([r["volume_error"] for r in recs])
    return {"iou_median": float(np.median(iou)), "iou_p10": float(np.percentile(iou, 10)),
            "iou_mean": float(np.mean(iou)), "iou_min": float(np.min(iou)),
            "volume_error_mean": float(np.mean(verr)),
            "max_protrusion_rel_max": float(max(r["max_protrusion_rel"] for r in recs)),
            "spheres_used_mean": float(np.mean([r["n_used"] for r in recs])),
            "spheres_used_min": int(min(r["n_used"] for r in recs)),
            "ms_wall_median": 1e3 * float(np.median([r["wall"] for r in recs])),
            "ms_cpu_median": 1e3 * float(np.median([r["cpu"] for r in recs])),
            "ms_wall_max": 1e3 * float(np.max([r["wall"] for r in recs]))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shapes", type=int, default=8, help="grains per set")
    ap.add_argument("--sets", nargs="+", default=list(SETS), choices=list(SETS))
    ap.add_argument("--counts", type=int, nargs="+", default=[10, 20, 50])
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    ap.add_argument("--points", type=int, default=17, help="log2 of the QMC points per IoU")
    ap.add_argument("--batch", type=int, default=1000, help="grains of the batch timing (0: skip)")
    ap.add_argument("--batch-spheres", type=int, default=10)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "benchmarks"))
    a = ap.parse_args(argv)
    calib_before = machine_calibration()
    sphere_clump(GrainLibrary.from_distribution(1, seed=0).shapes[0], 3)  # warm the lazy imports
    rows, per_grain = [], []
    for set_name in a.sets:
        lib = GrainLibrary.from_distribution(a.shapes, seed=SETS[set_name]["seed"], preset=SETS[set_name]["preset"])
        for mode in a.modes:
            for k in a.counts:
                recs = {NEW: [], OLD: []}
                for i, s in enumerate(lib.shapes):
                    for method in (NEW, OLD):  # back to back on the same grain
                        c, wall, cpu = _timed(lambda: sphere_clump(s, k, seed=i, method=method,
                                                                   allow_protrusion=MODES[mode]))
                        q = clump_quality(s, c, n_points=2 ** a.points, seed=10000 + i)
                        rec = {"set": set_name, "mode": mode, "n_spheres": k, "method": method, "grain": i,
                               "iou": q["iou"], "volume_error": q["volume_error"],
                               "max_protrusion_rel": q["max_protrusion_rel"], "n_used": len(c), "wall": wall,
                               "cpu": cpu}
                        recs[method].append(rec)
                        per_grain.append(rec)
                for method in (NEW, OLD):
                    rows.append({"set": set_name, "mode": mode, "n_spheres": k, "method": method,
                                 **_summary(recs[method])})
                new, old = rows[-2], rows[-1]
                for r in (new, old):
                    r["speedup_wall"] = old["ms_wall_median"] / new["ms_wall_median"]
                    r["speedup_cpu"] = old["ms_cpu_median"] / new["ms_cpu_median"]
                    r["delta_iou_median"] = new["iou_median"] - old["iou_median"]
                print(f"{set_name} {mode} k={k}: new IoU med {new['iou_median']:.4f} p10 {new['iou_p10']:.4f} "
                      f"{new['ms_wall_median']:.0f} ms | old {old['iou_median']:.4f} p10 {old['iou_p10']:.4f} "
                      f"{old['ms_wall_median']:.0f} ms | speedup {new['speedup_wall']:.1f}x wall "
                      f"{new['speedup_cpu']:.1f}x cpu", flush=True)
    batch = []
    if a.batch > 0:
        blib = GrainLibrary.from_distribution(a.batch, seed=7, preset="packing")
        results = {}
        for w in (1, 2):
            res, wall, cpu = _timed(lambda: clump_library(blib, n_spheres=a.batch_spheres, seed=0, workers=w))
            results[w] = res
            batch.append({"n_grains": a.batch, "n_spheres": a.batch_spheres, "mode": "inscribed", "method": NEW,
                          "workers": w, "seconds": wall, "grains_per_s": a.batch / wall})
            print(batch[-1], flush=True)
        same = all(x.centers.tobytes() == y.centers.tobytes() and x.radii.tobytes() == y.radii.tobytes()
                   for x, y in zip(results[1], results[2]))
        for b in batch:
            b["identical"] = same
    calib_after = machine_calibration()
    meta = {"machine": machine(), "platform": platform.platform(), "calibration_before": calib_before,
            "calibration_after": calib_after, "shapes_per_set": a.shapes,
            "sets": {k: SETS[k] for k in a.sets}, "qmc_points": 2 ** a.points,
            "quality_seed": "10000 + grain index (clumps built with seed = grain index)",
            "command": "python scripts/bench_clump.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    os.makedirs(a.out, exist_ok=True)
    write_json(os.path.join(a.out, "clump.json"), {"meta": meta, "rows": rows, "batch": batch, "grains": per_grain})
    cal = calib_before["calibration_s"], calib_after["calibration_s"]
    lines = ["# Sphere clumps: fast method vs the grid method (the previous default), one run, side by side", "",
             f"`{meta['command']}` on {meta['machine']['cpu']} ({meta['machine']['cores']} cores, shared with other "
             f"jobs), Python {meta['machine']['python']}, NumPy {meta['machine']['numpy']}. Machine calibration "
             f"(`scripts/_common.machine_calibration`): {cal[0]:.3f} s before, {cal[1]:.3f} s after the run.", "",
             f"Grains: `packing` = {a.shapes} random PSEs of the paper packing ranges (seed 2024, the grains of the "
             f"previous table); `triaxial` = {a.shapes} PSEs of the triaxial preset (Table 2, Ottawa 20-30 sand sizes, "
             "seed 2025). `new` = `sphere_clump(method=\"optimized\")` (the fast method, the default), `old` = "
             "`method=\"optimized-grid\"` (the grid method, the previous default), run back to back on every grain "
             "with the same seed. `inscribed` = spheres inside the PSE (the export default), `free` = "
             "`allow_protrusion=True`. "
             f"IoU by scrambled-Sobol QMC with {2 ** a.points} points on a set independent of the optimisation "
             "(`clump_quality(seed=10000 + i)`, clumps built with `seed=i`); median and 10th percentile over the "
             "grains. Times per grain are medians (wall clock and process CPU time); `speedup` = old median / new "
             "median in this run. Target of the fast method: 50 ms of CPU time per grain or less at the grid "
             "method's IoU.", "",
             "| set | mode | spheres | IoU median new / old | IoU p10 new / old | IoU mean new / old | "
             "used (mean) new / old | ms per grain new / old (wall) | CPU ms new / old | speedup wall / CPU |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for j in range(0, len(rows), 2):
        n, o = rows[j], rows[j + 1]
        lines.append(f"| {n['set']} | {n['mode']} | {n['n_spheres']} | {n['iou_median']:.4f} / {o['iou_median']:.4f} "
                     f"| {n['iou_p10']:.4f} / {o['iou_p10']:.4f} | {n['iou_mean']:.4f} / {o['iou_mean']:.4f} | "
                     f"{n['spheres_used_mean']:.1f} / {o['spheres_used_mean']:.1f} | "
                     f"{n['ms_wall_median']:.0f} / {o['ms_wall_median']:.0f} | "
                     f"{n['ms_cpu_median']:.0f} / {o['ms_cpu_median']:.0f} | "
                     f"{n['speedup_wall']:.1f}x / {n['speedup_cpu']:.1f}x |")
    lines += ["", "Union volume error (mean) and largest protrusion (% of the equivalent diameter):", "",
              "| set | mode | spheres | volume error new / old | max protrusion new / old |", "|---|---|---|---|---|"]
    for j in range(0, len(rows), 2):
        n, o = rows[j], rows[j + 1]
        lines.append(f"| {n['set']} | {n['mode']} | {n['n_spheres']} | {100 * n['volume_error_mean']:+.2f} % / "
                     f"{100 * o['volume_error_mean']:+.2f} % | {100 * n['max_protrusion_rel_max']:.2f} / "
                     f"{100 * o['max_protrusion_rel_max']:.2f} |")
    if batch:
        lines += ["", f"## Batch: {a.batch}-grain library (`clump_library`, new method, inscribed, "
                  f"{a.batch_spheres} spheres)", "", "| workers | seconds | grains/s | identical to 1 worker |",
                  "|---|---|---|---|"]
        for b in batch:
            lines.append(f"| {b['workers']} | {b['seconds']:.1f} | {b['grains_per_s']:.1f} | {b['identical']} |")
    atomic_write_text(os.path.join(a.out, "clump.md"), "\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    styles = {NEW: "-", OLD: "--"}
    for set_name in a.sets:
        for mode in a.modes:
            for method in (NEW, OLD):
                rr = [r for r in rows if r["set"] == set_name and r["mode"] == mode and r["method"] == method]
                kk = [r["n_spheres"] for r in rr]
                lab = f"{set_name} {mode} {'new' if method == NEW else 'old'}"
                ax[0].semilogx(kk, [r["iou_median"] for r in rr], "o" + styles[method], label=lab)
                ax[1].loglog(kk, [r["ms_cpu_median"] for r in rr], "o" + styles[method], label=lab)
    ax[1].axhline(50.0, color="k", lw=0.6)
    ax[0].set_xlabel("spheres per clump")
    ax[0].set_ylabel("IoU with the PSE (median over grains)")
    ax[1].set_xlabel("spheres per clump")
    ax[1].set_ylabel("build time per grain, median CPU [ms]")
    ax[0].legend(fontsize=6)
    fig.tight_layout()
    tmp = os.path.join(a.out, ".tmp_clump.png")
    fig.savefig(tmp, dpi=130)
    os.replace(tmp, os.path.join(a.out, "clump.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
