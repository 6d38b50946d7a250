"""Extreme pairs: eps 0.05-1.95, needles and plates to 50:1, size ratios to 20:1, deep overlaps, touching,
coincident centres, axis-aligned normals (a 2e4-pair version of scripts/extreme_pairs.py); pairs at exactly or
nearly coincident centres get a contact with a deterministic normal, and separate in the engine."""
import numpy as np
import pytest

import dem
from dem import _contact_ref as ref
from dem import contact as C
from dem import contact_pairs as CP
from dem.contact import detect_pairs
from morpho.geometry import support
from morpho.shape import PolySuperellipsoid
from morpho.transforms import quaternion_to_matrix

KEYS = ("shape_a", "pos_a", "quat_a", "shape_b", "pos_b", "quat_b")


@pytest.fixture(scope="module")
def extreme():
    P = CP.extreme_pairs(20000, seed=77)
    return P, C.detect_pairs(**{k: P[k] for k in KEYS})


def test_no_nan(extreme):
    P, r = extreme
    for arr in (r.overlap, r.normal, r.point_a, r.point_b):
        assert np.all(np.isfinite(arr))
    np.testing.assert_allclose(np.linalg.norm(r.normal, axis=1), 1.0, atol=1e-9)


def test_no_wrong_sign(extreme):
    P, r = extreme
    assert np.all(r.overlap[P["separated"]] <= 0.0)


def test_no_missed_contact(extreme):
    P, r = extreme
    certain, _ = CP.certain_contacts(P)
    assert certain.sum() > 10000
    assert np.sum(certain & (r.overlap <= 0.0)) == 0


def test_overlap_never_above_construction(extreme):
    # f(c) >= overlap for every c, so a reported depth well above the construction value d = f(c_true) is a worse
    # local minimum; count them (deep pairs only) and bound them
    P, r = extreme
    size = np.minimum(P["shape_a"][:, :6].max(axis=1), P["shape_b"][:, :6].max(axis=1))
    shallow = (P["mode"] == "shallow")
    above = r.overlap > P["depth"] * (1 + 1e-3) + 1e-8 * size
    assert np.mean(above[shallow]) < 0.01
    assert np.mean(above[P["mode"] == "deep"]) < 0.1


def test_coincident_centres_overlap_deeply(extreme):
    P, r = extreme
    k = P["coincident"]
    assert np.all(r.overlap[k] > 0)
    # the depth is at least the smaller inscribed half-axis of the two
    rmin = np.minimum(P["shape_a"][k, :6].min(axis=1), P["shape_b"][k, :6].min(axis=1))
    assert np.all(r.overlap[k] >= rmin * (1 - 1e-6))


def test_deep_overlap_against_bruteforce(extreme):
    P, r = extreme
    idx = np.where((P["mode"] == "deep") & (P["shape_a"][:, 6:].min(axis=1) > 0.3)
                   & (P["shape_b"][:, 6:].min(axis=1) > 0.3))[0][:4]
    for i in idx:
        bf, _ = ref.penetration_bruteforce(*[P[k][i] for k in KEYS], n_dirs=2000)
        # the kernel finds a local minimum of the overlap over the normal sphere: never below the global minimum
        assert r.overlap[i] >= bf * (1 - 1e-6) - 1e-9


def test_touching_pairs_are_not_wrong():
    P = CP.extreme_pairs(3000, seed=5)
    r = C.detect_pairs(**{k: P[k] for k in KEYS})
    t = P["mode"] == "touching"
    size = np.minimum(P["shape_a"][:, :6].max(axis=1), P["shape_b"][:, :6].max(axis=1))
    # d = 0: any reported overlap is within rounding of zero
    assert np.all(r.overlap[t] <= 1e-9 * size[t])


@pytest.mark.parametrize("eps", [0.05, 0.1, 0.5, 1.0, 1.5, 1.95])
def test_axis_aligned_normals(eps):
    a = PolySuperellipsoid.superellipsoid(0.6, 0.4, 0.3, eps, eps).params
    for axis in range(3):
        for sgn in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sgn
            ext = [0.6, 0.4, 0.3][axis]
            pos_b = n * (2 * ext - 0.01)
            r = C.detect_pairs(a, np.zeros(3), [1, 0, 0, 0], a, pos_b, [1, 0, 0, 0])
            assert np.isfinite(r.overlap[0])
            np.testing.assert_allclose(r.overlap[0], 0.01, rtol=1e-6)
            np.testing.assert_allclose(r.normal[0], n, atol=1e-6)


def test_needle_and_plate_scales():
    needle = [5.0, 5.0, 0.1, 0.1, 0.1, 0.1, 1.0, 1.0]
    plate = [3.0, 3.0, 3.0, 3.0, 0.06, 0.06, 0.3, 0.3]
    for scale in (1e-6, 1.0, 1e3):
        s1 = np.array(needle) * np.r_[np.full(6, scale), 1, 1]
        s2 = np.array(plate) * np.r_[np.full(6, scale), 1, 1]
        # needle lying across the plate, 1% of the needle thickness deep
        r = C.detect_pairs(s1, [0, 0, (0.06 + 0.1 - 0.001) * scale], [1, 0, 0, 0], s2, [0, 0, 0], [1, 0, 0, 0])
        np.testing.assert_allclose(r.overlap[0], 0.001 * scale, rtol=1e-4)
        np.testing.assert_allclose(np.abs(r.normal[0, 2]), 1.0, atol=1e-8)
        r = C.detect_pairs(s1, [0, 0, (0.06 + 0.1 + 0.001) * scale], [1, 0, 0, 0], s2, [0, 0, 0], [1, 0, 0, 0])
        assert r.overlap[0] <= 0


