"""Cemented contacts: the parallel bond of Potyondy & Cundall (2004).

A bond is a cemented disc of radius ``R = lambda min(R_i, R_j)`` glued between two grains at their contact, acting
in parallel with the contact law (Potyondy & Cundall 2004, Int. J. Rock Mech. Min. Sci. 41:1329, Eqs. 6-13). It
carries a normal force ``Fn`` (tension and compression), a shear force ``Fs`` and a moment ``M`` (bending and
twisting), built incrementally from the relative motion at the contact point from zero at bonding::

    A = pi R^2,  I = pi R^4 / 4,  J = 2 I
    Fn <- Fn - kn A vn dt                   (compression > 0; vn > 0 when the grains separate)
    Fs <- Fs - ks A vt dt                   (carried in the rotating contact frame as the tangential spring)
    M  <- M - (kn I ws + ks J wn n) dt      (w = w_partner - w_i = ws + wn n; rotated with the grains' mean spin)

and breaks for good when the largest tensile or shear stress on its section exceeds the strength::

    sigma = -Fn / A + |Ms| R / I > sigma_c      or      tau = |Fs| / A + |Mn| R / J > tau_c

(``Ms``, ``Mn`` the bending and twisting parts of ``M``). The compiled law is ``dem/_law_bond_pc.pxd`` (registry
entry ``"parallel"`` of :data:`dem.laws.BOND_LAWS`); :func:`bond_parallel` is its NumPy reference.

Parameters (:class:`dem.Material`, SI units): ``bond_strength_normal`` sigma_c and ``bond_strength_shear`` tau_c
(Pa; a pair bonds only when both materials give both, and uses the smaller values), ``bond_radius_ratio`` lambda
(default 1), ``bond_normal_stiffness`` / ``bond_shear_stiffness`` kn, ks (stiffness per area, Pa/m; pair value the
series combination ``2 a b / (a + b)``). Without explicit stiffnesses, :func:`bond_stiffness` derives them at
bonding from the contact law so that the bond is as stiff as the contact: the linear law ``kn = k_n / A`` (the
bond's normal stiffness ``kn A`` equals the contact's), Hertz-Mindlin ``kn = E* / (R_i + R_j)`` (Potyondy &
Cundall's ``E_c / (R_i + R_j)`` with the pair modulus E*), and ``ks = kn kt / kn`` with the contact's stiffness
ratio (linear ``k_t / k_n``, Hertz-Mindlin ``4 G* / E*``, both the Mindlin ratio ``2 (1 - nu) / (2 - nu)`` by
default). The grain radius is that of the sphere of the grain's volume (the radius for spheres). Radius and
stiffnesses are frozen per bond at bonding.

:meth:`dem.Simulation.bond_contacts` bonds every particle pair in contact at that moment; an intact bond keeps its
pair evaluated when the grains separate (the slot stays in the contact list across rebuilds, whatever the skin;
spheres use the centre line, other grains the last contact normal carried with the grains' mean spin, with the
midpoint of the two support points along it as the contact point), and bonds survive rebuilds and checkpoints
(per-contact history ``bond``: state, forces, moment, radius, stiffnesses). A broken bond never re-forms. Walls
are never bonded.
"""
import logging
import math

import numpy as np

from . import laws

logger = logging.getLogger(__name__)

__all__ = ["bond_parallel", "pair_bond", "bond_model_id", "bond_stiffness", "bond_contacts", "bond_counts",
           "bond_table", "BOND_STATES", "HIST_WIDTH"]

#: values of the state (first value of the per-contact ``bond`` history)
BOND_STATES = {"none": 0, "intact": 1, "broken": 2}

#: doubles per contact of the ``bond`` history: state, Fn, Fs (3), M (3), R, kn, ks
HIST_WIDTH = 11


def _energy(h, n, area, inertia):
    mn = h[5:8] @ n
    ms2 = max(h[5:8] @ h[5:8] - mn * mn, 0.0)
    return 0.5 * (h[1] ** 2 / (h[9] * area) + (h[2:5] @ h[2:5]) / (h[10] * area) + ms2 / (h[9] * inertia)
                  + mn * mn / (h[10] * 2.0 * inertia))


