"""LIGGGHTS exports: multisphere templates (``fix particletemplate/multisphere``, LIGGGHTS 3.8) and symmetric
superquadrics (``atom_style superquadric``, builds with SUPERQUADRIC_ACTIVE_FLAG only).

See the :mod:`morpho.export` table for the conventions: multisphere templates carry our exact mass and world-axis
inertia tensor and are inserted one grain per small box region; superquadrics use the mean half-lengths and clamp
``eps > 1`` to 1. The input runs as ``liggghts -in in.liggghts`` from its folder.
"""
import logging
import os

import numpy as np

from ..atomic import atomic_write_text
from . import _common
from ._common import num
from .clumps import clump_label, max_protrusion, world_clumps
from .registry import ExportFormat, register_format

logger = logging.getLogger(__name__)

__all__ = ["export_liggghts_multisphere", "export_liggghts_superquadric", "clump_folder"]


def clump_folder(output):
    """Folder of the liggghts-multisphere sphere files: the output folder itself, or with ``output`` a file
    ``DIR/NAME.EXT``, the folder ``DIR/NAME_clumps`` of its own next to it."""
    output = os.fspath(output)
    if _common.is_folder_output(output):
        return output
    base = os.path.splitext(os.path.basename(output))[0] or os.path.basename(output)
    return os.path.join(os.path.dirname(os.path.abspath(output)), f"{base}_clumps")


def _primes_above(start, count):
    out = []
    k = int(start) | 1
    while len(out) < count:
        if all(k % d for d in range(3, int(k ** 0.5) + 1, 2)):
            out.append(k)
        k += 2
    return out


