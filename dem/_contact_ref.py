"""NumPy/Python reference implementation of the contact algorithm of :mod:`dem._contact` (test oracle).

The same algorithm, step for step, written for clarity with the NumPy geometry kernels of :mod:`morpho.geometry`
(support function, radial distance): Levenberg-Marquardt on a re-centred two-angle chart minimising
``|d(c)|``, ``d(c) = S_A(c) - S_B(-c)``, with early exit on ``f = c . d < 0``; GJK on eroded shapes when LM stalls;
an acceptance check; and the robust fallback (exact GJK deciding the sign, a monotone Newton descent of ``f`` on the
normal sphere giving the depth). It is slow (one Python call per support evaluation) and meant for a few hundred
pairs in the tests. Results agree with the compiled kernel to rounding on pairs whose path is well conditioned.

Public entry points: :func:`contact_pair`, :func:`contact_plane`, :func:`contact_triangle`,
:func:`bounding_radius_centre`, :func:`bounding_radius_about`, :func:`penetration_bruteforce`.
"""
import logging
import math

import numpy as np

from morpho import geometry as _g
from morpho.transforms import quaternion_to_matrix

from ._contact import METHOD_NAMES

logger = logging.getLogger(__name__)

__all__ = ["contact_pair", "contact_plane", "contact_triangle", "bounding_radius_centre", "bounding_radius_about",
           "penetration_bruteforce", "DEFAULTS"]

METHOD = {name: code for code, name in enumerate(METHOD_NAMES)}
DEFAULTS = dict(e_l=1e-3, e_m=1e-9, e_c=1e-6, max_iter=30, gjk_max_iter=64)
FD_STEP = 1e-6
STEP_MAX = 0.8
LM_SLOW_START = 8
LM_SLOW_SPAN = 4
DEEP_FRAC = 0.1


def _unit(v):
    n = math.sqrt(float(v @ v))
    if not (n > 0.0) or not math.isfinite(n):
        return np.array([1.0, 0.0, 0.0]), False
    return v / n, True


def _frame(c):
    k = int(np.argmin(np.abs(c)))
    # ties resolved as in the kernel: x if |cx| <= |cy| and |cx| <= |cz|, else y if |cy| <= |cz|, else z
    if abs(c[0]) <= abs(c[1]) and abs(c[0]) <= abs(c[2]):
        k = 0
    elif abs(c[1]) <= abs(c[2]):
        k = 1
    else:
        k = 2
    e = np.zeros(3)
    e[k] = 1.0
    u, _ = _unit(np.cross(c, e))
    return u, np.cross(c, u)


def _chart(c, u, v, a, b):
    return _unit(c + a * u + b * v)[0]


