"""Exports of a :class:`morpho.library.GrainLibrary` to DEM codes, meshes and neutral tables.

Every target has its own conventions; the conversions made here are explicit:

=====================  ====================================================================================
target                 conventions and conversions
=====================  ====================================================================================
library (ours)         position = world *mass centre*; quaternion (w, x, y, z) rotates the *shape frame*
                       (geometric frame, origin at the octant centre) into the world; radii
                       (rx+, rx-, ry+, ry-, rz+, rz-); eps1 = xy exponent, eps2 = z exponent.
YADE (script)          sphere clumps, centres written in world coordinates (``P + R(q)(c - centroid)``).
                       YADE computes its own clump frame from the spheres; the script then overrides the
                       mass with our exact value and the inertia with our exact tensor rotated into YADE's
                       clump axes (``R_y^T R I R^T R_y``, diagonal kept; the dropped off-diagonal ratio and the
                       offset between YADE's clump reference point and our exact mass centre are reported in
                       the result JSON). ``Quaternion(w, x, y, z)`` is scalar-first in YADE too.
LIGGGHTS multisphere   one ``fix particletemplate/multisphere`` per grain; the sphere file is written in
                       *world-oriented axes about our exact mass centre* and the template gets our exact mass
                       (``mass ... use_volume``) and full world-axis inertia tensor (``inertia_tensor``), so
                       ``insert/pack ... orientation template`` keeps the library orientation. Each grain is
                       inserted alone in a small box region around its mass centre (position within
                       ``insert_tolerance`` x its bounding radius). LIGGGHTS re-centres the spheres on their
                       Monte-Carlo centroid, which differs slightly from the exact mass centre. LIGGGHTS refuses
                       regions below ``volume_limit`` (default 1e-10 m^3) and templates below 1e-12 m^3, i.e.
                       every sub-millimetre grain: both limits are written explicitly, 1e-3 x the smallest
                       insertion box and 1e-3 x the smallest sphere, so the export works at any grain size.
LIGGGHTS superquadric  (needs a LIGGGHTS build with SUPERQUADRIC_ACTIVE_FLAG; not the Debian one) symmetric
                       superquadric ``(|x/a|^n2 + |y/b|^n2)^(n1/n2) + |z/c|^n1 = 1``: a, b, c = the *mean*
                       half-lengths ``(r+ + r-)/2``, n2 = 2/eps1 (xy), n1 = 2/eps2 (z); LIGGGHTS requires
                       n >= 2, so eps > 1 is clamped to 1 (count and list reported in the file header and
                       the returned info). Placed at our mass centre with ``quat_direct w x y z`` of the shape
                       frame; the centroid offset and the +/- asymmetry are lost (use multisphere for those).
LAMMPS (folder)        rigid multisphere bodies: one molecule template per grain (``grain_XXXX.mol``: sphere
                       centres in *world-oriented axes about our exact mass centre*, diameters, per-sphere
                       masses summing to our exact mass, header ``mass``/``com``/``inertia`` = our exact values),
                       placed with ``create_atoms ... mol`` (LAMMPS puts the template's mean sphere centre at the
                       insertion point, so the point is written as mass centre + that mean) and integrated by
                       ``fix rigid/small molecule infile bodies.rigid``: the infile sets each body's mass, mass
                       centre and *full* world-axis inertia tensor from our exact PSE values (LAMMPS would
                       otherwise sum the overlapping spheres). Gravity acts on the body mass through the
                       fix's ``gravity`` keyword. ``pair_style granular`` and ``fix wall/gran granular``
                       (floor + 4 side walls); see :func:`export_lammps` for the material conversion. Runs
                       with ``./run.sh [NPROCS]`` (``mpirun -np NPROCS lmp -in in.lammps``, library path of
                       the ``mpich`` wheel set). LAMMPS with MPI is the way past one machine.
SudoDEM (script)       ``NewPolySuperellipsoid([eps1, eps2], [rx+, rx-, ry+, ry-, rz+, rz-], mat, False, False)``
                       with ``state.pos`` = mass centre and ``state.ori`` = shape-frame quaternion (SudoDEM's
                       body axes are the shape axes; it uses a diagonal inertia, i.e. no products of inertia).
meshes (STL/PLY/OBJ)   one file per grain, world pose (or shape frame if the library has no poses).
VTP                    one merged triangulated PolyData, ``grain_id`` cell array, world pose.
CSV / JSON             neutral tables: params, mass centre, shape quaternion, geometric centre, principal
                       quaternion (world), mass and principal moments.
=====================  ====================================================================================

Sphere clumps (YADE, LIGGGHTS multisphere, LAMMPS) come from :func:`morpho.clump.sphere_clump`, chosen by ``clump``:
``"inscribed"`` (default) = optimised clumps whose spheres stay inside the PSE; ``"protruding"`` = optimised clumps
with free radii (``allow_protrusion=True``); ``"greedy"`` = the greedy inscribed set. The default follows the
benchmark in ``benchmarks/clump.md``: free radii give a higher IoU and a union volume error near zero from about
10-20 spheres (mean IoU 0.919 vs 0.845 at 20 spheres on 8 grains), but the protrusion is not bounded: 6.7 % of the
equivalent diameter on those 8 grains at 20 spheres and 39.9 % on one grain of the 100-grain export benchmark at
20 spheres, which would make that grain's contact geometry much larger than the grain. Inscribed clumps never
leave the grain (their union under-fills it instead; mass and inertia are the exact PSE values either way), so
they are the default and the protruding clumps are an explicit choice (the export reports the largest protrusion,
``max_protrusion_rel``, and writes it in the script header). The clumps are computed once per unique shape,
optionally in ``workers`` processes and with a tqdm bar (``progress=True``; the CLI shows it); the output does not
depend on the worker count.

A library without poses is given grid poses (:meth:`GrainLibrary.with_grid_poses`, seeded) before a DEM export.
All files are written atomically. The YADE script runs as ``yade -n -x script.py``, the LIGGGHTS input as
``liggghts -in in.liggghts`` and the LAMMPS folder as ``./run.sh [NPROCS]`` from the output folder, with no edits.
Precomputed clumps (``clumps=``) let one clump computation serve several exports (codes, sizes).

Grain size. No exporter assumes a grain size: boxes, walls, insertion regions, LIGGGHTS' volume limits, neighbour
skins and ghost cutoffs are derived from the grains' extent, and the default time steps from the smallest sphere
(Rayleigh time, or YADE's ``PWaveTimeStep``). The peer tests run 0.1 mm, 1 mm, 1 cm and 1 m libraries in YADE,
LIGGGHTS and LAMMPS with the stiffness scaled with the size (``E = 1 MPa x d / 1 cm``): ``rho g d / E`` and hence
the relative settling overlap are then size-independent, and since the time step (~ ``d sqrt(rho / E)``) and the
time to fall one grain size both scale as ``sqrt(d)``, the same number of steps settles every size. At a fixed E
the time step scales as ``d`` instead and small grains need ``1 / sqrt(d)`` times more steps.

LAMMPS with MPI is the way past one machine: ``dem`` is shared-memory only, while the LAMMPS export runs unchanged on
any number of MPI ranks (domain decomposition; ``mpirun -np N lmp -in in.lammps``, e.g. under a cluster scheduler).
The symmetric-superellipsoid LAMMPS export (``pair_style granular/superellipsoid``, LAMMPS 30Mar2026 or later) is
not offered: the PyPI LAMMPS (22Jul2025) lacks the style, and :func:`export_lammps` refuses ``shape="superellipsoid"``
with a message naming the installed version.

The package holds one module per format (:mod:`~morpho.export.yade`, :mod:`~morpho.export.liggghts`,
:mod:`~morpho.export.lammps` with :mod:`~morpho.export.lammps_run`, :mod:`~morpho.export.sudodem`,
:mod:`~morpho.export.meshes`, :mod:`~morpho.export.vtp`, :mod:`~morpho.export.neutral`), the shared parts
(:mod:`~morpho.export.clumps`: clump modes and world clumps; :mod:`~morpho.export.manifest`: manifests and the
``--force`` removal of stale files; ``_common``: input checks, id escaping, number format, output paths) and the
registry (:mod:`~morpho.export.registry`) that names them. Every writer goes through :func:`export_library`.

Adding a format: write ``morpho/export/<name>.py`` with the writer ``export_<name>(library, output, ...)``
(returning ``{"files": [...], "n_grains": ...}``, every file written with :mod:`morpho.atomic`) and, at its end,
``register_format(ExportFormat("<name>", export_<name>, options=(...), default_name=..., ...))``; then import the
module in the list below. ``morpho export --format <name>`` and :func:`export_library` find it in the registry
(:func:`~morpho.export.registry.format_names`); the manifest and ``--force`` handling come from the entry's
``manifest_folder``. A format registered from outside the package (:func:`register_format`) works the same way.
"""
import logging

