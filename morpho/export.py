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
"""
import json
import logging
import os

import numpy as np

from .clump import clump_shapes
from ._atomic import atomic_write_bytes, atomic_write_text
from .transforms import quaternion_to_matrix
from . import vtk as _vtk
from .vtk import grain_mesh_list, merge_meshes

logger = logging.getLogger(__name__)

__all__ = ["FORMATS", "CLUMP_MODES", "clump_settings", "export_library", "export_yade", "export_liggghts_multisphere",
           "export_liggghts_superquadric", "export_lammps", "lammps_command", "lammps_styles", "export_sudodem",
           "export_meshes", "export_vtp", "export_csv",
           "export_json", "write_vtp"]

FORMATS = ("yade", "liggghts-multisphere", "liggghts-superquadric", "lammps", "sudodem", "stl", "ply", "obj", "vtp",
           "csv", "json")


def _nonempty(library):
    """Refuse a library without grains (every export needs at least one)."""
    if len(library) == 0:
        raise ValueError("library has no grains: nothing to export")
    return library


def _comment_text(text):
    """``text`` (e.g. a grain id) made safe inside one comment line of a text input file (LIGGGHTS, LAMMPS, YADE):
    control characters (newlines, tabs, NUL ...), non-ASCII characters, quotes and backslashes are escaped as in a
    JSON string, so ``"a\nb"`` is written ``a\\nb`` and a comment never spills onto the next line."""
    return json.dumps(str(text), ensure_ascii=True)[1:-1]


def _posed(library, seed=0):
    _nonempty(library)
    if library.has_poses:
        return library
    logger.info("library has no poses: placing the grains on a grid with random orientations (seed %s)", seed)
    return library.with_grid_poses(seed=seed)


CLUMP_MODES = ("inscribed", "protruding", "greedy")


def clump_settings(clump, n_spheres):
    """:func:`morpho.clump.sphere_clump` keywords of an export clump mode.

    Parameters
    ----------
    clump : {"inscribed", "protruding", "greedy"}
        See the module docstring (``"inscribed"`` is the export default).
    n_spheres : int

    Returns
    -------
    dict
        ``method`` and, for the optimised modes, ``allow_protrusion``.

    Raises
    ------
    ValueError
        For an unknown mode or a sphere count < 1.
    """
    if clump not in CLUMP_MODES:
        raise ValueError(f"clump must be one of {CLUMP_MODES}, got {clump!r}")
    if isinstance(n_spheres, bool) or not isinstance(n_spheres, (int, np.integer)) or n_spheres < 1:
        raise ValueError(f"n_spheres must be a positive integer, got {n_spheres!r}")
    if clump == "greedy":
        return {"method": "greedy"}
    return {"method": "optimized", "allow_protrusion": clump == "protruding"}


def _clump_label(kw):
    if kw["method"] == "given":
        return "clumps given by the caller"
    if kw["method"] == "greedy":
        return "greedy maximum coverage, inscribed spheres"
    if kw["allow_protrusion"]:
        return "optimised centres and radii, spheres may protrude"
    return "optimised centres, inscribed spheres"


def _world_clumps(library, n_spheres, seed, clump="inscribed", workers=1, progress=False, clumps=None):
    """Clumps in world coordinates, per-grain world inertia tensors, and the sphere_clump settings used.

    ``clumps`` (one :class:`morpho.clump.SphereClump` per grain, shape frame) skips the clump computation, e.g. to
    export the same clumps to several codes or sizes; the settings are then ``{"method": "given"}``.
    """
    kw = clump_settings(clump, n_spheres)
    mp = library.mass_properties()
    R = quaternion_to_matrix(library.quaternions)
    if clumps is not None:
        clumps = list(clumps)
        if len(clumps) != len(library):
            raise ValueError(f"clumps: need one clump per grain ({len(library)}), got {len(clumps)}")
        for c in clumps:
            if not (hasattr(c, "centers") and hasattr(c, "radii")):
                raise TypeError(f"clumps must be morpho.clump.SphereClump objects, got {type(c).__name__}")
        kw = {"method": "given"}
    else:
        clumps = clump_shapes(library.shapes, n_spheres=n_spheres, seed=seed, workers=workers, progress=progress,
                              **kw)
    out = []
    for i, c in enumerate(clumps):
        centers = (c.centers - mp["centroid"][i]) @ R[i].T + library.positions[i]
        Iw = R[i] @ mp["inertia"][i] @ R[i].T
        out.append((centers, c.radii, Iw))
    return out, kw


def _max_protrusion(library, clumps, kw):
    """Largest sphere protrusion over the equivalent diameter (0 for inscribed clumps, by construction)."""
    if kw["method"] != "given" and not kw.get("allow_protrusion", False):
        return 0.0
    from .clump import SphereClump, clump_protrusion

    mp = library.mass_properties()
    R = quaternion_to_matrix(library.quaternions)
    worst = 0.0
    for i, (centers, radii, _) in enumerate(clumps):
        s = library.shapes[i]
        local = SphereClump((centers - library.positions[i]) @ R[i] + mp["centroid"][i], radii)
        worst = max(worst, float(np.max(clump_protrusion(s, local, resolution=24))) / s.equivalent_diameter)
    return worst


def _velocities(v, n):
    """(n, 3) initial velocities from one (3,) vector or an (n, 3) array."""
    a = np.asarray(v, dtype=np.float64)
    if a.shape == (3,):
        a = np.tile(a, (n, 1))
    if a.shape != (n, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"initial_velocity must be (3,) or ({n}, 3) finite values, got shape {np.shape(v)}")
    return a


def _floor_z(library):
    return float(np.min(library.positions[:, 2] - library.bounding_radii()))


def _is_folder_output(output):
    """Whether ``output`` names a folder (ends with a separator, is a folder, or has no extension)."""
    output = os.fspath(output)
    return output.endswith(os.sep) or os.path.isdir(output) or not os.path.splitext(output)[1]


def _resolve(output, default_name):
    output = os.fspath(output)
    if _is_folder_output(output):
        os.makedirs(output, exist_ok=True)
        return os.path.join(output, default_name)
    os.makedirs(os.path.dirname(os.path.abspath(output)), exist_ok=True)
    return output


def clump_folder(output):
    """Folder of the liggghts-multisphere sphere files: the output folder itself, or with ``output`` a file
    ``DIR/NAME.EXT``, the folder ``DIR/NAME_clumps`` of its own next to it."""
    output = os.fspath(output)
    if _is_folder_output(output):
        return output
    base = os.path.splitext(os.path.basename(output))[0] or os.path.basename(output)
    return os.path.join(os.path.dirname(os.path.abspath(output)), f"{base}_clumps")


def mesh_file_name(grain_id, fmt):
    """File name of one grain's mesh in :func:`export_meshes`."""
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(grain_id))
    return f"grain_{safe}.{fmt}"


