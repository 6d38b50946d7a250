"""Run records of the element tests: strict JSON (:func:`write_json`, :func:`write_summary`), checkpoints with the
pipeline's record (:func:`save_checkpoint`, :func:`load_checkpoint`, :func:`load_resume`, the previous one kept
beside the latest), the triaxial run record ``config.json`` (:func:`read_record`, :func:`check_folder`,
:func:`differences`) and the files of a run folder (:data:`PRODUCTS`)."""
import dataclasses
import json
import logging
import math
import os
import shutil

import numpy as np

from morpho.atomic import atomic_open

from ..render import TRIAXIAL_SNAPSHOTS
from ..state import read_checkpoint, restore
from .config import LEGACY_DEFAULTS, RECORD_FORMAT, RESULT_NEUTRAL, STOP_FIELDS, TriaxialConfig
from .logs import STAGES

logger = logging.getLogger(__name__)

__all__ = ["PRODUCTS", "json_tagged", "json_untag", "json_clean", "write_json", "write_summary", "previous_path",
           "save_checkpoint", "load_checkpoint", "check_meta", "load_resume", "read_record", "check_folder",
           "differences", "clear_products"]

# files run_triaxial writes in its folder (removed by force=True)
# files run_triaxial writes in its folder (removed by force=True)
PRODUCTS = ("config.json", "log.csv", "checkpoint.npz", "checkpoint.prev.npz", "specimen.npz", "final.npz",
             "summary.json", "stress_strain.png", "fabric.png") + TRIAXIAL_SNAPSHOTS


def json_tagged(obj):
    """``obj`` with every non-finite float replaced by ``{"$float": "nan" | "inf" | "-inf"}`` (strict JSON, read
    back exactly by :func:`json_untag`)."""
    if isinstance(obj, dict):
        return {k: json_tagged(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_tagged(v) for v in obj]
    if isinstance(obj, (float, np.floating)) and not math.isfinite(obj):
        return {"$float": repr(float(obj))}
    return obj


def json_untag(d):
    if len(d) == 1 and "$float" in d and d["$float"] in ("nan", "inf", "-inf"):
        return float(d["$float"])
    return d


def json_clean(obj, path="", notes=None):
    """``obj`` made JSON-ready for a reader: NumPy scalars and arrays as Python values, every non-finite float as
    None, its dotted path and value recorded in ``notes`` (a dict, returned second)."""
    notes = {} if notes is None else notes
    if isinstance(obj, dict):
        return {k: json_clean(v, f"{path}.{k}" if path else str(k), notes)[0] for k, v in obj.items()}, notes
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [json_clean(v, f"{path}[{i}]", notes)[0] for i, v in enumerate(obj)], notes
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj), notes
    if isinstance(obj, (int, np.integer)):
        return int(obj), notes
    if isinstance(obj, (float, np.floating)):
        if not math.isfinite(obj):
            notes[path] = repr(float(obj))
            return None, notes
        return float(obj), notes
    return obj, notes


def write_json(path, obj, sort_keys=True):
    """Write ``obj`` as strict JSON (no NaN / Infinity tokens), atomically."""
    text = json.dumps(obj, indent=1, sort_keys=sort_keys, allow_nan=False)
    with atomic_open(path, "w") as fh:
        fh.write(text + "\n")


def write_summary(path, summary):
    """``summary.json``: strict JSON; a value that is NaN or infinite is written as null and listed, with its
    value, under ``non_finite`` (e.g. ``{"stages.consolidation.unbalanced_force": "nan"}``). Returns what was
    written."""
    clean, notes = json_clean({k: v for k, v in summary.items() if k != "non_finite"})
    if notes:
        clean["non_finite"] = notes
        logger.warning("summary values that are not finite (written as null): %s",
                       ", ".join(f"{k} = {v}" for k, v in notes.items()))
    write_json(path, clean, sort_keys=False)
    return clean


def previous_path(path):
    return path[:-len(".npz")] + ".prev.npz" if path.endswith(".npz") else path + ".prev"


