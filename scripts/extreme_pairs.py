"""A million random extreme pairs through the contact kernel: NaN, missed and wrong-sign contacts, cost.

Pairs from :func:`dem.contact_pairs.extreme_pairs` (eps 0.05-1.95, aspect ratios to 50:1, size ratios to 20:1, random
rotations, axis-aligned normals, shallow/deep/touching/tiny/separated depths, coincident centres), in chunks.
A contact is *certain* for coincident centres, or when a constructed contact point lies strictly inside the other
body and the depth exceeds 1e-6 of the size (below that the pair is touching within rounding); a pair is certainly
*separated* when d < 0 (a separating plane exists by construction). Writes ``benchmarks/contact_extremes.json`` and
``benchmarks/contact_extremes.md``.

Usage: ``python scripts/extreme_pairs.py [--n 1000000] [--chunk 100000] [--out benchmarks]``
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np

from dem import contact as C
from dem import contact_pairs as CP

KEYS = ("shape_a", "pos_a", "quat_a", "shape_b", "pos_b", "quat_b")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--chunk", type=int, default=100_000)
    ap.add_argument("--out", default="benchmarks")
    args = ap.parse_args(argv)
    modes = ["shallow", "separated", "deep", "touching", "tiny", "coincident"]
    tot = dict(pairs=0, nan=0, false_contacts=0, certain=0, missed=0, above_construction=0, seconds=0.0)
    per = {m: dict(pairs=0, calls=0, missed=0, false=0, above=0, methods=np.zeros(len(C.METHODS), int))
           for m in modes}
    max_calls = 0
    seed = 0
    while tot["pairs"] < args.n:
        n = min(args.chunk, args.n - tot["pairs"])
        P = CP.extreme_pairs(n, seed=10_000 + seed)
        seed += 1
        t0 = time.perf_counter()
        r = C.detect_pairs(**{k: P[k] for k in KEYS})
        tot["seconds"] += time.perf_counter() - t0
        bad = ~(np.isfinite(r.overlap) & np.all(np.isfinite(r.normal), axis=1)
                & np.all(np.isfinite(r.point_a), axis=1) & np.all(np.isfinite(r.point_b), axis=1))
        certain, size = CP.certain_contacts(P)
        missed = certain & (r.overlap <= 0)
        false = P["separated"] & (r.overlap > 0)
        above = (P["depth"] > 0) & ~P["coincident"] & (r.overlap > P["depth"] * (1 + 1e-3) + 1e-8 * size)
        tot["pairs"] += n
        tot["nan"] += int(bad.sum())
        tot["false_contacts"] += int(false.sum())
        tot["certain"] += int(certain.sum())
        tot["missed"] += int(missed.sum())
        tot["above_construction"] += int(above.sum())
        max_calls = max(max_calls, int(r.support_calls.max()))
        for m in modes:
            k = P["mode"] == m
            per[m]["pairs"] += int(k.sum())
            per[m]["calls"] += int(r.support_calls[k].sum())
            per[m]["missed"] += int(missed[k].sum())
            per[m]["false"] += int(false[k].sum())
            per[m]["above"] += int(above[k].sum())
            per[m]["methods"] += np.bincount(r.method[k], minlength=len(C.METHODS))
    tot["max_support_calls"] = max_calls
    tot["us_per_pair_threads"] = 1e6 * tot["seconds"] / tot["pairs"]
    res = dict(total=tot, modes={m: dict(pairs=v["pairs"], mean_calls=v["calls"] / max(v["pairs"], 1),
                                         missed=v["missed"], false_contacts=v["false"],
                                         above_construction=v["above"],
                                         methods={C.METHODS[i]: int(c) for i, c in enumerate(v["methods"]) if c})
                                 for m, v in per.items()},
               tolerances=C.default_tolerances())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "contact_extremes.json").write_text(json.dumps(res, indent=1))
    L = [f"# {tot['pairs']} random extreme pairs", "",
         "eps 0.05-1.95 (10% exactly at the ends), aspect ratios to 50:1, size ratios to 20:1, random rotations, "
         "20% axis-aligned normals; default tolerances.", "",
         f"- NaN (any output): {tot['nan']}",
         f"- wrong-sign contacts (pairs separated by construction): {tot['false_contacts']}",
         f"- missed contacts: {tot['missed']} of {tot['certain']} certain contacts",
         f"- depth above the construction value d (a worse local minimum; > 1e-3 d + 1e-8 size): "
         f"{tot['above_construction']}",
         f"- wall time {tot['seconds']:.1f} s ({tot['us_per_pair_threads']:.2f} us/pair, OpenMP threads), "
         f"max support calls for one pair {max_calls}", "",
         "| mode | pairs | mean support calls | missed | wrong sign | above construction | deciding paths |",
         "|---|---|---|---|---|---|---|"]
    for m, v in res["modes"].items():
        L.append(f"| {m} | {v['pairs']} | {v['mean_calls']:.1f} | {v['missed']} | {v['false_contacts']} | "
                 f"{v['above_construction']} | " + ", ".join(f"{k} {c}" for k, c in v["methods"].items()) + " |")
    L.append("")
    (out / "contact_extremes.md").write_text("\n".join(L))
    print("\n".join(L))


if __name__ == "__main__":
    main()
