"""Stress-controlled planes (:class:`WallServo`; compiled part ``dem/_upd_servo.pxi``)."""
import math

import numpy as np

from .base import Updater, as_real, planes_of, table_rows

__all__ = ["WallServo"]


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

    With ``integral_time`` T the law is proportional-integral: ``v = clip(gain (e + I / T), ...)`` with
    ``e = target - stress`` and ``I`` its integral over time, accumulated only while ``|e| <= integral_band |target|``
    and the velocity is not at the cap (no wind-up on the approach: measured on 400 frictionless PSEs closing from
    e 1.49, a servo integrating all the way overshot 10 kPa to 20.9 kPa). A proportional servo holding a specimen
    that creeps at velocity ``u`` lags the target by ``u / gain``; the integral term removes that lag over a few T
    (choose T long against the specimen's response, e.g. thousands of steps). A lag larger than the band is left
    to the proportional term (raise the gain or the band).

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
    integral_time : float, optional
        T (s), > 0; None (default): proportional only.
    integral_band : float
        Relative stress error within which the integral accumulates (default 0.05).
    """

    kind = "servo"

    def __init__(self, walls, stress, gain, max_velocity, trigger=None, every=None, start=None, stop=None,
                 integral_time=None, integral_band=0.05):
        super().__init__(trigger, every, start, stop)
        self.walls = walls
        try:
            st = np.asarray(stress, dtype=np.float64)
        except (TypeError, ValueError):
            raise TypeError("stress must be a number or a sequence of numbers") from None
        if st.ndim > 1 or not np.all(np.isfinite(st)):
            raise ValueError("stress must be a finite number or a 1-D sequence of finite numbers")
        self.stress = st
        self.gain = as_real(gain, "gain", positive=True)
        self.max_velocity = as_real(max_velocity, "max_velocity", positive=True)
        self.integral_time = None if integral_time is None else as_real(integral_time, "integral_time",
                                                                        positive=True)
        self.integral_band = as_real(integral_band, "integral_band", positive=True)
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
                box = sim.walls.box_of(w)
                if box is None:
                    raise ValueError(f"3 per-axis stresses need the faces of a box; plane {w} is in none")
                out.append(st[box.index(w) // 2])
            return np.array(out)
        raise ValueError(f"stress must be one value, {len(planes)} (one per wall) or 3 (per box axis), got "
                         f"{len(st)}")

    def _compile(self, sim):
        planes = planes_of(sim, self.walls)
        targets = self._targets(sim, planes)
        ipar, dpar = [], []
        for w, t in zip(planes, targets):
            area = sim.walls.given_area(w)
            aw = sim.walls.face_walls(w)
            if math.isfinite(area):
                ipar.append([w, -1, -1, -1, -1])
            elif aw is not None:
                ipar.append([w] + aw)
                area = 0.0
            else:
                raise ValueError(f"plane {w} has no area for its stress: give area= to add_wall (a box face of an "
                                 f"open box has no height either)")
            dpar.append([t, self.gain, self.max_velocity, area,
                         0.0 if self.integral_time is None else 1.0 / self.integral_time, self.integral_band])
        self._planes = planes
        self.stress = targets
        return table_rows("servo", self._trig, ipar, dpar)

    def _driven_walls(self):
        return list(self._planes or [])

    @property
    def stresses(self):
        """(k,) float: the current normal stress of each servoed plane (Pa, compression > 0)."""
        if self._sim is None:
            raise RuntimeError(f"{self!r} is not registered (Simulation.add_updater)")
        return np.array([self._sim.walls.plane(w).stress for w in self._planes])

    @property
    def integrals(self):
        """(k,) float: the integral of the stress error of each plane (Pa s; zeros without ``integral_time``)."""
        return np.array(self._table("state")[:, 0])

    def _params(self):
        d = {"walls": self._planes if self._planes is not None else self.walls,
             "stress": self.stress.tolist(), "gain": self.gain, "max_velocity": self.max_velocity}
        if self.integral_time is not None:
            d["integral_time"] = self.integral_time
            d["integral_band"] = self.integral_band
        return d

    def _restore(self, d):
        self.walls = list(d["walls"])
        self._planes = list(d["walls"])
        self.stress = np.asarray(d["stress"], dtype=np.float64)
        self.gain = float(d["gain"])
        self.max_velocity = float(d["max_velocity"])
        it = d.get("integral_time")
        self.integral_time = None if it is None else float(it)
        self.integral_band = float(d.get("integral_band", 0.05))

