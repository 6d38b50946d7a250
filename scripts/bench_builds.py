"""Step cost of this build side by side with a baseline build, and its thread scaling, in one run.

Each measurement is :func:`bench_dem.measure` (a settled packing restarted from its checkpoint, 20 untimed steps,
then timed steps) run in a fresh subprocess whose ``PYTHONPATH`` points at the build under test; the repeats of
all configurations are interleaved so that the machine's load drifts alike over them, and medians are compared.

Usage::

    python scripts/bench_builds.py --baseline /path/to/old/tree [--sizes 500 5000] [--threads 1 2] [--repeats 5]

``--baseline`` is a source tree with its extensions built in place (e.g. a ``git worktree`` of an older commit).
Writes ``benchmarks/dem_builds.json`` and ``benchmarks/dem_builds.md`` and refreshes the section
"Threads and builds" of ``benchmarks/dem.md``.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, HERE)

from _common import machine_calibration  # noqa: E402
from morpho._atomic import atomic_write_text  # noqa: E402

SECTION = "## Threads and builds (`scripts/bench_builds.py`)"


def run_one(tree, kind, n, steps, threads):
    code = ("import sys, json; import dem, morpho; sys.path.insert(0, %r); import bench_dem; "
            "r = bench_dem.measure(%r, %d, %d, threads=%d); "
            "print('RESULT ' + json.dumps({'us': r['us_per_particle_step'], 'wall_s': r['wall_s'], "
            "'split': r['split'], 'file': dem.__file__}))" % (HERE, kind, n, steps, threads))
    env = dict(os.environ, PYTHONPATH=tree, OMP_NUM_THREADS=str(threads))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tree,
                         timeout=3600)
    if out.returncode != 0:
        raise RuntimeError(f"measurement failed in {tree}: {out.stderr[-2000:]}")
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    res = json.loads(line[7:])
    if not res["file"].startswith(os.path.abspath(tree)):
        raise RuntimeError(f"the subprocess imported dem from {res['file']}, not from {tree}")
    return res


def _cpu_pressure_us():
    """Total microseconds some task waited for a CPU (Linux PSI), or None where it is not available."""
    try:
        with open("/proc/pressure/cpu") as fh:
            for line in fh:
                if line.startswith("some"):
                    return float(line.split("total=")[1])
    except (OSError, IndexError, ValueError):
        return None
    return None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True, help="source tree of the baseline build (extensions built)")
    ap.add_argument("--baseline-label", default=None)
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 5000])
    ap.add_argument("--kinds", nargs="+", default=["sphere", "pse"])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=200, help="timed steps of PSE runs (spheres 4x)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks"))
    args = ap.parse_args(argv)
    base = os.path.abspath(args.baseline)
    label = args.baseline_label or subprocess.run(["git", "-C", base, "rev-parse", "--short", "HEAD"],
                                                  capture_output=True, text=True).stdout.strip() or base
    head = subprocess.run(["git", "-C", REPO, "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    psi0 = _cpu_pressure_us()
    calib0 = machine_calibration()["calibration_s"]
    combos = [("new", REPO, t) for t in args.threads] + [("baseline", base, t) for t in args.threads]
    runs = {}
    t0 = time.time()
    for rep in range(args.repeats):
        for n in args.sizes:
            for kind in args.kinds:
                steps = args.steps if kind == "pse" else 4 * args.steps
                for name, tree, thr in combos:
                    r = run_one(tree, kind, n, steps, thr)
                    runs.setdefault(f"{name}|{kind}|{n}|{thr}", []).append(r["us"])
                    print(json.dumps({"rep": rep, "build": name, "kind": kind, "n": n, "threads": thr,
                                      "us_per_particle_step": r["us"]}), flush=True)
    calib1 = machine_calibration()["calibration_s"]
    psi1 = _cpu_pressure_us()
    med = {k: statistics.median(v) for k, v in runs.items()}
    best = {k: min(v) for k, v in runs.items()}
    rows = []
    for n in args.sizes:
        for kind in args.kinds:
            for thr in args.threads:
                new = med[f"new|{kind}|{n}|{thr}"]
                old = med[f"baseline|{kind}|{n}|{thr}"]
                one = med[f"new|{kind}|{n}|{args.threads[0]}"]
                one_old = med[f"baseline|{kind}|{n}|{args.threads[0]}"]
                bnew = best[f"new|{kind}|{n}|{thr}"]
                bold = best[f"baseline|{kind}|{n}|{thr}"]
                rows.append({"n": n, "kind": kind, "threads": thr, "new_us": new, "baseline_us": old,
                             "new_over_baseline": new / old, "speedup_new": one / new,
                             "speedup_baseline": one_old / old,
                             "best_new_us": bnew, "best_baseline_us": bold,
                             "best_speedup_new": best[f"new|{kind}|{n}|{args.threads[0]}"] / bnew,
                             "best_speedup_baseline": best[f"baseline|{kind}|{n}|{args.threads[0]}"] / bold})
    out = {"head": head, "baseline": label, "repeats": args.repeats, "steps": args.steps, "rows": rows,
           "runs": runs, "calibration_s": [calib0, calib1], "wall_s": time.time() - t0, "cores": os.cpu_count()}
    pressure = None
    if psi0 is not None and psi1 is not None:
        pressure = (psi1 - psi0) / (1e6 * out["wall_s"])
    out["cpu_pressure_some"] = pressure
    os.makedirs(args.out, exist_ok=True)
    atomic_write_text(os.path.join(args.out, "dem_builds.json"), json.dumps(out, indent=1))
    md = [SECTION, "",
          f"This build ({head}) against the baseline build {label}, run side by side: every repeat of every "
          f"configuration in a fresh process, interleaved, median of {args.repeats}; settled packings of "
          f"`scripts/bench_dem.py` ({args.steps} timed PSE steps, {4 * args.steps} sphere steps after 20 untimed); "
          f"{os.cpu_count()} cores, shared machine (calibration workload {calib0:.3f} s before, {calib1:.3f} s after; "
          "`scripts/_common.machine_calibration`). Speedup = 1-thread time / n-thread time of the same build, of the "
          "medians and of the best (fastest) repeats. "
          + ("" if pressure is None else
             f"CPU pressure during the run (`/proc/pressure/cpu`, share of time some task waited for a CPU): "
             f"{100 * pressure:.0f}%; other jobs on the machine slow the 2-thread runs most (a step waits for "
             "its slower thread). "), "",
          "| grains | kind | threads | this build (us / particle-step) | baseline | this / baseline | "
          "speedup (this) | speedup (baseline) | best of runs: this / baseline (us) | speedup of best: this / "
          "baseline |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['n']} | {r['kind']} | {r['threads']} | {r['new_us']:.3g} | {r['baseline_us']:.3g} | "
                  f"{r['new_over_baseline']:.3f} | {r['speedup_new']:.2f}x | {r['speedup_baseline']:.2f}x | "
                  f"{r['best_new_us']:.3g} / {r['best_baseline_us']:.3g} | {r['best_speedup_new']:.2f}x / "
                  f"{r['best_speedup_baseline']:.2f}x |")
    md.append("")
    text = "\n".join(md)
    atomic_write_text(os.path.join(args.out, "dem_builds.md"), "# DEM builds side by side\n\n" + text[len(SECTION):])
    dem_md = os.path.join(args.out, "dem.md")
    if os.path.exists(dem_md):
        with open(dem_md) as fh:
            cur = fh.read()
        if SECTION in cur:
            start = cur.index(SECTION)
            nxt = cur.find("\n## ", start + len(SECTION))
            cur = cur[:start] + text + (cur[nxt + 1:] if nxt >= 0 else "")
        else:
            cur = cur.rstrip("\n") + "\n\n" + text
        atomic_write_text(dem_md, cur)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
