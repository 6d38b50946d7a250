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
        self.gain = as_real(gain, "gain", positive=True)
        self.max_velocity = as_real(max_velocity, "max_velocity", positive=True)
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
            dpar.append([t, self.gain, self.max_velocity, area])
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

    def _params(self):
        return {"walls": self._planes if self._planes is not None else self.walls,
                "stress": self.stress.tolist(), "gain": self.gain, "max_velocity": self.max_velocity}

    def _restore(self, d):
        self.walls = list(d["walls"])
        self._planes = list(d["walls"])
        self.stress = np.asarray(d["stress"], dtype=np.float64)
        self.gain = float(d["gain"])
        self.max_velocity = float(d["max_velocity"])

