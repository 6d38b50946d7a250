"""Measurements of a granular specimen: stress, fabric, coordination, porosity, unbalanced force.

Every contact sum runs compiled over the engine's own arrays (``dem/_measure.pxi``, one pass over the contact list
and one over the particles; no Python per contact), so :func:`measure` is cheap enough to log every few hundred
steps on thousands of grains (``benchmarks/measure.md``). ``dem/_measure_ref.py`` is the NumPy reference the
compiled sums are tested against.

Conventions
-----------
* Stresses are **positive in compression** (geomechanics), in Pa.
* Love-Weber (paper Eq. 39): ``sigma = (1/V) sum_c f_c (x) l_c``, ``sigma[a, b] = (1/V) sum f_a l_b``, with ``f_c``
  the force exerted by particle ``i`` on its partner (``Simulation.contacts()["force"]``) and ``l_c = x_j - x_i``
  the branch vector between the **mass centres** (with a periodic cell: ``x_j + h n - x_i``, ``n`` the image of
  the partner). A contact with a wall (plane or facet) adds ``f_c (x) (x_contact - x_i)``: the particle-side half
  of the boundary, so that in static equilibrium the sum equals the boundary stress (the moments of the wall
  forces about the box) exactly.
* ``p = tr(sigma) / 3``; ``q = sqrt(3/2 s:s)`` with ``s = sym(sigma) - p I`` (``= |sigma_1 - sigma_3|`` under
  axisymmetry).
* Volume ``V``: the cell volume with a periodic cell, else the inner volume of the single closed box of
  :meth:`dem.Simulation.add_box` (its current wall positions), else the ``volume`` argument.
* Solid volume: the sum of the exact grain volumes, masses over material densities (spheres ``4/3 pi r^3``, PSEs
  the closed form of :mod:`morpho.mass`, both as the engine holds them, also after a radius growth).
* Rattlers: particles with fewer than ``min_contacts`` (default 2) particle-particle contacts, removed
  iteratively (a removed grain's contacts no longer count for its neighbours) until none is left; wall contacts
  do not count.
"""
import logging
import math
import numbers

import numpy as np

from morpho.validate import check_real

from .simulation import Simulation

logger = logging.getLogger(__name__)

__all__ = ["stress_tensor", "boundary_stress", "fabric_tensor", "coordination", "stress_invariants", "measure",
           "specimen_volume", "solid_volume"]


def _check_sim(sim):
    if not isinstance(sim, Simulation):
        raise TypeError(f"sim must be a dem.Simulation, got {type(sim).__name__}")


def _positive(value, name):
    return check_real(value, name, lo=0.0, lo_open=True, allow_none=True)


def _sums(sim, pairs=False):
    return sim.state.engine.measure_sums(pairs)


def _closed_box(sim):
    """The plane indices of the single closed box of ``add_box``, or None (no box, several, or open top)."""
    boxes = sim.walls.box_indices
    if len(boxes) != 1 or -1 in boxes[0]:
        return None
    return list(boxes[0])


def specimen_volume(sim, volume=None):
    """Volume (m^3) the stress and the porosity refer to.

    Parameters
    ----------
    sim : dem.Simulation
    volume : float, optional
        Explicit volume (m^3, > 0); it wins over the defaults.

    Returns
    -------
    float
        ``volume`` if given; else the periodic cell volume ``det h``; else the inner volume of the single closed
        box of :meth:`dem.Simulation.add_box` at its current wall positions.

    Raises
    ------
    ValueError
        Without a cell, without exactly one closed box and without ``volume``.
    """
    _check_sim(sim)
    volume = _positive(volume, "volume")
    if volume is not None:
        return volume
    if sim.state.has_cell:
        return float(sim.cell.volume)
    box = _closed_box(sim)
    if box is None:
        boxes = sim.walls.box_indices
        what = ("an open-top box" if len(boxes) == 1 else
                f"{len(boxes)} boxes" if boxes else "no periodic cell and no box of add_box")
        raise ValueError(f"the specimen volume is undefined ({what}): pass volume= (m^3)")
    p = sim.wall_points
    n = sim.wall_normals
    v = 1.0
    for a in range(3):
        lo, hi = box[2 * a], box[2 * a + 1]
        v *= float((p[hi] - p[lo]) @ n[lo])
    if not v > 0:
        raise ValueError(f"the box has a non-positive inner volume {v!r} (walls crossed)")
    return v


