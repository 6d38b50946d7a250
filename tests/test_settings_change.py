"""Run settings changed on a simulation that has run take effect at the next step (they were silently ignored by an
engine already built: ``sim.dt = ...`` after a run kept stepping with the old dt while ``sim.time`` counted the new
one); a change of dt keeps the clock continuous, also through checkpoints."""
import json

import numpy as np
import pytest

import dem
from dem.checkpoint import read_checkpoint


def _drop(dt=1e-4, n=2):
    sim = dem.Simulation(dt=dt)
    mat = dem.Material(density=2600.0, kn=1e4, kt=5e3, friction=0.5, restitution=0.5)
    for k in range(n):
        sim.add_particle(0.01, (0.0, 0.0, 0.05 + 0.03 * k), material=mat)
    return sim


def test_dt_changed_after_a_run_is_used_and_the_clock_stays_continuous():
    sim = _drop(1e-4)
    sim.run(10, progress=False)
    sim.dt = 1e-5
    sim.run(10, progress=False)
    assert sim.step == 20
    assert sim.time == pytest.approx(10 * 1e-4 + 10 * 1e-5, rel=1e-12)
    # free fall (no contact yet): v = -g t over the two steps sizes
    assert sim.velocities[1, 2] == pytest.approx(-9.81 * (10 * 1e-4 + 10 * 1e-5), rel=1e-9)


def test_dt_set_before_the_first_step_gives_the_bits_of_the_constructor():
    a = _drop(1e-4)
    a.critical_time_step()          # builds the engine
    a.dt = 2e-5
    b = _drop(2e-5)
    for sim in (a, b):
        sim.run(300, progress=False)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.time == b.time


def test_checkpoint_after_a_dt_change_resumes_bit_identically(tmp_path):
    a = _drop(1e-4)
    a.run(50, progress=False)
    a.dt = 3e-5
    a.run(40, progress=False)
    path = tmp_path / "c.npz"
    a.save_checkpoint(str(path))
    meta = json.loads(str(read_checkpoint(str(path))["meta"]))
    assert meta["scalars"]["step_base"] == 50 and meta["scalars"]["time_base"] == pytest.approx(50 * 1e-4)
    b = dem.Simulation.load_checkpoint(str(path))
    assert b.dt == a.dt and b.time == a.time
    a.run(500, progress=False)
    b.run(500, progress=False)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)
    assert a.time == b.time


def test_a_run_with_one_dt_keeps_time_step_times_dt_and_no_clock_base(tmp_path):
    sim = _drop(1e-4)
    sim.run(77, progress=False)
    assert sim.time == 77 * 1e-4
    meta = json.loads(str(sim.state.snapshot()["meta"]))
    assert "time_base" not in meta["scalars"] and "step_base" not in meta["scalars"]


def test_gravity_and_damping_changed_after_a_run_take_effect():
    sim = _drop(1e-4, n=1)
    sim.run(10, progress=False)
    v0 = sim.velocities[0, 2]
    sim.gravity = (0.0, 0.0, 0.0)
    sim.run(10, progress=False)
    assert sim.velocities[0, 2] == v0           # no more acceleration
    sim.gravity = (0.0, 0.0, -1.0)
    sim.damping = 0.5
    sim.run(10, progress=False)
    # local damping of a free grain: the force is reduced by 0.5 |F| (acceleration halved)
    assert sim.velocities[0, 2] == pytest.approx(v0 - 0.5 * 1.0 * 10 * 1e-4, rel=1e-9)


def test_accuracy_sets_the_tolerances():
    sim = _drop()
    sim.run(5, progress=False)
    sim.accuracy = "precise"
    assert sim.tolerances["e_l"] == 1e-6 and sim.accuracy == "precise"
    with pytest.raises(ValueError, match="accuracy"):
        sim.accuracy = "exact"


@pytest.mark.parametrize("name, value, err", [("dt", 0.0, ValueError), ("dt", float("nan"), ValueError),
                                              ("dt", "1e-5", TypeError), ("damping", 1.0, ValueError),
                                              ("skin", -1.0, ValueError), ("contact_model", "nope", ValueError),
                                              ("tolerances", 3, TypeError), ("gravity", (0, 0), ValueError)])
def test_bad_settings_are_refused_and_leave_the_old_value(name, value, err):
    sim = _drop()
    sim.run(3, progress=False)
    old = getattr(sim, name)
    with pytest.raises(err):
        setattr(sim, name, value)
    new = getattr(sim, name)
    assert np.array_equal(new, old) if isinstance(old, np.ndarray) else new == old


@pytest.mark.parametrize("accuracy", ["fast", "balanced", "precise"])
def test_restored_simulation_reports_its_accuracy_preset(tmp_path, accuracy):
    """The preset's name is not in a checkpoint: a restored simulation names the preset of its tolerances (it
    used to report the default "balanced" with the precise tolerances of a triaxial run)."""
    sim = dem.Simulation(dt=1e-5, accuracy=accuracy)
    sim.add_particle(0.001, (0, 0, 0))
    sim.save_checkpoint(tmp_path / "c.npz")
    back = dem.Simulation.load_checkpoint(tmp_path / "c.npz")
    assert back.accuracy == accuracy and back.tolerances == sim.tolerances