def save_checkpoint(path, sim, meta, key="triaxial_meta"):
    """The checkpoint (snapshot + the pipeline's record ``meta`` under ``key``), atomically; the one it replaces
    is kept as ``checkpoint.prev.npz`` (the fallback of :func:`load_resume` when the latest is unreadable)."""
    data = sim.state.snapshot()
    data[key] = np.array(json.dumps(json_tagged(meta), allow_nan=False))
    if os.path.exists(path):
        os.replace(path, previous_path(path))
    with atomic_open(path, "wb") as fh:     # (through the open file: np.savez appends no suffix)
        np.savez(fh, **data)


def load_checkpoint(path, key="triaxial_meta", check=None, kind="triaxial"):
    """(Simulation, meta) of a pipeline checkpoint; ValueError naming the file when it is unreadable, truncated or
    not a checkpoint of that pipeline.

    Parameters
    ----------
    path : str
    key : str
        The array holding the pipeline's JSON record.
    check : callable, optional
        ``check(meta)``: what is wrong with the record (str) or None; default :func:`check_meta` (triaxial).
    kind : str
        Names the pipeline in the errors.
    """
    check = check_meta if check is None else check
    an = "an" if kind[0] in "aeiou" else "a"
    d = read_checkpoint(path)
    if key not in d:
        raise ValueError(f"{path} is not {an} {kind} checkpoint (no {key!r} record)")
    raw = d.pop(key)
    try:
        if raw.dtype.kind != "U" or raw.ndim != 0:
            raise ValueError("not a JSON text")
        meta = json.loads(str(raw), object_hook=json_untag)
    except ValueError as exc:
        raise ValueError(f"{path}: its {key!r} record is unreadable ({exc})") from None
    bad = check(meta)
    if bad:
        raise ValueError(f"{path}: its {key!r} record is not {an} {kind} run record ({bad})")
    return restore(d, source=path), meta


def check_meta(meta):
    """What is wrong with a checkpoint's pipeline record (str), or None."""
    if not isinstance(meta, dict):
        return "not a JSON object"
    if meta.get("stage") not in STAGES:
        return f"unknown stage {meta.get('stage')!r}"
    for k, types in (("info", dict), ("ref", dict), ("stage_start", int), ("record", dict)):
        if not isinstance(meta.get(k), types) or isinstance(meta.get(k), bool):
            return f"no {k!r} of type {types.__name__}"
    if not isinstance(meta.get("results", {}), dict):
        return "'results' is not an object"
    for k in ("kn", "kt", "kn_wall", "r_mean", "d_mean", "d_min", "solid_volume", "density"):
        v = meta["info"].get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            return f"info {k!r} is {v!r}, not a positive number"
    ref = meta["ref"]
    L0, V0 = ref.get("L0"), ref.get("V0")
    if not (isinstance(L0, list) and len(L0) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                          and math.isfinite(v) and v > 0 for v in L0)):
        return f"ref 'L0' is {L0!r}, not three positive lengths"
    for k in ("V0", "solid_volume", "d_mean", "density"):
        v = ref.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            return f"ref {k!r} is {v!r}, not a positive number"
    return None


def load_resume(ckpt, load=load_checkpoint):
    """(Simulation, meta, path) of the latest readable checkpoint of a run: ``ckpt``, else (warning) the previous
    one kept beside it; ValueError naming the files and what to do when neither can be read. ``load(path)`` reads
    one (default :func:`load_checkpoint`, triaxial)."""
    prev = previous_path(ckpt)
    errors = []
    for path in (ckpt, prev):
        if not os.path.exists(path):
            continue
        try:
            sim, meta = load(path)
        except (ValueError, TypeError, OSError) as exc:
            errors.append(str(exc))
            continue
        if errors:
            logger.warning("%s; resuming from the previous checkpoint %s instead", errors[0], path)
        return sim, meta, path
    folder = os.path.dirname(ckpt) or "."
    raise ValueError(f"the run in {folder} cannot be resumed: {'; '.join(errors)}. Delete or move the "
                     f"unreadable checkpoint file(s) to start the run over, use another folder, or force=True "
                     f"(--force) to start over in this one")