class _Body:
    """A posed PSE (kind 'pse') or a triangle (kind 'tri')."""

    def __init__(self, shape=None, pos=None, quat=None, tri=None):
        if tri is not None:
            self.kind = "tri"
            self.tri = np.asarray(tri, dtype=np.float64).reshape(3, 3)
            self.pos = self.tri.mean(axis=0)
            self.rot = np.eye(3)
            self.rmean = 0.0
            self.rmin = math.inf
        else:
            self.kind = "pse"
            self.shape = np.asarray(shape, dtype=np.float64)
            self.pos = np.asarray(pos, dtype=np.float64)
            self.rot = quaternion_to_matrix(np.asarray(quat, dtype=np.float64))
            self.rmean = float(self.shape[:6].mean())
            self.rmin = float(self.shape[:6].min())
        self.erode = 0.0
        self.sub = None
        if self.kind == "pse":
            s = self.shape
            if s[6] == 1.0 and s[7] == 1.0:
                self.sub = "sphere" if np.all(s[:6] == s[0]) else "ellipsoid"
            else:
                self.sub = "pse"
        self.last = None

    def support(self, n):
        if self.kind == "tri":
            self.last = None
            return self.tri[int(np.argmax(self.tri @ n))].copy()
        nl = self.rot.T @ n
        s = _g.support(nl[None, :], self.shape[:6], self.shape[6], self.shape[7])[0]
        out = self.rot @ s + self.pos
        if self.erode != 0.0:
            out = out - self.erode * n / np.linalg.norm(n)
        # what the analytic Jacobian of the support map needs (kept for the last evaluation)
        self.last = None if self.erode != 0.0 else (np.array(n, dtype=np.float64), nl, s)
        return out

    def jac_available(self):
        if self.last is None:
            return False
        if self.sub == "pse":
            # the kernel's pow form needs every local component non-zero and above the subnormal range
            return bool(np.all(np.abs(self.last[1]) >= 1e-150))
        return True

    def jac_apply(self, w):
        """J w, J = dS/dn at the last evaluated (unit) direction (see dem._contact._jac_add)."""
        n, nl, x = self.last
        sh = self.shape
        if self.sub == "sphere":
            nn = float(np.linalg.norm(n))
            u = n / nn
            return sh[0] * (w - u * float(u @ w)) / nn
        wl = self.rot.T @ w
        r = np.array([sh[0] if nl[0] >= 0 else sh[1], sh[2] if nl[1] >= 0 else sh[3],
                      sh[4] if nl[2] >= 0 else sh[5]])
        if self.sub == "ellipsoid":
            y = (r * r * wl - x * float(x @ wl)) / float(x @ nl)
        else:
            e1, e2 = sh[6], sh[7]
            k1, k2 = e1 / (2 - e1), e2 / (2 - e2)
            p1, p2 = k1 + 1, k2 + 1
            a, b, c = np.abs(nl) * r
            t = min(a, b) / max(a, b)
            G = 1 + t ** p1
            wa, wb = (1 / G, t ** p1 / G) if a >= b else (t ** p1 / G, 1 / G)
            g = max(a, b) * G ** (1 / p1)
            u = min(g, c) / max(g, c)
            H = 1 + u ** p2
            wg, wc = (1 / H, u ** p2 / H) if g >= c else (u ** p2 / H, 1 / H)
            M = np.array([[k1 * wb + k2 * wa * wc, -k1 * wb + k2 * wb * wc, -k2 * wc],
                          [-k1 * wa + k2 * wa * wc, k1 * wa + k2 * wb * wc, -k2 * wc],
                          [-k2 * wg * wa, -k2 * wg * wb, k2 * wg]])
            y = x * (M @ (wl / nl))
        return self.rot @ y

    def radial(self, p):
        if self.kind == "tri":
            return math.inf
        loc = self.rot.T @ (p - self.pos)
        return float(_g.radial_distance(loc[None, :], self.shape[:6], self.shape[6], self.shape[7])[0])


class _Pair:
    def __init__(self, a, b):
        self.a = a
        self.b = b
        self.calls = 0
        self.iters = 0
        self.scale = a.rmean + b.rmean

    def mink(self, c):
        pa = self.a.support(c)
        pb = self.b.support(-c)
        self.calls += 1
        d = pa - pb
        return float(c @ d), d, pa, pb


def _collinear(P, d, f, e_l, e_c):
    """Paper criterion ``c . d >= (1 - e_l)|d|`` or tangential mismatch ``|d - f c| <= e_c * mean radius``."""
    dd = float(d @ d)
    if f >= (1.0 - e_l) * math.sqrt(dd):
        return True
    return f > 0.0 and dd - f * f <= (e_c * 0.5 * P.scale) ** 2


