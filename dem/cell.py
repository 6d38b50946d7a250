"""Periodic cell of the DEM engine: :class:`PeriodicCell`, and the NumPy reference of what ``dem/_cell.pxi`` computes.

Formulation (YADE's ``Cell`` with ``homoDeform = 2``, the default there)
------------------------------------------------------------------------
The cell is the parallelepiped ``{o + h s : s in [0, 1)^3}``: ``h`` (3, 3) has the cell vectors as its **columns**
(YADE's ``hSize``), ``o`` is the origin. Space is tiled by the images ``x + h n`` (n integer). The cell deforms
homogeneously with the velocity gradient ``L`` (YADE's ``velGrad``): the mean (affine) velocity field is
``u(x) = L (x - o)``, so two images of a particle differ in velocity by ``L h n``.

* **Velocities** are the particles' total (lab-frame) velocities ``v``; the fluctuation is ``v - L (x - o)``. A
  pair (i, j) interacts through the image ``x_j + h n`` of j whose velocity is ``v_j + L h n``: this is the partner
  position and velocity of the contact (normal, tangential spring, dashpots), and the force on the image is the
  force on j (momentum is conserved exactly: equal and opposite forces).
* **Integration** (one step of length dt, after the velocity-Verlet drift ``x += v dt``): the cell
  ``h <- (I + dt L) h`` (YADE: ``hSize += dt velGrad hSize``), and every velocity gets the affine increment
  ``v <- v + dt L v`` (YADE adds ``velGrad v`` to the acceleration). A force-free particle on the affine field,
  ``v = L (x - o)``, then stays on it exactly: ``x_n - o = (I + dt L)^n (x_0 - o)`` in step with
  ``h_n = (I + dt L)^n h_0``, so its reduced coordinates ``h^-1 (x - o)`` do not change (to rounding).
  Changing ``L`` (:meth:`dem.Simulation.set_velocity_gradient`) adds ``(L_new - L_old)(x - o)`` to the velocities
  (YADE's velocity jump), so that the fluctuations are unchanged.
* **Wrapping**: at each rebuild of the candidate list every mass centre is wrapped into the cell
  (``x -= h n``, ``n = floor(h^-1 (x - o))``) and its velocity becomes that of the image, ``v -= L h n``. Between
  rebuilds a particle may leave the cell by less than the Verlet skin; :attr:`dem.Simulation.positions` reports
  wrapped positions. The contact list stays keyed by (i, j): wrapping changes the image offset of a pair, not the
  pair, so its history (tangential spring, rolling spring, curvature radius) is carried.
* **Minimum image**: the candidate search keeps, per pair, the one image closer than ``r_i + r_j + skin``. It is
  unique, and it is the image of ``n = -round(h^-1 (x_j - x_i))``, when every perpendicular width of the cell
  exceeds ``2 (2 r_max + skin)``; a thinner cell is refused with a ValueError (at construction and at every list
  rebuild of a deforming cell).
* **Rebuild trigger**: the list is rebuilt when ``2 max|x - x_ref| + sum_a |(h - h_ref) e_a| > skin`` (the images
  move with the cell). The proofs reused across steps (``reuse``) stay on while ``L != 0``: an image pair's motion
  bound adds ``sum_a |n_a| c_a``, ``c_a`` the sum over the steps since the list build of the length of column ``a``
  of the cell's change ``dh`` (>= ``|(h - h_ref) n|``).
* **Order of a step with a compiled cell updater** (YADE's: ``PeriTriaxController`` after the interaction loop):
  the updater reads the stress of the last force evaluation and sets ``L`` with the velocity jump; the forces are
  not evaluated again before the kick (a second evaluation would give every tangential spring a second increment
  in the same step); the next evaluation, at the end of the step, sees the new velocities.

Walls cannot be combined with a periodic cell (ValueError).
"""
import logging
import math

import numpy as np

__all__ = ["PeriodicCell", "perpendicular_widths", "wrap_positions", "minimum_image", "affine_step",
           "check_cell", "minimum_image_width", "brute_force_candidates", "as_matrix"]

logger = logging.getLogger(__name__)


