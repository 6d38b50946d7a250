"""Grain libraries: tables of poly-superellipsoids with optional poses, exact mass properties and descriptors.

Conventions
-----------
* ``params`` rows are ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)`` in metres; ``density`` in kg/m^3.
* Poses are optional. ``positions`` (n, 3) are world positions of the *mass centres*; ``quaternions`` (n, 4), scalar
  first ``(w, x, y, z)``, rotate *shape-frame* vectors into the world. A shape-frame point ``x`` (geometric frame,
  origin at the octant centre) is at ``position + R(q) (x - centroid)`` in the world.
* Mass properties (:meth:`GrainLibrary.mass_properties`) are exact closed forms about the mass centre, with the
  principal frame given as a rotation ``R_p`` with ``v_shape = R_p v_principal``; the world orientation of the
  principal frame is ``q * q(R_p)`` (:meth:`GrainLibrary.principal_quaternions_world`).

Files
-----
``save(path)`` / ``load(path)``: ``.json`` (small libraries; floats written with their shortest round-trip repr) or
``.parquet`` (columnar, pyarrow, float64 columns). Both round-trip bit-exactly and are written atomically.

Generation (always seeded)
--------------------------
* :meth:`GrainLibrary.from_distribution`: paper Eq. 37 with uniform parameter ranges (presets from the paper's
  packing and triaxial examples), scaled to a size distribution (fixed size, a range, or a :class:`SieveCurve`).
* :meth:`GrainLibrary.from_fit_results` + :meth:`GrainLibrary.resample_fitted`: a Gaussian copula of the fitted
  parameters in log/logit space keeps their correlations.
* :meth:`GrainLibrary.match_descriptors`: shapes whose inertia-equivalent flatness, elongation and equivalent
  diameter reproduce rows resampled from a real sand table (Sand Atlas CSV); the KS distances are reported.

Modules
-------
This package re-exports the names below from its modules:

* :mod:`morpho.library.grains`: the :class:`GrainLibrary` container (fields, poses, mass properties, descriptors);
* :mod:`morpho.library.files`: JSON / Parquet / CSV files and the neutral ``morpho-grains`` JSON;
* :mod:`morpho.library.generate`: :class:`SieveCurve`, :data:`PRESETS`, generation from parameter distributions;
* :mod:`morpho.library.fits`: libraries from fit results, their covariances, resampling by a Gaussian copula;
* :mod:`morpho.library.match`: matching a Sand Atlas descriptor table, :func:`ks_distance`;
* :mod:`morpho.library.fields`: field names and the checks of file fields.
"""
from .fields import PARAM_NAMES
from .files import FORMAT, VERSION
from .fits import canonical_params as _canonicalize  # noqa: F401  (the older private name)
from .generate import OTTAWA_20_30, PRESETS, SieveCurve
from .grains import GrainLibrary
from .match import ks_distance

__all__ = ["GrainLibrary", "SieveCurve", "OTTAWA_20_30", "PRESETS", "ks_distance"]
