"""The wall motion-mode registry: how a wall of the compiled wall table moves.

Each mode has a compiled id (``MOTION_*`` of ``dem/_walls.pxi``) and, optionally, parameters stored in the wall's
``mpar`` row (at most :data:`MPAR_WIDTH` doubles). Adding a mode: an entry in :data:`MOTION_MODES` (and its
parameters in :data:`MOTION_PARAMS`) plus its case in ``wall_velocity`` of ``dem/_walls.pxi``.
"""
import numpy as np

__all__ = ["MOTION_MODES", "MOTION_PARAMS", "MPAR_WIDTH", "motion_id", "motion_name", "pack_motion_params"]

#: motion mode name -> compiled id (``MOTION_*`` of ``dem/_walls.pxi``)
MOTION_MODES = {"fixed": 0, "velocity": 1, "driven": 2, "sine": 3}
#: parameters of the modes that have some: name -> ((parameter, width), ...) in the order of the wall's ``mpar``
#: row (at most 8 doubles); a parameter named ``direction`` is normalised
MOTION_PARAMS = {
    # displacement amplitude (m) x (sin(omega t + phase) - sin(phase)) along the unit direction, omega in rad/s
    "sine": (("direction", 3), ("amplitude", 1), ("omega", 1), ("phase", 1)),
}
MPAR_WIDTH = 8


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
    spec = MOTION_PARAMS.get(mode, ())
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
