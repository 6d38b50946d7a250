"""``dem`` command line: ``dem run scene.toml``, ``dem demo {pack,paper}`` and ``dem triaxial``.

Overwrite rule (shared with ``morpho``): a command never writes over one of its inputs (the scene file, the files
it references, the grain library), whatever the flags; it refuses to replace existing outputs unless ``--force``.
"""
import argparse
import json
import logging
import os
import sys
from importlib import metadata

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

from tqdm import tqdm

import morpho
from morpho.atomic import atomic_open

from . import demo
from .geomech.config import TriaxialConfig
from .geomech.density import DENSITY_FILE, run_triaxial_at_density, specimen_limits
from .geomech.envelope import PRODUCTS as SERIES_PRODUCTS
from .geomech.envelope import run_series, series_folder
from .geomech.oedometer import PRODUCTS as OEDOMETER_PRODUCTS
from .geomech.oedometer import OedometerConfig, run_oedometer
from .geomech.records import PRODUCTS as TRIAXIAL_PRODUCTS
from .geomech.triaxial import run_triaxial
from .scene import load_triaxial_scene, run_scene

__all__ = ["main"]

# what each command writes inside its output folder (files and folders)
RUN_PRODUCTS = ("energies.csv", "energies.png", "final.npz", "summary.json", "vtp", "checkpoints")
DEMO_PRODUCTS = ("energies.csv", "energies.png", "summary.json", "vtp")


def _real(path):
    return os.path.realpath(os.path.abspath(os.fspath(path)))


def _inside(path, folder):
    try:
        return os.path.commonpath([path, folder]) == folder
    except ValueError:
        return False


def check_outputs(out_dir, products, inputs, force=False, snapshots=False):
    """Refuse outputs that would overwrite an input, or existing outputs without ``force``.

    Parameters
    ----------
    out_dir : str
        The output folder.
    products : sequence of str
        Names (files or folders) the command writes inside ``out_dir``.
    inputs : sequence of str
        Input files and folders.
    force : bool
        Allow replacing existing outputs (never inputs).
    snapshots : bool
        The command also writes ``snapshot_*.png`` files.

    Raises
    ------
    ValueError
        Naming the input or the existing output, or the file in the way of the output folder.
    """
    out = _real(out_dir)
    up = os.path.dirname(out)
    while up and not os.path.exists(up) and os.path.dirname(up) != up:
        up = os.path.dirname(up)
    if os.path.exists(up) and not os.path.isdir(up):
        raise ValueError(f"the output folder {out_dir} cannot be created: {up} is a file, not a folder")
    ins = [(_real(p), os.fspath(p)) for p in inputs if p is not None and os.path.exists(p)]
    if os.path.exists(out) and not os.path.isdir(out):
        for real, given in ins:
            if real == out:
                raise ValueError(f"the output folder {out_dir} is the input {given}: refusing to overwrite it")
        raise ValueError(f"the output folder {out_dir} is an existing file")
    targets = [os.path.join(out, name) for name in products]
    for real, given in ins:
        if real == out:
            raise ValueError(f"the output folder {out_dir} is the input {given}: choose another --out")
        for t in targets:
            if real == t or _inside(real, t):
                raise ValueError(f"the output {t} would overwrite the input {given}: choose another --out")
        if snapshots and os.path.dirname(real) == out and os.path.basename(real).startswith("snapshot_") and \
                real.endswith(".png"):
            raise ValueError(f"the snapshots in {out_dir} would overwrite the input {given}: choose another --out")
    if force:
        return
    existing = [t for t in targets if os.path.exists(t)]
    if snapshots and os.path.isdir(out):
        existing += sorted(os.path.join(out, f) for f in os.listdir(out)
                           if f.startswith("snapshot_") and f.endswith(".png"))
    if existing:
        raise ValueError(f"output {existing[0]} exists; use --force to overwrite")


