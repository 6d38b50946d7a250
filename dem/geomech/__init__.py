"""Geomechanical element tests, one module per topic.

The triaxial pipeline (:mod:`dem.geomech.triaxial`, ``dem triaxial``) is built from :mod:`~dem.geomech.config`
(:class:`~dem.geomech.config.TriaxialConfig`), :mod:`~dem.geomech.grains` (grains, materials, time step),
:mod:`~dem.geomech.boundaries` (walls and periodic cell, drained and undrained), :mod:`~dem.geomech.stoprules`,
:mod:`~dem.geomech.stages` (expansion packing, consolidation, shear and the transitions between them),
:mod:`~dem.geomech.logs` (the live CSV logs), :mod:`~dem.geomech.records` (checkpoints and run records),
:mod:`~dem.geomech.specimen` (specimen files) and :mod:`~dem.geomech.plots`. The other loading paths and studies
reuse them: :mod:`~dem.geomech.oedometer` (K0 compression), :mod:`~dem.geomech.density` (specimens at a target
void ratio) and :mod:`~dem.geomech.envelope` (series at several confining stresses and their strength envelope).
:mod:`dem.triaxial` keeps the pipeline's public names.
"""
