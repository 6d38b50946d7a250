"""Local damping in a deforming periodic cell acts on the fluctuation about the mean field (YADE's
NewtonIntegrator), not on the absolute velocity, whose sign is that of the affine motion."""
import numpy as np
import pytest

import dem

DT = 1e-5


def _grain_under_gravity(damping, rate=-0.5, g=1.0, steps=200):
    """One sphere at x - o = 0.3 m in a cell compressed isotropically at ``rate`` (1/s), moving with the mean field
    (no fluctuation), pulled along +x by gravity ``g``. Returns the fluctuation velocity after ``steps`` steps."""
    L = np.diag([rate, rate, rate])
    sim = dem.Simulation(dt=DT, gravity=(g, 0.0, 0.0), damping=damping,
                         cell=dem.PeriodicCell((0, 0, 0), (1.0, 1.0, 1.0), velocity_gradient=L))
    x0 = np.array([[0.3, 0.5, 0.5]])
    sim.add_particles([0.01], x0, velocities=x0 @ L.T, material=dem.Material(density=2600.0, kn=1e5))
    sim.run(steps, progress=False)
    a = sim._ensure_engine().arrays
    return a["v"][0] - L @ a["x"][0], sim.time


@pytest.mark.parametrize("rate", [-0.5, 0.5])
def test_damping_acts_on_the_fluctuation_velocity(rate):
    lam = 0.3
    u, t = _grain_under_gravity(lam, rate=rate)
    u0, _ = _grain_under_gravity(0.0, rate=rate)
    # the fluctuation starts at rest and moves along +x: damped gravity (1 - lam) g whatever the affine sign
    # (damping the absolute velocity gives (1 + lam) g while the affine velocity -0.15 m/s dominates at rate < 0)
    assert u[0] == pytest.approx((1.0 - lam) * u0[0], rel=2e-3)      # (the first half kick: u = 0, undamped)
    assert u0[0] == pytest.approx(1.0 * t, rel=0.01)
    assert abs(u[1]) < 1e-12 and abs(u[2]) < 1e-12


def test_damped_pair_in_a_compressed_cell_conserves_the_fluctuation_momentum():
    # two overlapping spheres on one side of the cell, both moving with the mean field (affine velocities of the
    # same sign): the contact pushes them apart symmetrically, so the fluctuation momentum stays zero; damping the
    # absolute velocities would slow one and speed the other (a net body force against the deformation)
    L = np.diag([-0.5, -0.5, -0.5])
    sim = dem.Simulation(dt=DT, gravity=(0.0, 0.0, 0.0), damping=0.3,
                         cell=dem.PeriodicCell((0, 0, 0), (1.0, 1.0, 1.0), velocity_gradient=L))
    x0 = np.array([[0.30, 0.5, 0.5], [0.319, 0.5, 0.5]])
    sim.add_particles([0.01, 0.01], x0, velocities=x0 @ L.T, material=dem.Material(density=2600.0, kn=1e5))
    sim.run(300, progress=False)
    a = sim._ensure_engine().arrays
    u = a["v"] - a["x"] @ L.T
    assert u[1, 0] > 1e-4 and u[0, 0] < -1e-4
    assert abs(u[0, 0] + u[1, 0]) < 1e-9 * abs(u[1, 0])
