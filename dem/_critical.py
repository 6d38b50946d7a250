"""Critical-step rules of the normal contact laws (the ``critical_step`` hook of :data:`dem.laws.NORMAL_LAWS`).

:meth:`dem.Simulation.critical_time_step` gathers what every rule needs in a :class:`CriticalContext` (the
material pairs that can touch, whether any has friction, the effective mass of two of the lightest grains) and
calls the rule of its normal law, which returns the law's part of the estimate (``dt_critical``, ``stiffness``,
``basis`` and any extra diagnostics) or None when no contact can be stiff.
"""
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CriticalContext", "critical_linear", "critical_hertz"]


@dataclass(frozen=True)
class CriticalContext:
    """What a critical-step rule reads.

    Attributes
    ----------
    tables : dict of (M, M) float arrays
        :func:`dem.materials.pair_tables` of the simulation.
    pa, pb : (P,) int arrays
        The material pairs that can touch (grain-grain and grain-wall).
    friction : bool
        Whether any of them has friction (the tangential stiffness counts then).
    meff : float
        Effective contact mass of two of the lightest grains (one against a wall for a single grain), kg.
    particles : dict of arrays
        The particle table (``m``, ``I``, ``v``, ``L``, ``x``, ``rad``, ``sph``, ``shape``, ``mat``).
    wall_velocities : tuple of (n, 3) float arrays
        Velocities of the planes and of the facets.
    gravity : (3,) float
    materials : sequence of dem.Material
    """

    tables: dict
    pa: np.ndarray
    pb: np.ndarray
    friction: bool
    meff: float
    particles: dict
    wall_velocities: tuple
    gravity: np.ndarray
    materials: tuple


def critical_linear(ctx):
    """Linear law: ``2 sqrt(m_eff / k_max) (sqrt(1 + xi^2) - xi)``, ``k_max`` the largest ``kn`` (and ``kt`` with
    friction) of the pairs, ``xi`` the largest damping ratio (velocity Verlet on a damped spring)."""
    tables, pa, pb, meff = ctx.tables, ctx.pa, ctx.pb, ctx.meff
    k = float(np.max(tables["kn"][pa, pb]))
    if ctx.friction:
        k = max(k, float(np.max(tables["kt"][pa, pb])))
    if not k > 0.0:
        return None
    xi = 0.5 * float(np.max(tables["damp"][pa, pb]))
    # velocity Verlet on a damped spring: stable for w dt < 2 (sqrt(1 + xi^2) - xi)
    dtc = 2.0 * math.sqrt(meff / k) * (math.sqrt(1.0 + xi * xi) - xi)
    return {"dt_critical": dtc, "stiffness": k, "basis": "2 sqrt(m_eff/k_max)"}


def critical_hertz(ctx):
    """Hertz-Mindlin: ``2 sqrt(m_eff / k(d))`` with the tangent stiffness at a characteristic overlap ``d`` (see
    :meth:`dem.Simulation.critical_time_step`), or the Rayleigh time step without a speed scale."""
    tables, pa, pb, meff, p = ctx.tables, ctx.pa, ctx.pb, ctx.meff, ctx.particles
    friction = ctx.friction
    m = p["m"]
    estar = float(np.max(tables["estar"][pa, pb]))
    gstar = float(np.max(tables["gstar"][pa, pb]))
    if not estar > 0.0:
        return None
    # the largest equivalent radius a contact can get: spheres their radius, PSEs the engine's clamp of
    # the curvature radius (10 x the bounding radius)
    rmax = float(np.max(np.where(p["sph"].astype(bool), p["shape"][:, 0], 10.0 * p["rad"])))
    # impact-velocity scale: twice the fastest grain plus the fastest wall, and the fall over the extent
    # of the packing along gravity (plus two bounding radii)
    vmax = float(np.max(np.linalg.norm(p["v"], axis=1))) + float(np.max(p["rad"])) * float(
        np.max(np.linalg.norm(p["L"], axis=1) / np.min(p["I"], axis=1)))
    vwall = max([0.0] + [float(np.max(np.linalg.norm(w, axis=1))) for w in ctx.wall_velocities if len(w)])
    g = float(np.linalg.norm(ctx.gravity))
    v_g = 0.0
    if g > 0.0:
        h = float(np.ptp(p["x"] @ (ctx.gravity / g))) + 2.0 * float(np.max(p["rad"]))
        v_g = math.sqrt(2.0 * g * h)
    v = max(2.0 * vmax + vwall, v_g)
    kh = 4.0 / 3.0 * estar * math.sqrt(rmax)
    # largest overlap of an elastic Hertz impact at v (energy: m v^2 / 2 = 0.4 kh d^2.5) and the static
    # overlap under the weight of the heaviest grain
    d_imp = (1.25 * meff * v * v / kh) ** 0.4
    d_st = (float(np.max(m)) * g / kh) ** (2.0 / 3.0)
    d = max(d_imp, d_st)
    # Rayleigh time step (Li, Xu & Thornton 2005, Powder Technol. 160; Thornton 2015, "Granular dynamics,
    # contact mechanics and particle system simulations", Eq. 3.7): pi R sqrt(rho/G) / (0.1631 nu + 0.8766)
    # of the smallest grain, a velocity-independent estimate common in DEM practice
    mats = ctx.materials
    rho = np.array([mats[k].density for k in p["mat"]])
    nu = np.array([mats[k].poisson_ratio for k in p["mat"]])
    gmod = np.array([mats[k].shear_modulus for k in p["mat"]], dtype=np.float64)
    rmin = np.min(p["shape"][:, :6], axis=1)
    t_r = float(np.min(math.pi * rmin * np.sqrt(rho / gmod) / (0.1631 * nu + 0.8766)))
    if d > 0.0:
        # tangent stiffness of the Hertz law at the characteristic overlap (dF/dd = 1.5 kh sqrt(d)) and
        # the Mindlin tangential stiffness 8 G* sqrt(R* d)
        k = 1.5 * kh * math.sqrt(d)
        if friction:
            k = max(k, 8.0 * gstar * math.sqrt(rmax * d))
        dtc = 2.0 * math.sqrt(meff / k)
        basis = "2 sqrt(m_eff/k_Hertz(d)) at d = %.3g m (impact speed %.3g m/s)" % (d, v)
    else:
        k = 0.0
        dtc = t_r
        basis = "Rayleigh time step (no velocity or gravity scale)"
    return {"dt_critical": dtc, "stiffness": k, "basis": basis, "characteristic_overlap": d, "impact_speed": v,
            "rayleigh_time_step": t_r}
