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


# --------------------------------------------------------------------------------------------- physics
@pytest.mark.parametrize("scene", ["box_spheres", "box_pse"])
def test_love_weber_stress_equals_the_wall_stress_of_a_settled_box(scene, request):
    """Hydrostatic servo compression to 10 kPa: once settled, the volume-averaged (Love-Weber) stress equals the
    stress the walls carry (equilibrium), and both equal the target."""
    sim = request.getfixturevalue(scene)
    m = dem.measure.measure(sim)
    assert m["unbalanced_force"] < 0.01
    bs = dem.measure.boundary_stress(sim)
    np.testing.assert_allclose(bs, 10e3, rtol=0.01)
    np.testing.assert_allclose(np.diag(m["stress"]), bs, rtol=0.02)
    np.testing.assert_allclose(m["boundary_stress"], bs, rtol=1e-12)
    assert m["p"] == pytest.approx(10e3, rel=0.02)
    # hydrostatic: the normal stresses agree; the shear stresses (carried by the lever arms of the wall forces in
    # so small a specimen) stay a few % of p, and the tensor is symmetric (moment equilibrium)
    assert dem.measure.stress_invariants(np.diag(np.diag(m["stress"])))[1] < 0.02 * m["p"]
    assert m["q"] < 0.1 * m["p"]
    np.testing.assert_allclose(m["stress"], m["stress"].T, rtol=0, atol=1e-3 * m["p"])
    np.testing.assert_allclose(dem.measure.stress_tensor(sim), m["stress"], rtol=1e-12)
    # the box volume is the inner volume between the current wall planes
    p = sim.wall_points
    box = sim.walls.boxes[0]["walls"]
    vol = np.prod([p[box[2 * a + 1], a] - p[box[2 * a], a] for a in range(3)])
    assert m["volume"] == pytest.approx(vol, rel=1e-12)
    assert 0.0 < m["porosity"] < 0.6
    assert m["void_ratio"] == pytest.approx(m["porosity"] / (1.0 - m["porosity"]), rel=1e-12)


def test_periodic_stress_goes_through_the_images(cell_mixed):
    """In the periodic cell about a third of the contacts cross the boundary; without their image shift the
    branch vectors would span the cell and the stress would be wrong by orders of magnitude."""
    sim = cell_mixed
    m = dem.measure.measure(sim)
    c = sim.contacts()
    assert m["volume"] == pytest.approx(sim.cell.volume, rel=1e-12)
    np.testing.assert_allclose(m["stress"], ref.stress_sum(sim, c) / sim.cell.volume, rtol=1e-10,
                               atol=1e-10 * m["p"])
    assert np.all(np.isnan(m["boundary_stress"]))
    # every branch vector is a contact distance (shorter than two bounding radii), images included
    l = ref.branch_vectors(sim, c)
    rad = sim.bounding_radii
    assert np.all(np.linalg.norm(l, axis=1) <= rad[c["i"]] + rad[c["j"]])
    assert m["p"] > 0


def _lattice_sim(n=3, r=0.005, squeeze=1e-3, cell_matrix=None):
    """Simple-cubic lattice of spheres (radius r) at spacing 2 r (1 - squeeze) filling a periodic cell."""
    d = 2 * r * (1 - squeeze)
    L = n * d
    h = np.diag([L, L, L]) if cell_matrix is None else cell_matrix
    cell = dem.PeriodicCell.from_matrix(h)
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), cell=cell, skin=0.1 * r)
    red = (np.array([(i, j, k) for i in range(n) for j in range(n) for k in range(n)], float) + 0.5) / n
    sim.add_particles([r] * len(red), red @ h.T, material=dem.Material(kn=1e5))
    return sim, d


