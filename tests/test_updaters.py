"""Compiled updaters (dem/updaters/, compiled units dem/_upd_*.pxi): servo, strain rate, radius growth, velocity
reset."""
import math

import numpy as np
import pytest

import dem
from dem import _engine, updaters
from dem.updaters import RadiusGrowth, StrainRate, VelocityReset, WallServo, compile_trigger
from morpho.shape import PolySuperellipsoid


def test_registry_matches_the_compiled_table():
    assert updaters.KINDS == _engine.UPDATER_KINDS
    assert {"ipar": updaters.IPAR, "dpar": updaters.DPAR, "state": updaters.STATE} == _engine.UPDATER_WIDTHS


def _grains_in_box(threads=1, n_side=4):
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), damping=0.3, threads=threads)
    rng = np.random.default_rng(0)
    g = np.arange(n_side) * 0.0105 + 0.006
    pos = np.array([(x, y, z) for x in g for y in g for z in g])
    pos += rng.uniform(-3e-4, 3e-4, pos.shape)
    sim.add_particles([0.005] * len(pos), pos, material=dem.Material(kn=1e5))
    side = n_side * 0.0105 + 0.006
    box = sim.add_box((0, 0, 0), (side, side, side), material=dem.Material(kn=1e6))
    return sim, box


def test_servo_drives_a_box_to_the_target_stress_in_one_compiled_run():
    sim, box = _grains_in_box()
    servo = sim.add_updater(WallServo(box, 10e3, gain=5e-6, max_velocity=0.05))
    assert [sim.walls.plane(w).mode for w in box] == ["driven"] * 6
    # one call of the compiled loop: the servo fired at every step without a Python round trip
    sim.run(15000)
    assert servo.fired == 15000
    np.testing.assert_allclose(servo.stresses, 10e3, rtol=0.01)
    # each face reads its stress over its current area (the box has shrunk)
    w = sim.walls.plane(box[0])
    assert w.area < (4 * 0.0105 + 0.006) ** 2
    assert w.stress == pytest.approx(-(w.force @ w.normal) / w.area, rel=1e-12)


def test_a_run_with_updaters_calls_no_python_per_step(python_calls):
    """Python function calls made by Simulation.run do not grow with the number of steps."""
    sim, box = _grains_in_box(n_side=3)
    servo = sim.add_updater(WallServo(box, 5e3, gain=5e-6, max_velocity=0.05))
    sim.add_updater(VelocityReset(every=7))
    sim.run(10)
    counts = [python_calls(lambda: sim.run(steps)) for steps in (10, 2000)]
    assert counts[0] == counts[1]
    assert servo.fired == 2020


def test_servo_per_axis_targets():
    sim, box = _grains_in_box()
    servo = sim.add_updater(WallServo(box, (8e3, 10e3, 12e3), gain=5e-6, max_velocity=0.05))
    np.testing.assert_array_equal(servo.stress, [8e3, 8e3, 10e3, 10e3, 12e3, 12e3])
    sim.run(20000)
    np.testing.assert_allclose(servo.stresses, [8e3, 8e3, 10e3, 10e3, 12e3, 12e3], rtol=0.01)


def test_servo_thread_count_independence():
    out = []
    for threads in (1, 2):
        sim, box = _grains_in_box(threads=threads, n_side=3)
        sim.set_velocities(np.random.default_rng(1).normal(0.0, 0.3, (27, 3)))
        sim.add_updater(WallServo(box, 5e4, gain=5e-6, max_velocity=0.25))
        sim.run(800)
        assert sim.walls.plane(box[0]).force[0] < 0.0     # the servoed walls carry contacts
        out.append((sim.positions, sim.wall_points))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])


def _empty_box():
    # one tiny grain far from the walls (no contact: the time step does not matter)
    sim = dem.Simulation(dt=1e-4, gravity=(0, 0, 0), allow_unstable_dt=True)
    sim.add_particle(0.001, (0.05, 0.05, 0.05))
    box = sim.add_box((0, 0, 0), (0.1, 0.1, 0.1))
    return sim, box


