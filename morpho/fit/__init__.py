"""Fit a poly-superellipsoid (PSE) and its pose to a point cloud of a grain surface.

:func:`fit_points` takes world points ``(n, 3)`` and returns a :class:`FitResult`: the shape, the pose
(``world = rotation @ local + center``, ``center`` the geometric centre), the principal-frame pose, the residual
statistics and the solver diagnostics. The pipeline:

1. validation (NaN/inf, too few distinct points, planar or collinear clouds are rejected with a ``ValueError``),
   optional statistical outlier removal (open3d) and voxel-grid downsampling to the preset's point budget;
2. PCA alignment and an initial guess of the six half-axes from the extents along the +/- principal axes;
3. 14-variable bounded nonlinear least squares (the compiled Levenberg-Marquardt ``"lm"`` of
   :mod:`morpho._fit_cy`, the default; pyceres ``"ceres"``; ``scipy.optimize.least_squares`` ``"scipy"``) of one
   of three costs
   (``"radial"`` Euclidean distance along the ray, ``"solina"`` Solina-Bajcsy, ``"inside_outside"`` paper Eq. 8)
   with an analytic Jacobian (:mod:`morpho._fit_model`);
4. multi-start over the axis assignment (which principal axis is the shape's z axis) and the EMS-style duality
   switch (a superellipse of exponent eps rotated by 45 degrees resembles one of exponent 2 - eps); candidates
   are compared by the radial distance. Coarse-to-fine (presets "balanced" and "accurate", plain mode): the starts
   and the duality candidates are solved on a random subset of ``coarse_points`` points, and only the competitive
   ones (distinct surfaces within 5% of the best subset score) are refined on all points;
5. ``robust=True``: EM weights of every point against a uniform outlier component, re-solved until stable;
6. preset "accurate" (``refine="orthogonal"``): the winner is refined with the first-order orthogonal distance
   (:mod:`morpho._fit_model`, cost ``"orthogonal"``) and then with its second-order noise correction (per-point
   offsets ``0.5 s^2 (lap d + 2 d_nn)``, ``s^2`` the residual variance of the first refinement): the radial
   distance is not orthogonal to the surface, so under noise its least squares pull the centre and the half-axes
   towards rays that meet the surface at right angles (a bias of order ``s^2`` against a standard error of order
   ``s / sqrt(n)``: up to 3-4 standard errors at 3% noise and 2000 points, ``benchmarks/fit_bias.md``); with the
   refinement on, the voxel downsampling keeps one original point per cell instead of its centroid;
7. the covariance of the 14 parameters at the solution (:attr:`FitResult.covariance`, see there).

The residuals and the Jacobian come from the compiled kernel ``morpho._fit_cy`` (serial, without the GIL, no
thread pool; the NumPy reference :func:`morpho._fit_model.evaluate` stays as the oracle and as the ``kernel="numpy"``
option, for benchmarks); the preprocessing avoids BLAS/LAPACK calls on the point arrays (``einsum``), so a
one-grain fit does not spin up a thread pool.

Presets (:data:`PRESETS`) trade speed for accuracy; every preset entry can be overridden by keyword.

Modules
-------
This package re-exports the names below from its modules: :mod:`morpho.fit.options` (presets, costs, constants),
:mod:`morpho.fit.result` (:class:`FitResult`), :mod:`morpho.fit.points` (validation, filters, downsampling, PCA),
:mod:`morpho.fit.starts` (initial guesses, duality candidates), :mod:`morpho.fit.scores`,
:mod:`morpho.fit.covariance`, :mod:`morpho.fit.refine` (the orthogonal refinement), :mod:`morpho.fit.driver`
(:func:`fit_points`) and :mod:`morpho.fit.compare` (IoU, relabelling, :func:`compare_to_reference`). Code that
replaces a step of :func:`fit_points` (benchmarks) patches it in :mod:`morpho.fit.driver`, where it is looked up.
"""
from .compare import (align_shape_parameters, compare_to_reference, mask_iou, solid_iou, world_aabb,
                      z_preserving_permutations)
from .driver import fit_points
from .options import (COARSE_MARGIN, COARSE_SAME, COARSE_TOLERANCE, COSTS, MIN_POINTS, PRESETS, REFINE_ITERATIONS,
                      REFINE_TOLERANCE, REFINEMENTS)
from .points import prepare_points
from .points import voxel_downsample as _voxel_downsample  # noqa: F401  (the older private name)
from .refine import refine_orthogonal as _refine_orthogonal  # noqa: F401  (the older private name)
from .result import COVARIANCE_PARAMETERS, FitResult

__all__ = ["fit_points", "FitResult", "PRESETS", "COSTS", "COVARIANCE_PARAMETERS", "solid_iou", "mask_iou",
           "world_aabb", "prepare_points", "align_shape_parameters"]
