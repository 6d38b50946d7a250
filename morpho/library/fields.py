"""The grain library's field names and the checks of file fields (versions, densities, rows, columns, ids).

Every reader of :mod:`morpho.library` (JSON, Parquet, fit results, the neutral ``morpho-grains`` JSON) checks its
fields with these functions, which raise a ``ValueError``/``TypeError`` naming the file, the field, the row and the
value.
"""
import json
import numbers

import numpy as np

from .._validate import check_positive

__all__ = ["PARAM_NAMES", "ROW_LABELS", "check_version", "check_density", "as_number", "numeric_rows",
           "numeric_column", "string_list", "grain_name", "check_grain_rows", "read_json", "readonly_copy"]

#: column names of the shape parameters (files, CSV, attributes ``shape_std_<name>``)
PARAM_NAMES = ("rx_plus", "rx_minus", "ry_plus", "ry_minus", "rz_plus", "rz_minus", "eps1", "eps2")
#: labels of the shape parameters in error messages
ROW_LABELS = ("rx+", "rx-", "ry+", "ry-", "rz+", "rz-", "eps1", "eps2")


def check_version(d, fmt, newest, where=None):
    """Refuse a missing-typed or newer ``version`` of a ``fmt`` document."""
    w = f"{where}: " if where else ""
    v = d.get("version", 0)
    if isinstance(v, bool) or not isinstance(v, numbers.Integral):
        raise ValueError(f"{w}{fmt} version must be an integer, got {v!r}")
    if v > newest:
        raise ValueError(f"{w}{fmt} version {v} is newer than this reader ({newest})")


def check_density(value, where=None):
    """The grain density of a file as a float > 0 (ValueError/TypeError naming the file otherwise)."""
    try:
        return check_positive(value, "density (kg/m^3)")
    except (ValueError, TypeError) as exc:
        raise type(exc)(f"{where}: {exc}" if where else str(exc)) from None


def as_number(v):
    """``v`` as a float if it is a real number (not a bool or a string), else None."""
    if isinstance(v, bool) or not isinstance(v, (numbers.Real, np.floating, np.integer)):
        return None
    try:
        return float(v)
    except OverflowError:
        return float("inf") if v > 0 else float("-inf")


def numeric_rows(rows, name, width, labels, where=None, n=None):
    """A list of rows of ``width`` numbers as an ``(m, width)`` float64 array, or a clear error.

    A row with another number of values is refused (never reshaped), so are non-numeric entries (strings,
    booleans, null) and, with ``n``, a number of rows other than ``n``. NaN/inf pass here (the caller's range
    checks name them).

    Raises
    ------
    TypeError, ValueError
        Naming ``where``, ``name``, the row index and the expected values ``labels``.
    """
    w = f"{where}: " if where else ""
    expect = f"{width} values ({', '.join(labels)})"
    if isinstance(rows, np.ndarray):
        rows = rows.tolist()
    if not isinstance(rows, (list, tuple)):
        raise TypeError(f"{w}{name} must be a list of rows of {expect}, got {type(rows).__name__}")
    if n is not None and len(rows) != n:
        raise ValueError(f"{w}{name} has {len(rows)} rows, expected {n} (one per grain)")
    try:  # fast path: a clean numeric table (numpy would turn a true/false among numbers into 1.0/0.0)
        arr = np.array(rows)
        if len(rows) == 0 or (arr.ndim == 2 and arr.shape[1] == width and arr.dtype.kind in "fiu"
                              and not any(type(v) is bool for r in rows for v in r)):
            return np.asarray(arr, dtype=np.float64).reshape(len(rows), width)
    except (ValueError, TypeError, OverflowError):
        pass
    out = np.empty((len(rows), width))
    for i, r in enumerate(rows):
        if isinstance(r, np.ndarray):
            r = r.tolist()
        if not isinstance(r, (list, tuple)):
            raise TypeError(f"{w}{name} row {i} must be a list of {expect}, got {type(r).__name__} {r!r:.60}")
        if len(r) != width:
            raise ValueError(f"{w}{name} row {i} has {len(r)} value(s), expected {expect}")
        for j, v in enumerate(r):
            f = as_number(v)
            if f is None:
                raise TypeError(f"{w}{name} row {i}: {labels[j]} must be a number, got {v!r:.60}")
            out[i, j] = f
    return out


