"""Engine: contact law vs the NumPy reference, linear spring-dashpot closed forms, energy conservation of a
frictionless undamped PSE cluster, a resting ellipsoid, broad-phase completeness, determinism, API validation."""
import math

import numpy as np
import pytest

import dem
from dem import _engine, _engine_testing, _reference
from dem.demo import paper_shapes
from morpho.transforms import random_quaternions, rotate


@pytest.mark.parametrize("model", [0, 1])
@pytest.mark.parametrize("friction", [0, 1])
def test_contact_law_matches_reference(rng, model, friction):
    for _ in range(50):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        vrel = rng.normal(size=3)
        ft = rng.normal(size=3) * rng.choice([0.0, 1.0, 50.0])
        ft -= (ft @ n) * n
        args = (model, friction, 1e-5, rng.uniform(1e-6, 1e-3), n, vrel, rng.uniform(0.1, 2), rng.uniform(0.01, 1),
                rng.uniform(1e3, 1e6), rng.uniform(1e3, 1e6), rng.uniform(0, 0.5), rng.uniform(0, 2),
                rng.uniform(1e8, 1e10), rng.uniform(1e8, 1e10))
        got = _engine_testing.contact_law(*args, ft)
        ref = _reference.contact_law(*args, ft)
        for g, r in zip(got, ref):
            np.testing.assert_allclose(g, r, rtol=1e-12, atol=1e-12 * (1 + np.max(np.abs(r))))


def test_gauss_radius_of_ellipsoid():
    """sqrt(r1 r2) of an ellipsoid at the tip of axis a is b c / a (principal radii b^2/a, c^2/a)."""
    a, b, c = 0.05, 0.03, 0.02
    shape = [a, a, b, b, c, c, 1.0, 1.0]
    q = random_quaternions(1, seed=1)[0]
    n = rotate(q, [1.0, 0, 0])
    assert _engine_testing.gauss_radius_py(shape, q, n, a) == pytest.approx(b * c / a, rel=1e-5)
    n = rotate(q, [0, 0, -1.0])
    assert _engine_testing.gauss_radius_py(shape, q, n, a) == pytest.approx(a * b / c, rel=1e-5)


@pytest.mark.parametrize("e", [0.3, 0.7, 0.95])
def test_linear_restitution_and_contact_time(e):
    r, rho, kn = 0.01, 2600.0, 1e5
    m = rho * 4 / 3 * math.pi * r ** 3
    meff = m / 2
    xi = -math.log(e) / math.sqrt(math.pi ** 2 + math.log(e) ** 2)
    w0 = math.sqrt(kn / meff)
    tc = math.pi / (w0 * math.sqrt(1 - xi ** 2))
    dt = tc / 500
    mat = dem.Material(density=rho, kn=kn, restitution=e)
    sim = dem.Simulation(dt=dt, gravity=(0, 0, 0))
    sim.add_particle(r, (0, 0, 0), velocity=(1, 0, 0), material=mat)
    sim.add_particle(r, (2 * r + 1e-12, 0, 0), velocity=(-1, 0, 0), material=mat)
    n_contact = 0
    for _ in range(800):
        sim.run(1)
        n_contact += len(sim.contacts()["i"])
    assert sim.velocities[1, 0] == pytest.approx(e, rel=0.005)
    assert n_contact * dt == pytest.approx(tc, rel=0.005)
    en = sim.energies()
    assert en["total"] == pytest.approx(m, rel=2e-4)   # initial kinetic energy 2 * m/2 * 1^2


@pytest.mark.parametrize("accuracy", ["balanced", "precise"])
def test_frictionless_undamped_pse_cluster_energy_drift(accuracy):
    """8 PSEs in a box, no friction, no damping, no gravity: total energy drift < 0.1% over 1e5 steps with the
    default accuracy preset and the precise one."""
    rng = np.random.default_rng(3)
    P = paper_shapes(8, seed=4, eps_range=(0.7, 1.4))
    g = np.array([[i, j, k] for i in range(2) for j in range(2) for k in range(2)]) * 0.12 + 0.07
    sim = dem.Simulation(dt=5e-5, gravity=(0, 0, 0), accuracy=accuracy)
    assert sim.tolerances["e_l"] == dem.simulation.ACCURACY_PRESETS[accuracy]["e_l"]
    sim.add_particles(P, g, random_quaternions(8, seed=5), material=dem.Material(density=2650, kn=1e5),
                      velocities=rng.normal(0, 0.3, (8, 3)), angular_velocities=rng.normal(0, 5, (8, 3)))
    sim.add_box((0, 0, 0), (0.31, 0.31, 0.31), material=dem.Material(kn=1e6))
    e0 = sim.energies()["total"]
    worst = 0.0
    n_pp = 0
    for _ in range(100):
        sim.run(1000)
        worst = max(worst, abs(sim.energies()["total"] / e0 - 1))
        n_pp += int(np.sum(sim.contacts()["kind"] == 0))
    assert sim.step == 100000
    assert n_pp > 3                       # grain-grain contacts did happen
    assert sim.energies()["dissipated"] == 0.0
    assert worst < 1e-3, worst


