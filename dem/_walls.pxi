# The wall table of dem/_engine.pyx (included there): every wall type and motion mode in one place.
#
# Types: WALL_PLANE (infinite plane: point, unit normal into the domain) and WALL_FACET (two-sided triangle).
# Boxes are six planes, meshes are facets (grouped on the Python side, dem/walls.py). Each wall moves by its motion
# mode (registry dem/motions.py, generated dem/_motions.pxi): "fixed" (never moves), "velocity" (prescribed
# velocity), "driven" (velocity written by a compiled updater every step, dem/_updaters.pxi), "sine", ...
# Every wall carries the force and the moment (about the world origin) the particles exert on it.

cdef enum:
    WALL_PLANE = 0
    WALL_FACET = 1
    WALL_GEO = 12       # doubles of geometry per wall
    WALL_MPAR = 8       # doubles of motion parameters per wall

# the motion modes: ids, units and the dispatch wall_velocity, generated from dem/motions.py
include "_motions.pxi"

WALL_MPAR_WIDTH = WALL_MPAR


cdef inline void _tri_normal(const double* t, double* nout) noexcept nogil:
    cdef double e1[3]
    cdef double e2[3]
    cdef double nrm
    cdef int a
    for a in range(3):
        e1[a] = t[3 + a] - t[a]
        e2[a] = t[6 + a] - t[a]
    v_cross(e1, e2, nout)
    nrm = sqrt(v_dot(nout, nout))
    if nrm > 0.0:
        for a in range(3):
            nout[a] /= nrm


cdef inline int _obb_above_plane(Sys* s, int i, const double* pp, const double* pn) noexcept nogil:
    """1 when the oriented bounding box of particle i lies entirely on the domain side of a wall plane."""
    cdef const double* R = &s.p.rot[9 * i]
    cdef const double* h = &s.p.obh[3 * i]
    cdef double d[3]
    cdef double r
    cdef int a
    for a in range(3):
        d[a] = s.p.obc[3 * i + a] - pp[a]
    r = (h[0] * fabs(R[0] * pn[0] + R[3] * pn[1] + R[6] * pn[2])
         + h[1] * fabs(R[1] * pn[0] + R[4] * pn[1] + R[7] * pn[2])
         + h[2] * fabs(R[2] * pn[0] + R[5] * pn[1] + R[8] * pn[2]))
    return v_dot(d, pn) > r


cdef inline int wall_near(const Sys* s, int i, int w, double skin) noexcept nogil:
    """Broad phase: 1 when particle i (bounding sphere + skin) may reach wall w."""
    cdef const double* g = &s.wl.geo[WALL_GEO * w]
    cdef double dist, rr, tlo, thi, xa
    cdef int a, t
    if s.wl.typ[w] == WALL_PLANE:
        dist = ((s.p.x[3 * i] - g[0]) * g[3] + (s.p.x[3 * i + 1] - g[1]) * g[4]
                + (s.p.x[3 * i + 2] - g[2]) * g[5])
        return dist < s.p.rad[i] + skin
    # facet: expanded bounding box test
    rr = s.p.rad[i] + skin
    for a in range(3):
        tlo = g[a]
        thi = tlo
        for t in range(1, 3):
            xa = g[3 * t + a]
            if xa < tlo:
                tlo = xa
            if xa > thi:
                thi = xa
        if s.p.x[3 * i + a] < tlo - rr or s.p.x[3 * i + a] > thi + rr:
            return 0
    return 1


cdef inline int wall_geometry(Sys* s, int kind, int i, int w, int* stage, ContactResult* res) noexcept nogil:
    """Contact geometry of particle i and wall w (``kind`` KIND_PLANE or KIND_TRI): 1 with ``res`` filled when
    they overlap; ``stage`` gets the deciding stage (ST_*)."""
    cdef const double* g = &s.wl.geo[WALL_GEO * w]
    cdef double d[3]
    cdef double nb[3]
    cdef double dist
    cdef int a, hit = 0
    if kind == KIND_PLANE:
        for a in range(3):
            d[a] = s.p.x[3 * i + a] - g[a]
        dist = v_dot(d, &g[3])
        if dist >= s.p.rad[i]:
            stage[0] = ST_SPHERE
        elif s.prefilter and not s.p.sph[i] and _obb_above_plane(s, i, g, &g[3]):
            stage[0] = ST_OBB
        else:
            if s.p.sph[i]:
                for a in range(3):
                    d[a] = s.p.xg[3 * i + a] - g[a]
                dist = v_dot(d, &g[3])
                res.overlap = s.p.shape[8 * i] - dist
                for a in range(3):
                    res.normal[a] = -g[3 + a]
                    res.point_a[a] = s.p.xg[3 * i + a] - s.p.shape[8 * i] * g[3 + a]
                    res.point_b[a] = s.p.xg[3 * i + a] - dist * g[3 + a]
                hit = res.overlap > 0.0
            else:
                hit = contact_pse_plane(&s.p.shape[8 * i], &s.p.xg[3 * i], &s.p.qs[4 * i], g, &g[3], res)
            stage[0] = ST_NARROW_HIT if hit and res.overlap > 0.0 else ST_NARROW_SEP
    else:
        # cheap rejection by the triangle plane
        _tri_normal(g, nb)
        for a in range(3):
            d[a] = s.p.x[3 * i + a] - g[a]
        dist = fabs(v_dot(d, nb))
        if dist >= s.p.rad[i]:
            stage[0] = ST_SPHERE
        else:
            hit = contact_pse_triangle(&s.p.shape[8 * i], &s.p.xg[3 * i], &s.p.qs[4 * i], g, &s.tol, res)
            stage[0] = ST_NARROW_HIT if hit and res.overlap > 0.0 else ST_NARROW_SEP
    return 1 if (hit and res.overlap > 0.0) else 0


cdef inline void wall_scatter(Sys* s, int k) noexcept nogil:
    """Add contact k's force (and its moment about the origin) to its wall."""
    cdef int w = s.c.cj[k]
    cdef double mo[3]
    cdef int a
    for a in range(3):
        s.wl.F[3 * w + a] += s.c.cf[3 * k + a]
    v_cross(&s.c.cp[3 * k], &s.c.cf[3 * k], mo)
    for a in range(3):
        s.wl.M[3 * w + a] += mo[a]


cdef void walls_move(Sys* s) noexcept nogil:
    """Advance every wall by its motion mode over dt; adds the work done on the particles to ``wall_work``."""
    cdef double pw = 0.0
    cdef double dt = s.dt
    cdef double v[3]
    cdef double* g
    cdef int w, a, nv
    for w in range(s.wl.n):
        if s.wl.mode[w] == MOTION_FIXED:
            continue
        wall_velocity(s, w, v)
        pw += v_dot(&s.wl.F[3 * w], v)
        g = &s.wl.geo[WALL_GEO * w]
        nv = 1 if s.wl.typ[w] == WALL_PLANE else 3
        for a in range(3):
            g[a] += v[a] * dt
            if nv == 3:
                g[3 + a] += v[a] * dt
                g[6 + a] += v[a] * dt
            s.wl.disp[3 * w + a] += v[a] * dt
    # work done on the particles by moving walls (force on the wall is -force on the particles)
    s.wall_work -= pw * dt


cdef double walls_max_disp2(const Sys* s) noexcept nogil:
    cdef double d2, wmax2 = 0.0
    cdef int w
    for w in range(s.wl.n):
        d2 = v_dot(&s.wl.disp[3 * w], &s.wl.disp[3 * w])
        if d2 > wmax2:
            wmax2 = d2
    return wmax2
