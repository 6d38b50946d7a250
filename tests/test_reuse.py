"""Proofs reused across steps (``Simulation(reuse=True)``): the per-particle motion bounds really bound the motion,
the Euclidean depth certificate of an interior point really is a ball inside the body, and a dense PSE pile finds
the same contacts with and without the reuse, step after step."""
import numpy as np
import pytest

import dem
from dem import _contact_testing
from dem.demo import paper_shapes
from morpho.geometry import inside_outside
from morpho.transforms import random_quaternions, rotate


def _quat_conj(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _quat_mul(a, b):
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def test_depth_certificate_is_a_ball_inside(rng):
    """For interior points of random PSEs (eps in [0.2, 1.9], aspect up to 10), the whole sphere of radius eta about
    the point lies inside (brute force on 4000 sphere points against morpho.geometry's inside-outside function),
    and eta is not vacuous for points well inside."""
    n_checked = 0
    useful = []
    for trial in range(60):
        r = rng.uniform(0.01, 0.1, 6)
        r[rng.integers(6)] *= rng.choice([1.0, 0.1])
        e1, e2 = rng.uniform(0.2, 1.9, 2)
        shape = np.r_[r, e1, e2]
        pos = rng.normal(size=3)
        q = random_quaternions(1, seed=trial)[0]
        for frac in (0.999, 0.99, 0.9, 0.5, 0.1):
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            # surface point along u (local frame), pulled towards the centre
            rho = np.linalg.norm(u) / inside_outside(u[None], r[None], e1, e2)[0] ** (e2 / 2)
            p_local = frac * rho * u
            point = pos + rotate(q, p_local)
            radial, eta, rin = _contact_testing.depth_certificate(shape, pos, q, point)
            assert radial < 0 and eta > 0
            assert rin <= r.min() + 1e-15
            s = rng.normal(size=(4000, 3))
            s /= np.linalg.norm(s, axis=1, keepdims=True)
            ball_local = p_local + eta * s
            F = inside_outside(ball_local, r[None], e1, e2)
            assert np.all(F <= 1.0 + 1e-9), (trial, frac, F.max())
            n_checked += 1
            if frac == 0.5:
                useful.append(eta / rin)
    assert n_checked == 300
    assert np.median(useful) > 0.3          # half-way in: eta = rin / 2 by the bound


def test_depth_certificate_outside_points_give_nothing():
    shape = [0.05, 0.04, 0.03, 0.03, 0.02, 0.05, 0.7, 1.3]
    radial, eta, _ = _contact_testing.depth_certificate(shape, [0, 0, 0], [1, 0, 0, 0], [0.2, 0.0, 0.0])
    assert radial > 0 and eta == 0.0


def _pile(reuse, n=48, seed=31):
    P = paper_shapes(n, seed=seed)
    side = int(np.ceil(n ** (1 / 3)))
    g = np.array([[i, j, k] for k in range(side) for j in range(side) for i in range(side)])[:n] * 0.075 + 0.05
    sim = dem.Simulation(dt=5e-5, gravity=(0, 0, -9.81), damping=0.2, reuse=reuse)
    sim.add_particles(P, g, random_quaternions(n, seed=seed + 1),
                      material=dem.Material(density=2650, kn=1e5, kt=7e4, friction=0.1),
                      velocities=np.random.default_rng(seed + 2).normal(0, 0.05, (n, 3)),
                      angular_velocities=np.random.default_rng(seed + 3).normal(0, 2.0, (n, 3)))
    sim.add_box((0, 0, 0), (0.35, 0.35, 0.5), material=dem.Material(kn=1e6))
    return sim


def test_motion_bound_bounds_the_motion():
    """mv[i] >= the largest displacement of any point of grain i since the last list build: |dx| + 2 R sin(dtheta/2)
    of the net motion (the per-step sums can only be larger)."""
    sim = _pile(True)
    sim.run(200, progress=False)
    eng = sim._engine
    worst = 0.0
    for _ in range(30):
        eng.request_rebuild()
        sim.run(1, progress=False)       # the rebuild at this step's force evaluation zeroes mv
        x0 = sim.positions
        q0 = sim.principal_quaternions
        mv0 = eng.arrays["mv"].copy()
        sim.run(7, progress=False)
        if eng.scalars()["nbuild"] and np.any(eng.arrays["mv"] < mv0):
            continue                      # an automatic rebuild happened in between: bounds restarted
        dq = _quat_mul(_quat_conj(q0), sim.principal_quaternions)
        net = np.linalg.norm(sim.positions - x0, axis=1) + 2 * sim.bounding_radii * np.linalg.norm(dq[:, 1:], axis=1)
        moved = eng.arrays["mv"] - mv0
        assert np.all(moved >= net * (1 - 1e-9))
        worst = max(worst, float(np.max(net / np.maximum(moved, 1e-300))))
    assert worst > 0.5                    # the bound is not vacuous (net vs summed motion over 7 steps)


def test_exact_reuse_is_bit_identical():
    """Gap skips and carried certificates are exact: a dense falling, spinning PSE pile gives bit-identical
    trajectories and the same contacts at every check with and without them (a chaotic flow: any difference in
    any contact would grow), and both kinds of reuse actually happened."""
    sims = [_pile(("gaps", "certificates")), _pile(False)]
    for _ in range(30):
        keys = []
        for sim in sims:
            sim.run(20, progress=False)
            c = sim.contacts()
            keys.append(sorted(zip(c["kind"].tolist(), c["i"].tolist(), c["j"].tolist())))
        assert keys[0] == keys[1]
    np.testing.assert_array_equal(sims[0].positions, sims[1].positions)
    np.testing.assert_array_equal(sims[0].quaternions, sims[1].quaternions)
    st = sims[0].stage_counts()["pair"]
    assert st["gap_skip"] > 0 and 0 < st["certificates_reused"] <= st["narrow_contact"]
    assert st["seed_searches_skipped"] == 0
    st_off = sims[1].stage_counts()["pair"]
    assert st_off["gap_skip"] == st_off["certificates_reused"] == st_off["seed_searches_skipped"] == 0
    assert st["narrow_contact"] == st_off["narrow_contact"]


def test_search_reuse_stays_close():
    """With the seed-search reuse too (the default), the pile follows the exact one closely over a short horizon
    (before the chaotic flow amplifies the 0.1%-of-depth differences of deep contacts)."""
    sims = [_pile(True), _pile(False)]
    for sim in sims:
        sim.run(100, progress=False)
    a, b = (s.contacts() for s in sims)
    assert sorted(zip(a["i"].tolist(), a["j"].tolist())) == sorted(zip(b["i"].tolist(), b["j"].tolist()))
    np.testing.assert_allclose(sims[0].positions, sims[1].positions, atol=1e-7)


def test_reuse_argument_validation():
    with pytest.raises(ValueError, match="unknown reuse"):
        dem.Simulation(dt=1e-5, reuse=["gaps", "everything"])
    with pytest.raises(TypeError, match="reuse"):
        dem.Simulation(dt=1e-5, reuse=3.5)
    assert dem.Simulation(dt=1e-5, reuse="gaps").reuse == ("gaps",)
    assert dem.Simulation(dt=1e-5, reuse=np.True_).reuse is True
    assert dem.Simulation(dt=1e-5, reuse=iter(["searches", "normals", "gaps", "certificates"])).reuse is True
    assert dem.Simulation(dt=1e-5, reuse=["searches", "gaps", "certificates"]).reuse == ("certificates", "gaps",
                                                                                          "searches")
    assert dem.Simulation(dt=1e-5, reuse=[]).reuse is False


@pytest.mark.parametrize("reuse", ["gaps", ("certificates", "gaps"), np.True_, False])
def test_reuse_survives_checkpoints(tmp_path, reuse):
    sim = _pile(reuse, n=8)
    sim.run(50, progress=False)
    sim.save_checkpoint(tmp_path / "c.npz")
    back = dem.Simulation.load_checkpoint(tmp_path / "c.npz")
    assert back.reuse == sim.reuse
    c = back.contacts()
    assert np.all((c["support_calls"] >= 0) & (c["support_calls"] < 10000))


def test_setting_reuse_rebuilds_the_engine():
    sim = _pile(True, n=8)
    sim.run(20, progress=False)
    x = sim.positions
    sim.reuse = False
    sim.run(1, progress=False)
    assert sim.stage_counts()["pair"]["gap_skip"] == 0
    assert np.all(np.isfinite(sim.positions)) and not np.array_equal(x, sim.positions)


def test_gap_skips_bit_identical_next_to_a_spinning_grain():
    """A spinning eps-0.9 grain beside an approaching sphere: the corners of its box move faster than the
    rotation of the grain itself suggests (box motion factor kap); skips stay bit-identical through first contact."""
    def make(reuse):
        sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), reuse=reuse)
        w = 10.0 * np.array([0.0, 1.0, -1.0]) / np.sqrt(2)
        mat = dem.Material(density=2650, kn=1e4, kt=5e3, friction=0.3)
        sim.add_particles(np.array([[0.01] * 6 + [0.9, 0.9]]), np.zeros((1, 3)), angular_velocities=w[None],
                          material=mat)
        sim.add_particles([0.01], np.array([[0.02002, 0.0013, 0.0007]]), velocities=np.array([[-0.01, 0.003, -0.002]]),
                          material=mat)
        return sim
    a, b = make("gaps"), make(False)
    for _ in range(30):
        a.run(100, progress=False)
        b.run(100, progress=False)
        np.testing.assert_array_equal(a.positions, b.positions)
    assert a.stage_counts()["pair"]["gap_skip"] > 0
    assert b.stage_counts()["pair"]["narrow_contact"] > 0