# ------------------------------------------------------------------------------------------------ YADE
_YADE_TEMPLATE = '''# YADE script generated by morpho {version} from a grain library of {n} poly-superellipsoids.
# Run headless from this folder:  yade -n -x {script}
# Each grain is a clump of {n_spheres_max} (at most) spheres (morpho.clump.sphere_clump, clump mode "{clump}":
# {clump_label}; max protrusion {protrusion}), written in world
# coordinates; mass and inertia are then set from the exact PSE values, not from the spheres (see morpho.export).
# Result (clump count, final positions, conversion offsets) -> {result}
import json
import math
import os

GRAINS = json.loads(r"""{grains}""")
SETTINGS = json.loads(r"""{settings}""")

# results go to the current folder (run from the script's folder); under "yade -x", __file__ is the yade binary
_here = os.getcwd()

mat = O.materials.append(FrictMat(young=SETTINGS["young"], poisson=SETTINGS["poisson"],
                                  density=SETTINGS["density"], frictionAngle=math.atan(SETTINGS["friction"])))
fx0, fy0, fx1, fy1 = SETTINGS["floor_xy"]
fz = SETTINGS["floor_z"]
thick = SETTINGS["floor_thickness"]
O.bodies.append(box(center=(0.5 * (fx0 + fx1), 0.5 * (fy0 + fy1), fz - thick),
                    extents=(0.5 * (fx1 - fx0), 0.5 * (fy1 - fy0), thick), fixed=True, material=mat))

clump_ids = []
offsets = []
offdiag = []
for g in GRAINS:
    members = [sphere(Vector3(*c), r, material=mat) for c, r in zip(g["centers"], g["radii"])]
    cid, mids = O.bodies.appendClumped(members)
    b = O.bodies[cid]
    # YADE's clump frame (from the spheres) -> our exact inertia expressed in those axes
    Ry = b.state.ori.toRotationMatrix()
    Iw = Matrix3(*g["inertia_world"])
    Il = Ry.transpose() * Iw * Ry
    diag = Vector3(Il[0, 0], Il[1, 1], Il[2, 2])
    b.state.mass = g["mass"]
    b.state.inertia = diag
    b.state.vel = Vector3(*g["velocity"])
    offdiag.append(max(abs(Il[0, 1]), abs(Il[0, 2]), abs(Il[1, 2])) / max(diag))
    offsets.append((b.state.pos - Vector3(*g["mass_centre"])).norm())
    clump_ids.append(cid)

O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Box_Aabb()]),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Box_Sphere_ScGeom()],
                    [Ip2_FrictMat_FrictMat_FrictPhys()],
                    [Law2_ScGeom_FrictPhys_CundallStrack()]),
    NewtonIntegrator(gravity=tuple(SETTINGS["gravity"]), damping=SETTINGS["damping"]),
]
O.dt = SETTINGS["dt"] if SETTINGS["dt"] else SETTINGS["dt_safety"] * PWaveTimeStep()
import time
_t0 = time.time()
O.run(SETTINGS["steps"], True)
run_wall_s = time.time() - _t0
# contacts at the end: sphere-sphere interactions between different clumps, and distinct grain pairs touching
_clump_of = {{}}
for cid in clump_ids:
    for m in O.bodies[cid].shape.members.keys():
        _clump_of[m] = cid
sphere_contacts = 0
grain_pairs = set()
wall_contacts = 0
for it in O.interactions:
    if not it.isReal:
        continue
    a, b = _clump_of.get(it.id1), _clump_of.get(it.id2)
    if a is None or b is None:
        wall_contacts += 1
    elif a != b:
        sphere_contacts += 1
        grain_pairs.add((min(a, b), max(a, b)))

alive = [i for i in clump_ids if O.bodies[i] is not None]
members_min_z = min(O.bodies[m].state.pos[2] - O.bodies[m].shape.radius
                    for i in alive for m in O.bodies[i].shape.members.keys())
result = {{
    "format": "morpho-yade-result", "n_grains": len(GRAINS), "n_clumps": len(alive),
    "n_bodies": len(O.bodies), "iterations": O.iter, "dt": O.dt, "time": O.time,
    "grain_ids": [g["grain_id"] for g in GRAINS],
    "positions": [list(O.bodies[i].state.pos) for i in alive],
    "masses": [O.bodies[i].state.mass for i in alive],
    "initial_positions": [g["mass_centre"] for g in GRAINS],
    "max_reference_offset": max(offsets), "max_dropped_offdiagonal_ratio": max(offdiag),
    "members_min_z": members_min_z, "floor_z": fz, "run_wall_s": run_wall_s,
    "sphere_contacts": sphere_contacts, "grain_contacts": len(grain_pairs), "wall_contacts": wall_contacts,
}}
with open(os.path.join(_here, SETTINGS["result"] + ".tmp"), "w") as fh:
    json.dump(result, fh)
os.replace(os.path.join(_here, SETTINGS["result"] + ".tmp"), os.path.join(_here, SETTINGS["result"]))
print("morpho-yade: %d clumps after %d steps" % (len(alive), O.iter))
'''


def export_yade(library, output, n_spheres=10, steps=300, young=1e7, poisson=0.3, friction=0.5, damping=0.3,
                gravity=(0.0, 0.0, -9.81), dt_safety=0.5, result="yade_result.json", seed=0, clump="inscribed", workers=1,
                progress=False, clumps=None, dt=None, initial_velocity=(0.0, 0.0, 0.0)):
    """Write a self-contained YADE script (clumps of spheres, exact mass/inertia, a floor, gravity).

    Parameters
    ----------
    library : GrainLibrary
    output : str
        Script path (``.py``) or a folder (the script is then ``yade_script.py``).
    n_spheres : int
        Spheres per clump (at most).
    steps : int
        Time steps the script runs (``O.run(steps, True)``); ``dt = dt_safety * PWaveTimeStep()`` unless ``dt``
        (s) is given. The result JSON also holds the wall time of ``O.run`` (``run_wall_s``) and the contacts at the
        end (``sphere_contacts`` and ``grain_contacts`` between different clumps, ``wall_contacts``).
    initial_velocity : (3,) or (n, 3) float
        Velocity (m/s) of every clump, or of each, at the start.
    young, poisson, friction, damping : float
        FrictMat and NewtonIntegrator parameters.
    result : str
        Name of the JSON result file written next to the script.
    clump : {"inscribed", "protruding", "greedy"}
        Clump mode (:func:`clump_settings`, module docstring); default inscribed optimised clumps.
    workers : int
        Worker processes for the clumps (0 = one per CPU core); the output does not depend on it.
    progress : bool
        Show a tqdm progress bar while the clumps are computed.
    clumps : sequence of SphereClump, optional
        Precomputed clumps, one per grain in its shape frame (e.g. :func:`morpho.clump.clump_shapes`), used instead
        of computing them (``n_spheres``, ``clump``, ``workers`` are then ignored; settings ``{"method": "given"}``).

    Returns
    -------
    dict
        ``files``, ``script``, ``result``, ``n_grains``, ``n_spheres_total``, ``clump`` (the sphere_clump
        settings used) and ``max_protrusion_rel`` (largest sphere protrusion over the grain's equivalent diameter).
    """
    from . import __version__

    lib = _posed(library, seed)
    path = _resolve(output, "yade_script.py")
    mp = lib.mass_properties()
    grains = []
    total = 0
    clumps, kw = _world_clumps(lib, n_spheres, seed, clump, workers, progress, clumps)
    prot = _max_protrusion(lib, clumps, kw)
    v0 = _velocities(initial_velocity, len(lib))
    for i, (centers, radii, Iw) in enumerate(clumps):
        total += len(radii)
        grains.append({"grain_id": lib.grain_ids[i], "centers": centers.tolist(), "radii": radii.tolist(),
                       "mass": float(mp["mass"][i]), "inertia_world": Iw.ravel().tolist(),
                       "mass_centre": lib.positions[i].tolist(), "velocity": v0[i].tolist()})
    rb = lib.bounding_radii()
    lo = (lib.positions[:, :2] - rb[:, None]).min(axis=0)
    hi = (lib.positions[:, :2] + rb[:, None]).max(axis=0)
    pad = 2.0 * float(rb.max())
    settings = {"young": float(young), "poisson": float(poisson), "friction": float(friction),
                "damping": float(damping), "density": lib.density, "gravity": [float(g) for g in gravity],
                "steps": int(steps), "dt_safety": float(dt_safety), "result": str(result),
                "dt": None if dt is None else float(dt),

                "floor_z": _floor_z(lib), "floor_thickness": float(rb.max()),
                "floor_xy": [float(lo[0] - pad), float(lo[1] - pad), float(hi[0] + pad), float(hi[1] + pad)]}
    text = _YADE_TEMPLATE.format(version=__version__, n=len(lib), script=os.path.basename(path),
                                 n_spheres_max=n_spheres, clump=clump, clump_label=_clump_label(kw),
                                 protrusion=f"{100 * prot:.2f} % of the equivalent diameter", result=result,
                                 grains=json.dumps(grains),
                                 settings=json.dumps(settings))
    atomic_write_text(path, text)
    logger.info("yade: %d grains, %d spheres (%s), max protrusion %.2f %% d_eq", len(lib), total,
                _clump_label(kw), 100 * prot)
    return {"files": [path], "script": path, "result": os.path.join(os.path.dirname(path), result),
            "n_grains": len(lib), "n_spheres_total": total, "clump": kw, "max_protrusion_rel": prot}


# ------------------------------------------------------------------------------------------------ LIGGGHTS
def _primes_above(start, count):
    out = []
    k = int(start) | 1
    while len(out) < count:
        if all(k % d for d in range(3, int(k ** 0.5) + 1, 2)):
            out.append(k)
        k += 2
    return out


def _f(x):
    return repr(float(x))


def _liggghts_common(lines, lo, hi, young, poisson, restitution, friction, skin):
    lines += [
        "atom_style      sphere",
        "atom_modify     map array",
        "boundary        f f f",
        "newton          off",
        "communicate     single vel yes",
        "units           si",
        "",
        f"region          domain block {_f(lo[0])} {_f(hi[0])} {_f(lo[1])} {_f(hi[1])} {_f(lo[2])} {_f(hi[2])} "
        "units box",
        "create_box      1 domain",
        f"neighbor        {_f(skin)} bin",
        "neigh_modify    delay 0",
        "",
    ]
    if young < 5e6:  # LIGGGHTS refuses softer SI materials unless told
        lines.append("soft_particles  yes")
    lines += [
        f"fix m1 all property/global youngsModulus peratomtype {_f(young)}",
        f"fix m2 all property/global poissonsRatio peratomtype {_f(poisson)}",
        f"fix m3 all property/global coefficientRestitution peratomtypepair 1 {_f(restitution)}",
        f"fix m4 all property/global coefficientFriction peratomtypepair 1 {_f(friction)}",
        "",
    ]


