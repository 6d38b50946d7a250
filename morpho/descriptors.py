"""Morphology descriptors of poly-superellipsoids and of raw grains (point clouds, meshes, labelled voxels).

Definitions (L >= I >= S are the principal dimensions, V the volume, A the surface area)
-----------------------------------------------------------------------------------------
* ``equivalent_diameter`` = (6 V / pi)^(1/3).
* Principal dimensions, two definitions:

  - ``major/middle/minor_axis_length``: full axis lengths ``2 a >= 2 b >= 2 c`` of the *inertia-equivalent ellipsoid*,
    the solid ellipsoid of the same volume-normalised principal moments (``I_1 = V (b^2 + c^2) / 5`` per unit
    density, hence ``a^2 = 5 (I_2 + I_3 - I_1) / (2 V)``). This is the definition of the Sand Atlas tables
    (checked: for the Ottawa grains the ellipsoid of those axes has the tabulated volume).
  - ``obb_l/obb_i/obb_s``: edge lengths of a bounding box. For a PSE the default box is aligned with the principal
    axes and exact (from the support function); ``obb="minimal"`` uses trimesh's minimum-volume oriented box of a
    mesh. For raw grains it is always the minimum-volume box.

* Zingg ratios from the inertia-equivalent ellipsoid: ``flatness = S / I``, ``elongation = I / L`` (the Sand Atlas
  convention); ``zingg_class`` with the 2/3 thresholds: ``"sphere"`` (equant, both >= 2/3), ``"disc"`` (oblate:
  elongation >= 2/3, flatness < 2/3), ``"rod"`` (prolate: elongation < 2/3, flatness >= 2/3), ``"blade"``.
* Kong & Fonseca (2018) indices: ``kf_elongation = 1 - I / L``, ``kf_flatness = 1 - S / I`` (0 for a sphere).
* Potticary et al. (2015) indices: ``potticary_elongation = (L - I) / (L + I + S)``,
  ``potticary_flatness = 2 (I - S) / (L + I + S)``.
* ``sphericity`` (Wadell true sphericity) = pi^(1/3) (6 V)^(2/3) / A; ``krumbein_sphericity`` = (I S / L^2)^(1/3).
* ``convexity`` = V / V(convex hull). Every PSE with eps1, eps2 in (0, 2) is convex, so it is exactly 1 there.
* PSE only: ``asymmetry_x/y/z`` = the eccentricities of paper Eq. 37, ``e = r+ / (r+ + r-)`` (0.5 = symmetric), and the
  squareness exponents ``eps1``, ``eps2``.
* Standard errors (PSE only, when the shape parameters have a covariance, e.g. from a fit): ``flatness_std``,
  ``elongation_std``, ``sphericity_std`` by linear propagation ``sqrt(g^T C g)`` of the 8 x 8 covariance ``C`` of
  ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)`` with the gradient ``g`` of each descriptor
  (:func:`pse_descriptor_std`).

The PSE surface area has no closed form: it is the area of the radially projected cube-grid mesh at two resolutions,
Richardson-extrapolated (the mesh area converges roughly as h^2; against resolution 160, the default resolution 48
was within 2e-4 relative for the shapes tried, including eps = 0.3 and eps = 1.9).

Tables are :class:`DescriptorTable` objects (an ordered mapping of column name -> (n,) array); all lengths in metres.
"""
import csv
import io
import logging
import os
import re

import numpy as np

from . import geometry as _g
from ._atomic import atomic_path, atomic_write_text
from . import mass as _mass
from ._validate import as_points
from .io import unit_factor
from .segmentation import check_voxel_size, is_label_image, segment
from .shape import PolySuperellipsoid

logger = logging.getLogger(__name__)

__all__ = [
    "DescriptorTable", "ZINGG_THRESHOLD", "equivalent_diameter", "inertia_equivalent_dimensions", "shape_indices",
    "zingg_class", "wadell_sphericity", "surface_area_batch", "principal_box_dimensions", "pse_descriptors",
    "pse_descriptor_std",
    "mesh_descriptors", "point_cloud_descriptors", "voxel_descriptors", "volume_descriptors", "read_sand_atlas_csv",
    "zingg_diagram",
    "descriptor_histograms", "atomic_write_text",
]

