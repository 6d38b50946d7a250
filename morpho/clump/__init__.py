"""Sphere clumps that approximate a poly-superellipsoid (for DEM codes that only collide spheres).

Four methods are available through :func:`sphere_clump`: ``method="optimized"`` (the default, the fast method),
``method="optimized-grid"`` (the previous default, the grid method) and ``method="optimized-sobol"`` (the optimiser
before it) all refine a greedy set of inscribed spheres (``method="greedy"``) by minimising the same smoothed
symmetric-difference volume; the first two evaluate it on regular grids with compiled kernels.

The methods, each in its own module and registered by name (:mod:`morpho.clump.registry`):
:mod:`~morpho.clump.fast` (``"optimized"``), :mod:`~morpho.clump.grid` (``"optimized-grid"``),
:mod:`~morpho.clump.sobol` (``"optimized-sobol"``) and :mod:`~morpho.clump.greedy` (``"greedy"``); the parts they
share: :mod:`~morpho.clump.gridtools` (grids, planes, warm start, projected L-BFGS of the grid methods),
:mod:`~morpho.clump.kernels` (the compiled kernels of ``morpho/_clump_cy.pyx`` or their fallbacks),
:mod:`~morpho.clump.reference` (the NumPy references of those kernels, the oracles of the kernel tests) and
``_common`` (input checks, Sobol sets, the inner polytope, stage settings). :mod:`~morpho.clump.spheres` holds
:class:`SphereClump`, :mod:`~morpho.clump.api` :func:`sphere_clump`, :mod:`~morpho.clump.quality` the quality
measures and :mod:`~morpho.clump.batch` the many-grain drivers.

The sphere count is the user's speed/accuracy trade-off; :func:`clump_quality` measures the volume error and the
IoU by quasi-Monte Carlo in the common bounding box (``benchmarks/clump.md``). DEM exports set mass and inertia from
the exact PSE values, not from the spheres; their default (:mod:`morpho.export`) is the inscribed optimised clump,
because the protrusion of free radii is unbounded (up to 40 % of the equivalent diameter on one grain of a
100-grain library at 20 spheres, see that benchmark). :func:`clump_shapes` and
:func:`clump_library` build many clumps once per unique shape, optionally in worker processes and with a progress
bar, with results independent of the worker count.

Coordinates of :class:`SphereClump` are in the shape's geometric frame (origin at the octant centre).

Adding a method: write ``morpho/clump/<name>.py`` with ``build(shape, n_spheres, *, free, seed, n_candidates,
n_cover, resolution, min_gain, n_points, smoothing, maxiter)`` returning centres (k, 3) and radii (k,) in the shape
frame (None settings = the method's defaults; check them there), end it with
``register_method(ClumpMethod("<name>", build, "..."))`` and import it in the list below; ``sphere_clump(...,
method="<name>")``, :func:`clump_shapes` and :data:`METHODS`-based checks find it in the registry.
"""
import logging

from . import _common  # noqa: F401
# the method modules, in the order of METHODS: importing one registers its method (the "registry entry")
from . import fast, grid, sobol, greedy  # noqa: F401
from ._common import DEFAULT_POINTS, DEFAULT_SMOOTHING
from .api import sphere_clump
from .batch import clump_library, clump_shapes
from .fast import FAST_DEFAULTS
from .grid import GRID_DEFAULTS
from .quality import clump_protrusion, clump_quality
from .registry import ClumpMethod, get_method, method_names, register_method, unregister_method
from .spheres import SphereClump

__all__ = ["SphereClump", "sphere_clump", "clump_quality", "clump_protrusion", "clump_shapes", "clump_library",
           "METHODS", "ClumpMethod", "register_method", "unregister_method", "method_names", "get_method"]

logger = logging.getLogger(__name__)

#: the built-in methods (registered by the modules above); :func:`method_names` also lists methods registered later
METHODS = method_names()
