"""Comparisons of fits: relabelling to a reference pose, world bounding boxes, volumetric IoU against another solid,
a voxel mask or a mesh, and :func:`compare_to_reference`.
"""
import numpy as np

from .result import FitResult, rowmat

__all__ = ["z_preserving_permutations", "align_shape_parameters", "world_aabb", "solid_iou", "mask_iou",
           "mesh_contains", "compare_to_reference"]


def z_preserving_permutations():
    """The 8 proper signed permutation matrices that map the z axis to +/- z (x, y may swap)."""
    out = []
    for perm in ((0, 1, 2), (1, 0, 2)):
        for sx in (1.0, -1.0):
            for sy in (1.0, -1.0):
                m = np.zeros((3, 3))
                m[perm[0], 0], m[perm[1], 1] = sx, sy
                m[2, 2] = 1.0
                m[2, 2] = np.linalg.det(m)  # proper: the z sign follows
                out.append(m)
    return out


def align_shape_parameters(result, rotation):
    """The fitted shape parameters and their covariance in the labelling of a reference pose.

    A PSE has equivalent descriptions under the signed axis permutations that keep its z axis (x and y may swap,
    an axis may flip, which swaps its + and - half-axes). This picks the one whose rotation is closest to
    ``rotation`` (e.g. the true pose of a synthetic grain) and relabels the 8 shape parameters and their
    covariance accordingly, so fitted and true parameters can be compared entry by entry.

    Parameters
    ----------
    result : FitResult
    rotation : (3, 3) float
        Reference rotation (``world = rotation @ local + center``).

    Returns
    -------
    params : (8,) float
        ``rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2`` in the reference labelling.
    cov : (8, 8) float or None
        Their covariance (None when the result has none).
    angle : float
        Remaining rotation angle (radians) between the relabelled fitted frame and ``rotation``.
    """
    rot = np.asarray(rotation, dtype=np.float64)
    best = None
    for m in z_preserving_permutations():
        # world = R_fit q_fit = (R_fit m^T) (m q_fit): the relabelled frame is R_fit m^T with coordinates m q_fit
        rr = result.rotation @ m.T
        c = np.clip((np.trace(rot.T @ rr) - 1.0) / 2.0, -1.0, 1.0)
        ang = float(np.arccos(c))
        if best is None or ang < best[0]:
            best = (ang, m)
    ang, m = best
    idx = np.empty(8, dtype=np.int64)
    for i in range(3):
        j = int(np.flatnonzero(m[i])[0])
        plus = m[i, j] > 0
        idx[2 * i] = 2 * j if plus else 2 * j + 1
        idx[2 * i + 1] = 2 * j + 1 if plus else 2 * j
    idx[6], idx[7] = 6, 7
    p = np.r_[result.shape.radii, result.shape.eps1, result.shape.eps2][idx]
    cov = None if result.covariance is None else np.asarray(result.covariance)[np.ix_(idx, idx)]
    return p, cov, ang



def world_aabb(shape, rotation, center):
    """Exact world axis-aligned bounding box (2, 3) of a posed shape, from six support calls."""
    rotation = np.asarray(rotation, dtype=np.float64)
    dirs = np.vstack([np.eye(3), -np.eye(3)]) @ rotation  # world axes in the local frame (rows)
    s = shape.support(dirs) @ rotation.T + center
    return np.array([[s[3, 0], s[4, 1], s[5, 2]], [s[0, 0], s[1, 1], s[2, 2]]])


def solid_iou(a, b, n_points=2 ** 16, seed=0):
    """Volumetric IoU of two posed PSE solids by scrambled Sobol sampling of their common bounding box.

    Parameters
    ----------
    a, b : FitResult or tuple (PolySuperellipsoid, rotation (3, 3), center (3,))
    n_points : int
        Power of two.

    Returns
    -------
    float
    """
    from scipy.stats import qmc

    def unpack(s):
        if isinstance(s, FitResult):
            return s.shape, s.rotation, s.center
        shape, rot, cen = s
        return shape, np.asarray(rot, dtype=np.float64), np.asarray(cen, dtype=np.float64)

    sa, ra, ca = unpack(a)
    sb, rb, cb = unpack(b)
    ba, bb = world_aabb(sa, ra, ca), world_aabb(sb, rb, cb)
    lo, hi = np.minimum(ba[0], bb[0]), np.maximum(ba[1], bb[1])
    m = int(np.round(np.log2(n_points)))
    u = qmc.Sobol(3, scramble=True, seed=seed).random_base2(m)
    p = lo + u * (hi - lo)
    ina = sa.contains(rowmat(p - ca, ra))
    inb = sb.contains(rowmat(p - cb, rb))
    union = np.count_nonzero(ina | inb)
    return float(np.count_nonzero(ina & inb) / union) if union else 0.0


