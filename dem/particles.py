"""The particles of a simulation as one collection (:class:`ParticleSet`, ``sim.particles`` = ``sim.state.particles``).

Particles added before the next engine build wait as pending rows; the build computes their static properties
(mass, principal moments, principal frame, bounding radius) and appends them to the built structure-of-arrays
state (:attr:`ParticleSet.arrays`), which the compiled engine then shares and mutates in place. The readers
(:attr:`ParticleSet.positions`, ...) return copies of the engine's current arrays.

State conventions (see :mod:`dem.simulation`): ``position`` is the mass centre; the quaternion given and reported
is the shape frame's; the engine integrates the principal frame's quaternion and the world angular momentum.
"""
import numpy as np

from morpho.mass import mass_properties_batch
from morpho.transforms import matrix_to_quaternion

from ._validate import as_shapes
from ._vecmath import conj, is_sphere, qmul, rotate, rows, shape_row, vec
from .contact import bounding_radius

__all__ = ["ParticleSet", "PARTICLE_FIELDS"]

#: the persistent per-particle arrays (everything else is derived from them at engine build)
PARTICLE_FIELDS = ("x", "v", "L", "q", "F", "T", "m", "I", "shape", "offp", "qrt", "rad", "sph", "mat")

_PENDING = ("shape", "x", "qs", "v", "w", "mat")


