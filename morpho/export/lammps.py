"""LAMMPS export: a folder of rigid multisphere bodies (``fix rigid/small``) with our exact mass properties, granular
walls and a run script (``./run.sh [NPROCS]``); see :func:`export_lammps` for the conversions.
"""
import logging
import os
import sys

import numpy as np

from ..atomic import atomic_write_text
from . import _common
from ._common import num
from .clumps import clump_label, max_protrusion, world_clumps
from .lammps_run import LAMMPS_LOCATE, RUN_SH, lammps_styles
from .registry import ExportFormat, register_format

logger = logging.getLogger(__name__)

__all__ = ["export_lammps", "lammps_granular"]


def lammps_granular(young, poisson, restitution, friction):
    """The ``pair_coeff`` / ``fix wall/gran granular`` model string of the material (see export_lammps)."""
    return (f"hertz/material {num(young)} {num(restitution)} {num(poisson)} damping coeff_restitution "
            f"tangential mindlin NULL 1.0 {num(friction)}")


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
    lib = _common.posed(library, seed)
    v0 = _common.velocities(initial_velocity, len(lib))
    folder = os.fspath(output)
    if os.path.isfile(folder):
        raise ValueError(f"the LAMMPS export writes a folder of files; {folder!r} is a file")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "in.lammps")
    mp = lib.mass_properties()
    clumps, kw = world_clumps(lib, n_spheres, seed, clump, workers, progress, clumps)
    prot = max_protrusion(lib, clumps, kw)
    rb = lib.bounding_radii()
    rmin = min(float(r.min()) for _, r, _ in clumps)
    rmax_sphere = max(float(r.max()) for _, r, _ in clumps)
    G = young / (2 * (1 + poisson))
    t_rayleigh = np.pi * rmin * np.sqrt(lib.density / G) / (0.1631 * poisson + 0.8766)
    auto_dt = dt is None
    dt = float(dt_factor) * t_rayleigh if auto_dt else float(dt)
    fz = _common.floor_z(lib)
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
    model = lammps_granular(young, poisson, restitution, friction)
    files = []
    total = 0
    body_lines = []
    create = []
    for i, (centers, radii, Iw) in enumerate(clumps):
        rel = centers - lib.positions[i]
        m = float(mp["mass"][i])
        w = radii ** 3 / np.sum(radii ** 3)
        name = f"grain_{i + 1:04d}.mol"
        mol = [f"# grain {_common.comment_text(lib.grain_ids[i])}: {len(radii)} spheres in world-oriented axes about "
               "the exact mass centre "
               "(m, kg, kg m^2)", "",
               f"{len(radii)} atoms", f"{num(m)} mass", "0.0 0.0 0.0 com",
               f"{num(Iw[0, 0])} {num(Iw[1, 1])} {num(Iw[2, 2])} {num(Iw[0, 1])} {num(Iw[0, 2])} {num(Iw[1, 2])} inertia",
               "", "Coords", ""]
        mol += [f"{k + 1} {num(x)} {num(y)} {num(z)}" for k, (x, y, z) in enumerate(rel)]
        mol += ["", "Types", ""] + [f"{k + 1} 1" for k in range(len(radii))]
        mol += ["", "Diameters", ""] + [f"{k + 1} {num(2 * r)}" for k, r in enumerate(radii)]
        mol += ["", "Masses", ""] + [f"{k + 1} {num(m * wk)}" for k, wk in enumerate(w)]
        atomic_write_text(os.path.join(folder, name), "\n".join(mol) + "\n")
        files.append(os.path.join(folder, name))
        total += len(radii)
        x0 = lib.positions[i] + rel.mean(axis=0)
        create += [f"molecule        g{i + 1} {name}",
                   f"create_atoms    0 single {num(x0[0])} {num(x0[1])} {num(x0[2])} mol g{i + 1} {1000003 + i} "
                   "rotate 0.0 0.0 0.0 1.0 units box"]
        p = lib.positions[i]
        body_lines.append(f"{i + 1} {num(m)} {num(p[0])} {num(p[1])} {num(p[2])} {num(Iw[0, 0])} {num(Iw[1, 1])} "
                          f"{num(Iw[2, 2])} {num(Iw[0, 1])} {num(Iw[0, 2])} {num(Iw[1, 2])} "
                          f"{num(v0[i, 0])} {num(v0[i, 1])} {num(v0[i, 2])} 0 0 0 0 0 0")
    bodies = os.path.join(folder, "bodies.rigid")
    atomic_write_text(bodies, "# morpho: exact PSE mass, mass centre, world-axis inertia (ixx iyy izz ixy ixz iyz), "
                              "mass-centre velocity, zero angular momentum and image flags, by molecule ID\n"
                      + f"{n}\n" + "\n".join(body_lines) + "\n")
    files.append(bodies)
    walls = [f"fix             floor all wall/gran granular {model} zplane {num(wlo[2])} NULL"]
    if side_walls:
        walls += [f"fix             wallx all wall/gran granular {model} xplane {num(wlo[0])} {num(whi[0])}",
                  f"fix             wally all wall/gran granular {model} yplane {num(wlo[1])} {num(whi[1])}"]
    dt_note = (f"{dt_factor:g} x the Rayleigh time of the smallest sphere (r {rmin:.4g} m)" if auto_dt else "given")
    lines = [f"# LAMMPS input generated by morpho: {n} poly-superellipsoid grains as rigid multisphere bodies.",
             "# Run from this folder:  ./run.sh [NPROCS]   (= mpirun -np NPROCS lmp -in in.lammps)",
             "# Bodies: molecule templates grain_XXXX.mol (world-oriented axes about the exact mass centre);",
             "# bodies.rigid sets the exact PSE mass, mass centre and full inertia tensor (fix rigid/small infile).",
             f"# Clumps: at most {n_spheres} spheres per grain, morpho.clump.sphere_clump mode \"{clump}\":",
             f"# {clump_label(kw)}; max protrusion {100 * prot:.2f} % of the equivalent diameter.",
             f"# Material: E {young:g} Pa, nu {poisson:g}, restitution {restitution:g}, friction {friction:g}.",
             f"# dt {dt:.6g} s: {dt_note}.", "",
             "units           si",
             "atom_style      hybrid sphere bond",
             "atom_modify     map array",
             "boundary        f f fm",
             "newton          off",
             f"comm_modify     vel yes cutoff {num(comm_cut)}",
             f"region          domain block {num(lo[0])} {num(hi[0])} {num(lo[1])} {num(hi[1])} {num(lo[2])} {num(hi[2])} "
             "units box",
             "create_box      1 domain bond/types 1 extra/bond/per/atom 0",
             "mass            * 1.0",
             ""] + create + [
             "",
             f"neighbor        {num(skin)} bin",
             "neigh_modify    delay 0 every 1 check yes exclude molecule/intra all",
             "pair_style      granular",
             f"pair_coeff      * * {model}",
             "",
             "group           nogravity empty",
             f"fix             gravi nogravity gravity {num(gravity)} vector 0.0 0.0 -1.0",
             "fix             bodies all rigid/small molecule infile bodies.rigid gravity gravi"
             + (f" langevin 0.0 0.0 {num(damping_time)} {7919 + int(seed)}" if damping_time is not None else "")
             ] + walls + [
             "",
             f"timestep        {num(dt)}",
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
    atomic_write_text(run, RUN_SH.format(python=sys.executable, locate=LAMMPS_LOCATE.strip("\n"), input="in.lammps"))
    os.chmod(run, 0o755)
    files.append(run)
    logger.info("lammps: %d grains, %d spheres (%s), dt %.3g s", n, total, clump_label(kw), dt)
    return {"files": files, "input": path, "run_script": run, "bodies": bodies, "n_grains": n,
            "n_spheres_total": total, "dt": dt, "clump": kw, "max_protrusion_rel": prot,
            "masses": [float(x) for x in mp["mass"]],
            "principal_moments": [sorted(map(float, x)) for x in mp["principal_moments"]]}


def _lammps_targets(library, output):
    """Planned outputs of a LAMMPS export: always a folder of its own (input deck, rigid-body infile, run script,
    one template a grain)."""
    out = _common.folder_only(output, "lammps", "a folder (input deck, body file, run script, one template a grain)")
    names = ["in.lammps", "bodies.rigid", "run.sh"] + [f"grain_{i + 1:04d}.mol" for i in range(len(library))]
    return [os.path.join(out, n) for n in names], []


register_format(ExportFormat(
    "lammps", export_lammps, description="LAMMPS input folder: rigid multisphere bodies, exact mass properties, "
    "granular walls, run script",
    options=("n_spheres", "steps", "young", "seed", "clump", "workers", "progress", "shape", "restitution"),
    targets=_lammps_targets, manifest_folder=os.fspath))