def test_resting_ellipsoid_settles_long_axis_horizontal():
    from morpho.shape import PolySuperellipsoid
    ell = PolySuperellipsoid.ellipsoid(0.05, 0.02, 0.02)
    # long axis tilted 50 degrees from the horizontal
    ang = math.radians(50)
    q = np.array([math.cos(ang / 2), 0.0, -math.sin(ang / 2), 0.0])
    sim = dem.Simulation(dt=2e-5, damping=0.2)
    mat = dem.Material(density=2650, kn=2e4, friction=0.3, restitution=0.5)
    sim.add_particle(ell, (0, 0, 0.07), quaternion=q, material=mat)
    sim.add_wall((0, 0, 0), (0, 0, 1), material=dem.Material(kn=2e5, friction=0.3, restitution=0.5))
    sim.run(150000, progress=False)
    axis = rotate(sim.quaternions[0], [1.0, 0, 0])
    assert abs(axis[2]) < 0.02
    assert np.linalg.norm(sim.velocities[0]) < 1e-3
    assert sim.positions[0, 2] == pytest.approx(0.02, abs=1e-3)


def test_broad_phase_finds_every_contact():
    """Engine contacts vs brute force over all pairs with the narrow phase wrapper."""
    from dem import contact as C
    n = 60
    P = paper_shapes(n, seed=7)
    rng = np.random.default_rng(8)
    x = rng.uniform(0, 0.35, (n, 3))
    q = random_quaternions(n, seed=9)
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particles(P, x, q, material=dem.Material(density=2650, kn=1e5))
    c = sim.contacts()
    got = {(int(i), int(j)) for i, j, k in zip(c["i"], c["j"], c["kind"]) if k == 0}
    ii, jj = np.triu_indices(n, 1)
    xg, qs = sim.geometric_centres, sim.quaternions
    res = C.detect_pairs(P[ii], xg[ii], qs[ii], P[jj], xg[jj], qs[jj])
    want = {(int(a), int(b)) for a, b, o in zip(ii, jj, res.overlap) if o > 0}
    assert len(want) > 10
    assert got == want


def test_results_do_not_depend_on_threads():
    def run(threads):
        P = paper_shapes(40, seed=1)
        g = np.array([[i, j, k] for i in range(4) for j in range(2) for k in range(5)]) * 0.11 + 0.06
        sim = dem.Simulation(dt=5e-5, damping=0.2, threads=threads)
        sim.add_particles(P, g, random_quaternions(40, seed=2), material=dem.Material(kn=1e5, friction=0.3))
        sim.add_box((0, 0, 0), (0.45, 0.23, 1.0), material=dem.Material(kn=1e6))
        sim.run(3000)
        return sim.positions, sim.quaternions
    a, b = run(1), run(2)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_newton_third_law_and_per_contact_forces():
    P = paper_shapes(30, seed=3)
    g = np.array([[i, j, k] for i in range(3) for j in range(2) for k in range(5)]) * 0.1 + 0.05
    sim = dem.Simulation(dt=5e-5, gravity=(0, 0, 0))
    sim.add_particles(P, g, random_quaternions(30, seed=4), material=dem.Material(kn=1e5, friction=0.2))
    sim.run(10)
    c = sim.contacts()
    assert len(c["i"]) > 0
    F = sim.forces
    np.testing.assert_allclose(F.sum(axis=0), 0.0, atol=1e-9 * np.abs(F).max())
    # the total force on each particle is the sum of its contact forces
    acc = np.zeros_like(F)
    np.add.at(acc, c["i"], -c["force"])
    np.add.at(acc, c["j"], c["force"])
    np.testing.assert_allclose(acc, F, atol=1e-9 * np.abs(F).max())
    # angular momentum about the origin is conserved by the contact forces (torques balance)
    T = sim.torques
    tot = T.sum(axis=0) + np.cross(sim.positions, F).sum(axis=0)
    assert np.linalg.norm(tot) < 1e-9 * np.abs(T).max() * 10 + 1e-12


