"""Descriptors of raw grains: meshes, point clouds, labelled voxel images and CT volumes (segmented first)."""
import numpy as np

from .._validate import as_points
from ..segmentation import check_voxel_size, is_label_image, segment
from .definitions import form_columns, inertia_equivalent_dimensions, minimal_obb
from .table import DescriptorTable

__all__ = ["raw_row", "mesh_descriptors", "point_cloud_descriptors", "voxel_descriptors", "volume_descriptors"]


def raw_row(volume, area, inertia_unit, hull_volume, obb_ext):
    """The descriptor columns of one raw grain (volume, area, unit-density inertia (3, 3) about its centroid, hull
    volume, bounding-box edges (3,))."""
    pm = np.linalg.eigvalsh(inertia_unit)
    dims = inertia_equivalent_dimensions(pm, volume)[None, :]
    cols = form_columns(dims, np.array([volume]), np.array([area]), np.array([volume / hull_volume]),
                         np.asarray(obb_ext, dtype=np.float64)[None, :])
    return {k: v[0] for k, v in cols.items()}


def mesh_descriptors(mesh):
    """Descriptors (dict of scalars) of a closed triangle mesh (a ``trimesh.Trimesh`` or ``(vertices, faces)``)."""
    import trimesh

    if isinstance(mesh, tuple) and len(mesh) == 2:
        mesh = trimesh.Trimesh(vertices=np.asarray(mesh[0], float), faces=np.asarray(mesh[1], int), process=True)
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"mesh must be a trimesh.Trimesh or (vertices, faces), got {type(mesh).__name__}")
    if not mesh.is_watertight:
        raise ValueError("mesh is not watertight: volume and inertia are undefined")
    m = mesh.copy()
    if m.volume < 0:
        m.invert()
    vol = float(m.volume)
    if not vol > 0:
        raise ValueError("mesh encloses no volume")
    # trimesh's moment_inertia is about the centre of mass for density 1 (i.e. per unit density)
    inertia = np.asarray(m.moment_inertia, dtype=np.float64) / float(m.density)
    hull = float(m.convex_hull.volume)
    return raw_row(vol, float(m.area), inertia, hull, minimal_obb(m.vertices))


def point_cloud_descriptors(points):
    """Descriptors (dict) of a surface point cloud, through its convex hull (so ``convexity`` is 1 by construction).

    A point cloud bounds no volume by itself; volume, area and inertia are those of the convex hull, which
    over-estimates concave grains. Prefer :func:`mesh_descriptors` or :func:`voxel_descriptors` when available.
    """
    import trimesh


    p = as_points(points, min_points=4)
    hull = trimesh.convex.convex_hull(p)
    return mesh_descriptors(hull)


def voxel_descriptors(labels, voxel_size=1.0, min_voxels=27, labels_to_use=None):
    """Descriptor table of every labelled grain of a 3-D label image.

    Volume and inertia come from the voxels (each voxel a small cube, its own inertia included); the surface area
    from a marching-cubes mesh of the grain's mask; convexity is mesh volume over its convex-hull volume.

    Parameters
    ----------
    labels : (nz, ny, nx) int array
        0 = background.
    voxel_size : float or (3,) float
        Edge length(s) of a voxel in metres.
    min_voxels : int
        Grains with fewer voxels are skipped (surface area and inertia are meaningless for a handful of voxels).
    labels_to_use : sequence of int, optional

    Returns
    -------
    DescriptorTable
        With a ``label`` column.
    """
    import trimesh
    from scipy import ndimage
    from skimage import measure

    lab = np.asarray(labels)
    if lab.ndim != 3 or lab.dtype.kind not in "iu":
        raise ValueError(f"labels must be a 3-D integer array, got {lab.dtype} with shape {lab.shape}")
    vs = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (3,)).copy()
    if not np.all(vs > 0):
        raise ValueError("voxel_size must be > 0")
    # ids renumbered 1..n for find_objects (whose list is as long as the largest id: 2^31 would not fit)
    given, inverse = np.unique(np.where(lab > 0, lab, 0), return_inverse=True)
    compact = inverse.reshape(lab.shape).astype(np.int64) + (0 if given[0] == 0 else 1)
    given = given[given > 0]
    ids = given if labels_to_use is None else np.asarray(labels_to_use)
    slices = ndimage.find_objects(compact)
    rows, kept = [], []
    for lid in ids:
        k = int(np.searchsorted(given, lid))
        sl = slices[k] if k < len(given) and given[k] == lid and k < len(slices) else None
        if sl is None:
            continue
        mask = compact[sl] == k + 1
        nvox = int(mask.sum())
        if nvox < min_voxels:
            continue
        pad = np.pad(mask, 1).astype(np.float32)
        verts, faces, _, _ = measure.marching_cubes(pad, 0.5, spacing=tuple(vs))
        mesh = trimesh.Trimesh(verts, faces, process=True)
        idx = np.argwhere(mask).astype(np.float64) * vs
        vvox = float(np.prod(vs))
        vol = nvox * vvox
        c = idx - idx.mean(axis=0)
        second = (c.T @ c) * vvox + np.diag(vs ** 2 / 12.0) * vol
        inertia = np.trace(second) * np.eye(3) - second
        mvol = abs(float(mesh.volume))
        hull = float(mesh.convex_hull.volume)
        row = raw_row(vol, float(mesh.area), inertia, hull, minimal_obb(mesh.vertices))
        row["convexity"] = min(mvol / hull, 1.0) if hull > 0 else np.nan
        rows.append(row)
        kept.append(int(lid))
    if not rows:
        return DescriptorTable({"label": np.array([], dtype=int)})
    cols = {"label": np.array(kept)}
    for k in rows[0]:
        cols[k] = np.array([r[k] for r in rows])
    return DescriptorTable(cols)


