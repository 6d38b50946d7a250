# Measurements over the engine's own arrays (included by dem/_engine.pyx after dem/_walls.pxi, before
# dem/_updaters.pxi, so that compiled updaters can call contact_stress_sum inside the step loop). Public side:
# dem/measure.py; NumPy reference: dem/_measure_ref.py.
#
# Conventions (compression positive): ``f`` is the force exerted by particle i on its partner (Contacts.cf); the
# branch vector of a particle pair is l = x_j + h n - x_i between the mass centres (n = Contacts.cim, the periodic
# image of the partner; h the cell matrix; n = 0 without a cell); a wall contact (plane or facet) adds
# f (x) (x_contact - x_i), the particle-side term of the boundary. For a compressive contact f and l are parallel,
# so sum f (x) l is positive. Only active contacts count (duplicate facet contacts are inactive).


cdef inline void _measure_branch(const Sys* s, int k, double* l) noexcept nogil:
    """Branch vector of active slot ``k``: x_j + h n - x_i (particle pair) or x_contact - x_i (wall)."""
    cdef int i = s.c.ci[k]
    cdef int j, a
    cdef const int* n
    if s.c.ck[k] == KIND_PAIR:
        j = s.c.cj[k]
        for a in range(3):
            l[a] = s.p.x[3 * j + a] - s.p.x[3 * i + a]
        if s.cell.periodic:
            n = &s.c.cim[3 * k]
            if n[0] != 0 or n[1] != 0 or n[2] != 0:
                for a in range(3):
                    l[a] += s.cell.h[3 * a] * n[0] + s.cell.h[3 * a + 1] * n[1] + s.cell.h[3 * a + 2] * n[2]
    else:
        for a in range(3):
            l[a] = s.c.cp[3 * k + a] - s.p.x[3 * i + a]


cdef void contact_stress_sum(Sys* s, double* out9) noexcept nogil:
    """Love-Weber sum over the active contacts, NOT divided by the volume: ``out9[3 a + b] = sum_c f_a l_b``
    (row-major 3 x 3; N m), particle pairs through their periodic images plus the wall contacts (see the header).
    Reads the contact outputs of the last force evaluation and the current mass centres: call it while the forces
    are valid (inside the step loop, or after :meth:`Engine.prepare`)."""
    cdef int k, a, b
    cdef double l[3]
    cdef const double* f
    for a in range(9):
        out9[a] = 0.0
    for k in range(s.c.n):
        if not s.c.act[k]:
            continue
        _measure_branch(s, k, l)
        f = &s.c.cf[3 * k]
        for a in range(3):
            for b in range(3):
                out9[3 * a + b] += f[a] * l[b]


cdef struct MeasureSums:
    double pair_stress[9]   # sum f (x) l over active particle pairs (N m)
    double wall_stress[9]   # sum f (x) (x_contact - x_i) over active wall contacts (N m)
    double fabric[9]        # sum n (x) n over active particle pairs
    double sum_fn           # sum of the normal components f . n over active particle pairs (N)
    double sum_f_pair       # sum |f| over active particle pairs (N)
    double sum_f_all        # sum |f| over every active contact, pairs and walls (N)
    double sum_net          # sum over particles of |contact forces + m g| (N)
    double ekin_t           # sum m v.v / 2 (J)
    double ekin_r           # sum L.w / 2 (J)
    long n_pair             # active particle pairs
    long n_wall             # active wall contacts (planes and facets)