def export_liggghts_multisphere(library, output, n_spheres=10, steps=300, young=1e7, poisson=0.3, restitution=0.5,
                                friction=0.5, dt=None, gravity=9.81, insert_tolerance=0.1, ntry=200000,
                                dump_every=None, seed=0, clump="inscribed", workers=1, progress=False, clumps=None):
    """Write a LIGGGHTS 3.8 input with one multisphere template per grain, a floor and gravity.

    Parameters
    ----------
    library : GrainLibrary
    output : str
        Input file path or a folder (then ``in.liggghts``); the sphere files ``clump_XXXX.txt`` go into the folder,
        or with a file path ``DIR/NAME.EXT`` into ``DIR/NAME_clumps/`` (:func:`clump_folder`); the run writes
        ``post/dump_*.liggghts`` and ``log.liggghts`` next to the input.
    n_spheres : int
        Spheres per template (at most).
    steps : int
    dt : float, optional
        Time step; default 0.2 x the Rayleigh time of the smallest sphere.
    insert_tolerance : float
        Half-width of each grain's insertion box, in units of its bounding radius.
    ntry : int
        Monte-Carlo tries of LIGGGHTS's template volume integration.
    clump : {"inscribed", "protruding", "greedy"}
        Clump mode (:func:`clump_settings`, module docstring); default inscribed optimised clumps.
    workers : int
        Worker processes for the clumps (0 = one per CPU core); the output does not depend on it.
    progress : bool
        Show a tqdm progress bar while the clumps are computed.
    clumps : sequence of SphereClump, optional
        Precomputed clumps (see :func:`export_yade`).

    Returns
    -------
    dict
        ``files``, ``input``, ``n_grains``, ``n_spheres_total``, ``dt``, ``clump`` (the sphere_clump settings
        used) and ``max_protrusion_rel``.
    """
    lib = _posed(library, seed)
    path = _resolve(output, "in.liggghts")
    folder = os.path.dirname(os.path.abspath(path))
    sphere_dir = clump_folder(output)  # the output folder, or NAME_clumps/ next to an output file
    mp = lib.mass_properties()
    clumps, kw = _world_clumps(lib, n_spheres, seed, clump, workers, progress, clumps)
    prot = _max_protrusion(lib, clumps, kw)
    rb = lib.bounding_radii()
    rmin = min(float(r.min()) for _, r, _ in clumps)
    G = young / (2 * (1 + poisson))
    t_rayleigh = np.pi * rmin * np.sqrt(lib.density / G) / (0.1631 * poisson + 0.8766)
    dt = float(dt) if dt is not None else 0.2 * t_rayleigh
    fz = _floor_z(lib)
    pad = 2.0 * float(rb.max())
    lo = np.array([(lib.positions[:, 0] - rb).min() - pad, (lib.positions[:, 1] - rb).min() - pad, fz - pad])
    hi = np.array([(lib.positions[:, 0] + rb).max() + pad, (lib.positions[:, 1] + rb).max() + pad,
                   (lib.positions[:, 2] + rb).max() + 2 * pad])
    n = len(lib)
    seeds = _primes_above(15485863 + 1000 * int(seed), 3 * n + 1)
    files = []
    total = 0
    lines = [f"# LIGGGHTS 3.8 input generated by morpho: {n} poly-superellipsoid grains as multisphere clumps.",
             "# Run from this folder:  liggghts -in " + os.path.basename(path),
             "# Templates: sphere files in world-oriented axes about the exact mass centre; exact mass and",
             "# world-axis inertia tensor; 'orientation template' keeps the library orientation.",
             f"# Clumps: at most {n_spheres} spheres per grain, morpho.clump.sphere_clump mode \"{clump}\":",
             f"# {_clump_label(kw)}; max protrusion {100 * prot:.2f} % of the equivalent diameter.",
             ""]
    _liggghts_common(lines, lo, hi, young, poisson, restitution, friction, 0.1 * rmin)
    lines += ["pair_style gran model hertz tangential history", "pair_coeff * *", "",
              f"timestep {_f(dt)}", "", f"fix gravi all gravity {_f(gravity)} vector 0.0 0.0 -1.0",
              f"fix floor all wall/gran model hertz tangential history primitive type 1 zplane {_f(fz)}", ""]
    # LIGGGHTS' absolute volume limits (template 1e-12 m^3, region 1e-10 m^3) reject sub-millimetre grains: set
    # both from the grains' own sizes
    template_limit = 1e-3 * 4.0 / 3.0 * np.pi * rmin ** 3
    region_limit = 1e-3 * float(np.min(2.0 * float(insert_tolerance) * rb)) ** 3
    for i, (centers, radii, Iw) in enumerate(clumps):
        rel = centers - lib.positions[i]
        file_path = os.path.join(sphere_dir, f"clump_{i + 1:04d}.txt")
        name = os.path.relpath(file_path, folder).replace(os.sep, "/")  # relative to the input's folder
        body = "".join(f"{_f(x)} {_f(y)} {_f(z)} {_f(r)}\n" for (x, y, z), r in zip(rel, radii))
        atomic_write_text(file_path,
                          f"# grain {_comment_text(lib.grain_ids[i])}: x y z r (m), world axes about the mass "
                          "centre\n" + body)
        files.append(file_path)
        total += len(radii)
        I = Iw
        lines.append(
            f"fix pts{i + 1} all particletemplate/multisphere {seeds[3 * i]} atom_type 1 "
            f"volume_limit {template_limit:.6e} density constant "
            f"{_f(lib.density)} nspheres {len(radii)} ntry {int(ntry)} spheres file {name} scale 1.0 "
            f"type {i + 1} mass {_f(mp['mass'][i])} use_volume inertia_tensor {_f(I[0, 0])} {_f(I[0, 1])} "
            f"{_f(I[0, 2])} {_f(I[1, 1])} {_f(I[1, 2])} {_f(I[2, 2])}")
        lines.append(f"fix pdd{i + 1} all particledistribution/discrete {seeds[3 * i + 1]} 1 pts{i + 1} 1.0")
    lines += ["", "fix ms all multisphere", ""]
    for i in range(n):
        p = lib.positions[i]
        h = float(insert_tolerance) * rb[i]
        lines.append(f"region ins{i + 1} block {_f(p[0] - h)} {_f(p[0] + h)} {_f(p[1] - h)} {_f(p[1] + h)} "
                     f"{_f(p[2] - h)} {_f(p[2] + h)} units box volume_limit {region_limit:.6e}")
        lines.append(f"fix ins{i + 1} all insert/pack seed {seeds[3 * i + 2]} distributiontemplate pdd{i + 1} "
                     f"insert_every once overlapcheck yes orientation template all_in no "
                     f"particles_in_region 1 region ins{i + 1} ntry_mc 1000")
    every = int(dump_every or steps)
    lines += ["", "thermo_style custom step atoms ke", f"thermo {max(1, steps // 10)}", "thermo_modify lost ignore norm no",
              "run 1", f"dump dmp all custom {every} post/dump_*.liggghts id type x y z vx vy vz radius",
              f"run {int(steps)} upto", ""]
    os.makedirs(os.path.join(folder, "post"), exist_ok=True)
    atomic_write_text(path, "\n".join(lines))
    files.insert(0, path)
    return {"files": files, "input": path, "n_grains": n, "n_spheres_total": total, "dt": dt, "clump": kw,
            "max_protrusion_rel": prot}