def _lm(P, c, d, pa, pb, e_l, e_m, e_c, max_iter):
    """Paper LM; returns (status, c, d, pa, pb, f) with status 'converged', 'separated' or 'stalled'."""
    f = float(c @ d)
    if f < 0.0:
        return "separated", c, d, pa, pb, f
    lam = 1e-3
    hist = [0.0] * LM_SLOW_SPAN
    for it in range(max_iter):
        nd = float(np.linalg.norm(d))
        if _collinear(P, d, f, e_l, e_c) or nd <= 1e-15 * P.scale:
            return "converged", c, d, pa, pb, f
        if it >= LM_SLOW_START and nd > 0.5 * hist[it % LM_SLOW_SPAN]:
            # |d| has not halved over the last LM_SLOW_SPAN iterations: LM crawls (flat faces)
            return "stalled", c, d, pa, pb, f
        hist[it % LM_SLOW_SPAN] = nd
        P.iters += 1
        u, v = _frame(c)
        if P.a.jac_available() and P.b.jac_available():
            # analytic Jacobian at the last evaluation, which is the current iterate (entry or accepted step)
            j1 = P.a.jac_apply(u) + P.b.jac_apply(u)
            j2 = P.a.jac_apply(v) + P.b.jac_apply(v)
        else:
            cu = _chart(c, u, v, FD_STEP, 0.0)
            fu, du, pau, pbu = P.mink(cu)
            if fu < 0.0:
                return "separated", cu, du, pau, pbu, fu
            cv = _chart(c, u, v, 0.0, FD_STEP)
            fv, dv, pav, pbv = P.mink(cv)
            if fv < 0.0:
                return "separated", cv, dv, pav, pbv, fv
            j1 = (du - d) / FD_STEP
            j2 = (dv - d) / FD_STEP
        a11, a12, a22 = j1 @ j1, j1 @ j2, j2 @ j2
        g1, g2 = j1 @ d, j2 @ d
        tr = a11 + a22
        if not tr > 0.0:
            return "stalled", c, d, pa, pb, f
        accepted = False
        for _ in range(10):
            m11 = a11 + lam * a11 + 1e-14 * tr
            m22 = a22 + lam * a22 + 1e-14 * tr
            det = m11 * m22 - a12 * a12
            if not det > 0.0:
                lam *= 10.0
                continue
            s1 = -(m22 * g1 - a12 * g2) / det
            s2 = -(m11 * g2 - a12 * g1) / det
            sn = math.hypot(s1, s2)
            if sn > STEP_MAX:
                s1, s2, sn = s1 * STEP_MAX / sn, s2 * STEP_MAX / sn, STEP_MAX
            if sn < e_m:
                return "stalled", c, d, pa, pb, f
            cn = _chart(c, u, v, s1, s2)
            fn, dn, pan, pbn = P.mink(cn)
            if fn < 0.0:
                return "separated", cn, dn, pan, pbn, fn
            if np.linalg.norm(dn) < nd:
                c, d, pa, pb, f = cn, dn, pan, pbn, fn
                lam = max(lam * 0.2, 1e-12)
                accepted = True
                break
            lam *= 8.0
        if not accepted:
            return "stalled", c, d, pa, pb, f
    status = "converged" if _collinear(P, d, f, e_l, e_c) else "stalled"
    return status, c, d, pa, pb, f


def _simplex_closest(W):
    """Closest point of conv(W) to the origin by enumerating the faces; returns (v, reduced W, inside)."""
    n = len(W)
    scale = max(float(w @ w) for w in W)
    best, best_idx, best_v = math.inf, None, None
    for mask in range(1, 1 << n):
        idx = [i for i in range(n) if mask & (1 << i)]
        p0 = W[idx[0]]
        m = len(idx)
        if m == 1:
            x = p0
        else:
            E = [W[i] - p0 for i in idx[1:]]
            if m == 2:
                g11 = E[0] @ E[0]
                if not g11 > 1e-28 * scale:
                    continue
                t = -(p0 @ E[0]) / g11
                if not 0.0 < t < 1.0:
                    continue
                lam = [1.0 - t, t]
            elif m == 3:
                g11, g12, g22 = E[0] @ E[0], E[0] @ E[1], E[1] @ E[1]
                b1, b2 = -(p0 @ E[0]), -(p0 @ E[1])
                det = g11 * g22 - g12 * g12
                if not (det > 1e-24 * g11 * g22 and det > 0.0):
                    continue
                s = (g22 * b1 - g12 * b2) / det
                t = (g11 * b2 - g12 * b1) / det
                if not (s > 0.0 and t > 0.0 and s + t < 1.0):
                    continue
                lam = [1.0 - s - t, s, t]
            else:
                x12 = np.cross(E[1], E[2])
                det = E[0] @ x12
                if not abs(det) > 1e-12 * np.linalg.norm(E[0]) * np.linalg.norm(E[1]) * np.linalg.norm(E[2]):
                    continue
                l1 = -(p0 @ x12) / det
                l2 = -(p0 @ np.cross(E[2], E[0])) / det
                l3 = -(p0 @ np.cross(E[0], E[1])) / det
                l0 = 1.0 - l1 - l2 - l3
                if l0 > 0.0 and l1 > 0.0 and l2 > 0.0 and l3 > 0.0:
                    return np.zeros(3), W, True
                continue
            x = sum(lj * W[i] for lj, i in zip(lam, idx))
        nrm2 = float(x @ x)
        if nrm2 < best:
            best, best_idx, best_v = nrm2, idx, x
    return best_v, [W[i] for i in best_idx], False


