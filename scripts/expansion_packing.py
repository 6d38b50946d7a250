"""Expansion packing of paper section 6.1 (Fig. 21): grains on a lattice at half size, grown back in stages with
velocity resets, then consolidated by servo walls to 10 kPa; void ratio, mean coordination (with and without
rattlers), the coordination histogram and a snapshot.

Paper (5000 PSEs with the section 6.1 shape ranges): void ratio 0.501, mean coordination 7.834 (spheres 7.788).

    python scripts/expansion_packing.py --shapes paper --n 5000 --out benchmarks/expansion_packing
    python scripts/expansion_packing.py --shapes spheres --n 5000 --out benchmarks/expansion_packing

The contact law is the triaxial one of :mod:`dem.triaxial` (kn / r = kt / r = 100 MPa, no gravity, local damping
0.3, frictionless walls); only the dimensionless stiffness ``kn / (p d)`` matters for the packing, not the grain
size. The time step is a quarter of the engine's critical-step estimate of the 64 lightest full-size grains with
the packing's friction (the packing is static: the step only sets the cost). Writes
``<out>/<shapes>_<n>[_mu<friction>].json`` (+ ``.md`` table row, histogram PNG and snapshot PNG) and prints the
JSON.

Checkpoints and resume: every ``--checkpoint-every`` steps (and at the end of each stage) the run state goes to
``<run-dir>/checkpoint.npz`` (the one before kept as ``checkpoint.prev.npz``) with a live ``log.csv`` beside it
(``--run-dir``, default ``<out>/<tag>_run``). Killed at any moment, the same command resumes from the last
checkpoint and ends with the same packing, bit for bit (also with another ``--threads`` or ``--checkpoint-every``);
a command with another configuration (shapes, n, stress, friction, seed, step cap, or a changed default of
:class:`dem.triaxial.TriaxialConfig`) is refused with the differences named (``--force`` starts over).
``--stop-at-step S`` ends the command (exit status 3) at the first checkpoint at or after step ``S``: a long
packing can then be run in pieces, e.g. one per session.

    python scripts/expansion_packing.py --shapes paper --n 5000 --checkpoint-every 10000 \
        --run-dir /work/runs/expansion_5000 --out benchmarks/expansion_packing
"""
import argparse
import dataclasses
import json
import math
import os
import sys
import time

import numpy as np


def shapes_of(kind, n, seed):
    if kind == "paper":
        from dem.demo import paper_shapes
        return paper_shapes(n, seed=seed)
    if kind == "spheres":
        # spheres with the volume distribution of the paper's PSEs (same sizes, no shape)
        from dem.demo import paper_shapes
        from morpho.mass import mass_properties_batch
        v = mass_properties_batch(paper_shapes(n, seed=seed), 1.0)["volume"]
        r = (3 * v / (4 * math.pi)) ** (1 / 3)
        return np.column_stack([np.repeat(r[:, None], 6, axis=1), np.ones((n, 2))])
    raise ValueError(f"unknown shapes {kind!r}")


def stable_dt(rows, config, fraction=0.25):
    """``fraction`` x :func:`dem.triaxial.critical_step` of these grains at the packing's friction (a frictionless
    packing has no tangential or rolling stiffness to resolve)."""
    from dem.geomech.grains import critical_step
    return fraction * critical_step(config, rows, 2650.0, config.friction_consolidation)


class _Stop(Exception):
    """--stop-at-step reached (raised right after a checkpoint)."""


#: TriaxialConfig fields that do not change the packing (a resumed command may change them)
_NEUTRAL = ("threads", "checkpoint_every")


def _differences(a, b, prefix=""):
    keys = sorted(set(a) | set(b))
    out = []
    for k in keys:
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _differences(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}")
    return out