def test_simple_cubic_lattice_fabric_coordination_and_stress():
    sim, d = _lattice_sim()
    m = dem.measure.measure(sim)
    np.testing.assert_allclose(m["fabric"], np.eye(3) / 3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dem.measure.fabric_tensor(sim), np.eye(3) / 3, rtol=0, atol=1e-12)
    assert m["coordination"] == 6.0 and m["coordination_no_rattlers"] == 6.0
    assert m["n_rattlers"] == 0 and m["n_contacts"] == 81
    np.testing.assert_array_equal(m["coordination_histogram"], [0] * 6 + [27])
    # every contact carries the same force f along a cell axis: sigma = f / d^2 I (each grain has three contacts
    # of its own, branch length d, in a volume d^3)
    f = m["mean_normal_force"]
    assert f > 0
    np.testing.assert_allclose(m["stress"], f / d ** 2 * np.eye(3), rtol=1e-9, atol=1e-9 * f / d ** 2)
    assert m["q"] < 1e-9 * m["p"]
    assert m["porosity"] == pytest.approx(1 - 4 / 3 * np.pi * 0.005 ** 3 / d ** 3, rel=1e-12)
    assert m["unbalanced_force"] < 1e-9


def test_lattice_in_a_rotated_cell():
    """The same lattice in the cell rotated as a whole (a general cell matrix R h, every contact across a face
    through an image): sigma' = R sigma R^T, fabric' = R (I/3) R^T = I/3."""
    R, _ = _rotation((1.0, -2.0, 0.5), 0.9)
    sim0, d = _lattice_sim()
    sim, _ = _lattice_sim(cell_matrix=R @ np.diag([3 * d] * 3))
    a, b = dem.measure.measure(sim0), dem.measure.measure(sim)
    assert b["n_contacts"] == 81 and b["coordination"] == 6.0
    c = sim.contacts()
    assert np.sum(np.any(c["image"] != 0, axis=1)) >= 27
    np.testing.assert_allclose(b["stress"], R @ a["stress"] @ R.T, rtol=0, atol=1e-9 * a["p"])
    np.testing.assert_allclose(b["fabric"], np.eye(3) / 3, rtol=0, atol=1e-12)
    assert b["p"] == pytest.approx(a["p"], rel=1e-9)


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    q = np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]
    return R, q


def _qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b.T
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=1)


def test_mean_stress_is_invariant_under_a_rotation_of_the_packing(box_pse):
    """The grains of the compressed PSE box (walls dropped, fresh contacts, at rest), and the same packing rotated
    rigidly: sigma' = R sigma R^T, p and q unchanged (to the narrow-phase tolerance)."""
    R, qr = _rotation((0.3, -0.5, 0.8), 0.7)
    shapes, x, qs = box_pse.shapes, box_pse.positions, box_pse.quaternions
    out = []
    for rot in (False, True):
        sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
        xx = x @ R.T if rot else x
        qq = _qmul(qr, qs) if rot else qs
        sim.add_particles(list(shapes), xx, quaternions=qq, material=dem.Material(kn=1e5, friction=0.3))
        out.append(dem.measure.measure(sim, volume=1e-5))
    a, b = out
    assert a["n_contacts"] == b["n_contacts"] > 20
    np.testing.assert_allclose(b["stress"], R @ a["stress"] @ R.T, rtol=0, atol=1e-3 * a["p"])
    assert b["p"] == pytest.approx(a["p"], rel=1e-3)
    assert b["q"] == pytest.approx(a["q"], rel=1e-2, abs=1e-3 * a["p"])
    np.testing.assert_allclose(b["fabric"], R @ a["fabric"] @ R.T, rtol=0, atol=1e-3)


