"""Specimen files: the consolidated specimen of a run for the peer codes (:func:`save_specimen`, ``.npz``) and
back (:func:`load_specimen`)."""
import math
import os

import numpy as np

from morpho.atomic import atomic_open

from ..cell import PeriodicCell
from ..materials import Material, pair_tables
from ..simulation import Simulation
from ..state import read_checkpoint
from .boundaries import CellBoundary, WallBoundary

__all__ = ["save_specimen", "load_specimen"]


def save_specimen(sim, path, confining, strain_rate, max_strain, friction=None):
    """Write the specimen of ``sim`` (grains in a box) for the peer codes (``.npz``, atomically).

    Keys: ``positions (n, 3)`` mass centres, ``quaternions (n, 4)`` shape frames (w, x, y, z), ``shapes (n, 8)``
    (eps1, eps2, rx+, rx-, ry+, ry-, rz+, rz-), ``radii (n,)`` (sphere radius, NaN for non-spheres), ``box_lo``,
    ``box_hi`` (3,) the inner wall planes, ``density``, ``kn``, ``kt`` (grain-grain, N/m), ``kn_wall``, ``kt_wall``
    (grain-wall, as the engine combines them), ``friction`` (grain-grain, ``friction`` if given else the current
    one), ``friction_wall``, ``damping`` (local), ``restitution``, ``dt``, ``confining`` (Pa), ``strain_rate``
    (1/s), ``max_strain``, ``gravity (3,)``, ``periodic`` (bool: ``box_lo``, ``box_hi`` are then the periodic cell,
    orthorhombic, and the wall entries those of the wall material the pipeline defines).
    """

    periodic = sim.state.has_cell
    b = CellBoundary(sim) if periodic else WallBoundary(sim)
    lo, hi = b.bounds()
    mats = sim.materials
    mi = sim.material_indices
    if len(set(mi.tolist())) != 1:
        raise ValueError("save_specimen needs a single grain material")
    g = int(mi[0])
    if periodic:
        names = [m.name for m in mats]
        wm = names.index("walls") if "walls" in names else g
    else:
        wm = sim.walls.plane(b.box[0]).material_index
    t = pair_tables(mats, sim.contact_model)
    sh = sim.shapes
    sph = sim.is_sphere
    data = {"positions": sim.positions, "quaternions": sim.quaternions,
            "shapes": np.column_stack([sh[:, 6:8], sh[:, :6]]),
            "radii": np.where(sph, sh[:, 0], np.nan),
            "box_lo": lo, "box_hi": hi, "density": np.float64(mats[g].density),
            "kn": np.float64(t["kn"][g, g]), "kt": np.float64(t["kt"][g, g]),
            "kn_wall": np.float64(t["kn"][g, wm]), "kt_wall": np.float64(t["kt"][g, wm]),
            "friction": np.float64(mats[g].friction if friction is None else friction),
            "friction_wall": np.float64(t["mu"][g, wm]), "damping": np.float64(sim.damping),
            "restitution": np.float64(t["restitution"][g, g]), "dt": np.float64(sim.dt),
            "confining": np.float64(confining), "strain_rate": np.float64(strain_rate),
            "max_strain": np.float64(max_strain), "gravity": np.asarray(sim.gravity, float),
            "periodic": np.bool_(periodic)}
    with atomic_open(path, "wb") as fh:     # (through the open file: np.savez appends no suffix)
        np.savez(fh, **data)


def load_specimen(path, threads=1):
    """A :class:`Simulation` of the specimen written by :func:`save_specimen` (grains at rest in the fixed box or
    the periodic cell, grain material named ``grains`` with the specimen's friction, walls ``walls``)."""

    path = os.fspath(path)
    d = read_checkpoint(path, what="specimen file")
    need = ("positions", "quaternions", "shapes", "box_lo", "box_hi", "density", "kn", "kt", "kn_wall", "kt_wall",
            "friction", "friction_wall", "damping", "restitution", "dt", "gravity")
    miss = [k for k in need if k not in d]
    if miss:
        raise ValueError(f"{path} is not a specimen file (missing {miss})")
    n = len(d["positions"]) if d["positions"].ndim else 0
    for k, shape in (("positions", (n, 3)), ("quaternions", (n, 4)), ("shapes", (n, 8)), ("box_lo", (3,)),
                     ("box_hi", (3,)), ("gravity", (3,))):
        if d[k].shape != shape or d[k].dtype.kind not in "fiu":
            raise ValueError(f"{path}: {k!r} is a {d[k].dtype} array of shape {d[k].shape}, expected {shape} numbers")
    for k in need[5:15]:
        if d[k].shape != () or d[k].dtype.kind not in "fiu":
            raise ValueError(f"{path}: {k!r} is a {d[k].dtype} array of shape {d[k].shape}, expected a number")
    kn, kt = float(d["kn"]), float(d["kt"])
    grains = Material(density=float(d["density"]), kn=kn, kt=kt, friction=float(d["friction"]),
                      restitution=float(d["restitution"]), name="grains")
    # the wall material whose harmonic combination with the grains gives kn_wall, kt_wall
    def partner(k, kw):
        if kw >= 2.0 * k * (1 - 1e-12):
            return math.inf
        return kw * k / (2.0 * k - kw)
    walls = Material(density=float(d["density"]), kn=partner(kn, float(d["kn_wall"])),
                     kt=partner(kt, float(d["kt_wall"])), friction=float(d["friction_wall"]),
                     restitution=float(d["restitution"]), name="walls")
    sh = d["shapes"]
    rows = np.column_stack([sh[:, 2:8], sh[:, 0:2]])
    periodic = bool(d.get("periodic", False))
    cell = None
    if periodic:
        cell = PeriodicCell(d["box_lo"], d["box_hi"])
    sim = Simulation(dt=float(d["dt"]), gravity=d["gravity"], contact_model="linear", damping=float(d["damping"]),
                     threads=threads, cell=cell)
    sim.add_particles(rows, d["positions"], d["quaternions"], material=grains)
    if periodic:
        sim.state.add_material(walls)     # the wall material is part of the specimen (save_specimen round trip)
    else:
        sim.add_box(d["box_lo"], d["box_hi"], material=walls)
    return sim