def _carry_spring(f, n, wa, wb, dt):
    """The tangential spring's carry (dem/_law_coulomb.pxd): projection on the tangent plane, twist about the
    normal by the mean spin, the length kept."""
    f0 = f @ f
    if f0 == 0.0:
        return f
    f = f - (f @ n) * n
    om = 0.5 * dt * ((wa + wb) @ n)
    f = f + om * np.cross(n, f)
    f1 = f @ f
    if f1 > 0.0:
        f = f * math.sqrt(f0 / f1)
    return f


def bond_parallel(dt, normal, vrel, wa, wb, hist, sigma_c, tau_c):
    """NumPy reference of the compiled parallel bond (``dem/_law_bond_pc.pxd``) for one evaluation.

    Parameters
    ----------
    dt : float
    normal : (3,) float
        Unit contact normal from grain i to its partner.
    vrel : (3,) float
        Velocity of the partner's contact point minus i's.
    wa, wb : (3,) float
        Angular velocities of i and of the partner.
    hist : (11,) float
        Bond history: state (:data:`BOND_STATES`; only 1, intact, does anything), normal force (compression > 0),
        shear force (3) and moment (3) on the partner, bond radius, normal and shear stiffness per area.
    sigma_c, tau_c : float
        Normal and shear strength (Pa).

    Returns
    -------
    dict
        ``force`` (3,) added to the force on the partner, ``torque`` (3,) added to the torque on i (the partner
        gets its negative), ``fn`` added to the signed normal force, ``elastic`` stored energy, ``dissipated``,
        ``hist`` after the update.
    """
    n = np.asarray(normal, float)
    vr = np.asarray(vrel, float)
    wa = np.asarray(wa, float)
    wb = np.asarray(wb, float)
    h = np.array(hist, float)
    zero = {"force": np.zeros(3), "torque": np.zeros(3), "fn": 0.0, "elastic": 0.0, "dissipated": 0.0, "hist": h}
    if h[0] != 1.0:
        return zero
    r = h[8]
    area = math.pi * r * r
    inertia = 0.25 * area * r * r
    h[2:5] = _carry_spring(h[2:5], n, wa, wb, dt)
    m0 = h[5:8] @ h[5:8]
    if m0 > 0.0:
        m = h[5:8] + np.cross(0.5 * dt * (wa + wb), h[5:8])
        if m @ m > 0.0:
            m = m * math.sqrt(m0 / (m @ m))
        h[5:8] = m
    e_old = _energy(h, n, area, inertia)
    vn = vr @ n
    vt = vr - vn * n
    wr = wb - wa
    wn = wr @ n
    h[1] -= h[9] * area * vn * dt
    h[2:5] -= h[10] * area * vt * dt
    h[5:8] -= (h[9] * inertia * (wr - wn * n) + h[10] * 2.0 * inertia * wn * n) * dt
    mn = h[5:8] @ n
    ms = math.sqrt(max(h[5:8] @ h[5:8] - mn * mn, 0.0))
    sigma = -h[1] / area + ms * r / inertia
    tau = math.sqrt(h[2:5] @ h[2:5]) / area + abs(mn) * r / (2.0 * inertia)
    if sigma > sigma_c or tau > tau_c:
        h[0] = 2.0
        h[1:8] = 0.0
        zero.update(hist=h, dissipated=e_old)
        return zero
    e_new = _energy(h, n, area, inertia)
    diss = -(h[1] * vn + h[2:5] @ vt + h[5:8] @ wr) * dt - (e_new - e_old)
    return {"force": h[1] * n + h[2:5], "torque": -h[5:8].copy(), "fn": float(h[1]), "elastic": e_new,
            "dissipated": diss, "hist": h}


def pair_bond(ma, mb, e):
    """Pair parameters of the parallel bond (registry ``pair`` hook): ``bond_sigma_c``, ``bond_tau_c``, the
    smaller of the two materials' strengths; 0 (the pair never bonds) when either material has none."""
    sn = (ma.bond_strength_normal, mb.bond_strength_normal)
    ss = (ma.bond_strength_shear, mb.bond_strength_shear)
    if None in sn or None in ss:
        return {"bond_sigma_c": 0.0, "bond_tau_c": 0.0}
    return {"bond_sigma_c": min(sn), "bond_tau_c": min(ss)}


def _bondable(m):
    """Whether material ``m`` gives both bond strengths."""
    return m.bond_strength_normal is not None and m.bond_strength_shear is not None