def test_adding_particles_after_running_keeps_history():
    sim = dem.Simulation(dt=1e-4)
    mat = dem.Material(kn=1e4, friction=0.5)
    sim.add_particle(0.01, (0, 0, 0.0099), material=mat)
    sim.add_wall((0, 0, 0), (0, 0, 1), material=dem.Material(kn=1e5, friction=0.5))
    sim.run(100)
    i = sim.add_particle(0.01, (0.5, 0, 0.02), material=mat)
    assert i == 1
    sim.run(100)
    assert sim.positions.shape == (2, 3)
    assert sim.positions[1, 2] < 0.02


def test_validation_errors():
    with pytest.raises(ValueError, match="dt"):
        dem.Simulation(dt=0)
    with pytest.raises(ValueError, match="contact_model"):
        dem.Simulation(dt=1e-4, contact_model="foo")
    sim = dem.Simulation(dt=1e-4)
    with pytest.raises(ValueError, match="radius"):
        sim.add_particle(-1.0, (0, 0, 0))
    with pytest.raises(ValueError, match="position"):
        sim.add_particle(0.1, (0, 0))
    with pytest.raises(TypeError, match="material"):
        sim.add_particle(0.1, (0, 0, 0), material="steel")
    with pytest.raises(ValueError, match="restitution"):
        dem.Material(restitution=1.5)
    sim2 = dem.Simulation(dt=1e-4, contact_model="hertz_mindlin")
    sim2.add_particle(0.1, (0, 0, 0), material=dem.Material(kn=1e5))
    with pytest.raises(ValueError, match="youngs_modulus"):
        sim2.run(1)
    with pytest.raises(ValueError, match="no particles"):
        dem.Simulation(dt=1e-4).run(1)
    with pytest.raises(ValueError, match="accuracy"):
        dem.Simulation(dt=1e-4, accuracy="exact")
    with pytest.raises(TypeError, match="tolerances"):
        dem.Simulation(dt=1e-4, tolerances=1e-3)
    sim3 = dem.Simulation(dt=1e-4, accuracy="fast", tolerances={"e_l": 1e-5})
    assert sim3.tolerances == {"e_l": 1e-5}


def test_obb_separating_axis_test_matches_reference(rng):
    """The compiled 15-axis box test vs projecting all corners on all 15 axes, on near-touching random boxes."""
    n_sep = 0
    for _ in range(3000):
        qa, qb = random_quaternions(2, seed=int(rng.integers(2 ** 31)))
        Ra, Rb = _engine_testing.quat_matrix_py(qa), _engine_testing.quat_matrix_py(qb)
        np.testing.assert_allclose(Ra, np.column_stack([rotate(qa, e) for e in np.eye(3)]), atol=1e-14)
        ha, hb = rng.uniform(0.1, 1.0, 3), rng.uniform(0.1, 1.0, 3)
        d = rng.normal(size=3)
        cb = d / np.linalg.norm(d) * rng.uniform(0.2, 2.5)
        got = _engine_testing.obb_separated_py(np.zeros(3), Ra, ha, cb, Rb, hb)
        want = _reference.obb_separated(np.zeros(3), Ra, ha, cb, Rb, hb)
        assert got == want
        n_sep += got
    assert 500 < n_sep < 2500        # both outcomes well represented


def test_support_bound_is_a_tight_upper_bound(rng):
    """Box/ellipsoid bound of h(u) >= the exact support function; the ellipsoid scale is the sampled maximum."""
    for e1, e2 in [(0.4, 0.4), (0.4, 1.6), (1.6, 0.4), (1.0, 1.0), (1.6, 1.6), (0.7, 1.2), (0.1, 0.1), (1.9, 0.2)]:
        s = _engine.ellipsoid_scale([e1], [e2])[0]
        ref = _reference.ellipsoid_scale_sampled(e1, e2, 800)
        assert ref <= s * (1 + 1e-12) and s == pytest.approx(ref, rel=1e-5)
    P = paper_shapes(200, seed=11)
    sc = _engine.ellipsoid_scale(P[:, 6], P[:, 7]) * (1 + 1e-9)
    q = random_quaternions(200, seed=12)
    ratios = []
    for k in range(200):
        u = rng.normal(size=3)
        b, h = _engine_testing.support_bound_py(P[k], sc[k], rng.normal(size=3), q[k], u)
        assert b >= h - 1e-12
        ratios.append((b - h) / np.linalg.norm(u))
    assert np.median(ratios) < 0.3 * np.median(P[:, :6])     # not a vacuous bound
    with pytest.raises(ValueError, match="eps"):
        _engine.ellipsoid_scale([2.0], [1.0])


