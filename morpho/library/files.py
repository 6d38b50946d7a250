"""Grain library files: the JSON document, Parquet, the neutral ``morpho-grains`` JSON, the CSV table.

Both file formats round-trip bit-exactly and are written atomically. The functions are the methods of
:class:`morpho.library.GrainLibrary` (``to_dict``, ``from_dict``, ``save``, ``load``, ``to_csv``), bound there;
``self`` is the library, ``cls`` its class.
"""
import json
import numbers
import os

import numpy as np

from .._atomic import atomic_path, atomic_write_text
from ..descriptors import DescriptorTable
from .fields import (PARAM_NAMES, ROW_LABELS, check_density, check_version, numeric_column, numeric_rows, read_json,
                     string_list)

__all__ = ["FORMAT", "VERSION", "to_dict", "from_dict", "save", "load", "save_parquet", "load_parquet", "to_csv",
           "from_neutral"]

#: ``format`` of a grain library document
FORMAT = "morpho-grain-library"
#: newest version of the document this code writes and reads
VERSION = 1


def to_dict(self):
    """JSON-ready dict (floats exact through :func:`json.dumps`)."""
    d = {"format": FORMAT, "version": VERSION, "density": self._density, "n": len(self),
         "param_names": list(PARAM_NAMES), "params": self._params.tolist(),
         "grain_ids": list(self._ids), "sources": list(self._sources),
         "attributes": {k: v.tolist() for k, v in self._attrs.items()}, "metadata": self._meta}
    if self.has_poses:
        d["positions"] = self._positions.tolist()
        d["quaternions"] = self._quaternions.tolist()
    return d

def from_dict(cls, d, where=None):
    """Inverse of :meth:`to_dict`.

    Every field is checked before use: ``params`` must be a list of rows of exactly 8 numbers
    ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)`` (a short, long, ragged or non-numeric row is refused with its
    index, never reshaped), ``density`` must be present and > 0, ``n`` (when given) must equal the number of
    rows, and poses, ids, sources, attributes and metadata must have the documented types and lengths.
    ``where`` (e.g. the file name) prefixes the error messages.

    Raises
    ------
    ValueError, TypeError
        Naming the offending key, row and value.
    """
    w = f"{where}: " if where else ""
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ValueError(f"{w}not a {FORMAT} document")
    check_version(d, FORMAT, VERSION, where)
    for key in ("params", "density"):
        if key not in d:
            raise ValueError(f"{w}{FORMAT} document has no {key!r} "
                             + ("(rows of rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)" if key == "params"
                                else "(grain density in kg/m^3)"))
    names = d.get("param_names")
    if names is not None and (not isinstance(names, list) or names != list(PARAM_NAMES)):
        raise ValueError(f"{w}param_names must be {list(PARAM_NAMES)}, got {names!r}")
    params = numeric_rows(d["params"], "params", 8, ROW_LABELS, where)
    if "n" in d:
        nd = d["n"]
        if isinstance(nd, bool) or not isinstance(nd, numbers.Integral) or nd != len(params):
            raise ValueError(f"{w}the document declares n = {nd!r} grains but has {len(params)} params rows")
    density = check_density(d["density"], where)
    n = len(params)
    pos = q = None
    if d.get("positions") is not None or d.get("quaternions") is not None:
        pos = numeric_rows(d.get("positions"), "positions", 3, ("x", "y", "z"), where, n)
        q = numeric_rows(d.get("quaternions"), "quaternions", 4, ("w", "x", "y", "z"), where, n)
    ids = string_list(d.get("grain_ids"), "grain_ids", n, where)
    src = string_list(d.get("sources"), "sources", n, where)
    attrs = d.get("attributes")
    if attrs is not None:
        if not isinstance(attrs, dict):
            raise TypeError(f"{w}attributes must be an object of name -> list of {n} numbers, got "
                            f"{type(attrs).__name__}")
        attrs = {k: numeric_column(v, f"attribute {k!r}", n, where) for k, v in attrs.items()}
    meta = d.get("metadata")
    if meta is not None and not isinstance(meta, dict):
        raise TypeError(f"{w}metadata must be an object, got {type(meta).__name__}")
    try:
        return cls(params, density, pos, q, ids, src, attrs, meta)
    except (ValueError, TypeError) as exc:
        raise type(exc)(f"{w}{exc}") from None

