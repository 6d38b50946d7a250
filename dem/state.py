"""The State of a simulation: what is simulated, apart from how (HOOMD-blue's ``State``).

One object owns, through the compiled engine, the structure-of-arrays particle state, the wall table, the cell and
the contact list with its per-contact history (the fields of :data:`dem.laws.CONTACT_FIELDS` and the laws' own),
plus the scalars (time, step, energy accumulators). :meth:`State.snapshot` is a complete copy as flat NumPy arrays
(a checkpoint is exactly a snapshot written to ``.npz``), :func:`restore` builds a :class:`dem.Simulation` from one
and continues bit for bit.
"""
import json
import logging
import math
import os

import numpy as np

from .walls import MOTION_MODES, MPAR_WIDTH

logger = logging.getLogger(__name__)

__all__ = ["State", "restore", "read_checkpoint", "SNAPSHOT_FORMAT", "PARTICLE_FIELDS"]

#: format tag of snapshots / checkpoints
SNAPSHOT_FORMAT = "dem-checkpoint-1"

#: the persistent per-particle arrays (everything else is derived from them at engine build)
PARTICLE_FIELDS = ("x", "v", "L", "q", "F", "T", "m", "I", "shape", "offp", "qrt", "rad", "sph", "mat")

_WALL_ROWS = ("pl_p", "pl_n", "pl_v", "pl_mat", "pl_F", "tri", "tri_v", "tri_mat", "tri_F")


class State:
    """View of a :class:`dem.Simulation`'s state (obtained as ``sim.state``).

    Attributes are live read-only views where the engine holds the data (copy them to keep them).
    """

    def __init__(self, sim):
        self._sim = sim

    def _engine(self):
        eng = self._sim._ensure_engine()
        eng.prepare()
        return eng

    @property
    def n_particles(self):
        """int: number of particles."""
        return self._sim.n_particles

    @property
    def particles(self):
        """dict of arrays: the persistent particle fields (:data:`PARTICLE_FIELDS`; positions (N, 3) ``x``,
        velocities ``v``, world angular momenta ``L``, principal-frame quaternions ``q``, forces ``F``, torques
        ``T``, masses ``m``, principal moments ``I``, shapes ``shape`` (N, 8), ...)."""
        a = self._engine().arrays
        out = {k: a[k] for k in PARTICLE_FIELDS}
        out["centroid"] = self._sim._p["centroid"]
        return out

    @property
    def walls(self):
        """dict of arrays: the wall table (``wall_geo`` (W, 12), ``wall_typ``, ``wall_v``, ``wall_mode``,
        ``wall_mat``, ``wall_F``, ``wall_M``, ``wall_disp``); planes come first, then facets."""
        a = self._engine().arrays
        return {k: v for k, v in a.items() if k.startswith("wall_")}

    @property
    def cell(self):
        """:class:`dem.PeriodicCell` (its current matrix and velocity gradient), or None (an open domain bounded by
        walls)."""
        return self._sim.cell

    @property
    def contacts(self):
        """dict of arrays: the whole contact list with its history (every candidate, active or not)."""
        return self._engine().export_list()

    @property
    def scalars(self):
        """dict: time, step, cumulative dissipated energy and wall work, list builds."""
        sc = self._engine().scalars()
        return {k: sc[k] for k in ("time", "step", "dissipated", "wall_work", "nbuild", "forces_valid")}

    def snapshot(self):
        """Complete copy of the state and of the settings that change results, as flat arrays.

        Returns
        -------
        dict of str -> ndarray
            ``p_*`` particle fields, wall rows (``pl_*``, ``tri_*`` and ``wall_*``), ``c_*`` the contact list,
            ``meta`` a JSON string (settings, materials, scalars). :func:`restore` inverts it bit-exactly;
            :meth:`dem.Simulation.save_checkpoint` writes it to ``.npz``.
        """
        sim = self._sim
        eng = self._engine()
        a = eng.arrays
        data = {}
        for k in PARTICLE_FIELDS:
            data["p_" + k] = a[k].copy()
        sim._sync_grown_particles()
        data["p_centroid"] = sim._p["centroid"].copy()
        for k in _WALL_ROWS:
            data[k] = np.ascontiguousarray(a[k]).copy()
        # the wall table (motion modes, their parameters, moments, ...) and the given plane areas
        for k, v in a.items():
            if k.startswith("wall_"):
                data[k] = v.copy()
        data["wall_area"] = sim._planes["area"].copy()
        # the compiled updaters' table
        if sim._upd is not None:
            for k, v in sim._upd.items():
                data["upd_" + k] = v.copy()
        for k, v in eng.export_list().items():
            data["c_" + k] = v
        # the periodic cell (matrix, origin, velocity gradient, matrix at the last list build)
        cst = eng.cell_state()
        if cst is not None:
            for k, v in cst.items():
                data["cell_" + k] = v
        sc = eng.scalars()
        meta = {"dt": sim.dt, "gravity": sim.gravity.tolist(), "contact_model": sim.contact_model,
                # the skin the engine runs with (a default skin derived from the radii at the engine's build stays
                # that value after the radii change, e.g. under RadiusGrowth: a restart must use the same one)
                "damping": sim.damping, "skin": sc["skin"] if sim.skin is None else sim.skin, "threads": sim.threads,
                "tolerances": sim.tolerances, "twist": sim.twist, "prefilter": sim.prefilter,
                "reuse": sim.reuse if isinstance(sim.reuse, bool) else list(sim.reuse),
                "allow_unstable_dt": sim.allow_unstable_dt, "rolling_model": sim.rolling_model,
                "materials": [m.to_dict() for m in sim._materials], "mesh_ranges": sim._mesh_ranges,
                "boxes": sim._boxes, "updaters": [u.to_dict() for u in sim._updaters],
                "scalars": {k: sc[k] for k in ("time", "step", "dissipated", "wall_work", "nbuild",
                                               "forces_valid")},
                "format": SNAPSHOT_FORMAT}
        if sim._domain is not None:
            # the declared domain and its per-grain flags: a restart reports only grains newly leaving it
            sim._domain_config()
            meta["domain"] = sim._domain.tolist()
            meta["domain_reported"] = int(sim._domain_reported)
            data["domain_left"] = sim._domain_left.copy()
        for hook in sim._snapshot_hooks:
            hook.save(sim, data, meta)
        data["meta"] = np.array(json.dumps(meta))
        return data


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
    import struct
    import zipfile
    import zlib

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