def solid_volume(sim):
    """Sum of the exact grain volumes (m^3): masses over material densities."""
    _check_sim(sim)
    eng = sim.state.engine
    return float(np.sum(_grain_volumes(sim, eng)))


def _grain_volumes(sim, eng):
    rho = np.array([m.density for m in sim.materials])[eng.arrays["mat"]]
    return eng.arrays["m"] / rho


def stress_invariants(sigma):
    """Mean and deviatoric stress of a stress tensor.

    Parameters
    ----------
    sigma : (3, 3) float
        Stress tensor (compression positive); its symmetric part is used.

    Returns
    -------
    p : float
        ``tr(sigma) / 3``.
    q : float
        ``sqrt(3/2 s:s)``, ``s = sym(sigma) - p I``.
    """
    s = np.asarray(sigma, dtype=np.float64)
    if s.shape != (3, 3):
        raise ValueError(f"sigma must have shape (3, 3), got {s.shape}")
    if not np.all(np.isfinite(s)):
        return math.nan, math.nan
    sym = 0.5 * (s + s.T)
    p = float(np.trace(sym) / 3.0)
    dev = sym - p * np.eye(3)
    return p, float(math.sqrt(1.5 * float(np.sum(dev * dev))))


def stress_tensor(sim, volume=None):
    """Love-Weber stress tensor (Pa, compression positive).

    Parameters
    ----------
    sim : dem.Simulation
    volume : float, optional
        Volume (m^3); default :func:`specimen_volume` (cell volume, or the inner volume of the box).

    Returns
    -------
    (3, 3) float
        ``sigma[a, b] = (1/V) sum_c f_a l_b`` over the active contacts (particle pairs through their periodic
        images, plus the wall contacts; see the module docstring).

    Raises
    ------
    ValueError
        When the volume is undefined (no cell, no single closed box, no ``volume``).
    """
    v = specimen_volume(sim, volume)
    return _sums(sim)["stress_sum"] / v


def boundary_stress(sim):
    """Normal stresses of the box wall pairs (Pa, compression positive).

    Parameters
    ----------
    sim : dem.Simulation
        With one box of :meth:`dem.Simulation.add_box`.

    Returns
    -------
    (3,) float
        Per axis x, y, z the mean of the two opposite faces' stresses ``-F.n / area`` (current face areas); a
        face without a stress (the sides and the missing top of an open box) is left out of the mean (NaN when
        neither face has one).

    Raises
    ------
    ValueError
        Without a box, or with several.
    """
    _check_sim(sim)
    boxes = sim.walls.box_indices
    if len(boxes) != 1:
        raise ValueError(f"boundary_stress needs exactly one box of add_box, the simulation has {len(boxes)}")
    box = boxes[0]
    walls = sim.walls
    out = np.full(3, math.nan)
    for a in range(3):
        vals = [walls.plane(w).stress for w in box[2 * a:2 * a + 2] if w >= 0]
        vals = [v for v in vals if math.isfinite(v)]
        if vals:
            out[a] = float(np.mean(vals))
    return out


def fabric_tensor(sim):
    """Contact fabric tensor ``(1/Nc) sum n (x) n`` over the active particle-particle contacts.

    Parameters
    ----------
    sim : dem.Simulation

    Returns
    -------
    (3, 3) float
        Symmetric, unit trace; NaN without contacts.
    """
    _check_sim(sim)
    d = _sums(sim)
    if d["n_pair"] == 0:
        return np.full((3, 3), np.nan)
    return d["fabric_sum"] / d["n_pair"]


