"""The Hertz-Mindlin normal law on PSEs (``dem/_law_hertz.pxd``): energy-consistent collisions through the
contact's frozen curvature radius, which survives list rebuilds and checkpoints, and is exact for spheres."""
import numpy as np
import pytest

import dem
from morpho.transforms import random_quaternions


def _collision(eps, model="hertz_mindlin", seed=1, dt=2e-7, checkpoint=None):
    rng = np.random.default_rng(seed)
    sim = dem.Simulation(dt=dt, gravity=(0, 0, 0), contact_model=model)
    mat = dem.Material(density=2650.0, youngs_modulus=5e7, poisson_ratio=0.25, kn=2e4, restitution=1.0)
    q = random_quaternions(2, seed=seed)
    sim.add_particle(np.r_[rng.uniform(2e-3, 4e-3, 6), eps, eps], (0, 0, 0), q[0], velocity=(0.5, 0.05, 0),
                     angular_velocity=(3, -5, 10), material=mat)
    sim.add_particle(np.r_[rng.uniform(2e-3, 4e-3, 6), eps, eps], (0.012, 0.001, 0.0005), q[1],
                     velocity=(-0.5, 0, 0.02), angular_velocity=(-8, 2, 0), material=mat)
    return sim


def _run_collision(sim, radii=None):
    e0 = sim.energies()["total"]
    touched = False
    for _ in range(2000):
        sim.run(100)
        c = sim.contacts()
        if len(c["i"]):
            touched = True
            if radii is not None:
                radii.extend(c["curvature_radius"].tolist())
        elif touched:
            break
    assert touched
    return (sim.energies()["total"] - e0) / e0


@pytest.mark.parametrize("eps", [0.1, 0.5, 1.0, 1.5, 1.9, 1.95])
def test_hertz_pse_collision_conserves_energy(eps):
    """Frictionless, e = 1: kinetic + elastic energy after the collision equals that before, to below 0.1%
    (before the fix: +2.6% at eps 0.5, +48% at eps 1.9 for this pair)."""
    radii = []
    err = _run_collision(_collision(eps), radii)
    assert abs(err) < 1e-3
    # the radius is frozen for the whole contact
    assert len(radii) > 3 and np.all(np.array(radii) == radii[0]) and radii[0] > 0.0


def test_hertz_frozen_radius_survives_rebuild_and_checkpoint(tmp_path):
    a = _collision(1.5)
    while not len(a.contacts()["i"]):
        a.run(200)
    a.run(300)
    r0 = a.contacts()["curvature_radius"][0]
    path = tmp_path / "mid_contact.npz"
    a.save_checkpoint(path)
    b = dem.Simulation.load_checkpoint(path)
    assert b.contacts()["curvature_radius"][0] == r0
    a._ensure_engine().request_rebuild()
    a.run(1)
    b.run(1)
    assert a.contacts()["curvature_radius"][0] == r0
    a.run(3000)
    b.run(3000)
    for k in ("positions", "velocities", "quaternions", "angular_velocities"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert a.energies() == b.energies()


def test_hertz_sphere_radius_is_exact():
    sim = dem.Simulation(dt=1e-7, gravity=(0, 0, 0), contact_model="hertz_mindlin")
    mat = dem.Material(density=2650.0, youngs_modulus=5e7, restitution=1.0)
    sim.add_particle(0.003, (0, 0, 0), material=mat)
    sim.add_particle(0.002, (0.00499, 0, 0), material=mat)
    assert sim.contacts()["curvature_radius"][0] == pytest.approx(0.003 * 0.002 / 0.005, rel=1e-15)
