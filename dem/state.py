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

import numpy as np

from .walls import MOTION_MODES, MPAR_WIDTH

logger = logging.getLogger(__name__)

__all__ = ["State", "restore", "SNAPSHOT_FORMAT", "PARTICLE_FIELDS"]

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
                "damping": sim.damping, "skin": sim._config()["skin"], "threads": sim.threads,
                "tolerances": sim.tolerances, "twist": sim.twist, "prefilter": sim.prefilter,
                "reuse": sim.reuse if isinstance(sim.reuse, bool) else list(sim.reuse),
                "allow_unstable_dt": sim.allow_unstable_dt, "rolling_model": sim.rolling_model,
                "materials": [m.to_dict() for m in sim._materials], "mesh_ranges": sim._mesh_ranges,
                "boxes": sim._boxes, "updaters": [u.to_dict() for u in sim._updaters],
                "scalars": {k: sc[k] for k in ("time", "step", "dissipated", "wall_work", "nbuild",
                                               "forces_valid")},
                "format": SNAPSHOT_FORMAT}
        for hook in sim._snapshot_hooks:
            hook.save(sim, data, meta)
        data["meta"] = np.array(json.dumps(meta))
        return data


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

    d = dict(snapshot)
    if "meta" not in d:
        raise ValueError(f"{source} is not a dem checkpoint (no 'meta' record)")
    meta = json.loads(str(d["meta"]))
    if meta.get("format") != SNAPSHOT_FORMAT:
        raise ValueError(f"{source} is not a dem checkpoint (format {meta.get('format')!r})")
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