@pytest.mark.parametrize("every", [1, 5])
def test_strain_rate_gives_the_prescribed_log_length_history(every):
    sim, box = _empty_box()
    rate = -2.0
    sr = sim.add_updater(StrainRate(box, rate, axis="z", every=every))
    l0 = sr.length()
    for k in range(10):
        sim.run(5 * every)
        assert math.log(sr.length()) == pytest.approx(math.log(l0) + rate * sim.time, rel=0, abs=1e-13)
    assert sr.fired == 50
    # the two walls moved symmetrically; the other axes did not move
    p = sim.wall_points
    assert p[box[4]][2] == pytest.approx(0.1 - p[box[5]][2], rel=1e-12)
    np.testing.assert_array_equal(p[box[:4]], [(0, 0, 0), (0.1, 0.1, 0.1)] * 2)


def test_strain_rate_of_a_wall_pair_stops_at_stop():
    sim = dem.Simulation(dt=1e-4, gravity=(0, 0, 0), allow_unstable_dt=True)
    sim.add_particle(0.001, (0.5, 0, 0))
    lo = sim.add_wall((0, 0, 0), (1, 0, 0))
    hi = sim.add_wall((1, 0, 0), (-1, 0, 0))
    sr = sim.add_updater(StrainRate((lo, hi), 3.0, stop=100))
    sim.run(150)
    assert sr.fired == 100
    assert sr.length() == pytest.approx(math.exp(3.0 * 100 * 1e-4), rel=1e-13)
    np.testing.assert_array_equal(sim.walls.plane(hi).velocity, 0.0)


def test_radius_growth_sizes_masses_and_moments():
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    pse = PolySuperellipsoid((0.012, 0.008, 0.01, 0.007, 0.009, 0.006), 0.7, 1.2)
    sim.add_particle(0.01, (0, 0, 0))
    sim.add_particle(pse, (0.1, 0, 0), quaternion=(0.9, 0.1, 0.3, -0.2), angular_velocity=(3, -1, 2))
    sim.run(1)
    sh0, m0, i0, r0 = sim.shapes, sim.masses, sim.principal_moments, sim.bounding_radii
    l0 = np.linalg.norm(sim.angular_momenta[1])
    e0 = sim.energies()["kinetic_rotational"]
    off0 = sim.geometric_centres - sim.positions
    g = sim.add_updater(RadiusGrowth(1.01, every=10, until=101, start=1))
    sim.run(200)
    s = 1.01 ** 10
    assert g.fired == 10 and g.scale == pytest.approx(s, rel=1e-14)
    np.testing.assert_allclose(sim.shapes[:, :6], sh0[:, :6] * s, rtol=1e-14)
    np.testing.assert_array_equal(sim.shapes[:, 6:], sh0[:, 6:])
    np.testing.assert_allclose(sim.masses, m0 * s ** 3, rtol=1e-13)
    np.testing.assert_allclose(sim.principal_moments, i0 * s ** 5, rtol=1e-13)
    np.testing.assert_allclose(sim.bounding_radii, r0 * s, rtol=1e-14)
    # fixed angular velocity at each growth: L and the rotational energy scale as s^5 (free rotation keeps both)
    assert np.linalg.norm(sim.angular_momenta[1]) == pytest.approx(l0 * s ** 5, rel=1e-12)
    assert sim.energies()["kinetic_rotational"] == pytest.approx(e0 * s ** 5, rel=1e-6)
    # the geometric centre offset scaled with the grain (its direction turns with the free rotation)
    assert np.linalg.norm(sim.geometric_centres[1] - sim.positions[1]) == pytest.approx(
        np.linalg.norm(off0[1]) * s, rel=1e-12)


