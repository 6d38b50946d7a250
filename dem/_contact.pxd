# Narrow-phase contact kernels (implemented in dem/_contact.pyx), callable without the GIL.
#
# Shapes are 8 doubles (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2); pos is the world position of the geometric
# centre (octant origin); quat (w, x, y, z) rotates shape-frame vectors into the world.

cdef struct ContactTol:
    double e_l          # collinearity tolerance of the LM stop: |d.c| > (1 - e_l)|d|  (paper 0.05)
    double e_m          # LM minimum step (paper 1e-5)
    double e_c          # acceptance tolerance: contact points on the other surface, relative to the mean radius
    int max_iter        # LM iteration cap
    int gjk_max_iter    # GJK iteration cap

cdef struct ContactResult:
    double overlap      # > 0 penetration depth; <= 0 separation (a lower bound of the gap is allowed)
    double normal[3]    # unit contact normal, pointing from A to B
    double point_a[3]   # world contact point on the surface of A
    double point_b[3]   # world contact point on the surface of B
    int iterations
    int support_calls
    int method          # which path decided (see dem.contact.METHODS)

# A posed body (PSE, ellipsoid, sphere or triangle): the shape row, geometric centre, rotation matrix and the
# per-shape constants of the kernel, prepared once (init_body) and reused for every pair of a particle in a step.
cdef struct Body:
    int kind
    double shape[8]
    double pos[3]
    double rot[9]       # row-major rotation matrix shape -> world
    double erode        # support of the eroded body: S(c) - erode * c
    double tri[9]
    double rmean        # mean half-axis (scale of tolerances)
    double rmin         # smallest half-axis (scale of the deep-overlap test)
    double k1           # support exponents e1 / (2 - e1), e2 / (2 - e2) (PSE kernel)
    double k2
    double rin          # radius of a ball about pos inside the body (Euclidean depth certificates)

# Warm-start information of one persistent contact (contact_bodies_warm), supplied by a caller that bounds how far
# every point of each body has moved since the last evaluation.
cdef struct WarmInfo:
    int known_overlap   # in: the caller has proved that the bodies intersect (an earlier certificate whose depth
                        #     exceeds the motion since); the converged LM answer is then accepted without the
                        #     radial-distance certification, provided its depth f <= f_max
    double f_max        # in: previous depth + motion bound since (the depth along the warm normal cannot grow more)
    int skip_global     # in: skip the deep-overlap seed search (the warm normal is the result of a recent one)
    double eta          # out: lower bound of the Euclidean depth of a contact point strictly inside the other body
                        #      (a certificate that survives any motion smaller than eta; 0 when none was computed)
    int global_done     # out: 1 when the deep-overlap seed search ran
    int global_skipped  # out: 1 when it would have run but skip_global replaced it
    int reused          # out: 1 when known_overlap replaced the certification

cdef void default_tolerances(ContactTol* tol) noexcept nogil

cdef void init_body(Body* b, const double* shape, const double* pos, const double* quat) noexcept nogil

# Move a body prepared by init_body to a new pose: geometric centre and row-major rotation matrix (shape -> world,
# from a unit quaternion); the per-shape constants are kept.
cdef void pose_body(Body* b, const double* pos, const double* rot) noexcept nogil

# contact_pse_pse on two prepared bodies (not both spheres): same algorithm, same results.
cdef int contact_bodies(const Body* a, const Body* b, double* normal_cache, int have_cache,
                        const ContactTol* tol, ContactResult* out) noexcept nogil

# contact_bodies with warm-start information (w may be NULL: same as contact_bodies).
cdef int contact_bodies_warm(const Body* a, const Body* b, double* normal_cache, int have_cache,
                             const ContactTol* tol, WarmInfo* w, ContactResult* out) noexcept nogil

# Support function h(u) of a prepared body (one support point, u world, non-zero).
cdef double body_h(const Body* b, const double* u) noexcept nogil

# General PSE-PSE pair. normal_cache (3 doubles, world frame, A->B) is read as the warm start when have_cache != 0
# and overwritten with the final normal. Returns 1 for contact (overlap > 0), 0 otherwise; never NaN.
cdef int contact_pse_pse(const double* shape_a, const double* pos_a, const double* quat_a,
                         const double* shape_b, const double* pos_b, const double* quat_b,
                         double* normal_cache, int have_cache,
                         const ContactTol* tol, ContactResult* out) noexcept nogil

# Analytic sphere-sphere path (centres pa, pb).
cdef int contact_sphere_sphere(double ra, const double* pa, double rb, const double* pb,
                               ContactResult* out) noexcept nogil

# Particle (A) against a plane through plane_point with unit plane_normal pointing from the wall into the domain
# (towards the particle). The normal in the result points from the particle to the wall (-plane_normal).
cdef int contact_pse_plane(const double* shape, const double* pos, const double* quat,
                           const double* plane_point, const double* plane_normal,
                           ContactResult* out) noexcept nogil

# Particle (A) against a triangle facet (vertices v0, v1, v2, 9 doubles); normal from the particle to the facet.
cdef int contact_pse_triangle(const double* shape, const double* pos, const double* quat,
                              const double* tri, const ContactTol* tol, ContactResult* out) noexcept nogil

# Exact bounding radius of a shape row about its geometric centre (closed form per octant), and about a
# shape-frame point such as the centroid (monotone ascent of h(u) - u.about from the octant extreme points).
cdef double bounding_radius_centre(const double* shape) noexcept nogil
cdef double bounding_radius_about(const double* shape, const double* about) noexcept nogil
