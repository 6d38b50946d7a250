"""dem.thread_policy: small scenes fall back to one thread when it is faster; the step count, the state and the
bits do not change."""
import types

import numpy as np
import pytest

import dem
from dem import thread_policy
from dem.thread_policy import ThreadPolicy


class FakeEngine:
    """Counts steps per thread count; a step costs ``cost[threads]`` seconds of a fake clock."""

    def __init__(self, cost):
        self.cost = cost
        self.threads = None
        self.clock = 0.0
        self.steps = {}
        self.calls = []

    def set_threads(self, n):
        self.threads = n

    def run(self, k):
        self.calls.append((self.threads, k))
        self.steps[self.threads] = self.steps.get(self.threads, 0) + k
        self.clock += k * self.cost[self.threads]


@pytest.fixture
def fake_clock(monkeypatch):
    box = {}
    monkeypatch.setattr(thread_policy, "time", types.SimpleNamespace(perf_counter=lambda: box["eng"].clock))
    return box


def _run(policy, eng, fake_clock, chunks, requested=2, n=100):
    fake_clock["eng"] = eng
    step = 0
    for k in chunks:
        policy.run(eng, k, requested, n, step)
        step += k
    return step


def test_small_scene_falls_back_to_one_thread_when_it_is_faster(fake_clock):
    eng = FakeEngine({1: 1e-5, 2: 3e-5})
    pol = ThreadPolicy(True, probe_every=1000)
    total = _run(pol, eng, fake_clock, [5000])
    assert sum(eng.steps.values()) == total             # every step run, no more
    assert pol.used == 1
    assert eng.steps[1] > 0.98 * total                  # the probes are a few steps
    assert len(pol.probes) == 5                         # at 0 and then every probe_every steps
    assert all(p[3] == 1 for p in pol.probes)


def test_requested_count_kept_when_faster(fake_clock):
    eng = FakeEngine({1: 2e-5, 2: 1.1e-5})
    pol = ThreadPolicy(True, probe_every=100000)
    total = _run(pol, eng, fake_clock, [700, 300])
    assert sum(eng.steps.values()) == total
    assert pol.used == 2 and eng.steps[2] > 0.95 * total
    assert len(pol.probes) == 1


def test_margin_keeps_the_requested_count_when_one_thread_is_barely_faster(fake_clock):
    for one, chosen in ((0.95e-5, 2), (0.85e-5, 1)):
        eng = FakeEngine({1: one, 2: 1e-5})
        pol = ThreadPolicy(True, margin=0.1)
        _run(pol, eng, fake_clock, [1000])
        assert pol.used == chosen


def test_large_scenes_and_disabled_policy_use_the_requested_count(fake_clock):
    for pol, n in ((ThreadPolicy(True, always_from=500), 500), (ThreadPolicy(enabled=False), 10)):
        eng = FakeEngine({1: 1e-6, 2: 1.0})
        _run(pol, eng, fake_clock, [50, 50], n=n)
        assert eng.steps == {2: 100} and pol.probes == []


def test_short_runs_are_not_split_and_probe_when_long_enough(fake_clock):
    eng = FakeEngine({1: 1e-5, 2: 3e-5})
    pol = ThreadPolicy(True)
    # chunks shorter than one probe: run whole on the count in use (the requested one at first), no probe
    _run(pol, eng, fake_clock, [3, 5, 7])
    assert pol.probes == [] and eng.calls == [(2, 3), (2, 5), (2, 7)]
    policy_steps = _run(pol, eng, fake_clock, [100])
    assert len(pol.probes) == 1 and pol.used == 1
    assert sum(eng.steps.values()) == 15 + policy_steps


def test_slow_thread_steps_end_the_probe_early(fake_clock):
    eng = FakeEngine({1: 1e-6, 2: 0.1})                  # a descheduled partner thread: 0.1 s per step
    pol = ThreadPolicy(True, probe_steps=4, rounds=2)
    # (rounds=2: the first round is clear, so the second is skipped)
    _run(pol, eng, fake_clock, [200])
    assert pol.used == 1
    assert eng.steps[2] <= 2                             # the warm step and one timed step, then it stops


def test_a_new_engine_is_probed_again(fake_clock):
    pol = ThreadPolicy(True, probe_every=10 ** 6)
    a = FakeEngine({1: 1e-5, 2: 3e-5})
    _run(pol, a, fake_clock, [100])
    b = FakeEngine({1: 3e-5, 2: 1e-5})
    _run(pol, b, fake_clock, [100])
    assert [p[3] for p in pol.probes] == [1, 2] and pol.used == 2


def test_environment_switch(monkeypatch):
    monkeypatch.setenv("DEM_THREAD_POLICY", "0")
    assert not ThreadPolicy().enabled
    monkeypatch.setenv("DEM_THREAD_POLICY", "1")
    assert ThreadPolicy().enabled
    monkeypatch.delenv("DEM_THREAD_POLICY")
    assert ThreadPolicy().enabled


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="margin"):
        ThreadPolicy(margin=1.0)
    with pytest.raises(ValueError, match="probe_every"):
        ThreadPolicy(probe_every=0)


def _scene(n, threads, seed=0):
    rng = np.random.default_rng(seed)
    sim = dem.Simulation(dt=1e-5, threads=threads)
    mat = dem.Material(density=2600.0, kn=1e4, kt=5e3, friction=0.5, restitution=0.5)
    side = int(np.ceil(n ** (1 / 3)))
    grid = np.array([(i, j, k) for i in range(side) for j in range(side) for k in range(side)][:n], float)
    pts = grid * 0.0025 + 0.002 + rng.uniform(-2e-4, 2e-4, (n, 3))
    sim.add_particles([0.001] * n, pts, material=mat, velocities=rng.normal(0, 0.1, (n, 3)))
    sim.add_box((0, 0, 0), (side * 0.0025 + 0.004,) * 3, material=mat)
    return sim


def test_simulation_with_the_policy_gives_the_bits_of_one_thread():
    """A small scene on 2 requested threads (probed, whichever count it picks, re-probed every 300 steps) ends
    bit-identical to the same scene on one thread and on 2 threads without the policy."""
    a, b, c = _scene(60, 1), _scene(60, 2), _scene(60, 2)
    b.thread_policy = ThreadPolicy(True, probe_every=300)
    c.thread_policy.enabled = False
    for sim in (a, b, c):
        sim.run(1000, progress=False)
        sim.run(37, progress=False)
    assert len(b.thread_policy.probes) >= 3 and b.step == a.step == 1037
    for key in ("positions", "velocities"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
        np.testing.assert_array_equal(getattr(a, key), getattr(c, key))
    assert c.thread_policy.probes == [] and c.thread_policy.used == 2
    # changing the thread count resets the choice
    b.threads = 2
    assert b.thread_policy.used is None
