"""``morpho demo``: the end-to-end demo on the shipped sample data (mass properties; CT -> fit -> library)."""
import json
import logging
import time
from pathlib import Path

from . import _demo_stages
from .atomic import atomic_write_text, output_policy
from .reports import load_shapes, mass_report

logger = logging.getLogger(__name__)

DATA = Path(__file__).resolve().parents[1] / "data"


def register(subparsers):
    p = subparsers.add_parser("demo", help="run the end-to-end demo on the shipped sample data",
                              description="Exact mass properties of the sample grains validated by QMC, then the "
                              "synthetic CT volume segmented, every grain fitted, a grain library built, described "
                              "and exported. Writes a report folder with figures and tables.")
    p.add_argument("-o", "--out", default="report", help="report folder")
    p.add_argument("--qmc-points", type=int, default=2 ** 20)
    p.add_argument("--preset", default="balanced", help="fit preset (fast, balanced, accurate)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--force", action="store_true", help="write into an existing, non-empty report folder "
                   "(its report files are replaced); never over the shipped data")
    p.set_defaults(func=run)


def run(args):
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    inputs = [p for p in DATA.rglob("*") if p.is_file()]  # the shipped sample data
    with output_policy(inputs, force=getattr(args, "force", False)) as pol:
        pol.claim(folders=[args.out])
        if DATA.resolve() == Path(args.out).resolve() or DATA.resolve() in Path(args.out).resolve().parents:
            raise ValueError(f"refusing to write the report into the shipped data folder {DATA}")
        return _run(args)


def _run(args):
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    index = ["# morpho demo report\n"]
    t0 = time.perf_counter()
    shapes, density = load_shapes(DATA / "sample_grains.json")
    s = mass_report(shapes, out / "mass", density=density or 2650.0, n_points=args.qmc_points, n_scrambles=16,
                    seed=args.seed, progress=True)
    print(f"1. mass properties of {s['grains']} sample grains: closed form vs QMC within "
          f"{s['max_abs_z']:.2f} standard errors -> {out / 'mass'}/")
    index.append(f"1. [Mass properties vs QMC](mass/mass_report.md): {s['grains']} grains, largest |z| "
                 f"{s['max_abs_z']:.2f}.")
    for line in _demo_stages.run_ct_fit_library(out, preset=args.preset, workers=args.workers, seed=args.seed):
        print(line)
        index.append(line)
    atomic_write_text(out / "index.md", "\n".join(index) + "\n")
    atomic_write_text(out / "demo.json", json.dumps({"seconds": time.perf_counter() - t0}, indent=1))
    print(f"report: {out / 'index.md'} ({time.perf_counter() - t0:.1f} s)")
    return 0
