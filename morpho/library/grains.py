"""The grain library container: :class:`GrainLibrary`, its fields, poses, mass properties and descriptors.

Its file methods live in :mod:`morpho.library.files`, its generators in :mod:`morpho.library.generate`,
:mod:`morpho.library.fits` and :mod:`morpho.library.match`; they are bound to the class here.
"""
import json
import logging
import numbers

import numpy as np

from .. import geometry as _g
from .. import mass as _mass
from ..descriptors import DescriptorTable, pse_descriptors
from ..shape import PolySuperellipsoid
from ..transforms import matrix_to_quaternion, quaternion_multiply, quaternion_to_matrix, random_quaternions
from . import files, fits, generate
from .fields import PARAM_NAMES, check_grain_rows, grain_name, readonly_copy
from .match import as_table, ks_distance, match_shapes

logger = logging.getLogger("morpho.library")

__all__ = ["GrainLibrary"]


class GrainLibrary:
    """A table of poly-superellipsoid grains.

    Parameters
    ----------
    params : (n, 8) float
        Shape parameters ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)``.
    density : float
        Grain density (kg/m^3), the same for all grains.
    positions : (n, 3) float, optional
        World positions of the mass centres.
    quaternions : (n, 4) float, optional
        Unit quaternions (w, x, y, z) rotating the shape frame into the world; required with ``positions``.
    grain_ids : sequence of str, optional
        Defaults to ``"0", "1", ...``.
    sources : sequence of str, optional
        Provenance of each grain (e.g. the CT file or generator).
    attributes : dict of str -> (n,) float, optional
        Extra numeric per-grain columns (e.g. fit ``rms``).
    metadata : dict, optional
        JSON-serialisable provenance of the whole library (generator, seed, options, KS distances...).
    """

    # ------------------------------------------------------------------ serialisation (files.py)
    to_dict = files.to_dict
    from_dict = classmethod(files.from_dict)
    save = files.save
    load = classmethod(files.load)
    _save_parquet = files.save_parquet
    _load_parquet = classmethod(files.load_parquet)
    to_csv = files.to_csv

    # ------------------------------------------------------------------ generation (generate.py, fits.py)
    from_distribution = classmethod(generate.from_distribution)
    from_fit_results = classmethod(fits.from_fit_results)
    resample_fitted = fits.resample_fitted

    def __init__(self, params, density=2650.0, positions=None, quaternions=None, grain_ids=None, sources=None,
                 attributes=None, metadata=None):
        try:
            arr = np.asarray(params, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"params must be an (n, 8) array of numbers (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2): "
                            f"{exc}") from None
        if arr.ndim != 2 or arr.shape[1] != 8:
            raise ValueError(f"params must have shape (n, 8) (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2), got {arr.shape}")
        check_grain_rows(arr, grain_ids)
        P = _mass.params_array(arr) if len(arr) else np.zeros((0, 8))
        self._params = readonly_copy(P)
        if isinstance(density, bool) or not isinstance(density, (numbers.Real, np.floating)):
            raise TypeError(f"density must be a number, got {type(density).__name__}")
        if not np.isfinite(density) or density <= 0:
            raise ValueError(f"density must be finite and > 0, got {density!r}")
        self._density = float(density)
        n = len(P)
        if (positions is None) != (quaternions is None):
            raise ValueError("positions and quaternions must be given together")
        if positions is not None:
            pos = np.asarray(positions, dtype=np.float64)
            q = np.asarray(quaternions, dtype=np.float64)
            if pos.shape != (n, 3):
                raise ValueError(f"positions must have shape ({n}, 3), got {pos.shape}")
            if q.shape != (n, 4):
                raise ValueError(f"quaternions must have shape ({n}, 4), got {q.shape}")
            bad = np.flatnonzero(~(np.isfinite(pos).all(axis=1) & np.isfinite(q).all(axis=1)))
            if bad.size:
                raise ValueError(f"{grain_name(bad[0], grain_ids)}: position and quaternion must be finite, got "
                                 f"{pos[bad[0]].tolist()}, {q[bad[0]].tolist()} ({bad.size} such grain(s))")
            with np.errstate(over="ignore"):
                nq = np.linalg.norm(q, axis=1)
            bad = np.flatnonzero(np.abs(nq - 1.0) > 1e-6)
            if bad.size:
                raise ValueError(f"{grain_name(bad[0], grain_ids)}: quaternion must be a unit quaternion "
                                 f"(w, x, y, z), got {q[bad[0]].tolist()} (norm {nq[bad[0]]:.6g}; {bad.size} "
                                 f"such grain(s))")
            self._positions, self._quaternions = readonly_copy(pos), readonly_copy(q)
        else:
            self._positions = self._quaternions = None
        ids = [str(i) for i in range(n)] if grain_ids is None else [str(g) for g in grain_ids]
        src = [""] * n if sources is None else [str(s) for s in sources]
        if len(ids) != n or len(src) != n:
            raise ValueError(f"grain_ids and sources must have {n} entries")
        self._ids, self._sources = ids, src
        self._attrs = {}
        if attributes is not None and not hasattr(attributes, "items"):
            raise TypeError(f"attributes must be a dict of name -> ({n},) float, got {type(attributes).__name__}")
        for k, v in (attributes or {}).items():
            try:
                arr = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise TypeError(f"attribute {k!r} must be {n} numbers: {exc}") from None
            if arr.shape != (n,):
                raise ValueError(f"attribute {k!r} must have shape ({n},), got {arr.shape}")
            self._attrs[str(k)] = readonly_copy(arr)
        if metadata is not None and not hasattr(metadata, "items"):
            raise TypeError(f"metadata must be a dict, got {type(metadata).__name__}")
        self._meta = json.loads(json.dumps(metadata or {}))
        self._cache = {}

    # ------------------------------------------------------------------ basic access
    def __len__(self):
        return len(self._params)

    def __iter__(self):
        return iter(self.shapes)

    def __getitem__(self, key):
        if isinstance(key, (numbers.Integral, np.integer)):
            return self.shapes[key]
        idx = np.arange(len(self))[key]
        return self.subset(idx)

    def __repr__(self):
        pose = "with poses" if self.has_poses else "no poses"
        return f"GrainLibrary({len(self)} grains, density={self._density:g}, {pose})"

    def __eq__(self, other):
        if not isinstance(other, GrainLibrary):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    @property
    def params(self):
        """(n, 8) float, read-only."""
        return self._params

    @property
    def density(self):
        """float: grain density in kg/m^3."""
        return self._density

    @property
    def positions(self):
        """(n, 3) world mass-centre positions or None."""
        return self._positions

    @property
    def quaternions(self):
        """(n, 4) shape-frame -> world quaternions (w, x, y, z) or None."""
        return self._quaternions

    @property
    def has_poses(self):
        return self._positions is not None

    @property
    def grain_ids(self):
        return list(self._ids)

    @property
    def sources(self):
        return list(self._sources)

    @property
    def attributes(self):
        return dict(self._attrs)

    @property
    def metadata(self):
        """dict (a copy) of library-level provenance."""
        return json.loads(json.dumps(self._meta))

    @property
    def shapes(self):
        """list of PolySuperellipsoid (cached)."""
        if "shapes" not in self._cache:
            self._cache["shapes"] = [PolySuperellipsoid.from_params(p) for p in self._params]
        return self._cache["shapes"]

    def subset(self, indices):
        """A new library with the grains at ``indices`` (poses, ids, attributes carried along)."""
        idx = np.asarray(indices, dtype=int)
        return GrainLibrary(self._params[idx], self._density,
                            None if self._positions is None else self._positions[idx],
                            None if self._quaternions is None else self._quaternions[idx],
                            [self._ids[i] for i in idx], [self._sources[i] for i in idx],
                            {k: v[idx] for k, v in self._attrs.items()}, self._meta)

    def with_poses(self, positions, quaternions):
        """A copy with the given poses (world mass centres, shape-frame quaternions)."""
        return GrainLibrary(self._params, self._density, positions, quaternions, self._ids, self._sources,
                            self._attrs, self._meta)

    def with_grid_poses(self, spacing=1.1, origin=(0.0, 0.0, 0.0), seed=0, columns=None):
        """A copy with grains on a square grid, uniformly random orientations (seeded).

        The grid pitch is ``spacing`` times the largest bounding-sphere diameter (about the mass centre), so no two
        grains overlap for ``spacing >= 1``; the lowest layer's mass centres are one bounding radius above
        ``origin[2]``.
        """
        n = len(self)
        rb = self.bounding_radii()
        pitch = 2.0 * float(rb.max()) * float(spacing)
        cols = int(columns or max(1, int(np.ceil(np.sqrt(n)))))
        k = np.arange(n)
        ix, iy, iz = k % cols, (k // cols) % cols, k // (cols * cols)
        o = np.asarray(origin, dtype=float)
        pos = np.stack([o[0] + (ix + 0.5) * pitch, o[1] + (iy + 0.5) * pitch,
                        o[2] + float(rb.max()) * float(spacing) + iz * pitch], axis=1)
        return self.with_poses(pos, random_quaternions(n, seed))

    # ------------------------------------------------------------------ derived quantities
    def mass_properties(self):
        """Exact mass properties (dict of arrays, see :func:`morpho.mass.mass_properties_batch`), cached.

        ``volume`` (n,), ``mass`` (n,), ``centroid`` (n, 3) in the shape frame, ``inertia`` (n, 3, 3) about the
        centroid in shape axes, ``principal_moments`` (n, 3) ascending, ``rotation`` (n, 3, 3) principal -> shape.
        """
        if "mp" not in self._cache:
            if len(self) == 0:
                self._cache["mp"] = {"volume": np.zeros(0), "mass": np.zeros(0), "centroid": np.zeros((0, 3)),
                                     "inertia": np.zeros((0, 3, 3)), "principal_moments": np.zeros((0, 3)),
                                     "rotation": np.zeros((0, 3, 3))}
            else:
                with np.errstate(over="ignore", invalid="ignore"):
                    try:
                        mp = _mass.mass_properties_batch(self._params, self._density)
                    except np.linalg.LinAlgError:
                        mp = None
                bad = (np.arange(len(self)) if mp is None else
                       np.flatnonzero(~(np.isfinite(mp["mass"]) & np.isfinite(mp["inertia"]).all(axis=(1, 2)))))
                if bad.size:
                    i = int(bad[0])
                    raise ValueError(f"{grain_name(i, self._ids)}: mass properties overflow the float range "
                                     f"(radii up to {float(self._params[i, :6].max()):.3g} m, density "
                                     f"{self._density:g} kg/m^3); check the units of the library")
                self._cache["mp"] = mp
        return self._cache["mp"]

    def principal_quaternions(self):
        """(n, 4) quaternions of the principal frame in the shape frame (``v_shape = R v_principal``)."""
        rot = self.mass_properties()["rotation"]
        return np.atleast_2d(matrix_to_quaternion(rot)) if len(self) else np.zeros((0, 4))

    def principal_quaternions_world(self):
        """(n, 4) world orientation of the principal frames, ``q_shape * q_principal`` (needs poses)."""
        self._need_poses()
        q = quaternion_multiply(self._quaternions, self.principal_quaternions())
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        q[q[:, 0] < 0] *= -1.0
        return q

    def geometric_centers(self):
        """(n, 3) world positions of the geometric (octant) centres: ``position - R(q) centroid`` (needs poses)."""
        self._need_poses()
        c = self.mass_properties()["centroid"]
        return self._positions - np.einsum("nij,nj->ni", quaternion_to_matrix(self._quaternions), c)

    def bounding_radii(self):
        """(n,) exact radius of the smallest sphere about the mass centre that contains each grain.

        From the support function over a dense direction set (a Fibonacci sphere of 2000 directions) refined by
        the exact corner distance of the geometric frame; conservative to the sampling (max over points of the
        surface found, including the +/- axis and octant-diagonal support points).
        """
        if "rb" not in self._cache:

            c = self.mass_properties()["centroid"]
            m = 2000
            k = np.arange(m) + 0.5
            phi = np.arccos(1 - 2 * k / m)
            th = np.pi * (1 + 5 ** 0.5) * k
            dirs = np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], axis=1)
            extra = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], float)
            dirs = np.vstack([dirs, np.eye(3), -np.eye(3), extra / np.sqrt(3)])
            out = np.empty(len(self))
            for i, p in enumerate(self._params):
                pts = _g.support(dirs, p[:6], p[6], p[7])
                out[i] = np.linalg.norm(pts - c[i], axis=1).max()
            self._cache["rb"] = out
        return self._cache["rb"]

    @property
    def shape_std(self):
        """(n, 8) standard errors of the shape parameters (fitted libraries), or None."""
        names = [f"shape_std_{p}" for p in PARAM_NAMES]
        if not all(k in self._attrs for k in names):
            return None
        return np.stack([self._attrs[k] for k in names], axis=1)

    def descriptors(self, surface_area=True):
        """Descriptor table (:class:`morpho.descriptors.DescriptorTable`), cached.

        Columns include ``flatness``, ``elongation``, ``equivalent_diameter``, ``sphericity`` (see
        :mod:`morpho.descriptors`), plus ``grain_id``, and for fitted libraries ``flatness_std``,
        ``elongation_std``, ``sphericity_std`` (see :meth:`from_fit_results`).
        """
        key = ("desc", bool(surface_area))
        if key not in self._cache:
            t = pse_descriptors(self._params, self._density, surface_area=surface_area)
            cols = {"grain_id": np.array(self._ids)}
            cols.update(t.to_dict())
            for k in ("flatness_std", "elongation_std", "sphericity_std"):
                if k in self._attrs and (surface_area or k != "sphericity_std"):
                    cols[k] = np.array(self._attrs[k])
            self._cache[key] = DescriptorTable(cols)
        return self._cache[key]

    def ks_distances(self, table, columns=("flatness", "elongation", "equivalent_diameter")):
        """Two-sample KS statistics between this library's descriptors and a table (path or DescriptorTable)."""
        ref = as_table(table)
        mine = self.descriptors(surface_area=False)
        return {c: ks_distance(mine[c], ref[c]) for c in columns if c in ref}

    def _need_poses(self):
        if not self.has_poses:
            raise ValueError("this library has no poses (positions/quaternions); use with_poses or with_grid_poses")

    @classmethod
    def match_descriptors(cls, table, n, seed=None, density=2650.0, eps1=(0.7, 1.3), eps2=(0.7, 1.3),
                          eccentricity=(0.4, 0.6), max_iter=40, tol=1e-9, units=None):
        """A library whose flatness, elongation and equivalent diameter match a real sand's descriptor table.

        Rows of the table (flatness S/I, elongation I/L, equivalent diameter, all from the inertia-equivalent
        ellipsoid as in the Sand Atlas) are drawn with replacement, which keeps their joint distribution. For each
        drawn row a PSE with random exponents and eccentricities is built whose *inertia-equivalent* ratios equal the
        row's (fixed-point iteration on the three lengths, assigned to random axes) and is scaled to the row's
        equivalent diameter. The two-sample KS distances between the library's and the table's distributions are
        stored in ``metadata["ks_distances"]``.

        Parameters
        ----------
        table : str, path or DescriptorTable
            Sand Atlas CSV (columns other than flatness, elongation and equivalent diameter may be empty).
        n : int
        seed : int or None
        eps1, eps2, eccentricity : float or (low, high)
            Ranges of the parameters that the table does not determine.
        units : str or float, optional
            Unit of a CSV table's length columns whose header gives none (:func:`read_sand_atlas_csv`).

        Returns
        -------
        GrainLibrary
        """
        ref, P, sources, attributes, metadata = match_shapes(table, n, seed, eps1, eps2, eccentricity, max_iter,
                                                             tol, units)
        lib = cls(P, density, sources=sources, attributes=attributes, metadata=metadata)
        ks = lib.ks_distances(ref)
        lib._meta["ks_distances"] = ks
        logger.info("match_descriptors: KS distances %s", ks)
        return lib