def restore(snapshot, source="snapshot"):
    """A :class:`dem.Simulation` continuing from ``snapshot`` (:meth:`State.snapshot`, or the arrays of a
    checkpoint file) bit for bit.

    Parameters
    ----------
    snapshot : mapping of str -> ndarray
    source : str
        Name used in error messages (the checkpoint path).
    """
    from . import _engine
    from .materials import Material, pair_tables
    from .simulation import Simulation

    try:
        d = dict(snapshot)
    except (TypeError, ValueError):
        raise TypeError(f"{source}: a snapshot must be a mapping of names to arrays, got "
                        f"{type(snapshot).__name__}") from None
    meta = _check_snapshot(d, source)
    try:
        return _restore(d, meta, source, _engine, Material, pair_tables, Simulation)
    except (KeyError, IndexError, AttributeError) as exc:
        # (whatever the checks above let through: still a clear error naming the file, never a bare KeyError)
        raise ValueError(f"{source} is not a valid dem checkpoint ({type(exc).__name__}: {exc})") from exc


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


def _check_snapshot(d, source):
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
    for k in d:
        if k.startswith("c_") and k not in ("c_xref", "c_pl_disp", "c_tri_disp", "c_motion"):
            a = d[k]
            if not isinstance(a, np.ndarray) or a.dtype.kind not in "biuf" or a.ndim not in (1, 2) or \
                    a.shape[0] != m or (a.ndim == 2 and a.shape[1] != 3):
                raise _bad(source, f"the contact array {k!r} is not a numeric ({m},) or ({m}, 3) array")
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


