"""How good a clump is: the protrusion of its spheres out of the (convex) PSE and, by quasi-Monte Carlo in the
common bounding box, its volume error and IoU against the PSE (``benchmarks/clump.md``)."""
import numpy as np

from . import _common
from .spheres import SphereClump

__all__ = ["clump_protrusion", "clump_quality"]


def clump_protrusion(shape, clump, resolution=48):
    """How far each sphere sticks out of the (convex) PSE.

    For a convex body ``K`` with support function ``h_K``, the largest distance of a point of the sphere
    ``(c, r)`` outside ``K`` is ``max(0, r - min_n (h_K(n) - n . c))``. The minimum runs over the exact outward
    normals ``n`` at the vertices of a ``shape.mesh(resolution)`` (graded towards the edges), where
    ``h_K(n) = n . s`` for the surface vertex ``s``; sampling the normals can only miss a little protrusion (a
    lower bound that converges with ``resolution``).

    Parameters
    ----------
    shape : PolySuperellipsoid
    clump : SphereClump
        In the shape's geometric frame.
    resolution : int
        Mesh resolution that samples the normals.

    Returns
    -------
    (k,) float
        Protrusion of each sphere (0 for inscribed spheres), in the units of the shape.
    """
    if not isinstance(clump, SphereClump):
        raise TypeError(f"clump must be a SphereClump, got {type(clump).__name__}")
    v = np.asarray(shape.mesh(int(resolution)).vertices, dtype=np.float64)
    v = v[np.any(v != 0.0, axis=1)]
    n = shape.surface_normal(v)
    hs = np.einsum("ij,ij->i", n, v)
    out = np.empty(len(clump))
    for s in range(0, len(clump), 64):
        c = clump.centers[s:s + 64]
        out[s:s + 64] = clump.radii[s:s + 64] - np.min(hs[None, :] - c @ n.T, axis=1)
    return np.maximum(out, 0.0)


def clump_quality(shape, clump, n_points=2 ** 17, seed=0):
    """Volume error, IoU and protrusion of a clump against its PSE (scrambled-Sobol QMC in the common box).

    Parameters
    ----------
    shape : PolySuperellipsoid
    clump : SphereClump
        In the shape's geometric frame.
    n_points : int
        Number of QMC points (rounded up to a power of two).
    seed : int or None
        Seed of the Sobol scrambling; use a seed the clump was not built with for an independent check
        (:func:`sphere_clump` derives its own point sets from its seed, never this stream).

    Returns
    -------
    dict
        ``n_spheres``, ``clump_volume`` (QMC volume of the union), ``volume_error`` (relative, union vs exact PSE
        volume), ``sum_volume_error`` (relative, sum of sphere volumes vs PSE), ``iou``, ``max_protrusion``
        (largest distance of a sphere point outside the PSE, :func:`clump_protrusion`) and
        ``max_protrusion_rel`` (the same over the PSE's equivalent diameter).
    """
    lo, hi = shape.aabb
    lo = np.minimum(lo, (clump.centers - clump.radii[:, None]).min(axis=0))
    hi = np.maximum(hi, (clump.centers + clump.radii[:, None]).max(axis=0))
    rng = np.random.default_rng(seed)
    x = _common.sobol(int(n_points), lo, hi, rng)
    a = shape.contains(x)
    b = clump.contains(x)
    box = float(np.prod(hi - lo))
    vb = box * b.mean()
    v = shape.volume
    union = np.count_nonzero(a | b)
    prot = float(np.max(clump_protrusion(shape, clump)))
    return {"n_spheres": len(clump), "clump_volume": vb, "volume_error": (vb - v) / v,
            "sum_volume_error": (clump.sum_of_sphere_volumes - v) / v,
            "iou": float(np.count_nonzero(a & b) / union) if union else 0.0,
            "max_protrusion": prot, "max_protrusion_rel": prot / shape.equivalent_diameter}
