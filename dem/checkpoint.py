"""The checkpoint file format: a snapshot (:meth:`dem.state.State.snapshot`, flat NumPy arrays plus a JSON
``meta`` record) written to ``.npz``.

:func:`save_snapshot` writes one atomically, :func:`read_checkpoint` reads the arrays back with clear errors for a
damaged file, :func:`check_snapshot` checks every array the restore and the engine read (present, dtype, shape,
indices in range, finite state) and returns the parsed ``meta``. :func:`dem.state.restore` builds a simulation from
a checked snapshot. The format (:data:`SNAPSHOT_FORMAT`) is stable: older checkpoints keep loading.
"""
import json
import math
import os
import struct
import zipfile
import zlib

import numpy as np

from ._vecmath import atomic_savez
from .laws import all_fields
from .motions import MOTION_MODES, MPAR_WIDTH

__all__ = ["SNAPSHOT_FORMAT", "save_snapshot", "read_checkpoint", "check_snapshot"]

#: format tag of snapshots / checkpoints
SNAPSHOT_FORMAT = "dem-checkpoint-1"

# widths of the per-contact arrays wider than 3 by export name (checkpoint key "c_<name>"), from the registry
_CONTACT_WIDTHS = {f.export: f.width for f in all_fields() if f.export and f.width > 3}


def save_snapshot(path, data):
    """Write the snapshot ``data`` (dict of arrays) to ``path`` (.npz) atomically: a complete file or none."""
    atomic_savez(path, **data)


def read_checkpoint(path, what="checkpoint"):
    """The arrays of a checkpoint file (``.npz``) as a dict, without restoring it.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is, in the error messages (e.g. ``"specimen file"``).

    Raises
    ------
    FileNotFoundError
        No such file.
    ValueError
        Naming the file: empty, truncated, not an ``.npz`` archive, or an array of it unreadable (delete the file,
        or start the run over).
    """
    # what the zip and npy readers raise on a damaged file (encrypted entries: RuntimeError; unknown compression
    # or zip version: NotImplementedError; broken headers: struct.error, EOFError)
    errors = (OSError, ValueError, EOFError, KeyError, IndexError, OverflowError, RuntimeError, NotImplementedError,
              struct.error, zipfile.BadZipFile, zlib.error)
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{what} not found: {path}")
    if os.path.isdir(path):
        raise ValueError(f"cannot read the {what} {path}: it is a folder, not a file")
    if os.path.getsize(path) == 0:
        raise ValueError(f"cannot read the {what} {path}: it is empty (0 bytes), a write that did not finish; "
                         f"delete it")
    with open(path, "rb") as fh:
        head = fh.read(4)
    if head not in (b"PK\x03\x04", b"PK\x05\x06"):
        raise ValueError(f"cannot read the {what} {path}: not a .npz archive (no zip header; a damaged or "
                         f"foreign file); delete it")
    try:
        z = np.load(path, allow_pickle=False)
    except errors as exc:
        raise ValueError(f"cannot read the {what} {path}: not a readable .npz archive (truncated or corrupted: "
                         f"{type(exc).__name__}: {exc}); delete it") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError(f"cannot read the {what} {path}: a single .npy array, not an .npz archive")
    try:
        with z:
            return {k: z[k] for k in z.files}
    except errors as exc:
        raise ValueError(f"cannot read the {what} {path}: an array of it is unreadable (truncated or corrupted: "
                         f"{type(exc).__name__}: {exc}); delete it") from None


def _bad(source, what):
    return ValueError(f"{source} is not a valid dem checkpoint: {what}")


def _array(d, key, source, shape, kinds="f", finite=False):
    """``d[key]`` checked: present, a NumPy array of one of the dtype ``kinds`` (``"f"`` float, ``"i"`` integer,
    ...; integers are accepted for floats), of ``shape`` (None: any length on that axis); returns it."""
    if key not in d:
        raise _bad(source, f"the array {key!r} is missing")
    a = d[key]
    if not isinstance(a, np.ndarray):
        a = np.asarray(a)
    ok = set(kinds) | ({"i", "u"} if "f" in kinds else set()) | ({"u", "b"} if "i" in kinds else set())
    if a.dtype.kind not in ok:
        raise _bad(source, f"the array {key!r} has dtype {a.dtype}, expected "
                           f"{'float' if 'f' in kinds else 'integer' if 'i' in kinds else kinds}")
    if a.ndim != len(shape) or any(w is not None and a.shape[k] != w for k, w in enumerate(shape)):
        want = "(" + ", ".join("*" if w is None else str(w) for w in shape) + ("," if len(shape) == 1 else "") + ")"
        raise _bad(source, f"the array {key!r} has shape {a.shape}, expected {want}")
    if finite and a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise _bad(source, f"the array {key!r} holds non-finite values (NaN or inf)")
    return a


