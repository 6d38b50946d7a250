"""Step cost and memory of PSE packings of 1e3, 1e4 and 1e5 grains, at rest and flowing, on 1 and 2 threads.

Packings: the settled 500-PSE packing of ``scripts/bench_dem.py`` (paper section 6.1 grains and parameters) tiled
side by side (``bench_dem.tile``: 2 x 1, 4 x 5 and 10 x 20 copies, interior walls removed, contacts and their
history copied) and relaxed ``--relax`` steps (default 600). **At rest**: the relaxed packing as it is. **Flowing**: the same
packing released with random velocities (each grain 0.3 m/s in a uniformly random direction, about a third of
sqrt(g d), and 5 rad/s of random spin), so that contacts open, close and slide and the reused proofs of
``Simulation(reuse=True)`` expire. Each configuration restarts from the checkpoint, runs ``warm-up`` untimed steps,
then a timed run of about ``--work`` particle-steps; ``--repeats`` runs interleaved over the thread counts, the
median reported. The exponent b of step time ~ N^b is the least-squares slope on log-log over the three sizes.

Memory per grain: every size is also loaded in a fresh subprocess, which reports its resident-set growth
(``VmRSS`` after two steps minus before loading, includes the Python-side copies of the state) and the engine's own
arrays (the particle arrays handed to the engine plus 264 bytes per slot of the candidate list, i.e. the per-pair
history and scratch of ``dem._engine``, times its capacity).

    python scripts/bench_scaling.py [--sizes 1000 10000 100000] [--threads 1 2] [--repeats 3] [--work 2e6]

Writes ``benchmarks/scaling.json`` and ``benchmarks/scaling.md``. Records ``machine_calibration()``.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
for _p in (REPO, HERE):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import dem  # noqa: E402
import bench_dem  # noqa: E402
from _common import BENCH, machine, machine_calibration, md_table, write_json  # noqa: E402
from morpho._atomic import atomic_write_text  # noqa: E402

LAYOUTS = {1000: (2, 1), 10000: (4, 5), 100000: (10, 20)}
BASE = 500
SLOT_BYTES = 264   # per candidate-list slot in dem._engine (8 int + 7 x 3 double + 8 double arrays)
FLOW_SPEED = 0.3
FLOW_SPIN = 5.0


def packing(n, relax, log=print):
    """Checkpoint path of the tiled ``n``-grain packing (made and relaxed ``relax`` steps when missing)."""
    path = bench_dem.checkpoint_path("pse", n)
    if not os.path.exists(path):
        if not os.path.exists(bench_dem.checkpoint_path("pse", BASE)):
            bench_dem.settle("pse", BASE, log=log)
        bench_dem.tile("pse", 0, BASE, LAYOUTS[n], relax_chunk=relax, relax_min=relax, relax_max=relax, log=log)
    return path


def _load(path, threads, flowing, seed=1):
    sim = dem.Simulation.load_checkpoint(path)
    if threads != sim.threads:
        sim.threads = threads
        sim._dirty = True
    if flowing:
        rng = np.random.default_rng(seed)
        n = sim.n_particles
        u = rng.normal(size=(n, 3))
        u *= FLOW_SPEED / np.linalg.norm(u, axis=1)[:, None]
        w = rng.normal(size=(n, 3))
        w *= FLOW_SPIN / np.linalg.norm(w, axis=1)[:, None]
        sim.set_velocities(u, w)
    return sim


def measure(path, n, threads, flowing, steps, warmup=10):
    """One timed run; returns seconds per step and the engine split."""
    sim = _load(path, threads, flowing)
    sim.run(warmup, progress=False)
    sim.reset_timings()
    nb0 = sim.timings()["nbuild"]
    t0 = time.perf_counter()
    c0 = time.process_time()
    sim.run(steps, progress=False)
    cpu = time.process_time() - c0
    wall = time.perf_counter() - t0
    tm = sim.timings()
    c = sim.contacts()
    return {"wall_s": wall, "cpu_s": cpu, "s_per_step": wall / steps, "cpu_s_per_step": cpu / steps,
            "us_per_particle_step": 1e6 * wall / (n * steps), "cpu_us_per_particle_step": 1e6 * cpu / (n * steps),
            "split_s": {"broad": tm["t_broad"], "contact": tm["t_contact"], "integration": tm["t_integrate"]},
            "list_builds": tm["nbuild"] - nb0, "candidates": tm["n_candidates"],
            "contacts_per_grain": float(np.count_nonzero(c["kind"] == 0)) / n,
            "max_speed": float(np.linalg.norm(sim.velocities, axis=1).max()),
            "median_speed": float(np.median(np.linalg.norm(sim.velocities, axis=1)))}


MEM_CHILD = r"""
import json, sys, numpy as np
def rss():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
import dem
# load every lazily imported module first (a two-grain PSE run and a checkpoint round trip), then measure
probe = dem.Simulation(dt=1e-5)
probe.add_particle((0.01, 0.012, 0.01, 0.008, 0.011, 0.009, 0.8, 1.2), (0, 0, 0))
probe.add_particle(0.01, (0.0, 0.0, 0.019))
probe.run(2, progress=False)
probe.contacts()
del probe
r0 = rss()
sim = dem.Simulation.load_checkpoint(sys.argv[1])
sim.run(2, progress=False)
r1 = rss()
eng = sim._engine
arr = sum(a.nbytes for a in eng.arrays.values() if isinstance(a, np.ndarray))
sc = eng.scalars()
print(json.dumps({"rss_delta": r1 - r0, "engine_arrays": arr, "candidates": int(sc["n_candidates"]),
                  "contacts": int(np.count_nonzero(sim.contacts()["kind"] == 0)), "n": sim.n_particles}))
