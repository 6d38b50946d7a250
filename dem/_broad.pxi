# Broad phase (included by dem/_engine.pyx): cell list on bounding spheres with a Verlet skin, walls from the
# wall table, and the rebuild that carries the contact history (dem/_contact_fields.pxi).
#
# The cell list is correct for any finite positions. A dense grid spans the occupied box (at most 4 n + 64 cells,
# counted in floating point so that no size overflows; cells are coarsened while it has more); when the grid had to
# be coarsened and its cells are crowded (far grains stretch the box: a stray grain at 1e20 m would put the rest
# into one cell), the cells of the uncoarsened size are kept in a hash table keyed by their integer coordinates
# instead (only the occupied cells exist). Either way the candidates are exactly the pairs whose bounding spheres
# plus the skin overlap, so the choice changes no result. Non-finite positions stop the build (Sys.bad).

# ----------------------------------------------------------------------------------------------- broad phase
cdef struct Buf:
    int n
    int cap
    int* i
    int* j
    int* k


cdef struct Grid:
    # cell list of the particles' mass centres (cells of size cs >= 2 rmax + skin, so partners lie in the 27
    # neighbouring cells); particles of cell c are order[head[c]:head[c + 1]] in increasing index
    double lo[3]
    double cs
    long nx
    long ny
    long nz
    long* cell_of
    long* head
    int* order
    # hashed cells (hashed = 1, _grid_hash): cell c has the integer coordinates ccrd[3 c:3 c + 3] (clamped to
    # [0, GRID_QMAX]); the open-addressing table of hmask + 1 slots holds their coordinates (hkey, 3 per slot) and
    # the cell (hcell, -1: empty slot)
    int hashed
    long hmask
    long* hkey
    long* hcell
    long* ccrd


# cells are this much wider than 2 rmax + skin: a pair closer than that lies in adjacent cells whatever the rounding
# of (x - lo) / cs (relative error < 2^-50 below GRID_QMAX cells)
cdef double GRID_INFL = 1.0 + 1.0 / 1048576.0
# hashed cell coordinates are clamped to [0, GRID_QMAX] (clamping keeps adjacent cells adjacent: far grains merge
# into the border cells, still compared by their distances)
cdef double GRID_QMAX = 1073741824.0


cdef int _buf_reserve(Buf* b, int cap) noexcept nogil:
    cdef void* t
    if cap <= b.cap:
        return 0
    t = realloc(b.i, cap * sizeof(int))
    if t == NULL:
        return -1
    b.i = <int*> t
    t = realloc(b.j, cap * sizeof(int))
    if t == NULL:
        return -1
    b.j = <int*> t
    t = realloc(b.k, cap * sizeof(int))
    if t == NULL:
        return -1
    b.k = <int*> t
    b.cap = cap
    return 0


cdef int _buf_push(Buf* b, int i, int j, int kind) noexcept nogil:
    """Append one candidate (serial builders: the periodic search of dem/_cell.pxi)."""
    if b.n == b.cap:
        if _buf_reserve(b, 2 * b.cap + 64) < 0:
            return -1
    b.i[b.n] = i
    b.j[b.n] = j
    b.k[b.n] = kind
    b.n += 1
    return 0


