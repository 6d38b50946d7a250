"""Two threads while grains fall (issue 22, item 4): wall time of the same steps of a gravity drop on 1 and 2
threads, side by side.

Scene: the drop of ``scripts/bench_dem.py`` (the paper's section 6.1 PSEs, or their volume-equivalent spheres, from
a jittered grid into a box, dt 5e-5 s, friction 0.1, local damping 0.3), 2016 grains by default. The drop is run on
one thread to the start of each window (``--windows START:STEPS ...``; default 9000:1000, the first impacts, where
the grains still fall onto a bed that forms) and saved as a checkpoint under ``build/bench_threads_falling/`` (not
committed; reused). Each window is then run from its checkpoint on 1 thread and on 2 threads (the thread fallback
of :mod:`dem.thread_policy` off: the requested count is used), interleaved ``--repeats`` times; the medians of wall
and process CPU time are kept and the speedup is median wall(1) / median wall(2). The last column checks that both
counts end on the same bits (the engine's results do not depend on the thread count).

    python scripts/bench_threads_falling.py [--n 2016] [--kinds pse] [--windows 9000:1000] [--repeats 3]

Run it alone on the machine (a busy core makes every 2-thread step wait). Writes ``benchmarks/threads_falling.json``
and ``benchmarks/threads_falling.md``.
"""
import argparse
import hashlib
import os
import statistics
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "scripts"))

from _common import BENCH, atomic_write_text, machine, machine_calibration, md_table, write_json  # noqa: E402

BUILD = os.path.join(REPO, "build", "bench_threads_falling")


def window_checkpoint(kind, n, start, seed=0, log=print, cache=BUILD):
    """Path of the drop's checkpoint at step ``start`` in ``cache`` (made on one thread when missing)."""
    import bench_dem

    path = os.path.join(cache, f"{kind}_{n}_s{seed}_step{start}.npz")
    if os.path.exists(path):
        return path
    sim = bench_dem.drop_scene(kind, n, seed=seed, threads=1)[0]
    sim.thread_policy.enabled = False
    t0 = time.perf_counter()
    sim.run(start, progress=False)
    log(f"{kind} {n}: dropped to step {start} in {time.perf_counter() - t0:.0f} s")
    os.makedirs(cache, exist_ok=True)
    sim.save_checkpoint(path)
    return path


def _digest(sim):
    h = hashlib.sha256()
    for a in (sim.positions, sim.velocities, sim.quaternions):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def timed(path, threads, steps):
    """Run ``steps`` steps from ``path`` on ``threads``: wall s, CPU s, contacts per step, digest."""
    import dem

    sim = dem.Simulation.load_checkpoint(path)
    sim.threads = threads
    sim.thread_policy.enabled = False
    w0, p0 = time.perf_counter(), time.process_time()
    sim.run(steps, progress=False)
    wall, cpu = time.perf_counter() - w0, time.process_time() - p0
    pairs = int(np.sum(sim.contacts()["kind"] == 0))
    return {"wall_s": wall, "cpu_s": cpu, "pair_contacts_end": pairs, "digest": _digest(sim)}


