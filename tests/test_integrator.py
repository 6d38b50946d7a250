"""Rigid-body integration: compiled kernels vs the NumPy reference, frame conventions, torque-free asymmetric top
(energy, angular momentum, intermediate-axis flip), second-order convergence."""
import numpy as np

import dem
from dem import _engine_testing, _reference
from morpho.shape import PolySuperellipsoid
from morpho.transforms import quaternion_multiply, random_quaternions, rotate, matrix_to_quaternion

SHAPE = PolySuperellipsoid((0.03, 0.02, 0.02, 0.015, 0.01, 0.012), 0.8, 1.3)
RHO = 2650.0


def conj(q):
    q = np.array(q, float)
    q[..., 1:] *= -1
    return q


def test_rot_drift_matches_reference(rng):
    for _ in range(20):
        q = random_quaternions(1, seed=rng.integers(1 << 30))[0]
        L = rng.normal(size=3)
        inertia = np.sort(rng.uniform(0.5, 2.0, 3))
        dt = rng.uniform(1e-3, 0.2)
        np.testing.assert_allclose(_engine_testing.rot_drift_py(q, L, inertia, dt), _reference.rot_drift(q, L, inertia, dt),
                                   rtol=0, atol=1e-14)


def test_one_step_matches_reference_free_body():
    sim = dem.Simulation(dt=1e-3, gravity=(0.0, 0.0, -9.81))
    w0 = np.array([3.0, -7.0, 11.0])
    q0 = random_quaternions(1, seed=3)[0]
    sim.add_particle(SHAPE, (0.1, 0.2, 0.3), quaternion=q0, velocity=(1, 2, 3), angular_velocity=w0,
                     material=dem.Material(density=RHO, kn=1e5))
    x, v = sim.positions[0], sim.velocities[0]
    qp, L = sim.principal_quaternions[0], sim.angular_momenta[0]
    m, inertia = sim.masses[0], sim.principal_moments[0]
    sim.run(1)
    xr, vr, qr, Lr = _reference.free_body_step(x, v, qp, L, m, inertia, m * np.array([0, 0, -9.81]), np.zeros(3),
                                               1e-3)
    np.testing.assert_allclose(sim.positions[0], xr, atol=1e-15)
    np.testing.assert_allclose(sim.velocities[0], vr, atol=1e-15)
    np.testing.assert_allclose(sim.principal_quaternions[0], qr, atol=1e-14)
    np.testing.assert_allclose(sim.angular_momenta[0], Lr, atol=1e-18)
    np.testing.assert_allclose(sim.angular_velocities[0], _reference.omega_from_momentum(qr, Lr, inertia),
                               rtol=1e-12)


def test_frame_conventions():
    """q_shape = q_p * q(R^T), x_geo = x_cm + R(q_p) R^T (-c); inputs and outputs are shape-frame quantities."""
    q_shape = random_quaternions(1, seed=11)[0]
    x_cm = np.array([0.5, -0.2, 1.0])
    w = np.array([0.3, 0.1, -0.2])
    sim = dem.Simulation(dt=1e-4, gravity=(0, 0, 0))
    sim.add_particle(SHAPE, x_cm, quaternion=q_shape, angular_velocity=w, material=dem.Material(density=RHO, kn=1))
    moments, R = SHAPE.principal_frame(RHO)
    c = SHAPE.centroid
    qR = matrix_to_quaternion(R)
    qp = sim.principal_quaternions[0]
    np.testing.assert_allclose(quaternion_multiply(q_shape, qR) * np.sign(qp[0] * quaternion_multiply(q_shape, qR)[0]),
                               qp, atol=1e-12)
    np.testing.assert_allclose(sim.quaternions[0], q_shape, atol=1e-12)
    np.testing.assert_allclose(sim.geometric_centres[0], x_cm + rotate(qp, R.T @ (-c)), atol=1e-14)
    np.testing.assert_allclose(sim.geometric_centres[0], x_cm - rotate(q_shape, c), atol=1e-14)
    np.testing.assert_allclose(sim.angular_velocities[0], w, atol=1e-12)
    np.testing.assert_allclose(sim.principal_moments[0], moments, rtol=1e-12)
    # the world inertia tensor from the principal state equals the shape tensor rotated by q_shape
    Rs = rotate(q_shape, np.eye(3)).T
    Iw = Rs @ SHAPE.inertia_tensor(RHO) @ Rs.T
    np.testing.assert_allclose(sim.angular_momenta[0], Iw @ w, rtol=1e-10, atol=1e-16)


