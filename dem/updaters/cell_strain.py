"""Prescribed deformation of the periodic cell (:class:`CellStrainRate`; compiled part
``dem/_upd_cell_strain.pxi``)."""
import numpy as np

from .base import Updater, table_rows

__all__ = ["CellStrainRate"]


class CellStrainRate(Updater):
    """Prescribed deformation of the periodic cell (:class:`dem.PeriodicCell`) inside the step loop.

    At each firing the cell's velocity gradient becomes ``L_aa = expm1(r_a dt) / dt`` on the diagonal (so every
    step multiplies the cell along axis ``a`` by exactly ``exp(r_a dt)``: true strain rate ``d ln H_a / dt = r_a``)
    and ``L_xy, L_xz, L_yz`` from ``shear`` (simple shear, exact for the integrator's ``h <- (I + dt L) h``); the
    particle velocities get the jump ``(L_new - L_old)(x - origin)`` of the mean field, as YADE's
    ``PeriTriaxController`` / ``homoDeform``. At the trigger's ``stop`` the gradient returns to 0 (with the
    opposite jump). The new gradient acts from the step's kick and drift on; the forces of the last evaluation are
    kept (YADE's order: one contact evaluation per step). The proofs reused across steps stay on (the engine bounds
    the images' motion with the cell).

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
        if not sim.state.has_cell:
            raise ValueError("CellStrainRate needs a periodic cell (Simulation(cell=dem.PeriodicCell(...)))")
        # the engine is rebuilt (the cell will deform; the proofs bound the images' motion with it)
        sim.state.mark_cell_deforming()
        return table_rows("cell_strain", self._trig, [[]], [list(self.rates) + list(self.shear)])

    def _params(self):
        return {"rates": self.rates.tolist(), "shear": self.shear.tolist()}

    def _restore(self, d):
        self.rates = np.asarray(d["rates"], dtype=np.float64)
        self.shear = np.asarray(d["shear"], dtype=np.float64)

