"""Speed-accuracy trade of the contact tolerances e_l (collinearity), e_m (minimum LM step) and e_c (acceptance).

Group 1 contacting pairs (paper protocol, cold start): for each setting the fraction of depth and contact-point
relative errors below 1e-3, the 99th percentiles, the mean support calls and the time per pair (serial batch,
median of repeats). One tolerance is varied at a time around the defaults, plus an e_l x e_m grid. Writes
``benchmarks/contact_sweep.md``, ``.json`` and ``.png``.

Usage: ``python scripts/sweep_contact_tolerances.py [--n 5000] [--repeats 3] [--out benchmarks]``
"""
import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dem import contact as C  # noqa: E402
from dem import contact_pairs as CP  # noqa: E402

KEYS = ("shape_a", "pos_a", "quat_a", "shape_b", "pos_b", "quat_b")


def measure(P, repeats, **tol):
    kw = dict({k: P[k] for k in KEYS}, **tol)
    r = C.detect_pairs(**kw, threads=1)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        C.detect_pairs(**kw, threads=1)
        ts.append(time.perf_counter() - t0)
    depth = np.abs(r.overlap - P["depth"]) / P["depth"]
    pt = np.maximum(np.linalg.norm(r.point_a - P["point_a"], axis=1),
                    np.linalg.norm(r.point_b - P["point_b"], axis=1)) / P["r_mean"]
    return dict(tol=tol, us=1e6 * float(np.median(ts)) / len(depth), calls=float(r.support_calls.mean()),
                missed=int(np.sum(r.overlap <= 0)), depth_below=float(np.mean(depth < 1e-3)),
                point_below=float(np.mean(pt < 1e-3)), depth_p99=float(np.percentile(depth, 99)),
                point_p99=float(np.percentile(pt, 99)), lm_share=float(np.mean(r.method == 3)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="benchmarks")
    args = ap.parse_args(argv)
    P = CP.paper_pairs(1, args.n, (0.0, 0.01), seed=99)
    rows = []
    for e_l in (0.05, 1e-2, 1e-3, 1e-4, 1e-5, 1e-7):
        rows.append(dict(sweep="e_l", **measure(P, args.repeats, e_l=e_l)))
    for e_m in (1e-3, 1e-5, 1e-7, 1e-9):
        rows.append(dict(sweep="e_m", **measure(P, args.repeats, e_m=e_m)))
    for e_c in (1e-2, 1e-4, 1e-6, 1e-9):
        rows.append(dict(sweep="e_c", **measure(P, args.repeats, e_c=e_c)))
    for e_l in (0.05, 1e-3):
        for e_m in (1e-3, 1e-5):
            rows.append(dict(sweep="grid", **measure(P, args.repeats, e_l=e_l, e_m=e_m)))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "contact_sweep.json").write_text(json.dumps(dict(n=args.n, defaults=C.default_tolerances(), rows=rows),
                                                       indent=1))
    L = [f"# Contact tolerance sweep (group 1 contacting pairs, n = {args.n}, cold start, serial)", "",
         f"Defaults: {C.default_tolerances()}. Each row changes only the listed tolerance(s).", "",
         "| sweep | setting | us/pair | support calls | missed | depth err < 1e-3 | point err < 1e-3 | "
         "depth err p99 | point err p99 | decided by LM |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        setting = ", ".join(f"{k}={v:g}" for k, v in r["tol"].items())
        L.append(f"| {r['sweep']} | {setting} | {r['us']:.2f} | {r['calls']:.2f} | {r['missed']} | "
                 f"{100 * r['depth_below']:.2f}% | {100 * r['point_below']:.2f}% | {r['depth_p99']:.1e} | "
                 f"{r['point_p99']:.1e} | {100 * r['lm_share']:.1f}% |")
    L.append("")
    (out / "contact_sweep.md").write_text("\n".join(L))
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for sweep, mk in (("e_l", "o-"), ("e_m", "s-"), ("e_c", "^-")):
        rs = [r for r in rows if r["sweep"] == sweep]
        ax[0].plot([r["us"] for r in rs], [1 - r["depth_below"] for r in rs], mk, label=sweep)
        ax[1].plot([r["us"] for r in rs], [r["point_p99"] for r in rs], mk, label=sweep)
        for r in rs:
            ax[1].annotate(f"{list(r['tol'].values())[0]:g}", (r["us"], r["point_p99"]), fontsize=7)
    ax[0].set(xlabel="us per pair", ylabel="fraction of depth errors >= 1e-3", yscale="symlog",
              title="depth accuracy vs time")
    ax[0].set_yscale("symlog", linthresh=1e-4)
    ax[1].set(xlabel="us per pair", ylabel="99th percentile contact point error", yscale="log",
              title="contact point accuracy vs time")
    for a in ax:
        a.legend()
    fig.tight_layout()
    fig.savefig(out / "contact_sweep.png", dpi=120)
    print("\n".join(L))


if __name__ == "__main__":
    main()
