"""Thread fallback for small scenes: run a step on fewer threads when it is too short to share.

A step on several threads pays a fixed cost (the OpenMP regions of the particle loops, the contact blocks and the
gather, a few microseconds each on a shared machine) that a small scene does not earn back: 100 spheres step
faster on one thread than on two. :class:`ThreadPolicy` decides, while a :meth:`dem.Simulation.run` goes on, how
many of the requested threads the engine uses: a scene of at least ``always_from`` particles uses them all
without probing; a smaller one is probed at the start of a run and every ``probe_every`` steps after it (a few
steps on one thread and on the requested count, interleaved, timed; the shortest time of each kept) and then runs
on one thread only when one thread was faster by more than ``margin`` (otherwise on the requested count: a noisy
probe must not take away threads the user asked for).

``DEM_THREAD_POLICY=0`` in the environment turns it off by default (the test suite does, so that its comparisons of
thread counts exercise the parallel stages on small scenes; ``tests/test_thread_policy.py`` turns it on).

The results do not depend on it: the engine gives the same bits on any thread count (the parallel stages only
decide which thread evaluates a slot or a particle, never the order of a sum), so the policy changes the speed and
nothing else. The probe steps are ordinary steps of the run (they advance the state); the policy only decides the
thread count between them.
"""
import logging
import os
import time

__all__ = ["ThreadPolicy"]

log = logging.getLogger(__name__)


class ThreadPolicy:
    """How many threads a run uses (see the module docstring).

    Parameters
    ----------
    enabled : bool, optional
        ``False``: always the requested count. Default: on, unless ``DEM_THREAD_POLICY=0`` is set.
    always_from : int
        Scenes with at least this many particles use every requested thread without probing.
    probe_every : int
        Steps between probes of a small scene.
    probe_steps : int
        Timed steps of each thread count per probe round (after one untimed step at the new count).
    rounds : int
        Interleaved rounds per probe (one thread, then the requested count, ``rounds`` times).
    margin : float
        One thread is chosen only when its shortest step is below ``(1 - margin)`` x the requested count's.
    """

    #: a step of the requested count slower than this many times one thread's shortest ends that probe round
    SLOW = 20.0

    def __init__(self, enabled=None, always_from=2000, probe_every=5000, probe_steps=4, rounds=3, margin=0.1):
        if enabled is None:
            enabled = os.environ.get("DEM_THREAD_POLICY", "1").strip().lower() not in ("0", "off", "false", "no")
        self.enabled = bool(enabled)
        self.always_from = int(always_from)
        self.probe_every = int(probe_every)
        self.probe_steps = int(probe_steps)
        self.rounds = int(rounds)
        self.margin = float(margin)
        if self.always_from < 0 or self.probe_every < 1 or self.probe_steps < 1 or self.rounds < 1:
            raise ValueError("always_from >= 0, probe_every, probe_steps and rounds >= 1 are required")
        if not 0.0 <= self.margin < 1.0:
            raise ValueError(f"margin must lie in [0, 1), got {margin!r}")
        self.used = None            # thread count of the last engine step (None before the first run)
        self.probes = []            # (step, shortest step on 1 thread (s), on the requested count (s), chosen)
        self._next_probe = None
        self._engine = None

    def _probe(self, eng, requested, step):
        """Interleaved timed steps at 1 and ``requested`` threads; returns the chosen count and the steps run.

        Each step is timed alone and the shortest of each count is compared (a step that waited for a descheduled
        thread, or rebuilt the list, does not count). A round stops the requested count early when its steps take
        more than ``SLOW`` x one thread's shortest: on a machine whose cores are busy an OpenMP step can wait a
        scheduler time slice, and the probe itself should not cost more than a few such steps."""
        best = {1: float("inf"), requested: float("inf")}
        ran = 0
        for r in range(self.rounds):
            for nt in (1, requested):
                eng.set_threads(nt)
                eng.run(1)
                ran += 1
                for _ in range(self.probe_steps):
                    t0 = time.perf_counter()
                    eng.run(1)
                    dt = time.perf_counter() - t0
                    ran += 1
                    best[nt] = min(best[nt], dt)
                    if nt != 1 and dt > self.SLOW * best[1]:
                        break
            if r == 0 and not 0.5 < best[requested] / best[1] < 2.0:
                break               # clear after one round
        chosen = 1 if best[1] < (1.0 - self.margin) * best[requested] else requested
        self.probes.append((step, best[1], best[requested], chosen))
        log.debug("thread probe at step %d: %.3g s/step on 1 thread, %.3g s/step on %d: %d", step, best[1],
                  best[requested], requested, chosen)
        return chosen, ran

    def run(self, eng, steps, requested, n_particles, step):
        """Advance ``eng`` by ``steps`` steps from step ``step`` on the count this policy chooses (at most
        ``requested``)."""
        if not self.enabled or requested <= 1 or n_particles >= self.always_from:
            if self.used != requested or eng is not self._engine:
                eng.set_threads(requested)
            self.used = requested
            self._engine = eng
            eng.run(steps)
            return
        if eng is not self._engine:
            # a new engine (the state was rebuilt) starts on the requested count: probe again
            self._engine = eng
            self.used = requested
            self._next_probe = step
            eng.set_threads(requested)
        cur = step
        end = step + steps
        probe_len = self.rounds * 2 * (1 + self.probe_steps)       # the most steps a probe runs
        while cur < end:
            due = self._next_probe is None or cur >= self._next_probe
            if due and end - cur >= probe_len:
                self.used, ran = self._probe(eng, requested, cur)
                cur += ran
                self._next_probe = cur + self.probe_every
                eng.set_threads(self.used)
                continue
            # (a probe that is due but does not fit runs at the next call long enough for it)
            k = end - cur if due else min(end - cur, self._next_probe - cur)
            eng.run(k)
            cur += k

    def reset(self):
        """Forget the last choice: the next run starts on the requested count and probes again."""
        self._engine = None
        self._next_probe = None
        self.used = None
