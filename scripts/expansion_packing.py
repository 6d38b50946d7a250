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
    from dem.triaxial import critical_step
    return fraction * critical_step(config, rows, 2650.0, config.friction_consolidation)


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
    args = ap.parse_args(argv)

    from dem import measure
    from dem.demo import render_snapshot
    from dem.triaxial import TriaxialConfig, consolidate, expansion_packing

    rows = shapes_of(args.shapes, args.n, args.seed)
    cfg = TriaxialConfig(n=args.n, confining=args.confining, friction_consolidation=args.friction,
                         seed=args.seed, threads=args.threads, log_every=500, consolidation_max_steps=args.max_steps)
    dt = stable_dt(rows, cfg)
    cfg = dataclasses.replace(cfg, dt=dt)
    t0 = time.time()
    sim = expansion_packing(rows, args.n, cfg)
    t1 = time.time()
    steps_exp = sim.step
    sim, res = consolidate(sim, cfg)
    t2 = time.time()
    m = measure.measure(sim)
    hist = m["coordination_histogram"]
    hist_nr = m["coordination_histogram_no_rattlers"]
    os.makedirs(args.out, exist_ok=True)
    tag = f"{args.shapes}_{args.n}" + (f"_mu{args.friction:g}" if args.friction else "")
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
    from dem.triaxial import _Walls
    lo, hi = _Walls(sim).bounds()
    render_snapshot(sim, os.path.join(args.out, f"{tag}_snapshot.png"), lo, hi, title=f"{args.shapes}, {args.n}",
                    resolution=4)
    out = {"shapes": args.shapes, "n": args.n, "confining": args.confining, "friction": args.friction,
           "dt": dt, "void_ratio": m["void_ratio"], "porosity": m["porosity"], "coordination": m["coordination"],
           "coordination_no_rattlers": m["coordination_no_rattlers"], "n_rattlers": m["n_rattlers"],
           "coordination_histogram": hist.tolist(), "p": m["p"], "boundary_stress": m["boundary_stress"].tolist(),
           "unbalanced_force": m["unbalanced_force"], "converged": res["converged"],
           "steps_expansion": int(steps_exp), "steps_consolidation": res["steps"],
           "wall_s_expansion": t1 - t0, "wall_s_consolidation": t2 - t1, "threads": args.threads,
           "particle_steps_per_s": args.n * (steps_exp + res["steps"]) / (t2 - t0),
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
                 f"{m['unbalanced_force']:.2g} | {res['converged']} | {steps_exp + res['steps']} | {t2 - t0:.0f} | "
                 f"{out['paper']} |\n")
    print(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