def save(self, path):
    """Save atomically as JSON (``.json``) or Parquet (``.parquet`` / ``.pq``), bit-exact."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".json":
        atomic_write_text(path, json.dumps(self.to_dict()))
    elif ext in (".parquet", ".pq"):
        self._save_parquet(path)
    else:
        raise ValueError(f"unknown library format {ext!r}: use .json or .parquet")

def load(cls, path):
    """Load a library saved by :meth:`save`, a ``morpho-fit-results`` file (:meth:`from_fit_results`) or the
    neutral ``morpho-grains`` JSON written by ``morpho export --format json`` (shapes, density, poses, ids)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"library file not found: {path}")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".json":
        d = read_json(path)
        if isinstance(d, dict) and d.get("format") == "morpho-fit-results":
            return cls.from_fit_results(path)
        if isinstance(d, dict) and d.get("format") == "morpho-grains":  # export --format json
            return from_neutral(cls, d, path)
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            fmt = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise ValueError(f"{path}: not a grain library (format {fmt!r}); readable formats: {FORMAT}, "
                             f"morpho-grains (morpho export --format json), morpho-fit-results (morpho fit)")
        return cls.from_dict(d, where=path)
    if ext in (".parquet", ".pq"):
        return cls._load_parquet(path)
    raise ValueError(f"unknown library format {ext!r}: use .json or .parquet")

def save_parquet(self, path):
    """Write the library as Parquet (float64 columns, the rest in the ``morpho`` schema metadata), atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = {name: self._params[:, j] for j, name in enumerate(PARAM_NAMES)}
    if self.has_poses:
        for j, a in enumerate("xyz"):
            cols[f"position_{a}"] = self._positions[:, j]
        for j, a in enumerate("wxyz"):
            cols[f"quaternion_{a}"] = self._quaternions[:, j]
    cols["grain_id"] = pa.array(self._ids, type=pa.string())
    cols["source"] = pa.array(self._sources, type=pa.string())
    for k, v in self._attrs.items():
        cols[f"attr:{k}"] = v
    table = pa.table(cols)
    meta = {"format": FORMAT, "version": VERSION, "density": self._density, "metadata": self._meta,
            "has_poses": self.has_poses, "attributes": list(self._attrs)}
    table = table.replace_schema_metadata({b"morpho": json.dumps(meta).encode()})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)

def load_parquet(cls, path):
    """Read a library written by :meth:`_save_parquet`, checking every column it needs (ValueError/TypeError
    naming the file and the missing or mistyped column otherwise)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        t = pq.read_table(path)
    except (pa.ArrowException, ValueError, OSError) as exc:
        raise ValueError(f"{path}: not a readable Parquet file: {exc}") from None
    raw = (t.schema.metadata or {}).get(b"morpho")
    if raw is None:
        raise ValueError(f"{path}: not a {FORMAT} Parquet file (no 'morpho' schema metadata)")
    try:
        meta = json.loads(raw)
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"{path}: unreadable 'morpho' schema metadata: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} Parquet file")
    check_version(meta, FORMAT, VERSION, path)
    if "density" not in meta:
        raise ValueError(f"{path}: the 'morpho' schema metadata has no 'density' (grain density in kg/m^3)")
    density = check_density(meta["density"], path)
    names = set(t.column_names)

    def column(name, kind):
        if name not in names:
            raise ValueError(f"{path}: missing column {name!r} (a {FORMAT} Parquet file has the columns "
                             f"{', '.join(PARAM_NAMES)}, grain_id, source" + (", position_x/y/z, quaternion_w/x/y/z"
                                                                               if meta.get("has_poses") else "")
                             + ")")
        typ = t.schema.field(name).type
        if kind == "float":
            if not (pa.types.is_floating(typ) or pa.types.is_integer(typ)):
                raise TypeError(f"{path}: column {name!r} must be numeric, got {typ}")
            return t.column(name).to_numpy().astype(np.float64)
        if not (pa.types.is_string(typ) or pa.types.is_large_string(typ) or pa.types.is_integer(typ)):
            raise TypeError(f"{path}: column {name!r} must hold strings, got {typ}")
        vals = t.column(name).to_pylist()
        if any(v is None for v in vals):
            raise ValueError(f"{path}: column {name!r} has null entries")
        return [str(v) for v in vals]

    params = np.stack([column(n, "float") for n in PARAM_NAMES], axis=1).reshape(t.num_rows, 8)
    pos = q = None
    has_poses = meta.get("has_poses", False)
    if not isinstance(has_poses, bool):
        raise ValueError(f"{path}: 'has_poses' in the 'morpho' metadata must be true or false, got {has_poses!r}")
    if has_poses:
        pos = np.stack([column(f"position_{a}", "float") for a in "xyz"], axis=1).reshape(t.num_rows, 3)
        q = np.stack([column(f"quaternion_{a}", "float") for a in "wxyz"], axis=1).reshape(t.num_rows, 4)
    attr_names = meta.get("attributes", [])
    if not isinstance(attr_names, list) or not all(isinstance(k, str) for k in attr_names):
        raise ValueError(f"{path}: 'attributes' in the 'morpho' metadata must be a list of names, got "
                         f"{attr_names!r:.80}")
    attrs = {k: column(f"attr:{k}", "float") for k in attr_names}
    md = meta.get("metadata")
    if md is not None and not isinstance(md, dict):
        raise TypeError(f"{path}: 'metadata' in the 'morpho' metadata must be an object, got {type(md).__name__}")
    try:
        return cls(params, density, pos, q, column("grain_id", "str"), column("source", "str"), attrs, md)
    except (ValueError, TypeError) as exc:
        raise type(exc)(f"{path}: {exc}") from None

