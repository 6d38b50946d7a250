"""The sphere fast paths of the engine: exact isotropic free rotation (one sincos or its Taylor series), w = L / I
without quaternion rotations, and the inline sphere-sphere contact, each against a NumPy reference."""
import numpy as np
import pytest

import dem
from dem import _engine_testing, _reference
from dem.materials import pair_tables
from morpho.transforms import quaternion_multiply, random_quaternions


def sphere_drift_reference(q, L, inertia, dt):
    """Exact free rotation of an isotropic body: q <- [cos(a/2), sin(a/2) L/|L|] q with a = |L| dt / I."""
    L = np.asarray(L, float)
    ln = np.linalg.norm(L)
    if ln == 0.0:
        return np.array(q, float)
    a = ln * dt / inertia
    r = np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * L / ln])
    out = quaternion_multiply(r, np.asarray(q, float))
    return out / np.linalg.norm(out)


@pytest.mark.parametrize("half_angle", [1e-9, 1e-4, 0.01, 0.049, 0.051, 0.5, 2.0])
def test_sphere_drift_matches_reference(rng, half_angle):
    # both branches: Taylor series below a half angle of 0.05 rad, libm sincos above
    for _ in range(10):
        q = random_quaternions(1, seed=rng.integers(1 << 30))[0]
        L = rng.normal(size=3)
        inertia = rng.uniform(0.5, 2.0)
        dt = 2.0 * half_angle * inertia / np.linalg.norm(L)
        np.testing.assert_allclose(_engine_testing.sphere_drift_py(q, L, inertia, dt),
                                   sphere_drift_reference(q, L, inertia, dt), rtol=0, atol=2e-16 * 8)


def test_sphere_drift_keeps_unit_norm_over_many_steps(rng):
    # renormalised only when |q|^2 drifts by more than 1e-13: the norm stays within 5e-14 of 1 over 1e5 steps,
    # and the orientation follows the exact rotation by the accumulated angle
    q = random_quaternions(1, seed=3)[0]
    L = rng.normal(size=3)
    dt = 1e-3
    q0 = q.copy()
    for _ in range(100000):
        q = _engine_testing.sphere_drift_py(q, L, 1.0, dt)
        assert abs(np.dot(q, q) - 1.0) <= 1.0000001e-13
    expect = sphere_drift_reference(q0, L, 1.0, 1e5 * dt)
    assert min(np.abs(q - expect).max(), np.abs(q + expect).max()) < 1e-9


def test_sphere_drift_renormalises_a_drifted_quaternion():
    q = random_quaternions(1, seed=4)[0] * (1.0 + 1e-9)
    out = _engine_testing.sphere_drift_py(q, np.array([0.0, 0.0, 1e-6]), 1.0, 1e-3)
    assert abs(np.dot(out, out) - 1.0) < 1e-15


def test_sphere_drift_zero_momentum_keeps_orientation():
    q = random_quaternions(1, seed=5)[0]
    np.testing.assert_array_equal(_engine_testing.sphere_drift_py(q, np.zeros(3), 1.0, 1e-3), q)


def test_sphere_drift_agrees_with_the_principal_axis_splitting(rng):
    # for an isotropic body the splitting is the same rotation up to O(dt^3) per step
    q = random_quaternions(1, seed=7)[0]
    L = rng.normal(size=3)
    for dt in (1e-2, 1e-3):
        d = np.abs(_engine_testing.sphere_drift_py(q, L, 1.0, dt) - _engine_testing.rot_drift_py(q, L, np.ones(3), dt)).max()
        assert d < 10 * dt ** 3
    # and the error of the splitting falls as dt^3
    e1 = np.abs(_engine_testing.sphere_drift_py(q, L, 1.0, 1e-2) - _engine_testing.rot_drift_py(q, L, np.ones(3), 1e-2)).max()
    e2 = np.abs(_engine_testing.sphere_drift_py(q, L, 1.0, 5e-3) - _engine_testing.rot_drift_py(q, L, np.ones(3), 5e-3)).max()
    assert 6.0 < e1 / e2 < 10.0


def test_free_spinning_sphere_rotates_exactly():
    sim = dem.Simulation(dt=1e-4, gravity=(0, 0, 0))
    q0 = random_quaternions(1, seed=9)[0]
    w = np.array([30.0, -12.0, 7.0])
    sim.add_particle(0.01, (0, 0, 0), quaternion=q0, angular_velocity=w, material=dem.Material(kn=1e4))
    sim.run(5000)
    t = 5000 * 1e-4
    ref = sphere_drift_reference(q0, w, 1.0, t)   # L / I = w
    q = sim.quaternions[0]
    assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-11
    np.testing.assert_allclose(sim.angular_velocities[0], w, rtol=1e-14)


