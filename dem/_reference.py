"""NumPy reference implementations of the compiled kernels of :mod:`dem._engine` (for tests).

* :func:`rot_drift` -- free rigid-body rotation over ``dt`` by the symmetric principal-axis splitting;
* :func:`contact_law` -- force of one contact (the normal law's reference hook of :data:`dem.laws.NORMAL_LAWS`:
  :func:`normal_linear`, :func:`normal_hertz`; Coulomb-capped spring), with the optional rolling resistance model;
* :func:`rolling_epsd2` -- the elastic-plastic spring rolling torque (EPSD2) of one contact;
* :func:`rolling_cdt` -- the constant directional rolling torque (CDT) of one contact, capped against reversal;
* :func:`free_body_step` -- one kick-drift-kick step of a single body under a constant force and torque;
* :func:`obb_separated` -- separating-axis test of two oriented boxes by projecting all corners;
* :func:`ellipsoid_scale_sampled` -- the largest norm over a unit PSE octant, by dense surface sampling.
"""
import numpy as np

from morpho.transforms import quaternion_multiply, rotate

from . import laws

__all__ = ["rot_drift", "contact_law", "normal_linear", "normal_hertz", "rolling_epsd2", "rolling_cdt",
           "ROLLING_REFERENCES", "free_body_step", "omega_from_momentum", "obb_separated", "ellipsoid_scale_sampled"]


def _conj(q):
    q = np.array(q, float)
    q[1:] *= -1
    return q


def rot_drift(q, L, inertia, dt):
    """Orientation (4,) after a free rotation of ``dt`` (world angular momentum ``L`` (3,) is invariant).

    Sequence of exact rotations about body axes: 1 (dt/2), 2 (dt/2), 3 (dt), 2 (dt/2), 1 (dt/2).
    """
    q = np.array(q, float)
    Lb = rotate(_conj(q), np.asarray(L, float))
    for k, h in ((0, dt / 2), (1, dt / 2), (2, dt), (1, dt / 2), (0, dt / 2)):
        th = Lb[k] / inertia[k] * h
        qa = np.zeros(4)
        qa[0] = np.cos(th / 2)
        qa[k + 1] = np.sin(th / 2)
        q = quaternion_multiply(q, qa)
        k1, k2 = (k + 1) % 3, (k + 2) % 3
        a, b = Lb[k1], Lb[k2]
        Lb[k1] = np.cos(th) * a + np.sin(th) * b
        Lb[k2] = -np.sin(th) * a + np.cos(th) * b
    return q / np.linalg.norm(q)


def omega_from_momentum(q, L, inertia):
    """World angular velocity (3,) of a body with principal-frame quaternion ``q`` and world momentum ``L``."""
    return rotate(q, rotate(_conj(q), L) / np.asarray(inertia, float))


def free_body_step(x, v, q, L, mass, inertia, force, torque, dt):
    """One kick-drift-kick step with a constant force (3,) and torque (3,) (world frame)."""
    v = v + 0.5 * dt * force / mass
    L = L + 0.5 * dt * torque
    x = x + dt * v
    q = rot_drift(q, L, inertia, dt)
    v = v + 0.5 * dt * force / mass
    L = L + 0.5 * dt * torque
    return x, v, q, L