def numeric_column(values, name, n, where=None):
    """A list of ``n`` numbers (null = NaN) as an ``(n,)`` float64 array, or a clear error."""
    w = f"{where}: " if where else ""
    if isinstance(values, np.ndarray):
        values = values.tolist()
    if not isinstance(values, (list, tuple)):
        raise TypeError(f"{w}{name} must be a list of {n} numbers, got {type(values).__name__}")
    if len(values) != n:
        raise ValueError(f"{w}{name} has {len(values)} values, expected {n} (one per grain)")
    out = np.empty(n)
    for i, v in enumerate(values):
        f = np.nan if v is None else as_number(v)
        if f is None:
            raise TypeError(f"{w}{name}[{i}] must be a number or null, got {v!r:.60}")
        out[i] = f
    return out


def string_list(values, name, n, where=None):
    """``None`` or a list of ``n`` strings (integers are accepted as ids), or a clear error."""
    if values is None:
        return None
    w = f"{where}: " if where else ""
    if not isinstance(values, (list, tuple)):
        raise TypeError(f"{w}{name} must be a list of {n} strings, got {type(values).__name__}")
    if len(values) != n:
        raise ValueError(f"{w}{name} has {len(values)} entries, expected {n} (one per grain)")
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, (str, numbers.Integral)):
            raise TypeError(f"{w}{name}[{i}] must be a string, got {v!r:.60}")
    return [str(v) for v in values]


def grain_name(i, grain_ids):
    """``grain <index> (id <id>)`` for error messages."""
    i = int(i)
    try:
        gid = None if grain_ids is None else list(grain_ids)[i]
    except (IndexError, TypeError):
        gid = None
    return f"grain {i} (id {str(i) if gid is None else str(gid)!r})"


def check_grain_rows(arr, grain_ids):
    """Raise a ValueError naming the first grain (index and id) whose parameters are invalid."""
    if arr.ndim != 2 or arr.shape[1] != 8 or not len(arr):
        return
    names = ("rx+", "rx-", "ry+", "ry-", "rz+", "rz-", "eps1", "eps2")
    finite = np.isfinite(arr)
    bad_r = finite[:, :6] & (arr[:, :6] <= 0)
    bad_e = finite[:, 6:] & ((arr[:, 6:] <= 0) | (arr[:, 6:] >= 2))
    bad = ~finite.all(axis=1) | bad_r.any(axis=1) | bad_e.any(axis=1)
    if not bad.any():
        return
    rows = np.flatnonzero(bad)
    i = int(rows[0])
    if not finite[i].all():
        why = "NaN or infinite " + ", ".join(n for n, ok in zip(names, finite[i]) if not ok)
    elif bad_r[i].any():
        why = "radii must be > 0, got " + ", ".join(f"{n}={float(arr[i, k])!r}" for k, n in enumerate(names[:6])
                                                    if bad_r[i, k])
    else:
        why = "eps1 and eps2 must lie in the open interval (0, 2), got " + ", ".join(
            f"{n}={float(arr[i, 6 + k])!r}" for k, n in enumerate(names[6:]) if bad_e[i, k])
    raise ValueError(f"{grain_name(i, grain_ids)}: {why}" + (f" ({len(rows)} invalid grains in all)"
                                                               if len(rows) > 1 else ""))


def read_json(path):
    """Parse a JSON file; undecodable bytes, bad syntax or absurd nesting are a ValueError naming the file."""
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8 JSON text ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: invalid JSON: {exc}") from None
    except RecursionError:
        raise ValueError(f"{path}: invalid JSON: nested too deeply") from None



def readonly_copy(a):
    """A read-only float64 copy of ``a``."""
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a
