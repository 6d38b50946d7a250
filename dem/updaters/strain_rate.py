"""Two opposite planes at a true strain rate (:class:`StrainRate`; compiled part ``dem/_upd_strain.pxi``)."""
from .base import Updater, as_int, as_real, planes_of, table_rows

__all__ = ["StrainRate"]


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
        self.rate = as_real(rate, "rate")
        if axis is not None:
            if isinstance(axis, str):
                if axis not in ("x", "y", "z"):
                    raise ValueError(f"axis must be 0, 1, 2, 'x', 'y' or 'z', got {axis!r}")
                axis = "xyz".index(axis)
            axis = as_int(axis, "axis", 0)
            if axis > 2:
                raise ValueError(f"axis must be 0, 1 or 2, got {axis}")
        self.axis = axis
        self._planes = None

    def _compile(self, sim):
        planes = planes_of(sim, self.walls)
        if self.axis is not None:
            box = sim.walls.box_of(planes[0])
            if box is None or sorted(planes) != sorted(w for w in box if w >= 0):
                raise ValueError("axis= needs walls to be the planes of one box (the list of add_box)")
            pair = [box[2 * self.axis], box[2 * self.axis + 1]]
            if -1 in pair:
                raise ValueError("the open top of a box has no wall to move")
        else:
            if len(planes) != 2:
                raise ValueError(f"StrainRate needs two planes (lo, hi) or a box with axis=, got {len(planes)}")
            pair = planes
        n = sim.walls.normals
        if float(n[pair[0]] @ n[pair[1]]) > -1.0 + 1e-9:
            raise ValueError(f"planes {pair[0]} and {pair[1]} are not opposite (their normals must be antiparallel)")
        p = sim.wall_points
        if float((p[pair[1]] - p[pair[0]]) @ n[pair[0]]) <= 0.0:
            raise ValueError(f"planes {pair[0]} and {pair[1]} do not face each other")
        self._planes = pair
        return table_rows("strain_rate", self._trig, [pair], [[self.rate]])

    def _driven_walls(self):
        return list(self._planes or [])

    def length(self):
        """float: the current distance between the two planes (m)."""
        if self._sim is None:
            raise RuntimeError(f"{self!r} is not registered (Simulation.add_updater)")
        p = self._sim.wall_points
        n = self._sim.walls.normals[self._planes[0]]
        return float((p[self._planes[1]] - p[self._planes[0]]) @ n)

    def _params(self):
        return {"walls": self._planes if self._planes is not None else self.walls, "rate": self.rate}

    def _restore(self, d):
        self.walls = list(d["walls"])
        self._planes = list(d["walls"])
        self.rate = float(d["rate"])
        self.axis = None

