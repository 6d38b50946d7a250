"""The State of a simulation: what is simulated, apart from how (HOOMD-blue's ``State``).

``sim.state`` owns the materials, the particles (:class:`dem.particles.ParticleSet`, ``sim.particles``), the walls
(:class:`dem.wallset.WallSet`, ``sim.walls``), the periodic cell, the declared domain, the compiled updaters' table
and the compiled engine that shares these arrays (the structure-of-arrays particle state, the wall table, the
contact list with its per-contact history, the scalars: time, step, energy accumulators). The engine is built on
first use (:meth:`State.build`) and rebuilt, keeping the contact list, after a structural change
(:meth:`State.invalidate`: particles, walls or materials added).

:meth:`State.snapshot` is a complete copy as flat NumPy arrays (a checkpoint is exactly a snapshot written to
``.npz``, :mod:`dem.checkpoint`); :meth:`State.load` puts one back and :func:`dem.simulation.restore` (also
``dem.state.restore``) builds a :class:`dem.Simulation` from one that continues bit for bit.
"""
import importlib
import json
import logging
import math

import numpy as np

from . import _engine
from .bonds import bond_model_id
from .cell import PeriodicCell, as_matrix, check_cell, wrap_positions
from .checkpoint import SNAPSHOT_FORMAT, read_checkpoint, save_snapshot
from .laws import NORMAL_LAWS, rolling_id
from .materials import Material, pair_tables
from .motions import MOTION_MODES, MPAR_WIDTH
from .particles import PARTICLE_FIELDS, ParticleSet
from .updaters import DPAR, IPAR, STATE, updater_from_dict
from .wallset import WallSet

logger = logging.getLogger(__name__)

__all__ = ["State", "read_checkpoint", "save_snapshot", "SNAPSHOT_FORMAT", "PARTICLE_FIELDS", "REUSE_FLAGS",
           "normalise_reuse", "reuse_flags"]

_WALL_ROWS = ("pl_p", "pl_n", "pl_v", "pl_mat", "pl_F", "tri", "tri_v", "tri_mat", "tri_F")
_SCALARS = ("time", "step", "dissipated", "wall_work", "nbuild", "forces_valid")

def _snapshot_scalars(sc):
    """The scalars a snapshot keeps: ``_SCALARS``, and the clock base only when dt changed during the run (the
    snapshots of every other run stay as they were)."""
    out = {k: sc[k] for k in _SCALARS}
    if sc.get("time_base", 0.0) != 0.0 or sc.get("step_base", 0) != 0:
        out["time_base"] = sc["time_base"]
        out["step_base"] = int(sc["step_base"])
    return out


#: the proofs reused across steps (``Simulation(reuse=...)``) and their engine bit flags
REUSE_FLAGS = {"gaps": 1, "certificates": 2, "searches": 4, "normals": 8}


def normalise_reuse(reuse):
    """A ``reuse`` argument as True, False or a sorted tuple of the names in :data:`REUSE_FLAGS` (any iterable of
    names, a single name, a bool or a NumPy bool)."""
    if isinstance(reuse, (bool, np.bool_)):
        return bool(reuse)
    if isinstance(reuse, str):
        reuse = [reuse]
    try:
        names = list(reuse)
    except TypeError:
        raise TypeError(f"reuse must be a bool or an iterable of {sorted(REUSE_FLAGS)}, got {reuse!r}") from None
    for name in names:
        if not isinstance(name, str) or name not in REUSE_FLAGS:
            raise ValueError(f"unknown reuse {name!r}; choose from {sorted(REUSE_FLAGS)}")
    names = tuple(sorted(set(names)))
    if len(names) == len(REUSE_FLAGS):
        return True
    return names if names else False


def reuse_flags(reuse):
    """Engine bit flags of a normalised ``reuse`` value."""
    if isinstance(reuse, bool):
        return 15 if reuse else 0
    flags = 0
    for name in reuse:
        flags |= REUSE_FLAGS[name]
    return flags


def __getattr__(name):
    # (deprecated alias, for one release) dem.state.restore -> dem.simulation.restore: the state does not import
    # the simulation that composes it; the alias resolves it on first use
    if name == "restore":
        return importlib.import_module("dem.simulation").restore
    raise AttributeError(f"module 'dem.state' has no attribute {name!r}")


