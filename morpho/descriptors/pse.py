"""Descriptors of poly-superellipsoids in batch: surface areas, principal box dimensions, descriptor tables and the
standard errors propagated from a shape covariance.
"""
import numpy as np

from .. import geometry as _g
from .. import mass as _mass
from ..shape import PolySuperellipsoid
from .definitions import form_columns, inertia_equivalent_dimensions, minimal_obb, wadell_sphericity
from .table import DescriptorTable

__all__ = ["as_params", "cube_topology", "mesh_area_batch", "surface_area_batch", "principal_box_dimensions",
           "shape_covariances", "propagate_std", "pse_descriptor_std", "pse_descriptors"]


def as_params(shapes_or_params):
    """(n, 8) float parameters of a shape, a sequence of shapes or an array of rows."""
    if hasattr(shapes_or_params, "params") and not isinstance(shapes_or_params, np.ndarray):
        p = np.asarray(shapes_or_params.params, dtype=np.float64)
        return p[None, :] if p.ndim == 1 else p
    if isinstance(shapes_or_params, (list, tuple)) and shapes_or_params and hasattr(shapes_or_params[0], "params"):
        return np.array([s.params for s in shapes_or_params], dtype=np.float64)
    return _mass.params_array(shapes_or_params)


def cube_topology(n, eps_min):
    """Unit-cube surface grid (vertices, triangles) with shared vertices merged."""
    t = _g.cube_grid_nodes(n, eps_min)
    uu, vv = np.meshgrid(t, t, indexing="ij")
    verts, tris, off = [], [], 0
    for axis in range(3):
        a1, a2 = [k for k in range(3) if k != axis]
        for side in (1.0, -1.0):
            pts = np.empty((n + 1, n + 1, 3))
            pts[..., axis] = side
            pts[..., a1] = uu
            pts[..., a2] = vv
            idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1) + off
            q = np.stack([idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()], 1)
            tris.append(np.vstack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]))
            verts.append(pts.reshape(-1, 3))
            off += (n + 1) ** 2
    v = np.vstack(verts)
    uniq, inv = np.unique(v, axis=0, return_inverse=True)
    return uniq, inv.ravel()[np.vstack(tris)]


def mesh_area_batch(P, n):
    """Areas (m,) of the radially projected cube-grid meshes of resolution ``n`` of the shapes ``P`` (m, 8)."""
    eps_min = float(np.min(P[:, 6:8]))
    cube, tri = cube_topology(n, eps_min)
    nv = len(cube)
    out = np.empty(len(P))
    chunk = max(1, 400000 // nv)
    for s in range(0, len(P), chunk):
        Q = P[s:s + chunk]
        m = len(Q)
        signs = np.tile(cube >= 0.0, (m, 1))
        radii = np.repeat(Q[:, :6], nv, axis=0)
        scaled = np.tile(cube, (m, 1)) * _g.octant_radii(radii, signs)
        verts = _g.radial_projection(scaled, radii, np.repeat(Q[:, 6], nv), np.repeat(Q[:, 7], nv))
        verts = verts.reshape(m, nv, 3)
        a, b, c = verts[:, tri[:, 0]], verts[:, tri[:, 1]], verts[:, tri[:, 2]]
        out[s:s + m] = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=2).sum(axis=1)
    return out