def _gjk(P, c, max_iter, rel_tol):
    """GJK distance of the origin to A - B; returns (status, c, lower)."""
    _, v, _, _ = P.mink(c)
    W = [v.copy()]
    lower = -math.inf
    for _ in range(max_iter):
        P.iters += 1
        vv = float(v @ v)
        if vv <= (1e-15 * P.scale) ** 2:
            return "touch", c, lower
        nv, _ = _unit(-v)
        _, w, _, _ = P.mink(nv)
        vw = float(v @ w)
        if vw / math.sqrt(vv) > lower:
            lower = vw / math.sqrt(vv)
            c = nv
        if vv - vw <= rel_tol * vv:
            break
        if any(float((wi - w) @ (wi - w)) <= 1e-26 * vv for wi in W):
            break
        W.append(w.copy())
        v, W, inside = _simplex_closest(W)
        if inside:
            return "intersect", c, lower
    return ("separated" if lower > 0.0 else "touch"), c, lower


def _descend(P, c, d, pa, pb, max_iter):
    """Monotone damped Newton descent of f on the unit sphere."""
    f = float(c @ d)
    mu = 0.0
    for _ in range(max_iter):
        P.iters += 1
        u, v = _frame(c)
        g1, g2 = d @ u, d @ v
        if math.hypot(g1, g2) <= 1e-12 * P.scale:
            break
        _, du, _, _ = P.mink(_chart(c, u, v, FD_STEP, 0.0))
        _, dv, _, _ = P.mink(_chart(c, u, v, 0.0, FD_STEP))
        j1 = (du - d) / FD_STEP
        j2 = (dv - d) / FD_STEP
        h11 = j1 @ u - f
        h22 = j2 @ v - f
        h12 = 0.5 * (j1 @ v + j2 @ u)
        tr = abs(h11) + abs(h22) + 1e-12 * P.scale
        lmin = 0.5 * (h11 + h22) - math.sqrt(0.25 * (h11 - h22) ** 2 + h12 * h12)
        mu = max(mu, max(0.0, -lmin) + 1e-6 * tr)
        accepted = False
        for _ in range(30):
            det = (h11 + mu) * (h22 + mu) - h12 * h12
            if not det > 0.0:
                mu = 2.0 * mu + 1e-6 * tr
                continue
            s1 = -((h22 + mu) * g1 - h12 * g2) / det
            s2 = -((h11 + mu) * g2 - h12 * g1) / det
            sn = math.hypot(s1, s2)
            if sn > 0.5:
                s1, s2, sn = s1 * 0.5 / sn, s2 * 0.5 / sn, 0.5
            if sn < 1e-14:
                break
            cn = _chart(c, u, v, s1, s2)
            fn, dn, pan, pbn = P.mink(cn)
            if fn < f:
                c, d, pa, pb, f = cn, dn, pan, pbn, fn
                mu *= 0.25
                accepted = True
                break
            mu = 4.0 * mu + 1e-6 * tr
        if not accepted:
            break
    return f, c, d, pa, pb


def _certified(P, pa, pb):
    tiny = 1e-12 * (P.scale + max(np.linalg.norm(pa), np.linalg.norm(pb)))
    if P.b.radial(pa) < -tiny:
        return True
    return P.a.kind != "tri" and P.a.radial(pb) < -tiny


def _inscribed_radius(body):
    """Radius of a ball about the geometric centre inside the body (see the kernel's _inscribed_radius)."""
    s = body.shape
    if _is_sphere(body):
        return float(s[0])
    a, b, c = min(s[0], s[1]), min(s[2], s[3]), min(s[4], s[5])
    if s[6] <= 1.0 and s[7] <= 1.0:
        return float(min(a, b, c))
    return float(1.0 / math.sqrt(1.0 / (a * a) + 1.0 / (b * b) + 1.0 / (c * c)))


def _centre_inside(P):
    """Coincident / nearly coincident centres: the centre of one body inside the inscribed ball of the other
    proves the overlap (GJK reads the symmetric case d(-c) = -d(c) as touching)."""
    if P.a.kind == "tri" or P.b.kind == "tri":
        return False
    s = float(np.linalg.norm(P.b.pos - P.a.pos))
    return s < max(_inscribed_radius(P.a), _inscribed_radius(P.b)) * (1.0 - 1e-12)


def _near_coincident(P):
    """Centres within 1e-6 of the pair's size: the seed search descends from every seed (see the kernel)."""
    if P.a.kind == "tri" or P.b.kind == "tri":
        return False
    return float(np.linalg.norm(P.b.pos - P.a.pos)) <= 1e-6 * P.scale