def export_liggghts_superquadric(library, output, steps=300, young=1e7, poisson=0.3, restitution=0.5, friction=0.5,
                                 dt=None, gravity=9.81, seed=0):
    """Write a LIGGGHTS input with ``atom_style superquadric`` (symmetric approximation, eps clamped to <= 1).

    For LIGGGHTS builds with SUPERQUADRIC_ACTIVE_FLAG only (the Debian package lacks the style).

    Returns
    -------
    dict
        ``files``, ``input``, ``n_grains``, ``clamped`` (grain indices with an eps clamped), ``n_clamped``,
        ``max_asymmetry`` (largest relative ``|r+ - r-| / (r+ + r-)`` dropped).
    """
    lib = _posed(library, seed)
    path = _resolve(output, "in.liggghts_superquadric")
    P = lib.params
    half = 0.5 * (P[:, 0:6:2] + P[:, 1:6:2])
    asym = np.abs(P[:, 0:6:2] - P[:, 1:6:2]) / (P[:, 0:6:2] + P[:, 1:6:2])
    e1 = np.minimum(P[:, 6], 1.0)
    e2 = np.minimum(P[:, 7], 1.0)
    clamped = np.flatnonzero((P[:, 6] > 1.0) | (P[:, 7] > 1.0))
    rb = lib.bounding_radii()
    fz = _floor_z(lib)
    pad = 2.0 * float(rb.max())
    lo = np.array([(lib.positions[:, 0] - rb).min() - pad, (lib.positions[:, 1] - rb).min() - pad, fz - pad])
    hi = np.array([(lib.positions[:, 0] + rb).max() + pad, (lib.positions[:, 1] + rb).max() + pad,
                   (lib.positions[:, 2] + rb).max() + 2 * pad])
    rmin = float(half.min())
    G = young / (2 * (1 + poisson))
    dt = float(dt) if dt is not None else 0.1 * np.pi * rmin * np.sqrt(lib.density / G) / (0.1631 * poisson + 0.8766)
    lines = [f"# LIGGGHTS input (atom_style superquadric) generated by morpho: {len(lib)} grains.",
             "# Needs a LIGGGHTS build with SUPERQUADRIC_ACTIVE_FLAG (the Debian package does not have it).",
             "# Symmetric approximation of each PSE: a, b, c = mean half-lengths (r+ + r-)/2; blockiness",
             "# n2 = 2/eps1 (xy), n1 = 2/eps2 (z); LIGGGHTS needs n >= 2, so eps > 1 was clamped to 1 for",
             f"# {len(clamped)} of {len(lib)} grains: {clamped.tolist()}.",
             f"# Largest dropped asymmetry |r+ - r-|/(r+ + r-): {float(asym.max()):.4g}.",
             "# Centre = library mass centre; quat_direct = shape-frame quaternion (w x y z).", "",
             "atom_style      superquadric", "atom_modify     map array", "boundary        f f f",
             "newton          off", "communicate     single vel yes", "units           si", "",
             f"region          domain block {_f(lo[0])} {_f(hi[0])} {_f(lo[1])} {_f(hi[1])} {_f(lo[2])} "
             f"{_f(hi[2])} units box",
             "create_box      1 domain", f"neighbor        {_f(0.1 * rmin)} bin", "neigh_modify    delay 0", ""]
    if young < 5e6:  # LIGGGHTS refuses softer SI materials unless told (as in the multisphere export)
        lines.append("soft_particles  yes")
    lines += [
             f"fix m1 all property/global youngsModulus peratomtype {_f(young)}",
             f"fix m2 all property/global poissonsRatio peratomtype {_f(poisson)}",
             f"fix m3 all property/global coefficientRestitution peratomtypepair 1 {_f(restitution)}",
             f"fix m4 all property/global coefficientFriction peratomtypepair 1 {_f(friction)}", "",
             "pair_style gran model hertz tangential history surface superquadric", "pair_coeff * *", "",
             f"timestep {_f(dt)}", f"fix gravi all gravity {_f(gravity)} vector 0.0 0.0 -1.0",
             f"fix floor all wall/gran model hertz tangential history surface superquadric primitive type 1 "
             f"zplane {_f(fz)}", ""]
    for i in range(len(lib)):
        p = lib.positions[i]
        q = lib.quaternions[i]
        a, b, c = half[i]
        lines += [f"create_atoms 1 single {_f(p[0])} {_f(p[1])} {_f(p[2])} units box",
                  f"set atom {i + 1} shape {_f(a)} {_f(b)} {_f(c)}",
                  f"set atom {i + 1} blockiness {_f(2.0 / e2[i])} {_f(2.0 / e1[i])}",
                  f"set atom {i + 1} density {_f(lib.density)}",
                  f"set atom {i + 1} quat_direct {_f(q[0])} {_f(q[1])} {_f(q[2])} {_f(q[3])}"]
    lines += ["", "fix integr all nve/superquadric integration_scheme 1", "",
              "thermo_style custom step atoms ke", f"thermo {max(1, steps // 10)}", "thermo_modify lost ignore norm no",
              f"dump dmp all custom {int(steps)} post/dump_sq_*.liggghts id type x y z quat1 quat2 quat3 quat4 "
              "shapex shapey shapez blockiness1 blockiness2",
              f"run {int(steps)}", ""]
    atomic_write_text(path, "\n".join(lines))
    os.makedirs(os.path.join(os.path.dirname(os.path.abspath(path)), "post"), exist_ok=True)
    if len(clamped):
        logger.warning("liggghts-superquadric: eps > 1 clamped to 1 for %d of %d grains", len(clamped), len(lib))
    return {"files": [path], "input": path, "n_grains": len(lib), "clamped": clamped.tolist(),
            "n_clamped": int(len(clamped)), "max_asymmetry": float(asym.max())}


# ------------------------------------------------------------------------------------------------ LAMMPS
# Locates the PyPI ``lammps`` binary, the ``mpich`` wheel's mpirun and the directory holding its libmpi.so.12 (the
# wheel's lmp links it but nothing puts it on the library path). The same source runs in this process
# (lammps_command) and in the exported run.sh, so both find the programs the same way. Prints shell assignments.
_LAMMPS_LOCATE = r'''
import importlib.metadata as _m, importlib.util as _u, os as _os, shlex as _q, shutil as _s
def _files(dist):
    try:
        return list(_m.files(dist) or [])
    except _m.PackageNotFoundError:
        return []
_lmp = _mpirun = _libdir = ""
try:
    _spec = _u.find_spec("lammps")
except (ImportError, ValueError):
    _spec = None
if _spec is not None and _spec.origin:
    _cand = _os.path.join(_os.path.dirname(_spec.origin), "lmp")
    if _os.access(_cand, _os.X_OK):
        _lmp = _cand
for _p in _files("mpich"):
    _full = str(_p.locate())
    if _os.path.basename(_full) == "libmpi.so.12" and not _libdir:
        _libdir = _os.path.dirname(_os.path.realpath(_full))
    if _os.path.basename(_full) == "mpirun" and not _mpirun and _os.access(_full, _os.X_OK):
        _mpirun = _os.path.realpath(_full)
_lmp = _lmp or (_s.which("lmp") or "")
_mpirun = _mpirun or (_s.which("mpirun") or "")
print("LMP_FOUND=%s MPIRUN_FOUND=%s MPI_LIBDIR=%s" % (_q.quote(_lmp), _q.quote(_mpirun), _q.quote(_libdir)))
'''

_RUN_SH = '''#!/usr/bin/env bash
# LAMMPS run generated by morpho:  ./run.sh [NPROCS] [extra lmp arguments]   (default 1 MPI rank)
# = mpirun -np NPROCS lmp -in in.lammps, from this folder. With more ranks LAMMPS decomposes the box
# (domain decomposition), which is how a run goes past one machine (start it under your cluster's launcher).
# The PyPI lmp (wheel "lammps") links libmpi.so.12 of the "mpich" wheel: its directory is put on
# LD_LIBRARY_PATH here. Override the programs with LMP=... and MPIRUN=..., the Python that finds them with
# MORPHO_PYTHON=...
set -euo pipefail
cd "$(dirname "$0")"
NP="${{1:-1}}"
PY="${{MORPHO_PYTHON:-{python}}}"
LMP_FOUND=""; MPIRUN_FOUND=""; MPI_LIBDIR=""
if command -v "$PY" >/dev/null 2>&1; then
    eval "$("$PY" - <<'LOCATE_EOF'
{locate}
LOCATE_EOF
)" || true
fi
LMP="${{LMP:-${{LMP_FOUND:-lmp}}}}"
MPIRUN="${{MPIRUN:-${{MPIRUN_FOUND:-mpirun}}}}"
if [ -n "$MPI_LIBDIR" ]; then
    export LD_LIBRARY_PATH="$MPI_LIBDIR${{LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}}"
fi
export OMP_NUM_THREADS="${{OMP_NUM_THREADS:-1}}"
shift || true
if [ "$NP" = 1 ]; then
    exec "$LMP" -in {input} "$@"
fi
exec "$MPIRUN" -np "$NP" "$LMP" -in {input} "$@"
'''


def _lammps_paths():
    import contextlib
    import io
    import shlex

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(compile(_LAMMPS_LOCATE, "<lammps-locate>", "exec"), {})
    return dict(kv.split("=", 1) for kv in shlex.split(buf.getvalue()))


def lammps_command(n_procs=1, input_file="in.lammps", lmp=None, mpirun=None):
    """Command line and environment that run LAMMPS on ``n_procs`` MPI ranks (as the exported ``run.sh`` does).

    Parameters
    ----------
    n_procs : int
        MPI ranks (1: ``lmp`` alone, no launcher).
    input_file : str
    lmp, mpirun : str, optional
        Programs; by default the PyPI ``lammps`` wheel's ``lmp`` and the ``mpich`` wheel's ``mpirun`` (else the
        ones on ``PATH``).

    Returns
    -------
    argv : list of str
    env : dict
        ``os.environ`` with the ``mpich`` wheel's library directory (``libmpi.so.12``) prepended to
        ``LD_LIBRARY_PATH`` and ``OMP_NUM_THREADS=1`` unless set.

    Raises
    ------
    ValueError
        For ``n_procs < 1``.
    FileNotFoundError
        When ``lmp`` (or, for ``n_procs > 1``, ``mpirun``) cannot be found.
    """
    if isinstance(n_procs, bool) or not isinstance(n_procs, (int, np.integer)) or n_procs < 1:
        raise ValueError(f"n_procs must be a positive integer, got {n_procs!r}")
    found = _lammps_paths()
    lmp = lmp or found["LMP_FOUND"]
    mpirun = mpirun or found["MPIRUN_FOUND"]
    if not lmp:
        raise FileNotFoundError("LAMMPS 'lmp' not found: pip install lammps mpich (the 'peers' extra), "
                                "or put lmp on PATH")
    if n_procs > 1 and not mpirun:
        raise FileNotFoundError("'mpirun' not found: pip install mpich (the 'peers' extra), or put mpirun on PATH")
    env = dict(os.environ)
    if found["MPI_LIBDIR"]:
        old = env.get("LD_LIBRARY_PATH", "")
        env["LD_LIBRARY_PATH"] = found["MPI_LIBDIR"] + (":" + old if old else "")
    env.setdefault("OMP_NUM_THREADS", "1")
    argv = [lmp, "-in", input_file] if n_procs == 1 else [mpirun, "-np", str(int(n_procs)), lmp, "-in", input_file]
    return argv, env


