"""The C sphere contact kernel (dem/_sphere_contact.h) against the generic sphere pair path, bit for bit.

A scene of spheres only (no periodic cell, no bond model, no rolling model) evaluates its sphere pair slots with
``dem_sphere_contacts``: the normal model chosen per run, the touching pairs two at a time in SSE2 lanes. The same
spheres next to one far PSE make a mixed scene, whose sphere pairs take ``sphere_pair_one`` of dem/_pair.pxi (the
reference). Same IEEE operations in the same order: every sphere state, every contact output and the energy
accounting agree to the bit, for both normal models, friction on, off and mixed per pair (lanes with mu = 0 beside
lanes with mu > 0), slipping and sticking contacts, contacts forming (a zero spring) and breaking, the twist of the
spring on and off, one and two threads.
"""
import numpy as np
import pytest

import dem
from dem.materials import pair_tables

PSE = (0.012, 0.008, 0.01, 0.009, 0.007, 0.011, 0.8, 1.2)


def _materials(model, friction, rolling=False):
    kw = dict(density=2500.0, kn=1e4, kt=7e3, restitution=0.5, rolling_friction=0.05 if rolling else 0.0)
    if model == "hertz_mindlin":
        kw.update(youngs_modulus=2e7, poisson_ratio=0.3)
    mu = {"on": (0.4, 0.25), "off": (0.0, 0.0), "mixed": (0.4, 0.0)}[friction]
    return [dem.Material(friction=mu[0], name="a", **kw), dem.Material(friction=mu[1], name="b", **kw)]


def _scene(model, friction, threads, mixed, twist=True, rolling=False, seed=5):
    # 5 x 5 x 5 spheres on a jittered lattice (apart at the start), converging on the centre with random
    # velocities and spins: collisions all through the run, contacts forming and ending
    rng = np.random.default_rng(seed)
    idx = np.array([(a, b, c) for a in range(5) for b in range(5) for c in range(5)], float)
    n = len(idx)
    x = 0.02 + idx * 0.0135 + rng.uniform(-0.0003, 0.0003, (n, 3))
    r = rng.uniform(0.004, 0.006, n)
    centre = x.mean(axis=0)
    v = -8.0 * (x - centre) + rng.normal(0.0, 0.1, (n, 3))
    w = rng.normal(0.0, 1.0, (n, 3)) * rng.choice([0.0, 30.0, 3000.0], (n, 1))
    mats = _materials(model, friction, rolling)
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), contact_model=model, threads=threads, skin=0.002, twist=twist)
    for s in range(n):
        sim.add_particle(float(r[s]), x[s], velocity=v[s], angular_velocity=w[s], material=mats[s % 2])
    if mixed:
        # far and at rest: no contact, but the scene is no longer all spheres (the generic pair path)
        sim.add_particle(PSE, (0.5, 0.5, 0.5), material=mats[0])
    sim.add_box((0, 0, 0), (0.6, 0.6, 0.6), material=mats[0])
    return sim, n


def _state(sim, n):
    c = sim.contacts()
    keep = (c["kind"] == 0) & (c["i"] < n) & (c["j"] < n)
    order = np.lexsort((c["j"][keep], c["i"][keep]))
    cont = {k: np.asarray(c[k])[keep][order] for k in c if np.asarray(c[k]).shape[:1] == keep.shape}
    e = sim.energies()
    return ([a[:n].copy() for a in (sim.positions, sim.velocities, sim.angular_momenta, sim.angular_velocities,
                                    sim.forces, sim.torques)],
            cont, (e["dissipated"], e["elastic"], e["wall_work"]))


def _touching(cont):
    on = cont["overlap"] > 0
    return set(zip(cont["i"][on].tolist(), cont["j"][on].tolist()))


