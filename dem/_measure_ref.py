"""NumPy reference of the measurements of :mod:`dem.measure` (the oracle of the compiled sums in
``dem/_measure.pxi``).

Everything here is computed from the public views of a :class:`dem.Simulation` -- :meth:`~dem.Simulation.contacts`
and the particle arrays (:attr:`~dem.Simulation.positions` are the mass centres, wrapped into the periodic cell) --
and not from the engine's internal image offsets: the branch vector of a periodic pair is the shortest of the 27
images around the minimum image of ``x_j - x_i``, which for a contact (closer than half the smallest perpendicular
width, as the engine enforces) is the image the engine used. Plain loops and vectorised NumPy, written for clarity.

Sign conventions (compression positive): ``f`` is the force exerted by particle ``i`` on its partner; the branch
vector is ``l = x_j - x_i`` (nearest image) for a particle pair and ``x_contact - x_i`` for a wall contact.
"""
import numpy as np

_OFFSETS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], dtype=np.float64)


def branch_vectors(sim, c=None):
    """Branch vectors of the active contacts.

    Parameters
    ----------
    sim : dem.Simulation
    c : dict, optional
        ``sim.contacts()`` (computed when omitted).

    Returns
    -------
    l : (m, 3) float
        ``x_j - x_i`` through the nearest periodic image (particle pairs), ``x_contact - x_i`` (walls).
    """
    if c is None:
        c = sim.contacts()
    x = sim.positions
    i = c["i"]
    pair = c["kind"] == 0
    out = np.array(c["point"], dtype=np.float64) - x[i]
    d = x[c["j"][pair]] - x[i[pair]]
    cell = sim.cell
    if cell is not None and len(d):
        h = cell.matrix
        red = d @ np.linalg.inv(h).T
        base = red - np.floor(red + 0.5)
        # the 27 images around the minimum image in reduced coordinates; keep the shortest in real space
        cand = (base[:, None, :] + _OFFSETS[None, :, :]) @ h.T
        best = np.argmin(np.einsum("mki,mki->mk", cand, cand), axis=1)
        d = cand[np.arange(len(d)), best]
    out[pair] = d
    return out


def stress_sum(sim, c=None):
    """Love-Weber sum ``sum_c f_c (x) l_c`` (3, 3) over the active contacts (N m), NOT divided by the volume:
    ``[a, b] = sum f_a l_b``. Particle pairs plus wall contacts."""
    if c is None:
        c = sim.contacts()
    l = branch_vectors(sim, c)
    out = np.zeros((3, 3))
    for f, b in zip(c["force"], l):
        out += np.outer(f, b)
    return out


def stress_parts(sim, c=None):
    """(pair part, wall part) of :func:`stress_sum`, each (3, 3)."""
    if c is None:
        c = sim.contacts()
    l = branch_vectors(sim, c)
    pair = c["kind"] == 0
    f = c["force"]
    return f[pair].T @ l[pair], f[~pair].T @ l[~pair]


def fabric(sim, c=None):
    """``(1/Nc) sum n (x) n`` (3, 3) over the active particle pairs (NaN with none)."""
    if c is None:
        c = sim.contacts()
    n = c["normal"][c["kind"] == 0]
    if len(n) == 0:
        return np.full((3, 3), np.nan)
    return np.einsum("ma,mb->ab", n, n) / len(n)


def coordination_counts(sim, c=None):
    """(N,) int: active particle-pair contacts of each particle."""
    if c is None:
        c = sim.contacts()
    pair = c["kind"] == 0
    n = sim.n_particles
    return np.bincount(c["i"][pair], minlength=n) + np.bincount(c["j"][pair], minlength=n)


def rattlers(n, pairs, min_contacts=2):
    """Rattler flags by iterative removal, written as a plain loop.

    Parameters
    ----------
    n : int
        Number of particles.
    pairs : (m, 2) int
        Particle indices of the contacts.
    min_contacts : int
        A particle with fewer contacts than this (counting only contacts with non-rattlers) is a rattler; repeat
        until no particle is removed.

    Returns
    -------
    (n,) bool
    """
    rat = np.zeros(n, bool)
    changed = True
    while changed:
        changed = False
        cnt = np.zeros(n, int)
        for a, b in pairs:
            if not rat[a] and not rat[b]:
                cnt[a] += 1
                cnt[b] += 1
        for k in range(n):
            if not rat[k] and cnt[k] < min_contacts:
                rat[k] = True
                changed = True
    return rat


def net_force(sim, c=None):
    """(N, 3) net contact force plus gravity of each particle (the numerator of YADE's unbalanced force)."""
    if c is None:
        c = sim.contacts()
    n = sim.n_particles
    out = sim.masses[:, None] * np.asarray(sim.gravity)[None, :]
    for i, j, k, f in zip(c["i"], c["j"], c["kind"], c["force"]):
        out[i] -= f
        if k == 0:
            out[j] += f
    return out.reshape(n, 3)


def unbalanced_force(sim, c=None):
    """Mean |net force on a particle| / mean |contact force| over every active contact (NaN without contacts)."""
    if c is None:
        c = sim.contacts()
    fm = np.linalg.norm(c["force"], axis=1)
    if len(fm) == 0 or np.mean(fm) == 0:
        return np.nan
    return float(np.mean(np.linalg.norm(net_force(sim, c), axis=1)) / np.mean(fm))


def solid_volume(sim):
    """Sum of the exact grain volumes (m^3): the masses over the material densities (spheres ``4/3 pi r^3``, PSEs
    the closed-form volume of :mod:`morpho.mass`)."""
    rho = np.array([m.density for m in sim.materials])[sim.material_indices]
    return float(np.sum(sim.masses / rho))
