"""The parallel gather (dem/_engine.pyx: _partition_gather, _gather_worker): particle blocks split by their scatter
entries, claimed from per-thread ranges. A drop whose contacts sit at one end of the particle range (the grid sorted
by height, the lower layers on the floor) gives the same bits on 1, 2 and 3 threads."""
import numpy as np
import pytest

import dem
from dem.thread_policy import ThreadPolicy


def _drop(threads, n=1500):
    rng = np.random.default_rng(3)
    k = 10
    idx = np.array([(i, j, l) for l in range(n // (k * k) + 1) for j in range(k) for i in range(k)][:n], float)
    pos = idx * 2.2e-3 + 1.2e-3 + rng.uniform(-5e-5, 5e-5, (n, 3))
    # the lowest four layers pressed into each other and the floor (overlaps 0.1-0.2 mm), the others apart
    low = np.minimum(idx[:, 2], 4.0)
    pos[:, 2] = 0.93e-3 + 1.85e-3 * low + 2.3e-3 * (idx[:, 2] - low) + rng.uniform(-2e-5, 2e-5, n)
    sim = dem.Simulation(dt=2e-6, gravity=(0, 0, -9.81), damping=0.3, threads=threads)
    sim.thread_policy = ThreadPolicy(enabled=False)
    sim.add_particles(list(rng.uniform(0.95e-3, 1.0e-3, n)), pos,
                      material=dem.Material(density=2650.0, kn=2e3, kt=2e3, friction=0.4))
    sim.add_box((0, 0, 0), (k * 2.2e-3 + 0.5e-3, k * 2.2e-3 + 0.5e-3, 0.2))
    return sim


@pytest.mark.parametrize("threads", [2, 3])
def test_gather_split_by_contacts_gives_the_bits_of_one_thread(threads):
    ref = _drop(1)
    ref.run(200)
    c = ref.contacts()
    # the contacts are concentrated in the first blocks of the particle range
    lo = np.minimum(c["i"], np.where(c["kind"] == 0, c["j"], c["i"]))
    assert np.mean(lo < 500) > 0.95 and len(c["i"]) > 300
    sim = _drop(threads)
    sim.run(200)
    for a in ("positions", "velocities", "forces", "torques"):
        np.testing.assert_array_equal(getattr(sim, a), getattr(ref, a), err_msg=a)
