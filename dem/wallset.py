"""The walls of a simulation as one collection: :class:`WallSet` owns the plane and facet rows, the meshes, the
boxes and which planes compiled updaters drive; :class:`Wall` is a view of one wall.

``sim.walls`` (the same object as ``sim.state.walls``) adds walls (:meth:`WallSet.add_plane`,
:meth:`WallSet.add_box`, :meth:`WallSet.add_mesh`), moves them (:meth:`WallSet.set_motion`) and reads them
(:attr:`WallSet.points`, :attr:`WallSet.normals`, :attr:`WallSet.forces`, the :class:`Wall` views). All walls live in
one compiled wall table (planes first, then the facets of the meshes; ``dem/_walls.pxi``); the rows stored here are
those the engine is built from, and :meth:`WallSet.sync_from_engine` copies the moving state back.
"""
import math
import os

import numpy as np

from ._vecmath import positive_number, vec
from .motions import MOTION_MODES, MPAR_WIDTH, motion_id, motion_name, pack_motion_params

__all__ = ["Wall", "WallSet"]


class Wall:
    """View of one wall (a plane, or a triangle mesh as one group of facets).

    Obtained from :attr:`dem.Simulation.walls`; every property reads the current state (forces of the last
    evaluation). Stresses are normal stresses, **positive in compression** (the particles pushing on the wall).
    """

    def __init__(self, walls, kind, index):
        self._walls = walls
        self.kind = kind        #: "plane" or "mesh"
        self.index = int(index)  #: plane index (as add_wall / add_box return) or mesh index (add_mesh)

    def __repr__(self):
        return f"Wall({self.kind} {self.index}, mode={self.mode!r})"

    def __eq__(self, other):
        return isinstance(other, Wall) and other._walls is self._walls and (other.kind, other.index) == (
            self.kind, self.index)

    def __hash__(self):
        return hash((id(self._walls), self.kind, self.index))

    @property
    def owner(self):
        """WallSet: the collection this view belongs to."""
        return self._walls

    def _rows(self):
        return self._walls.rows(self.kind, self.index)

    @property
    def mode(self):
        """str: motion mode (:data:`dem.motions.MOTION_MODES`)."""
        return motion_name(self._walls.column("mode")[self._rows()][0])

    @property
    def velocity(self):
        """(3,) float: the velocity in the wall table (prescribed, or last written by an updater); zero for a
        fixed wall."""
        return self._walls.column("v")[self._rows()][0].copy()

    @property
    def material_index(self):
        """int: index into :attr:`dem.Simulation.materials` of the wall's material (of its first facet for a
        mesh)."""
        return int(self._walls.column("mat")[self._rows()][0])

    @property
    def force(self):
        """(3,) float: force exerted by the particles on the wall at the last evaluation (summed over the facets
        of a mesh)."""
        return self._walls.column("F", engine=True)[self._rows()].sum(axis=0)

    def moment(self, about=(0.0, 0.0, 0.0)):
        """(3,) float: moment of the particle forces on the wall about the point ``about``: ``M_0 - c x F``
        from the compiled moment ``M_0`` about the origin and force ``F``."""
        c = vec(about, "about")
        rows = self._rows()
        m0 = self._walls.column("M", engine=True)[rows].sum(axis=0)
        return m0 - np.cross(c, self._walls.column("F", engine=True)[rows].sum(axis=0))

    @property
    def normal(self):
        """(3,) float: unit normal into the domain (planes only)."""
        if self.kind != "plane":
            raise AttributeError("a mesh has no single normal")
        return self._walls.planes["n"][self.index].copy()

    @property
    def point(self):
        """(3,) float: current point of a plane."""
        if self.kind != "plane":
            raise AttributeError("a mesh has no single point; see Simulation.walls.mesh(j).vertices")
        return self._walls.points[self.index]

    @property
    def area(self):
        """float: area carrying the stress. A plane: the ``area`` given to :meth:`WallSet.add_plane`; else, for a
        face of a box (:meth:`WallSet.add_box`), its current area from the positions of the box's four other
        side walls; else NaN (a free infinite plane has no area; the side faces of an open-top box have no height
        either). A mesh: its total facet area."""
        return self._walls.area(self.kind, self.index)

    @property
    def stress(self):
        """float: normal stress carried by the wall (Pa, compression > 0): for a plane ``-F.n / area``; for a
        mesh the sum over its facets of ``abs(F_f . n_f)`` (the normal load of each two-sided facet) over the
        total facet area. NaN when the area is unknown (:attr:`area`)."""
        area = self.area
        if self.kind == "plane":
            return float(-(self.force @ self.normal) / area) if math.isfinite(area) else math.nan
        rows = self._rows()
        tri = self._walls.column("geo", engine=True)[rows][:, :9].reshape(-1, 3, 3)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        f = self._walls.column("F", engine=True)[rows]
        return float(np.sum(np.abs(np.einsum("ij,ij->i", f, n))) / area)

    def set_motion(self, mode, velocity=None, **params):
        """Same as :meth:`WallSet.set_motion` for this wall."""
        self._walls.set_motion(self, mode, velocity=velocity, **params)

    def move(self, displacement):
        """Same as :meth:`WallSet.move` for this wall."""
        self._walls.move(self, displacement)


