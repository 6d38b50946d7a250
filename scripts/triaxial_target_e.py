"""Paper section 6.2 at the paper's void ratios: the four shapes of ``scripts/triaxial_paper.py`` (same libraries,
same pipeline) each prepared to its void ratio after consolidation (spheres 0.633, ellipsoids 0.583,
superellipsoids 0.481, PSEs 0.502) by :func:`dem.geomech.density.run_triaxial_at_density` (preparation-friction
calibration, tolerance 0.005), then sheared. One shape at a time; each run resumes (its ``density.json`` trials and
its checkpoints) when the script is started again with the same arguments::

    python scripts/triaxial_target_e.py --n 1000 --strain 0.15 --threads 1 --out benchmarks/triaxial_target_e

Writes ``OUT/results.json`` (after every shape), ``OUT/README.md`` (table: target e, achieved e, preparation
friction, calibration trials, peak q/p, final q/p, final eps_v, softening and dilation, wall time) and the three
figures of ``triaxial_paper.py`` in ``OUT`` (q/p, eps_v and fabric against eps_z). A target outside the range the
library reaches (``e_min`` frictionless to ``e_max`` at preparation friction 1) is reported as such, with the
range.
"""
import argparse
import json
import os
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "scripts"))

#: void ratios of the paper's section 6.2 specimens after consolidation
PAPER_E = {"sphere": 0.633, "ellipsoid": 0.583, "superellipsoid": 0.481, "pse": 0.502}


def run_shape(shape, args):
    from triaxial_paper import library
    from dem.geomech.config import TriaxialConfig
    from dem.geomech.logs import read_log
    from dem.geomech.density import run_triaxial_at_density

    cfg = TriaxialConfig(n=args.n, confining=args.confining, strain=args.strain, strain_rate=args.strain_rate,
                         dt=args.dt, friction_shear=0.3, seed=args.seed, threads=args.threads,
                         log_every=args.log_every, checkpoint_every=args.checkpoint_every,
                         plateau_window=args.plateau_window, boundary=args.boundary)
    tail = "" if args.boundary == "walls" else f"_{args.boundary}"
    out = os.path.join(args.work, f"{shape}_n{args.n}_strain{args.strain:g}{tail}")
    t0 = time.time()

    def trial(t):
        print(f"{shape}: trial {t['trial']}: friction {t['friction']:.5g} -> e {t['void_ratio']:.4f} "
              f"({t['stop_reason']}, {time.time() - t0:.0f} s)", flush=True)

    rec = {"shape": shape, "target": PAPER_E[shape], "folder": os.path.relpath(out, REPO), "status": "complete",
           "threads": args.threads}
    lib = library(shape, args.n, args.seed)
    try:
        s = run_triaxial_at_density(lib, out, cfg, void_ratio=PAPER_E[shape], trial_progress=trial)
    except ValueError as exc:
        if "outside the range" not in str(exc) or not args.nearest_limit:
            rec.update(status="refused", error=str(exc), wall_s=time.time() - t0)
            return rec
        # the target is out of reach: shear the specimen of the nearest limit instead (said so in the table)
        with open(os.path.join(out, "density.json"), encoding="utf-8") as fh:
            tr = {t["friction"]: t["void_ratio"] for t in json.load(fh)["trials"]}
        e_min, e_max = tr[0.0], tr[max(tr)]
        near = e_min if abs(e_min - PAPER_E[shape]) < abs(e_max - PAPER_E[shape]) else e_max
        print(f"{shape}: {exc}; shearing the nearest limit e {near:.4f} instead", flush=True)
        rec.update(status="nearest limit", refused=str(exc))
        s = run_triaxial_at_density(lib, out, cfg, void_ratio=near, trial_progress=trial)
    s.pop("simulation", None)
    c = s["stages"]["consolidation"]
    log = read_log(os.path.join(out, "log.csv"))
    sh = log["stage"] == "shear"
    qp = log["q"][sh] / log["p"][sh]
    ev = log["eps_v"][sh]
    rec.update(achieved=c["void_ratio"], friction=c["preparation_friction"],
               iterations=c["density_iterations"], e_min=s["density"]["e_min"], e_max=s["density"]["e_max"],
               coordination=c["coordination"], peak_q_over_p=s["peak_q_over_p"], peak_eps_z=s["peak_eps_z"],
               final_q_over_p=s["final_q_over_p"], final_eps_v=s["final_eps_v"], max_eps_v=float(ev.max()),
               softens=bool(s["final_q_over_p"] < 0.95 * s["peak_q_over_p"]),
               dilates=bool(s["final_eps_v"] < float(ev.max()) - 1e-3), wall_s=time.time() - t0,
               trials=[(t["friction"], t["void_ratio"]) for t in s["density"]["trials"]])
    return rec