def contact_law(model, friction, dt, overlap, normal, vrel, meff, rstar, kn, kt, mu, damp, estar, gstar, ft,
                rolling=None, mu_roll=0.0, wa=(0.0, 0.0, 0.0), wb=(0.0, 0.0, 0.0), roll_spring=(0.0, 0.0, 0.0)):
    """Force on body B of one contact: returns ``(force (3,), ft (3,), fn, elastic_energy, dissipated)``.

    ``model`` the compiled id of a normal law (its ``reference`` hook computes the normal part; ids not
    registered use Hertz, as the engine's dispatch did): 0: linear ``kn d - damp sqrt(m kn) vn``; 1: Hertz ``kh d^1.5 - damp sqrt(m kh) d^0.25 vn`` with
    ``kh = 4/3 E* sqrt(R*)`` and ``kt = 8 G* sqrt(R* d)``. ``vn = vrel . n``; the spring ``ft`` is incremented by
    ``-kt vt dt`` and capped at ``mu max(fn, 0)``.

    ``rolling`` (a name of :data:`ROLLING_REFERENCES`, None: off) adds the rolling model with coefficient
    ``mu_roll``, angular velocities ``wa`` (body A) and ``wb`` (partner) and the model's spring ``roll_spring``
    (3,); the result then also holds ``(rolling torque on A (3,), roll_spring (3,))`` and the rolling energies
    are included in ``elastic_energy`` and ``dissipated``.
    """
    n = np.asarray(normal, float)
    vr = np.asarray(vrel, float)
    ft = np.array(ft, float)
    vn = vr @ n
    law = _NORMAL_BY_ID.get(model, laws.NORMAL_LAWS["hertz_mindlin"])
    pp = {"kn": kn, "kt": kt, "mu": mu, "damp": damp, "estar": estar, "gstar": gstar, "mu_roll": mu_roll}
    fel, fd, ktc, eel = laws.hook(law.reference)(overlap, vn, meff, rstar, pp)
    fn = fel + fd
    diss = -fd * vn * dt
    f = fn * n
    if friction and mu > 0 and ktc > 0:
        e_old = 0.5 * (ft @ ft) / ktc
        vt = vr - vn * n
        ft = ft - ktc * vt * dt
        fmax = mu * max(fn, 0.0)
        f2 = ft @ ft
        if f2 > fmax ** 2:
            ft = ft * (fmax / np.sqrt(f2) if f2 > 0 else 0.0)
            f2 = fmax ** 2
        # -(work of the applied tangential force) - (change of spring energy): exact balance of the update
        diss += -(ft @ vt) * dt - (0.5 * f2 / ktc - e_old)
        eel += 0.5 * f2 / ktc
        f = f + ft
    if rolling is None:
        return f, ft, fn, eel, diss
    torque, spring, e_r, d_r = ROLLING_REFERENCES[rolling](dt, n, wa, wb, meff, rstar, ktc, mu_roll, fn,
                                                           roll_spring)
    return f, ft, fn, eel + e_r, diss + d_r, torque, spring


def normal_linear(overlap, vn, meff, rstar, p):
    """Linear spring-dashpot (reference of ``dem/_law_linear.pxd``): ``(fel, fd, kt, elastic energy)`` of the
    pair parameters ``p`` (dict of :data:`dem.laws.PAIR_PARAMS`)."""
    kn = p["kn"]
    fel, fd, ktc = kn * overlap, -p["damp"] * np.sqrt(meff * kn) * vn, p["kt"]
    return fel, fd, ktc, 0.5 * kn * overlap ** 2


def normal_hertz(overlap, vn, meff, rstar, p):
    """Hertz-Mindlin (reference of ``dem/_law_hertz.pxd``): same arguments and results as
    :func:`normal_linear`."""
    kh = 4.0 / 3.0 * p["estar"] * np.sqrt(rstar)
    fel = kh * overlap ** 1.5
    fd = -p["damp"] * np.sqrt(meff * kh) * overlap ** 0.25 * vn
    ktc = 8 * p["gstar"] * np.sqrt(rstar * overlap)
    return fel, fd, ktc, 0.4 * kh * overlap ** 2.5


def _rolling_velocity(n, wa, wb):
    """Relative rolling angular velocity: ``wa - wb`` without its component along the unit normal ``n``."""
    w = np.asarray(wa, float) - np.asarray(wb, float)
    return w - (w @ n) * n


