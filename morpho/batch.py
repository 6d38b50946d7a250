"""Fit many grains: in this process, in worker processes or on a Dask cluster, streaming results to disk.

:func:`fit_batch` returns (and with ``output`` writes atomically) the batch document::

    {"format": "morpho-fit-results", "version": 1,
     "grains": [FitResult.to_dict(), ...],
     "failures": [{"grain_id": ..., "source": ..., "error": "ValueError: ..."}, ...],
     "summary": {...}}

While it runs, every finished grain is appended as one JSON line to ``output + ".partial.jsonl"``; a batch that was
interrupted resumes from that file (grains already there are not fitted again) and the file is removed once the
final document is written. The first line of the partial file records the settings that change results (preset,
robust, the fit options, the caller's ``settings`` such as the CT voxel size, and the identity of ``input_files``)
and every grain line records the identity of its input (size, mtime_ns and a SHA-256 of the first and last MiB of a
file, or a SHA-256 of the points); a resume whose settings or inputs differ stops with a ``ValueError`` naming what
differs (``resume=False`` / ``morpho fit --no-resume`` refits from scratch), so results of two settings never mix. One grain's failure is recorded in ``failures``, never fatal; a non-converged fit is a
result with ``converged = false`` and is counted in the summary.
"""
import hashlib
import json
import logging
import multiprocessing as mp
import numbers
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from ._atomic import atomic_open

from . import io as _io
from .fit import FitResult, fit_points

logger = logging.getLogger(__name__)

__all__ = ["fit_batch", "load_results", "write_results", "summarize", "file_identity", "FORMAT", "VERSION"]

FORMAT = "morpho-fit-results"
VERSION = 1
PARTIAL_FORMAT = "morpho-fit-partial"
PARTIAL_VERSION = 1
_HASH_BLOCK = 1 << 20  # files up to 2 blocks are hashed whole


def file_identity(path):
    """Identity of an input file: ``{"size", "mtime_ns", "sha256", "complete"}``.

    ``sha256`` covers the size and the first and last MiB of the file (the whole file when it is at most 2 MiB,
    then ``complete`` is true).
    """
    st = os.stat(path)
    h = hashlib.sha256(str(st.st_size).encode())
    with open(path, "rb") as fh:
        if st.st_size <= 2 * _HASH_BLOCK:
            h.update(fh.read())
        else:
            h.update(fh.read(_HASH_BLOCK))
            fh.seek(-_HASH_BLOCK, os.SEEK_END)
            h.update(fh.read(_HASH_BLOCK))
    return {"size": int(st.st_size), "mtime_ns": int(st.st_mtime_ns), "sha256": h.hexdigest(),
            "complete": st.st_size <= 2 * _HASH_BLOCK}


def _same_file(old, new):
    """Whether two :func:`file_identity` records describe the same content (mtime only matters when the hash does
    not cover the whole file)."""
    if not isinstance(old, dict) or not isinstance(new, dict):
        return old == new
    if old.get("size") != new.get("size") or old.get("sha256") != new.get("sha256"):
        return False
    return bool(old.get("complete") and new.get("complete")) or old.get("mtime_ns") == new.get("mtime_ns")


def _describe_file_change(old, new):
    if not isinstance(old, dict) or not isinstance(new, dict):
        return "not recorded"
    if old.get("size") != new.get("size"):
        return f"size {old.get('size')} -> {new.get('size')} bytes"
    if old.get("sha256") != new.get("sha256"):
        return "content changed"
    return f"modification time changed (mtime_ns {old.get('mtime_ns')} -> {new.get('mtime_ns')})"


def _jsonable(x):
    """A JSON-comparable description of a setting (arrays by their SHA-256, objects by their type)."""
    if x is None or isinstance(x, (bool, str)):
        return x
    if isinstance(x, numbers.Integral):
        return int(x)
    if isinstance(x, numbers.Real):
        return float(x)
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in sorted(x.items(), key=lambda kv: str(kv[0]))}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _array_digest(x)
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    return f"<{type(x).__module__}.{type(x).__name__}>"


def _array_digest(a):
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return {"array_sha256": h.hexdigest(), "shape": list(a.shape)}


def _input_identity(pts, options):
    """Identity of one batch item's input: the file (:func:`file_identity`) or the SHA-256 of its points."""
    ident = {"options": _jsonable(options)}
    if isinstance(pts, str):
        ident["file"] = file_identity(pts)
    else:
        ident["points"] = _array_digest(np.asarray(pts, dtype=np.float64))
    return ident


