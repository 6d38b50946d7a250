"""The descriptor table: :class:`DescriptorTable`, an ordered mapping of columns with CSV I/O and a summary."""
import csv
import io

import numpy as np

from .._atomic import atomic_write_text

__all__ = ["DescriptorTable", "format_value"]


class DescriptorTable:
    """A light column table: ordered mapping ``name -> (n,) ndarray``, all columns the same length.

    Parameters
    ----------
    columns : dict of str -> (n,) array_like
    """

    def __init__(self, columns=None):
        self._cols = {}
        n = None
        for k, v in (columns or {}).items():
            arr = np.asarray(v)
            if arr.ndim != 1:
                raise ValueError(f"column {k!r} must be one-dimensional, got shape {arr.shape}")
            if n is None:
                n = len(arr)
            elif len(arr) != n:
                raise ValueError(f"column {k!r} has {len(arr)} rows, expected {n}")
            self._cols[str(k)] = arr
        self._n = 0 if n is None else n

    def __len__(self):
        return self._n

    def __getitem__(self, key):
        if isinstance(key, str):
            try:
                return self._cols[key]
            except KeyError:
                raise KeyError(f"no column {key!r}; columns are {list(self._cols)}") from None
        idx = np.asarray(key)
        return DescriptorTable({k: v[idx] for k, v in self._cols.items()})

    def __contains__(self, key):
        return key in self._cols

    def __iter__(self):
        return iter(self._cols)

    def __repr__(self):
        return f"DescriptorTable({self._n} rows, columns={list(self._cols)})"

    @property
    def columns(self):
        """list of str: column names in order."""
        return list(self._cols)

    def keys(self):
        return self._cols.keys()

    def items(self):
        return self._cols.items()

    def to_dict(self):
        """dict of column name -> ndarray (the arrays themselves, not copies)."""
        return dict(self._cols)

    def summary(self):
        """dict column -> {mean, std, min, median, max} over finite values of the numeric columns."""
        out = {}
        for k, v in self._cols.items():
            if v.dtype.kind not in "fiu":
                continue
            f = v[np.isfinite(v)].astype(float)
            if len(f):
                out[k] = {"mean": float(f.mean()), "std": float(f.std()), "min": float(f.min()),
                          "median": float(np.median(f)), "max": float(f.max())}
        return out

    def to_csv(self, path=None):
        """Write the table as CSV (floats in shortest round-trip repr); returns the text when ``path`` is None."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.columns)
        cols = [self._cols[k] for k in self.columns]
        for i in range(self._n):
            w.writerow([format_value(c[i]) for c in cols])
        text = buf.getvalue()
        if path is None:
            return text
        atomic_write_text(path, text)
        return None

    @classmethod
    def from_csv(cls, path):
        """Read a CSV written by :meth:`to_csv` (numeric columns become float arrays, others str arrays)."""
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        if not rows:
            raise ValueError(f"{path}: empty CSV")
        header, body = rows[0], rows[1:]
        cols = {}
        for j, name in enumerate(header):
            raw = [r[j] if j < len(r) else "" for r in body]
            try:
                cols[name] = np.array([float(x) if x.strip() else np.nan for x in raw])
            except ValueError:
                cols[name] = np.array(raw)
        return cls(cols)


def format_value(v):
    """A table cell as CSV text: floats in their shortest round-trip repr (NaN empty), integers, text."""
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if np.isfinite(v) else ("" if np.isnan(v) else repr(float(v)))
    if isinstance(v, (np.integer,)):
        return str(int(v))
    return str(v)
