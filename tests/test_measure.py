"""Measurements (dem/measure.py, compiled sums dem/_measure.pxi, NumPy reference dem/_measure_ref.py): the
compiled Love-Weber sum against the reference on sphere, PSE and periodic packings."""
import numpy as np
import pytest

import dem
from dem import _measure_ref as ref
from dem.updaters import WallServo

PSE = np.array([0.006, 0.005, 0.0052, 0.0058, 0.0045, 0.0048, 0.7, 1.3])


def _box_spheres(n_side=4, stress=10e3, steps=20000):
    """n_side^3 spheres (radii 4.5-5 mm) in a box servoed to ``stress`` (Pa) on all six faces."""
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), damping=0.3)
    rng = np.random.default_rng(0)
    g = np.arange(n_side) * 0.0105 + 0.006
    pos = np.array([(x, y, z) for x in g for y in g for z in g]) + rng.uniform(-3e-4, 3e-4, (n_side ** 3, 3))
    sim.add_particles(list(rng.uniform(0.0045, 0.005, len(pos))), pos, material=dem.Material(kn=1e5, friction=0.3))
    side = n_side * 0.0105 + 0.006
    box = sim.add_box((0, 0, 0), (side,) * 3, material=dem.Material(kn=1e6))
    sim.add_updater(WallServo(box, stress, gain=5e-6, max_velocity=0.05))
    sim.run(steps, progress=False)
    return sim


def _box_pse(n_side=3, stress=10e3, steps=20000):
    """n_side^3 randomly oriented PSEs in a servoed box."""
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), damping=0.3)
    rng = np.random.default_rng(1)
    sp = 0.0135
    g = np.arange(n_side) * sp + 0.008
    pos = np.array([(x, y, z) for x in g for y in g for z in g]) + rng.uniform(-3e-4, 3e-4, (n_side ** 3, 3))
    shapes = []
    for _ in range(len(pos)):
        row = PSE.copy()
        row[:6] *= rng.uniform(0.85, 0.95)
        shapes.append(row)
    q = rng.normal(size=(len(pos), 4))
    sim.add_particles(shapes, pos, quaternions=q / np.linalg.norm(q, axis=1)[:, None],
                      material=dem.Material(kn=1e5, friction=0.3))
    side = (n_side - 1) * sp + 0.016
    box = sim.add_box((0, 0, 0), (side,) * 3, material=dem.Material(kn=1e6))
    sim.add_updater(WallServo(box, stress, gain=5e-6, max_velocity=0.05))
    sim.run(steps, progress=False)
    return sim


def _cell_mixed(steps=6000):
    """125 spheres and PSEs in a triclinic periodic cell compressed by a prescribed strain rate, then held."""
    L = 0.06
    cell = dem.PeriodicCell((0, 0, 0), (L, L, L), tilt=(0.003, -0.002, 0.0025))
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), damping=0.2, cell=cell, skin=0.002)
    rng = np.random.default_rng(3)
    g = 5
    sites = np.array([(i, j, k) for i in range(g) for j in range(g) for k in range(g)], float)
    x = cell.origin + ((sites + 0.5 + rng.uniform(-0.02, 0.02, sites.shape)) / g) @ cell.matrix.T
    mat = dem.Material(kn=1e5, friction=0.3)
    for k in range(len(x)):
        sh = PSE * np.r_[np.full(6, 0.8), 1.0, 1.0] if k % 2 else 0.0048
        sim.add_particle(sh, x[k], quaternion=rng.normal(size=4), velocity=rng.normal(0, 0.05, 3), material=mat)
    sim.operations.append(dem.CellStrainRate(rates=(-6.0, -6.0, -6.0), every=1, stop=steps))
    sim.run(steps + 2000, progress=False)
    return sim


@pytest.fixture(scope="module")
def box_spheres():
    return _box_spheres()


@pytest.fixture(scope="module")
def box_pse():
    return _box_pse()


@pytest.fixture(scope="module")
def cell_mixed():
    return _cell_mixed()


# --------------------------------------------------------------------------------------------- compiled vs NumPy
@pytest.mark.parametrize("scene", ["box_spheres", "box_pse", "cell_mixed"])
def test_contact_stress_sum_matches_the_numpy_reference(scene, request):
    sim = request.getfixturevalue(scene)
    d = sim._ensure_engine().measure_sums(pairs=True)
    c = sim.contacts()
    pair = c["kind"] == 0
    assert d["n_pair"] == int(pair.sum()) > 20
    assert d["n_wall"] == int((~pair).sum())
    if scene == "cell_mixed":
        # pairs through periodic images are part of the sum
        assert np.sum(np.any(c["image"][pair] != 0, axis=1)) > 20
        assert d["n_wall"] == 0
    else:
        assert d["n_wall"] > 10
    want = ref.stress_sum(sim, c)
    scale = np.abs(want).max()
    assert scale > 0
    np.testing.assert_allclose(d["stress_sum"], want, rtol=0, atol=1e-12 * scale)
    wp, ww = ref.stress_parts(sim, c)
    np.testing.assert_allclose(d["pair_stress_sum"], wp, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(d["wall_stress_sum"], ww, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(d["pair_stress_sum"] + d["wall_stress_sum"], d["stress_sum"], rtol=0,
                               atol=1e-12 * scale)
    # compressed packing: positive normal stresses (compression positive), nearly symmetric tensor
    assert np.all(np.diag(d["stress_sum"]) > 0)
    np.testing.assert_allclose(d["stress_sum"], d["stress_sum"].T, rtol=0, atol=0.05 * scale)
    # the other sums of the pass
    np.testing.assert_array_equal(d["coordination"], ref.coordination_counts(sim, c))
    np.testing.assert_allclose(d["net_force"], ref.net_force(sim, c), rtol=0,
                               atol=1e-12 * np.abs(c["force"]).max())
    np.testing.assert_allclose(d["fabric_sum"] / d["n_pair"], ref.fabric(sim, c), rtol=0, atol=1e-12)
    assert sorted(map(tuple, d["pairs"])) == sorted(zip(c["i"][pair], c["j"][pair]))