def _same_input(old, new):
    if not isinstance(old, dict):
        return False
    if old.get("options") != new.get("options") or ("file" in old) != ("file" in new):
        return False
    if "file" in new:
        return _same_file(old["file"], new["file"])
    return old.get("points") == new.get("points")


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v and not ({"sha256", "size"} <= set(v) or "array_sha256" in v):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _check_resume(partial, header, settings, done, current):
    """Raise ``ValueError`` if the partial file's settings or inputs differ from this run's."""
    how = ("Rerun with the settings and inputs of the interrupted run to resume it, or with --no-resume "
           "(resume=False) to refit every grain from scratch.")
    if header is None:
        raise ValueError(f"cannot resume from {partial}: it records no settings (written by an older morpho or "
                         f"damaged), so its {len(done)} grain(s) might come from other settings. {how}")
    if header.get("version", 0) > PARTIAL_VERSION:
        raise ValueError(f"cannot resume from {partial}: partial-file version {header.get('version')} is newer "
                         f"than this reader ({PARTIAL_VERSION}). {how}")
    old, new = _flat(header.get("settings", {})), _flat(settings)
    diffs = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<unset>"), new.get(k, "<unset>")
        if k.startswith("input_files."):
            if not _same_file(a, b):
                diffs.append(f"input file {k[len('input_files.'):]}: "
                             + ("not in this run" if b == "<unset>" else "new in this run" if a == "<unset>"
                                else _describe_file_change(a, b)))
        elif a != b:
            diffs.append(f"{k}: {json.dumps(a)} in the partial file, {json.dumps(b)} now")
    if diffs:
        raise ValueError(f"cannot resume from {partial}: the interrupted run used other settings or inputs ("
                         + "; ".join(diffs) + f"). {how}")
    changed = [gid for gid, rec in done.items() if gid in current and not _same_input(rec.get("input"), current[gid])]
    if changed:
        detail = []
        for gid in changed[:5]:
            o, n = done[gid].get("input") or {}, current[gid]
            if "file" in n and "file" in o:
                detail.append(f"{gid} ({_describe_file_change(o['file'], n['file'])})")
            else:
                detail.append(f"{gid} (points or options differ)")
        raise ValueError(f"cannot resume from {partial}: the input of {len(changed)} grain(s) changed since the "
                         f"interrupted run: " + ", ".join(detail) + ("..." if len(changed) > 5 else "")
                         + f". {how}")


def _normalise_items(items):
    """Turn the accepted item kinds into ``(grain_id, source, points_or_path, reference, options)`` tuples."""
    out = []
    for k, it in enumerate(items):
        if isinstance(it, (str, os.PathLike)):
            path = os.fspath(it)
            out.append((path, path, path, None, {}))
        elif isinstance(it, dict):
            if "points" not in it:
                raise ValueError(f"batch item {k} is a dict without 'points'")
            gid = it.get("grain_id", k)
            out.append((gid, it.get("source"), it["points"], it.get("reference"), dict(it.get("options") or {})))
        elif hasattr(it, "points") and hasattr(it, "label") and hasattr(it, "mask"):  # ct.Grain
            out.append((int(it.label), None, it.points, it, {}))
        else:
            out.append((k, None, it, None, {}))
    ids = [str(o[0]) for o in out]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})[:5]
        raise ValueError(f"batch items have duplicate grain ids {dup}")
    return out


def _fit_one(payload):
    """Worker: fit one grain; never raises (errors become failure records)."""
    gid, source, pts, reference, preset, robust, options = payload
    t0 = time.perf_counter()
    try:
        if isinstance(pts, str):
            pts, mesh = read_input(pts, options.pop("read_options", {}))
            if reference is None and mesh is not None and mesh.is_watertight:
                reference = mesh  # a closed grain surface: score the fit against it
        res = fit_points(pts, preset=preset, robust=robust, reference=reference, source=source, grain_id=gid,
                         **options)
        return {"status": "ok", "grain_id": gid, "result": res.to_dict()}
    except Exception as exc:  # one grain's failure is reported, not fatal
        return {"status": "failed", "grain_id": gid,
                "failure": {"grain_id": gid, "source": source, "error": f"{type(exc).__name__}: {exc}",
                            "time": time.perf_counter() - t0}}


def read_input(path, read_options):
    """Points of a cloud or mesh file, and the mesh itself for mesh formats (else None)."""
    ext = os.path.splitext(path)[1].lower()
    is_mesh = ext in (".stl", ".obj", ".off", ".glb") or (ext == ".ply" and _io.is_mesh_ply(path))
    ro = dict(read_options)
    if not is_mesh:
        ro.pop("sample", None)
        return _io.read_points(path, **ro), None
    mesh = _io.read_mesh(path, units=ro.get("units"), scale=ro.get("scale", 1.0))
    n = ro.get("sample")
    if n:
        pts, _ = _io.sample_mesh(mesh, int(n), ro.get("seed", 0))
    else:
        pts = np.asarray(mesh.vertices, dtype=np.float64)
    return pts, mesh


