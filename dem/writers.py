"""Outputs on step triggers: ParaView frames (VTP + PVD series), energies (CSV + plot), checkpoints, callbacks.

A writer is any object with a ``trigger`` (a :class:`dem.triggers.Trigger`; or, as before, an integer ``every``:
steps between firings) and a ``write(sim)`` method; optional ``start(sim)`` and ``close(sim)`` are called at the
beginning and end of :meth:`dem.Simulation.run`. The writers here take ``every=N`` (``Periodic(N)``) or
``trigger=`` (e.g. ``dem.LogSpaced()``, ``dem.AtTimes([...])``, ``dem.When(cond, every=100)``).

The VTP frames are written by :mod:`morpho.vtk` (the one VTP implementation of the project, no ``vtk`` package):
one merged triangulated ``PolyData`` per frame (every grain meshed from its exact surface, see
:meth:`morpho.PolySuperellipsoid.mesh`) with the per-grain cell arrays of :func:`grain_fields` (``grain_id``,
``velocity``, ``speed``, ``angular_velocity``, ``coordination_number``), in VTK's XML "binary" (base64) encoding;
a ``.pvd`` collection indexes the frames by time. The contact forces are a second dataset beside it
(:func:`write_contacts_vtp`, one segment per contact along its branch vector, with the force vector and its
magnitudes as cell data), with its own ``.pvd``: open both series in ParaView.
All files are written atomically (temporary file + rename).
"""
import csv
import io
import logging
import os

import numpy as np

from morpho import vtk as _vtk
from morpho.atomic import atomic_open, atomic_path
from morpho.validate import check_int

from ._measure_ref import branch_vectors
from .triggers import Periodic, as_trigger

logger = logging.getLogger(__name__)

__all__ = ["VTPWriter", "EnergyWriter", "CheckpointWriter", "CallbackWriter", "write_vtp", "read_vtp",
           "write_pvd", "plot_energies", "grain_meshes", "grain_fields", "contact_network", "write_contacts_vtp",
           "read_contacts_vtp", "write_frame", "ENERGY_KEYS"]

ENERGY_KEYS = ("time", "step", "kinetic_translational", "kinetic_rotational", "potential", "elastic",
               "dissipated", "wall_work", "total")


def atomic_write(path, data, mode="w"):
    """Write ``data`` (text with ``mode="w"``, bytes with ``"wb"``) to ``path`` atomically."""
    with atomic_open(path, mode) as fh:
        fh.write(data)


_atomic_write = atomic_write    # (the older private name)


def _check_every(every):
    return check_int(every, "every", lo=1)


# ------------------------------------------------------------------------------------------------ VTP
# One implementation for morpho and dem: morpho.vtk (meshes with their cache, VTP/PVD writing and reading).
grain_meshes = _vtk.grain_meshes
read_vtp = _vtk.read_vtp
write_pvd = _vtk.write_pvd


def write_vtp(path, vertices, faces, cell_data=None, point_data=None, encoding="binary", precision="single"):
    """Write a triangulated PolyData ``.vtp`` atomically: :func:`morpho.vtk.write_vtp` with the frame defaults
    (base64 binary, UInt64 headers, single precision).

    Parameters
    ----------
    path : str or Path
    vertices : (V, 3) float
    faces : (F, 3) int
    cell_data, point_data : dict of name -> (F,) / (F, k) resp. (V,) / (V, k) arrays
    encoding : {"binary", "ascii"}
    precision : {"single", "double"}
    """
    _vtk.write_vtp(path, vertices, faces, cell_data=cell_data, point_data=point_data, encoding=encoding,
                   precision=precision)


def grain_fields(sim, contacts=None):
    """Per-grain fields of a frame, (N,) / (N, 3) arrays by grain (insertion index).

    Parameters
    ----------
    sim : dem.Simulation
    contacts : dict, optional
        ``sim.contacts()`` when already at hand.

    Returns
    -------
    dict
        ``grain_id`` (N,) int, ``velocity`` (N, 3) m/s, ``speed`` (N,), ``angular_velocity`` (N, 3) rad/s (world
        frame), ``coordination_number`` (N,) int (particle-particle contacts, as
        :meth:`dem.Simulation.coordination_numbers`).
    """
    n = sim.n_particles
    c = sim.contacts() if contacts is None else contacts
    pair = c["kind"] == 0
    z = np.bincount(c["i"][pair], minlength=n) + np.bincount(c["j"][pair], minlength=n)
    vel = sim.velocities
    return {"grain_id": np.arange(n), "velocity": vel, "speed": np.linalg.norm(vel, axis=1),
            "angular_velocity": sim.angular_velocities, "coordination_number": z.astype(np.int64)}