def _accept(P, c, d, pa, pb, f, tol):
    if not f > 0.0:
        return False
    if not _collinear(P, d, f, tol["e_l"], tol["e_c"]):
        return False
    rb = P.b.radial(pa)
    ra = P.a.radial(pb) if P.a.kind != "tri" else -math.inf
    if rb <= tol["e_c"] * P.b.rmean and ra <= tol["e_c"] * P.a.rmean and _certified(P, pa, pb):
        return True
    if _gjk(P, c.copy(), tol["gjk_max_iter"], 1e-12)[0] == "intersect":
        return True
    return _centre_inside(P)


def _face_points(P, c, f, pa, pb):
    """Flat-face contacts: replace the ill-conditioned face point by the projection of the inside point."""
    t = pa - pb - f * c
    if float(t @ t) <= (1e-6 * P.scale) ** 2:
        return pa, pb
    tiny = 1e-12 * (P.scale + max(np.linalg.norm(pa), np.linalg.norm(pb)))
    if P.a.kind != "tri" and P.a.radial(pb) < -tiny:
        return pb + f * c, pb
    if P.b.radial(pa) < -tiny:
        return pa, pa - f * c
    return pa, pb


def _result(P, overlap, c, pa, pb, method):
    return dict(overlap=float(overlap), normal=np.array(c, dtype=float), point_a=np.array(pa, dtype=float),
                point_b=np.array(pb, dtype=float), iterations=P.iters, support_calls=P.calls,
                method=METHOD[method])


def _seed_dirs(P, lead):
    """Given directions, then +-principal axes and the 8 diagonals of the frames of A and B (PSE/ellipsoid)."""
    seeds = [np.asarray(x, dtype=float) for x in lead]
    for body in (P.a, P.b):
        if body.kind == "tri" or _is_sphere(body):
            continue
        for k in range(3):
            seeds.append(body.rot[:, k].copy())
            seeds.append(-body.rot[:, k])
        for sx in (1.0, -1.0):
            for sy in (1.0, -1.0):
                for sz in (1.0, -1.0):
                    seeds.append(body.rot @ np.array([sx, sy, sz]))
    return [_unit(x)[0] for x in seeds]


def _seed_search(P, seeds, n_desc, f_cap=math.inf):
    """f at every seed, descent from the n_desc lowest below f_cap; returns (f, c, d, pa, pb) of the best or None."""
    fvals = [P.mink(x)[0] for x in seeds]
    order = sorted(range(len(seeds)), key=lambda i: (fvals[i], i))
    best = None
    for i in order[:n_desc]:
        if not fvals[i] < f_cap:
            break
        f0, d0, pa0, pb0 = P.mink(seeds[i])
        f, cs, ds, pas, pbs = _descend(P, seeds[i], d0, pa0, pb0, 60)
        if best is None or f < best[0]:
            best = (f, cs, ds, pas, pbs)
    return best


def _finish_contact(P, c, d, pa, pb, f, c_centre, method, force=False):
    """Certified contact; deep overlaps get the global seed search (see the kernel's _finish_contact)."""
    if force or f > DEEP_FRAC * min(P.a.rmin, P.b.rmin):
        seeds = _seed_dirs(P, [c_centre])
        if _near_coincident(P):
            best = _seed_search(P, seeds, len(seeds))
        else:
            best = _seed_search(P, seeds, 3, f)
        if best is not None and best[0] < f:
            if best[0] < f * (1.0 - 1e-6):
                method = "global"
            f, c, d, pa, pb = best
            pa, pb = _face_points(P, c, f, pa, pb)
    return _result(P, f, c, pa, pb, method)


def _robust(P, c, c_centre, tol, contact_method, sep_method):
    status, cg, lower = _gjk(P, c.copy(), 4 * tol["gjk_max_iter"], 1e-12)
    if status == "separated":
        f, d, pa, pb = P.mink(cg)
        return _result(P, min(f, -lower), cg, pa, pb, sep_method)
    seeds = _seed_dirs(P, [c, cg, c_centre])
    best = _seed_search(P, seeds, len(seeds) if _near_coincident(P) else 3)
    f, c, d, pa, pb = best
    if f < 0.0:
        return _result(P, f, c, pa, pb, sep_method)
    if f > 0.0 and (status == "intersect" or _certified(P, pa, pb) or _centre_inside(P)):
        pa, pb = _face_points(P, c, f, pa, pb)
        return _result(P, f, c, pa, pb, contact_method)
    return _result(P, 0.0, c, pa, pb, "fallback_touch")


ARC_SAMPLES = 8
GOLDEN_ITERS = 26
BARY_TOL = 1e-10


