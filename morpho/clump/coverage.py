"""Greedy maximum coverage with inscribed spheres: the clump of ``method="greedy"`` and the warm start of
``method="optimized-sobol"``.

1. The PSE is meshed (vertices exactly on the surface). Because the PSE is convex, the mesh is a convex polytope
   *inside* the solid, and the distance from an interior point ``p`` to the polytope boundary is exactly
   ``min_f (d_f - n_f . p)`` over the face planes. A sphere of that radius about ``p`` is therefore inscribed in the
   polytope, hence in the PSE: every clump sphere lies inside the grain (no protrusion).
2. Candidate centres are scrambled-Sobol points inside the polytope, each with its maximal inscribed radius (a
   discrete medial-axis transform). Coverage points are a second Sobol set inside the exact PSE.
3. Spheres are chosen greedily: each step adds the candidate sphere that covers the most not-yet-covered coverage
   points (a sparse candidate x point incidence matrix; the objective is submodular, so greedy is within
   ``1 - 1/e`` of the best choice of that many candidates). The first pick is the largest inscribed sphere.

The greedy set plateaus (mean IoU about 0.81 at 20 spheres and 0.89 at 50 on the benchmark grains): the radii are
tied to a fixed candidate set and the corners and edges stay empty.
"""
import itertools
import logging

import numpy as np

from . import _common

logger = logging.getLogger(__name__)

__all__ = ["greedy_spheres"]


def greedy_spheres(shape, n_spheres, poly, n_candidates, n_cover, rng, min_gain):
    """Greedy maximum coverage with inscribed candidate spheres: centres (m, 3) and radii (m,), m <= n_spheres."""
    from scipy import sparse
    from scipy.spatial import cKDTree

    lo, hi = shape.aabb
    fill = shape.volume / float(np.prod(hi - lo))
    cand = _common.sobol(int(n_candidates / fill) + 1, lo, hi, rng)
    r = poly.depth(cand)
    keep = r > 0
    cand, r = cand[keep], r[keep]
    # the centre of the largest inscribed sphere is refined by a few pattern-search steps from the best candidate
    best = int(np.argmax(r))
    c0, r0 = cand[best].copy(), r[best]
    step = 0.25 * r0
    dirs = np.vstack([np.eye(3), -np.eye(3)])
    for _ in range(40):
        trial = c0 + step * dirs
        rt = poly.depth(trial)
        j = int(np.argmax(rt))
        if rt[j] > r0:
            c0, r0 = trial[j], rt[j]
        else:
            step *= 0.5
    cand = np.vstack([c0[None, :], cand])
    r = np.concatenate([[r0], r])
    cover = _common.sobol(int(n_cover / fill) + 1, lo, hi, rng)
    cover = cover[shape.contains(cover)]
    tree = cKDTree(cover)
    lists = tree.query_ball_point(cand, r)
    indptr = np.zeros(len(cand) + 1, dtype=np.int64)
    indptr[1:] = np.cumsum(np.fromiter(map(len, lists), dtype=np.int64, count=len(lists)))
    indices = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(indptr[-1]))
    A = sparse.csr_matrix((np.ones(len(indices), dtype=np.float64), indices, indptr), shape=(len(cand), len(cover)))
    Acsc = A.tocsc()
    gains = np.asarray(A.sum(axis=1)).ravel()
    covered = np.zeros(len(cover), dtype=bool)
    chosen = []
    for _ in range(int(n_spheres)):
        i = int(np.argmax(gains))
        if gains[i] <= max(0.0, float(min_gain) * len(cover)):
            break
        chosen.append(i)
        row = A.indices[A.indptr[i]:A.indptr[i + 1]]
        new = row[~covered[row]]
        covered[new] = True
        gains -= np.asarray(Acsc[:, new].sum(axis=1)).ravel()
        gains[i] = -1.0
    logger.debug("greedy clump: %d spheres cover %.4f of the coverage points", len(chosen), covered.mean())
    return cand[chosen], r[chosen]
