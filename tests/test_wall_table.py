"""The wall table from Python: motion modes, force, moment about a point, stress over the current area."""
import math

import numpy as np
import pytest

import dem
from dem import _engine
from dem.walls import MOTION_MODES, MPAR_WIDTH, Wall, box_mesh
from morpho.shape import PolySuperellipsoid


def test_motion_registry_matches_the_compiled_modes():
    assert {k: MOTION_MODES[k] for k in _engine.MOTION_IDS} == _engine.MOTION_IDS
    assert set(MOTION_MODES) >= set(_engine.MOTION_IDS)
    assert MPAR_WIDTH == _engine.WALL_MPAR_WIDTH


def test_modes_defaults_and_changes():
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particle(0.01, (0, 0, 0.05))
    still = sim.add_wall((0, 0, 0), (0, 0, 1))
    moving = sim.add_wall((0, 0, 0.2), (0, 0, -1), velocity=(0, 0, -0.1))
    m = sim.add_mesh(box_mesh((-1, -1, -1), (1, 1, -0.5)))
    walls = sim.walls
    assert len(walls) == 3 and walls[2] == walls.mesh(m) and walls[-1].kind == "mesh"
    assert [w.mode for w in walls] == ["fixed", "velocity", "fixed"]
    sim.run(10)
    assert sim.wall_points[still][2] == 0.0
    assert sim.wall_points[moving][2] == pytest.approx(0.2 - 10 * 1e-5 * 0.1, rel=1e-12)
    sim.set_wall_velocity(still, (0, 0, 0.5))
    assert walls.plane(still).mode == "velocity"
    np.testing.assert_array_equal(walls.plane(still).velocity, [0, 0, 0.5])
    sim.set_wall_motion(moving, "fixed")
    sim.set_wall_motion(walls.mesh(m), "velocity", velocity=(0.1, 0, 0))
    assert walls.mesh(m).mode == "velocity"
    tri0 = sim._engine.arrays["tri"].copy()
    sim.run(10)
    assert sim.wall_points[still][2] == pytest.approx(10 * 1e-5 * 0.5, rel=1e-12)
    assert sim.wall_points[moving][2] == pytest.approx(0.2 - 10 * 1e-5 * 0.1, rel=1e-12)
    # every facet of the mesh moved as one group
    d = sim._engine.arrays["tri"] - tri0
    np.testing.assert_allclose(d[:, 0::3], 10 * 1e-5 * 0.1, rtol=1e-6)
    np.testing.assert_array_equal(d[:, 1::3], 0.0)
    sim.set_mesh_velocity(m, (0, 0, 0))
    assert walls.mesh(m).mode == "velocity"


def test_bad_wall_motion_input():
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particle(0.01, (0, 0, 0.05))
    w = sim.add_wall((0, 0, 0), (0, 0, 1))
    m = sim.add_mesh(box_mesh((-1, -1, -1), (1, 1, -0.5)))
    with pytest.raises(ValueError, match="unknown wall motion mode"):
        sim.set_wall_motion(w, "wobble")
    with pytest.raises(TypeError, match="needs velocity"):
        sim.set_wall_motion(w, "velocity")
    with pytest.raises(TypeError, match="takes no velocity"):
        sim.set_wall_motion(w, "fixed", velocity=(1, 0, 0))
    with pytest.raises(ValueError, match="only planes"):
        sim.set_wall_motion(sim.walls.mesh(m), "driven")
    with pytest.raises(TypeError, match="plane index"):
        sim.set_wall_motion("floor", "fixed")
    with pytest.raises(IndexError):
        sim.set_wall_motion(5, "fixed")
    with pytest.raises(TypeError, match="unknown"):
        sim.set_wall_motion(w, "fixed", omega=3.0)
    with pytest.raises(ValueError, match="area"):
        sim.add_wall((0, 0, 1), (0, 0, -1), area=-1.0)
    with pytest.raises(IndexError):
        sim.walls[3]
    with pytest.raises(AttributeError):
        sim.walls.mesh(m).normal
    other = dem.Simulation(dt=1e-5)
    with pytest.raises(ValueError, match="another simulation"):
        other.set_wall_motion(Wall(sim.walls, "plane", 0), "fixed")


