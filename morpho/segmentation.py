"""CT volumes to grains, the image side of :mod:`morpho.ct`: load, denoise, threshold, split, extract surfaces.

Coordinates: array index ``(i, j, k)`` (the order of the array axes; for a TIFF stack read by tifffile that is
``(slice, row, column)``) maps to the physical point ``voxel_size * (i, j, k)`` (the voxel centre), so the
physical x axis is array axis 0. All lengths returned are in the unit of ``voxel_size``.

A volume is taken as a label image (each positive integer one grain) when :func:`is_label_image` recognises one
(integer dtype, piecewise-constant regions, no grey ramps) or when the caller says so (``labelled=True``); any
other volume is greyscale. Pipeline of :func:`segment` for a greyscale volume:

0. a field-of-view mask (a constant fill, usually 0, connected to the border and well below the grey values;
   :func:`field_of_view_mask`) is excluded from the statistics below and its grains are dropped as cut;
1. Gaussian denoising (``denoise_sigma`` voxels; 0 disables);
2. threshold: half-way between the two phases found by Otsu's method (default), Otsu's or a given grey value; grains are brighter than pores (``invert=True`` otherwise);
3. touching grains are split by a watershed of the negated Euclidean distance transform, seeded by its local
   maxima at least ``min_distance`` voxels apart (the distance map is smoothed first, which suppresses
   over-segmentation of elongated grains);
4. grains cut by the volume boundary and specks below ``min_voxels`` are dropped;
5. each grain's surface is extracted by marching cubes at the threshold on the denoised grey values (neighbouring
   grains masked out), which places it with sub-voxel accuracy where partial-volume blur is present; for a
   labelled volume the label mask is smoothed and contoured at 0.5 instead.

Each :class:`Grain` keeps its voxel mask and voxel volume for validation of a fit.
"""
import logging
import os
from dataclasses import dataclass, field

import numpy as np

from ._atomic import atomic_path

logger = logging.getLogger(__name__)

__all__ = ["Grain", "load_volume", "save_volume", "segment", "extract_grain", "otsu_threshold", "midpoint_threshold",
           "is_label_image", "field_of_view_mask", "grey_level", "class_mode", "check_voxel_size"]


@dataclass
class Grain:
    """One segmented grain.

    Attributes
    ----------
    label : int
        Label in the segmented volume.
    points : (n, 3) float
        Sub-voxel surface points (marching-cubes vertices), physical units.
    faces : (m, 3) int
        Triangles of the closed marching-cubes surface over ``points``.
    voxel_volume : float
        Number of voxels times the voxel volume (for a greyscale scan: the voxels of the grain's watershed
        region, dilated by one voxel, whose grey value exceeds the surface level).
    n_voxels : int
    bbox : (2, 3) int
        Inclusive-exclusive index bounds ``[lo, hi)`` of the grain in the volume.
    mask : (a, b, c) bool
        The grain's voxels inside ``bbox`` padded by one voxel.
    origin : (3,) float
        Physical position of the centre of ``mask[0, 0, 0]``.
    voxel_size : float
    """

    label: int
    points: np.ndarray
    faces: np.ndarray
    voxel_volume: float
    n_voxels: int
    bbox: np.ndarray
    mask: np.ndarray
    origin: np.ndarray
    voxel_size: float
    extra: dict = field(default_factory=dict)

    @property
    def mesh(self):
        """trimesh.Trimesh of the marching-cubes surface."""
        import trimesh
        return trimesh.Trimesh(vertices=self.points, faces=self.faces, process=False)

    @property
    def mesh_volume(self):
        """float: volume enclosed by the marching-cubes surface."""
        v = self.points[self.faces]
        return float(abs(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum()) / 6.0)

    @property
    def centroid(self):
        """(3,) float: centre of the grain's voxels, physical units."""
        idx = np.argwhere(self.mask)
        return self.origin + self.voxel_size * idx.mean(axis=0)


