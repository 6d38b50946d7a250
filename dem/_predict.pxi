# Normal predictor of persistent PSE contacts (``Simulation(reuse=...)`` flag "normals", REUSE_NORMALS; included by
# dem/_engine.pyx before the pair pipeline dem/_pair.pxi).
#
# In a shearing assembly the contact normal of a persistent pair turns by a few 1e-6 rad per step, more than the
# LM collinearity tolerance allows, so the warm normal of the last step failed the LM stop test in 2 of 3
# evaluations and LM paid a Jacobian and a second support call for one step. The normal's path is smooth: its
# second difference is about 1/100 of its first (measured on the 500-PSE section 6.2 specimen in shear). So each
# pair keeps the rate of its normal (``nrt``, change per evaluation) from its last two LM solutions and starts LM
# from the extrapolated normal ``normalise(n + rate)``. The rate is updated only from evaluations where LM took a
# step (a converged Gauss-Newton step lands far inside the tolerance, so those normals are the exact ones to
# rounding level); ``nag`` counts the evaluations since that solution, over which the prediction advanced by
# ``nag`` rates, so the new rate is ``rate + (n_new - n_predicted) / nag`` = ``(n_new - n_solution) / nag``.
#
# It is a warm start, not a proof: LM still runs from it, the collinearity test and the acceptance of the answer
# (certificate or radial distances, the depth bound f <= f_max, which bounds the converged depth, not the depth
# along the start) are those of any other start. The answer differs from a run without it only inside the LM
# tolerance (the normal within ~1e-9 rad on the measured specimen).

cdef extern from *:
    """
    #define DEM_NORMAL_RATE_MAX2 2.5e-3
    #define DEM_NORMAL_AGE_MAX 1048576
    """
    # a rate above 0.05 rad per evaluation is not a smooth path (a jump to another minimum): forgotten
    const double NORMAL_RATE_MAX2 "DEM_NORMAL_RATE_MAX2"
    # evaluations without an LM step after which the (then tiny) rate is dropped (keeps nag bounded)
    const int NORMAL_AGE_MAX "DEM_NORMAL_AGE_MAX"

cdef enum:
    METHOD_LM = 3       # dem._contact's M_LM: the answer is the converged LM iterate


cdef inline void forget_normal(Contacts* c, int k) noexcept nogil:
    """No rate and no reference solution for slot ``k`` (a new, separated, or jumped contact)."""
    c.nrt[3 * k] = 0.0
    c.nrt[3 * k + 1] = 0.0
    c.nrt[3 * k + 2] = 0.0
    c.nag[k] = 0


cdef inline int predict_normal(double* n, const double* rate, double* npred) noexcept nogil:
    """Replace the warm normal ``n`` (unit) by ``n + rate``, also written to ``npred`` (not normalised here: the
    narrow phase normalises its start, and :func:`track_normal` normalises ``npred`` only when it needs it, on an
    evaluation where LM took a step). Returns 1."""
    npred[0] = n[0] + rate[0]
    npred[1] = n[1] + rate[1]
    npred[2] = n[2] + rate[2]
    n[0] = npred[0]
    n[1] = npred[1]
    n[2] = npred[2]
    return 1


cdef inline void track_normal(Contacts* c, int k, const ContactResult* res, int pred, const double* npred,
                              int reset) noexcept nogil:
    """Update the rate of slot ``k`` after a contact answer ``res`` that started from ``npred`` (``pred`` = 1) or
    from the unchanged warm normal (``pred`` = 0). ``reset``: the seed search ran or was reused (its normal is
    not on the LM path)."""
    if pred and not reset and res.iterations == 0 and res.method == METHOD_LM and c.nag[k] < NORMAL_AGE_MAX:
        # the common case (inline): the prediction was accepted as it is, one more evaluation along the same rate
        c.nag[k] += 1
        return
    _track_normal_slow(c, k, res, pred, npred, reset)


cdef void _track_normal_slow(Contacts* c, int k, const ContactResult* res, int pred, const double* npred,
                             int reset) noexcept nogil:
    cdef double m, r2, nrm
    cdef int a
    if reset or res.method != METHOD_LM or (c.nag[k] > 0 and not pred):
        forget_normal(c, k)
        return
    if res.iterations == 0:
        # accepted as it is: nag > 0 only with pred (above), so here either no reference yet or nag at its cap
        if c.nag[k] > 0:
            forget_normal(c, k)
        return
    if c.nag[k] > 0:
        m = <double> c.nag[k]
        nrm = sqrt(npred[0] * npred[0] + npred[1] * npred[1] + npred[2] * npred[2])
        if not (nrm > 0.0):
            forget_normal(c, k)
            return
        r2 = 0.0
        for a in range(3):
            # the new rate is (n_new - n_solution) / nag = rate + (n_new - n_predicted) / nag
            c.nrt[3 * k + a] += (res.normal[a] - npred[a] / nrm) / m
            r2 += c.nrt[3 * k + a] * c.nrt[3 * k + a]
        if not (r2 <= NORMAL_RATE_MAX2):
            c.nrt[3 * k] = 0.0
            c.nrt[3 * k + 1] = 0.0
            c.nrt[3 * k + 2] = 0.0
    else:
        # the first reference solution: no rate yet
        c.nrt[3 * k] = 0.0
        c.nrt[3 * k + 1] = 0.0
        c.nrt[3 * k + 2] = 0.0
    c.nag[k] = 1
