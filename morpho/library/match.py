"""Grain libraries matched to a real sand's descriptor table (Sand Atlas CSV) and the KS distances that measure it.

:meth:`morpho.library.GrainLibrary.match_descriptors` builds its grains with :func:`match_shapes`.
"""
import logging
import numbers
import os

import numpy as np

from .. import mass as _mass
from ..descriptors import DescriptorTable, equivalent_diameter, inertia_equivalent_dimensions, read_sand_atlas_csv
from .generate import draw_spec

logger = logging.getLogger("morpho.library")

__all__ = ["ks_distance", "as_table", "match_shapes"]


def ks_distance(a, b):
    """Two-sample Kolmogorov-Smirnov statistic between the finite values of ``a`` and ``b``."""
    from scipy.stats import ks_2samp

    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return float(ks_2samp(a[np.isfinite(a)], b[np.isfinite(b)]).statistic)


def as_table(table, units=None):
    """A :class:`~morpho.descriptors.DescriptorTable` from a CSV path (Sand Atlas, ``units`` as in
    :func:`~morpho.descriptors.read_sand_atlas_csv`), a table or a dict of columns."""
    if isinstance(table, (str, os.PathLike)):
        t = read_sand_atlas_csv(table, units=units)
        return t
    if isinstance(table, DescriptorTable):
        return table
    if isinstance(table, dict):
        return DescriptorTable({k: np.asarray(v) for k, v in table.items()})
    raise TypeError(f"table must be a CSV path, a DescriptorTable or a dict of columns, got {type(table).__name__}")


