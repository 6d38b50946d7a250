"""Element tests on grain assemblies: expansion packing, isotropic consolidation and triaxial compression.

The pipeline lives in :mod:`dem.geomech` (one module per topic); this module keeps the names it had:

* :mod:`dem.geomech.config` -- :class:`TriaxialConfig`;
* :mod:`dem.geomech.grains` -- :func:`load_grains`, :func:`resolve_dt`, :data:`AUTO_DT_FRACTION`,
  :func:`critical_step`;
* :mod:`dem.geomech.boundaries` -- :func:`servo_gain`, :func:`cell_affine_modulus`, :data:`CELL_GAIN_SCALE`,
  :data:`CELL_GAIN_PRODUCT`;
* :mod:`dem.geomech.logs` -- :data:`LOG_COLUMNS`, :data:`STAGES`, :func:`read_log`;
* :mod:`dem.geomech.stages` -- :func:`expansion_packing`, :func:`consolidate`, :func:`shear`;
* :mod:`dem.geomech.specimen` -- :func:`save_specimen`, :func:`load_specimen`;
* :mod:`dem.geomech.plots` -- :func:`plot_triaxial`;
* :mod:`dem.geomech.triaxial` -- :func:`run_triaxial`, :func:`undrained_path` (and the pipeline's description).
"""
from .geomech.boundaries import CELL_GAIN_PRODUCT, CELL_GAIN_SCALE, cell_affine_modulus, servo_gain
from .geomech.config import RECORD_FORMAT, TriaxialConfig, creep_window
from .geomech.grains import AUTO_DT_FRACTION, critical_step, load_grains, resolve_dt
from .geomech.logs import LOG_COLUMNS, STAGES, read_log
from .geomech.plots import plot_triaxial
from .geomech.specimen import load_specimen, save_specimen
from .geomech.stages import consolidate, expansion_packing, shear
from .geomech.triaxial import run_triaxial, undrained_path

__all__ = ["TriaxialConfig", "resolve_dt", "AUTO_DT_FRACTION", "expansion_packing", "consolidate", "shear",
           "run_triaxial", "save_specimen", "load_specimen", "load_grains", "servo_gain", "LOG_COLUMNS", "read_log",
           "plot_triaxial", "creep_window", "undrained_path", "critical_step", "cell_affine_modulus", "STAGES",
           "RECORD_FORMAT", "CELL_GAIN_SCALE", "CELL_GAIN_PRODUCT"]
