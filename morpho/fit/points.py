"""Preparation of a cloud for the fit: validation (:func:`prepare_points`), outlier filters, voxel-grid downsampling
and the PCA frame.
"""
import logging

import numpy as np

from .._validate import as_points
from .options import MIN_POINTS

logger = logging.getLogger("morpho.fit")

__all__ = ["columns_of", "voxel_downsample", "statistical_outlier_removal", "density_filter", "prepare_points", "pca"]


def columns_of(a):
    """``(n, 3)`` -> C-contiguous ``(3, n)``: NumPy's reductions over axis 0 of an ``(n, 3)`` array are about 10x
    slower than over the rows of its transpose (a copy of a few thousand points costs less than the difference)."""
    return np.ascontiguousarray(a.T)


def voxel_downsample(p, target, rng, average=True):
    """Voxel-grid downsampling to about ``target`` points (centroid of each occupied cell, or with
    ``average=False`` one of its points at random), then a random cut.

    The centroid of a cell averages the noise but lies inside a convex surface (by about the curvature times the
    cell size squared over 16): at low noise and many points that shrinkage is larger than the standard error of
    a half-axis (``benchmarks/fit_bias.md``), so the bias-corrected refinement (``refine="orthogonal"``) keeps
    original points (unbiased, with the noise the correction assumes)."""
    if len(p) <= target:
        return p
    pt = columns_of(p)
    pmin = pt.min(axis=1)
    ext = pt.max(axis=1) - pmin
    # a closed surface of extent L has area ~ 2 (Lx Ly + Ly Lz + Lz Lx); cells of side h hold ~ area / h^2
    area = 2.0 * (ext[0] * ext[1] + ext[1] * ext[2] + ext[2] * ext[0])
    h = np.sqrt(area / target) * 0.9
    rel = p - pmin
    for _ in range(4):
        ijk = np.floor(rel / h).astype(np.int64)
        # floor is monotonic: the largest cell index of each axis is that of the largest coordinate
        dims = np.floor(ext / h).astype(np.int64) + 1
        key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]  # one int64 per cell
        n_cells = int(dims[0]) * int(dims[1]) * int(dims[2])
        if n_cells <= 8 * len(p) + 100_000:
            # dense occupancy count instead of a sort (np.unique): the same cells in the same (key) order
            occ = np.bincount(key, minlength=n_cells)
            full = occ > 0
            counts = occ[full]
            inv = (np.cumsum(full) - 1)[key]
        else:
            _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
            inv = inv.ravel()
        if len(counts) >= target or h < 1e-12:
            break
        h *= np.sqrt(len(counts) / target) * 0.9
    if average:
        out = np.stack([np.bincount(inv, p[:, k], len(counts)) for k in range(3)], axis=1)
        out /= counts[:, None]
    else:
        # one random member per cell: the first of each cell in a random order of the points
        order = rng.permutation(len(p))
        first = np.full(len(counts), len(p), dtype=np.int64)
        np.minimum.at(first, inv[order], np.arange(len(p)))
        out = p[np.sort(order[first])]
    if len(out) > target:
        out = out[rng.choice(len(out), target, replace=False)]
    return out


def statistical_outlier_removal(p, nb_neighbors=20, std_ratio=2.0):
    """Indices of the points kept by open3d's statistical outlier removal (scipy KD-tree if open3d is absent)."""
    try:
        import open3d as o3d
    except ImportError:  # pragma: no cover - open3d is a dependency, the fallback keeps the library usable
        from scipy.spatial import cKDTree
        k = min(nb_neighbors + 1, len(p))
        d, _ = cKDTree(p).query(p, k=k)
        md = d[:, 1:].mean(axis=1)
        return np.flatnonzero(md <= md.mean() + std_ratio * md.std())
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(p, dtype=np.float64)))
    _, idx = pc.remove_statistical_outlier(nb_neighbors=int(nb_neighbors), std_ratio=float(std_ratio))
    return np.asarray(idx, dtype=np.int64)


