"""Gravity packing of grains in a box: the paper's section 6.1 scene and the packing stage of the end-to-end demo.

:func:`pack` drops grains from a jittered grid into a box with frictionless stiff walls (linear law, local damping),
writes a VTP/PVD series, the energy CSV and plot, matplotlib snapshots and a ``summary.json`` (packing fraction,
coordination number, rest check, grains outside the box). :func:`pack_library` takes a grain library (anything with
``.params``, an (n, 8) array or a saved :class:`morpho.library.GrainLibrary` path) and scales the box and the
stiffness to the grain size; :func:`paper_packing` builds the 500 random PSEs of the paper.
"""
import json
import logging
import math
import os
import time

import numpy as np

from morpho.library import GrainLibrary
from morpho.mass import mass_properties_batch
from morpho.transforms import random_quaternions

from ._validate import as_shapes
from .contact import bounding_radius
from .materials import Material
from .render import render_grains
from .simulation import Simulation
from .writers import EnergyWriter, VTPWriter, atomic_write, plot_energies

logger = logging.getLogger(__name__)

__all__ = ["paper_shapes", "pack", "pack_library", "paper_packing", "render_snapshot", "packing_fraction",
           "load_shape_rows"]


def paper_shapes(n, seed=0, lx=0.1, l_range=(0.02, 0.1), e_range=(0.2, 0.8), eps_range=(0.4, 1.6)):
    """(n, 8) random PSE rows of paper section 6.1 (Eq. 37): ``rx+ = lx ex``, ``rx- = lx (1 - ex)``, ...

    ``lx`` fixed, ``ly, lz`` uniform in ``l_range``, eccentricities in ``e_range``, both eps in ``eps_range``.
    """
    rng = np.random.default_rng(seed)
    ly = rng.uniform(*l_range, n)
    lz = rng.uniform(*l_range, n)
    e = rng.uniform(*e_range, (n, 3))
    eps = rng.uniform(*eps_range, (n, 2))
    return np.column_stack([lx * e[:, 0], lx * (1 - e[:, 0]), ly * e[:, 1], ly * (1 - e[:, 1]),
                            lz * e[:, 2], lz * (1 - e[:, 2]), eps])


def packing_fraction(sim, lo, hi, margin=None, details=False):
    """Solid fraction of the packed bed: grain volume in a window [floor, z_cut] over the box area times its height.

    The free surface is excluded: ``z_cut = z_top - margin`` with ``z_top`` the highest mass centre and ``margin``
    one mean grain size (volume-equivalent diameter) by default; grain volumes are counted by their mass centres.
    The window is never empty: when the bed is shallower than two grain sizes above the floor (``z_cut`` below
    ``floor + margin``), the fraction is taken over the whole bed instead, up to the highest grain top (mass centre
    plus bounding radius), and ``details`` reports ``"whole_bed"``.

    Returns
    -------
    float or (float, dict)
        The packing fraction; with ``details=True`` also ``{"window": (z0, z1), "method": "below_surface" |
        "whole_bed", "n_grains": grains counted}``.
    """
    x = sim.positions
    mats = sim.materials
    dens = {mats[k].density for k in set(sim.material_indices.tolist())}
    if len(dens) != 1:
        raise ValueError("packing_fraction needs a single particle density")
    rho = dens.pop()
    vol = sim.masses / rho
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    size = float(np.mean((6.0 * vol / np.pi) ** (1.0 / 3.0)))
    margin = size if margin is None else float(margin)
    area = float((hi[0] - lo[0]) * (hi[1] - lo[1]))
    z_cut = float(x[:, 2].max()) - margin
    if z_cut - lo[2] > margin:
        sel = x[:, 2] < z_cut
        method = "below_surface"
    else:
        z_cut = float(np.max(x[:, 2] + sim.bounding_radii))
        sel = np.ones(len(x), bool)
        method = "whole_bed"
    phi = float(vol[sel].sum() / (area * (z_cut - lo[2])))
    if details:
        return phi, {"window": (float(lo[2]), z_cut), "method": method, "n_grains": int(sel.sum())}
    return phi


