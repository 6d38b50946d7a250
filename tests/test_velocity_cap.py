"""The compiled speed limit ``dem.updaters.VelocityCap`` (dem/updaters/velocity_cap.py, dem/_upd_vcap.pxi): grains
above the caps are scaled down to them (direction kept, energy removed counted), grains below are untouched bit for
bit, the record survives checkpoints, and a grain shot out of a strongly overlapping pair is held to the cap."""
import math

import numpy as np
import pytest

import dem
from dem.updaters import VelocityCap, updater_from_dict

R = 0.01


def _free(v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)):
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particle(R, (0, 0, 0), velocity=v, angular_velocity=w, material=dem.Material(kn=1e5))
    sim.add_particle(R, (0.1, 0, 0), material=dem.Material(kn=1e5))
    return sim


def test_a_fast_grain_is_scaled_to_the_cap_direction_kept():
    v0 = np.array([3.0, -4.0, 0.0])                      # |v| = 5
    sim = _free(v=v0)
    cap = sim.add_updater(VelocityCap(1.0, every=1))
    sim.run(1)
    v = sim.velocities[0]
    assert np.linalg.norm(v) == pytest.approx(1.0, rel=1e-14)
    assert np.allclose(v / np.linalg.norm(v), v0 / 5.0, rtol=0, atol=1e-15)
    assert np.array_equal(sim.velocities[1], np.zeros(3))            # the grain at rest is left alone
    m = sim.particles.masses[0]
    assert cap.capped == 1 and cap.total_capped == 1 and cap.fired == 1
    assert cap.energy_removed == pytest.approx(0.5 * m * (25.0 - 1.0), rel=1e-14)
    sim.run(3)
    assert cap.capped == 0 and cap.total_capped == 1 and cap.fired == 4


def test_the_angular_cap_scales_the_angular_momentum():
    sim = _free(w=(0.0, 0.0, 100.0))
    cap = sim.add_updater(VelocityCap(math.inf, max_angular_velocity=10.0, every=1))
    sim.run(1)
    L = sim.particles.angular_momenta[0]
    inertia = sim.particles.principal_moments[0, 0]
    assert L[2] / inertia == pytest.approx(10.0, rel=1e-14) and L[0] == L[1] == 0.0
    assert cap.energy_removed == pytest.approx(0.5 * inertia * (100.0 ** 2 - 10.0 ** 2), rel=1e-12)


def test_caps_above_every_speed_change_nothing():
    def run(with_cap):
        sim = dem.Simulation(dt=1e-5, gravity=(0, 0, -9.81))
        rng = np.random.default_rng(3)
        pos = np.array([(x, y, 0.03) for x in (0.0, 0.021, 0.042) for y in (0.0, 0.021)]) + rng.uniform(
            -1e-3, 1e-3, (6, 3))
        sim.add_particles([R] * 6, pos, material=dem.Material(kn=1e5, friction=0.3, restitution=0.5),
                          velocities=rng.uniform(-0.3, 0.3, (6, 3)))
        sim.add_wall((0, 0, 0), (0, 0, 1), material=dem.Material(kn=1e6, friction=0.3))
        if with_cap:
            cap = sim.add_updater(VelocityCap(50.0, max_angular_velocity=1e4, every=1))
        sim.run(600)
        if with_cap:
            assert cap.fired == 600 and cap.total_capped == 0 and cap.energy_removed == 0.0
        return sim.positions, sim.velocities, sim.particles.angular_momenta

    for a, b in zip(run(False), run(True)):
        assert np.array_equal(a, b)


def test_a_grain_shot_out_of_an_overlap_is_held_to_the_cap():
    def run(cap):
        sim = dem.Simulation(dt=2e-6, gravity=(0, 0, 0), allow_unstable_dt=True)
        mat = dem.Material(kn=1e6)
        sim.add_particle(R, (0, 0, 0), material=mat)
        sim.add_particle(R, (1.2 * R, 0, 0), material=mat)          # 40 % overlap: a huge elastic energy
        if cap:
            sim.add_updater(VelocityCap(0.5, every=1))
        sim.run(10000)
        return float(np.max(np.linalg.norm(sim.velocities, axis=1)))

    free, capped = run(False), run(True)
    assert free > 10.0                     # the pair explodes apart
    assert capped <= 0.5 * (1 + 1e-12)     # (separated: no force after the last firing)


def test_record_and_checkpoint(tmp_path):
    u = VelocityCap(2.0, max_angular_velocity=30.0, every=4, start=8, stop=100)
    back = updater_from_dict(u.to_dict())
    assert type(back) is VelocityCap and back.to_dict() == u.to_dict() and back.trigger == (4, 8, 8, 100)
    sim = _free(v=(5.0, 0, 0))
    cap = sim.add_updater(VelocityCap(1.0, every=2))
    sim.run(3)
    sim.save_checkpoint(tmp_path / "c.npz")
    again = dem.Simulation.load_checkpoint(tmp_path / "c.npz")
    (c2,) = again.updaters
    assert isinstance(c2, VelocityCap) and c2.max_velocity == 1.0 and c2.fired == cap.fired == 2
    assert c2.energy_removed == cap.energy_removed
    sim.run(5)
    again.run(5)
    assert np.array_equal(sim.positions, again.positions) and c2.fired == cap.fired


def test_bad_caps_are_refused():
    with pytest.raises(ValueError, match="max_velocity must be finite and > 0"):
        VelocityCap(0.0)
    with pytest.raises(TypeError, match="max_velocity"):
        VelocityCap("fast")
    with pytest.raises(ValueError, match="max_angular_velocity"):
        VelocityCap(1.0, max_angular_velocity=-1.0)