def test_radius_growth_total_is_reached_exactly():
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particle(0.01, (0, 0, 0))
    g = sim.add_updater(RadiusGrowth(1.1, total=1.5))
    sim.run(20)
    assert g.scale == 1.5 and g.fired == 5
    assert sim.shapes[0, 0] == pytest.approx(0.015, rel=1e-14)


@pytest.mark.parametrize("shape", ["sphere", "pse"])
def test_contact_with_a_wall_appears_at_the_grown_size(shape):
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    grain = 0.01 if shape == "sphere" else PolySuperellipsoid((0.01, 0.01, 0.008, 0.008, 0.01, 0.01), 0.6, 0.6)
    sim.add_particle(grain, (0, 0, 0.0105), material=dem.Material(kn=1e5))
    sim.add_wall((0, 0, 0), (0, 0, 1))
    sim.add_updater(RadiusGrowth(1.1, start=10, until=11))
    sim.run(10)
    assert len(sim.contacts()["i"]) == 0
    sim.run(1)
    c = sim.contacts()
    assert len(c["i"]) == 1 and c["kind"][0] == 1
    # the grown grain (rz- = 0.011 about its geometric centre) reaches about 0.0005 below the plane
    depth = 0.011 - sim.geometric_centres[0, 2]
    assert depth > 4e-4
    assert c["overlap"][0] == pytest.approx(depth, rel=1e-4)


def test_velocity_reset_at_the_trigger_steps_only():
    sim = dem.Simulation(dt=1e-4, gravity=(0, 0, -10.0))
    sim.add_particle(0.01, (0, 0, 0), velocity=(1, 2, 3), angular_velocity=(0, 5, 0))
    vr = sim.add_updater(VelocityReset(every=10, start=5, stop=40))
    fires = {5, 15, 25, 35}
    last = None
    v_expect = np.array([1.0, 2.0, 3.0])
    for t in range(50):
        # the reset of step t acts at the start of the step t -> t + 1
        if t in fires:
            v_expect = np.zeros(3)
            last = t
        v_expect = v_expect + np.array([0, 0, -10.0 * 1e-4])
        sim.run(1)
        np.testing.assert_allclose(sim.velocities[0], v_expect, rtol=1e-12, atol=1e-15)
        if last is None:
            assert sim.angular_velocities[0][1] == pytest.approx(5.0)
        else:
            assert np.all(sim.angular_velocities[0] == 0.0)
    assert vr.fired == 4


class _Periodic:
    """Duck-typed trigger (the protocol of dem.triggers): compiled() -> (period, phase, start, stop)."""

    def __init__(self, period, phase=0, start=0, stop=None):
        self.args = (period, phase, start, stop)

    def compiled(self):
        return self.args


def test_triggers_period_phase_start_stop():
    assert compile_trigger() == (1, 0, 0, -1)
    assert compile_trigger(7) == (7, 0, 0, -1)
    assert compile_trigger(every=3, start=4, stop=20) == (3, 4, 4, 20)
    assert compile_trigger(_Periodic(10, 3, 20, 60)) == (10, 3, 20, 60)
    sim = dem.Simulation(dt=1e-4, gravity=(0, 0, 0))
    sim.add_particle(0.01, (0, 0, 0))
    a = sim.add_updater(VelocityReset(trigger=_Periodic(10, 3, 20, 60)))    # 23, 33, 43, 53
    b = sim.add_updater(VelocityReset(every=4, start=2))                     # 2, 6, ..., 98
    c = sim.add_updater(VelocityReset(trigger=_Periodic(1, 0, 95)))         # 95 .. 99
    sim.run(100)
    assert (a.fired, b.fired, c.fired) == (4, 25, 5)