def _liggghts_common(lines, lo, hi, young, poisson, restitution, friction, skin):
    lines += [
        "atom_style      sphere",
        "atom_modify     map array",
        "boundary        f f f",
        "newton          off",
        "communicate     single vel yes",
        "units           si",
        "",
        f"region          domain block {num(lo[0])} {num(hi[0])} {num(lo[1])} {num(hi[1])} {num(lo[2])} {num(hi[2])} "
        "units box",
        "create_box      1 domain",
        f"neighbor        {num(skin)} bin",
        "neigh_modify    delay 0",
        "",
    ]
    if young < 5e6:  # LIGGGHTS refuses softer SI materials unless told
        lines.append("soft_particles  yes")
    lines += [
        f"fix m1 all property/global youngsModulus peratomtype {num(young)}",
        f"fix m2 all property/global poissonsRatio peratomtype {num(poisson)}",
        f"fix m3 all property/global coefficientRestitution peratomtypepair 1 {num(restitution)}",
        f"fix m4 all property/global coefficientFriction peratomtypepair 1 {num(friction)}",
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
    lib = _common.posed(library, seed)
    path = _common.resolve(output, "in.liggghts")
    folder = os.path.dirname(os.path.abspath(path))
    sphere_dir = clump_folder(output)  # the output folder, or NAME_clumps/ next to an output file
    mp = lib.mass_properties()
    clumps, kw = world_clumps(lib, n_spheres, seed, clump, workers, progress, clumps)
    prot = max_protrusion(lib, clumps, kw)
    rb = lib.bounding_radii()
    rmin = min(float(r.min()) for _, r, _ in clumps)
    G = young / (2 * (1 + poisson))
    t_rayleigh = np.pi * rmin * np.sqrt(lib.density / G) / (0.1631 * poisson + 0.8766)
    dt = float(dt) if dt is not None else 0.2 * t_rayleigh
    fz = _common.floor_z(lib)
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
             f"# {clump_label(kw)}; max protrusion {100 * prot:.2f} % of the equivalent diameter.",
             ""]
    _liggghts_common(lines, lo, hi, young, poisson, restitution, friction, 0.1 * rmin)
    lines += ["pair_style gran model hertz tangential history", "pair_coeff * *", "",
              f"timestep {num(dt)}", "", f"fix gravi all gravity {num(gravity)} vector 0.0 0.0 -1.0",
              f"fix floor all wall/gran model hertz tangential history primitive type 1 zplane {num(fz)}", ""]
    # LIGGGHTS' absolute volume limits (template 1e-12 m^3, region 1e-10 m^3) reject sub-millimetre grains: set
    # both from the grains' own sizes
    template_limit = 1e-3 * 4.0 / 3.0 * np.pi * rmin ** 3
    region_limit = 1e-3 * float(np.min(2.0 * float(insert_tolerance) * rb)) ** 3
    for i, (centers, radii, Iw) in enumerate(clumps):
        rel = centers - lib.positions[i]
        file_path = os.path.join(sphere_dir, f"clump_{i + 1:04d}.txt")
        name = os.path.relpath(file_path, folder).replace(os.sep, "/")  # relative to the input's folder
        body = "".join(f"{num(x)} {num(y)} {num(z)} {num(r)}\n" for (x, y, z), r in zip(rel, radii))
        atomic_write_text(file_path,
                          f"# grain {_common.comment_text(lib.grain_ids[i])}: x y z r (m), world axes about the mass "
                          "centre\n" + body)
        files.append(file_path)
        total += len(radii)
        I = Iw
        lines.append(
            f"fix pts{i + 1} all particletemplate/multisphere {seeds[3 * i]} atom_type 1 "
            f"volume_limit {template_limit:.6e} density constant "
            f"{num(lib.density)} nspheres {len(radii)} ntry {int(ntry)} spheres file {name} scale 1.0 "
            f"type {i + 1} mass {num(mp['mass'][i])} use_volume inertia_tensor {num(I[0, 0])} {num(I[0, 1])} "
            f"{num(I[0, 2])} {num(I[1, 1])} {num(I[1, 2])} {num(I[2, 2])}")
        lines.append(f"fix pdd{i + 1} all particledistribution/discrete {seeds[3 * i + 1]} 1 pts{i + 1} 1.0")
    lines += ["", "fix ms all multisphere", ""]
    for i in range(n):
        p = lib.positions[i]
        h = float(insert_tolerance) * rb[i]
        lines.append(f"region ins{i + 1} block {num(p[0] - h)} {num(p[0] + h)} {num(p[1] - h)} {num(p[1] + h)} "
                     f"{num(p[2] - h)} {num(p[2] + h)} units box volume_limit {region_limit:.6e}")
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
    lib = _common.posed(library, seed)
    path = _common.resolve(output, "in.liggghts_superquadric")
    P = lib.params
    half = 0.5 * (P[:, 0:6:2] + P[:, 1:6:2])
    asym = np.abs(P[:, 0:6:2] - P[:, 1:6:2]) / (P[:, 0:6:2] + P[:, 1:6:2])
    e1 = np.minimum(P[:, 6], 1.0)
    e2 = np.minimum(P[:, 7], 1.0)
    clamped = np.flatnonzero((P[:, 6] > 1.0) | (P[:, 7] > 1.0))
    rb = lib.bounding_radii()
    fz = _common.floor_z(lib)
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
             f"region          domain block {num(lo[0])} {num(hi[0])} {num(lo[1])} {num(hi[1])} {num(lo[2])} "
             f"{num(hi[2])} units box",
             "create_box      1 domain", f"neighbor        {num(0.1 * rmin)} bin", "neigh_modify    delay 0", ""]
    if young < 5e6:  # LIGGGHTS refuses softer SI materials unless told (as in the multisphere export)
        lines.append("soft_particles  yes")
    lines += [
             f"fix m1 all property/global youngsModulus peratomtype {num(young)}",
             f"fix m2 all property/global poissonsRatio peratomtype {num(poisson)}",
             f"fix m3 all property/global coefficientRestitution peratomtypepair 1 {num(restitution)}",
             f"fix m4 all property/global coefficientFriction peratomtypepair 1 {num(friction)}", "",
             "pair_style gran model hertz tangential history surface superquadric", "pair_coeff * *", "",
             f"timestep {num(dt)}", f"fix gravi all gravity {num(gravity)} vector 0.0 0.0 -1.0",
             f"fix floor all wall/gran model hertz tangential history surface superquadric primitive type 1 "
             f"zplane {num(fz)}", ""]
    for i in range(len(lib)):
        p = lib.positions[i]
        q = lib.quaternions[i]
        a, b, c = half[i]
        lines += [f"create_atoms 1 single {num(p[0])} {num(p[1])} {num(p[2])} units box",
                  f"set atom {i + 1} shape {num(a)} {num(b)} {num(c)}",
                  f"set atom {i + 1} blockiness {num(2.0 / e2[i])} {num(2.0 / e1[i])}",
                  f"set atom {i + 1} density {num(lib.density)}",
                  f"set atom {i + 1} quat_direct {num(q[0])} {num(q[1])} {num(q[2])} {num(q[3])}"]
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


def _multisphere_targets(library, output):
    """Planned outputs of a liggghts-multisphere export: the input and one sphere file per grain."""
    files, _ = _common.single_file_targets(output, "in.liggghts")
    folder = clump_folder(output)
    return files + [os.path.join(folder, f"clump_{i + 1:04d}.txt") for i in range(len(library))], []


register_format(ExportFormat(
    "liggghts-multisphere", export_liggghts_multisphere,
    description="LIGGGHTS 3.8 input, one multisphere template per grain (exact mass and inertia tensor)",
    options=("n_spheres", "steps", "young", "seed", "clump", "workers", "progress"), default_name="in.liggghts",
    targets=_multisphere_targets, manifest_folder=clump_folder))
register_format(ExportFormat(
    "liggghts-superquadric", export_liggghts_superquadric,
    description="LIGGGHTS input with atom_style superquadric (symmetric approximation, eps clamped to <= 1)",
    options=("steps", "young", "seed"), default_name="in.liggghts_superquadric"))