def test_rattlers_are_removed_iteratively():
    """A tetrahedron of four touching spheres (3 contacts each), a two-sphere chain hanging off it (B touches the
    tetrahedron and A, A only B) and an isolated sphere C: first C (0) and A (1) go, then B (down to 1)."""
    r = 0.005
    d = 2 * r * (1 - 1e-3)
    tet = np.array([[0, 0, 0], [d, 0, 0], [d / 2, d * np.sqrt(3) / 2, 0],
                    [d / 2, d * np.sqrt(3) / 6, d * np.sqrt(2 / 3)]])
    b = tet[0] - np.array([0, 0, d])             # below sphere 0 only
    a = b - np.array([0, 0, d])                  # below B only
    c = np.array([0.1, 0.1, 0.1])
    pos = np.vstack([tet, b, a, c])
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particles([r] * 7, pos, material=dem.Material(kn=1e5))
    counts = sim.coordination_numbers()
    np.testing.assert_array_equal(counts, [4, 3, 3, 3, 2, 1, 0])
    full = dem.measure.coordination(sim)
    assert full["mean"] == pytest.approx(2 * 8 / 7)
    np.testing.assert_array_equal(full["histogram"], [1, 1, 1, 3, 1])
    assert full["n_rattlers"] == 3
    core = dem.measure.coordination(sim, rattlers=False)
    assert core["mean"] == pytest.approx(3.0)
    np.testing.assert_array_equal(core["histogram"], [0, 0, 0, 4])
    assert core["n_rattlers"] == 3
    pairs = sim._ensure_engine().measure_sums(True)["pairs"]
    np.testing.assert_array_equal(ref.rattlers(7, pairs), [False] * 4 + [True] * 3)
    # a stricter threshold removes everything: the tetrahedron grains have 3 < 4 contacts
    none = dem.measure.coordination(sim, rattlers=False, min_contacts=4)
    assert none["n_rattlers"] == 7 and np.isnan(none["mean"])
    m = dem.measure.measure(sim, volume=1e-3)
    assert m["n_rattlers"] == 3 and m["coordination_no_rattlers"] == pytest.approx(3.0)


def test_rattler_removal_matches_the_reference_loop(box_pse, cell_mixed):
    for sim in (box_pse, cell_mixed):
        pairs = sim._ensure_engine().measure_sums(True)["pairs"]
        n = sim.n_particles
        for k in (2, 3, 4, 5):
            want = ref.rattlers(n, pairs, k)
            got = dem.measure.coordination(sim, rattlers=False, min_contacts=k)
            assert got["n_rattlers"] == int(want.sum())
            keep = ~want
            sel = keep[pairs[:, 0]] & keep[pairs[:, 1]]
            if keep.any():
                assert got["mean"] == pytest.approx(2 * sel.sum() / keep.sum(), rel=1e-12)


def test_q_formula_on_known_tensors():
    p, q = dem.measure.stress_invariants(np.diag([300.0, 100.0, 100.0]))
    assert p == pytest.approx(500 / 3) and q == pytest.approx(200.0)
    p, q = dem.measure.stress_invariants(np.diag([5.0, 5.0, 5.0]))
    assert p == pytest.approx(5.0) and q == pytest.approx(0.0, abs=1e-14)
    # general: q^2 = 1/2 [(s11 - s22)^2 + (s22 - s33)^2 + (s33 - s11)^2] + 3 (s12^2 + s23^2 + s13^2)
    s = np.array([[4.0, 1.0, -2.0], [1.0, -3.0, 0.5], [-2.0, 0.5, 7.0]])
    want = np.sqrt(0.5 * ((4 + 3) ** 2 + (-3 - 7) ** 2 + (7 - 4) ** 2) + 3 * (1 + 0.25 + 4))
    p, q = dem.measure.stress_invariants(s)
    assert p == pytest.approx(8 / 3) and q == pytest.approx(want, rel=1e-14)
    # the eigenvalues of a rotated axisymmetric tensor: q = |s1 - s3|
    R, _ = _rotation((1, 2, 3), 1.1)
    p, q = dem.measure.stress_invariants(R @ np.diag([7.0, 2.0, 2.0]) @ R.T)
    assert q == pytest.approx(5.0, rel=1e-12) and p == pytest.approx(11 / 3, rel=1e-12)
    # antisymmetric part ignored
    p2, q2 = dem.measure.stress_invariants(s + np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 0]]))
    assert (p2, q2) == pytest.approx((8 / 3, want), rel=1e-14)


