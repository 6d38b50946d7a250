"""``morpho mass``: exact mass properties of grains, validated by QMC, written as a report folder."""
import logging

from .atomic import output_policy
from .reports import load_shapes, mass_report
from .validate import check_positive

logger = logging.getLogger(__name__)


def register(subparsers):
    p = subparsers.add_parser("mass", help="exact mass properties validated by quasi-Monte Carlo",
                              description="Closed-form volume, centroid and full inertia tensor of each grain in a "
                              "shape/fit/library JSON file, validated by scrambled Sobol QMC; writes CSV, JSON, "
                              "Markdown and a figure.")
    p.add_argument("input", help="shapes file: morpho-shapes or morpho-fit-results JSON, or a grain library "
                   "(.json, .parquet, or the morpho-grains JSON of 'morpho export --format json')")
    p.add_argument("-o", "--out", default="mass_report", help="output folder")
    p.add_argument("--density", type=float, default=None, help="kg/m^3, > 0 (default: from the file, else 2650)")
    p.add_argument("--qmc-points", type=int, default=2 ** 20, help="QMC points per grain (power of two)")
    p.add_argument("--scrambles", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--force", action="store_true", help="write into an existing, non-empty output folder "
                   "(its report files are replaced); never over the input")
    p.set_defaults(func=run)


def run(args):
    with output_policy([args.input], force=getattr(args, "force", False)) as pol:
        pol.claim(folders=[args.out])
        return _run(args)


def _run(args):
    if args.density is not None:  # checked before the (possibly long) read; 0 is refused, never replaced
        check_positive(args.density, "--density (kg/m^3)")
    shapes, density = load_shapes(args.input)
    rho = args.density if args.density is not None else (density if density is not None else 2650.0)
    summary = mass_report(shapes, args.out, density=rho, n_points=args.qmc_points, n_scrambles=args.scrambles,
                          seed=args.seed, progress=True)
    print(f"{summary['grains']} grains, largest |closed form - QMC| = {summary['max_abs_z']:.2f} standard errors; "
          f"report in {args.out}/")
    return 0