def test_checkpoint_restart_with_reuse_is_bit_exact(tmp_path):
    a = _pile(True)
    a.run(400, progress=False)
    a.save_checkpoint(tmp_path / "c.npz")
    b = dem.Simulation.load_checkpoint(tmp_path / "c.npz")
    assert b.reuse
    a.run(300, progress=False)
    b.run(300, progress=False)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.quaternions, b.quaternions)


def _turning_pair(reuse):
    """Two PSEs overlapping by 2e-5 m and turning together as one rigid body at ~1.2 rad/s (soft contact, no
    gravity): the contact persists and its normal turns by ~1e-4 rad per step, far more than the LM tolerance."""
    shapes = np.array([[0.010, 0.008, 0.007, 0.009, 0.006, 0.008, 0.6, 1.2],
                       [0.009, 0.010, 0.008, 0.007, 0.007, 0.006, 1.1, 0.8]])
    q = random_quaternions(2, seed=5)
    mat = dict(density=2650, kn=10.0, kt=7.0, friction=0.3)

    def make(x2, spin):
        sim = dem.Simulation(dt=1e-4, gravity=(0, 0, 0), reuse=reuse)
        x = np.array([[0.0, 0.0, 0.0], [x2, 0.002, 0.001]])
        kw = {}
        if spin:
            probe = dem.Simulation(dt=1e-4)
            probe.add_particles(shapes, x, q, material=dem.Material(**mat))
            m = probe.masses
            xc = (m[:, None] * x).sum(0) / m.sum()
            w = np.array([0.3, -0.5, 1.0])
            kw = dict(velocities=np.cross(w, x - xc), angular_velocities=np.tile(w, (2, 1)))
        sim.add_particles(shapes, x, q, material=dem.Material(**mat), **kw)
        return sim

    lo, hi = 0.0, 0.05      # bisection: the separation of the centres at an overlap of 2e-5 m
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        ov = make(mid, False).contacts()["overlap"]
        lo, hi = (mid, hi) if len(ov) and ov[0] > 2e-5 else (lo, mid)
    return make(lo, True)


def test_normal_predictor_saves_lm_steps_in_a_turning_contact():
    """reuse "normals": the warm start extrapolated from the last two LM solutions is accepted as it is (one
    support call) where the last normal needs an LM step every step (two), and the answers agree within the LM
    tolerance; without the predictor the run is the no-reuse run bit for bit."""
    on = _turning_pair(True)
    off = _turning_pair(("certificates", "gaps", "searches"))
    none = _turning_pair(False)
    for sim in (on, off, none):
        sim.run(200, progress=False)
    st_on, st_off = on.stage_counts()["pair"], off.stage_counts()["pair"]
    assert st_on["narrow_contact"] == st_off["narrow_contact"] == 201
    assert st_on["support_calls_contact"] / st_on["narrow_contact"] < 1.2
    assert st_off["support_calls_contact"] / st_off["narrow_contact"] > 1.9
    a, b = on.contacts(), off.contacts()
    assert abs(a["overlap"][0] - b["overlap"][0]) < 1e-4 * b["overlap"][0]
    assert np.linalg.norm(a["normal"][0] - b["normal"][0]) < 1e-5
    np.testing.assert_allclose(on.positions, off.positions, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(off.positions, none.positions)
    np.testing.assert_array_equal(off.quaternions, none.quaternions)
