"""Grain libraries: tables of poly-superellipsoids with optional poses, exact mass properties and descriptors.

Conventions
-----------
* ``params`` rows are ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)`` in metres; ``density`` in kg/m^3.
* Poses are optional. ``positions`` (n, 3) are world positions of the *mass centres*; ``quaternions`` (n, 4), scalar
  first ``(w, x, y, z)``, rotate *shape-frame* vectors into the world. A shape-frame point ``x`` (geometric frame,
  origin at the octant centre) is at ``position + R(q) (x - centroid)`` in the world.
* Mass properties (:meth:`GrainLibrary.mass_properties`) are exact closed forms about the mass centre, with the
  principal frame given as a rotation ``R_p`` with ``v_shape = R_p v_principal``; the world orientation of the
  principal frame is ``q * q(R_p)`` (:meth:`GrainLibrary.principal_quaternions_world`).

Files
-----
``save(path)`` / ``load(path)``: ``.json`` (small libraries; floats written with their shortest round-trip repr) or
``.parquet`` (columnar, pyarrow, float64 columns). Both round-trip bit-exactly and are written atomically.

Generation (always seeded)
--------------------------
* :meth:`GrainLibrary.from_distribution`: paper Eq. 37 with uniform parameter ranges (presets from the paper's
  packing and triaxial examples), scaled to a size distribution (fixed size, a range, or a :class:`SieveCurve`).
* :meth:`GrainLibrary.from_fit_results` + :meth:`GrainLibrary.resample_fitted`: a Gaussian copula of the fitted
  parameters in log/logit space keeps their correlations.
* :meth:`GrainLibrary.match_descriptors`: shapes whose inertia-equivalent flatness, elongation and equivalent
  diameter reproduce rows resampled from a real sand table (Sand Atlas CSV); the KS distances are reported.
"""
import json
import logging
import numbers
import os
from dataclasses import dataclass

import numpy as np

from . import mass as _mass
from . import geometry as _g
from ._atomic import atomic_path
from ._validate import check_positive
from .descriptors import (DescriptorTable, atomic_write_text, equivalent_diameter, inertia_equivalent_dimensions,
                          pse_descriptor_std, pse_descriptors, read_sand_atlas_csv)
from .shape import PolySuperellipsoid
from .transforms import matrix_to_quaternion, quaternion_multiply, quaternion_to_matrix, random_quaternions

logger = logging.getLogger(__name__)

__all__ = ["GrainLibrary", "SieveCurve", "OTTAWA_20_30", "PRESETS", "ks_distance"]

FORMAT = "morpho-grain-library"
VERSION = 1
PARAM_NAMES = ("rx_plus", "rx_minus", "ry_plus", "ry_minus", "rz_plus", "rz_minus", "eps1", "eps2")


@dataclass(frozen=True)
class SieveCurve:
    """A grain size distribution as a sieve curve.

    Attributes
    ----------
    sizes : tuple of float
        Sieve openings in metres, ascending.
    passing : tuple of float
        Percent passing (0..100, non-decreasing) at each size; the first is normally 0 and the last 100.
    basis : {"mass", "number"}
        Sieve curves are by mass; generation converts to a number distribution (weights ~ d^-3).

    Sizes are interpreted as equivalent diameters, and the curve is interpolated linearly in log(size).
    """

    sizes: tuple
    passing: tuple
    basis: str = "mass"

    def __post_init__(self):
        s = np.asarray(self.sizes, dtype=float)
        p = np.asarray(self.passing, dtype=float)
        if s.ndim != 1 or s.shape != p.shape or len(s) < 2:
            raise ValueError("sieve sizes and passing must be 1-D of the same length >= 2")
        if np.any(s <= 0) or np.any(np.diff(s) <= 0):
            raise ValueError("sieve sizes must be > 0 and strictly ascending")
        if np.any(np.diff(p) < 0) or p[0] < 0 or p[-1] > 100 or p[-1] <= p[0]:
            raise ValueError("percent passing must be non-decreasing within [0, 100] and rise somewhere")
        if self.basis not in ("mass", "number"):
            raise ValueError(f"basis must be 'mass' or 'number', got {self.basis!r}")
        object.__setattr__(self, "sizes", tuple(float(x) for x in s))
        object.__setattr__(self, "passing", tuple(float(x) for x in p))

    def _inverse(self, u):
        s = np.log(np.asarray(self.sizes))
        p = np.asarray(self.passing)
        frac = (p - p[0]) / (p[-1] - p[0])
        keep = np.concatenate([[True], np.diff(frac) > 0])
        return np.exp(np.interp(u, frac[keep], s[keep]))

    def sample(self, n, rng):
        """``n`` equivalent diameters (number-weighted) drawn from the curve with generator ``rng``."""
        if self.basis == "number":
            return self._inverse(rng.random(n))
        dmin = self.sizes[int(np.argmax(np.asarray(self.passing) > self.passing[0])) - 1]
        out = []
        have = 0
        while have < n:
            d = self._inverse(rng.random(max(2 * (n - have), 64)))
            acc = rng.random(len(d)) < (dmin / d) ** 3
            out.append(d[acc])
            have += int(acc.sum())
        return np.concatenate(out)[:n]

    def to_dict(self):
        return {"sizes": list(self.sizes), "passing": list(self.passing), "basis": self.basis}


#: Ottawa 20-30 sand (ASTM C778): passes the No. 20 sieve (0.850 mm), retained on No. 30 (0.600 mm).
OTTAWA_20_30 = SieveCurve(sizes=(0.600e-3, 0.850e-3), passing=(0.0, 100.0))

#: Parameter ranges of the paper's examples. ``packing``: Zhao & Zhao 2019 section 6.1 (eps in [0.4, 1.6],
#: lx = 0.1 m, ly, lz in [0.02, 0.1] m, e in [0.2, 0.8]). ``triaxial``: the same shape ranges (assumed; the paper's
#: Table 2 specifies the grading) scaled to the Ottawa 20-30 grading.
PRESETS = {
    "packing": {"eps1": (0.4, 1.6), "eps2": (0.4, 1.6), "aspect_y": (0.2, 1.0), "aspect_z": (0.2, 1.0),
                "eccentricity": (0.2, 0.8), "length_x": 0.1, "size": None},
    "triaxial": {"eps1": (0.4, 1.6), "eps2": (0.4, 1.6), "aspect_y": (0.2, 1.0), "aspect_z": (0.2, 1.0),
                 "eccentricity": (0.2, 0.8), "length_x": 1.0, "size": OTTAWA_20_30},
}