def _empty_planes():
    return {"p": np.zeros((0, 3)), "n": np.zeros((0, 3)), "v": np.zeros((0, 3)), "mat": np.zeros(0, np.int32),
            "mode": np.zeros(0, np.int32), "mpar": np.zeros((0, MPAR_WIDTH)), "area": np.zeros(0)}


def _empty_tris():
    return {"tri": np.zeros((0, 9)), "v": np.zeros((0, 3)), "mat": np.zeros(0, np.int32),
            "mode": np.zeros(0, np.int32), "mpar": np.zeros((0, MPAR_WIDTH))}


class WallSet:
    """The walls of a :class:`dem.state.State`: a sequence of :class:`Wall` views (the planes in plane index order,
    then the meshes) and the methods that add, move and read them.

    ``walls[k]`` indexes that sequence; :meth:`plane` and :meth:`mesh` take the plane / mesh indices that
    :meth:`add_plane` and :meth:`add_mesh` return.

    Attributes
    ----------
    planes : dict of arrays
        The stored plane rows the engine is built from: ``p`` (W, 3) points, ``n`` (W, 3) unit normals, ``v``
        (W, 3) velocities, ``mat`` (W,) material indices, ``mode`` (W,) motion ids, ``mpar`` (W, 8) motion
        parameters, ``area`` (W,) given areas (NaN: none), and after a run ``F``, ``M``, ``disp``.
    tris : dict of arrays
        The stored facet rows (``tri`` (T, 9) corners, ``v``, ``mat``, ``mode``, ``mpar``, ...).
    mesh_ranges : list of (int, int)
        Facet range of each mesh.
    """

    def __init__(self, state):
        self._state = state
        self.planes = _empty_planes()
        self.tris = _empty_tris()
        self.mesh_ranges = []
        self._boxes = []            # plane indices [lo_x, hi_x, lo_y, hi_y, lo_z, hi_z] (-1: open top) per box
        self._driven_by = {}        # plane index -> the compiled updater driving it

    # ------------------------------------------------------------------------------------------ sequence
    def __len__(self):
        return self.n_planes + len(self.mesh_ranges)

    def __getitem__(self, k):
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise TypeError(f"wall index must be an integer, got {type(k).__name__}")
        n = len(self)
        k = int(k)
        if k < 0:
            k += n
        if not 0 <= k < n:
            raise IndexError(f"wall index {k} out of range for {n} walls")
        npl = self.n_planes
        return Wall(self, "plane", k) if k < npl else Wall(self, "mesh", k - npl)

    def __iter__(self):
        return (self[k] for k in range(len(self)))

    def plane(self, i):
        """:class:`Wall` view of plane ``i``."""
        i = int(i)
        if not 0 <= i < self.n_planes:
            raise IndexError(f"plane index {i} out of range for {self.n_planes} planes")
        return Wall(self, "plane", i)

    def mesh(self, j):
        """:class:`Wall` view of mesh ``j`` (all its facets)."""
        j = int(j)
        if not 0 <= j < len(self.mesh_ranges):
            raise IndexError(f"mesh index {j} out of range for {len(self.mesh_ranges)} meshes")
        return Wall(self, "mesh", j)

    @property
    def boxes(self):
        """list of dict: the boxes of :meth:`add_box` (``walls``: plane indices ``[lo_x, hi_x, lo_y, hi_y, lo_z,
        hi_z]``, ``-1`` for the omitted top of an open box)."""
        return [{"walls": list(b)} for b in self._boxes]

    @property
    def box_indices(self):
        """list of list of int: the plane indices of each box (as :attr:`boxes`, without the dicts; copies)."""
        return [list(b) for b in self._boxes]

    @property
    def n_planes(self):
        """int: number of planes."""
        return len(self.planes["p"])

    @property
    def n_facets(self):
        """int: number of mesh facets."""
        return len(self.tris["tri"])

    # ------------------------------------------------------------------------------------------ adding walls
    def _refuse_with_cell(self):
        if self._state.has_cell:
            raise ValueError("walls cannot be combined with a periodic cell (the cell replaces the boundaries)")

    def add_plane(self, point, normal, material=None, velocity=(0.0, 0.0, 0.0), area=None):
        """Add an infinite plane; returns its plane index.

        Parameters
        ----------
        point : (3,) float
            A point of the plane.
        normal : (3,) float
            Normal pointing from the wall into the domain (towards the particles); normalised.
        material : Material, optional
            Default: the simulation's ``default_wall_material`` (rigid, frictionless).
        velocity : (3,) float
            Prescribed wall velocity (m/s); a non-zero one puts the wall in motion mode ``"velocity"``, else it
            is ``"fixed"`` (:meth:`set_motion` changes it).
        area : float, optional
            Area (m^2) over which the wall carries its stress (:attr:`Wall.stress`,
            :class:`dem.updaters.WallServo`). Without it a plane of :meth:`add_box` uses its current face area,
            any other plane reports NaN.
        """
        self._refuse_with_cell()
        if area is not None:
            positive_number(area, "area")
        p = vec(point, "point")
        nrm = vec(normal, "normal")
        big = np.max(np.abs(nrm))
        if big > 1e150 or 0 < big < 1e-150:     # |n|^2 would overflow or underflow: the direction is what counts
            nrm = nrm / big
        ln = np.linalg.norm(nrm)
        if ln == 0:
            raise ValueError("normal must be non-zero")
        mi = self._state.material_index(material, wall=True)
        self.sync_from_engine()
        pl = self.planes
        pl["p"] = np.vstack([pl["p"], p])
        pl["n"] = np.vstack([pl["n"], nrm / ln])
        v = vec(velocity, "velocity")
        pl["v"] = np.vstack([pl["v"], v])
        pl["mat"] = np.append(pl["mat"], np.int32(mi)).astype(np.int32)
        mode = MOTION_MODES["velocity" if np.any(v != 0.0) else "fixed"]
        pl["mode"] = np.append(pl["mode"], np.int32(mode)).astype(np.int32)
        pl["mpar"] = np.vstack([pl["mpar"], np.zeros(MPAR_WIDTH)])
        pl["area"] = np.append(pl["area"], math.nan if area is None else float(area))
        self._state.invalidate()
        return len(pl["p"]) - 1

    def add_box(self, lo, hi, material=None, open_top=False):
        """Six inward-facing planes of the axis-aligned box ``[lo, hi]`` (the top one omitted when ``open_top``);
        returns the plane indices ``[lo_x, hi_x, lo_y, hi_y, lo_z(, hi_z)]``.

        The planes are recorded as one box (:attr:`boxes`): each face reports its stress over its current area
        from the positions of the four other side walls (the side faces of an open box have no height: NaN), and
        :class:`dem.updaters.WallServo` / :class:`dem.updaters.StrainRate` take the box per axis."""
        lo = vec(lo, "lo")
        hi = vec(hi, "hi")
        if np.any(hi <= lo):
            raise ValueError("box hi must exceed lo in every coordinate")
        out = []
        for a in range(3):
            nrm = np.zeros(3)
            nrm[a] = 1.0
            out.append(self.add_plane(lo, nrm, material))
            if a == 2 and open_top:
                continue
            out.append(self.add_plane(hi, -nrm, material))
        self._boxes.append(list(out) + ([-1] if open_top else []))
        return out

    def add_mesh(self, mesh, material=None, velocity=(0.0, 0.0, 0.0)):
        """Add a triangle-mesh boundary (an STL path, a trimesh.Trimesh or ``(vertices, faces)``); returns its
        mesh index. Triangles are two-sided."""
        self._refuse_with_cell()
        if isinstance(mesh, (str, os.PathLike)):
            import trimesh
            loaded = trimesh.load(os.fspath(mesh), force="mesh")
            verts, faces = np.asarray(loaded.vertices, float), np.asarray(loaded.faces, np.int64)
        elif hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
            verts, faces = np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
        else:
            try:
                verts, faces = mesh
            except (TypeError, ValueError):
                raise TypeError("mesh must be an STL path, a trimesh.Trimesh or (vertices, faces)") from None
            verts, faces = np.asarray(verts, float), np.asarray(faces, np.int64)
        if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise ValueError("mesh needs vertices (n, 3) and at least one triangle face (m, 3)")
        if faces.min() < 0 or faces.max() >= len(verts):
            raise ValueError("mesh faces index missing vertices")
        tri = verts[faces].reshape(-1, 9)
        area = np.linalg.norm(np.cross(tri[:, 3:6] - tri[:, :3], tri[:, 6:] - tri[:, :3]), axis=1)
        if np.any(area <= 0):
            raise ValueError("mesh contains degenerate (zero-area) triangles")
        mi = self._state.material_index(material, wall=True)
        self.sync_from_engine()
        v = vec(velocity, "velocity")
        t = self.tris
        start = len(t["tri"])
        t["tri"] = np.vstack([t["tri"], tri])
        t["v"] = np.vstack([t["v"], np.tile(v, (len(tri), 1))])
        t["mat"] = np.append(t["mat"], np.full(len(tri), mi, np.int32)).astype(np.int32)
        mode = MOTION_MODES["velocity" if np.any(v != 0.0) else "fixed"]
        t["mode"] = np.append(t["mode"], np.full(len(tri), mode, np.int32)).astype(np.int32)
        t["mpar"] = np.vstack([t["mpar"], np.zeros((len(tri), MPAR_WIDTH))])
        self.mesh_ranges.append((start, start + len(tri)))
        self._state.invalidate()
        return len(self.mesh_ranges) - 1

    # ------------------------------------------------------------------------------------------ motion
    def resolve(self, wall):
        """``(kind, index)`` of a plane index or a :class:`Wall` view of this collection."""
        if isinstance(wall, Wall):
            if wall.owner is not self:
                raise ValueError("the wall belongs to another simulation")
            return wall.kind, wall.index
        if isinstance(wall, bool) or not isinstance(wall, (int, np.integer)):
            raise TypeError(f"wall must be a plane index or a dem.walls.Wall (Simulation.walls), got "
                            f"{type(wall).__name__}")
        if not 0 <= int(wall) < self.n_planes:
            raise IndexError(f"plane index {int(wall)} out of range for {self.n_planes} planes")
        return "plane", int(wall)

    def set_motion(self, wall, mode, velocity=None, **params):
        """Set the motion mode of a wall.

        Parameters
        ----------
        wall : int or Wall
            A plane index (:meth:`add_plane`, :meth:`add_box`) or a view (``walls.mesh(j)`` for a mesh: its
            facets move as one group).
        mode : str
            A mode of :data:`dem.motions.MOTION_MODES`: ``"fixed"`` (never moves), ``"velocity"`` (moves with the
            prescribed ``velocity``), ``"driven"`` (planes only: velocity written by a compiled updater,
            :meth:`dem.Simulation.add_updater`; ``velocity`` is its initial value, default zero); modes with
            parameters (:data:`dem.motions.MOTION_PARAMS`) take them as keywords.
        velocity : (3,) float, optional
            Required for ``"velocity"``.
        """
        kind, idx = self.resolve(wall)
        mid = motion_id(mode)
        row = pack_motion_params(mode, params)
        if mode == "velocity":
            if velocity is None:
                raise TypeError("motion mode 'velocity' needs velocity=(vx, vy, vz)")
            v = vec(velocity, "velocity")
        elif mode == "driven":
            if kind != "plane":
                raise ValueError("only planes can be driven by an updater (a mesh has no single normal)")
            v = np.zeros(3) if velocity is None else vec(velocity, "velocity")
        else:
            if velocity is not None:
                raise TypeError(f"motion mode {mode!r} takes no velocity")
            v = np.zeros(3)
        if kind == "plane" and idx in self._driven_by and mode != "driven":
            raise ValueError(f"plane {idx} is driven by {self._driven_by[idx]!r}; it cannot take the mode {mode!r}")
        self.sync_from_engine()
        if kind == "plane":
            store, sl = self.planes, slice(idx, idx + 1)
        else:
            a, b = self.mesh_ranges[idx]
            store, sl = self.tris, slice(a, b)
        store["v"][sl] = v
        store["mode"][sl] = mid
        store["mpar"][sl] = row
        eng = self._state.current_engine
        if eng is not None:
            arr = eng.arrays
            prefix = "pl_v" if kind == "plane" else "tri_v"
            if sl.stop <= len(arr[prefix]):
                npl = len(arr["pl_v"])
                rows = slice(sl.start + (npl if kind == "mesh" else 0), sl.stop + (npl if kind == "mesh" else 0))
                arr["wall_v"][rows] = v
                arr["wall_mode"][rows] = mid
                arr["wall_mpar"][rows] = row

    def move(self, wall, displacement):
        """Translate a plane or a mesh (all its facets) by ``displacement`` (3,) now, without a time step (its
        motion mode and velocity are kept). The contact list is rebuilt and the forces evaluated again at the
        next step (the history of the pairs that persist is kept)."""
        kind, idx = self.resolve(wall)
        d = vec(displacement, "displacement")
        self.sync_from_engine()
        if kind == "plane":
            self.planes["p"][idx] += d
        else:
            a, b = self.mesh_ranges[idx]
            self.tris["tri"][a:b] += np.tile(d, 3)
        eng = self._state.current_engine
        if eng is None:
            return
        arr = eng.arrays
        npl = len(arr["pl_p"])
        if kind == "plane" and idx < npl:
            arr["wall_geo"][idx, 0:3] += d
        elif kind == "mesh" and b <= len(arr["tri"]):
            arr["wall_geo"][npl + a:npl + b, 0:9] += np.tile(d, 3)
        eng.request_rebuild()
        eng.invalidate_forces()

    def set_velocity(self, wall, velocity):
        """Prescribe the velocity (3,) of plane ``wall`` (motion mode ``"velocity"``)."""
        self.set_motion(int(wall), "velocity", velocity=velocity)

    def set_mesh_velocity(self, mesh, velocity):
        """Prescribe the velocity (3,) of triangle mesh ``mesh`` (all its facets; motion mode ``"velocity"``)."""
        self.set_motion(self.mesh(mesh), "velocity", velocity=velocity)

    def drive(self, plane, updater):
        """Record that the compiled ``updater`` drives ``plane`` and put the plane in motion mode ``"driven"``
        (ValueError when another updater drives it already)."""
        if plane in self._driven_by:
            raise ValueError(f"plane {plane} is already driven by {self._driven_by[plane]!r}")
        self.set_motion(plane, "driven")
        self._driven_by[plane] = updater

    def record_driver(self, plane, updater):
        """Record that ``updater`` drives ``plane`` (already in mode ``"driven"``: a restored snapshot)."""
        self._driven_by[int(plane)] = updater

    @property
    def drivers(self):
        """dict: plane index -> the compiled updater driving it (the live record)."""
        return self._driven_by

    def driver(self, plane):
        """The compiled updater driving ``plane``, or None."""
        return self._driven_by.get(int(plane))

    def release(self):
        """Forget every driving updater (their planes keep their current mode until :meth:`set_motion`)."""
        self._driven_by.clear()

    # ------------------------------------------------------------------------------------------ reading
    @property
    def points(self):
        """(W, 3): current points of the planes (they move with their velocity), including planes added since the
        last step."""
        eng = self._state.current_engine
        if eng is not None and self._state.is_current:
            return eng.arrays["pl_p"].copy()
        self.sync_from_engine()
        return self.planes["p"].copy()

    @property
    def normals(self):
        """(W, 3): unit plane normals (into the domain)."""
        return self.planes["n"].copy()

    @property
    def forces(self):
        """(W, 3): force exerted by the particles on each plane at the last force evaluation."""
        return self._state.build().arrays["pl_F"].copy()

    @property
    def mesh_forces(self):
        """(M, 3): force exerted by the particles on each triangle mesh."""
        f = self._state.build().arrays["tri_F"]
        return np.array([f[a:b].sum(axis=0) for a, b in self.mesh_ranges]).reshape(-1, 3)

    def rows(self, kind, index):
        """Rows of the wall table (planes first, then facets) of a plane or a mesh."""
        if kind == "plane":
            return slice(index, index + 1)
        a, b = self.mesh_ranges[index]
        return slice(self.n_planes + a, self.n_planes + b)

    def column(self, key, engine=False):
        """The wall-table column ``key`` (``mode``, ``v``, ``mat``, ``mpar``, ``F``, ``M``, ``geo``) of the current
        state (planes first, then facets); ``engine`` builds the engine first (forces)."""
        if engine:
            self._state.build()
        eng = self._state.current_engine
        if eng is not None and self._state.is_current:
            return eng.arrays["wall_" + key]
        self.sync_from_engine()
        if key == "geo":
            npl, nt = self.n_planes, self.n_facets
            geo = np.zeros((npl + nt, 12))
            geo[:npl, 0:3] = self.planes["p"]
            geo[:npl, 3:6] = self.planes["n"]
            geo[npl:, 0:9] = self.tris["tri"]
            return geo
        if key in ("F", "M"):
            return np.vstack([self.planes.get(key, np.zeros((self.n_planes, 3))),
                              self.tris.get(key, np.zeros((self.n_facets, 3)))])
        return np.concatenate([self.planes[key], self.tris[key]])

    def box_of(self, i):
        """The plane indices of the box plane ``i`` belongs to (:attr:`box_indices`), or None."""
        for box in self._boxes:
            if i in box:
                return box
        return None

    def face_walls(self, i):
        """The four planes ``[lo_b, hi_b, lo_c, hi_c]`` bounding the face of plane ``i`` in its box, or None."""
        box = self.box_of(i)
        if box is None:
            return None
        axis = box.index(i) // 2
        out = []
        for b in range(3):
            if b != axis:
                out += [box[2 * b], box[2 * b + 1]]
        return None if -1 in out else out

    def given_area(self, i):
        """float: the ``area`` given to :meth:`add_plane` for plane ``i`` (NaN when none was)."""
        return float(self.planes["area"][i])

    def area(self, kind, index):
        """float: the stress-carrying area of a plane or a mesh (:attr:`Wall.area`)."""
        if kind == "mesh":
            a, b = self.mesh_ranges[index]
            t = self.tris["tri"][a:b]
            return float(0.5 * np.sum(np.linalg.norm(np.cross(t[:, 3:6] - t[:, :3], t[:, 6:] - t[:, :3]),
                                                     axis=1)))
        area = float(self.planes["area"][index])
        if math.isfinite(area):
            return area
        aw = self.face_walls(index)
        if aw is None:
            return math.nan
        p = self.points
        n = self.planes["n"]
        lb = float((p[aw[1]] - p[aw[0]]) @ n[aw[0]])
        lc = float((p[aw[3]] - p[aw[2]]) @ n[aw[2]])
        return lb * lc

    # ------------------------------------------------------------------------------------------ engine
    def sync_from_engine(self):
        """Copy the moving wall state (positions, forces, displacements) of the engine's rows back; rows added
        since the engine was built are kept, with zero force and displacement."""
        eng = self._state.current_engine
        if eng is None:
            return
        arr = eng.arrays
        for store, geo, prefix in ((self.planes, "p", "pl_"), (self.tris, "tri", "tri_")):
            built = arr["pl_p" if geo == "p" else "tri"]
            total = len(store[geo])
            store[geo] = np.vstack([built, store[geo][len(built):]])
            for key in ("F", "disp"):
                got = arr[prefix + key]
                store[key] = np.vstack([got, np.zeros((total - len(got), 3))])
            # velocities written by updaters (driven walls) and the moments; rows added since keep their own
            npl = len(arr["pl_p"])
            rows = slice(0, npl) if geo == "p" else slice(npl, len(arr["wall_v"]))
            got = arr["wall_v"][rows]
            store["v"] = np.vstack([got, store["v"][len(got):]])
            got = arr["wall_M"][rows]
            store["M"] = np.vstack([got, np.zeros((total - len(got), 3))])

    def load(self, planes, tris, mesh_ranges, boxes):
        """Replace the stored rows (a restored snapshot): ``planes`` / ``tris`` dicts of arrays as
        :attr:`planes` / :attr:`tris`, the facet range of each mesh and the plane indices of each box."""
        self.planes = planes
        self.tris = tris
        self.mesh_ranges = [tuple(r) for r in mesh_ranges]
        self._boxes = [list(b) for b in boxes]
        self._driven_by = {}
