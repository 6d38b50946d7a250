"""Speed against accuracy in triaxial shear: the same consolidated specimen sheared with each narrow-phase preset
(``TriaxialConfig.accuracy_shear``: ``fast``, ``balanced``, ``precise``), side by side.

Specimen: a PSE library matched to a Sand Atlas table (``morpho library --match TABLE --n N --seed S``), prepared
as ``dem triaxial`` does (expansion packing, consolidation to ``--confining`` with grain friction 0.2, dt auto,
the consolidation on the ``precise`` preset, the triaxial default) once; then the shear (friction 0.3, walls,
drained, strain rate 0.01/s) to ``--strain`` from that one state for each preset, ``--repeats`` times interleaved
(one thread; the order rotates between repeats). Reported per preset: shear wall and CPU seconds (medians), particle-steps/s, the cost relative to
``precise``, narrow-phase support calls per contact evaluation, and the mechanics: peak q/p and its strain, q/p
and eps_v at the end, and their differences from the ``precise`` run. The repeats of one preset give the same
bits (checked), so the mechanics come from one run each.

    python scripts/bench_accuracy_shear.py [--table ottawa-0000009.csv] [--n 500] [--strain 0.1] [--repeats 3]

Run it alone on the machine. Writes ``benchmarks/accuracy_shear.json`` and ``benchmarks/accuracy_shear.md``.
"""
import argparse
import dataclasses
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

SAND_ATLAS = os.path.normpath(os.path.join(REPO, "..", "shared", "data", "sand_atlas"))
PRESETS = ("fast", "balanced", "precise")


def prepare(table, n, seed, confining, strain, log=print):
    """The consolidated specimen: ``(sim, config, result)`` (``result`` of :func:`dem.geomech.stages.consolidate`)."""
    from dem.geomech.config import TriaxialConfig
    from dem.geomech.grains import load_grains, resolve_dt
    from dem.geomech.stages import consolidate, expansion_packing
    from morpho.library import GrainLibrary

    lib = GrainLibrary.match_descriptors(table, n, seed=seed)
    cfg = TriaxialConfig(n=n, confining=confining, strain=strain, friction_consolidation=0.2, seed=seed,
                         threads=1)
    rows, density = load_grains(lib, n, seed)
    cfg = resolve_dt(cfg, rows, density)
    t0 = time.perf_counter()
    sim = expansion_packing(lib, n, cfg)
    sim, res = consolidate(sim, cfg)
    log(f"prepared {n} grains in {time.perf_counter() - t0:.0f} s: consolidation {res['stop_reason']}, "
        f"e {res['row']['void_ratio']:.4f}")
    return sim, cfg, res


def sheared(sim, cfg, accuracy):
    """One shear of ``sim`` on preset ``accuracy``: timings, counters and the q/p, eps_v history."""
    from dem.geomech.stages import shear

    rows = []
    c = dataclasses.replace(cfg, accuracy_shear=accuracy)
    w0, p0 = time.perf_counter(), time.process_time()
    out, res = shear(sim, c, progress=lambda ev: rows.append(ev["row"]) if ev.get("row") is not None else None)
    wall, cpu = time.perf_counter() - w0, time.process_time() - p0
    st = out.stage_counts()["pair"]
    h = hashlib.sha256(np.ascontiguousarray(out.positions).tobytes()).hexdigest()[:16]
    eps = np.array([r["eps_z"] for r in rows])
    qp = np.array([r["q"] / r["p"] if r["p"] > 0 else np.nan for r in rows])
    ev = np.array([r["eps_v"] for r in rows])
    return {"wall_s": wall, "cpu_s": cpu, "steps": res["steps"], "digest": h, "stats": st,
            "eps_z": eps.tolist(), "q_over_p": qp.tolist(), "eps_v": ev.tolist()}


def _support_per_eval(st):
    """Narrow-phase support calls per narrow-phase evaluation of a pair (None without evaluations)."""
    ev = st.get("narrow_separated", 0) + st.get("narrow_contact", 0)
    if not ev:
        return None
    return (st.get("support_calls_separated", 0) + st.get("support_calls_contact", 0)) / ev


