"""Boundaries of the element tests: the rigid-wall box (:class:`WallBoundary`, servo walls) and the periodic
cell (:class:`CellBoundary`, cell servo), each giving the specimen's lengths, volume and wall stresses and the
updaters of the consolidation and of the shear (drained: lateral stress held; undrained: constant volume); the
servo gains (:func:`servo_gain`, :data:`CELL_GAIN_SCALE`, :func:`cell_retune`)."""
import math

import numpy as np

from ..updaters import KINDS, CellServo, CellStrainRate, StrainRate, WallServo

__all__ = ["WallBoundary", "CellBoundary", "boundary_of", "servo_gain", "consolidation_gain", "cell_retune",
           "cell_affine_modulus", "CELL_GAIN_SCALE", "CELL_GAIN_PRODUCT"]


def servo_gain(config, kn, d_min):
    """Default servo gain (m/s per Pa): ``servo_gain_factor * 0.8 d_min^2 / (dt kn)`` (module docstring), or
    ``config.servo_gain`` when given.

    Parameters
    ----------
    config : TriaxialConfig
    kn : float
        Grain-wall normal stiffness (N/m).
    d_min : float
        Smallest volume-equivalent grain diameter (m).
    """
    if config.servo_gain is not None:
        return float(config.servo_gain)
    return config.servo_gain_factor * 0.8 * d_min ** 2 / (config.dt * kn)


# ---------------------------------------------------------------------------------------------------- boundary
class WallBoundary:
    """The rigid-wall box: its lengths, volume, stresses and servo updaters."""

    name = "walls"

    def __init__(self, sim):
        boxes = sim.walls.box_indices
        if not boxes:
            raise ValueError("the simulation has no box (Simulation.add_box)")
        self.box = boxes[0]
        self.sim = sim

    def lengths(self):
        p = self.sim.wall_points
        return np.array([p[self.box[2 * a + 1]][a] - p[self.box[2 * a]][a] for a in range(3)])

    def bounds(self):
        p = self.sim.wall_points
        lo = np.array([p[self.box[2 * a]][a] for a in range(3)])
        hi = np.array([p[self.box[2 * a + 1]][a] for a in range(3)])
        return lo, hi

    def volume(self):
        return float(np.prod(self.lengths()))

    def wall_stresses(self):
        """(3,): mean normal stress of the two faces of each axis (Pa, compression > 0)."""
        w = self.sim.walls
        return np.array([0.5 * (w.plane(self.box[2 * a]).stress + w.plane(self.box[2 * a + 1]).stress)
                         for a in range(3)])

    def consolidation(self, config, gain):

        vmax = 0.5 * config.consolidation_max_strain_rate * float(np.mean(self.lengths()))
        ti = None if config.servo_integral_steps is None else config.servo_integral_steps * config.dt
        return [WallServo(self.box, config.confining, gain, vmax, every=1, integral_time=ti)]

    def wall_contacts(self):
        """(6,) int: grain contacts on each face of the box at the last force evaluation."""
        c = self.sim.contacts()
        w = c["j"][c["kind"] == 1]
        return np.array([int(np.sum(w == p)) for p in self.box])

    def shear_gain(self, config, kn_wall, d_mean=None):
        """Servo gain of the lateral walls in shear from the measured wall stiffness (module docstring)."""
        if config.servo_gain is not None:
            return float(config.servo_gain)
        nc = self.wall_contacts()[:4]
        L = self.lengths()
        area = np.array([L[1] * L[2], L[1] * L[2], L[0] * L[2], L[0] * L[2]])
        k_over_a = np.maximum(nc, 1) * kn_wall / area
        return config.servo_gain_factor / (config.dt * float(np.max(k_over_a)))

    def shear(self, config, gain, start, stop):

        if config.drainage == "undrained":
            # constant volume: each lateral pair opens at half the axial rate (exact exp per step: V constant)
            return [StrainRate(self.box, -config.strain_rate, axis=2, every=1, start=start, stop=stop),
                    StrainRate(self.box, 0.5 * config.strain_rate, axis=0, every=1, start=start, stop=stop),
                    StrainRate(self.box, 0.5 * config.strain_rate, axis=1, every=1, start=start, stop=stop)]
        rate = config.lateral_max_strain_rate or 2.0 * config.strain_rate
        vmax = 0.5 * rate * float(np.mean(self.lengths()[:2]))
        lateral = self.box[:4]
        return [StrainRate(self.box, -config.strain_rate, axis=2, every=1, start=start, stop=stop),
                WallServo(lateral, config.confining, gain, vmax, every=1, start=start, stop=stop)]


#: extra factor of the default cell-servo gain: the estimate of :meth:`dem.updaters.CellServo.max_stable_gain` is
#: for spheres (Z = 6, branch = diameter); on 800 PSEs (Z 7.1, friction 0.2, kt = kn) the gain at
#: ``servo_gain_factor`` 0.5 reached 100 kPa and then diverged (stresses 5% apart, unbalanced force 0.05, kinetic
#: energy 4e-8 -> 4e-4 J in 6000 steps), while 0.25 and 0.125 converged in 6000 steps
CELL_GAIN_SCALE = 0.5