def contact_network(sim, contacts=None):
    """The active contacts as segments along their branch vectors, for a ParaView dataset.

    A particle pair is the segment from the mass centre of ``i`` to that of its partner (through the periodic image
    the engine used, so it may leave the cell); a wall contact the segment from the mass centre to the contact point.

    Parameters
    ----------
    sim : dem.Simulation
    contacts : dict, optional
        ``sim.contacts()`` when already at hand.

    Returns
    -------
    points : (2 m, 3) float
        Start and end of each segment (m active contacts).
    lines : (m, 2) int
    cell_data : dict of (m,) / (m, 3) arrays
        ``force`` (N, exerted by ``i`` on its partner), ``force_magnitude``, ``normal_force`` (signed normal
        component), ``tangential_force`` (magnitude), ``normal``, ``contact_point``, ``overlap`` (m), ``kind``
        (0 particle, 1 plane, 2 triangle), ``particle_i``, ``partner`` (particle, plane or triangle index).
    """
    c = sim.contacts() if contacts is None else contacts
    m = len(c["i"])
    x = sim.state.engine.arrays["x"]    # the engine's mass centres: the frame of the meshes (geometric centres) of the same step
    start = x[c["i"]] if m else np.zeros((0, 3))
    end = start + (branch_vectors(sim, c) if m else np.zeros((0, 3)))
    f = np.asarray(c["force"], float).reshape(-1, 3)
    nrm = np.asarray(c["normal"], float).reshape(-1, 3)
    fn = np.asarray(c["normal_force"], float)
    ft = f - (np.einsum("ij,ij->i", f, nrm))[:, None] * nrm
    cell = {"force": f, "force_magnitude": np.linalg.norm(f, axis=1), "normal_force": fn,
            "tangential_force": np.linalg.norm(ft, axis=1), "normal": nrm,
            "contact_point": np.asarray(c["point"], float).reshape(-1, 3), "overlap": np.asarray(c["overlap"], float),
            "kind": np.asarray(c["kind"], np.int64), "particle_i": np.asarray(c["i"], np.int64),
            "partner": np.asarray(c["j"], np.int64)}
    points = np.empty((2 * m, 3))
    points[0::2] = start
    points[1::2] = end
    return points, np.arange(2 * m, dtype=np.int64).reshape(-1, 2), cell


def write_contacts_vtp(path, sim, contacts=None):
    """Write the contact network of :func:`contact_network` to a ``.vtp`` (segments, cell data per contact).

    In ParaView: colour by ``force_magnitude`` (Tube filter with radius by it for force chains), or Cell Centers
    then Glyph oriented by ``force`` for arrows. Returns the number of contacts written.
    """
    points, lines, cell = contact_network(sim, contacts)
    _vtk.write_lines_vtp(path, points, lines, cell_data=cell)
    return len(lines)


def read_contacts_vtp(path):
    """Read a file of :func:`write_contacts_vtp`: ``(points (2m, 3), lines (m, 2), cell_data)``."""
    points, lines, cell, _ = _vtk.read_lines_vtp(path)
    return points, lines, cell


def write_frame(sim, out_dir, name, resolution=6, contacts=True):
    """Write one ParaView frame of ``sim``: ``<name>.vtp`` (the grain surfaces with :func:`grain_fields` as cell
    data) and, with ``contacts``, ``<name>_contacts.vtp`` (:func:`write_contacts_vtp`).

    Returns
    -------
    dict
        ``grains``, ``contacts`` (file names, ``contacts`` None without), ``n_contacts``, ``n_triangles``.
    """
    os.makedirs(out_dir, exist_ok=True)
    c = sim.contacts()
    v, f, g = grain_meshes(sim.shapes, sim.geometric_centres, sim.quaternions, resolution)
    fields = grain_fields(sim, c)
    write_vtp(os.path.join(out_dir, name + ".vtp"), v, f, cell_data={k: a[g] for k, a in fields.items()})
    out = {"grains": name + ".vtp", "contacts": None, "n_contacts": None, "n_triangles": int(len(f))}
    if contacts:
        out["n_contacts"] = write_contacts_vtp(os.path.join(out_dir, name + "_contacts.vtp"), sim, c)
        out["contacts"] = name + "_contacts.vtp"
    return out