def render_snapshot(sim, path, lo, hi, title="", resolution=4, elev=12, azim=-60):
    """Render the grains of ``sim`` to a PNG framed on the grains, the box [lo, hi] drawn faintly around them
    (:func:`dem.render.render_grains`; returns its report: axes limits, grain extent, triangles drawn)."""
    return render_grains(sim.shapes, sim.geometric_centres, sim.quaternions, path, box=(lo, hi), title=title,
                         resolution=resolution, elev=elev, azim=azim)


def _positive_steps(n_steps, name="n_steps"):
    """``n_steps`` as a positive int (a packing of zero or negative steps has no state to report)."""
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"{name} must be a positive number of steps, got {n_steps!r}")
    return int(n_steps)


def _grid_positions(n, nx, ny, spacing, lo, rng, jitter=0.05):
    nz = int(math.ceil(n / (nx * ny)))
    ii, jj, kk = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    idx = np.column_stack([ii.ravel(), jj.ravel(), kk.ravel()])
    idx = idx[np.lexsort((idx[:, 0], idx[:, 1], idx[:, 2]))][:n]
    pos = np.asarray(lo, float) + (idx + 0.5) * np.asarray(spacing, float)
    pos += rng.uniform(-jitter, jitter, pos.shape) * np.asarray(spacing, float)
    return pos