@pytest.mark.parametrize("model", ["linear", "hertz_mindlin"])
def test_sphere_pair_force_matches_reference(rng, model):
    """First force evaluation of two overlapping spheres (moving, spinning) vs the NumPy contact law."""
    mat = dem.Material(density=2500.0, kn=1e4, kt=7e3, friction=0.4, restitution=0.6, youngs_modulus=1e7,
                       poisson_ratio=0.3)
    for _ in range(5):
        ra_, rb_ = rng.uniform(0.005, 0.02, 2)
        xa = rng.normal(size=3) * 0.01
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        xb = xa + u * (ra_ + rb_) * (1 - rng.uniform(1e-3, 2e-2))
        va, vb, wa, wb = (rng.normal(size=3) for _ in range(4))
        sim = dem.Simulation(dt=1e-6, gravity=(0, 0, 0), contact_model=model)
        sim.add_particle(ra_, xa, velocity=va, angular_velocity=wa, material=mat)
        sim.add_particle(rb_, xb, velocity=vb, angular_velocity=wb, material=mat)
        c = sim.contacts()
        assert len(c["i"]) == 1
        d = xb - xa
        dist = np.linalg.norm(d)
        n = d / dist
        overlap = ra_ + rb_ - dist
        p = 0.5 * ((xa + ra_ * n) + (xb - rb_ * n))
        vrel = (vb + np.cross(wb, p - xb)) - (va + np.cross(wa, p - xa))
        m = sim.masses
        meff = m[0] * m[1] / (m[0] + m[1])
        t = pair_tables([mat], model)
        args = [1 if model == "hertz_mindlin" else 0, 1, 1e-6, overlap, n, vrel, meff, ra_ * rb_ / (ra_ + rb_)]
        args += [t[k][0, 0] for k in ("kn", "kt", "mu", "damp", "estar", "gstar")]
        f, ft, fn, eel, dis = _reference.contact_law(*args, np.zeros(3))
        np.testing.assert_allclose(c["force"][0], f, rtol=1e-12, atol=1e-12 * np.abs(f).max())
        np.testing.assert_allclose(c["point"][0], p, rtol=0, atol=1e-15)
        np.testing.assert_allclose(c["overlap"][0], overlap, rtol=1e-9)
        np.testing.assert_allclose(sim.forces[0], -f, rtol=1e-12, atol=1e-12 * np.abs(f).max())
        np.testing.assert_allclose(sim.torques[0], np.cross(p - xa, -f), rtol=1e-11, atol=1e-14)
        np.testing.assert_allclose(sim.torques[1], np.cross(p - xb, f), rtol=1e-11, atol=1e-14)


def test_spheres_and_pses_mixed_bed_conserves_momentum():
    """Spheres next to PSEs (generic path for mixed pairs, fast path for sphere pairs): no gravity, no walls, the
    total linear momentum of a colliding cloud stays put (Newton's third law in both paths)."""
    rng = np.random.default_rng(3)
    sim = dem.Simulation(dt=2e-5, gravity=(0, 0, 0))
    mat = dem.Material(density=2500.0, kn=1e4, friction=0.3, restitution=0.5)
    pos = np.array([(i, j, k) for i in range(3) for j in range(3) for k in range(3)], float) * 0.021
    pos += rng.normal(size=pos.shape) * 1e-3
    shapes = [0.01 if s % 2 else (0.012, 0.008, 0.01, 0.009, 0.007, 0.011, 0.8, 1.2) for s in range(len(pos))]
    vel = rng.normal(size=pos.shape) * 0.3
    for s, x, v in zip(shapes, pos, vel):
        sim.add_particle(s, x, velocity=v, material=mat)
    p0 = (sim.masses[:, None] * sim.velocities).sum(axis=0)
    sim.run(3000)
    assert sim.energies()["dissipated"] > 0.0   # the grains did collide
    p1 = (sim.masses[:, None] * sim.velocities).sum(axis=0)
    np.testing.assert_allclose(p1, p0, atol=1e-12 * np.abs(sim.masses[:, None] * vel).sum())


@pytest.mark.parametrize("threads", [1, 2])
def test_all_sphere_step_kernels_match_the_per_particle_path(threads):
    """A scene of spheres only takes the packed two-spheres-per-pass step kernels (dem/_sphere_step.h); the same
    spheres next to one far, resting PSE take the per-particle path of a mixed scene. Same operations: the sphere
    states agree to the bit (odd count for the scalar tail, spins above the series threshold for the libm branch,
    some exactly zero, walls, friction, local damping)."""
    rng = np.random.default_rng(11)
    n = 51
    r = rng.uniform(0.004, 0.006, n)
    x = np.column_stack([rng.uniform(0.01, 0.09, n), rng.uniform(0.01, 0.09, n), rng.uniform(0.01, 0.09, n)])
    v = rng.normal(0.0, 0.3, (n, 3))
    w = rng.normal(0.0, 1.0, (n, 3)) * rng.choice([0.0, 30.0, 6000.0], (n, 1))
    mat = dem.Material(density=2500.0, kn=1e4, kt=7e3, friction=0.4, restitution=0.5)
    states = []
    for mixed in (False, True):
        sim = dem.Simulation(dt=2e-5, gravity=(0, 0, 0), damping=0.2, threads=threads, skin=0.002)
        sim.particles.add_many([float(a) for a in r], x, material=mat, velocities=v, angular_velocities=w)
        if mixed:
            sim.add_particle((0.012, 0.008, 0.01, 0.009, 0.007, 0.011, 0.8, 1.2), (0.5, 0.5, 0.5), material=mat)
        sim.add_box((0, 0, 0), (0.6, 0.6, 0.6), material=mat)
        sim.run(600)
        assert sim.energies()["dissipated"] > 0.0   # the spheres did collide
        states.append([a[:n].copy() for a in (sim.positions, sim.velocities, sim.angular_momenta,
                                               sim.angular_velocities, sim.principal_quaternions, sim.quaternions,
                                               sim.geometric_centres, sim.forces, sim.torques)])
    for a, b in zip(*states):
        np.testing.assert_array_equal(a, b)