def rolling_epsd2(dt, normal, wa, wb, meff, rstar, kt, mu_roll, fn, spring):
    """Elastic-plastic spring rolling resistance without dashpot (EPSD2: Ai et al. 2011 model C with the
    stiffness ``kr = kt R*^2`` of Iwashita & Oda 1998; LIGGGHTS ``rolling_friction epsd2``).

    Parameters
    ----------
    dt : float
    normal : (3,) float
        Unit contact normal.
    wa, wb : (3,) float
        Angular velocities of body A and of its partner.
    meff : float
        Effective mass (unused by this model).
    rstar : float
        Rolling radius R*.
    kt : float
        Tangential stiffness of the contact (from the normal model).
    mu_roll : float
        Coefficient of rolling resistance.
    fn : float
        Signed normal force (tension < 0).
    spring : (3,) float
        Spring torque on A from the last step.

    Returns
    -------
    torque : (3,) float
        Rolling torque on A (the partner gets its negative).
    spring : (3,) float
        Updated spring (= torque).
    elastic : float
        ``|M|^2 / (2 kr)``.
    dissipated : float
        ``-M . w_r dt`` minus the change of the stored energy.
    """
    n = np.asarray(normal, float)
    m = np.array(spring, float)
    kr = kt * rstar ** 2
    if not (kr > 0 and mu_roll > 0):
        return np.zeros(3), np.zeros(3), 0.0, 0.0
    length = np.linalg.norm(m)
    if length > 0:
        # carry into the current tangent plane, keeping the length
        m = m - (m @ n) * n
        if np.linalg.norm(m) > 0:
            m *= length / np.linalg.norm(m)
    e_old = 0.5 * (m @ m) / kr
    wr = _rolling_velocity(n, wa, wb)
    m = m - kr * wr * dt
    mmax = mu_roll * rstar * max(fn, 0.0)
    if np.linalg.norm(m) > mmax:
        m = m * (mmax / np.linalg.norm(m)) if np.linalg.norm(m) > 0 else np.zeros(3)
    e_new = 0.5 * (m @ m) / kr
    return m.copy(), m, e_new, -(m @ wr) * dt - (e_new - e_old)


def rolling_cdt(dt, normal, wa, wb, meff, rstar, kt, mu_roll, fn, spring):
    """Constant directional torque (Ai et al. 2011 model A; LIGGGHTS ``rolling_friction cdt``) with the cap that
    keeps one step from reversing the relative rolling velocity: ``|M| = min(mu_r R* max(fn, 0), I_r |w_r| / dt)``,
    ``I_r = 0.04 meff R*^2``, against ``w_r``. Same arguments and results as :func:`rolling_epsd2` (``kt`` and
    ``spring`` unused: no history, the returned spring is ``spring`` unchanged; nothing stored)."""
    n = np.asarray(normal, float)
    wr = _rolling_velocity(n, wa, wb)
    w = np.linalg.norm(wr)
    mag = min(mu_roll * rstar * max(fn, 0.0), 0.04 * meff * rstar ** 2 * w / dt)
    if not (mag > 0 and w > 0):
        return np.zeros(3), np.array(spring, float), 0.0, 0.0
    return -mag * wr / w, np.array(spring, float), 0.0, mag * w * dt


#: NumPy reference of each compiled rolling model of :data:`dem.laws.ROLLING_LAWS`, by name (their ``reference``)
ROLLING_REFERENCES = {name: laws.hook(law.reference) for name, law in laws.ROLLING_LAWS.items()}
_NORMAL_BY_ID = {law.id: law for law in laws.NORMAL_LAWS.values()}


def obb_separated(ca, Ra, ha, cb, Rb, hb):
    """Reference separating-axis test of two oriented boxes: the 3 + 3 face axes and the 9 edge cross products,
    each tested by projecting all 8 corners of both boxes (no shortcuts)."""
    ca, cb = np.asarray(ca, float), np.asarray(cb, float)
    Ra, Rb = np.asarray(Ra, float), np.asarray(Rb, float)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    va = ca + (signs * np.asarray(ha, float)) @ Ra.T
    vb = cb + (signs * np.asarray(hb, float)) @ Rb.T
    axes = [Ra[:, i] for i in range(3)] + [Rb[:, j] for j in range(3)]
    axes += [np.cross(Ra[:, i], Rb[:, j]) for i in range(3) for j in range(3)]
    for ax in axes:
        nrm = np.linalg.norm(ax)
        if nrm < 1e-9:
            continue
        pa, pb = va @ ax, vb @ ax
        if pa.max() < pb.min() or pb.max() < pa.min():
            return True
    return False


def ellipsoid_scale_sampled(eps1, eps2, n=400):
    """Largest Euclidean norm over the unit PSE octant surface, by dense sampling of the Eq. 1 parametrisation
    (a lower estimate of :func:`dem._engine.ellipsoid_scale`)."""
    eta = np.linspace(0, np.pi / 2, n)[:, None]
    om = np.linspace(0, np.pi / 2, n)[None, :]
    ce, se = np.cos(eta), np.sin(eta)
    co, so = np.cos(om), np.sin(om)
    a = ce ** eps2 * co ** eps1
    b = ce ** eps2 * so ** eps1
    c = se ** eps2 * np.ones_like(om)
    return float(np.sqrt(a ** 2 + b ** 2 + c ** 2).max())
