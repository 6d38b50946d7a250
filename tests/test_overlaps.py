"""Start-state overlaps (:mod:`dem.overlaps`): overlapping grains and walls are reported before the first step,
and ``relax_overlaps`` removes them so that the run starts calm; bad arguments are refused."""
import logging

import numpy as np
import pytest

import dem


PSE = np.array([3e-3, 2e-3, 4e-3, 2.5e-3, 2e-3, 3e-3, 0.7, 1.3])


def _overlapping(case, model="linear"):
    sim = dem.Simulation(dt=2e-6, contact_model=model, gravity=(0, 0, -9.81))
    mat = dem.Material(density=2650.0, kn=1e4, youngs_modulus=5e7, restitution=0.5)
    if case == "wall":
        # a PSE overlapping the floor by half its size: z extent 2 + 3 mm, geometric centre 0.5 mm above the plane,
        # so 2.5 mm below it
        sim.add_particle(PSE, (0, 0, 0.0), material=mat)
        sim.add_wall((0, 0, 0.0), (0, 0, 1))
        z = sim.geometric_centres[0, 2]
        sim2 = dem.Simulation(dt=2e-6, contact_model=model, gravity=(0, 0, -9.81))
        sim2.add_particle(PSE, (0, 0, 0.0005 - z), material=mat)
        sim2.add_wall((0, 0, 0), (0, 0, 1))
        return sim2
    sim.add_particle(0.002, (0, 0, 0.01), material=mat)
    sim.add_particle(0.002, (0, 0, 0.01), material=mat)
    sim.add_wall((0, 0, 0), (0, 0, 1))
    return sim


@pytest.mark.parametrize("case", ["wall", "spheres"])
def test_start_overlap_is_reported(case, caplog):
    sim = _overlapping(case)
    ov = sim.check_overlaps()
    assert ov["max_relative"] > 0.4
    assert ov["kind"] == ("plane" if case == "wall" else "particle")
    worst = ov["particle_wall" if case == "wall" else "particle_particle"]
    assert worst["max_relative"] == ov["max_relative"]
    if case == "wall":
        assert ov["particle_particle"] is None
        assert worst["max_overlap"] == pytest.approx(2.5e-3, rel=1e-6)
    else:
        assert worst["max_overlap"] == pytest.approx(4e-3, rel=1e-9)  # two 2 mm spheres at one point
    with caplog.at_level(logging.WARNING, logger="dem.simulation"):
        sim.run(1)
    msgs = [r.getMessage() for r in caplog.records if "start state overlaps" in r.getMessage()]
    assert len(msgs) == 1
    assert ("plane 0" if case == "wall" else "particle 1") in msgs[0] and "particle 0" in msgs[0]
    assert sim.start_report["overlaps"]["max_relative"] == ov["max_relative"]


@pytest.mark.parametrize("model", ["linear", "hertz_mindlin"])
@pytest.mark.parametrize("case", ["wall", "spheres"])
def test_relax_overlaps_then_the_run_is_calm(case, model, caplog):
    blown = _overlapping(case, model)
    blown.run(2000)
    e_blown = blown.energies()
    k_blown = e_blown["kinetic_translational"] + e_blown["kinetic_rotational"]
    sim = _overlapping(case, model)
    out = sim.relax_overlaps(max_steps=500, tol=1e-3)
    assert out["converged"] and out["final"]["max_relative"] <= 1e-3 and out["iterations"] > 1
    assert np.all(sim.velocities == 0.0) and np.all(sim.angular_velocities == 0.0)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="dem.simulation"):
        sim.run(2000)
    assert not [r for r in caplog.records if "start state overlaps" in r.getMessage()]
    e = sim.energies()
    m = float(sim.masses.sum())
    # bounded: no more than the work of gravity over 2000 steps of free fall plus the residual overlaps' energy
    kin = e["kinetic_translational"] + e["kinetic_rotational"]
    assert kin < 1e-3 * k_blown
    assert kin < m * 9.81 * 1e-3


def test_relax_overlaps_rejects_bad_arguments():
    sim = _overlapping("spheres")
    for kw in ({"max_steps": 0}, {"tol": 0.0}, {"max_move": float("nan")}, {"max_steps": True}):
        with pytest.raises(ValueError):
            sim.relax_overlaps(**kw)
