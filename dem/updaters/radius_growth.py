"""Grains scaled about their mass centre (:class:`RadiusGrowth`; compiled part ``dem/_upd_growth.pxi``)."""
from .base import Updater, as_real, table_rows

__all__ = ["RadiusGrowth"]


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
        self.factor = as_real(factor, "factor", positive=True)
        if total is not None:
            total = as_real(total, "total", positive=True)
            if (self.factor > 1.0 and total < 1.0) or (self.factor < 1.0 and total > 1.0):
                raise ValueError(f"total {total} cannot be reached with factor {self.factor}")
        self.total = total

    def _compile(self, sim):
        return table_rows("radius_growth", self._trig, [[]], [[self.factor, 0.0 if self.total is None else self.total]],
                     state=[1.0])

    @property
    def scale(self):
        """float: cumulative scale applied so far."""
        return 1.0 if self._sim is None else float(self._table("state")[0, 0])

    def _params(self):
        return {"factor": self.factor, "total": self.total}

    def _restore(self, d):
        self.factor = float(d["factor"])
        self.total = d["total"]

