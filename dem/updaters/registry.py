"""Registry of the compiled updaters: one :class:`UpdaterKind` entry per updater (pure data).

An updater is one Python module of :mod:`dem.updaters` (its :class:`~dem.updaters.Updater` subclass: validation,
table rows, checkpoint round trip) plus, for the compiled part, one ``dem/_upd_<name>.pxi`` defining

* ``cdef int <fire>(Sys* s, const long* tr, const int* ip, const double* dp, double* st) noexcept nogil`` -- one
  firing (``tr`` the trigger (period, phase, start, stop), ``ip`` / ``dp`` the row's int / double parameters, ``st``
  its state); returns 1 when it acted (counted in ``fired``), 0 when it had nothing to do;
* optionally ``cdef void <release>(Sys* s, const int* ip) noexcept nogil`` -- run once when the trigger's stop step
  is reached (the walls it drives stop, the cell gradient returns to 0);

and one entry in :data:`UPDATERS`. ``scripts/gen_engine.py`` generates from it ``dem/_updaters.pxi`` (the ids, the
includes, the dispatch of ``updaters_run`` and of the release, and the tables the engine checks rows with);
:data:`dem.updaters.KINDS`, the class lookup of :func:`dem.updaters.updater_from_dict` and the sync tests derive
from it.
"""
from dataclasses import dataclass

__all__ = ["UpdaterKind", "UPDATERS", "IPAR", "DPAR", "STATE"]

#: ints of parameters, doubles of parameters and doubles of state per row of the compiled table
IPAR, DPAR, STATE = 8, 12, 12


@dataclass(frozen=True)
class UpdaterKind:
    """One compiled updater.

    Parameters
    ----------
    name : str
        ``Updater.kind`` (key of :data:`dem.updaters.KINDS`).
    id : int
        Compiled id (> 0), C enum ``UPD_<cname>``.
    cname : str
        Suffix of the C enum.
    cls : str
        ``"module:Class"`` of its Python class.
    pxi : str
        Its compiled unit (``dem/<pxi>``, included by the generated ``dem/_updaters.pxi``).
    fire : str
        C function of one firing (signature in the module docstring).
    release : str or None
        C function run once at the stop step (None: nothing to undo).
    planes : tuple of int
        ``ipar`` slots holding plane indices (the engine checks them).
    optional_planes : tuple of int
        More plane slots, checked when the first of them is >= 0.
    needs_cell : str or None
        The engine refuses the row without a periodic cell (``"<needs_cell> needs a periodic cell"``).
    """

    name: str
    id: int
    cname: str
    cls: str
    pxi: str
    fire: str
    release: str = None
    planes: tuple = ()
    optional_planes: tuple = ()
    needs_cell: str = None
    doc: str = ""


UPDATERS = {
    "servo": UpdaterKind("servo", 1, "SERVO", "dem.updaters.wall_servo:WallServo", "_upd_servo.pxi", "upd_servo",
                         "release_servo", planes=(0,), optional_planes=(1, 2, 3, 4),
                         doc="stress-controlled plane"),
    "strain_rate": UpdaterKind("strain_rate", 2, "STRAIN", "dem.updaters.strain_rate:StrainRate",
                               "_upd_strain.pxi", "upd_strain", "release_strain", planes=(0, 1),
                               doc="two opposite planes at a true strain rate"),
    "radius_growth": UpdaterKind("radius_growth", 3, "GROWTH", "dem.updaters.radius_growth:RadiusGrowth",
                                 "_upd_growth.pxi", "upd_growth", doc="grains scaled about their mass centre"),
    "velocity_reset": UpdaterKind("velocity_reset", 4, "VRESET", "dem.updaters.velocity_reset:VelocityReset",
                                  "_upd_vreset.pxi", "upd_vreset", doc="velocities set to zero"),
    "cell_strain": UpdaterKind("cell_strain", 5, "CELL", "dem.updaters.cell_strain:CellStrainRate",
                               "_upd_cell_strain.pxi", "upd_cell_strain", "release_cell",
                               needs_cell="a cell strain rate", doc="prescribed deformation of the periodic cell"),
    "cell_servo": UpdaterKind("cell_servo", 6, "CELLSERVO", "dem.updaters.cell_servo:CellServo",
                              "_upd_cell_servo.pxi", "upd_cell_servo", "release_cell", needs_cell="a cell servo",
                              doc="periodic cell driven by stress / strain-rate goals"),
    "velocity_cap": UpdaterKind("velocity_cap", 7, "VCAP", "dem.updaters.velocity_cap:VelocityCap",
                                "_upd_vcap.pxi", "upd_vcap", doc="speed limit of every grain"),
}