def resume_check(cfg, record, old):
    """``(cfg, differences)`` of a resume: ``record`` (this command's, updated in place) against ``old`` (the
    checkpoint's). A field added to TriaxialConfig after the checkpoint was written resumes with its old meaning
    (dem.triaxial's legacy value where its default changed, else the default): ``cfg`` and ``record`` take it."""
    from dem.geomech.config import LEGACY_DEFAULTS

    old = dict(old)
    old_cfg = dict(old.get("config", {}))
    fill = {k: LEGACY_DEFAULTS[k] for k in record["config"] if k not in old_cfg and k in LEGACY_DEFAULTS}
    if fill:
        cfg = dataclasses.replace(cfg, **fill)
        record["config"].update(fill)
    dflt = {f.name: f.default for f in dataclasses.fields(type(cfg))}
    old["config"] = dict({k: fill.get(k, dflt.get(k)) for k in record["config"] if k not in old_cfg}, **old_cfg)
    return cfg, _differences(record, old)


def run_packing(rows, cfg, run_dir, args_record, stop_at=None, force=False, report=None):
    """Expansion packing then consolidation of ``rows`` with checkpoints in ``run_dir`` (module docstring).

    Returns ``(sim, results)``; ``results`` has ``expansion`` and ``consolidation`` entries (steps, cumulative
    wall seconds, converged, stop_reason). Raises ``_Stop`` after the checkpoint at or after ``stop_at``.
    """
    from dem.geomech.boundaries import boundary_of
    from dem.geomech.grains import fingerprint, load_grains
    from dem.geomech.logs import StageLog
    from dem.geomech.records import load_resume, previous_path, save_checkpoint
    from dem.geomech.stages import Driver, begin_consolidation, build_expansion, consolidate, stage_reference
    from dem.geomech.stoprules import replay_rule

    rows, density = load_grains(rows, cfg.n, cfg.seed, cfg.scale)
    record = {"format": "expansion-packing-1", "args": args_record,
              "config": {k: v for k, v in cfg.to_dict().items() if k not in _NEUTRAL},
              "grains": fingerprint(rows, density)}
    os.makedirs(run_dir, exist_ok=True)
    ckpt = os.path.join(run_dir, "checkpoint.npz")
    if force:
        for name in ("checkpoint.npz", "checkpoint.prev.npz", "log.csv"):
            if os.path.exists(os.path.join(run_dir, name)):
                os.remove(os.path.join(run_dir, name))
    have = os.path.exists(ckpt) or os.path.exists(previous_path(ckpt))
    log = StageLog(os.path.join(run_dir, "log.csv"))
    t0 = time.time()
    elapsed0 = [0.0]

    def elapsed():
        return elapsed0[0] + time.time() - t0

    def save(sim, meta):
        save_checkpoint(ckpt, sim, dict(meta, elapsed=elapsed()))
        if report is not None:
            report(sim, meta)
        if stop_at is not None and sim.step >= stop_at and meta["stage"] != "consolidated":
            raise _Stop(sim.step)

    try:
        if have:
            sim, meta, _ = load_resume(ckpt)
            cfg, bad = resume_check(cfg, record, meta["record"])
            if bad:
                raise ValueError(f"the checkpoint in {run_dir} belongs to another packing (differs in: "
                                 f"{', '.join(bad)}); use --force to start over or another --run-dir")
            record = meta["record"]         # (the later checkpoints keep the record as it was written)
            elapsed0[0] = float(meta.get("elapsed", 0.0))
            log.truncate(sim.step, meta["stage"])
            info = meta["info"]
            sim.threads = cfg.threads
        else:
            log.truncate(-1)
            sim, info = build_expansion(rows, density, cfg)
            b = boundary_of(sim, cfg)
            meta = {"stage": "expansion", "info": info, "stage_start": 0, "record": record,
                    "ref": stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])}
            Driver(cfg, log=log).row(sim, b, meta["ref"], "expansion")
        sim.triaxial_info = info
        results = meta.get("results", {})

        def base(stage, **extra):
            return dict({"info": info, "results": results, "stage": stage, "record": record}, **extra)

        driver = Driver(cfg, log=log)
        driver.checkpoint = lambda s, m: save(s, base(m["stage"], ref=m["ref"], stage_start=m["stage_start"]))
        if meta["stage"] == "expansion":
            b = boundary_of(sim, cfg)
            driver.advance(sim, b, meta["ref"], "expansion", cfg.expansion_steps,
                           meta={"ref": meta["ref"], "stage_start": 0})
            results["expansion"] = {"steps": int(sim.step), "wall_s": elapsed()}
            sim, b = begin_consolidation(sim, cfg, info)
            ref = stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
            driver.row(sim, b, ref, "consolidation")
            meta = base("consolidation", ref=ref, stage_start=sim.step)
            save(sim, meta)
        if meta["stage"] == "consolidation":
            rule = replay_rule(cfg, log.path, meta["stage_start"], sim.step)
            sim, res = consolidate(sim, cfg, info, _driver=driver, _ref=meta["ref"], _start=meta["stage_start"],
                                   _rule=rule)
            results["consolidation"] = {"converged": res["converged"], "stop_reason": res["stop_reason"],
                                        "steps": int(sim.step - meta["stage_start"]),
                                        "wall_s": elapsed() - results["expansion"]["wall_s"]}
            meta = base("consolidated", ref=meta["ref"], stage_start=meta["stage_start"])
            save(sim, meta)
    finally:
        log.close()
    sim.triaxial_info = info
    return sim, results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shapes", choices=["paper", "spheres"], default="paper")
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--confining", type=float, default=10e3)
    ap.add_argument("--friction", type=float, default=0.0, help="grain friction during the packing")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--max-steps", type=int, default=200000, help="consolidation step cap")
    ap.add_argument("--out", default="benchmarks/expansion_packing")
    ap.add_argument("--checkpoint-every", type=int, default=10000, help="steps between checkpoints")
    ap.add_argument("--run-dir", default=None, help="checkpoints and live log (default <out>/<tag>_run)")
    ap.add_argument("--stop-at-step", type=int, default=None,
                    help="end (exit status 3) at the first checkpoint at or after this step; rerun to resume")
    ap.add_argument("--force", action="store_true", help="start over in --run-dir")
    ap.add_argument("--log-every", type=int, default=500, help="steps between rows of the live log")
    ap.add_argument("--expansion-steps", type=int, nargs=2, default=None, metavar=("GROWTH", "RELAX"),
                    help="steps of each growth and relaxation phase (default: dem.triaxial's)")
    ap.add_argument("--servo-integral-steps", default="default",
                    help="integral time of the consolidation's wall servo in steps, 'none' for a proportional servo "
                         "(default: TriaxialConfig's)")
    args = ap.parse_args(argv)
    if args.checkpoint_every < 1:
        ap.error("--checkpoint-every must be a positive number of steps")

    from dem import measure
    from dem.demo import render_snapshot
    from dem.geomech.config import TriaxialConfig

    rows = shapes_of(args.shapes, args.n, args.seed)
    extra = {}
    if args.servo_integral_steps != "default":
        try:
            extra["servo_integral_steps"] = (None if args.servo_integral_steps.lower() == "none"
                                             else int(args.servo_integral_steps))
        except ValueError:
            ap.error(f"--servo-integral-steps must be a number of steps or 'none', got {args.servo_integral_steps!r}")
    if args.expansion_steps is not None:
        extra = dict(expansion_growth_steps=args.expansion_steps[0], expansion_relax_steps=args.expansion_steps[1])
    cfg = TriaxialConfig(n=args.n, confining=args.confining, friction_consolidation=args.friction,
                         seed=args.seed, threads=args.threads, log_every=args.log_every,
                         consolidation_max_steps=args.max_steps, checkpoint_every=args.checkpoint_every, **extra)
    dt = stable_dt(rows, cfg)
    cfg = dataclasses.replace(cfg, dt=dt)
    tag = f"{args.shapes}_{args.n}" + (f"_mu{args.friction:g}" if args.friction else "")
    run_dir = args.run_dir or os.path.join(args.out, f"{tag}_run")
    args_record = {"shapes": args.shapes, "n": args.n, "confining": args.confining, "friction": args.friction,
                   "seed": args.seed, "max_steps": args.max_steps}

    def report(sim, meta):
        print(f"checkpoint: step {sim.step}, stage {meta['stage']}", file=sys.stderr, flush=True)

    try:
        sim, results = run_packing(rows, cfg, run_dir, args_record, stop_at=args.stop_at_step, force=args.force,
                                   report=report)
    except _Stop as stop:
        print(f"stopped at the checkpoint of step {stop.args[0]} in {run_dir}: rerun the same command to resume",
              file=sys.stderr)
        return 3
    except ValueError as exc:
        print(f"expansion_packing.py: {exc}", file=sys.stderr)
        return 2
    steps_exp = results["expansion"]["steps"]
    res = results["consolidation"]
    m = measure.measure(sim)
    hist = m["coordination_histogram"]
    hist_nr = m["coordination_histogram_no_rattlers"]
    os.makedirs(args.out, exist_ok=True)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5, 3.5))
    k = np.arange(len(hist))
    ax.bar(k - 0.2, hist / hist.sum(), 0.4, label="all grains")
    ax.bar(k[:len(hist_nr)] + 0.2, hist_nr / max(1, hist_nr.sum()), 0.4, label="without rattlers")
    ax.set_xlabel("coordination number")
    ax.set_ylabel("fraction of grains")
    ax.set_title(f"{args.shapes}, {args.n} grains, {args.confining / 1e3:g} kPa: e = {m['void_ratio']:.3f}, "
                 f"Z = {m['coordination']:.2f}", fontsize=8)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, f"{tag}_coordination.png"), dpi=110)
    plt.close(fig)
    from dem.geomech.boundaries import WallBoundary
    lo, hi = WallBoundary(sim).bounds()
    render_snapshot(sim, os.path.join(args.out, f"{tag}_snapshot.png"), lo, hi, title=f"{args.shapes}, {args.n}",
                    resolution=4)
    out = {"shapes": args.shapes, "n": args.n, "confining": args.confining, "friction": args.friction,
           "dt": dt, "void_ratio": m["void_ratio"], "porosity": m["porosity"], "coordination": m["coordination"],
           "coordination_no_rattlers": m["coordination_no_rattlers"], "n_rattlers": m["n_rattlers"],
           "coordination_histogram": hist.tolist(), "p": m["p"], "boundary_stress": m["boundary_stress"].tolist(),
           "unbalanced_force": m["unbalanced_force"], "converged": res["converged"],
           "stop_reason": res["stop_reason"],
           "steps_expansion": int(steps_exp), "steps_consolidation": res["steps"],
           "wall_s_expansion": results["expansion"]["wall_s"], "wall_s_consolidation": res["wall_s"],
           "threads": args.threads, "run_dir": run_dir,
           "particle_steps_per_s": args.n * (steps_exp + res["steps"]) / (results["expansion"]["wall_s"] +
                                                                         res["wall_s"]),
           "paper": {"paper": {"void_ratio": 0.501, "coordination": 7.834},
                     "spheres": {"coordination": 7.788}}[args.shapes],
           "command": "python scripts/expansion_packing.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    from morpho.atomic import atomic_open

    with atomic_open(os.path.join(args.out, f"{tag}.json"), "w") as fh:
        json.dump(out, fh, indent=1, default=float)
    with atomic_open(os.path.join(args.out, f"{tag}.md"), "w") as fh:
        fh.write("| shapes | n | p (kPa) | friction | void ratio | Z | Z no rattlers | rattlers | unbalanced | "
                 "converged | steps | wall s | paper |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
        fh.write(f"| {args.shapes} | {args.n} | {m['p'] / 1e3:.2f} | {args.friction} | {m['void_ratio']:.3f} | "
                 f"{m['coordination']:.3f} | {m['coordination_no_rattlers']:.3f} | {m['n_rattlers']} | "
                 f"{m['unbalanced_force']:.2g} | {res['converged']} ({res['stop_reason']}) | "
                 f"{steps_exp + res['steps']} | "
                 f"{out['wall_s_expansion'] + out['wall_s_consolidation']:.0f} | "
                 f"{out['paper']} |\n")
    print(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