def _scene_inputs(path):
    """The scene file and the files it references (STL walls, grid shape files)."""
    try:
        with open(path, "rb") as fh:
            cfg = tomllib.load(fh)
    except Exception:  # reported by load_scene
        return [path], None
    base = os.path.dirname(os.path.abspath(path))

    def p(rel):
        return rel if os.path.isabs(rel) else os.path.join(base, rel)
    out = [path]
    for w in cfg.get("walls", []) if isinstance(cfg.get("walls", []), list) else []:
        if isinstance(w, dict) and w.get("type") == "stl" and isinstance(w.get("path"), str):
            out.append(p(w["path"]))
    for g in cfg.get("grids", []) if isinstance(cfg.get("grids", []), list) else []:
        src = g.get("shapes") if isinstance(g, dict) else None
        if isinstance(src, str) and src not in ("sphere", "paper"):
            out.append(p(src))
    o = cfg.get("output", {})
    d = o.get("dir") if isinstance(o, dict) else None
    return out, (p(d) if isinstance(d, str) else None)


def _stability(sim):
    """Stability margin dt / dt_critical estimated at the start of the run (and at its end)."""
    rep = sim.start_report
    est = rep["time_step"]
    end = sim.critical_time_step()
    out = {"dt": sim.dt, "dt_critical": None, "stability_margin": None}
    if est is not None:
        out.update(dt_critical=est["dt_critical"], stability_margin=est["margin"], dt_basis=est["basis"])
        if "rayleigh_time_step" in est:
            out["rayleigh_time_step"] = est["rayleigh_time_step"]
    if end is not None:
        out["stability_margin_end"] = end["margin"]
    if rep["overlaps"] is not None:
        out["start_max_relative_overlap"] = rep["overlaps"]["max_relative"]
    return out


def _run(args):

    if not os.path.isfile(args.scene):
        raise FileNotFoundError(f"scene file not found: {args.scene}")
    tri = load_triaxial_scene(args.scene)
    if tri is not None:
        lib, out, config = tri
        if args.steps is not None:
            raise ValueError("--steps does not apply to a [triaxial] scene (its stages set the steps)")
        if os.path.realpath(lib) == os.path.realpath(args.scene):
            raise ValueError("the library of the [triaxial] scene is the scene file itself")
        check_outputs(args.out or out, TRIAXIAL_PRODUCTS, [args.scene], force=True)
        return run_triaxial_command(lib, args.out or out, config, force=args.force, quiet=args.quiet)
    inputs, scene_dir = _scene_inputs(args.scene)
    out_dir = args.out if args.out is not None else scene_dir
    if out_dir:
        check_outputs(out_dir, RUN_PRODUCTS, inputs, force=args.force)
    sim = run_scene(args.scene, steps=args.steps, out_dir=args.out, progress=not args.quiet,
                    allow_unstable_dt=args.force_dt)
    e = sim.energies()
    summary = {"particles": sim.n_particles, "steps": sim.step, "time": sim.time,
               "kinetic": e["kinetic_translational"] + e["kinetic_rotational"]}
    summary.update(_stability(sim))
    dom = sim.domain_report()
    if dom is not None:
        summary.update(domain={"lo": dom["lo"], "hi": dom["hi"]}, grains_left_domain=dom["left"],
                       grains_outside_domain=dom["outside_now"], left_domain_indices=dom["left_indices"][:100])
    if out_dir:
        with atomic_open(os.path.join(out_dir, "summary.json"), "w") as fh:
            json.dump(summary, fh, indent=1)
    print(json.dumps(summary, indent=1))
    return 0


def _demo(args):
    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps must be a positive number of steps, got {args.steps}")
    if args.what == "paper":
        check_outputs(args.out, DEMO_PRODUCTS, [], force=args.force, snapshots=True)
        s = demo.paper_packing(args.out, n_steps=35000 if args.steps is None else args.steps, seed=args.seed,
                               progress=not args.quiet)
    else:
        if not args.library:
            print("dem demo pack: --library PATH is required", file=sys.stderr)
            return 2
        if not os.path.exists(args.library):
            raise FileNotFoundError(f"library not found: {args.library}")
        check_outputs(args.out, DEMO_PRODUCTS, [args.library], force=args.force, snapshots=True)
        s = demo.pack_library(args.library, args.out, n_steps=args.steps, seed=args.seed,
                              n_grains=args.n_grains, scale=args.scale, progress=not args.quiet)
    sim = s.pop("simulation", None)
    out = {k: s[k] for k in ("n_grains", "packing_fraction", "mean_coordination", "at_rest",
                             "grains_outside_box", "wall_clock_s")}
    if sim is not None:
        out.update(_stability(sim))
    print(json.dumps(out, indent=1))
    return 0