def _facet_min(P, nf):
    """Exact minimum of f for a grain and a triangle: face normal, edge half circles (samples + golden section),
    vertices inside A (descent of g_i); see the kernel's _facet_min. Returns (f, c, d, pa, pb)."""
    n0 = -nf
    f0, d0, pa0, pb0 = P.mink(n0)
    best = (f0, n0, d0, pa0, pb0)
    step = math.pi / ARC_SAMPLES
    tri = P.b.tri
    GR = 0.6180339887498949

    def arc(phi):
        cc = _unit(math.cos(phi) * n0 + math.sin(phi) * m)[0]
        fv, dv, pav, pbv = P.mink(cc)
        return fv, cc, dv, pav, pbv

    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        e, ok = _unit(tri[j] - tri[i])
        if not ok:
            continue
        m = tri[k] - tri[i]
        m = m - (m @ e) * e
        m = m - (m @ nf) * nf
        m, ok = _unit(m)
        if not ok:
            continue
        fphi, ibest = math.inf, 0
        for q in range(1, ARC_SAMPLES + 1):
            fv = arc(q * step)[0]
            if fv < fphi:
                fphi, ibest = fv, q
        a = max(0.0, (ibest - 1) * step)
        b = min(math.pi, (ibest + 1) * step)
        x1, x2 = b - GR * (b - a), a + GR * (b - a)
        f1, f2 = arc(x1)[0], arc(x2)[0]
        for _ in range(GOLDEN_ITERS):
            if f1 <= f2:
                b, x2, f2 = x2, x1, f1
                x1 = b - GR * (b - a)
                f1 = arc(x1)[0]
            else:
                a, x1, f1 = x1, x2, f2
                x2 = a + GR * (b - a)
                f2 = arc(x2)[0]
        cand = arc(x1 if f1 <= f2 else x2)
        if fphi < cand[0]:
            cand = arc(ibest * step)
        if cand[0] < best[0]:
            best = cand
    for i in range(3):
        if not P.a.radial(tri[i]) < 0.0:
            continue
        Q = _Pair(P.a, _Body(tri=np.tile(tri[i], 3)))
        Q.scale = P.scale
        cc, ok = _unit(tri[i] - P.a.pos)
        if not ok:
            cc = n0
        fv, dc, pac, pbc = Q.mink(cc)
        if Q.mink(n0)[0] < fv:
            cc = n0
            fv, dc, pac, pbc = Q.mink(cc)
        _, cc, _, _, _ = _descend(Q, cc, dc, pac, pbc, 40)
        P.calls += Q.calls
        P.iters += Q.iters
        fv, dc, pac, pbc = P.mink(cc)
        if fv < best[0]:
            best = (fv, cc, dc, pac, pbc)
    return best


def _is_sphere(body):
    s = body.shape
    return s[6] == 1.0 and s[7] == 1.0 and np.all(s[:6] == s[0])


def contact_pair(shape_a, pos_a, quat_a, shape_b, pos_b, quat_b, normal_guess=None, **tolerances):
    """Contact of one PSE pair (same conventions and result fields as :func:`dem.contact.detect_pairs`).

    Returns
    -------
    dict
        ``overlap, normal (3,), point_a (3,), point_b (3,), iterations, support_calls, method``.
    """
    tol = dict(DEFAULTS, **tolerances)
    a = _Body(shape_a, pos_a, quat_a)
    b = _Body(shape_b, pos_b, quat_b)
    P = _Pair(a, b)
    if _is_sphere(a) and _is_sphere(b):
        c, ok = _unit(b.pos - a.pos)
        dist = float(np.linalg.norm(b.pos - a.pos))
        ra, rb = a.shape[0], b.shape[0]
        return _result(P, ra + rb - dist, c, a.pos + ra * c, b.pos - rb * c, "sphere")
    c_centre, _ = _unit(b.pos - a.pos)
    c = c_centre
    if normal_guess is not None:
        g, ok = _unit(np.asarray(normal_guess, dtype=np.float64))
        if ok:
            c = g
    f, d, pa, pb = P.mink(c)
    status, c, d, pa, pb, f = _lm(P, c, d, pa, pb, tol["e_l"], tol["e_m"], tol["e_c"], tol["max_iter"])
    if status == "separated":
        return _result(P, f, c, pa, pb, "lm_separated")
    if status == "converged" and _accept(P, c, d, pa, pb, f, tol):
        return _finish_contact(P, c, d, pa, pb, f, c_centre, "lm")
    if status == "stalled":
        delta = 0.1 * min(a.rmean, b.rmean)
        a.erode = b.erode = delta
        gstatus, cg, _ = _gjk(P, c.copy(), tol["gjk_max_iter"], 1e-10)
        a.erode = b.erode = 0.0
        if gstatus != "intersect":
            c = cg
            f, d, pa, pb = P.mink(c)
            status, c, d, pa, pb, f = _lm(P, c, d, pa, pb, tol["e_l"], tol["e_m"], tol["e_c"], tol["max_iter"])
            if status == "separated":
                return _result(P, f, c, pa, pb, "lm_separated")
            if status == "converged" and _accept(P, c, d, pa, pb, f, tol):
                return _finish_contact(P, c, d, pa, pb, f, c_centre, "gjk_eroded")
    # LM failed (flat faces): monotone descent of f from the last LM iterate, accepted when certified
    if f > 0.0:
        f, c, d, pa, pb = _descend(P, c, d, pa, pb, 40)
        if f < 0.0:
            return _result(P, f, c, pa, pb, "lm_separated")
        if f > 0.0 and _certified(P, pa, pb):
            pa, pb = _face_points(P, c, f, pa, pb)
            return _finish_contact(P, c, d, pa, pb, f, c_centre, "descent", force=True)
    return _robust(P, c, c_centre, tol, "fallback_contact", "fallback_separated")


