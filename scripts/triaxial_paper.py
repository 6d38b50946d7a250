"""Paper section 6.2 (Figs. 24-26): triaxial compression of four specimens -- spheres, ellipsoids, superellipsoids
and poly-superellipsoids -- with the Ottawa 20-30 grading, side by side.

Each specimen runs the whole pipeline of :func:`dem.triaxial.run_triaxial` (expansion packing, consolidation to
the confining stress, shear with a lateral servo) in its own folder under ``--work`` (default
``build/triaxial_paper``). The runs checkpoint themselves: this script, killed at any moment and started again with
the same arguments, resumes each specimen where it stopped (a finished one is only read back). Hours at the
paper's size, so it is not part of CI::

    python scripts/triaxial_paper.py                        # paper: 5000 grains, dt 1e-5 s, to 40 % axial strain
    python scripts/triaxial_paper.py --n 500 --strain 0.05  # a smaller run of the same pipeline

Shapes (``morpho.GrainLibrary.from_distribution``, preset "triaxial": Ottawa 20-30 sieve curve, the section 6.1
shape ranges; the paper's Table 2 gives the grading, the shape ranges are the 6.1 ones):

* ``sphere`` -- eps1 = eps2 = 1, aspect ratios 1, symmetric;
* ``ellipsoid`` -- eps1 = eps2 = 1, aspect ratios and symmetric half-axes;
* ``superellipsoid`` -- eps1, eps2 in [0.4, 1.6], symmetric half-axes;
* ``pse`` -- eps1, eps2 in [0.4, 1.6], eccentricities in [0.2, 0.8] (poly-superellipsoids).

Friction 0 during the preparation (0.2 for the PSEs, as in the paper), 0.3 in shear; kn / r = kt / r = 100 MPa,
density x 1e6, dt 1e-5 s, confining 100 kPa, axial strain rate 0.01 / s.

A finished run leaves its measured record (``log.csv``, ``summary.json``) in ``--archive`` (default
``OUT/runs``), which is kept in the repository for the paper-size runs: the four 5000-grain specimens take hours
each, so they can run one shape per process or per session and be put together afterwards::

    python scripts/triaxial_paper.py --n 5000 --dt auto --shapes pse --out build/pse \
        --archive benchmarks/triaxial_n5000/runs
    python scripts/triaxial_paper.py --n 5000 --dt auto --collect --out benchmarks/triaxial_n5000

(``--collect`` runs nothing: it reads each shape's finished run from ``--work`` or ``--archive``, and leaves out,
with a message, the shapes that have none.)

``--plateau-window STEPS`` adds the plateau rule of :class:`dem.triaxial.TriaxialConfig` to the consolidation
(stresses on target and the unbalanced force ratio not improving over STEPS: the shear starts, the table reports
the consolidation as stopped on the plateau with its last unbalanced force ratio). The 5000 frictionless
ellipsoids need it: at 100 kPa within 0.08% their unbalanced ratio wandered between 0.0024 and 0.012 for 130000
steps without meeting 1e-3. It may be added to a run still consolidating (the rule is replayed over its log).

Writes ``benchmarks/triaxial_paper.json`` and ``.md`` (void ratio and coordination after consolidation, peak and
final q/p, final eps_v, wall time, threads and particle-steps per second of each specimen) and the figures
``benchmarks/triaxial_fig24_stress_ratio.png`` (q/p vs eps_z), ``triaxial_fig25_volumetric.png`` (eps_v vs eps_z)
and ``triaxial_fig26_fabric.png`` (mean normal force and coordination vs eps_z), all four shapes on each.
"""
import argparse
import json
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

SHAPES = {
    "sphere": dict(eps1=1.0, eps2=1.0, aspect_y=1.0, aspect_z=1.0, eccentricity=0.5),
    "ellipsoid": dict(eps1=1.0, eps2=1.0, eccentricity=0.5),
    "superellipsoid": dict(eccentricity=0.5),
    "pse": dict(),
}
LABELS = {"sphere": "spheres", "ellipsoid": "ellipsoids", "superellipsoid": "superellipsoids", "pse": "PSEs"}
PREP_FRICTION = {"sphere": 0.0, "ellipsoid": 0.0, "superellipsoid": 0.0, "pse": 0.2}


