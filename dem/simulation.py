"""The user-facing DEM simulation (:class:`Simulation`).

Composition
-----------
A :class:`Simulation` holds the run settings (``dt``, contact model, damping, skin, tolerances, ...), its
:attr:`~Simulation.state` and its :attr:`~Simulation.operations`, and runs them (:meth:`Simulation.run`).
Everything simulated belongs to the state (:class:`dem.state.State`): the materials, the particles
(:attr:`Simulation.particles`, :class:`dem.particles.ParticleSet`), the walls (:attr:`Simulation.walls`,
:class:`dem.wallset.WallSet`), the periodic cell, the declared domain, the compiled updaters' table and the
compiled engine. The particle and wall members of earlier releases (``sim.add_particle``, ``sim.positions``,
``sim.add_wall``, ``sim.wall_points``, ...) are thin aliases of the collections' members, kept for one release.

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
import logging
import math
import os

import numpy as np

from . import bonds, overlaps, timestep
from ._aliases import SimulationAliases
from ._vecmath import atomic_savez, conj, qmul, rotate, rows, shape_row, vec, is_sphere
from .checkpoint import check_snapshot, read_checkpoint
from .laws import NORMAL_LAWS, normal_law, rolling_id
from .materials import pair_tables
from .operations import Operations, operation_trigger
from .overlaps import KIND_NAMES  # noqa: F401  (dem.simulation.KIND_NAMES of earlier releases)
from .state import State, normalise_reuse
from .thread_policy import ThreadPolicy
from .updaters import Updater

logger = logging.getLogger(__name__)

__all__ = ["Simulation", "restore"]

# narrow-phase tolerance presets of Simulation(accuracy=...) (see benchmarks/dem.md for the measured cost/drift)
ACCURACY_PRESETS = {"fast": {"e_l": 1e-3}, "balanced": {"e_l": 1e-4}, "precise": {"e_l": 1e-6}}

# (deprecated aliases of the helpers that moved to dem._vecmath and dem.state, for one release)
_MODELS = {name: law.id for name, law in NORMAL_LAWS.items()}
_vec, _rows, _qmul, _conj, _rotate, _shape_rows, _is_sphere = vec, rows, qmul, conj, rotate, shape_row, is_sphere
_atomic_savez = atomic_savez
_normalise_reuse = normalise_reuse


def _check_dt(value):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError("dt must be a number")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"dt must be finite and > 0, got {value!r}")
    return float(value)


def _check_damping(value):
    value = float(value)
    if not 0.0 <= value < 1.0:
        raise ValueError(f"damping must lie in [0, 1), got {value!r}")
    return value


def _check_skin(value):
    if value is not None and (not math.isfinite(float(value)) or float(value) <= 0):
        raise ValueError(f"skin must be > 0, got {value!r}")
    return None if value is None else float(value)


def _check_contact_model(value):
    normal_law(value)   # validates the name (the error lists the registered laws)
    return value


def _check_rolling_model(value):
    rolling_id(value)   # validates the name
    if value in (None, "none"):
        raise ValueError("rolling_model must name a model of dem.laws.ROLLING_LAWS; rolling resistance is off "
                         "while every material has rolling_friction = 0")
    return value


def _check_tolerances(value):
    if not isinstance(value, dict):
        raise TypeError("tolerances must be a dict")
    return dict(value)


def _same(a, b):
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b)
    return a == b


class _EngineSetting:
    """A run setting that enters the compiled engine: validated when set, and, set on a simulation whose engine
    exists, the engine is rebuilt from the current state at the next step (contacts and their history kept), so a
    setting changed between two runs takes effect (a change of ``dt`` also rebases the clock:
    :meth:`dem.state.State.rebase_clock`)."""

    def __init__(self, check, doc, rebase=False):
        self.check = check
        self.rebase = rebase
        self.__doc__ = doc

    def __set_name__(self, owner, name):
        self.name = name
        self.slot = "_setting_" + name

    def __get__(self, obj, objtype=None):
        if obj is None:
            return self
        return obj.__dict__[self.slot]

    def __set__(self, obj, value):
        value = self.check(value)
        d = obj.__dict__
        old = d.get(self.slot, _UNSET)
        d[self.slot] = value
        state = d.get("state")
        if state is None or old is _UNSET or _same(old, value):
            return
        if self.rebase:
            state.rebase_clock()
        else:
            state.invalidate()
        logger.debug("Simulation.%s changed: the engine is rebuilt at the next step", self.name)


_UNSET = object()


class Simulation(SimulationAliases):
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
    reuse : bool or iterable of {"gaps", "certificates", "searches", "normals"}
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
        the searched one). ``"normals"``: a persistent contact starts its narrow phase from the normal extrapolated
        with the rate of its last two Levenberg-Marquardt solutions instead of the last normal (a warm start, no
        proof: the answer is accepted by the same tests and differs only within the solver's tolerance; in shear
        it saves most of the LM steps, whose normals turn faster than the tolerance per step; it also stays on
        while a deforming periodic cell turns the proofs off). ``True`` (default): all four; ``False``: none,
        only to measure what they save.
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

    # run settings (validated; changed on a built simulation they take effect at the next step)
    dt = _EngineSetting(_check_dt, "float: the time step (s). Changed during a run, the clock continues from the "
                        "current time (``sim.time`` stays continuous).", rebase=True)
    gravity = _EngineSetting(lambda v: vec(v, "gravity"), "(3,) float: gravitational acceleration (m/s^2).")
    contact_model = _EngineSetting(_check_contact_model, "str: the normal contact law (a name of "
                                   ":data:`dem.laws.NORMAL_LAWS`).")
    damping = _EngineSetting(_check_damping, "float: local non-viscous damping coefficient in [0, 1).")
    skin = _EngineSetting(_check_skin, "float or None: Verlet skin of the broad phase (m); None: 0.3 x the median "
                          "bounding radius.")
    tolerances = _EngineSetting(_check_tolerances, "dict: narrow-phase tolerances (``e_l``, ``e_m``, ``e_c``, "
                                "``max_iter``, ``gjk_max_iter``; set by :attr:`accuracy`).")
    twist = _EngineSetting(bool, "bool: rotate the tangential spring with the mean spin about the normal.")
    prefilter = _EngineSetting(bool, "bool: exact cheap rejections before the narrow phase.")
    allow_unstable_dt = _EngineSetting(bool, "bool: run even when dt exceeds the critical-step estimate.")
    rolling_model = _EngineSetting(_check_rolling_model, "str: the rolling-resistance model (a name of "
                                   ":data:`dem.laws.ROLLING_LAWS`).")

    def __init__(self, dt, gravity=(0.0, 0.0, -9.81), contact_model="linear", damping=0.0, skin=None, threads=1,
                 tolerances=None, twist=True, prefilter=True, accuracy="balanced", reuse=True,
                 allow_unstable_dt=False, rolling_model="epsd2", cell=None, domain=None):
        self.state = None
        self.dt = dt
        self.gravity = gravity
        self.contact_model = contact_model
        self.damping = damping
        self.skin = skin
        #: :class:`dem.thread_policy.ThreadPolicy`: small scenes run on fewer threads when a step is too short to
        #: share (``sim.thread_policy.enabled = False`` keeps the requested count)
        self.thread_policy = ThreadPolicy()
        self.threads = threads
        if accuracy not in ACCURACY_PRESETS:
            raise ValueError(f"accuracy must be one of {sorted(ACCURACY_PRESETS)}, got {accuracy!r}")
        if tolerances is not None and not isinstance(tolerances, dict):
            raise TypeError("tolerances must be a dict")
        self._accuracy = accuracy
        tol = dict(ACCURACY_PRESETS[accuracy])
        tol.update(tolerances or {})
        self.tolerances = tol
        self.twist = twist
        self.prefilter = prefilter
        self._reuse = normalise_reuse(reuse)
        self.allow_unstable_dt = allow_unstable_dt
        self.rolling_model = rolling_model
        self._dt_estimate = None
        self._started = False
        self._start_overlap = None
        self._start_dt = None
        #: dem.state.State: the particles, walls, cell, domain, compiled updaters and engine of this simulation;
        #: ``sim.state.snapshot()`` is a complete copy (a checkpoint)
        self.state = State(self._settings, on_build=self._check_dt, cell=cell, domain=domain, owner=self)
        self._operations = Operations(owner=self)     # writers and updaters run by run()
        # the compiled updaters: one list, held by the state and shown by the operations container
        self._operations.compiled = self.state.compiled

    def _settings(self):
        """The run settings that enter the engine and the snapshots (what :class:`dem.state.State` reads)."""
        return {"dt": self.dt, "gravity": self.gravity, "contact_model": self.contact_model,
                "damping": self.damping, "skin": self.skin, "threads": self.threads, "tolerances": self.tolerances,
                "twist": self.twist, "prefilter": self.prefilter, "reuse": self.reuse,
                "allow_unstable_dt": self.allow_unstable_dt, "rolling_model": self.rolling_model}

    # ------------------------------------------------------------------------------------------ collections
    @property
    def particles(self):
        """dem.particles.ParticleSet: the particles (add, read, set velocities); the same as
        ``sim.state.particles``."""
        return self.state.particles

    @property
    def walls(self):
        """dem.wallset.WallSet: the walls (add, move, read; a sequence of :class:`dem.wallset.Wall` views with
        ``mode``, ``velocity``, ``force``, ``moment(about)``, ``area`` and ``stress``); the same as
        ``sim.state.walls``."""
        return self.state.walls

    @property
    def time(self):
        """float: simulated time (s)."""
        return self.state.time

    @property
    def step(self):
        """int: number of steps done."""
        return self.state.step

    @property
    def cell(self):
        """dem.PeriodicCell or None: the current periodic cell (a copy: matrix deformed by the run, origin,
        velocity gradient)."""
        return self.state.cell

    def set_velocity_gradient(self, velocity_gradient, affine_velocities=True):
        """Prescribe the velocity gradient L (3, 3) of the periodic cell from the next step on.

        Parameters
        ----------
        velocity_gradient : (3, 3) float
        affine_velocities : bool
            Add ``(L_new - L_old)(x - origin)`` to the particle velocities (YADE's jump of the mean field), so that
            the velocity fluctuations are unchanged; ``False`` keeps the velocities.
        """
        self.state.set_velocity_gradient(velocity_gradient, affine_velocities)

    @property
    def domain(self):
        """(2, 3) float or None: the declared domain ``(lo, hi)`` (see the class docstring); setting it (or
        ``None``) clears the flags of :meth:`domain_report`."""
        return self.state.domain

    @domain.setter
    def domain(self, value):
        self.state.domain = value

    def domain_report(self):
        """Grains that left the declared domain.

        Returns
        -------
        dict or None
            None without a domain; else ``lo``, ``hi`` (lists), ``left`` (number of grains found outside it at
            some point), ``left_indices`` (their indices, increasing) and ``outside_now`` (grains outside it now).
        """
        return self.state.domain_report()

    # ------------------------------------------------------------------------------------------ materials
    @property
    def default_material(self):
        """Material: what particles added without a material get."""
        return self.state.default_material

    @default_material.setter
    def default_material(self, value):
        self.state.default_material = value

    @property
    def default_wall_material(self):
        """Material: what walls added without a material get (rigid, frictionless)."""
        return self.state.default_wall_material

    @default_wall_material.setter
    def default_wall_material(self, value):
        self.state.default_wall_material = value

    @property
    def materials(self):
        """list of Material: all materials in use, in index order."""
        return self.state.materials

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
        return self.state.set_material(which, material)

    # ------------------------------------------------------------------------------------------ updaters
    def add_updater(self, updater):
        """Register a compiled updater (:mod:`dem.updaters`); returns it.

        Updaters run inside the compiled step loop (no Python per step), at the start of every step whose
        trigger fires, in the order they were added (see :mod:`dem.updaters`). They are kept across engine
        rebuilds and in checkpoints. The walls an updater drives are put in motion mode ``"driven"``.
        """
        if not isinstance(updater, Updater):
            raise TypeError(f"add_updater needs a dem.updaters updater, got {type(updater).__name__}")
        if updater.simulation is not None:
            raise ValueError(f"{updater!r} is already registered with a simulation")
        table_rows = updater.compile(self)
        updater.attach(self, self.state.attach_updater(updater, table_rows, updater.driven_walls()))
        return updater

    @property
    def updaters(self):
        """list: the registered compiled updaters, in firing order."""
        return list(self.state.compiled)

    # ------------------------------------------------------------------------------------------ settings
    @property
    def threads(self):
        """int: threads of the parallel stages; may be changed at any time (the results do not depend on it, bit
        for bit). A scene below ``thread_policy.always_from`` particles uses fewer when they are faster
        (:class:`dem.thread_policy.ThreadPolicy`; the count of the last step: ``thread_policy.used``)."""
        return self._threads

    @threads.setter
    def threads(self, value):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise TypeError(f"threads must be an integer, got {value!r}")
        if int(value) < 1:
            raise ValueError("threads must be >= 1")
        self._threads = int(value)
        self.thread_policy.reset()
        eng = None if self.state is None else self.state.current_engine
        if eng is not None:
            eng.set_threads(self._threads)

    @property
    def accuracy(self):
        """str: the narrow-phase preset (``"fast"``, ``"balanced"``, ``"precise"``); setting it sets
        :attr:`tolerances` to the preset's (the engine is rebuilt at the next step)."""
        return self._accuracy

    @accuracy.setter
    def accuracy(self, value):
        if value not in ACCURACY_PRESETS:
            raise ValueError(f"accuracy must be one of {sorted(ACCURACY_PRESETS)}, got {value!r}")
        self._accuracy = value
        tol = dict(self.tolerances)
        tol.update(ACCURACY_PRESETS[value])
        self.tolerances = tol

    @property
    def reuse(self):
        """True, False or a sorted tuple of ``"certificates"``, ``"gaps"``, ``"normals"``, ``"searches"``: the
        proofs (and the normal predictor) reused across steps (see the class docstring). Setting it takes effect at
        the next step (the engine is rebuilt from the current state)."""
        return self._reuse

    @reuse.setter
    def reuse(self, value):
        value = normalise_reuse(value)
        if value != self._reuse:
            self._reuse = value
            self.state.invalidate()

    # ------------------------------------------------------------------------------------------ time step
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
        """The estimate of :meth:`critical_time_step` for the pair ``tables`` (:func:`dem.timestep.critical_step`)."""
        return timestep.critical_step(tables, self.state.particles.arrays, self.state.walls, self.state.materials,
                                      self.contact_model, self.dt, self.gravity)

    @staticmethod
    def _point_mobility(p, normal_only=False, n_dirs=326):
        """:func:`dem.timestep.point_mobility`."""
        return timestep.point_mobility(p, normal_only=normal_only, n_dirs=n_dirs)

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
        self.state.build()
        self.state.particles.sync_from_engine(("x", "v", "L"))
        est = self._critical_step(pair_tables(self.state.materials, self.contact_model))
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
        return overlaps.check_overlaps(self.state)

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
        return overlaps.relax_overlaps(self.state, max_steps=max_steps, tol=tol, max_move=max_move)

    # ------------------------------------------------------------------------------------------ running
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
        eng = self.state.build()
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
                if ops.last_fired(op) != cur and trig(cur, time, self):
                    call(self)
                    ops.mark_fired(op, cur)
                    changed = changed or k < n_updaters
            return changed

        try:
            cur = start
            if fire(cur):
                eng = self.state.build()
            chunk = max(1, min(5000, int(steps) // 100 if steps >= 100 else int(steps)))
            while cur < end:
                nxt = end
                for _, t, _ in scheduled:
                    n = t.next_step(cur, self.dt)
                    if n is not None and n < nxt:
                        nxt = n
                nxt = min(nxt, cur + chunk) if bar is not None else nxt
                self.thread_policy.run(eng, nxt - cur, self._threads, self.n_particles, cur)
                if bar is not None:
                    bar.update(nxt - cur)
                cur = nxt
                if fire(cur):
                    eng = self.state.build()
        finally:
            self.state.report_domain()
            if bar is not None:
                bar.close()
            for w in writers:
                if hasattr(w, "close"):
                    w.close(self)

    # ------------------------------------------------------------------------------------------ cemented contacts
    def bond_contacts(self):
        """Bond every particle pair in contact now with a parallel bond (:mod:`dem.bonds`, Potyondy & Cundall
        2004): the pairs whose two materials give ``bond_strength_normal`` and ``bond_strength_shear``. A bond
        carries normal and shear force and moment until its strength is exceeded, then breaks for good; a bonded
        pair is evaluated even when its grains separate, and bonds survive list rebuilds and checkpoints.

        Returns
        -------
        int
            Number of contacts bonded (pairs bonded or broken before are left as they are).

        Raises
        ------
        ValueError
            When no material has bond strengths.
        """
        return bonds.bond_contacts(self.state.build(), self.materials, self.contact_model,
                                   pair_tables(self.materials, self.contact_model), self.dt)

    # ------------------------------------------------------------------------------------------ measures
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
        eng = self.state.build()
        eng.prepare()
        d = eng.get_contacts(True)
        for k in ("active", "normal_cache", "have_cache", "normal_rate", "normal_age"):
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
            (normal and tangential springs, rolling springs and bonds), ``dissipated`` (viscous, friction and local damping, cumulative),
            ``wall_work`` (work done on the grains by moving walls, cumulative) and ``total``
            (= the first five minus ``wall_work``; constant up to the integration error).
        """
        eng = self.state.build()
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
        sc = self.state.build().scalars()
        return {k: sc[k] for k in ("t_broad", "t_contact", "t_integrate", "n_candidates", "nbuild")}

    def reset_timings(self):
        """Zero the timers of :meth:`timings` and the counters of :meth:`stage_counts`."""
        self.state.build().reset_timers()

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
        return self.state.build().stage_counts()

    # ------------------------------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, path):
        """Write the complete state (a :meth:`dem.state.State.snapshot`, atomically) to ``path`` (.npz);
        :meth:`load_checkpoint` restarts it bit-exactly."""
        atomic_savez(path, **self.state.snapshot())

    @classmethod
    def load_checkpoint(cls, path):
        """A :class:`Simulation` restored from :meth:`save_checkpoint` output."""
        return cls.from_snapshot(read_checkpoint(path), source=os.fspath(path))

    @classmethod
    def from_snapshot(cls, snapshot, source="snapshot"):
        """A :class:`Simulation` continuing from ``snapshot`` (:meth:`dem.state.State.snapshot`, or the arrays of a
        checkpoint file) bit for bit.

        Parameters
        ----------
        snapshot : mapping of str -> ndarray
        source : str
            Name used in error messages (the checkpoint path).
        """
        try:
            d = dict(snapshot)
        except (TypeError, ValueError):
            raise TypeError(f"{source}: a snapshot must be a mapping of names to arrays, got "
                            f"{type(snapshot).__name__}") from None
        meta = check_snapshot(d, source)
        try:
            # the preset's name is not stored: it is the preset whose e_l the tolerances carry (else the default)
            e_l = meta["tolerances"].get("e_l")
            accuracy = next((k for k, v in ACCURACY_PRESETS.items() if v["e_l"] == e_l), "balanced")
            sim = cls(dt=meta["dt"], gravity=meta["gravity"], contact_model=meta["contact_model"],
                      damping=meta["damping"], skin=meta["skin"], threads=meta["threads"], accuracy=accuracy,
                      tolerances=meta["tolerances"], twist=meta["twist"], prefilter=meta.get("prefilter", True),
                      reuse=meta.get("reuse", True), allow_unstable_dt=meta.get("allow_unstable_dt", False),
                      rolling_model=meta.get("rolling_model", "epsd2"))
            sim.state.load(d, meta)
        except (KeyError, IndexError, AttributeError) as exc:
            # (whatever the checks let through: still a clear error naming the file, never a bare KeyError)
            raise ValueError(f"{source} is not a valid dem checkpoint ({type(exc).__name__}: {exc})") from exc
        sim._started = True
        return sim


def restore(snapshot, source="snapshot"):
    """A :class:`Simulation` continuing from ``snapshot`` (:meth:`dem.state.State.snapshot`, or the arrays of a
    checkpoint file) bit for bit (:meth:`Simulation.from_snapshot`).

    Parameters
    ----------
    snapshot : mapping of str -> ndarray
    source : str
        Name used in error messages (the checkpoint path).
    """
    return Simulation.from_snapshot(snapshot, source=source)
