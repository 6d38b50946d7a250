"""Where a second thread stops paying: step time of small scenes on 1 and 2 threads, and what the thread fallback
(:mod:`dem.thread_policy`) picks.

Scenes: N spheres (radius 1 mm, +-10%) or N section-6.1 PSEs (``dem.demo.paper_shapes``) on a loose grid in a box,
with random velocities, under gravity, linear law with friction 0.5: a mix of free flight and contacts like a
small drop. For each N and kind: the same scene built three times and run ``--steps`` steps (after 200 untimed) on
1 thread, on 2 threads with the policy off, and on 2 requested threads with the policy on; the three are interleaved
``--repeats`` times and the median of each is kept. The policy's run includes its probes. The last column checks
that the three runs end on the same bits.

    python scripts/bench_threads_small.py [--sizes 25 50 100 200 400 800 1600 3200] [--repeats 5]

Run it alone on the machine (a busy core makes every 2-thread step wait). Writes ``benchmarks/threads_small.json``
and ``benchmarks/threads_small.md``.
"""
import argparse
import os
import statistics
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "scripts"))

from _common import atomic_write_text, machine, machine_calibration, md_table, write_json  # noqa: E402


def scene(kind, n, threads, policy, seed=0):
    import dem
    from dem.demo import paper_shapes
    from dem.thread_policy import ThreadPolicy

    rng = np.random.default_rng(seed)
    sim = dem.Simulation(dt=2e-6, threads=threads)
    sim.thread_policy = ThreadPolicy(enabled=policy)
    mat = dem.Material(density=2650.0, kn=2e4, kt=2e4, friction=0.5, restitution=0.5)
    side = int(np.ceil(n ** (1.0 / 3.0)))
    spacing = 0.0026
    grid = np.array([(i, j, k) for k in range(side) for j in range(side) for i in range(side)][:n], float)
    pts = grid * spacing + 0.003 + rng.uniform(-1e-4, 1e-4, (n, 3))
    vel = rng.normal(0.0, 0.2, (n, 3))
    if kind == "sphere":
        sim.add_particles(list(rng.uniform(0.9e-3, 1.1e-3, n)), pts, material=mat, velocities=vel)
    else:
        shapes = paper_shapes(n, seed)                 # (n, 8): six half-axes, eps1, eps2
        shapes[:, :6] *= (1.0e-3 / np.max(shapes[:, :6], axis=1))[:, None]
        sim.add_particles(shapes, pts, material=mat, velocities=vel)
    sim.add_box((0, 0, 0), (side * spacing + 0.006,) * 3, material=mat)
    sim.dt = 0.2 * sim.critical_time_step()["dt_critical"]
    sim.run(200, progress=False)
    return sim


def measure(kind, n, steps, repeats):
    configs = (("1 thread", 1, False), ("2 threads", 2, False), ("2 requested, policy", 2, True))
    times = {c[0]: [] for c in configs}
    finals = {}
    chosen = []
    for _ in range(repeats):
        for label, threads, policy in configs:
            sim = scene(kind, n, threads, policy)
            t0 = time.perf_counter()
            sim.run(steps, progress=False)
            times[label].append(time.perf_counter() - t0)
            finals[label] = (sim.positions.copy(), sim.velocities.copy())
            if policy:
                chosen.append(sim.thread_policy.used)
    ref = finals["1 thread"]
    same = all(np.array_equal(ref[0], f[0]) and np.array_equal(ref[1], f[1]) for f in finals.values())
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"kind": kind, "n": n, "steps": steps, "median_s": med,
            "us_per_particle_step": {k: 1e6 * v / (n * steps) for k, v in med.items()},
            "speedup_2_threads": med["1 thread"] / med["2 threads"],
            "policy_vs_best": med["2 requested, policy"] / min(med["1 thread"], med["2 threads"]),
            "policy_chose": chosen, "bit_identical": bool(same), "runs_s": times}


def markdown(data):
    rows = []
    for r in data["results"]:
        us = r["us_per_particle_step"]
        rows.append([r["kind"], r["n"], f"{us['1 thread']:.3f}", f"{us['2 threads']:.3f}",
                     f"{r['speedup_2_threads']:.2f}x", f"{us['2 requested, policy']:.3f}",
                     f"{r['policy_vs_best']:.2f}", ", ".join(str(c) for c in r["policy_chose"]),
                     "yes" if r["bit_identical"] else "NO"])
    head = ["kind", "grains", "1 thread (us / particle-step)", "2 threads", "2-thread speedup",
            "2 requested, policy on", "policy / best of the two", "threads the policy chose (per repeat)",
            "same bits"]
    cal = data["calibration"]
    return "\n".join([
        "# Small scenes on 1 and 2 threads, and the thread fallback (`scripts/bench_threads_small.py`)", "",
        f"Steps per run ({data['steps']}) after 200 untimed, median of {data['repeats']} interleaved repeats; "
        f"machine {data['machine']['cpu']}, {data['machine']['cores']} cores, calibration "
        f"{cal['before']['calibration_s']:.4f} s before, {cal['after']['calibration_s']:.4f} s after "
        f"(`scripts/_common.py`); load average {data['load_start']:.2f} at the start, {data['load_end']:.2f} at the "
        "end. The policy's time includes its probes; 'policy / best' near 1 means it ran at the speed of the faster "
        "thread count.", "",
        md_table(head, rows), ""])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[25, 50, 100, 200, 400, 800, 1600, 3200])
    ap.add_argument("--kinds", nargs="+", default=["sphere", "pse"], choices=["sphere", "pse"])
    ap.add_argument("--work", type=float, default=2e6, help="particle-steps per timed run (sphere; PSE / 4)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks"))
    ap.add_argument("--markdown-only", action="store_true", help="rewrite OUT/threads_small.md from its JSON")
    args = ap.parse_args(argv)
    if args.markdown_only:
        import json
        with open(os.path.join(args.out, "threads_small.json")) as fh:
            atomic_write_text(os.path.join(args.out, "threads_small.md"), markdown(json.load(fh)))
        return
    data = {"machine": machine(), "repeats": args.repeats, "load_start": os.getloadavg()[0],
            "calibration": {"before": machine_calibration()}, "results": []}
    for kind in args.kinds:
        for n in args.sizes:
            steps = max(200, int(args.work / n / (4 if kind == "pse" else 1)))
            r = measure(kind, n, steps, args.repeats)
            print(f"{kind} {n}: 1 thread {r['us_per_particle_step']['1 thread']:.3f} us, 2 threads "
                  f"{r['us_per_particle_step']['2 threads']:.3f}, policy "
                  f"{r['us_per_particle_step']['2 requested, policy']:.3f} (chose {r['policy_chose']}), "
                  f"same bits {r['bit_identical']}", flush=True)
            data["results"].append(r)
    data["steps"] = f"spheres {args.work:g} / N, PSEs {args.work:g} / 4N"
    data["calibration"]["after"] = machine_calibration()
    data["load_end"] = os.getloadavg()[0]
    write_json(os.path.join(args.out, "threads_small.json"), data)
    atomic_write_text(os.path.join(args.out, "threads_small.md"), markdown(data))
    print(markdown(data))


if __name__ == "__main__":
    main()
