"""Constructed contact pairs with known answers, for the tests, the benchmarks and the paper figures.

:func:`paper_pairs` follows the protocol of the paper's section 5.3.3 (known normal, depth and contact points;
``scripts/bench_contact.py``, ``scripts/fig15_17_contact.py``, ``scripts/sweep_contact_tolerances.py``);
:func:`extreme_pairs` draws robustness cases (needles, plates, size ratios, deep, touching and coincident pairs;
``scripts/extreme_pairs.py``, ``tests/test_contact_extremes.py``) and :func:`certain_contacts` says which of them
certainly touch. The outputs are the inputs of :func:`dem.contact.detect_pairs` plus the construction.
"""
import numpy as np

from morpho.geometry import support
from morpho.transforms import quaternion_to_matrix, random_quaternions

from . import geometry as G

__all__ = ["paper_pairs", "extreme_pairs", "certain_contacts"]


def _group_shapes(group, n, rng):
    if group == 1:
        l = rng.uniform(0.5, 2.0, (n, 3))
        e = rng.uniform(0.2, 0.8, (n, 3))
        eps = rng.uniform(0.4, 1.6, (n, 2))
    elif group == 2:
        l = rng.uniform(0.5, 2.0, (n, 3))
        e = np.full((n, 3), 0.5)
        eps = rng.uniform(0.4, 1.6, (n, 2))
    elif group == 3:
        l = rng.uniform(0.5, 2.0, (n, 3))
        e = np.full((n, 3), 0.5)
        eps = np.ones((n, 2))
    else:
        raise ValueError(f"group must be 1, 2 or 3, got {group!r}")
    radii = np.stack([l[:, 0] * e[:, 0], l[:, 0] * (1 - e[:, 0]), l[:, 1] * e[:, 1], l[:, 1] * (1 - e[:, 1]),
                      l[:, 2] * e[:, 2], l[:, 2] * (1 - e[:, 2])], axis=1)
    return np.ascontiguousarray(np.concatenate([radii, eps], axis=1))


