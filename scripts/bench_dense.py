"""Dense-flow step cost (issue 22): shear-stage particle-steps/s of PSE triaxial specimens against their
volume-equivalent spheres, 1 and 2 threads, with the machine-calibration figure.

Every row is the same pipeline run through the command lines a user types:

1. a PSE library, ``morpho library --match TABLE --n N --seed S`` (the Sand Atlas tables in
   ``../shared/data/sand_atlas``, descriptor-matched) or ``morpho library --preset triaxial --n N --seed S`` (the
   section 6.2 shapes of ``scripts/triaxial_paper.py``: Ottawa 20-30 grading, eps in [0.4, 1.6], e in [0.2, 0.8]);
2. its volume-equivalent spheres: the same rows in the same order, every half-axis the radius of the sphere of
   the grain's volume, eps1 = eps2 = 1, same density (so ``dem triaxial`` draws the same grains for both);
3. ``dem triaxial --library LIB --n N --confining 100e3 --strain S --dt auto --friction-consolidation 0.2
   --threads T --seed S --force`` for the PSE library and then, at once, for the spheres (the pair runs one after
   the other in this process tree, so their ratio sees the same machine state). ``--strain`` caps the shear
   (default 0.015: 1.5 % axial strain, past the elastic start, so the shear stage is in steady shear);
   ``--max-consolidation-steps`` caps the preparation for quick runs (with ``--allow-unconsolidated``).

What is compared is ``timing.shear.particle_steps_per_s`` of each run's ``summary.json`` (time in the step loop
of the shear, logging and checkpoints excluded). PSE / sphere cost = sphere particle-steps/s over PSE
particle-steps/s. The 2-thread speedup is the 2-thread over the 1-thread particle-steps/s of the same row and kind.
The machine-calibration figure (``scripts/_common.py``) is measured before and after the runs; the table
quoted in issue 22 (main 818c364, one thread) is printed beside the new figures as the "before" columns.

    python scripts/bench_dense.py                                  # every row, 1 and 2 threads (hours)
    python scripts/bench_dense.py --rows ottawa_500 hostun_400 --threads 1 --strain 0.01
    python scripts/bench_dense.py --rows hostun_400 --n 30 --strain 0.002 --max-consolidation-steps 300 \\
        --set expansion_stages=1 --out /tmp/dense                  # a smoke run (seconds)

Writes ``OUT/dense.json`` and ``OUT/dense.md`` (atomically); the runs live under ``--work``
(default ``build/bench_dense``, not committed). ``--markdown-only JSON`` rewrites ``OUT/dense.md`` from a
``dense.json`` without running anything.
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "scripts"))

from _common import atomic_write_text, machine, machine_calibration, md_table, write_json  # noqa: E402
from dem.geomech.grains import equivalent_radii  # noqa: E402
from morpho.library import GrainLibrary  # noqa: E402

SAND_ATLAS = os.path.normpath(os.path.join(REPO, "..", "shared", "data", "sand_atlas"))

#: rows of the table: (label, library source, grains, boundary, extra ``dem triaxial`` arguments)
ROWS = {
    "hostun_400": dict(label="Hostun sand (Sand Atlas, angular), matched", match="hostun-0000005.csv", n=400),
    "ottawa1um_400": dict(label="Ottawa sand 1 um (Sand Atlas, rounded), matched", match="ottawa-0000008.csv",
                          n=400),
    "ottawa7um_400": dict(label="Ottawa sand 7.3 um (Sand Atlas, rounded), matched", match="ottawa-0000009.csv",
                          n=400),
    "ottawa_500": dict(label="Ottawa-matched (Sand Atlas 7.3 um table)", match="ottawa-0000009.csv", n=500),
    "paper_5000": dict(label="section 6.2 shapes (preset triaxial), walls", preset="triaxial", n=5000),
    "periodic_1000": dict(label="section 6.2 shapes (preset triaxial), periodic cell, height/width 1.5",
                          preset="triaxial", n=1000, boundary="periodic", extra=["--set", "aspect=1.5"]),
}
DEFAULT_ROWS = list(ROWS)

#: the table of issue 22 (main 818c364, one thread, full-length shear): PSE, sphere particle-steps/s
BEFORE = {
    "hostun_400": dict(pse=4.6e5, sphere=3.0e6, cost=6.4,
                       what="'a Sand Atlas table of irregular grains' (the issue names no table; Hostun is the only "
                            "angular one in ../shared; its 'near-round ooids' table is not there)"),
    "ottawa_500": dict(pse=5.2e5, sphere=3.2e6, cost=6.1, what="Ottawa-matched (500 grains)"),
    "paper_5000": dict(pse=2.2e5, sphere=2.75e6, cost=12.6,
                       what="benchmarks/triaxial_n5000 (its spheres: the sphere shape of the same grading)"),
    "periodic_1000": dict(pse=9.1e4, sphere=1.25e6, cost=13.8,
                          what="benchmarks/triaxial_periodic (its spheres: the sphere shape of the same grading)"),
}

KINDS = ("pse", "sphere")


def _run(cmd, log):
    """Run a command line (list); raise RuntimeError with its output tail when it fails."""
    log("$ " + " ".join(cmd))
    res = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"command failed ({res.returncode}): {' '.join(cmd)}\n{res.stdout[-3000:]}")
    return res.stdout


def _children_cpu():
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def make_libraries(name, spec, n, seed, work, log=print):
    """The PSE library of row ``name`` (``morpho library``) and its volume-equivalent spheres; returns both paths."""
    d = os.path.join(work, name)
    os.makedirs(d, exist_ok=True)
    pse = os.path.join(d, f"pse_n{n}_s{seed}.json")
    cmd = [sys.executable, "-m", "morpho", "library", "-o", pse, "--n", str(n), "--seed", str(seed), "--force"]
    if "match" in spec:
        cmd += ["--match", os.path.join(SAND_ATLAS, spec["match"])]
    else:
        cmd += ["--preset", spec["preset"]]
    _run(cmd, log)
    sph = os.path.join(d, f"sphere_n{n}_s{seed}.json")
    sphere_library(pse, sph)
    return {"pse": pse, "sphere": sph}


def sphere_library(src, dst):
    """Write the volume-equivalent spheres of library ``src`` (same row order and density) to ``dst``."""
    lib = GrainLibrary.load(src)
    r, _ = equivalent_radii(lib.params)
    rows = np.column_stack([np.repeat(r[:, None], 6, axis=1), np.ones((len(r), 2))])
    GrainLibrary(rows, density=lib.density).save(dst)
    return dst


def triaxial_command(library, n, out, threads, args, spec):
    """The ``dem triaxial`` command line of one run."""
    cmd = [sys.executable, "-m", "dem", "triaxial", "--library", library, "--n", str(n),
           "--confining", repr(args.confining), "--strain", repr(args.strain), "--strain-rate", repr(args.strain_rate),
           "--dt", "auto", "--friction-consolidation", "0.2", "--threads", str(threads), "--seed", str(args.seed),
           "--boundary", spec.get("boundary", "walls"), "--out", out, "--force", "-q"]
    cmd += list(spec.get("extra", []))
    if args.max_consolidation_steps:
        cmd += ["--set", f"consolidation_max_steps={args.max_consolidation_steps}", "--allow-unconsolidated"]
    for kv in args.set or []:
        cmd += ["--set", kv]
    return cmd


def read_run(out, n):
    """Shear timing and specimen figures of a finished run folder (its ``summary.json``)."""
    with open(os.path.join(out, "summary.json")) as fh:
        s = json.load(fh)
    timing = s.get("timing_this_call") or s["timing"]      # a fresh run (--force): this call did every stage
    t = timing["shear"]
    cons = s["stages"]["consolidation"]
    return {"particle_steps_per_s": float(t["particle_steps_per_s"]), "steps": int(t["steps"]),
            "run_s": float(t["run_s"]), "threads": int(t["threads"]), "n": int(s["n"]), "dt": float(s["dt"]),
            "final_eps_z": s.get("final_eps_z"), "coordination": cons.get("coordination"),
            "void_ratio": cons.get("void_ratio"), "consolidation_steps": cons.get("steps"),
            "consolidation_stop": cons.get("stop_reason", "converged" if cons.get("converged") else None),
            "stage_timing": timing, "summary": os.path.relpath(os.path.join(out, "summary.json"), REPO)}


def run_row(name, args, log=print):
    spec = ROWS[name]
    n = args.n or spec["n"]
    libs = make_libraries(name, spec, n, args.seed, args.work, log)
    results = []
    for threads in args.threads:
        entry = {"row": name, "label": spec["label"], "n": n, "boundary": spec.get("boundary", "walls"),
                 "threads": threads}
        for kind in KINDS:          # the pair one after the other
            out = os.path.join(args.work, name, f"{kind}_t{threads}")
            cmd = triaxial_command(libs[kind], n, out, threads, args, spec)
            load = os.getloadavg()[0]
            cpu0 = _children_cpu()
            t0 = time.perf_counter()
            _run(cmd, log)
            wall = time.perf_counter() - t0
            cpu = _children_cpu() - cpu0
            r = read_run(out, n)
            # CPU seconds of the whole run over its wall seconds: below 1 on one thread when the machine's cores
            # are oversubscribed (the process waited for a core)
            r.update(wall_s=wall, cpu_s=cpu, cpu_share=cpu / wall if wall > 0 else None, load_before=load,
                     load_after=os.getloadavg()[0],
                     command=" ".join(os.path.relpath(c, REPO) if os.path.isabs(c) and c.startswith(REPO)
                                      else c for c in cmd[1:]))
            entry[kind] = r
            log(f"{name} {kind} t{threads}: {r['particle_steps_per_s']:.3g} particle-steps/s in shear "
                f"({r['steps']} steps)")
        entry["pse_over_sphere_cost"] = entry["sphere"]["particle_steps_per_s"] / entry["pse"]["particle_steps_per_s"]
        # the same ratio with each run's shear rate scaled by 1 / its CPU share (the share of a core it got)
        entry["pse_over_sphere_cost_cpu"] = (entry["pse_over_sphere_cost"] * entry["pse"]["cpu_share"]
                                             / entry["sphere"]["cpu_share"])
        results.append(entry)
    return results


def speedups(results):
    """Rows of (row, kind, 1-thread, 2-thread, speedup) from measured entries with 1 and 2 threads."""
    by = {(e["row"], e["threads"]): e for e in results}
    out = []
    for (row, t), e in by.items():
        if t == 1 or (row, 1) not in by:
            continue
        for kind in KINDS:
            a = by[(row, 1)][kind]["particle_steps_per_s"]
            b = e[kind]["particle_steps_per_s"]
            out.append({"row": row, "kind": kind, "threads": t, "one_thread": a, "many_threads": b,
                        "speedup": b / a})
    return out


def _g(x):
    return "-" if x is None else f"{x:.3g}"


def markdown(data):
    lines = ["# Dense-flow step cost: PSE triaxial shear against volume-equivalent spheres (`scripts/bench_dense.py`)",
             "",
             "Issue 22's table regenerated with the same commands: each row's PSE library (`morpho library --match`"
             " a Sand Atlas table, or `--preset triaxial` for the section 6.2 shapes) and its volume-equivalent "
             "spheres, each run with `dem triaxial --dt auto --friction-consolidation 0.2` one after the other; "
             "compared: the shear stage's `particle_steps_per_s` (`summary.json`, step loop only).", "",
             f"Settings: confining {data['config']['confining']:g} Pa, shear to axial strain "
             f"{data['config']['strain']:g} at {data['config']['strain_rate']:g}/s (the issue's runs went to 0.4), "
             f"seed {data['config']['seed']}"
             + (f", consolidation capped at {data['config']['max_consolidation_steps']} steps"
                if data['config']['max_consolidation_steps'] else "")
             + (f", extra settings {', '.join(data['config']['set'])}" if data['config']['set'] else "")
             + f". Build {data['commit']}"
             + (f" (at the end: {data['commit_end']})" if data.get("commit_end", data["commit"]) != data["commit"]
                else "")
             + f"; machine {data['machine']['cpu']}, {data['machine']['cores']} cores; "
             f"calibration {data['calibration']['calibration_s']:.4f} s before the runs, "
             f"{data['calibration_end']['calibration_s']:.4f} s after (`scripts/_common.py` machine_calibration: "
             "divide a time by it to compare machines).", ""]
    if data.get("note"):
        lines += ["**Note:** " + data["note"], ""]
    head = ["row", "grains", "boundary", "threads", "PSE particle-steps/s", "sphere particle-steps/s",
            "PSE / sphere cost", "before: PSE", "before: sphere", "before: cost", "PSE shear steps",
            "sphere shear steps", "PSE coordination", "sphere coordination", "CPU share (PSE, sphere)",
            "cost, CPU-share corrected", "load avg (PSE, sphere)", "build (calibration s)"]
    rows = []
    for e in data["results"]:
        p, s = e["pse"], e["sphere"]
        b = BEFORE.get(e["row"]) if e["threads"] == 1 else None
        rows.append([e["label"], e["n"], e["boundary"], e["threads"], _g(p["particle_steps_per_s"]),
                     _g(s["particle_steps_per_s"]), f"{e['pse_over_sphere_cost']:.2f}x",
                     _g(b["pse"]) if b else "-", _g(b["sphere"]) if b else "-",
                     f"{b['cost']:.1f}x" if b else "-", p["steps"], s["steps"],
                     _g(p["coordination"]), _g(s["coordination"]),
                     f"{p['cpu_share']:.2f}, {s['cpu_share']:.2f}", f"{e['pse_over_sphere_cost_cpu']:.2f}x",
                     f"{p['load_before']:.1f}, {s['load_before']:.1f}",
                     f"{e.get('commit', data['commit'])} ({e.get('calibration_s', data['calibration']['calibration_s']):.3f})"])
    lines += [md_table(head, rows)]
    if data["speedups"]:
        lines += ["2-thread speedup of the shear stage (same row and kind, separate runs):", "",
                  md_table(["row", "kind", "threads", "1 thread", "N threads", "speedup"],
                           [[r["row"], r["kind"], r["threads"], _g(r["one_thread"]), _g(r["many_threads"]),
                             f"{r['speedup']:.2f}x"] for r in data["speedups"]])]
    lines += ["'before' columns: issue 22's table (main 818c364, one thread, shear to 40% strain), quoted, not "
              "measured here: " + "; ".join(f"{k}: {v['what']}" for k, v in BEFORE.items()) + ". "
              "A shorter shear (this table) starts from the same consolidated specimen; contact counts grow "
              "with strain, so the full-length runs may be slower per step.", "",
              "CPU share: CPU seconds over wall seconds of the whole `dem triaxial` process (expansion, "
              "consolidation and shear); on one thread it is the share of a core the run got. The corrected cost "
              "scales each run's rate by 1 / its share (a run-average, so an estimate for the shear stage).", "",
              "Commands of each run: `dense.json` (`results[].pse.command`, `.sphere.command`). Where the shear "
              "step goes (profile of these specimens sheared, at rest and in a periodic cell): "
              "`benchmarks/dem_notes.md`, round 4.", ""]
    return "\n".join(lines)


def _git(*cmd):
    try:
        return subprocess.run(["git", "-C", REPO, *cmd], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                              text=True).stdout.strip()
    except OSError:
        return ""


def _commit():
    """The HEAD commit, with ``+modified`` when the engine or library sources differ from it."""
    head = _git("rev-parse", "--short", "HEAD") or "unknown"
    return head + ("+modified" if _git("status", "--porcelain", "--", "dem", "morpho", "setup.py") else "")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", nargs="+", default=DEFAULT_ROWS, choices=sorted(ROWS), help="rows to run")
    ap.add_argument("--n", "--sizes", dest="n", type=int, default=None,
                    help="grains of every row (default each row's own: 400, 500, 5000, 1000)")
    ap.add_argument("--strain", type=float, default=0.015, help="axial strain at which the shear stops")
    ap.add_argument("--strain-rate", type=float, default=0.01)
    ap.add_argument("--confining", type=float, default=100e3)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-consolidation-steps", type=int, default=None,
                    help="cap the consolidation (quick runs; the shear starts where it stopped)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="passed on to dem triaxial --set")
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks"), help="folder of dense.json / dense.md")
    ap.add_argument("--work", default=os.path.join(REPO, "build", "bench_dense"), help="folder of the runs")
    ap.add_argument("--merge", action="store_true",
                    help="keep the rows of OUT/dense.json that this run does not repeat (each row keeps the build "
                         "and calibration it was measured with, shown in the table)")
    ap.add_argument("--note", default="", help="text put at the top of the table (e.g. the machine's load)")
    ap.add_argument("--calibration-repeats", type=int, default=7)
    ap.add_argument("--markdown-only", metavar="JSON", default=None,
                    help="run nothing: rewrite OUT/dense.md from a dense.json of an earlier run")
    args = ap.parse_args(argv)
    if args.n is not None and args.n < 2:
        ap.error("--n must be at least 2")
    if not 0 < args.strain < 0.99:
        ap.error("--strain must lie in (0, 0.99)")
    if any(t < 1 for t in args.threads):
        ap.error("--threads must be positive")
    return args


def main(argv=None):
    args = parse_args(argv)
    log = lambda m: print(m, flush=True)  # noqa: E731
    if args.markdown_only:
        with open(args.markdown_only) as fh:
            data = json.load(fh)
        os.makedirs(args.out, exist_ok=True)
        atomic_write_text(os.path.join(args.out, "dense.md"), markdown(data))
        log(f"wrote {os.path.join(args.out, 'dense.md')}")
        return data
    os.makedirs(args.work, exist_ok=True)
    os.makedirs(args.out, exist_ok=True)
    commit = _commit()              # the build the runs use: taken before them
    cal = machine_calibration(args.calibration_repeats)
    results = []
    for name in args.rows:
        for e in run_row(name, args, log):
            e.update(commit=commit, calibration_s=cal["calibration_s"])
            results.append(e)
    if args.merge and os.path.exists(os.path.join(args.out, "dense.json")):
        with open(os.path.join(args.out, "dense.json")) as fh:
            old = json.load(fh)
        kept = []
        for e in old["results"]:
            if e["row"] in args.rows:
                continue
            e.setdefault("commit", old["commit"])
            e.setdefault("calibration_s", old["calibration"]["calibration_s"])
            kept.append(e)
        order = list(ROWS)
        results = sorted(kept + results, key=lambda e: (order.index(e["row"]), e["threads"]))
        args.note = "; ".join(x for x in (old.get("note", "") if kept else "", args.note) if x)
    data = {"commit": commit, "commit_end": _commit(), "machine": machine(), "calibration": cal,
            "calibration_end": machine_calibration(args.calibration_repeats),
            "config": {"rows": args.rows, "n": args.n, "strain": args.strain, "strain_rate": args.strain_rate,
                       "confining": args.confining, "threads": args.threads, "seed": args.seed,
                       "max_consolidation_steps": args.max_consolidation_steps, "set": args.set or []},
            "note": args.note, "before": BEFORE, "results": results, "speedups": speedups(results)}
    write_json(os.path.join(args.out, "dense.json"), data)
    atomic_write_text(os.path.join(args.out, "dense.md"), markdown(data))
    log(f"wrote {os.path.join(args.out, 'dense.md')}")
    return data


if __name__ == "__main__":
    main()
