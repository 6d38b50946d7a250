# Periodic cell (included by dem/_engine.pyx after dem/_integrate.pxi; formulation in dem/cell.py): wrapping of the
# positions at list rebuilds, the periodic candidate search with one image offset per pair (minimum image), the
# image shift and image velocity of a pair, the homogeneous deformation of the cell by its velocity gradient.
# Nothing here runs without a cell (Sys.cell.periodic = 0).

# the pair paths of dem/_pair.pxi are compiled twice, for a plain partner and for a shifted periodic image (fused
# type used as a compile-time switch: the plain path has no periodic code at all)
ctypedef signed char PBC_PLAIN
ctypedef short PBC_IMAGE
ctypedef fused pbc_t:
    PBC_PLAIN
    PBC_IMAGE


cdef inline void _m3_vec(const double* M, const double* u, double* out) noexcept nogil:
    """out = M u (M row-major 3 x 3)."""
    out[0] = M[0] * u[0] + M[1] * u[1] + M[2] * u[2]
    out[1] = M[3] * u[0] + M[4] * u[1] + M[5] * u[2]
    out[2] = M[6] * u[0] + M[7] * u[1] + M[8] * u[2]


cdef inline void _m3_ivec(const double* M, const int* n, double* out) noexcept nogil:
    """out = M n for an integer vector n."""
    out[0] = M[0] * n[0] + M[1] * n[1] + M[2] * n[2]
    out[1] = M[3] * n[0] + M[4] * n[1] + M[5] * n[2]
    out[2] = M[6] * n[0] + M[7] * n[1] + M[8] * n[2]


cdef int _m3_inv(const double* h, double* out) noexcept nogil:
    """Inverse of a row-major 3 x 3 matrix by cofactors; -1 when it is singular or not finite."""
    cdef double det
    cdef int a
    out[0] = h[4] * h[8] - h[5] * h[7]
    out[1] = h[2] * h[7] - h[1] * h[8]
    out[2] = h[1] * h[5] - h[2] * h[4]
    out[3] = h[5] * h[6] - h[3] * h[8]
    out[4] = h[0] * h[8] - h[2] * h[6]
    out[5] = h[2] * h[3] - h[0] * h[5]
    out[6] = h[3] * h[7] - h[4] * h[6]
    out[7] = h[1] * h[6] - h[0] * h[7]
    out[8] = h[0] * h[4] - h[1] * h[3]
    det = h[0] * out[0] + h[1] * out[3] + h[2] * out[6]
    if not (det != 0.0) or det != det or fabs(det) == INFINITY:
        return -1
    for a in range(9):
        out[a] /= det
    return 0


cdef inline double cell_width(const double* hinv, int a) noexcept nogil:
    """Perpendicular width of the cell along reduced axis ``a`` (distance of the two faces that the other two cell
    vectors span): 1 / |row a of h^-1|."""
    return 1.0 / sqrt(hinv[3 * a] * hinv[3 * a] + hinv[3 * a + 1] * hinv[3 * a + 1] + hinv[3 * a + 2] * hinv[3 * a + 2])


cdef int cell_wrap(Sys* s) noexcept nogil:
    """Every mass centre into the cell (reduced coordinates in [0, 1)): x -= h n, and the velocity becomes that of
    the image, v -= L h n (the affine field differs by L h n between images). Returns the number of particles
    moved (their derived geometry is recomputed by the caller)."""
    cdef int i, a, moved = 0
    cdef int n[3]
    cdef double r[3]
    cdef double d[3]
    cdef double sh[3]
    cdef double dv[3]
    for i in range(s.n):
        for a in range(3):
            d[a] = s.p.x[3 * i + a] - s.cell.o[a]
        _m3_vec(s.cell.hinv, d, r)
        n[0] = <int> floor(r[0])
        n[1] = <int> floor(r[1])
        n[2] = <int> floor(r[2])
        if n[0] == 0 and n[1] == 0 and n[2] == 0:
            continue
        _m3_ivec(s.cell.h, n, sh)
        _m3_vec(s.cell.L, sh, dv)
        for a in range(3):
            s.p.x[3 * i + a] -= sh[a]
            s.p.v[3 * i + a] -= dv[a]
            s.p.vh[3 * i + a] -= dv[a]
        moved += 1
    return moved


cdef int _cell_push(Sys* s, Buf* b, int i, int j, const int* n) noexcept nogil:
    cdef int* t
    cdef int newcap
    if b.n >= s.cell.bcap:
        newcap = 2 * s.cell.bcap + 64
        t = <int*> realloc(s.cell.boff, 3 * newcap * sizeof(int))
        if t == NULL:
            return -1
        s.cell.boff = t
        s.cell.bcap = newcap
    s.cell.boff[3 * b.n] = n[0]
    s.cell.boff[3 * b.n + 1] = n[1]
    s.cell.boff[3 * b.n + 2] = n[2]
    return _buf_push(b, i, j, KIND_PAIR)