def pack(params, out_dir, box, grid, n_steps, dt, material, wall_material, damping=0.3, seed=0,
         snapshots=(), vtp_every=None, energy_every=None, resolution=6, render_resolution=4, threads=1,
         progress=None, rest_speed=None, label="packing"):
    """Drop grains from a jittered grid into a box under gravity and report on the packing.

    Parameters
    ----------
    params : (n, 8) float
        Grain shapes.
    out_dir : str or Path
        Output folder: ``vtp/grains.pvd`` + frames (grain surfaces with velocity, angular velocity, coordination
        number, grain id), ``vtp/grains_contacts.pvd`` + frames (contact forces,
        :func:`dem.writers.write_contacts_vtp`), ``energies.csv``, ``energies.png``, ``snapshot_<step>.png``
        (framed on the grains, :func:`render_snapshot`), ``summary.json``.
    box : ((3,), (3,))
        Box corners ``lo``, ``hi``.
    grid : (int, int)
        Grains per layer along x and y; layers are stacked upwards from the floor.
    n_steps : int
        Positive.
    dt : float
    material, wall_material : Material
    damping : float
        Local damping coefficient.
    seed : int
        Orientation and jitter seed (uniform random rotations).
    snapshots : sequence of int
        Steps at which a rendered PNG is written.
    vtp_every, energy_every : int, optional
        Defaults: ``n_steps // 20`` and ``n_steps // 200``.
    rest_speed : float, optional
        Speed below which a grain counts as at rest (default: 1% of ``sqrt(g d)`` with ``d`` the mean size).

    Returns
    -------
    dict
        The summary (also written to ``summary.json``).
    """
    n_steps = _positive_steps(n_steps)
    params = np.asarray(params, float)
    lo, hi = (np.asarray(b, float) for b in box)
    n = len(params)
    nx, ny = int(grid[0]), int(grid[1])
    nz = int(math.ceil(n / (nx * ny)))
    rng = np.random.default_rng(seed)
    spacing = np.array([(hi[0] - lo[0]) / nx, (hi[1] - lo[1]) / ny, (hi[2] - lo[2]) / nz])
    pos = _grid_positions(n, nx, ny, spacing, lo, rng)
    quats = random_quaternions(n, seed=rng.integers(2 ** 31))
    sim = Simulation(dt=dt, gravity=(0.0, 0.0, -9.81), contact_model="linear", damping=damping, threads=threads)
    sim.add_particles(params, pos, quats, material=material)
    sim.add_box(lo, hi, material=wall_material)
    # the grid cells must hold the grains: check bounding radii against the spacing
    rad = sim.bounding_radii
    if np.any(2 * rad > spacing.min() * 1.0001):
        logger.warning("some grains (bounding diameter %.3g) exceed the grid spacing %.3g; initial overlaps",
                       2 * rad.max(), spacing.min())
    os.makedirs(out_dir, exist_ok=True)
    vtp_every = vtp_every or max(1, n_steps // 20)
    energy_every = energy_every or max(1, n_steps // 200)
    vtp = VTPWriter(os.path.join(out_dir, "vtp"), vtp_every, resolution=resolution)
    ew = EnergyWriter(os.path.join(out_dir, "energies.csv"), energy_every)
    snaps = sorted(set(int(s) for s in snapshots if 0 <= int(s) <= n_steps))

    t0 = time.time()
    done = 0
    snap_files = []
    marks = sorted(set(snaps + [n_steps]))
    for m in marks:
        if m > done:
            sim.run(m - done, writers=[vtp, ew], progress=progress)
            done = m
        if m in snaps:
            f = os.path.join(out_dir, f"snapshot_{m:06d}.png")
            render_snapshot(sim, f, lo, hi, title=f"step {m}", resolution=render_resolution)
            snap_files.append(f)
    wall = time.time() - t0
    e = ew.as_arrays()
    plot_energies(e, os.path.join(out_dir, "energies.png"), title=label)
    x = sim.positions
    v = sim.velocities
    size = float(np.mean(2 * rad))
    rest_speed = 0.01 * math.sqrt(9.81 * size) if rest_speed is None else float(rest_speed)
    outside = int(np.sum(np.any((x < lo) | (x > hi), axis=1)))
    # also grains whose geometric centre left the box (a stronger check than the mass centre alone)
    outside_geo = int(np.sum(np.any((sim.geometric_centres < lo) | (sim.geometric_centres > hi), axis=1)))
    z = sim.coordination_numbers()
    c = sim.contacts()
    phi, phi_win = packing_fraction(sim, lo, hi, details=True)
    speeds = np.linalg.norm(v, axis=1)
    en = sim.energies()
    summary = {
        "label": label, "accuracy": sim.accuracy, "n_grains": n, "n_steps": int(n_steps), "dt": dt, "time_s": sim.time,
        "box_lo": lo.tolist(), "box_hi": hi.tolist(), "grid": [nx, ny, nz],
        "wall_clock_s": wall, "particle_steps_per_s": n * n_steps / wall if wall > 0 else None,
        "packing_fraction": phi, "packing_fraction_window": phi_win,
        "mean_coordination": float(z.mean()), "mean_coordination_rattlers_excluded":
            float(z[z > 1].mean()) if np.any(z > 1) else 0.0,
        "n_contacts_particle": int(np.sum(c["kind"] == 0)), "n_contacts_wall": int(np.sum(c["kind"] != 0)),
        "max_speed": float(speeds.max()), "mean_speed": float(speeds.mean()), "rest_speed": rest_speed,
        "at_rest": bool(speeds.max() < rest_speed), "grains_outside_box": outside,
        "geometric_centres_outside_box": outside_geo,
        "bed_height": float(x[:, 2].max() - lo[2]),
        "final_energies": en, "kinetic_final_over_max":
            float((e["kinetic_translational"][-1] + e["kinetic_rotational"][-1])
                  / max(1e-300, np.max(e["kinetic_translational"] + e["kinetic_rotational"]))),
        "timings": sim.timings(),
        "files": {"pvd": os.path.relpath(os.path.join(out_dir, "vtp", "grains.pvd"), out_dir),
                  "contacts_pvd": os.path.relpath(os.path.join(out_dir, "vtp", "grains_contacts.pvd"), out_dir),
                  "energies_csv": "energies.csv", "energies_png": "energies.png",
                  "snapshots": [os.path.basename(f) for f in snap_files]},
    }
    atomic_write(os.path.join(out_dir, "summary.json"), json.dumps(summary, indent=2, default=float))
    logger.info("%s: %d grains, %d steps in %.1f s; packing fraction %.3f, coordination %.2f, at rest %s",
                label, n, n_steps, wall, summary["packing_fraction"], summary["mean_coordination"],
                summary["at_rest"])
    summary["simulation"] = sim
    return summary


def _load_params(library_or_params):
    obj = library_or_params
    density = None
    if isinstance(obj, (str, os.PathLike)):
        p = os.fspath(obj)
        if p.endswith(".npy"):
            obj = np.load(p)
        elif p.endswith((".csv", ".txt")):
            obj = np.loadtxt(p, delimiter="," if p.endswith(".csv") else None, ndmin=2)
        else:
            obj = GrainLibrary.load(p)
    if hasattr(obj, "params"):
        density = getattr(obj, "density", None)
        obj = obj.params
    rows = as_shapes(np.asarray(obj, float))
    if density is not None:
        density = float(np.mean(density))
    return rows, density


def load_shape_rows(library_or_params):
    """Shape rows and density of a grain library: a :class:`morpho.library.GrainLibrary` (or its path), an object
    with ``.params``, an ``(n, 8)`` array or a ``.npy`` / ``.csv`` / ``.txt`` file of rows.

    Returns
    -------
    rows : (n, 8) float
        Validated rows (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2).
    density : float or None
        The library's mean density, None when it has none.
    """
    return _load_params(library_or_params)


def pack_library(library_or_params, out_dir, n_steps=None, seed=0, n_grains=None, grid=None, density=None,
                 friction=0.3, damping=0.3, scale=1.0, snapshots=None, threads=1, progress=None, resolution=6,
                 depth=4.0, restitution=0.3, impact_overlap=0.1):
    """Gravity packing of a grain library in a box sized to the grains (the demo's packing stage).

    Parameters
    ----------
    library_or_params : GrainLibrary, object with ``.params``, (n, 8) array, or a path
        (``.npy``/``.csv`` of rows, ``.parquet``/folder of a saved :class:`morpho.library.GrainLibrary`).
    out_dir : str or Path
    n_steps : int, optional
        Default: four free-fall times of the box height (the bed is checked for rest at the end).
    seed : int
    n_grains : int, optional
        Number of grains to drop (library rows are cycled / subsampled, seeded); default: all rows.
    grid : (int, int), optional
        Grains per layer of the drop grid; default: the box floor is sized so that the settled bed is about
        ``depth`` mean grain sizes deep (solid fraction 0.55 assumed), and filled with cells of one largest
        bounding diameter.
    density : float, optional
        Default: the library's density, else 2650.
    friction, damping : float
    scale : float
        Multiply all radii (e.g. to turn voxel units into metres).
    snapshots : sequence of int, optional
        Default: 0, n/3, 2n/3, n.
    depth : float
        Target bed depth in mean grain sizes (volume-equivalent diameters).
    restitution : float
        Restitution of grain-grain and grain-wall impacts (viscous damping of the linear law).
    impact_overlap : float
        Largest overlap, in mean grain sizes, of a mean grain hitting the floor after falling the box height;
        sets ``kn``. Walls have the grains' stiffness (frictionless).

    The time step is ``0.15 sqrt(m_min / kn)`` (below the engine's 0.2 stability bound).

    Returns
    -------
    dict
        Summary (see :func:`pack`); the file layout is ``out_dir/vtp/grains.pvd`` (+ frames),
        ``energies.csv``, ``energies.png``, ``snapshot_*.png``, ``summary.json``.
    """
    if n_steps is not None:
        n_steps = _positive_steps(n_steps)
    rows, lib_density = _load_params(library_or_params)
    rows = rows.copy()
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
    if not (math.isfinite(float(depth)) and float(depth) >= 1.0):
        raise ValueError(f"depth must be >= 1 grain size, got {depth!r}")
    if not 0.0 < float(impact_overlap) <= 0.5:
        raise ValueError(f"impact_overlap must lie in (0, 0.5], got {impact_overlap!r}")
    rows[:, :6] *= float(scale)
    rng = np.random.default_rng(seed)
    if n_grains is not None:
        n_grains = int(n_grains)
        if n_grains < 1:
            raise ValueError("n_grains must be >= 1")
        idx = rng.permutation(np.resize(np.arange(len(rows)), max(n_grains, len(rows))))[:n_grains]
        rows = rows[idx]
    n = len(rows)
    if density is not None:
        rho = float(density) if isinstance(density, (int, float)) and not isinstance(density, bool) else math.nan
        if not (math.isfinite(rho) and rho > 0):
            raise ValueError(f"density must be a positive number (kg/m^3), got {density!r}")
    else:
        rho = float(lib_density) if lib_density is not None else 2650.0
        if not (math.isfinite(rho) and rho > 0):
            raise ValueError(f"the library's density must be a positive number (kg/m^3), got {lib_density!r}")
    mp = mass_properties_batch(rows, rho)
    rb = bounding_radius(rows, about=mp["centroid"])
    cell = 2.0 * float(rb.max()) * 1.05
    m = mp["mass"]
    size = float(np.mean((6 * mp["volume"] / np.pi) ** (1 / 3)))
    if grid is None:
        # floor area for a bed `depth` grain sizes deep at solid fraction 0.55
        side = math.sqrt(float(mp["volume"].sum()) / (0.55 * depth * size))
        k = max(1, int(side // cell))
        grid = (k, k)
    nx, ny = int(grid[0]), int(grid[1])
    if nx < 1 or ny < 1:
        raise ValueError(f"grid must hold >= 1 grain per layer, got {grid!r}")
    nz = int(math.ceil(n / (nx * ny)))
    lo = np.zeros(3)
    hi = np.array([nx * cell, ny * cell, nz * cell])
    v_impact = math.sqrt(2.0 * 9.81 * hi[2])
    kn = float(np.mean(m)) * v_impact ** 2 / (impact_overlap * size) ** 2
    dt = 0.15 * math.sqrt(float(m.min()) / kn)
    if n_steps is None:
        n_steps = int(math.ceil(4.0 * math.sqrt(2.0 * hi[2] / 9.81) / dt))
    mat = Material(density=rho, kn=kn, kt=0.7 * kn, friction=friction, restitution=restitution, name="grains")
    wall = Material(density=rho, kn=kn, kt=0.7 * kn, friction=0.0, restitution=restitution, name="walls")
    if snapshots is None:
        snapshots = (0, n_steps // 3, 2 * n_steps // 3, n_steps)
    logger.info("pack_library: %d grains, grid %d x %d x %d, box %s m, kn %.3g N/m, dt %.3g s, %d steps", n, nx, ny,
                nz, hi, kn, dt, n_steps)
    return pack(rows, out_dir, (lo, hi), (nx, ny), int(n_steps), dt, mat, wall, damping=damping, seed=seed,
                snapshots=snapshots, threads=threads, progress=progress, resolution=resolution,
                label="library packing")


def paper_packing(out_dir, n_steps=35000, seed=0, snapshots=(0, 15000, 25000, 35000), threads=1, progress=None):
    """The paper's section 6.1 gravity packing: 500 PSEs, 5 x 5 x 20 grid, 1 x 1 x 4 m box, kn 1e5, kt 7e4,
    friction 0.1, frictionless 10x stiffer walls, local damping 0.3, dt 5e-5 s."""
    params = paper_shapes(500, seed=seed)
    mat = Material(density=2650.0, kn=1e5, kt=7e4, friction=0.1, name="grains")
    wall = Material(density=2650.0, kn=1e6, kt=7e5, friction=0.0, name="walls")
    return pack(params, out_dir, ((0.0, 0.0, 0.0), (1.0, 1.0, 4.0)), (5, 5), n_steps, 5e-5, mat, wall,
                damping=0.3, seed=seed, snapshots=snapshots, threads=threads, progress=progress,
                label="paper 6.1 packing")
