"""Contact kernel (dem._contact via dem.contact) against its NumPy reference and known configurations."""
import numpy as np
import pytest

from dem import _contact_ref as ref
from dem import _contact_testing
from dem import contact as C
from dem import contact_pairs as CP
from morpho.shape import PolySuperellipsoid
from morpho.transforms import quaternion_to_matrix, random_quaternions

KEYS = ("shape_a", "pos_a", "quat_a", "shape_b", "pos_b", "quat_b")


def _kw(P, sl=slice(None)):
    return {k: P[k][sl] for k in KEYS}


def _errors(r, P):
    depth = np.abs(r.overlap - P["depth"]) / P["depth"]
    pt = np.maximum(np.linalg.norm(r.point_a - P["point_a"], axis=1),
                    np.linalg.norm(r.point_b - P["point_b"], axis=1)) / P["r_mean"]
    return depth, pt


@pytest.mark.parametrize("group", [1, 2, 3])
def test_paper_groups_contacting(group):
    P = CP.paper_pairs(group, 4000, (0.0, 0.01), seed=10 + group)
    r = C.detect_pairs(**_kw(P))
    assert np.all(np.isfinite(r.overlap)) and np.all(np.isfinite(r.normal))
    assert np.all(r.overlap > 0.0), "missed contact"
    depth, pt = _errors(r, P)
    assert np.mean(depth < 1e-3) >= 0.99
    assert np.mean(pt < 1e-3) >= 0.99
    assert np.mean(r.support_calls) <= 20.0
    cosang = np.einsum("ij,ij->i", r.normal, P["normal"])
    assert np.all(cosang > 0.9)
    assert np.mean(cosang > 1 - 5e-5) >= 0.99
    np.testing.assert_allclose(np.linalg.norm(r.normal, axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("group", [1, 2, 3])
def test_paper_groups_separated(group):
    P = CP.paper_pairs(group, 4000, (-0.25, 0.0), seed=20 + group)
    r = C.detect_pairs(**_kw(P))
    assert np.all(np.isfinite(r.overlap))
    assert np.all(r.overlap <= 0.0), "wrong-sign contact"
    # -overlap is a proven lower bound of the gap, which is -depth here
    assert np.all(-r.overlap <= -P["depth"] * (1 + 1e-9) + 1e-12)
    # the paper excludes most separated pairs with zero iterations
    assert np.mean(r.iterations == 0) > 0.5


def test_kernel_matches_reference():
    P = CP.paper_pairs(1, 60, (0.0, 0.01), seed=3)
    Q = CP.paper_pairs(1, 30, (-0.25, 0.0), seed=4)
    # The reference evaluates pow/log with NumPy, the kernel with the project's inline log2/exp2: a last-bit
    # difference (e.g. a new NumPy release) may flip a borderline stopping test and change a counter by one
    # iteration, never the answer. Counters must agree on all but a few pairs; the answers on every pair.
    same_path = total = 0
    for S in (P, Q):
        r = C.detect_pairs(**_kw(S), threads=1)
        for i in range(len(S["depth"])):
            o = ref.contact_pair(*[S[k][i] for k in KEYS])
            assert o["method"] == r.method[i]
            same_path += (o["support_calls"] == r.support_calls[i]) and (o["iterations"] == r.iterations[i])
            total += 1
            np.testing.assert_allclose(o["overlap"], r.overlap[i], rtol=1e-7, atol=1e-12)
            np.testing.assert_allclose(o["normal"], r.normal[i], atol=1e-7)
            np.testing.assert_allclose(o["point_a"], r.point_a[i], atol=1e-6)
    assert same_path >= total - 2, f"{total - same_path} of {total} pairs took another path"


def test_reference_against_bruteforce_depth():
    P = CP.paper_pairs(1, 6, (0.0, 0.01), seed=5)
    for i in range(6):
        args = [P[k][i] for k in KEYS]
        o = ref.contact_pair(*args)
        bf, _ = ref.penetration_bruteforce(*args, n_dirs=1500)
        assert o["overlap"] <= bf * (1 + 1e-3) + 1e-9
        assert o["overlap"] >= bf - 1e-9


def test_warm_start_reduces_calls():
    P = CP.paper_pairs(1, 2000, (0.0, 0.01), seed=6)
    cold = C.detect_pairs(**_kw(P))
    rng = np.random.default_rng(0)
    guess = P["normal"] + 0.01 * rng.normal(size=P["normal"].shape)
    warm = C.detect_pairs(**_kw(P), normal_guess=guess)
    assert warm.support_calls.mean() < cold.support_calls.mean()
    np.testing.assert_allclose(warm.overlap, cold.overlap, rtol=2e-3, atol=1e-9)
    # the exact cached normal converges immediately
    again = C.detect_pairs(**_kw(P), normal_guess=cold.normal)
    assert np.all(again.overlap > 0)
    assert again.support_calls.mean() <= 4.0


def test_threads_match_serial():
    P = CP.paper_pairs(1, 3000, (-0.05, 0.01), seed=7)
    a = C.detect_pairs(**_kw(P), threads=1)
    b = C.detect_pairs(**_kw(P), threads=0)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_sphere_sphere_analytic():
    s = PolySuperellipsoid.sphere(0.5).params
    r = C.detect_pairs(s, [0, 0, 0], [1, 0, 0, 0], PolySuperellipsoid.sphere(0.25).params, [0.7, 0, 0],
                       [0.3, 0.1, 0.2, 0.9])
    assert C.METHODS[r.method[0]] == "sphere"
    np.testing.assert_allclose(r.overlap, 0.05, rtol=1e-14)
    np.testing.assert_allclose(r.normal[0], [1, 0, 0])
    np.testing.assert_allclose(r.point_a[0], [0.5, 0, 0])
    np.testing.assert_allclose(r.point_b[0], [0.45, 0, 0])
    assert r.support_calls[0] == 0
    r = C.detect_pairs(s, [0, 0, 0], [1, 0, 0, 0], s, [0, 0, 0], [1, 0, 0, 0])
    assert r.overlap[0] == 1.0 and np.all(np.isfinite(r.normal))


def test_spheres_through_general_path_match_analytic():
    # an ellipsoid with equal radii that is not bit-identical to a sphere takes the general path
    rng = np.random.default_rng(8)
    n = 500
    ra = rng.uniform(0.2, 1.0, n)
    rb = rng.uniform(0.2, 1.0, n)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dist = (ra + rb) * rng.uniform(0.9, 1.1, n)
    sa = np.column_stack([np.repeat(ra[:, None], 6, 1), np.ones(n), np.ones(n) * (1 - 1e-15)])
    sb = np.column_stack([np.repeat(rb[:, None], 6, 1), np.ones((n, 2))])
    r = C.detect_pairs(sa, np.zeros((n, 3)), [1, 0, 0, 0], sb, d * dist[:, None], random_quaternions(n, seed=1))
    truth = ra + rb - dist
    hit = truth > 0
    assert np.all((r.overlap > 0) == hit)
    np.testing.assert_allclose(r.overlap[hit], truth[hit], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(r.normal[hit], d[hit], atol=1e-5)


def test_flat_face_to_face():
    # paper Fig. 18: two blocky grains face to face, stacked along z with a small overlap
    box = PolySuperellipsoid.superellipsoid(1.0, 0.8, 0.5, 0.1, 0.1).params
    r = C.detect_pairs(box, [0, 0, 0], [1, 0, 0, 0], box, [0.2, -0.1, 0.999], [1, 0, 0, 0])
    assert r.overlap[0] > 0
    np.testing.assert_allclose(r.overlap[0], 0.001, rtol=1e-3)
    assert abs(r.normal[0, 2]) > 1 - 1e-6
    # both contact points lie in the overlap slab
    assert abs(r.point_a[0, 2] - 0.5) < 1e-3 and abs(r.point_b[0, 2] - 0.499) < 1e-3


def test_walls():
    s = PolySuperellipsoid.superellipsoid(0.5, 0.3, 0.2, 0.3, 1.2).params
    q = random_quaternions(50, seed=3)
    pos = np.column_stack([np.zeros(50), np.zeros(50), np.linspace(0.0, 0.8, 50)])
    r = C.detect_walls(s, pos, q, [0, 0, 0], [0, 0, 2.0])
    R = quaternion_to_matrix(q)
    # deepest point: minimum z of the surface = -h(-z) via the reference
    for i in range(50):
        o = ref.contact_plane(s, pos[i], q[i], [0, 0, 0], [0, 0, 1])
        np.testing.assert_allclose(r.overlap[i], o["overlap"], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(r.point_a[i], o["point_a"], atol=1e-12)
    pts = PolySuperellipsoid.from_params(s).sample_surface(4000, seed=1)
    zmin = np.min(np.einsum("nij,mj->nmi", R, pts)[..., 2], axis=1) + pos[:, 2]
    assert np.all(zmin >= -r.overlap - 1e-12)
    np.testing.assert_allclose(r.overlap, -zmin, atol=1e-2)
    assert np.all(r.support_calls == 1)
    np.testing.assert_allclose(r.normal, np.tile([0, 0, -1.0], (50, 1)))
    np.testing.assert_allclose(r.point_b[:, 2], 0.0, atol=1e-14)
    with pytest.raises(ValueError, match="plane_normal"):
        C.detect_walls(s, pos, q, [0, 0, 0], [0, 0, 0])


def test_facets_face_and_edge():
    s = PolySuperellipsoid.superellipsoid(0.5, 0.4, 0.3, 0.7, 1.3).params
    big = np.array([[-5, -5, 0], [5, -5, 0], [0, 5, 0]], float)
    q = random_quaternions(30, seed=4)
    pos = np.column_stack([np.zeros(30), np.zeros(30), np.linspace(0.1, 0.6, 30)])
    r = C.detect_facets(s, pos, q, big)
    w = C.detect_walls(s, pos, q, [0, 0, 0], [0, 0, 1])
    np.testing.assert_allclose(r.overlap, w.overlap, rtol=1e-12, atol=1e-14)
    assert set(C.method_names(r.method)) == {"facet_face"}
    # edge contact: a small triangle whose edge cuts the grain
    tri = np.array([[0.2, -2, -2], [0.2, 2, -2], [0.2, 0, -0.1]], float)
    for i in range(10):
        qi = q[i]
        e = C.detect_facets(s, [0, 0, 0], qi, tri)
        o = ref.contact_triangle(s, [0, 0, 0], qi, tri)
        assert np.isfinite(e.overlap[0])
        assert (e.overlap[0] > 0) == (o["overlap"] > 0)
        np.testing.assert_allclose(e.overlap[0], o["overlap"], rtol=1e-5, atol=1e-9)
    # far away: separated
    far = C.detect_facets(s, [0, 0, 10], q[0], tri)
    assert far.overlap[0] <= 0


def test_facet_edge_matches_bruteforce_depth():
    s = PolySuperellipsoid.ellipsoid(0.5, 0.4, 0.3).params
    tri = np.array([[0.35, -2, -2], [0.35, 2, -2], [0.35, 0, -0.1]], float)
    e = C.detect_facets(s, [0, 0, 0], [1, 0, 0, 0], tri)
    assert e.overlap[0] > 0 and C.METHODS[e.method[0]] == "facet_edge"
    # the triangle's top vertex (z = -0.1) lies inside the grain: the depth is the smallest translation that
    # separates them, no more than the best over the directions of the xz-plane
    cands = []
    for ang in np.linspace(0, np.pi / 2, 2001):
        c = np.array([np.cos(ang), 0, np.sin(ang)])
        h_a = float(c @ ref._Body(s, [0, 0, 0], [1, 0, 0, 0]).support(c))
        h_t = float(np.max(-(tri @ c)))
        cands.append(h_a + h_t)
    assert e.overlap[0] <= min(cands) + 1e-6


def test_bounding_radius_exact():
    rng = np.random.default_rng(9)
    shapes = np.column_stack([rng.uniform(0.05, 3.0, (12, 6)), rng.uniform(0.1, 1.9, (12, 2))])
    shapes[0, 6:] = [0.1, 0.1]
    shapes[1, 6:] = [1.9, 1.9]
    b = C.bounding_radius(shapes)
    for s, val in zip(shapes, b):
        p = PolySuperellipsoid.from_params(s)
        # the scipy-refined search in PolySuperellipsoid converges from below
        assert val >= p.bounding_radius * (1 - 1e-12)
        np.testing.assert_allclose(val, p.bounding_radius, rtol=1e-7)
        np.testing.assert_allclose(val, ref.bounding_radius_centre(s), rtol=1e-14)
    cen = np.array([PolySuperellipsoid.from_params(s).centroid for s in shapes[:6]])
    bc = C.bounding_radius(shapes[:6], about=cen)
    for s, c, val in zip(shapes[:6], cen, bc):
        p = PolySuperellipsoid.from_params(s)
        assert val >= p.bounding_radius_centroid * (1 - 1e-12)
        np.testing.assert_allclose(val, p.bounding_radius_centroid, rtol=1e-7)
        np.testing.assert_allclose(val, ref.bounding_radius_about(s, c), rtol=1e-12)
    # about the centre given explicitly: same as the closed form
    np.testing.assert_allclose(C.bounding_radius(shapes, about=np.zeros(3)), b, rtol=1e-10)
    # cube-like corner: the factor is the norm of the corner point, not a rule of thumb
    cube = [1, 1, 1, 1, 1, 1, 0.05, 0.05]
    assert C.bounding_radius(cube)[0] > 1.6


def test_bounding_radius_encloses_surface():
    rng = np.random.default_rng(10)
    for _ in range(5):
        s = np.concatenate([rng.uniform(0.1, 2.0, 6), rng.uniform(0.05, 1.95, 2)])
        p = PolySuperellipsoid.from_params(s)
        pts = p.sample_surface(3000, seed=2)
        assert np.max(np.linalg.norm(pts, axis=1)) <= C.bounding_radius(s)[0] * (1 + 1e-12)
        cen = p.centroid
        assert np.max(np.linalg.norm(pts - cen, axis=1)) <= C.bounding_radius(s, about=cen)[0] * (1 + 1e-12)


def test_validation_errors():
    s = [1, 1, 1, 1, 1, 1, 1, 1]
    with pytest.raises(ValueError, match="eps"):
        C.detect_pairs([1, 1, 1, 1, 1, 1, 2.0, 1], [0, 0, 0], [1, 0, 0, 0], s, [1, 0, 0], [1, 0, 0, 0])
    with pytest.raises(ValueError, match="rows"):
        C.detect_pairs(s, np.zeros((3, 3)), [1, 0, 0, 0], s, np.zeros((2, 3)), [1, 0, 0, 0])
    with pytest.raises(TypeError, match="unknown tolerance"):
        C.detect_pairs(s, [0, 0, 0], [1, 0, 0, 0], s, [1, 0, 0], [1, 0, 0, 0], e_x=1)
    with pytest.raises(ValueError, match="max_iter"):
        C.detect_pairs(s, [0, 0, 0], [1, 0, 0, 0], s, [1, 0, 0], [1, 0, 0, 0], max_iter=0)
    with pytest.raises(ValueError, match="zero quaternion"):
        C.detect_pairs(s, [0, 0, 0], [0, 0, 0, 0], s, [1, 0, 0], [1, 0, 0, 0])
    with pytest.raises(ValueError, match="normal_guess"):
        C.detect_pairs(s, [0, 0, 0], [1, 0, 0, 0], s, [1, 0, 0], [1, 0, 0, 0], normal_guess=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="triangles"):
        C.detect_facets(s, [0, 0, 0], [1, 0, 0, 0], np.zeros((2, 2)))
    with pytest.raises(ValueError, match="about"):
        C.bounding_radius(np.tile(s, (3, 1)), about=np.zeros((2, 3)))
    assert C.default_tolerances()["e_l"] > 0
    assert list(C.method_names([1, 3])) == ["sphere", "lm"]


def _facet_square(n_plane, half=0.05):
    n = np.asarray(n_plane, float) / np.linalg.norm(n_plane)
    t1 = np.cross(n, [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    v = np.array([(t1 + t2), (t1 - t2), (-t1 - t2), (-t1 + t2)]) * half
    return n, v, np.array([[0, 1, 2], [0, 2, 3]])


def test_facet_sphere_over_shared_diagonal():
    # engine report: a small sphere resting on a facet pair exactly over the shared diagonal edge got an edge
    # contact with a deeper overlap and a tilted normal from one facet; both facets must give the face contact
    n, v, faces = _facet_square([0.2, -0.4, 1.0])
    r, depth = 0.01, 1.387e-4
    sph = PolySuperellipsoid.sphere(r).params
    for frac in (0.0, 0.25, 0.5, -0.3):
        centre = frac * (v[2] - v[0]) * 0.5 + (r - depth) * n
        for f in faces:
            e = C.detect_facets(sph, centre, [1, 0, 0, 0], v[f])
            o = ref.contact_triangle(sph, centre, [1, 0, 0, 0], v[f])
            np.testing.assert_allclose(e.overlap[0], depth, rtol=1e-9)
            np.testing.assert_allclose(e.normal[0], -n, atol=1e-9)
            np.testing.assert_allclose(o["overlap"], depth, rtol=1e-9)
            np.testing.assert_allclose(o["normal"], -n, atol=1e-9)


def _facet_depth_bruteforce(shape, pos, quat, tri, n_dirs=20000):
    """Overlap of a posed grain and a triangle, min over c of h_A(c) + max_i(-c . v_i), by dense direction sampling
    (Fibonacci lattice) and a scipy Nelder-Mead polish of the best samples: an oracle independent of the kernel."""
    from scipy.optimize import minimize

    from morpho import geometry as mg

    R = quaternion_to_matrix(np.asarray(quat, float))
    k = np.arange(n_dirs) + 0.5
    phi = np.arccos(1.0 - 2.0 * k / n_dirs)
    th = np.pi * (1.0 + 5.0 ** 0.5) * k
    dirs = np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], axis=1)

    def f(c):
        c = np.atleast_2d(c)
        c = c / np.linalg.norm(c, axis=1, keepdims=True)
        s = (R @ mg.support(c @ R, shape[:6], shape[6], shape[7]).T).T + pos
        return np.einsum("ij,ij->i", c, s) + np.max(-(c @ tri.T), axis=1)

    vals = f(dirs)
    best = np.inf
    for i in np.argsort(vals)[:6]:
        res = minimize(lambda x: f(x)[0], dirs[i], method="Nelder-Mead",
                       options=dict(xatol=1e-12, fatol=1e-15, maxiter=4000))
        best = min(best, float(res.fun))
    return best


@pytest.mark.parametrize("kind", ["face", "edge", "vertex"])
def test_facet_contacts_against_bruteforce(kind):
    rng = np.random.default_rng({"face": 1, "edge": 2, "vertex": 3}[kind])
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.8, 0.0]])
    n_ok = 0
    for it in range(8):
        shape = np.r_[rng.uniform(0.1, 0.25, 6), rng.uniform(0.3, 1.6, 2)]
        q = random_quaternions(1, seed=int(rng.integers(1 << 30)))[0]
        R = quaternion_to_matrix(q)
        from morpho import geometry as mg
        if kind == "face":
            target = np.array([0.45, 0.3, 0.0])
            c = np.array([0.0, 0.0, -1.0])
        elif kind == "edge":
            e0, e1 = tri[[0, 1, 2][it % 3]], tri[[1, 2, 0][it % 3]]
            target = e0 + rng.uniform(0.3, 0.7) * (e1 - e0)
            out = np.cross(e1 - e0, [0, 0, 1.0])
            out *= np.sign(out @ (target - tri.mean(0)))
            c = -(out / np.linalg.norm(out) * np.cos(0.6) + np.array([0, 0, 1.0]) * np.sin(0.6))
        else:
            target = tri[it % 3]
            out = target - tri.mean(0)
            c = -(out / np.linalg.norm(out) * 0.6 + np.array([0, 0, 0.8]))
            c /= np.linalg.norm(c)
        # place the grain so that its support point in direction c lies at target, then push it in by dd along c
        dd = rng.uniform(1e-4, 5e-3)
        s = R @ mg.support((R.T @ c)[None], shape[:6], shape[6], shape[7])[0]
        pos = target - s + dd * c
        e = C.detect_facets(shape, pos, q, tri)
        o = ref.contact_triangle(shape, pos, q, tri)
        bf = _facet_depth_bruteforce(shape, pos, q, tri)
        assert np.isfinite(e.overlap[0]) and np.all(np.isfinite(e.normal))
        if bf > 1e-9:
            assert e.overlap[0] > 0, "missed facet contact"
            np.testing.assert_allclose(e.overlap[0], bf, rtol=1e-4, atol=1e-10)
            np.testing.assert_allclose(o["overlap"], e.overlap[0], rtol=1e-6, atol=1e-12)
            n_ok += 1
        else:
            assert e.overlap[0] <= 1e-9
    assert n_ok >= 6


def _face_pairs(eps, n, seed):
    rng = np.random.default_rng(seed)
    a = np.array([1.0, 1.0, 0.8, 0.8, 0.5, 0.5, eps, eps])
    b = np.array([0.7, 0.7, 0.6, 0.6, 0.4, 0.4, eps, eps])
    d = rng.uniform(1e-4, 1e-2, n)
    th = rng.uniform(-0.3, 0.3, n)
    q = np.column_stack([np.cos(th / 2), np.zeros(n), np.zeros(n), np.sin(th / 2)])
    pos_b = np.column_stack([rng.uniform(-0.2, 0.2, (n, 2)), 0.9 - d])
    return dict(shape_a=np.tile(a, (n, 1)), pos_a=np.zeros((n, 3)), quat_a=np.tile([1.0, 0, 0, 0], (n, 1)),
                shape_b=np.tile(b, (n, 1)), pos_b=pos_b, quat_b=q, depth=d)


def test_kernel_matches_reference_descent_and_global_paths():
    # flat faces (descent after LM stalls) and deep extreme pairs (global seed search): same path, same answer
    S = _face_pairs(0.1, 6, 1)
    P = CP.extreme_pairs(400, seed=12)
    deep = np.where(P["mode"] == "deep")[0][:10]
    T = {k: P[k][deep] for k in KEYS}
    seen = set()
    for X in (S, T):
        r = C.detect_pairs(**_kw(X), threads=1)
        for i in range(len(r.overlap)):
            o = ref.contact_pair(*[X[k][i] for k in KEYS])
            assert o["method"] == r.method[i]
            if C.METHODS[r.method[i]] != "descent":
                # (the descent on a flat face is ill-conditioned: rounding of the two support implementations may
                # change which trial steps it accepts, not where it ends)
                assert o["support_calls"] == r.support_calls[i]
            np.testing.assert_allclose(o["overlap"], r.overlap[i], rtol=1e-6, atol=1e-12)
            np.testing.assert_allclose(o["normal"], r.normal[i],
                                       atol=1e-4)
            seen.add(C.METHODS[r.method[i]])
    assert "descent" in seen


@pytest.mark.parametrize("eps", [0.1, 0.2, 0.4])
def test_flat_face_to_face_against_reference_minimum(eps):
    # paper Fig. 18: the overlap is the minimum of f; compare with an independent brute-force minimum
    S = _face_pairs(eps, 300, 2)
    r = C.detect_pairs(**_kw(S))
    assert np.all(r.overlap > 0)
    idx = np.arange(0, 300, 60)
    for i in idx:
        bf, _ = ref.penetration_bruteforce(*[S[k][i] for k in KEYS], n_dirs=800)
        assert r.overlap[i] >= bf * (1 - 1e-6) - 1e-12
        np.testing.assert_allclose(r.overlap[i], bf, rtol=1e-4)
    # never above the constructed depth along the face normal (f(+z) >= min f)
    assert np.all(r.overlap <= S["depth"] * (1 + 1e-6))
    assert r.support_calls.mean() < 250


def test_kernel_pse_support_matches_reference():
    # the kernel's pow form of the PSE support (seen through the one-call wall contact) against the log form of
    # morpho.geometry: extreme eps, radii over 6 decades, zero, 1e-200, 1e-140 and subnormal direction components
    from morpho import geometry as mg

    rng = np.random.default_rng(1)
    n = 40000
    s = np.column_stack([np.exp(rng.uniform(-3, 3, (n, 6))), rng.uniform(0.02, 1.98, (n, 2))])
    s[::3, 6:] = [0.05, 1.95]
    s[1::3, 6:] = [1.95, 0.05]
    d = rng.normal(size=(n, 3))
    d[::5, 0] = 0.0
    d[::7, 1] = 1e-200
    d[::11, 2] = 5e-324
    d[::13, 0] = 1e-140
    d /= np.abs(d).max(axis=1, keepdims=True)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = C.detect_walls(s, np.zeros((n, 3)), [1, 0, 0, 0], np.zeros((n, 3)), -d)
    truth = mg.support(d, s[:, :6], s[:, 6], s[:, 7])
    assert np.all(np.isfinite(r.point_a))
    err = np.abs(r.point_a - truth) / np.abs(truth).max(axis=1, keepdims=True)
    assert err.max() < 1e-12


@pytest.mark.parametrize("group", [1, 3])
def test_warm_persistent_contact_matches_cold(group):
    """A persistent contact followed over many small steps (B turning and drifting slowly, the normal cache of
    each step warm-starting the next) gives the overlaps, normals and contact points of cold starts."""
    from morpho.transforms import quaternion_multiply

    P = CP.paper_pairs(group, 300, (0.002, 0.01), seed=40 + group)
    rng = np.random.default_rng(41)
    n = len(P["depth"])
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    th = 2e-4
    dq = np.column_stack([np.full(n, np.cos(th / 2)), np.sin(th / 2) * axis])
    S = dict(P)
    cache = None
    warm_calls, cold_calls, worst_rel = [], [], []
    for step in range(40):
        warm = C.detect_pairs(**_kw(S), normal_guess=cache, threads=1)
        cold = C.detect_pairs(**_kw(S), threads=1)
        both = cold.overlap > 0
        assert np.all((warm.overlap > 0) == both), "warm start changed the contact status"
        # both answers carry the kernel's tolerance (collinearity e_l = 1e-3: 99.9% of cold depths within 1e-3 of
        # the truth, a few percent at worst, see benchmarks/contact.md)
        rel = np.abs(warm.overlap[both] - cold.overlap[both]) / cold.overlap[both]
        assert np.percentile(rel, 99) < 1e-3 and rel.max() < 2e-2
        worst_rel.append(rel.max())
        ang = np.arccos(np.clip(np.einsum("ij,ij->i", warm.normal[both], cold.normal[both]), -1, 1))
        assert np.median(ang) < 1e-3 and np.percentile(ang, 99) < 2e-2
        dp = np.linalg.norm(warm.point_a[both] - cold.point_a[both], axis=1) / P["r_mean"][both]
        assert np.percentile(dp, 99) < 5e-3
        if step > 0:
            warm_calls.append(warm.support_calls[both].mean())
            cold_calls.append(cold.support_calls[both].mean())
        cache = warm.normal
        S["quat_b"] = quaternion_multiply(dq, S["quat_b"])
        # a random walk of B (1e-5 of the mean radius per step) on top of the steady rotation
        S["pos_b"] = S["pos_b"] + 1e-5 * P["r_mean"][:, None] * rng.normal(size=(n, 3))
    # the warm path needs about one or two support calls per contact, far below a cold start
    assert np.mean(warm_calls) < 2.5
    assert np.mean(warm_calls) < 0.6 * np.mean(cold_calls)
    assert np.median(worst_rel) < 5e-3


def test_interleaved_support_pair_is_bit_identical_and_accurate():
    """The two-body interleaved PSE support kernel (the narrow phase's Minkowski support) gives bit for bit the
    single-body kernel, and both match 40-digit mpmath to 1e-13 relative at eps 0.02 ... 1.98, radii over 6 decades,
    zero and tiny direction components."""
    import mpmath as mp

    rng = np.random.default_rng(7)
    n = 60000
    s = np.column_stack([np.exp(rng.uniform(-3, 3, (n, 6))), rng.uniform(0.02, 1.98, (n, 2))])
    s[::3, 6:] = [0.05, 1.95]
    s[1::3, 6:] = [1.95, 0.05]
    s[2::9, 6:] = [0.02, 0.02]
    s[5::9, 6:] = [1.98, 1.98]
    d = rng.normal(size=(n, 3))
    d[::5, 0] = 0.0
    d[::7, 1] = 1e-200
    d[::13, 0] = 1e-140
    d[::17, 1] = 1e-149
    d /= np.abs(d).max(axis=1, keepdims=True)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    single = _contact_testing.pse_support_points(s, d, False)
    paired = _contact_testing.pse_support_points(s, d, True)
    np.testing.assert_array_equal(single, paired)
    mp.mp.dps = 40
    worst = 0.0
    for i in rng.choice(n, 1500, replace=False):
        sh, u = s[i], d[i]
        rx, ry, rz = (sh[0] if u[0] >= 0 else sh[1]), (sh[2] if u[1] >= 0 else sh[3]), (sh[4] if u[2] >= 0 else sh[5])
        e1, e2 = mp.mpf(sh[6]), mp.mpf(sh[7])
        a, b, c = (abs(mp.mpf(u[0])) * rx, abs(mp.mpf(u[1])) * ry, abs(mp.mpf(u[2])) * rz)
        p1, p2, k1, k2 = 2 / (2 - e1), 2 / (2 - e2), e1 / (2 - e1), e2 / (2 - e2)
        g = (a ** p1 + b ** p1) ** (1 / p1)
        h = (g ** p2 + c ** p2) ** (1 / p2)
        ref = np.array([float(mp.sign(u[0]) * (rx * (a / g) ** k1 * (g / h) ** k2 if a > 0 else 0)),
                        float(mp.sign(u[1]) * (ry * (b / g) ** k1 * (g / h) ** k2 if b > 0 else 0)),
                        float(mp.sign(u[2]) * (rz * (c / h) ** k2 if c > 0 else 0))])
        worst = max(worst, float(np.abs(single[i] - ref).max() / np.abs(ref).max()))
    assert worst < 1e-13


def test_support_kernels_match_their_generator():
    """dem/_contact_body.pxi holds the single and the interleaved support kernels exactly as
    scripts/gen_pse_support.py generates them from one statement list (edit the generator, not the kernels)."""
    import importlib.util
    import os

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location("gen_pse_support", os.path.join(root, "scripts", "gen_pse_support.py"))
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    with open(os.path.join(root, "dem", "_contact_body.pxi")) as fh:
        assert gen.generated() in fh.read()


def test_pair_generators_moved_to_contact_pairs_keep_their_old_names():
    """``dem.contact.paper_pairs`` / ``extreme_pairs`` / ``certain_contacts`` (moved to :mod:`dem.contact_pairs`)
    still resolve, to the same functions, with a DeprecationWarning naming the new place."""
    for name in ("paper_pairs", "extreme_pairs", "certain_contacts"):
        with pytest.warns(DeprecationWarning, match=f"dem.contact_pairs.{name}"):
            assert getattr(C, name) is getattr(CP, name)
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        C.no_such_name
