"""Morphology descriptors of poly-superellipsoids and of raw grains (point clouds, meshes, labelled voxels).

Definitions (L >= I >= S are the principal dimensions, V the volume, A the surface area)
-----------------------------------------------------------------------------------------
* ``equivalent_diameter`` = (6 V / pi)^(1/3).
* Principal dimensions, two definitions:

  - ``major/middle/minor_axis_length``: full axis lengths ``2 a >= 2 b >= 2 c`` of the *inertia-equivalent ellipsoid*,
    the solid ellipsoid of the same volume-normalised principal moments (``I_1 = V (b^2 + c^2) / 5`` per unit
    density, hence ``a^2 = 5 (I_2 + I_3 - I_1) / (2 V)``). This is the definition of the Sand Atlas tables
    (checked: for the Ottawa grains the ellipsoid of those axes has the tabulated volume).
  - ``obb_l/obb_i/obb_s``: edge lengths of a bounding box. For a PSE the default box is aligned with the principal
    axes and exact (from the support function); ``obb="minimal"`` uses trimesh's minimum-volume oriented box of a
    mesh. For raw grains it is always the minimum-volume box.

* Zingg ratios from the inertia-equivalent ellipsoid: ``flatness = S / I``, ``elongation = I / L`` (the Sand Atlas
  convention); ``zingg_class`` with the 2/3 thresholds: ``"sphere"`` (equant, both >= 2/3), ``"disc"`` (oblate:
  elongation >= 2/3, flatness < 2/3), ``"rod"`` (prolate: elongation < 2/3, flatness >= 2/3), ``"blade"``.
* Kong & Fonseca (2018) indices: ``kf_elongation = 1 - I / L``, ``kf_flatness = 1 - S / I`` (0 for a sphere).
* Potticary et al. (2015) indices: ``potticary_elongation = (L - I) / (L + I + S)``,
  ``potticary_flatness = 2 (I - S) / (L + I + S)``.
* ``sphericity`` (Wadell true sphericity) = pi^(1/3) (6 V)^(2/3) / A; ``krumbein_sphericity`` = (I S / L^2)^(1/3).
* ``convexity`` = V / V(convex hull). Every PSE with eps1, eps2 in (0, 2) is convex, so it is exactly 1 there.
* PSE only: ``asymmetry_x/y/z`` = the eccentricities of paper Eq. 37, ``e = r+ / (r+ + r-)`` (0.5 = symmetric), and the
  squareness exponents ``eps1``, ``eps2``.
* Standard errors (PSE only, when the shape parameters have a covariance, e.g. from a fit): ``flatness_std``,
  ``elongation_std``, ``sphericity_std`` by linear propagation ``sqrt(g^T C g)`` of the 8 x 8 covariance ``C`` of
  ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)`` with the gradient ``g`` of each descriptor
  (:func:`pse_descriptor_std`).

The PSE surface area has no closed form: it is the area of the radially projected cube-grid mesh at two resolutions,
Richardson-extrapolated (the mesh area converges roughly as h^2; against resolution 160, the default resolution 48
was within 2e-4 relative for the shapes tried, including eps = 0.3 and eps = 1.9).

Tables are :class:`DescriptorTable` objects (an ordered mapping of column name -> (n,) array); all lengths in metres.

Modules
-------
This package re-exports the names below from its modules: :mod:`morpho.descriptors.table`
(:class:`DescriptorTable`), :mod:`morpho.descriptors.definitions` (the scalar definitions),
:mod:`morpho.descriptors.pse` (PSE batches, standard errors), :mod:`morpho.descriptors.raw` (meshes, point clouds,
voxels, CT volumes), :mod:`morpho.descriptors.sand_atlas` (:func:`read_sand_atlas_csv`) and
:mod:`morpho.descriptors.figures` (Zingg diagram, histograms).
"""
from .._atomic import atomic_write_text
from .definitions import (ZINGG_THRESHOLD, equivalent_diameter, inertia_equivalent_dimensions, shape_indices,
                          wadell_sphericity, zingg_class)
from .figures import descriptor_histograms, zingg_diagram
from .pse import principal_box_dimensions, pse_descriptor_std, pse_descriptors, surface_area_batch
from .raw import mesh_descriptors, point_cloud_descriptors, volume_descriptors, voxel_descriptors
from .sand_atlas import PLAUSIBLE_DIAMETER, read_sand_atlas_csv
from .table import DescriptorTable

__all__ = [
    "DescriptorTable", "ZINGG_THRESHOLD", "equivalent_diameter", "inertia_equivalent_dimensions", "shape_indices",
    "zingg_class", "wadell_sphericity", "surface_area_batch", "principal_box_dimensions", "pse_descriptors",
    "pse_descriptor_std",
    "mesh_descriptors", "point_cloud_descriptors", "voxel_descriptors", "volume_descriptors", "read_sand_atlas_csv",
    "zingg_diagram",
    "descriptor_histograms", "atomic_write_text",
]
