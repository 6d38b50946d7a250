"""Compiled updaters: operations that change the state inside the compiled step loop (no Python per step).

Register them with :meth:`dem.Simulation.add_updater`. Each has a **trigger** in steps: ``every=`` (period),
``start=`` (first step; the phase defaults to it, so the updater fires at ``start, start + every, ...``) and
``stop=`` (first step at which it no longer fires; ``None``: never stops), or ``trigger=`` an object with a
``compiled()`` method returning ``(period, phase, start, stop)`` (``stop`` -1 or None for never; e.g. the
triggers of :mod:`dem.triggers`) or an int period. It fires at step ``t`` (``t`` steps done) when
``start <= t < stop`` and ``t = phase (mod period)``.

When: updaters run at **one point** of the step (``dem/_updaters.pxi``): at its start, once the forces of the current
state are valid and before the first kick, in the order they were added. An updater firing at step ``t`` reads the
state left by step ``t - 1`` -- a servo the wall force of the last evaluation -- and what it writes acts in the step
``t -> t + 1``: a driven wall moves with its new velocity in this step's drift, grown grains get their forces
recomputed before the kick, reset velocities are kicked from zero.

* :class:`WallServo` -- stress-controlled planes (as YADE's ``TriaxialStressController``, with a user gain);
* :class:`StrainRate` -- two opposite planes moved apart (or together) at a true strain rate ``d ln L / dt``;
* :class:`RadiusGrowth` -- every grain scaled about its mass centre at fixed density (expansion packing);
* :class:`VelocityReset` -- linear and angular velocities set to zero;
* :class:`CellStrainRate` -- prescribed deformation of the periodic cell;
* :class:`CellServo` -- the periodic cell driven by stress or strain-rate goals per component (as YADE's
  ``PeriTriaxController``).

:attr:`Updater.fired` counts the firings in compiled code (a test that the loop never returned to Python).

Adding an updater: one module here (its :class:`Updater` subclass with ``kind``, ``_compile``, ``_params`` and
``_restore``), its compiled part ``dem/_upd_<name>.pxi`` and one entry of :data:`dem.updaters.registry.UPDATERS`;
then ``python scripts/gen_engine.py`` (``dem/_updaters.pxi``: ids, includes, dispatch, release) and rebuild.
:data:`KINDS`, :func:`updater_from_dict` and the engine's checks derive from the registry.
"""
import importlib

from .base import Updater, compile_trigger, table_rows
from .cell_servo import CELL_COMPONENTS, CellServo
from .cell_strain import CellStrainRate
from .radius_growth import RadiusGrowth
from .registry import DPAR, IPAR, STATE, UPDATERS
from .strain_rate import StrainRate
from .velocity_reset import VelocityReset
from .wall_servo import WallServo

__all__ = ["Updater", "WallServo", "StrainRate", "RadiusGrowth", "VelocityReset", "CellStrainRate", "CellServo",
           "updater_from_dict", "updater_types", "compile_trigger", "KINDS", "UPDATERS", "CELL_COMPONENTS", "IPAR", "DPAR", "STATE"]


def _resolve(ref):
    mod, _, name = ref.partition(":")
    return getattr(importlib.import_module(mod), name)


# every registered class is a name of this package (a new updater needs no edit here)
for _entry in UPDATERS.values():
    _cls = _resolve(_entry.cls)
    globals().setdefault(_cls.__name__, _cls)
    if _cls.__name__ not in __all__:
        __all__.append(_cls.__name__)

#: compiled ids by ``Updater.kind`` (from the registry :data:`UPDATERS`; tests check them against dem._engine)
KINDS = {name: entry.id for name, entry in UPDATERS.items()}

def updater_types():
    """dict: the registered updater classes by name (the ``type`` of :meth:`Updater.to_dict`), from
    :data:`UPDATERS`."""
    return {cls.__name__: cls for cls in (_resolve(e.cls) for e in UPDATERS.values())}


def updater_from_dict(d):
    """An updater from :meth:`Updater.to_dict` (its trigger kept as the compiled tuple): the class the registry
    names for ``d["type"]`` restores itself (:meth:`Updater.from_dict`)."""
    if not isinstance(d, dict):
        raise TypeError(f"an updater record must be a dict, got {type(d).__name__}")
    types = updater_types()
    cls = types.get(d.get("type"))
    if cls is None:
        raise ValueError(f"unknown updater type {d.get('type')!r}; known: {sorted(types)}")
    return cls.from_dict(d)