def run(table, n, seed, confining, strain, repeats, log=print):
    cal = machine_calibration()
    sim, cfg, cres = prepare(table, n, seed, confining, strain, log)
    runs = {a: [] for a in PRESETS}
    for r in range(repeats):
        # the order rotates from one repeat to the next (no preset always first)
        for a in PRESETS[r % 3:] + PRESETS[:r % 3]:
            m = sheared(sim, cfg, a)
            runs[a].append(m)
            log(f"{a} repeat {r}: {m['wall_s']:.1f} s wall, {m['cpu_s']:.1f} s CPU, {m['steps']} steps")
    rows = []
    ref = runs["precise"][0]
    ref_peak = float(np.nanmax(ref["q_over_p"]))
    wall_ref = statistics.median(m["wall_s"] for m in runs["precise"])
    for a in PRESETS:
        m0 = runs[a][0]
        qp = np.array(m0["q_over_p"])
        i = int(np.nanargmax(qp))
        wall = statistics.median(m["wall_s"] for m in runs[a])
        rows.append({"accuracy": a, "wall_s": wall, "cpu_s": statistics.median(m["cpu_s"] for m in runs[a]),
                     "particle_steps_per_s": n * m0["steps"] / wall, "cost_vs_precise": wall / wall_ref,
                     "support_calls_per_eval": _support_per_eval(m0["stats"]),
                     "peak_q_over_p": float(qp[i]), "peak_eps_z": float(m0["eps_z"][i]),
                     "end_q_over_p": float(qp[-1]), "end_eps_v": float(m0["eps_v"][-1]),
                     "peak_diff_vs_precise": float(qp[i]) - ref_peak,
                     "end_q_over_p_diff_vs_precise": float(qp[-1]) - float(ref["q_over_p"][-1]),
                     "end_eps_v_diff_vs_precise": float(m0["eps_v"][-1]) - float(ref["eps_v"][-1]),
                     "same_bits_across_repeats": len({m["digest"] for m in runs[a]}) == 1,
                     "runs": runs[a]})
    return {"machine": machine(), **cal, "table": os.path.basename(table), "n": n, "seed": seed,
            "confining": confining, "strain": strain, "dt": cfg.dt, "repeats": repeats,
            "consolidation": {"stop_reason": cres["stop_reason"], "void_ratio": cres["row"]["void_ratio"],
                              "steps": cres["steps"]},
            "rows": rows}


def figure(out, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    for r in out["rows"]:
        m = r["runs"][0]
        ax[0].plot(m["eps_z"], m["q_over_p"], label=f"{r['accuracy']} ({r['cost_vs_precise']:.2f}x time)")
        ax[1].plot(m["eps_z"], m["eps_v"], label=r["accuracy"])
    ax[0].set_xlabel("axial strain")
    ax[0].set_ylabel("q / p")
    ax[1].set_xlabel("axial strain")
    ax[1].set_ylabel("volumetric strain (compression > 0)")
    ax[0].legend(fontsize=8)
    fig.suptitle(f"{out['n']} grains matched to {out['table']}, {out['confining'] / 1e3:g} kPa: shear per "
                 f"narrow-phase preset", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write(out, stem, command):
    write_json(stem + ".json", dict(out, command=command))
    figure(out, stem + ".png")
    lines = ["# Speed against accuracy in triaxial shear", "",
             f"`{command}` (`scripts/bench_accuracy_shear.py`, module docstring): {out['n']} grains matched to "
             f"{out['table']}, consolidated once to {out['confining'] / 1e3:g} kPa ({out['consolidation']['stop_reason']}, "
             f"e {out['consolidation']['void_ratio']:.4f}, dt {out['dt']:.3g} s), then sheared to "
             f"{out['strain']:g} axial strain on each preset, one thread, {out['repeats']} interleaved repeats "
             f"(medians). Machine calibration {out['calibration_s']:.3f} s. Figure: `accuracy_shear.png`.", ""]
    t = [[r["accuracy"], f"{r['wall_s']:.1f}", f"**{r['cost_vs_precise']:.2f}**", f"{r['particle_steps_per_s']:.3g}",
          "-" if r["support_calls_per_eval"] is None else f"{r['support_calls_per_eval']:.3f}",
          f"{r['peak_q_over_p']:.4f} ({r['peak_diff_vs_precise']:+.4f})", f"{r['peak_eps_z']:.4f}",
          f"{r['end_q_over_p']:.4f} ({r['end_q_over_p_diff_vs_precise']:+.4f})",
          f"{r['end_eps_v']:.5f} ({r['end_eps_v_diff_vs_precise']:+.5f})", r["same_bits_across_repeats"]]
         for r in out["rows"]]
    lines.append(md_table(["preset", "shear wall s", "time / precise", "particle-steps/s", "support calls / eval",
                           "peak q/p (vs precise)", "peak at eps_z", "end q/p (vs precise)", "end eps_v (vs precise)",
                           "repeats same bits"], t))
    atomic_write_text(stem + ".md", "\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--table", default="ottawa-0000009.csv", help="Sand Atlas table (in ../shared/data/sand_atlas)")
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--confining", type=float, default=100e3)
    ap.add_argument("--strain", type=float, default=0.1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(BENCH / "accuracy_shear"), help="output stem (.json, .md, .png)")
    args = ap.parse_args(argv)
    table = args.table if os.path.isabs(args.table) else os.path.join(SAND_ATLAS, args.table)
    if not os.path.isfile(table):
        ap.error(f"no Sand Atlas table {table}")
    if args.n < 2 or args.repeats < 1 or not 0 < args.strain < 0.99:
        ap.error("--n must be >= 2, --repeats >= 1 and 0 < --strain < 0.99")
    out = run(table, args.n, args.seed, args.confining, args.strain, args.repeats,
              log=lambda m: print(m, file=sys.stderr, flush=True))
    command = "python scripts/bench_accuracy_shear.py " + " ".join(argv if argv is not None else sys.argv[1:])
    write(out, args.out, command.strip())
    for r in out["rows"]:
        print(f"{r['accuracy']}: {r['cost_vs_precise']:.2f}x the time of precise, peak q/p {r['peak_q_over_p']:.4f}, "
              f"end eps_v {r['end_eps_v']:.5f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