class _Triggered:
    """A writer's schedule: ``trigger`` (a :class:`dem.triggers.Trigger`); ``every`` is the period of a plain
    ``Periodic(N)`` trigger (None for other triggers), and setting it sets ``trigger = Periodic(every)``."""

    def _set_schedule(self, every, trigger, default_every=None):
        if trigger is not None:
            if every is not None:
                raise ValueError("give either every= or trigger=, not both")
            self.trigger = as_trigger(trigger)
        elif every is not None:
            self.trigger = Periodic(_check_every(every))
        elif default_every is not None:
            self.trigger = Periodic(default_every)
        else:
            raise ValueError(f"{type(self).__name__} needs every= (steps between frames) or trigger=")

    @property
    def every(self):
        t = self.trigger
        return t.period if isinstance(t, Periodic) and t.phase == 0 else None

    @every.setter
    def every(self, value):
        self.trigger = Periodic(_check_every(value))


class VTPWriter(_Triggered):
    """Write one merged ``.vtp`` of all grains when the trigger fires and keep ``<prefix>.pvd`` up to date.

    Parameters
    ----------
    out_dir : str or Path
    every : int, optional
        Steps between frames (``Periodic(every)``); give this or ``trigger``.
    prefix : str
        File stem: frames ``<prefix>_<step>.vtp`` and the series ``<prefix>.pvd``.
    resolution : int
        Mesh resolution per grain (12 resolution^2 triangles).
    walls : bool
        Also write the triangle-mesh walls into ``<prefix>_walls_<step>.vtp`` frames (when the scene has any).
    trigger : dem.triggers.Trigger or int, optional
        When to write (instead of ``every``).
    contacts : bool
        Also write the contact forces of each frame, ``<prefix>_contacts_<step>.vtp`` (:func:`write_contacts_vtp`),
        indexed by ``<prefix>_contacts.pvd``.

    Cell arrays of the grain frames (:func:`grain_fields`): ``grain_id`` (insertion index), ``velocity`` (3),
    ``speed``, ``angular_velocity`` (3), ``coordination_number``.
    """

    def __init__(self, out_dir, every=None, prefix="grains", resolution=6, walls=True, trigger=None, contacts=True):
        self.out_dir = os.fspath(out_dir)
        self._set_schedule(every, trigger)
        if not isinstance(prefix, str) or not prefix or os.sep in prefix:
            raise ValueError("prefix must be a plain file stem")
        self.prefix = prefix
        self.resolution = int(resolution)
        self.walls = bool(walls)
        self.contacts = bool(contacts)
        self.entries = []
        self.files = []
        self.contact_entries = []
        self.contact_files = []

    def start(self, sim):
        os.makedirs(self.out_dir, exist_ok=True)

    def write(self, sim):
        c = sim.contacts()
        v, f, g = grain_meshes(sim.shapes, sim.geometric_centres, sim.quaternions, self.resolution)
        fields = grain_fields(sim, c)
        name = f"{self.prefix}_{sim.step:08d}.vtp"
        write_vtp(os.path.join(self.out_dir, name), v, f, cell_data={k: a[g] for k, a in fields.items()})
        self.entries.append((sim.time, name))
        self.files.append(os.path.join(self.out_dir, name))
        if self.contacts:
            cname = f"{self.prefix}_contacts_{sim.step:08d}.vtp"
            write_contacts_vtp(os.path.join(self.out_dir, cname), sim, c)
            self.contact_entries.append((sim.time, cname))
            self.contact_files.append(os.path.join(self.out_dir, cname))
            write_pvd(os.path.join(self.out_dir, self.prefix + "_contacts.pvd"), self.contact_entries)
        eng = sim.state.current_engine
        if self.walls and eng is not None and len(eng.arrays["tri"]):
            tri = eng.arrays["tri"].reshape(-1, 3)
            wname = f"{self.prefix}_walls_{sim.step:08d}.vtp"
            write_vtp(os.path.join(self.out_dir, wname), tri, np.arange(len(tri)).reshape(-1, 3))
        write_pvd(os.path.join(self.out_dir, self.prefix + ".pvd"), self.entries)