class _StageBar:
    """tqdm progress bar of a staged run (:func:`dem.geomech.triaxial.run_triaxial`,
    :func:`dem.geomech.oedometer.run_oedometer`): one bar per stage, total its step cap (a stage ends at its
    criterion), the postfix ``postfix(event)`` (a dict, or None for none).

    With ``estimate_end``, the bar of a stage whose events carry the stop rule's ``criterion`` (the triaxial
    consolidation) ends where the creep stop is expected (the decay of the creep rate extrapolated;
    :meth:`dem.geomech.stoprules.StopRule.status`), else at the step cap: its time left is an estimate.
    """

    def __init__(self, postfix, enabled=True, estimate_end=False):
        self.postfix = postfix
        self.enabled = enabled
        self.estimate_end = estimate_end
        self.bar = None
        self.stage = None
        self.base = 0

    def __call__(self, ev):
        if not self.enabled:
            return
        if ev["stage"] != self.stage or self.bar is None:
            self.close()
            self.stage = ev["stage"]
            start = ev["step"] - ev["done"]
            self.bar = tqdm(total=ev["end"] - start, unit="step", desc=ev["stage"], leave=True,
                            dynamic_ncols=True)
            self.base = start
        crit = ev.get("criterion")
        if self.estimate_end and crit is not None:
            est = crit.get("estimated_stop") or ev["end"]
            total = min(ev["end"], max(est, ev["step"])) - self.base
            if total != self.bar.total:
                self.bar.total = total
        self.bar.update(ev["done"])
        post = self.postfix(ev)
        if post is not None:
            self.bar.set_postfix(post, refresh=False)
        if ev["step"] >= ev["end"]:
            self.close()

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _triaxial_postfix(ev):
    """Postfix of a triaxial stage: p, q/p, e, Z and the consolidation criterion's values (or eps_z)."""
    row = ev.get("row")
    if row is None:
        return None
    crit = ev.get("criterion")
    post = {"p": f"{row['p']:.4g}", "q/p": f"{row['q'] / row['p']:.3f}" if row["p"] > 0 else "nan",
            "e": f"{row['void_ratio']:.3f}", "Z": f"{row['coordination']:.2f}"}
    if crit is not None:
        fmt = (lambda v, f: "-" if v is None else format(v, f))
        post["unb"] = f"{fmt(crit['unbalanced'], '.2g')}/{crit['unbalanced_tolerance']:.2g}"
        post["stress err"] = f"{fmt(crit['stress_error'], '.2%')}/{crit['stress_tolerance']:.0%}"
        if crit.get("creep_limit") is not None:
            post["creep"] = f"{fmt(crit['creep_rate'], '.2g')}/{crit['creep_limit']:.2g}/s"
    elif ev["stage"] == "consolidation":
        post["unb"] = f"{row['unbalanced_force']:.2g}"
    else:
        post["eps_z"] = f"{row['eps_z']:.4f}"
    return post


def _oedometer_postfix(ev):
    """Postfix of an oedometer stage: the vertical stress and its goal, K0, e and the unbalanced force."""
    row = ev.get("oedometer_row")
    if row is None:
        return None
    return {"sigma_v": f"{row['sigma_v']:.4g}", "goal": f"{row['target']:.4g}", "K0": f"{row['K0']:.3f}",
            "e": f"{row['void_ratio']:.4f}", "unb": f"{row['unbalanced_force']:.2g}"}


def _triaxial_bar(enabled=True):
    """The bar of ``dem triaxial`` (the consolidation's bar ends at the estimated creep stop)."""
    return _StageBar(_triaxial_postfix, enabled=enabled, estimate_end=True)


def _dt_arg(text):
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--dt must be a number (s) or 'auto', got {text!r}") from None


