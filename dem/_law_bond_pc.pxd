# Bond model "parallel" (registry: dem/laws.py): the parallel bond of Potyondy & Cundall (2004, Int. J. Rock Mech.
# Min. Sci. 41:1329, Eqs. 6-13), a cemented disc of radius R between two grains, acting in parallel with the contact.
#   A = pi R^2, I = pi R^4 / 4, J = 2 I                         (R = lambda min(R_i, R_j), frozen at bonding)
#   Fn <- Fn - kn A vn dt            (compression > 0, vn = vrel . n > 0 separating: tension when pulled apart)
#   Fs <- carry(Fs) - ks A vt dt     (force on the partner, vt = vrel - vn n; carried as the Coulomb spring)
#   M  <- rot(M) - (kn I ws + ks J wn n) dt   (moment on the partner, w = w_partner - w_i = ws + wn n; rotated
#                                              with the mean spin of the two grains, the rotation of a rigid pair)
#   breaks for good when  sigma = -Fn / A + |Ms| R / I > sigma_c  or  tau = |Fs| / A + |Mn| R / J > tau_c
# The force on the partner gains Fn n + Fs (the reported normal force gains Fn), the torque on i gains -M.
# Energy: stored Fn^2/(2 kn A) + |Fs|^2/(2 ks A) + |Ms|^2/(2 kn I) + Mn^2/(2 ks J); dissipated = -(work of the
# bond on the relative motion) - (change of the stored energy), i.e. the stored energy when it breaks.
# h (11 per contact): state (0 not bonded, 1 intact: the pair is evaluated even while the grains are apart, 2 broken
# for good), Fn, Fs (3), M (3), R, kn, ks (stiffnesses per area, Pa/m; R, kn, ks frozen at bonding).
from libc.math cimport sqrt as _lb_sqrt, fabs as _lb_fabs
from dem._law cimport ContactKin, LawOut
from dem._law_coulomb cimport carry_spring
from dem._law_params cimport PairParams
from dem._vec cimport v_dot, v_cross


cdef inline double bond_pc_energy(const double* h, const double* n, double area, double inertia) noexcept nogil:
    cdef double mn = v_dot(&h[5], n)
    cdef double ms2 = v_dot(&h[5], &h[5]) - mn * mn
    if ms2 < 0.0:
        ms2 = 0.0
    return 0.5 * (h[1] * h[1] / (h[9] * area) + v_dot(&h[2], &h[2]) / (h[10] * area)
                  + ms2 / (h[9] * inertia) + mn * mn / (h[10] * 2.0 * inertia))


cdef inline void bond_parallel(const PairParams* p, const ContactKin* c, double* h, LawOut* o) noexcept nogil:
    cdef double* fs = &h[2]
    cdef double* mo = &h[5]
    cdef double r = h[8]
    cdef double area = 3.141592653589793 * r * r
    cdef double inertia = 0.25 * area * r * r
    cdef double vt[3]
    cdef double wr[3]
    cdef double th[3]
    cdef double dm[3]
    cdef double e_old, e_new, m0, m1, sc, wn, mn, ms2, sigma, tau
    cdef int a
    if h[0] != 1.0:
        return
    # carry into the current frame (the shear force as the tangential spring, the moment with the mean spin)
    carry_spring(fs, c.n, c.wa, c.wb, c.dt, 1)
    m0 = v_dot(mo, mo)
    if m0 > 0.0:
        for a in range(3):
            th[a] = 0.5 * c.dt * (c.wa[a] + c.wb[a])
        v_cross(th, mo, dm)
        for a in range(3):
            mo[a] += dm[a]
        m1 = v_dot(mo, mo)
        if m1 > 0.0:
            sc = _lb_sqrt(m0 / m1)
            for a in range(3):
                mo[a] *= sc
    e_old = bond_pc_energy(h, c.n, area, inertia)
    # increments from the relative motion at the contact point
    h[1] -= h[9] * area * c.vn * c.dt
    for a in range(3):
        vt[a] = c.vrel[a] - c.vn * c.n[a]
        fs[a] -= h[10] * area * vt[a] * c.dt
        wr[a] = c.wb[a] - c.wa[a]
    wn = v_dot(wr, c.n)
    for a in range(3):
        mo[a] -= (h[9] * inertia * (wr[a] - wn * c.n[a]) + h[10] * 2.0 * inertia * wn * c.n[a]) * c.dt
    # the largest tensile and shear stresses on the bond's section
    mn = v_dot(mo, c.n)
    ms2 = v_dot(mo, mo) - mn * mn
    if ms2 < 0.0:
        ms2 = 0.0
    sigma = -h[1] / area + _lb_sqrt(ms2) * r / inertia
    tau = _lb_sqrt(v_dot(fs, fs)) / area + _lb_fabs(mn) * r / (2.0 * inertia)
    if sigma > p.bond_sigma_c or tau > p.bond_tau_c:
        h[0] = 2.0
        for a in range(1, 8):
            h[a] = 0.0
        o.diss += e_old
        return
    e_new = bond_pc_energy(h, c.n, area, inertia)
    o.diss += -(h[1] * c.vn + v_dot(fs, vt) + v_dot(mo, wr)) * c.dt - (e_new - e_old)
    o.e_el += e_new
    o.fn += h[1]
    if not o.has_torque:
        for a in range(3):
            o.torque[a] = 0.0
        o.has_torque = 1
    for a in range(3):
        o.force[a] += h[1] * c.n[a] + fs[a]
        o.torque[a] -= mo[a]