PSE = np.array([3e-3, 2e-3, 4e-3, 2.5e-3, 2e-3, 3e-3, 0.7, 1.3])
SPHERE = np.array([2e-3] * 6 + [1.0, 1.0])
Q0 = np.array([1.0, 0.0, 0.0, 0.0])
Q1 = np.array([0.9, 0.3, -0.2, 0.25]) / np.linalg.norm([0.9, 0.3, -0.2, 0.25])
# (identical PSEs at one pose with the identity orientation are the case that had no contact: GJK's first two
# support points are exactly opposite)
PAIRS = {"pse-pse": (PSE, PSE, Q0, Q0), "pse-pse-rotated": (PSE, PSE, Q1, Q1), "pse-sphere": (PSE, SPHERE, Q1, Q0),
         "sphere-pse": (SPHERE, PSE, Q0, Q1), "sphere-sphere": (SPHERE, SPHERE, Q0, Q0)}
OFFSETS = [0.0, 1e-300, 1e-15 * 4e-3, 1e-9]


@pytest.mark.parametrize("offset", OFFSETS)
@pytest.mark.parametrize("name", sorted(PAIRS))
def test_coincident_centres_get_a_contact(name, offset):
    sa, sb, qa, qb = PAIRS[name]
    pa = np.array([0.1, -0.2, 0.3])
    pb = pa + np.array([offset, 0.0, 0.0])
    c = detect_pairs(sa, pa, qa, sb, pb, qb)
    assert c.overlap[0] > 0.0
    n = c.normal[0]
    assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-12)
    # the depth is the true penetration along the normal, h_A(n) + h_B(-n) - n.(pb - pa), and (coincident
    # centres) the smallest over all directions: the brute-force minimum
    ra, rb = quaternion_to_matrix(qa), quaternion_to_matrix(qb)
    ha = float(n @ (ra @ support((ra.T @ n)[None], sa[:6], sa[6], sa[7])[0]))
    hb = float(-n @ (rb @ support((rb.T @ -n)[None], sb[:6], sb[6], sb[7])[0]))
    assert c.overlap[0] == pytest.approx(ha + hb - n @ (pb - pa), rel=1e-9)
    brute, _ = ref.penetration_bruteforce(sa, pa, qa, sb, pb, qb, n_dirs=2000)
    assert c.overlap[0] == pytest.approx(brute, rel=2e-3)
    # the NumPy reference finds the same contact
    r = ref.contact_pair(sa, pa, qa, sb, pb, qb)
    assert r["overlap"] == pytest.approx(c.overlap[0], rel=1e-6)
    assert abs(float(r["normal"] @ n)) > 1.0 - 1e-6


def test_exactly_coincident_normal_is_deterministic():
    """Exact coincidence: spheres separate along +x (fixed axis); PSEs along the direction of the smallest
    combined extent h_A(c) + h_A(-c) (the width), the same at every call."""
    c = detect_pairs(SPHERE, (0, 0, 0), Q0, SPHERE, (0, 0, 0), Q0)
    assert np.array_equal(c.normal[0], [1.0, 0.0, 0.0]) and c.overlap[0] == pytest.approx(4e-3)
    box = np.array([3e-3, 3e-3, 5e-3, 5e-3, 1e-3, 1e-3, 1.0, 1.0])  # thinnest along z: width 2 mm
    runs = [detect_pairs(box, (0, 0, 0), Q0, box, (0, 0, 0), Q0) for _ in range(3)]
    for r in runs:
        assert abs(r.normal[0, 2]) == pytest.approx(1.0, abs=1e-9)
        assert r.overlap[0] == pytest.approx(2e-3, rel=1e-9)
        assert np.array_equal(r.normal, runs[0].normal)


@pytest.mark.parametrize("name", ["pse-pse", "pse-pse-rotated", "pse-sphere", "sphere-sphere"])
def test_coincident_pair_separates_in_the_engine(name):
    sa, sb, qa, qb = PAIRS[name]
    sim = dem.Simulation(dt=2e-6, gravity=(0, 0, 0))
    mat = dem.Material(density=2650.0, kn=1e3, restitution=0.5)
    sim.add_particle(sa, (0, 0, 0), qa, material=mat)
    sim.add_particle(sb, (0, 0, 0), qb, material=mat)
    # the two mass centres coincide; place the geometric centres at one point too
    xg = sim.geometric_centres
    sim2 = dem.Simulation(dt=2e-6, gravity=(0, 0, 0))
    sim2.add_particle(sa, -xg[0], qa, material=mat)
    sim2.add_particle(sb, -xg[1], qb, material=mat)
    for s in (sim, sim2):
        c = s.contacts()
        assert len(c["i"]) == 1 and c["overlap"][0] > 0.0
        assert np.linalg.norm(s.forces[0]) > 0.0
        s.run(3000)
        d0 = np.linalg.norm(s.positions[1] - s.positions[0])
        s.run(3000)
        assert np.linalg.norm(s.positions[1] - s.positions[0]) > d0
        assert len(s.contacts()["i"]) == 0
