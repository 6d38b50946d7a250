"""The poly-superellipsoid shape (Zhao & Zhao 2019).

A :class:`PolySuperellipsoid` is an immutable value: six half-axes ``(rx+, rx-, ry+, ry-, rz+, rz-)`` and two
exponents ``eps1`` (xy) and ``eps2`` (z) in (0, 2). All geometric queries take and return coordinates in the
*geometric frame* (origin = common octant centre, shape axes). Mass properties are exact closed forms
(:mod:`morpho.mass`); the centroid is generally *not* at the origin.
"""
import json
import logging
from functools import cached_property

import numpy as np

from . import geometry as _g
from . import mass as _mass
from ._validate import as_directions, as_points, check_eps, check_positive, check_radii

logger = logging.getLogger(__name__)

__all__ = ["PolySuperellipsoid"]


class PolySuperellipsoid:
    """A poly-superellipsoid: eight superellipsoid octants sharing ``eps1`` (xy) and ``eps2`` (z).

    Parameters
    ----------
    radii : sequence of 6 float
        Half-axes ``(rx+, rx-, ry+, ry-, rz+, rz-)``, all > 0, in metres.
    eps1 : float
        Exponent of the xy cross-sections, in (0, 2) (1 = elliptic, -> 0 square, -> 2 diamond).
    eps2 : float
        Exponent of the meridians (z direction), in (0, 2).

    Examples
    --------
    >>> s = PolySuperellipsoid((1.0, 0.5, 0.8, 0.8, 0.6, 0.3), 0.7, 1.2)
    >>> s.contains([[0.1, 0.0, 0.0]]).tolist()
    [True]
    """

    __slots__ = ("_radii", "_eps1", "_eps2", "__dict__")

    def __init__(self, radii, eps1, eps2):
        object.__setattr__(self, "_radii", check_radii(radii))
        object.__setattr__(self, "_eps1", check_eps(eps1, "eps1"))
        object.__setattr__(self, "_eps2", check_eps(eps2, "eps2"))

    # ----------------------------------------------------------------- value semantics
    def __setattr__(self, name, value):
        raise AttributeError("PolySuperellipsoid is immutable")

    def __delattr__(self, name):
        raise AttributeError("PolySuperellipsoid is immutable")

    @property
    def radii(self):
        """tuple of 6 float: ``(rx+, rx-, ry+, ry-, rz+, rz-)``."""
        return self._radii

    @property
    def eps1(self):
        """float: xy exponent."""
        return self._eps1

    @property
    def eps2(self):
        """float: z exponent."""
        return self._eps2

    @property
    def params(self):
        """(8,) float array ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)`` (a fresh copy)."""
        return np.array(self._radii + (self._eps1, self._eps2))

    def _key(self):
        return self._radii + (self._eps1, self._eps2)

    def __eq__(self, other):
        if not isinstance(other, PolySuperellipsoid):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self):
        return hash(("PolySuperellipsoid",) + self._key())

    def __repr__(self):
        r = ", ".join(f"{v:.6g}" for v in self._radii)
        return f"PolySuperellipsoid(radii=({r}), eps1={self._eps1:.6g}, eps2={self._eps2:.6g})"

    def __reduce__(self):
        return (PolySuperellipsoid, (self._radii, self._eps1, self._eps2))

    def to_dict(self):
        """JSON-ready dict; floats round-trip exactly through :func:`json.dumps` (shortest repr)."""
        return {"type": "PolySuperellipsoid", "radii": list(self._radii), "eps1": self._eps1, "eps2": self._eps2}

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`."""
        if not isinstance(data, dict):
            raise TypeError(f"expected a dict, got {type(data).__name__}")
        missing = {"radii", "eps1", "eps2"} - set(data)
        if missing:
            raise ValueError(f"shape dict lacks {sorted(missing)}")
        if data.get("type", "PolySuperellipsoid") != "PolySuperellipsoid":
            raise ValueError(f"not a PolySuperellipsoid: type={data.get('type')!r}")
        return cls(data["radii"], data["eps1"], data["eps2"])

    def to_json(self):
        """JSON string of :meth:`to_dict`."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_json(cls, text):
        """Inverse of :meth:`to_json`."""
        try:
            data = json.loads(text)
        except (TypeError, json.JSONDecodeError) as exc:
            raise ValueError(f"not valid JSON for a PolySuperellipsoid: {exc}") from None
        return cls.from_dict(data)

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_params(cls, params):
        """From an (8,) row ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)``."""
        p = np.asarray(params, dtype=np.float64)
        if p.shape != (8,):
            raise ValueError(f"params must have 8 entries, got shape {p.shape}")
        return cls(p[:6], p[6], p[7])

    @classmethod
    def from_elongation_eccentricity(cls, l, e, eps1, eps2):
        """Paper Eq. 37: ``rx+ = lx ex``, ``rx- = lx (1 - ex)`` and likewise for y and z.

        Parameters
        ----------
        l : sequence of 3 float
            Total lengths ``(lx, ly, lz)`` along the axes (> 0).
        e : sequence of 3 float
            Eccentricities ``(ex, ey, ez)`` in (0, 1); 0.5 is symmetric.
        """
        la = np.asarray(l, dtype=np.float64)
        ea = np.asarray(e, dtype=np.float64)
        if la.shape != (3,) or ea.shape != (3,):
            raise ValueError("l and e must each have three entries (x, y, z)")
        if not np.all(np.isfinite(la)) or np.any(la <= 0):
            raise ValueError(f"lengths l must be finite and > 0, got {la.tolist()}")
        if not np.all(np.isfinite(ea)) or np.any((ea <= 0) | (ea >= 1)):
            raise ValueError(f"eccentricities e must lie in (0, 1), got {ea.tolist()}")
        radii = np.stack([la * ea, la * (1 - ea)], axis=1).ravel()
        return cls(radii, eps1, eps2)

    @classmethod
    def superellipsoid(cls, rx, ry, rz, eps1, eps2):
        """Symmetric superellipsoid with half-axes ``rx, ry, rz``."""
        return cls((rx, rx, ry, ry, rz, rz), eps1, eps2)

    @classmethod
    def ellipsoid(cls, rx, ry, rz):
        """Ellipsoid with half-axes ``rx, ry, rz``."""
        return cls.superellipsoid(rx, ry, rz, 1.0, 1.0)

    @classmethod
    def sphere(cls, radius):
        """Sphere of the given radius."""
        r = check_positive(radius, "radius")
        return cls.superellipsoid(r, r, r, 1.0, 1.0)

    @property
    def is_sphere(self):
        """bool: all radii equal and eps1 = eps2 = 1."""
        return len(set(self._radii)) == 1 and self._eps1 == 1.0 and self._eps2 == 1.0

    @property
    def is_symmetric(self):
        """bool: ``rx+ = rx-``, ``ry+ = ry-``, ``rz+ = rz-`` (an ordinary superellipsoid)."""
        r = self._radii
        return r[0] == r[1] and r[2] == r[3] and r[4] == r[5]

    # ----------------------------------------------------------------- implicit function
    def inside_outside(self, points, log=False):
        """Inside-outside function F of paper Eq. 4 (< 1 inside, 1 on the surface, > 1 outside).

        Parameters
        ----------
        points : (n, 3) float
            Geometric-frame coordinates.
        log : bool
            Return ``log F`` instead (finite everywhere but at the origin, where it is ``-inf``).

        Returns
        -------
        (n,) float
            F, saturated at the largest finite double far outside (use ``log=True`` to compare such points).
        """
        p = as_points(points)
        if log:
            return _g.log_inside_outside(p, self._radii, self._eps1, self._eps2)
        return _g.inside_outside(p, self._radii, self._eps1, self._eps2)

    def contains(self, points):
        """(n,) bool: points inside or on the surface."""
        return self.inside_outside(points, log=True) <= 0.0

    def radial_distance(self, points):
        """(n,) float: signed Euclidean distance to the surface along the ray from the origin (< 0 inside)."""
        return _g.radial_distance(as_points(points), self._radii, self._eps1, self._eps2)

    def surface_normal(self, points):
        """(n, 3) float: unit outward normal of the level surface of F through each point (the origin is rejected)."""
        p = as_points(points)
        if np.any(~np.any(p != 0.0, axis=1)):
            raise ValueError("surface_normal is undefined at the origin of the shape frame")
        return _g.surface_normal(p, self._radii, self._eps1, self._eps2)

    # ----------------------------------------------------------------- support function
    def support(self, directions):
        """Support points ``argmax_{x in shape} n . x`` (paper Eq. 9), (n, 3), for non-zero directions (n, 3)."""
        return _g.support(as_directions(directions), self._radii, self._eps1, self._eps2)

    @cached_property
    def aabb(self):
        """(2, 3) float: exact axis-aligned bounding box ``[min, max]`` from six support calls."""
        d = np.vstack([np.eye(3), -np.eye(3)])
        s = self.support(d)
        return np.array([[s[3, 0], s[4, 1], s[5, 2]], [s[0, 0], s[1, 1], s[2, 2]]])

    # ----------------------------------------------------------------- surface sampling and meshing
    def surface_points(self, eta, omega):
        """Surface points (n, 3) from the surface angles of paper Eq. 2 (``eta`` latitude, ``omega`` longitude)."""
        eta = np.atleast_1d(np.asarray(eta, dtype=np.float64))
        omega = np.atleast_1d(np.asarray(omega, dtype=np.float64))
        eta, omega = np.broadcast_arrays(eta, omega)
        if not (np.all(np.isfinite(eta)) and np.all(np.isfinite(omega))):
            raise ValueError("surface angles must be finite")
        return _g.parametric_points(eta.ravel(), omega.ravel(), self._radii, self._eps1, self._eps2)

    def project(self, points):
        """Project non-zero points radially (along the ray from the origin) onto the surface, (n, 3)."""
        p = as_points(points)
        if np.any(~np.any(p != 0.0, axis=1)):
            raise ValueError("the origin cannot be projected radially onto the surface")
        return _g.radial_projection(p, self._radii, self._eps1, self._eps2)

    def _cube_surface(self, resolution):
        """Vertices (on the unit cube surface, merged) and triangles of the graded cube grid."""
        n = int(resolution)
        t = _g.cube_grid_nodes(n, min(self._eps1, self._eps2))
        uu, vv = np.meshgrid(t, t, indexing="ij")
        verts, faces = [], []
        offset = 0
        for axis in range(3):
            for side in (1.0, -1.0):
                pts = np.empty((n + 1, n + 1, 3))
                a1, a2 = [k for k in range(3) if k != axis]
                pts[..., axis] = side
                pts[..., a1] = uu
                pts[..., a2] = vv
                idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1) + offset
                v00, v10, v01, v11 = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
                # split each quad along the diagonal that is shorter after projection (chosen later)
                quads = np.stack([v00.ravel(), v10.ravel(), v11.ravel(), v01.ravel()], axis=1)
                if side * (1 if axis != 1 else -1) < 0:
                    quads = quads[:, ::-1]
                verts.append(pts.reshape(-1, 3))
                faces.append(quads)
                offset += (n + 1) ** 2
        return np.vstack(verts), np.vstack(faces)

    def cube_surface(self, resolution):
        """The graded cube grid that :meth:`mesh` projects onto the surface, before merging and projection:
        vertices on the unit cube surface (m, 3) and quads (q, 4) of vertex indices (``resolution`` intervals per
        cube edge)."""
        return self._cube_surface(resolution)

    def mesh(self, resolution=32):
        """Watertight triangle mesh of the surface.

        A graded cube grid (``resolution`` intervals per cube edge, nodes concentrated next to the edges when
        eps is small) is scaled by the octant radii and projected radially onto the surface, so every vertex lies
        on the surface to rounding error; each quad is split along its shorter projected diagonal.

        Parameters
        ----------
        resolution : int
            Intervals per cube edge (>= 2); the mesh has ``12 resolution^2`` triangles.

        Returns
        -------
        trimesh.Trimesh
        """
        import trimesh

        if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)):
            raise TypeError(f"resolution must be an integer, got {type(resolution).__name__}")
        if resolution < 2:
            raise ValueError(f"resolution must be >= 2, got {resolution}")
        cube, quads = self._cube_surface(resolution)
        # merge the shared edge vertices of the six faces (their coordinates are bit-identical)
        uniq, inverse = np.unique(cube, axis=0, return_inverse=True)
        inverse = inverse.ravel()
        quads = inverse[quads]
        scaled = uniq * _g.octant_radii(self._radii, uniq >= 0.0)
        verts = _g.radial_projection(scaled, self._radii, self._eps1, self._eps2)
        d02 = np.linalg.norm(verts[quads[:, 0]] - verts[quads[:, 2]], axis=1)
        d13 = np.linalg.norm(verts[quads[:, 1]] - verts[quads[:, 3]], axis=1)
        use02 = d02 <= d13
        tri = np.vstack([
            np.where(use02[:, None], quads[:, [0, 1, 2]], quads[:, [0, 1, 3]]),
            np.where(use02[:, None], quads[:, [0, 2, 3]], quads[:, [1, 2, 3]]),
        ])
        m = trimesh.Trimesh(vertices=verts, faces=tri, process=False)
        m.fix_normals()
        return m

    def sample_surface(self, n, seed=None, resolution=48):
        """``n`` random surface points, (n, 3), approximately uniform by area.

        Points are drawn uniformly on a fine mesh and projected radially onto the exact surface.
        """
        import trimesh

        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        m = self.mesh(resolution)
        rng = np.random.default_rng(seed)
        pts, _ = trimesh.sample.sample_surface(m, int(n), seed=rng)
        return _g.radial_projection(np.asarray(pts, dtype=np.float64), self._radii, self._eps1, self._eps2)

    # ----------------------------------------------------------------- bounding radius
    def _max_distance(self, center):
        """Exact maximum distance from ``center`` to the surface, by a graded search and bounded refinement."""
        from scipy.optimize import minimize

        c = np.asarray(center, dtype=np.float64)
        n = 24
        t = _g.cube_grid_nodes(2 * n, min(self._eps1, self._eps2))[n:]  # [0, 1] graded towards 1
        best = []
        for signs in np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], float):
            r = _g.octant_radii(self._radii, (signs >= 0)[None, :])[0]
            for axis in range(3):
                a1, a2 = [k for k in range(3) if k != axis]
                uu, vv = np.meshgrid(t, t, indexing="ij")

                def surf(u, v, axis=axis, a1=a1, a2=a2, signs=signs, r=r):
                    q = np.empty((np.size(u), 3))
                    q[:, axis] = 1.0
                    q[:, a1] = np.ravel(u)
                    q[:, a2] = np.ravel(v)
                    q = q * signs * r
                    return _g.radial_projection(q, self._radii, self._eps1, self._eps2)

                d = np.linalg.norm(surf(uu, vv) - c, axis=1)
                k = int(np.argmax(d))
                u0, v0 = uu.ravel()[k], vv.ravel()[k]

                def neg(x, surf=surf):
                    return -float(np.linalg.norm(surf(np.array([x[0]]), np.array([x[1]]))[0] - c))

                res = minimize(neg, x0=[u0, v0], method="L-BFGS-B", bounds=[(0.0, 1.0), (0.0, 1.0)],
                               options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 200})
                best.append(max(d[k], -res.fun))
        return float(max(best))

    @cached_property
    def bounding_radius(self):
        """float: exact radius of the smallest origin-centred sphere enclosing the shape (geometric centre)."""
        return self._max_distance(np.zeros(3))

    @cached_property
    def bounding_radius_centroid(self):
        """float: exact maximum distance of the surface from the mass centre."""
        return self._max_distance(self.centroid)

    # ----------------------------------------------------------------- mass properties
    @cached_property
    def _mass(self):
        return _mass.mass_properties(self, 1.0)

    @property
    def volume(self):
        """float: exact volume (m^3)."""
        return self._mass.volume

    @property
    def centroid(self):
        """(3,) float: exact mass centre in the geometric frame (a copy)."""
        return self._mass.centroid.copy()

    def inertia_tensor(self, density=1.0):
        """(3, 3) float: full inertia tensor about the centroid in shape-frame axes (products included)."""
        return self._mass.inertia * check_positive(density, "density")

    def principal_frame(self, density=1.0):
        """Principal moments (3,) ascending and rotation (3, 3) with ``v_shape = R @ v_principal``."""
        rho = check_positive(density, "density")
        return self._mass.principal_moments * rho, self._mass.rotation.copy()

    def mass_properties(self, density=1.0):
        """:class:`morpho.mass.MassProperties` at the given density."""
        return _mass.mass_properties(self, check_positive(density, "density"))

    @property
    def equivalent_diameter(self):
        """float: diameter of the sphere of equal volume."""
        return float((6.0 * self.volume / np.pi) ** (1.0 / 3.0))

    def scaled(self, factor):
        """A copy with all radii multiplied by ``factor``."""
        f = check_positive(factor, "factor")
        return PolySuperellipsoid(tuple(r * f for r in self._radii), self._eps1, self._eps2)
