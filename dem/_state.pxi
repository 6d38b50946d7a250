# The compiled State of dem/_engine.pyx (included there): structure-of-arrays particles, the wall table, the cell,
# the contact list (its fields are generated from the registry dem/laws.py into dem/_contact_fields.pxi) and the
# parameters of the step.

cdef enum:
    KIND_PAIR = 0
    KIND_PLANE = 1
    KIND_TRI = 2

# outcome of a candidate at one force evaluation (per contact slot, summed serially into Sys.cnt)
cdef enum:
    ST_NONE = 0         # not evaluated yet
    ST_SPHERE = 1       # rejected by the bounding spheres (or the wall plane / triangle plane test)
    ST_OBB = 2          # rejected by the oriented bounding boxes (15-axis SAT; box-plane for walls)
    ST_SEP = 3          # rejected by the cached separating direction (two support calls)
    ST_NARROW_SEP = 4   # narrow phase called, separated
    ST_NARROW_HIT = 5   # narrow phase called, contact
    ST_BOUND = 6        # rejected along the cached direction (or the centre line) by the box/ellipsoid bounds
    ST_GAP = 7          # skipped: the gap proved at an earlier evaluation exceeds the motion of both bodies since
    NSTAGE = 8

# proofs reused across steps (Sys.reuse bit flags)
cdef enum:
    REUSE_GAPS = 1      # separated pairs skipped while their proved gap exceeds the motion since
    REUSE_CERTS = 2     # contacts accepted without re-certification while their certificate depth exceeds it
    REUSE_SEARCHES = 4  # deep contacts keep a recent seed search's normal (GLOBAL_TOL)
    REUSE_NORMALS = 8   # persistent contacts start LM from the normal extrapolated from their last two LM solutions

# a deep contact (narrow-phase seed search) keeps its normal without a new search while twice the motion of its
# bodies since the last search stays below this fraction of its depth (the tracked and any other local minimum of
# the depth can each have moved by at most the motion)
cdef extern from *:
    """
    #define DEM_GLOBAL_TOL 0.001
    """
    const double GLOBAL_TOL "DEM_GLOBAL_TOL"


cdef struct Particles:
    # per particle, row-major: x (3) mass centre, v (3), L (3) world angular momentum, w (3) angular velocity,
    # vh / Lh (3) half-step copies, q (4) principal-frame quaternion, F / T (3) force and torque, m, im = 1 / m,
    # Imom (3) principal moments, shape (8), offp (3) geometric centre in the principal frame, qrt (4) principal
    # -> shape frame, rad bounding radius about the mass centre, sph (int) sphere flag, mat (int) material
    double* x
    double* v
    double* L
    double* vh
    double* Lh
    double* w
    double* q
    double* F
    double* T
    double* m
    double* im
    double* Imom
    double* shape
    double* offp
    double* qrt
    double* rad
    int* sph
    int* mat
    # derived once per step (update_geometry): geometric centre, shape-frame quaternion and matrix, box centre
    double* xg
    double* qs
    double* rot
    double* obc
    # static bounds: box half extents, ellipsoid scale, box motion factor (a point of the shape-frame box moves
    # at most kap x the motion bound)
    double* obh
    double* sell
    double* kap
    double* xref        # positions at the last list build (Verlet reference)
    Body* bod           # posed bodies of the contact kernel (once per particle and step)
    double* mv          # accumulated motion bound since the last list build: no point of particle i has moved
                        # farther (sum over steps of |v| dt + 2 R |sin(dtheta / 2)|, plus rounding)


cdef struct Walls:
    # one table: planes first ([0, npl)), then triangle facets ([npl, n)); see dem/_walls.pxi
    int n
    int npl
    int* typ            # WALL_PLANE or WALL_FACET
    double* geo         # 12 per wall: plane point (0:3) and unit normal into the domain (3:6); facet vertices (0:9)
    double* vel         # 3: velocity (motion modes "velocity" and "driven")
    int* mode           # motion mode (MOTION_*)
    double* mpar        # WALL_MPAR per wall: parameters of the motion mode
    int* mat
    double* F           # 3: force exerted by the particles on the wall at the last evaluation
    double* M           # 3: moment of those forces about the world origin
    double* disp        # 3: displacement since the last list build


