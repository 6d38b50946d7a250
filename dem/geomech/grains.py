"""The grains of a specimen: rows drawn from a grain library (:func:`load_grains`), their fingerprint in the run
records, their volume-equivalent radii, the pipeline's grain and wall materials (:func:`specimen_materials`) and
the time step ``dt = "auto"`` resolves to (:func:`resolve_dt`)."""
import dataclasses
import hashlib
import math
import os

import numpy as np

from morpho.mass import mass_properties_batch

from ..demo import load_shape_rows
from ..materials import Material, pair_tables
from ..simulation import Simulation
from .config import number

__all__ = ["load_grains", "fingerprint", "equivalent_radii", "AUTO_DT_FRACTION", "resolve_dt", "critical_step",
           "specimen_materials", "pair_kn"]


def load_grains(library, n, seed=0, scale=1.0):
    """Shape rows of ``n`` grains drawn from a library, and the library density.

    Parameters
    ----------
    library : GrainLibrary, object with ``.params``, (m, 8) array, or a path (``.json`` / ``.parquet`` grain
        library, ``morpho-fit-results`` JSON, ``.npy`` / ``.csv`` of rows)
    n : int
        Grains wanted: a seeded subset of the rows when the library has at least ``n``, else the rows cycled.
    seed : int
    scale : float
        Multiplies the radii.

    Returns
    -------
    rows : (n, 8) float
    density : float
        The library density (2650 when it has none).
    """

    if isinstance(library, (str, os.PathLike)) and not os.path.exists(library):
        raise FileNotFoundError(f"grain library not found: {os.fspath(library)}")
    n = number(n, "n", lo=1, lo_open=False, integer=True)
    rows, density = load_shape_rows(library)
    if len(rows) == 0:
        raise ValueError("the grain library has no grains")
    rng = np.random.default_rng(seed)
    idx = rng.permutation(np.resize(np.arange(len(rows)), max(n, len(rows))))[:n]
    rows = rows[idx].copy()
    rows[:, :6] *= float(scale)
    return rows, float(density or 2650.0)


def fingerprint(rows, density):
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(rows, dtype=np.float64).tobytes())
    h.update(repr(float(density)).encode())
    return h.hexdigest()


def equivalent_radii(rows):

    vol = mass_properties_batch(rows, 1.0)["volume"]
    return (3.0 * vol / (4.0 * math.pi)) ** (1.0 / 3.0), vol


#: dt = "auto" is this fraction of the critical time step estimate (:meth:`dem.Simulation.critical_time_step`)
AUTO_DT_FRACTION = 0.2


def resolve_dt(config, rows, density):
    """``config`` with a numeric ``dt``: unchanged when it is a number; for ``dt = "auto"``,
    :data:`AUTO_DT_FRACTION` x :meth:`dem.Simulation.critical_time_step` of the 64 lightest grains of ``rows``
    (full size, the shear materials: friction on, so the tangential stiffness and the rotational mobility
    count)."""
    if config.dt != "auto":
        return config
    friction = max(config.friction_shear, config.friction_consolidation, 0.1)
    return dataclasses.replace(config, dt=AUTO_DT_FRACTION * critical_step(config, rows, density, friction))


def critical_step(config, rows, density, friction):
    """:meth:`dem.Simulation.critical_time_step` (s) of the 64 lightest full-size grains of ``rows`` (the lightest
    set it) with the pipeline's grain material of ``config`` at grain friction ``friction``."""
    grains, walls, _, vol = specimen_materials(dataclasses.replace(config, dt=1.0), rows, density)
    grains = dataclasses.replace(grains, friction=friction)
    k = min(len(rows), 64)
    light = np.argsort(vol)[:k]
    sim = Simulation(dt=1e-12, gravity=(0.0, 0.0, 0.0), damping=config.damping)
    sim.add_particles(rows[light], np.arange(k)[:, None] * np.array([1e3, 0.0, 0.0]), material=grains)
    return sim.critical_time_step()["dt_critical"]


def specimen_materials(config, rows, density):
    """The pipeline's grain and wall materials (module docstring of :mod:`dem.geomech.triaxial`), the grains'
    volume-equivalent radii and volumes: ``(grains, walls, r_eq, vol)``. The grain material carries the bond
    strengths of ``config`` when it has them (the walls never bond)."""
    r_eq, vol = equivalent_radii(rows)
    r_mean = float(np.mean(r_eq))
    kn = config.kn_over_r * r_mean
    kt = config.kt_over_r * r_mean
    bond = {}
    if config.bond_strength_normal is not None:
        bond = {"bond_strength_normal": config.bond_strength_normal, "bond_strength_shear": config.bond_strength_shear}
    grains = Material(density=density * config.density_scale, kn=kn, kt=kt,
                      friction=config.friction_consolidation, restitution=1.0, name="grains", **bond)
    walls = Material(density=density * config.density_scale, kn=kn, kt=kt, friction=config.friction_wall,
                     restitution=1.0, name="walls")
    return grains, walls, r_eq, vol


def pair_kn(a, b):
    return float(pair_tables([a, b], "linear")["kn"][0, 1])