def markdown(meta, results):
    lines = ["# Section 6.2 at the paper's void ratios (`scripts/triaxial_target_e.py`)", "",
             f"{meta['n']} grains per specimen (the libraries of `scripts/triaxial_paper.py`), {meta['boundary']} "
             f"boundary, confining "
             f"{meta['confining']:.4g} Pa, axial strain rate {meta['strain_rate']:g}/s to eps_z = {meta['strain']:g}, "
             f"dt {meta['dt']}, friction 0.3 in shear; preparation friction calibrated "
             f"(`dem.geomech.density`, tolerance 0.005); a {meta['cpu_count']}-core machine (threads per run in the "
             "table; wall s: calibration trials, the chosen trial's preparation and the shear).", "",
             "| shape | target e | achieved e | range e_min-e_max | preparation friction | trials | peak q/p (eps_z) "
             "| final q/p | max eps_v | final eps_v | softens | dilates | threads | wall s |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---:|---:|"]
    for r in results.values():
        if r["status"] == "refused":
            lines.append(f"| {r['shape']} | {r['target']} | refused: {r.get('error', r['status'])} "
                         f"| | | | | | | | | | {r.get('threads', meta['threads'])} | {r.get('wall_s', 0):.0f} |")
            continue
        mark = "" if r["status"] == "complete" else " (nearest limit: target out of range)"
        lines.append(f"| {r['shape']} | {r['target']} | {r['achieved']:.4f}{mark} | {r['e_min']:.4f}-{r['e_max']:.4f} "
                     f"| {r['friction']:.4g} | {r['iterations']} | {r['peak_q_over_p']:.3f} ({r['peak_eps_z']:.3f}) "
                     f"| {r['final_q_over_p']:.3f} | {r['max_eps_v']:.4f} | {r['final_eps_v']:.4f} "
                     f"| {'yes' if r['softens'] else 'no'} | {'yes' if r['dilates'] else 'no'} "
                     f"| {r.get('threads', meta['threads'])} | {r['wall_s']:.0f} |")
    lines += ["", "eps_v = ln(V0 / V), contraction positive: 'dilates' = the final eps_v is below its maximum "
              "(the specimen expands after its initial contraction); 'softens' = final q/p below 0.95 x peak.", ""]
    return "\n".join(lines)


RUN_FILES = ("log.csv", "summary.json", "density.json")