def _restore(d, meta, source, _engine, Material, pair_tables, Simulation):
    sim = Simulation(dt=meta["dt"], gravity=meta["gravity"], contact_model=meta["contact_model"],
                     damping=meta["damping"], skin=meta["skin"], threads=meta["threads"],
                     tolerances=meta["tolerances"], twist=meta["twist"], prefilter=meta.get("prefilter", True),
                     reuse=meta.get("reuse", True), allow_unstable_dt=meta.get("allow_unstable_dt", False),
                     rolling_model=meta.get("rolling_model", "epsd2"))
    if "cell_matrix" in d:
        from .cell import PeriodicCell

        sim._cell = PeriodicCell.from_matrix(d["cell_matrix"], d["cell_origin"], d["cell_velocity_gradient"])
        sim._cell_href = d["cell_href"].copy()
        # a compiled updater deforms the cell: the engine is built with the proofs off, as it was when saved
        if any(ud.get("type") in ("CellStrainRate", "CellServo") for ud in meta.get("updaters") or []):
            sim._cell_strain = True
    sim._materials = [Material.from_dict(m) for m in meta["materials"]]
    sim._p = {k[2:]: d[k].copy() for k in d if k.startswith("p_")}
    sim._p["xref"] = d["c_xref"].copy()
    if "centroid" not in sim._p:
        from .simulation import _conj, _rotate
        sim._p["centroid"] = _rotate(_conj(sim._p["qrt"]), -sim._p["offp"])
    planes = {"p": d["pl_p"].copy(), "n": d["pl_n"].copy(), "v": d["pl_v"].copy(),
              "mat": d["pl_mat"].astype(np.int32), "F": d["pl_F"].copy(), "disp": d["c_pl_disp"].copy()}
    tris = {"tri": d["tri"].copy(), "v": d["tri_v"].copy(), "mat": d["tri_mat"].astype(np.int32),
            "F": d["tri_F"].copy(), "disp": d["c_tri_disp"].copy()}
    npl = len(planes["p"])
    for store, sl in ((planes, slice(0, npl)), (tris, slice(npl, None))):
        if "wall_mode" in d:
            store["mode"] = d["wall_mode"][sl].astype(np.int32)
            store["mpar"] = d["wall_mpar"][sl].copy()
            store["M"] = d["wall_M"][sl].copy()
        else:
            # (older checkpoints) a wall with a velocity moves with it, the others are fixed
            store["mode"] = np.where(np.any(store["v"] != 0.0, axis=1), MOTION_MODES["velocity"],
                                     MOTION_MODES["fixed"]).astype(np.int32)
            store["mpar"] = np.zeros((len(store["v"]), MPAR_WIDTH))
    planes["area"] = d["wall_area"].copy() if "wall_area" in d else np.full(npl, math.nan)
    sim._planes = planes
    sim._tris = tris
    sim._mesh_ranges = [tuple(r) for r in meta["mesh_ranges"]]
    sim._boxes = [list(b) for b in meta.get("boxes", [])]
    sim._scalars = dict(meta["scalars"])
    if meta.get("domain") is not None:
        sim.domain = meta["domain"]
        sim._domain_left = d["domain_left"].astype(np.int32)
        sim._domain_reported = int(meta.get("domain_reported", 0))
    for hook in sim._snapshot_hooks:
        hook.restore(sim, d, meta)
    tables = pair_tables(sim._materials, sim.contact_model)
    cfg = sim._config()
    cfg.update(sim._scalars)
    eng = _engine.Engine(sim._p, tables, sim._planes, sim._tris, cfg)
    eng.import_list({k[2:]: d[k] for k in d if k.startswith("c_")})
    if meta.get("updaters"):
        from .updaters import updater_from_dict

        from .updaters import DPAR, IPAR, STATE

        sim._upd = {k[4:]: d[k].copy() for k in d if k.startswith("upd_")}
        # checkpoints written before the table widths grew (8 ints, 8 doubles, 4 states): zero-padded rows
        for k, width, fill in (("ipar", IPAR, -1), ("dpar", DPAR, 0.0), ("state", STATE, 0.0)):
            a = sim._upd[k]
            if a.ndim == 2 and a.shape[1] < width:
                pad = np.full((a.shape[0], width), fill, dtype=a.dtype)
                pad[:, :a.shape[1]] = a
                sim._upd[k] = pad
        for ud in meta["updaters"]:
            u = updater_from_dict(ud)
            u._sim = sim
            u._rows = tuple(ud["rows"])
            sim._updaters.append(u)
            for w in u._driven_walls():
                sim._driven_by[w] = u
        eng.set_updaters(sim._upd)
    sim._engine = eng
    sim._dirty = False
    sim._started = True
    sim._check_dt(tables)
    return sim
