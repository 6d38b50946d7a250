"""``morpho fit``: fit point clouds, meshes or CT volumes to PSEs, with per-grain and summary figures."""
import argparse
import logging
import os
import re
import time

import numpy as np

from ._reimage import apply_reimage, check_uncertainty, reimage_summary, store_reimage
from .atomic import atomic_path, output_policy
from .batch import fit_batch, read_input
from .ct import is_label_image, load_volume, segment
from .descriptors import volume_descriptors
from .fit import COSTS, PRESETS, FitResult
from .io import unit_factor

logger = logging.getLogger(__name__)

__all__ = ["register", "run", "plot_grain", "plot_summary", "positive_float", "accept_negative_numbers",
           "CommandParser"]

#: what argparse takes for a negative number (its own pattern misses exponents such as -1e-5, which it then reads
#: as an unknown option and reports as a missing value of the option before it)
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


def positive_float(name):
    """argparse ``type``: a finite number > 0 (else an argparse error naming ``name`` and the value)."""
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not np.isfinite(v) or v <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be finite and positive, got {text!r}")
        return v
    parse.__name__ = name
    return parse


class CommandParser(argparse.ArgumentParser):
    """The parser class of the ``morpho`` commands: :func:`accept_negative_numbers` lets one of them read
    ``-1e-5`` (or ``-inf``) as an option's value instead of argparse's narrower ``-1`` / ``-.5``."""

    #: whether negative numbers with exponents (and -inf, -nan) are option values (:func:`accept_negative_numbers`)
    negative_values = False

    @property
    def _negative_number_matcher(self):
        return _NEGATIVE_NUMBER if self.negative_values else self._plain_negative_number

    @_negative_number_matcher.setter
    def _negative_number_matcher(self, matcher):  # argparse sets its own pattern in __init__
        self._plain_negative_number = matcher


def accept_negative_numbers(parser):
    """Let ``parser`` (a :class:`CommandParser`, as every ``morpho`` sub-command parser is) read ``-1e-5`` (or
    ``-inf``) as an option's value, so that its type check can refuse it with a clear message (argparse's own
    pattern stops at ``-1`` / ``-.5``). A plain ``argparse`` parser keeps argparse's pattern (such a value is then
    refused by argparse itself, as a missing option value)."""
    if isinstance(parser, CommandParser):
        parser.negative_values = True
    else:
        logger.debug("accept_negative_numbers: %s is not a CommandParser; argparse's negative-number pattern kept",
                     type(parser).__name__)
    return parser