def _indices(a, key, source, hi, what):
    if a.size and (int(a.min()) < 0 or int(a.max()) >= hi):
        raise _bad(source, f"{key!r} holds {what} indices outside [0, {hi})")


def check_snapshot(d, source):
    """The parsed ``meta`` record of snapshot ``d``, after checking that every array :func:`restore` and the
    engine read is present with its dtype and shape, the indices in range and the particle state finite
    (ValueError naming ``source`` and the array otherwise)."""
    if "meta" not in d:
        raise ValueError(f"{source} is not a dem checkpoint (no 'meta' record)")
    raw = d["meta"]
    if not isinstance(raw, np.ndarray) or raw.dtype.kind != "U" or raw.ndim != 0:
        raise _bad(source, "its 'meta' record is not a JSON text")
    try:
        meta = json.loads(str(raw))
    except ValueError as exc:
        raise _bad(source, f"its 'meta' record is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise _bad(source, "its 'meta' record is not a JSON object")
    if meta.get("format") != SNAPSHOT_FORMAT:
        raise ValueError(f"{source} is not a dem checkpoint (format {meta.get('format')!r})")
    need = {"dt": (int, float), "gravity": list, "contact_model": str, "damping": (int, float),
            "skin": (int, float), "threads": int, "tolerances": dict, "twist": (bool, int), "materials": list,
            "mesh_ranges": list, "scalars": dict}
    for k, types in need.items():
        if k not in meta:
            raise _bad(source, f"its 'meta' record has no {k!r}")
        if not isinstance(meta[k], types) or (types is int and isinstance(meta[k], bool)):
            raise _bad(source, f"its 'meta' record has {k!r} = {meta[k]!r} of the wrong type")
    for k in ("time", "step", "dissipated", "wall_work", "nbuild", "forces_valid"):
        v = meta["scalars"].get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _bad(source, f"its scalar {k!r} is {v!r}, not a number")
    for k in ("time_base", "step_base"):
        v = meta["scalars"].get(k, 0)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise _bad(source, f"its scalar {k!r} is {v!r}, not a finite number")
    if not isinstance(meta["scalars"].get("step_base", 0), int):
        raise _bad(source, f"its scalar 'step_base' is {meta['scalars']['step_base']!r}, not an integer")
    for k in ("step", "nbuild", "forces_valid"):
        if not isinstance(meta["scalars"][k], int):
            raise _bad(source, f"its scalar {k!r} is {meta['scalars'][k]!r}, not an integer")
    if not all(isinstance(m, dict) for m in meta["materials"]) or not meta["materials"]:
        raise _bad(source, "its 'meta' record has no list of materials")
    nmat = len(meta["materials"])
    x = _array(d, "p_x", source, (None, 3), finite=True)
    n = x.shape[0]
    if n == 0:
        raise _bad(source, "it has no particles")
    widths = {"v": 3, "L": 3, "q": 4, "F": 3, "T": 3, "m": None, "I": 3, "shape": 8, "offp": 3, "qrt": 4,
              "rad": None, "centroid": 3}
    for k, w in widths.items():
        if k != "centroid" or "p_centroid" in d:    # (older checkpoints: the centroids follow from offp, qrt)
            _array(d, "p_" + k, source, (n,) if w is None else (n, w), finite=True)
    for k in ("m", "rad"):
        if not np.all(d["p_" + k] > 0):
            raise _bad(source, f"the array 'p_{k}' holds values <= 0")
    if not (np.all(d["p_I"] > 0) and np.all(d["p_shape"] > 0)):
        raise _bad(source, "the principal moments 'p_I' and the shapes 'p_shape' must be > 0")
    _array(d, "p_sph", source, (n,), "ib")
    _indices(_array(d, "p_mat", source, (n,), "i"), "p_mat", source, nmat, "material")
    npl = _array(d, "pl_p", source, (None, 3), finite=True).shape[0]
    nt = _array(d, "tri", source, (None, 9), finite=True).shape[0]
    nw = npl + nt
    for k, shape in (("pl_n", (npl, 3)), ("pl_v", (npl, 3)), ("pl_F", (npl, 3)), ("tri_v", (nt, 3)),
                     ("tri_F", (nt, 3))):
        _array(d, k, source, shape, finite=True)
    for k, m in (("pl_mat", npl), ("tri_mat", nt)):
        _indices(_array(d, k, source, (m,), "i"), k, source, nmat, "material")
    if "wall_mode" in d:
        _array(d, "wall_mode", source, (nw,), "i")
        _array(d, "wall_mpar", source, (nw, MPAR_WIDTH))
        _array(d, "wall_M", source, (nw, 3))
        if not set(np.unique(d["wall_mode"]).tolist()) <= set(MOTION_MODES.values()):
            raise _bad(source, "'wall_mode' holds unknown wall motion modes")
    if "wall_area" in d:
        _array(d, "wall_area", source, (npl,))
    m = _array(d, "c_i", source, (None,), "i").shape[0]
    _indices(d["c_i"], "c_i", source, n, "particle")
    j = _array(d, "c_j", source, (m,), "i")
    kind = _array(d, "c_kind", source, (m,), "i")
    if not set(np.unique(kind).tolist()) <= {0, 1, 2}:
        raise _bad(source, "'c_kind' holds unknown contact kinds (0 pair, 1 plane, 2 facet)")
    for kd, hi, what in ((0, n, "particle"), (1, npl, "plane"), (2, nt, "facet")):
        _indices(j[kind == kd], "c_j", source, hi, what)
    _array(d, "c_xref", source, (n, 3), finite=True)
    _array(d, "c_pl_disp", source, (npl, 3), finite=True)
    _array(d, "c_tri_disp", source, (nt, 3), finite=True)
    if "c_motion" in d:
        _array(d, "c_motion", source, (n,), finite=True)
    if "c_cell_motion" in d:
        # the periodic images' motion bound per cell vector (dem/_cell.pxi: cell_image_motion)
        _array(d, "c_cell_motion", source, (3,), finite=True)
    for k in d:
        if k.startswith("c_") and k not in ("c_xref", "c_pl_disp", "c_tri_disp", "c_motion", "c_cell_motion"):
            a = d[k]
            if not isinstance(a, np.ndarray) or a.dtype.kind not in "biuf" or a.ndim not in (1, 2) or \
                    a.shape[0] != m or (a.ndim == 2 and a.shape[1] != _CONTACT_WIDTHS.get(k[2:], 3)):
                raise _bad(source, f"the contact array {k!r} is not a numeric ({m},) or "
                                   f"({m}, {_CONTACT_WIDTHS.get(k[2:], 3)}) array")
            if a.dtype.kind == "f" and np.isnan(a).any():
                raise _bad(source, f"the contact array {k!r} holds NaN values")
    if "c_image" in d:
        _array(d, "c_image", source, (m, 3), "i")
    for r in meta["mesh_ranges"]:
        if not (isinstance(r, list) and len(r) == 2 and all(isinstance(v, int) for v in r)
                and 0 <= r[0] <= r[1] <= nt):
            raise _bad(source, f"its mesh range {r!r} is not a facet range of the {nt} facets")
    for b in meta.get("boxes", []):
        if not (isinstance(b, list) and all(isinstance(v, int) and -1 <= v < npl for v in b)):
            raise _bad(source, f"its box {b!r} is not a list of plane indices (-1: no plane)")
    if "cell_matrix" in d:
        for k, shape in (("cell_matrix", (3, 3)), ("cell_origin", (3,)), ("cell_velocity_gradient", (3, 3)),
                         ("cell_href", (3, 3))):
            _array(d, k, source, shape, finite=True)
    if meta.get("domain") is not None:
        dom = meta["domain"]
        if not (isinstance(dom, list) and len(dom) == 2 and all(
                isinstance(r, list) and len(r) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                            for v in r) for r in dom)):
            raise _bad(source, f"its 'domain' record {dom!r} is not (lo, hi), two lists of three numbers")
        if not isinstance(meta.get("domain_reported", 0), int):
            raise _bad(source, "its 'domain_reported' record is not an integer")
        _array(d, "domain_left", source, (n,), "i")
    ups = meta.get("updaters") or []
    if not isinstance(ups, list) or not all(isinstance(u, dict) and isinstance(u.get("rows"), list) for u in ups):
        raise _bad(source, "its 'updaters' record is not a list of updaters")
    if ups:
        for k in ("kind", "trig", "ipar", "dpar", "state", "fired"):
            a = _array(d, "upd_" + k, source, (None,) if k in ("kind", "fired") else (None, None),
                       "f" if k in ("dpar", "state") else "i")
        nu = d["upd_kind"].shape[0]
        for k in ("trig", "ipar", "dpar", "state", "fired"):
            if d["upd_" + k].shape[0] != nu:
                raise _bad(source, f"the updater table 'upd_{k}' has {d['upd_' + k].shape[0]} rows, not {nu}")
        for u in ups:
            r = u["rows"]
            if not (len(r) == 2 and all(isinstance(v, int) for v in r) and 0 <= r[0] <= r[1] <= nu):
                raise _bad(source, f"an updater names the rows {r!r}, not a range of the table of {nu}")
            for w in u.get("walls") or []:
                if not (isinstance(w, int) and 0 <= w < npl):
                    raise _bad(source, f"an updater drives the wall {w!r}, not one of the {npl} planes")
    return meta
