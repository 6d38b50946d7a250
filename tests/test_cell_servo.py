"""The compiled stress/strain servo of the periodic cell (dem.CellServo, YADE's PeriTriaxController): isotropic
compression of a sphere gas to a Love-Weber stress, mixed control (axial strain rate, lateral stress), the stress it
reads against a NumPy Love-Weber sum, validation, checkpoints, threads and no Python per step."""
import json

import numpy as np
import pytest

import dem
import dem.measure
from dem.updaters import CellServo, updater_from_dict

DT = 2e-5


def _gas(n=300, phi=0.3, seed=1, threads=1, restitution=0.9):
    """``n`` spheres (radii 9-11 mm) on a shuffled lattice of a cubic periodic cell at solid fraction ``phi``,
    small random velocities, local damping 0.3."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.009, 0.011, n)
    side = (np.sum(4.0 / 3.0 * np.pi * r ** 3) / phi) ** (1.0 / 3.0)
    g = int(np.ceil(n ** (1.0 / 3.0)))
    sites = np.array([(i, j, k) for i in range(g) for j in range(g) for k in range(g)], float)
    red = (sites[rng.permutation(len(sites))[:n]] + 0.5) / g
    sim = dem.Simulation(dt=DT, gravity=(0, 0, 0), damping=0.3, threads=threads,
                         cell=dem.PeriodicCell((0, 0, 0), (side, side, side)))
    mat = dem.Material(density=2600.0, kn=1e5, restitution=restitution, friction=0.3)
    sim.add_particles(list(r), red * side, velocities=rng.normal(0.0, 0.05, (n, 3)), material=mat)
    return sim


def _love_weber(sim):
    """NumPy Love-Weber stress (compression positive): (1/V) sum f (x) (x_j + h image - x_i) over the contacts."""
    c = sim.contacts()
    x = sim._ensure_engine().arrays["x"]
    h = sim.cell.matrix
    sel = c["kind"] == 0
    i, j = c["i"][sel], c["j"][sel]
    branch = x[j] + c["image"][sel] @ h.T - x[i]
    s = np.einsum("ka,kb->ab", c["force"][sel], branch) / np.linalg.det(h)
    return 0.5 * (s + s.T)


GOAL = 5e3
GAIN = 5e-3       # gain x viscous modulus ~ 0.4 and gain x M x dt ~ 0.6 (docstring bound: stable)
EMAX = 5.0


def _compressed(threads=1, steps=10000):
    sim = _gas(threads=threads)
    servo = sim.add_updater(CellServo(stress=GOAL, gain=GAIN, max_strain_rate=EMAX, stop=steps))
    sim.run(steps, progress=False)
    return sim, servo


def test_isotropic_compression_reaches_the_love_weber_stress():
    sim = _gas()
    v0 = sim.cell.volume
    servo = sim.add_updater(CellServo(stress=GOAL, gain=GAIN, max_strain_rate=EMAX))
    assert sim._upd["kind"][0] == 6
    sim.run(200, progress=False)
    # a gas has no contacts: the cell contracts at the cap on every axis
    np.testing.assert_allclose(servo.strain_rates, EMAX, rtol=1e-12)
    assert not servo.done and not servo.converged(0.01)
    sim.run(11800, progress=False)
    # the stress it reads at a firing is the Love-Weber stress of the state left by the last step (the forces of
    # contacts() now, read by the firing at the start of the next step)
    lw = _love_weber(sim)
    public = dem.measure.stress_tensor(sim)
    sim.run(1, progress=False)
    assert servo.fired == 12001
    np.testing.assert_allclose(servo.stress, lw, rtol=1e-12, atol=1e-12 * GOAL)
    np.testing.assert_allclose(servo.stress, 0.5 * (public + public.T), rtol=1e-12, atol=1e-12 * GOAL)
    p = np.trace(lw) / 3.0
    assert abs(p - GOAL) < 0.01 * GOAL
    np.testing.assert_allclose(np.diag(lw), GOAL, rtol=0.01)
    assert servo.converged(0.01) and servo.done
    assert servo.volume == pytest.approx(sim.cell.volume, rel=1e-3)
    # it got dense, and the cell stayed orthorhombic (no shear goal: L_ab = 0)
    assert sim.cell.volume < 0.55 * v0
    h = sim.cell.matrix
    assert np.all(h[~np.eye(3, dtype=bool)] == 0.0)
    assert np.max(np.abs(lw[~np.eye(3, dtype=bool)])) > 0.01 * GOAL
    # near the goal the strain rate is the proportional law, far below the cap
    assert np.all(np.abs(servo.strain_rates) < 0.05 * EMAX)
    np.testing.assert_allclose(servo.strain_rates, -GAIN * servo.errors()[:3], rtol=1e-6, atol=1e-9)


def test_mixed_control_axial_strain_rate_with_lateral_stress():
    sim, iso = _compressed()
    assert iso.converged(0.01)
    rate = 0.3
    t0 = sim.time
    h0 = sim.cell.matrix[2, 2]
    shear = sim.add_updater(CellServo(stress=(GOAL, GOAL, None), strain_rate=(None, None, rate), gain=GAIN,
                                      max_strain_rate=EMAX, start=sim.step))
    lateral, axial = [], []
    for _ in range(20):
        sim.run(500, progress=False)
        eps_z = np.log(h0 / sim.cell.matrix[2, 2])
        # the z edge follows the true strain rate exactly (to rounding): L_zz = expm1(-rate dt) / dt
        assert eps_z == pytest.approx(rate * (sim.time - t0), rel=1e-9)
        st = np.diag(shear.stress)
        lateral.append(st[:2])
        axial.append(st[2])
        np.testing.assert_allclose(shear.strain_rates[2], rate, rtol=1e-9)
        # the compiled law against its NumPy reference, for the stress it read
        np.testing.assert_allclose(sim.cell.velocity_gradient, shear.gradient(shear.stress, DT), rtol=1e-13,
                                   atol=1e-15)
    lateral = np.array(lateral)
    # the lateral stresses stay at the goal (proportional law: lag ~ lateral rate / gain ~ 0.1 / 5e-3 = 20 Pa)
    assert np.max(np.abs(lateral - GOAL)) < 0.02 * GOAL
    assert abs(np.mean(lateral) - GOAL) < 0.01 * GOAL
    # while the axial stress builds up (deviatoric loading) and the specimen widens laterally
    assert np.mean(axial[-5:]) > 1.3 * GOAL
    assert np.all(shear.strain_rates[:2] < 0.0)
    assert shear.converged(0.02) and not np.isfinite(shear.errors()[2])


def test_shear_components_held_at_zero_stress_or_given_rate():
    sim = _gas()
    servo = sim.add_updater(CellServo(stress=GOAL, shear_stress=(0.0, 0.0, None), shear_rate=(None, None, 0.5),
                                      gain=GAIN, max_strain_rate=EMAX, stop=12000))
    sim.run(12000, progress=False)
    assert sim.cell.velocity_gradient[1, 2] == 0.5
    np.testing.assert_allclose(sim.cell.velocity_gradient, servo.gradient(servo.stress, DT), rtol=1e-13,
                               atol=1e-15)
    err = servo.errors()
    assert np.isnan(err[5])
    # without shear control this packing carries shear stresses of ~ 20-140 Pa (the isotropic test: the cell
    # kept orthorhombic); held at zero they are within 1 % of the normal goal
    assert np.all(np.abs(err[:5]) < 0.01 * GOAL)
    assert servo.converged(0.01)
    h = sim.cell.matrix
    assert h[0, 1] != 0.0 and h[0, 2] != 0.0 and h[1, 2] > 0.0 and np.all(np.tril(h, -1) == 0.0)
    # released at the start of the stop step
    sim.run(1, progress=False)
    assert np.all(sim.cell.velocity_gradient == 0.0) and servo.fired == 12000


def test_servo_restart_is_bit_exact_and_threads_agree(tmp_path, python_calls):
    def setup(threads):
        sim = _gas(n=200, threads=threads)
        sim.add_updater(CellServo(stress=(GOAL, GOAL, None), strain_rate=(None, None, -0.5), gain=GAIN,
                                  max_strain_rate=EMAX))
        return sim

    a, b = setup(1), setup(2)
    for s in (a, b):
        s.run(1500, progress=False)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.cell.matrix, b.cell.matrix)
    path = tmp_path / "servo.npz"
    a.save_checkpoint(path)
    a.run(1000, progress=False)
    c = dem.Simulation.load_checkpoint(path)
    c.run(1000, progress=False)
    np.testing.assert_array_equal(a.positions, c.positions)
    np.testing.assert_array_equal(a.velocities, c.velocities)
    np.testing.assert_array_equal(a.cell.matrix, c.cell.matrix)
    np.testing.assert_array_equal(a.cell.velocity_gradient, c.cell.velocity_gradient)
    ua, uc = a.updaters[0], c.updaters[0]
    assert type(uc) is CellServo and uc.fired == ua.fired == 2500
    np.testing.assert_array_equal(ua.stress, uc.stress)
    assert uc.done == ua.done
    # no Python per step: the Python calls of a run do not grow with its length
    assert python_calls(lambda: c.run(10, progress=False)) == python_calls(lambda: c.run(1000, progress=False))


@pytest.mark.parametrize("restitution", [1.0, 0.5])
def test_stability_bound_of_the_docstring(restitution):
    """Below the bound of CellServo.max_stable_gain (defaults Z = 6, phi = 0.64) the servo settles on the goal;
    at 1.7 times it (beyond the bound with the packing's own Z ~ 4.5, phi ~ 0.6) it oscillates between the caps.

    The oscillation's error amplitude is set by the rate cap and the packing's tangent modulus (the stress moves
    by about M EMAX dt per step at the cap): 4.7% of the goal at restitution 1 with one contact evaluation per
    step, 6.3% when a servo step evaluated the contacts twice (two tangential spring increments per step, a
    stiffer packing). The stable case stays within 1%: 2% with the rate at its cap separates the two."""
    mass = 2600.0 * 4.0 / 3.0 * np.pi * 0.01 ** 3
    bound = CellServo.max_stable_gain(1e5, 0.02, DT, restitution=restitution, mass=mass)
    for factor, stable in ((0.7, True), (1.7, False)):
        sim = _gas(restitution=restitution)
        u = sim.add_updater(CellServo(stress=GOAL, gain=factor * bound, max_strain_rate=EMAX))
        sim.run(10000, progress=False)
        err, rate = [], []
        for _ in range(10):
            sim.run(50, progress=False)
            err.append(np.max(np.abs(u.errors()[:3])))
            rate.append(np.max(np.abs(u.strain_rates)))
        if stable:
            assert max(err) < 0.01 * GOAL and max(rate) < 0.01 * EMAX
        else:
            assert max(err) > 0.02 * GOAL and max(rate) > 0.9 * EMAX


def test_max_stable_gain_formula():
    # no dashpot: 2 / (M dt), M = Z phi kn / (pi d)
    m = 6.0 * 0.64 * 1e5 / (np.pi * 0.02)
    assert CellServo.max_stable_gain(1e5, 0.02, 2e-5) == pytest.approx(2.0 / (m * 2e-5), rel=1e-12)
    assert CellServo.max_stable_gain(1e5, 0.02, 2e-5, period=4) == pytest.approx(0.5 / (m * 2e-5), rel=1e-12)
    # the dashpot lowers it: 2 / (M dt + 2 eta)
    xi = dem.materials.linear_damping_ratio(0.5)
    eta = 6.0 * 0.64 * 2.0 * xi * np.sqrt(0.5 * 0.01 * 1e5) / (np.pi * 0.02)
    assert CellServo.max_stable_gain(1e5, 0.02, 2e-5, restitution=0.5, mass=0.01) == \
        pytest.approx(2.0 / (m * 2e-5 + 2.0 * eta), rel=1e-12)
    with pytest.raises(ValueError, match="mass"):
        CellServo.max_stable_gain(1e5, 0.02, 2e-5, restitution=0.5)
    with pytest.raises(ValueError, match="kn"):
        CellServo.max_stable_gain(0.0, 0.02, 2e-5)


def test_to_dict_round_trip():
    u = CellServo(stress=(1e5, 2e5, None), strain_rate=(None, None, 0.01), shear_stress=(0.0, None, None),
                  shear_rate=(None, 0.2, None), gain=1e-6, max_strain_rate=0.1, tol=0.005, every=2, start=10,
                  stop=100)
    d = json.loads(json.dumps(u.to_dict()))
    v = updater_from_dict(d)
    assert type(v) is CellServo and v.trigger == u.trigger == (2, 10, 10, 100)
    assert v.to_dict() == d
    assert (v.stress_goal, v.strain_rate_goal, v.shear_stress_goal, v.shear_rate_goal) == \
        ([1e5, 2e5, None], [None, None, 0.01], [0.0, None, None], [None, 0.2, None])
    assert (v.gain, v.max_strain_rate, v.tol) == (1e-6, 0.1, 0.005)
    assert "CellServo" in repr(v)
    assert dem.CellServo is CellServo


def test_bad_input():
    with pytest.raises(TypeError, match="gain"):
        CellServo(stress=1e5, max_strain_rate=0.1)
    with pytest.raises(ValueError, match="gain"):
        CellServo(stress=1e5, gain=-1.0, max_strain_rate=0.1)
    with pytest.raises(ValueError, match="max_strain_rate"):
        CellServo(stress=1e5, gain=1e-6, max_strain_rate=0.0)
    with pytest.raises(ValueError, match="exactly one of stress and strain_rate"):
        CellServo(stress=(1e5, 1e5, 1e5), strain_rate=(None, None, 0.1), gain=1e-6, max_strain_rate=0.1)
    with pytest.raises(ValueError, match="component zz needs exactly one"):
        CellServo(stress=(1e5, 1e5, None), gain=1e-6, max_strain_rate=0.1)
    with pytest.raises(ValueError, match="3 entries"):
        CellServo(stress=(1e5, 1e5), gain=1e-6, max_strain_rate=0.1)
    with pytest.raises(ValueError, match="finite"):
        CellServo(stress=(np.nan, 1e5, 1e5), gain=1e-6, max_strain_rate=0.1)
    with pytest.raises(TypeError, match="stress"):
        CellServo(stress="high", gain=1e-6, max_strain_rate=0.1)
    with pytest.raises(ValueError, match="both shear_stress and shear_rate"):
        CellServo(stress=1e5, shear_stress=(0.0, None, None), shear_rate=(0.1, None, None), gain=1e-6,
                  max_strain_rate=0.1)
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particle(0.01, (0, 0, 0))
    with pytest.raises(ValueError, match="periodic cell"):
        sim.add_updater(CellServo(stress=1e5, gain=1e-6, max_strain_rate=0.1))
    gas = _gas(n=30)
    with pytest.raises(ValueError, match="CellStrainRate"):
        gas.add_updater(CellServo(strain_rate=(0.1, 0.1, 0.1), gain=1e-6, max_strain_rate=0.1))
    u = CellServo(stress=1e5, gain=1e-6, max_strain_rate=0.1)
    with pytest.raises(RuntimeError, match="not registered"):
        u.stress
    gas.add_updater(u)
    assert not u.converged()        # before its first firing
    with pytest.raises(ValueError, match=">= 0"):
        u.converged(tol=-0.1)


def test_checkpoint_of_the_older_table_widths_loads(tmp_path):
    """A checkpoint whose updater table has the widths before CellServo (8 ints, 8 doubles, 4 states) restores with
    zero-padded rows and continues as the current one does."""
    sim = _gas(n=60)
    sim.add_updater(dem.CellStrainRate(rates=(-0.5, -0.5, -0.5), every=1))
    sim.run(300, progress=False)
    path = tmp_path / "new.npz"
    sim.save_checkpoint(path)
    with np.load(path) as z:
        d = dict(z)
    d["upd_dpar"] = d["upd_dpar"][:, :8].copy()
    d["upd_state"] = d["upd_state"][:, :4].copy()
    old = tmp_path / "old.npz"
    np.savez(old, **d)
    a = dem.Simulation.load_checkpoint(path)
    b = dem.Simulation.load_checkpoint(old)
    assert b._upd["dpar"].shape == (1, 12) and b._upd["state"].shape == (1, 12)
    a.run(200, progress=False)
    b.run(200, progress=False)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.cell.matrix, b.cell.matrix)
