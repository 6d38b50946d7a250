"""Undrained (constant-volume) triaxial paths of a loose and a dense specimen -> benchmarks/triaxial_undrained.md
and benchmarks/triaxial_undrained.png (effective stress paths q-p' and q, u against eps_z).

Both specimens: the same grains (a library, e.g. ``morpho library --match ottawa-0000009.csv --n 300``), expansion
packing and isotropic consolidation at ``--confining``; the dense one prepared frictionless, the loose one at
friction ``--loose-friction``; both sheared undrained (``TriaxialConfig.drainage = "undrained"``) at friction
``--friction-shear`` to ``--strain``. Each run is resumable in ``--work/<state>/`` (rerun the script).

Usage::

    python scripts/triaxial_undrained.py --library lib.json --n 300 --strain 0.05
"""
import argparse
import json
import os
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--library", required=True)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--confining", type=float, default=100e3)
    ap.add_argument("--strain", type=float, default=0.05)
    ap.add_argument("--strain-rate", type=float, default=0.01)
    ap.add_argument("--boundary", choices=["walls", "periodic"], default="walls")
    ap.add_argument("--loose-friction", type=float, default=0.5)
    ap.add_argument("--friction-shear", type=float, default=0.5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--work", default=os.path.join(REPO, "build", "triaxial_undrained"))
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks"))
    args = ap.parse_args(argv)

    import numpy as np

    from dem.geomech.config import TriaxialConfig
    from dem.geomech.logs import read_log
    from dem.geomech.triaxial import run_triaxial
    from dem.writers import save_png

    runs = {}
    for state, fc in (("dense", 0.0), ("loose", args.loose_friction)):
        cfg = TriaxialConfig(n=args.n, confining=args.confining, strain=args.strain, strain_rate=args.strain_rate,
                             friction_consolidation=fc, friction_shear=args.friction_shear, boundary=args.boundary,
                             drainage="undrained", threads=args.threads)
        out = os.path.join(args.work, state)
        t0 = time.time()
        s = run_triaxial(args.library, out, cfg)
        s.pop("simulation", None)
        s["wall_s_this_call"] = time.time() - t0
        runs[state] = (s, read_log(os.path.join(out, "log.csv")), cfg)
        print(state, json.dumps(s["undrained"]), flush=True)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    for state, (s, log, cfg) in runs.items():
        sh = log["stage"] == "shear"
        p, q, ez = log["p"][sh] / 1e3, log["q"][sh] / 1e3, log["eps_z"][sh]
        u = (log["p"][sh][0] + log["q"][sh] / 3 - log["p"][sh]) / 1e3
        lab = f"{state} (e = {s['stages']['consolidation']['void_ratio']:.3f})"
        ax[0].plot(p, q, "-", label=lab)
        ax[1].plot(ez, q, "-", label=lab)
        ax[2].plot(ez, u, "-", label=lab)
    p0 = args.confining / 1e3
    ax[0].plot([p0, p0 + 100], [0, 300], "k:", lw=0.8, label="drained total stress path (slope 3)")
    ax[0].set_xlabel("p' (kPa)")
    ax[0].set_ylabel("q (kPa)")
    ax[1].set_xlabel("eps_z")
    ax[1].set_ylabel("q (kPa)")
    ax[2].set_xlabel("eps_z")
    ax[2].set_ylabel("excess pore pressure u = p0 + q/3 - p' (kPa)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(f"undrained triaxial, {args.n} grains ({os.path.basename(args.library)}), {args.boundary}, "
                 f"confining {p0:g} kPa", fontsize=10)
    fig.tight_layout()
    png = os.path.join(args.out, "triaxial_undrained.png")
    save_png(fig, png)

    lines = ["# Undrained (constant-volume) triaxial compression (`scripts/triaxial_undrained.py`)", "",
             f"{args.n} grains of `{os.path.basename(args.library)}`, {args.boundary}, confining "
             f"{args.confining:g} Pa, dt auto, strain rate {args.strain_rate:g}/s to eps_z = {args.strain:g}, "
             f"friction {args.friction_shear:g} in shear; dense: prepared frictionless, loose: prepared at friction "
             f"{args.loose_friction:g}. `dem triaxial ... --drainage undrained`: the lateral walls open at half the "
             "axial rate each (exact exponential), so V = Lx Ly Lz stays constant to rounding; p' and q are the "
             "Love-Weber stress of the contacts (the effective stress), u = p0 + q/3 - p' the excess pore "
             "pressure of a conventional undrained test (total cell pressure constant). Figure: "
             "`benchmarks/triaxial_undrained.png`.", "",
             "| specimen | void ratio (consolidated) | stop reason | p0 (kPa) | p' final (kPa) | p' min (kPa) | "
             "q final (kPa) | u final (kPa) | max abs eps_v | wall s (this call) |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for state, (s, log, cfg) in runs.items():
        c, u = s["stages"]["consolidation"], s["undrained"]
        lines.append(f"| {state} | {c['void_ratio']:.3f} | {c['stop_reason']} | {u['p0'] / 1e3:.1f} | "
                     f"{u['p_final'] / 1e3:.1f} | {u['p_min'] / 1e3:.1f} | {u['q_final'] / 1e3:.1f} | "
                     f"{u['pore_pressure_final'] / 1e3:.1f} | {u['max_abs_eps_v']:.1e} | "
                     f"{s['wall_s_this_call']:.0f} |")
    with open(os.path.join(args.out, "triaxial_undrained.json"), "w") as fh:
        json.dump({k: v[0] for k, v in runs.items()}, fh, indent=1, default=float)
    with open(os.path.join(args.out, "triaxial_undrained.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