class ParticleSet:
    """The particles of a :class:`dem.state.State`: add them, read their current state.

    Attributes
    ----------
    pending : dict of lists
        Rows added since the last engine build (``shape``, ``x``, ``qs``, ``v``, ``w``, ``mat``).
    arrays : dict of arrays or None
        The built state the engine was made from (:data:`PARTICLE_FIELDS`, plus ``centroid`` and ``xref``); the
        engine shares these arrays until its next rebuild. None before the first build.
    """

    def __init__(self, state):
        self._state = state
        self.pending = {k: [] for k in _PENDING}
        self.arrays = None

    def __len__(self):
        n = 0 if self.arrays is None else len(self.arrays["x"])
        return n + len(self.pending["x"])

    @property
    def n_built(self):
        """int: particles in the built state (without the pending ones)."""
        return 0 if self.arrays is None else len(self.arrays["x"])

    # ------------------------------------------------------------------------------------------ adding
    def add(self, shape, position, quaternion=(1.0, 0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
            angular_velocity=(0.0, 0.0, 0.0), material=None):
        """Add one grain; returns its index (insertion order).

        Parameters
        ----------
        shape : PolySuperellipsoid, float or (8,) float
            A PSE, a sphere radius, or a parameter row (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2).
        position : (3,) float
            World position of the **mass centre**.
        quaternion : (4,) float
            Orientation (w, x, y, z) of the **shape frame**; normalised.
        velocity, angular_velocity : (3,) float
            World-frame initial velocities.
        material : Material, optional
            Default: the simulation's ``default_material``.

        Returns
        -------
        int
        """
        row = shape_row(shape)
        x = vec(position, "position")
        q = vec(quaternion, "quaternion", 4)
        if np.max(np.abs(q)) > 1e150:       # |q|^2 would overflow: the direction is what counts
            q = q / np.max(np.abs(q))
        nq = np.linalg.norm(q)
        if nq == 0:
            raise ValueError("quaternion must be non-zero")
        new = self.pending
        new["shape"].append(row)
        new["x"].append(x)
        new["qs"].append(q / nq)
        new["v"].append(vec(velocity, "velocity"))
        new["w"].append(vec(angular_velocity, "angular_velocity"))
        new["mat"].append(self._state.material_index(material))
        self._state.invalidate()
        return len(self) - 1

    def add_many(self, library, positions, quaternions=None, material=None, velocities=None,
                 angular_velocities=None):
        """Add many grains at once; returns their indices (n,).

        Parameters
        ----------
        library : object with ``.params`` (n, 8), a list of shapes / radii, or an (n, 8) array
        positions : (n, 3) float
            Mass-centre positions.
        quaternions : (n, 4) float, optional
            Shape-frame orientations (identity by default).
        material : Material, optional
        velocities, angular_velocities : (n, 3) float, optional
        """
        if hasattr(library, "params"):
            shp = np.asarray(library.params, dtype=np.float64)
            shp = shp[None, :] if shp.ndim == 1 else shp
        elif isinstance(library, (list, tuple)):
            shp = np.array([shape_row(s) for s in library])
        else:
            shp = as_shapes(library)
        shp = as_shapes(shp)
        n = len(shp)
        pos = rows(positions, "positions", n)
        qs = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) if quaternions is None else rows(quaternions, "quaternions",
                                                                                  n, 4)
        big = np.max(np.abs(qs), axis=1) > 1e150    # rows whose |q|^2 would overflow: scaled first
        if np.any(big):
            qs = qs.copy()
            qs[big] /= np.max(np.abs(qs[big]), axis=1)[:, None]
        nq = np.linalg.norm(qs, axis=1)
        if np.any(nq == 0):
            raise ValueError("quaternions contain a zero row")
        qs = qs / nq[:, None]
        v = np.zeros((n, 3)) if velocities is None else rows(velocities, "velocities", n)
        w = np.zeros((n, 3)) if angular_velocities is None else rows(angular_velocities, "angular_velocities", n)
        mi = self._state.material_index(material)
        first = len(self)
        new = self.pending
        for k in range(n):
            new["shape"].append(shp[k].copy())
            new["x"].append(pos[k])
            new["qs"].append(qs[k])
            new["v"].append(v[k])
            new["w"].append(w[k])
            new["mat"].append(mi)
        self._state.invalidate()
        return np.arange(first, first + n)

    # ------------------------------------------------------------------------------------------ building
    def static_properties(self, shape_rows, mats):
        """Mass, principal moments, principal->shape transform, centroid, principal-frame offset of the
        geometric centre, bounding radius and sphere flag of new rows (``mats``: their material indices)."""
        materials = self._state.materials
        n = len(shape_rows)
        rho = np.array([materials[m].density for m in mats])
        sph = is_sphere(shape_rows)
        m = np.empty(n)
        inertia = np.empty((n, 3))
        qr = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        cen = np.zeros((n, 3))
        r = shape_rows[:, 0]
        m[sph] = rho[sph] * 4.0 / 3.0 * np.pi * r[sph] ** 3
        inertia[sph] = (0.4 * m[sph] * r[sph] ** 2)[:, None]
        pse = ~sph
        if np.any(pse):
            mp = mass_properties_batch(shape_rows[pse], rho[pse])
            m[pse] = mp["mass"]
            inertia[pse] = mp["principal_moments"]
            cen[pse] = mp["centroid"]
            qr[pse] = matrix_to_quaternion(mp["rotation"])
        rad = np.empty(n)
        rad[sph] = r[sph]
        if np.any(pse):
            rad[pse] = bounding_radius(shape_rows[pse], about=cen[pse])
        # principal-frame offset of the geometric centre: R^T (-c)
        offp = rotate(conj(qr), -cen)
        return m, inertia, qr, cen, offp, rad, sph

    def flush_pending(self):
        """Append the pending rows to :attr:`arrays` (their static properties computed); called by the engine
        build."""
        new = self.pending
        if not new["x"]:
            return
        shp = np.array(new["shape"])
        mats = np.array(new["mat"], dtype=np.int32)
        m, inertia, qr, cen, offp, rad, sph = self.static_properties(shp, mats)
        qs = np.array(new["qs"])
        qp = qmul(qs, qr)
        w = np.array(new["w"])
        # world angular momentum L = R(qp) I R(qp)^T w
        wb = rotate(conj(qp), w)
        L = rotate(qp, wb * inertia)
        x = np.array(new["x"])
        rows_ = {"x": x, "v": np.array(new["v"]), "L": L, "q": qp, "F": np.zeros_like(x),
                 "T": np.zeros_like(x), "m": m, "I": inertia, "shape": shp, "offp": offp,
                 "qrt": conj(qr), "rad": rad, "sph": sph.astype(np.int32), "mat": mats, "centroid": cen,
                 "xref": x.copy()}
        if self.arrays is None:
            self.arrays = rows_
        else:
            for k in rows_:
                self.arrays[k] = np.concatenate([self.arrays[k], rows_[k]])
        self.pending = {k: [] for k in _PENDING}

    def sync_from_engine(self, keys=("x", "v", "L", "q", "F", "T")):
        """Copy the engine's current values of ``keys`` into :attr:`arrays`."""
        eng = self._state.current_engine
        if eng is None:
            return
        arr = eng.arrays
        for k in keys:
            self.arrays[k] = arr[k].copy()

    def sync_grown(self):
        """Copy the per-grain sizes the compiled radius growth changes (shape, bounding radius, offset, mass,
        moments) back from the engine, and the centroids with them."""
        eng = self._state.current_engine
        if eng is None or not self._state.grows:
            return
        arr = eng.arrays
        for k in ("shape", "rad", "offp", "m", "I"):
            self.arrays[k] = arr[k].copy()
        self.arrays["centroid"] = rotate(conj(self.arrays["qrt"]), -self.arrays["offp"])

    def load(self, arrays):
        """Replace the built state (a restored snapshot: :data:`PARTICLE_FIELDS`, ``xref`` and optionally
        ``centroid``; the centroids of older checkpoints follow from ``offp`` and ``qrt``)."""
        if "centroid" not in arrays:
            arrays["centroid"] = rotate(conj(arrays["qrt"]), -arrays["offp"])
        self.arrays = arrays
        self.pending = {k: [] for k in _PENDING}

    # ------------------------------------------------------------------------------------------ reading
    @property
    def fields(self):
        """dict of arrays: the persistent particle fields (:data:`PARTICLE_FIELDS`; positions (N, 3) ``x``,
        velocities ``v``, world angular momenta ``L``, principal-frame quaternions ``q``, forces ``F``, torques
        ``T``, masses ``m``, principal moments ``I``, shapes ``shape`` (N, 8), ...) as live views of the engine's
        arrays (forces evaluated), and the centroids ``centroid``."""
        a = self._state.prepared().arrays
        out = {k: a[k] for k in PARTICLE_FIELDS}
        out["centroid"] = self.arrays["centroid"]
        return out

    def _now(self, key):
        return self._state.build().arrays[key]

    @property
    def positions(self):
        """(N, 3): mass-centre positions (copy); with a periodic cell, wrapped into it."""
        return self._state.wrap(self._now("x").copy())

    @property
    def velocities(self):
        """(N, 3): mass-centre velocities (copy)."""
        return self._now("v").copy()

    @property
    def angular_velocities(self):
        """(N, 3): world-frame angular velocities (copy)."""
        return self._now("w").copy()

    @property
    def angular_momenta(self):
        """(N, 3): world-frame angular momenta about the mass centres (copy)."""
        return self._now("L").copy()

    @property
    def quaternions(self):
        """(N, 4): orientations (w, x, y, z) of the **shape** frames (copy)."""
        return self._now("qs").copy()

    @property
    def principal_quaternions(self):
        """(N, 4): orientations of the principal frames integrated by the engine (copy)."""
        return self._now("q").copy()

    @property
    def geometric_centres(self):
        """(N, 3): world positions of the geometric centres (octant origins) (copy)."""
        return self._now("xg").copy()

    @property
    def shapes(self):
        """(N, 8): shape rows (copy)."""
        return self._now("shape").copy()

    @property
    def masses(self):
        """(N,): masses (kg)."""
        return self._now("m").copy()

    @property
    def principal_moments(self):
        """(N, 3): principal moments of inertia (kg m^2)."""
        return self._now("I").copy()

    @property
    def bounding_radii(self):
        """(N,): exact bounding radii about the mass centres."""
        return self._now("rad").copy()

    @property
    def material_indices(self):
        """(N,) int: index into the simulation's materials of each particle's material."""
        return self._now("mat").astype(np.int64)

    @property
    def is_sphere(self):
        """(N,) bool."""
        return self._now("sph").astype(bool)

    @property
    def forces(self):
        """(N, 3): total force at the last evaluation (gravity and local damping included)."""
        return self._now("F").copy()

    @property
    def torques(self):
        """(N, 3): total torque at the last evaluation."""
        return self._now("T").copy()

    def set_velocities(self, velocities=None, angular_velocities=None):
        """Overwrite velocities (N, 3) and/or world angular velocities (N, 3) of the built state."""
        eng = self._state.build()
        n = len(eng.arrays["x"])
        if velocities is not None:
            eng.arrays["v"][...] = rows(velocities, "velocities", n)
        if angular_velocities is not None:
            w = rows(angular_velocities, "angular_velocities", n)
            qp = eng.arrays["q"]
            eng.arrays["L"][...] = rotate(qp, rotate(conj(qp), w) * eng.arrays["I"])
        eng.refresh_geometry()
        eng.invalidate_forces()