def test_bad_updater_input():
    sim, box = _empty_box()
    free = sim.add_wall((0, 0, -1), (0, 0, 1))
    mesh = sim.add_mesh(dem.walls.box_mesh((-1, -1, -1), (1, 1, -0.5)))
    with pytest.raises(ValueError, match="gain"):
        WallServo(box, 1e3, gain=0.0, max_velocity=1.0)
    with pytest.raises(TypeError, match="max_velocity"):
        WallServo(box, 1e3, gain=1.0, max_velocity="fast")
    with pytest.raises(ValueError, match="no area"):
        sim.add_updater(WallServo(free, 1e3, gain=1e-6, max_velocity=1.0))
    with pytest.raises(ValueError, match="planes only"):
        sim.add_updater(WallServo(sim.walls.mesh(mesh), 1e3, gain=1e-6, max_velocity=1.0))
    with pytest.raises(ValueError, match="one per wall"):
        sim.add_updater(WallServo(box[:2], (1e3, 2e3, 3e3, 4e3), gain=1e-6, max_velocity=1.0))
    with pytest.raises(ValueError, match="not opposite"):
        sim.add_updater(StrainRate((box[0], box[2]), 1.0))
    away = (sim.add_wall((0, 0, 2), (0, 0, -1)), sim.add_wall((0, 0, 3), (0, 0, 1)))
    with pytest.raises(ValueError, match="face each other"):
        sim.add_updater(StrainRate(away, 1.0))
    with pytest.raises(ValueError, match="one box"):
        sim.add_updater(StrainRate(box[:2], 1.0, axis=0))
    with pytest.raises(ValueError, match="axis"):
        StrainRate(box, 1.0, axis="w")
    with pytest.raises(ValueError, match="factor"):
        RadiusGrowth(-1.0)
    with pytest.raises(ValueError, match="cannot be reached"):
        RadiusGrowth(1.1, total=0.5)
    with pytest.raises(ValueError, match="every"):
        VelocityReset(every=0)
    with pytest.raises(TypeError, match="either trigger"):
        VelocityReset(every=2, trigger=_Periodic(3))
    with pytest.raises(TypeError, match="compiled"):
        VelocityReset(trigger="sometimes")
    with pytest.raises(ValueError, match="precede"):
        VelocityReset(start=10, stop=5)
    with pytest.raises(TypeError, match="dem.updaters"):
        sim.add_updater(object())
    sr = sim.add_updater(StrainRate(box, 1.0, axis=0))
    with pytest.raises(ValueError, match="already registered"):
        sim.add_updater(sr)
    with pytest.raises(ValueError, match="already driven"):
        sim.add_updater(WallServo(box, 1e3, gain=1e-6, max_velocity=1.0))
    with pytest.raises(ValueError, match="driven by"):
        sim.set_wall_velocity(box[0], (1, 0, 0))


def _full_scene(threads=1):
    sim, box = _grains_in_box(threads=threads, n_side=3)
    sim.add_updater(WallServo(box[:4], 5e3, gain=5e-6, max_velocity=0.05))
    sim.add_updater(StrainRate(box, -1.0, axis=2, every=3))
    sim.add_updater(RadiusGrowth(1.001, every=50, until=400))
    sim.add_updater(VelocityReset(every=97))
    return sim


def test_checkpoint_restart_is_bit_exact_with_updaters(tmp_path):
    ref = _full_scene()
    ref.run(600)
    sim = _full_scene()
    sim.run(250)
    sim.save_checkpoint(tmp_path / "c.npz")
    back = dem.Simulation.load_checkpoint(tmp_path / "c.npz")
    assert [type(u).__name__ for u in back.updaters] == ["WallServo", "StrainRate", "RadiusGrowth",
                                                         "VelocityReset"]
    back.run(350)
    np.testing.assert_array_equal(back.positions, ref.positions)
    np.testing.assert_array_equal(back.velocities, ref.velocities)
    np.testing.assert_array_equal(back.wall_points, ref.wall_points)
    np.testing.assert_array_equal(back.shapes, ref.shapes)
    assert [u.fired for u in back.updaters] == [u.fired for u in ref.updaters] == [600, 200, 8, 7]
    assert back.updaters[2].scale == ref.updaters[2].scale