def contact_plane(shape, pos, quat, plane_point, plane_normal):
    """Particle-plane contact (one support call); see :func:`dem.contact.detect_walls`."""
    a = _Body(shape, pos, quat)
    P = _Pair(a, a)
    n, _ = _unit(np.asarray(plane_normal, dtype=np.float64))
    pa = a.support(-n)
    s = float((np.asarray(plane_point, dtype=np.float64) - pa) @ n)
    P.calls = 1
    return _result(P, s, -n, pa, pa + s * n, "plane")


def contact_triangle(shape, pos, quat, tri, **tolerances):
    """Particle-triangle contact; see :func:`dem.contact.detect_facets`."""
    tol = dict(DEFAULTS, **tolerances)
    a = _Body(shape, pos, quat)
    t = _Body(tri=tri)
    P = _Pair(a, t)
    P.scale = a.rmean
    v0, v1, v2 = t.tri
    e1, e2 = v1 - v0, v2 - v0
    nf = np.cross(e1, e2)
    if np.linalg.norm(nf) > 1e-300:
        nf = nf / np.linalg.norm(nf)
        if (a.pos - v0) @ nf < 0.0:
            nf = -nf
        pa = a.support(-nf)
        P.calls += 1
        s = float((v0 - pa) @ nf)
        q = pa + s * nf
        if s <= 0.0:
            return _result(P, s, -nf, pa, q, "facet_face")
        w = q - v0
        d00, d01, d11 = e1 @ e1, e1 @ e2, e2 @ e2
        d20, d21 = w @ e1, w @ e2
        den = d00 * d11 - d01 * d01
        bv = (d11 * d20 - d01 * d21) / den
        bw = (d00 * d21 - d01 * d20) / den
        if bv >= -BARY_TOL and bw >= -BARY_TOL and bv + bw <= 1.0 + BARY_TOL:
            return _result(P, s, -nf, pa, q, "facet_face")
    else:
        nf = np.array([0.0, 0.0, 1.0])
    c, _ = _unit(t.pos - a.pos)
    status, c, lower = _gjk(P, c, 4 * tol["gjk_max_iter"], 1e-12)
    if status == "separated":
        f, d, pa, pb = P.mink(c)
        return _result(P, min(f, -lower), c, pa, pb, "facet_edge")
    f, c, d, pa, pb = _facet_min(P, nf)
    pb = pa - f * c
    if f > 0.0 and (status == "intersect" or _certified(P, pa, pb)):
        return _result(P, f, c, pa, pb, "facet_edge")
    return _result(P, min(f, 0.0), c, pa, pb, "facet_edge")


def _max_pair(a, b, e):
    if e >= 1.0:
        return (a * a, 1.0) if a >= b else (b * b, 0.0)
    L = (2.0 / (1.0 - e)) * (math.log(a) - math.log(b))
    if L >= 0.0:
        lp = -math.log1p(math.exp(-L))
        lq = -L + lp
    else:
        lq = -math.log1p(math.exp(L))
        lp = L + lq
    return a * a * math.exp(e * lp) + b * b * math.exp(e * lq), math.exp(lp)


