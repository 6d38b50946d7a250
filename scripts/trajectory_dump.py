"""pytest plugin: a SHA-256 of the engine state after every ``Simulation.run`` call of the tests (bit-identity of two
builds).

Record on each build (the tree under test first on PYTHONPATH, this folder after it), then compare::

    DEM_TRAJ_OUT=old.json PYTHONPATH=OLD_TREE:scripts python -m pytest -p trajectory_dump tests/test_engine.py ...
    DEM_TRAJ_OUT=new.json PYTHONPATH=.:scripts python -m pytest -p trajectory_dump tests/test_engine.py ...
    python scripts/trajectory_dump.py old.json new.json

The digest covers positions, velocities, angular momenta, quaternions, forces, torques, time, dissipated energy and
wall work; the record is test id -> list of digests, one per run call. With ``DEM_TRAJ_SKIP_SPHERE_Q=1`` the
quaternions of spheres are left out (a sphere's orientation enters no force: this compares the physics of two builds
that integrate it differently).
"""
import hashlib
import json
import os

import numpy as np
import pytest

_records = {}
_current = {"id": None, "n": 0}


def _digest(sim):
    eng = sim._engine
    if eng is None:
        return None
    h = hashlib.sha256()
    skip_q = os.environ.get("DEM_TRAJ_SKIP_SPHERE_Q") == "1"
    for k in ("x", "v", "L", "q", "F", "T"):
        a = eng.arrays[k]
        if k == "q" and skip_q:
            a = a[np.asarray(eng.arrays["sph"]) == 0]
        h.update(np.ascontiguousarray(a).tobytes())
    sc = eng.scalars()
    h.update(np.array([sc["time"], sc["dissipated"], sc["wall_work"]]).tobytes())
    return h.hexdigest()[:16]


def pytest_configure(config):
    from dem import simulation

    orig = simulation.Simulation.run

    def run(self, *a, **k):
        out = orig(self, *a, **k)
        if _current["id"] is not None:
            _current["n"] += 1
            _records.setdefault(_current["id"], []).append(_digest(self))
        return out

    simulation.Simulation.run = run


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    _current["id"] = item.nodeid
    _current["n"] = 0
    yield
    _current["id"] = None


def pytest_unconfigure(config):
    out = os.environ.get("DEM_TRAJ_OUT")
    if out:
        with open(out, "w") as fh:
            json.dump(_records, fh, indent=0, sort_keys=True)


if __name__ == "__main__":
    import sys

    a = json.load(open(sys.argv[1]))
    b = json.load(open(sys.argv[2]))
    differ = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    runs = sum(len(v) for v in a.values())
    print(f"{len(set(a) | set(b)) - len(differ)} tests identical ({runs} runs), {len(differ)} differ")
    for k in differ:
        print("  differs:", k)
    sys.exit(1 if differ else 0)
