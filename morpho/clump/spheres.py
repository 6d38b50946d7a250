"""The result of every clump method: :class:`SphereClump`, spheres in the shape's geometric frame."""
from dataclasses import dataclass

import numpy as np

__all__ = ["SphereClump"]


@dataclass(frozen=True)
class SphereClump:
    """Spheres approximating a grain.

    Attributes
    ----------
    centers : (k, 3) float
        Sphere centres in the shape's geometric frame.
    radii : (k,) float
    """

    centers: np.ndarray
    radii: np.ndarray

    def __post_init__(self):
        c = np.asarray(self.centers, dtype=np.float64).reshape(-1, 3)
        r = np.asarray(self.radii, dtype=np.float64).reshape(-1)
        if len(c) != len(r) or len(r) == 0:
            raise ValueError("a clump needs k >= 1 centres (k, 3) and k radii")
        if np.any(r <= 0) or not np.all(np.isfinite(c)):
            raise ValueError("clump radii must be > 0 and centres finite")
        object.__setattr__(self, "centers", c)
        object.__setattr__(self, "radii", r)

    def __len__(self):
        return len(self.radii)

    def contains(self, points):
        """(n,) bool: points inside at least one sphere."""
        p = np.asarray(points, dtype=np.float64)
        inside = np.zeros(len(p), dtype=bool)
        for c, r in zip(self.centers, self.radii):
            d = p - c
            inside |= np.einsum("ij,ij->i", d, d) <= r * r
        return inside

    def transformed(self, rotation, translation):
        """Clump with centres ``rotation @ c + translation`` (radii unchanged)."""
        R = np.asarray(rotation, dtype=np.float64)
        t = np.asarray(translation, dtype=np.float64)
        return SphereClump(self.centers @ R.T + t, self.radii.copy())

    def in_principal_frame(self, centroid, rotation):
        """Centres relative to the mass centre, in principal axes: ``R_p^T (c - centroid)``.

        Parameters
        ----------
        centroid : (3,) float
            Mass centre in the shape frame.
        rotation : (3, 3) float
            Principal -> shape rotation (columns are principal axes), as in :mod:`morpho.mass`.
        """
        R = np.asarray(rotation, dtype=np.float64)
        return SphereClump((self.centers - np.asarray(centroid, dtype=np.float64)) @ R, self.radii.copy())

    @property
    def sum_of_sphere_volumes(self):
        """float: sum of the sphere volumes (counts overlaps several times, as some DEM codes do)."""
        return float(np.sum(4.0 / 3.0 * np.pi * self.radii ** 3))

    def to_dict(self):
        return {"centers": self.centers.tolist(), "radii": self.radii.tolist()}