_LAMMPS_STYLES = {}


def lammps_styles(lmp=None):
    """Version and style names of the installed LAMMPS (parsed from ``lmp -h``; cached per binary).

    Returns
    -------
    dict
        ``version`` (e.g. ``"22 Jul 2025 - Update 4"``), ``styles`` (set of every style name listed: pair, fix,
        compute, atom styles ...) and ``lmp`` (the binary).

    Raises
    ------
    FileNotFoundError
        When no ``lmp`` is found.
    RuntimeError
        When ``lmp -h`` fails.
    """
    import re
    import subprocess

    argv, env = lammps_command(1, lmp=lmp)
    key = argv[0]
    if key not in _LAMMPS_STYLES:
        res = subprocess.run([key, "-h"], capture_output=True, text=True, env=env, timeout=60)
        if res.returncode != 0:
            raise RuntimeError(f"'{key} -h' failed ({res.returncode}): {res.stderr[-500:]}")
        m = re.search(r"Simulator - (.+)", res.stdout)
        _LAMMPS_STYLES[key] = {"version": m.group(1).strip() if m else "unknown", "lmp": key,
                               "styles": set(res.stdout.split())}
    return _LAMMPS_STYLES[key]


def _lammps_granular(young, poisson, restitution, friction):
    """The ``pair_coeff`` / ``fix wall/gran granular`` model string of the material (see export_lammps)."""
    return (f"hertz/material {_f(young)} {_f(restitution)} {_f(poisson)} damping coeff_restitution "
            f"tangential mindlin NULL 1.0 {_f(friction)}")


