"""Sub-commands ``morpho describe``, ``morpho library`` and ``morpho export`` (see :mod:`morpho.cli`)."""
import json
import logging
import os
import sys

import numpy as np

from . import descriptors as D
from .atomic import output_policy
from ._cli_fit import accept_negative_numbers, describe_volume, positive_float
from .descriptors import DescriptorTable
from .export import export_library, registry as export_registry
from . import export as export_formats
from .export.clumps import CLUMP_MODES
from .io import is_mesh_ply, read_points
from .library import OTTAWA_20_30, GrainLibrary, SieveCurve, ks_distance

logger = logging.getLogger(__name__)

#: the export formats built in (the ``--format`` choices are read from the registry when the parser is built, so
#: a format registered later is offered too)
EXPORT_FORMATS = export_formats.FORMATS

#: how ``morpho export`` fills a writer keyword a format asks for (:attr:`ExportFormat.options`): from the option of
#: the same name unless listed here
_OPTION_FROM_ARGS = {"progress": lambda args: not args.no_progress, "shape": lambda args: args.lammps_shape}


def register(subparsers):
    """Add ``describe``, ``library`` and ``export`` to an argparse sub-parser collection."""
    p = subparsers.add_parser("describe", help="morphology descriptors of a library, fit results, mesh, point "
                              "cloud, label image or Sand Atlas table")
    p.add_argument("input", help="library (.json/.parquet), fit results (.json), mesh (.stl/.obj/.ply), point cloud "
                   "(.ply without faces, .xyz/.txt), a CT volume (.tif, .npy, .npz: a label image as it is, a "
                   "greyscale scan segmented as 'morpho fit --ct' does) or a Sand Atlas .csv")
    p.add_argument("-o", "--output", help="descriptor CSV to write")
    p.add_argument("--zingg", help="Zingg diagram image to write")
    p.add_argument("--hist", help="descriptor histogram image to write")
    p.add_argument("--reference", help="Sand Atlas CSV drawn underneath in the figures, with KS distances")
    p.add_argument("--voxel-size", type=positive_float("voxel size"), default=1.0,
                   help="voxel edge of a CT volume, in --units (default m)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--labelled", action="store_true", help="the volume is a label image (default: recognised: "
                   "integer dtype, piecewise-constant regions, no grey ramps)")
    g.add_argument("--greyscale", action="store_true", help="the volume holds grey values: segment it first")
    p.add_argument("--threshold", default=None, help="greyscale volume: 'midpoint' (default), 'otsu' or a grey value")
    p.add_argument("--density", type=float, default=2650.0)
    p.add_argument("--units", default=None, help="unit of Sand Atlas length columns whose header gives none "
                   "(m, mm, um, ...); without it such sizes must be plausible in metres (1 um - 0.5 m); for a CT "
                   "volume the unit of --voxel-size")
    p.add_argument("--force", action="store_true", help="overwrite existing output files (never an input)")
    p.set_defaults(func=_describe)
    accept_negative_numbers(p)

    p = subparsers.add_parser("library", help="generate a grain library (from distributions, fitted grains or a "
                              "real sand's descriptor table)")
    p.add_argument("-o", "--output", required=True, help="library file (.json or .parquet)")
    p.add_argument("--n", type=int, default=1000, help="number of grains")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--density", type=float, default=2650.0)
    p.add_argument("--match", metavar="CSV", help="match flatness/elongation/size of a Sand Atlas table")
    p.add_argument("--from-fits", metavar="JSON", help="morpho-fit-results file; with --resample, draw new grains "
                   "from their joint distribution")
    p.add_argument("--resample", action="store_true", help="resample --from-fits grains (copula) to --n grains")
    p.add_argument("--keep-unconverged", action="store_true", help="--from-fits: keep the fits that did not "
                   "converge (attribute 'converged' = 0) instead of dropping them; the count dropped or kept, with "
                   "the solvers' reasons, is printed and stored in the library metadata")
    p.add_argument("--preset", choices=("packing", "triaxial"), default="packing",
                   help="parameter ranges of the paper's examples (triaxial = Ottawa 20-30 grading)")
    for name in ("eps1", "eps2", "eccentricity", "aspect-y", "aspect-z"):
        p.add_argument(f"--{name}", type=float, nargs=2, metavar=("LOW", "HIGH"))
    p.add_argument("--length-x", type=float, help="length lx (m) before size scaling")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--size", type=float, nargs=2, metavar=("DMIN", "DMAX"), help="equivalent diameter range (m)")
    g.add_argument("--sieve", metavar="SIZES:PASSING", help="sieve curve 'd1,d2,..:p1,p2,..' (m, %% passing by mass)")
    g.add_argument("--ottawa-20-30", action="store_true", help="Ottawa 20-30 grading (0.60-0.85 mm)")
    p.add_argument("--csv", help="also write the library CSV")
    p.add_argument("--units", default=None, help="--match: unit of the table's length columns whose header gives "
                   "none (m, mm, um, ...)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files (never an input)")
    p.set_defaults(func=_library)

    p = subparsers.add_parser("export", help="export a library to a DEM code, meshes or neutral tables")
    p.add_argument("library", help="library file (.json/.parquet) or fit results (.json)")
    p.add_argument("--format", required=True, choices=export_registry.format_names())
    p.add_argument("-o", "--output", required=True, help="output file or folder")
    clumped = ", ".join(_formats_taking("n_spheres"))
    p.add_argument("--n-spheres", type=int, default=10, help=f"spheres per clump ({clumped})")
    p.add_argument("--clump", choices=CLUMP_MODES, default="inscribed",
                   help=f"clump mode ({', '.join(_formats_taking('clump'))}): inscribed (default, spheres inside the "
                   "grain), protruding (higher IoU, unbounded protrusion; see benchmarks/clump.md) or greedy")
    p.add_argument("--workers", type=int, default=0,
                   help="worker processes for the clumps (0 = one per CPU core; results do not depend on it)")
    p.add_argument("--no-progress", action="store_true", help="do not show the clump progress bar")
    p.add_argument("--steps", type=int, default=300, help="time steps of the generated DEM run")
    p.add_argument("--young", type=float, default=1e7, help="Young's modulus (Pa) of the generated DEM run")
    p.add_argument("--lammps-shape", choices=("multisphere", "superellipsoid"), default="multisphere",
                   help="lammps: rigid multisphere bodies (default) or symmetric superellipsoids (needs a LAMMPS "
                   "with pair style granular/superellipsoid, 30Mar2026 or later; refused otherwise)")
    p.add_argument("--restitution", type=float, default=0.5,
                   help=f"restitution coefficient ({', '.join(_formats_taking('restitution'))})")
    meshed = "/".join(_formats_taking("resolution"))
    p.add_argument("--resolution", type=int, default=24, help=f"mesh resolution ({meshed}): intervals per cube edge, "
                   "12 x resolution^2 triangles per grain; 2 to 1024, and refused when the export would not fit in the "
                   "available memory")
    p.add_argument("--seed", type=int, default=0, help="seed of clumps and of grid poses for unposed libraries")
    p.add_argument("--force", action="store_true", help="overwrite existing output files (never the input) and "
                   "remove the files of a previous export of the same format to the same output that this one no "
                   "longer writes (tracked in the .morpho-export-FORMAT.json manifest; other files are never "
                   "removed); without it, an existing output folder may hold other files, only files of the same "
                   "names are refused")
    p.set_defaults(func=_export)