def bond_model_id(materials):
    """Compiled id of the bond model the engine runs for ``materials``: the parallel bond when a material has
    both bond strengths, else 0 (off: nothing of the model is built, no per-contact bond history)."""
    on = any(_bondable(m) for m in materials)
    return laws.BOND_LAWS["parallel"].id if on else 0


def _pair_value(a, b):
    """Series combination ``2 a b / (a + b)`` (None when either is None)."""
    if a is None or b is None:
        return None
    return 2.0 * a * b / (a + b)


def _grain_radius(mass, density):
    """Radius of the sphere of the grain's volume (m / rho)."""
    return np.cbrt(3.0 * np.asarray(mass, float) / (4.0 * math.pi * np.asarray(density, float)))


def bond_stiffness(ma, mb, contact_model, tables, a, b, r_i, r_j, radius):
    """Bond stiffnesses per area (kn, ks) in Pa/m for bonds of radius ``radius`` (array) between grains of
    radii ``r_i``, ``r_j`` (arrays) of materials ``ma`` (index ``a``) and ``mb`` (index ``b``): the materials'
    ``bond_normal_stiffness`` / ``bond_shear_stiffness`` when both give them, else the rule of the module
    docstring from the contact law's pair parameters ``tables`` (:func:`dem.materials.pair_tables`)."""
    area = math.pi * np.asarray(radius, float) ** 2
    kn = _pair_value(ma.bond_normal_stiffness, mb.bond_normal_stiffness)
    ks = _pair_value(ma.bond_shear_stiffness, mb.bond_shear_stiffness)
    if contact_model == "linear":
        kc, ktc = float(tables["kn"][a, b]), float(tables["kt"][a, b])
        ratio = ktc / kc if kc > 0 else 0.0
        kn_d = kc / area
    else:
        es, gs = float(tables["estar"][a, b]), float(tables["gstar"][a, b])
        ratio = 4.0 * gs / es if es > 0 else 0.0
        kn_d = es / (np.asarray(r_i, float) + np.asarray(r_j, float))
    kn_arr = np.broadcast_to(kn_d if kn is None else kn, area.shape).astype(float)
    ks_arr = np.broadcast_to(kn_arr * ratio if ks is None else ks, area.shape).astype(float)
    return kn_arr, ks_arr


def _critical_bond_step(m_i, m_j, I_i, I_j, r_i, r_j, area, inertia, kn, ks, kc):
    """Smallest ``2 / omega`` over the bonds: normal (bond + contact spring on the pair's reduced mass), shear
    at the contact point (translation and rotation of both grains) and bending (rotation of both)."""
    w2n = (kn * area + kc) * (1.0 / m_i + 1.0 / m_j)
    w2s = ks * area * (1.0 / m_i + r_i ** 2 / I_i + 1.0 / m_j + r_j ** 2 / I_j)
    w2b = kn * inertia * (1.0 / I_i + 1.0 / I_j)
    w2 = np.maximum(np.maximum(w2n, w2s), w2b)
    return float(2.0 / np.sqrt(w2.max())) if w2.size else math.inf