class EnergyWriter(_Triggered):
    """Record :meth:`dem.Simulation.energies` when the trigger fires; on close write the CSV (and a plot).

    Parameters
    ----------
    path : str or Path, optional
        CSV file; nothing is written when None (the records stay in :attr:`records`).
    every : int, optional
        Steps between records (default 100 when no ``trigger`` is given).
    plot : str or Path, optional
        PNG path of the energy plot written at close.
    trigger : dem.triggers.Trigger or int, optional
        When to record (instead of ``every``).
    """

    def __init__(self, path=None, every=None, plot=None, trigger=None):
        self.path = None if path is None else os.fspath(path)
        self._set_schedule(every, trigger, default_every=100)
        self.plot_path = None if plot is None else os.fspath(plot)
        self.records = []

    def write(self, sim):
        self.records.append(sim.energies())

    def as_arrays(self):
        """dict of (n,) arrays over the recorded frames."""
        return {k: np.array([r[k] for r in self.records]) for k in ENERGY_KEYS}

    def close(self, sim):
        if self.path is not None:
            buf = io.StringIO()
            w = csv.writer(buf)
            w.writerow(ENERGY_KEYS)
            for r in self.records:
                w.writerow([repr(r[k]) for k in ENERGY_KEYS])
            atomic_write(self.path, buf.getvalue())
        if self.plot_path is not None and self.records:
            plot_energies(self.as_arrays(), self.plot_path)


def plot_energies(e, path, title="Energies", x="step"):
    """Plot energy curves (dict of arrays as from :meth:`EnergyWriter.as_arrays`) to a PNG (matplotlib Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs = np.asarray(e[x], float)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    ax = axes[0]
    for k, lab in (("kinetic_translational", "kinetic (translation)"), ("kinetic_rotational", "kinetic (rotation)"),
                   ("elastic", "elastic (springs)")):
        y = np.asarray(e[k], float)
        ax.plot(xs, np.where(y > 0, y, np.nan), label=lab)
    ax.set_yscale("log")
    ax.set_xlabel(x)
    ax.set_ylabel("energy (J)")
    ax.legend()
    ax.set_title(title + ": kinetic and elastic")
    ax = axes[1]
    pot = np.asarray(e["potential"], float)
    ax.plot(xs, pot - pot[0], label="potential - initial")
    ax.plot(xs, np.asarray(e["dissipated"], float), label="dissipated (cumulative)")
    tot = np.asarray(e["total"], float)
    ax.plot(xs, tot - tot[0], label="total - initial")
    ax.set_xlabel(x)
    ax.set_ylabel("energy (J)")
    ax.legend()
    ax.set_title("balance")
    fig.tight_layout()
    save_png(fig, path, dpi=120)


def save_png(fig, path, dpi=110):
    """Write the matplotlib figure ``fig`` to ``path`` as PNG, atomically, and close it (also on failure)."""
    import matplotlib.pyplot as plt

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)


class CheckpointWriter(_Triggered):
    """Save a restartable checkpoint ``<prefix>_<step>.npz`` every ``every`` steps or when ``trigger`` fires (see
    :meth:`dem.Simulation.save_checkpoint`); ``keep`` limits how many recent files are kept."""

    def __init__(self, out_dir, every=None, prefix="checkpoint", keep=None, trigger=None):
        self.out_dir = os.fspath(out_dir)
        self._set_schedule(every, trigger)
        self.prefix = prefix
        self.keep = None if keep is None else int(keep)
        self.files = []

    def write(self, sim):
        path = os.path.join(self.out_dir, f"{self.prefix}_{sim.step:08d}.npz")
        sim.save_checkpoint(path)
        self.files.append(path)
        if self.keep is not None:
            while len(self.files) > self.keep:
                old = self.files.pop(0)
                if os.path.exists(old):
                    os.remove(old)


class CallbackWriter(_Triggered):
    """Call ``fn(sim)`` every ``every`` steps (default 1) or when ``trigger`` fires (to change the state, prefer
    :class:`dem.PythonUpdater`, which runs before the writers of a step)."""

    def __init__(self, fn, every=None, trigger=None):
        if not callable(fn):
            raise TypeError("fn must be callable")
        self.fn = fn
        self._set_schedule(every, trigger, default_every=1)

    def write(self, sim):
        self.fn(sim)