def _load_library(path, density=2650.0):
    lib = GrainLibrary.load(path)
    return lib


def _print_summary(table, out=None):
    out = sys.stdout if out is None else out  # looked up at call time (a redirected or captured stdout)
    s = table.summary()
    cols = [c for c in ("equivalent_diameter", "flatness", "elongation", "sphericity", "convexity",
                        "krumbein_sphericity") if c in s]
    print(f"{len(table)} grains", file=out)
    print(f"{'descriptor':<22}{'mean':>12}{'std':>12}{'min':>12}{'median':>12}{'max':>12}", file=out)
    for c in cols:
        v = s[c]
        print(f"{c:<22}" + "".join(f"{v[k]:>12.5g}" for k in ("mean", "std", "min", "median", "max")), file=out)
    if "zingg_class" in table:
        z = np.asarray(table["zingg_class"])
        counts = {k: int(np.sum(z == k)) for k in ("sphere", "disc", "rod", "blade")}
        print("Zingg classes: " + ", ".join(f"{k} {v}" for k, v in counts.items()), file=out)


def _describe(args):
    with output_policy([args.input, args.reference], force=getattr(args, "force", False)) as pol:
        pol.claim(files=[args.output, args.zingg, args.hist])
        return _describe_run(args)


def _describe_run(args):
    path = args.input
    if not os.path.isfile(path):
        raise FileNotFoundError(f"input not found: {path}")
    ext = os.path.splitext(path)[1].lower()
    if ext in (".json", ".parquet", ".pq"):
        table = _load_library(path, args.density).descriptors()
    elif ext == ".csv":
        table = D.read_sand_atlas_csv(path, units=getattr(args, "units", None))
    elif ext in (".tif", ".tiff", ".npy", ".npz"):
        table = describe_volume(path, args)
    elif ext == ".ply" and not is_mesh_ply(path):
        row = D.point_cloud_descriptors(read_points(path))  # strict reader: a truncated cloud is an error
        table = DescriptorTable({k: np.array([v]) for k, v in row.items()})
    elif ext in (".stl", ".obj", ".ply", ".off"):
        import trimesh

        geom = trimesh.load(path, process=True)
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
            row = D.mesh_descriptors(geom)
        else:
            row = D.point_cloud_descriptors(np.asarray(geom.vertices))
        table = DescriptorTable({k: np.array([v]) for k, v in row.items()})
    elif ext in (".xyz", ".txt", ".pts", ".pcd"):
        row = D.point_cloud_descriptors(read_points(path))
        table = DescriptorTable({k: np.array([v]) for k, v in row.items()})
    else:
        raise ValueError(f"cannot describe {ext!r} files")
    _print_summary(table)
    ref = D.read_sand_atlas_csv(args.reference) if args.reference else None
    if ref is not None:
        for c in ("flatness", "elongation", "equivalent_diameter"):
            if c in table and c in ref:
                print(f"KS distance {c}: {ks_distance(table[c], ref[c]):.4f}")
    if args.output:
        table.to_csv(args.output)
        print(f"wrote {args.output}")
    if args.zingg:
        D.zingg_diagram(table, args.zingg, reference=ref)
        print(f"wrote {args.zingg}")
    if args.hist:
        D.descriptor_histograms(table, args.hist, reference=ref)
        print(f"wrote {args.hist}")
    return 0


