"""Build-time pages of the documentation: the speed/accuracy tables and plots, and the command-line help.

A Sphinx extension (``conf.py`` lists ``_ext.generated``): on ``builder-inited`` it reads ``benchmarks/*.json`` and
writes reStructuredText fragments and PNG figures into ``docs/generated/`` (ignored by git, excluded from the
document list, pulled in by ``.. include::`` and ``.. image::`` in ``speed_accuracy.rst``), and runs ``--help`` of
every command into ``docs/generated/cli_*.txt`` (pulled in by ``cli.rst``). No number of the speed/accuracy page is
written by hand: every table cell and every plotted point comes from the JSON files that the benchmark scripts
wrote. Run directly (``python docs/_ext/generated.py``) to regenerate the fragments without Sphinx.
"""
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1]
ROOT = DOCS.parent
BENCH = ROOT / "benchmarks"
OUT = DOCS / "generated"

log = logging.getLogger(__name__)

# the commands whose --help goes into the command-line page, in page order
CLI_COMMANDS = [
    ("morpho", []), ("morpho", ["fit"]), ("morpho", ["describe"]), ("morpho", ["library"]), ("morpho", ["export"]),
    ("morpho", ["mass"]), ("morpho", ["demo"]),
    ("dem", []), ("dem", ["run"]), ("dem", ["demo"]), ("dem", ["triaxial"]),
]


def _load(name):
    with open(BENCH / name, encoding="utf-8") as f:
        return json.load(f)


def _fmt(x, digits=3):
    """A number as a short string: ``digits`` significant digits, no exponent for ordinary magnitudes."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e5):
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}"


def _pct(x, digits=3):
    return "-" if x is None else f"{100 * x:.{digits}g}%"


def _table(header, rows, widths=None):
    """An rst ``list-table`` (header row + rows of strings)."""
    out = [".. list-table::", "   :header-rows: 1", ""]
    if widths:
        out.insert(2, "   :widths: " + " ".join(str(w) for w in widths))
    for row in [header] + rows:
        out.append("   * - " + str(row[0]))
        out.extend("     - " + str(c) for c in row[1:])
    return "\n".join(out) + "\n"


def _write(name, text):
    OUT.mkdir(exist_ok=True)
    path = OUT / name
    if not path.exists() or path.read_text(encoding="utf-8") != text:   # unchanged fragments keep their mtime
        path.write_text(text, encoding="utf-8")


def _logx(ax):
    """Log x axis with plain-number tick labels (1, 2, 5 per decade)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())


