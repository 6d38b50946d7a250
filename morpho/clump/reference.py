"""NumPy references of the compiled clump kernels (:mod:`morpho._clump_cy`): the oracles of the kernel tests and
the fallbacks of a build without the kernels (:mod:`morpho.clump.kernels`). Each function or class here computes
what the compiled kernel of the same name computes, densely and slowly.
"""
import numpy as np

from . import _common
from .gridtools import axes_nodes, lbfgs_box, node_axes

__all__ = ["plane_depth", "soft_depth", "grid_objective", "greedy_cover", "greedy_cover_grid", "SoftDepth",
           "GridObjective", "ClumpProblem", "lbfgs"]


def plane_depth(normals, offsets, points):
    """NumPy reference of :func:`morpho._clump_cy.plane_depth`: the depth (n,)
    ``min_f (offsets_f - dot(normals_f, p))``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(p))
    for s in range(0, len(p), 1024):
        out[s:s + 1024] = np.min(offsets[None, :] - p[s:s + 1024] @ normals.T, axis=1)
    return out


def soft_depth(normals, offsets, c, tau):
    """NumPy reference of :class:`morpho._clump_cy.SoftDepth` over every plane: ``D`` (k,) and ``dD`` (k, 3)."""
    dep = offsets[None, :] - c @ normals.T
    dmin = dep.min(axis=1, keepdims=True)
    e = np.exp((dmin - dep) / tau)
    s = e.sum(axis=1)
    return dmin[:, 0] - tau * np.log(s), -(e @ normals) / s[:, None]


def grid_objective(t, origin, spacing, c, r, h, zcut, zdeep=np.inf):
    """NumPy reference of :class:`morpho._clump_cy.GridObjective`: objective, ``gc`` (k, 3) and ``gr`` (k,)."""
    t = np.asarray(t, dtype=np.float64)
    X = axes_nodes(node_axes(origin, spacing, t.shape))
    tt = t.reshape(-1)
    d = X[None, :, :] - c[:, None, :]  # (k, N, 3)
    rho = np.sqrt(np.einsum("kni,kni->kn", d, d)) + 1e-12
    z = (r[:, None] - rho) / h
    near = rho < (r + zcut * h)[:, None]
    sat = np.any(near & (z > zdeep), axis=0)  # saturated nodes: u = 1, no gradient
    e = np.where(near & ~sat[None, :], np.exp(np.minimum(z, 40.0)), 0.0)
    S = e.sum(axis=0)
    u = np.where(sat, 1.0, S / (1.0 + S))
    nin = tt.sum()
    val = 1.0 + float(np.sum(u * (1.0 - 2.0 * tt))) / nin
    g = e * ((1.0 - 2.0 * tt) / ((1.0 + S) ** 2 * h * nin))[None, :]
    gr = g.sum(axis=1)
    gc = np.einsum("kn,kni->ki", g / rho, d)
    return val, gc, gr


def greedy_cover(cand, rc, cover, n_pick, first, min_count):
    """NumPy reference of :func:`morpho._clump_cy.greedy_cover` (plain greedy, ties to the lowest index)."""
    A = np.sum((cover[None, :, :] - cand[:, None, :]) ** 2, axis=2) <= (rc * rc)[:, None]
    covered = np.zeros(len(cover), dtype=bool)
    out = []
    used = np.zeros(len(cand), dtype=bool)
    for step in range(int(n_pick)):
        gains = np.where(used, -1, np.count_nonzero(A & ~covered[None, :], axis=1))
        i = int(first) if step == 0 and first >= 0 else int(np.argmax(gains))
        if not (step == 0 and first >= 0) and gains[i] <= min_count:
            break
        out.append(i)
        used[i] = True
        covered |= A[i]
    return np.asarray(out, dtype=np.int64)


def greedy_cover_grid(cand, rc, t, origin, spacing, n_pick, first, min_count):
    """NumPy reference of :func:`morpho._clump_cy.greedy_cover_grid`: :func:`greedy_cover` on the grain nodes."""
    X = axes_nodes(node_axes(origin, spacing, t.shape))
    return greedy_cover(cand, rc, X[np.asarray(t).reshape(-1) > 0], n_pick, first, min_count)


class SoftDepth:
    """Fallback of :class:`morpho._clump_cy.SoftDepth` (every plane at every call)."""

    def __init__(self, normals, offsets, k):
        self.N, self.o, self.tau, self.rebuilds = normals, offsets, 1.0, 0

    def reset(self, tau, move, cut):
        self.tau = float(tau)

    def __call__(self, c, D, dD):
        D[:], dD[:] = soft_depth(self.N, self.o, c, self.tau)


class GridObjective:
    """Fallback of :class:`morpho._clump_cy.GridObjective` (dense NumPy; slow, for builds without the kernels)."""

    def __init__(self, t, origin, spacing):
        self.t, self.origin, self.sp = np.asarray(t, dtype=np.uint8), np.asarray(origin, dtype=np.float64), spacing
        self.nin = float(self.t.sum())

    def __call__(self, c, r, h, zcut, gc, gr, zdeep=np.inf):
        val, gc[:], gr[:] = grid_objective(self.t, self.origin, self.sp, c, r, h, zcut, zdeep)
        return val

    def coverage(self, c, r):
        X = axes_nodes(node_axes(self.origin, self.sp, self.t.shape))
        cnt, owner = _common.union_counts(X, c, np.maximum(r, 0.0))
        return cnt.astype(np.int32), owner.astype(np.int32)


class ClumpProblem:
    """NumPy reference of :class:`morpho._clump_cy.ClumpProblem` (objective of the optimisation vector)."""

    def __init__(self, grid, depth, k, h, zcut, zdeep):
        self.F, self.depth, self.k, self.h, self.zcut, self.zdeep, self.nfev = grid, depth, int(k), h, zcut, zdeep, 0
        self.n = 3 * self.k if depth is not None else 4 * self.k

    def __call__(self, x):
        k = self.k
        x = np.asarray(x, dtype=np.float64)
        c = np.ascontiguousarray(x[:3 * k].reshape(k, 3))
        gc, gr = np.empty((k, 3)), np.empty(k)
        self.nfev += 1
        if self.depth is None:
            v = self.F(c, np.ascontiguousarray(x[3 * k:]), self.h, self.zcut, gc, gr, self.zdeep)
            return v, np.concatenate([gc.ravel(), gr])
        D, dD = np.empty(k), np.empty((k, 3))
        self.depth(c, D, dD)
        v = self.F(c, D, self.h, self.zcut, gc, gr, self.zdeep)
        return v, (gc + gr[:, None] * dD).ravel()

    def radii(self, x):
        k = self.k
        x = np.asarray(x, dtype=np.float64)
        if self.depth is None:
            return x[3 * k:].copy()
        D, dD = np.empty(k), np.empty((k, 3))
        self.depth(np.ascontiguousarray(x[:3 * k].reshape(k, 3)), D, dD)
        return D


def lbfgs(problem, x0, lo, hi, maxiter, step0, ftol, m=8):
    """NumPy reference of :func:`morpho._clump_cy.lbfgs_box`: :func:`_lbfgs_box` on ``problem``."""
    return lbfgs_box(problem, x0, lo, hi, maxiter, step0, ftol, m)