def density_filter(p, k=8, n_mad=2.5, passes=2):
    """Indices of points whose mean distance to their ``k`` nearest neighbours is not an outlier.

    A robust variant of statistical outlier removal: the threshold is ``median + n_mad * 1.4826 MAD`` of the
    mean neighbour distance, so a large fraction of scattered outliers does not inflate it (open3d's
    mean + std rule keeps most of a 30% uniform background).
    """
    from scipy.spatial import cKDTree

    idx = np.arange(len(p))
    for _ in range(int(passes)):
        q = p[idx]
        kk = min(k + 1, len(q))
        d, _ = cKDTree(q).query(q, k=kk)
        md = d[:, 1:].mean(axis=1)
        med = np.median(md)
        mad = 1.4826 * np.median(np.abs(md - med))
        keep = md <= med + n_mad * max(mad, 1e-12 * med)
        if keep.all() or np.count_nonzero(keep) < MIN_POINTS:
            break
        idx = idx[keep]
    return idx


def prepare_points(points, min_points=MIN_POINTS):
    """Validate a cloud: finite, (n, 3), enough distinct points, not planar or collinear.

    Returns
    -------
    (m, 3) float
        The distinct points (exact duplicates removed).
    """
    p = as_points(points, name="points")
    if len(p) == 0:
        raise ValueError("points is empty: a PSE fit needs a surface point cloud")
    # exact duplicates are adjacent after sorting by a 64-bit hash of the coordinates' bits (one integer sort
    # instead of a 3-key lexsort, 7x faster); "+ 0.0" maps -0.0 to 0.0 so equal values have equal bits
    q = p + 0.0
    b = q.view(np.uint64)
    h = (b[:, 0] * np.uint64(0x9E3779B97F4A7C15)) ^ (b[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F)) \
        ^ (b[:, 2] * np.uint64(0x165667B19E3779F9))
    hs = np.sort(h)
    if np.any(hs[1:] == hs[:-1]):
        # equal hashes: possible duplicates (the input order is kept only for a cloud without them)
        order = np.argsort(h)
        sp = q[order]
        keep = np.ones(len(sp), dtype=bool)
        keep[1:] = np.any(sp[1:] != sp[:-1], axis=1)
        uniq = sp[keep]
    else:
        uniq = q
    if len(uniq) < len(p):
        logger.debug("dropped %d duplicate points", len(p) - len(uniq))
    if len(uniq) < min_points:
        raise ValueError(f"points has {len(uniq)} distinct points (of {len(p)}); a 14-parameter PSE fit needs "
                         f"at least {min_points}")
    c = uniq - columns_of(uniq).mean(axis=1)
    # singular values of the centred cloud from its 3 x 3 scatter (einsum: no BLAS/LAPACK thread pool on a
    # tiny problem); sqrt(eigenvalue) resolves ratios down to ~1e-8, far below the 1e-6 thresholds
    sv = np.sqrt(np.clip(np.linalg.eigvalsh(np.einsum("ni,nj->ij", c, c)), 0.0, None))[::-1]
    if sv[0] == 0.0:
        raise ValueError("points are all identical")
    if sv[1] < 1e-6 * sv[0]:
        raise ValueError("points are collinear: a PSE cannot be fitted to a line")
    if sv[2] < 1e-6 * sv[0]:
        raise ValueError("points are planar: a PSE cannot be fitted to a flat cloud")
    return uniq


def pca(p, weights=None):
    """Mean (3,), ascending eigenvalues (3,) and right-handed eigenvectors (3, 3, columns) of the (weighted) scatter
    of ``p`` (n, 3)."""
    if weights is None:
        mean = columns_of(p).mean(axis=1)
        c = p - mean
        cov = np.einsum("ni,nj->ij", c, c) / len(p)
    else:
        w = weights
        mean = (w[:, None] * p).sum(0) / w.sum()
        c = p - mean
        cov = np.einsum("n,ni,nj->ij", w, c, c) / w.sum()
    evals, evecs = np.linalg.eigh(cov)
    if np.linalg.det(evecs) < 0:
        evecs[:, 2] *= -1
    return mean, evals, evecs