def test_unbalanced_force_kinetic_energy_and_solid_volume_against_the_reference(box_pse):
    sim = box_pse
    m = dem.measure.measure(sim)
    assert m["unbalanced_force"] == pytest.approx(ref.unbalanced_force(sim), rel=1e-10)
    e = sim.energies()
    assert m["kinetic_energy"] == pytest.approx(e["kinetic_translational"] + e["kinetic_rotational"], rel=1e-10)
    # exact PSE volumes (closed form of morpho.mass) against masses / densities
    from morpho.mass import volume
    assert m["solid_volume"] == pytest.approx(sum(volume(s) for s in sim.shapes), rel=1e-10)
    assert m["solid_volume"] == pytest.approx(ref.solid_volume(sim), rel=1e-12)
    assert m["mean_normal_force"] > 0


def test_inertial_number():
    sim, d = _lattice_sim()
    m = dem.measure.measure(sim)
    assert np.isnan(m["inertial_number"])
    m = dem.measure.measure(sim, strain_rate=-0.01)
    rho = sim.materials[0].density
    assert m["inertial_number"] == pytest.approx(0.01 * 0.01 * np.sqrt(rho / m["p"]), rel=1e-12)
    m2 = dem.measure.measure(sim, strain_rate=0.01, mean_diameter=0.02)
    assert m2["inertial_number"] == pytest.approx(2 * m["inertial_number"], rel=1e-12)


def test_measure_has_every_logged_key(box_spheres):
    m = dem.measure.measure(box_spheres, strain_rate=0.01)
    for key in ("stress", "p", "q", "boundary_stress", "fabric", "coordination", "coordination_no_rattlers",
                "n_rattlers", "n_contacts", "mean_normal_force", "porosity", "void_ratio", "volume",
                "unbalanced_force", "inertial_number", "kinetic_energy"):
        assert key in m
        assert np.all(np.isfinite(m[key])), key
    assert m["stress"].shape == (3, 3) and m["boundary_stress"].shape == (3,) and m["fabric"].shape == (3, 3)
    assert m["inertial_number"] < 1e-3


# --------------------------------------------------------------------------------------------- bad input
def test_bad_input():
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particle(0.005, (0, 0, 0))
    with pytest.raises(ValueError, match="volume="):
        dem.measure.measure(sim)
    with pytest.raises(ValueError, match="volume="):
        dem.measure.stress_tensor(sim)
    with pytest.raises(ValueError, match="exactly one box"):
        dem.measure.boundary_stress(sim)
    with pytest.raises(ValueError, match="volume must be > 0"):
        dem.measure.stress_tensor(sim, volume=-1.0)
    with pytest.raises(TypeError, match="volume must be a number"):
        dem.measure.stress_tensor(sim, volume="1")
    with pytest.raises(TypeError, match="dem.Simulation"):
        dem.measure.measure(object())
    with pytest.raises(ValueError, match="mean_diameter"):
        dem.measure.measure(sim, volume=1.0, strain_rate=0.1, mean_diameter=0.0)
    with pytest.raises(ValueError, match="strain_rate must be finite"):
        dem.measure.measure(sim, volume=1.0, strain_rate=np.nan)
    with pytest.raises(ValueError, match="min_contacts"):
        dem.measure.coordination(sim, min_contacts=0)
    with pytest.raises(ValueError, match="shape"):
        dem.measure.stress_invariants(np.zeros(3))
    # an open-top box has no volume either
    sim.add_box((-0.01, -0.01, -0.01), (0.01, 0.01, 0.01), open_top=True)
    with pytest.raises(ValueError, match="open-top box.*volume="):
        dem.measure.measure(sim)
    m = dem.measure.measure(sim, volume=1e-3)
    assert m["n_contacts"] == 0 and np.isnan(m["fabric"]).all() and np.isnan(m["unbalanced_force"])
    assert np.isnan(m["mean_normal_force"]) and m["coordination"] == 0.0


def test_measure_makes_no_python_call_per_contact(python_calls):
    """The Python calls of measure() do not grow with the number of contacts (81 vs 375 in the lattices)."""
    counts = []
    for n in (3, 5):
        sim, _ = _lattice_sim(n=n)
        m = dem.measure.measure(sim)
        assert m["n_contacts"] == 3 * n ** 3
        counts.append(python_calls(lambda: dem.measure.measure(sim, strain_rate=0.01)))
    assert counts[0] == counts[1]