def to_csv(self, path=None):
    """CSV with parameters, poses, mass properties (principal frame) and main descriptors, one row per grain.

    Columns: ``grain_id, source, rx_plus ... eps2, density, volume, mass, centroid_x/y/z`` (shape frame),
    ``I1, I2, I3`` (principal, ascending), ``principal_qw..qz`` (principal frame in the shape frame), pose columns
    when present, attributes, then ``equivalent_diameter, flatness, elongation, sphericity, zingg_class``.
    Returns the text when ``path`` is None.
    """
    mp = self.mass_properties()
    d = self.descriptors()
    cols = {"grain_id": np.array(self._ids), "source": np.array(self._sources)}
    for j, name in enumerate(PARAM_NAMES):
        cols[name] = self._params[:, j]
    cols["density"] = np.full(len(self), self._density)
    cols["volume"] = mp["volume"]
    cols["mass"] = mp["mass"]
    for j, a in enumerate("xyz"):
        cols[f"centroid_{a}"] = mp["centroid"][:, j]
    for j in range(3):
        cols[f"I{j + 1}"] = mp["principal_moments"][:, j]
    pq_ = self.principal_quaternions()
    for j, a in enumerate("wxyz"):
        cols[f"principal_q{a}"] = pq_[:, j]
    if self.has_poses:
        for j, a in enumerate("xyz"):
            cols[f"position_{a}"] = self._positions[:, j]
        for j, a in enumerate("wxyz"):
            cols[f"quaternion_{a}"] = self._quaternions[:, j]
    for k, v in self._attrs.items():
        cols[k] = v
    for c in ("equivalent_diameter", "flatness", "elongation", "sphericity", "zingg_class"):
        cols[c] = d[c]
    return DescriptorTable(cols).to_csv(path)


def from_neutral(cls, d, path):
    """A library from the neutral ``morpho-grains`` JSON of :func:`morpho.export.export_json`."""
    check_version(d, "morpho-grains", 1, path)
    rows = d.get("grains")
    if not isinstance(rows, list) or not rows:
        raise ValueError(f"{path}: morpho-grains document without grains")
    params, dens = [], set()
    for k, r in enumerate(rows):
        try:
            sh = r["shape"]
            radii = sh["radii"]
            if not isinstance(radii, list):
                raise TypeError(f"radii must be a list of 6 numbers, got {type(radii).__name__}")
            params.append(list(radii) + [sh["eps1"], sh["eps2"]])
            dens.add(check_density(r["density"]))
        except KeyError as exc:
            raise ValueError(f"{path}: morpho-grains grain {k} has no {exc}") from None
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{path}: morpho-grains grain {k}: {exc}") from None
    params = numeric_rows(params, "grain shapes", 8, ROW_LABELS, path)
    if len(dens) != 1:
        raise ValueError(f"{path}: morpho-grains grains have different densities {sorted(dens)}")
    posed = ["mass_centre" in r and "quaternion" in r for r in rows]
    if any(posed) and not all(posed):
        raise ValueError(f"{path}: some morpho-grains grains have a pose and others not")
    pos = q = None
    if all(posed):
        pos = numeric_rows([r["mass_centre"] for r in rows], "mass_centre", 3, ("x", "y", "z"), path)
        q = numeric_rows([r["quaternion"] for r in rows], "quaternion", 4, ("w", "x", "y", "z"), path)
    ids = string_list([r.get("grain_id", str(k)) for k, r in enumerate(rows)], "grain_id", len(rows), path)
    try:
        return cls(params, dens.pop(), pos, q, ids,
                   metadata={"generator": "morpho-grains", "source": os.fspath(path)})
    except (ValueError, TypeError) as exc:
        raise type(exc)(f"{path}: {exc}") from None