def as_matrix(a, name):
    """``a`` as a finite (3, 3) float array (TypeError / ValueError naming ``name`` otherwise)."""
    try:
        m = np.array(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a (3, 3) array of numbers") from None
    if m.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be finite, got {m.tolist()}")
    return m


def _vector(a, name):
    try:
        v = np.array(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a (3,) array of numbers") from None
    if v.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v.tolist()}")
    return v


def perpendicular_widths(h):
    """Perpendicular widths of a cell.

    Parameters
    ----------
    h : (3, 3) float
        Cell matrix, cell vectors as columns.

    Returns
    -------
    (3,) float
        Width ``w_a``: distance between the two faces spanned by the other two cell vectors, ``V / |b x c|`` etc.,
        equal to ``1 / |row a of h^-1|``.
    """
    h = np.asarray(h, dtype=np.float64)
    vol = abs(np.linalg.det(h))
    a, b, c = h[:, 0], h[:, 1], h[:, 2]
    return np.array([vol / np.linalg.norm(np.cross(b, c)), vol / np.linalg.norm(np.cross(c, a)),
                     vol / np.linalg.norm(np.cross(a, b))])


def wrap_positions(x, h, origin):
    """Positions wrapped into the cell.

    Parameters
    ----------
    x : (N, 3) float
    h : (3, 3) float
        Cell matrix (columns = cell vectors).
    origin : (3,) float

    Returns
    -------
    xw : (N, 3) float
        ``x - h n``, reduced coordinates in [0, 1) (to rounding).
    n : (N, 3) int
        ``floor(h^-1 (x - origin))``.
    """
    x = np.asarray(x, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    red = np.linalg.solve(h, (x - origin).T).T
    n = np.floor(red).astype(np.int64)
    return x - n @ h.T, n


def minimum_image(d, h):
    """Minimum-image separation in reduced coordinates.

    Parameters
    ----------
    d : (..., 3) float
        Separations ``x_j - x_i``.
    h : (3, 3) float

    Returns
    -------
    dmin : (..., 3) float
        ``d + h n`` with ``n = -round(h^-1 d)`` (the nearest image whenever it is closer than half the smallest
        perpendicular width).
    n : (..., 3) int
    """
    d = np.asarray(d, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    red = d @ np.linalg.inv(h).T
    n = -np.floor(red + 0.5).astype(np.int64)
    return d + n @ h.T, n


def affine_step(h, velocity_gradient, dt):
    """One step of the homogeneous cell deformation: ``(I + dt L) h`` (the engine's explicit update)."""
    h = np.asarray(h, dtype=np.float64)
    L = np.asarray(velocity_gradient, dtype=np.float64)
    return h + dt * (L @ h)


def minimum_image_width(rmax, skin):
    """The width every perpendicular width of a periodic cell must exceed: ``2 (2 rmax + skin)`` (minimum image:
    each pair has at most one image within the interaction range)."""
    return 2.0 * (2.0 * float(rmax) + float(skin))


def check_cell(h, rmax, skin):
    """Raise ValueError unless every perpendicular width exceeds :func:`minimum_image_width`."""
    w = perpendicular_widths(h)
    need = minimum_image_width(rmax, skin)
    if not np.all(w > need):
        a = int(np.argmin(w))
        raise ValueError(f"the periodic cell is too thin: perpendicular width {w[a]:.6g} m along cell vector {a} "
                         f"must exceed 2 x (2 x largest bounding radius + skin) = {need:.6g} m (minimum image)")


def brute_force_candidates(x, rad, skin, h, origin):
    """Every (i, j, image) with ``|x_j + h n - x_i| < r_i + r_j + skin`` over all images n of the wrapped positions
    (O(N^2 27), the oracle of the compiled periodic search).

    Parameters
    ----------
    x : (N, 3) float
    rad : (N,) float
        Bounding radii.
    skin : float
    h : (3, 3) float
    origin : (3,) float

    Returns
    -------
    i, j : (M,) int
        ``i < j``, sorted by (i, j).
    image : (M, 3) int
        Image offset n of the partner j (of its wrapped position).
    """
    xw, _ = wrap_positions(x, h, origin)
    rad = np.asarray(rad, dtype=np.float64)
    n = len(xw)
    grid = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)])
    shifts = grid @ np.asarray(h, dtype=np.float64).T
    out_i, out_j, out_n = [], [], []
    for i in range(n):
        for j in range(i + 1, n):
            d = xw[j] + shifts - xw[i]
            hit = np.nonzero(np.einsum("ij,ij->i", d, d) < (rad[i] + rad[j] + skin) ** 2)[0]
            for t in hit:
                out_i.append(i)
                out_j.append(j)
                out_n.append(grid[t])
    return (np.array(out_i, dtype=np.int64), np.array(out_j, dtype=np.int64),
            np.array(out_n, dtype=np.int64).reshape(-1, 3))


