"""Parts shared by the two grid methods (``"optimized"`` and ``"optimized-grid"``): the inner polytope's planes,
regular grids in the normalised frame, the projected L-BFGS, the greedy warm start, the redundant-sphere test and
the top-up at the deepest uncovered nodes.
"""
import numpy as np

from .. import geometry

#: Greedy candidate centres of the grid methods' warm start.
GRID_CANDIDATES = 600
#: Grid methods: soft-union cut-off ``z > -GRID_ZCUT`` and saturation ``z > GRID_ZDEEP`` (``u = 1``, no gradient).
GRID_ZCUT = 4.0
GRID_ZDEEP = 4.0


def planes(shape, resolution):
    """Face planes ``(normals (F, 3), offsets (F,))`` of the inner mesh polytope, built without trimesh.

    The same triangles as :meth:`PolySuperellipsoid.mesh` (graded cube grid projected radially onto the surface,
    quads split along the shorter diagonal); each plane is oriented so that the origin (inside the PSE) is on its
    inner side. The intersection of the half-spaces is inside the star-shaped mesh, hence inside the grain.
    """
    cube, quads = shape.cube_surface(int(resolution))
    radii, e1, e2 = np.asarray(shape.radii, dtype=np.float64), float(shape.eps1), float(shape.eps2)
    verts = geometry.radial_projection(cube * geometry.octant_radii(radii, cube >= 0.0), radii, e1, e2)
    v = verts[quads]  # (q, 4, 3)
    use02 = np.linalg.norm(v[:, 0] - v[:, 2], axis=1) <= np.linalg.norm(v[:, 1] - v[:, 3], axis=1)
    # the two triangles of each quad as vertex indices, then one gather (the same triangles as selecting vertices)
    u = use02[:, None]
    t1 = np.where(u, quads[:, [0, 1, 2]], quads[:, [0, 1, 3]])
    t2 = np.where(u, quads[:, [0, 2, 3]], quads[:, [1, 2, 3]])
    tri = verts[np.concatenate([t1, t2])]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    scale = float(np.max(np.abs(verts)))
    ok = norm > 1e-14 * scale * scale
    n = n[ok] / norm[ok, None]
    # triangle centroids ((a + b) + c) / 3: the values of tri.mean(axis=1), twenty times faster
    d = np.einsum("ij,ij->i", n, ((tri[:, 0] + tri[:, 1] + tri[:, 2]) / 3.0)[ok])
    flip = d < 0.0
    n[flip] *= -1.0
    d[flip] *= -1.0
    return np.ascontiguousarray(n), np.ascontiguousarray(d)


def grid_nodes(blo, bhi, n):
    """Regular grid of about ``n`` nodes covering the box ``[blo, bhi]`` (3,), centred on it: ``origin`` (3,),
    ``spacing``, the node coordinates per axis (3 arrays) and the nodes ``X`` (m, 3) in C (ij) order."""
    ext = bhi - blo
    sp = (float(np.prod(ext)) / float(n)) ** (1.0 / 3.0)
    dims = np.maximum(np.ceil(ext / sp).astype(np.int64) + 1, 2)
    origin = 0.5 * (blo + bhi) - 0.5 * (dims - 1) * sp
    axes = node_axes(origin, sp, dims)
    return origin, sp, axes, axes_nodes(axes)


def node_axes(origin, spacing, dims):
    """Node coordinates per axis (3 arrays) of the grid with corner ``origin`` (3,), ``spacing`` and ``dims`` (3,)."""
    return [origin[a] + spacing * np.arange(dims[a]) for a in range(3)]


def axes_nodes(axes):
    """(m, 3) nodes of the grid with the per-axis coordinates ``axes``, in C (ij) order."""
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def grain_grid(shape, blo, bhi, n, L, mid):
    """Regular grid of about ``n`` nodes covering the scaled box: ``(t (nx, ny, nz) uint8, origin (3,), spacing)``."""
    origin, sp, axes, X = grid_nodes(blo, bhi, n)
    t = shape.contains(X * L + mid).reshape(tuple(len(a) for a in axes)).astype(np.uint8)
    return t, origin, sp, X