def test_updaters_survive_an_engine_rebuild():
    sim = _full_scene()
    sim.run(100)
    sim.add_particle(0.002, (0.02, 0.02, 0.02))
    sim.run(100)
    assert [u.fired for u in sim.updaters] == [200, 67, 4, 3]


def _chasing_servo(integral_time, steps=40000, band=0.05):
    """A sphere between a plane that retreats at constant speed u (x = 1 + u t, normal -x) and a servoed plane
    (normal +x) that must follow it at u: a proportional servo lags the target by u / gain (3% here: within the
    PI servo's default band of 5%, as the creeping 5000-PSE packing lagged by 3-4%), a PI servo does not."""
    u, gain, target, area = 0.003, 1e-5, 1e4, 1e-4
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), damping=0.3)
    sim.add_particle(0.01, (0.5, 0.0, 0.0), material=dem.Material(kn=1e5))
    lo = sim.add_wall((0.49 - 1e-4, 0, 0), (1, 0, 0), area=area, material=dem.Material(kn=1e5))
    sim.add_wall((0.51, 0, 0), (-1, 0, 0), velocity=(u, 0, 0), material=dem.Material(kn=1e5))
    servo = sim.add_updater(WallServo(lo, target, gain=gain, max_velocity=1.0, integral_time=integral_time,
                                           integral_band=band))
    stress = []
    for _ in range(steps // 500):
        sim.run(500)
        stress.append(servo.stresses[0])
    return np.array(stress), u / gain, target, servo


def test_proportional_servo_lags_a_retreating_load_by_velocity_over_gain():
    stress, lag, target, servo = _chasing_servo(None)
    # the steady lag of the law v = gain (target - stress) at v = u
    np.testing.assert_allclose(stress[-20:], target - lag, rtol=1e-3)
    np.testing.assert_array_equal(servo.integrals, 0.0)


def test_pi_servo_removes_the_lag_without_wind_up():
    stress, lag, target, servo = _chasing_servo(0.02)
    assert lag == pytest.approx(0.03 * target)
    np.testing.assert_allclose(stress[-20:], target, rtol=1e-3)
    # the integral holds the velocity the proportional term no longer gives: gain I / T = u
    assert servo.integrals[0] * servo.gain / servo.integral_time == pytest.approx(0.003, rel=2e-3)
    # it only integrates within the band: the approach (from no contact, error = target) adds nothing, and the
    # stress does not overshoot
    assert stress.max() <= target * 1.01


def test_pi_servo_leaves_a_lag_beyond_its_band_to_the_proportional_term():
    stress, lag, target, servo = _chasing_servo(0.02, band=0.02)
    np.testing.assert_allclose(stress[-20:], target - lag, rtol=1e-3)
    # (only the first pass through the band on the approach added to the integral)
    assert 0.0 < servo.integrals[0] * servo.gain / servo.integral_time < 0.05 * 0.003


def test_pi_servo_checkpoint_round_trip_and_bad_input(tmp_path):
    sim, box = _grains_in_box(n_side=3)
    sim.add_updater(WallServo(box, 5e3, gain=5e-6, max_velocity=0.05, integral_time=0.01, integral_band=1.0))
    sim.run(3000)
    path = tmp_path / "c.npz"
    sim.save_checkpoint(str(path))
    sim.run(2000)
    again = dem.Simulation.load_checkpoint(str(path))
    u = again.updaters[0]
    assert (u.integral_time, u.integral_band) == (0.01, 1.0)
    again.run(2000)
    np.testing.assert_array_equal(again.positions, sim.positions)
    np.testing.assert_array_equal(u.integrals, sim.updaters[0].integrals)
    assert np.any(u.integrals != 0.0)
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="integral_time"):
            WallServo(box, 5e3, gain=5e-6, max_velocity=0.05, integral_time=bad)
    with pytest.raises(ValueError, match="integral_band"):
        WallServo(box, 5e3, gain=5e-6, max_velocity=0.05, integral_time=0.01, integral_band=0.0)