#: Zingg class boundary for both ratios
ZINGG_THRESHOLD = 2.0 / 3.0


class DescriptorTable:
    """A light column table: ordered mapping ``name -> (n,) ndarray``, all columns the same length.

    Parameters
    ----------
    columns : dict of str -> (n,) array_like
    """

    def __init__(self, columns=None):
        self._cols = {}
        n = None
        for k, v in (columns or {}).items():
            arr = np.asarray(v)
            if arr.ndim != 1:
                raise ValueError(f"column {k!r} must be one-dimensional, got shape {arr.shape}")
            if n is None:
                n = len(arr)
            elif len(arr) != n:
                raise ValueError(f"column {k!r} has {len(arr)} rows, expected {n}")
            self._cols[str(k)] = arr
        self._n = 0 if n is None else n

    def __len__(self):
        return self._n

    def __getitem__(self, key):
        if isinstance(key, str):
            try:
                return self._cols[key]
            except KeyError:
                raise KeyError(f"no column {key!r}; columns are {list(self._cols)}") from None
        idx = np.asarray(key)
        return DescriptorTable({k: v[idx] for k, v in self._cols.items()})

    def __contains__(self, key):
        return key in self._cols

    def __iter__(self):
        return iter(self._cols)

    def __repr__(self):
        return f"DescriptorTable({self._n} rows, columns={list(self._cols)})"

    @property
    def columns(self):
        """list of str: column names in order."""
        return list(self._cols)

    def keys(self):
        return self._cols.keys()

    def items(self):
        return self._cols.items()

    def to_dict(self):
        """dict of column name -> ndarray (the arrays themselves, not copies)."""
        return dict(self._cols)

    def summary(self):
        """dict column -> {mean, std, min, median, max} over finite values of the numeric columns."""
        out = {}
        for k, v in self._cols.items():
            if v.dtype.kind not in "fiu":
                continue
            f = v[np.isfinite(v)].astype(float)
            if len(f):
                out[k] = {"mean": float(f.mean()), "std": float(f.std()), "min": float(f.min()),
                          "median": float(np.median(f)), "max": float(f.max())}
        return out

    def to_csv(self, path=None):
        """Write the table as CSV (floats in shortest round-trip repr); returns the text when ``path`` is None."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.columns)
        cols = [self._cols[k] for k in self.columns]
        for i in range(self._n):
            w.writerow([_fmt(c[i]) for c in cols])
        text = buf.getvalue()
        if path is None:
            return text
        atomic_write_text(path, text)
        return None

    @classmethod
    def from_csv(cls, path):
        """Read a CSV written by :meth:`to_csv` (numeric columns become float arrays, others str arrays)."""
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        if not rows:
            raise ValueError(f"{path}: empty CSV")
        header, body = rows[0], rows[1:]
        cols = {}
        for j, name in enumerate(header):
            raw = [r[j] if j < len(r) else "" for r in body]
            try:
                cols[name] = np.array([float(x) if x.strip() else np.nan for x in raw])
            except ValueError:
                cols[name] = np.array(raw)
        return cls(cols)


def _fmt(v):
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if np.isfinite(v) else ("" if np.isnan(v) else repr(float(v)))
    if isinstance(v, (np.integer,)):
        return str(int(v))
    return str(v)


# ------------------------------------------------------------------------------------------ scalar definitions
def equivalent_diameter(volume):
    """Diameter of the sphere of the same volume, ``(6 V / pi)^(1/3)``; array in, array out."""
    v = np.asarray(volume, dtype=np.float64)
    return np.cbrt(6.0 * v / np.pi)


def inertia_equivalent_dimensions(principal_moments, volume):
    """Full axis lengths ``(2a, 2b, 2c)``, descending, of the inertia-equivalent solid ellipsoid.

    Parameters
    ----------
    principal_moments : (n, 3) or (3,) float
        Principal moments of inertia *per unit density* (any order).
    volume : (n,) or float

    Returns
    -------
    (n, 3) or (3,) float
        ``L >= I >= S``.
    """
    pm = np.asarray(principal_moments, dtype=np.float64)
    single = pm.ndim == 1
    pm = np.atleast_2d(pm)
    v = np.atleast_1d(np.asarray(volume, dtype=np.float64))
    tot = pm.sum(axis=1, keepdims=True)
    # a_k^2 = 5 (sum - 2 I_k) / (2 V): the axis opposite the smallest moment is the longest
    sq = 5.0 * (tot - 2.0 * pm) / (2.0 * v[:, None])
    dims = 2.0 * np.sqrt(np.clip(sq, 0.0, None))
    dims = -np.sort(-dims, axis=1)
    return dims[0] if single else dims


def shape_indices(L, I, S):
    """Zingg, Kong-Fonseca, Potticary and Krumbein form indices from the principal dimensions.

    Parameters
    ----------
    L, I, S : (n,) float
        Long, intermediate and short dimensions (``L >= I >= S > 0``).

    Returns
    -------
    dict of (n,) float
        ``flatness``, ``elongation``, ``kf_flatness``, ``kf_elongation``, ``potticary_flatness``,
        ``potticary_elongation``, ``krumbein_sphericity``.
    """
    L, I, S = (np.asarray(x, dtype=np.float64) for x in (L, I, S))
    tot = L + I + S
    return {
        "flatness": S / I,
        "elongation": I / L,
        "kf_flatness": 1.0 - S / I,
        "kf_elongation": 1.0 - I / L,
        "potticary_flatness": 2.0 * (I - S) / tot,
        "potticary_elongation": (L - I) / tot,
        "krumbein_sphericity": np.cbrt(I * S / (L * L)),
    }


def zingg_class(flatness, elongation):
    """Zingg class per grain: ``"sphere"``, ``"disc"``, ``"rod"`` or ``"blade"`` (thresholds 2/3), (n,) str array."""
    f = np.atleast_1d(np.asarray(flatness, dtype=np.float64))
    e = np.atleast_1d(np.asarray(elongation, dtype=np.float64))
    out = np.where(f >= ZINGG_THRESHOLD, np.where(e >= ZINGG_THRESHOLD, "sphere", "rod"),
                   np.where(e >= ZINGG_THRESHOLD, "disc", "blade"))
    return out.astype("<U6")


def wadell_sphericity(volume, area):
    """Wadell true sphericity ``pi^(1/3) (6 V)^(2/3) / A`` (1 for a sphere)."""
    v = np.asarray(volume, dtype=np.float64)
    a = np.asarray(area, dtype=np.float64)
    return np.cbrt(np.pi) * np.cbrt(6.0 * v) ** 2 / a


# ------------------------------------------------------------------------------------------ PSE batch kernels
def _as_params(shapes_or_params):
    if hasattr(shapes_or_params, "params") and not isinstance(shapes_or_params, np.ndarray):
        p = np.asarray(shapes_or_params.params, dtype=np.float64)
        return p[None, :] if p.ndim == 1 else p
    if isinstance(shapes_or_params, (list, tuple)) and shapes_or_params and hasattr(shapes_or_params[0], "params"):
        return np.array([s.params for s in shapes_or_params], dtype=np.float64)
    return _mass.params_array(shapes_or_params)


def _cube_topology(n, eps_min):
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


def _mesh_area_batch(P, n):
    eps_min = float(np.min(P[:, 6:8]))
    cube, tri = _cube_topology(n, eps_min)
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
    P = _as_params(params)
    res = int(resolution)
    if res < 4:
        raise ValueError(f"resolution must be >= 4, got {resolution}")
    fine = _mesh_area_batch(P, res)
    if not extrapolate:
        return fine
    if res % 2:
        raise ValueError("resolution must be even for Richardson extrapolation")
    coarse = _mesh_area_batch(P, res // 2)
    return fine + (fine - coarse) / 3.0


def principal_box_dimensions(params, density=1.0, mass_props=None):
    """Exact extents (n, 3), descending, of the bounding box aligned with each grain's principal axes.

    From six support-function evaluations per grain along +/- the principal axes (the box is tight).
    """
    P = _as_params(params)
    mp = mass_props if mass_props is not None else _mass.mass_properties_batch(P, density)
    rot = mp["rotation"]  # columns = principal axes in the shape frame
    ext = np.empty((len(P), 3))
    for k in range(3):
        d = rot[:, :, k]
        hi = np.einsum("ij,ij->i", _g.support(d, P[:, :6], P[:, 6], P[:, 7]), d)
        lo = np.einsum("ij,ij->i", _g.support(-d, P[:, :6], P[:, 6], P[:, 7]), d)
        ext[:, k] = hi - lo
    return -np.sort(-ext, axis=1)


def _minimal_obb(points):
    import trimesh

    _, extents = trimesh.bounds.oriented_bounds(np.asarray(points, dtype=np.float64))
    return -np.sort(-np.asarray(extents, dtype=np.float64))


def _form_columns(dims, volume, area, convexity, obb):
    L, I, S = dims[:, 0], dims[:, 1], dims[:, 2]
    cols = {
        "volume": volume,
        "surface_area": area,
        "equivalent_diameter": equivalent_diameter(volume),
        "major_axis_length": L, "middle_axis_length": I, "minor_axis_length": S,
        "obb_l": obb[:, 0], "obb_i": obb[:, 1], "obb_s": obb[:, 2],
    }
    idx = shape_indices(L, I, S)
    cols.update(idx)
    cols["obb_flatness"] = obb[:, 2] / obb[:, 1]
    cols["obb_elongation"] = obb[:, 1] / obb[:, 0]
    cols["sphericity"] = wadell_sphericity(volume, area) if area is not None else np.full(len(L), np.nan)
    cols["convexity"] = convexity
    cols["zingg_class"] = zingg_class(idx["flatness"], idx["elongation"])
    if area is None:
        cols["surface_area"] = np.full(len(L), np.nan)
    return cols


def _shape_covariances(shape_cov, n):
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


def _propagate(grad, cov):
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
    P = _as_params(params)
    n = len(P)
    cov = _shape_covariances(shape_cov, n)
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
    out = {"flatness_std": _propagate(((f[:, 0] - f[:, 1]) / two_h).T, cov),
           "elongation_std": _propagate(((e[:, 0] - e[:, 1]) / two_h).T, cov)}
    if sphericity:
        lv = np.log(mp["volume"]).reshape(8, 2, n)
        la = np.log(surface_area_batch(flat, area_resolution, extrapolate=False)).reshape(8, 2, n)
        dln = ((2.0 / 3.0) * (lv[:, 0] - lv[:, 1]) - (la[:, 0] - la[:, 1])) / two_h  # d ln(sphericity)
        base_mp = _mass.mass_properties_batch(P, density)
        psi = wadell_sphericity(base_mp["volume"], surface_area_batch(P, 48))
        out["sphericity_std"] = _propagate((dln * psi[None, :]).T, cov)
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
    P = _as_params(shapes)
    if obb not in ("principal", "minimal"):
        raise ValueError(f"obb must be 'principal' or 'minimal', got {obb!r}")
    mp = _mass.mass_properties_batch(P, density)
    vol = mp["volume"]
    dims = inertia_equivalent_dimensions(mp["principal_moments"] / float(density), vol)
    if obb == "principal":
        box = principal_box_dimensions(P, density, mass_props=mp)
    else:

        box = np.array([_minimal_obb(PolySuperellipsoid.from_params(p).mesh(24).vertices) for p in P])
    area = surface_area_batch(P, area_resolution) if surface_area else None
    cols = _form_columns(dims, vol, area, np.ones(len(P)), box)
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


# ------------------------------------------------------------------------------------------ raw grains
def _raw_row(volume, area, inertia_unit, hull_volume, obb_ext):
    pm = np.linalg.eigvalsh(inertia_unit)
    dims = inertia_equivalent_dimensions(pm, volume)[None, :]
    cols = _form_columns(dims, np.array([volume]), np.array([area]), np.array([volume / hull_volume]),
                         np.asarray(obb_ext, dtype=np.float64)[None, :])
    return {k: v[0] for k, v in cols.items()}


def mesh_descriptors(mesh):
    """Descriptors (dict of scalars) of a closed triangle mesh (a ``trimesh.Trimesh`` or ``(vertices, faces)``)."""
    import trimesh

    if isinstance(mesh, tuple) and len(mesh) == 2:
        mesh = trimesh.Trimesh(vertices=np.asarray(mesh[0], float), faces=np.asarray(mesh[1], int), process=True)
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"mesh must be a trimesh.Trimesh or (vertices, faces), got {type(mesh).__name__}")
    if not mesh.is_watertight:
        raise ValueError("mesh is not watertight: volume and inertia are undefined")
    m = mesh.copy()
    if m.volume < 0:
        m.invert()
    vol = float(m.volume)
    if not vol > 0:
        raise ValueError("mesh encloses no volume")
    # trimesh's moment_inertia is about the centre of mass for density 1 (i.e. per unit density)
    inertia = np.asarray(m.moment_inertia, dtype=np.float64) / float(m.density)
    hull = float(m.convex_hull.volume)
    return _raw_row(vol, float(m.area), inertia, hull, _minimal_obb(m.vertices))


def point_cloud_descriptors(points):
    """Descriptors (dict) of a surface point cloud, through its convex hull (so ``convexity`` is 1 by construction).

    A point cloud bounds no volume by itself; volume, area and inertia are those of the convex hull, which
    over-estimates concave grains. Prefer :func:`mesh_descriptors` or :func:`voxel_descriptors` when available.
    """
    import trimesh


    p = as_points(points, min_points=4)
    hull = trimesh.convex.convex_hull(p)
    return mesh_descriptors(hull)


def voxel_descriptors(labels, voxel_size=1.0, min_voxels=27, labels_to_use=None):
    """Descriptor table of every labelled grain of a 3-D label image.

    Volume and inertia come from the voxels (each voxel a small cube, its own inertia included); the surface area
    from a marching-cubes mesh of the grain's mask; convexity is mesh volume over its convex-hull volume.

    Parameters
    ----------
    labels : (nz, ny, nx) int array
        0 = background.
    voxel_size : float or (3,) float
        Edge length(s) of a voxel in metres.
    min_voxels : int
        Grains with fewer voxels are skipped (surface area and inertia are meaningless for a handful of voxels).
    labels_to_use : sequence of int, optional

    Returns
    -------
    DescriptorTable
        With a ``label`` column.
    """
    import trimesh
    from scipy import ndimage
    from skimage import measure

    lab = np.asarray(labels)
    if lab.ndim != 3 or lab.dtype.kind not in "iu":
        raise ValueError(f"labels must be a 3-D integer array, got {lab.dtype} with shape {lab.shape}")
    vs = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (3,)).copy()
    if not np.all(vs > 0):
        raise ValueError("voxel_size must be > 0")
    # ids renumbered 1..n for find_objects (whose list is as long as the largest id: 2^31 would not fit)
    given, inverse = np.unique(np.where(lab > 0, lab, 0), return_inverse=True)
    compact = inverse.reshape(lab.shape).astype(np.int64) + (0 if given[0] == 0 else 1)
    given = given[given > 0]
    ids = given if labels_to_use is None else np.asarray(labels_to_use)
    slices = ndimage.find_objects(compact)
    rows, kept = [], []
    for lid in ids:
        k = int(np.searchsorted(given, lid))
        sl = slices[k] if k < len(given) and given[k] == lid and k < len(slices) else None
        if sl is None:
            continue
        mask = compact[sl] == k + 1
        nvox = int(mask.sum())
        if nvox < min_voxels:
            continue
        pad = np.pad(mask, 1).astype(np.float32)
        verts, faces, _, _ = measure.marching_cubes(pad, 0.5, spacing=tuple(vs))
        mesh = trimesh.Trimesh(verts, faces, process=True)
        idx = np.argwhere(mask).astype(np.float64) * vs
        vvox = float(np.prod(vs))
        vol = nvox * vvox
        c = idx - idx.mean(axis=0)
        second = (c.T @ c) * vvox + np.diag(vs ** 2 / 12.0) * vol
        inertia = np.trace(second) * np.eye(3) - second
        mvol = abs(float(mesh.volume))
        hull = float(mesh.convex_hull.volume)
        row = _raw_row(vol, float(mesh.area), inertia, hull, _minimal_obb(mesh.vertices))
        row["convexity"] = min(mvol / hull, 1.0) if hull > 0 else np.nan
        rows.append(row)
        kept.append(int(lid))
    if not rows:
        return DescriptorTable({"label": np.array([], dtype=int)})
    cols = {"label": np.array(kept)}
    for k in rows[0]:
        cols[k] = np.array([r[k] for r in rows])
    return DescriptorTable(cols)


def volume_descriptors(volume, voxel_size=1.0, labelled=None, threshold=None, min_voxels=None, return_info=False,
                       **segment_options):
    """Descriptor table of the grains of a CT volume: a label image as it is, a greyscale scan segmented first.

    A volume is a label image when ``labelled`` is True, or when it is None, no ``threshold`` is given and
    :func:`morpho.ct.is_label_image` recognises one (integer dtype, piecewise-constant regions, no grey ramps).
    Otherwise it is segmented as ``morpho fit --ct`` does (:func:`morpho.ct.segment`: threshold, watershed,
    field-of-view mask excluded, grains cut by the volume or the field of view and specks dropped) and the grains'
    watershed regions are described.

    Parameters
    ----------
    volume : (nx, ny, nz) array
    voxel_size : float
        Voxel edge in metres.
    labelled : bool, optional
    threshold : None, "midpoint", "otsu" or float
        Greyscale volumes (see :func:`morpho.ct.segment`).
    min_voxels : int, optional
        Smaller grains are skipped (default 27 for a label image, :func:`morpho.ct.segment`'s 200 for a scan).
    return_info : bool
        Also return a dict saying how the volume was read (``"labelled"``, ``"reason"``, ``"n_grains"``).
    **segment_options
        Further keyword arguments of :func:`morpho.ct.segment` (greyscale volumes).

    Returns
    -------
    DescriptorTable, or (DescriptorTable, dict) with ``return_info``
    """

    vs = check_voxel_size(voxel_size)
    vol = np.asarray(volume)
    if vol.ndim != 3:
        raise ValueError(f"expected a 3-D volume, got shape {vol.shape}")
    if labelled is None:
        labelled, reason = (False, "a threshold was given") if threshold is not None else \
            is_label_image(vol, return_reason=True)
    else:
        reason = "labelled=True" if labelled else "labelled=False"
        if labelled and threshold is not None:
            raise ValueError("threshold applies to greyscale volumes; a labelled volume is not thresholded")
    if labelled:
        if vol.dtype == bool or vol.dtype.kind not in "iu":
            raise TypeError(f"a label image must have an integer dtype, got {vol.dtype}")
        table = voxel_descriptors(vol, voxel_size=vs, min_voxels=27 if min_voxels is None else int(min_voxels))
    else:
        opts = dict(segment_options)
        if min_voxels is not None:
            opts["min_voxels"] = int(min_voxels)
        grains, labels = segment(vol, voxel_size=vs, threshold=threshold, labelled=False, return_labels=True,
                                 **opts)
        kept = np.array(sorted(g.label for g in grains), dtype=np.int64)
        table = voxel_descriptors(labels, voxel_size=vs, min_voxels=1, labels_to_use=kept) if kept.size else \
            DescriptorTable({"label": np.array([], dtype=int)})
    info = {"labelled": bool(labelled), "reason": reason, "n_grains": len(table)}
    return (table, info) if return_info else table


# ------------------------------------------------------------------------------------------ Sand Atlas tables
_SA_NAMES = {
    "particle id": "particle_id", "volume": "volume", "equivalent diameter": "equivalent_diameter",
    "major axis length": "major_axis_length", "middle axis length": "middle_axis_length",
    "minor axis length": "minor_axis_length", "true sphericity": "sphericity", "convexity": "convexity",
    "flatness": "flatness", "elongation": "elongation", "compactness": "compactness",
    "aspect ratio": "aspect_ratio",
}
_UNIT = {"µm": 1e-6, "um": 1e-6, "μm": 1e-6, "mm": 1e-3, "m": 1.0, "nm": 1e-9}


def _parse_header(h):
    m = re.match(r"\s*(.*?)\s*(?:\(([^)]*)\))?\s*$", h)
    name, unit = m.group(1), (m.group(2) or "").strip()
    key = _SA_NAMES.get(name.lower(), re.sub(r"[^0-9a-z]+", "_", name.lower()).strip("_"))
    factor = 1.0
    if unit and unit != "-":
        u = unit.replace("³", "^3").replace("²", "^2")
        power = 1
        if u.endswith("^3"):
            power, u = 3, u[:-2]
        elif u.endswith("^2"):
            power, u = 2, u[:-2]
        if u in _UNIT:
            factor = _UNIT[u] ** power
        else:
            logger.warning("unknown unit %r in column %r; values kept as they are", unit, h)
    return key, factor


#: Sand Atlas columns that are lengths, with their power (volume m^3, area m^2)
_LENGTH_COLUMNS = {"volume": 3, "surface_area": 2, "equivalent_diameter": 1, "major_axis_length": 1,
                   "middle_axis_length": 1, "minor_axis_length": 1}
#: plausible equivalent diameters of a grain (m) when a table's header gives no unit
PLAUSIBLE_DIAMETER = (1e-6, 0.5)


def read_sand_atlas_csv(path, units=None, encoding=None):
    """Read a per-grain descriptor table in the Sand Atlas CSV format, converted to SI units (metres).

    Headers such as ``Equivalent Diameter (µm)`` are mapped to snake_case names (``equivalent_diameter``) and scaled
    by their unit; empty cells become NaN (cells that are not numbers too, counted in a warning). Tables written by
    :meth:`DescriptorTable.to_csv` (snake_case, SI) are read unchanged.
    ``flatness`` and ``elongation`` are derived from the axis lengths when absent.

    Parameters
    ----------
    path : str or os.PathLike
    units : str or float, optional
        Unit of the length columns whose header gives none ("m", "mm", "um", ... or metres per unit). Without it,
        such columns are read as metres only if every grain size lies in :data:`PLAUSIBLE_DIAMETER`
        (1 µm - 0.5 m); otherwise a ``ValueError`` asks for the unit. A unit in the header always wins.
    encoding : str, optional
        Text encoding; by default UTF-8, and a file that is not UTF-8 is read as Latin-1 with a warning.

    Returns
    -------
    DescriptorTable
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"descriptor table not found: {path}")
    with open(path, "rb") as fh:
        raw = fh.read()
    try:
        text = raw.decode(encoding or "utf-8-sig")
    except UnicodeDecodeError as exc:
        if encoding:
            raise ValueError(f"{path}: not {encoding} text ({exc.reason} at byte {exc.start}); pass the file's "
                             f"encoding") from None
        text = raw.decode("latin-1")
        logger.warning("%s is not UTF-8 (byte 0x%02x at %d); read as Latin-1 (ISO-8859-1): pass encoding=... if "
                       "it is another encoding", path, raw[exc.start], exc.start)
    rows = list(csv.reader(io.StringIO(text, newline="")))
    if len(rows) < 2:
        raise ValueError(f"{path}: no data rows")
    header = rows[0]
    cols = {}
    unitless = []
    bad_cells = []
    if units is not None:

        ufac = unit_factor(units)
    for j, h in enumerate(header):
        key, factor = _parse_header(h)
        has_unit = bool(re.search(r"\([^)]*\)\s*$", h))
        if key in _LENGTH_COLUMNS and not has_unit:
            if units is not None:
                factor = ufac ** _LENGTH_COLUMNS[key]
            else:
                unitless.append((key, h))
        vals = []
        for i, r in enumerate(rows[1:], start=2):
            x = r[j].strip() if j < len(r) else ""
            try:
                vals.append(float(x) * factor if x else np.nan)
            except ValueError:
                vals.append(np.nan)
                bad_cells.append((i, h))
        cols[key] = np.array(vals)
    if bad_cells:
        lines = sorted({i for i, _ in bad_cells})
        logger.warning("%s: %d cell(s) in %d row(s) are not numbers and were read as missing (first: line %d, "
                       "column %r)", path, len(bad_cells), len(lines), bad_cells[0][0], bad_cells[0][1])
    if "flatness" not in cols and {"minor_axis_length", "middle_axis_length"} <= set(cols):
        cols["flatness"] = cols["minor_axis_length"] / cols["middle_axis_length"]
    if "elongation" not in cols and {"middle_axis_length", "major_axis_length"} <= set(cols):
        cols["elongation"] = cols["middle_axis_length"] / cols["major_axis_length"]
    if "equivalent_diameter" not in cols and "volume" in cols:
        cols["equivalent_diameter"] = equivalent_diameter(cols["volume"])
    lo, hi = PLAUSIBLE_DIAMETER
    for key, h in unitless:
        v = cols[key]
        size = equivalent_diameter(v) if key == "volume" else np.sqrt(v / np.pi) if key == "surface_area" else v
        size = size[np.isfinite(size)]
        if size.size and (size.min() < lo or size.max() > hi):
            raise ValueError(
                f"{path}: column {h!r} has no unit and its values would be grain sizes of {size.min():.4g} - "
                f"{size.max():.4g} m, outside the plausible {lo:g} - {hi:g} m; give the unit of the table "
                f"(units='um', or --units um on the command line) or write it in the header, e.g. "
                f"'{h.strip()} (µm)'")
    return DescriptorTable(cols)