"""


def memory(path):
    env = dict(os.environ)
    env["PYTHONPATH"] = REPO + os.pathsep + env.get("PYTHONPATH", "")
    res = subprocess.run([sys.executable, "-c", MEM_CHILD, path], capture_output=True, text=True, env=env,
                         timeout=1800)
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-2000:])
    d = json.loads(res.stdout.strip().splitlines()[-1])
    n = d["n"]
    # the candidate list grows by half its size plus 64 when full
    cap = d["candidates"]
    d["contact_slots_bytes_min"] = SLOT_BYTES * cap
    d["rss_per_grain"] = d["rss_delta"] / n
    d["engine_per_grain"] = (d["engine_arrays"] + SLOT_BYTES * cap) / n
    d["engine_arrays_per_grain"] = d["engine_arrays"] / n
    d["slot_bytes_per_grain"] = SLOT_BYTES * cap / n
    return d


def fit_exponent(ns, ts):
    b, a = np.polyfit(np.log(np.asarray(ns, float)), np.log(np.asarray(ts, float)), 1)
    return float(b)


def run(sizes=(1000, 10000, 100000), threads=(1, 2), repeats=3, work=2e6, relax=600, log=print):
    out = {"sizes": list(sizes), "threads": list(threads), "repeats": repeats, "work": work, "relax": relax,
           "calibration": machine_calibration(), "machine": machine(), "runs": {}, "memory": {}}
    for n in sizes:
        path = packing(n, relax, log=log)
        steps = max(10, int(round(work / n)))
        for state in ("rest", "flowing"):
            rows = {t: [] for t in threads}
            for r in range(repeats):
                for t in threads:
                    m = measure(path, n, t, state == "flowing", steps)
                    rows[t].append(m)
                    log(f"n {n} {state} threads {t} repeat {r}: {m['us_per_particle_step']:.3f} us/particle-step")
            for t in threads:
                med = sorted(rows[t], key=lambda m: m["s_per_step"])[len(rows[t]) // 2]
                out["runs"][f"{n}/{state}/{t}"] = {
                    "n": n, "state": state, "threads": t, "steps": steps, "median": med,
                    "median_cpu_s_per_step": float(np.median([m["cpu_s_per_step"] for m in rows[t]])),
                    "all_s_per_step": [m["s_per_step"] for m in rows[t]],
                    "all_cpu_s_per_step": [m["cpu_s_per_step"] for m in rows[t]]}
        out["memory"][str(n)] = memory(path)
        log(f"memory {n}: {out['memory'][str(n)]}")
    out["exponents"] = {}
    for state in ("rest", "flowing"):
        for t in threads:
            ns = [n for n in sizes if f"{n}/{state}/{t}" in out["runs"]]
            ts = [out["runs"][f"{n}/{state}/{t}"]["median"]["s_per_step"] for n in ns]
            tc = [out["runs"][f"{n}/{state}/{t}"]["median_cpu_s_per_step"] for n in ns]
            if len(ns) >= 2:
                out["exponents"][f"{state}/{t}"] = {"wall": fit_exponent(ns, ts), "cpu": fit_exponent(ns, tc)}
    return out


def markdown(res):
    cal = res["calibration"]["calibration_s"]
    lines = ["# Scaling to 1e5 PSEs", "",
             "`scripts/bench_scaling.py`: the settled 500-PSE packing of `scripts/bench_dem.py` (paper section 6.1) "
             "tiled to 1e3, 1e4 and 1e5 grains and relaxed %d steps; **flowing** = the same packing released with "
             "0.3 m/s random velocities and 5 rad/s random spin. Median of %d interleaved runs of about %.0e "
             "particle-steps each, on a shared 2-core machine (timings are noisy). Machine calibration %.3f s "
             "(scripts/_common.machine_calibration)." % (res["relax"], res["repeats"], res["work"], cal), ""]
    rows = []
    for key, r in res["runs"].items():
        m = r["median"]
        tot = sum(m["split_s"].values()) or 1.0
        cpu_us = 1e6 * r["median_cpu_s_per_step"] / r["n"]
        rows.append([r["n"], r["state"], r["threads"], "%.3g" % m["s_per_step"], "%.3f" % m["us_per_particle_step"],
                     "%.3f" % cpu_us, "%.3g" % (1.0 / (m["us_per_particle_step"] * 1e-6)),
                     "%.2f" % m["contacts_per_grain"],
                     "%.2g / %.2g" % (m["median_speed"], m["max_speed"]), m["list_builds"],
                     "%.0f / %.0f / %.0f%%" % tuple(100 * m["split_s"][k] / tot
                                                    for k in ("broad", "contact", "integration"))])
    lines.append(md_table(["grains", "state", "threads", "wall s / step", "wall us / particle-step",
                           "CPU us / particle-step (all threads)", "particle-steps/s (wall)",
                           "contacts / grain", "median / max speed (m/s)", "list builds", "broad / contact / integration"],
                          rows))
    lines.append("Exponent b of step time ~ N^b (least squares on log-log over %s grains; goal <= 1.1):\n"
                 % ", ".join(str(n) for n in res["sizes"]))
    lines.append(md_table(["state", "threads", "b (wall time)", "b (CPU time)"],
                          [[k.split("/")[0], k.split("/")[1], "%.3f" % v["wall"], "%.3f" % v["cpu"]]
                           for k, v in res["exponents"].items()]))
    speed = []
    for n in res["sizes"]:
        for state in ("rest", "flowing"):
            a, b = res["runs"].get(f"{n}/{state}/1"), res["runs"].get(f"{n}/{state}/2")
            if a and b:
                speed.append([n, state, "%.2fx" % (a["median"]["s_per_step"] / b["median"]["s_per_step"])])
    if speed:
        lines.append("Two-thread speed-up (1-thread time / 2-thread time, same run):\n")
        lines.append(md_table(["grains", "state", "speed-up"], speed))
    mrows = []
    for n, m in res["memory"].items():
        mrows.append([n, "%.0f" % m["rss_per_grain"], "%.0f" % m["engine_arrays_per_grain"],
                      "%.2f" % (m["candidates"] / m["n"]), "%.0f" % m["slot_bytes_per_grain"],
                      "%.0f" % m["engine_per_grain"], "%.2f" % (m["contacts"] / m["n"])])
    lines.append("Memory per grain (bytes; goal 2 KB per grain plus contacts). RSS = resident-set growth of a fresh "
                 "process loading the packing and running two steps (includes the Python-side state copies and "
                 "the loaded checkpoint arrays); engine = the particle arrays handed to the engine plus %d bytes per "
                 "slot of the candidate list (per-pair history and scratch):\n" % SLOT_BYTES)
    lines.append(md_table(["grains", "RSS / grain", "engine particle arrays / grain", "candidates / grain",
                           "candidate slots / grain", "engine total / grain", "contacts / grain"], mrows))
    lines.append("Notes. Single-thread figures and the exponent are best read on CPU time (the process's own; the "
                 "machine is shared with other jobs; calibration workload %.2f s in this run); the 2-thread "
                 "wall times and speed-ups are only meaningful on an idle machine. The tiled packings come from one "
                 "settled 500-grain packing whose tiles met at removed walls: after %d relaxation steps the grains at "
                 "the seams still move (max speed column) while the bulk is nearly at rest (median); the seam "
                 "fraction grows slowly with N (1, 31 and 370 tile edges for 2, 20 and 200 tiles)."
                 % (cal, res["relax"]))
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--work", type=float, default=2e6)
    ap.add_argument("--relax", type=int, default=600)
    ap.add_argument("--out", default=os.path.join(BENCH, "scaling"))
    ap.add_argument("--markdown-only", action="store_true", help="rewrite the .md from an existing .json")
    a = ap.parse_args(argv)
    if a.markdown_only:
        with open(a.out + ".json") as fh:
            atomic_write_text(a.out + ".md", markdown(json.load(fh)))
        return 0
    bad = [n for n in a.sizes if n not in LAYOUTS]
    if bad:
        ap.error(f"sizes must be among {sorted(LAYOUTS)}")
    res = run(a.sizes, a.threads, a.repeats, a.work, a.relax, log=lambda s: print(s, flush=True))
    write_json(a.out + ".json", res)
    atomic_write_text(a.out + ".md", markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