def run(kinds=("pse",), n=2016, windows=((9000, 1000),), repeats=3, seed=0, log=print, cache=BUILD):
    cal = machine_calibration()
    rows = []
    for kind in kinds:
        for start, steps in windows:
            path = window_checkpoint(kind, n, start, seed, log, cache)
            runs = {1: [], 2: []}
            for r in range(repeats):
                for t in (1, 2):
                    m = timed(path, t, steps)
                    runs[t].append(m)
                    log(f"{kind} {n} steps {start}-{start + steps} threads {t} repeat {r}: {m['wall_s']:.2f} s wall, "
                        f"{m['cpu_s']:.2f} s CPU")
            med = {t: {k: statistics.median(x[k] for x in runs[t]) for k in ("wall_s", "cpu_s")} for t in runs}
            same = len({x["digest"] for t in runs for x in runs[t]}) == 1
            rows.append({"kind": kind, "n": n, "start": start, "steps": steps, "repeats": repeats,
                         "pair_contacts_end": runs[1][0]["pair_contacts_end"],
                         "wall_s_1": med[1]["wall_s"], "wall_s_2": med[2]["wall_s"],
                         "cpu_s_1": med[1]["cpu_s"], "cpu_s_2": med[2]["cpu_s"],
                         "speedup": med[1]["wall_s"] / med[2]["wall_s"],
                         "cpu_growth": med[2]["cpu_s"] / med[1]["cpu_s"],
                         "particle_steps_per_s_1": n * steps / med[1]["wall_s"],
                         "particle_steps_per_s_2": n * steps / med[2]["wall_s"],
                         "same_bits": same, "runs": {str(t): runs[t] for t in runs}})
    return {"machine": machine(), **cal, "rows": rows}


def write(out, json_path, md_path, command):
    write_json(json_path, dict(out, command=command))
    lines = ["# Two threads while grains fall", "",
             f"`{command}`: `scripts/bench_threads_falling.py` (module docstring): the drop of `scripts/bench_dem.py`, "
             "each window run from its checkpoint on 1 and on 2 threads (thread fallback off), interleaved, medians "
             f"of {out['rows'][0]['repeats'] if out['rows'] else 0} repeats. Machine calibration "
             f"{out['calibration_s']:.3f} s (`scripts/_common.machine_calibration`), "
             f"{out['machine']['cores']} cores.", ""]
    table = [[r["kind"], r["n"], f"{r['start']}-{r['start'] + r['steps']}", r["pair_contacts_end"],
              f"{r['wall_s_1']:.2f}", f"{r['wall_s_2']:.2f}", f"**{r['speedup']:.2f}x**", f"{r['cpu_growth']:.2f}",
              f"{r['particle_steps_per_s_1']:.3g}", f"{r['particle_steps_per_s_2']:.3g}", r["same_bits"]]
             for r in out["rows"]]
    lines.append(md_table(["grains", "n", "steps", "pair contacts (end, 1 thread)", "wall s 1 thread",
                           "wall s 2 threads", "speedup", "CPU 2 / CPU 1", "particle-steps/s 1", "particle-steps/s 2",
                           "same bits"], table))
    atomic_write_text(md_path, "\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=2016)
    ap.add_argument("--kinds", nargs="+", choices=["pse", "sphere"], default=["pse"])
    ap.add_argument("--windows", nargs="+", default=["9000:1000"], help="START:STEPS of each timed window")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(BENCH / "threads_falling"), help="output stem (.json and .md)")
    ap.add_argument("--cache", default=BUILD, help="folder of the window checkpoints")
    args = ap.parse_args(argv)
    try:
        windows = [tuple(int(v) for v in w.split(":")) for w in args.windows]
        if any(len(w) != 2 or w[0] < 0 or w[1] < 1 for w in windows):
            raise ValueError
    except ValueError:
        ap.error(f"--windows takes START:STEPS pairs (START >= 0, STEPS >= 1), got {args.windows}")
    if args.n < 2 or args.repeats < 1:
        ap.error("--n must be >= 2 and --repeats >= 1")
    out = run(args.kinds, args.n, windows, args.repeats, args.seed,
              log=lambda m: print(m, file=sys.stderr, flush=True), cache=args.cache)
    command = "python scripts/bench_threads_falling.py " + " ".join(argv if argv is not None else sys.argv[1:])
    write(out, args.out + ".json", args.out + ".md", command.strip())
    for r in out["rows"]:
        print(f"{r['kind']} {r['n']} steps {r['start']}-{r['start'] + r['steps']}: speedup {r['speedup']:.2f}x, "
              f"CPU growth {r['cpu_growth']:.2f}, same bits {r['same_bits']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
