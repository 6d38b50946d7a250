"""The critical time step of a state: the velocity-Verlet stability estimate :meth:`dem.Simulation.run` checks
``dt`` against (:meth:`dem.Simulation.critical_time_step` documents the rule). The normal law's own part comes
from its ``critical_step`` hook (:data:`dem.laws.NORMAL_LAWS`, :mod:`dem._critical`); this module gathers the
material pairs that can touch and the effective contact mass.
"""
import numpy as np

from morpho.geometry import support

from ._critical import CriticalContext
from ._vecmath import conj, rotate
from .laws import hook, normal_law

__all__ = ["critical_step", "point_mobility"]


def critical_step(tables, particles, walls, materials, contact_model, dt, gravity):
    """The critical time-step estimate of a built state (see :meth:`dem.Simulation.critical_time_step`).

    Parameters
    ----------
    tables : dict
        :func:`dem.materials.pair_tables` of ``materials``.
    particles : dict of arrays or None
        The built particle arrays (:attr:`dem.particles.ParticleSet.arrays`).
    walls : dem.wallset.WallSet
    materials : sequence of Material
    contact_model : str
    dt : float
    gravity : (3,) float

    Returns
    -------
    dict or None
    """
    if particles is None or not len(particles["m"]):
        return None
    p = particles
    mats = np.unique(p["mat"])
    wall_mats = np.unique(np.concatenate([walls.planes["mat"], walls.tris["mat"]])).astype(np.int64)
    has_walls = len(walls.planes["p"]) + len(walls.tris["tri"]) > 0
    pairs = [(a, b) for a in mats for b in mats] if len(p["m"]) > 1 else []
    if has_walls:
        pairs += [(a, b) for a in mats for b in wall_mats]
    if not pairs:
        return None
    pa, pb = np.array(pairs).T
    friction = bool(np.any(tables["mu"][pa, pb] > 0.0))
    m = p["m"]
    rot = point_mobility(p, normal_only=not friction)
    rot = np.where(p["sph"].astype(bool) & (not friction), 0.0, rot)
    mc = 1.0 / (1.0 / m + rot)
    # two of the lightest grains against each other (or one against a wall)
    meff = 0.5 * float(np.min(mc)) if len(p["m"]) > 1 else float(np.min(mc))
    out = {"model": contact_model, "dt": dt, "effective_mass": meff}
    # the normal law's own rule (dem.laws: Law.critical_step, e.g. dem._critical.critical_linear)
    rule = hook(normal_law(contact_model).critical_step)
    got = rule(CriticalContext(tables, pa, pb, friction, meff, p, (walls.planes["v"], walls.tris["v"]),
                               gravity, tuple(materials)))
    if got is None:
        return None
    out.update(got)
    out["margin"] = dt / out["dt_critical"]
    return out


def point_mobility(p, normal_only=False, n_dirs=326):
    """(N,) rotational part of the mobility of a surface point (its acceleration per unit force, less 1/m).

    For spheres ``r^2 / I`` (the tangential worst case; 0 along the normal). For PSEs the maximum over the
    support points ``x`` of a fixed set of ``n_dirs`` outward normals ``n`` (the 26 axis, edge and corner
    directions of the principal frame and a Fibonacci lattice) of the largest eigenvalue of
    ``[x]x^T I^-1 [x]x`` (any force direction: friction), or of ``(x cross n)^T I^-1 (x cross n)`` with
    ``normal_only`` (normal forces only: frictionless contacts), ``x`` about the mass centre. Computed once per
    distinct shape row (it is a property of the shape: m/I does not depend on the density).
    """
    out = p["rad"] ** 2 / np.min(p["I"], axis=1)
    pse = np.nonzero(~p["sph"].astype(bool))[0]
    if not len(pse):
        return out
    k = np.arange(n_dirs - 26) + 0.5
    phi = np.arccos(1.0 - 2.0 * k / len(k))
    th = np.pi * (1.0 + 5.0 ** 0.5) * k
    grid = np.array([(i, j, l) for i in (-1, 0, 1) for j in (-1, 0, 1) for l in (-1, 0, 1)
                     if (i, j, l) != (0, 0, 0)], dtype=np.float64)
    dirs = np.concatenate([grid / np.linalg.norm(grid, axis=1, keepdims=True),
                           np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)])
    rows, first, inverse = np.unique(p["shape"][pse], axis=0, return_index=True, return_inverse=True)
    geo = np.empty(len(rows))
    nd = len(dirs)
    for start in range(0, len(rows), 256):
        sel = np.arange(start, min(start + 256, len(rows)))
        idx = pse[first[sel]]
        # principal frame -> shape frame: v_shape = R v_principal (R of the quaternion conj(qrt))
        qr = conj(p["qrt"][idx])
        R = np.stack([rotate(qr, np.eye(3)[c][None, :].repeat(len(idx), 0)) for c in range(3)], axis=2)
        n_shape = np.einsum("uij,dj->udi", R, dirs).reshape(-1, 3)
        r = np.repeat(rows[sel], nd, axis=0)
        x = support(n_shape, r[:, :6], r[:, 6], r[:, 7]).reshape(len(sel), nd, 3) - p["centroid"][idx][:, None]
        x = np.einsum("udi,uij->udj", x, R)
        w = p["m"][idx][:, None] / p["I"][idx]       # m / I_k, principal frame
        if normal_only:
            t = np.cross(x, dirs[None, :, :])
            geo[sel] = np.max(np.einsum("udk,uk,udk->ud", t, w, t), axis=1)
        else:
            z = np.zeros(x.shape[:2])
            cx = np.stack([np.stack([z, -x[..., 2], x[..., 1]], -1), np.stack([x[..., 2], z, -x[..., 0]], -1),
                           np.stack([-x[..., 1], x[..., 0], z], -1)], -2)
            geo[sel] = np.max(np.linalg.eigvalsh(np.einsum("udji,uj,udjk->udik", cx, w, cx)), axis=(1, 2))
    out = out.copy()
    out[pse] = geo[np.asarray(inverse).ravel()] / p["m"][pse]
    return out
