"""Grains from micro-CT volumes: segment a scan (:mod:`morpho.segmentation`) and fit every interior grain.

:func:`fit_ct` is the pipeline behind ``morpho fit --ct``: :func:`morpho.segmentation.segment`, the batch fit of
:func:`morpho.batch.fit_batch`, and optionally the calibrated error bars of re-imaging (:mod:`morpho._reimage`).
The image functions of :mod:`morpho.segmentation` are re-exported here (``morpho.ct.segment`` and so on), as they
were before the split.

Coordinates: array index ``(i, j, k)`` maps to the physical point ``voxel_size * (i, j, k)``; all lengths returned
are in the unit of ``voxel_size`` (metres once ``units`` is given).
"""
import logging
import os

import numpy as np

from ._reimage import apply_reimage, check_uncertainty, store_reimage
from .batch import fit_batch
from .io import unit_factor
from .segmentation import (Grain, check_voxel_size, extract_grain, field_of_view_mask, grey_level, is_label_image,
                           load_volume, midpoint_threshold, otsu_threshold, save_volume, segment)

logger = logging.getLogger(__name__)

__all__ = ["Grain", "load_volume", "save_volume", "segment", "extract_grain", "fit_ct", "otsu_threshold",
           "midpoint_threshold", "is_label_image", "field_of_view_mask", "grey_level"]


def fit_ct(path_or_volume, voxel_size=1.0, preset="balanced", robust=False, workers=1, scheduler=None,
           progress=False, output=None, segment_options=None, uncertainty="asymptotic", reimage_k=32,
           reimage_seed=0, units=None, **fit_options):
    """Segment a CT volume and fit every interior grain; each result carries the volume error and IoU.

    Parameters
    ----------
    path_or_volume : str, os.PathLike or (nx, ny, nz) array
    voxel_size : float
        Voxel edge, in ``units`` (default: the unit of the results, metres by the toolkit's convention).
    preset : str
        :data:`morpho.fit.PRESETS` key.
    robust : bool
    workers : int
        Worker processes (1 = in this process).
    scheduler : str or dask.distributed.Client, optional
        Dask scheduler address or client.
    progress : bool
        tqdm progress bar.
    output : str, optional
        Write the batch JSON there (results stream to ``output + ".partial.jsonl"`` and a batch resumes).
    segment_options : dict, optional
        Keyword arguments of :func:`segment`.
    uncertainty : {"asymptotic", "reimage"}
        ``"asymptotic"`` (default): each result's own covariance (point scatter only; far too small for CT
        grains). ``"reimage"``: calibrated error bars by re-imaging (:mod:`morpho._reimage`): the blur, noise and
        grey levels are estimated from the scan around each grain, the fitted grain is re-rendered at random
        sub-voxel offsets, segmented and refitted ``reimage_k`` times as here; the results are then
        bias-corrected (``shape``, ``center``), ``covariance`` / ``shape_std`` are the spread of the refits, the
        uncorrected fit and the imaging model are in ``extra["reimage"]`` and the cost in
        ``summary["uncertainty"]`` (about ``reimage_k`` segmentations and fits of one grain per grain).
    reimage_k : int
        Re-imaged refits per grain (>= 4; default 32).
    reimage_seed : int
        Seed of the re-imaging draws.
    units : str or float, optional
        Unit of ``voxel_size`` (``"um"``, ``"mm"``, ... or a factor to metres; :func:`morpho.io.unit_factor`):
        the results are then in metres, and the conversion is recorded in ``summary["settings"]``.
    **fit_options
        Passed to :func:`morpho.fit.fit_points`.

    Returns
    -------
    dict
        The batch document of :func:`morpho.batch.fit_batch` (``"grains"``, ``"failures"``, ``"summary"``).
    """
    uncertainty, reimage_k = check_uncertainty(uncertainty, reimage_k)
    vs = check_voxel_size(voxel_size)
    unit_record = {}
    if units is not None:
        factor = unit_factor(units)
        unit_record = {"units": units if isinstance(units, str) else float(units), "unit_factor": factor,
                       "voxel_size_input": vs, "length_unit": "m"}
        vs = check_voxel_size(vs * factor)
    if isinstance(path_or_volume, (str, os.PathLike)):
        vol = load_volume(path_or_volume)
        src = os.fspath(path_or_volume)
    else:
        vol = np.asarray(path_or_volume)
        src = "volume"
    grains = segment(vol, voxel_size=vs, **(segment_options or {}))
    items = [{"points": g.points, "grain_id": g.label, "source": src, "reference": g} for g in grains]
    doc = fit_batch(items, preset=preset, robust=robust, workers=workers, scheduler=scheduler,
                    progress=progress, output=output,
                    settings={"voxel_size": vs, "segment_options": segment_options or {}, **unit_record},
                    input_files=[src] if isinstance(path_or_volume, (str, os.PathLike)) else (), **fit_options)
    if uncertainty == "reimage":
        summary = apply_reimage(doc, {str(g.label): g for g in grains}, vol, segment_options, preset, robust,
                                fit_options, k=reimage_k, seed=reimage_seed, workers=workers, voxel_size=vs)
        store_reimage(doc, summary, output)
    return doc
