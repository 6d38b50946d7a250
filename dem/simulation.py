"""The user-facing DEM simulation (:class:`Simulation`).

State conventions
-----------------
* ``position`` of a particle is its **mass centre** (world frame, metres).
* ``quaternion`` (w, x, y, z) given to :meth:`Simulation.add_particle` and reported by
  :attr:`Simulation.quaternions` is the orientation of the **shape frame** (the frame in which the PSE radii are
  defined, as stored by grain libraries): ``v_world = R(q_shape) v_shape``.
* Internally the engine integrates the quaternion ``q_p`` of the **principal frame** of the full inertia tensor.
  With ``R`` from :meth:`morpho.PolySuperellipsoid.principal_frame` (``v_shape = R v_principal``):
  ``q_shape = q_p * q(R^T)`` and ``q_p = q_shape * q(R)``; the geometric centre handed to the contact kernel is
  ``x_geo = x_cm + R(q_p) R^T (-c)`` with ``c`` the centroid in the shape frame.
* Angular velocities are world-frame vectors; the engine stores the world angular momentum.

Only what the scene needs is built: the sphere-sphere kernel for sphere pairs, no tangential history when all
friction coefficients are zero, no wall loop without walls.
"""
import json
import logging
import math
import os

import numpy as np

from morpho.atomic import atomic_open

from ._critical import CriticalContext
from .laws import NORMAL_LAWS, hook, normal_law, rolling_id
from .materials import Material, pair_tables
from .operations import Operations, operation_trigger
from .walls import MOTION_MODES, MPAR_WIDTH, Wall, WallSet, motion_id, pack_motion_params

logger = logging.getLogger(__name__)

__all__ = ["Simulation"]

_MODELS = {name: law.id for name, law in NORMAL_LAWS.items()}
# narrow-phase tolerance presets of Simulation(accuracy=...) (see benchmarks/dem.md for the measured cost/drift)
ACCURACY_PRESETS = {"fast": {"e_l": 1e-3}, "balanced": {"e_l": 1e-4}, "precise": {"e_l": 1e-6}}
KIND_NAMES = ("particle", "plane", "triangle")


def _vec(v, name, n=3):
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a numeric {n}-vector") from None
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def _rows(v, name, n, width=3):
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be numeric ({n}, {width})") from None
    if a.ndim == 1 and a.shape == (width,):
        a = np.repeat(a[None, :], n, axis=0)
    if a.shape != (n, width):
        raise ValueError(f"{name} must have shape ({n}, {width}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contain NaN or infinite values")
    return np.ascontiguousarray(a)


def _qmul(a, b):
    from morpho.transforms import quaternion_multiply
    return quaternion_multiply(a, b)


def _conj(q):
    q = np.array(q, dtype=np.float64, copy=True)
    q[..., 1:] *= -1.0
    return q


def _rotate(q, v):
    from morpho.transforms import rotate
    return rotate(q, v)


def _shape_rows(shape):
    """(8,) row of a PolySuperellipsoid, a sphere radius or an 8-vector."""
    if hasattr(shape, "params"):
        return np.asarray(shape.params, dtype=np.float64).copy()
    if isinstance(shape, (int, float, np.integer, np.floating)) and not isinstance(shape, bool):
        r = float(shape)
        if not math.isfinite(r) or r <= 0:
            raise ValueError(f"sphere radius must be finite and > 0, got {shape!r}")
        return np.array([r, r, r, r, r, r, 1.0, 1.0])
    from ._validate import as_shapes
    rows = as_shapes(shape)
    if len(rows) != 1:
        raise ValueError("shape must be one PolySuperellipsoid, one radius or one row of 8 parameters")
    return rows[0].copy()


def _is_sphere(rows):
    rows = np.atleast_2d(rows)
    return np.all(rows[:, :6] == rows[:, :1], axis=1) & (rows[:, 6] == 1.0) & (rows[:, 7] == 1.0)


def _atomic_savez(path, **arrays):
    # write through an open file so that np.savez never appends ".npz" to the temporary name
    with atomic_open(path, "wb") as fh:
        np.savez(fh, **arrays)


_REUSE_FLAGS = {"gaps": 1, "certificates": 2, "searches": 4}


def _normalise_reuse(reuse):
    """A ``reuse`` argument as True, False or a sorted tuple of the names in ``_REUSE_FLAGS`` (any iterable of
    names, a single name, a bool or a NumPy bool)."""
    if isinstance(reuse, (bool, np.bool_)):
        return bool(reuse)
    if isinstance(reuse, str):
        reuse = [reuse]
    try:
        names = list(reuse)
    except TypeError:
        raise TypeError(f"reuse must be a bool or an iterable of {sorted(_REUSE_FLAGS)}, got {reuse!r}") from None
    for name in names:
        if not isinstance(name, str) or name not in _REUSE_FLAGS:
            raise ValueError(f"unknown reuse {name!r}; choose from {sorted(_REUSE_FLAGS)}")
    names = tuple(sorted(set(names)))
    if len(names) == len(_REUSE_FLAGS):
        return True
    return names if names else False


def _reuse_flags(reuse):
    """Engine bit flags of a normalised ``reuse`` value."""
    if isinstance(reuse, bool):
        return 7 if reuse else 0
    flags = 0
    for name in reuse:
        flags |= _REUSE_FLAGS[name]
    return flags


