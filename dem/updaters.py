"""Compiled updaters: operations that change the state inside the compiled step loop (no Python per step).

Register them with :meth:`dem.Simulation.add_updater`. Each has a **trigger** in steps: ``every=`` (period),
``start=`` (first step; the phase defaults to it, so the updater fires at ``start, start + every, ...``) and
``stop=`` (first step at which it no longer fires; ``None``: never stops), or ``trigger=`` an object with a
``compiled()`` method returning ``(period, phase, start, stop)`` (``stop`` -1 or None for never; e.g. the
triggers of :mod:`dem.triggers`) or an int period. It fires at step ``t`` (``t`` steps done) when
``start <= t < stop`` and ``t = phase (mod period)``.

When: updaters run at **one point** of the step (``dem/_updaters.pxi``): at its start, once the forces of the current
state are valid and before the first kick, in the order they were added. An updater firing at step ``t`` reads the
state left by step ``t - 1`` -- a servo the wall force of the last evaluation -- and what it writes acts in the step
``t -> t + 1``: a driven wall moves with its new velocity in this step's drift, grown grains get their forces
recomputed before the kick, reset velocities are kicked from zero.

* :class:`WallServo` -- stress-controlled planes (as YADE's ``TriaxialStressController``, with a user gain);
* :class:`StrainRate` -- two opposite planes moved apart (or together) at a true strain rate ``d ln L / dt``;
* :class:`RadiusGrowth` -- every grain scaled about its mass centre at fixed density (expansion packing);
* :class:`VelocityReset` -- linear and angular velocities set to zero;
* :class:`CellStrainRate` -- prescribed deformation of the periodic cell;
* :class:`CellServo` -- the periodic cell driven by stress or strain-rate goals per component (as YADE's
  ``PeriTriaxController``).

:attr:`Updater.fired` counts the firings in compiled code (a test that the loop never returned to Python).
"""
import math

import numpy as np

__all__ = ["Updater", "WallServo", "StrainRate", "RadiusGrowth", "VelocityReset", "CellStrainRate", "CellServo",
           "updater_from_dict"]

# compiled ids and row widths (dem/_updaters.pxi; tests check them against dem._engine)
KINDS = {"servo": 1, "strain_rate": 2, "radius_growth": 3, "velocity_reset": 4, "cell_strain": 5, "cell_servo": 6}
IPAR, DPAR, STATE = 8, 12, 12


def _int(v, name, lo=None):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {v!r}")
    v = int(v)
    if lo is not None and v < lo:
        raise ValueError(f"{name} must be >= {lo}, got {v}")
    return v


def _real(v, name, positive=False):
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v) or (positive and v <= 0.0):
        raise ValueError(f"{name} must be finite{' and > 0' if positive else ''}, got {v!r}")
    return v


def compile_trigger(trigger=None, every=None, start=None, stop=None):
    """(period, phase, start, stop) of a trigger object, an int period, or plain ``every`` / ``start`` /
    ``stop`` steps (``stop`` -1: never)."""
    if trigger is not None and (every is not None or start is not None or stop is not None):
        raise TypeError("give either trigger= or every= / start= / stop=, not both")
    if trigger is not None and not isinstance(trigger, (int, np.integer)):
        if not hasattr(trigger, "compiled"):
            raise TypeError(f"trigger must be an int period or have a compiled() method returning (period, phase, "
                            f"start, stop), got {type(trigger).__name__}")
        got = trigger.compiled()
        if got is None:
            raise TypeError(f"{trigger!r} has no compiled form (it cannot run inside the step loop)")
        try:
            period, phase, first, last = got
        except (TypeError, ValueError):
            raise TypeError(f"{trigger!r}.compiled() must return (period, phase, start, stop), got {got!r}") from None
        period = _int(period, "trigger period", 1)
        phase = _int(phase, "trigger phase")
        first = _int(0 if first is None else first, "trigger start", 0)
        last = -1 if last is None else _int(last, "trigger stop", -1)
        return period, phase, first, last
    period = _int(1 if trigger is None and every is None else (trigger if trigger is not None else every),
                  "every", 1)
    first = 0 if start is None else _int(start, "start", 0)
    last = -1 if stop is None else _int(stop, "stop", 0)
    if last >= 0 and last < first:
        raise ValueError(f"stop ({last}) must not precede start ({first})")
    return period, first, first, last


