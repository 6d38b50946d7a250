"""Overlaps of a state: the worst particle-particle and particle-wall overlaps (:func:`check_overlaps`, checked by
the first :meth:`dem.Simulation.run`) and their removal before a run (:func:`relax_overlaps`); both take a
:class:`dem.state.State` (``sim.state``).
"""
import logging
import math

import numpy as np

logger = logging.getLogger(__name__)

__all__ = ["check_overlaps", "relax_overlaps", "KIND_NAMES"]

KIND_NAMES = ("particle", "plane", "triangle")


def check_overlaps(state):
    """Largest particle-particle and particle-wall overlaps of the current state, relative to the smaller
    half-axis (radius) of the grains involved.

    Returns
    -------
    dict
        ``max_relative`` (float, 0 without contacts), ``max_overlap`` (m), ``kind`` ("particle", "plane" or
        "triangle"), ``i`` and ``j`` (the worst pair: particle index and partner index), ``n_contacts``, and
        ``particle_particle`` / ``particle_wall``: the same fields for the worst pair of each kind (None when
        there is none).
    """
    eng = state.prepared()
    c = eng.get_contacts(True)
    out = {"max_relative": 0.0, "max_overlap": 0.0, "kind": None, "i": None, "j": None,
           "n_contacts": int(len(c["i"])), "particle_particle": None, "particle_wall": None}
    if not len(c["i"]):
        return out
    small = np.min(eng.arrays["shape"][:, :6], axis=1)
    scale = small[c["i"]].copy()
    pair = c["kind"] == 0
    scale[pair] = np.minimum(scale[pair], small[c["j"][pair]])
    rel = c["overlap"] / scale
    k = int(np.argmax(rel))
    out.update(max_relative=float(rel[k]), max_overlap=float(c["overlap"][k]), kind=KIND_NAMES[c["kind"][k]],
               i=int(c["i"][k]), j=int(c["j"][k]))
    for name, sel in (("particle_particle", pair), ("particle_wall", ~pair)):
        if np.any(sel):
            idx = np.nonzero(sel)[0]
            m = int(idx[np.argmax(rel[idx])])
            out[name] = {"max_relative": float(rel[m]), "max_overlap": float(c["overlap"][m]),
                         "kind": KIND_NAMES[c["kind"][m]], "i": int(c["i"][m]), "j": int(c["j"][m])}
        else:
            out[name] = None
    return out


def relax_overlaps(state, max_steps=1000, tol=1e-3, max_move=0.05):
    """Remove initial overlaps by capped, damped displacements (no dynamics), then zero the velocities.

    Each iteration evaluates the contacts of the current state (the engine's narrow phase) and moves every
    grain by the sum over its contacts of the overlap along the contact normal (half of it for a pair of
    grains, all of it against a wall), times 0.8 (under-relaxation), capped at ``max_move`` times its smaller
    half-axis. Orientations are kept. It stops when the largest overlap relative to the smaller half-axis of
    the grains involved is at most ``tol`` or after ``max_steps`` iterations. Velocities, angular momenta,
    tangential springs and the frozen Hertz radii are reset afterwards.

    Parameters
    ----------
    max_steps : int
        Iteration cap (>= 1).
    tol : float
        Target largest relative overlap (> 0).
    max_move : float
        Largest displacement per iteration, in smaller half-axes of the grain (> 0).

    Returns
    -------
    dict
        ``iterations``, ``converged`` (bool), ``initial`` and ``final`` (:func:`check_overlaps` results) and
        ``max_displacement`` (m, largest total displacement of a grain).
    """
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
    for name, val in (("tol", tol), ("max_move", max_move)):
        if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)) or not (
                math.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {val!r}")
    eng = state.build()
    a = eng.arrays
    n = len(a["x"])
    small = np.min(a["shape"][:, :6], axis=1)
    x0 = a["x"].copy()
    initial = check_overlaps(state)
    current = initial
    it = 0
    while current["max_relative"] > tol and it < int(max_steps):
        c = eng.get_contacts(True)
        push = c["overlap"][:, None] * c["normal"]
        disp = np.zeros((n, 3))
        pair = c["kind"] == 0
        # i is pushed against the normal (the normal points from i to its partner), j along it
        np.add.at(disp, c["i"], np.where(pair[:, None], -0.5 * push, -push))
        np.add.at(disp, c["j"][pair], 0.5 * push[pair])
        disp *= 0.8
        cap = float(max_move) * small
        nrm = np.linalg.norm(disp, axis=1)
        over = nrm > cap
        disp[over] *= (cap[over] / nrm[over])[:, None]
        a["x"][...] = a["x"] + disp
        a["v"][...] = 0.0
        a["L"][...] = 0.0
        # teleported grains: drop the candidate list's motion proofs and rebuild it
        eng.request_rebuild()
        eng.refresh_geometry()
        eng.invalidate_forces()
        it += 1
        current = check_overlaps(state)
    lst = eng.export_list()
    lst["tangential_spring"][...] = 0.0
    lst["curvature_radius"][...] = 0.0
    eng.import_list(lst)
    eng.request_rebuild()
    a["v"][...] = 0.0
    a["L"][...] = 0.0
    eng.refresh_geometry()
    eng.invalidate_forces()
    final = check_overlaps(state)
    if final["max_relative"] > tol:
        logger.warning("relax_overlaps: %d iterations left a relative overlap of %.3g (> tol %.3g)", it,
                       final["max_relative"], tol)
    return {"iterations": it, "converged": bool(final["max_relative"] <= tol), "initial": initial,
            "final": final, "max_displacement": float(np.max(np.linalg.norm(a["x"] - x0, axis=1)))}