class State:
    """The data of a simulation (see the module docstring); ``sim.state``.

    Parameters
    ----------
    settings : callable
        ``settings()`` -> dict of the run settings that enter the engine (``dt``, ``gravity``, ``contact_model``,
        ``damping``, ``skin`` (None: derived from the radii), ``threads``, ``tolerances``, ``twist``,
        ``prefilter``, ``reuse``, ``allow_unstable_dt``, ``rolling_model``): the owner's *how*.
    on_build : callable, optional
        ``on_build(tables)`` after every engine build and pair-table change (the owner's time-step check).
    cell : PeriodicCell, optional
    domain : (2, 3) float, optional
    owner : object, optional
        The simulation this state belongs to: what the :attr:`snapshot_hooks` receive and the compiled updaters of
        a restored snapshot attach to.

    Attributes
    ----------
    particles : dem.particles.ParticleSet
    walls : dem.wallset.WallSet
    compiled : list
        The compiled updaters in firing order (shared with ``sim.operations.compiled``).
    snapshot_hooks : list
        Objects with ``save(sim, data, meta)`` / ``restore(sim, data, meta)`` adding their part to snapshots.
    default_material, default_wall_material : Material
        What :meth:`material_index` gives for ``None``.
    """

    def __init__(self, settings, on_build=None, cell=None, domain=None, owner=None):
        self.owner = owner
        self._settings = settings
        self._on_build = on_build
        self.default_material = Material(density=2650.0, youngs_modulus=1e8, poisson_ratio=0.25, kn=1e5,
                                         name="default")
        self.default_wall_material = Material.rigid()
        self._materials = []
        self.particles = ParticleSet(self)
        self.walls = WallSet(self)
        self.compiled = []
        self._upd = None            # the compiled updaters' table (dict of arrays; the engine points at it)
        if cell is not None and not isinstance(cell, PeriodicCell):
            raise TypeError(f"cell must be a dem.PeriodicCell or None, got {type(cell).__name__}")
        self._cell = None if cell is None else PeriodicCell.from_matrix(cell.matrix, cell.origin,
                                                                         cell.velocity_gradient)
        self._cell_href = None
        self._cell_strain = False   # a compiled updater deforms the cell
        self._cell_L_pending = False
        self._engine = None
        self._dirty = True
        self._rebase = False
        self._scalars = {"time": 0.0, "step": 0, "dissipated": 0.0, "wall_work": 0.0, "nbuild": 0,
                         "forces_valid": 0}
        self.snapshot_hooks = []
        self._domain = None         # (2, 3) lo, hi of the declared domain; flags in _domain_left (engine-mutated)
        self._domain_left = None
        self._domain_reported = 0
        self.domain = domain

    # ------------------------------------------------------------------------------------------ materials
    @property
    def materials(self):
        """list of Material: all materials in use, in index order (a copy of the list)."""
        return list(self._materials)

    def material_index(self, material, wall=False):
        """Index of ``material`` (None: the default particle or wall material) in :attr:`materials`, registering
        it when it is new (an equal material counts as the same)."""
        if material is None:
            material = self.default_wall_material if wall else self.default_material
        if not isinstance(material, Material):
            raise TypeError(f"material must be a dem.Material, got {type(material).__name__}")
        for k, m in enumerate(self._materials):
            if m == material:
                return k
        self._materials.append(material)
        self._dirty = True
        return len(self._materials) - 1

    def add_material(self, material):
        """Register ``material`` without particles or walls (e.g. for walls added later); returns its index."""
        return self.material_index(material)

    def _resolve_material(self, which):
        """Index into :attr:`materials` of ``which`` (a registered Material, by identity then equality, or an
        index)."""
        if isinstance(which, Material):
            for k, m in enumerate(self.materials):
                if m is which:
                    return k
            for k, m in enumerate(self.materials):
                if m == which:
                    return k
            names = [m.name or repr(m) for m in self.materials]
            raise ValueError(f"material {which.name or which!r} is not used by this simulation (its materials: "
                             f"{names})")
        if isinstance(which, bool) or not isinstance(which, (int, np.integer)):
            raise TypeError(f"which must be a dem.Material of this simulation or an index into sim.materials, got "
                            f"{type(which).__name__}")
        k = int(which)
        if not 0 <= k < len(self.materials):
            raise ValueError(f"material index {k} out of range for the {len(self.materials)} materials of this "
                             f"simulation")
        return k

    def set_material(self, which, material):
        """Replace a material in place (:meth:`dem.Simulation.set_material` documents it); returns its index."""
        if not isinstance(material, Material):
            raise TypeError(f"material must be a dem.Material, got {type(material).__name__}")
        k = self._resolve_material(which)
        old = self._materials[k]
        parts = self.particles
        used = list(parts.pending["mat"]) + ([] if parts.arrays is None else parts.arrays["mat"].tolist())
        if material.density != old.density and k in used:
            raise ValueError(f"set_material cannot change the density of material {old.name or k!r} "
                             f"({old.density:g} -> {material.density:g} kg/m^3): particles use it and their masses "
                             "and moments of inertia were computed from it")
        mats = list(self._materials)
        mats[k] = material
        try:
            tables = pair_tables(mats, self._settings()["contact_model"])
        except ValueError as exc:
            raise ValueError(f"set_material: {exc}") from None
        rolling = any(m.rolling_friction > 0 for m in mats)
        built = self.is_current
        if built and rolling != any(m.rolling_friction > 0 for m in self._materials):
            raise ValueError("set_material cannot switch rolling resistance on or off in a built simulation (every "
                             "material had rolling_friction 0 and the new one has some, or the reverse); give the "
                             "materials their rolling friction before the first run")
        if built and bond_model_id(mats) != bond_model_id(self._materials):
            raise ValueError("set_material cannot switch cemented contacts on or off in a built simulation (no "
                             "material had bond strengths and the new one has, or the reverse); give the materials "
                             "their bond strengths before the first run")
        self._materials[k] = material
        if built:
            self._engine.set_pair_tables(tables, int(any(m.friction > 0 for m in mats)))
            self.particles.sync_from_engine(("x", "v", "L"))
            if self._on_build is not None:
                self._on_build(tables)
        else:
            self._dirty = True
        return k

    # ------------------------------------------------------------------------------------------ engine
    @property
    def current_engine(self):
        """The compiled engine as last built (None before the first build); it may be stale
        (:attr:`is_current`)."""
        return self._engine

    @property
    def is_current(self):
        """bool: the engine is built and nothing structural changed since."""
        return self._engine is not None and not self._dirty

    @property
    def engine(self):
        """The compiled engine (``dem._engine.Engine``) of the current state, built first when needed; its
        ``arrays`` are the live state."""
        return self.build()

    def rebase_clock(self):
        """The time step changes: rebuild the engine at the next step with its clock continuing from the current
        time (``time = time_base + (step - step_base) dt``; a run whose dt never changed keeps ``time = step
        dt``)."""
        if self._engine is not None or self._scalars["step"] > 0:
            self._rebase = True
        self._dirty = True

    def invalidate(self):
        """Mark the engine stale: the next :meth:`build` rebuilds it from the current state (keeping the contact
        list and its history)."""
        self._dirty = True

    @property
    def grows(self):
        """bool: a compiled updater changes the grain sizes (the engine's sizes are copied back on rebuild)."""
        return any(u.grows for u in self.compiled)

    @property
    def skin(self):
        """float: the Verlet skin of the engine configuration (the given one, else 0.3 x the median bounding
        radius of the built grains)."""
        return float(self.config()["skin"])

    def config(self):
        """The engine configuration: the owner's settings and what the state adds (friction and rolling switches
        from the materials, the default skin from the radii, the cell, the domain)."""
        s = self._settings()
        friction = any(m.friction > 0 for m in self._materials)
        skin = s["skin"]
        p = self.particles.arrays
        if skin is None:
            rad = p["rad"] if p is not None and len(p["rad"]) else np.array([1.0])
            skin = 0.3 * float(np.median(rad))
        rolling = any(m.rolling_friction > 0 for m in self._materials)
        return {"model": NORMAL_LAWS[s["contact_model"]].id, "friction": int(friction),
                "local_damping": s["damping"], "rolling": rolling_id(s["rolling_model"]) if rolling else 0,
                "bond": bond_model_id(self._materials),
                "threads": s["threads"], "twist": int(s["twist"]), "dt": s["dt"], "skin": skin,
                "gravity": s["gravity"], "tolerances": s["tolerances"], "prefilter": int(s["prefilter"]),
                "reuse": reuse_flags(s["reuse"]), **self._cell_config(),
                **self._domain_config()}

    def build(self):
        """The engine of the current state: returned as is when current, else (re)built: pending particles get
        their static properties, the moving state of the old engine is carried over with its contact list and
        history (the list is rebuilt at the next evaluation), and the owner's ``on_build`` check runs."""
        if self._engine is not None and not self._dirty:
            return self._engine
        parts = self.particles
        old_list = None
        if self._engine is not None:
            parts.sync_from_engine()
            parts.sync_grown()
            self._scalars.update({k: v for k, v in self._engine.scalars().items()
                                  if k in ("time", "step", "dissipated", "wall_work", "nbuild", "time_base",
                                           "step_base")})
            self.walls.sync_from_engine()
            self._sync_cell_from_engine()
            old_list = self._engine.export_list()
        parts.flush_pending()
        p = parts.arrays
        if p is None:
            raise ValueError("the simulation has no particles")
        if self._cell is not None:
            if self.walls.n_planes + self.walls.n_facets:
                raise ValueError("walls cannot be combined with a periodic cell")
            check_cell(self._cell.matrix, float(np.max(p["rad"])), self.config()["skin"])
        if old_list is not None:
            p["xref"] = np.concatenate([old_list["xref"], p["x"][len(old_list["xref"]):]])
        tables = pair_tables(self._materials, self._settings()["contact_model"])
        cfg = self.config()
        if self._rebase:
            # dt changed during the run: the clock continues from here (time = time_base + (step - step_base) dt)
            self._scalars["time_base"] = self._scalars["time"]
            self._scalars["step_base"] = self._scalars["step"]
            self._rebase = False
        cfg.update({"time": self._scalars["time"], "step": self._scalars["step"],
                    "time_base": self._scalars.get("time_base", 0.0), "step_base": self._scalars.get("step_base", 0),
                    "dissipated": self._scalars["dissipated"], "wall_work": self._scalars["wall_work"],
                    "nbuild": self._scalars["nbuild"], "forces_valid": 0})
        if self._on_build is not None:
            self._on_build(tables)
        eng = _engine.Engine(p, tables, self.walls.planes, self.walls.tris, cfg)
        if old_list is not None:
            # keep the candidate list and its history; structure changed, so rebuild at the next evaluation
            npl_old, ntri_old = len(old_list["pl_disp"]), len(old_list["tri_disp"])
            old_list["xref"] = p["xref"]
            old_list["pl_disp"] = np.concatenate([old_list["pl_disp"],
                                                  np.zeros((self.walls.n_planes - npl_old, 3))])
            old_list["tri_disp"] = np.concatenate([old_list["tri_disp"],
                                                   np.zeros((self.walls.n_facets - ntri_old, 3))])
            eng.import_list(old_list)
            eng.request_rebuild()
        if self._upd is not None:
            eng.set_updaters(self._upd)
        self._engine = eng
        self._cell_L_pending = False
        self._dirty = False
        return eng

    def prepared(self):
        """The engine with the forces of the current state evaluated."""
        eng = self.build()
        eng.prepare()
        return eng

    # ------------------------------------------------------------------------------------------ views
    @property
    def n_particles(self):
        """int: number of particles (built and pending)."""
        return len(self.particles)

    @property
    def scalars(self):
        """dict: time, step, cumulative dissipated energy and wall work, list builds."""
        sc = self.prepared().scalars()
        return {k: sc[k] for k in _SCALARS}

    @property
    def time(self):
        """float: simulated time (s)."""
        return self._engine.scalars()["time"] if self._engine is not None else self._scalars["time"]

    @property
    def step(self):
        """int: number of steps done."""
        return self._engine.scalars()["step"] if self._engine is not None else self._scalars["step"]

    @property
    def contacts(self):
        """dict of arrays: the whole contact list with its history (every candidate, active or not)."""
        return self.prepared().export_list()

    @property
    def wall_table(self):
        """dict of arrays: the compiled wall table (``wall_geo`` (W, 12), ``wall_typ``, ``wall_v``, ``wall_mode``,
        ``wall_mat``, ``wall_F``, ``wall_M``, ``wall_disp``); planes come first, then facets."""
        a = self.prepared().arrays
        return {k: v for k, v in a.items() if k.startswith("wall_")}

    # ------------------------------------------------------------------------------------------ compiled updaters
    @property
    def updater_table(self):
        """dict of arrays or None: the compiled updaters' table (``kind``, ``trig``, ``ipar``, ``dpar``, ``state``,
        ``fired``; the engine reads and mutates it in place)."""
        return self._upd

    def attach_updater(self, updater, table_rows, driven):
        """Append a compiled updater's ``table_rows`` (dict of arrays) to the table and drive the planes
        ``driven``; returns its row range ``(start, stop)``."""
        for w in driven:
            if self.walls.driver(w) is not None:
                raise ValueError(f"plane {w} is already driven by {self.walls.driver(w)!r}")
        for w in driven:
            self.walls.drive(w, updater)
        start = 0 if self._upd is None else len(self._upd["kind"])
        self.compiled.append(updater)
        if self._upd is None:
            self._upd = table_rows
        else:
            self._upd = {k: np.ascontiguousarray(np.concatenate([self._upd[k], table_rows[k]])) for k in self._upd}
        if self._engine is not None:
            self._engine.set_updaters(self._upd)
        return start, start + len(table_rows["kind"])

    def set_updater_value(self, key, rows, column, value):
        """Write ``value`` into column ``column`` of rows ``rows`` of the updater table's ``key`` array (``"dpar"``,
        ``"ipar"``, ...), in the stored table and in the engine's copy of it."""
        self._upd[key][rows, column] = value
        eng = self._engine
        arr = eng.arrays.get("upd_" + key) if eng is not None else None
        if arr is not None and arr is not self._upd[key]:
            arr[rows, column] = value

    @property
    def cell_deforming(self):
        """bool: a compiled updater deforms the periodic cell."""
        return self._cell_strain

    def mark_cell_deforming(self):
        """A compiled updater will deform the periodic cell: the engine is rebuilt (the proofs stay on: the engine
        bounds the images' motion with the cell, dem/_cell.pxi)."""
        self._cell_strain = True
        self._dirty = True

    # ------------------------------------------------------------------------------------------ periodic cell
    @property
    def has_cell(self):
        """bool: the state has a periodic cell."""
        return self._cell is not None

    def _cell_config(self):
        """Engine config of the periodic cell (dem/cell.py). The proofs reused across steps stay on while the cell
        deforms: the engine adds the images' motion with the cell to the motion bounds of image pairs."""
        if self._cell is None:
            return {}
        cfg = self._cell.to_config()
        if self._cell_href is not None:
            cfg["cell_href"] = self._cell_href.copy()
        return cfg

    def _sync_cell_from_engine(self):
        if self._cell is not None and self._engine is not None:
            st = self._engine.cell_state()
            self._cell.matrix = st["matrix"]
            self._cell_href = st["href"]
            # (a compiled CellStrainRate updater sets the gradient inside the run; a gradient set by
            # set_velocity_gradient since the engine was built wins)
            if not self._cell_L_pending:
                self._cell.velocity_gradient = st["velocity_gradient"]

    @property
    def cell(self):
        """dem.PeriodicCell or None: the current periodic cell (a copy: matrix deformed by the run, origin,
        velocity gradient)."""
        if self._cell is None:
            return None
        self._sync_cell_from_engine()
        return PeriodicCell.from_matrix(self._cell.matrix, self._cell.origin, self._cell.velocity_gradient)

    def wrap(self, x):
        """Positions ``x`` (N, 3) wrapped into the periodic cell (``x`` itself without a cell)."""
        if self._cell is None:
            return x
        self._sync_cell_from_engine()
        return wrap_positions(x, self._cell.matrix, self._cell.origin)[0]

    def set_velocity_gradient(self, velocity_gradient, affine_velocities=True):
        """Prescribe the velocity gradient L (3, 3) of the periodic cell from the next step on (see
        :meth:`dem.Simulation.set_velocity_gradient`)."""
        if self._cell is None:
            raise ValueError("set_velocity_gradient needs a periodic cell (Simulation(cell=dem.PeriodicCell(...)))")
        L = as_matrix(velocity_gradient, "velocity_gradient")
        eng = self.build()
        self._sync_cell_from_engine()
        if affine_velocities:
            dL = L - self._cell.velocity_gradient
            eng.arrays["v"][...] += (eng.arrays["x"] - self._cell.origin) @ dL.T
            eng.invalidate_forces()
        self._cell.velocity_gradient = L
        self._cell_L_pending = True
        self._dirty = True

    # ------------------------------------------------------------------------------------------ declared domain
    @property
    def domain(self):
        """(2, 3) float or None: the declared domain ``(lo, hi)``; setting it (or ``None``) clears the flags of
        :meth:`domain_report`."""
        return None if self._domain is None else self._domain.copy()

    @domain.setter
    def domain(self, value):
        if value is None:
            dom = None
        else:
            try:
                dom = np.array(value, dtype=np.float64)
            except (TypeError, ValueError):
                raise TypeError(f"domain must be (lo, hi): two (3,) sequences of numbers, got {value!r}") from None
            if dom.shape != (2, 3):
                raise ValueError(f"domain must be (lo, hi): two (3,) sequences of numbers, got shape {dom.shape}")
            if not np.all(np.isfinite(dom)):
                raise ValueError(f"domain bounds must be finite, got {dom.tolist()}")
            if not np.all(dom[0] < dom[1]):
                raise ValueError(f"domain needs lo < hi on every axis, got lo {dom[0].tolist()}, hi {dom[1].tolist()}")
        self._domain = dom
        self._domain_left = None
        self._domain_reported = 0
        if self._engine is not None and not self._dirty:
            self._engine.set_domain(self._domain_config())

    def _domain_config(self):
        """Engine config of the declared domain: the bounds and the per-grain flags (int32, set by the engine)."""
        if self._domain is None:
            return {}
        n = self.particles.n_built
        left = self._domain_left
        if left is None or len(left) != n:
            new = np.zeros(n, np.int32)
            if left is not None:
                m = min(n, len(left))
                new[:m] = left[:m]
            self._domain_left = left = new
        return {"domain": self._domain.copy(), "domain_left": left}

    def domain_report(self):
        """Grains that left the declared domain (see :meth:`dem.Simulation.domain_report`); None without one."""
        if self._domain is None:
            return None
        self.build()
        left = self._domain_left
        x = self._engine.arrays["x"]
        now = ~np.all((x >= self._domain[0]) & (x <= self._domain[1]), axis=1)
        idx = np.flatnonzero(left) if left is not None else np.zeros(0, int)
        return {"lo": self._domain[0].tolist(), "hi": self._domain[1].tolist(), "left": int(len(idx)),
                "left_indices": [int(i) for i in idx], "outside_now": int(np.count_nonzero(now))}

    def report_domain(self):
        """Log the grains newly flagged outside the declared domain (once per grain)."""
        left = self._domain_left
        if self._domain is None or left is None or self._engine is None:
            return
        k = int(np.count_nonzero(left))
        if k > self._domain_reported:
            idx = np.flatnonzero(left)
            x = self._engine.arrays["x"]
            first = ", ".join(f"#{i} at ({', '.join(f'{v:.6g}' for v in x[i])})" for i in idx[:5])
            logger.warning("%d grain(s) left the declared domain lo %s, hi %s (%d in all by step %d; first: %s%s)",
                           k - self._domain_reported, self._domain[0].tolist(), self._domain[1].tolist(), k,
                           self.step, first, ", ..." if k > 5 else "")
            self._domain_reported = k

    # ------------------------------------------------------------------------------------------ snapshots
    def snapshot(self):
        """Complete copy of the state and of the settings that change results, as flat arrays.

        Returns
        -------
        dict of str -> ndarray
            ``p_*`` particle fields, wall rows (``pl_*``, ``tri_*`` and ``wall_*``), ``c_*`` the contact list,
            ``meta`` a JSON string (settings, materials, scalars). :meth:`load` inverts it bit-exactly;
            :meth:`dem.Simulation.save_checkpoint` writes it to ``.npz``.
        """
        eng = self.prepared()
        a = eng.arrays
        data = {}
        for k in PARTICLE_FIELDS:
            data["p_" + k] = a[k].copy()
        self.particles.sync_grown()
        data["p_centroid"] = self.particles.arrays["centroid"].copy()
        for k in _WALL_ROWS:
            data[k] = np.ascontiguousarray(a[k]).copy()
        # the wall table (motion modes, their parameters, moments, ...) and the given plane areas
        for k, v in a.items():
            if k.startswith("wall_"):
                data[k] = v.copy()
        data["wall_area"] = self.walls.planes["area"].copy()
        # the compiled updaters' table
        if self._upd is not None:
            for k, v in self._upd.items():
                data["upd_" + k] = v.copy()
        for k, v in eng.export_list().items():
            data["c_" + k] = v
        # the periodic cell (matrix, origin, velocity gradient, matrix at the last list build)
        cst = eng.cell_state()
        if cst is not None:
            for k, v in cst.items():
                data["cell_" + k] = v
        sc = eng.scalars()
        s = self._settings()
        meta = {"dt": s["dt"], "gravity": s["gravity"].tolist(), "contact_model": s["contact_model"],
                # the skin the engine runs with (a default skin derived from the radii at the engine's build stays
                # that value after the radii change, e.g. under RadiusGrowth: a restart must use the same one)
                "damping": s["damping"], "skin": sc["skin"] if s["skin"] is None else s["skin"],
                "threads": s["threads"], "tolerances": s["tolerances"], "twist": s["twist"],
                "prefilter": s["prefilter"], "reuse": s["reuse"] if isinstance(s["reuse"], bool) else list(s["reuse"]),
                "allow_unstable_dt": s["allow_unstable_dt"], "rolling_model": s["rolling_model"],
                "materials": [m.to_dict() for m in self._materials], "mesh_ranges": self.walls.mesh_ranges,
                "boxes": self.walls.box_indices, "updaters": [u.to_dict() for u in self.compiled],
                "scalars": _snapshot_scalars(sc),
                "format": SNAPSHOT_FORMAT}
        if self._domain is not None:
            # the declared domain and its per-grain flags: a restart reports only grains newly leaving it
            self._domain_config()
            meta["domain"] = self._domain.tolist()
            meta["domain_reported"] = int(self._domain_reported)
            data["domain_left"] = self._domain_left.copy()
        for hook in self.snapshot_hooks:
            hook.save(self.owner, data, meta)
        data["meta"] = np.array(json.dumps(meta))
        return data

    def load(self, d, meta):
        """Put the snapshot ``d`` (checked by :func:`dem.checkpoint.check_snapshot`, which gave ``meta``) into
        this freshly made state and build its engine exactly as it was (the contact list with its history and
        proofs, the updaters' table; the updaters attach to :attr:`owner`)."""
        if "cell_matrix" in d:
            self._cell = PeriodicCell.from_matrix(d["cell_matrix"], d["cell_origin"], d["cell_velocity_gradient"])
            self._cell_href = d["cell_href"].copy()
            # a compiled updater deforms the cell
            if any(ud.get("type") in ("CellStrainRate", "CellServo") for ud in meta.get("updaters") or []):
                self._cell_strain = True
        self._materials = [Material.from_dict(m) for m in meta["materials"]]
        p = {k[2:]: d[k].copy() for k in d if k.startswith("p_")}
        p["xref"] = d["c_xref"].copy()
        self.particles.load(p)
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
        self.walls.load(planes, tris, meta["mesh_ranges"], meta.get("boxes", []))
        self._scalars = dict(meta["scalars"])
        if meta.get("domain") is not None:
            self.domain = meta["domain"]
            self._domain_left = d["domain_left"].astype(np.int32)
            self._domain_reported = int(meta.get("domain_reported", 0))
        for hook in self.snapshot_hooks:
            hook.restore(self.owner, d, meta)
        tables = pair_tables(self._materials, self._settings()["contact_model"])
        cfg = self.config()
        cfg.update(self._scalars)
        eng = _engine.Engine(self.particles.arrays, tables, self.walls.planes, self.walls.tris, cfg)
        eng.import_list({k[2:]: d[k] for k in d if k.startswith("c_")})
        if meta.get("updaters"):
            self._upd = {k[4:]: d[k].copy() for k in d if k.startswith("upd_")}
            # checkpoints written before the table widths grew (8 ints, 8 doubles, 4 states): zero-padded rows
            for k, width, fill in (("ipar", IPAR, -1), ("dpar", DPAR, 0.0), ("state", STATE, 0.0)):
                a = self._upd[k]
                if a.ndim == 2 and a.shape[1] < width:
                    pad = np.full((a.shape[0], width), fill, dtype=a.dtype)
                    pad[:, :a.shape[1]] = a
                    self._upd[k] = pad
            for ud in meta["updaters"]:
                u = updater_from_dict(ud)
                u.attach(self.owner, tuple(ud["rows"]))
                self.compiled.append(u)
                for w in u.driven_walls():
                    self.walls.record_driver(w, u)
            eng.set_updaters(self._upd)
        self._engine = eng
        self._dirty = False
        if self._on_build is not None:
            self._on_build(tables)
        return self
