"""Clumps of many grains: each unique shape computed once, optionally in worker processes and with a progress bar;
results do not depend on the worker count."""
import logging
import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from . import _common
from .api import sphere_clump
from .spheres import SphereClump

logger = logging.getLogger(__name__)

__all__ = ["clump_shapes", "clump_library"]


def _clump_task(shape, n_spheres, seed, kwargs):
    """Worker entry point of :func:`clump_library` (module level, so that it pickles)."""
    c = sphere_clump(shape, n_spheres=n_spheres, seed=seed, **kwargs)
    return c.centers, c.radii


def _check_workers(workers):
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)):
        raise TypeError(f"workers must be an integer, got {type(workers).__name__}")
    if workers < 0:
        raise ValueError(f"workers must be >= 0 (0 = one per CPU core), got {workers}")
    return int(workers) if workers > 0 else max(1, os.cpu_count() or 1)


def clump_shapes(shapes, n_spheres=10, seed=0, workers=1, progress=False, **kwargs):
    """Clumps of many shapes, each unique shape computed once, optionally in worker processes.

    Parameters
    ----------
    shapes : sequence of PolySuperellipsoid
    n_spheres : int
    seed : int or None
        Seed of every clump; a clump depends only on its shape, ``n_spheres``, ``seed`` and ``kwargs``, never on
        ``workers`` or on the other shapes, so results are identical for any worker count.
    workers : int
        Worker processes (``1``: compute in this process; ``0``: one per CPU core). Identical shapes (equal
        parameters) are computed once and shared.
    progress : bool
        Show a tqdm progress bar (on stderr) over the unique shapes.
    **kwargs
        Passed to :func:`sphere_clump` (``method``, ``allow_protrusion``, ...).

    Returns
    -------
    list of SphereClump
        One per input shape, in order, in the shape frames.

    Raises
    ------
    TypeError, ValueError
        For bad ``workers``/``progress`` or bad clump settings (checked before any work starts).
    """
    shapes = list(shapes)
    workers = _check_workers(workers)
    if not isinstance(progress, (bool, np.bool_)):
        raise TypeError(f"progress must be a bool, got {type(progress).__name__}")
    for s in shapes:
        if not hasattr(s, "inside_outside") or not hasattr(s, "aabb"):
            raise TypeError(f"shapes must be PolySuperellipsoids, got {type(s).__name__}")
    if not shapes:
        return []
    # validate the settings once, cheaply, in this process (a worker error would surface late)
    _common.check_inputs(shapes[0], n_spheres, kwargs.get("method", "optimized"))
    if "allow_protrusion" in kwargs and not isinstance(kwargs["allow_protrusion"], (bool, np.bool_)):
        raise TypeError(f"allow_protrusion must be a bool, got {type(kwargs['allow_protrusion']).__name__}")
    unique = {}
    for s in shapes:
        unique.setdefault(s, len(unique))
    order = list(unique)
    if len(order) < len(shapes):
        logger.info("clumps: %d grains, %d unique shapes computed", len(shapes), len(order))
    from tqdm.auto import tqdm

    results = [None] * len(order)
    bar = tqdm(total=len(order), desc=f"sphere clumps ({n_spheres} spheres)", unit="grain", disable=not progress,
               leave=False)
    try:
        nproc = min(workers, len(order))
        if nproc <= 1:
            for j, s in enumerate(order):
                results[j] = _clump_task(s, n_spheres, seed, kwargs)
                bar.update(1)
        else:
            # fork where available (Linux): no re-import of the caller's main module, cheap start; the workers
            # only run numpy/scipy code. Elsewhere the platform default (spawn).
            methods = multiprocessing.get_all_start_methods()
            ctx = multiprocessing.get_context("fork" if sys.platform.startswith("linux") and "fork" in methods
                                              else None)
            with ProcessPoolExecutor(max_workers=nproc, mp_context=ctx) as ex:
                futures = {ex.submit(_clump_task, s, n_spheres, seed, kwargs): j for j, s in enumerate(order)}
                for fut in as_completed(futures):
                    results[futures[fut]] = fut.result()
                    bar.update(1)
    finally:
        bar.close()
    clumps = [SphereClump(*res) for res in results]
    return [clumps[unique[s]] for s in shapes]  # identical shapes share one (read-only by convention) clump


def clump_library(library, n_spheres=10, seed=0, workers=1, progress=False, **kwargs):
    """Clumps (list of :class:`SphereClump`, shape frames) of every grain of a :class:`morpho.library.GrainLibrary`.

    Parameters
    ----------
    library : GrainLibrary
    n_spheres : int
    seed : int or None
    workers : int
        Worker processes (see :func:`clump_shapes`; results do not depend on it).
    progress : bool
        Show a tqdm progress bar.
    **kwargs
        Passed to :func:`sphere_clump` (``method``, ``allow_protrusion``, ...).

    Returns
    -------
    list of SphereClump
    """
    return clump_shapes(library.shapes, n_spheres=n_spheres, seed=seed, workers=workers, progress=progress, **kwargs)
