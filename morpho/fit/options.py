"""The fit's options: presets, costs, refinements, the coarse-to-fine and refinement constants, and the check of
a call's options (:func:`resolve_options`).
"""
from .. import _fit_model as _m

__all__ = ["COSTS", "PRESETS", "REFINEMENTS", "REFINE_TOLERANCE", "REFINE_ITERATIONS", "COARSE_TOLERANCE",
           "COARSE_MARGIN", "COARSE_SAME", "MIN_POINTS", "resolve_options"]


COSTS = _m.COSTS

#: presets: point budget, cost, number of axis-assignment starts, duality switch, solver iterations, tolerance,
#: size of the coarse subset of the multi-start (0: every start on all points), final refinement (None or
#: "orthogonal": the bias-corrected orthogonal-distance refinement, step 6 of the module docstring).
#: The backend is the compiled LM: with the same compiled model and the same coarse-to-fine search, pyceres' fixed
#: cost per solve (problem set-up, about 0.3 ms) and per iteration (Python callback, about 0.15 ms) make
#: ``backend="ceres"`` about 1.5-1.8x slower at the same IoU (benchmarks/fit.md measures both side by side, and
#: benchmarks/fit_profile.md splits a fit into its stages)
PRESETS = {
    "fast": dict(max_points=250, cost="radial", starts=3, duality=False, max_iterations=25, tolerance=1e-6,
                 backend="lm", em_iterations=3, coarse_points=0, refine=None),
    "balanced": dict(max_points=800, cost="radial", starts=3, duality=True, max_iterations=60, tolerance=1e-8,
                     backend="lm", em_iterations=5, coarse_points=250, refine=None),
    "accurate": dict(max_points=2000, cost="radial", starts=3, duality=True, max_iterations=100, tolerance=1e-10,
                     backend="lm", em_iterations=8, coarse_points=250, refine="orthogonal"),
}

#: final refinements of :func:`fit_points` (option ``refine``)
REFINEMENTS = (None, "orthogonal")
#: tolerance floor and iteration cap of the two refinement solves: they start at the radial solution, a few steps
#: from their minimum; on grains that are not PSEs (CT) the orthogonal cost's minimum is flat and a tolerance of
#: 1e-10 ran into the iteration limit in half of the snow grains (stopping at a relative cost change of 1e-8 moves
#: the parameters by about 1e-8 * n of a variance: nothing against the standard errors)
REFINE_TOLERANCE = 1e-8
REFINE_ITERATIONS = 40

#: tolerance of the coarse stage (the starts and duality candidates on the ``coarse_points`` subset)
COARSE_TOLERANCE = 1e-6
#: a duality candidate is refined on all points when its coarse score is below this factor times the coarse
#: score of the current best (margin for the ranking noise of the subset)
COARSE_MARGIN = 1.05
#: two coarse solutions are the same surface when the radial distances of the subset points differ by less
#: than this (normalised units: the cloud has unit RMS radius)
COARSE_SAME = 1e-3

MIN_POINTS = 20


def resolve_options(preset, options):
    """The options of one :func:`morpho.fit.fit_points` call: the preset's entries updated by ``options``, checked
    (ValueError/TypeError naming the bad option)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    opts = dict(PRESETS[preset])
    opts.update(kernel="compiled", eps_bounds=(0.1, 1.9), loss=None, loss_scale=None, outlier_removal=None, seed=0,
                reference=None, source=None, grain_id=None, quantile=None)
    unknown = set(options) - set(opts)
    if unknown:
        raise TypeError(f"fit_points got unknown option(s) {sorted(unknown)}; valid: {sorted(opts)}")
    opts.update({k: v for k, v in options.items()})
    if opts["kernel"] not in _m.KERNELS:
        raise ValueError(f"unknown kernel {opts['kernel']!r}; choose one of {_m.KERNELS}")
    if opts["cost"] not in COSTS:
        raise ValueError(f"unknown cost {opts['cost']!r}; choose one of {COSTS}")
    if opts["refine"] not in REFINEMENTS:
        raise ValueError(f"unknown refine {opts['refine']!r}; choose one of {REFINEMENTS}")
    lo, hi = opts["eps_bounds"]
    if not (0.0 < lo < hi < 2.0):
        raise ValueError(f"eps_bounds must satisfy 0 < low < high < 2, got {opts['eps_bounds']!r}")
    if int(opts["max_points"]) < MIN_POINTS:
        raise ValueError(f"max_points must be >= {MIN_POINTS}, got {opts['max_points']}")
    return opts