def _rattler_mask(n, pairs, min_contacts):
    """(n,) bool rattler flags by iterative removal (vectorised; oracle: dem._measure_ref.rattlers)."""
    alive = np.ones(n, bool)
    a, b = pairs[:, 0], pairs[:, 1]
    while True:
        keep = alive[a] & alive[b]
        cnt = np.bincount(a[keep], minlength=n) + np.bincount(b[keep], minlength=n)
        drop = alive & (cnt < min_contacts)
        if not drop.any():
            return ~alive, cnt
        alive &= ~drop


def _coordination_from(n, counts, pairs, rattlers, min_contacts, mask=None):
    """The :func:`coordination` dict; ``mask`` = a precomputed :func:`_rattler_mask`."""
    rat, cnt = _rattler_mask(n, pairs, min_contacts) if mask is None else mask
    if rattlers:
        return {"mean": float(2.0 * len(pairs) / n) if n else math.nan,
                "histogram": np.bincount(counts, minlength=1).astype(np.int64), "n_rattlers": int(rat.sum())}
    keep = ~rat
    m = int(keep.sum())
    # contacts among non-rattlers: each counted at both ends
    return {"mean": float(cnt[keep].sum() / m) if m else math.nan,
            "histogram": np.bincount(cnt[keep], minlength=1).astype(np.int64), "n_rattlers": int(rat.sum())}


def _min_contacts(min_contacts):
    if isinstance(min_contacts, bool) or not isinstance(min_contacts, numbers.Integral) or min_contacts < 1:
        raise ValueError(f"min_contacts must be an integer >= 1, got {min_contacts!r}")
    return int(min_contacts)


def coordination(sim, rattlers=True, min_contacts=2):
    """Mean coordination number and its distribution (particle-particle contacts).

    Parameters
    ----------
    sim : dem.Simulation
    rattlers : bool
        ``True``: over every particle (``mean = 2 Nc / N``). ``False``: rattlers removed (see the module
        docstring): over the remaining particles and the contacts among them.
    min_contacts : int
        Rattler threshold: fewer contacts than this (default 2).

    Returns
    -------
    dict
        ``mean`` (float; NaN with no particle left), ``histogram`` (k,) int (``histogram[c]`` particles with ``c``
        contacts), ``n_rattlers`` (int; computed in both cases).
    """
    _check_sim(sim)
    min_contacts = _min_contacts(min_contacts)
    d = _sums(sim, pairs=True)
    return _coordination_from(len(d["coordination"]), d["coordination"], d["pairs"], bool(rattlers), min_contacts)