def _compare(model, friction, threads, twist=True, rolling=False, chunks=4, steps=250):
    runs = []
    for mixed in (False, True):
        sim, n = _scene(model, friction, threads, mixed, twist=twist, rolling=rolling)
        out = []
        for _ in range(chunks):
            sim.run(steps, progress=False)
            out.append(_state(sim, n))
        runs.append(out)
    touched = []
    for (sa, ca, ea), (sb, cb, eb) in zip(*runs):
        for a, b in zip(sa, sb):
            np.testing.assert_array_equal(a, b)
        assert sorted(ca) == sorted(cb)
        for k in ca:
            np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)
        assert ea == eb
        touched.append(_touching(ca))
    # the scene exercised what it is meant to: pairs in contact, new contacts and ended ones between the chunks
    assert any(touched)
    assert any(t1 - t0 for t0, t1 in zip(touched, touched[1:]))
    assert any(t0 - t1 for t0, t1 in zip(touched, touched[1:]))
    assert runs[0][-1][2][0] > 0.0
    return runs


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("friction", ["on", "off", "mixed"])
@pytest.mark.parametrize("model", ["linear", "hertz_mindlin"])
def test_sphere_kernel_matches_the_generic_pair_path(model, friction, threads):
    _compare(model, friction, threads)


@pytest.mark.parametrize("model", ["linear", "hertz_mindlin"])
def test_sphere_kernel_without_twist(model):
    _compare(model, "on", 1, twist=False)


def test_rolling_scene_takes_the_generic_path_alike():
    # a rolling model is outside the kernel: both scenes take sphere_pair_one, and still agree
    _compare("linear", "on", 1, rolling=True)


def test_sphere_kernel_slips_and_sticks():
    # the Coulomb cap is hit in some evaluations and not in others (mixed lanes of the cap mask)
    sim, n = _scene("linear", "on", 1, False)
    mu = pair_tables(_materials("linear", "on"), "linear")["mu"]
    slip = stick = 0
    for _ in range(10):
        sim.run(100, progress=False)
        c = sim.contacts()
        on = (c["kind"] == 0) & (c["overlap"] > 0)
        f = np.asarray(c["force"])[on]
        nrm = np.asarray(c["normal"])[on]
        fn = np.einsum("ij,ij->i", f, nrm)
        ft = np.linalg.norm(f - fn[:, None] * nrm, axis=1)
        cap = mu[np.asarray(c["i"])[on] % 2, np.asarray(c["j"])[on] % 2] * np.maximum(fn, 0.0)
        at_cap = np.isclose(ft, cap, rtol=1e-9, atol=0.0) & (ft > 0)
        slip += int(at_cap.sum())
        stick += int((~at_cap & (ft > 0)).sum())
    assert slip > 0 and stick > 0


def _pairs_scene(model, npairs, mixed, rng, threads=1):
    """``npairs`` overlapping sphere pairs far apart from each other (moving, spinning, a spring from the first
    evaluation on): the dissipation of one step is the sum of a few evaluations, so that a change in the last bit
    of one of them shows."""
    mats = _materials(model, "on")
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), contact_model=model, threads=threads, skin=0.002)
    for p in range(npairs):
        ra, rb = rng.uniform(0.004, 0.006, 2)
        xa = np.array([0.05 * p, 0.0, 0.0])
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        xb = xa + u * (ra + rb) * (1 - rng.uniform(1e-3, 2e-2))
        for r, x in ((ra, xa), (rb, xb)):
            sim.add_particle(float(r), x, velocity=rng.normal(0.0, 0.5, 3), angular_velocity=rng.normal(0, 50, 3),
                             material=mats[0])
    if mixed:
        sim.add_particle(PSE, (0.05 * npairs + 0.5, 0.5, 0.5), material=mats[0])
    return sim


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("model", ["linear", "hertz_mindlin"])
def test_sphere_kernel_dissipation_per_evaluation(model, threads):
    # one pair (the scalar tail), two (one SSE2 pass) and three (a pass and the tail): the energy dissipated in the
    # first steps of fresh scenes, bit for bit
    for seed in range(12):
        for npairs in (1, 2, 3):
            out = []
            for mixed in (False, True):
                sim = _pairs_scene(model, npairs, mixed, np.random.default_rng(seed), threads)
                d = []
                for _ in range(3):
                    sim.run(1, progress=False)
                    d.append(sim.energies()["dissipated"])
                out.append(d)
            assert out[0] == out[1], (seed, npairs)
            assert all(v != 0.0 for v in out[0])