def bounding_radius_centre(shape):
    """Exact bounding radius about the geometric centre (closed form per octant)."""
    s = np.asarray(shape, dtype=np.float64)
    best = 0.0
    for ix in range(2):
        for iy in range(2):
            a2, _ = _max_pair(s[ix], s[2 + iy], s[6])
            for iz in range(2):
                r2, _ = _max_pair(math.sqrt(a2), s[4 + iz], s[7])
                best = max(best, r2)
    return math.sqrt(best)


def bounding_radius_about(shape, about):
    """Exact maximum distance from a shape-frame point to the surface (ascent from the octant extreme points)."""
    s = np.asarray(shape, dtype=np.float64)
    about = np.asarray(about, dtype=np.float64)
    cands = []
    for ix in range(2):
        for iy in range(2):
            a2, p = _max_pair(s[ix], s[2 + iy], s[6])
            for iz in range(2):
                _, q = _max_pair(math.sqrt(a2), s[4 + iz], s[7])
                sx, sy, sz = (1.0 if ix == 0 else -1.0), (1.0 if iy == 0 else -1.0), (1.0 if iz == 0 else -1.0)
                cands.append(np.array([sx * s[ix] * q ** (0.5 * s[7]) * p ** (0.5 * s[6]),
                                       sy * s[2 + iy] * q ** (0.5 * s[7]) * (1.0 - p) ** (0.5 * s[6]),
                                       sz * s[4 + iz] * (1.0 - q) ** (0.5 * s[7])]))
    for k in range(3):
        for ix in range(2):
            x = np.zeros(3)
            x[k] = s[2 * k + ix] * (1.0 if ix == 0 else -1.0)
            cands.append(x)
    vals = [float(np.linalg.norm(x - about)) for x in cands]
    best = max(vals)
    order = sorted(range(len(cands)), key=lambda i: (-vals[i], i))
    for i in order[:4]:
        u, ok = _unit(cands[i] - about)
        if not ok:
            continue
        prev = -math.inf
        for _ in range(500):
            sp = _g.support(u[None, :], s[:6], s[6], s[7])[0]
            x = sp - about
            nv = float(np.linalg.norm(x))
            best = max(best, nv, float(x @ u))
            if nv - prev <= 1e-16 * nv:
                break
            prev = nv
            u = x / nv
    return best


def penetration_bruteforce(shape_a, pos_a, quat_a, shape_b, pos_b, quat_b, n_dirs=4000, seed=0):
    """Independent oracle of the signed overlap ``min_c f(c)``: dense sphere sampling (Fibonacci lattice plus random
    directions) followed by a local polish (scipy Nelder-Mead on the two chart angles of the best samples).

    Returns
    -------
    (overlap, normal)
    """
    from scipy.optimize import minimize

    a = _Body(shape_a, pos_a, quat_a)
    b = _Body(shape_b, pos_b, quat_b)
    k = np.arange(n_dirs) + 0.5
    phi = np.arccos(1.0 - 2.0 * k / n_dirs)
    th = np.pi * (1.0 + 5.0 ** 0.5) * k
    dirs = np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], axis=1)
    dirs = np.concatenate([dirs, np.random.default_rng(seed).normal(size=(n_dirs // 4, 3))])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)

    def f_batch(c):
        sa = a.rot @ _g.support(c @ a.rot, a.shape[:6], a.shape[6], a.shape[7]).T
        sb = b.rot @ _g.support(-c @ b.rot, b.shape[:6], b.shape[6], b.shape[7]).T
        return np.einsum("ij,ij->i", c, (sa.T + a.pos) - (sb.T + b.pos))

    vals = f_batch(dirs)
    best_f, best_c = math.inf, None
    for i in np.argsort(vals)[:4]:
        c0 = dirs[i]
        u, v = _frame(c0)

        def fun(x, c0=c0, u=u, v=v):
            c = _chart(c0, u, v, x[0], x[1])
            return float(f_batch(c[None, :])[0])

        res = minimize(fun, [0.0, 0.0], method="Nelder-Mead",
                       options=dict(xatol=1e-11, fatol=1e-15, maxiter=4000, initial_simplex=[[0, 0], [1e-2, 0],
                                                                                            [0, 1e-2]]))
        if res.fun < best_f:
            best_f, best_c = float(res.fun), _chart(c0, u, v, res.x[0], res.x[1])
    return best_f, best_c