def _draw(rng, spec, n, name, lo=None, hi=None):
    if isinstance(spec, numbers.Real):
        v = np.full(n, float(spec))
    else:
        try:
            a, b = (float(x) for x in spec)
        except (TypeError, ValueError):
            raise TypeError(f"{name} must be a number or a (low, high) pair, got {spec!r}") from None
        if not b >= a:
            raise ValueError(f"{name}: high must be >= low, got {spec!r}")
        v = rng.uniform(a, b, n)
    if lo is not None and np.any(v <= lo) or hi is not None and np.any(v >= hi):
        raise ValueError(f"{name} must lie in the open interval ({lo}, {hi}), got {spec!r}")
    return v


def ks_distance(a, b):
    """Two-sample Kolmogorov-Smirnov statistic between the finite values of ``a`` and ``b``."""
    from scipy.stats import ks_2samp

    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return float(ks_2samp(a[np.isfinite(a)], b[np.isfinite(b)]).statistic)


def _fit_shape_covariance(g):
    """8 x 8 shape covariance of one fit-result dict (from ``covariance`` and/or ``shape_std``), or None.

    ``None`` entries (parameters the data did not determine) become ``inf`` on the diagonal, NaN elsewhere. When a
    fit has both and its ``shape_std`` differs from the square root of the covariance's diagonal (e.g. error bars
    calibrated after the fit), the standard errors of ``shape_std`` are kept and the covariance is rescaled to them
    (its correlations kept), so the library carries exactly the error bars the fit file gives.
    """
    def vec(v, what):
        if not isinstance(v, (list, tuple)) or len(v) < 8:
            raise ValueError(f"{what} must list at least 8 values (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2), "
                             f"got {v!r:.80}")
        out = [np.inf if e is None else _number(e) for e in v[:8]]
        if any(e is None for e in out):
            raise TypeError(f"{what} must hold numbers or null, got {v!r:.80}")
        return out

    cov = g.get("covariance")
    std = g.get("shape_std")
    s = None if std is None else np.abs(np.array(vec(std, "shape_std"), dtype=np.float64))
    if cov is not None:
        if not isinstance(cov, (list, tuple)) or len(cov) < 8:
            raise ValueError(f"covariance must be an 8 x 8 (or larger) matrix, got {cov!r:.80}")
        c = np.array([[np.nan if e == np.inf else e for e in vec(row, "covariance row")] for row in cov[:8]],
                     dtype=np.float64)
        d = np.diagonal(c).copy()
        if np.any(d < 0):
            raise ValueError(f"covariance has a negative variance on its diagonal: {d.tolist()}")
        d[np.isnan(d)] = np.inf
        np.fill_diagonal(c, d)
        if s is not None:
            sc = np.sqrt(np.abs(d))
            if not np.allclose(sc, s, rtol=1e-9, atol=0.0, equal_nan=True):
                with np.errstate(invalid="ignore", divide="ignore"):
                    corr = c / np.outer(sc, sc)
                    c = corr * np.outer(s, s)
                np.fill_diagonal(c, s * s)
        return c
    if s is not None:
        return np.diag(s * s)
    return None