def _rows(kind, trig, ipar, dpar, state=None):
    """Compiled table rows: ``ipar`` (n, <= IPAR) ints, ``dpar`` (n, <= DPAR) reals."""
    ipar = np.atleast_2d(np.asarray(ipar, dtype=np.int32))
    dpar = np.atleast_2d(np.asarray(dpar, dtype=np.float64))
    n = len(ipar)
    ip = np.full((n, IPAR), -1, np.int32)
    ip[:, :ipar.shape[1]] = ipar
    dp = np.zeros((n, DPAR))
    dp[:, :dpar.shape[1]] = dpar
    st = np.zeros((n, STATE))
    if state is not None:
        st[:, :len(state)] = state
    return {"kind": np.full(n, KINDS[kind], np.int32), "trig": np.tile(np.asarray(trig, np.int64), (n, 1)),
            "ipar": ip, "dpar": dp, "state": st, "fired": np.zeros(n, np.int64)}


def _planes_of(sim, walls):
    """Plane indices of ``walls`` (a plane index, a dem.walls.Wall, or a sequence of them)."""
    from .walls import Wall

    items = [walls] if isinstance(walls, (int, np.integer, Wall)) and not isinstance(walls, bool) else walls
    try:
        items = list(items)
    except TypeError:
        raise TypeError(f"walls must be a plane index, a dem.walls.Wall or a sequence of them, got "
                        f"{type(walls).__name__}") from None
    if not items:
        raise ValueError("walls must name at least one plane")
    out = []
    for w in items:
        kind, idx = sim._resolve_wall(w)
        if kind != "plane":
            raise ValueError("compiled updaters drive planes only (a mesh has no single normal)")
        if idx in out:
            raise ValueError(f"plane {idx} is named twice")
        out.append(idx)
    return out


class Updater:
    """Base of the compiled updaters: a trigger (see the module docstring) and the rows of the compiled table."""

    kind = None
    _grows = False

    #: :class:`dem.operations.Operations` puts it in its ``compiled`` list (``sim.operations.append(u)``)
    operation_kind = "compiled"

    def __init__(self, trigger=None, every=None, start=None, stop=None):
        self._trig = compile_trigger(trigger, every, start, stop)
        self._sim = None
        self._rows = None

    @property
    def trigger(self):
        """(period, phase, start, stop): the compiled trigger (stop -1: never)."""
        return self._trig

    def _table(self, key):
        if self._sim is None:
            raise RuntimeError(f"{self!r} is not registered (Simulation.add_updater)")
        a, b = self._rows
        return self._sim._upd[key][a:b]

    @property
    def fired(self):
        """int: how many times the compiled updater has fired (0 before registration)."""
        return 0 if self._sim is None else int(self._table("fired")[0])

    def _driven_walls(self):
        return []

    def _params(self):
        raise NotImplementedError

    def to_dict(self):
        """JSON-ready description (checkpoints): type, parameters, trigger and table rows."""
        d = {"type": type(self).__name__, "trigger": list(self._trig)}
        d.update(self._params())
        if self._rows is not None:
            d["rows"] = list(self._rows)
        return d

    def __repr__(self):
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self._params().items())})"


