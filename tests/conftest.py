"""Shared fixtures: the read-only shared data folder beside the clone, seeded generators."""
import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

# the small-scene thread fallback (dem.thread_policy) off by default in the tests and in the CLI runs they start:
# tests that compare thread counts must exercise the parallel stages on small scenes (test_thread_policy turns it on)
os.environ["DEM_THREAD_POLICY"] = "0"


def _shared_data_dir():
    env = os.environ.get("PSE_SHARED_DATA")
    cands = [Path(env)] if env else []
    cands += [REPO.parent / "shared" / "data", REPO / ".." / "shared" / "data"]
    for c in cands:
        if c.is_dir():
            return c.resolve()
    return None


SHARED_DATA = _shared_data_dir()


@pytest.fixture(scope="session")
def shared_data():
    """Path of ``../shared/data`` (or ``$PSE_SHARED_DATA``); skips the test where it is absent."""
    if SHARED_DATA is None:
        pytest.skip("shared data folder ../shared/data not found (set PSE_SHARED_DATA to point at it)")
    return SHARED_DATA


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def repo_root():
    return REPO


@pytest.fixture
def python_calls():
    """``count(fn)``: the number of Python function calls made while ``fn()`` runs (for "no Python per step"
    checks); garbage collection is off while counting, since a collection may run finalizers of objects left by
    earlier tests."""
    import gc
    import sys

    def count(fn):
        calls = [0]

        def prof(frame, event, arg):
            if event == "call":
                calls[0] += 1

        gc.collect()
        gc.disable()
        sys.setprofile(prof)
        try:
            fn()
        finally:
            sys.setprofile(None)
            gc.enable()
        return calls[0]

    return count