def read_record(path):
    """The run record in ``config.json`` (dict), or ValueError naming the file when it is unreadable, corrupted
    or not a dem triaxial record."""
    folder = os.path.dirname(path) or "."
    try:
        with open(path, "rb") as fh:
            old = json.loads(fh.read().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"the run record {path} is unreadable or corrupted ({type(exc).__name__}: {exc}); delete "
                         f"it to resume from the run's checkpoint (which carries the record), or use force=True "
                         f"(--force) to start over in {folder}") from None
    if not isinstance(old, dict) or old.get("format", RECORD_FORMAT) != RECORD_FORMAT or \
            not isinstance(old.get("config"), dict) or not isinstance(old.get("grains"), str):
        raise ValueError(f"{path} is not a dem triaxial run record (format {RECORD_FORMAT!r}); use another folder, "
                         f"or force=True (--force) to replace the files of {folder}")
    return old


def check_folder(out_dir, record):
    """Refuse (ValueError) what ``run_triaxial`` must not overwrite or resume in ``out_dir`` without ``force``:
    a run of another configuration, an unreadable run record, files of the pipeline's names with neither a run
    record nor a checkpoint. A provisional record with no checkpoint (a run that failed before its first
    checkpoint) is removed with its log: the folder then starts afresh."""
    cfg_path = os.path.join(out_dir, "config.json")
    ckpt = os.path.join(out_dir, "checkpoint.npz")
    have_ckpt = os.path.exists(ckpt) or os.path.exists(previous_path(ckpt))
    old = read_record(cfg_path) if os.path.exists(cfg_path) else None
    if old is not None and old.get("provisional") is True and not have_ckpt:
        logger.info("%s holds a run that stopped before its first checkpoint: starting over", out_dir)
        for name in ("config.json", "log.csv"):
            if os.path.isfile(os.path.join(out_dir, name)):
                os.remove(os.path.join(out_dir, name))
        old = None
    if old is not None:
        diff = differences(record, old)
        # a changed stop rule alone is decided at the checkpoint (run_triaxial): resumable while consolidating
        if not set(diff) <= set(STOP_FIELDS):
            raise ValueError(f"{out_dir} holds a triaxial run with a different configuration (differs in: "
                             f"{', '.join(diff)}); use another folder, or force=True (--force) to start over")
    elif not have_ckpt:
        found = [name for name in PRODUCTS if os.path.lexists(os.path.join(out_dir, name))]
        if found:
            raise ValueError(f"{out_dir} holds {', '.join(found)} but no triaxial run record (config.json) or "
                             f"checkpoint: not a run to resume, and they would be overwritten; use another "
                             f"folder, or force=True (--force) to replace them")


def differences(record, old, neutral=RESULT_NEUTRAL, defaults=None):
    """Names of the result-changing config fields (and the grains) in which two run records differ.

    ``neutral``: the fields that do not change the results (default the triaxial :data:`RESULT_NEUTRAL`);
    ``defaults``: what a record without a field meant (default: the :class:`TriaxialConfig` defaults updated by
    :data:`LEGACY_DEFAULTS`; ``{}``: a missing field differs from any value)."""
    a, b = record.get("config", {}), old.get("config", {})
    # (a field added after a record was written has its default there, or the meaning it had then:
    # LEGACY_DEFAULTS)
    if defaults is None:
        defaults = {f.name: f.default for f in dataclasses.fields(TriaxialConfig)}
        defaults.update(LEGACY_DEFAULTS)
    diff = sorted(k for k in set(a) | set(b)
                  if k not in neutral and a.get(k, defaults.get(k)) != b.get(k, defaults.get(k)))
    if old.get("grains") != record.get("grains"):
        diff.append("grains (library or selection)")
    return diff


def clear_products(out_dir, products=PRODUCTS):
    """Remove the files and folders named ``products`` (default the triaxial run's :data:`PRODUCTS`) from
    ``out_dir``."""
    for name in products:
        p = os.path.join(out_dir, name)
        if os.path.isdir(p):
            shutil.rmtree(p)
        elif os.path.exists(p):
            os.remove(p)
