"""Sphere clumps of the DEM exports (YADE, LIGGGHTS multisphere, LAMMPS): the clump modes and the clumps in world
coordinates.

``clump`` chooses the :func:`morpho.clump.sphere_clump` settings (:data:`CLUMP_MODES`): ``"inscribed"`` (default)
= optimised clumps whose spheres stay inside the PSE; ``"protruding"`` = optimised clumps with free radii;
``"greedy"`` = the greedy inscribed set (see the :mod:`morpho.export` docstring for the choice of the default).
"""
import numpy as np

from ..clump import SphereClump, clump_protrusion, clump_shapes
from ..transforms import quaternion_to_matrix

__all__ = ["CLUMP_MODES", "clump_settings", "clump_label", "world_clumps", "max_protrusion"]

CLUMP_MODES = ("inscribed", "protruding", "greedy")


def clump_settings(clump, n_spheres):
    """:func:`morpho.clump.sphere_clump` keywords of an export clump mode.

    Parameters
    ----------
    clump : {"inscribed", "protruding", "greedy"}
        See the module docstring (``"inscribed"`` is the export default).
    n_spheres : int

    Returns
    -------
    dict
        ``method`` and, for the optimised modes, ``allow_protrusion``.

    Raises
    ------
    ValueError
        For an unknown mode or a sphere count < 1.
    """
    if clump not in CLUMP_MODES:
        raise ValueError(f"clump must be one of {CLUMP_MODES}, got {clump!r}")
    if isinstance(n_spheres, bool) or not isinstance(n_spheres, (int, np.integer)) or n_spheres < 1:
        raise ValueError(f"n_spheres must be a positive integer, got {n_spheres!r}")
    if clump == "greedy":
        return {"method": "greedy"}
    return {"method": "optimized", "allow_protrusion": clump == "protruding"}


def clump_label(kw):
    """One-line description of the clump settings ``kw`` (written in the input file headers)."""
    if kw["method"] == "given":
        return "clumps given by the caller"
    if kw["method"] == "greedy":
        return "greedy maximum coverage, inscribed spheres"
    if kw["allow_protrusion"]:
        return "optimised centres and radii, spheres may protrude"
    return "optimised centres, inscribed spheres"


def world_clumps(library, n_spheres, seed, clump="inscribed", workers=1, progress=False, clumps=None):
    """Clumps in world coordinates, per-grain world inertia tensors, and the sphere_clump settings used.

    ``clumps`` (one :class:`morpho.clump.SphereClump` per grain, shape frame) skips the clump computation, e.g. to
    export the same clumps to several codes or sizes; the settings are then ``{"method": "given"}``.
    """
    kw = clump_settings(clump, n_spheres)
    mp = library.mass_properties()
    R = quaternion_to_matrix(library.quaternions)
    if clumps is not None:
        clumps = list(clumps)
        if len(clumps) != len(library):
            raise ValueError(f"clumps: need one clump per grain ({len(library)}), got {len(clumps)}")
        for c in clumps:
            if not (hasattr(c, "centers") and hasattr(c, "radii")):
                raise TypeError(f"clumps must be morpho.clump.SphereClump objects, got {type(c).__name__}")
        kw = {"method": "given"}
    else:
        clumps = clump_shapes(library.shapes, n_spheres=n_spheres, seed=seed, workers=workers, progress=progress,
                              **kw)
    out = []
    for i, c in enumerate(clumps):
        centers = (c.centers - mp["centroid"][i]) @ R[i].T + library.positions[i]
        Iw = R[i] @ mp["inertia"][i] @ R[i].T
        out.append((centers, c.radii, Iw))
    return out, kw


def max_protrusion(library, clumps, kw):
    """Largest sphere protrusion over the equivalent diameter (0 for inscribed clumps, by construction)."""
    if kw["method"] != "given" and not kw.get("allow_protrusion", False):
        return 0.0
    mp = library.mass_properties()
    R = quaternion_to_matrix(library.quaternions)
    worst = 0.0
    for i, (centers, radii, _) in enumerate(clumps):
        s = library.shapes[i]
        local = SphereClump((centers - library.positions[i]) @ R[i] + mp["centroid"][i], radii)
        worst = max(worst, float(np.max(clump_protrusion(s, local, resolution=24))) / s.equivalent_diameter)
    return worst
