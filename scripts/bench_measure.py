"""Benchmark of dem.measure: the cost of ``measure(sim)`` against the cost of one time step, side by side.

Loads the settled 5000-PSE packing of ``scripts/bench_dem.py`` (``build/bench_dem/pse_5000_s0_tile2x5.npz``; that
script writes it), then alternates, ``--repeats`` times: a run of ``--steps`` steps (cost per step), one
``dem.measure.measure(sim)``, the compiled sums alone (``Engine.measure_sums``) and the NumPy reference of the stress
sum (``dem._measure_ref.stress_sum`` from ``sim.contacts()``). Medians of each; the ratio measure / step is taken
from the same run (shared, noisy machine). Writes ``benchmarks/measure.json`` and ``benchmarks/measure.md``.

Usage::

    python scripts/bench_measure.py [--checkpoint PATH] [--repeats 21] [--steps 10] [--threads 1]
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import BENCH, ROOT, machine, machine_calibration, md_table, write_json, atomic_write_text  # noqa: E402

DEFAULT = ROOT / "build" / "bench_dem" / "pse_5000_s0_tile2x5.npz"


def _volume(sim):
    """Volume for the stress of the benchmark packing: the box if it is closed, else the bounding box of the
    grains (the tiled gravity packing has an open top; the cost does not depend on it)."""
    from dem.measure import specimen_volume
    try:
        return specimen_volume(sim), "box"
    except ValueError:
        x = sim.positions
        r = sim.bounding_radii[:, None]
        return float(np.prod((x + r).max(axis=0) - (x - r).min(axis=0))), "bounding box of the grains"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(DEFAULT))
    ap.add_argument("--repeats", type=int, default=21)
    ap.add_argument("--steps", type=int, default=10, help="steps per timed run (cost per step = time / steps)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=str(BENCH))
    args = ap.parse_args(argv)

    import dem
    from dem import _measure_ref as ref
    from dem.measure import measure

    if not os.path.exists(args.checkpoint):
        raise SystemExit(f"no checkpoint {args.checkpoint}: run scripts/bench_dem.py --settle-only first")
    cal = machine_calibration()
    sim = dem.Simulation.load_checkpoint(args.checkpoint)
    sim.threads = args.threads
    sim._ensure_engine().set_threads(args.threads)
    vol, vol_source = _volume(sim)
    sim.run(20, progress=False)            # warm up (first list build, caches)
    eng = sim._ensure_engine()
    m = measure(sim, volume=vol)
    runs = {"step": [], "measure": [], "measure_sums": [], "numpy_stress_sum": []}
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        sim.run(args.steps, progress=False)
        runs["step"].append((time.perf_counter() - t0) / args.steps)
        t0 = time.perf_counter()
        m = measure(sim, volume=vol, strain_rate=0.01)
        runs["measure"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        eng.measure_sums(True)
        runs["measure_sums"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        s_ref = ref.stress_sum(sim)
        runs["numpy_stress_sum"].append(time.perf_counter() - t0)
    # the compiled sum against the reference on this packing (relative to the largest entry)
    err = float(np.abs(eng.measure_sums()["stress_sum"] - s_ref).max() / np.abs(s_ref).max())
    med = {k: float(np.median(v)) for k, v in runs.items()}
    out = {
        "checkpoint": "/".join(os.path.abspath(args.checkpoint).split(os.sep)[-3:]),
        "n_particles": int(sim.n_particles), "n_contacts": int(m["n_contacts"]),
        "n_wall_contacts": int(m["n_wall_contacts"]), "threads": args.threads, "repeats": args.repeats,
        "steps_per_run": args.steps, "volume_source": vol_source,
        "median_s": med, "runs_s": runs,
        "ratio_measure_over_step": med["measure"] / med["step"],
        "ratio_sums_over_step": med["measure_sums"] / med["step"],
        "speedup_compiled_over_numpy_stress": med["numpy_stress_sum"] / med["measure_sums"],
        "overhead_logging_every_200_steps": med["measure"] / (200 * med["step"]),
        "stress_sum_rel_diff_vs_numpy": err,
        "sample": {k: m[k] for k in ("p", "q", "coordination", "coordination_no_rattlers", "n_rattlers",
                                     "mean_normal_force", "unbalanced_force")},
        "machine": machine(), **cal,
    }
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, "measure.json"), out)
    rows = [
        ["one step (run of %d, per step)" % args.steps, f"{1e3 * med['step']:.3f}", "1"],
        ["`dem.measure.measure(sim)`", f"{1e3 * med['measure']:.3f}", f"{out['ratio_measure_over_step']:.3f}"],
        ["`Engine.measure_sums(pairs=True)` (compiled sums only)", f"{1e3 * med['measure_sums']:.3f}",
         f"{out['ratio_sums_over_step']:.3f}"],
        ["NumPy reference `dem._measure_ref.stress_sum` (stress only)", f"{1e3 * med['numpy_stress_sum']:.3f}",
         f"{med['numpy_stress_sum'] / med['step']:.3f}"],
    ]
    md = ["# dem.measure: cost of the measurements", "",
          f"`scripts/bench_measure.py`: the settled {out['n_particles']}-PSE packing ({out['n_contacts']} particle "
          f"contacts, {out['n_wall_contacts']} wall contacts), {args.threads} thread(s), medians of {args.repeats} "
          f"interleaved repeats on a shared {os.cpu_count()}-core machine (calibration {cal['calibration_s']:.3f} s).",
          "", md_table(["what", "ms (median)", "x one step"], rows),
          f"Logging `measure` every 200 steps costs {100 * out['overhead_logging_every_200_steps']:.2f}% of the run. "
          f"The compiled stress sum is {out['speedup_compiled_over_numpy_stress']:.0f}x faster than the NumPy "
          f"reference from `sim.contacts()` and agrees with it to {err:.1e} (relative to the largest entry).", ""]
    atomic_write_text(os.path.join(args.out, "measure.md"), "\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
