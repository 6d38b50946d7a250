"""Velocities set to zero (:class:`VelocityReset`; compiled part ``dem/_upd_vreset.pxi``)."""
from .base import Updater, table_rows

__all__ = ["VelocityReset"]


class VelocityReset(Updater):
    """Linear and angular velocities (and momenta) of every grain set to zero at each firing."""

    kind = "velocity_reset"

    def __init__(self, every=None, trigger=None, start=None, stop=None):
        super().__init__(trigger, every, start, stop)

    def _compile(self, sim):
        return table_rows("velocity_reset", self._trig, [[]], [[]])

    def _params(self):
        return {}