def _read_partial(path):
    """``(header, records)`` of a partial JSONL file (a truncated line is ignored; header None when absent)."""
    recs = []
    header = None
    if not os.path.exists(path):
        return header, recs
    with open(path, "r", encoding="utf-8") as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                logger.warning("ignoring a truncated line in %s", path)
                continue
            if isinstance(rec, dict) and rec.get("format") == PARTIAL_FORMAT:
                header = header or rec
            elif isinstance(rec, dict) and "grain_id" in rec and "status" in rec:
                recs.append(rec)
            else:
                logger.warning("ignoring an unrecognised line in %s", path)
    return header, recs


def summarize(grains, failures):
    """Summary statistics of a batch (counts, residual, volume-error and IoU distributions)."""
    def stats(vals):
        v = np.asarray([x for x in vals if x is not None and np.isfinite(x)], dtype=np.float64)
        if v.size == 0:
            return None
        return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max()),
                "mean": float(v.mean())}

    not_conv = [g.get("grain_id") for g in grains if not g.get("converged", False)]
    return {
        "n_total": len(grains) + len(failures), "n_fitted": len(grains), "n_failed": len(failures),
        "n_not_converged": len(not_conv), "not_converged": not_conv,
        "rms": stats(g.get("rms") for g in grains), "p95": stats(g.get("p95") for g in grains),
        "abs_volume_error": stats(abs(g["volume_error"]) for g in grains if g.get("volume_error") is not None),
        "iou": stats(g.get("iou") for g in grains),
        "time_per_grain": stats(g.get("time") for g in grains),
    }


def write_results(path, grains, failures, extra_summary=None):
    """Write the batch document atomically; returns it."""
    doc = {"format": FORMAT, "version": VERSION, "grains": list(grains), "failures": list(failures),
           "summary": summarize(grains, failures)}
    if extra_summary:
        doc["summary"].update(extra_summary)
    with atomic_open(path, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1, allow_nan=False)
    return doc


def load_results(path_or_doc):
    """Read a batch document and rebuild the results.

    Returns
    -------
    results : list of FitResult
    doc : dict
        The raw document.
    """

    if isinstance(path_or_doc, dict):
        doc = path_or_doc
    else:
        with open(os.fspath(path_or_doc), "r", encoding="utf-8") as fh:
            doc = json.load(fh)
    if doc.get("format") != FORMAT:
        raise ValueError(f"not a {FORMAT} document (format={doc.get('format')!r})")
    if int(doc.get("version", 0)) > VERSION:
        raise ValueError(f"{FORMAT} version {doc.get('version')} is newer than this reader ({VERSION})")
    return [FitResult.from_dict(g) for g in doc.get("grains", [])], doc


def _executor_iter(payloads, workers, scheduler):
    """Yield worker outputs as they complete."""
    if scheduler is not None:
        from dask.distributed import Client, as_completed as dask_completed
        client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
        own = client is not scheduler
        try:
            futures = [client.submit(_fit_one, p, pure=False) for p in payloads]
            for fut in dask_completed(futures):
                try:
                    yield fut.result()
                except Exception as exc:
                    idx = futures.index(fut)
                    yield _crash_record(payloads[idx], exc)
        finally:
            if own:
                client.close()
    elif workers and int(workers) > 1:
        with ProcessPoolExecutor(max_workers=int(workers), mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(_fit_one, p): p for p in payloads}
            for fut in as_completed(futs):
                try:
                    yield fut.result()
                except Exception as exc:  # a crashed worker process
                    yield _crash_record(futs[fut], exc)
    else:
        for p in payloads:
            yield _fit_one(p)


def _crash_record(payload, exc):
    gid, source = payload[0], payload[1]
    return {"status": "failed", "grain_id": gid,
            "failure": {"grain_id": gid, "source": source, "error": f"{type(exc).__name__}: {exc}"}}