cdef struct Updaters:
    # compiled updaters (dem/_updaters.pxi, Python classes in dem/updaters.py): one row per updater, run at the
    # start of a step when its trigger fires; the rows are NumPy arrays owned by the Simulation
    int n
    int* kind           # UPD_*
    long* trig          # 4 per row: period, phase, start, stop (steps; stop < 0: never)
    int* ipar           # UPD_IPAR per row: integer parameters (wall indices)
    double* dpar        # UPD_DPAR per row: real parameters
    double* state       # UPD_STATE per row: state carried across steps (cumulative scale, released flag)
    long* fired         # firings of each row (exposed for tests: no Python round trip per step)


cdef struct Cell:
    # periodic cell (dem/_cell.pxi, dem/cell.py); periodic = 0: no cell, nothing of it is used
    int periodic
    int deform          # 1 when the velocity gradient is non-zero (the cell and the image shifts change)
    int err             # 1 when a rebuild found the cell too thin for the minimum image
    double h[9]         # row-major; the columns are the cell vectors
    double hinv[9]
    double o[3]         # origin (the reduced coordinates hinv (x - o) of wrapped positions lie in [0, 1))
    double L[9]         # velocity gradient, row-major
    double href[9]      # h at the last list build
    double cmv[3]       # per cell vector a: sum over the steps since the last list build of |column a of dh|
    double wmin         # smallest perpendicular width at the last list build
    double cut          # 2 x largest bounding radius + skin at the last list build
    int* boff           # image offsets of the candidates being built (3 per candidate)
    int bcap


cdef struct Domain:
    # declared domain (Simulation(domain=...)): grains outside [lo, hi] are flagged at every list build and at the
    # end of Engine.run (dem/_broad.pxi: domain_flag); on = 0: none
    int on
    double lo[3]
    double hi[3]
    int* left           # per particle: 1 once the grain has been found outside (the Simulation's array)
    long nleft          # flagged grains


cdef struct Sys:
    int n
    int nmat
    int model           # normal law id (dem/laws.py)
    int roll            # rolling model id (0: off)
    int need_rstar      # some model reads the frozen curvature radius
    int friction
    int use_local
    int nthreads
    int twist
    double dt
    double lam
    double skin
    double g[3]
    Particles p
    Walls wl
    Updaters up
    Cell cell
    Contacts c
    PairParams* pp      # nmat * nmat pair parameters
    int* sc_off         # n + 1: scatter index offsets (build_scatter_index, at every list build)
    int* sc_idx         # 2 k (particle i of slot k) or 2 k + 1 (partner j), per particle in list order
    int sc_cap
    int c_wall0         # first wall slot of the contact list (sorted by kind), c.n when none
    int c_tri0          # first facet slot, c.n when none
    long* bcnt          # NCOUNT counters per block of the parallel contact loop
    int bcap            # blocks allocated
    double* btime       # wall time of each block at its last evaluation (the cost model of the partition)
    int bnb             # number of blocks the times in btime belong to (0: none yet)
    int* bpart          # nthreads + 1 block bounds: thread t's own blocks are [bpart[t], bpart[t + 1])
    int* bfront         # nthreads counters (in the bpart allocation): next unclaimed block of each range
    int* gpart          # nthreads + 1 bounds of the gather's particle blocks (in the bpart allocation)
    int* gfront         # nthreads counters (in the bpart allocation): next unclaimed gather block of each range
    int fuse            # 1 in the one-thread pass over the pair slots: record_contact adds each pair straight to its two
                        # particles (and its dissipation to fdiss) instead of storing the scratch torques for a second pass
    double fdiss
    int allsph          # 1 when every particle is a sphere: the pair slots skip the kind dispatch
    double* ldis        # 6 per particle: local damping dissipation of the last evaluation (ordered sum)
    ContactTol tol
    int prefilter
    int reuse           # proofs reused across steps with the motion bounds, bit flags: REUSE_GAPS, REUSE_CERTS,
                        # REUSE_SEARCHES
    long nreuse[4]      # [certificates reused, seed searches skipped, seed searches run, unused]
    long cnt[2 * NSTAGE]
    long ncalls[4]
    # accumulators
    double time
    long step
    double tbase        # the clock: time = tbase + (step - sbase) dt (0, 0 unless dt changed during the run)
    long sbase
    long nbuild
    double diss
    double wall_work
    int forces_valid
    int dirty
    double t_broad
    double t_contact
    double t_integrate
    Domain dom
    int bad             # 1 + index of a particle whose position the last list build found non-finite (0: none)