class Simulation:
    """A DEM simulation of poly-superellipsoid and spherical grains.

    Parameters
    ----------
    dt : float
        Time step (s), > 0.
    gravity : (3,) float
        Gravitational acceleration (m/s^2).
    contact_model : {"linear", "hertz_mindlin"}
        Linear spring-dashpot with Coulomb friction (kn, kt of the materials), or Hertz-Mindlin (Young's modulus,
        Poisson ratio; equivalent curvature radius from the support function for non-spherical grains).
    damping : float
        YADE-style local non-viscous damping coefficient in [0, 1): each force and torque component is reduced by
        ``damping |F|`` against the velocity sign.
    skin : float, optional
        Verlet skin of the broad phase (m); default 0.3 x the median bounding radius.
    threads : int
        Threads of the contact loop (OpenMP builds); results do not depend on it.
    accuracy : {"fast", "balanced", "precise"}
        Speed/accuracy knob of the narrow phase: the collinearity tolerance ``e_l`` of the contact normal
        (``|d.c| > (1 - e_l)|d|``) is 1e-3, 1e-4 or 1e-6. Tighter normals make the contact forces closer to
        conservative; measured in ``benchmarks/dem.md`` (frictionless undamped PSE cluster, 1e5 steps: worst energy
        drift 0.120%, 0.061%, 0.029%; step cost of the settled 500-PSE packing 0.98, 0.985, 1.01 us per
        particle-step). Default ``"balanced"``: the cheapest preset below 0.1% drift.
    tolerances : dict, optional
        Narrow-phase tolerances (``e_l``, ``e_m``, ``e_c``, ``max_iter``, ``gjk_max_iter``); they override the
        ``accuracy`` preset.
    twist : bool
        Rotate the tangential spring with the mean spin about the contact normal.
    prefilter : bool
        Exact cheap rejections before the narrow phase (oriented bounding boxes of each grain's exact shape-frame
        box, then the pair's previous separating direction re-tested with two support calls). They never reject
        a touching pair; ``False`` only to measure what they save.
    reuse : bool or iterable of {"gaps", "certificates", "searches"}
        Reuse proofs across steps with per-particle motion bounds (the accumulated ``|v| dt`` plus the chord of
        the rotation times the bounding radius since the last list build). ``"gaps"``: a pair separated by a
        proved gap is skipped until the bodies may have closed it (with ``prefilter`` only). ``"certificates"``: a contact whose overlap was
        certified by an interior point at Euclidean depth ``eta`` is not certified again while the motion since
        stays below ``eta`` (the converged narrow-phase answer must also keep its depth within the previous depth
        plus the motion). Gap skips are bit-identical by construction (every skipped pair would have been rejected
        by the same cheap test, which changes no state); certificates replace a check that a certified pair can
        only fail at a spurious stationary point, and were bit-identical in every scene tested. ``"searches"``: a deep
        contact keeps the normal of its last seed search while twice the motion since stays below 0.1% of its
        depth (every local minimum of the depth moves by at most the motion, so the answer stays within 0.1% of
        the searched one). ``True`` (default): all three; ``False``: none, only to measure what they save.
    rolling_model : str
        Rolling resistance model of :data:`dem.laws.ROLLING_LAWS` (default ``"epsd2"``, the elastic-plastic
        spring of Ai et al. 2011), used by the pairs whose materials have ``rolling_friction > 0``.
    allow_unstable_dt : bool
        Run even when ``dt`` exceeds :attr:`DT_REFUSE_FRACTION` times the estimated critical time step
        (:meth:`critical_time_step`); by default :meth:`run` refuses with a ValueError.
    cell : dem.PeriodicCell, optional
        Periodic (orthorhombic or sheared, optionally deforming) cell; see :mod:`dem.cell` for the formulation.
        Not combined with walls. Every perpendicular width must exceed 2 x (2 x largest bounding radius + skin).
    domain : (2, 3) float, optional
        Declared domain ``(lo, hi)`` (m): a grain found outside it is flagged (by the engine, at every contact list
        build and at the end of each compiled run, so any grain that goes more than half the skin beyond it), and
        :meth:`run` logs a warning naming the grains newly flagged; :meth:`domain_report` gives the count and the
        indices. The contacts are found wherever the grains are (the broad phase handles any finite positions);
        the domain only reports. Settable later (:attr:`domain`); stored in checkpoints with its flags.

    Notes
    -----
    The first :meth:`run` of a new simulation checks the start state (:meth:`check_overlaps`) and logs a warning
    naming the worst pair when an overlap exceeds :attr:`OVERLAP_WARNING` times the smaller half-axis of the grains
    involved; :meth:`relax_overlaps` removes such overlaps before the run.

    Examples
    --------
    >>> import dem
    >>> sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    >>> mat = dem.Material(density=2600.0, kn=1e5, restitution=0.5)
    >>> a = sim.add_particle(0.01, (0, 0, 0), velocity=(1, 0, 0), material=mat)
    >>> b = sim.add_particle(0.01, (0.03, 0, 0), velocity=(-1, 0, 0), material=mat)
    >>> sim.run(2000)
    >>> bool(sim.velocities[0, 0] < 0)
    True
    """

    #: run() warns when dt exceeds this fraction of the estimated critical time step (the estimate bounds the
    #: limit of one contact from below; several contacts on a grain stiffen it, hence the margin)
    DT_WARN_FRACTION = 0.5
    #: run() refuses (ValueError) when dt exceeds this multiple of it, unless allow_unstable_dt
    DT_REFUSE_FRACTION = 1.0
    #: the first run() warns when an initial overlap exceeds this fraction of the smaller half-axis
    OVERLAP_WARNING = 0.05

    def __init__(self, dt, gravity=(0.0, 0.0, -9.81), contact_model="linear", damping=0.0, skin=None, threads=1,
                 tolerances=None, twist=True, prefilter=True, accuracy="balanced", reuse=True,
                 allow_unstable_dt=False, rolling_model="epsd2", cell=None, domain=None):
        if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)):
            raise TypeError("dt must be a number")
        if not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        normal_law(contact_model)   # validates the name (the error lists the registered laws)
        damping = float(damping)
        if not 0.0 <= damping < 1.0:
            raise ValueError(f"damping must lie in [0, 1), got {damping!r}")
        if skin is not None and (not math.isfinite(float(skin)) or float(skin) <= 0):
            raise ValueError(f"skin must be > 0, got {skin!r}")
        self.dt = float(dt)
        self.gravity = _vec(gravity, "gravity")
        self.contact_model = contact_model
        self.damping = damping
        self.skin = None if skin is None else float(skin)
        self._engine = None
        self.threads = threads
        if accuracy not in ACCURACY_PRESETS:
            raise ValueError(f"accuracy must be one of {sorted(ACCURACY_PRESETS)}, got {accuracy!r}")
        if tolerances is not None and not isinstance(tolerances, dict):
            raise TypeError("tolerances must be a dict")
        self.accuracy = accuracy
        self.tolerances = dict(ACCURACY_PRESETS[accuracy])
        self.tolerances.update(tolerances or {})
        self.twist = bool(twist)
        self.prefilter = bool(prefilter)
        self._reuse = _normalise_reuse(reuse)
        self.allow_unstable_dt = bool(allow_unstable_dt)
        rolling_id(rolling_model)   # validates the name
        if rolling_model in (None, "none"):
            raise ValueError("rolling_model must name a model of dem.laws.ROLLING_LAWS; rolling resistance is off "
                             "while every material has rolling_friction = 0")
        self.rolling_model = rolling_model
        from .cell import PeriodicCell
        if cell is not None and not isinstance(cell, PeriodicCell):
            raise TypeError(f"cell must be a dem.PeriodicCell or None, got {type(cell).__name__}")
        self._cell = None if cell is None else PeriodicCell.from_matrix(cell.matrix, cell.origin,
                                                                         cell.velocity_gradient)
        self._cell_href = None
        self._dt_estimate = None
        self._started = False
        self._start_overlap = None
        self._start_dt = None
        self.default_material = Material(density=2650.0, youngs_modulus=1e8, poisson_ratio=0.25, kn=1e5,
                                         name="default")
        self.default_wall_material = Material.rigid()
        self._materials = []
        self._operations = Operations(owner=self)     # writers and updaters run by run()
        # pending particle rows (appended before the next engine build)
        self._new = {"shape": [], "x": [], "qs": [], "v": [], "w": [], "mat": []}
        self._p = None          # particle arrays of the built state
        self._planes = {"p": np.zeros((0, 3)), "n": np.zeros((0, 3)), "v": np.zeros((0, 3)),
                        "mat": np.zeros(0, np.int32), "mode": np.zeros(0, np.int32),
                        "mpar": np.zeros((0, MPAR_WIDTH)), "area": np.zeros(0)}
        self._tris = {"tri": np.zeros((0, 9)), "v": np.zeros((0, 3)), "mat": np.zeros(0, np.int32),
                      "mode": np.zeros(0, np.int32), "mpar": np.zeros((0, MPAR_WIDTH))}
        self._mesh_ranges = []
        self._boxes = []            # plane indices [lo_x, hi_x, lo_y, hi_y, lo_z, hi_z] (-1: open top) per box
        # dem.updaters objects, in firing order: the compiled list of the operations container
        self._updaters = self._operations.compiled
        self._upd = None            # their compiled table (dict of arrays; the engine points at it)
        self._driven_by = {}        # plane index -> the updater driving it
        self._engine = None
        self._dirty = True
        self._scalars = {"time": 0.0, "step": 0, "dissipated": 0.0, "wall_work": 0.0, "nbuild": 0,
                         "forces_valid": 0}
        # objects with save(sim, data, meta) / restore(sim, data, meta) adding their part to snapshots
        self._snapshot_hooks = []
        self._domain = None         # (2, 3) lo, hi of the declared domain; flags in _domain_left (engine-mutated)
        self._domain_left = None
        self._domain_reported = 0
        self.domain = domain

    # ------------------------------------------------------------------------------------------ materials
    def _material_index(self, material, wall=False):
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

    @property
    def materials(self):
        """list of Material: all materials in use, in index order."""
        return list(self._materials)

    def _resolve_material(self, which):
        """Index into :attr:`materials` of ``which`` (a registered Material, by identity then equality, or an
        index)."""
        if isinstance(which, Material):
            for k, m in enumerate(self._materials):
                if m is which:
                    return k
            for k, m in enumerate(self._materials):
                if m == which:
                    return k
            names = [m.name or repr(m) for m in self._materials]
            raise ValueError(f"material {which.name or which!r} is not used by this simulation (its materials: "
                             f"{names})")
        if isinstance(which, bool) or not isinstance(which, (int, np.integer)):
            raise TypeError(f"which must be a dem.Material of this simulation or an index into sim.materials, got "
                            f"{type(which).__name__}")
        k = int(which)
        if not 0 <= k < len(self._materials):
            raise ValueError(f"material index {k} out of range for the {len(self._materials)} materials of this "
                             f"simulation")
        return k

    def set_material(self, which, material):
        """Replace a material for every particle and wall that uses it, keeping the state.

        The pair tables of the engine are replaced in place: positions, velocities, the contact list with its
        history (tangential springs, rolling springs, proof caches), time and step are kept; the forces are
        evaluated again with the new parameters at the next step, and the time-step check of :meth:`run` is
        redone (:meth:`critical_time_step`). This is how a stage changes, e.g., the grain friction.

        Parameters
        ----------
        which : Material or int
            A material of :attr:`materials` (the same object, else an equal one) or its index.
        material : Material
            The replacement. It must carry the parameters of the simulation's ``contact_model`` and, when
            particles use the material, the same density (their masses and moments of inertia were computed
            from it).

        Returns
        -------
        int
            The index of the replaced material in :attr:`materials` (unchanged).

        Raises
        ------
        TypeError
            ``which`` or ``material`` of the wrong type.
        ValueError
            ``which`` not a material of this simulation; a density change of a material particles use; a
            material lacking the contact law's parameters; switching rolling resistance on or off once the
            engine is built (its rolling history is laid out at the build: restore a snapshot instead).
        """
        if not isinstance(material, Material):
            raise TypeError(f"material must be a dem.Material, got {type(material).__name__}")
        k = self._resolve_material(which)
        old = self._materials[k]
        used = [m for m in self._new["mat"]] + ([] if self._p is None else self._p["mat"].tolist())
        if material.density != old.density and k in used:
            raise ValueError(f"set_material cannot change the density of material {old.name or k!r} "
                             f"({old.density:g} -> {material.density:g} kg/m^3): particles use it and their masses "
                             "and moments of inertia were computed from it")
        mats = list(self._materials)
        mats[k] = material
        try:
            tables = pair_tables(mats, self.contact_model)
        except ValueError as exc:
            raise ValueError(f"set_material: {exc}") from None
        rolling = any(m.rolling_friction > 0 for m in mats)
        built = self._engine is not None and not self._dirty
        if built and rolling != any(m.rolling_friction > 0 for m in self._materials):
            raise ValueError("set_material cannot switch rolling resistance on or off in a built simulation (every "
                             "material had rolling_friction 0 and the new one has some, or the reverse); give the "
                             "materials their rolling friction before the first run")
        self._materials[k] = material
        if built:
            eng = self._engine
            eng.set_pair_tables(tables, int(any(m.friction > 0 for m in mats)))
            arr = eng.arrays
            for key in ("x", "v", "L"):
                self._p[key] = arr[key].copy()
            self._check_dt(tables)
        else:
            self._dirty = True
        return k

    # ------------------------------------------------------------------------------------------ particles
    @property
    def n_particles(self):
        """int: number of particles (built and pending)."""
        n = 0 if self._p is None else len(self._p["x"])
        return n + len(self._new["x"])

    def add_particle(self, shape, position, quaternion=(1.0, 0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
                     angular_velocity=(0.0, 0.0, 0.0), material=None):
        """Add one grain; returns its index (insertion order).

        Parameters
        ----------
        shape : PolySuperellipsoid, float or (8,) float
            A PSE, a sphere radius, or a parameter row (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2).
        position : (3,) float
            World position of the **mass centre**.
        quaternion : (4,) float
            Orientation (w, x, y, z) of the **shape frame**; normalised.
        velocity, angular_velocity : (3,) float
            World-frame initial velocities.
        material : Material, optional
            Default :attr:`default_material`.

        Returns
        -------
        int
        """
        row = _shape_rows(shape)
        x = _vec(position, "position")
        q = _vec(quaternion, "quaternion", 4)
        if np.max(np.abs(q)) > 1e150:       # |q|^2 would overflow: the direction is what counts
            q = q / np.max(np.abs(q))
        nq = np.linalg.norm(q)
        if nq == 0:
            raise ValueError("quaternion must be non-zero")
        self._new["shape"].append(row)
        self._new["x"].append(x)
        self._new["qs"].append(q / nq)
        self._new["v"].append(_vec(velocity, "velocity"))
        self._new["w"].append(_vec(angular_velocity, "angular_velocity"))
        self._new["mat"].append(self._material_index(material))
        self._dirty = True
        return self.n_particles - 1

    def add_particles(self, library, positions, quaternions=None, material=None, velocities=None,
                      angular_velocities=None):
        """Add many grains at once; returns their indices (n,).

        Parameters
        ----------
        library : object with ``.params`` (n, 8), a list of shapes / radii, or an (n, 8) array
        positions : (n, 3) float
            Mass-centre positions.
        quaternions : (n, 4) float, optional
            Shape-frame orientations (identity by default).
        material : Material, optional
        velocities, angular_velocities : (n, 3) float, optional
        """
        if hasattr(library, "params"):
            rows = np.asarray(library.params, dtype=np.float64)
            rows = rows[None, :] if rows.ndim == 1 else rows
        elif isinstance(library, (list, tuple)):
            rows = np.array([_shape_rows(s) for s in library])
        else:
            from ._validate import as_shapes
            rows = as_shapes(library)
        from ._validate import as_shapes
        rows = as_shapes(rows)
        n = len(rows)
        pos = _rows(positions, "positions", n)
        qs = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) if quaternions is None else _rows(quaternions, "quaternions",
                                                                                   n, 4)
        big = np.max(np.abs(qs), axis=1) > 1e150    # rows whose |q|^2 would overflow: scaled first
        if np.any(big):
            qs = qs.copy()
            qs[big] /= np.max(np.abs(qs[big]), axis=1)[:, None]
        nq = np.linalg.norm(qs, axis=1)
        if np.any(nq == 0):
            raise ValueError("quaternions contain a zero row")
        qs = qs / nq[:, None]
        v = np.zeros((n, 3)) if velocities is None else _rows(velocities, "velocities", n)
        w = np.zeros((n, 3)) if angular_velocities is None else _rows(angular_velocities, "angular_velocities", n)
        mi = self._material_index(material)
        first = self.n_particles
        for k in range(n):
            self._new["shape"].append(rows[k].copy())
            self._new["x"].append(pos[k])
            self._new["qs"].append(qs[k])
            self._new["v"].append(v[k])
            self._new["w"].append(w[k])
            self._new["mat"].append(mi)
        self._dirty = True
        return np.arange(first, first + n)

    def _static_properties(self, rows, mats):
        """Mass, principal moments, principal->shape transform, bounding radius of new rows."""
        from morpho.mass import mass_properties_batch
        from morpho.transforms import matrix_to_quaternion

        n = len(rows)
        rho = np.array([self._materials[m].density for m in mats])
        sph = _is_sphere(rows)
        m = np.empty(n)
        inertia = np.empty((n, 3))
        qr = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        cen = np.zeros((n, 3))
        r = rows[:, 0]
        m[sph] = rho[sph] * 4.0 / 3.0 * np.pi * r[sph] ** 3
        inertia[sph] = (0.4 * m[sph] * r[sph] ** 2)[:, None]
        pse = ~sph
        if np.any(pse):
            mp = mass_properties_batch(rows[pse], rho[pse])
            m[pse] = mp["mass"]
            inertia[pse] = mp["principal_moments"]
            cen[pse] = mp["centroid"]
            qr[pse] = matrix_to_quaternion(mp["rotation"])
        rad = np.empty(n)
        rad[sph] = r[sph]
        if np.any(pse):
            from .contact import bounding_radius
            rad[pse] = bounding_radius(rows[pse], about=cen[pse])
        # principal-frame offset of the geometric centre: R^T (-c)
        offp = _rotate(_conj(qr), -cen)
        return m, inertia, qr, cen, offp, rad, sph

    # ------------------------------------------------------------------------------------------ walls
    def add_wall(self, point, normal, material=None, velocity=(0.0, 0.0, 0.0), area=None):
        """Add an infinite plane; returns its wall index.

        Parameters
        ----------
        point : (3,) float
            A point of the plane.
        normal : (3,) float
            Normal pointing from the wall into the domain (towards the particles); normalised.
        material : Material, optional
            Default :attr:`default_wall_material` (rigid, frictionless).
        velocity : (3,) float
            Prescribed wall velocity (m/s); a non-zero one puts the wall in motion mode ``"velocity"``, else it
            is ``"fixed"`` (:meth:`set_wall_motion` changes it).
        area : float, optional
            Area (m^2) over which the wall carries its stress (:attr:`walls`, :class:`dem.updaters.WallServo`).
            Without it a plane of :meth:`add_box` uses its current face area, any other plane reports NaN.
        """
        self._refuse_walls_with_cell()
        if area is not None:
            if isinstance(area, bool) or not isinstance(area, (int, float, np.integer, np.floating)) or not (
                    math.isfinite(area) and area > 0):
                raise ValueError(f"area must be a finite number > 0, got {area!r}")
        p = _vec(point, "point")
        nrm = _vec(normal, "normal")
        big = np.max(np.abs(nrm))
        if big > 1e150 or 0 < big < 1e-150:     # |n|^2 would overflow or underflow: the direction is what counts
            nrm = nrm / big
        ln = np.linalg.norm(nrm)
        if ln == 0:
            raise ValueError("normal must be non-zero")
        mi = self._material_index(material, wall=True)
        self._sync_walls_from_engine()
        self._planes["p"] = np.vstack([self._planes["p"], p])
        self._planes["n"] = np.vstack([self._planes["n"], nrm / ln])
        v = _vec(velocity, "velocity")
        self._planes["v"] = np.vstack([self._planes["v"], v])
        self._planes["mat"] = np.append(self._planes["mat"], np.int32(mi)).astype(np.int32)
        mode = MOTION_MODES["velocity" if np.any(v != 0.0) else "fixed"]
        self._planes["mode"] = np.append(self._planes["mode"], np.int32(mode)).astype(np.int32)
        self._planes["mpar"] = np.vstack([self._planes["mpar"], np.zeros(MPAR_WIDTH)])
        self._planes["area"] = np.append(self._planes["area"], math.nan if area is None else float(area))
        self._dirty = True
        return len(self._planes["p"]) - 1

    def add_box(self, lo, hi, material=None, open_top=False):
        """Six inward-facing planes of the axis-aligned box ``[lo, hi]`` (the top one omitted when ``open_top``);
        returns the wall indices ``[lo_x, hi_x, lo_y, hi_y, lo_z(, hi_z)]``.

        The planes are recorded as one box (:attr:`walls` ``.boxes``): each face reports its stress over its current
        area from the positions of the four other side walls (the side faces of an open box have no height: NaN),
        and :class:`dem.updaters.WallServo` / :class:`dem.updaters.StrainRate` take the box per axis."""
        lo = _vec(lo, "lo")
        hi = _vec(hi, "hi")
        if np.any(hi <= lo):
            raise ValueError("box hi must exceed lo in every coordinate")
        out = []
        for a in range(3):
            nrm = np.zeros(3)
            nrm[a] = 1.0
            out.append(self.add_wall(lo, nrm, material))
            if a == 2 and open_top:
                continue
            out.append(self.add_wall(hi, -nrm, material))
        self._boxes.append(list(out) + ([-1] if open_top else []))
        return out

    def add_mesh(self, mesh, material=None, velocity=(0.0, 0.0, 0.0)):
        """Add a triangle-mesh boundary (an STL path, a trimesh.Trimesh or ``(vertices, faces)``); returns its
        mesh index. Triangles are two-sided."""
        self._refuse_walls_with_cell()
        if isinstance(mesh, (str, os.PathLike)):
            import trimesh
            loaded = trimesh.load(os.fspath(mesh), force="mesh")
            verts, faces = np.asarray(loaded.vertices, float), np.asarray(loaded.faces, np.int64)
        elif hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
            verts, faces = np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
        else:
            try:
                verts, faces = mesh
            except (TypeError, ValueError):
                raise TypeError("mesh must be an STL path, a trimesh.Trimesh or (vertices, faces)") from None
            verts, faces = np.asarray(verts, float), np.asarray(faces, np.int64)
        if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise ValueError("mesh needs vertices (n, 3) and at least one triangle face (m, 3)")
        if faces.min() < 0 or faces.max() >= len(verts):
            raise ValueError("mesh faces index missing vertices")
        tri = verts[faces].reshape(-1, 9)
        area = np.linalg.norm(np.cross(tri[:, 3:6] - tri[:, :3], tri[:, 6:] - tri[:, :3]), axis=1)
        if np.any(area <= 0):
            raise ValueError("mesh contains degenerate (zero-area) triangles")
        mi = self._material_index(material, wall=True)
        self._sync_walls_from_engine()
        v = _vec(velocity, "velocity")
        start = len(self._tris["tri"])
        self._tris["tri"] = np.vstack([self._tris["tri"], tri])
        self._tris["v"] = np.vstack([self._tris["v"], np.tile(v, (len(tri), 1))])
        self._tris["mat"] = np.append(self._tris["mat"], np.full(len(tri), mi, np.int32)).astype(np.int32)
        mode = MOTION_MODES["velocity" if np.any(v != 0.0) else "fixed"]
        self._tris["mode"] = np.append(self._tris["mode"], np.full(len(tri), mode, np.int32)).astype(np.int32)
        self._tris["mpar"] = np.vstack([self._tris["mpar"], np.zeros((len(tri), MPAR_WIDTH))])
        self._mesh_ranges.append((start, start + len(tri)))
        self._dirty = True
        return len(self._mesh_ranges) - 1

    def _refuse_walls_with_cell(self):
        if self._cell is not None:
            raise ValueError("walls cannot be combined with a periodic cell (the cell replaces the boundaries)")

    def set_wall_velocity(self, wall, velocity):
        """Prescribe the velocity (3,) of plane ``wall`` (motion mode ``"velocity"``)."""
        self.set_wall_motion(int(wall), "velocity", velocity=velocity)

    def set_mesh_velocity(self, mesh, velocity):
        """Prescribe the velocity (3,) of triangle mesh ``mesh`` (all its facets; motion mode ``"velocity"``)."""
        self.set_wall_motion(self.walls.mesh(mesh), "velocity", velocity=velocity)

    def _resolve_wall(self, wall):
        """(kind, index) of a plane index or a :class:`dem.walls.Wall` view of this simulation."""
        if isinstance(wall, Wall):
            if wall._sim is not self:
                raise ValueError("the wall belongs to another simulation")
            return wall.kind, wall.index
        if isinstance(wall, bool) or not isinstance(wall, (int, np.integer)):
            raise TypeError(f"wall must be a plane index or a dem.walls.Wall (Simulation.walls), got "
                            f"{type(wall).__name__}")
        if not 0 <= int(wall) < self.n_walls:
            raise IndexError(f"plane index {int(wall)} out of range for {self.n_walls} planes")
        return "plane", int(wall)

    def set_wall_motion(self, wall, mode, velocity=None, **params):
        """Set the motion mode of a wall.

        Parameters
        ----------
        wall : int or dem.walls.Wall
            A plane index (:meth:`add_wall`, :meth:`add_box`) or a view from :attr:`walls` (``walls.mesh(j)``
            for a mesh: its facets move as one group).
        mode : str
            A mode of :data:`dem.walls.MOTION_MODES`: ``"fixed"`` (never moves), ``"velocity"`` (moves with the
            prescribed ``velocity``), ``"driven"`` (planes only: velocity written by a compiled updater,
            :meth:`add_updater`; ``velocity`` is its initial value, default zero); modes with parameters
            (:data:`dem.walls.MOTION_PARAMS`) take them as keywords.
        velocity : (3,) float, optional
            Required for ``"velocity"``.
        """
        kind, idx = self._resolve_wall(wall)
        mid = motion_id(mode)
        row = pack_motion_params(mode, params)
        if mode == "velocity":
            if velocity is None:
                raise TypeError("motion mode 'velocity' needs velocity=(vx, vy, vz)")
            v = _vec(velocity, "velocity")
        elif mode == "driven":
            if kind != "plane":
                raise ValueError("only planes can be driven by an updater (a mesh has no single normal)")
            v = np.zeros(3) if velocity is None else _vec(velocity, "velocity")
        else:
            if velocity is not None:
                raise TypeError(f"motion mode {mode!r} takes no velocity")
            v = np.zeros(3)
        if kind == "plane" and idx in self._driven_by and mode != "driven":
            raise ValueError(f"plane {idx} is driven by {self._driven_by[idx]!r}; it cannot take the mode {mode!r}")
        self._sync_walls_from_engine()
        if kind == "plane":
            store, sl, prefix, off = self._planes, slice(idx, idx + 1), "pl_v", 0
        else:
            a, b = self._mesh_ranges[idx]
            store, sl, prefix, off = self._tris, slice(a, b), "tri_v", self.n_walls
        store["v"][sl] = v
        store["mode"][sl] = mid
        store["mpar"][sl] = row
        if self._engine is not None:
            arr = self._engine.arrays
            if sl.stop <= len(arr[prefix]):
                npl = len(arr["pl_v"])
                rows = slice(sl.start + (npl if kind == "mesh" else 0), sl.stop + (npl if kind == "mesh" else 0))
                arr["wall_v"][rows] = v
                arr["wall_mode"][rows] = mid
                arr["wall_mpar"][rows] = row

    @property
    def walls(self):
        """dem.walls.WallSet: views of every wall (planes, then meshes) with ``mode``, ``velocity``, ``force``,
        ``moment(about)``, ``area`` and ``stress``."""
        return WallSet(self)

    def _wall_rows(self, kind, index):
        """Rows of the wall table (planes first, then facets) of a plane or a mesh."""
        if kind == "plane":
            return slice(index, index + 1)
        a, b = self._mesh_ranges[index]
        return slice(self.n_walls + a, self.n_walls + b)

    def _wall_array(self, key, engine=False):
        """The wall-table column ``key`` (``mode``, ``v``, ``mpar``, ``F``, ``M``, ``geo``) of the current state."""
        if engine:
            self._ensure_engine()
        if self._engine is not None and not self._dirty:
            return self._engine.arrays["wall_" + key]
        self._sync_walls_from_engine()
        if key == "geo":
            npl, nt = self.n_walls, len(self._tris["tri"])
            geo = np.zeros((npl + nt, 12))
            geo[:npl, 0:3] = self._planes["p"]
            geo[:npl, 3:6] = self._planes["n"]
            geo[npl:, 0:9] = self._tris["tri"]
            return geo
        if key in ("F", "M"):
            return np.vstack([self._planes.get(key, np.zeros((self.n_walls, 3))),
                              self._tris.get(key, np.zeros((len(self._tris["tri"]), 3)))])
        return np.concatenate([self._planes[key], self._tris[key]])

    def _box_of(self, i):
        for box in self._boxes:
            if i in box:
                return box
        return None

    def _area_walls(self, i):
        """The four planes [lo_b, hi_b, lo_c, hi_c] bounding the face of plane ``i`` in its box, or None."""
        box = self._box_of(i)
        if box is None:
            return None
        axis = box.index(i) // 2
        out = []
        for b in range(3):
            if b != axis:
                out += [box[2 * b], box[2 * b + 1]]
        return None if -1 in out else out

    def _wall_area(self, kind, index):
        if kind == "mesh":
            a, b = self._mesh_ranges[index]
            t = self._tris["tri"][a:b]
            return float(0.5 * np.sum(np.linalg.norm(np.cross(t[:, 3:6] - t[:, :3], t[:, 6:] - t[:, :3]),
                                                     axis=1)))
        area = float(self._planes["area"][index])
        if math.isfinite(area):
            return area
        aw = self._area_walls(index)
        if aw is None:
            return math.nan
        p = self.wall_points
        n = self._planes["n"]
        lb = float((p[aw[1]] - p[aw[0]]) @ n[aw[0]])
        lc = float((p[aw[3]] - p[aw[2]]) @ n[aw[2]])
        return lb * lc

    # ------------------------------------------------------------------------------------------ updaters
    def add_updater(self, updater):
        """Register a compiled updater (:mod:`dem.updaters`); returns it.

        Updaters run inside the compiled step loop (no Python per step), at the start of every step whose
        trigger fires, in the order they were added (see :mod:`dem.updaters`). They are kept across engine
        rebuilds and in checkpoints. The walls an updater drives are put in motion mode ``"driven"``.
        """
        from .updaters import Updater

        if not isinstance(updater, Updater):
            raise TypeError(f"add_updater needs a dem.updaters updater, got {type(updater).__name__}")
        if updater._sim is not None:
            raise ValueError(f"{updater!r} is already registered with a simulation")
        rows = updater._compile(self)
        for w in updater._driven_walls():
            if w in self._driven_by:
                raise ValueError(f"plane {w} is already driven by {self._driven_by[w]!r}")
        for w in updater._driven_walls():
            self.set_wall_motion(w, "driven")
            self._driven_by[w] = updater
        start = 0 if self._upd is None else len(self._upd["kind"])
        updater._sim = self
        updater._rows = (start, start + len(rows["kind"]))
        self._updaters.append(updater)
        if self._upd is None:
            self._upd = rows
        else:
            self._upd = {k: np.ascontiguousarray(np.concatenate([self._upd[k], rows[k]])) for k in self._upd}
        if self._engine is not None:
            self._engine.set_updaters(self._upd)
        return updater

    @property
    def updaters(self):
        """list: the registered compiled updaters, in firing order."""
        return list(self._updaters)

    def _sync_walls_from_engine(self):
        """Copy the moving wall state (positions, forces, displacements) of the engine's rows back; rows added
        since the engine was built are kept, with zero force and displacement."""
        if self._engine is None:
            return
        arr = self._engine.arrays
        for store, geo, prefix in ((self._planes, "p", "pl_"), (self._tris, "tri", "tri_")):
            built = arr["pl_p" if geo == "p" else "tri"]
            total = len(store[geo])
            store[geo] = np.vstack([built, store[geo][len(built):]])
            for key in ("F", "disp"):
                got = arr[prefix + key]
                store[key] = np.vstack([got, np.zeros((total - len(got), 3))])
            # velocities written by updaters (driven walls) and the moments; rows added since keep their own
            npl = len(arr["pl_p"])
            rows = slice(0, npl) if geo == "p" else slice(npl, len(arr["wall_v"]))
            got = arr["wall_v"][rows]
            store["v"] = np.vstack([got, store["v"][len(got):]])
            got = arr["wall_M"][rows]
            store["M"] = np.vstack([got, np.zeros((total - len(got), 3))])

    @property
    def n_walls(self):
        """int: number of planes."""
        return len(self._planes["p"])

    @property
    def wall_points(self):
        """(W, 3): current points of the planes (they move with their velocity), including planes added since the
        last step."""
        if self._engine is not None and not self._dirty:
            return self._engine.arrays["pl_p"].copy()
        self._sync_walls_from_engine()
        return self._planes["p"].copy()

    @property
    def wall_normals(self):
        """(W, 3): unit plane normals (into the domain)."""
        return self._planes["n"].copy()

    @property
    def wall_forces(self):
        """(W, 3): force exerted by the particles on each plane at the last force evaluation."""
        self._ensure_engine()
        return self._engine.arrays["pl_F"].copy()

    @property
    def mesh_forces(self):
        """(M, 3): force exerted by the particles on each triangle mesh."""
        self._ensure_engine()
        f = self._engine.arrays["tri_F"]
        return np.array([f[a:b].sum(axis=0) for a, b in self._mesh_ranges]).reshape(-1, 3)

    # ------------------------------------------------------------------------------------------ engine
    @property
    def threads(self):
        """int: threads of the parallel stages; may be changed at any time (the results do not depend on it, bit
        for bit)."""
        return self._threads

    @threads.setter
    def threads(self, value):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise TypeError(f"threads must be an integer, got {value!r}")
        if int(value) < 1:
            raise ValueError("threads must be >= 1")
        self._threads = int(value)
        if getattr(self, "_engine", None) is not None:
            self._engine.set_threads(self._threads)

    @property
    def reuse(self):
        """True, False or a sorted tuple of ``"certificates"``, ``"gaps"``, ``"searches"``: the proofs reused across
        steps (see the class docstring). Setting it takes effect at the next step (the engine is rebuilt from the
        current state)."""
        return self._reuse

    @reuse.setter
    def reuse(self, value):
        value = _normalise_reuse(value)
        if value != self._reuse:
            self._reuse = value
            self._dirty = True

    def _config(self):
        friction = any(m.friction > 0 for m in self._materials)
        skin = self.skin
        if skin is None:
            rad = self._p["rad"] if self._p is not None and len(self._p["rad"]) else np.array([1.0])
            skin = 0.3 * float(np.median(rad))
        rolling = any(m.rolling_friction > 0 for m in self._materials)
        return {"model": _MODELS[self.contact_model], "friction": int(friction), "local_damping": self.damping,
                "rolling": rolling_id(self.rolling_model) if rolling else 0,
                "threads": self.threads, "twist": int(self.twist), "dt": self.dt, "skin": skin,
                "gravity": self.gravity, "tolerances": self.tolerances, "prefilter": int(self.prefilter),
                "reuse": _reuse_flags(self.reuse), **self._cell_config(), **self._domain_config()}

    # ------------------------------------------------------------------------------------------ declared domain
    @property
    def domain(self):
        """(2, 3) float or None: the declared domain ``(lo, hi)`` (see the class docstring); setting it (or
        ``None``) clears the flags of :meth:`domain_report`."""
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
        if getattr(self, "_domain", None) is None:
            return {}
        n = 0 if self._p is None else len(self._p["x"])
        left = self._domain_left
        if left is None or len(left) != n:
            new = np.zeros(n, np.int32)
            if left is not None:
                m = min(n, len(left))
                new[:m] = left[:m]
            self._domain_left = left = new
        return {"domain": self._domain.copy(), "domain_left": left}

    def domain_report(self):
        """Grains that left the declared domain.

        Returns
        -------
        dict or None
            None without a domain; else ``lo``, ``hi`` (lists), ``left`` (number of grains found outside it at
            some point), ``left_indices`` (their indices, increasing) and ``outside_now`` (grains outside it now).
        """
        if self._domain is None:
            return None
        self._ensure_engine()
        left = self._domain_left
        x = self._engine.arrays["x"]
        now = ~np.all((x >= self._domain[0]) & (x <= self._domain[1]), axis=1)
        idx = np.flatnonzero(left) if left is not None else np.zeros(0, int)
        return {"lo": self._domain[0].tolist(), "hi": self._domain[1].tolist(), "left": int(len(idx)),
                "left_indices": [int(i) for i in idx], "outside_now": int(np.count_nonzero(now))}

    def _report_domain(self):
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

    # ------------------------------------------------------------------------------------------ periodic cell
    def _cell_config(self):
        """Engine config of the periodic cell (dem/cell.py); the proofs reused across steps are off while the cell
        deforms (the images move with the cell, not with the particle motion bounds)."""
        if self._cell is None:
            return {}
        cfg = self._cell.to_config()
        if self._cell_href is not None:
            cfg["cell_href"] = self._cell_href.copy()
        if np.any(self._cell.velocity_gradient != 0) or getattr(self, "_cell_strain", False):
            cfg["reuse"] = 0
        return cfg

    def _sync_cell_from_engine(self):
        if self._cell is not None and self._engine is not None:
            st = self._engine.cell_state()
            self._cell.matrix = st["matrix"]
            self._cell_href = st["href"]
            # (a compiled CellStrainRate updater sets the gradient inside the run; a gradient set by
            # set_velocity_gradient since the engine was built wins)
            if not getattr(self, "_cell_L_pending", False):
                self._cell.velocity_gradient = st["velocity_gradient"]

    @property
    def cell(self):
        """dem.PeriodicCell or None: the current periodic cell (a copy: matrix deformed by the run, origin,
        velocity gradient)."""
        if self._cell is None:
            return None
        from .cell import PeriodicCell
        self._sync_cell_from_engine()
        return PeriodicCell.from_matrix(self._cell.matrix, self._cell.origin, self._cell.velocity_gradient)

    def set_velocity_gradient(self, velocity_gradient, affine_velocities=True):
        """Prescribe the velocity gradient L (3, 3) of the periodic cell from the next step on.

        Parameters
        ----------
        velocity_gradient : (3, 3) float
        affine_velocities : bool
            Add ``(L_new - L_old)(x - origin)`` to the particle velocities (YADE's jump of the mean field), so that
            the velocity fluctuations are unchanged; ``False`` keeps the velocities.
        """
        from .cell import _matrix
        if self._cell is None:
            raise ValueError("set_velocity_gradient needs a periodic cell (Simulation(cell=dem.PeriodicCell(...)))")
        L = _matrix(velocity_gradient, "velocity_gradient")
        eng = self._ensure_engine()
        self._sync_cell_from_engine()
        if affine_velocities:
            dL = L - self._cell.velocity_gradient
            eng.arrays["v"][...] += (eng.arrays["x"] - self._cell.origin) @ dL.T
            eng.invalidate_forces()
        self._cell.velocity_gradient = L
        self._cell_L_pending = True
        self._dirty = True

    def _ensure_engine(self):
        if self._engine is not None and not self._dirty:
            return self._engine
        from . import _engine

        old_list = None
        if self._engine is not None:
            arr = self._engine.arrays
            for k in ("x", "v", "L", "q", "F", "T"):
                self._p[k] = arr[k].copy()
            self._sync_grown_particles()
            self._scalars.update({k: v for k, v in self._engine.scalars().items()
                                  if k in ("time", "step", "dissipated", "wall_work", "nbuild")})
            self._sync_walls_from_engine()
            self._sync_cell_from_engine()
            old_list = self._engine.export_list()
        if self._new["x"]:
            rows = np.array(self._new["shape"])
            mats = np.array(self._new["mat"], dtype=np.int32)
            m, inertia, qr, cen, offp, rad, sph = self._static_properties(rows, mats)
            qs = np.array(self._new["qs"])
            qp = _qmul(qs, qr)
            w = np.array(self._new["w"])
            # world angular momentum L = R(qp) I R(qp)^T w
            wb = _rotate(_conj(qp), w)
            L = _rotate(qp, wb * inertia)
            x = np.array(self._new["x"])
            new = {"x": x, "v": np.array(self._new["v"]), "L": L, "q": qp, "F": np.zeros_like(x),
                   "T": np.zeros_like(x), "m": m, "I": inertia, "shape": rows, "offp": offp,
                   "qrt": _conj(qr), "rad": rad, "sph": sph.astype(np.int32), "mat": mats, "centroid": cen,
                   "xref": x.copy()}
            if self._p is None:
                self._p = new
            else:
                for k in new:
                    self._p[k] = np.concatenate([self._p[k], new[k]])
            self._new = {"shape": [], "x": [], "qs": [], "v": [], "w": [], "mat": []}
        if self._p is None:
            raise ValueError("the simulation has no particles")
        if self._cell is not None:
            from .cell import check_cell
            if len(self._planes["p"]) + len(self._tris["tri"]):
                raise ValueError("walls cannot be combined with a periodic cell")
            check_cell(self._cell.matrix, float(np.max(self._p["rad"])), self._config()["skin"])
        if old_list is not None:
            self._p["xref"] = np.concatenate([old_list["xref"], self._p["x"][len(old_list["xref"]):]])
        tables = pair_tables(self._materials, self.contact_model)
        cfg = self._config()
        cfg.update({"time": self._scalars["time"], "step": self._scalars["step"],
                    "dissipated": self._scalars["dissipated"], "wall_work": self._scalars["wall_work"],
                    "nbuild": self._scalars["nbuild"], "forces_valid": 0})
        self._check_dt(tables)
        eng = _engine.Engine(self._p, tables, self._planes, self._tris, cfg)
        if old_list is not None:
            # keep the candidate list and its history; structure changed, so rebuild at the next evaluation
            npl_old, ntri_old = len(old_list["pl_disp"]), len(old_list["tri_disp"])
            old_list["xref"] = self._p["xref"]
            old_list["pl_disp"] = np.concatenate([old_list["pl_disp"], np.zeros((self.n_walls - npl_old, 3))])
            old_list["tri_disp"] = np.concatenate([old_list["tri_disp"],
                                                   np.zeros((len(self._tris["tri"]) - ntri_old, 3))])
            eng.import_list(old_list)
            eng.request_rebuild()
        if self._upd is not None:
            eng.set_updaters(self._upd)
        self._engine = eng
        self._cell_L_pending = False
        self._dirty = False
        return eng

    def _sync_grown_particles(self):
        """Copy the per-grain sizes the compiled radius growth changes (shape, bounding radius, offset, mass,
        moments) back from the engine, and the centroids with them."""
        if self._engine is None or not any(u._grows for u in self._updaters):
            return
        arr = self._engine.arrays
        for k in ("shape", "rad", "offp", "m", "I"):
            self._p[k] = arr[k].copy()
        self._p["centroid"] = _rotate(_conj(self._p["qrt"]), -self._p["offp"])

    def _check_dt(self, tables):
        """Estimate the critical step of the built state (:meth:`critical_time_step`) and warn above
        :attr:`DT_WARN_FRACTION` of it; :meth:`run` refuses above :attr:`DT_REFUSE_FRACTION`."""
        self._dt_estimate = est = self._critical_step(tables)
        if est is None:
            return
        if est["margin"] > self.DT_WARN_FRACTION:
            logger.warning("dt = %.3g s is %.3g x the estimated critical time step %.3g s (%s law, %s); the "
                           "contacts may be unstable (use dt <= %.2g x critical)", self.dt, est["margin"],
                           est["dt_critical"], self.contact_model, est["basis"], self.DT_WARN_FRACTION)

    def _critical_step(self, tables):
        if self._p is None or not len(self._p["m"]):
            return None
        p = self._p
        mats = np.unique(p["mat"])
        wall_mats = np.unique(np.concatenate([self._planes["mat"], self._tris["mat"]])).astype(np.int64)
        has_walls = len(self._planes["p"]) + len(self._tris["tri"]) > 0
        pairs = [(a, b) for a in mats for b in mats] if len(p["m"]) > 1 else []
        if has_walls:
            pairs += [(a, b) for a in mats for b in wall_mats]
        if not pairs:
            return None
        pa, pb = np.array(pairs).T
        friction = bool(np.any(tables["mu"][pa, pb] > 0.0))
        m = p["m"]
        rot = self._point_mobility(p, normal_only=not friction)
        rot = np.where(p["sph"].astype(bool) & (not friction), 0.0, rot)
        mc = 1.0 / (1.0 / m + rot)
        # two of the lightest grains against each other (or one against a wall)
        meff = 0.5 * float(np.min(mc)) if len(p["m"]) > 1 else float(np.min(mc))
        out = {"model": self.contact_model, "dt": self.dt, "effective_mass": meff}
        # the normal law's own rule (dem.laws: Law.critical_step, e.g. dem._critical.critical_linear)
        rule = hook(normal_law(self.contact_model).critical_step)
        got = rule(CriticalContext(tables, pa, pb, friction, meff, p, (self._planes["v"], self._tris["v"]),
                                   self.gravity, tuple(self._materials)))
        if got is None:
            return None
        out.update(got)
        out["margin"] = self.dt / out["dt_critical"]
        return out

    @staticmethod
    def _point_mobility(p, normal_only=False, n_dirs=326):
        """(N,) rotational part of the mobility of a surface point (its acceleration per unit force, less 1/m).

        For spheres ``r^2 / I`` (the tangential worst case; 0 along the normal). For PSEs the maximum over the
        support points ``x`` of a fixed set of ``n_dirs`` outward normals ``n`` (the 26 axis, edge and corner
        directions of the principal frame and a Fibonacci lattice) of the largest eigenvalue of
        ``[x]x^T I^-1 [x]x`` (any force direction: friction), or of ``(x cross n)^T I^-1 (x cross n)`` with
        ``normal_only`` (normal forces only: frictionless contacts), ``x`` about the mass centre. Computed once per
        distinct shape row (it is a property of the shape: m/I does not depend on the density).
        """
        from morpho.geometry import support
        from morpho.transforms import quaternion_to_matrix

        out = p["rad"] ** 2 / np.min(p["I"], axis=1)
        pse = np.nonzero(~p["sph"].astype(bool))[0]
        if not len(pse):
            return out
        k = np.arange(n_dirs - 26) + 0.5
        phi = np.arccos(1.0 - 2.0 * k / len(k))
        th = np.pi * (1.0 + 5.0 ** 0.5) * k
        grid = np.array([(i, j, l) for i in (-1, 0, 1) for j in (-1, 0, 1) for l in (-1, 0, 1)
                         if (i, j, l) != (0, 0, 0)], dtype=np.float64)
        dirs = np.concatenate([grid / np.linalg.norm(grid, axis=1, keepdims=True),
                               np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)])
        rows, first, inverse = np.unique(p["shape"][pse], axis=0, return_index=True, return_inverse=True)
        geo = np.empty(len(rows))
        nd = len(dirs)
        for start in range(0, len(rows), 256):
            sel = np.arange(start, min(start + 256, len(rows)))
            idx = pse[first[sel]]
            # principal frame -> shape frame: v_shape = R v_principal (R of the quaternion conj(qrt))
            qr = _conj(p["qrt"][idx])
            R = np.stack([_rotate(qr, np.eye(3)[c][None, :].repeat(len(idx), 0)) for c in range(3)], axis=2)
            n_shape = np.einsum("uij,dj->udi", R, dirs).reshape(-1, 3)
            r = np.repeat(rows[sel], nd, axis=0)
            x = support(n_shape, r[:, :6], r[:, 6], r[:, 7]).reshape(len(sel), nd, 3) - p["centroid"][idx][:, None]
            x = np.einsum("udi,uij->udj", x, R)
            w = p["m"][idx][:, None] / p["I"][idx]       # m / I_k, principal frame
            if normal_only:
                t = np.cross(x, dirs[None, :, :])
                geo[sel] = np.max(np.einsum("udk,uk,udk->ud", t, w, t), axis=1)
            else:
                z = np.zeros(x.shape[:2])
                cx = np.stack([np.stack([z, -x[..., 2], x[..., 1]], -1), np.stack([x[..., 2], z, -x[..., 0]], -1),
                               np.stack([-x[..., 1], x[..., 0], z], -1)], -2)
                geo[sel] = np.max(np.linalg.eigvalsh(np.einsum("udji,uj,udjk->udik", cx, w, cx)), axis=(1, 2))
        out = out.copy()
        out[pse] = geo[np.asarray(inverse).ravel()] / p["m"][pse]
        return out

    def critical_time_step(self):
        """Estimated critical time step of the current state and the stability margin ``dt / dt_critical``.

        The estimate is the velocity-Verlet stability limit ``2 / omega`` of the stiffest contact between two
        of the lightest grains (one grain against a wall when there is a single grain), with the contact mass
        ``m_c = (1/m + mu_rot)^-1`` of each grain: ``mu_rot`` is the largest rotational mobility of a surface point
        (acceleration per unit force through the rotation), along the normal for frictionless contacts and in any
        direction with friction (0 and ``r^2/I`` for spheres; sampled over 326 normals for PSEs), and
        ``m_eff = min(m_c) / 2`` for a pair of grains:

        * linear law: ``2 sqrt(m_eff / k_max) (sqrt(1 + xi^2) - xi)`` with ``k_max`` the largest ``kn`` (and ``kt``
          with friction) of the material pairs in use and ``xi`` the largest damping ratio;
        * Hertz-Mindlin: ``2 sqrt(m_eff / k(d))`` with the tangent stiffness ``k(d) = 2 E* sqrt(R* d)`` (and the
          Mindlin ``8 G* sqrt(R* d)`` with friction) at a characteristic overlap ``d``: the larger of the maximum
          overlap of an elastic impact at the speed scale (twice the fastest grain plus the fastest wall, or the
          fall over the packing height) and the static overlap under the heaviest grain's weight; ``R*`` is the
          largest radius the law can use. The Rayleigh time step ``pi R sqrt(rho/G) / (0.1631 nu + 0.8766)``
          (Li, Xu & Thornton 2005; Thornton 2015) of the smallest grain is reported too, and used when there is
          no speed scale.

        :meth:`run` warns above :attr:`DT_WARN_FRACTION` of it and refuses (ValueError) above
        :attr:`DT_REFUSE_FRACTION` unless the simulation was created with ``allow_unstable_dt=True``.

        Returns
        -------
        dict or None
            ``dt``, ``dt_critical``, ``margin`` (= dt / dt_critical), ``basis``, ``stiffness``, ``effective_mass``
            (and for Hertz ``characteristic_overlap``, ``impact_speed``, ``rayleigh_time_step``); None without
            any possible contact (a single grain and no walls, or no stiffness).
        """
        self._ensure_engine()
        if self._engine is not None:
            arr = self._engine.arrays
            for k in ("x", "v", "L"):
                self._p[k] = arr[k].copy()
        est = self._critical_step(pair_tables(self._materials, self.contact_model))
        return None if est is None else dict(est)

    # ------------------------------------------------------------------------------------------ start state
    @property
    def start_report(self):
        """dict: what the first :meth:`run` checked: ``"time_step"`` (:meth:`critical_time_step` at the start) and
        ``"overlaps"`` (:meth:`check_overlaps` at the start); both None before the first run (or after a
        checkpoint restart)."""
        return {"time_step": None if self._start_dt is None else dict(self._start_dt),
                "overlaps": None if self._start_overlap is None else dict(self._start_overlap)}

    def check_overlaps(self):
        """Largest particle-particle and particle-wall overlaps of the current state, relative to the smaller
        half-axis (radius) of the grains involved.

        Returns
        -------
        dict
            ``max_relative`` (float, 0 without contacts), ``max_overlap`` (m), ``kind`` ("particle", "plane" or
            "triangle"), ``i`` and ``j`` (the worst pair: particle index and partner index), ``n_contacts``, and
            ``particle_particle`` / ``particle_wall``: the same fields for the worst pair of each kind (None when
            there is none).
        """
        eng = self._ensure_engine()
        eng.prepare()
        c = eng.get_contacts(True)
        out = {"max_relative": 0.0, "max_overlap": 0.0, "kind": None, "i": None, "j": None,
               "n_contacts": int(len(c["i"])), "particle_particle": None, "particle_wall": None}
        if not len(c["i"]):
            return out
        small = np.min(eng.arrays["shape"][:, :6], axis=1)
        scale = small[c["i"]].copy()
        pair = c["kind"] == 0
        scale[pair] = np.minimum(scale[pair], small[c["j"][pair]])
        rel = c["overlap"] / scale
        k = int(np.argmax(rel))
        out.update(max_relative=float(rel[k]), max_overlap=float(c["overlap"][k]), kind=KIND_NAMES[c["kind"][k]],
                   i=int(c["i"][k]), j=int(c["j"][k]))
        for name, sel in (("particle_particle", pair), ("particle_wall", ~pair)):
            if np.any(sel):
                idx = np.nonzero(sel)[0]
                m = int(idx[np.argmax(rel[idx])])
                out[name] = {"max_relative": float(rel[m]), "max_overlap": float(c["overlap"][m]),
                             "kind": KIND_NAMES[c["kind"][m]], "i": int(c["i"][m]), "j": int(c["j"][m])}
            else:
                out[name] = None
        return out

    def _check_start(self):
        ov = self.check_overlaps()
        self._start_overlap = ov
        if ov["max_relative"] > self.OVERLAP_WARNING:
            partner = "particle %d" % ov["j"] if ov["kind"] == "particle" else "%s %d" % (ov["kind"], ov["j"])
            logger.warning("the start state overlaps: particle %d and %s by %.3g m (%.3g x the smaller half-axis); "
                           "the contact forces will push them apart violently. Simulation.relax_overlaps() removes "
                           "the overlaps before the run", ov["i"], partner, ov["max_overlap"], ov["max_relative"])
        return ov

    def relax_overlaps(self, max_steps=1000, tol=1e-3, max_move=0.05):
        """Remove initial overlaps by capped, damped displacements (no dynamics), then zero the velocities.

        Each iteration evaluates the contacts of the current state (the engine's narrow phase) and moves every
        grain by the sum over its contacts of the overlap along the contact normal (half of it for a pair of
        grains, all of it against a wall), times 0.8 (under-relaxation), capped at ``max_move`` times its smaller
        half-axis. Orientations are kept. It stops when the largest overlap relative to the smaller half-axis of
        the grains involved is at most ``tol`` or after ``max_steps`` iterations. Velocities, angular momenta,
        tangential springs and the frozen Hertz radii are reset afterwards.

        Parameters
        ----------
        max_steps : int
            Iteration cap (>= 1).
        tol : float
            Target largest relative overlap (> 0).
        max_move : float
            Largest displacement per iteration, in smaller half-axes of the grain (> 0).

        Returns
        -------
        dict
            ``iterations``, ``converged`` (bool), ``initial`` and ``final`` (:meth:`check_overlaps` results) and
            ``max_displacement`` (m, largest total displacement of a grain).
        """
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        for name, val in (("tol", tol), ("max_move", max_move)):
            if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)) or not (
                    math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {val!r}")
        eng = self._ensure_engine()
        a = eng.arrays
        n = len(a["x"])
        small = np.min(a["shape"][:, :6], axis=1)
        x0 = a["x"].copy()
        initial = self.check_overlaps()
        current = initial
        it = 0
        while current["max_relative"] > tol and it < int(max_steps):
            c = eng.get_contacts(True)
            push = c["overlap"][:, None] * c["normal"]
            disp = np.zeros((n, 3))
            pair = c["kind"] == 0
            # i is pushed against the normal (the normal points from i to its partner), j along it
            np.add.at(disp, c["i"], np.where(pair[:, None], -0.5 * push, -push))
            np.add.at(disp, c["j"][pair], 0.5 * push[pair])
            disp *= 0.8
            cap = float(max_move) * small
            nrm = np.linalg.norm(disp, axis=1)
            over = nrm > cap
            disp[over] *= (cap[over] / nrm[over])[:, None]
            a["x"][...] = a["x"] + disp
            a["v"][...] = 0.0
            a["L"][...] = 0.0
            # teleported grains: drop the candidate list's motion proofs and rebuild it
            eng.request_rebuild()
            eng.refresh_geometry()
            eng.invalidate_forces()
            it += 1
            current = self.check_overlaps()
        lst = eng.export_list()
        lst["tangential_spring"][...] = 0.0
        lst["curvature_radius"][...] = 0.0
        eng.import_list(lst)
        eng.request_rebuild()
        a["v"][...] = 0.0
        a["L"][...] = 0.0
        eng.refresh_geometry()
        eng.invalidate_forces()
        final = self.check_overlaps()
        if final["max_relative"] > tol:
            logger.warning("relax_overlaps: %d iterations left a relative overlap of %.3g (> tol %.3g)", it,
                           final["max_relative"], tol)
        return {"iterations": it, "converged": bool(final["max_relative"] <= tol), "initial": initial,
                "final": final, "max_displacement": float(np.max(np.linalg.norm(a["x"] - x0, axis=1)))}

    @property
    def operations(self):
        """:class:`dem.operations.Operations`: writers, Python updaters and compiled updaters run by :meth:`run`."""
        return self._operations

    def run(self, steps, writers=(), progress=None):
        """Advance ``steps`` time steps, running the operations whose triggers fire.

        Parameters
        ----------
        steps : int
        writers : sequence
            Extra writers for this run, after those of :attr:`operations`: objects with a ``trigger``
            (:class:`dem.triggers.Trigger`) or an integer ``every`` (``Periodic(every)``: every step that is a
            multiple of ``every``) and a ``write(sim)`` method (optional ``start(sim)`` and ``close(sim)``); see
            :mod:`dem.writers`.
        progress : bool, optional
            Show a tqdm progress bar (default: when ``steps >= 20000``).

        Notes
        -----
        At every step where a trigger fires (the current step included, unless that operation already ran at it)
        the Python updaters of :attr:`operations` run first, then the writers. The compiled engine runs in one
        piece between such steps (up to the earliest :meth:`~dem.triggers.Trigger.next_step` of all triggers).
        """
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f"steps must be a non-negative integer, got {steps!r}")
        ops = self._operations
        writers = list(ops.writers) + [w for w in writers if not any(w is o for o in ops.writers)]
        for w in writers:
            if not callable(getattr(w, "write", None)):
                raise TypeError("writers need a write(sim) method and a 'trigger' or an integer 'every' >= 1")
        try:
            scheduled = [(u, operation_trigger(u), u.update) for u in ops.updaters]
            scheduled += [(w, operation_trigger(w), w.write) for w in writers]
        except TypeError as exc:
            raise TypeError(f"writers need a write(sim) method and a 'trigger' or an integer 'every' >= 1 ({exc})") \
                from None
        eng = self._ensure_engine()
        est = self._dt_estimate
        if est is not None and est["margin"] > self.DT_REFUSE_FRACTION and not self.allow_unstable_dt:
            raise ValueError(
                f"dt = {self.dt:.3g} s is {est['margin']:.3g} x the estimated critical time step "
                f"{est['dt_critical']:.3g} s of the {self.contact_model} law ({est['basis']}); the run would blow "
                f"up. Use dt <= {self.DT_WARN_FRACTION:g} x {est['dt_critical']:.3g} s, or allow_unstable_dt=True "
                f"(dem run --force-dt) to run anyway")
        for _, t, _ in scheduled:
            t.bind(self)
        eng.prepare()
        if not self._started and self.step == 0:
            self._check_start()
            self._start_dt = None if est is None else dict(est)
        self._started = True
        start = self.step
        end = start + int(steps)
        n_updaters = len(ops.updaters)
        for w in writers:
            if hasattr(w, "start"):
                w.start(self)
        bar = None
        if progress or (progress is None and steps >= 20000):
            from tqdm import tqdm
            bar = tqdm(total=int(steps), unit="step", leave=False, desc="dem")

        def fire(cur):
            # updaters first (they may change the state the writers record); each operation once per step
            changed = False
            time = self.time
            for k, (op, trig, call) in enumerate(scheduled):
                if getattr(op, "_last", None) != cur and trig(cur, time, self):
                    call(self)
                    op._last = cur
                    changed = changed or k < n_updaters
            return changed

        try:
            cur = start
            if fire(cur):
                eng = self._ensure_engine()
            chunk = max(1, min(5000, int(steps) // 100 if steps >= 100 else int(steps)))
            while cur < end:
                nxt = end
                for _, t, _ in scheduled:
                    n = t.next_step(cur, self.dt)
                    if n is not None and n < nxt:
                        nxt = n
                nxt = min(nxt, cur + chunk) if bar is not None else nxt
                eng.run(nxt - cur)
                if bar is not None:
                    bar.update(nxt - cur)
                cur = nxt
                if fire(cur):
                    eng = self._ensure_engine()
        finally:
            self._report_domain()
            if bar is not None:
                bar.close()
            for w in writers:
                if hasattr(w, "close"):
                    w.close(self)

    # ------------------------------------------------------------------------------------------ state
    def _arr(self, key):
        self._ensure_engine()
        return self._engine.arrays[key]

    @property
    def time(self):
        """float: simulated time (s)."""
        return self._engine.scalars()["time"] if self._engine is not None else self._scalars["time"]

    @property
    def step(self):
        """int: number of steps done."""
        return self._engine.scalars()["step"] if self._engine is not None else self._scalars["step"]

    @property
    def positions(self):
        """(N, 3): mass-centre positions (copy); with a periodic cell, wrapped into it."""
        x = self._arr("x").copy()
        if self._cell is not None:
            from .cell import wrap_positions
            self._sync_cell_from_engine()
            x = wrap_positions(x, self._cell.matrix, self._cell.origin)[0]
        return x

    @property
    def velocities(self):
        """(N, 3): mass-centre velocities (copy)."""
        return self._arr("v").copy()

    @property
    def angular_velocities(self):
        """(N, 3): world-frame angular velocities (copy)."""
        return self._arr("w").copy()

    @property
    def angular_momenta(self):
        """(N, 3): world-frame angular momenta about the mass centres (copy)."""
        return self._arr("L").copy()

    @property
    def quaternions(self):
        """(N, 4): orientations (w, x, y, z) of the **shape** frames (copy)."""
        return self._arr("qs").copy()

    @property
    def principal_quaternions(self):
        """(N, 4): orientations of the principal frames integrated by the engine (copy)."""
        return self._arr("q").copy()

    @property
    def geometric_centres(self):
        """(N, 3): world positions of the geometric centres (octant origins) (copy)."""
        return self._arr("xg").copy()

    @property
    def shapes(self):
        """(N, 8): shape rows (copy)."""
        return self._arr("shape").copy()

    @property
    def masses(self):
        """(N,): masses (kg)."""
        return self._arr("m").copy()

    @property
    def principal_moments(self):
        """(N, 3): principal moments of inertia (kg m^2)."""
        return self._arr("I").copy()

    @property
    def bounding_radii(self):
        """(N,): exact bounding radii about the mass centres."""
        return self._arr("rad").copy()

    @property
    def material_indices(self):
        """(N,) int: index into :attr:`materials` of each particle's material."""
        return self._arr("mat").astype(np.int64)

    @property
    def is_sphere(self):
        """(N,) bool."""
        return self._arr("sph").astype(bool)

    @property
    def forces(self):
        """(N, 3): total force at the last evaluation (gravity and local damping included)."""
        return self._arr("F").copy()

    @property
    def torques(self):
        """(N, 3): total torque at the last evaluation."""
        return self._arr("T").copy()

    def set_velocities(self, velocities=None, angular_velocities=None):
        """Overwrite velocities (N, 3) and/or world angular velocities (N, 3) of the built state."""
        eng = self._ensure_engine()
        n = len(eng.arrays["x"])
        if velocities is not None:
            eng.arrays["v"][...] = _rows(velocities, "velocities", n)
        if angular_velocities is not None:
            w = _rows(angular_velocities, "angular_velocities", n)
            qp = eng.arrays["q"]
            eng.arrays["L"][...] = _rotate(qp, _rotate(_conj(qp), w) * eng.arrays["I"])
        eng.refresh_geometry()
        eng.invalidate_forces()

    def contacts(self):
        """Active contacts at the last force evaluation.

        Returns
        -------
        dict of arrays (m = number of contacts)
            ``i`` (m,) particle index; ``j`` (m,) partner (particle, plane or triangle index by ``kind``);
            ``kind`` (m,) 0 particle, 1 plane, 2 triangle; ``force`` (m, 3) force exerted by ``i`` on its partner
            (normal + tangential); ``normal`` (m, 3) unit normal from ``i`` to the partner; ``point`` (m, 3) contact
            point; ``overlap`` (m,); ``normal_force`` (m,) signed normal force; ``tangential_spring`` (m, 3);
            ``elastic_energy`` (m,).
        """
        eng = self._ensure_engine()
        eng.prepare()
        d = eng.get_contacts(True)
        for k in ("active", "normal_cache", "have_cache"):
            d.pop(k)
        return d

    def coordination_numbers(self):
        """(N,) int: particle-particle contacts of each particle."""
        c = self.contacts()
        sel = c["kind"] == 0
        n = self.n_particles
        return (np.bincount(c["i"][sel], minlength=n) + np.bincount(c["j"][sel], minlength=n)).astype(int)

    def energies(self):
        """Energies of the current state (J).

        Returns
        -------
        dict
            ``kinetic_translational``, ``kinetic_rotational``, ``potential`` (``-sum m g.x``), ``elastic``
            (normal and tangential springs), ``dissipated`` (viscous, friction and local damping, cumulative),
            ``wall_work`` (work done on the grains by moving walls, cumulative) and ``total``
            (= the first five minus ``wall_work``; constant up to the integration error).
        """
        eng = self._ensure_engine()
        eng.prepare()
        a = eng.arrays
        et = 0.5 * float(np.sum(a["m"] * np.einsum("ij,ij->i", a["v"], a["v"])))
        er = 0.5 * float(np.sum(np.einsum("ij,ij->i", a["L"], a["w"])))
        ep = -float(np.sum(a["m"] * (a["x"] @ self.gravity)))
        ee = float(eng.elastic_energy())
        sc = eng.scalars()
        out = {"time": sc["time"], "step": sc["step"], "kinetic_translational": et, "kinetic_rotational": er,
               "potential": ep, "elastic": ee, "dissipated": sc["dissipated"], "wall_work": sc["wall_work"]}
        out["total"] = et + er + ep + ee + sc["dissipated"] - sc["wall_work"]
        return out

    def timings(self):
        """dict: cumulative wall time (s) in broad phase, contacts and integration, and the candidate count."""
        sc = self._ensure_engine().scalars()
        return {k: sc[k] for k in ("t_broad", "t_contact", "t_integrate", "n_candidates", "nbuild")}

    def reset_timings(self):
        """Zero the timers of :meth:`timings` and the counters of :meth:`stage_counts`."""
        self._ensure_engine().reset_timers()

    def stage_counts(self):
        """How the candidate pairs were decided since the last :meth:`reset_timings` (summed over force
        evaluations).

        Returns
        -------
        dict
            ``{"pair": {...}, "wall": {...}}`` with counts for ``bounding_sphere`` (rejected by the bounding
            spheres, or the plane distance for walls), ``obb`` (rejected by the oriented bounding boxes of the exact
            shape-frame boxes: 15-axis separating-axis test, box-plane for walls), ``direction_bound`` (rejected by
            the transcendental-free support bounds along the cached or the centre direction), ``cached_direction``
            (rejected by the previous narrow-phase direction, two support calls), ``gap_skip`` (not evaluated: a
            gap proved earlier exceeds the motion since, ``reuse``), ``narrow_separated`` and ``narrow_contact``
            (narrow phase called); for pairs also ``support_calls_separated`` / ``support_calls_contact`` (narrow-
            phase support calls), ``certificates_reused`` (contacts accepted on a carried overlap certificate, no
            radial distances; includes the seed-search reuse), ``seed_searches_run`` and ``seed_searches_skipped``
            (deep-overlap seed searches of the narrow phase, run or replaced by a recent one).
        """
        return self._ensure_engine().stage_counts()

    # ------------------------------------------------------------------------------------------ checkpoints
    @property
    def state(self):
        """:class:`dem.state.State`: the particles, walls, cell and contact list of this simulation;
        ``sim.state.snapshot()`` is a complete copy (a checkpoint)."""
        from .state import State

        return State(self)

    def save_checkpoint(self, path):
        """Write the complete state (a :meth:`dem.state.State.snapshot`, atomically) to ``path`` (.npz);
        :meth:`load_checkpoint` restarts it bit-exactly."""
        _atomic_savez(path, **self.state.snapshot())

    @classmethod
    def load_checkpoint(cls, path):
        """A :class:`Simulation` restored from :meth:`save_checkpoint` output."""
        from .state import read_checkpoint, restore

        return restore(read_checkpoint(path), source=os.fspath(path))
