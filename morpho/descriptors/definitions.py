"""Scalar descriptor definitions (equivalent diameter, inertia-equivalent dimensions, Zingg, Kong & Fonseca and
Potticary indices, Wadell sphericity) and the table columns built from them.
"""
import numpy as np

__all__ = ["ZINGG_THRESHOLD", "equivalent_diameter", "inertia_equivalent_dimensions", "shape_indices", "zingg_class",
           "wadell_sphericity", "minimal_obb", "form_columns"]


#: Zingg class boundary for both ratios
ZINGG_THRESHOLD = 2.0 / 3.0


def equivalent_diameter(volume):
    """Diameter of the sphere of the same volume, ``(6 V / pi)^(1/3)``; array in, array out."""
    v = np.asarray(volume, dtype=np.float64)
    return np.cbrt(6.0 * v / np.pi)


def inertia_equivalent_dimensions(principal_moments, volume):
    """Full axis lengths ``(2a, 2b, 2c)``, descending, of the inertia-equivalent solid ellipsoid.

    Parameters
    ----------
    principal_moments : (n, 3) or (3,) float
        Principal moments of inertia *per unit density* (any order).
    volume : (n,) or float

    Returns
    -------
    (n, 3) or (3,) float
        ``L >= I >= S``.
    """
    pm = np.asarray(principal_moments, dtype=np.float64)
    single = pm.ndim == 1
    pm = np.atleast_2d(pm)
    v = np.atleast_1d(np.asarray(volume, dtype=np.float64))
    tot = pm.sum(axis=1, keepdims=True)
    # a_k^2 = 5 (sum - 2 I_k) / (2 V): the axis opposite the smallest moment is the longest
    sq = 5.0 * (tot - 2.0 * pm) / (2.0 * v[:, None])
    dims = 2.0 * np.sqrt(np.clip(sq, 0.0, None))
    dims = -np.sort(-dims, axis=1)
    return dims[0] if single else dims


def shape_indices(L, I, S):
    """Zingg, Kong-Fonseca, Potticary and Krumbein form indices from the principal dimensions.

    Parameters
    ----------
    L, I, S : (n,) float
        Long, intermediate and short dimensions (``L >= I >= S > 0``).

    Returns
    -------
    dict of (n,) float
        ``flatness``, ``elongation``, ``kf_flatness``, ``kf_elongation``, ``potticary_flatness``,
        ``potticary_elongation``, ``krumbein_sphericity``.
    """
    L, I, S = (np.asarray(x, dtype=np.float64) for x in (L, I, S))
    tot = L + I + S
    return {
        "flatness": S / I,
        "elongation": I / L,
        "kf_flatness": 1.0 - S / I,
        "kf_elongation": 1.0 - I / L,
        "potticary_flatness": 2.0 * (I - S) / tot,
        "potticary_elongation": (L - I) / tot,
        "krumbein_sphericity": np.cbrt(I * S / (L * L)),
    }


def zingg_class(flatness, elongation):
    """Zingg class per grain: ``"sphere"``, ``"disc"``, ``"rod"`` or ``"blade"`` (thresholds 2/3), (n,) str array."""
    f = np.atleast_1d(np.asarray(flatness, dtype=np.float64))
    e = np.atleast_1d(np.asarray(elongation, dtype=np.float64))
    out = np.where(f >= ZINGG_THRESHOLD, np.where(e >= ZINGG_THRESHOLD, "sphere", "rod"),
                   np.where(e >= ZINGG_THRESHOLD, "disc", "blade"))
    return out.astype("<U6")


def wadell_sphericity(volume, area):
    """Wadell true sphericity ``pi^(1/3) (6 V)^(2/3) / A`` (1 for a sphere)."""
    v = np.asarray(volume, dtype=np.float64)
    a = np.asarray(area, dtype=np.float64)
    return np.cbrt(np.pi) * np.cbrt(6.0 * v) ** 2 / a



def minimal_obb(points):
    """Edge lengths (3,), descending, of trimesh's minimum-volume oriented box of ``points`` (n, 3)."""
    import trimesh

    _, extents = trimesh.bounds.oriented_bounds(np.asarray(points, dtype=np.float64))
    return -np.sort(-np.asarray(extents, dtype=np.float64))


def form_columns(dims, volume, area, convexity, obb):
    """The descriptor columns (dict of (n,) arrays) of grains with principal dimensions ``dims`` (n, 3) descending,
    ``volume`` (n,), ``area`` (n,) or None, ``convexity`` (n,) and bounding-box edges ``obb`` (n, 3)."""
    L, I, S = dims[:, 0], dims[:, 1], dims[:, 2]
    cols = {
        "volume": volume,
        "surface_area": area,
        "equivalent_diameter": equivalent_diameter(volume),
        "major_axis_length": L, "middle_axis_length": I, "minor_axis_length": S,
        "obb_l": obb[:, 0], "obb_i": obb[:, 1], "obb_s": obb[:, 2],
    }
    idx = shape_indices(L, I, S)
    cols.update(idx)
    cols["obb_flatness"] = obb[:, 2] / obb[:, 1]
    cols["obb_elongation"] = obb[:, 1] / obb[:, 0]
    cols["sphericity"] = wadell_sphericity(volume, area) if area is not None else np.full(len(L), np.nan)
    cols["convexity"] = convexity
    cols["zingg_class"] = zingg_class(idx["flatness"], idx["elongation"])
    if area is None:
        cols["surface_area"] = np.full(len(L), np.nan)
    return cols