# names the single-module morpho.export had in its namespace (kept importable from here)
from ..atomic import atomic_write_bytes, atomic_write_text  # noqa: F401
from ..clump import clump_shapes  # noqa: F401
from ..transforms import quaternion_to_matrix  # noqa: F401
from ..vtk import grain_mesh_list, merge_meshes  # noqa: F401
from . import _common
# the format modules, in the order of FORMATS: importing one registers its formats (the "registry entry")
from . import yade, liggghts, lammps, sudodem, meshes, vtp, neutral  # noqa: F401
from .clumps import CLUMP_MODES, clump_settings
from .lammps import export_lammps
from .lammps_run import lammps_command, lammps_paths as _lammps_paths, lammps_styles  # noqa: F401 (scripts/setup.sh)
from .liggghts import clump_folder, export_liggghts_multisphere, export_liggghts_superquadric
from .manifest import MANIFEST_FORMAT, update_manifest
from .meshes import MAX_MESH_RESOLUTION, export_meshes, mesh_file_name, mesh_memory_estimate
from .neutral import export_csv, export_json
from .registry import ExportFormat, format_names, get_format, register_format, unregister_format
from .sudodem import export_sudodem
from .vtp import export_vtp, write_vtp
from .yade import export_yade

logger = logging.getLogger(__name__)