def _parse_sieve(text):
    try:
        a, b = text.split(":")
        sizes = [float(x) for x in a.split(",")]
        passing = [float(x) for x in b.split(",")]
    except ValueError:
        raise ValueError(f"--sieve must look like 'd1,d2,...:p1,p2,...', got {text!r}") from None
    return SieveCurve(sizes, passing)


def _library(args):
    with output_policy([args.match, args.from_fits], force=getattr(args, "force", False)) as pol:
        pol.claim(files=[args.output, args.csv])
        return _library_run(args)


def _library_run(args):
    if args.n < 1:
        raise ValueError("--n must be >= 1")
    if args.match:
        lib = GrainLibrary.match_descriptors(args.match, args.n, seed=args.seed, density=args.density,
                                             units=getattr(args, "units", None),
                                             **{k: tuple(v) for k, v in (("eps1", args.eps1), ("eps2", args.eps2),
                                                                         ("eccentricity", args.eccentricity))
                                                if v is not None})
        ks = lib.metadata["ks_distances"]
        used, dropped = lib.metadata["n_table_rows"], lib.metadata.get("n_table_rows_dropped", 0)
        print(f"table {os.path.basename(args.match)}: {used} of {used + dropped} rows used"
              + (f" ({dropped} dropped: flatness/elongation missing or outside (0, 1], or no diameter)"
                 if dropped else ""))
        print("KS distances vs " + os.path.basename(args.match) + ": "
              + ", ".join(f"{k} {v:.4f}" for k, v in ks.items()))
    elif args.from_fits:
        keep = bool(getattr(args, "keep_unconverged", False))
        lib = GrainLibrary.from_fit_results(args.from_fits, density=args.density, include_unconverged=keep)
        m = lib.metadata
        n_fits = m.get("n_fits", len(lib))
        if m.get("skipped_unconverged"):
            reasons = m.get("skipped_unconverged_reasons") or {}
            print(f"dropped {m['skipped_unconverged']} of {n_fits} fitted grains that did not converge ("
                  + "; ".join(f"{v} x {k}" for k, v in sorted(reasons.items(), key=lambda kv: (-kv[1], kv[0])))
                  + "); keep them with --keep-unconverged")
        elif m.get("n_unconverged_kept"):
            print(f"kept {m['n_unconverged_kept']} of {n_fits} fitted grains that did not converge "
                  f"(attribute 'converged' = 0)")
        if args.resample:
            lib = lib.resample_fitted(args.n, seed=args.seed)
    else:
        size = None
        if args.size:
            size = tuple(args.size)
        elif args.sieve:
            size = _parse_sieve(args.sieve)
        elif args.ottawa_20_30:
            size = OTTAWA_20_30
        kw = {"eps1": args.eps1, "eps2": args.eps2, "eccentricity": args.eccentricity, "aspect_y": args.aspect_y,
              "aspect_z": args.aspect_z, "length_x": args.length_x, "size": size}
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in kw.items() if v is not None}
        lib = GrainLibrary.from_distribution(args.n, seed=args.seed, density=args.density, preset=args.preset, **kw)
    lib.save(args.output)
    print(f"wrote {args.output} ({len(lib)} grains)")
    if args.csv:
        lib.to_csv(args.csv)
        print(f"wrote {args.csv}")
    return 0


