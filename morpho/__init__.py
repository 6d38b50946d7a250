"""morpho: poly-superellipsoid grain morphology.

Geometry (:mod:`morpho.shape`, :mod:`morpho.geometry`), exact mass properties (:mod:`morpho.mass`), fitting to
CT-derived point clouds, descriptors, grain libraries and exports to DEM codes. Heavy dependencies (open3d, trimesh,
scikit-image) are imported lazily by the functions that need them, so ``import morpho`` stays light.
"""
import importlib
import logging

from .shape import PolySuperellipsoid
from .mass import MassProperties, mass_properties, quasi_monte_carlo
from ._version import __version__  # the one place of the version (pyproject.toml reads it)

__all__ = ["PolySuperellipsoid", "MassProperties", "mass_properties", "quasi_monte_carlo", "fit_points", "FitResult",
           "GrainLibrary", "__version__"]

_LAZY = {"fit_points": ("fit", "fit_points"), "FitResult": ("fit", "FitResult"),
         "GrainLibrary": ("library", "GrainLibrary")}


def __getattr__(name):
    # fitting and libraries are imported on first use, so that ``import morpho`` stays light
    if name in _LAZY:
        mod, attr = _LAZY[name]
        return getattr(importlib.import_module(f".{mod}", __name__), attr)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

logging.getLogger(__name__).addHandler(logging.NullHandler())
