"""The wall motion-mode registry: how a wall of the compiled wall table moves.

Each mode is one :class:`MotionMode` entry of :data:`MODES`: its compiled id (``MOTION_<cname>``), its parameters
stored in the wall's ``mpar`` row (at most :data:`MPAR_WIDTH` doubles) and, for a mode that computes its velocity,
its compiled unit ``dem/_motion_<name>.pxi`` defining
``cdef inline void <function>(const Sys* s, int w, const double* p, double* out) noexcept nogil`` (``p`` the wall's
``mpar`` row, ``out`` the velocity (3) over the step from ``s.time``); a mode without a function moves with the
velocity in the table (prescribed, or written by a compiled updater). ``scripts/gen_engine.py`` generates from it
``dem/_motions.pxi`` (the ids, the includes and the dispatch ``wall_velocity``); :data:`MOTION_MODES` and
:data:`MOTION_PARAMS` derive from it. Adding a mode: its ``.pxi`` plus one entry here, then
``python scripts/gen_engine.py``.
"""
from dataclasses import dataclass

import numpy as np

__all__ = ["MotionMode", "MODES", "MOTION_MODES", "MOTION_PARAMS", "MPAR_WIDTH", "motion_id", "motion_name",
           "pack_motion_params"]

#: doubles of motion parameters per wall (``WALL_MPAR`` of ``dem/_walls.pxi``)
MPAR_WIDTH = 8


@dataclass(frozen=True)
class MotionMode:
    """One wall motion mode.

    Parameters
    ----------
    name : str
        The mode's name (:meth:`dem.Simulation.set_wall_motion`).
    id : int
        Compiled id, C enum ``MOTION_<cname>``.
    cname : str
        Suffix of the C enum.
    params : tuple of (str, int)
        ``(parameter, width)`` in the order of the ``mpar`` row (a parameter named ``direction`` is normalised).
    pxi : str or None
        Compiled unit defining ``function`` (None: a built-in of ``dem/_motion_basic.pxi`` or the table velocity).
    function : str or None
        C function giving the wall's velocity (None: the velocity in the table).
    """

    name: str
    id: int
    cname: str
    params: tuple = ()
    pxi: str = None
    function: str = None
    doc: str = ""


MODES = {
    "fixed": MotionMode("fixed", 0, "FIXED", function="motion_fixed", doc="never moves"),
    "velocity": MotionMode("velocity", 1, "VELOCITY", doc="prescribed velocity (the table's)"),
    "driven": MotionMode("driven", 2, "DRIVEN", doc="velocity written by a compiled updater"),
    # displacement amplitude (m) x (sin(omega t + phase) - sin(phase)) along the unit direction, omega in rad/s
    "sine": MotionMode("sine", 3, "SINE", (("direction", 3), ("amplitude", 1), ("omega", 1), ("phase", 1)),
                       "_motion_sine.pxi", "motion_sine", doc="sinusoidal oscillation along a direction"),
}

#: motion mode name -> compiled id (``MOTION_*`` of the generated ``dem/_motions.pxi``)
MOTION_MODES = {name: m.id for name, m in MODES.items()}
#: parameters of the modes that have some: name -> ((parameter, width), ...) in the order of the wall's ``mpar``
#: row (at most 8 doubles); a parameter named ``direction`` is normalised
MOTION_PARAMS = {name: m.params for name, m in MODES.items() if m.params}


def motion_id(mode):
    """Compiled id of the motion mode ``mode`` (ValueError naming the known modes otherwise)."""
    if not isinstance(mode, str) or mode not in MOTION_MODES:
        raise ValueError(f"unknown wall motion mode {mode!r}; choose from {sorted(MOTION_MODES)}")
    return MOTION_MODES[mode]


def motion_name(mode_id):
    for name, k in MOTION_MODES.items():
        if k == int(mode_id):
            return name
    raise ValueError(f"unknown wall motion id {mode_id!r}")


def pack_motion_params(mode, params):
    """The ``mpar`` row (8,) of mode ``mode`` from the keyword parameters ``params`` (all required)."""
    spec = MODES[mode].params if mode in MODES else ()
    names = [n for n, _ in spec]
    extra = sorted(set(params) - set(names))
    if extra:
        raise TypeError(f"motion mode {mode!r} takes the parameters {names}, got unknown {extra}")
    row = np.zeros(MPAR_WIDTH)
    k = 0
    for name, width in spec:
        if name not in params:
            raise TypeError(f"motion mode {mode!r} needs the parameter {name!r}")
        try:
            val = np.asarray(params[name], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise TypeError(f"{name} must be numeric") from None
        if val.shape != (width,) or not np.all(np.isfinite(val)):
            raise ValueError(f"{name} must be {'a finite number' if width == 1 else f'a finite {width}-vector'}")
        if name == "direction":
            nrm = float(np.linalg.norm(val))
            if nrm == 0.0:
                raise ValueError("direction must be non-zero")
            val = val / nrm
        row[k:k + width] = val
        k += width
    return row