def mask_iou(shape, rotation, center, mask, origin, voxel_size, supersample=2):
    """Volumetric IoU of a posed PSE with a voxel mask.

    Parameters
    ----------
    shape : PolySuperellipsoid
    rotation : (3, 3) float
    center : (3,) float
    mask : (nx, ny, nz) bool
        Voxel mask; voxel ``(i, j, k)`` is the cube centred at ``origin + voxel_size * (i, j, k)``.
    origin : (3,) float
    voxel_size : float or (3,) float
    supersample : int
        Sub-samples per voxel edge for the PSE indicator.

    Returns
    -------
    float
    """
    mask = np.asarray(mask, dtype=bool)
    vs = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (3,))
    origin = np.asarray(origin, dtype=np.float64)
    box = world_aabb(shape, rotation, center)
    lo = np.minimum(box[0], origin - 0.5 * vs)
    hi = np.maximum(box[1], origin + (np.array(mask.shape) - 0.5) * vs)
    h = vs / int(supersample)
    axes = [np.arange(lo[k] + 0.5 * h[k], hi[k], h[k]) for k in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    idx = np.floor((g - origin) / vs + 0.5).astype(np.int64)
    valid = np.all((idx >= 0) & (idx < np.array(mask.shape)), axis=1)
    inm = np.zeros(len(g), dtype=bool)
    inm[valid] = mask[idx[valid, 0], idx[valid, 1], idx[valid, 2]]
    ins = shape.contains(rowmat(g - center, np.asarray(rotation, dtype=np.float64)))
    union = np.count_nonzero(inm | ins)
    return float(np.count_nonzero(inm & ins) / union) if union else 0.0



def mesh_contains(mesh, points):
    """Inside test of points (n, 3) against a closed mesh: open3d ray casting (fast), trimesh as fallback."""
    try:
        import open3d as o3d
    except ImportError:  # pragma: no cover
        return mesh.contains(points)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
    occ = scene.compute_occupancy(o3d.core.Tensor(np.asarray(points, dtype=np.float32)))
    return occ.numpy().astype(bool)


def compare_to_reference(result, reference, n_points=2 ** 15):
    """Relative volume error and volumetric IoU of a fit against a closed reference solid.

    Parameters
    ----------
    result : FitResult
    reference : ct.Grain, (shape, rotation, center) tuple, watertight trimesh.Trimesh, or float volume

    Returns
    -------
    volume_error : float
    iou : float or None
        None for a bare volume.
    """
    vfit = result.shape.volume
    if isinstance(reference, (int, float, np.floating)) and not isinstance(reference, bool):
        vref = float(reference)
        if not vref > 0:
            raise ValueError(f"reference volume must be > 0, got {reference!r}")
        return (vfit - vref) / vref, None
    if isinstance(reference, tuple) and len(reference) == 3:
        vref = reference[0].volume
        return (vfit - vref) / vref, solid_iou(result, reference, n_points)
    if hasattr(reference, "mask") and hasattr(reference, "voxel_size"):
        vref = float(reference.voxel_volume)
        iou = mask_iou(result.shape, result.rotation, result.center, reference.mask, reference.origin,
                       reference.voxel_size)
        return (vfit - vref) / vref, iou
    if hasattr(reference, "vertices") and hasattr(reference, "faces"):
        if not reference.is_watertight:
            raise ValueError("reference mesh is not watertight; its volume and IoU are undefined")
        vref = float(abs(reference.volume))
        from scipy.stats import qmc
        box = world_aabb(result.shape, result.rotation, result.center)
        lo = np.minimum(box[0], reference.bounds[0])
        hi = np.maximum(box[1], reference.bounds[1])
        u = qmc.Sobol(3, scramble=True, seed=0).random_base2(int(np.log2(n_points)))
        pts = lo + u * (hi - lo)
        ina = result.shape.contains(result.to_local(pts))
        inb = mesh_contains(reference, pts)
        union = np.count_nonzero(ina | inb)
        return (vfit - vref) / vref, float(np.count_nonzero(ina & inb) / union) if union else 0.0
    raise TypeError(f"unsupported reference of type {type(reference).__name__}")