def match_shapes(table, n, seed=None, eps1=(0.7, 1.3), eps2=(0.7, 1.3), eccentricity=(0.4, 0.6), max_iter=40,
                 tol=1e-9, units=None):
    """The grains of :meth:`morpho.library.GrainLibrary.match_descriptors` (its parameters but ``density``).

    Returns
    -------
    ref : DescriptorTable
        The table read.
    params : (n, 8) float
        Shape parameters (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2), scaled to the drawn rows' diameters.
    sources : list of str
    attributes : dict
        ``table_row``: (n,) float, the table row each grain matches.
    metadata : dict
        Generator, seed, table, row counts, options and the shape iteration's count and error.
    """
    if isinstance(n, bool) or not isinstance(n, (numbers.Integral, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    ref = as_table(table, units)
    for c in ("flatness", "elongation", "equivalent_diameter"):
        if c not in ref:
            raise ValueError(f"descriptor table lacks the column {c!r}")
    F = np.asarray(ref["flatness"], float)
    E = np.asarray(ref["elongation"], float)
    D = np.asarray(ref["equivalent_diameter"], float)
    ok = np.isfinite(F) & np.isfinite(E) & np.isfinite(D) & (F > 0) & (F <= 1) & (E > 0) & (E <= 1) & (D > 0)
    n_rows, n_ok = len(F), int(ok.sum())
    if n_ok < n_rows:
        logger.warning("match_descriptors: %d of %d table rows dropped (flatness or elongation missing or "
                       "outside (0, 1], or no diameter > 0); %d used", n_rows - n_ok, n_rows, n_ok)
    if n_ok < 2:
        raise ValueError(f"descriptor table has {n_ok} valid row(s) of {n_rows} ({n_rows - n_ok} dropped: "
                         f"flatness, elongation must be in (0, 1] and the diameter > 0); at least 2 are needed")
    rng = np.random.default_rng(seed)
    rows = rng.choice(np.flatnonzero(ok), size=int(n), replace=True)
    Ft, Et, Dt = F[rows], E[rows], D[rows]
    e1 = draw_spec(rng, eps1, n, "eps1", 0.0, 2.0)
    e2 = draw_spec(rng, eps2, n, "eps2", 0.0, 2.0)
    ecc = np.stack([draw_spec(rng, eccentricity, n, "eccentricity", 0.0, 1.0) for _ in range(3)], axis=1)
    perm = np.argsort(rng.random((n, 3)), axis=1)  # perm[i, k] = shape axis of the k-th longest length
    target = np.column_stack([np.ones(n), Et, Et * Ft])  # L, I, S (relative)
    lengths = np.empty((n, 3))
    np.put_along_axis(lengths, perm, target, axis=1)
    rows_i = np.arange(n)

    def build(lens):
        r = np.stack([lens * ecc, lens * (1.0 - ecc)], axis=2).reshape(n, 6)
        return np.column_stack([r, e1, e2])

    def ratios(P):
        mp = _mass.mass_properties_batch(P, 1.0)
        inertia = mp["inertia"]
        sec = 0.5 * np.trace(inertia, axis1=1, axis2=2)[:, None, None] * np.eye(3) - inertia
        axis_len = 2.0 * np.sqrt(5.0 * np.clip(np.diagonal(sec, axis1=1, axis2=2), 1e-300, None)
                                 / mp["volume"][:, None])
        dims = inertia_equivalent_dimensions(mp["principal_moments"], mp["volume"])
        return axis_len, dims[:, 1] / dims[:, 0], dims[:, 2] / dims[:, 1]

    # fixed point on the axis-wise equivalent lengths 2 sqrt(5 S_kk / V) (S = second moments about the
    # centroid); they equal the inertia-equivalent dimensions when the principal axes are the shape axes and
    # differ only by the small tilt that asymmetric radii cause
    err = np.inf
    it = 0
    for it in range(int(max_iter)):
        axis_len, Ea, Fa = ratios(build(lengths))
        err = float(max(np.max(np.abs(Ea / Et - 1)), np.max(np.abs(Fa / Ft - 1))))
        if err < tol:
            break
        want = np.empty((n, 3))
        np.put_along_axis(want, perm, target, axis=1)
        got = axis_len / np.take_along_axis(axis_len, perm[:, :1], axis=1)
        lengths = lengths * (want / got)
        lengths /= np.take_along_axis(lengths, perm[:, :1], axis=1)
    # polish on the principal (sorted) dimensions themselves, grain by grain, keeping only improving steps
    _, Ea, Fa = ratios(build(lengths))
    e_cur = np.maximum(np.abs(Ea / Et - 1), np.abs(Fa / Ft - 1))
    for _ in range(int(max_iter)):
        if e_cur.max() < tol:
            break
        axis_len, Ea, Fa = ratios(build(lengths))
        order = np.argsort(-axis_len, axis=1)
        trial = lengths.copy()
        trial[rows_i, order[:, 1]] *= Et / Ea
        trial[rows_i, order[:, 2]] *= (Et * Ft) / (Ea * Fa)
        trial = np.where(np.isfinite(trial) & (trial > 0), trial, lengths)
        _, Eb, Fb = ratios(build(trial))
        e_new = np.maximum(np.abs(Eb / Et - 1), np.abs(Fb / Ft - 1))
        better = e_new < e_cur
        if not better.any():
            break
        lengths[better] = trial[better]
        e_cur = np.where(better, e_new, e_cur)
    err = float(e_cur.max())
    logger.info("match_descriptors: shape iteration stopped after %d steps, max relative error %.2e", it + 1, err)
    P = build(lengths)
    deq = equivalent_diameter(_mass.moment(P, 0, 0, 0))
    P[:, :6] *= (Dt / deq)[:, None]
    src = ref.source if hasattr(ref, "source") else (os.fspath(table) if isinstance(table, (str, os.PathLike))
                                                        else "table")
    sources = [f"match:{os.path.basename(str(src))}"] * int(n)
    attributes = {"table_row": rows.astype(float)}
    metadata = {"generator": "match_descriptors", "seed": seed, "table": str(src),
                "n_table_rows": n_ok, "n_table_rows_dropped": n_rows - n_ok, "eps1": eps1, "eps2": eps2,
                "eccentricity": eccentricity, "shape_iterations": it + 1, "shape_max_relative_error": err}
    return ref, P, sources, attributes, metadata