def _figure(fig, name):
    """Save a figure into docs/generated/ and close it."""
    OUT.mkdir(exist_ok=True)
    fig.savefig(OUT / name, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt
    plt.close(fig)


# --------------------------------------------------------------------------------------------------- fit presets
FIT_CONDITIONS = [("clean", False, "clean"), ("noise2", False, "2% noise"), ("outliers30", True, "30% outliers (robust)"),
                  ("partial60", False, "60% partial view")]
PRESETS = ("fast", "balanced", "accurate")


def fit_presets(plt):
    d = _load("fit.json")
    syn = {(r["config"], r["condition"], r["robust"]): r for r in d["synthetic"]}
    header = ["preset"] + [f"IoU, {label}" for _, _, label in FIT_CONDITIONS] + [
        "ms at 3000 points: lm (default)", "ceres", "goal (ms)"]
    rows = []
    for p in PRESETS:
        row = [f"``{p}``"]
        for cond, robust, _ in FIT_CONDITIONS:
            r = syn.get((p, cond, robust))
            row.append(_fmt(r["iou_median"]) if r else "-")
        for variant in ("lm", "ceres"):
            t = d["timing"].get(f"{p}/{variant}/3000")
            row.append(_fmt(t["cpu_median_ms"], 2) if t else "-")
        row.append(_fmt(d["goals_ms_3000"].get(p)))
        rows.append(row)
    text = (f"{d['n_grains']} random PSEs (paper Table 1 group 1), 2000 points, median volumetric IoU with the true "
            f"solid; CPU ms per grain at 3000 clean points on one core (median over {d['n_timing']} grains of the "
            f"fastest of {d['timing_repeats']} runs; machine: {d['machine']}, calibration figure "
            f"{_fmt(d['calibration']['calibration_s'])} s).\n\n" + _table(header, rows))
    snow = d.get("snow")
    if snow:
        srows = []
        for key, r in snow["presets"].items():
            srows.append([f"``{key}``", _pct(r["abs_volume_error_median"]), _pct(r["abs_volume_error_p90"]),
                          _fmt(r["iou_mask_median"]), _pct(r["converged_fraction"]), _fmt(r["cpu_median_ms"], 2),
                          _fmt(r.get("eps1_std_median")), _fmt(r.get("eps2_std_median"))])
        text += (f"\nOn the real snow scan ({snow['n_grains']} interior grains, median "
                 f"{_fmt(snow['n_points_median'])} surface points per grain), against the voxel grains:\n\n"
                 + _table(["preset / backend", "abs. volume error (median)", "(90th percentile)", "mask IoU",
                           "converged", "CPU ms per grain", "std eps1 (median)", "std eps2 (median)"], srows))
    _write("speed_fit.rst", text)

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    ax = axes[0]
    for variant, marker in (("lm", "o"), ("ceres", "s"), ("ceres+numpy", "^")):
        for n_points, colour in ((2000, "C0"), (3000, "C1"), (5000, "C2")):
            xs, ys = [], []
            for p in PRESETS:
                t = d["timing"].get(f"{p}/{variant}/{n_points}")
                if t:
                    xs.append(t["cpu_median_ms"])
                    ys.append(t["iou_median"])
            ax.plot(xs, ys, marker=marker, color=colour, ls="-" if variant == "lm" else ":",
                    label=f"{variant}, {n_points} pts")
    _logx(ax)
    ax.set_xlabel("CPU ms per grain (one core)")
    ax.set_ylabel("median IoU (clean)")
    ax.set_title("fit presets: fast -> balanced -> accurate")
    ax.legend(fontsize=6, ncol=3)
    ax = axes[1]
    for j, (cond, robust, label) in enumerate(FIT_CONDITIONS):
        ious = [syn[(p, cond, robust)]["iou_median"] if (p, cond, robust) in syn else float("nan") for p in PRESETS]
        ax.bar([i + 0.2 * j for i in range(3)], ious, width=0.2, label=label)
    ax.set_xticks([i + 0.3 for i in range(3)], PRESETS)
    low = min(r["iou_median"] for (c, cond, robust), r in syn.items() if c in PRESETS
              and (cond, robust) in {(a, b) for a, b, _ in FIT_CONDITIONS})
    ax.set_ylim(low - 0.2 * (1 - low), 1.0)
    ax.set_ylabel("median IoU")
    ax.set_title("accuracy per condition")
    ax.legend(fontsize=7)
    _figure(fig, "speed_fit.png")


# ------------------------------------------------------------------------------------- contact accuracy presets
def contact_presets(plt):
    d = _load("dem.json")
    rows = [[f"``{r['accuracy']}``", _fmt(r["e_l"]), _fmt(r["us_per_particle_step"]),
             _fmt(r["support_calls_per_contact"]), _pct(r["cluster_drift"])] for r in d["accuracy_sweep"]]
    text = ("``dem.Simulation(accuracy=...)`` sets the collinearity tolerance ``e_l`` of the narrow phase. Step cost "
            f"of the settled 500-PSE packing (median of {d['repeats']}, one thread) and the worst total-energy drift "
            "of a frictionless undamped 8-PSE cluster over 100000 steps:\n\n"
            + _table(["accuracy", "e_l", "us / particle-step", "support calls / contact", "cluster energy drift"],
                     rows))
    s = _load("contact_sweep.json")
    srows = []
    for r in s["rows"]:
        if r["sweep"] == "grid":
            continue
        setting = ", ".join(f"{k}={_fmt(v)}" for k, v in r["tol"].items())
        srows.append([r["sweep"], setting, _fmt(r["us"]), _fmt(r["calls"]), r["missed"], _pct(r["depth_below"], 4),
                      _pct(r["point_below"], 4), _fmt(r["depth_p99"], 2), _fmt(r["point_p99"], 2)])
    text += (f"\nOne tolerance at a time (``dem.contact`` tolerances, {s['n']} contacting group-1 PSE pairs, cold "
             f"start, serial; the others at their defaults "
             + ", ".join(f"``{k}={_fmt(v)}``" for k, v in s["defaults"].items()) + "):\n\n"
             + _table(["tolerance", "setting", "us / pair", "support calls", "missed", "depth rel. error < 1e-3",
                       "point rel. error < 1e-3", "depth error p99", "point error p99"], srows))
    _write("speed_contact.rst", text)

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    ax = axes[0]
    sw = d["accuracy_sweep"]
    ax.plot([r["us_per_particle_step"] for r in sw], [r["cluster_drift"] for r in sw], "o-")
    for r in sw:
        ax.annotate(r["accuracy"], (r["us_per_particle_step"], r["cluster_drift"]), textcoords="offset points",
                    xytext=(4, 4), fontsize=8)
    ax.set_yscale("log")
    ax.set_xlabel("us per particle-step (settled 500 PSEs)")
    ax.set_ylabel("energy drift, 8-PSE cluster")
    ax.set_title("Simulation(accuracy=...)")
    ax = axes[1]
    rows_el = [r for r in s["rows"] if r["sweep"] == "e_l"]
    el = [r["tol"]["e_l"] for r in rows_el]
    ax.loglog(el, [r["depth_p99"] for r in rows_el], "o-", label="depth error p99")
    ax.loglog(el, [r["point_p99"] for r in rows_el], "s-", label="contact-point error p99")
    ax2 = ax.twinx()
    ax2.semilogx(el, [r["calls"] for r in rows_el], "k:", marker=".", label="support calls")
    ax2.set_ylabel("support calls per pair")
    ax2.legend(fontsize=7, loc="lower right")
    ax.set_xlabel("collinearity tolerance e_l")
    ax.set_ylabel("relative error")
    ax.set_title("narrow-phase tolerance e_l")
    ax.legend(fontsize=7, loc="upper left")
    _figure(fig, "speed_contact.png")


# --------------------------------------------------------------------------------------------- clump sphere counts
def clump_counts(plt):
    d = _load("clump.json")
    rows = []
    for r in d["rows"]:
        rows.append([r["set"], r["mode"], r["n_spheres"], f"``{r['method']}``", _fmt(r["iou_median"]),
                     _fmt(r["iou_p10"]), _pct(r["volume_error_mean"]), _fmt(r["ms_cpu_median"], 2)])
    text = (f"``morpho.clump.sphere_clump(shape, n_spheres, mode=..., method=...)`` on {d['meta']['shapes_per_set']} "
            "grains per set; IoU with the exact PSE (median and 10th percentile), mean volume error, CPU ms per grain "
            "(median):\n\n"
            + _table(["grains", "mode", "spheres", "method", "IoU median", "IoU p10", "volume error (mean)",
                      "CPU ms / grain"], rows))
    brows = [[b["n_grains"], b["n_spheres"], b["mode"], b["workers"], _fmt(b["seconds"]), _fmt(b["grains_per_s"]),
              _fmt(b["identical"])] for b in d.get("batch", [])]
    if brows:
        text += ("\nA whole library (``morpho.clump.clump_library``):\n\n"
                 + _table(["grains", "spheres", "mode", "workers", "seconds", "grains / s", "same clumps"], brows))
    p = _load("peers.json")
    prow = [[r["code"], r["grains"], _fmt(r["s_per_1000_steps"]), _fmt(r["mean_iou"])] for r in p["shaped"]]
    text += (f"\nWhat the sphere count costs in the DEM codes ({p['settings']['grains']} grains, "
             f"{p['settings']['steps']} steps, one thread or rank; ``dem`` collides the exact PSEs):\n\n"
             + _table(["code", "grains as", "s per 1000 steps", "shape IoU"], prow))
    _write("speed_clump.rst", text)

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for (gset, mode), colour in zip([(a, b) for a in ("packing", "triaxial") for b in ("inscribed", "free")],
                                    ("C0", "C1", "C2", "C3")):
        for method, ls in (("optimized", "-"), ("optimized-grid", ":")):
            rs = sorted((r for r in d["rows"] if (r["set"], r["mode"], r["method"]) == (gset, mode, method)),
                        key=lambda r: r["n_spheres"])
            ax.plot([r["ms_cpu_median"] for r in rs], [r["iou_median"] for r in rs], marker="o", ls=ls,
                    color=colour, label=f"{gset}, {mode}, {method}")
            for r in rs:
                if method == "optimized":
                    ax.annotate(str(r["n_spheres"]), (r["ms_cpu_median"], r["iou_median"]),
                                textcoords="offset points", xytext=(3, -9), fontsize=7, color=colour)
    _logx(ax)
    ax.set_xlabel("CPU ms per grain")
    ax.set_ylabel("median IoU with the PSE")
    ax.set_title("sphere clumps: 10, 20, 50 spheres")
    ax.legend(fontsize=6)
    _figure(fig, "speed_clump.png")


# ------------------------------------------------------------------------------------------------------- dt rules
def dt_rules(plt):
    d = _load("triaxial_checks.json")
    meta = d["meta"]
    labels = {"rate": "auto dt, paper rate", "half_rate": "auto dt, half rate", "paper_dt": "paper dt (1e-5 s)"}
    rows = []
    for shape, res in d["results"].items():
        for key, r in res["runs"].items():
            rows.append([shape, labels.get(key, key), _fmt(r["dt"]), _fmt(r["strain_rate"]), r["steps"],
                         _fmt(r["wall_s"]), _fmt(r["peak_q_over_p"], 4), _fmt(r["final_eps_v"]),
                         _fmt(r["max_inertial_number"]), _pct(r["energy"]["relative_residual"], 2)])
    text = (f"{meta['n']} grains, {_fmt(meta['confining'])} Pa, sheared to {_fmt(meta['strain'])} from one "
            f"consolidated state per shape, {meta['threads']} thread; ``--dt auto`` against the paper's 1e-5 s and "
            "half the strain rate:\n\n"
            + _table(["grains", "run", "dt (s)", "strain rate (1/s)", "steps", "shear wall s", "peak q/p",
                      "final eps_v", "max inertial number", "energy balance residual"], rows))
    changes = []
    for shape, res in d["results"].items():
        for key, label in (("peak_change_half_rate", "half the rate"), ("peak_change_paper_dt", "the paper's dt")):
            if key in res:
                changes.append([shape, label, _pct(res[key], 3)])
    text += "\nChange of the peak q/p against the ``--dt auto`` run at the paper's rate:\n\n" + _table(
        ["grains", "with", "peak q/p change"], changes)
    _write("speed_dt.rst", text)

    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for shape, marker in zip(d["results"], ("o", "s", "^")):
        runs = d["results"][shape]["runs"]
        ax.plot([r["wall_s"] for r in runs.values()], [r["peak_q_over_p"] for r in runs.values()], marker,
                label=shape, ms=8)
        for key, r in runs.items():
            ax.annotate(labels.get(key, key), (r["wall_s"], r["peak_q_over_p"]), textcoords="offset points",
                        xytext=(5, 3), fontsize=7)
    _logx(ax)
    ax.set_xlabel("shear wall time (s, one thread)")
    ax.set_ylabel("peak q/p")
    ax.set_title(f"time step and strain rate ({meta['n']} grains)")
    ax.legend(fontsize=8)
    _figure(fig, "speed_dt.png")


# -------------------------------------------------------------------------------------------------------- threads
def threads(plt):
    b = _load("dem_builds.json")
    rows = [[r["n"], r["kind"], r["threads"], _fmt(r["new_us"]), f"{r['speedup_new']:.2f}x",
             f"{r['best_speedup_new']:.2f}x"] for r in b["rows"]]
    text = (f"``dem.Simulation(threads=N)`` on settled packings ({b['cores']} cores, median of {b['repeats']} runs "
            f"in fresh processes, build {b['head']}); results do not depend on the thread count, bit for bit:\n\n"
            + _table(["grains", "kind", "threads", "us / particle-step", "speedup (medians)", "speedup (best runs)"],
                     rows))
    s = _load("scaling.json")
    srows = []
    for key, r in s["runs"].items():
        m = r["median"]
        srows.append([r["n"], r["state"], r["threads"], _fmt(m["us_per_particle_step"]),
                      _fmt(m["cpu_us_per_particle_step"]), _fmt(m["contacts_per_grain"])])
    text += ("\nPSE packings from 1e3 to 1e5 grains, at rest and flowing:\n\n"
             + _table(["grains", "state", "threads", "wall us / particle-step", "CPU us / particle-step",
                       "contacts / grain"], srows))
    text += "\nStep time grows as N to the power:\n\n" + _table(
        ["state / threads", "exponent (wall)", "exponent (CPU)"],
        [[k, _fmt(v["wall"]), _fmt(v["cpu"])] for k, v in s["exponents"].items()])
    p = _load("peers.json")
    mrows = [[r["code"], r["ranks"], _fmt(r["s_per_1000_steps"])] for r in p["mpi"]]
    if mrows:
        text += (f"\nThe LAMMPS export of the same {p['settings']['grains']} grains as 10-sphere clumps under MPI "
                 "(``run.sh N``):\n\n" + _table(["code", "MPI ranks", "s per 1000 steps"], mrows))
    _write("speed_threads.rst", text)

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    ax = axes[0]
    for (n, kind), colour in zip(sorted({(r["n"], r["kind"]) for r in b["rows"]}), ("C0", "C1", "C2", "C3")):
        rs = sorted((r for r in b["rows"] if (r["n"], r["kind"]) == (n, kind)), key=lambda r: r["threads"])
        ax.plot([r["threads"] for r in rs], [r["speedup_new"] for r in rs], "o-", color=colour, label=f"{n} {kind}")
    ax.plot([1, 2], [1, 2], "k:", lw=0.8, label="ideal")
    ax.set_xticks([1, 2])
    ax.set_xlabel("threads")
    ax.set_ylabel("speedup")
    ax.set_title("threads (settled packings)")
    ax.legend(fontsize=7)
    ax = axes[1]
    for state, marker in (("rest", "o"), ("flowing", "s")):
        for t, colour in ((1, "C0"), (2, "C1")):
            rs = sorted((r for r in s["runs"].values() if r["state"] == state and r["threads"] == t),
                        key=lambda r: r["n"])
            ax.loglog([r["n"] for r in rs], [r["median"]["wall_s"] / r["steps"] for r in rs], marker=marker,
                      color=colour, label=f"{state}, {t} thread{'s' if t > 1 else ''}")
    ax.set_xlabel("grains")
    ax.set_ylabel("wall s per step")
    ax.set_title("scaling with the number of grains")
    ax.legend(fontsize=7)
    _figure(fig, "speed_threads.png")


# ------------------------------------------------------------------------------------------- library matching
def library_match():
    d = _load("library_match.json")
    rows = [[r["table"], r["table_rows"], r["n"], _fmt(r["ks"]["flatness"]), _fmt(r["ks"]["elongation"]),
             _fmt(r["ks"]["equivalent_diameter"]), _fmt(r["seconds"])] for r in d["rows"]]
    _write("library_match.rst", _table(["table", "table rows", "library grains", "KS flatness", "KS elongation",
                                        "KS equivalent diameter", "seconds"], rows))


def speed_accuracy():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    for fn in (fit_presets, contact_presets, clump_counts, dt_rules, threads):
        fn(plt)


def cli_help():
    env = dict(os.environ, COLUMNS="100", PYTHONWARNINGS="ignore")
    for prog, args in CLI_COMMANDS:
        code = f"import sys; sys.argv[0] = {prog!r}; from {prog}.cli import main; main({args + ['--help']!r})"
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT,
                             timeout=120)
        if res.returncode != 0:
            raise RuntimeError(f"{prog} {' '.join(args)} --help failed: {res.stderr[-2000:]}")
        _write("cli_" + "_".join([prog] + args) + ".txt", res.stdout)


def generate(app=None):
    speed_accuracy()
    library_match()
    cli_help()


def setup(app):
    app.connect("builder-inited", generate)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}


if __name__ == "__main__":
    generate()