def lbfgs_box(fun, x0, lo, hi, maxiter, step0, ftol, m=8):
    """Minimise ``fun`` (returning value and gradient) in the box ``[lo, hi]`` by a projected L-BFGS.

    A lean replacement of scipy's L-BFGS-B for the grid method (whose per-evaluation overhead in Python was as large as
    the compiled objective): the two-loop recursion on the free variables (those not held at a bound by the gradient),
    a projected backtracking (Armijo) line search, ``step0`` the largest move of the first step. Stops after
    ``maxiter`` iterations, when an iteration improves the value by less than ``ftol`` (relative), or when the line
    search fails. Returns ``(x, f, n_evaluations)``.
    """
    x = np.clip(np.asarray(x0, dtype=np.float64), lo, hi)
    f, g = fun(x)
    nfev = 1
    S, Y, RHO = [], [], []
    for _ in range(int(maxiter)):
        free = ~(((x <= lo) & (g > 0.0)) | ((x >= hi) & (g < 0.0)))
        q = np.where(free, g, 0.0)
        if not np.any(q):
            break
        alpha = []
        for s_, y_, rho in zip(reversed(S), reversed(Y), reversed(RHO)):
            a = rho * float(s_ @ q)
            alpha.append(a)
            q = q - a * y_
        if S:
            q = q * (float(S[-1] @ Y[-1]) / float(Y[-1] @ Y[-1]))
        else:
            q = q * (step0 / float(np.max(np.abs(q))))
        for (s_, y_, rho), a in zip(zip(S, Y, RHO), reversed(alpha)):
            b = rho * float(y_ @ q)
            q = q + (a - b) * s_
        d = -np.where(free, q, 0.0)
        if float(g @ d) >= 0.0:  # not a descent direction: restart from the scaled gradient
            S, Y, RHO = [], [], []
            d = -np.where(free, g, 0.0)
            d *= step0 / float(np.max(np.abs(d)))
        t = 1.0
        for _ls in range(20):
            xn = np.clip(x + t * d, lo, hi)
            fn, gn = fun(xn)
            nfev += 1
            if fn <= f + 1e-4 * float(g @ (xn - x)):
                break
            t *= 0.3
        else:
            break
        s_, y_ = xn - x, gn - g
        sy = float(s_ @ y_)
        if sy > 1e-12 * float(y_ @ y_):
            S.append(s_)
            Y.append(y_)
            RHO.append(1.0 / sy)
            if len(S) > m:
                del S[0], Y[0], RHO[0]
        done = f - fn < ftol * max(abs(f), abs(fn), 1e-12)
        x, f, g = xn, fn, gn
        if done:
            break
    return x, f, nfev


def warm_start(inside, n_spheres, N, o, Nq, oq, n_candidates, rng, plane_depth, cover, free):
    """Greedy warm start of the grid and fast methods (scaled coordinates): centres (k, 3) and radii (k,).

    Candidates: a seeded subset of ``n_candidates`` of the inside grid nodes ``inside`` (m, 3), each with its depth in
    the coarse polytope ``(Nq, oq)``, plus the largest inscribed sphere (a pattern search from the deepest one); lazy
    greedy maximum coverage of ``inside`` (``cover(cand, rc, n_pick)`` returns the picked candidate indices, the
    largest sphere first), topped up to ``n_spheres`` at the deepest uncovered nodes.
    """
    if len(inside) == 0:
        raise ValueError("the grain is smaller than the clump grid spacing (no grid node inside)")
    m = min(len(inside), int(n_candidates))
    cand = np.ascontiguousarray(inside[np.sort(rng.choice(len(inside), m, replace=False))])
    rc = plane_depth(Nq, oq, cand)
    keep = rc > 0
    cand, rc = cand[keep], rc[keep]
    if len(rc) == 0:
        cand, rc = np.zeros((1, 3)), np.maximum(plane_depth(N, o, np.zeros((1, 3))), 1e-3)
    # the largest inscribed sphere: a pattern search from the deepest candidate
    b = int(np.argmax(rc))
    c0, r0, step = cand[b].copy(), float(rc[b]), 0.25 * float(rc[b])
    dirs = np.vstack([np.eye(3), -np.eye(3)])
    for _ in range(40):
        rt = plane_depth(Nq, oq, np.ascontiguousarray(c0 + step * dirs))
        j = int(np.argmax(rt))
        if rt[j] > r0:
            c0, r0 = c0 + step * dirs[j], float(rt[j])
        else:
            step *= 0.5
    cand = np.ascontiguousarray(np.vstack([c0[None, :], cand]))
    rc = np.concatenate([[r0], rc])
    pick = cover(cand, rc, int(n_spheres))
    c, r = cand[pick], rc[pick]
    if len(r) < n_spheres:  # everything is covered: top up at the deepest nodes left
        d2 = np.min(np.sum((inside[:, None, :] - c[None, :, :]) ** 2, axis=2) - (r ** 2)[None, :], axis=1)
        c, r = grid_top_up(c, r, n_spheres, inside[d2 > 0], inside, Nq, oq, plane_depth, free)
    return c, r


