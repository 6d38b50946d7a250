"""Stage transitions of the triaxial pipeline (:mod:`dem.geomech.stages`): :func:`restage` changes the grain
friction through :meth:`dem.Simulation.set_material` and gives, bit for bit, the run of the route it replaced (the
friction edited in the snapshot's JSON record before the restore); the transition drops the compiled updaters and
stops the walls."""
import dataclasses
import json

import numpy as np
import pytest

from dem.geomech.config import TriaxialConfig
from dem.geomech.stages import begin_consolidation, expansion_packing, restage
from dem.state import restore
from dem.walls import MOTION_MODES

from test_triaxial import FAST, _spheres


def _json_route(sim, friction):
    """The stage transition as it was before set_material: the grain friction edited in the snapshot record."""
    d = sim.state.snapshot()
    meta = json.loads(str(d["meta"]))
    for m in meta["materials"]:
        if m.get("name") == "grains":
            m["friction"] = float(friction)
    meta["updaters"] = []
    for k in [k for k in d if k.startswith("upd_")]:
        del d[k]
    d["wall_mode"] = np.full_like(d["wall_mode"], MOTION_MODES["fixed"])
    d["wall_v"] = np.zeros_like(d["wall_v"])
    d["pl_v"] = np.zeros_like(d["pl_v"])
    meta["scalars"]["forces_valid"] = 0
    d["meta"] = np.array(json.dumps(meta))
    return restore(d, source="stage transition")


def _state(sim):
    return [np.array(a, copy=True) for a in (sim.positions, sim.velocities, sim.angular_momenta, sim.quaternions,
                                             sim.forces, sim.torques, sim.wall_points)] + [sim.time]


@pytest.fixture(scope="module")
def consolidating():
    """A small specimen part-way through its (frictionless) consolidation: servo walls moving, contacts loaded."""
    cfg = TriaxialConfig(n=30, **dict(FAST, friction_consolidation=0.0, friction_shear=0.4))
    sim = expansion_packing(_spheres(30), 30, cfg)
    cfg = dataclasses.replace(cfg, dt=sim.dt)
    sim, _ = begin_consolidation(sim, cfg, sim.triaxial_info)
    sim.run(600, progress=False)
    return sim


@pytest.mark.parametrize("friction", [0.4, 0.0])
def test_restage_equals_the_snapshot_record_route(consolidating, friction):
    a = restage(consolidating, friction)
    b = _json_route(consolidating, friction)
    grains = [m for m in a.materials if m.name == "grains"]
    assert grains and all(m.friction == friction for m in grains)
    assert a.materials == b.materials
    for sim in (a, b):
        sim.run(400, progress=False)
    for x, y in zip(_state(a), _state(b)):
        assert np.array_equal(x, y)
    assert a.step == b.step == consolidating.step + 400


def test_restage_drops_updaters_and_stops_walls(consolidating):
    assert consolidating.updaters
    s = restage(consolidating, 0.4)
    assert s.updaters == []
    assert all(w.mode == "fixed" and np.all(w.velocity == 0.0) for w in s.walls)
    assert s is not consolidating and consolidating.updaters      # the source is not changed
    assert [m.friction for m in consolidating.materials if m.name == "grains"] == [0.0]