def surface_area_batch(params, resolution=48, extrapolate=True):
    """Surface areas of many PSEs (n,), from projected cube-grid meshes.

    Parameters
    ----------
    params : (n, 8) float or sequence of PolySuperellipsoid
    resolution : int
        Intervals per cube edge of the finer mesh (>= 4, even when ``extrapolate``).
    extrapolate : bool
        Richardson-extrapolate the areas at ``resolution`` and ``resolution / 2`` (error ~ h^2), which is much
        more accurate than the finer mesh alone.

    Returns
    -------
    (n,) float
    """
    P = as_params(params)
    res = int(resolution)
    if res < 4:
        raise ValueError(f"resolution must be >= 4, got {resolution}")
    fine = mesh_area_batch(P, res)
    if not extrapolate:
        return fine
    if res % 2:
        raise ValueError("resolution must be even for Richardson extrapolation")
    coarse = mesh_area_batch(P, res // 2)
    return fine + (fine - coarse) / 3.0


def principal_box_dimensions(params, density=1.0, mass_props=None):
    """Exact extents (n, 3), descending, of the bounding box aligned with each grain's principal axes.

    From six support-function evaluations per grain along +/- the principal axes (the box is tight).
    """
    P = as_params(params)
    mp = mass_props if mass_props is not None else _mass.mass_properties_batch(P, density)
    rot = mp["rotation"]  # columns = principal axes in the shape frame
    ext = np.empty((len(P), 3))
    for k in range(3):
        d = rot[:, :, k]
        hi = np.einsum("ij,ij->i", _g.support(d, P[:, :6], P[:, 6], P[:, 7]), d)
        lo = np.einsum("ij,ij->i", _g.support(-d, P[:, :6], P[:, 6], P[:, 7]), d)
        ext[:, k] = hi - lo
    return -np.sort(-ext, axis=1)



def shape_covariances(shape_cov, n):
    """(n, 8, 8) covariances from (n, 8, 8) covariances or (n, 8) standard errors (independent parameters)."""
    c = np.asarray(shape_cov, dtype=np.float64)
    if c.shape == (n, 8):
        out = np.zeros((n, 8, 8))
        idx = np.arange(8)
        out[:, idx, idx] = c * c
        return out
    if c.shape == (n, 8, 8):
        return c
    raise ValueError(f"shape_cov must have shape ({n}, 8) (standard errors) or ({n}, 8, 8) (covariances), "
                     f"got {c.shape}")


def propagate_std(grad, cov):
    """sqrt(g^T C g) per row; an infinite variance with a non-zero gradient gives inf, NaN covariances count 0."""
    c = np.where(np.isfinite(cov), cov, 0.0)
    var = np.einsum("ni,nij,nj->n", grad, c, grad)
    diag = np.diagonal(cov, axis1=1, axis2=2)
    bad = np.any((~np.isfinite(diag)) & (np.abs(grad) > 0.0), axis=1)
    out = np.sqrt(np.clip(var, 0.0, None))
    out[bad] = np.inf
    return out


def pse_descriptor_std(params, shape_cov, density=1.0, sphericity=True, area_resolution=12, rel_step=1e-4):
    """Standard errors of flatness, elongation and sphericity by linear propagation of the shape covariance.

    Parameters
    ----------
    params : (n, 8) float or sequence of PolySuperellipsoid
    shape_cov : (n, 8, 8) or (n, 8) float
        Covariance of ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)`` per grain (e.g.
        ``FitResult.covariance[:8, :8]``), or standard errors (``FitResult.shape_std``), then taken as
        independent (which ignores e.g. the anticorrelation of ``r+`` and ``r-`` through the centre and
        usually overstates the error of the ratios). Infinite entries (undetermined parameters) give ``inf``.
    density : float
    sphericity : bool
        Also propagate to the Wadell sphericity (needs surface-area derivatives: ``d ln A`` from central
        differences of the cube-grid mesh area at ``area_resolution``, all perturbed shapes of one call on the
        same grid, so the mesh error cancels to first order; ``d ln V`` exact).
    area_resolution : int
    rel_step : float
        Central-difference step, relative to each radius (absolute for eps).

    Returns
    -------
    dict
        ``flatness_std``, ``elongation_std`` and (if ``sphericity``) ``sphericity_std``, each (n,).
    """
    P = as_params(params)
    n = len(P)
    cov = shape_covariances(shape_cov, n)
    if n == 0:
        out = {"flatness_std": np.zeros(0), "elongation_std": np.zeros(0)}
        if sphericity:
            out["sphericity_std"] = np.zeros(0)
        return out
    h = np.empty((n, 8))
    h[:, :6] = rel_step * P[:, :6]
    h[:, 6:] = rel_step
    # eps steps stay inside (0, 2)
    h[:, 6:] = np.minimum(h[:, 6:], 0.5 * np.minimum(P[:, 6:], 2.0 - P[:, 6:]))
    stack = np.empty((8, 2, n, 8))
    for k in range(8):
        stack[k] = P
        stack[k, 0, :, k] += h[:, k]
        stack[k, 1, :, k] -= h[:, k]
    flat = stack.reshape(-1, 8)
    mp = _mass.mass_properties_batch(flat, density)
    dims = inertia_equivalent_dimensions(mp["principal_moments"] / float(density), mp["volume"])
    f = (dims[:, 2] / dims[:, 1]).reshape(8, 2, n)
    e = (dims[:, 1] / dims[:, 0]).reshape(8, 2, n)
    two_h = 2.0 * h.T  # (8, n)
    out = {"flatness_std": propagate_std(((f[:, 0] - f[:, 1]) / two_h).T, cov),
           "elongation_std": propagate_std(((e[:, 0] - e[:, 1]) / two_h).T, cov)}
    if sphericity:
        lv = np.log(mp["volume"]).reshape(8, 2, n)
        la = np.log(surface_area_batch(flat, area_resolution, extrapolate=False)).reshape(8, 2, n)
        dln = ((2.0 / 3.0) * (lv[:, 0] - lv[:, 1]) - (la[:, 0] - la[:, 1])) / two_h  # d ln(sphericity)
        base_mp = _mass.mass_properties_batch(P, density)
        psi = wadell_sphericity(base_mp["volume"], surface_area_batch(P, 48))
        out["sphericity_std"] = propagate_std((dln * psi[None, :]).T, cov)
    return out


def pse_descriptors(shapes, density=1.0, surface_area=True, obb="principal", area_resolution=48, shape_cov=None):
    """Descriptor table of poly-superellipsoids.

    Parameters
    ----------
    shapes : PolySuperellipsoid, sequence of them, or (n, 8) params
    density : float
        Only scales mass (principal dimensions are density-free).
    surface_area : bool
        Compute the surface area (and hence ``sphericity``; NaN otherwise).
    obb : {"principal", "minimal"}
        Box for ``obb_*``: exact principal-axis box (vectorised) or trimesh's minimum-volume box of a mesh.
    area_resolution : int
        See :func:`surface_area_batch`.
    shape_cov : (n, 8, 8) or (n, 8) float, optional
        Covariances (or standard errors) of the shape parameters: adds ``flatness_std``, ``elongation_std`` and
        (with ``surface_area``) ``sphericity_std`` (:func:`pse_descriptor_std`).

    Returns
    -------
    DescriptorTable
        Columns documented in the module docstring, plus ``mass``, ``asymmetry_x/y/z``, ``eps1``, ``eps2``.
    """
    P = as_params(shapes)
    if obb not in ("principal", "minimal"):
        raise ValueError(f"obb must be 'principal' or 'minimal', got {obb!r}")
    mp = _mass.mass_properties_batch(P, density)
    vol = mp["volume"]
    dims = inertia_equivalent_dimensions(mp["principal_moments"] / float(density), vol)
    if obb == "principal":
        box = principal_box_dimensions(P, density, mass_props=mp)
    else:

        box = np.array([minimal_obb(PolySuperellipsoid.from_params(p).mesh(24).vertices) for p in P])
    area = surface_area_batch(P, area_resolution) if surface_area else None
    cols = form_columns(dims, vol, area, np.ones(len(P)), box)
    cols["mass"] = mp["mass"]
    lx, ly, lz = P[:, 0] + P[:, 1], P[:, 2] + P[:, 3], P[:, 4] + P[:, 5]
    cols["asymmetry_x"] = P[:, 0] / lx
    cols["asymmetry_y"] = P[:, 2] / ly
    cols["asymmetry_z"] = P[:, 4] / lz
    cols["eps1"] = P[:, 6].copy()
    cols["eps2"] = P[:, 7].copy()
    if shape_cov is not None:
        std = pse_descriptor_std(P, shape_cov, density, sphericity=bool(surface_area))
        cols.update(std)
    return DescriptorTable(cols)