cdef int _pair_partners(const Sys* s, const Grid* g, int i, int* out) noexcept nogil:
    """Partners j > i of particle i within the bounding spheres plus the skin, sorted; written to ``out`` when
    it is not NULL. Returns their number."""
    cdef long c = g.cell_of[i]
    cdef long cz = c // (g.nx * g.ny)
    cdef long cy = (c // g.nx) % g.ny
    cdef long cx = c % g.nx
    cdef long ix, iy, iz, cc, t
    cdef int j, m = 0, u, tmp, q
    cdef double dx, dy, dz, d2, rr
    for iz in range(cz - 1, cz + 2):
        if iz < 0 or iz >= g.nz:
            continue
        for iy in range(cy - 1, cy + 2):
            if iy < 0 or iy >= g.ny:
                continue
            for ix in range(cx - 1, cx + 2):
                if ix < 0 or ix >= g.nx:
                    continue
                cc = (iz * g.ny + iy) * g.nx + ix
                for t in range(g.head[cc], g.head[cc + 1]):
                    j = g.order[t]
                    if j <= i:
                        continue
                    dx = s.p.x[3 * j] - s.p.x[3 * i]
                    dy = s.p.x[3 * j + 1] - s.p.x[3 * i + 1]
                    dz = s.p.x[3 * j + 2] - s.p.x[3 * i + 2]
                    d2 = dx * dx + dy * dy + dz * dz
                    rr = s.p.rad[i] + s.p.rad[j] + s.skin
                    if d2 < rr * rr:
                        if out != NULL:
                            out[m] = j
                        m += 1
    if out != NULL:
        # insertion sort (a particle has few partners)
        for q in range(1, m):
            tmp = out[q]
            u = q - 1
            while u >= 0 and out[u] > tmp:
                out[u + 1] = out[u]
                u -= 1
            out[u + 1] = tmp
    return m


cdef int _pair_partners_hashed(const Sys* s, const Grid* g, int i, int* out) noexcept nogil:
    """:func:`_pair_partners` over the hashed cells (the same partners)."""
    cdef long c = g.cell_of[i]
    cdef long cx = g.ccrd[3 * c]
    cdef long cy = g.ccrd[3 * c + 1]
    cdef long cz = g.ccrd[3 * c + 2]
    cdef long qmax = <long> GRID_QMAX
    cdef long ix, iy, iz, cc, t, slot
    cdef int j, m = 0, u, tmp, q
    cdef double dx, dy, dz, d2, rr
    for iz in range(cz - 1, cz + 2):
        if iz < 0 or iz > qmax:
            continue
        for iy in range(cy - 1, cy + 2):
            if iy < 0 or iy > qmax:
                continue
            for ix in range(cx - 1, cx + 2):
                if ix < 0 or ix > qmax:
                    continue
                slot = _hash_slot(g, ix, iy, iz)
                cc = g.hcell[slot]
                if cc < 0:
                    continue
                for t in range(g.head[cc], g.head[cc + 1]):
                    j = g.order[t]
                    if j <= i:
                        continue
                    dx = s.p.x[3 * j] - s.p.x[3 * i]
                    dy = s.p.x[3 * j + 1] - s.p.x[3 * i + 1]
                    dz = s.p.x[3 * j + 2] - s.p.x[3 * i + 2]
                    d2 = dx * dx + dy * dy + dz * dz
                    rr = s.p.rad[i] + s.p.rad[j] + s.skin
                    if d2 < rr * rr:
                        if out != NULL:
                            out[m] = j
                        m += 1
    if out != NULL:
        for q in range(1, m):
            tmp = out[q]
            u = q - 1
            while u >= 0 and out[u] > tmp:
                out[u + 1] = out[u]
                u -= 1
            out[u + 1] = tmp
    return m


cdef inline int _partners(const Sys* s, const Grid* g, int i, int* out) noexcept nogil:
    if g.hashed:
        return _pair_partners_hashed(s, g, i, out)
    return _pair_partners(s, g, i, out)


cdef int _wall_partners(const Sys* s, int i, int w0, int w1, int* out) noexcept nogil:
    """Walls w in [w0, w1) that particle i may reach (in wall order); written to ``out`` when not NULL."""
    cdef int w, m = 0
    for w in range(w0, w1):
        if wall_near(s, i, w, s.skin):
            if out != NULL:
                out[m] = w
            m += 1
    return m


cdef inline void _grid_free(Grid* g) noexcept nogil:
    free(g.cell_of)
    free(g.head)
    free(g.order)
    free(g.hkey)
    free(g.hcell)
    free(g.ccrd)
    g.cell_of = NULL
    g.head = NULL
    g.order = NULL
    g.hkey = NULL
    g.hcell = NULL
    g.ccrd = NULL


cdef int _grid_sort(const Sys* s, Grid* g, long ncell) noexcept nogil:
    """head and order of the cells in cell_of (a stable counting sort: particles of a cell in increasing index)."""
    cdef int i
    cdef long c
    g.head = <long*> malloc((ncell + 1) * sizeof(long))
    g.order = <int*> malloc(s.n * sizeof(int))
    if g.head == NULL or g.order == NULL:
        return -1
    memset(g.head, 0, (ncell + 1) * sizeof(long))
    for i in range(s.n):
        g.head[g.cell_of[i] + 1] += 1
    for c in range(ncell):
        g.head[c + 1] += g.head[c]
    for i in range(s.n):
        g.order[g.head[g.cell_of[i]]] = i
        g.head[g.cell_of[i]] += 1
    for c in range(ncell, 0, -1):
        g.head[c] = g.head[c - 1]
    g.head[0] = 0
    return 0


cdef inline long _cell_coord(double x, double lo, double cs) noexcept nogil:
    """floor((x - lo) / cs) clamped to [0, GRID_QMAX] before the cast (x - lo may overflow to +inf)."""
    cdef double q = floor((x - lo) / cs)
    if not (q >= 0.0):
        q = 0.0
    if q > GRID_QMAX:
        q = GRID_QMAX
    return <long> q


cdef inline long _hash_slot(const Grid* g, long cx, long cy, long cz) noexcept nogil:
    """The slot of cell (cx, cy, cz): where it is, or the empty slot where it goes (linear probing)."""
    cdef unsigned long long h = (<unsigned long long> cx) * 0x9E3779B97F4A7C15ULL
    h ^= (<unsigned long long> cy) * 0xC2B2AE3D27D4EB4FULL
    h ^= (<unsigned long long> cz) * 0x165667B19E3779F9ULL
    h ^= h >> 29
    cdef long t = <long> (h & (<unsigned long long> g.hmask))
    while g.hcell[t] >= 0 and not (g.hkey[3 * t] == cx and g.hkey[3 * t + 1] == cy and g.hkey[3 * t + 2] == cz):
        t = (t + 1) & g.hmask
    return t


cdef int _grid_hash(const Sys* s, Grid* g, double cs) noexcept nogil:
    """Cells of size ``cs`` over any spread of positions: only the occupied cells, found by their integer
    coordinates in a hash table (at least twice as many slots as particles)."""
    cdef int n = s.n
    cdef int i, a
    cdef long size = 1, t, ncell = 0
    cdef long c[3]
    g.hashed = 1
    g.cs = cs
    while size < 2 * n:
        size *= 2
    g.hmask = size - 1
    g.cell_of = <long*> malloc(n * sizeof(long))
    g.hkey = <long*> malloc(3 * size * sizeof(long))
    g.hcell = <long*> malloc(size * sizeof(long))
    g.ccrd = <long*> malloc(3 * n * sizeof(long))
    if g.cell_of == NULL or g.hkey == NULL or g.hcell == NULL or g.ccrd == NULL:
        return -1
    for t in range(size):
        g.hcell[t] = -1
    for i in range(n):
        for a in range(3):
            c[a] = _cell_coord(s.p.x[3 * i + a], g.lo[a], cs)
        t = _hash_slot(g, c[0], c[1], c[2])
        if g.hcell[t] < 0:
            g.hcell[t] = ncell
            for a in range(3):
                g.hkey[3 * t + a] = c[a]
                g.ccrd[3 * ncell + a] = c[a]
            ncell += 1
        g.cell_of[i] = g.hcell[t]
    return _grid_sort(s, g, ncell)


cdef int _grid_build(const Sys* s, Grid* g) noexcept nogil:
    cdef int n = s.n
    cdef double hi[3]
    cdef double ext[3]
    cdef double rmax = 0.0, cs0, cap, nxd, nyd, nzd, w = 0.0, occ
    cdef long c, cx, cy, cz, ncell
    cdef int i, a, it = 0, dense = 1
    g.hashed = 0
    for a in range(3):
        g.lo[a] = s.p.x[a]
        hi[a] = s.p.x[a]
    for i in range(n):
        if s.p.rad[i] > rmax:
            rmax = s.p.rad[i]
        for a in range(3):
            if s.p.x[3 * i + a] < g.lo[a]:
                g.lo[a] = s.p.x[3 * i + a]
            if s.p.x[3 * i + a] > hi[a]:
                hi[a] = s.p.x[3 * i + a]
    cs0 = (2.0 * rmax + s.skin) * GRID_INFL
    g.cs = cs0
    cap = 4.0 * n + 64.0
    for a in range(3):
        ext[a] = hi[a] - g.lo[a]
        if not (ext[a] <= 1.0e300):        # an overflowing spread (+-1e308): hashed cells
            dense = 0
    # the dense grid: cell counts in floating point (no overflow), coarsened while more than 4 n + 64 cells
    while dense:
        nxd = floor(ext[0] / g.cs) + 1.0
        nyd = floor(ext[1] / g.cs) + 1.0
        nzd = floor(ext[2] / g.cs) + 1.0
        if nxd * nyd * nzd <= cap:
            break
        g.cs *= 1.26
        it += 1
    if not dense:
        return _grid_hash(s, g, cs0)
    g.nx = <long> nxd
    g.ny = <long> nyd
    g.nz = <long> nzd
    ncell = g.nx * g.ny * g.nz
    g.cell_of = <long*> malloc(n * sizeof(long))
    if g.cell_of == NULL:
        return -1
    for i in range(n):
        cx = <long> floor((s.p.x[3 * i] - g.lo[0]) / g.cs)
        cy = <long> floor((s.p.x[3 * i + 1] - g.lo[1]) / g.cs)
        cz = <long> floor((s.p.x[3 * i + 2] - g.lo[2]) / g.cs)
        if cx >= g.nx:
            cx = g.nx - 1
        if cy >= g.ny:
            cy = g.ny - 1
        if cz >= g.nz:
            cz = g.nz - 1
        g.cell_of[i] = (cz * g.ny + cy) * g.nx + cx
    if _grid_sort(s, g, ncell) < 0:
        return -1
    if it > 0:
        # coarsened: crowded cells (sum of squared occupancies well above n) mean a few far grains stretched the
        # box; the hashed cells of the uncoarsened size then hold the few neighbours of each grain
        for c in range(ncell):
            occ = <double> (g.head[c + 1] - g.head[c])
            w += occ * occ
        if w > 16.0 * n + 1024.0:
            _grid_free(g)
            return _grid_hash(s, g, cs0)
    return 0


cdef int _candidates(Sys* s, Buf* b) noexcept nogil:
    """All (kind, i, j) candidates sorted by kind, then i, then j: particle pairs from the cell list, then planes,
    then facets. Two passes over the particles (count, then fill each particle's own range), both parallel: the
    list is the same for any thread count."""
    cdef int n = s.n
    cdef Grid g
    cdef int* cnt
    cdef int i, part, w0, w1, kind, base, t, err = 0
    g.cell_of = NULL
    g.head = NULL
    g.order = NULL
    g.hkey = NULL
    g.hcell = NULL
    g.ccrd = NULL
    g.hashed = 0
    b.n = 0
    cnt = <int*> malloc((n + 1) * sizeof(int))
    if cnt == NULL:
        return -1
    if n > 1 and _grid_build(s, &g) < 0:
        err = 1
    # part 0: particle pairs; 1: planes; 2: facets
    for part in range(3):
        if err:
            break
        if part == 0:
            if n < 2:
                continue
            kind = KIND_PAIR
        elif part == 1:
            w0 = 0
            w1 = s.wl.npl
            kind = KIND_PLANE
        else:
            w0 = s.wl.npl
            w1 = s.wl.n
            kind = KIND_TRI
        if part > 0 and w1 <= w0:
            continue
        cnt[0] = 0
        if s.nthreads > 1:
            for i in prange(n, nogil=True, num_threads=s.nthreads, schedule="dynamic", chunksize=256):
                cnt[i + 1] = _partners(s, &g, i, NULL) if part == 0 else _wall_partners(s, i, w0, w1, NULL)
        else:
            for i in range(n):
                cnt[i + 1] = _partners(s, &g, i, NULL) if part == 0 else _wall_partners(s, i, w0, w1, NULL)
        for i in range(n):
            cnt[i + 1] += cnt[i]
        base = b.n
        if _buf_reserve(b, base + cnt[n] + 1) < 0:
            err = 1
            break
        if s.nthreads > 1:
            for i in prange(n, nogil=True, num_threads=s.nthreads, schedule="dynamic", chunksize=256):
                if part == 0:
                    _partners(s, &g, i, &b.j[base + cnt[i]])
                else:
                    _wall_partners(s, i, w0, w1, &b.j[base + cnt[i]])
        else:
            for i in range(n):
                if part == 0:
                    _partners(s, &g, i, &b.j[base + cnt[i]])
                else:
                    _wall_partners(s, i, w0, w1, &b.j[base + cnt[i]])
        for i in range(n):
            for t in range(base + cnt[i], base + cnt[i + 1]):
                b.i[t] = i
                b.k[t] = kind
        b.n = base + cnt[n]
    free(cnt)
    _grid_free(&g)
    return -1 if err else 0


cdef inline int _cmp(int ka, int ia, int ja, int kb, int ib, int jb) noexcept nogil:
    if ka != kb:
        return -1 if ka < kb else 1
    if ia != ib:
        return -1 if ia < ib else 1
    if ja != jb:
        return -1 if ja < jb else 1
    return 0


cdef int positions_finite(Sys* s) noexcept nogil:
    """0 (and Sys.bad = 1 + its index) when a particle's position is NaN or infinite, else 1."""
    cdef int i
    s.bad = 0
    for i in range(3 * s.n):
        if not (fabs(s.p.x[i]) <= 1.7976931348623157e308):
            s.bad = i // 3 + 1
            return 0
    return 1


cdef void domain_flag(Sys* s) noexcept nogil:
    """Flag the grains outside the declared domain (Sys.dom); called at every list build and at the end of
    Engine.run, so a grain that goes more than half the skin beyond the domain is always flagged (the list is
    rebuilt before any grain moves that far from where the last build saw it)."""
    cdef int i, a
    cdef double v
    if not s.dom.on:
        return
    for i in range(s.n):
        if s.dom.left[i]:
            continue
        for a in range(3):
            v = s.p.x[3 * i + a]
            if not (v >= s.dom.lo[a] and v <= s.dom.hi[a]):
                s.dom.left[i] = 1
                s.dom.nleft += 1
                break


cdef inline void _kept_image(Sys* s, int t) noexcept nogil:
    """Image offset of kept slot ``t`` (a pair the broad phase no longer lists): the minimum image after the wrap
    of this rebuild (as dem/_cell.pxi gives it to the listed pairs); 0 without a cell."""
    cdef double d[3]
    cdef double r[3]
    cdef int a, i = s.c.ci[t], j = s.c.cj[t]
    if not s.cell.periodic:
        for a in range(3):
            s.c.cim[3 * t + a] = 0
        return
    for a in range(3):
        d[a] = s.p.x[3 * j + a] - s.p.x[3 * i + a]
    _m3_vec(s.cell.hinv, d, r)
    for a in range(3):
        s.c.cim[3 * t + a] = -(<int> floor(r[a] + 0.5))


cdef int _merge_kept(Sys* s, Buf* b, const Contacts* old, int nold, int nkeep) noexcept nogil:
    """The new list of a rebuild when a model keeps pairs (``contacts_keep``): the candidates ``b`` merged with the
    kept old slots the broad phase no longer lists, in (kind, i, j) order; the listed pairs carry their history
    as in :func:`rebuild`, the kept ones carry theirs with their image recomputed. -1 when out of memory."""
    cdef int t = 0, u = 0, q, a, c
    if contacts_grow(&s.c, b.n + nkeep) < 0:
        return -1
    for q in range(b.n + 1):
        # the kept old slots before candidate q (all of the rest after the last candidate)
        while u < nold and (q == b.n or _cmp(old.ck[u], old.ci[u], old.cj[u], b.k[q], b.i[q], b.j[q]) < 0):
            if contacts_keep(old, u):
                s.c.ci[t] = old.ci[u]
                s.c.cj[t] = old.cj[u]
                s.c.ck[t] = old.ck[u]
                contacts_carry(&s.c, t, old, u)
                contacts_rebuild_reset(&s.c, t)
                _kept_image(s, t)
                t += 1
            u += 1
        if q == b.n:
            break
        s.c.ci[t] = b.i[q]
        s.c.cj[t] = b.j[q]
        s.c.ck[t] = b.k[q]
        c = 1 if u < nold and _cmp(old.ck[u], old.ci[u], old.cj[u], b.k[q], b.i[q], b.j[q]) == 0 else 0
        if c:
            contacts_carry(&s.c, t, old, u)
            u += 1
        else:
            contacts_fresh(&s.c, t)
        contacts_rebuild_reset(&s.c, t)
        for a in range(3):
            s.c.cim[3 * t + a] = s.cell.boff[3 * q + a] if s.cell.periodic else 0
        t += 1
    s.c.n = t
    return 0


cdef int rebuild(Sys* s) noexcept nogil:
    """New candidate list merged with the old one: the history fields (dem/laws.py) of persisting pairs are
    carried, new pairs start fresh. -1 when out of memory (every temporary is freed; the old list stays valid),
    -3 when a position is not finite (Sys.bad names the particle; nothing changed)."""
    cdef Buf b
    cdef Contacts old
    cdef int nold = s.c.n
    cdef int t, u, err, nkeep
    if not positions_finite(s):
        return -3
    domain_flag(s)
    b.n = 0
    b.cap = 0
    b.i = NULL
    b.j = NULL
    b.k = NULL
    if s.cell.periodic:
        err = cell_candidates(s, &b)    # dem/_cell.pxi: wraps, one image offset per pair
    else:
        err = _candidates(s, &b)
    if err < 0:
        free(b.i)
        free(b.j)
        free(b.k)
        return -1
    if contacts_save_history(&s.c, &old) < 0:
        free(b.i)
        free(b.j)
        free(b.k)
        return -1
    nkeep = 0
    if contacts_keeps(&s.c):
        for u in range(nold):
            nkeep += contacts_keep(&old, u)
    if nkeep > 0:
        # a model keeps some pairs whatever the distance of their grains (Law.keeps_separated: bonds)
        err = _merge_kept(s, &b, &old, nold, nkeep)
        if err < 0:
            contacts_free(&old)
            free(b.i)
            free(b.j)
            free(b.k)
            return -1
    else:
        if contacts_grow(&s.c, b.n) < 0:
            contacts_free(&old)
            free(b.i)
            free(b.j)
            free(b.k)
            return -1
        u = 0
        for t in range(b.n):
            s.c.ci[t] = b.i[t]
            s.c.cj[t] = b.j[t]
            s.c.ck[t] = b.k[t]
            while u < nold and _cmp(old.ck[u], old.ci[u], old.cj[u], b.k[t], b.i[t], b.j[t]) < 0:
                u += 1
            if u < nold and _cmp(old.ck[u], old.ci[u], old.cj[u], b.k[t], b.i[t], b.j[t]) == 0:
                contacts_carry(&s.c, t, &old, u)
            else:
                contacts_fresh(&s.c, t)
            contacts_rebuild_reset(&s.c, t)
        s.c.n = b.n
        cell_store_images(s, b.n)
    # the motion bounds restart with the new list (every proof above is dropped with them)
    for t in range(s.n):
        s.p.mv[t] = 0.0
    s.cell.cmv[0] = 0.0
    s.cell.cmv[1] = 0.0
    s.cell.cmv[2] = 0.0
    contacts_free(&old)
    free(b.i)
    free(b.j)
    free(b.k)
    memcpy(s.p.xref, s.p.x, 3 * s.n * sizeof(double))
    for t in range(3 * s.wl.n):
        s.wl.disp[t] = 0.0
    s.nbuild += 1
    s.dirty = 0
    return 0


cdef inline double _max_disp2(const Sys* s, int i0, int i1) noexcept nogil:
    cdef double m2 = 0.0, d2, dx
    cdef int i, a
    for i in range(i0, i1):
        d2 = 0.0
        for a in range(3):
            dx = s.p.x[3 * i + a] - s.p.xref[3 * i + a]
            d2 += dx * dx
        if d2 > m2:
            m2 = d2
        elif d2 != d2:
            # a NaN position: rebuild now (the build reports it)
            m2 = INFINITY
    return m2


cdef int need_rebuild(Sys* s, int have_m2, double m2_in) noexcept nogil:
    """1 when a particle may have moved half the skin since the last build (or a wall, with the particles' largest
    motion, the whole skin). The largest displacement is a max over blocks of particles (parallel; a max does not
    depend on the order), or ``m2_in`` when ``have_m2`` (the squared one, computed by the step's drift pass)."""
    cdef double m2 = 0.0, dmax, wmax2
    cdef double part[64]
    cdef int nb, c, blk
    if have_m2:
        m2 = m2_in
    elif s.nthreads > 1 and s.n >= 4096:
        nb = 64
        blk = (s.n + nb - 1) // nb
        for c in prange(nb, nogil=True, num_threads=s.nthreads, schedule="static"):
            part[c] = _max_disp2(s, c * blk, s.n if (c + 1) * blk > s.n else (c + 1) * blk)
        for c in range(nb):
            if part[c] > m2:
                m2 = part[c]
    else:
        m2 = _max_disp2(s, 0, s.n)
    dmax = sqrt(m2)
    if s.cell.periodic:
        # the images also move with the cell (dem/_cell.pxi); no walls with a cell
        return 1 if 2.0 * dmax + cell_strain_bound(s) > s.skin else 0
    if 2.0 * dmax > s.skin:
        return 1
    wmax2 = walls_max_disp2(s)
    if dmax + sqrt(wmax2) > s.skin:
        return 1
    return 0
