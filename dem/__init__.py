"""dem: a discrete element engine for poly-superellipsoid grains, with compiled (Cython) kernels.

``dem`` builds on :mod:`morpho` (shapes, mass properties); :mod:`morpho` never imports ``dem``.

Main entry points (imported lazily, so ``import dem`` stays light):

* :class:`dem.Simulation` -- particles, walls, contact laws, time stepping, energies, checkpoints;
* :class:`dem.Material` -- density, elastic constants, stiffnesses, friction, restitution;
* :class:`dem.PeriodicCell` -- periodic (sheared, deforming) cell of :class:`dem.Simulation` (``cell=``);
* :mod:`dem.writers` -- VTP/PVD frames, energies, checkpoints on step triggers;
* :mod:`dem.triggers` -- when writers and updaters run (:class:`dem.Periodic`, :class:`dem.AtTimes`,
  :class:`dem.LogSpaced`, :class:`dem.When`, ...); :mod:`dem.operations` -- :class:`dem.PythonUpdater` and the
  operations container ``sim.operations``;
* :mod:`dem.updaters` -- compiled updaters run inside the step loop (:class:`dem.WallServo`,
  :class:`dem.StrainRate`, :class:`dem.RadiusGrowth`, :class:`dem.VelocityReset`, :class:`dem.CellStrainRate`,
  :class:`dem.CellServo`, :class:`dem.VelocityCap`; every class of the registry ``dem.updaters.registry``);
* :mod:`dem.measure` -- stress (Love-Weber and boundary), fabric, coordination, porosity, unbalanced force
  (:func:`dem.measure.measure`);
* :mod:`dem.scene` -- TOML scenes (``dem run scene.toml``);
* :mod:`dem.demo` -- :func:`dem.demo.pack_library`, gravity packing of a grain library;
* :mod:`dem.triaxial` -- :func:`dem.run_triaxial` (``dem triaxial``): expansion packing, consolidation and
  triaxial compression of a grain library, with a live log, checkpoints and exact resume.
"""
import importlib
import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())

_LAZY = {
    "Simulation": ("dem.simulation", "Simulation"),
    "Material": ("dem.materials", "Material"),
    "PeriodicCell": ("dem.cell", "PeriodicCell"),
    "VTPWriter": ("dem.writers", "VTPWriter"),
    "EnergyWriter": ("dem.writers", "EnergyWriter"),
    "CheckpointWriter": ("dem.writers", "CheckpointWriter"),
    "CallbackWriter": ("dem.writers", "CallbackWriter"),
    "Trigger": ("dem.triggers", "Trigger"),
    "Periodic": ("dem.triggers", "Periodic"),
    "On": ("dem.triggers", "On"),
    "After": ("dem.triggers", "After"),
    "Before": ("dem.triggers", "Before"),
    "AtTimes": ("dem.triggers", "AtTimes"),
    "LogSpaced": ("dem.triggers", "LogSpaced"),
    "When": ("dem.triggers", "When"),
    "And": ("dem.triggers", "And"),
    "Or": ("dem.triggers", "Or"),
    "Not": ("dem.triggers", "Not"),
    "as_trigger": ("dem.triggers", "as_trigger"),
    "Operations": ("dem.operations", "Operations"),
    "PythonUpdater": ("dem.operations", "PythonUpdater"),
    "load_scene": ("dem.scene", "load_scene"),
    "run_scene": ("dem.scene", "run_scene"),
    "TriaxialConfig": ("dem.triaxial", "TriaxialConfig"),
    "run_triaxial": ("dem.triaxial", "run_triaxial"),
}
# every updater class of the registry (dem.WallServo, dem.VelocityCap, ...) is looked up in dem.updaters on first
# access, and ``__all__`` is computed on access too: a new updater needs no edit here

# submodules exposed as attributes on first access (``dem.measure.measure(sim)``)
_LAZY_MODULES = ("measure", "triaxial")



def _updater_names():
    return list(importlib.import_module("dem.updaters").updater_types())


def __getattr__(name):
    if name == "__all__":
        return list(_LAZY) + _updater_names() + list(_LAZY_MODULES) + ["__version__"]
    if name == "__version__":
        # one version for the toolkit: morpho's (morpho/_version.py), looked up on access (``import dem`` stays light)
        return importlib.import_module("morpho").__version__
    if name in _LAZY:
        mod, attr = _LAZY[name]
        value = getattr(importlib.import_module(mod), attr)
        globals()[name] = value
        return value
    if name in _LAZY_MODULES:
        return importlib.import_module(f"dem.{name}")
    if name[:1].isupper():
        updaters = importlib.import_module("dem.updaters")
        if name in updaters.updater_types():
            value = updaters.updater_types()[name]
            globals()[name] = value
            return value
    raise AttributeError(f"module 'dem' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | set(_updater_names()) | set(_LAZY_MODULES))