def export_lammps(library, output, n_spheres=10, steps=1000, young=1e7, poisson=0.3, restitution=0.5, friction=0.5,
                  dt=None, dt_factor=0.2, gravity=9.81, side_walls=True, damping_time=None, dump_every=None,
                  thermo_every=None, pre_run=(), initial_velocity=(0.0, 0.0, 0.0), shape="multisphere", seed=0,
                  clump="inscribed", workers=1, progress=False, clumps=None):
    """Write a LAMMPS input folder: rigid multisphere grains with our exact mass properties, walls, a run script.

    Conversions (LAMMPS 22Jul2025, ``units si``):

    * **bodies**: each grain's clump (:func:`morpho.clump.sphere_clump`, mode ``clump``) is a molecule template
      ``grain_XXXX.mol`` (sphere centres in world-oriented axes about our exact mass centre; header ``mass``,
      ``com``, ``inertia`` = our exact values, so ``fix pour``/``deposit ... mol`` would use them too) created with
      ``create_atoms 0 single ... mol`` (LAMMPS places a template's *mean sphere centre* at the given point, so the
      point written is mass centre + that mean). ``fix rigid/small molecule infile bodies.rigid`` then replaces
      what LAMMPS would compute from the overlapping spheres with our exact mass, mass centre and full inertia
      tensor (world axes, products of inertia included); LAMMPS diagonalises it itself. Spheres of one body do
      not interact (``neigh_modify exclude molecule/intra all``). Gravity acts on the body mass at the mass
      centre (``fix rigid/small ... gravity``; a per-sphere ``fix gravity`` would use the sphere masses).
      Per-sphere masses are our mass shared in proportion to the sphere volumes.
    * **contacts** (``pair_style granular``; the same model for the walls, ``fix wall/gran granular``):
      ``hertz/material E e nu`` = Hertz normal force ``(4/3) E* sqrt(R*) d^1.5`` with
      ``1/E* = 2 (1 - nu^2) / E`` for two grains of Young's modulus ``young`` and Poisson ratio ``poisson``;
      ``damping coeff_restitution`` turns the restitution coefficient ``restitution`` into the normal damping
      coefficient that gives exactly that restitution for a Hertz contact; ``tangential mindlin NULL 1.0 mu`` =
      Mindlin tangential stiffness ``8 G* a`` from E and nu (``NULL``), tangential damping 1.0 x the normal
      damping, Coulomb friction ``mu = friction``. Walls have the grains' E, nu, e and mu.
    * **time step**: ``dt_factor`` x the Rayleigh time ``pi r sqrt(rho / G) / (0.1631 nu + 0.8766)`` of the
      smallest sphere (``G = E / (2 (1 + nu))``) unless ``dt`` is given (the LIGGGHTS export's rule). Every length
      (box, walls, neighbour skin, ghost cutoff) is derived from the grains' own extent, so the export works at
      any grain size; keep ``rho g d / E`` small (stiffness proportional to size keeps the settling overlap and
      the number of steps to settle size-independent).
    * **box**: a floor wall below the lowest grain and, with ``side_walls``, walls at the four sides of the grains'
      extent plus one largest bounding radius; boundary ``f f fm`` (the top follows the grains). The ghost cutoff
      (``comm_modify cutoff``) is the largest body diameter plus two sphere radii plus the skin, so every rank
      sees all spheres of the bodies it owns (needed by ``rigid/small`` under MPI).

    Parameters
    ----------
    library : GrainLibrary
    output : str
        Folder (created): ``in.lammps``, ``bodies.rigid``, ``grain_XXXX.mol``, ``run.sh``; a run writes
        ``log.lammps``, ``thermo_ke.txt`` (translational and rotational kinetic energy of the bodies, J) and
        ``bodies.dump`` (per body: id, mol, mass, mass centre, principal moments; at step 0 and every
        ``dump_every`` steps).
    n_spheres : int
        Spheres per clump (at most).
    steps : int
    young, poisson, restitution, friction : float
        Material (see above).
    dt : float, optional
    dt_factor : float
        Fraction of the Rayleigh time used when ``dt`` is None.
    gravity : float
        m/s^2, along -z.
    side_walls : bool
    damping_time : float, optional
        Background viscous drag on every body (``fix rigid/small ... langevin 0 0 damping_time seed``: force
        ``-m v / damping_time`` and the matching torque, no thermal noise), a global damping like YADE's
        ``NewtonIntegrator(damping=...)``; None (default) = no drag, contacts dissipate only by restitution and
        friction (rigid clumps can then roll on a flat floor for a long time).
    dump_every, thermo_every : int, optional
        Default ``steps`` and ``max(1, steps // 20)``.
    pre_run : sequence of str
        Extra LAMMPS commands written just before ``run`` (e.g. more computes and dumps).
    initial_velocity : (3,) or (n, 3) float
        Mass-centre velocity (m/s) of every body, or of each, at the start (written to ``bodies.rigid``).
    shape : {"multisphere", "superellipsoid"}
        ``"superellipsoid"`` (symmetric superellipsoids, ``pair_style granular/superellipsoid``) needs LAMMPS
        30Mar2026 or later; it is refused with a ValueError naming the installed version when the installed LAMMPS
        lacks the style (the PyPI 22Jul2025 build does), and refused as unvalidated otherwise.
    seed, clump, workers, progress, clumps
        As in :func:`export_yade`.

    Returns
    -------
    dict
        ``files``, ``input``, ``run_script``, ``bodies``, ``n_grains``, ``n_spheres_total``, ``dt``, ``clump``,
        ``max_protrusion_rel``, ``masses`` (exact, in molecule-ID order) and ``principal_moments`` (exact, sorted
        ascending, molecule-ID order).

    Raises
    ------
    ValueError
        For a bad ``shape``, bad material constants or step count, or ``shape="superellipsoid"``.
    """
    import sys

    if shape not in ("multisphere", "superellipsoid"):
        raise ValueError(f"shape must be 'multisphere' or 'superellipsoid', got {shape!r}")
    if shape == "superellipsoid":
        try:
            info = lammps_styles()
        except (FileNotFoundError, RuntimeError) as exc:
            raise ValueError("shape='superellipsoid' needs LAMMPS with pair style granular/superellipsoid; "
                             f"LAMMPS could not be queried: {exc}") from exc
        if "granular/superellipsoid" not in info["styles"]:
            raise ValueError(f"shape='superellipsoid' is not offered: the installed LAMMPS ({info['version']}, "
                             f"{info['lmp']}) has no pair style granular/superellipsoid (LAMMPS 30Mar2026 or "
                             "later); use shape='multisphere' (rigid sphere clumps)")
        raise ValueError(f"shape='superellipsoid': LAMMPS {info['version']} has granular/superellipsoid, but this "
                         "exporter is validated against LAMMPS 22Jul2025 only and writes rigid multisphere "
                         "bodies; use shape='multisphere'")
    for name, v in (("young", young), ("restitution", restitution), ("dt_factor", dt_factor), ("gravity", gravity)):
        if not np.isfinite(v) or v < 0 or (v == 0 and name != "gravity"):
            raise ValueError(f"{name} must be positive, got {v!r}")
    if not (0 <= poisson < 0.5) or friction < 0 or restitution > 1:
        raise ValueError("need 0 <= poisson < 0.5, friction >= 0 and 0 < restitution <= 1; got "
                         f"poisson {poisson}, friction {friction}, restitution {restitution}")
    if damping_time is not None and not (np.isfinite(damping_time) and damping_time > 0):
        raise ValueError(f"damping_time must be positive or None, got {damping_time!r}")
    if dt is not None and not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be positive, got {dt!r}")
    if isinstance(steps, bool) or int(steps) != steps or int(steps) < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    lib = _posed(library, seed)
    v0 = _velocities(initial_velocity, len(lib))
    folder = os.fspath(output)
    if os.path.isfile(folder):
        raise ValueError(f"the LAMMPS export writes a folder of files; {folder!r} is a file")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "in.lammps")
    mp = lib.mass_properties()
    clumps, kw = _world_clumps(lib, n_spheres, seed, clump, workers, progress, clumps)
    prot = _max_protrusion(lib, clumps, kw)
    rb = lib.bounding_radii()
    rmin = min(float(r.min()) for _, r, _ in clumps)
    rmax_sphere = max(float(r.max()) for _, r, _ in clumps)
    G = young / (2 * (1 + poisson))
    t_rayleigh = np.pi * rmin * np.sqrt(lib.density / G) / (0.1631 * poisson + 0.8766)
    auto_dt = dt is None
    dt = float(dt_factor) * t_rayleigh if auto_dt else float(dt)
    fz = _floor_z(lib)
    pad = float(rb.max())
    wlo = np.array([(lib.positions[:, 0] - rb).min() - pad, (lib.positions[:, 1] - rb).min() - pad, fz])
    whi = np.array([(lib.positions[:, 0] + rb).max() + pad, (lib.positions[:, 1] + rb).max() + pad,
                    (lib.positions[:, 2] + rb).max() + pad])
    margin = 0.25 * pad
    lo, hi = wlo - margin, whi + margin
    skin = 0.5 * rmin  # as YADE's default verletDist (half the smallest sphere radius)
    comm_cut = 2.0 * float(rb.max()) + 2.0 * rmax_sphere + skin
    n = len(lib)
    steps = int(steps)
    every = int(dump_every or steps)
    thermo = int(thermo_every or max(1, steps // 20))
    model = _lammps_granular(young, poisson, restitution, friction)
    files = []
    total = 0
    body_lines = []
    create = []
    for i, (centers, radii, Iw) in enumerate(clumps):
        rel = centers - lib.positions[i]
        m = float(mp["mass"][i])
        w = radii ** 3 / np.sum(radii ** 3)
        name = f"grain_{i + 1:04d}.mol"
        mol = [f"# grain {_comment_text(lib.grain_ids[i])}: {len(radii)} spheres in world-oriented axes about "
               "the exact mass centre "
               "(m, kg, kg m^2)", "",
               f"{len(radii)} atoms", f"{_f(m)} mass", "0.0 0.0 0.0 com",
               f"{_f(Iw[0, 0])} {_f(Iw[1, 1])} {_f(Iw[2, 2])} {_f(Iw[0, 1])} {_f(Iw[0, 2])} {_f(Iw[1, 2])} inertia",
               "", "Coords", ""]
        mol += [f"{k + 1} {_f(x)} {_f(y)} {_f(z)}" for k, (x, y, z) in enumerate(rel)]
        mol += ["", "Types", ""] + [f"{k + 1} 1" for k in range(len(radii))]
        mol += ["", "Diameters", ""] + [f"{k + 1} {_f(2 * r)}" for k, r in enumerate(radii)]
        mol += ["", "Masses", ""] + [f"{k + 1} {_f(m * wk)}" for k, wk in enumerate(w)]
        atomic_write_text(os.path.join(folder, name), "\n".join(mol) + "\n")
        files.append(os.path.join(folder, name))
        total += len(radii)
        x0 = lib.positions[i] + rel.mean(axis=0)
        create += [f"molecule        g{i + 1} {name}",
                   f"create_atoms    0 single {_f(x0[0])} {_f(x0[1])} {_f(x0[2])} mol g{i + 1} {1000003 + i} "
                   "rotate 0.0 0.0 0.0 1.0 units box"]
        p = lib.positions[i]
        body_lines.append(f"{i + 1} {_f(m)} {_f(p[0])} {_f(p[1])} {_f(p[2])} {_f(Iw[0, 0])} {_f(Iw[1, 1])} "
                          f"{_f(Iw[2, 2])} {_f(Iw[0, 1])} {_f(Iw[0, 2])} {_f(Iw[1, 2])} "
                          f"{_f(v0[i, 0])} {_f(v0[i, 1])} {_f(v0[i, 2])} 0 0 0 0 0 0")
    bodies = os.path.join(folder, "bodies.rigid")
    atomic_write_text(bodies, "# morpho: exact PSE mass, mass centre, world-axis inertia (ixx iyy izz ixy ixz iyz), "
                              "mass-centre velocity, zero angular momentum and image flags, by molecule ID\n"
                      + f"{n}\n" + "\n".join(body_lines) + "\n")
    files.append(bodies)
    walls = [f"fix             floor all wall/gran granular {model} zplane {_f(wlo[2])} NULL"]
    if side_walls:
        walls += [f"fix             wallx all wall/gran granular {model} xplane {_f(wlo[0])} {_f(whi[0])}",
                  f"fix             wally all wall/gran granular {model} yplane {_f(wlo[1])} {_f(whi[1])}"]
    dt_note = (f"{dt_factor:g} x the Rayleigh time of the smallest sphere (r {rmin:.4g} m)" if auto_dt else "given")
    lines = [f"# LAMMPS input generated by morpho: {n} poly-superellipsoid grains as rigid multisphere bodies.",
             "# Run from this folder:  ./run.sh [NPROCS]   (= mpirun -np NPROCS lmp -in in.lammps)",
             "# Bodies: molecule templates grain_XXXX.mol (world-oriented axes about the exact mass centre);",
             "# bodies.rigid sets the exact PSE mass, mass centre and full inertia tensor (fix rigid/small infile).",
             f"# Clumps: at most {n_spheres} spheres per grain, morpho.clump.sphere_clump mode \"{clump}\":",
             f"# {_clump_label(kw)}; max protrusion {100 * prot:.2f} % of the equivalent diameter.",
             f"# Material: E {young:g} Pa, nu {poisson:g}, restitution {restitution:g}, friction {friction:g}.",
             f"# dt {dt:.6g} s: {dt_note}.", "",
             "units           si",
             "atom_style      hybrid sphere bond",
             "atom_modify     map array",
             "boundary        f f fm",
             "newton          off",
             f"comm_modify     vel yes cutoff {_f(comm_cut)}",
             f"region          domain block {_f(lo[0])} {_f(hi[0])} {_f(lo[1])} {_f(hi[1])} {_f(lo[2])} {_f(hi[2])} "
             "units box",
             "create_box      1 domain bond/types 1 extra/bond/per/atom 0",
             "mass            * 1.0",
             ""] + create + [
             "",
             f"neighbor        {_f(skin)} bin",
             "neigh_modify    delay 0 every 1 check yes exclude molecule/intra all",
             "pair_style      granular",
             f"pair_coeff      * * {model}",
             "",
             "group           nogravity empty",
             f"fix             gravi nogravity gravity {_f(gravity)} vector 0.0 0.0 -1.0",
             "fix             bodies all rigid/small molecule infile bodies.rigid gravity gravi"
             + (f" langevin 0.0 0.0 {_f(damping_time)} {7919 + int(seed)}" if damping_time is not None else "")
             ] + walls + [
             "",
             f"timestep        {_f(dt)}",
             "compute         ket all ke/rigid bodies",
             "compute         ker all erotate/rigid bodies",
             "compute         rl all rigid/local bodies id mol mass x y z inertiax inertiay inertiaz",
             "variable        stp equal step",
             "variable        ket equal c_ket",
             "variable        ker equal c_ker",
             f"fix             kelog all print {thermo} \"${{stp}} ${{ket}} ${{ker}}\" file thermo_ke.txt screen no "
             "title \"# step ke_translational ke_rotational (J)\"",
             "thermo_style    custom step atoms c_ket c_ker",
             "thermo_modify   norm no lost error",
             f"thermo          {thermo}",
             f"dump            bodies all local {every} bodies.dump c_rl[*]",
             "dump_modify     bodies format float %.16g"] + [str(c) for c in pre_run] + [
             f"run             {steps}",
             ""]
    atomic_write_text(path, "\n".join(lines))
    files.insert(0, path)
    run = os.path.join(folder, "run.sh")
    atomic_write_text(run, _RUN_SH.format(python=sys.executable, locate=_LAMMPS_LOCATE.strip("\n"), input="in.lammps"))
    os.chmod(run, 0o755)
    files.append(run)
    logger.info("lammps: %d grains, %d spheres (%s), dt %.3g s", n, total, _clump_label(kw), dt)
    return {"files": files, "input": path, "run_script": run, "bodies": bodies, "n_grains": n,
            "n_spheres_total": total, "dt": dt, "clump": kw, "max_protrusion_rel": prot,
            "masses": [float(x) for x in mp["mass"]],
            "principal_moments": [sorted(map(float, x)) for x in mp["principal_moments"]]}


# ------------------------------------------------------------------------------------------------ SudoDEM
_SUDODEM_TEMPLATE = '''# SudoDEM script generated by morpho from a grain library of {n} poly-superellipsoids.
# SudoDEM conventions: radii (rx+, rx-, ry+, ry-, rz+, rz-), eps = [eps1 (xy), eps2 (z)],
# state.pos = mass centre, state.ori = shape-frame orientation Quaternion(w, x, y, z).
import json
import math
from sudodem._superquadrics_utils import *

GRAINS = json.loads(r"""{grains}""")
SETTINGS = json.loads(r"""{settings}""")

p_mat = PolySuperellipsoidMat(label="grains", Kn=SETTINGS["kn"], Ks=SETTINGS["ks"],
                              frictionAngle=math.atan(SETTINGS["friction"]), density=SETTINGS["density"],
                              betan=0, betas=0)
w_mat = PolySuperellipsoidMat(label="walls", Kn=10 * SETTINGS["kn"], Ks=0, frictionAngle=0.0, betan=0, betas=0)
O.materials.append(p_mat)
O.materials.append(w_mat)
O.bodies.append(utils.wall(SETTINGS["floor_z"], axis=2, sense=1, material=w_mat))
for g in GRAINS:
    b = NewPolySuperellipsoid([g["eps1"], g["eps2"]], g["radii"], p_mat, False, False)
    b.state.pos = g["mass_centre"]
    b.state.ori = Quaternion(*g["quaternion"])
    O.bodies.append(b)

newton = NewtonIntegrator(damping=SETTINGS["damping"], gravity=(0.0, 0.0, -9.81), label="newton", isSuperquadrics=2)
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_PolySuperellipsoid_Aabb(), Bo1_Wall_Aabb()]),
    InteractionLoop([Ig2_Wall_PolySuperellipsoid_PolySuperellipsoidGeom(),
                     Ig2_PolySuperellipsoid_PolySuperellipsoid_PolySuperellipsoidGeom()],
                    [Ip2_PolySuperellipsoidMat_PolySuperellipsoidMat_PolySuperellipsoidPhys()],
                    [PolySuperellipsoidLaw()]),
    newton,
]
O.dt = SETTINGS["dt"]
O.run(SETTINGS["steps"], True)
'''


def export_sudodem(library, output, steps=1000, kn=1e5, ks=7e4, friction=0.3, damping=0.3, dt=None, seed=0):
    """Write a SudoDEM script creating its PolySuperellipsoid bodies (mass centre, shape-frame orientation).

    ``kn``, ``ks`` (N/m), ``friction`` and ``damping`` are the paper's section 6.1 values. ``dt`` defaults to
    ``0.07 sqrt(m_min / kn)`` (``m_min`` = the lightest grain; 0.07 of the linear spring's natural time, which gives
    the paper's 5e-5 s for its 2-10 cm grains): a fixed step would be unstable for sand-sized grains (0.1 mm grains
    of 1.4e-9 kg have ``sqrt(m / kn)`` = 1.2e-7 s). Returns ``files``, ``script``, ``n_grains`` and ``dt``.
    """
    lib = _posed(library, seed)
    path = _resolve(output, "sudodem_script.py")
    if dt is None:
        dt = 0.07 * float(np.sqrt(lib.mass_properties()["mass"].min() / float(kn)))
    elif not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be positive, got {dt!r}")
    grains = [{"grain_id": lib.grain_ids[i], "radii": lib.params[i, :6].tolist(), "eps1": float(lib.params[i, 6]),
               "eps2": float(lib.params[i, 7]), "mass_centre": lib.positions[i].tolist(),
               "quaternion": lib.quaternions[i].tolist()} for i in range(len(lib))]
    settings = {"kn": float(kn), "ks": float(ks), "friction": float(friction), "damping": float(damping),
                "density": lib.density, "dt": float(dt), "steps": int(steps), "floor_z": _floor_z(lib)}
    atomic_write_text(path, _SUDODEM_TEMPLATE.format(n=len(lib), grains=json.dumps(grains),
                                                     settings=json.dumps(settings)))
    return {"files": [path], "script": path, "n_grains": len(lib), "dt": float(dt)}


# ------------------------------------------------------------------------------------------------ meshes
#: largest mesh resolution the exports accept (12 resolution^2 triangles per grain: 12.6 million at 1024)
MAX_MESH_RESOLUTION = 1024

#: bytes per resolution^2 of the mesh exports, measured (tracemalloc) at resolution 80: a transient part (one
#: grain's mesh being built) and a part per grain (the meshes kept until written; for vtp also the merged copy and
#: the ASCII text), rounded up
_MESH_BYTES = {"vtp": (6144, 8192), "mesh": (5120, 4096)}


def _available_memory():
    """Bytes of memory available to this process (MemAvailable of /proc/meminfo, else the physical memory)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def mesh_memory_estimate(n_grains, resolution, fmt="stl"):
    """Estimated peak memory (bytes) of a mesh export (``fmt`` stl/ply/obj or vtp) of ``n_grains`` grains."""
    transient, per_grain = _MESH_BYTES["vtp" if fmt == "vtp" else "mesh"]
    return (transient + per_grain * int(n_grains)) * int(resolution) ** 2


def _check_mesh_resolution(library, resolution, fmt):
    """Refuse a resolution that is not an integer in [2, MAX_MESH_RESOLUTION] or whose export cannot fit in the
    available memory (the message names the estimated size)."""
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)):
        raise TypeError(f"resolution must be an integer, got {resolution!r}")
    r = int(resolution)
    n = len(library)
    est = mesh_memory_estimate(n, r, fmt)
    what = (f"{fmt} export of {n} grains at resolution {r} ({12 * r * r:,} triangles per grain) would need about "
            f"{est / 2 ** 30:.3g} GiB of memory")
    if r < 2:
        raise ValueError(f"resolution must be >= 2 (intervals per cube edge), got {r}")
    if r > MAX_MESH_RESOLUTION:
        raise ValueError(f"resolution must be <= {MAX_MESH_RESOLUTION}, got {r}: the {what}")
    avail = _available_memory()
    if avail is not None and est > avail:
        raise ValueError(f"the {what}, more than the {avail / 2 ** 30:.3g} GiB available; lower the resolution "
                         f"or export fewer grains")
    return r


def _grain_meshes(library, resolution, frame):
    """Per-grain ``(vertices, faces)`` of a library (world frame when it has poses), via :mod:`morpho.vtk`."""
    posed = library.has_poses and frame == "world"
    if frame == "world" and not library.has_poses:
        logger.info("library has no poses: meshes are written in the shape frames")
    if not posed:
        return grain_mesh_list(library.shapes, resolution=int(resolution))
    R = quaternion_to_matrix(library.quaternions)
    c = library.mass_properties()["centroid"]
    # geometric centre (octant origin) of each grain: mass centre minus the rotated centroid
    centres = library.positions - np.einsum("nij,nj->ni", R, c)
    return grain_mesh_list(library.shapes, centres, library.quaternions, int(resolution))


def export_meshes(library, output, fmt="stl", resolution=24, frame="world"):
    """One mesh file per grain (``grain_<id>.<fmt>``, fmt in stl/ply/obj) in ``output`` (a folder)."""
    import trimesh

    if fmt not in ("stl", "ply", "obj"):
        raise ValueError(f"mesh format must be stl, ply or obj, got {fmt!r}")
    if frame not in ("world", "shape"):
        raise ValueError(f"frame must be 'world' or 'shape', got {frame!r}")
    _nonempty(library)
    resolution = _check_mesh_resolution(library, resolution, fmt)
    names = {}
    for gid in library.grain_ids:
        names.setdefault(mesh_file_name(gid, fmt), []).append(gid)
    clash = [ids for ids in names.values() if len(ids) > 1]
    if clash:
        raise ValueError(f"grain ids {', '.join(repr(g) for g in clash[0])} give the same mesh file name "
                         f"{mesh_file_name(clash[0][0], fmt)!r} ({len(clash)} such clash(es)); make the ids unique")
    folder = os.fspath(output)
    os.makedirs(folder, exist_ok=True)
    files = []
    for gid, (v, f) in zip(library.grain_ids, _grain_meshes(library, resolution, frame)):
        path = os.path.join(folder, mesh_file_name(gid, fmt))
        data = trimesh.Trimesh(vertices=v, faces=f, process=False).export(file_type=fmt)
        atomic_write_bytes(path, data if isinstance(data, bytes) else data.encode())
        files.append(path)
    return {"files": files, "n_grains": len(library)}


def write_vtp(path, vertices, faces, cell_data=None, point_data=None, encoding="ascii", precision="double"):
    """Write one triangulated PolyData ``.vtp``: :func:`morpho.vtk.write_vtp` with this module's defaults (ASCII,
    double precision).

    Parameters
    ----------
    path : str or Path
    vertices : (nv, 3) float
    faces : (nf, 3) int
    cell_data : dict of str -> (nf,) or (nf, k) array, optional
    point_data : dict of str -> (nv,) or (nv, k) array, optional
    encoding : {"ascii", "binary"}
    precision : {"double", "single"}
    """
    _vtk.write_vtp(path, vertices, faces, cell_data=cell_data, point_data=point_data, encoding=encoding,
                   precision=precision)


def export_vtp(library, output, resolution=16, frame="world"):
    """One merged ``.vtp`` of all grains with a ``grain_id`` cell array (index in the library) for ParaView."""
    _nonempty(library)
    if frame not in ("world", "shape"):
        raise ValueError(f"frame must be 'world' or 'shape', got {frame!r}")
    resolution = _check_mesh_resolution(library, resolution, "vtp")
    path = _resolve(output, "grains.vtp")
    v, f, gid = merge_meshes(_grain_meshes(library, resolution, frame))
    write_vtp(path, v, f, {"grain_id": gid})
    return {"files": [path], "n_grains": len(library)}


# ------------------------------------------------------------------------------------------------ neutral
def _neutral_rows(library):
    lib = library
    mp = lib.mass_properties()
    rows = []
    gc = lib.geometric_centers() if lib.has_poses else None
    qp = lib.principal_quaternions_world() if lib.has_poses else None
    for i in range(len(lib)):
        r = {"grain_id": lib.grain_ids[i], "shape": lib.shapes[i].to_dict(), "density": lib.density,
             "volume": float(mp["volume"][i]), "mass": float(mp["mass"][i]),
             "centroid_shape_frame": mp["centroid"][i].tolist(),
             "principal_moments": mp["principal_moments"][i].tolist(),
             "principal_rotation_shape_frame": mp["rotation"][i].tolist()}
        if lib.has_poses:
            r.update({"mass_centre": lib.positions[i].tolist(), "quaternion": lib.quaternions[i].tolist(),
                      "geometric_centre": gc[i].tolist(), "principal_quaternion_world": qp[i].tolist()})
        rows.append(r)
    return rows


def export_json(library, output):
    """Neutral JSON (``morpho-grains``): per grain shape, pose (mass centre + shape quaternion), mass properties.

    :meth:`morpho.library.GrainLibrary.load` (and so ``morpho export``) reads it back (shapes, density, poses, ids).
    """
    _nonempty(library)
    path = _resolve(output, "grains.json")
    doc = {"format": "morpho-grains", "version": 1,
           "conventions": {"position": "world mass centre", "quaternion": "(w, x, y, z), shape frame -> world",
                           "radii": "(rx+, rx-, ry+, ry-, rz+, rz-)", "eps1": "xy exponent", "eps2": "z exponent",
                           "geometric_centre": "world position of the shape-frame origin (octant centre)",
                           "principal_quaternion_world": "principal frame -> world"},
           "grains": _neutral_rows(library)}
    atomic_write_text(path, json.dumps(doc))
    return {"files": [path], "n_grains": len(library)}


def export_csv(library, output):
    """Neutral CSV (:meth:`GrainLibrary.to_csv`: params, poses, exact mass properties, main descriptors)."""
    _nonempty(library)
    path = _resolve(output, "grains.csv")
    library.to_csv(path)
    return {"files": [path], "n_grains": len(library)}


def export_library(library, fmt, output, replace=False, **options):
    """Dispatch to the exporter of ``fmt`` (one of :data:`FORMATS`); returns the exporter's info dict.

    The formats that write one file per grain (stl, ply, obj, lammps, liggghts-multisphere) also write a manifest,
    ``.morpho-export-<fmt>.json`` in the folder of the per-grain files (the output folder, or the
    ``NAME_clumps`` folder of a liggghts-multisphere output file), listing the files written there. With
    ``replace`` (``morpho export --force``), after a successful export the files that a previous export of the
    same format to the same folder wrote and this one did not (e.g. the meshes of grains no longer in the library)
    are removed; only files listed in that manifest, inside its folder, are ever removed, never other files and
    never an input of the running command. Without ``replace`` the earlier files are kept and stay listed in the
    manifest. ``info["removed_stale"]`` lists what was removed, ``info["manifest"]`` is the manifest (or None).
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; choose from {', '.join(FORMATS)}")
    _nonempty(library)
    manifest = _manifest_path(fmt, output)
    if fmt == "yade":
        info = export_yade(library, output, **options)
    elif fmt == "liggghts-multisphere":
        info = export_liggghts_multisphere(library, output, **options)
    elif fmt == "liggghts-superquadric":
        info = export_liggghts_superquadric(library, output, **options)
    elif fmt == "lammps":
        info = export_lammps(library, output, **options)
    elif fmt == "sudodem":
        info = export_sudodem(library, output, **options)
    elif fmt in ("stl", "ply", "obj"):
        info = export_meshes(library, output, fmt=fmt, **options)
    elif fmt == "vtp":
        info = export_vtp(library, output, **options)
    elif fmt == "csv":
        info = export_csv(library, output)
    else:
        info = export_json(library, output)
    info["removed_stale"] = ([] if manifest is None else
                             _update_manifest(manifest, fmt, info["files"], len(library), bool(replace)))
    info["manifest"] = manifest
    return info


MANIFEST_FORMAT = "morpho-export-manifest"


def _manifest_path(fmt, output):
    """Manifest of an export of ``fmt`` to ``output`` (see :func:`export_library`); None for single-file formats."""
    out = os.fspath(output)
    if fmt in ("stl", "ply", "obj", "lammps"):
        return os.path.join(os.path.abspath(out), f".morpho-export-{fmt}.json")
    if fmt == "liggghts-multisphere":
        return os.path.join(os.path.abspath(clump_folder(out)), f".morpho-export-{fmt}.json")
    return None


def _read_manifest(path, fmt):
    """Relative file names listed by the manifest at ``path`` for ``fmt`` ([] when absent or unreadable)."""
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except (OSError, ValueError, RecursionError):
        return []
    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT or doc.get("export_format") != fmt:
        return []
    files = doc.get("files")
    if not isinstance(files, list):
        return []
    return [f for f in files if isinstance(f, str) and f]


def _inside(path, root):
    """Whether ``path`` (not following a final link) lies strictly inside folder ``root``."""
    parent = os.path.realpath(os.path.dirname(os.path.abspath(path)))
    root = os.path.realpath(root)
    return os.path.commonpath([parent, root]) == root and os.path.basename(path) not in ("", ".", "..")


def _update_manifest(manifest, fmt, files, n_grains, replace):
    """Write the manifest of this export; with ``replace`` remove the previous export's files not written now.

    Returns the removed paths."""
    from . import _atomic

    root = os.path.dirname(manifest)
    pol = _atomic._POLICY.get()
    new = []
    for f in files:
        if not _inside(f, root):
            continue  # e.g. the liggghts input beside its NAME_clumps folder: always the same name
        rel = os.path.relpath(os.path.abspath(f), root)
        if rel not in new:
            new.append(rel)
    removed, kept = [], []
    for rel in _read_manifest(manifest, fmt):
        if rel in new:
            continue
        p = os.path.normpath(os.path.join(root, rel))
        if os.path.isabs(rel) or not _inside(p, root) or os.path.basename(p) == os.path.basename(manifest):
            logger.warning("export manifest %s lists %r outside its folder; ignored", manifest, rel)
            continue
        if not (os.path.isfile(p) or os.path.islink(p)):
            continue  # gone, or a folder now: not ours to remove
        if not replace or (pol is not None and pol.input_of(p) is not None):
            kept.append(rel)
            continue
        os.remove(p)
        removed.append(p)
    if removed:
        logger.info("export %s: removed %d file(s) of the previous export no longer written", fmt, len(removed))
    if pol is not None and pol.input_of(manifest) is not None:
        logger.warning("export manifest %s is an input of this command; not written", manifest)
        return removed
    doc = {"format": MANIFEST_FORMAT, "version": 1, "export_format": fmt, "n_grains": int(n_grains),
           "files": new + kept}
    token = _atomic._POLICY.set(None)  # the manifest is the export's own bookkeeping, replaced on every export
    try:
        atomic_write_text(manifest, json.dumps(doc, indent=1) + "\n")
    finally:
        _atomic._POLICY.reset(token)
    return removed