def test_prefilter_rejections_are_exact():
    """Dense PSE packing with and without the engine's cheap rejections: the same contacts, step after step."""
    n = 64
    P = paper_shapes(n, seed=21)
    g = np.array([[i, j, k] for i in range(4) for j in range(4) for k in range(4)]) * 0.075 + 0.05
    sims = []
    for pre in (True, False):
        sim = dem.Simulation(dt=5e-5, gravity=(0, 0, -9.81), damping=0.2, prefilter=pre)
        sim.add_particles(P, g, random_quaternions(n, seed=23),
                          material=dem.Material(density=2650, kn=1e5, kt=7e4, friction=0.1),
                          velocities=np.random.default_rng(24).normal(0, 0.05, (n, 3)))
        sim.add_box((0, 0, 0), (0.35, 0.35, 0.5), material=dem.Material(kn=1e6))
        sims.append(sim)
    for _ in range(20):
        keys = []
        for sim in sims:
            sim.run(10)
            c = sim.contacts()
            keys.append(sorted(zip(c["kind"].tolist(), c["i"].tolist(), c["j"].tolist())))
        assert keys[0] == keys[1]
    np.testing.assert_allclose(sims[0].positions, sims[1].positions, atol=1e-6)
    st = sims[0].stage_counts()["pair"]
    assert st["obb"] > 0 and st["direction_bound"] + st["cached_direction"] > 0 and st["narrow_contact"] > 0
    st_off = sims[1].stage_counts()["pair"]
    assert st_off["obb"] == st_off["direction_bound"] == st_off["cached_direction"] == 0
    assert st["narrow_contact"] == st_off["narrow_contact"]


@pytest.mark.parametrize("sphere", [True, False])
def test_frictional_energy_balance_closes(sphere):
    # elastic impacts (e = 1, no damping) with Coulomb friction between grains: every joule released by gravity is
    # kinetic, elastic or dissipated by friction. The dissipation is the work of the applied tangential force minus
    # the spring's energy change; counting only the spring truncation over-counted it by 7.7% here.
    from morpho import PolySuperellipsoid

    shape = PolySuperellipsoid.sphere(0.005) if sphere else PolySuperellipsoid(
        (0.006, 0.004, 0.005, 0.003, 0.004, 0.0035), 0.8, 1.2)
    sim = dem.Simulation(dt=2e-5, gravity=(0, 0, -9.81), contact_model="linear", damping=0.0)
    mat = dem.Material(density=2650, youngs_modulus=1e7, poisson_ratio=0.3, friction=0.5, restitution=1.0,
                       kn=1e4, kt=7e3)
    wall = dem.Material(density=2650, youngs_modulus=1e7, poisson_ratio=0.3, friction=0.0, restitution=1.0,
                        kn=1e4, kt=7e3)
    rng = np.random.default_rng(0)
    for k in range(3):
        sim.add_particle(shape, position=(rng.uniform(-2e-3, 2e-3), rng.uniform(-2e-3, 2e-3), 0.02 + 0.012 * k),
                         material=mat)
    sim.add_box((-0.02, -0.02, 0), (0.02, 0.02, 0.2), material=wall, open_top=True)
    e0 = sim.energies()
    sim.run(40000, progress=False)
    e = sim.energies()
    released = e0["potential"] - e["potential"]
    assert e["dissipated"] > 0.1 * released  # friction did real work
    assert abs(e["total"] - e0["total"]) < 3e-3 * released


def test_contact_law_friction_dissipation_is_work_minus_spring_energy(rng):
    # a sliding contact: dissipation per step equals mu Fn |vt| dt; a sticking one loses only O(kt vt^2 dt^2)
    n = np.array([0.0, 0.0, 1.0])
    f, ft, fn, eel, diss = _reference.contact_law(0, 1, 1e-5, 1e-4, n, [0.3, 0.0, 0.0], 1e-3, 0.0, 1e4, 7e3, 0.5,
                                                    0.0, 0.0, 0.0, [-0.5, 0.0, 0.0])
    assert fn == pytest.approx(1.0)
    assert np.allclose(ft, [-0.5, 0, 0])
    assert diss == pytest.approx(0.5 * 1.0 * 0.3 * 1e-5, rel=1e-12)
    f, ft, fn, eel, diss = _reference.contact_law(0, 1, 1e-5, 1e-4, n, [1e-3, 0.0, 0.0], 1e-3, 0.0, 1e4, 7e3, 0.5,
                                                    0.0, 0.0, 0.0, [0.0, 0.0, 0.0])
    assert diss == pytest.approx(0.5 * 7e3 * (1e-3 * 1e-5) ** 2, rel=1e-9)
