"""Command-line interface ``morpho``: fit, describe, library, export, mass, demo.

Each sub-command lives in a private module ``morpho._cli_<topic>`` that defines ``register(subparsers)``; the
library functions never print or exit, this module does (and configures logging).
"""
import importlib
import logging
import sys

from ._cli_fit import CommandParser
from ._version import distribution_version

logger = logging.getLogger(__name__)

#: sub-command modules, each defining ``register(subparsers)``
SUBCOMMAND_MODULES = ("morpho._cli_fit", "morpho._cli_library", "morpho._cli_mass", "morpho._cli_demo")


def build_parser():
    parser = CommandParser(prog="morpho", description="Poly-superellipsoid grains from micro-CT: "
                                     "fit, describe, generate libraries, export to DEM codes.")
    parser.add_argument("--version", action="version", version=f"morpho {distribution_version()}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError, FileNotFoundError, OSError) as exc:
        print(f"morpho {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