def _reasons_text(counts):
    """``"reason a" x 3, "reason b" x 1`` (most frequent first) for messages."""
    return ", ".join(f"{k!r} x {v}" for k, v in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


def _readonly(a):
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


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

    def __init__(self, params, density=2650.0, positions=None, quaternions=None, grain_ids=None, sources=None,
                 attributes=None, metadata=None):
        try:
            arr = np.asarray(params, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"params must be an (n, 8) array of numbers (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2): "
                            f"{exc}") from None
        if arr.ndim != 2 or arr.shape[1] != 8:
            raise ValueError(f"params must have shape (n, 8) (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2), got {arr.shape}")
        _check_grain_rows(arr, grain_ids)
        P = _mass.params_array(arr) if len(arr) else np.zeros((0, 8))
        self._params = _readonly(P)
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
                raise ValueError(f"{_grain_name(bad[0], grain_ids)}: position and quaternion must be finite, got "
                                 f"{pos[bad[0]].tolist()}, {q[bad[0]].tolist()} ({bad.size} such grain(s))")
            with np.errstate(over="ignore"):
                nq = np.linalg.norm(q, axis=1)
            bad = np.flatnonzero(np.abs(nq - 1.0) > 1e-6)
            if bad.size:
                raise ValueError(f"{_grain_name(bad[0], grain_ids)}: quaternion must be a unit quaternion "
                                 f"(w, x, y, z), got {q[bad[0]].tolist()} (norm {nq[bad[0]]:.6g}; {bad.size} "
                                 f"such grain(s))")
            self._positions, self._quaternions = _readonly(pos), _readonly(q)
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
            self._attrs[str(k)] = _readonly(arr)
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
                    raise ValueError(f"{_grain_name(i, self._ids)}: mass properties overflow the float range "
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
        ref = _as_table(table)
        mine = self.descriptors(surface_area=False)
        return {c: ks_distance(mine[c], ref[c]) for c in columns if c in ref}

    # ------------------------------------------------------------------ serialisation
    def to_dict(self):
        """JSON-ready dict (floats exact through :func:`json.dumps`)."""
        d = {"format": FORMAT, "version": VERSION, "density": self._density, "n": len(self),
             "param_names": list(PARAM_NAMES), "params": self._params.tolist(),
             "grain_ids": list(self._ids), "sources": list(self._sources),
             "attributes": {k: v.tolist() for k, v in self._attrs.items()}, "metadata": self._meta}
        if self.has_poses:
            d["positions"] = self._positions.tolist()
            d["quaternions"] = self._quaternions.tolist()
        return d

    @classmethod
    def from_dict(cls, d, where=None):
        """Inverse of :meth:`to_dict`.

        Every field is checked before use: ``params`` must be a list of rows of exactly 8 numbers
        ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)`` (a short, long, ragged or non-numeric row is refused with its
        index, never reshaped), ``density`` must be present and > 0, ``n`` (when given) must equal the number of
        rows, and poses, ids, sources, attributes and metadata must have the documented types and lengths.
        ``where`` (e.g. the file name) prefixes the error messages.

        Raises
        ------
        ValueError, TypeError
            Naming the offending key, row and value.
        """
        w = f"{where}: " if where else ""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ValueError(f"{w}not a {FORMAT} document")
        _check_version(d, FORMAT, VERSION, where)
        for key in ("params", "density"):
            if key not in d:
                raise ValueError(f"{w}{FORMAT} document has no {key!r} "
                                 + ("(rows of rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)" if key == "params"
                                    else "(grain density in kg/m^3)"))
        names = d.get("param_names")
        if names is not None and (not isinstance(names, list) or names != list(PARAM_NAMES)):
            raise ValueError(f"{w}param_names must be {list(PARAM_NAMES)}, got {names!r}")
        params = _numeric_rows(d["params"], "params", 8, _ROW_LABELS, where)
        if "n" in d:
            nd = d["n"]
            if isinstance(nd, bool) or not isinstance(nd, numbers.Integral) or nd != len(params):
                raise ValueError(f"{w}the document declares n = {nd!r} grains but has {len(params)} params rows")
        density = _check_density(d["density"], where)
        n = len(params)
        pos = q = None
        if d.get("positions") is not None or d.get("quaternions") is not None:
            pos = _numeric_rows(d.get("positions"), "positions", 3, ("x", "y", "z"), where, n)
            q = _numeric_rows(d.get("quaternions"), "quaternions", 4, ("w", "x", "y", "z"), where, n)
        ids = _string_list(d.get("grain_ids"), "grain_ids", n, where)
        src = _string_list(d.get("sources"), "sources", n, where)
        attrs = d.get("attributes")
        if attrs is not None:
            if not isinstance(attrs, dict):
                raise TypeError(f"{w}attributes must be an object of name -> list of {n} numbers, got "
                                f"{type(attrs).__name__}")
            attrs = {k: _numeric_column(v, f"attribute {k!r}", n, where) for k, v in attrs.items()}
        meta = d.get("metadata")
        if meta is not None and not isinstance(meta, dict):
            raise TypeError(f"{w}metadata must be an object, got {type(meta).__name__}")
        try:
            return cls(params, density, pos, q, ids, src, attrs, meta)
        except (ValueError, TypeError) as exc:
            raise type(exc)(f"{w}{exc}") from None

    def save(self, path):
        """Save atomically as JSON (``.json``) or Parquet (``.parquet`` / ``.pq``), bit-exact."""
        path = os.fspath(path)
        ext = os.path.splitext(path)[1].lower()
        if ext == ".json":
            atomic_write_text(path, json.dumps(self.to_dict()))
        elif ext in (".parquet", ".pq"):
            self._save_parquet(path)
        else:
            raise ValueError(f"unknown library format {ext!r}: use .json or .parquet")

    @classmethod
    def load(cls, path):
        """Load a library saved by :meth:`save`, a ``morpho-fit-results`` file (:meth:`from_fit_results`) or the
        neutral ``morpho-grains`` JSON written by ``morpho export --format json`` (shapes, density, poses, ids)."""
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"library file not found: {path}")
        ext = os.path.splitext(path)[1].lower()
        if ext == ".json":
            d = _read_json(path)
            if isinstance(d, dict) and d.get("format") == "morpho-fit-results":
                return cls.from_fit_results(path)
            if isinstance(d, dict) and d.get("format") == "morpho-grains":  # export --format json
                return _from_neutral(d, path)
            if not isinstance(d, dict) or d.get("format") != FORMAT:
                fmt = d.get("format") if isinstance(d, dict) else type(d).__name__
                raise ValueError(f"{path}: not a grain library (format {fmt!r}); readable formats: {FORMAT}, "
                                 f"morpho-grains (morpho export --format json), morpho-fit-results (morpho fit)")
            return cls.from_dict(d, where=path)
        if ext in (".parquet", ".pq"):
            return cls._load_parquet(path)
        raise ValueError(f"unknown library format {ext!r}: use .json or .parquet")

    def _save_parquet(self, path):
        import pyarrow as pa
        import pyarrow.parquet as pq

        cols = {name: self._params[:, j] for j, name in enumerate(PARAM_NAMES)}
        if self.has_poses:
            for j, a in enumerate("xyz"):
                cols[f"position_{a}"] = self._positions[:, j]
            for j, a in enumerate("wxyz"):
                cols[f"quaternion_{a}"] = self._quaternions[:, j]
        cols["grain_id"] = pa.array(self._ids, type=pa.string())
        cols["source"] = pa.array(self._sources, type=pa.string())
        for k, v in self._attrs.items():
            cols[f"attr:{k}"] = v
        table = pa.table(cols)
        meta = {"format": FORMAT, "version": VERSION, "density": self._density, "metadata": self._meta,
                "has_poses": self.has_poses, "attributes": list(self._attrs)}
        table = table.replace_schema_metadata({b"morpho": json.dumps(meta).encode()})
        with atomic_path(path) as tmp:
            pq.write_table(table, tmp)

    @classmethod
    def _load_parquet(cls, path):
        """Read a library written by :meth:`_save_parquet`, checking every column it needs (ValueError/TypeError
        naming the file and the missing or mistyped column otherwise)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        try:
            t = pq.read_table(path)
        except (pa.ArrowException, ValueError, OSError) as exc:
            raise ValueError(f"{path}: not a readable Parquet file: {exc}") from None
        raw = (t.schema.metadata or {}).get(b"morpho")
        if raw is None:
            raise ValueError(f"{path}: not a {FORMAT} Parquet file (no 'morpho' schema metadata)")
        try:
            meta = json.loads(raw)
        except (ValueError, RecursionError) as exc:
            raise ValueError(f"{path}: unreadable 'morpho' schema metadata: {exc}") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise ValueError(f"{path}: not a {FORMAT} Parquet file")
        _check_version(meta, FORMAT, VERSION, path)
        if "density" not in meta:
            raise ValueError(f"{path}: the 'morpho' schema metadata has no 'density' (grain density in kg/m^3)")
        density = _check_density(meta["density"], path)
        names = set(t.column_names)

        def column(name, kind):
            if name not in names:
                raise ValueError(f"{path}: missing column {name!r} (a {FORMAT} Parquet file has the columns "
                                 f"{', '.join(PARAM_NAMES)}, grain_id, source" + (", position_x/y/z, quaternion_w/x/y/z"
                                                                                   if meta.get("has_poses") else "")
                                 + ")")
            typ = t.schema.field(name).type
            if kind == "float":
                if not (pa.types.is_floating(typ) or pa.types.is_integer(typ)):
                    raise TypeError(f"{path}: column {name!r} must be numeric, got {typ}")
                return t.column(name).to_numpy().astype(np.float64)
            if not (pa.types.is_string(typ) or pa.types.is_large_string(typ) or pa.types.is_integer(typ)):
                raise TypeError(f"{path}: column {name!r} must hold strings, got {typ}")
            vals = t.column(name).to_pylist()
            if any(v is None for v in vals):
                raise ValueError(f"{path}: column {name!r} has null entries")
            return [str(v) for v in vals]

        params = np.stack([column(n, "float") for n in PARAM_NAMES], axis=1).reshape(t.num_rows, 8)
        pos = q = None
        has_poses = meta.get("has_poses", False)
        if not isinstance(has_poses, bool):
            raise ValueError(f"{path}: 'has_poses' in the 'morpho' metadata must be true or false, got {has_poses!r}")
        if has_poses:
            pos = np.stack([column(f"position_{a}", "float") for a in "xyz"], axis=1).reshape(t.num_rows, 3)
            q = np.stack([column(f"quaternion_{a}", "float") for a in "wxyz"], axis=1).reshape(t.num_rows, 4)
        attr_names = meta.get("attributes", [])
        if not isinstance(attr_names, list) or not all(isinstance(k, str) for k in attr_names):
            raise ValueError(f"{path}: 'attributes' in the 'morpho' metadata must be a list of names, got "
                             f"{attr_names!r:.80}")
        attrs = {k: column(f"attr:{k}", "float") for k in attr_names}
        md = meta.get("metadata")
        if md is not None and not isinstance(md, dict):
            raise TypeError(f"{path}: 'metadata' in the 'morpho' metadata must be an object, got {type(md).__name__}")
        try:
            return cls(params, density, pos, q, column("grain_id", "str"), column("source", "str"), attrs, md)
        except (ValueError, TypeError) as exc:
            raise type(exc)(f"{path}: {exc}") from None

    def to_csv(self, path=None):
        """CSV with parameters, poses, mass properties (principal frame) and main descriptors, one row per grain.

        Columns: ``grain_id, source, rx_plus ... eps2, density, volume, mass, centroid_x/y/z`` (shape frame),
        ``I1, I2, I3`` (principal, ascending), ``principal_qw..qz`` (principal frame in the shape frame), pose columns
        when present, attributes, then ``equivalent_diameter, flatness, elongation, sphericity, zingg_class``.
        Returns the text when ``path`` is None.
        """
        mp = self.mass_properties()
        d = self.descriptors()
        cols = {"grain_id": np.array(self._ids), "source": np.array(self._sources)}
        for j, name in enumerate(PARAM_NAMES):
            cols[name] = self._params[:, j]
        cols["density"] = np.full(len(self), self._density)
        cols["volume"] = mp["volume"]
        cols["mass"] = mp["mass"]
        for j, a in enumerate("xyz"):
            cols[f"centroid_{a}"] = mp["centroid"][:, j]
        for j in range(3):
            cols[f"I{j + 1}"] = mp["principal_moments"][:, j]
        pq_ = self.principal_quaternions()
        for j, a in enumerate("wxyz"):
            cols[f"principal_q{a}"] = pq_[:, j]
        if self.has_poses:
            for j, a in enumerate("xyz"):
                cols[f"position_{a}"] = self._positions[:, j]
            for j, a in enumerate("wxyz"):
                cols[f"quaternion_{a}"] = self._quaternions[:, j]
        for k, v in self._attrs.items():
            cols[k] = v
        for c in ("equivalent_diameter", "flatness", "elongation", "sphericity", "zingg_class"):
            cols[c] = d[c]
        return DescriptorTable(cols).to_csv(path)

    def _need_poses(self):
        if not self.has_poses:
            raise ValueError("this library has no poses (positions/quaternions); use with_poses or with_grid_poses")

    # ------------------------------------------------------------------ generation
    @classmethod
    def from_distribution(cls, n, seed=None, density=2650.0, preset="packing", eps1=None, eps2=None, aspect_y=None,
                          aspect_z=None, eccentricity=None, length_x=None, size=None):
        """Random grains from paper Eq. 37 with uniform parameter ranges, optionally scaled to a size distribution.

        Each grain gets lengths ``lx = length_x``, ``ly = lx * aspect_y``, ``lz = lx * aspect_z``, eccentricities
        ``ex, ey, ez`` (each from ``eccentricity``) and exponents ``eps1``, ``eps2``; then, if a size is given, it is
        scaled so that its equivalent diameter is the sampled size.

        Parameters
        ----------
        n : int
        seed : int or None
        density : float
        preset : {"packing", "triaxial"} or None
            Defaults from :data:`PRESETS`; explicit arguments override them.
        eps1, eps2, aspect_y, aspect_z, eccentricity, length_x : float or (low, high)
            A number is a fixed value, a pair a uniform range.
        size : None, float, (low, high), or SieveCurve
            Equivalent diameter: none (keep ``length_x``), fixed, uniform range, or drawn from a sieve curve.
        """
        if isinstance(n, bool) or not isinstance(n, (numbers.Integral, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        if preset is not None and preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
        base = dict(PRESETS[preset]) if preset else {"eps1": (0.4, 1.6), "eps2": (0.4, 1.6), "aspect_y": (0.2, 1.0),
                                                    "aspect_z": (0.2, 1.0), "eccentricity": (0.2, 0.8),
                                                    "length_x": 1.0, "size": None}
        given = {"eps1": eps1, "eps2": eps2, "aspect_y": aspect_y, "aspect_z": aspect_z,
                 "eccentricity": eccentricity, "length_x": length_x, "size": size}
        opts = {k: (v if v is not None else base[k]) for k, v in given.items()}
        rng = np.random.default_rng(seed)
        e1 = _draw(rng, opts["eps1"], n, "eps1", 0.0, 2.0)
        e2 = _draw(rng, opts["eps2"], n, "eps2", 0.0, 2.0)
        lx = _draw(rng, opts["length_x"], n, "length_x", 0.0)
        ly = lx * _draw(rng, opts["aspect_y"], n, "aspect_y", 0.0)
        lz = lx * _draw(rng, opts["aspect_z"], n, "aspect_z", 0.0)
        ecc = np.stack([_draw(rng, opts["eccentricity"], n, "eccentricity", 0.0, 1.0) for _ in range(3)], axis=1)
        L = np.stack([lx, ly, lz], axis=1)
        radii = np.stack([L * ecc, L * (1.0 - ecc)], axis=2).reshape(n, 6)
        P = np.column_stack([radii, e1, e2])
        sz = opts["size"]
        if sz is not None:
            if isinstance(sz, SieveCurve):
                d = sz.sample(n, rng)
            else:
                d = _draw(rng, sz, n, "size", 0.0)
            deq = equivalent_diameter(_mass.moment(P, 0, 0, 0))
            P[:, :6] *= (d / deq)[:, None]
        meta = {"generator": "from_distribution", "seed": seed, "preset": preset,
                "options": {k: (v.to_dict() if isinstance(v, SieveCurve) else v) for k, v in opts.items()}}
        return cls(P, density, sources=["from_distribution"] * n, metadata=meta)

    @classmethod
    def from_fit_results(cls, path_or_list, density=2650.0, include_unconverged=False):
        """Library from the fitting engineer's ``morpho-fit-results`` JSON (a path, the parsed dict, or a list).

        Each grain's world *geometric* centre ``center`` and shape-frame quaternion become a pose: the mass centre
        is ``center + R(q) centroid``. Unconverged fits are skipped unless ``include_unconverged``. The fit ``rms``
        and ``converged`` flags are kept as attributes; so are, when the fits have them, the standard errors of the
        shape parameters (``shape_std_<param>`` attributes, :attr:`shape_std`) and of ``flatness``,
        ``elongation`` and ``sphericity`` propagated from each fit's full 8 x 8 shape covariance
        (``flatness_std``, ``elongation_std``, ``sphericity_std``; also columns of :meth:`descriptors`).
        """
        data = path_or_list
        src_name = ""
        if isinstance(data, (str, os.PathLike)):
            src_name = os.fspath(data)
            if not os.path.isfile(src_name):
                raise FileNotFoundError(f"fit results not found: {src_name}")
            data = _read_json(src_name)
        w = f"{src_name}: " if src_name else ""
        top = {}
        if isinstance(data, dict):
            if data.get("format") not in (None, "morpho-fit-results"):
                raise ValueError(f"{w}not a morpho-fit-results document: format={data.get('format')!r}")
            grains = data.get("grains")
            if grains is None:
                raise ValueError(f"{w}fit results have no 'grains' list")
            if not isinstance(grains, list):
                raise TypeError(f"{w}fit results 'grains' must be a list, got {type(grains).__name__}")
            top = data
        elif isinstance(data, (list, tuple)):
            grains = data
        else:
            raise TypeError(f"expected a path, a fit-results dict or a list of grain dicts, got {type(data).__name__}")
        density = _check_density(density, src_name or None)
        params, centers, quats, ids, sources, rms, conv, covs = [], [], [], [], [], [], [], []
        skipped = {}
        for k, g in enumerate(grains):
            if not isinstance(g, dict) or "shape" not in g:
                raise ValueError(f"{w}grain entry {k} has no 'shape'")
            c = g.get("converged", True)
            if isinstance(c, numbers.Integral) and not isinstance(c, bool) and c in (0, 1):
                c = bool(c)
            if not isinstance(c, (bool, np.bool_)):
                raise TypeError(f"{w}grain entry {k}: 'converged' must be true or false, got {c!r:.60}")
            if not c and not include_unconverged:
                why = g.get("termination") or "no termination reason recorded"
                skipped[str(why)] = skipped.get(str(why), 0) + 1
                continue
            try:
                s = PolySuperellipsoid.from_dict(g["shape"])
                rms_k = g.get("rms")
                rms_k = np.nan if rms_k is None else _number(rms_k)
                if rms_k is None:
                    raise TypeError(f"'rms' must be a number or null, got {g.get('rms')!r:.60}")
                covs.append(_fit_shape_covariance(g))
            except (ValueError, TypeError) as exc:
                raise type(exc)(f"{w}grain entry {k}: {exc}") from None
            params.append(s.params)
            centers.append(g.get("center"))
            quats.append(g.get("quaternion"))
            ids.append(str(g.get("grain_id", k)))
            sources.append(str(g.get("source", src_name)))
            rms.append(rms_k)
            conv.append(1.0 if c else 0.0)
        n_skipped = sum(skipped.values())
        if not params:
            raise ValueError(f"{w}no usable grains in the fit results ({len(grains)} entries, {n_skipped} not "
                             f"converged and skipped" + (f": {_reasons_text(skipped)})" if skipped else ")")
                             + ("; include them with include_unconverged=True (morpho library "
                                "--keep-unconverged)" if skipped else ""))
        P = np.array(params)
        pos = q = None
        if all(c is not None for c in centers) and all(x is not None for x in quats):
            ctr = _numeric_rows(centers, "center", 3, ("x", "y", "z"), src_name or None)
            q = _numeric_rows(quats, "quaternion", 4, ("w", "x", "y", "z"), src_name or None)
            nq = np.linalg.norm(q, axis=1, keepdims=True)
            bad = np.flatnonzero(~(np.isfinite(nq[:, 0]) & (nq[:, 0] > 0)))
            if bad.size:
                raise ValueError(f"{w}{_grain_name(bad[0], ids)}: quaternion {q[bad[0]].tolist()} cannot be "
                                 f"normalised")
            q = q / nq
            _check_grain_rows(P, ids)
            cen = _mass.mass_properties_batch(P, density)["centroid"]
            pos = ctr + np.einsum("nij,nj->ni", quaternion_to_matrix(q), cen)
        meta = {"generator": "from_fit_results", "source": src_name, "n_fits": len(grains),
                "skipped_unconverged": n_skipped, "skipped_unconverged_reasons": skipped,
                "include_unconverged": bool(include_unconverged),
                "n_unconverged_kept": int(len(conv) - sum(conv))}
        for key in ("uncertainty", "uncertainty_method", "units", "voxel_size"):
            if key in top and top[key] is not None:
                meta[f"fits_{key}"] = top[key]
        if n_skipped:
            logger.warning("from_fit_results: %d of %d fits not converged and skipped (%s); include them with "
                           "include_unconverged=True (morpho library --keep-unconverged)", n_skipped, len(grains),
                           _reasons_text(skipped))
        attrs = {"rms": rms, "converged": conv}
        if any(c is not None for c in covs):
            cov = np.array([np.full((8, 8), np.nan) if c is None else c for c in covs])
            std = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
            for j, name in enumerate(PARAM_NAMES):
                attrs[f"shape_std_{name}"] = std[:, j]
            attrs.update(pse_descriptor_std(P, cov, density))
            meta["n_with_shape_std"] = int(sum(c is not None for c in covs))
        try:
            return cls(P, density, pos, q, ids, sources, attrs, meta)
        except (ValueError, TypeError) as exc:
            raise type(exc)(f"{w}{exc}") from None

    def resample_fitted(self, n, seed=None, canonicalize=True):
        """New grains drawn from the joint distribution of this library's parameters (correlations kept).

        A Gaussian copula in transformed space (log radii, logit(eps / 2)): each marginal is the empirical quantile
        function (linear between order statistics), and the dependence is the correlation matrix of the normal
        scores. With ``canonicalize`` the fitted grains are first brought to a canonical orientation (x and y
        swapped so that lx >= ly, each axis mirrored so that r+ >= r-), so that symmetric duplicates of the same
        solid do not blur the correlations.

        Parameters
        ----------
        n : int
        seed : int or None

        Returns
        -------
        GrainLibrary
            Without poses.
        """
        from scipy.special import logit, expit
        from scipy.stats import norm

        if len(self) < 3:
            raise ValueError(f"need at least 3 grains to resample a joint distribution, have {len(self)}")
        if isinstance(n, bool) or not isinstance(n, (numbers.Integral, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        P = np.array(self._params)
        if canonicalize:
            P = _canonicalize(P)
        X = np.column_stack([np.log(P[:, :6]), logit(P[:, 6:] / 2.0)])
        m = len(X)
        ranks = np.argsort(np.argsort(X, axis=0), axis=0)
        scores = norm.ppf((ranks + 0.5) / m)
        C = np.corrcoef(scores, rowvar=False)
        C = np.nan_to_num(C, nan=0.0)
        np.fill_diagonal(C, 1.0)
        w, V = np.linalg.eigh(C)
        Cp = (V * np.clip(w, 1e-9, None)) @ V.T
        rng = np.random.default_rng(seed)
        Z = rng.multivariate_normal(np.zeros(8), Cp, size=int(n), method="cholesky")
        U = norm.cdf(Z)
        srt = np.sort(X, axis=0)
        grid = (np.arange(m) + 0.5) / m
        Y = np.column_stack([np.interp(U[:, j], grid, srt[:, j]) for j in range(8)])
        out = np.column_stack([np.exp(Y[:, :6]), 2.0 * expit(Y[:, 6:])])
        out[:, 6:] = np.clip(out[:, 6:], 1e-6, 2.0 - 1e-6)
        meta = {"generator": "resample_fitted", "seed": seed, "n_fitted": m, "method": "gaussian-copula",
                "canonicalize": bool(canonicalize), "parent": self._meta}
        return GrainLibrary(out, self._density, sources=["resample_fitted"] * int(n), metadata=meta)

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
        if isinstance(n, bool) or not isinstance(n, (numbers.Integral, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        ref = _as_table(table, units)
        for c in ("flatness", "elongation", "equivalent_diameter"):
            if c not in ref:
                raise ValueError(f"descriptor table lacks the column {c!r}")
        F = np.asarray(ref["flatness"], float)
        E = np.asarray(ref["elongation"], float)
        D = np.asarray(ref["equivalent_diameter"], float)
        ok = np.isfinite(F) & np.isfinite(E) & np.isfinite(D) & (F > 0) & (F <= 1) & (E > 0) & (E <= 1) & (D > 0)
        n_rows, n_ok = len(F), int(ok.sum())
        if n_ok < n_rows:
            logger.warning("match_descriptors: %d of %d table rows dropped (flatness or elongation missing or "
                           "outside (0, 1], or no diameter > 0); %d used", n_rows - n_ok, n_rows, n_ok)
        if n_ok < 2:
            raise ValueError(f"descriptor table has {n_ok} valid row(s) of {n_rows} ({n_rows - n_ok} dropped: "
                             f"flatness, elongation must be in (0, 1] and the diameter > 0); at least 2 are needed")
        rng = np.random.default_rng(seed)
        rows = rng.choice(np.flatnonzero(ok), size=int(n), replace=True)
        Ft, Et, Dt = F[rows], E[rows], D[rows]
        e1 = _draw(rng, eps1, n, "eps1", 0.0, 2.0)
        e2 = _draw(rng, eps2, n, "eps2", 0.0, 2.0)
        ecc = np.stack([_draw(rng, eccentricity, n, "eccentricity", 0.0, 1.0) for _ in range(3)], axis=1)
        perm = np.argsort(rng.random((n, 3)), axis=1)  # perm[i, k] = shape axis of the k-th longest length
        target = np.column_stack([np.ones(n), Et, Et * Ft])  # L, I, S (relative)
        lengths = np.empty((n, 3))
        np.put_along_axis(lengths, perm, target, axis=1)
        rows_i = np.arange(n)

        def build(lens):
            r = np.stack([lens * ecc, lens * (1.0 - ecc)], axis=2).reshape(n, 6)
            return np.column_stack([r, e1, e2])

        def ratios(P):
            mp = _mass.mass_properties_batch(P, 1.0)
            inertia = mp["inertia"]
            sec = 0.5 * np.trace(inertia, axis1=1, axis2=2)[:, None, None] * np.eye(3) - inertia
            axis_len = 2.0 * np.sqrt(5.0 * np.clip(np.diagonal(sec, axis1=1, axis2=2), 1e-300, None)
                                     / mp["volume"][:, None])
            dims = inertia_equivalent_dimensions(mp["principal_moments"], mp["volume"])
            return axis_len, dims[:, 1] / dims[:, 0], dims[:, 2] / dims[:, 1]

        # fixed point on the axis-wise equivalent lengths 2 sqrt(5 S_kk / V) (S = second moments about the
        # centroid); they equal the inertia-equivalent dimensions when the principal axes are the shape axes and
        # differ only by the small tilt that asymmetric radii cause
        err = np.inf
        it = 0
        for it in range(int(max_iter)):
            axis_len, Ea, Fa = ratios(build(lengths))
            err = float(max(np.max(np.abs(Ea / Et - 1)), np.max(np.abs(Fa / Ft - 1))))
            if err < tol:
                break
            want = np.empty((n, 3))
            np.put_along_axis(want, perm, target, axis=1)
            got = axis_len / np.take_along_axis(axis_len, perm[:, :1], axis=1)
            lengths = lengths * (want / got)
            lengths /= np.take_along_axis(lengths, perm[:, :1], axis=1)
        # polish on the principal (sorted) dimensions themselves, grain by grain, keeping only improving steps
        _, Ea, Fa = ratios(build(lengths))
        e_cur = np.maximum(np.abs(Ea / Et - 1), np.abs(Fa / Ft - 1))
        for _ in range(int(max_iter)):
            if e_cur.max() < tol:
                break
            axis_len, Ea, Fa = ratios(build(lengths))
            order = np.argsort(-axis_len, axis=1)
            trial = lengths.copy()
            trial[rows_i, order[:, 1]] *= Et / Ea
            trial[rows_i, order[:, 2]] *= (Et * Ft) / (Ea * Fa)
            trial = np.where(np.isfinite(trial) & (trial > 0), trial, lengths)
            _, Eb, Fb = ratios(build(trial))
            e_new = np.maximum(np.abs(Eb / Et - 1), np.abs(Fb / Ft - 1))
            better = e_new < e_cur
            if not better.any():
                break
            lengths[better] = trial[better]
            e_cur = np.where(better, e_new, e_cur)
        err = float(e_cur.max())
        logger.info("match_descriptors: shape iteration stopped after %d steps, max relative error %.2e", it + 1, err)
        P = build(lengths)
        deq = equivalent_diameter(_mass.moment(P, 0, 0, 0))
        P[:, :6] *= (Dt / deq)[:, None]
        src = ref.source if hasattr(ref, "source") else (os.fspath(table) if isinstance(table, (str, os.PathLike))
                                                            else "table")
        lib = cls(P, density, sources=[f"match:{os.path.basename(str(src))}"] * int(n),
                  attributes={"table_row": rows.astype(float)},
                  metadata={"generator": "match_descriptors", "seed": seed, "table": str(src),
                            "n_table_rows": n_ok, "n_table_rows_dropped": n_rows - n_ok, "eps1": eps1, "eps2": eps2, "eccentricity": eccentricity,
                            "shape_iterations": it + 1, "shape_max_relative_error": err})
        ks = lib.ks_distances(ref)
        lib._meta["ks_distances"] = ks
        logger.info("match_descriptors: KS distances %s", ks)
        return lib


_ROW_LABELS = ("rx+", "rx-", "ry+", "ry-", "rz+", "rz-", "eps1", "eps2")


def _check_version(d, fmt, newest, where=None):
    """Refuse a missing-typed or newer ``version`` of a ``fmt`` document."""
    w = f"{where}: " if where else ""
    v = d.get("version", 0)
    if isinstance(v, bool) or not isinstance(v, numbers.Integral):
        raise ValueError(f"{w}{fmt} version must be an integer, got {v!r}")
    if v > newest:
        raise ValueError(f"{w}{fmt} version {v} is newer than this reader ({newest})")


def _check_density(value, where=None):
    """The grain density of a file as a float > 0 (ValueError/TypeError naming the file otherwise)."""
    try:
        return check_positive(value, "density (kg/m^3)")
    except (ValueError, TypeError) as exc:
        raise type(exc)(f"{where}: {exc}" if where else str(exc)) from None


def _number(v):
    """``v`` as a float if it is a real number (not a bool or a string), else None."""
    if isinstance(v, bool) or not isinstance(v, (numbers.Real, np.floating, np.integer)):
        return None
    try:
        return float(v)
    except OverflowError:
        return float("inf") if v > 0 else float("-inf")


def _numeric_rows(rows, name, width, labels, where=None, n=None):
    """A list of rows of ``width`` numbers as an ``(m, width)`` float64 array, or a clear error.

    A row with another number of values is refused (never reshaped), so are non-numeric entries (strings,
    booleans, null) and, with ``n``, a number of rows other than ``n``. NaN/inf pass here (the caller's range
    checks name them).

    Raises
    ------
    TypeError, ValueError
        Naming ``where``, ``name``, the row index and the expected values ``labels``.
    """
    w = f"{where}: " if where else ""
    expect = f"{width} values ({', '.join(labels)})"
    if isinstance(rows, np.ndarray):
        rows = rows.tolist()
    if not isinstance(rows, (list, tuple)):
        raise TypeError(f"{w}{name} must be a list of rows of {expect}, got {type(rows).__name__}")
    if n is not None and len(rows) != n:
        raise ValueError(f"{w}{name} has {len(rows)} rows, expected {n} (one per grain)")
    try:  # fast path: a clean numeric table (numpy would turn a true/false among numbers into 1.0/0.0)
        arr = np.array(rows)
        if len(rows) == 0 or (arr.ndim == 2 and arr.shape[1] == width and arr.dtype.kind in "fiu"
                              and not any(type(v) is bool for r in rows for v in r)):
            return np.asarray(arr, dtype=np.float64).reshape(len(rows), width)
    except (ValueError, TypeError, OverflowError):
        pass
    out = np.empty((len(rows), width))
    for i, r in enumerate(rows):
        if isinstance(r, np.ndarray):
            r = r.tolist()
        if not isinstance(r, (list, tuple)):
            raise TypeError(f"{w}{name} row {i} must be a list of {expect}, got {type(r).__name__} {r!r:.60}")
        if len(r) != width:
            raise ValueError(f"{w}{name} row {i} has {len(r)} value(s), expected {expect}")
        for j, v in enumerate(r):
            f = _number(v)
            if f is None:
                raise TypeError(f"{w}{name} row {i}: {labels[j]} must be a number, got {v!r:.60}")
            out[i, j] = f
    return out


def _numeric_column(values, name, n, where=None):
    """A list of ``n`` numbers (null = NaN) as an ``(n,)`` float64 array, or a clear error."""
    w = f"{where}: " if where else ""
    if isinstance(values, np.ndarray):
        values = values.tolist()
    if not isinstance(values, (list, tuple)):
        raise TypeError(f"{w}{name} must be a list of {n} numbers, got {type(values).__name__}")
    if len(values) != n:
        raise ValueError(f"{w}{name} has {len(values)} values, expected {n} (one per grain)")
    out = np.empty(n)
    for i, v in enumerate(values):
        f = np.nan if v is None else _number(v)
        if f is None:
            raise TypeError(f"{w}{name}[{i}] must be a number or null, got {v!r:.60}")
        out[i] = f
    return out


def _string_list(values, name, n, where=None):
    """``None`` or a list of ``n`` strings (integers are accepted as ids), or a clear error."""
    if values is None:
        return None
    w = f"{where}: " if where else ""
    if not isinstance(values, (list, tuple)):
        raise TypeError(f"{w}{name} must be a list of {n} strings, got {type(values).__name__}")
    if len(values) != n:
        raise ValueError(f"{w}{name} has {len(values)} entries, expected {n} (one per grain)")
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, (str, numbers.Integral)):
            raise TypeError(f"{w}{name}[{i}] must be a string, got {v!r:.60}")
    return [str(v) for v in values]


def _grain_name(i, grain_ids):
    """``grain <index> (id <id>)`` for error messages."""
    i = int(i)
    try:
        gid = None if grain_ids is None else list(grain_ids)[i]
    except (IndexError, TypeError):
        gid = None
    return f"grain {i} (id {str(i) if gid is None else str(gid)!r})"


def _check_grain_rows(arr, grain_ids):
    """Raise a ValueError naming the first grain (index and id) whose parameters are invalid."""
    if arr.ndim != 2 or arr.shape[1] != 8 or not len(arr):
        return
    names = ("rx+", "rx-", "ry+", "ry-", "rz+", "rz-", "eps1", "eps2")
    finite = np.isfinite(arr)
    bad_r = finite[:, :6] & (arr[:, :6] <= 0)
    bad_e = finite[:, 6:] & ((arr[:, 6:] <= 0) | (arr[:, 6:] >= 2))
    bad = ~finite.all(axis=1) | bad_r.any(axis=1) | bad_e.any(axis=1)
    if not bad.any():
        return
    rows = np.flatnonzero(bad)
    i = int(rows[0])
    if not finite[i].all():
        why = "NaN or infinite " + ", ".join(n for n, ok in zip(names, finite[i]) if not ok)
    elif bad_r[i].any():
        why = "radii must be > 0, got " + ", ".join(f"{n}={float(arr[i, k])!r}" for k, n in enumerate(names[:6])
                                                    if bad_r[i, k])
    else:
        why = "eps1 and eps2 must lie in the open interval (0, 2), got " + ", ".join(
            f"{n}={float(arr[i, 6 + k])!r}" for k, n in enumerate(names[6:]) if bad_e[i, k])
    raise ValueError(f"{_grain_name(i, grain_ids)}: {why}" + (f" ({len(rows)} invalid grains in all)"
                                                               if len(rows) > 1 else ""))


def _read_json(path):
    """Parse a JSON file; undecodable bytes, bad syntax or absurd nesting are a ValueError naming the file."""
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8 JSON text ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: invalid JSON: {exc}") from None
    except RecursionError:
        raise ValueError(f"{path}: invalid JSON: nested too deeply") from None


def _from_neutral(d, path):
    """A library from the neutral ``morpho-grains`` JSON of :func:`morpho.export.export_json`."""
    _check_version(d, "morpho-grains", 1, path)
    rows = d.get("grains")
    if not isinstance(rows, list) or not rows:
        raise ValueError(f"{path}: morpho-grains document without grains")
    params, dens = [], set()
    for k, r in enumerate(rows):
        try:
            sh = r["shape"]
            radii = sh["radii"]
            if not isinstance(radii, list):
                raise TypeError(f"radii must be a list of 6 numbers, got {type(radii).__name__}")
            params.append(list(radii) + [sh["eps1"], sh["eps2"]])
            dens.add(_check_density(r["density"]))
        except KeyError as exc:
            raise ValueError(f"{path}: morpho-grains grain {k} has no {exc}") from None
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{path}: morpho-grains grain {k}: {exc}") from None
    params = _numeric_rows(params, "grain shapes", 8, _ROW_LABELS, path)
    if len(dens) != 1:
        raise ValueError(f"{path}: morpho-grains grains have different densities {sorted(dens)}")
    posed = ["mass_centre" in r and "quaternion" in r for r in rows]
    if any(posed) and not all(posed):
        raise ValueError(f"{path}: some morpho-grains grains have a pose and others not")
    pos = q = None
    if all(posed):
        pos = _numeric_rows([r["mass_centre"] for r in rows], "mass_centre", 3, ("x", "y", "z"), path)
        q = _numeric_rows([r["quaternion"] for r in rows], "quaternion", 4, ("w", "x", "y", "z"), path)
    ids = _string_list([r.get("grain_id", str(k)) for k, r in enumerate(rows)], "grain_id", len(rows), path)
    try:
        return GrainLibrary(params, dens.pop(), pos, q, ids,
                            metadata={"generator": "morpho-grains", "source": os.fspath(path)})
    except (ValueError, TypeError) as exc:
        raise type(exc)(f"{path}: {exc}") from None


def _as_table(table, units=None):
    if isinstance(table, (str, os.PathLike)):
        t = read_sand_atlas_csv(table, units=units)
        return t
    if isinstance(table, DescriptorTable):
        return table
    if isinstance(table, dict):
        return DescriptorTable({k: np.asarray(v) for k, v in table.items()})
    raise TypeError(f"table must be a CSV path, a DescriptorTable or a dict of columns, got {type(table).__name__}")


def _canonicalize(P):
    """Swap x/y so that lx >= ly and mirror each axis so that r+ >= r- (same solid up to a rotation/mirror)."""
    P = np.array(P, dtype=np.float64)
    swap = (P[:, 0] + P[:, 1]) < (P[:, 2] + P[:, 3])
    P[swap, 0:4] = P[swap][:, [2, 3, 0, 1]]
    for a in range(3):
        flip = P[:, 2 * a] < P[:, 2 * a + 1]
        P[flip, 2 * a], P[flip, 2 * a + 1] = P[flip, 2 * a + 1].copy(), P[flip, 2 * a].copy()
    return P