class WallServo(Updater):
    """Stress-controlled planes (motion mode ``"driven"``).

    At every firing each plane gets the velocity along its inward normal ``n``
    ``v = clip(gain (target - stress), -max_velocity, max_velocity) n``, with ``stress = -F.n / area`` the normal
    stress it carries (compression > 0): the wall advances into the specimen while the stress is below the target
    and backs off above it. This is YADE's ``TriaxialStressController`` stress control with a user gain (YADE
    derives its gain from the wall stiffness and ``stressDamping``); choose ``gain`` below about
    ``dt^-1 / (k_wall / area)`` (``k_wall`` the summed contact stiffness on the wall) to stay stable. The area of a
    face of :meth:`dem.Simulation.add_box` is its current area (from the four other side walls), else the
    ``area`` given to :meth:`~dem.Simulation.add_wall`.

    Parameters
    ----------
    walls : int, dem.walls.Wall or sequence
        Planes (a box: the list returned by :meth:`~dem.Simulation.add_box`, per-axis wall pairs).
    stress : float or sequence
        Target stress (Pa): one for all, one per wall, or 3 per axis when ``walls`` are the faces of one box.
    gain : float
        m/s per Pa, > 0.
    max_velocity : float
        Velocity cap (m/s), > 0.
    trigger, every, start, stop
        See :mod:`dem.updaters`.
    """

    kind = "servo"

    def __init__(self, walls, stress, gain, max_velocity, trigger=None, every=None, start=None, stop=None):
        super().__init__(trigger, every, start, stop)
        self.walls = walls
        try:
            st = np.asarray(stress, dtype=np.float64)
        except (TypeError, ValueError):
            raise TypeError("stress must be a number or a sequence of numbers") from None
        if st.ndim > 1 or not np.all(np.isfinite(st)):
            raise ValueError("stress must be a finite number or a 1-D sequence of finite numbers")
        self.stress = st
        self.gain = _real(gain, "gain", positive=True)
        self.max_velocity = _real(max_velocity, "max_velocity", positive=True)
        self._planes = None

    def _targets(self, sim, planes):
        st = self.stress
        if st.ndim == 0:
            return np.full(len(planes), float(st))
        if len(st) == len(planes):
            return st.copy()
        if len(st) == 3:
            out = []
            for w in planes:
                box = sim._box_of(w)
                if box is None:
                    raise ValueError(f"3 per-axis stresses need the faces of a box; plane {w} is in none")
                out.append(st[box.index(w) // 2])
            return np.array(out)
        raise ValueError(f"stress must be one value, {len(planes)} (one per wall) or 3 (per box axis), got "
                         f"{len(st)}")

    def _compile(self, sim):
        planes = _planes_of(sim, self.walls)
        targets = self._targets(sim, planes)
        ipar, dpar = [], []
        for w, t in zip(planes, targets):
            area = float(sim._planes["area"][w])
            aw = sim._area_walls(w)
            if math.isfinite(area):
                ipar.append([w, -1, -1, -1, -1])
            elif aw is not None:
                ipar.append([w] + aw)
                area = 0.0
            else:
                raise ValueError(f"plane {w} has no area for its stress: give area= to add_wall (a box face of an "
                                 f"open box has no height either)")
            dpar.append([t, self.gain, self.max_velocity, area])
        self._planes = planes
        self.stress = targets
        return _rows("servo", self._trig, ipar, dpar)

    def _driven_walls(self):
        return list(self._planes or [])

    @property
    def stresses(self):
        """(k,) float: the current normal stress of each servoed plane (Pa, compression > 0)."""
        if self._sim is None:
            raise RuntimeError(f"{self!r} is not registered (Simulation.add_updater)")
        return np.array([self._sim.walls.plane(w).stress for w in self._planes])

    def _params(self):
        return {"walls": self._planes if self._planes is not None else self.walls,
                "stress": self.stress.tolist(), "gain": self.gain, "max_velocity": self.max_velocity}


class StrainRate(Updater):
    """Two opposite planes moved symmetrically so that their distance ``L`` follows ``d ln L / dt = rate``.

    At each firing the pair gets the opening speed ``L (exp(rate p dt) - 1) / (p dt)`` (``p`` the trigger period,
    each wall half of it along its outward normal), so ``L`` after ``p`` steps is exactly ``L exp(rate p dt)``
    (to rounding): the prescribed ``ln L`` history at every firing. ``rate < 0`` compresses.

    Parameters
    ----------
    walls : sequence
        Two planes ``(lo, hi)`` with opposite normals facing each other, or a box (the list of
        :meth:`~dem.Simulation.add_box`) with ``axis``.
    rate : float
        True strain rate (1/s).
    axis : {0, 1, 2, "x", "y", "z"}, optional
        The box axis whose wall pair moves.
    trigger, every, start, stop
        See :mod:`dem.updaters`; the walls stop at ``stop``.
    """

    kind = "strain_rate"

    def __init__(self, walls, rate, axis=None, trigger=None, every=None, start=None, stop=None):
        super().__init__(trigger, every, start, stop)
        self.walls = walls
        self.rate = _real(rate, "rate")
        if axis is not None:
            if isinstance(axis, str):
                if axis not in ("x", "y", "z"):
                    raise ValueError(f"axis must be 0, 1, 2, 'x', 'y' or 'z', got {axis!r}")
                axis = "xyz".index(axis)
            axis = _int(axis, "axis", 0)
            if axis > 2:
                raise ValueError(f"axis must be 0, 1 or 2, got {axis}")
        self.axis = axis
        self._planes = None

    def _compile(self, sim):
        planes = _planes_of(sim, self.walls)
        if self.axis is not None:
            box = sim._box_of(planes[0])
            if box is None or sorted(planes) != sorted(w for w in box if w >= 0):
                raise ValueError("axis= needs walls to be the planes of one box (the list of add_box)")
            pair = [box[2 * self.axis], box[2 * self.axis + 1]]
            if -1 in pair:
                raise ValueError("the open top of a box has no wall to move")
        else:
            if len(planes) != 2:
                raise ValueError(f"StrainRate needs two planes (lo, hi) or a box with axis=, got {len(planes)}")
            pair = planes
        n = sim._planes["n"]
        if float(n[pair[0]] @ n[pair[1]]) > -1.0 + 1e-9:
            raise ValueError(f"planes {pair[0]} and {pair[1]} are not opposite (their normals must be antiparallel)")
        p = sim.wall_points
        if float((p[pair[1]] - p[pair[0]]) @ n[pair[0]]) <= 0.0:
            raise ValueError(f"planes {pair[0]} and {pair[1]} do not face each other")
        self._planes = pair
        return _rows("strain_rate", self._trig, [pair], [[self.rate]])

    def _driven_walls(self):
        return list(self._planes or [])

    def length(self):
        """float: the current distance between the two planes (m)."""
        if self._sim is None:
            raise RuntimeError(f"{self!r} is not registered (Simulation.add_updater)")
        p = self._sim.wall_points
        n = self._sim._planes["n"][self._planes[0]]
        return float((p[self._planes[1]] - p[self._planes[0]]) @ n)

    def _params(self):
        return {"walls": self._planes if self._planes is not None else self.walls, "rate": self.rate}


class RadiusGrowth(Updater):
    """Every grain scaled by ``factor`` about its mass centre at each firing (expansion packing).

    Shape radii, bounding radius, the offset of the geometric centre and the box bounds scale with the factor
    ``s``; at fixed density the mass scales as ``s^3`` and the principal moments as ``s^5`` (the angular momentum
    too, so the angular velocity is kept; the linear velocity is kept); the contact bodies are re-prepared, the
    candidate list rebuilt and the forces recomputed before the step's kick.

    Parameters
    ----------
    factor : float
        Scale per firing, > 0.
    every : int, optional
        Steps between firings (default 1).
    until : int, optional
        First step at which it no longer fires (the trigger's stop).
    total : float, optional
        Stop once the cumulative scale reaches ``total`` (the last firing clipped to reach it exactly).
    trigger, start
        See :mod:`dem.updaters`.
    """

    kind = "radius_growth"
    _grows = True

    def __init__(self, factor, every=None, until=None, total=None, trigger=None, start=None):
        super().__init__(trigger, every, start, until)
        self.factor = _real(factor, "factor", positive=True)
        if total is not None:
            total = _real(total, "total", positive=True)
            if (self.factor > 1.0 and total < 1.0) or (self.factor < 1.0 and total > 1.0):
                raise ValueError(f"total {total} cannot be reached with factor {self.factor}")
        self.total = total

    def _compile(self, sim):
        return _rows("radius_growth", self._trig, [[]], [[self.factor, 0.0 if self.total is None else self.total]],
                     state=[1.0])

    @property
    def scale(self):
        """float: cumulative scale applied so far."""
        return 1.0 if self._sim is None else float(self._table("state")[0, 0])

    def _params(self):
        return {"factor": self.factor, "total": self.total}


class VelocityReset(Updater):
    """Linear and angular velocities (and momenta) of every grain set to zero at each firing."""

    kind = "velocity_reset"

    def __init__(self, every=None, trigger=None, start=None, stop=None):
        super().__init__(trigger, every, start, stop)

    def _compile(self, sim):
        return _rows("velocity_reset", self._trig, [[]], [[]])

    def _params(self):
        return {}


class CellStrainRate(Updater):
    """Prescribed deformation of the periodic cell (:class:`dem.PeriodicCell`) inside the step loop.

    At each firing the cell's velocity gradient becomes ``L_aa = expm1(r_a dt) / dt`` on the diagonal (so every
    step multiplies the cell along axis ``a`` by exactly ``exp(r_a dt)``: true strain rate ``d ln H_a / dt = r_a``)
    and ``L_xy, L_xz, L_yz`` from ``shear`` (simple shear, exact for the integrator's ``h <- (I + dt L) h``); the
    particle velocities get the jump ``(L_new - L_old)(x - origin)`` of the mean field, as YADE's
    ``PeriTriaxController`` / ``homoDeform``. At the trigger's ``stop`` the gradient returns to 0 (with the
    opposite jump). The proofs reused across steps are off while the cell deforms.

    Parameters
    ----------
    rates : (3,) float
        True strain rates (1/s) along x, y, z (< 0 compresses).
    shear : (3,) float
        Velocity-gradient entries ``L_xy, L_xz, L_yz`` (1/s).
    trigger, every, start, stop
        See :mod:`dem.updaters` (a constant prescription needs only one firing: ``every=1`` keeps it applied).
    """

    kind = "cell_strain"

    def __init__(self, rates=(0.0, 0.0, 0.0), shear=(0.0, 0.0, 0.0), trigger=None, every=None, start=None,
                 stop=None):
        super().__init__(trigger, every, start, stop)
        r = np.asarray(rates, dtype=np.float64)
        g = np.asarray(shear, dtype=np.float64)
        if r.shape != (3,) or g.shape != (3,) or not (np.all(np.isfinite(r)) and np.all(np.isfinite(g))):
            raise ValueError("rates and shear must be finite 3-vectors")
        self.rates = r
        self.shear = g

    def _compile(self, sim):
        if sim._cell is None:
            raise ValueError("CellStrainRate needs a periodic cell (Simulation(cell=dem.PeriodicCell(...)))")
        # the engine is rebuilt with the proofs off (the cell will deform)
        sim._cell_strain = True
        sim._dirty = True
        return _rows("cell_strain", self._trig, [[]], [list(self.rates) + list(self.shear)])

    def _params(self):
        return {"rates": self.rates.tolist(), "shear": self.shear.tolist()}


#: stress / strain-rate components of :class:`CellServo`, in its table order
CELL_COMPONENTS = ("xx", "yy", "zz", "xy", "xz", "yz")


def _goals(v, n, name):
    """``n`` goals (float or None) from a number (all) or a sequence of ``n`` numbers / None; None -> n Nones."""
    if v is None:
        return [None] * n
    if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool):
        return [_real(v, name)] * n
    if isinstance(v, (str, bytes)) or not hasattr(v, "__len__"):
        raise TypeError(f"{name} must be a number or a sequence of {n} numbers / None, got {v!r}")
    v = list(v)
    if len(v) != n:
        raise ValueError(f"{name} must have {n} entries (one per component, None where not prescribed), got "
                         f"{len(v)}")
    return [None if g is None else _real(g, f"{name}[{k}]") for k, g in enumerate(v)]


class CellServo(Updater):
    """The periodic cell (:class:`dem.PeriodicCell`) driven by a stress or a strain-rate goal per component
    (YADE's ``PeriTriaxController``), inside the step loop.

    At each firing the updater reads the Love-Weber stress of the contacts,
    ``sigma = (1/V) sum_c f_c (x) l_c`` (``V = det h`` the cell volume, ``l_c`` the branch vector through the
    periodic image; compression positive, :mod:`dem.measure`), and sets the cell's velocity gradient ``L``
    component by component (``xx, yy, zz``; optionally the shear entries ``xy, xz, yz`` of the upper-triangular
    cell):

    * **stress goal** ``g`` (Pa, compression positive): the true strain rate (extension positive)
      ``e = clip(gain (sigma - g), -max_strain_rate, max_strain_rate)`` -- the cell contracts while the stress is
      below its goal and expands above it; on the diagonal ``L_aa = expm1(e dt) / dt`` (the edge is multiplied
      by ``exp(e dt)`` per step), on a shear entry ``L_ab = e`` with ``sigma_ab`` the symmetric part;
    * **strain-rate goal** ``r`` (diagonal: true strain rate ``-d ln H_a / dt``, 1/s, compression positive =
      shrinking, so ``ln(H0 / H) = r t`` exactly to rounding; shear: the entry ``L_ab`` itself, 1/s);
    * shear entries not given stay 0 (the cell keeps its shape).

    The particle velocities get the jump ``(L_new - L_old)(x - origin)`` of the mean field at each change (as
    YADE's ``homoDeform``), so the stress responds to a change of ``L`` within a step.

    Control law and stability: this is a first-order (proportional) law on the strain rate, capped, instead of
    YADE's second-order one (a cell "mass" with ``growDamping``); it is the law of :class:`WallServo` on the cell.
    Near the goal the stress of a component responds to its rate ``e`` as ``sigma = sigma_el - eta e`` (the contact
    dashpots see the velocity jump at once; ``eta`` the viscous modulus, Pa s) with ``d sigma_el = -M e dt`` per
    step (``M`` the tangent modulus, Pa). With ``a = gain eta`` and ``b = gain M p dt`` (trigger period ``p``
    steps) the error obeys ``z^2 + (a + b - 1) z - a = 0``, stable (Jury) iff ``a < 1`` and ``b < 2 (1 - a)``,
    i.e. ``gain < 2 / (M p dt + 2 eta)``; monotone for ``gain < 1 / (M p dt)`` without dashpots. Linear springs,
    affine (isotropic) estimates: ``M ~ Z phi k_n / (pi d)`` and ``eta ~ Z phi c_n / (pi d)``, ``c_n`` the normal
    dashpot coefficient ``2 xi sqrt(m_eff k_n)`` (0 for restitution 1), coordination ``Z``, solid fraction
    ``phi``, diameter ``d``: :meth:`max_stable_gain`. Measured on 300 spheres (``k_n = 1e5 N/m``, ``d = 2 cm``,
    ``dt = 2e-5 s``, ``Z ~ 4.5``): restitution 1 stable at gain 0.015, unstable at 0.025 (bound 0.023 with the
    measured ``Z``, 0.016 with the default ``Z = 6``, ``phi = 0.64``); restitution 0.5 stable at 1.5e-3, unstable
    at 2.5e-3 (bound 2.1e-3). Away from the goal the rate saturates at ``max_strain_rate``; keep it low enough for
    a quasi-static approach (inertial number ``max_strain_rate d sqrt(rho / p)`` small). A stress component
    whose specimen needs a steady rate ``e`` (e.g. the lateral expansion under an axial strain rate) lags its goal
    by ``|e| / gain`` Pa (proportional law).

    Parameters
    ----------
    stress : float or (3,) float / None, optional
        Stress goals ``(xx, yy, zz)`` (Pa, compression positive); a number: all three (isotropic); ``None``
        entries: strain-rate controlled.
    strain_rate : (3,) float / None, optional
        Strain-rate goals ``(xx, yy, zz)`` (1/s, compression positive); each diagonal component needs exactly one
        of ``stress`` and ``strain_rate``.
    gain : float
        1/(Pa s), > 0 (see the stability bound above).
    max_strain_rate : float
        Cap of the strain rate of the stress-controlled components (1/s), > 0.
    shear_stress, shear_rate : (3,) float / None, optional
        Goals of the shear components ``(xy, xz, yz)``: stress (Pa) or velocity-gradient entry (1/s), at most one
        per component; neither: ``L_ab = 0``. ``shear_stress=0.0`` holds all three shear stresses at zero.
    tol : float, optional
        Relative tolerance of the compiled :attr:`done` flag (default 0.01).
    trigger, every, start, stop
        See :mod:`dem.updaters` (at ``stop`` the velocity gradient returns to 0).

    Examples
    --------
    Isotropic compression to 10 kPa, then a strain-controlled axial compression at 0.1/s with the lateral
    stresses held at 10 kPa::

        servo = sim.add_updater(dem.CellServo(stress=10e3, gain=5e-3, max_strain_rate=1.0, stop=20000))
        shear = sim.add_updater(dem.CellServo(stress=(10e3, 10e3, None), strain_rate=(None, None, 0.1),
                                              gain=5e-3, max_strain_rate=1.0, start=20000))
    """

    kind = "cell_servo"

    def __init__(self, stress=None, strain_rate=None, gain=None, max_strain_rate=None, shear_stress=None,
                 shear_rate=None, tol=0.01, trigger=None, every=None, start=None, stop=None):
        super().__init__(trigger, every, start, stop)
        if gain is None or max_strain_rate is None:
            raise TypeError("CellServo needs gain= (1/(Pa s)) and max_strain_rate= (1/s)")
        self.gain = _real(gain, "gain", positive=True)
        self.max_strain_rate = _real(max_strain_rate, "max_strain_rate", positive=True)
        self.tol = _real(tol, "tol", positive=True)
        st = _goals(stress, 3, "stress")
        sr = _goals(strain_rate, 3, "strain_rate")
        ss = _goals(shear_stress, 3, "shear_stress")
        sg = _goals(shear_rate, 3, "shear_rate")
        for k in range(3):
            if (st[k] is None) == (sr[k] is None):
                raise ValueError(f"component {CELL_COMPONENTS[k]} needs exactly one of stress and strain_rate "
                                 f"(got stress={st[k]!r}, strain_rate={sr[k]!r})")
            if ss[k] is not None and sg[k] is not None:
                raise ValueError(f"shear component {CELL_COMPONENTS[3 + k]} has both shear_stress and shear_rate")
        self.stress_goal = st
        self.strain_rate_goal = sr
        self.shear_stress_goal = ss
        self.shear_rate_goal = sg

    @staticmethod
    def max_stable_gain(kn, diameter, dt, restitution=1.0, mass=None, period=1, coordination=6.0,
                        solid_fraction=0.64):
        """Largest stable gain of the proportional law (linear springs): ``2 / (M p dt + 2 eta)``.

        ``M = Z phi k_n / (pi d)`` and ``eta = Z phi c_n / (pi d)`` are the affine estimates of the tangent and
        viscous moduli (class docstring), ``c_n = 2 xi(e) sqrt(m_eff k_n)``, ``m_eff = mass / 2``. The defaults
        ``Z = 6``, ``phi = 0.64`` bound a dense sphere packing from above (a conservative gain); use about half of
        the result.

        Parameters
        ----------
        kn : float
            Normal contact stiffness (N/m), > 0.
        diameter : float
            Mean grain diameter (m), > 0.
        dt : float
            Time step (s), > 0.
        restitution : float, optional
            Normal restitution of the linear dashpot in [0, 1] (1: no dashpot).
        mass : float, optional
            Mean grain mass (kg); required when ``restitution < 1``.
        period : int, optional
            Steps between firings.
        coordination, solid_fraction : float, optional
            ``Z`` and ``phi`` of the estimate, > 0.

        Returns
        -------
        float
            Gain (1/(Pa s)).
        """
        from .materials import linear_damping_ratio

        kn = _real(kn, "kn", positive=True)
        d = _real(diameter, "diameter", positive=True)
        dt = _real(dt, "dt", positive=True)
        p = _int(period, "period", 1)
        z = _real(coordination, "coordination", positive=True)
        phi = _real(solid_fraction, "solid_fraction", positive=True)
        xi = linear_damping_ratio(restitution)
        cn = 0.0
        if xi > 0.0:
            if mass is None:
                raise ValueError("restitution < 1 needs mass= (the dashpot coefficient 2 xi sqrt(m_eff kn))")
            cn = 2.0 * xi * math.sqrt(0.5 * _real(mass, "mass", positive=True) * kn)
        geo = z * phi / (math.pi * d)
        return 2.0 / (geo * kn * p * dt + 2.0 * geo * cn)

    # one mode (0 stress, 1 rate) and one goal per component (xx, yy, zz, xy, xz, yz)
    def _modes_goals(self):
        modes, goals = [], []
        for g_s, g_r in zip(self.stress_goal + self.shear_stress_goal, self.strain_rate_goal + self.shear_rate_goal):
            if g_s is not None:
                modes.append(0)
                goals.append(g_s)
            else:
                modes.append(1)
                goals.append(0.0 if g_r is None else g_r)
        return modes, goals

    def _compile(self, sim):
        if sim._cell is None:
            raise ValueError("CellServo needs a periodic cell (Simulation(cell=dem.PeriodicCell(...)))")
        if not any(m == 0 for m in self._modes_goals()[0]):
            raise ValueError("CellServo without a stress goal: use CellStrainRate for a prescribed deformation")
        if any(g != 0.0 for g in self.shear_stress_goal + self.shear_rate_goal if g is not None):
            h = sim._cell.matrix
            if np.any(np.tril(h, -1) != 0.0):
                raise ValueError("shear control needs an upper-triangular cell matrix (PeriodicCell(lo, hi, tilt))")
        # the engine is rebuilt with the proofs off (the cell will deform)
        sim._cell_strain = True
        sim._dirty = True
        modes, goals = self._modes_goals()
        return _rows("cell_servo", self._trig, [modes], [goals + [self.gain, self.max_strain_rate, self.tol]])

    def _state(self):
        return self._table("state")[0]

    @property
    def stress(self):
        """(3, 3) float: the Love-Weber stress (Pa, compression positive, symmetric part) the servo read at its
        last firing (zeros before the first)."""
        st = self._state()
        s = np.empty((3, 3))
        s[0, 0], s[1, 1], s[2, 2], s[0, 1], s[0, 2], s[1, 2] = st[4:10]
        s[1, 0], s[2, 0], s[2, 1] = s[0, 1], s[0, 2], s[1, 2]
        return s

    @property
    def volume(self):
        """float: the cell volume (m^3) at the last firing (0 before the first)."""
        return float(self._state()[1])

    @property
    def done(self):
        """bool: the compiled flag: every stress-controlled component was within ``tol`` of its goal at the last
        firing (``tol |goal|``; ``tol max|goal|`` for a zero goal)."""
        return bool(self._state()[0] == 1.0)

    @property
    def strain_rates(self):
        """(3,) float: the current true strain rates of the cell edges, ``-d ln H_a / dt`` (1/s, compression
        positive), from the diagonal of the velocity gradient (``-log1p(L_aa dt) / dt``)."""
        if self._sim is None:
            raise RuntimeError(f"{self!r} is not registered (Simulation.add_updater)")
        L = self._sim.cell.velocity_gradient
        dt = self._sim.dt
        return -np.log1p(np.diag(L) * dt) / dt

    def errors(self):
        """(6,) float: ``sigma - goal`` (Pa) of the components ``xx, yy, zz, xy, xz, yz`` at the last firing (NaN
        where strain-rate controlled)."""
        modes, goals = self._modes_goals()
        st = self._state()[4:10]
        return np.array([st[c] - goals[c] if modes[c] == 0 else np.nan for c in range(6)])

    def converged(self, tol=0.01, atol=0.0):
        """True when every stress-controlled component is within ``tol |goal| + atol`` of its goal at the last
        firing (``tol max|goal|`` for a zero goal, the largest stress goal of the servo).

        Parameters
        ----------
        tol : float
            Relative tolerance, >= 0.
        atol : float
            Absolute tolerance (Pa), >= 0.

        Returns
        -------
        bool
            False before the first firing.
        """
        tol = _real(tol, "tol")
        atol = _real(atol, "atol")
        if tol < 0 or atol < 0:
            raise ValueError(f"tol and atol must be >= 0, got {tol}, {atol}")
        if self.fired == 0:
            return False
        modes, goals = self._modes_goals()
        ref = max(abs(g) for m, g in zip(modes, goals) if m == 0)
        err = self.errors()
        return all(abs(err[c]) <= tol * (abs(goals[c]) if goals[c] != 0.0 else ref) + atol
                   for c in range(6) if modes[c] == 0)

    def _params(self):
        return {"stress": self.stress_goal, "strain_rate": self.strain_rate_goal, "gain": self.gain,
                "max_strain_rate": self.max_strain_rate, "shear_stress": self.shear_stress_goal,
                "shear_rate": self.shear_rate_goal, "tol": self.tol}


_TYPES = {c.__name__: c for c in (WallServo, StrainRate, RadiusGrowth, VelocityReset, CellStrainRate, CellServo)}


def updater_from_dict(d):
    """An updater from :meth:`Updater.to_dict` (its trigger kept as the compiled tuple)."""
    cls = _TYPES.get(d.get("type"))
    if cls is None:
        raise ValueError(f"unknown updater type {d.get('type')!r}")
    period, phase, start, stop = d["trigger"]
    u = cls.__new__(cls)
    Updater.__init__(u, every=1)
    u._trig = (int(period), int(phase), int(start), int(stop))
    if cls is WallServo:
        u.walls = list(d["walls"])
        u._planes = list(d["walls"])
        u.stress = np.asarray(d["stress"], dtype=np.float64)
        u.gain = float(d["gain"])
        u.max_velocity = float(d["max_velocity"])
    elif cls is StrainRate:
        u.walls = list(d["walls"])
        u._planes = list(d["walls"])
        u.rate = float(d["rate"])
        u.axis = None
    elif cls is RadiusGrowth:
        u.factor = float(d["factor"])
        u.total = d["total"]
    elif cls is CellStrainRate:
        u.rates = np.asarray(d["rates"], dtype=np.float64)
        u.shear = np.asarray(d["shear"], dtype=np.float64)
    elif cls is CellServo:
        u.gain = float(d["gain"])
        u.max_strain_rate = float(d["max_strain_rate"])
        u.tol = float(d["tol"])
        u.stress_goal = [None if g is None else float(g) for g in d["stress"]]
        u.strain_rate_goal = [None if g is None else float(g) for g in d["strain_rate"]]
        u.shear_stress_goal = [None if g is None else float(g) for g in d["shear_stress"]]
        u.shear_rate_goal = [None if g is None else float(g) for g in d["shear_rate"]]
    return u