def _resting(wall="plane"):
    """A PSE at rest on a floor (plane or two-facet mesh), damped."""
    sim = dem.Simulation(dt=2e-5, gravity=(0, 0, -9.81), damping=0.5)
    shape = PolySuperellipsoid((0.012, 0.008, 0.01, 0.007, 0.009, 0.006), 0.7, 1.2)
    sim.add_particle(shape, (0.03, -0.02, 0.02), quaternion=(0.9, 0.1, 0.3, -0.2),
                     material=dem.Material(kn=1e5, friction=0.5))
    if wall == "plane":
        sim.add_wall((0, 0, 0), (0, 0, 1), material=dem.Material(kn=1e6, friction=0.5))
    else:
        v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.0]])
        sim.add_mesh((v, [[0, 1, 2], [0, 2, 3]]), material=dem.Material(kn=1e6, friction=0.5))
    sim.run(15000)
    return sim


@pytest.mark.parametrize("wall", ["plane", "mesh"])
def test_wall_moment_against_hand_computation(wall):
    sim = _resting(wall)
    w = sim.walls[0]
    c = sim.contacts()
    # by hand: the moment about a point of the forces the grain exerts at the contact points
    about = np.array([0.1, -0.3, 0.2])
    hand = np.sum(np.cross(c["point"] - about, c["force"]), axis=0)
    np.testing.assert_allclose(w.force, c["force"].sum(axis=0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(w.moment(about), hand, rtol=1e-9, atol=1e-12 * np.abs(hand).max())
    np.testing.assert_allclose(w.moment(), np.sum(np.cross(c["point"], c["force"]), axis=0), rtol=1e-9,
                               atol=1e-14)


def test_wall_moment_of_a_resting_sphere():
    sim = dem.Simulation(dt=2e-5, gravity=(0, 0, -9.81), damping=0.5)
    sim.add_particle(0.01, (0.03, -0.02, 0.0101), material=dem.Material(kn=1e5))
    sim.add_wall((0, 0, 0), (0, 0, 1), material=dem.Material(kn=1e6))
    sim.run(5000)
    w = sim.walls[0]
    weight = sim.masses[0] * 9.81
    np.testing.assert_allclose(w.force, [0, 0, -weight], rtol=1e-6, atol=1e-12)
    # the weight acts through the contact point (0.03, -0.02, 0): M about the origin = p x F
    np.testing.assert_allclose(w.moment(), [0.02 * weight, 0.03 * weight, 0.0], rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(w.moment(about=(0.03, -0.02, 0.0)), 0.0, atol=1e-9 * weight)
    np.testing.assert_allclose(w.moment(about=(0.0, 0.0, 5.0)), [0.02 * weight, 0.03 * weight, 0.0], rtol=1e-6)


def test_stress_of_box_faces_and_areas():
    rng = np.random.default_rng(3)
    sim = dem.Simulation(dt=2e-5, gravity=(0, 0, -9.81), damping=0.4)
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([0.08, 0.06, 0.2])
    box = sim.add_box(lo, hi, material=dem.Material(kn=1e6))
    free = sim.add_wall((0, 0, -1), (0, 0, 1))
    given = sim.add_wall((0, 0, -2), (0, 0, 1), area=0.5)
    pos = [(0.01 + 0.02 * i, 0.01 + 0.02 * j, 0.012 + 0.021 * k) for i in range(4) for j in range(3)
           for k in range(3)]
    sim.add_particles([0.0095] * len(pos), np.array(pos) + rng.uniform(-1e-4, 1e-4, (len(pos), 3)),
                      material=dem.Material(kn=1e5))
    sim.run(20000)
    walls = sim.walls
    floor = walls.plane(box[4])
    assert floor.area == pytest.approx(0.08 * 0.06, rel=1e-12)
    assert walls.plane(box[0]).area == pytest.approx(0.06 * 0.2, rel=1e-12)
    weight = sim.masses.sum() * 9.81
    assert floor.stress == pytest.approx(weight / (0.08 * 0.06), rel=0.01)
    assert walls.plane(box[5]).stress == 0.0
    assert math.isnan(walls.plane(free).area) and math.isnan(walls.plane(free).stress)
    assert walls.plane(given).area == 0.5 and walls.plane(given).stress == 0.0
    # the face areas follow the walls: move the x walls apart
    sim.set_wall_velocity(box[1], (0.1, 0, 0))
    sim.run(100)
    assert walls.plane(box[2]).area == pytest.approx((0.08 + 100 * 2e-5 * 0.1) * 0.2, rel=1e-9)
    assert floor.area == pytest.approx((0.08 + 100 * 2e-5 * 0.1) * 0.06, rel=1e-9)
    assert walls.boxes == [{"walls": box}]
    # an open box: the side faces have no height
    sim2 = dem.Simulation(dt=1e-5)
    ob = sim2.add_box(lo, hi, open_top=True)
    sim2.add_particle(0.01, (0.04, 0.03, 0.05))
    assert len(ob) == 5 and sim2.walls.boxes[0]["walls"][-1] == -1
    assert math.isnan(sim2.walls.plane(ob[0]).area)
    assert sim2.walls.plane(ob[4]).area == pytest.approx(0.08 * 0.06)


def test_mesh_stress_is_the_normal_load_over_the_facet_area():
    sim = _resting("mesh")
    w = sim.walls.mesh(0)
    assert w.area == pytest.approx(4.0, rel=1e-12)
    # both facets face +z: the normal load is the vertical force (about the grain's weight)
    assert w.stress == pytest.approx(-w.force[2] / 4.0, rel=1e-12)
    assert w.stress == pytest.approx(sim.masses[0] * 9.81 / 4.0, rel=0.01)


def test_modes_boxes_and_areas_survive_checkpoints(tmp_path):
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particle(0.01, (0.05, 0.05, 0.05))
    box = sim.add_box((0, 0, 0), (0.1, 0.1, 0.1))
    extra = sim.add_wall((0, 0, -1), (0, 0, 1), area=2.0, velocity=(0, 0, 0.01))
    sim.set_wall_motion(box[1], "driven", velocity=(-0.01, 0, 0))
    sim.run(20)
    sim.save_checkpoint(tmp_path / "c.npz")
    back = dem.Simulation.load_checkpoint(tmp_path / "c.npz")
    assert [w.mode for w in back.walls] == [w.mode for w in sim.walls]
    assert back.walls.plane(box[1]).mode == "driven"
    assert back.walls.boxes == sim.walls.boxes
    assert back.walls.plane(extra).area == 2.0
    np.testing.assert_array_equal(back.walls.plane(box[1]).velocity, [-0.01, 0, 0])
    sim.run(30)
    back.run(30)
    np.testing.assert_array_equal(back.wall_points, sim.wall_points)


def test_sine_motion_mode():
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particle(0.01, (0, 0, 0.05))
    w = sim.add_wall((0, 0, 0), (0, 0, 1))
    amp, omega, phase = 0.002, 2 * np.pi * 20.0, 0.3
    sim.set_wall_motion(w, "sine", direction=(0, 0, 2), amplitude=amp, omega=omega, phase=phase)
    assert sim.walls.plane(w).mode == "sine"
    for k in range(5):
        sim.run(700)
        # exact: the step velocity is the mean of A omega cos(omega t + phase) over the step
        assert sim.wall_points[w][2] == pytest.approx(amp * (np.sin(omega * sim.time + phase) - np.sin(phase)),
                                                      abs=1e-15)
    np.testing.assert_array_equal(sim.wall_points[w][:2], 0.0)
    with pytest.raises(TypeError, match="needs the parameter 'omega'"):
        sim.set_wall_motion(w, "sine", direction=(0, 0, 1), amplitude=amp, phase=0.0)
    with pytest.raises(ValueError, match="direction must be non-zero"):
        sim.set_wall_motion(w, "sine", direction=(0, 0, 0), amplitude=amp, omega=1.0, phase=0.0)