# ------------------------------------------------------------------------------------------ figures
def _save_fig(fig, path):
    ext = os.path.splitext(os.fspath(path))[1] or ".png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, bbox_inches="tight", format=ext.lstrip("."))


def zingg_diagram(table, path, reference=None, label="library", reference_label="reference", title=None):
    """Zingg diagram (elongation I/L on x, flatness S/I on y) with the 2/3 class boundaries, written to ``path``.

    Parameters
    ----------
    table : DescriptorTable or mapping with ``flatness`` and ``elongation``
    path : str
        Image file (PNG recommended).
    reference : DescriptorTable, optional
        A second table drawn underneath (e.g. a real sand).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 5))
    if reference is not None:
        ax.scatter(reference["elongation"], reference["flatness"], s=5, alpha=0.35, color="tab:gray",
                   label=f"{reference_label} (n={len(reference['flatness'])})")
    ax.scatter(table["elongation"], table["flatness"], s=5, alpha=0.5, color="tab:blue",
               label=f"{label} (n={len(table['flatness'])})")
    ax.axvline(ZINGG_THRESHOLD, color="k", lw=0.8)
    ax.axhline(ZINGG_THRESHOLD, color="k", lw=0.8)
    for (x, y, t) in ((0.83, 0.83, "sphere"), (0.83, 0.3, "disc"), (0.3, 0.83, "rod"), (0.3, 0.3, "blade")):
        ax.text(x, y, t, ha="center", va="center", fontsize=10, color="0.3")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("elongation I/L")
    ax.set_ylabel("flatness S/I")
    ax.set_aspect("equal")
    ax.legend(loc="lower left", fontsize=8)
    if title:
        ax.set_title(title)
    _save_fig(fig, path)
    plt.close(fig)


def descriptor_histograms(table, path, columns=("flatness", "elongation", "equivalent_diameter", "sphericity"),
                          reference=None, label="library", reference_label="reference", bins=30):
    """Histograms (densities) of selected descriptor columns, optionally over a reference table, to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = [c for c in columns if c in table]
    if not cols:
        raise ValueError(f"none of the columns {list(columns)} is in the table")
    fig, axes = plt.subplots(1, len(cols), figsize=(3.4 * len(cols), 3))
    axes = np.atleast_1d(axes)
    for ax, c in zip(axes, cols):
        v = np.asarray(table[c], dtype=float)
        v = v[np.isfinite(v)]
        scale, unit = (1e3, " [mm]") if c in ("equivalent_diameter", "major_axis_length", "middle_axis_length",
                                               "minor_axis_length") else (1.0, "")
        data = [v * scale]
        if reference is not None and c in reference:
            r = np.asarray(reference[c], dtype=float)
            r = r[np.isfinite(r)]
            if len(r):
                data.append(r * scale)
        lo = min(float(d.min()) for d in data if len(d))
        hi = max(float(d.max()) for d in data if len(d))
        edges = np.linspace(lo, hi if hi > lo else lo + 1e-12, bins + 1)
        if len(data) > 1:
            ax.hist(data[1], bins=edges, density=True, alpha=0.45, color="tab:gray", label=reference_label)
        ax.hist(data[0], bins=edges, density=True, histtype="step", lw=1.6, color="tab:blue", label=label)
        ax.set_xlabel(c.replace("_", " ") + unit)
    axes[0].set_ylabel("density")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    _save_fig(fig, path)
    plt.close(fig)