def bond_contacts(engine, materials, contact_model, tables, dt):
    """Bond every particle pair of ``engine``'s contact list in contact now (overlap > 0, not bonded before, both
    materials with bond strengths): called by :meth:`dem.Simulation.bond_contacts`.

    Parameters
    ----------
    engine : dem._engine.Engine
        The compiled state (its contact list is exported, bonded and imported back: bit-exact otherwise).
    materials : sequence of dem.Material
        The simulation's materials, by index.
    contact_model : str
        Normal law name (the stiffness rule depends on it).
    tables : dict
        :func:`dem.materials.pair_tables` of ``materials``.
    dt : float
        Time step (a warning is logged when it exceeds the critical step of the bonded pairs).

    Returns
    -------
    int
        Number of contacts bonded.
    """
    engine.prepare()
    d = engine.export_list()
    if "bond" not in d:
        raise ValueError("no material has bond strengths (dem.Material(bond_strength_normal=..., "
                         "bond_strength_shear=...)): there is nothing to bond with")
    arr = engine.arrays
    hist = np.asarray(d["bond"], float).reshape(-1, HIST_WIDTH).copy()
    state = hist[:, 0]
    sel = (np.asarray(d["active"]) != 0) & (np.asarray(d["kind"]) == 0) & (state == 0) & \
        (np.asarray(d["overlap"]) > 0)
    idx = np.nonzero(sel)[0]
    mat = np.asarray(arr["mat"])
    i, j = np.asarray(d["i"])[idx], np.asarray(d["j"])[idx]
    dens = np.array([m.density for m in materials], float)
    rad = _grain_radius(arr["m"], dens[mat])
    inert = np.asarray(arr["I"]).mean(axis=1)
    nb = 0
    steps = []
    for a in range(len(materials)):
        for b in range(len(materials)):
            ma, mb = materials[a], materials[b]
            if not (_bondable(ma) and _bondable(mb)):
                continue
            pick = (mat[i] == a) & (mat[j] == b)
            if not pick.any():
                continue
            k = idx[pick]
            ri, rj = rad[i[pick]], rad[j[pick]]
            lam = min(ma.bond_radius_ratio, mb.bond_radius_ratio)
            rb = lam * np.minimum(ri, rj)
            kn, ks = bond_stiffness(ma, mb, contact_model, tables, a, b, ri, rj, rb)
            if not (np.all(kn > 0) and np.all(ks > 0) and np.all(np.isfinite(kn)) and np.all(np.isfinite(ks))):
                raise ValueError(f"bond_contacts: materials {ma.name or a!r} and {mb.name or b!r} give no finite, "
                                 "positive bond stiffness (set bond_normal_stiffness and bond_shear_stiffness, Pa/m)")
            hist[k, 0] = BOND_STATES["intact"]
            hist[k, 1:8] = 0.0
            hist[k, 8] = rb
            hist[k, 9] = kn
            hist[k, 10] = ks
            nb += len(k)
            area = math.pi * rb ** 2
            kc = float(tables["kn"][a, b]) if contact_model == "linear" else 0.0
            steps.append(_critical_bond_step(arr["m"][i[pick]], arr["m"][j[pick]], inert[i[pick]],
                                             inert[j[pick]], ri, rj, area, 0.25 * area * rb ** 2, kn, ks,
                                             kc))
    if nb == 0:
        logger.info("bond_contacts: no contact to bond")
        return 0
    d = dict(d)
    d["bond"] = hist
    gap = np.asarray(d["gap_bound"], float).copy()
    gap[state == 1] = -1.0
    d["gap_bound"] = gap
    engine.import_list(d)
    crit = min(steps)
    if dt > crit:
        logger.warning("bond_contacts: dt = %.3g s exceeds the critical step of the bonded pairs (%.3g s): the "
                       "bonds may blow up; use a smaller dt", dt, crit)
    logger.info("bond_contacts: %d contacts bonded (critical step of the bonds %.3g s)", nb, crit)
    return nb


def bond_counts(contacts):
    """Numbers of intact and broken bonds in a contact list (:attr:`dem.State.contacts`, or
    :meth:`dem.Simulation.contacts`): dict ``{"intact": int, "broken": int}`` (zeros without bonds)."""
    h = contacts.get("bond")
    if h is None:
        return {"intact": 0, "broken": 0}
    st = np.asarray(h).reshape(-1, HIST_WIDTH)[:, 0]
    return {"intact": int(np.count_nonzero(st == 1)), "broken": int(np.count_nonzero(st == 2))}


def bond_table(contacts):
    """The bond history of a contact list as named columns: dict of arrays ``state`` (m,), ``normal_force``
    (m,) (compression > 0), ``shear_force`` (m, 3) and ``moment`` (m, 3) on the partner, ``radius`` (m,),
    ``normal_stiffness``, ``shear_stiffness`` (m,) per area, plus ``i``, ``j`` (empty without bonds)."""
    h = contacts.get("bond")
    if h is None:
        h = np.zeros((0, HIST_WIDTH))
        ij = np.zeros(0, np.int64)
        contacts = {"i": ij, "j": ij}
    h = np.asarray(h, float).reshape(-1, HIST_WIDTH)
    return {"state": h[:, 0].astype(np.int64), "normal_force": h[:, 1].copy(), "shear_force": h[:, 2:5].copy(),
            "moment": h[:, 5:8].copy(), "radius": h[:, 8].copy(), "normal_stiffness": h[:, 9].copy(),
            "shear_stiffness": h[:, 10].copy(), "i": np.asarray(contacts["i"]).copy(),
            "j": np.asarray(contacts["j"]).copy()}
