"""The periodic cell driven by stress / strain-rate goals (:class:`CellServo`; compiled part
``dem/_upd_cell_servo.pxi``)."""
import math

import numpy as np

from ..materials import linear_damping_ratio
from .base import Updater, as_int, as_real, table_rows

__all__ = ["CellServo", "CELL_COMPONENTS"]


#: stress / strain-rate components of :class:`CellServo`, in its table order
CELL_COMPONENTS = ("xx", "yy", "zz", "xy", "xz", "yz")


def _goals(v, n, name):
    """``n`` goals (float or None) from a number (all) or a sequence of ``n`` numbers / None; None -> n Nones."""
    if v is None:
        return [None] * n
    if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool):
        return [as_real(v, name)] * n
    if isinstance(v, (str, bytes)) or not hasattr(v, "__len__"):
        raise TypeError(f"{name} must be a number or a sequence of {n} numbers / None, got {v!r}")
    v = list(v)
    if len(v) != n:
        raise ValueError(f"{name} must have {n} entries (one per component, None where not prescribed), got "
                         f"{len(v)}")
    return [None if g is None else as_real(g, f"{name}[{k}]") for k, g in enumerate(v)]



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
    YADE's ``homoDeform``), so the stress responds to a change of ``L`` within a step: the force evaluation at
    the end of the step (read at the next firing) sees the new velocities. As in YADE, the forces of the last
    evaluation are kept for the step's first kick (one contact evaluation per step).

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
        self.gain = as_real(gain, "gain", positive=True)
        self.max_strain_rate = as_real(max_strain_rate, "max_strain_rate", positive=True)
        self.tol = as_real(tol, "tol", positive=True)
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
        kn = as_real(kn, "kn", positive=True)
        d = as_real(diameter, "diameter", positive=True)
        dt = as_real(dt, "dt", positive=True)
        p = as_int(period, "period", 1)
        z = as_real(coordination, "coordination", positive=True)
        phi = as_real(solid_fraction, "solid_fraction", positive=True)
        xi = linear_damping_ratio(restitution)
        cn = 0.0
        if xi > 0.0:
            if mass is None:
                raise ValueError("restitution < 1 needs mass= (the dashpot coefficient 2 xi sqrt(m_eff kn))")
            cn = 2.0 * xi * math.sqrt(0.5 * as_real(mass, "mass", positive=True) * kn)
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
        if not sim.state.has_cell:
            raise ValueError("CellServo needs a periodic cell (Simulation(cell=dem.PeriodicCell(...)))")
        if not any(m == 0 for m in self._modes_goals()[0]):
            raise ValueError("CellServo without a stress goal: use CellStrainRate for a prescribed deformation")
        if any(g != 0.0 for g in self.shear_stress_goal + self.shear_rate_goal if g is not None):
            h = sim.cell.matrix
            if np.any(np.tril(h, -1) != 0.0):
                raise ValueError("shear control needs an upper-triangular cell matrix (PeriodicCell(lo, hi, tilt))")
        # the engine is rebuilt (the cell will deform; the proofs bound the images' motion with it)
        sim.state.mark_cell_deforming()
        modes, goals = self._modes_goals()
        return table_rows("cell_servo", self._trig, [modes], [goals + [self.gain, self.max_strain_rate, self.tol]])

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

    def gradient(self, stress, dt):
        """NumPy reference of the compiled law: the velocity gradient a firing sets for the stress ``stress``.

        Parameters
        ----------
        stress : (3, 3) float
            Love-Weber stress (Pa, compression positive); its symmetric part is used.
        dt : float
            Time step (s).

        Returns
        -------
        (3, 3) float
            ``L`` (1/s): ``L_aa = expm1(e_a dt) / dt`` and ``L_ab = e_ab`` (upper triangle), with
            ``e = clip(gain (sigma - goal), -max_strain_rate, max_strain_rate)`` on the stress-controlled
            components, ``e_aa = -rate`` and ``e_ab = rate`` on the rate-controlled ones.
        """
        sig = np.asarray(stress, dtype=np.float64)
        if sig.shape != (3, 3) or not np.all(np.isfinite(sig)):
            raise ValueError("stress must be a finite (3, 3) array")
        dt = as_real(dt, "dt", positive=True)
        sig = 0.5 * (sig + sig.T)
        modes, goals = self._modes_goals()
        L = np.zeros((3, 3))
        for c, (a, b) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
            if modes[c] == 0:
                e = min(max(self.gain * (sig[a, b] - goals[c]), -self.max_strain_rate), self.max_strain_rate)
            else:
                e = -goals[c] if c < 3 else goals[c]
            L[a, b] = np.expm1(e * dt) / dt if c < 3 else e
        return L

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
        tol = as_real(tol, "tol")
        atol = as_real(atol, "atol")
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

    def _restore(self, d):
        self.gain = float(d["gain"])
        self.max_strain_rate = float(d["max_strain_rate"])
        self.tol = float(d["tol"])
        self.stress_goal = [None if g is None else float(g) for g in d["stress"]]
        self.strain_rate_goal = [None if g is None else float(g) for g in d["strain_rate"]]
        self.shear_stress_goal = [None if g is None else float(g) for g in d["shear_stress"]]
        self.shear_rate_goal = [None if g is None else float(g) for g in d["shear_rate"]]