def paper_pairs(group, n, d_range, seed=None, shapes=None):
    """Pairs built with the protocol of paper section 5.3.3 (known normal, depth and contact points).

    A sits at the origin unrotated; a uniform random normal ``c`` gives ``pA = S_A(c)``, ``pB = pA - d c`` with ``d``
    uniform in ``d_range``; B gets a uniform random orientation and the position that puts its support point in
    direction ``-c`` at ``pB``. For ``d >= 0`` the pair overlaps by ``d`` along ``c`` (exact for shallow ``d``); for
    ``d < 0`` it is separated by ``-d``.

    Parameters
    ----------
    group : int
        1: PSEs (eps in [0.4, 1.6], elongation l in [0.5, 2], eccentricity e in [0.2, 0.8], Eq. 37);
        2: superellipsoids (e = 0.5); 3: ellipsoids (eps = 1, e = 0.5).
    n : int
    d_range : (float, float)
    seed : int or None
    shapes : (n, 2, 8) float, optional
        Use these (A, B) shapes instead of drawing a group.

    Returns
    -------
    dict
        ``shape_a, pos_a, quat_a, shape_b, pos_b, quat_b`` (inputs of :func:`dem.contact.detect_pairs`) and the truth
        ``normal, depth, point_a, point_b`` and ``r_mean`` (mean half-axis of the pair, the error scale).
    """
    rng = np.random.default_rng(seed)
    n = int(n)
    if shapes is None:
        sa = _group_shapes(group, n, rng)
        sb = _group_shapes(group, n, rng)
    else:
        shapes = np.asarray(shapes, dtype=np.float64)
        sa = np.ascontiguousarray(shapes[:, 0])
        sb = np.ascontiguousarray(shapes[:, 1])
    c = rng.normal(size=(n, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    d = rng.uniform(d_range[0], d_range[1], n)
    p_a = support(c, sa[:, :6], sa[:, 6], sa[:, 7])
    p_b = p_a - d[:, None] * c
    qb = random_quaternions(n, seed=rng.integers(2 ** 63))
    rb = quaternion_to_matrix(qb)
    loc = np.einsum("nji,nj->ni", rb, -c)
    s_loc = support(loc, sb[:, :6], sb[:, 6], sb[:, 7])
    pos_b = p_b - np.einsum("nij,nj->ni", rb, s_loc)
    qa = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    r_mean = 0.5 * (sa[:, :6].mean(axis=1) + sb[:, :6].mean(axis=1))
    return dict(shape_a=sa, pos_a=np.zeros((n, 3)), quat_a=qa, shape_b=sb, pos_b=pos_b, quat_b=qb,
                normal=c, depth=d, point_a=p_a, point_b=p_b, r_mean=r_mean)


def extreme_pairs(n, seed=None):
    """Random extreme pairs for robustness checks, with what is known about each pair.

    Shapes: eps uniform in [0.05, 1.95] (10% exactly at 0.05 or 1.95), aspect ratios log-uniform up to 50:1
    (needles and plates), eccentricities in [0.2, 0.8], size ratio log-uniform up to 20:1. Both bodies are
    randomly rotated. Normals are uniform or (20%) aligned with an axis of A. Depth modes: shallow
    (d in [0, 1%] of the smaller body's smallest half-axis), separated (d in [-0.25, 0) times the size of A), deep
    (up to 20% of the smaller body's size), touching (d = 0), tiny (d = 1e-9 of the size) and (5%) coincident
    centres.

    Returns
    -------
    dict
        Inputs of :func:`dem.contact.detect_pairs` plus ``normal`` and ``depth`` (the construction: ``overlap <= depth``
        always, ``overlap = depth`` for shallow pairs), ``mode`` (n,) str, ``separated`` (n,) bool (known to be
        separated: d < 0) and ``coincident`` (n,) bool.
    """
    rng = np.random.default_rng(seed)
    n = int(n)

    def shapes(size):
        aspect = np.exp(rng.uniform(0.0, np.log(50.0), n))
        u = rng.uniform(-1.0, 0.0, (n, 3))
        u[np.arange(n), rng.integers(0, 3, n)] = 0.0
        half = size[:, None] * aspect[:, None] ** u
        e = rng.uniform(0.2, 0.8, (n, 3))
        radii = 2.0 * np.stack([half[:, 0] * e[:, 0], half[:, 0] * (1 - e[:, 0]), half[:, 1] * e[:, 1],
                                half[:, 1] * (1 - e[:, 1]), half[:, 2] * e[:, 2], half[:, 2] * (1 - e[:, 2])], 1)
        eps = rng.uniform(0.05, 1.95, (n, 2))
        ext = rng.random((n, 2)) < 0.1
        eps[ext] = np.where(rng.random(ext.sum()) < 0.5, 0.05, 1.95)
        return np.ascontiguousarray(np.concatenate([radii, eps], axis=1))

    size_a = np.ones(n)
    size_b = np.exp(rng.uniform(-np.log(20.0), np.log(20.0), n))
    sa = shapes(size_a)
    sb = shapes(size_b)
    qa = random_quaternions(n, seed=rng.integers(2 ** 63))
    qb = random_quaternions(n, seed=rng.integers(2 ** 63))
    ra = quaternion_to_matrix(qa)
    rb = quaternion_to_matrix(qb)
    c = rng.normal(size=(n, 3))
    axis = rng.random(n) < 0.2
    k = rng.integers(0, 3, n)
    e_axis = np.zeros((n, 3))
    e_axis[np.arange(n), k] = rng.choice([-1.0, 1.0], n)
    c[axis] = np.einsum("nij,nj->ni", ra[axis], e_axis[axis])
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    small = np.minimum(sa[:, :6].min(axis=1), sb[:, :6].min(axis=1))
    size = np.minimum(sa[:, :6].max(axis=1), sb[:, :6].max(axis=1))
    mode = rng.choice(["shallow", "separated", "deep", "touching", "tiny"], n, p=[0.4, 0.2, 0.2, 0.1, 0.1])
    d = np.where(mode == "shallow", rng.uniform(0.0, 0.01, n) * small, 0.0)
    d = np.where(mode == "separated", -rng.uniform(1e-6, 0.25, n) * sa[:, :6].max(axis=1), d)
    d = np.where(mode == "deep", rng.uniform(0.01, 0.2, n) * size, d)
    d = np.where(mode == "tiny", 1e-9 * size, d)
    pos_a = rng.uniform(-10.0, 10.0, (n, 3))
    p_a = pos_a + np.einsum("nij,nj->ni", ra, support(np.einsum("nji,nj->ni", ra, c), sa[:, :6], sa[:, 6],
                                                              sa[:, 7]))
    p_b = p_a - d[:, None] * c
    s_loc = support(np.einsum("nji,nj->ni", rb, -c), sb[:, :6], sb[:, 6], sb[:, 7])
    pos_b = p_b - np.einsum("nij,nj->ni", rb, s_loc)
    coincident = rng.random(n) < 0.05
    pos_b[coincident] = pos_a[coincident]
    mode = np.where(coincident, "coincident", mode)
    return dict(shape_a=sa, pos_a=pos_a, quat_a=qa, shape_b=sb, pos_b=pos_b, quat_b=qb, normal=c, depth=d,
                mode=mode, separated=(d < 0.0) & ~coincident, coincident=coincident)


def certain_contacts(pairs):
    """Which constructed pairs (from :func:`extreme_pairs`) are certainly in contact, and their size scale.

    A pair certainly touches when its centres coincide, or when the constructed contact point of one body lies
    strictly inside the other and the constructed depth exceeds 1e-6 of the smaller body's size (below that the pair
    counts as touching).

    Parameters
    ----------
    pairs : dict
        The output of :func:`extreme_pairs`.

    Returns
    -------
    certain : (n,) bool
    size : (n,) float
        The smaller of the two bodies' largest half-axes.
    """
    ra = quaternion_to_matrix(pairs["quat_a"])
    rb = quaternion_to_matrix(pairs["quat_b"])
    c = pairs["normal"]
    sa, sb = pairs["shape_a"], pairs["shape_b"]
    local = support(np.einsum("nji,nj->ni", ra, c), sa[:, :6], sa[:, 6], sa[:, 7])
    pa = pairs["pos_a"] + np.einsum("nij,nj->ni", ra, local)
    pb = pa - pairs["depth"][:, None] * c
    in_a = G.log_inside_outside(sa, np.einsum("nji,nj->ni", ra, pb - pairs["pos_a"])) < -1e-9
    in_b = G.log_inside_outside(sb, np.einsum("nji,nj->ni", rb, pa - pairs["pos_b"])) < -1e-9
    size = np.minimum(sa[:, :6].max(axis=1), sb[:, :6].max(axis=1))
    return pairs["coincident"] | ((pairs["depth"] > 1e-6 * size) & (in_a | in_b)), size