def _top(w_principal, dt, n_steps):
    moments, R = SHAPE.principal_frame(RHO)
    sim = dem.Simulation(dt=dt, gravity=(0, 0, 0))
    sim.add_particle(SHAPE, (0, 0, 0), angular_velocity=R @ np.asarray(w_principal, float),
                     material=dem.Material(density=RHO, kn=1e5))
    return sim, moments


def test_torque_free_top_conserves_energy_and_momentum():
    sim, _ = _top([3.0, 2.0, 5.0], 1e-3, 0)
    e0 = sim.energies()["kinetic_rotational"]
    L0 = sim.angular_momenta[0]
    es = []
    for _ in range(50):
        sim.run(400)
        es.append(sim.energies()["kinetic_rotational"])
    np.testing.assert_allclose(sim.angular_momenta[0], L0, rtol=0, atol=1e-15 * np.linalg.norm(L0) * 10)
    assert np.max(np.abs(np.array(es) / e0 - 1)) < 1e-5


def test_intermediate_axis_flip():
    """Spin about the intermediate axis with a tiny perturbation: the body flips (omega_2 changes sign) and comes
    back, periodically, while |L| and the energy stay constant (Dzhanibekov effect)."""
    sim, moments = _top([1e-3, 10.0, 1e-3], 2e-4, 0)
    e0 = sim.energies()["kinetic_rotational"]
    w2 = []
    for _ in range(400):
        sim.run(250)
        qp = sim.principal_quaternions[0]
        w2.append(rotate(conj(qp), sim.angular_velocities[0])[1])
    w2 = np.array(w2)
    assert w2.min() < -9.9 and w2.max() > 9.9          # full flips to -omega and back
    flips = np.sum(np.diff(np.sign(w2)) != 0)
    assert flips >= 2
    assert abs(sim.energies()["kinetic_rotational"] / e0 - 1) < 1e-5


def test_rotation_is_second_order():
    errs = []
    for dt in (4e-3, 2e-3, 1e-3, 1.25e-4):
        sim, _ = _top([3.0, 2.0, 5.0], dt, 0)
        sim.run(int(round(0.4 / dt)))
        q = sim.principal_quaternions[0]
        errs.append(q)
    qref = errs[-1]
    e = [min(np.linalg.norm(q - qref), np.linalg.norm(q + qref)) for q in errs[:-1]]
    orders = np.log2(np.array(e[:-1]) / np.array(e[1:]))
    assert np.all(orders > 1.8), orders


def test_sphere_free_rotation_is_exact():
    sim = dem.Simulation(dt=1e-2, gravity=(0, 0, 0))
    w = np.array([0.0, 0.0, 2.0])
    sim.add_particle(0.1, (0, 0, 0), angular_velocity=w, material=dem.Material(density=1000, kn=1))
    sim.run(100)
    ang = 2.0 * 1.0
    np.testing.assert_allclose(sim.quaternions[0], [np.cos(ang / 2), 0, 0, np.sin(ang / 2)], atol=1e-12)


def test_half_angle_sincos_is_as_accurate_as_libm():
    # the drift's cos/sin of the half angle: Taylor series below |x| = 0.05, libm above; against mpmath within an
    # ulp on both sides of the switch, down to denormal angles and with signs
    import mpmath
    mpmath.mp.prec = 120
    xs = np.concatenate([np.geomspace(1e-300, 0.2, 400), [5e-324, 0.0, 0.0499999999, 0.05, 0.0500000001]])
    xs = np.concatenate([xs, -xs])
    for x in xs:
        c, s = _engine_testing.half_angle_sincos_py(float(x))
        cr, sr = float(mpmath.cos(mpmath.mpf(float(x)))), float(mpmath.sin(mpmath.mpf(float(x))))
        assert abs(c - cr) <= np.spacing(abs(cr)), (x, c, cr)
        assert abs(s - sr) <= np.spacing(abs(sr)) + 5e-324, (x, s, sr)
        assert np.copysign(1.0, s) == np.copysign(1.0, x)


def test_rot_drift_matches_reference_at_small_steps(rng):
    # a dense shear turns a grain by ~1e-6 rad per step: the series branch of the drift, against the NumPy
    # reference (np.cos / np.sin) to a few ulp
    for scale in (1e-12, 1e-8, 1e-6, 1e-3, 0.03):
        for _ in range(10):
            q = random_quaternions(1, seed=rng.integers(1 << 30))[0]
            L = rng.normal(size=3)
            inertia = np.sort(rng.uniform(0.5, 2.0, 3))
            dt = scale
            np.testing.assert_allclose(_engine_testing.rot_drift_py(q, L, inertia, dt),
                                       _reference.rot_drift(q, L, inertia, dt), rtol=0, atol=4e-16)