cdef int cell_candidates(Sys* s, Buf* b) noexcept nogil:
    """Periodic candidates (KIND_PAIR only; walls are refused with a cell), sorted by (i, j), with the image offset
    n of each pair in ``s.cell.boff`` (the partner's image is x_j + h n). Wraps the positions first.

    Cell list in reduced coordinates: nb_a = floor(w_a / cut) bins along reduced axis a (w_a the perpendicular
    width, cut = 2 r_max + skin), so that two points closer than cut (through any image) lie in bins adjacent
    modulo nb_a. With w_a > 2 cut (checked: -2 and ``s.cell.err`` otherwise) at most one image of a pair is closer
    than cut, and it is the one of n = -round(h^-1 (x_j - x_i)) (its reduced separation has every component
    below 1/2). -1 when out of memory."""
    cdef int np_ = s.n
    cdef int i, j, a, t, u, tmp, first, nd0, nd1, nd2, e0, e1, e2
    cdef int nb[3]
    cdef int dl0[3]
    cdef int dl1[3]
    cdef int dl2[3]
    cdef int nn[3]
    cdef int tn[3]
    cdef long c, cc, ncell, b0, b1, b2, q0, q1, q2
    cdef long* cell_of
    cdef long* head
    cdef int* order
    cdef double* red
    cdef double rmax = 0.0, cut, w, rr, d2
    cdef double d[3]
    cdef double r[3]
    cdef double sh[3]
    cdef double wd[3]
    b.n = 0
    if _m3_inv(s.cell.h, s.cell.hinv) < 0:
        s.cell.err = 2
        return -2
    if cell_wrap(s) > 0:
        update_geometry(s)
    for i in range(np_):
        if s.p.rad[i] > rmax:
            rmax = s.p.rad[i]
    cut = 2.0 * rmax + s.skin
    s.cell.cut = cut
    s.cell.wmin = INFINITY
    for a in range(3):
        wd[a] = cell_width(s.cell.hinv, a)
        if wd[a] < s.cell.wmin:
            s.cell.wmin = wd[a]
    memcpy(s.cell.href, s.cell.h, 9 * sizeof(double))
    if not (s.cell.wmin > 2.0 * cut):
        s.cell.err = 1
        return -2
    if np_ < 2:
        return 0
    while True:
        for a in range(3):
            nb[a] = <int> floor(wd[a] / cut)
            if nb[a] < 1:
                nb[a] = 1
        if <long> nb[0] * nb[1] * nb[2] <= 4 * np_ + 64:
            break
        cut *= 1.26
    # distinct neighbour bin offsets per axis (modulo nb: one or two bins only when nb < 3)
    nd0 = 1 if nb[0] == 1 else (2 if nb[0] == 2 else 3)
    nd1 = 1 if nb[1] == 1 else (2 if nb[1] == 2 else 3)
    nd2 = 1 if nb[2] == 1 else (2 if nb[2] == 2 else 3)
    for a in range(3):
        dl0[a] = a if nd0 < 3 else a - 1
        dl1[a] = a if nd1 < 3 else a - 1
        dl2[a] = a if nd2 < 3 else a - 1
    ncell = <long> nb[0] * nb[1] * nb[2]
    cell_of = <long*> malloc(np_ * sizeof(long))
    head = <long*> malloc((ncell + 1) * sizeof(long))
    order = <int*> malloc(np_ * sizeof(int))
    red = <double*> malloc(3 * np_ * sizeof(double))
    if cell_of == NULL or head == NULL or order == NULL or red == NULL:
        free(cell_of)
        free(head)
        free(order)
        free(red)
        return -1
    memset(head, 0, (ncell + 1) * sizeof(long))
    for i in range(np_):
        for a in range(3):
            d[a] = s.p.x[3 * i + a] - s.cell.o[a]
        _m3_vec(s.cell.hinv, d, &red[3 * i])
        b0 = <long> floor(red[3 * i] * nb[0])
        b1 = <long> floor(red[3 * i + 1] * nb[1])
        b2 = <long> floor(red[3 * i + 2] * nb[2])
        b0 = 0 if b0 < 0 else (nb[0] - 1 if b0 >= nb[0] else b0)
        b1 = 0 if b1 < 0 else (nb[1] - 1 if b1 >= nb[1] else b1)
        b2 = 0 if b2 < 0 else (nb[2] - 1 if b2 >= nb[2] else b2)
        cell_of[i] = (b2 * nb[1] + b1) * nb[0] + b0
        head[cell_of[i] + 1] += 1
    for c in range(ncell):
        head[c + 1] += head[c]
    for i in range(np_):
        order[head[cell_of[i]]] = i
        head[cell_of[i]] += 1
    for c in range(ncell, 0, -1):
        head[c] = head[c - 1]
    head[0] = 0
    for i in range(np_):
        c = cell_of[i]
        b2 = c // (<long> nb[0] * nb[1])
        b1 = (c // nb[0]) % nb[1]
        b0 = c % nb[0]
        first = b.n
        for e2 in range(nd2):
            q2 = (b2 + dl2[e2] + nb[2]) % nb[2]
            for e1 in range(nd1):
                q1 = (b1 + dl1[e1] + nb[1]) % nb[1]
                for e0 in range(nd0):
                    q0 = (b0 + dl0[e0] + nb[0]) % nb[0]
                    cc = (q2 * nb[1] + q1) * nb[0] + q0
                    for t in range(head[cc], head[cc + 1]):
                        j = order[t]
                        if j <= i:
                            continue
                        for a in range(3):
                            r[a] = red[3 * j + a] - red[3 * i + a]
                            nn[a] = -(<int> floor(r[a] + 0.5))
                        _m3_ivec(s.cell.h, nn, sh)
                        for a in range(3):
                            d[a] = (s.p.x[3 * j + a] + sh[a]) - s.p.x[3 * i + a]
                        d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                        rr = s.p.rad[i] + s.p.rad[j] + s.skin
                        if d2 < rr * rr:
                            if _cell_push(s, b, i, j, nn) < 0:
                                free(cell_of)
                                free(head)
                                free(order)
                                free(red)
                                return -1
        # insertion sort of this particle's partners (with their offsets)
        for t in range(first + 1, b.n):
            tmp = b.j[t]
            tn[0] = s.cell.boff[3 * t]
            tn[1] = s.cell.boff[3 * t + 1]
            tn[2] = s.cell.boff[3 * t + 2]
            u = t - 1
            while u >= first and b.j[u] > tmp:
                b.j[u + 1] = b.j[u]
                s.cell.boff[3 * u + 3] = s.cell.boff[3 * u]
                s.cell.boff[3 * u + 4] = s.cell.boff[3 * u + 1]
                s.cell.boff[3 * u + 5] = s.cell.boff[3 * u + 2]
                u -= 1
            b.j[u + 1] = tmp
            s.cell.boff[3 * u + 3] = tn[0]
            s.cell.boff[3 * u + 4] = tn[1]
            s.cell.boff[3 * u + 5] = tn[2]
    free(cell_of)
    free(head)
    free(order)
    free(red)
    return 0


cdef inline void cell_store_images(Sys* s, int n) noexcept nogil:
    """Image offsets of the ``n`` slots of a new list (zero without a cell)."""
    if s.cell.periodic:
        memcpy(s.c.cim, s.cell.boff, 3 * n * sizeof(int))
    elif n > 0:
        memset(s.c.cim, 0, 3 * n * sizeof(int))


cdef inline double cell_strain_bound(const Sys* s) noexcept nogil:
    """Upper bound of |(h - href) n| over the image offsets n in {-1, 0, 1}^3: how far an image has moved with the
    cell since the last list build (sum of the column norms of h - href)."""
    cdef double tot = 0.0, c2, e
    cdef int a, r
    for a in range(3):
        c2 = 0.0
        for r in range(3):
            e = s.cell.h[3 * r + a] - s.cell.href[3 * r + a]
            c2 += e * e
        tot += sqrt(c2)
    return tot


cdef inline double cell_image_motion(const Sys* s, int k) noexcept nogil:
    """Bound of how far the image of the partner of slot ``k`` has moved with the cell since the last list build,
    beyond the partner's own motion: ``sum_a abs(n_a) cmv_a`` >= ``abs((h - href) n)`` (``cmv`` sums per step the
    length of each column of dh). Non-decreasing in time, so the difference of two values bounds the image's
    motion between them, as the particle motion bounds ``mv`` do (the proofs reused across steps add it for image
    pairs: dem/_pair.pxi)."""
    cdef const int* n = &s.c.cim[3 * k]
    return (fabs(<double> n[0]) * s.cell.cmv[0] + fabs(<double> n[1]) * s.cell.cmv[1]) + fabs(<double> n[2]) * s.cell.cmv[2]


cdef inline int cell_image(const Sys* s, int k, double* sh) noexcept nogil:
    """Image shift h n of the partner of slot ``k`` into ``sh``; 1 when it is non-zero."""
    cdef const int* n = &s.c.cim[3 * k]
    if n[0] == 0 and n[1] == 0 and n[2] == 0:
        return 0
    _m3_ivec(s.cell.h, n, sh)
    return 1


cdef inline void cell_image_velocity(const Sys* s, const double* sh, double* dv) noexcept nogil:
    """Velocity of an image relative to the particle: L (h n)."""
    _m3_vec(s.cell.L, sh, dv)


cdef void cell_advance(Sys* s) noexcept nogil:
    """One step of the homogeneous deformation (after the drift): h <- (I + dt L) h, and every velocity gets the
    affine increment dt L v (the fluctuation v - L (x - o) is then unchanged by a force-free step, and an affine
    state stays affine: x_n = (I + dt L)^n x_0 in step with h_n = (I + dt L)^n h_0)."""
    cdef double hn[9]
    cdef double dv[3]
    cdef int r, c, i, a
    cdef double dt = s.dt
    cdef double d0, d1, d2
    for r in range(3):
        for c in range(3):
            hn[3 * r + c] = s.cell.h[3 * r + c] + dt * (s.cell.L[3 * r] * s.cell.h[c] + s.cell.L[3 * r + 1] * s.cell.h[3 + c]
                                                        + s.cell.L[3 * r + 2] * s.cell.h[6 + c])
    # motion bound of the images (cell_image_motion): per column, its change, with margins for the rounding of the
    # image shifts h n computed from it (as the particle motion bounds have, dem/_integrate.pxi)
    for c in range(3):
        d0 = hn[c] - s.cell.h[c]
        d1 = hn[3 + c] - s.cell.h[3 + c]
        d2 = hn[6 + c] - s.cell.h[6 + c]
        s.cell.cmv[c] += sqrt(d0 * d0 + d1 * d1 + d2 * d2) * (1.0 + 1e-9) + 1e-15 * (fabs(hn[c]) + fabs(hn[3 + c])
                                                                                   + fabs(hn[6 + c]))
    memcpy(s.cell.h, hn, 9 * sizeof(double))
    if _m3_inv(s.cell.h, s.cell.hinv) < 0:
        s.cell.err = 2
    for i in range(s.n):
        _m3_vec(s.cell.L, &s.p.v[3 * i], dv)
        for a in range(3):
            s.p.v[3 * i + a] += dt * dv[a]


# ----------------------------------------------------------------------------------------------- Python side
cdef int cell_configure(Sys* s, dict config) except -1:
    """Set the cell from the engine config (``cell_matrix``, ``cell_origin``, ``cell_velocity_gradient``, optional
    ``cell_href``); no key ``cell_matrix``: no cell."""
    cdef int a
    s.cell.periodic = 0
    s.cell.deform = 0
    s.cell.err = 0
    h = config.get("cell_matrix")
    if h is None:
        return 0
    h = _f64(h, (3, 3)).ravel()
    L = _f64(config.get("cell_velocity_gradient", np.zeros((3, 3))), (3, 3)).ravel()
    o = _f64(config.get("cell_origin", np.zeros(3)), (3,))
    href = _f64(config.get("cell_href", h.reshape(3, 3)), (3, 3)).ravel()
    if not (np.all(np.isfinite(h)) and np.all(np.isfinite(L)) and np.all(np.isfinite(o))
            and np.all(np.isfinite(href))):
        raise ValueError("the periodic cell has non-finite entries")
    for a in range(9):
        s.cell.h[a] = h[a]
        s.cell.L[a] = L[a]
        s.cell.href[a] = href[a]
    for a in range(3):
        s.cell.o[a] = o[a]
    if _m3_inv(s.cell.h, s.cell.hinv) < 0:
        raise ValueError("the periodic cell matrix is singular")
    s.cell.periodic = 1
    s.cell.deform = 1 if np.any(L != 0.0) else 0
    s.cell.cmv[0] = 0.0
    s.cell.cmv[1] = 0.0
    s.cell.cmv[2] = 0.0
    return 0


cdef object cell_export(const Sys* s):
    """dict of the cell state (copies), or None without a cell."""
    if not s.cell.periodic:
        return None
    return {"matrix": np.array([s.cell.h[a] for a in range(9)]).reshape(3, 3),
            "origin": np.array([s.cell.o[a] for a in range(3)]),
            "velocity_gradient": np.array([s.cell.L[a] for a in range(9)]).reshape(3, 3),
            "href": np.array([s.cell.href[a] for a in range(9)]).reshape(3, 3)}


cdef object cell_error(const Sys* s):
    """The ValueError of a failed periodic rebuild (None when the cell is fine)."""
    if s.cell.err == 1:
        return ValueError(
            f"the periodic cell is too thin: its smallest perpendicular width {s.cell.wmin:.6g} m must exceed "
            f"2 x (2 x largest bounding radius + skin) = {2.0 * s.cell.cut:.6g} m (minimum image)")
    if s.cell.err == 2:
        return ValueError("the periodic cell matrix became singular or non-finite")
    return None