def volume_descriptors(volume, voxel_size=1.0, labelled=None, threshold=None, min_voxels=None, return_info=False,
                       **segment_options):
    """Descriptor table of the grains of a CT volume: a label image as it is, a greyscale scan segmented first.

    A volume is a label image when ``labelled`` is True, or when it is None, no ``threshold`` is given and
    :func:`morpho.ct.is_label_image` recognises one (integer dtype, piecewise-constant regions, no grey ramps).
    Otherwise it is segmented as ``morpho fit --ct`` does (:func:`morpho.ct.segment`: threshold, watershed,
    field-of-view mask excluded, grains cut by the volume or the field of view and specks dropped) and the grains'
    watershed regions are described.

    Parameters
    ----------
    volume : (nx, ny, nz) array
    voxel_size : float
        Voxel edge in metres.
    labelled : bool, optional
    threshold : None, "midpoint", "otsu" or float
        Greyscale volumes (see :func:`morpho.ct.segment`).
    min_voxels : int, optional
        Smaller grains are skipped (default 27 for a label image, :func:`morpho.ct.segment`'s 200 for a scan).
    return_info : bool
        Also return a dict saying how the volume was read (``"labelled"``, ``"reason"``, ``"n_grains"``).
    **segment_options
        Further keyword arguments of :func:`morpho.ct.segment` (greyscale volumes).

    Returns
    -------
    DescriptorTable, or (DescriptorTable, dict) with ``return_info``
    """

    vs = check_voxel_size(voxel_size)
    vol = np.asarray(volume)
    if vol.ndim != 3:
        raise ValueError(f"expected a 3-D volume, got shape {vol.shape}")
    if labelled is None:
        labelled, reason = (False, "a threshold was given") if threshold is not None else \
            is_label_image(vol, return_reason=True)
    else:
        reason = "labelled=True" if labelled else "labelled=False"
        if labelled and threshold is not None:
            raise ValueError("threshold applies to greyscale volumes; a labelled volume is not thresholded")
    if labelled:
        if vol.dtype == bool or vol.dtype.kind not in "iu":
            raise TypeError(f"a label image must have an integer dtype, got {vol.dtype}")
        table = voxel_descriptors(vol, voxel_size=vs, min_voxels=27 if min_voxels is None else int(min_voxels))
    else:
        opts = dict(segment_options)
        if min_voxels is not None:
            opts["min_voxels"] = int(min_voxels)
        grains, labels = segment(vol, voxel_size=vs, threshold=threshold, labelled=False, return_labels=True,
                                 **opts)
        kept = np.array(sorted(g.label for g in grains), dtype=np.int64)
        table = voxel_descriptors(labels, voxel_size=vs, min_voxels=1, labels_to_use=kept) if kept.size else \
            DescriptorTable({"label": np.array([], dtype=int)})
    info = {"labelled": bool(labelled), "reason": reason, "n_grains": len(table)}
    return (table, info) if return_info else table