class PeriodicCell:
    """A periodic (optionally sheared and deforming) simulation cell.

    Parameters
    ----------
    lo, hi : (3,) float
        Corners of the orthorhombic cell before tilting: origin ``lo``, edge lengths ``hi - lo`` (all > 0).
    tilt : (3,) float, optional
        LAMMPS-style tilt factors ``(xy, xz, yz)``: the cell vectors are ``a = (lx, 0, 0)``, ``b = (xy, ly, 0)``,
        ``c = (xz, yz, lz)`` (a sheared, triclinic cell). Default: no tilt.
    velocity_gradient : (3, 3) float, optional
        Velocity gradient ``L`` of the homogeneous deformation (1/s); default zero (a fixed cell).

    Notes
    -----
    :meth:`from_matrix` takes a general cell matrix. The formulation (affine velocities, cell integration, wrapping,
    minimum image) is in the :mod:`dem.cell` module docstring.

    Examples
    --------
    >>> from dem.cell import PeriodicCell
    >>> cell = PeriodicCell((0, 0, 0), (1, 1, 2), tilt=(0.2, 0, 0))
    >>> cell.matrix[:, 1].tolist()
    [0.2, 1.0, 0.0]
    """

    def __init__(self, lo, hi, tilt=None, velocity_gradient=None):
        lo = _vector(lo, "lo")
        hi = _vector(hi, "hi")
        size = hi - lo
        if not np.all(size > 0):
            raise ValueError(f"hi must exceed lo along every axis, got lo={lo.tolist()}, hi={hi.tolist()}")
        h = np.diag(size)
        if tilt is not None:
            t = _vector(tilt, "tilt")
            h[0, 1], h[0, 2], h[1, 2] = t
        self._set(h, lo, velocity_gradient)

    @classmethod
    def from_matrix(cls, matrix, origin=(0.0, 0.0, 0.0), velocity_gradient=None):
        """A cell from its matrix (3, 3), the cell vectors as **columns** (YADE's ``hSize``), and its origin."""
        obj = cls.__new__(cls)
        obj._set(as_matrix(matrix, "matrix"), _vector(origin, "origin"), velocity_gradient)
        return obj

    def _set(self, h, origin, velocity_gradient):
        det = float(np.linalg.det(h))
        scale = float(np.prod(np.linalg.norm(h, axis=0)))
        if not (math.isfinite(det) and scale > 0 and abs(det) > 1e-12 * scale):
            raise ValueError(f"the cell vectors must be linearly independent, got matrix {h.tolist()}")
        if det < 0:
            raise ValueError("the cell vectors must form a right-handed set (det(matrix) > 0)")
        self.matrix = h
        self.origin = origin
        self.velocity_gradient = (np.zeros((3, 3)) if velocity_gradient is None
                                  else as_matrix(velocity_gradient, "velocity_gradient"))

    @property
    def volume(self):
        """float: cell volume (m^3)."""
        return float(np.linalg.det(self.matrix))

    @property
    def widths(self):
        """(3,) float: perpendicular widths (:func:`perpendicular_widths`)."""
        return perpendicular_widths(self.matrix)

    def wrap(self, x):
        """(N, 3) positions wrapped into the cell (:func:`wrap_positions`)."""
        return wrap_positions(x, self.matrix, self.origin)[0]

    def to_config(self):
        """Engine config entries of the cell."""
        return {"cell_matrix": self.matrix.copy(), "cell_origin": self.origin.copy(),
                "cell_velocity_gradient": self.velocity_gradient.copy()}

    def __repr__(self):
        return (f"PeriodicCell.from_matrix({self.matrix.tolist()}, origin={self.origin.tolist()}, "
                f"velocity_gradient={self.velocity_gradient.tolist()})")