def measure(sim, volume=None, strain_rate=None, mean_diameter=None, min_contacts=2):
    """Every measurement of the specimen at the current state, from one compiled pass.

    Parameters
    ----------
    sim : dem.Simulation
    volume : float, optional
        Specimen volume (m^3); default :func:`specimen_volume`.
    strain_rate : float, optional
        Strain rate of the test (1/s; its magnitude is used) for the inertial number.
    mean_diameter : float, optional
        Grain diameter ``d`` of the inertial number (m); default the mean volume-equivalent diameter
        ``(6 V_i / pi)^(1/3)`` of the grains.
    min_contacts : int
        Rattler threshold (:func:`coordination`).

    Returns
    -------
    dict
        ``stress`` (3, 3) Pa; ``p``, ``q`` Pa (:func:`stress_invariants`); ``boundary_stress`` (3,) Pa (NaN without
        a box); ``fabric`` (3, 3); ``coordination`` and ``coordination_no_rattlers`` (means),
        ``coordination_histogram`` and ``coordination_histogram_no_rattlers`` (k,) int, ``n_rattlers``;
        ``n_contacts`` (particle pairs), ``n_wall_contacts``; ``mean_normal_force`` (N, mean of ``f.n`` over the
        particle pairs); ``porosity``, ``void_ratio``, ``volume`` (m^3), ``solid_volume`` (m^3);
        ``unbalanced_force`` (mean ``|contact forces + gravity|`` over the particles / mean ``|contact force|`` over every
        contact, YADE's ``unbalancedForce``; NaN without contacts); ``inertial_number``
        (``|strain_rate| d sqrt(rho / p)``, ``rho`` the grain density; NaN without ``strain_rate`` or with
        ``p <= 0``); ``kinetic_energy`` (J, translational + rotational), ``kinetic_translational``,
        ``kinetic_rotational``; ``bonds_intact``, ``bonds_broken`` (cemented contacts, :mod:`dem.bonds`; 0 without
        bonds); ``step``, ``time``.

    Raises
    ------
    ValueError
        When the volume is undefined (no cell, no single closed box, no ``volume``) or an argument is invalid.
    """
    _check_sim(sim)
    if strain_rate is not None:
        if isinstance(strain_rate, bool) or not isinstance(strain_rate, numbers.Real):
            raise TypeError(f"strain_rate must be a number, got {type(strain_rate).__name__}")
        if not math.isfinite(float(strain_rate)):
            raise ValueError(f"strain_rate must be finite, got {strain_rate!r}")
    mean_diameter = _positive(mean_diameter, "mean_diameter")
    min_contacts = _min_contacts(min_contacts)
    v = specimen_volume(sim, volume)
    eng = sim.state.engine
    d = eng.measure_sums(True)
    n = len(d["coordination"])
    sigma = d["stress_sum"] / v
    p, q = stress_invariants(sigma)
    npair, nwall = d["n_pair"], d["n_wall"]
    vi = _grain_volumes(sim, eng)
    vs = float(vi.sum())
    mask = _rattler_mask(n, d["pairs"], min_contacts)
    with_r = _coordination_from(n, d["coordination"], d["pairs"], True, min_contacts, mask)
    no_r = _coordination_from(n, d["coordination"], d["pairs"], False, min_contacts, mask)
    nall = npair + nwall
    mean_f = d["sum_force_all"] / nall if nall else 0.0
    unb = (d["sum_net_force"] / n) / mean_f if (n and mean_f > 0) else math.nan
    if strain_rate is None or not p > 0:
        inertial = math.nan
    else:
        dm = mean_diameter if mean_diameter is not None else float(np.mean(np.cbrt(6.0 * vi / math.pi)))
        rho = float(np.sum(eng.arrays["m"]) / vs)
        inertial = abs(float(strain_rate)) * dm * math.sqrt(rho / p)
    bs = boundary_stress(sim) if (not sim.state.has_cell and len(sim.walls.box_indices) == 1) else np.full(3, math.nan)
    sc = eng.scalars()
    nbond = eng.bond_counts()
    return {
        "step": int(sc["step"]), "time": float(sc["time"]),
        "stress": sigma, "p": p, "q": q, "boundary_stress": bs,
        "fabric": d["fabric_sum"] / npair if npair else np.full((3, 3), np.nan),
        "coordination": with_r["mean"], "coordination_no_rattlers": no_r["mean"],
        "coordination_histogram": with_r["histogram"], "coordination_histogram_no_rattlers": no_r["histogram"],
        "n_rattlers": no_r["n_rattlers"], "n_contacts": int(npair), "n_wall_contacts": int(nwall),
        "mean_normal_force": d["sum_normal_force"] / npair if npair else math.nan,
        "volume": v, "solid_volume": vs, "porosity": 1.0 - vs / v, "void_ratio": v / vs - 1.0,
        "unbalanced_force": unb, "inertial_number": inertial,
        "kinetic_energy": d["kinetic_translational"] + d["kinetic_rotational"],
        "kinetic_translational": d["kinetic_translational"], "kinetic_rotational": d["kinetic_rotational"],
        "bonds_intact": nbond[0], "bonds_broken": nbond[1],
    }
