"""Walls of :class:`dem.Simulation`: the motion-mode registry, the wall collection and views, box planes and
triangle meshes (this module gathers them; each lives in its own module).

Walls are added with :meth:`sim.walls.add_plane <dem.wallset.WallSet.add_plane>` (plane through a point with the
normal pointing into the domain), :meth:`~dem.wallset.WallSet.add_box` and :meth:`~dem.wallset.WallSet.add_mesh`
(``sim.add_wall`` / ``sim.add_box`` / ``sim.add_mesh`` are the older spellings). All of them live in one compiled
wall table (planes first, then the facets of the meshes; ``dem/_walls.pxi``). Each wall has a **motion mode**
(:data:`MOTION_MODES`, :mod:`dem.motions`): ``"fixed"`` (never moves), ``"velocity"`` (prescribed velocity),
``"driven"`` (velocity written by a compiled updater, :mod:`dem.updaters`) or ``"sine"``;
:meth:`~dem.wallset.WallSet.set_motion` sets any mode, the facets of a mesh moving as one group.
:attr:`dem.Simulation.walls` is the :class:`WallSet` (:mod:`dem.wallset`) of :class:`Wall` views exposing the
force, the moment and the normal stress each wall carries.

Adding a motion mode: an entry in :data:`MOTION_MODES` (and its parameters in :data:`MOTION_PARAMS`, stored in
the wall's ``mpar`` row) plus its case in ``wall_velocity`` of ``dem/_walls.pxi`` (see :mod:`dem.motions`).
"""
from .meshes import box_mesh, box_planes, write_stl
from .motions import MOTION_MODES, MOTION_PARAMS, MPAR_WIDTH, motion_id, motion_name, pack_motion_params
from .wallset import Wall, WallSet

__all__ = ["MOTION_MODES", "MOTION_PARAMS", "MPAR_WIDTH", "Wall", "WallSet", "box_planes", "box_mesh", "write_stl",
           "motion_id", "motion_name", "pack_motion_params"]
