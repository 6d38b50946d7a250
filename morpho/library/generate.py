"""Grain libraries generated from parameter distributions: sieve curves, the paper's presets, paper Eq. 37.

:meth:`morpho.library.GrainLibrary.from_distribution` is :func:`from_distribution` (bound as a class method).
"""
import numbers
from dataclasses import dataclass

import numpy as np

from .. import mass as _mass
from ..descriptors import equivalent_diameter

__all__ = ["SieveCurve", "OTTAWA_20_30", "PRESETS", "draw_spec", "from_distribution"]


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


def draw_spec(rng, spec, n, name, lo=None, hi=None):
    """``n`` values of ``spec`` (a number: fixed; a ``(low, high)`` pair: uniform with ``rng``), each checked to lie
    in the open interval ``(lo, hi)`` (a bound of None is not checked)."""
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
    e1 = draw_spec(rng, opts["eps1"], n, "eps1", 0.0, 2.0)
    e2 = draw_spec(rng, opts["eps2"], n, "eps2", 0.0, 2.0)
    lx = draw_spec(rng, opts["length_x"], n, "length_x", 0.0)
    ly = lx * draw_spec(rng, opts["aspect_y"], n, "aspect_y", 0.0)
    lz = lx * draw_spec(rng, opts["aspect_z"], n, "aspect_z", 0.0)
    ecc = np.stack([draw_spec(rng, opts["eccentricity"], n, "eccentricity", 0.0, 1.0) for _ in range(3)], axis=1)
    L = np.stack([lx, ly, lz], axis=1)
    radii = np.stack([L * ecc, L * (1.0 - ecc)], axis=2).reshape(n, 6)
    P = np.column_stack([radii, e1, e2])
    sz = opts["size"]
    if sz is not None:
        if isinstance(sz, SieveCurve):
            d = sz.sample(n, rng)
        else:
            d = draw_spec(rng, sz, n, "size", 0.0)
        deq = equivalent_diameter(_mass.moment(P, 0, 0, 0))
        P[:, :6] *= (d / deq)[:, None]
    meta = {"generator": "from_distribution", "seed": seed, "preset": preset,
            "options": {k: (v.to_dict() if isinstance(v, SieveCurve) else v) for k, v in opts.items()}}
    return cls(P, density, sources=["from_distribution"] * n, metadata=meta)