cdef int measure_sums(Sys* s, MeasureSums* o, int* ncoord, double* net) noexcept nogil:
    """Every contact sum of dem/measure.py in one pass over the list, plus the per-particle parts.

    ``ncoord`` (n) receives each particle's number of active particle-pair contacts; ``net`` (3 n, scratch) the
    net contact force plus gravity of each particle (YADE's unbalanced-force numerator). Returns 0."""
    cdef int k, a, b, i, j
    cdef double l[3]
    cdef const double* f
    cdef const double* nn
    cdef double fa, t
    memset(o, 0, sizeof(MeasureSums))
    for i in range(s.n):
        ncoord[i] = 0
        for a in range(3):
            net[3 * i + a] = s.p.m[i] * s.g[a]
    for k in range(s.c.n):
        if not s.c.act[k]:
            continue
        i = s.c.ci[k]
        f = &s.c.cf[3 * k]
        _measure_branch(s, k, l)
        fa = sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        o.sum_f_all += fa
        for a in range(3):
            net[3 * i + a] -= f[a]
        if s.c.ck[k] == KIND_PAIR:
            j = s.c.cj[k]
            for a in range(3):
                net[3 * j + a] += f[a]
            ncoord[i] += 1
            ncoord[j] += 1
            o.n_pair += 1
            o.sum_f_pair += fa
            nn = &s.c.cn[3 * k]
            o.sum_fn += f[0] * nn[0] + f[1] * nn[1] + f[2] * nn[2]
            for a in range(3):
                for b in range(3):
                    o.pair_stress[3 * a + b] += f[a] * l[b]
                    o.fabric[3 * a + b] += nn[a] * nn[b]
        else:
            o.n_wall += 1
            for a in range(3):
                for b in range(3):
                    o.wall_stress[3 * a + b] += f[a] * l[b]
    for i in range(s.n):
        t = 0.0
        for a in range(3):
            t += net[3 * i + a] * net[3 * i + a]
        o.sum_net += sqrt(t)
        t = 0.0
        for a in range(3):
            t += s.p.v[3 * i + a] * s.p.v[3 * i + a]
        o.ekin_t += 0.5 * s.p.m[i] * t
        o.ekin_r += 0.5 * (s.p.L[3 * i] * s.p.w[3 * i] + s.p.L[3 * i + 1] * s.p.w[3 * i + 1]
                           + s.p.L[3 * i + 2] * s.p.w[3 * i + 2])
    return 0


cdef object measure_sums_py(Sys* s, bint pairs):
    """dict of :func:`measure_sums` for :meth:`Engine.measure_sums`; ``pairs`` adds the (m, 2) particle indices of
    the active particle pairs (rattler removal in dem/measure.py)."""
    cdef MeasureSums o
    cdef int n = s.n
    cdef int k, m
    cdef double[::1] st9 = np.zeros(9)
    ncoord = np.zeros(n, np.int32)
    net = np.zeros((n, 3))
    cdef int[::1] nc_v = ncoord
    cdef double[:, ::1] net_v = net
    cdef long[:, ::1] pv
    with nogil:
        contact_stress_sum(s, &st9[0])
        measure_sums(s, &o, &nc_v[0] if n else NULL, &net_v[0, 0] if n else NULL)
    out = {
        "stress_sum": np.asarray(st9).reshape(3, 3).copy(),
        "pair_stress_sum": np.array([o.pair_stress[k] for k in range(9)]).reshape(3, 3),
        "wall_stress_sum": np.array([o.wall_stress[k] for k in range(9)]).reshape(3, 3),
        "fabric_sum": np.array([o.fabric[k] for k in range(9)]).reshape(3, 3),
        "sum_normal_force": o.sum_fn, "sum_force_pair": o.sum_f_pair, "sum_force_all": o.sum_f_all,
        "sum_net_force": o.sum_net, "kinetic_translational": o.ekin_t, "kinetic_rotational": o.ekin_r,
        "n_pair": int(o.n_pair), "n_wall": int(o.n_wall), "coordination": ncoord.astype(np.int64),
        "net_force": net,
    }
    if pairs:
        pr = np.zeros((o.n_pair, 2), np.int64)
        if o.n_pair:
            pv = pr
            m = 0
            with nogil:
                for k in range(s.c.n):
                    if s.c.act[k] and s.c.ck[k] == KIND_PAIR:
                        pv[m, 0] = s.c.ci[k]
                        pv[m, 1] = s.c.cj[k]
                        m += 1
        out["pairs"] = pr
    return out