def fit_batch(items, preset="balanced", robust=False, workers=1, scheduler=None, output=None, resume=True,
              progress=False, settings=None, input_files=(), **fit_options):
    """Fit a batch of grains.

    Parameters
    ----------
    items : iterable
        Point arrays (n, 3), file paths (read by :func:`morpho.io.read_points`), :class:`morpho.ct.Grain`
        objects or dicts ``{"points", "grain_id", "source", "reference", "options"}``. Grain ids default to the
        position in ``items`` (the label for a Grain, the path for a file) and must be unique.
    preset : str
    robust : bool
    workers : int
        Worker processes on this machine (1 = sequential in this process).
    scheduler : str or dask.distributed.Client, optional
        Run on a Dask cluster instead (address like ``"tcp://host:8786"`` or a client).
    output : str, optional
        Path of the batch JSON; results stream to ``output + ".partial.jsonl"`` while running.
    resume : bool
        Skip grains already in the partial file of an interrupted run with the same ``output``. The run's settings
        and inputs must be those recorded in that file, else ``ValueError`` (nothing is mixed); ``False`` removes
        the partial file and fits every grain.
    progress : bool
        Show a tqdm progress bar (on stderr).
    settings : dict, optional
        Further JSON-serialisable settings that change the results (e.g. the CT voxel size, threshold, units),
        recorded in the partial file and compared on resume.
    input_files : sequence of str, optional
        Files the items were made from (e.g. CT volumes); their identities (:func:`file_identity`) are recorded
        and compared on resume. File items are always checked.
    **fit_options
        Passed to :func:`morpho.fit.fit_points` for every grain.

    Returns
    -------
    dict
        The batch document (see the module docstring).
    """
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    if isinstance(workers, bool) or not isinstance(workers, (numbers.Integral, type(None))):
        raise TypeError(f"workers must be an integer >= 1, got {workers!r}")
    if workers is not None and int(workers) < 1:
        raise ValueError(f"workers must be >= 1 (1 = in this process), got {workers}")
    norm = _normalise_items(items)
    partial = None if output is None else os.fspath(output) + ".partial.jsonl"
    done = {}
    identity = {}
    run_settings = None
    if partial is not None:
        identity = {str(gid): _input_identity(pts, {**fit_options, **opts}) for gid, _, pts, _, opts in norm}
        run_settings = {"preset": preset, "robust": bool(robust), "fit_options": _jsonable(fit_options),
                        "settings": _jsonable(dict(settings or {})),
                        "input_files": {os.fspath(f): file_identity(f) for f in input_files}}
        run_settings = json.loads(json.dumps(run_settings))
    fresh = True
    if partial is not None and os.path.exists(partial):
        if resume:
            header, recs = _read_partial(partial)
            for rec in recs:
                done[str(rec.get("grain_id"))] = rec
            if header is None and not done:
                logger.info("ignoring %s: it holds no settings and no grain", partial)
                os.remove(partial)
            else:
                _check_resume(partial, header, run_settings, done, identity)
                fresh = False
                logger.info("resuming: %d grains already in %s", len(done), partial)
        else:
            os.remove(partial)
    todo = [(gid, src, pts, ref, {**fit_options, **opts}) for gid, src, pts, ref, opts in norm
            if str(gid) not in done]
    payloads = [(gid, src, pts, ref, preset, robust, dict(opts)) for gid, src, pts, ref, opts in todo]
    if partial is not None:
        os.makedirs(os.path.dirname(os.path.abspath(partial)), exist_ok=True)
    fh = open(partial, "a", encoding="utf-8") if partial is not None else None
    new = []
    try:
        if fh is not None and fresh:
            fh.write(json.dumps({"format": PARTIAL_FORMAT, "version": PARTIAL_VERSION,
                                 "settings": run_settings}, allow_nan=False) + "\n")
            fh.flush()
        with tqdm(total=len(norm), initial=len(norm) - len(todo), disable=not progress, unit="grain",
                  desc="fit") as bar:
            for rec in _executor_iter(payloads, workers, scheduler):
                new.append(rec)
                if fh is not None:
                    fh.write(json.dumps({**rec, "input": identity.get(str(rec["grain_id"]))},
                                        allow_nan=False) + "\n")
                    fh.flush()
                bar.update(1)
    finally:
        if fh is not None:
            fh.close()
    records = {str(r["grain_id"]): r for r in list(done.values()) + new}
    order = [str(n[0]) for n in norm]
    grains = [records[i]["result"] for i in order if i in records and records[i]["status"] == "ok"]
    failures = [records[i]["failure"] for i in order if i in records and records[i]["status"] != "ok"]
    extra = {"preset": preset, "robust": bool(robust), "workers": int(workers or 1),
             "scheduler": None if scheduler is None else str(getattr(scheduler, "scheduler", scheduler)),
             "wall_time": time.perf_counter() - t0, "n_resumed": len(norm) - len(todo)}
    if settings:
        extra["settings"] = _jsonable(dict(settings))  # e.g. the CT voxel size and its unit conversion
    if output is not None:
        doc = write_results(output, grains, failures, extra)
        if partial is not None and os.path.exists(partial):
            os.remove(partial)
    else:
        doc = {"format": FORMAT, "version": VERSION, "grains": grains, "failures": failures,
               "summary": {**summarize(grains, failures), **extra}}
    for f in failures:
        logger.warning("grain %s failed: %s", f["grain_id"], f["error"])
    return doc