def _parse_set(items):
    """``KEY=VALUE`` pairs of --set (values parsed as JSON, else kept as strings)."""
    out = {}
    for item in items or ():
        if "=" not in item:
            raise ValueError(f"--set needs KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip().replace("-", "_")] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip().replace("-", "_")] = v
    return out


def run_triaxial_command(library, out_dir, config, force=False, quiet=False, inherit=()):
    """What ``dem triaxial`` (and ``dem run`` of a scene with a ``[triaxial]`` table) does: check the paths, run
    (or resume) :func:`dem.triaxial.run_triaxial` with a progress bar, print the summary."""
    if library is None:
        raise ValueError("--library is required (a grain library file: morpho library, fit results, .npy/.csv rows)")
    if not os.path.exists(library):
        raise FileNotFoundError(f"grain library not found: {library}")
    # never write over the library; existing outputs are the run to resume (or, with --force, to replace)
    check_outputs(out_dir, TRIAXIAL_PRODUCTS, [library], force=True)
    bar = _triaxial_bar(enabled=not quiet)
    try:
        s = run_triaxial(library, out_dir, config, progress=bar, force=force, inherit=inherit)
    finally:
        bar.close()
    s.pop("simulation", None)
    cons = s.get("stages", {}).get("consolidation", {})
    if cons:
        print(f"consolidation: stop reason {cons.get('stop_reason')} after {cons.get('steps')} steps, void ratio "
              f"{cons.get('void_ratio')}, unbalanced force {cons.get('unbalanced_force')}", file=sys.stderr)
    print(json.dumps(s, indent=1, default=float))
    return 0


def _stresses_arg(text):
    """``--confining``: one number or a comma-separated list (each value is checked by the run or the series)."""
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a stress or a comma-separated list of stresses (Pa): {text!r}") \
            from None


def run_series_command(library, out_dir, config, stresses, workers=None, scheduler=None, force=False, quiet=False):
    """``dem triaxial --confining A,B,C``: one run per stress in ``out_dir/p<stress>/`` (serially, in ``workers``
    processes or on the Dask ``scheduler``), then ``envelope.json`` / ``envelope.png``
    (:func:`dem.geomech.envelope.run_series`); prints the envelope."""
    if len(stresses) < 2:
        raise ValueError("--workers and --scheduler run a series: give two or more stresses, "
                         "e.g. --confining 50e3,100e3,200e3")
    if workers is not None and scheduler is not None:
        raise ValueError("--workers and --scheduler exclude each other (the cluster decides the parallelism)")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be a positive number of processes, got {workers}")
    if library is None:
        raise ValueError("--library is required (a grain library file: morpho library, fit results, .npy/.csv rows)")
    if not os.path.exists(library):
        raise FileNotFoundError(f"grain library not found: {library}")
    check_outputs(out_dir, SERIES_PRODUCTS + tuple(series_folder(s) for s in stresses), [library], force=True)
    for s in stresses:
        check_outputs(os.path.join(out_dir, series_folder(s)), TRIAXIAL_PRODUCTS, [library], force=True)
    bar = None
    if not quiet:
        bar = tqdm(total=len(stresses), unit="run", desc="series", dynamic_ncols=True)

    def progress(ev):
        if bar is not None:
            bar.set_postfix({"last": f"{ev['confining']:.4g} Pa {ev['status']}"}, refresh=False)
            bar.update(1)
    try:
        env = run_series(library, out_dir, config, stresses, workers=workers or 1, scheduler=scheduler,
                         force=force, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    keys = ("phi_peak_deg", "cohesion_pa", "phi_peak_residual_pa", "phi_cs_deg", "cohesion_cs_pa",
            "phi_cs_residual_pa", "M", "M_residual_pa", "lambda", "Gamma", "Gamma_p_ref_pa", "csl_e_residual")
    out = {k: env[k] for k in keys}
    out["runs"] = [{k: r[k] for k in ("confining", "dir", "peak_q", "peak_p", "cs_q", "cs_p", "cs_e")}
                   for r in env["runs"]]
    out["envelope"] = os.path.join(out_dir, "envelope.json")
    print(json.dumps(out, indent=1))
    return 0


def _triaxial(args):
    if args.n is None or args.n < 1:
        raise ValueError(f"--n must be a positive number of grains, got {args.n}")
    stresses = args.confining if isinstance(args.confining, list) else [args.confining]
    opts = {"n": args.n, "confining": stresses[0], "strain": args.strain}
    for name in ("strain_rate", "dt", "boundary", "threads", "seed", "friction_consolidation", "friction_shear",
                 "log_every", "checkpoint_every", "scale", "drainage"):
        v = getattr(args, name)
        if v is not None:
            opts[name] = v
    if args.allow_unconsolidated:
        opts["allow_unconsolidated"] = True
    if args.bonded:
        opts["bonded"] = True
    if args.bond_strength is not None:
        opts["bond_strength_normal"], opts["bond_strength_shear"] = args.bond_strength
    opts.update(_parse_set(args.set))
    config = TriaxialConfig.from_dict(opts)
    if args.void_ratio is not None or args.relative_density is not None:
        if len(stresses) > 1 or args.workers is not None or args.scheduler is not None:
            raise ValueError("--void-ratio / --relative-density prepare one specimen: give one --confining stress "
                             "(no --workers / --scheduler)")
        return run_density_command(args, config)
    if len(stresses) > 1 or args.workers is not None or args.scheduler is not None:
        return run_series_command(args.library, args.out, config, stresses, workers=args.workers,
                                  scheduler=args.scheduler, force=args.force, quiet=args.quiet)
    # options whose default changed and that were not given: a run in --out keeps the values it was started with
    inherit = [k for k in ("dt", "creep_tolerance", "creep_window", "cell_gain") if k not in opts]
    return run_triaxial_command(args.library, args.out, config, force=args.force, quiet=args.quiet,
                                inherit=inherit)


def _trial_printer(quiet):
    """Prints one line per preparation trial of :mod:`dem.geomech.density` to stderr (or nothing)."""
    def show(t):
        if not quiet:
            print(f"density trial {t['trial']}: preparation friction {t['friction']:.6g} -> e {t['void_ratio']:.5f} "
                  f"({t['stop_reason']}, {t['steps']} consolidation steps)", file=sys.stderr, flush=True)
    return show


def run_density_command(args, config):
    """``dem triaxial --void-ratio E`` / ``--relative-density D``: the specimen prepared to the target
    (:func:`dem.geomech.density.run_triaxial_at_density`), then sheared; prints the summary."""
    if not os.path.exists(args.library):
        raise FileNotFoundError(f"grain library not found: {args.library}")
    if args.void_ratio is not None and args.relative_density is not None:
        raise ValueError("give --void-ratio or --relative-density, not both")
    check_outputs(args.out, TRIAXIAL_PRODUCTS + (DENSITY_FILE,), [args.library], force=True)
    bar = _triaxial_bar(enabled=not args.quiet)
    try:
        s = run_triaxial_at_density(args.library, args.out, config, void_ratio=args.void_ratio,
                                    relative_density=args.relative_density, e_min=args.e_min, e_max=args.e_max,
                                    tolerance=args.density_tolerance, friction_loose=args.friction_loose,
                                    progress=bar, trial_progress=_trial_printer(args.quiet), force=args.force)
    finally:
        bar.close()
    s.pop("simulation", None)
    print(json.dumps(s, indent=1, default=float))
    return 0


def _specimen_limits(args):
    """``dem specimen-limits``: e_min / e_max of a library (:func:`dem.geomech.density.specimen_limits`)."""
    if not os.path.exists(args.library):
        raise FileNotFoundError(f"grain library not found: {args.library}")
    if args.n is None or args.n < 1:
        raise ValueError(f"--n must be a positive number of grains, got {args.n}")
    opts = {"n": args.n, "confining": args.confining}
    for name in ("dt", "boundary", "threads", "seed", "scale"):
        v = getattr(args, name)
        if v is not None:
            opts[name] = v
    opts.update(_parse_set(args.set))
    config = TriaxialConfig.from_dict(opts)
    if args.output is not None:
        if os.path.isdir(args.output):
            raise ValueError(f"-o {args.output} is a folder; give a file name")
        if _real(args.output) == _real(args.library):
            raise ValueError(f"-o {args.output} is the input library: refusing to overwrite it")
        if os.path.exists(args.output) and not args.force:
            raise ValueError(f"output {args.output} exists; use --force to overwrite")
    lim = specimen_limits(args.library, args.n, config, friction_loose=args.friction_loose,
                          progress=_trial_printer(args.quiet))
    text = json.dumps(lim, indent=1, allow_nan=False)
    if args.output is not None:
        with atomic_open(args.output, "w") as fh:
            fh.write(text + "\n")
    print(text)
    return 0


def _stress_arg(text):
    """A comma-separated list of stresses (Pa) of ``--stress`` / ``--unload`` (or ``reverse``, ``--unload``'s
    default)."""
    if text == "reverse":
        return text
    out = []
    for part in text.split(","):
        try:
            out.append(float(part))
        except ValueError:
            raise argparse.ArgumentTypeError(f"stresses must be comma-separated numbers (Pa), got {text!r}") \
                from None
    return out


def _oedometer(args):
    if args.n is None or args.n < 1:
        raise ValueError(f"--n must be a positive number of grains, got {args.n}")
    if not os.path.exists(args.library):
        raise FileNotFoundError(f"grain library not found: {args.library}")
    opts = {"n": args.n, "stresses": args.stress}
    if args.unload is not None:
        # --unload alone: back down through the loading stresses in reverse
        opts["unload"] = list(reversed(args.stress[:-1])) if args.unload == "reverse" else args.unload
    for name in ("dt", "boundary", "threads", "seed", "friction", "friction_consolidation", "preparation",
                 "consolidation_stress", "log_every", "checkpoint_every", "scale", "stage_max_steps"):
        v = getattr(args, name)
        if v is not None:
            opts[name] = v
    opts.update(_parse_set(args.set))
    config = OedometerConfig.from_dict(opts)
    check_outputs(args.out, OEDOMETER_PRODUCTS, [args.library], force=True)
    bar = _StageBar(_oedometer_postfix, enabled=not args.quiet)
    try:
        s = run_oedometer(args.library, args.out, config, progress=bar, force=args.force)
    finally:
        bar.close()
    s.pop("simulation", None)
    print(json.dumps({k: s.get(k) for k in ("status", "Cc", "Cc_residual", "Cs", "Cs_residual", "K0",
                                           "max_abs_eps_lateral", "stages")}, indent=1, default=float))
    return 0


def _distribution_version():
    """The installed ``pse-toolkit`` metadata version (as ``morpho --version``), else the package ``__version__``."""
    try:
        return metadata.version("pse-toolkit")
    except metadata.PackageNotFoundError:
        return morpho.__version__


def main(argv=None):
    ap = argparse.ArgumentParser(prog="dem", description="Poly-superellipsoid DEM engine")
    ap.add_argument("--version", action="version", version=f"dem {_distribution_version()}")
    ap.add_argument("-v", "--verbose", action="store_true")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a TOML scene")
    r.add_argument("scene")
    r.add_argument("--steps", type=int, default=None, help="override [simulation] steps")
    r.add_argument("--out", default=None, help="override [output] dir")
    r.add_argument("--force", action="store_true", help="replace existing outputs (never an input)")
    r.add_argument("--force-dt", action="store_true",
                   help="run even when dt exceeds the estimated critical time step")
    r.add_argument("-q", "--quiet", action="store_true")
    r.set_defaults(fn=_run)
    d = sub.add_parser("demo", help="gravity packing demos")
    d.add_argument("what", choices=["pack", "paper"], help="pack: a grain library; paper: section 6.1 scene")
    d.add_argument("--library", help="GrainLibrary folder/file, or .npy/.csv of (n, 8) rows")
    d.add_argument("--out", default="packing")
    d.add_argument("--force", action="store_true", help="replace existing outputs (never an input)")
    d.add_argument("--steps", type=int, default=None)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--n-grains", type=int, default=None)
    d.add_argument("--scale", type=float, default=1.0)
    d.add_argument("-q", "--quiet", action="store_true")
    d.set_defaults(fn=_demo)
    t = sub.add_parser("triaxial", help="expansion packing, consolidation and triaxial compression of a grain "
                                        "library (resumes an interrupted run in --out)")
    t.add_argument("--library", required=True, help="grain library (morpho library / fit results .json or "
                                                    ".parquet, .npy/.csv of (n, 8) rows)")
    t.add_argument("--n", type=int, required=True, help="number of grains")
    t.add_argument("--confining", type=_stresses_arg, required=True,
                   help="confining stress (Pa); a comma-separated list (50e3,100e3,200e3) runs a series, one "
                        "specimen per stress in OUT/p<stress>/, and writes OUT/envelope.json and envelope.png")
    t.add_argument("--workers", type=int, default=None,
                   help="series: runs at the same time in worker processes (default 1)")
    t.add_argument("--scheduler", default=None,
                   help="series: Dask scheduler address (e.g. tcp://host:8786) to run the specimens on")
    t.add_argument("--strain", type=float, required=True, help="final axial strain ln(H0/H)")
    t.add_argument("--out", required=True, help="output folder (rerun the command on it to resume)")
    t.add_argument("--strain-rate", type=float, default=None, help="axial strain rate (1/s, default 0.01)")
    t.add_argument("--dt", type=_dt_arg, default=None,
                   help="time step (s), or 'auto' (default: 0.2 x the critical step estimate); the paper's is 1e-5")
    t.add_argument("--drainage", choices=["drained", "undrained"], default=None,
                   help="shear path: drained (lateral stress held, default) or undrained (constant volume; the log's "
                        "p, q are the effective stress path, summary.json the excess pore pressure)")
    t.add_argument("--boundary", choices=["walls", "periodic"], default=None)
    t.add_argument("--threads", type=int, default=None,
                   help="threads of the contact loop (results do not depend on it; a resumed run may change it)")
    t.add_argument("--seed", type=int, default=None)
    t.add_argument("--friction-consolidation", type=float, default=None, help="default 0 (0.2 for the paper's PSEs)")
    t.add_argument("--friction-shear", type=float, default=None, help="default 0.3")
    t.add_argument("--log-every", type=int, default=None, help="steps between rows of log.csv (default 1000)")
    t.add_argument("--checkpoint-every", type=int, default=None, help="steps between checkpoints (default 50000)")
    t.add_argument("--scale", type=float, default=None, help="multiply the library radii (e.g. voxels to m)")
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="any other field of dem.triaxial.TriaxialConfig (repeatable), e.g. --set damping=0.2")
    t.add_argument("--allow-unconsolidated", action="store_true",
                   help="shear even when the consolidation stopped at its step cap far from the confining stress "
                        "(by default the run stops there with an error naming the stress reached)")
    t.add_argument("--bonded", action="store_true",
                   help="cement the specimen after the consolidation: bond every grain contact (parallel bonds, "
                        "Potyondy & Cundall 2004) before the shear; needs --bond-strength")
    t.add_argument("--bond-strength", type=float, nargs=2, default=None, metavar=("NORMAL", "SHEAR"),
                   help="tensile and shear strength of the grains' bonds (Pa)")
    t.add_argument("--void-ratio", type=float, default=None, metavar="E",
                   help="prepare the specimen to the void ratio E after consolidation (within --density-tolerance; "
                        "calibrates the preparation friction, trials in OUT/density.json; replaces "
                        "--friction-consolidation)")
    t.add_argument("--relative-density", type=float, default=None, metavar="D",
                   help="prepare to the relative density D in [0, 1] of --e-min / --e-max (measured as "
                        "dem specimen-limits does when not given)")
    t.add_argument("--e-min", type=float, default=None, help="e_min of --relative-density (with --e-max)")
    t.add_argument("--e-max", type=float, default=None, help="e_max of --relative-density (with --e-min)")
    t.add_argument("--density-tolerance", type=float, default=0.005, help="largest |e - target| (default 0.005)")
    t.add_argument("--friction-loose", type=float, default=1.0,
                   help="preparation friction of the loose limit e_max (default 1.0)")
    t.add_argument("--force", action="store_true", help="start over in --out even if it holds another run")
    t.add_argument("-q", "--quiet", action="store_true")
    t.set_defaults(fn=_triaxial)
    o = sub.add_parser("oedometer", help="oedometric (K0) compression of a grain library: lateral strain zero, "
                                         "vertical stress in stages (resumes an interrupted run in --out)")
    o.add_argument("--library", required=True, help="grain library (as for dem triaxial)")
    o.add_argument("--n", type=int, required=True, help="number of grains")
    o.add_argument("--stress", type=_stress_arg, required=True,
                   help="vertical stresses of the loading stages, increasing (Pa), e.g. 50e3,100e3,200e3,400e3")
    o.add_argument("--unload", type=_stress_arg, nargs="?", const="reverse", default=None,
                   help="unloading stages after the last loading one: alone, back down through --stress in "
                        "reverse; or a decreasing list (Pa)")
    o.add_argument("--out", required=True, help="output folder (rerun the command on it to resume)")
    o.add_argument("--preparation", choices=["isotropic", "k0"], default=None,
                   help="isotropic consolidation to the first stress before the stages (default), or none")
    o.add_argument("--consolidation-stress", type=float, default=None,
                   help="stress of the isotropic consolidation (Pa, default the first --stress)")
    o.add_argument("--dt", type=_dt_arg, default=None, help="time step (s) or 'auto' (default)")
    o.add_argument("--boundary", choices=["walls", "periodic"], default=None)
    o.add_argument("--threads", type=int, default=None)
    o.add_argument("--seed", type=int, default=None)
    o.add_argument("--friction", type=float, default=None, help="grain friction of the stages (default 0.3)")
    o.add_argument("--friction-consolidation", type=float, default=None,
                   help="grain friction of the preparation (default 0)")
    o.add_argument("--stage-max-steps", type=int, default=None, help="step cap of each stage (default 500000)")
    o.add_argument("--log-every", type=int, default=None, help="steps between rows of log.csv (default 1000)")
    o.add_argument("--checkpoint-every", type=int, default=None, help="steps between checkpoints (default 50000)")
    o.add_argument("--scale", type=float, default=None, help="multiply the library radii")
    o.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="any other field of dem.geomech.oedometer.OedometerConfig (repeatable)")
    o.add_argument("--force", action="store_true", help="start over in --out even if it holds another run")
    o.add_argument("-q", "--quiet", action="store_true")
    o.set_defaults(fn=_oedometer)
    sl = sub.add_parser("specimen-limits", help="e_min (frictionless preparation) and e_max (preparation friction "
                                                "--friction-loose) of a grain library at a confining stress; prints "
                                                "one JSON object")
    sl.add_argument("--library", required=True, help="grain library (as for dem triaxial)")
    sl.add_argument("--n", type=int, required=True, help="number of grains")
    sl.add_argument("--confining", type=float, default=100e3, help="confining stress (Pa, default 100e3, as the "
                                                                   "triaxial default)")
    sl.add_argument("--friction-loose", type=float, default=1.0, help="preparation friction of e_max (default 1)")
    sl.add_argument("-o", "--output", default=None, help="also write the JSON to this file (atomically)")
    sl.add_argument("--dt", type=_dt_arg, default=None)
    sl.add_argument("--boundary", choices=["walls", "periodic"], default=None)
    sl.add_argument("--threads", type=int, default=None)
    sl.add_argument("--seed", type=int, default=None)
    sl.add_argument("--scale", type=float, default=None, help="multiply the library radii")
    sl.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="any other field of dem.triaxial.TriaxialConfig (repeatable)")
    sl.add_argument("--force", action="store_true", help="overwrite -o FILE")
    sl.add_argument("-q", "--quiet", action="store_true")
    sl.set_defaults(fn=_specimen_limits)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(message)s")
    try:
        return args.fn(args)
    except (ValueError, TypeError, OSError) as exc:
        print(f"dem: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
