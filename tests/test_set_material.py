"""Simulation.set_material: a material changed between stages in place (the state, the contact list and its
history kept), equal bit for bit to the older route of editing a snapshot's materials and restoring it."""
import dataclasses
import hashlib
import json
import logging

import numpy as np
import pytest

import dem
from dem.simulation import restore


def _scene(friction=0.0, rolling=0.0, model="linear"):
    sim = dem.Simulation(dt=2e-5, contact_model=model)
    grains = dem.Material(density=2600.0, kn=2e4, youngs_modulus=5e7, restitution=0.5, friction=friction,
                          rolling_friction=rolling, name="grains")
    sim.add_box((-0.03, -0.03, 0.0), (0.03, 0.03, 0.2), open_top=True,
                material=dem.Material.rigid(friction=0.2, name="walls"))
    rng = np.random.default_rng(5)
    for k in range(24):
        row = [0.004 * (1 + 0.3 * rng.random()), 0.0035, 0.003, 0.004, 0.0045, 0.003, 0.6 + rng.random(),
               0.5 + rng.random()]
        sim.add_particle(row, (0.012 * (k % 4) - 0.018, 0.012 * ((k // 4) % 4) - 0.018, 0.01 + 0.011 * (k // 16)),
                         quaternion=rng.normal(size=4) + 1e-3, velocity=0.05 * rng.normal(size=3), material=grains)
    return sim, grains


def _digest(sim):
    """SHA-256 of the engine state (particle arrays, scalars) and of the contact list with its history."""
    h = hashlib.sha256()
    arr = sim.state.particles.fields
    for k in ("x", "v", "L", "q", "F", "T"):
        h.update(np.ascontiguousarray(arr[k]).tobytes())
    sc = sim.state.scalars
    h.update(np.array([sc["time"], sc["dissipated"], sc["wall_work"], sc["step"]]).tobytes())
    lst = sim.state.contacts
    for k in sorted(lst):
        h.update(k.encode())
        h.update(np.ascontiguousarray(lst[k]).tobytes())
    return h.hexdigest()


def _snapshot_route(sim, name, **changes):
    """The route dem/triaxial.py took before set_material: edit the material in a snapshot and restore it."""
    d = sim.state.snapshot()
    meta = json.loads(str(d["meta"]))
    for m in meta["materials"]:
        if m.get("name") == name:
            m.update(changes)
    meta["scalars"]["forces_valid"] = 0
    d["meta"] = np.array(json.dumps(meta))
    return restore(d, source="stage transition")


@pytest.mark.parametrize("before, after", [(0.0, 0.3), (0.3, 0.5), (0.3, 0.0)])
def test_set_material_equals_the_snapshot_route_bit_for_bit(before, after):
    a, grains = _scene(friction=before)
    a.run(6000)
    assert len(a.contacts()["i"]) > 10
    b = _snapshot_route(a, "grains", friction=after)
    steps0 = a.step
    k = a.set_material(grains, dataclasses.replace(grains, friction=after))
    assert k == 1 and a.materials[1].friction == after
    # the state is kept: same step and time, the same object
    assert a.step == steps0 == b.step
    assert _digest(a) == _digest(b)
    a.run(800)
    b.run(800)
    assert _digest(a) == _digest(b)
    for key in ("positions", "velocities", "angular_momenta", "quaternions", "forces", "torques"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)


def test_set_material_changes_the_forces():
    a, grains = _scene(friction=0.0)
    a.run(6000)
    c, _ = _scene(friction=0.0)
    c.run(6000)
    assert _digest(a) == _digest(c)
    a.set_material(grains, dataclasses.replace(grains, friction=0.5))
    a.run(500)
    c.run(500)
    # the friction acts: tangential springs loaded and a different trajectory than without the change
    assert np.abs(a.contacts()["tangential_spring"]).max() > 0
    assert np.abs(c.contacts()["tangential_spring"]).max() == 0
    assert not np.array_equal(a.velocities, c.velocities)


def test_set_material_by_index_and_for_walls():
    a, grains = _scene(friction=0.3)
    a.run(6000)
    walls = a.materials[0]
    assert walls.name == "walls"
    b = _snapshot_route(a, "walls", friction=0.0)
    a.set_material(0, dem.Material.rigid(friction=0.0, name="walls"))
    a.run(400)
    b.run(400)
    assert _digest(a) == _digest(b)


def test_set_material_before_the_first_run():
    a, grains = _scene(friction=0.0)
    a.set_material(grains, dataclasses.replace(grains, friction=0.4))
    b, _ = _scene(friction=0.4)
    a.run(300)
    b.run(300)
    assert _digest(a) == _digest(b)


def test_set_material_redoes_the_time_step_check(caplog):
    a, grains = _scene(friction=0.3)
    a.run(10)
    with caplog.at_level(logging.WARNING, logger="dem.simulation"):
        a.set_material(grains, dataclasses.replace(grains, kn=2e9))
    assert any("critical time step" in r.getMessage() for r in caplog.records)
    with pytest.raises(ValueError, match="critical time step"):
        a.run(10)


def test_set_material_refuses_bad_input():
    a, grains = _scene(friction=0.3)
    a.run(10)
    with pytest.raises(TypeError, match="material must be a dem.Material"):
        a.set_material(grains, {"friction": 0.1})
    with pytest.raises(TypeError, match="which must be"):
        a.set_material("grains", grains)
    with pytest.raises(ValueError, match="not used by this simulation"):
        a.set_material(dem.Material(density=1000.0, kn=1.0, name="other"), grains)
    with pytest.raises(ValueError, match="out of range"):
        a.set_material(7, grains)
    with pytest.raises(ValueError, match="density"):
        a.set_material(grains, dataclasses.replace(grains, density=1000.0))
    with pytest.raises(ValueError, match="needs kn"):
        a.set_material(grains, dem.Material(density=2600.0, youngs_modulus=1e7, name="grains"))
    with pytest.raises(ValueError, match="rolling resistance"):
        a.set_material(grains, dataclasses.replace(grains, rolling_friction=0.1))
    # nothing was changed by the refused calls
    assert a.materials[1] is grains


def test_set_material_hertz_law():
    a, grains = _scene(friction=0.0, model="hertz_mindlin")
    a.run(6000)
    b = _snapshot_route(a, "grains", friction=0.4)
    a.set_material(grains, dataclasses.replace(grains, friction=0.4))
    a.run(500)
    b.run(500)
    assert _digest(a) == _digest(b)
    with pytest.raises(ValueError, match="needs youngs_modulus"):
        a.set_material(1, dem.Material(density=2600.0, kn=1e4, name="grains"))