__all__ = ["FORMATS", "CLUMP_MODES", "clump_settings", "export_library", "export_yade", "export_liggghts_multisphere",
           "export_liggghts_superquadric", "export_lammps", "lammps_command", "lammps_styles", "export_sudodem",
           "export_meshes", "export_vtp", "export_csv",
           "export_json", "write_vtp", "ExportFormat", "register_format", "unregister_format", "format_names",
           "get_format"]

#: the built-in formats (registered by the modules above); :func:`format_names` also lists formats registered later
FORMATS = format_names()


def export_library(library, fmt, output, replace=False, **options):
    """Dispatch to the exporter of ``fmt`` (one of :func:`format_names`: :data:`FORMATS` and any format registered
    since); returns the exporter's info dict.

    The formats that write one file per grain (stl, ply, obj, lammps, liggghts-multisphere) also write a manifest,
    ``.morpho-export-<fmt>.json`` in the folder of the per-grain files (the output folder, or the
    ``NAME_clumps`` folder of a liggghts-multisphere output file), listing the files written there. With
    ``replace`` (``morpho export --force``), after a successful export the files that a previous export of the
    same format to the same folder wrote and this one did not (e.g. the meshes of grains no longer in the library)
    are removed; only files listed in that manifest, inside its folder, are ever removed, never other files and
    never an input of the running command. Without ``replace`` the earlier files are kept and stay listed in the
    manifest. ``info["removed_stale"]`` lists what was removed, ``info["manifest"]`` is the manifest (or None).
    """
    entry = get_format(fmt)
    _common.nonempty(library)
    manifest = entry.manifest_path(output)
    info = entry.writer(library, output, **options)
    info["removed_stale"] = ([] if manifest is None else
                             update_manifest(manifest, fmt, info["files"], len(library), bool(replace)))
    info["manifest"] = manifest
    return info