def redundant_spheres(c, r, F, t, N, o, plane_depth, free):
    """Spheres (indices) that cover no grain node alone or have no radius, and the hard coverage count per node.

    ``c`` (k, 3) centres, ``r`` (k,) radii (inscribed mode: the exact depth in the fine polytope ``N``, ``o`` is used
    instead), ``F`` the grid objective (its ``coverage`` and ``nin``), ``t`` (m,) bool grain nodes."""
    rr = np.ascontiguousarray(plane_depth(N, o, np.ascontiguousarray(c)) if not free else r)
    cnt, owner = F.coverage(np.ascontiguousarray(c), np.maximum(rr, 0.0))
    unique = np.bincount(owner[(cnt == 1) & t], minlength=len(rr))
    return np.flatnonzero((unique < max(1.0, 1e-4 * F.nin)) | (rr <= 0.0)), cnt


def scaled_frame(shape, resolution, opt_resolution, free):
    """The normalised frame both grid methods optimise in: ``x = (p - mid) / L`` with ``mid`` the centre and ``L``
    the largest side of the bounding box.

    Returns ``mid`` (3,), ``L``, the fine inner polytope ``N`` (f, 3), ``o`` (f,) and the coarser one the optimiser's
    soft depth uses, ``Nq``, ``oq`` (cheaper, its depth a little smaller; the final radii take the exact depth in
    the fine one, so the spheres end inscribed and a little larger), both scaled
    (``n . (x L + mid) <= d  <=>  n . x <= (d - n . mid) / L``), and the padded box ``blo``, ``bhi`` (3,) of the
    grids (5% of the box with free radii, 2% otherwise)."""
    lo, hi = shape.aabb
    mid = 0.5 * (lo + hi)
    L = float(np.max(hi - lo))
    N, o = planes(shape, resolution)
    o = (o - N @ mid) / L
    if opt_resolution and opt_resolution < resolution:
        Nq, oq = planes(shape, opt_resolution)
        oq = (oq - Nq @ mid) / L
    else:
        Nq, oq = N, o
    pad = 0.05 if free else 0.02
    blo, bhi = (lo - mid) / L - pad * (hi - lo) / L, (hi - mid) / L + pad * (hi - lo) / L
    return mid, L, N, o, Nq, oq, blo, bhi


def grid_top_up(c, r, n, free_pts, inside, N, o, plane_depth, free):
    """Add spheres at the deepest of the uncovered grain nodes ``free_pts`` until there are ``n`` (scaled
    coordinates); each new sphere removes the nodes it covers from ``free_pts``."""
    c = np.asarray(c, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(r, dtype=np.float64)
    dep = plane_depth(N, o, np.ascontiguousarray(free_pts)) if len(free_pts) else np.zeros(0)
    cs, rs = [c], [r]
    count = len(r)
    while count < n:
        if len(free_pts) and np.max(dep) > 0:
            j = int(np.argmax(dep))
            cj, rj = free_pts[j], dep[j]
            far = np.sum((free_pts - cj) ** 2, axis=1) > rj ** 2
            free_pts, dep = free_pts[far], dep[far]
        else:  # everything coverable is covered: a small sphere at the deepest grain node (the optimiser moves it)
            dall = plane_depth(N, o, np.ascontiguousarray(inside[:4096]))
            j = int(np.argmax(dall))
            cj, rj = inside[j], 0.25 * max(dall[j], 1e-3)
        cs.append(cj[None, :])
        rs.append(np.array([rj]))
        count += 1
    c, r = np.vstack(cs), np.concatenate(rs)
    if free:
        r = np.maximum(r, 1e-3)
    return c, r