def register(subparsers):
    """Add the ``fit`` sub-command to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "fit", help="fit grains (point clouds, meshes or a CT volume) to poly-superellipsoids",
        description="Fit each INPUT (a point cloud or mesh file, or with --ct a CT volume) to a posed "
                    "poly-superellipsoid and write the batch results JSON.")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="point cloud / mesh files, or CT volumes with --ct")
    p.add_argument("-o", "--output", required=True, help="output JSON (format morpho-fit-results)")
    p.add_argument("--preset", default="balanced", choices=sorted(PRESETS))
    p.add_argument("--robust", action="store_true", help="outlier-robust mode (EM inlier weights)")
    p.add_argument("--cost", choices=COSTS, default=None, help="override the preset's cost")
    p.add_argument("--refine", choices=("none", "orthogonal"), default=None,
                   help="override the preset's refinement: 'orthogonal' refines the winner with the bias-corrected "
                        "orthogonal distance (default of --preset accurate; error bars calibrated against the "
                        "truth on noisy clouds), 'none' keeps the radial-distance fit (faster, biased under noise)")
    p.add_argument("--backend", choices=("lm", "ceres", "scipy"), default=None,
                   help="solver: lm (default, compiled Levenberg-Marquardt), ceres (pyceres, the reference) or scipy")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://host:port)")
    p.add_argument("--plots", default=None, metavar="DIR", help="write per-grain and summary figures here")
    p.add_argument("--max-plots", type=int, default=50, help="at most this many per-grain figures")
    p.add_argument("--ct", action="store_true", help="INPUTs are CT volumes (TIFF, NPY, NPZ)")
    p.add_argument("--voxel-size", type=positive_float("voxel size"), default=None,
                   help="voxel edge length, in --units (default metres) (required with --ct)")
    p.add_argument("--threshold", default=None, help="CT threshold of a greyscale volume: 'midpoint' (default: "
                   "half-way between the pore and grain grey levels), 'otsu' or a grey value; a label image is "
                   "not thresholded")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--labelled", action="store_true", help="CT: the volume is a label image (each positive "
                   "integer one grain); default: recognised (integer dtype, piecewise-constant regions, no grey ramps)")
    g.add_argument("--greyscale", action="store_true", help="CT: the volume holds grey values even if it looks "
                   "like a label image (it is thresholded and split by the watershed)")
    p.add_argument("--min-voxels", type=int, default=200, help="CT: drop grains with fewer voxels")
    p.add_argument("--uncertainty", choices=("asymptotic", "reimage"), default="asymptotic",
                   help="CT: error bars of the fits: 'asymptotic' (default; the fit's own covariance, far too small "
                   "for CT grains) or 'reimage' (calibrated: each grain is re-rendered with the scan's blur and noise, "
                   "segmented and refitted --reimage-k times; bias-corrected; costs about K fits per grain)")
    p.add_argument("--reimage-k", type=int, default=32, metavar="K",
                   help="CT with --uncertainty reimage: re-imaged refits per grain (default 32, >= 4)")
    p.add_argument("--units", default=None, help="length unit of the input files, or with --ct of --voxel-size "
                   "(m, mm, um, ...; default m); the results are in metres")
    p.add_argument("--scale", type=positive_float("scale"), default=1.0,
                   help="extra factor applied to input coordinates (with --ct: to the voxel size)")
    p.add_argument("--sample", type=int, default=None, help="meshes: fit N surface samples instead of vertices")
    p.add_argument("--no-resume", action="store_true", help="start over instead of resuming an interrupted run")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true", help="overwrite an existing output (and write into a non-empty "
                   "--plots folder); never an input")
    p.set_defaults(func=run)
    accept_negative_numbers(p)
    return p


def _threshold(text):
    if text is None or text in ("midpoint", "otsu"):
        return text
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"--threshold must be 'midpoint', 'otsu' or a number, got {text!r}") from None


def _labelled(args):
    """True (--labelled), False (--greyscale) or None (recognised)."""
    if getattr(args, "labelled", False):
        if args.threshold is not None:
            raise ValueError("--threshold applies to greyscale volumes; a --labelled volume is not thresholded")
        return True
    return False if getattr(args, "greyscale", False) else None


def ct_voxel_size(args):
    """``(voxel size in metres, record)``: ``--voxel-size`` times the factor of ``--units`` and ``--scale``."""
    factor = unit_factor(args.units, args.scale)
    vs = float(args.voxel_size) * factor
    if not (np.isfinite(vs) and vs > 0):
        raise ValueError(f"--voxel-size {args.voxel_size:g} x {factor:g} (--units {args.units}, --scale "
                         f"{args.scale:g}) is not a finite positive length in metres")
    return vs, {"voxel_size_input": float(args.voxel_size), "units_input": args.units, "scale": float(args.scale),
                "unit_factor": factor, "voxel_size_m": vs, "length_unit": "m"}


def describe_volume(path, args):
    """``morpho describe`` of a CT volume: the descriptor table (prints how the volume was read)."""
    vs = float(args.voxel_size) * unit_factor(getattr(args, "units", None))
    table, info = volume_descriptors(load_volume(path), voxel_size=vs, labelled=_labelled(args),
                                     threshold=_threshold(args.threshold), return_info=True)
    how = "read as a label image" if info["labelled"] else "read as grey values, segmented (threshold, watershed)"
    print(f"{os.path.basename(path)}: {how} ({info['reason']})")
    return table


def _items(args):
    """Batch items and a map grain_id -> points source for plotting."""
    items = []
    if args.ct:
        if args.voxel_size is None:
            raise ValueError("--ct needs --voxel-size")
        vs, _ = ct_voxel_size(args)
        labelled = _labelled(args)
        for path in args.inputs:
            vol = load_volume(path)
            lab = labelled
            if lab is None and args.threshold is None:
                lab, why = is_label_image(vol, return_reason=True)
                print(f"{os.path.basename(path)}: read as {'a label image' if lab else 'grey values'} ({why}; "
                      f"{'--greyscale' if lab else '--labelled'} to override)")
            grains = segment(vol, voxel_size=vs, threshold=_threshold(args.threshold), labelled=lab,
                             min_voxels=args.min_voxels)
            prefix = f"{os.path.basename(path)}:" if len(args.inputs) > 1 else ""
            items += [{"points": g.points, "grain_id": f"{prefix}{g.label}" if prefix else g.label,
                       "source": path, "reference": g} for g in grains]
    else:
        ro = {"units": args.units, "scale": args.scale}
        if args.sample:
            ro["sample"] = args.sample
        for path in args.inputs:
            if not os.path.exists(path):
                raise FileNotFoundError(f"no such input: {path}")
            items.append({"points": path, "grain_id": path, "source": path, "options": {"read_options": ro}})
    return items


def _reimage(args, items, doc, opts):
    """--uncertainty reimage: calibrated error bars of the CT fits (morpho._reimage), written into the output."""
    t0 = time.perf_counter()
    vs, _ = ct_voxel_size(args)
    so = {"threshold": _threshold(args.threshold), "labelled": _labelled(args), "min_voxels": args.min_voxels}
    for path in args.inputs:
        grains = {str(it["grain_id"]): it["reference"] for it in items if it["source"] == path}
        if grains:
            apply_reimage(doc, grains, load_volume(path), so, args.preset, args.robust, opts, k=args.reimage_k,
                          workers=args.workers, voxel_size=vs)
    summary = reimage_summary(doc, args.reimage_k, time.perf_counter() - t0)
    store_reimage(doc, summary, args.output)
    print(f"  reimage uncertainty: {summary['n_ok']} of {summary['n_grains']} grains calibrated (K={args.reimage_k}), "
          f"{summary['cpu_s_per_grain_median'] or 0.0:.2f} s CPU per grain (median), {summary['wall_s']:.0f} s")


def run(args):
    """Execute ``morpho fit``; returns the exit code (0 if at least one grain was fitted)."""
    if args.ct and args.voxel_size is None:
        raise ValueError("--ct needs --voxel-size")
    if not args.ct and (getattr(args, "labelled", False) or getattr(args, "greyscale", False)):
        raise ValueError("--labelled and --greyscale apply to CT volumes (--ct)")
    if getattr(args, "uncertainty", "asymptotic") == "reimage":
        if not args.ct:
            raise ValueError("--uncertainty reimage applies to CT volumes (--ct)")
        check_uncertainty("reimage", args.reimage_k)
    unit_factor(args.units, args.scale)  # a bad unit or scale is refused before anything is read or written
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1 (1 = in this process), got {args.workers}")
    with output_policy(args.inputs, force=getattr(args, "force", False)) as pol:
        pol.claim(files=[args.output], folders=[args.plots])
        partial = args.output + ".partial.jsonl"
        if pol.input_of(partial):
            raise ValueError(f"refusing to use {partial} as the resume file: it is an input of this command")
        return _run(args)


def _run(args):
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1 (1 = in this process), got {args.workers}")
    if args.max_plots < 0:
        raise ValueError(f"--max-plots must be >= 0, got {args.max_plots}")
    items = _items(args)
    if not items:
        print("morpho fit: no grains found in the input")
        return 1
    opts = {}
    if args.cost:
        opts["cost"] = args.cost
    if args.backend:
        opts["backend"] = args.backend
    if args.refine is not None:
        opts["refine"] = None if args.refine == "none" else args.refine
    # everything that changes the results is recorded in the partial file and checked on resume
    settings = {"ct": bool(args.ct), "voxel_size": args.voxel_size, "threshold": args.threshold,
                "min_voxels": args.min_voxels, "units": args.units, "scale": args.scale, "sample": args.sample}
    if args.ct:
        settings["labelled"] = _labelled(args)
        settings["unit_conversion"] = ct_voxel_size(args)[1]
    doc = fit_batch(items, preset=args.preset, robust=args.robust, workers=args.workers,
                    scheduler=args.scheduler, output=args.output, resume=not args.no_resume,
                    progress=not args.no_progress, settings=settings,
                    input_files=list(args.inputs) if args.ct else (), **opts)
    if args.uncertainty == "reimage":
        _reimage(args, items, doc, opts)
    s = doc["summary"]
    print(f"fitted {s['n_fitted']} of {s['n_total']} grains ({s['n_failed']} failed, "
          f"{s['n_not_converged']} not converged) -> {args.output}")
    if s.get("rms"):
        print(f"  rms residual: median {s['rms']['median']:.4g}, p95 {s['rms']['p95']:.4g}")
    if s.get("abs_volume_error"):
        print(f"  |volume error|: median {100 * s['abs_volume_error']['median']:.2f}%")
    if s.get("iou"):
        print(f"  IoU: median {s['iou']['median']:.3f}")
    for f in doc["failures"][:10]:
        print(f"  failed {f['grain_id']}: {f['error']}")
    if args.plots:
        os.makedirs(args.plots, exist_ok=True)
        by_id = {str(it["grain_id"]): it for it in items}
        for g in doc["grains"][:max(0, args.max_plots)]:
            it = by_id.get(str(g["grain_id"]))
            pts = it["points"]
            if isinstance(pts, str):
                pts, _ = read_input(pts, it["options"]["read_options"])
            name = "".join(c if c.isalnum() or c in "-_." else "_" for c in str(g["grain_id"]))
            plot_grain(FitResult.from_dict(g), pts, os.path.join(args.plots, f"grain_{name}.png"))
        plot_summary(doc, os.path.join(args.plots, "summary.png"))
        print(f"  figures in {args.plots}")
    return 0 if s["n_fitted"] > 0 else 1


def _save(fig, path):
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)


def plot_grain(result, points, path, max_points=4000):
    """Overlay of the points (coloured by signed residual) and the fitted surface (wireframe), three views."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    res = result.residuals(pts)
    mesh = result.shape.mesh(12)
    verts = result.to_world(mesh.vertices)
    lim = np.abs(res).max() or 1.0
    fig = plt.figure(figsize=(12, 4.2))
    for k, (elev, azim) in enumerate([(20, 30), (20, 120), (80, 0)]):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        ax.plot_trisurf(verts[:, 0], verts[:, 1], verts[:, 2], triangles=mesh.faces, color=(0.6, 0.6, 0.9, 0.25),
                        edgecolor=(0.3, 0.3, 0.6, 0.15), linewidth=0.2)
        sc = ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=res, cmap="coolwarm", vmin=-lim, vmax=lim, s=3)
        ax.view_init(elev, azim)
        ax.set_box_aspect(np.ptp(np.vstack([verts, pts]), axis=0) + 1e-30)
        ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
    fig.colorbar(sc, ax=fig.axes, shrink=0.7, label="signed radial residual")
    fig.suptitle(f"grain {result.grain_id}: rms {result.rms:.3g}, p95 {result.p95:.3g}, "
                 f"eps=({result.shape.eps1:.2f}, {result.shape.eps2:.2f})"
                 + ("" if result.iou is None else f", IoU {result.iou:.3f}")
                 + ("" if result.volume_error is None else f", dV {100 * result.volume_error:+.1f}%"))
    _save(fig, path)
    plt.close(fig)


def plot_summary(doc, path):
    """Histograms of the RMS residuals, relative volume errors and IoUs of a batch document."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = doc["grains"]
    rms = [x["rms"] for x in g]
    ve = [100 * x["volume_error"] for x in g if x.get("volume_error") is not None]
    iou = [x["iou"] for x in g if x.get("iou") is not None]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    axes[0].hist(rms, bins=30, color="C0")
    axes[0].set_xlabel("RMS radial residual")
    axes[1].hist(ve, bins=30, color="C1")
    axes[1].set_xlabel("volume error (%)")
    axes[2].hist(iou, bins=30, color="C2")
    axes[2].set_xlabel("volumetric IoU")
    for ax in axes:
        ax.set_ylabel("grains")
    s = doc["summary"]
    fig.suptitle(f"{s['n_fitted']} fitted, {s['n_failed']} failed, {s['n_not_converged']} not converged")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def main(argv=None):  # pragma: no cover - convenience for running before the dispatcher is complete
    parser = CommandParser(prog="morpho")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)