def library(shape, n, seed):
    from morpho.library import GrainLibrary

    return GrainLibrary.from_distribution(n, seed=seed, preset="triaxial", **SHAPES[shape])


def run_one(shape, args):
    from dem.geomech.config import TriaxialConfig
    from dem.geomech.triaxial import run_triaxial

    cfg = TriaxialConfig(n=args.n, confining=args.confining, strain=args.strain, strain_rate=args.strain_rate,
                         dt=args.dt, friction_consolidation=PREP_FRICTION[shape], friction_shear=0.3,
                         boundary=args.boundary, seed=args.seed, threads=args.threads, log_every=args.log_every,
                         checkpoint_every=args.checkpoint_every, aspect=args.aspect,
                         plateau_window=args.plateau_window)
    out = os.path.join(args.work, _folder_name(shape, args))
    old = {}
    if os.path.exists(os.path.join(out, "summary.json")):
        with open(os.path.join(out, "summary.json"), encoding="utf-8") as fh:
            old = json.load(fh)
    t0 = time.time()
    summary = run_triaxial(library(shape, args.n, args.seed), out, cfg, progress=_progress(shape, args))
    summary.pop("simulation", None)
    # a resumed or finished run reports the step-loop timing of this call only: keep the stages timed before
    timing = dict(old.get("timing", {}))
    for stage, tm in old.get("timing_this_call", {}).items():
        timing.setdefault(stage, tm)
    for stage, tm in summary.get("timing_this_call", {}).items():
        if stage in timing and tm["steps"] < timing[stage]["steps"]:
            continue        # (a partial stage of this call: the full one was timed before)
        timing[stage] = tm
    summary["timing"] = timing
    from morpho.atomic import atomic_open

    with atomic_open(os.path.join(out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=1, default=float)
    summary["wall_s_this_call"] = time.time() - t0
    summary["folder"] = os.path.relpath(out, REPO)
    if _finished(summary, args.strain):
        archive(out, args.archive)
    return summary


def _folder_name(shape, args):
    tail = "" if args.aspect == 1.0 else f"_aspect{args.aspect:g}"
    return f"{shape}_{args.boundary}_n{args.n}_dt{args.dt}_rate{args.strain_rate:g}{tail}"


def _finished(summary, strain):
    return "shear" in summary.get("stages", {}) and summary.get("final_eps_z", 0.0) >= strain * (1.0 - 1e-3)


def archive(run_dir, archive_dir):
    """Copy a finished run's measured record (``log.csv`` and ``summary.json``, a few tens of kB) into
    ``archive_dir/<run folder name>/``: the figures and the table can then be rebuilt (``--collect``) from runs made
    in other sessions or on other machines, whose work folders (checkpoints, specimens) are not kept."""
    from morpho.atomic import atomic_open

    dst = os.path.join(archive_dir, os.path.basename(os.path.normpath(run_dir)))
    os.makedirs(dst, exist_ok=True)
    for name in ("log.csv", "summary.json"):
        with open(os.path.join(run_dir, name), "rb") as src, atomic_open(os.path.join(dst, name), "wb") as fh:
            fh.write(src.read())
    return dst


def collect(shape, args):
    """The record of a finished run of ``shape`` with these arguments: from the work folder if it holds one, else
    from the archive; ``None`` when neither does (the shape is then left out of the table and the figures)."""
    name = _folder_name(shape, args)
    for base in (args.work, args.archive):
        d = os.path.join(base, name)
        try:
            with open(os.path.join(d, "summary.json"), encoding="utf-8") as fh:
                summary = json.load(fh)
        except (OSError, ValueError):
            continue
        if _finished(summary, args.strain) and os.path.exists(os.path.join(d, "log.csv")):
            summary["folder"] = os.path.relpath(d, REPO)
            return summary
    return None


def _progress(shape, args):
    if args.quiet:
        return None
    try:
        from tqdm import tqdm
    except ImportError:   # (tqdm is a dependency; a bare environment just prints nothing)
        return None
    bars = {}

    def cb(ev):
        st = ev["stage"]
        if st not in bars:
            for b in bars.values():
                b.close()
            bars.clear()
            bars[st] = tqdm(total=None if st == "consolidation" else ev["end"], desc=f"{shape}:{st}", unit="step",
                            initial=ev["step"], leave=False)
        b = bars[st]
        b.update(ev["step"] - b.n)
    return cb



def figures(results, out_dir, log_paths):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dem.geomech.logs import read_log

    logs = {s: read_log(p) for s, p in log_paths.items()}
    paths = {}
    for name, cols, ylab in (("fig24_stress_ratio", [("q/p", None)], "q / p"),
                             ("fig25_volumetric", [("eps_v", None)], "volumetric strain eps_v"),
                             ("fig26_fabric", [("mean_normal_force", "mean normal force (N)"),
                                               ("coordination", "mean coordination number")], None)):
        fig, axes = plt.subplots(1, len(cols), figsize=(5.2 * len(cols), 4.0), squeeze=False)
        for ax, (col, lab) in zip(axes[0], cols):
            for s, lg in logs.items():
                sh = lg["stage"] == "shear"
                x = lg["eps_z"][sh]
                y = lg["q"][sh] / lg["p"][sh] if col == "q/p" else lg[col][sh]
                ax.plot(x, y, label=LABELS[s])
            ax.set_xlabel("axial strain eps_z")
            ax.set_ylabel(lab or ylab)
            ax.grid(alpha=0.3)
            ax.legend()
        fig.tight_layout()
        p = os.path.join(out_dir, f"triaxial_{name}.png")
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths[name] = os.path.relpath(p, REPO)
    return paths


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--strain", type=float, default=0.4)
    ap.add_argument("--strain-rate", type=float, default=0.01)
    ap.add_argument("--confining", type=float, default=100e3)
    ap.add_argument("--dt", type=lambda s: s if s == "auto" else float(s), default=1e-5,
                    help="time step (s), or 'auto': 0.2 x the engine's critical-step estimate (default: the paper's)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--boundary", choices=("walls", "periodic"), default="walls")
    ap.add_argument("--aspect", type=float, default=1.0,
                    help="specimen height / width (TriaxialConfig.aspect; a periodic cell of 1000 elongated grains "
                         "needs about 1.5 to reach 40%% within the minimum-image limit)")
    ap.add_argument("--plateau-window", type=int, default=None, metavar="STEPS",
                    help="stop the consolidation also on the plateau rule of dem.triaxial.TriaxialConfig."
                         "plateau_window (stresses on target, unbalanced force not improving over STEPS; reported as "
                         "not converged); may be added to a run still consolidating")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--log-every", type=int, default=2000)
    ap.add_argument("--checkpoint-every", type=int, default=50000)
    ap.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=list(SHAPES))
    ap.add_argument("--work", default=os.path.join(REPO, "build", "triaxial_paper"))
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks"))
    ap.add_argument("--tag", default="triaxial_paper", help="basename of the JSON / Markdown outputs")
    ap.add_argument("--archive", default=None,
                    help="where finished runs leave their log.csv and summary.json (default: OUT/runs)")
    ap.add_argument("--collect", action="store_true",
                    help="run nothing: build the table and figures from the finished runs of --shapes found in "
                         "--work or --archive (runs made one shape at a time, in other sessions or processes)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    if args.archive is None:
        args.archive = os.path.join(args.out, "runs")
    os.makedirs(args.out, exist_ok=True)
    results = {}
    for shape in args.shapes:
        if args.collect:
            r = collect(shape, args)
            if r is None:
                print(f"{shape}: no finished run in {args.work} or {args.archive}; left out", flush=True)
                continue
            results[shape] = r
        else:
            results[shape] = run_one(shape, args)
        print(f"{shape}: {json.dumps({k: v for k, v in results[shape].items() if not isinstance(v, dict)})}",
              flush=True)
    if not results:
        raise SystemExit("no finished run to report")
    logs = {s: os.path.join(REPO, r["folder"], "log.csv") for s, r in results.items()}
    figs = figures(results, args.out, logs)
    threads = args.threads
    if args.collect:    # (the runs' own thread counts, not this call's default)
        used = sorted({int(t["threads"]) for r in results.values() for t in r.get("timing", {}).values()
                       if "threads" in t})
        threads = ", ".join(map(str, used)) or "?"
    meta = {"n": args.n, "strain": args.strain, "strain_rate": args.strain_rate, "dt": args.dt,
            "confining": args.confining, "boundary": args.boundary, "aspect": args.aspect, "threads": threads,
            "cpu_count": os.cpu_count(), "figures": figs}
    from morpho.atomic import atomic_open

    with atomic_open(os.path.join(args.out, f"{args.tag}.json"), "w") as fh:
        json.dump({"meta": meta, "results": results}, fh, indent=1, default=float)
    with atomic_open(os.path.join(args.out, f"{args.tag}.md"), "w") as fh:
        fh.write(markdown(meta, results))
    print(markdown(meta, results))


def _wall(r):
    """Step-loop wall time of the three stages, ``total (a + b + c)`` in s, as far as they were timed: ``?`` for a
    stage run by a call whose record was lost, ``"t [k of m steps]"`` for a stage timed in part."""
    t = r.get("timing", {})
    stages = r.get("stages", {})
    parts, whole = [], True
    for st in ("expansion", "consolidation", "shear"):
        tm = t.get(st, {})
        if tm.get("run_s") is None:
            parts.append("?")
            whole = False
            continue
        done, total = tm.get("steps"), stages.get(st, {}).get("steps")
        if done is not None and total is not None and done < total:
            parts.append(f"{tm['run_s']:.0f} [{done} of {total} steps]")
            whole = False
        else:
            parts.append(f"{tm['run_s']:.0f}")
    if all(p == "?" for p in parts):
        return "n/a"
    if not whole:
        return "? (" + " + ".join(parts) + ")"
    return f"{sum(t[st]['run_s'] for st in ('expansion', 'consolidation', 'shear')):.0f} ({' + '.join(parts)})"


def _consolidation(c):
    """``steps (stop reason, unbalanced force ratio)``; records from before ``stop_reason`` existed have only
    ``converged``."""
    reason = c.get("stop_reason") or ("converged" if c.get("converged") else "max_steps")
    return f"{c.get('steps', 0)} ({reason}, {c.get('unbalanced_force', float('nan')):.2g})"


def markdown(meta, results):
    lines = [f"# Triaxial compression of four shapes (paper section 6.2, `scripts/triaxial_paper.py`)", "",
             f"{meta['n']} grains per specimen (Ottawa 20-30 grading), {meta['boundary']} boundary "
             f"(height / width {meta.get('aspect', 1.0):g}), confining "
             f"{meta['confining']:.4g} Pa, axial strain rate {meta['strain_rate']:g}/s to eps_z = {meta['strain']:g}, "
             f"dt {meta['dt']} s, kn/r = kt/r = 100 MPa, density x 1e6, friction 0.3 in shear (0 in preparation, "
             f"0.2 for PSEs); {meta['threads']} thread(s) on a {meta['cpu_count']}-core machine. Figures: "
             + ", ".join(f"`{p}`" for p in meta["figures"].values()) + ".", "",
             "| shape | dt (s) | consolidation steps (stop, unbalanced force) | void ratio after consolidation "
             "| coordination | peak q/p (at eps_z) | final q/p | "
             "final eps_v | max inertial number | shear particle-steps/s | wall s (expansion + consolidation + shear) "
             "| threads |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s, r in results.items():
        c = r.get("stages", {}).get("consolidation", {})
        tim = r.get("timing", {}).get("shear", {})
        pss = tim.get("particle_steps_per_s")
        lines.append(f"| {LABELS[s]} | {r.get('dt', float('nan')):.3g} | {_consolidation(c)} "
                     f"| {c.get('void_ratio', float('nan')):.3f} "
                     f"| {c.get('coordination', float('nan')):.2f} "
                     f"| {r.get('peak_q_over_p', float('nan')):.3f} ({r.get('peak_eps_z', float('nan')):.3f}) "
                     f"| {r.get('final_q_over_p', float('nan')):.3f} | {r.get('final_eps_v', float('nan')):.4f} "
                     f"| {r.get('max_inertial_number', float('nan')):.2e} "
                     f"| {('%.3g' % pss) if pss else 'resumed'} | {_wall(r)} "
                     f"| {tim.get('threads', meta['threads'])} |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
