"""Speed limit of every grain (:class:`VelocityCap`; compiled part ``dem/_upd_vcap.pxi``)."""
import math

from .base import Updater, as_real, table_rows

__all__ = ["VelocityCap"]


class VelocityCap(Updater):
    """Cap the speed of every grain at each firing: a guard against grains shot out of a packing.

    Generating a packing (grains placed with overlaps, a growth stage, a servo that overshoots) can hand a few
    grains a huge elastic energy; one fast grain then crosses the skin in a step and spoils the whole run. At each
    firing every grain whose speed ``|v|`` exceeds ``max_velocity`` gets ``v`` scaled down to it (direction kept),
    and with ``max_angular_velocity`` every grain whose ``|w|`` exceeds it gets its angular momentum (and angular
    velocity) scaled likewise -- LIGGGHTS' ``fix nve/limit``, as a compiled updater with a trigger. Grains below
    the caps (to ``1e-12`` relative: a grain capped before, to rounding) are untouched (bit for bit), so a cap
    above every speed of a run changes nothing.

    The kinetic energy removed, ``m (|v|^2 - vmax^2) / 2`` and ``w.L (1 - f^2) / 2`` (``f`` the angular scale), is
    summed in :attr:`energy_removed` (it is not part of the engine's ``dissipated`` balance).

    Parameters
    ----------
    max_velocity : float
        Speed cap (m/s), > 0; ``inf`` leaves the linear velocity alone.
    max_angular_velocity : float, optional
        Angular speed cap (rad/s), > 0; None (default) or ``inf``: none.
    trigger, every, start, stop
        See :mod:`dem.updaters`.
    """

    kind = "velocity_cap"

    def __init__(self, max_velocity, max_angular_velocity=None, trigger=None, every=None, start=None, stop=None):
        super().__init__(trigger, every, start, stop)
        self.max_velocity = self._cap(max_velocity, "max_velocity")
        self.max_angular_velocity = (math.inf if max_angular_velocity is None
                                     else self._cap(max_angular_velocity, "max_angular_velocity"))

    @staticmethod
    def _cap(v, name):
        if isinstance(v, float) and v == math.inf:
            return v
        return as_real(v, name, positive=True)

    def _compile(self, sim):
        return table_rows("velocity_cap", self._trig, [[]], [[self.max_velocity, self.max_angular_velocity]])

    def _state(self):
        return self._table("state")[0]

    @property
    def capped(self):
        """int: grains whose speed (linear or angular) was capped at the last firing."""
        return 0 if self._sim is None else int(self._state()[0])

    @property
    def total_capped(self):
        """int: grain caps summed over every firing."""
        return 0 if self._sim is None else int(self._state()[2])

    @property
    def energy_removed(self):
        """float: kinetic energy taken out by the caps so far (J)."""
        return 0.0 if self._sim is None else float(self._state()[1])

    def _params(self):
        return {"max_velocity": self.max_velocity, "max_angular_velocity": self.max_angular_velocity}

    def _restore(self, d):
        self.max_velocity = float(d["max_velocity"])
        self.max_angular_velocity = float(d["max_angular_velocity"])