class CellBoundary:
    """The periodic cell (orthorhombic): its lengths, volume and the cell servo (:class:`dem.updaters.CellServo`,
    Love-Weber stress of the contacts)."""

    name = "periodic"

    def __init__(self, sim):
        if not sim.state.has_cell:
            raise ValueError("the simulation has no periodic cell")
        self.sim = sim

    def lengths(self):
        return np.diag(self.sim.cell.matrix).copy()

    def bounds(self):
        c = self.sim.cell
        return np.asarray(c.origin, float).copy(), np.asarray(c.origin, float) + np.diag(c.matrix)

    def volume(self):
        return float(self.sim.cell.volume)

    def wall_stresses(self):
        return np.full(3, math.nan)

    def wall_contacts(self):
        return np.zeros(6, int)

    @staticmethod
    def gain(config, kn, d_mean):
        """Cell-servo gain (1/(Pa s)): ``CELL_GAIN_SCALE x servo_gain_factor`` x
        :meth:`dem.updaters.CellServo.max_stable_gain` of a dense packing (``Z = 6``, ``phi = 0.64``: an upper
        bound of the moduli, so a conservative gain), or ``config.servo_gain``."""
        if config.servo_gain is not None:
            return float(config.servo_gain)
        return CELL_GAIN_SCALE * config.servo_gain_factor * CellServo.max_stable_gain(kn, d_mean, config.dt)

    def consolidation(self, config, gain):
        return [CellServo(stress=config.confining, gain=gain, max_strain_rate=config.consolidation_max_strain_rate,
                          every=1)]

    def shear_gain(self, config, kn, d_mean):
        return self.gain(config, kn, d_mean)

    def shear(self, config, gain, start, stop):
        rate = config.lateral_max_strain_rate or 2.0 * config.strain_rate
        if config.drainage == "undrained":
            # constant volume: the lateral diagonal of the velocity gradient at -axial / 2 (exact exp per step)
            r = config.strain_rate
            return [CellStrainRate(rates=(0.5 * r, 0.5 * r, -r), every=1, start=start, stop=stop)]
        c = config.confining
        return [CellServo(stress=(c, c, None), strain_rate=(None, None, config.strain_rate), gain=gain,
                          max_strain_rate=rate, every=1, start=start, stop=stop)]


#: ``gain x M x dt`` of the measured cell-servo gain (``TriaxialConfig.cell_gain``): half of the bound ``1`` above
#: which the proportional servo oscillated (729 frictional PSEs: stable at 0.65, a period-2 oscillation at 1.3)
CELL_GAIN_PRODUCT = 0.5


def cell_affine_modulus(sim, kn, kt):
    """Largest eigenvalue (Pa) of the affine stiffness of a periodic specimen's contact network against the
    diagonal strains, ``M_ab = (1/V) sum_c l_a l_b [(kn - kt) n_a n_b + kt delta_ab]`` (``l`` the branch vector
    through the periodic image, ``n`` the contact normal, ``V`` the cell volume; pass ``kt = 0`` for frictionless
    grains); 0 without contacts."""
    c = sim.contacts()
    pair = c["kind"] == 0
    if not np.any(pair):
        return 0.0
    x = sim.positions
    n = c["normal"][pair]
    ln = x[c["j"][pair]] + c["image"][pair] @ np.asarray(sim.cell.matrix).T - x[c["i"][pair]]
    m = (kn - kt) * np.einsum("ca,cb,ca,cb->ab", ln, ln, n, n) + kt * np.diag(np.sum(ln * ln, axis=0))
    return float(np.linalg.eigvalsh(m / sim.cell.volume).max())


def cell_retune(sim, config, info, friction):
    """Set the gain of the cell servo rows of ``sim`` to ``min(default, CELL_GAIN_PRODUCT / (M dt))`` (M from
    :func:`cell_affine_modulus`; ``TriaxialConfig.cell_gain``). The updater table is part of the checkpoint, so a
    resumed run carries the same gain."""
    table = sim.state.updater_table
    if config.boundary != "periodic" or config.cell_gain != "measured" or config.servo_gain is not None or \
            table is None:
        return
    rows = np.flatnonzero(table["kind"] == KINDS["cell_servo"])
    if not len(rows):
        return
    g = CellBoundary.gain(config, info["kn"], info["d_mean"])
    m = cell_affine_modulus(sim, info["kn"], info["kt"] if friction > 0 else 0.0)
    if m > 0:
        g = min(g, CELL_GAIN_PRODUCT / (m * config.dt))
    sim.state.set_updater_value("dpar", rows, 6, g)


def boundary_of(sim, config):
    return WallBoundary(sim) if config.boundary == "walls" else CellBoundary(sim)


def consolidation_gain(sim, config, info):
    """The servo gain of the consolidation: :meth:`CellBoundary.gain` in a periodic cell, else
    :func:`servo_gain` of the grain-wall stiffness and the smallest grain."""
    if config.boundary == "periodic":
        return CellBoundary.gain(config, info["kn"], info["d_mean"])
    return servo_gain(config, info["kn_wall"], info["d_min"])