def collect(args, meta, results):
    """``--collect``: merge results, copy each run's files into ``OUT/<shape>/``, write table and figures."""
    import shutil
    from morpho.atomic import atomic_open
    from triaxial_paper import figures

    for extra in args.collect:
        with open(extra, encoding="utf-8") as fh:
            data = json.load(fh)
        for shape, r in data["results"].items():
            r = dict(r)
            r.setdefault("threads", data.get("meta", {}).get("threads"))
            src = os.path.join(REPO, r["folder"])
            if not os.path.exists(os.path.join(src, "log.csv")):
                # a run folder that is gone: its files were kept beside the results.json
                src = os.path.dirname(os.path.abspath(extra))
            r["_src"] = src
            results[shape] = r
    for shape, r in results.items():
        src = r.pop("_src", os.path.join(REPO, r["folder"]))
        if r["status"] == "refused":
            continue
        dst = os.path.join(args.out, shape)
        os.makedirs(dst, exist_ok=True)
        for name in RUN_FILES:
            a, b = os.path.join(src, name), os.path.join(dst, name)
            if not os.path.exists(a):
                raise FileNotFoundError(f"{shape}: no {name} in {src}")
            if os.path.abspath(a) != os.path.abspath(b):
                shutil.copyfile(a, b)
        r["folder"] = os.path.relpath(dst, REPO)
    done = {s: r for s, r in results.items() if r["status"] != "refused"}
    meta["threads"] = sorted({r.get("threads") for r in results.values() if r.get("threads")})
    meta["figures"] = figures(done, args.out, {s: os.path.join(REPO, r["folder"], "log.csv") for s, r in done.items()})
    with atomic_open(os.path.join(args.out, "results.json"), "w") as fh:
        json.dump({"meta": meta, "results": results}, fh, indent=1)
    with atomic_open(os.path.join(args.out, "README.md"), "w") as fh:
        fh.write(markdown(meta, results))
    print(markdown(meta, results))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--strain", type=float, default=0.15)
    ap.add_argument("--strain-rate", type=float, default=0.01)
    ap.add_argument("--confining", type=float, default=100e3)
    ap.add_argument("--dt", type=lambda s: s if s == "auto" else float(s), default="auto")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--boundary", choices=("walls", "periodic"), default="walls",
                    help="rigid walls (the paper's; their wall layer raises e on a small specimen) or a periodic "
                         "cell")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--log-every", type=int, default=2000)
    ap.add_argument("--checkpoint-every", type=int, default=20000)
    ap.add_argument("--plateau-window", type=int, default=20000)
    ap.add_argument("--no-nearest-limit", dest="nearest_limit", action="store_false",
                    help="report a target out of range only (default: also shear the nearest limit's specimen)")
    ap.add_argument("--shapes", nargs="+", default=["pse", "sphere", "ellipsoid", "superellipsoid"],
                    choices=list(PAPER_E))
    ap.add_argument("--work", default=os.path.join(REPO, "build", "triaxial_target_e"))
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "triaxial_target_e"))
    ap.add_argument("--collect", nargs="*", metavar="RESULTS_JSON", default=None,
                    help="run nothing: merge OUT/results.json with these results.json files (shapes run in other "
                         "processes or sessions; a later file wins), keep each run's log.csv, summary.json and "
                         "density.json in OUT/<shape>/, and rebuild the table and the figures")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    from morpho.atomic import atomic_open
    from triaxial_paper import figures

    path = os.path.join(args.out, "results.json")
    results = {}
    if os.path.exists(path):
        with open(path, encoding="utf-8") as fh:
            results = json.load(fh).get("results", {})
    meta = {"n": args.n, "boundary": args.boundary, "strain": args.strain, "strain_rate": args.strain_rate, "dt": args.dt,
            "confining": args.confining, "threads": args.threads, "cpu_count": os.cpu_count()}
    if args.collect is not None:
        collect(args, meta, results)
        return
    for shape in args.shapes:
        results[shape] = run_shape(shape, args)
        print(f"{shape}: {json.dumps(results[shape])}", flush=True)
        done = {s: r for s, r in results.items() if r["status"] != "refused"}
        if done:
            meta["figures"] = figures(done, args.out, {s: os.path.join(REPO, r["folder"], "log.csv")
                                                       for s, r in done.items()})
        with atomic_open(path, "w") as fh:
            json.dump({"meta": meta, "results": results}, fh, indent=1)
        with atomic_open(os.path.join(args.out, "README.md"), "w") as fh:
            fh.write(markdown(meta, results))
    print(markdown(meta, results))


if __name__ == "__main__":
    main()
