"""Geomechanical element tests built on :mod:`dem.triaxial`, one module per loading path or stage (e.g.
:mod:`dem.geomech.envelope`: series of triaxial tests at several confining stresses and their strength envelope)."""