def _formats_taking(option):
    """The registered export formats whose writer takes ``option`` from the command line."""
    return [name for name in export_registry.format_names() if option in export_registry.get_format(name).options]


def export_targets(lib, fmt, output):
    """The files (and, for formats without a default file name, the folder) an export will write:
    ``(files, folders)`` (:meth:`morpho.export.ExportFormat.planned_outputs` of the registered format)."""
    return export_registry.get_format(fmt).planned_outputs(lib, output)


def export_options(args):
    """The writer keywords of ``args.format`` (:attr:`ExportFormat.options`) filled from the command line."""
    entry = export_registry.get_format(args.format)
    return {name: _OPTION_FROM_ARGS[name](args) if name in _OPTION_FROM_ARGS else getattr(args, name)
            for name in entry.options}


def _export(args):
    if args.workers < 0:
        raise ValueError(f"--workers must be >= 0 (0 = one per CPU core), got {args.workers}")
    with output_policy([args.library], force=getattr(args, "force", False)) as pol:
        lib = _load_library(args.library)
        files, folders = export_targets(lib, args.format, args.output)
        pol.claim(files=files, folders=folders)
        return _export_run(args, lib)


def _export_run(args, lib):
    opts = export_options(args)
    info = export_library(lib, args.format, args.output, replace=bool(getattr(args, "force", False)), **opts)
    print(f"exported {info.get('n_grains', len(lib))} grains as {args.format}: {len(info['files'])} file(s), first "
          f"{info['files'][0]}")
    if info.get("removed_stale"):
        print(f"removed {len(info['removed_stale'])} file(s) of the previous {args.format} export to this output "
              f"that this export no longer writes (listed in {os.path.basename(info['manifest'])})")
    if "clump" in info:
        print(f"clumps: {info['n_spheres_total']} spheres, settings {info['clump']}, max protrusion "
              f"{100 * info['max_protrusion_rel']:.2f} % of the equivalent diameter")
    if "run_script" in info:
        print(f"run it: {info['run_script']} [NPROCS]   (mpirun -np NPROCS lmp -in in.lammps; dt {info['dt']:.4g} s)")
    if info.get("n_clamped"):
        print(f"note: eps > 1 clamped to 1 for {info['n_clamped']} grains (LIGGGHTS superquadric limit)")
    logger.debug("export info: %s", json.dumps({k: v for k, v in info.items() if k != "files"}))
    return 0
