"""The State object: one owner of particles, walls, cell and contact list; a checkpoint is its snapshot."""
import numpy as np
import pytest

import dem
from dem.simulation import restore
from dem.state import PARTICLE_FIELDS


def _scene(threads=1, rolling=0.0):
    sim = dem.Simulation(dt=2e-5, threads=threads)
    mat = dem.Material(density=2600.0, kn=2e4, restitution=0.5, friction=0.4, rolling_friction=rolling)
    sim.add_box((-0.03, -0.03, 0.0), (0.03, 0.03, 0.2), open_top=True, material=dem.Material.rigid(friction=0.4))
    rng = np.random.default_rng(3)
    for k in range(24):
        row = [0.004 * (1 + 0.3 * rng.random()), 0.0035, 0.003, 0.004, 0.0045, 0.003, 0.6 + rng.random(),
               0.5 + rng.random()]
        sim.add_particle(row, (0.012 * (k % 4) - 0.018, 0.012 * ((k // 4) % 4) - 0.018, 0.01 + 0.011 * (k // 16)),
                         quaternion=rng.normal(size=4) / 1.0 + 1e-3, material=mat)
    return sim


def test_state_views_and_snapshot_copy():
    sim = _scene()
    sim.run(300)
    st = sim.state
    assert st.n_particles == 24
    assert set(PARTICLE_FIELDS) <= set(st.particles.fields)
    assert st.wall_table["wall_geo"].shape == (5, 12)
    assert st.cell is None or hasattr(st.cell, "lo")
    assert st.scalars["step"] == 300
    snap = st.snapshot()
    x0 = snap["p_x"].copy()
    sim.run(50)
    # the snapshot is a copy: running on does not change it
    np.testing.assert_array_equal(snap["p_x"], x0)
    assert not np.array_equal(sim.positions, x0)


@pytest.mark.parametrize("rolling", [0.0, 0.05])
def test_restore_continues_bit_for_bit(rolling):
    a = _scene(rolling=rolling)
    a.run(2500)
    snap = a.state.snapshot()
    a.run(600)
    b = restore(snap)
    b.run(600)
    for key in ("positions", "velocities", "angular_momenta", "quaternions", "forces", "torques"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert a.energies() == b.energies()
    ca, cb = a.contacts(), b.contacts()
    assert set(ca) == set(cb)
    for k in ca:
        np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)
    if rolling:
        assert "rolling_spring" in ca and np.abs(ca["rolling_spring"]).max() > 0


def test_restore_rejects_non_snapshots(tmp_path):
    with pytest.raises(ValueError, match="not a dem checkpoint"):
        restore({"p_x": np.zeros((1, 3))})
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="cannot read the checkpoint"):
        dem.Simulation.load_checkpoint(bad)


def test_restore_after_radius_growth_keeps_the_running_skin():
    """A default skin (derived from the radii at the engine's build) is what a snapshot records, not one derived
    again from the grown radii: the restarted run has the same candidate list and the same bits."""
    a = _scene()
    assert a.skin is None
    a.run(200)
    skin0 = a._engine.scalars()["skin"]
    a.add_updater(dem.RadiusGrowth(1.002, every=5, until=400, start=200))
    a.run(300)
    snap = a.state.snapshot()
    b = restore(snap)
    assert b.skin == pytest.approx(skin0, rel=0, abs=0)
    a.run(300)
    b.run(300)
    for key in ("positions", "velocities", "angular_momenta", "quaternions", "forces", "torques", "shapes"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    ca, cb = a.contacts(), b.contacts()
    for k in ca:
        np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)


def test_threads_can_change_on_a_running_simulation():
    """sim.threads = k takes effect at once (no rebuild; the same bits for any thread count)."""
    a, b = _scene(), _scene()
    a.run(400)
    b.run(400)
    b.threads = 2
    assert b._engine is not None and b.threads == 2
    a.run(300)
    b.run(300)
    np.testing.assert_array_equal(a.positions, b.positions)
    with pytest.raises(ValueError, match="threads"):
        b.threads = 0
    with pytest.raises(TypeError, match="threads"):
        b.threads = 1.5