def check_voxel_size(voxel_size):
    """The voxel edge as a float, refused unless finite, > 0 and with a representable voxel volume.

    Parameters
    ----------
    voxel_size : float

    Returns
    -------
    float

    Raises
    ------
    TypeError
        Not a number.
    ValueError
        Not finite, not positive, or its cube overflows or underflows.
    """
    if isinstance(voxel_size, bool):
        raise TypeError("voxel_size must be a positive number")
    try:
        v = float(voxel_size)
    except (TypeError, ValueError):
        raise TypeError(f"voxel_size must be a positive number, got {voxel_size!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"voxel_size must be finite and > 0, got {voxel_size!r}")
    with np.errstate(over="ignore", under="ignore"):
        cube = np.float64(v) ** 3
    if not np.isfinite(cube) or cube == 0.0:
        raise ValueError(f"voxel_size**3 (the voxel volume) {'overflows' if cube else 'underflows to 0'} for "
                         f"voxel_size={v!r}: give the voxel size in a unit that keeps it within ~1e-100 - 1e100")
    return v


def load_volume(path):
    """Read a 3-D volume: a multi-page TIFF (tifffile), a folder of 2-D TIFF slices, ``.npy`` or ``.npz``.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    (nx, ny, nz) ndarray
        The stored dtype (greyscale or integer labels).
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no such volume: {path}")
    low = path.lower()
    if os.path.isdir(path):
        import tifffile
        files = sorted(f for f in os.listdir(path) if f.lower().endswith((".tif", ".tiff")))
        if not files:
            raise ValueError(f"folder {path} holds no .tif slices")
        vol = np.stack([tifffile.imread(os.path.join(path, f)) for f in files])
    elif low.endswith((".tif", ".tiff")):
        import tifffile
        vol = tifffile.imread(path)
    elif low.endswith(".npy"):
        vol = np.load(path, allow_pickle=False)
    elif low.endswith(".npz"):
        with np.load(path, allow_pickle=False) as z:
            key = "volume" if "volume" in z.files else z.files[0]
            vol = z[key]
    else:
        raise ValueError(f"unsupported volume format {os.path.splitext(path)[1]!r}: use .tif, .npy or .npz")
    vol = np.asarray(vol)
    if vol.ndim != 3:
        raise ValueError(f"{path}: expected a 3-D volume, got shape {vol.shape}")
    return vol


def save_volume(path, volume):
    """Write a volume atomically as TIFF (``.tif``/``.tiff``), ``.npy`` or ``.npz`` (key ``volume``)."""
    path = os.fspath(path)
    vol = np.asarray(volume)
    if vol.ndim != 3:
        raise ValueError(f"expected a 3-D volume, got shape {vol.shape}")
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".tif", ".tiff", ".npy", ".npz"):
        raise ValueError(f"unsupported volume format {ext!r}")
    with atomic_path(path) as tmp:
        if ext in (".tif", ".tiff"):
            import tifffile
            tifffile.imwrite(tmp, vol)
        elif ext == ".npy":
            np.save(tmp, vol)
        else:
            np.savez_compressed(tmp, volume=vol)


def otsu_threshold(volume):
    """Otsu's threshold of a greyscale volume (scikit-image)."""
    from skimage.filters import threshold_otsu
    return float(threshold_otsu(np.asarray(volume)))


def class_mode(values, bins=256):
    """Grey value of the peak of a smoothed histogram (the mode of one phase).

    Parameters
    ----------
    values : (n,) float
    bins : int

    Returns
    -------
    float
    """
    from scipy import ndimage as ndi
    hist, edges = np.histogram(values, bins=bins)
    hist = ndi.gaussian_filter1d(hist.astype(np.float64), 2.0)
    k = int(np.argmax(hist))
    return float(0.5 * (edges[k] + edges[k + 1]))


def midpoint_threshold(volume, reference=None):
    """Half-way level between the two phases: the mean of the histogram modes of the two Otsu classes.

    At this level a blurred (partial-volume) boundary is contoured where a voxel is half grain, half pore.
    Otsu's threshold itself is biased towards the larger, narrower class (the pores of a sparse sample), and
    class means or medians are pulled towards each other by partial-volume voxels of small grains; the modes
    (the plateau grey values of pore and grain interiors) are not.

    Parameters
    ----------
    volume : ndarray
        Grey values.
    reference : ndarray, optional
        Volume whose classes define the phase levels (e.g. the raw scan when ``volume`` is the denoised one).
    """
    ref = np.asarray(volume if reference is None else reference, dtype=np.float64)
    t = otsu_threshold(ref)
    lo, hi = ref[ref <= t], ref[ref > t]
    if lo.size < 16 or hi.size < 16:
        return otsu_threshold(volume)
    return float(0.5 * (class_mode(lo) + class_mode(hi)))


#: label-image test of :func:`is_label_image`: at most this fraction of the value changes between neighbouring
#: voxels may continue as a strictly monotonic run over three voxels (a grey ramp; greyscale scans: > 0.2) ...
LABEL_MAX_RAMP_FRACTION = 0.1
#: ... and at most this fraction of neighbouring pairs of non-zero voxels may differ (greyscale: > 0.5)
LABEL_MAX_NONZERO_CHANGE = 0.4


def is_label_image(volume, return_reason=False, max_slices=64):
    """Whether a volume is a label image (integer grain ids, 0 = background) rather than grey values.

    A label image is recognised by what it is, not by its count of zeros (a masked greyscale scan has many):

    - an integer (not boolean) dtype with at least three distinct values, at most one per 8 voxels (a volume of
      two values is a binary segmentation: it is thresholded and split by the watershed like a greyscale scan);
    - piecewise-constant regions: of the pairs of neighbouring non-zero voxels at most
      :data:`LABEL_MAX_NONZERO_CHANGE` differ (grains are regions of one value; noise makes neighbouring grey
      values differ almost everywhere);
    - no grey ramps: at most :data:`LABEL_MAX_RAMP_FRACTION` of the value changes between neighbours continue
      as a strictly monotonic run of three voxels (partial-volume blur makes every grain boundary of a scan such
      a ramp; in a label image it needs a one-voxel-thin grain between two others of ordered ids).

    The statistics are taken along the three axes, on at most ``max_slices`` evenly spaced slices (and about
    2^24 voxels) of a large volume (axes 1 and 2 only there). Pass ``labelled=True``/``False`` to :func:`segment` to override.

    Parameters
    ----------
    volume : (nx, ny, nz) array
    return_reason : bool
        Also return a sentence saying why.
    max_slices : int

    Returns
    -------
    bool, or (bool, str) with ``return_reason``
    """
    vol = np.asarray(volume)

    def out(flag, why):
        return (flag, why) if return_reason else flag

    if vol.ndim != 3 or vol.size == 0:
        raise ValueError(f"expected a non-empty 3-D volume, got shape {vol.shape}")
    if vol.dtype == bool or not np.issubdtype(vol.dtype, np.integer):
        return out(False, f"dtype {vol.dtype} holds grey values (a label image has an integer dtype)")
    axes = (0, 1, 2)
    # at most max_slices slices and about 2^24 voxels (a large scan is judged on a sample of its slices)
    n_slices = int(min(max_slices, max(2 ** 24 // max(vol.shape[1] * vol.shape[2], 1), 3)))
    if vol.shape[0] > n_slices:
        vol = vol[np.unique(np.linspace(0, vol.shape[0] - 1, n_slices).round().astype(np.int64))]
        axes = (1, 2)
    n_distinct = len(np.unique(vol))
    if n_distinct < 3:
        return out(False, f"{n_distinct} distinct value(s): a binary segmentation is thresholded and split by "
                          "the watershed (labelled=True to take it as one grain)")
    if n_distinct > max(vol.size // 8, 3):
        return out(False, f"{n_distinct} distinct values in {vol.size} voxels: too many for grain labels")
    changes = ramps = nonzero_pairs = nonzero_changes = 0
    for ax in axes:
        n = vol.shape[ax]
        if n < 3:
            continue
        a, b = np.take(vol, np.arange(n - 1), axis=ax), np.take(vol, np.arange(1, n), axis=ax)
        ne = a != b
        nz = (a != 0) & (b != 0)
        changes += int(np.count_nonzero(ne))
        nonzero_pairs += int(np.count_nonzero(nz))
        nonzero_changes += int(np.count_nonzero(ne & nz))
        a, b, c = a[(slice(None),) * ax + (slice(0, n - 2),)], b[(slice(None),) * ax + (slice(0, n - 2),)], \
            np.take(vol, np.arange(2, n), axis=ax)
        ramps += int(np.count_nonzero(((a < b) & (b < c)) | ((a > b) & (b > c))))
    ramp_fraction = ramps / max(changes, 1)
    change_fraction = nonzero_changes / max(nonzero_pairs, 1)
    stats = (f"{ramp_fraction:.0%} of the value changes are grey ramps, {change_fraction:.0%} of neighbouring "
             f"non-zero voxels differ, {n_distinct} distinct values")
    if ramp_fraction > LABEL_MAX_RAMP_FRACTION or change_fraction > LABEL_MAX_NONZERO_CHANGE:
        return out(False, f"not piecewise constant: {stats}")
    return out(True, f"piecewise constant: {stats}")


def field_of_view_mask(volume, min_fraction=0.01, min_gap=0.1):
    """Voxels outside a reconstruction's field of view: a constant fill (usually 0) connected to the border.

    The voxels equal to the volume's minimum that are connected (face neighbours) to its border are a mask when
    they are at least ``min_fraction`` of the volume and the remaining grey values start well above the fill: the
    0.5th percentile of the rest lies more than ``min_gap`` of the rest's 0.5-99.5 percentile range above it. A
    fill that merely continues the darkest phase (pores clipped to 0 by a grey window) is a phase, not a mask.

    Parameters
    ----------
    volume : (nx, ny, nz) array
    min_fraction, min_gap : float

    Returns
    -------
    (nx, ny, nz) bool or None
        None when there is no such mask.
    """
    from scipy import ndimage as ndi

    vol = np.asarray(volume)
    fill = vol.min()
    low = vol == fill
    if np.count_nonzero(low) < min_fraction * vol.size:
        return None
    cc, _ = ndi.label(low)
    faces = [cc[0], cc[-1], cc[:, 0], cc[:, -1], cc[:, :, 0], cc[:, :, -1]]
    border = np.setdiff1d(np.unique(np.concatenate([f.ravel() for f in faces])), [0])
    if border.size == 0:
        return None
    mask = np.isin(cc, border)
    if np.count_nonzero(mask) < min_fraction * vol.size or np.count_nonzero(~mask) < 64:
        return None
    lo, hi = np.percentile(vol[~mask].astype(np.float64), [0.5, 99.5])
    if not hi > lo or lo - float(fill) <= min_gap * (hi - lo):
        return None
    return mask


def _compact_labels(vol):
    """``(labels, ids)``: positive ids of an integer volume renumbered 1..n (others 0); ``ids[k - 1]`` is label k."""
    ids, inverse = np.unique(vol, return_inverse=True)
    inverse = inverse.reshape(vol.shape)
    pos = ids > 0
    if not pos.any():
        return np.zeros(vol.shape, dtype=np.int32), ids[:0]
    # ids are sorted: the positive ones are the last len(pos ids) of them
    first = int(np.argmax(pos))
    n = int(np.count_nonzero(pos))
    labels = inverse.astype(np.int64) - (first - 1)
    labels[labels < 1] = 0
    return labels.astype(np.int32 if n < 2 ** 31 - 1 else np.int64), ids[pos]


def _surface(field_, level, pad_offset, voxel_size):
    from skimage.measure import marching_cubes
    verts, faces, _, _ = marching_cubes(field_, level=level, spacing=(voxel_size,) * 3,
                                        allow_degenerate=False)
    return verts + pad_offset, faces.astype(np.int64)


def extract_grain(labels, label, voxel_size=1.0, grey=None, level=None, pad=2, min_voxels=2):
    """Surface points and voxel statistics of one label.

    Parameters
    ----------
    labels : (nx, ny, nz) int
        Labelled volume (0 = background).
    label : int
    voxel_size : float
    grey : (nx, ny, nz) float, optional
        Denoised greyscale volume; with ``level`` the surface is contoured on it (sub-voxel), otherwise on the
        smoothed label mask at 0.5.
    level : float, optional
        Grey threshold.
    pad : int
        Padding voxels around the bounding box (the surface is closed).
    min_voxels : int
        Fewer voxels raise a ``ValueError`` (an empty or one-voxel label has no surface to fit).

    Returns
    -------
    Grain
    """
    return _extract_grain(labels, label, check_voxel_size(voxel_size), grey, level, pad, min_voxels, None)


def _extract_grain(labels, label, vs, grey, level, pad, min_voxels, offset):
    """:func:`extract_grain` on a crop of the volume whose first voxel is voxel ``offset`` of the volume (the crop
    must reach ``pad`` voxels beyond the label, or the volume's edge): the same grain as on the whole volume."""
    from scipy import ndimage as ndi

    labels = np.asarray(labels)
    offset = np.zeros(3, dtype=np.int64) if offset is None else np.asarray(offset, dtype=np.int64)
    sel = labels == label
    n = int(np.count_nonzero(sel))
    if n == 0:
        raise ValueError(f"label {label} is empty")
    if n < max(int(min_voxels), 2):
        raise ValueError(f"label {label} has {n} voxel(s); at least {max(int(min_voxels), 2)} are needed for a "
                         f"surface")
    idx = np.argwhere(sel)
    lo, hi = idx.min(axis=0), idx.max(axis=0) + 1
    clo = np.maximum(lo - pad, 0)
    chi = np.minimum(hi + pad, labels.shape)
    sl = tuple(slice(a, b) for a, b in zip(clo, chi))
    sub = sel[sl]
    # pad so the contour closes even where the crop meets the volume edge
    before = pad - (lo - clo)
    after = pad - (chi - hi)
    sub = np.pad(sub, list(zip(before, after)))
    origin = (clo - before + offset) * vs
    if grey is not None and level is not None:
        g = np.asarray(grey, dtype=np.float64)[sl]
        other = (labels[sl] != label) & (labels[sl] != 0)
        low_val = min(float(g.min()), level) - 1.0
        g = np.where(other, low_val, g)
        g = np.pad(g, list(zip(before, after)), constant_values=low_val)
        # stay inside the grain's own neighbourhood (one voxel beyond its mask)
        near = ndi.binary_dilation(sub, iterations=1)
        g = np.where(near, g, np.minimum(g, low_val))
        fld, lev = g, float(level)
        # the grain's voxels at the surface level (consistent with the contour): refines the watershed mask
        refined = fld > lev
        if np.count_nonzero(refined) >= 2:
            sub = refined
    else:
        fld, lev = ndi.gaussian_filter(sub.astype(np.float64), 0.7), 0.5
    if not (fld.max() > lev > fld.min()):
        raise ValueError(f"label {label}: no iso-surface at level {lev:g}")
    verts, faces = _surface(fld, lev, origin, vs)
    n = int(np.count_nonzero(sub))
    return Grain(label=int(label), points=verts, faces=faces, voxel_volume=n * vs ** 3, n_voxels=n,
                 bbox=np.array([lo + offset, hi + offset]), mask=sub, origin=origin, voxel_size=vs)


def segment(volume, voxel_size=1.0, threshold=None, labelled=None, denoise_sigma=1.0, surface_sigma=0.5, invert=False,
            min_distance=3, distance_sigma=1.0, min_voxels=200, drop_boundary=True, pad=2, return_labels=False,
            mask="auto"):
    """Segment a greyscale (or labelled) CT volume into grains.

    Parameters
    ----------
    volume : (nx, ny, nz) array
        Greyscale CT (grains bright) or an integer label volume.
    voxel_size : float
        Edge length of a voxel (physical unit of the output).
    threshold : None, "otsu", "midpoint" or float
        Grey threshold of the denoised volume. None means ``"midpoint"``: Otsu's split, then the level half-way
        between the histogram modes of the two classes (:func:`midpoint_threshold`; unbiased for partial-volume
        boundaries); ``"otsu"`` is Otsu's threshold itself.
    labelled : bool, optional
        Treat ``volume`` as labels (each positive value one grain, 0 background; any integer ids, renumbered
        internally) or as grey values. Default (None): labels when ``threshold`` is None and
        :func:`is_label_image` recognises a label image (integer dtype, piecewise-constant regions, no grey
        ramps), grey values otherwise. A count of zeros decides nothing (a masked scan has many).
    denoise_sigma : float
        Gaussian denoising (voxels) before thresholding; 0 disables.
    surface_sigma : float
        Gaussian smoothing (voxels) of the grey values that are contoured for the surface and counted for the
        voxel volume (lighter than ``denoise_sigma``: blur moves the half-way contour of a small convex grain
        inwards by about ``sigma^2 / radius``).
    invert : bool
        Grains are darker than pores.
    min_distance : int
        Minimum separation (voxels) of watershed seeds.
    distance_sigma : float
        Smoothing (voxels) of the distance map before seeding.
    min_voxels : int
        Specks with fewer voxels are dropped.
    drop_boundary : bool
        Drop grains touching the volume boundary.
    pad : int
        Padding voxels for the per-grain surface extraction.
    return_labels : bool
        Also return the label volume (after watershed, before dropping grains; for a labelled input the ids as
        given).
    mask : "auto", None or (nx, ny, nz) bool
        Greyscale volumes: voxels outside the field of view, excluded from the threshold statistics and from the
        grains (grains touching them are cut by the field of view and dropped with ``drop_boundary``); they are
        filled with the pore level before the denoising. ``"auto"``: :func:`field_of_view_mask` (a constant fill
        connected to the border, well below the grey values); None: no mask.

    Returns
    -------
    list of Grain, or (list of Grain, labels (nx, ny, nz) int32 (int64 for given ids beyond int32)) with
    ``return_labels``
    """
    from scipy import ndimage as ndi

    vs = check_voxel_size(voxel_size)
    vol = np.asarray(volume)
    if vol.ndim != 3:
        raise ValueError(f"volume must be 3-D, got shape {vol.shape}")
    if vol.size == 0 or min(vol.shape) < 3:
        raise ValueError(f"volume of shape {vol.shape} is too small to hold a grain")
    if not np.issubdtype(vol.dtype, np.number) or np.issubdtype(vol.dtype, np.complexfloating):
        raise TypeError(f"volume must be real-valued, got dtype {vol.dtype}")
    if np.issubdtype(vol.dtype, np.floating) and not np.all(np.isfinite(vol)):
        raise ValueError("volume contains NaN or infinite values")
    vs3 = vs ** 3
    if not np.isfinite(vs3 * vol.size):
        raise ValueError(f"voxel_size**3 * number of voxels (the volume of the scan) overflows for "
                         f"voxel_size={vs!r} and {vol.size} voxels")
    if not 1e-30 <= vs <= 1e30 / max(vol.shape):
        # marching cubes removes degenerate triangles in float32: the physical coordinates must fit its range
        raise ValueError(f"voxel_size * volume extent = {vs:g} * {max(vol.shape)} voxels is outside the float32 "
                         f"range of the surface extraction (1e-30 - 1e30): give the voxel size in another unit")
    if labelled is None:
        labelled, why = (False, "a threshold was given") if threshold is not None else \
            is_label_image(vol, return_reason=True)
        logger.info("segment: volume taken as %s (%s)", "labels" if labelled else "grey values", why)
    elif labelled and threshold is not None:
        raise ValueError("threshold applies to greyscale volumes; a labelled volume is not thresholded "
                         "(pass labelled=False or no threshold)")
    grey = None
    level = None
    fov = None
    ids_given = None
    if labelled:
        if vol.dtype == bool or not np.issubdtype(vol.dtype, np.integer):
            if vol.dtype == bool or not np.all(vol == np.round(vol)):
                raise TypeError(f"a labelled volume must hold integer ids, got dtype {vol.dtype}")
            vol = vol.astype(np.int64)
        labels, ids_given = _compact_labels(vol)
    else:
        raw, g, level, fov = grey_level(vol, threshold, denoise_sigma, invert, mask)
        inside = None if fov is None else ~fov
        binary = g > level
        if inside is not None:
            binary &= inside
        if not binary.any():
            raise ValueError(f"no voxel is above the threshold {level:g}")
        if binary.all() or (inside is not None and binary[inside].all()):
            raise ValueError(f"every voxel is above the threshold {level:g}: no pores to separate grains")
        labels = _watershed(binary, min_distance, distance_sigma)
        grey = ndi.gaussian_filter(raw, float(surface_sigma)) if surface_sigma and surface_sigma > 0 else raw
    ids, counts = np.unique(labels[labels > 0], return_counts=True)
    boundary = set()
    n_fov = 0
    if drop_boundary:
        faces = [labels[0], labels[-1], labels[:, 0], labels[:, -1], labels[:, :, 0], labels[:, :, -1]]
        boundary = set(np.unique(np.concatenate([f.ravel() for f in faces])).tolist()) - {0}
        if fov is not None:
            cut = set(np.unique(labels[ndi.binary_dilation(fov) & ~fov]).tolist()) - {0}
            n_fov = len(cut - boundary)
            boundary |= cut
    slices = ndi.find_objects(labels)
    grains = []
    n_speck = 0
    for lab, cnt in zip(ids.tolist(), counts.tolist()):
        if lab in boundary:
            continue
        if cnt < min_voxels:
            n_speck += 1
            continue
        # the grain's neighbourhood only (pad voxels around its box): the same surface as on the whole volume
        sl = slices[lab - 1]
        lo = np.array([max(s_.start - pad, 0) for s_ in sl])
        crop = tuple(slice(a, min(s_.stop + pad, n_)) for a, s_, n_ in zip(lo, sl, labels.shape))
        try:
            gr = _extract_grain(labels[crop], lab, vs, None if grey is None else grey[crop], level, pad, 2, lo)
        except ValueError as exc:
            logger.warning("grain %d skipped: %s", lab if ids_given is None else int(ids_given[lab - 1]), exc)
            continue
        if ids_given is not None:
            gr.label = int(ids_given[lab - 1])
        grains.append(gr)
    logger.info("segment: %d labels, %d on the boundary (%d cut by the field of view), %d specks, %d grains kept",
                len(ids), len(boundary), n_fov, n_speck, len(grains))
    if return_labels:
        if ids_given is not None:
            big = ids_given.size and (ids_given.max() > np.iinfo(np.int32).max)
            return grains, np.where(labels > 0, np.concatenate([[0], ids_given])[labels], 0).astype(
                np.int64 if big else np.int32)
        return grains, labels.astype(np.int32)
    return grains


def grey_level(volume, threshold=None, denoise_sigma=1.0, invert=False, mask="auto"):
    """The grey-value preparation of :func:`segment`: field-of-view mask, inversion, denoising and threshold level.

    Parameters
    ----------
    volume : (nx, ny, nz) array
        Grey values.
    threshold, denoise_sigma, invert, mask
        As in :func:`segment`.

    Returns
    -------
    raw : (nx, ny, nz) float
        Grey values as float (inverted with ``invert``; outside the field of view: the pore level).
    denoised : (nx, ny, nz) float
        ``raw`` after the Gaussian denoising.
    level : float
        Threshold of ``denoised`` (statistics from inside the field of view only).
    fov : (nx, ny, nz) bool or None
        The field-of-view mask (True outside), or None.
    """
    from scipy import ndimage as ndi

    vol = np.asarray(volume)
    fov = None
    g = vol.astype(np.float64)
    if isinstance(mask, str):
        if mask != "auto":
            raise ValueError(f"mask must be 'auto', None or a boolean volume, got {mask!r}")
        fov = field_of_view_mask(vol)
    elif mask is not None and mask is not False:
        fov = np.asarray(mask)
        if fov.shape != vol.shape or fov.dtype != bool:
            raise ValueError(f"mask must be a boolean volume of shape {vol.shape}, got {fov.dtype} {fov.shape}")
        if not fov.any():
            fov = None
    inside = None if fov is None else ~fov
    if inside is not None and np.count_nonzero(inside) < 64:
        raise ValueError(f"only {np.count_nonzero(inside)} voxels lie inside the field of view")
    if invert:
        gi = g if inside is None else g[inside]
        g = gi.max() + gi.min() - g
    if inside is not None:
        # outside the field of view: the pore level, so that the denoising draws no rim at its edge
        gi = g[inside]
        t = otsu_threshold(gi)
        pores = gi[gi <= t]
        g[fov] = class_mode(pores) if pores.size else float(gi.min())
        logger.info("segment: %d voxels (%.0f%%) outside the field of view are excluded", int(fov.sum()),
                    100.0 * fov.mean())
    raw = g
    if denoise_sigma and denoise_sigma > 0:
        g = ndi.gaussian_filter(g, float(denoise_sigma))
    gs, rs = (g, raw) if inside is None else (g[inside], raw[inside])
    if threshold is None or (isinstance(threshold, str) and threshold.lower() == "midpoint"):
        level = midpoint_threshold(gs, reference=rs)
    elif isinstance(threshold, str) and threshold.lower() == "otsu":
        level = otsu_threshold(gs)
    elif isinstance(threshold, str):
        raise ValueError(f"threshold must be None, 'midpoint', 'otsu' or a number, got {threshold!r}")
    else:
        level = float(threshold)
        if not np.isfinite(level):
            raise ValueError(f"threshold must be finite, got {threshold!r}")
    return raw, g, float(level), fov


def _watershed(binary, min_distance, distance_sigma):
    from scipy import ndimage as ndi
    from skimage.feature import peak_local_max
    from skimage.segmentation import watershed

    dist = ndi.distance_transform_edt(binary)
    if distance_sigma and distance_sigma > 0:
        dist = ndi.gaussian_filter(dist, float(distance_sigma))
    cc, _ = ndi.label(binary)
    peaks = peak_local_max(dist, min_distance=int(min_distance), labels=cc, exclude_border=False)
    markers = np.zeros(binary.shape, dtype=np.int32)
    markers[tuple(peaks.T)] = np.arange(1, len(peaks) + 1)
    # components without a peak (tiny) keep their own label
    lab = watershed(-dist, markers, mask=binary)
    missing = binary & (lab == 0)
    if missing.any():
        extra, n_extra = ndi.label(missing)
        lab = np.where(missing, extra + lab.max(), lab)
    return lab
