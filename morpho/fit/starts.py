"""Starting points of the multi-start search: the initial guess from the PCA frame, the axis assignments, and the
EMS-style duality candidates of a solution.
"""
import numpy as np

from .. import _fit_model as _m

__all__ = ["initial_x", "start_frames", "dual_candidates"]


def initial_x(y, r0, quantile, eps0=(1.0, 1.0)):
    """Start vector: centre at the origin of the normalised cloud, radii from the +/- extents along ``r0``."""
    loc = y @ r0
    x = np.zeros(_m.N_PARAMS)
    for k in range(3):
        col = loc[:, k]
        hi = np.quantile(col, quantile) if quantile < 1 else col.max()
        lo = np.quantile(col, 1 - quantile) if quantile < 1 else col.min()
        x[2 * k] = max(hi, 1e-2)
        x[2 * k + 1] = max(-lo, 1e-2)
    x[6], x[7] = eps0
    return x


def start_frames(evecs, starts):
    """Reference frames for the axis assignments: z = smallest, largest, middle principal axis (right-handed)."""
    # cyclic permutations of the columns keep det = +1
    orders = [(1, 2, 0), (0, 1, 2), (2, 0, 1)]  # columns (x, y, z) taken from the ascending-eigenvalue axes
    frames = []
    for perm in orders[:max(1, min(3, int(starts)))]:
        frames.append(evecs[:, list(perm)])
    return frames


def dual_candidates(x, r0, lower, upper, threshold=0.3):
    """EMS-style duality switches of a solution: eps -> 2 - eps about each axis, with a 45-degree turn."""
    out = []
    e1, e2 = x[6], x[7]
    rot = _m.so3_exp(x[11:14])
    if abs(e1 - 1.0) > threshold:
        # xy cross-section: turn 45 degrees about z, exponent 2 - eps1
        f = 2.0 ** ((1.0 - e1) / 2.0)
        rxy = 0.5 * (0.5 * (x[0] + x[1]) + 0.5 * (x[2] + x[3])) * f
        xn = x.copy()
        xn[0:4] = rxy
        xn[6] = 2.0 - e1
        turn = _m.so3_exp(np.array([0.0, 0.0, np.pi / 4]))
        out.append((xn, r0 @ rot @ turn))
    if abs(e2 - 1.0) > threshold:
        f = 2.0 ** ((1.0 - e2) / 2.0)
        for axis in (0, 1):
            xn = x.copy()
            k = 2 * axis
            rm = 0.5 * (0.5 * (x[k] + x[k + 1]) + 0.5 * (x[4] + x[5])) * f
            xn[k:k + 2] = rm
            xn[4:6] = rm
            xn[7] = 2.0 - e2
            wv = np.zeros(3)
            wv[1 - axis] = np.pi / 4  # turning about the other in-plane axis mixes this axis with z
            out.append((xn, r0 @ rot @ _m.so3_exp(wv)))
    res = []
    for xn, rn in out:
        xn = xn.copy()
        xn[11:14] = 0.0
        xn[:8] = np.clip(xn[:8], lower[:8] + 1e-9, upper[:8] - 1e-9)
        res.append((xn, rn))
    return res
