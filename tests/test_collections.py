"""The State and its collections: sim.state owns the particles (sim.particles), the walls (sim.walls), the
materials, the compiled updaters' table and the engine; Simulation's older particle and wall members are
aliases of the collections' (the same trajectories bit for bit)."""
import hashlib

import numpy as np
import pytest

import dem
import dem.motions
import dem.state
import dem.walls
import dem.wallset
from dem.checkpoint import read_checkpoint, save_snapshot
from dem.particles import ParticleSet
from dem.simulation import restore
from dem.state import State
from dem.wallset import Wall, WallSet


def _digest(sim):
    h = hashlib.sha256()
    arr = sim.state.engine.arrays
    for k in ("x", "v", "L", "q", "F", "T", "wall_geo", "wall_F"):
        h.update(np.ascontiguousarray(arr[k]).tobytes())
    return h.hexdigest()


def _rows(k):
    rng = np.random.default_rng(k)
    return [0.004 * (1 + 0.3 * rng.random()), 0.0035, 0.003, 0.004, 0.0045, 0.003, 0.6 + rng.random(),
            0.5 + rng.random()]


def _build(api):
    """The same scene through the collections (``api="new"``) or through the older Simulation members."""
    sim = dem.Simulation(dt=2e-5)
    grains = dem.Material(density=2600.0, kn=2e4, restitution=0.5, friction=0.3, name="grains")
    walls = dem.Material.rigid(friction=0.2, name="walls")
    pos = [(0.012 * (k % 3) - 0.012, 0.012 * (k // 3 % 3) - 0.012, 0.01 + 0.012 * (k // 9)) for k in range(12)]
    verts, faces = dem.walls.box_mesh((-0.1, -0.1, -0.05), (0.1, 0.1, -0.04))
    if api == "new":
        sim.walls.add_box((-0.03, -0.03, 0.0), (0.03, 0.03, 0.2), material=walls, open_top=True)
        sim.walls.add_plane((0, 0, 0.15), (0, 0, -1), material=walls, area=0.0036)
        sim.walls.add_mesh((verts, faces), material=walls)
        sim.particles.add(_rows(0), pos[0], velocity=(0.0, 0.0, -0.1), material=grains)
        sim.particles.add_many(np.array([_rows(k) for k in range(1, 12)]), pos[1:], material=grains)
        sim.walls.set_motion(5, "velocity", velocity=(0.0, 0.0, -0.05))
        sim.walls.set_mesh_velocity(0, (0.0, 0.0, 0.01))
    else:
        sim.add_box((-0.03, -0.03, 0.0), (0.03, 0.03, 0.2), material=walls, open_top=True)
        sim.add_wall((0, 0, 0.15), (0, 0, -1), material=walls, area=0.0036)
        sim.add_mesh((verts, faces), material=walls)
        sim.add_particle(_rows(0), pos[0], velocity=(0.0, 0.0, -0.1), material=grains)
        sim.add_particles(np.array([_rows(k) for k in range(1, 12)]), pos[1:], material=grains)
        sim.set_wall_motion(5, "velocity", velocity=(0.0, 0.0, -0.05))
        sim.set_mesh_velocity(0, (0.0, 0.0, 0.01))
    return sim


def test_the_collections_and_the_aliases_give_the_same_run_bit_for_bit():
    a, b = _build("new"), _build("old")
    a.run(2000)
    b.run(2000)
    assert _digest(a) == _digest(b)
    for key in ("positions", "velocities", "angular_velocities", "angular_momenta", "quaternions",
                "principal_quaternions", "geometric_centres", "shapes", "masses", "principal_moments",
                "bounding_radii", "material_indices", "is_sphere", "forces", "torques"):
        np.testing.assert_array_equal(getattr(a.particles, key), getattr(b, key), err_msg=key)
    for new, old in (("points", "wall_points"), ("normals", "wall_normals"), ("forces", "wall_forces"),
                     ("mesh_forces", "mesh_forces")):
        np.testing.assert_array_equal(getattr(a.walls, new), getattr(b, old), err_msg=new)
    assert a.walls.n_planes == b.n_walls == 6 and len(a.particles) == b.n_particles == 12


def test_state_owns_the_collections_and_the_engine():
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    st = sim.state
    assert isinstance(st, State) and sim.state is st
    assert sim.particles is st.particles and isinstance(st.particles, ParticleSet)
    assert sim.walls is st.walls and isinstance(st.walls, WallSet)
    assert st.current_engine is None and not st.is_current
    sim.particles.add(0.01, (0, 0, 0), material=dem.Material(kn=1e4))
    assert len(sim.particles) == 1 and sim.particles.n_built == 0 and len(sim.particles.pending["x"]) == 1
    eng = st.engine
    assert st.current_engine is eng and st.is_current and sim.particles.n_built == 1
    assert st.build() is eng
    # a structural change invalidates the engine; the next access rebuilds it (time and step kept)
    sim.run(10)
    sim.particles.add(0.01, (0.05, 0, 0))
    assert not st.is_current and st.current_engine is eng
    assert sim.step == 10
    assert st.engine is not eng and st.is_current and sim.step == 10
    # the readers copy
    x = sim.particles.positions
    x[:] = 1.0
    assert not np.array_equal(sim.particles.positions, x)
    assert set(dem.state.PARTICLE_FIELDS) <= set(sim.particles.fields)


def test_materials_of_the_state():
    sim = dem.Simulation(dt=1e-5)
    m1 = dem.Material(kn=1e4, name="a")
    k = sim.state.add_material(m1)
    assert k == 0 and sim.materials == [m1]
    assert sim.state.add_material(dem.Material(kn=1e4, name="a")) == 0     # equal: the same entry
    w = sim.walls.add_plane((0, 0, 0), (0, 0, 1), material=dem.Material.rigid(name="floor"))
    assert sim.walls.plane(w).material_index == 1
    assert sim.walls.plane(w).material_index == sim.state.material_index(dem.Material.rigid(name="floor"), wall=True)
    with pytest.raises(TypeError, match="dem.Material"):
        sim.state.add_material("steel")


def test_skin_and_config():
    sim = dem.Simulation(dt=1e-5)
    sim.particles.add(0.01, (0, 0, 0), material=dem.Material(kn=1e4))
    sim.particles.add(0.02, (0.1, 0, 0))
    sim.state.build()
    assert sim.state.skin == sim.state.config()["skin"] == pytest.approx(0.3 * 0.015)
    fixed = dem.Simulation(dt=1e-5, skin=0.002)
    fixed.particles.add(0.01, (0, 0, 0), material=dem.Material(kn=1e4))
    assert fixed.state.skin == 0.002


def test_wall_set_reads_and_refuses():
    sim = dem.Simulation(dt=1e-5)
    box = sim.walls.add_box((0, 0, 0), (1, 2, 3))
    assert sim.walls.box_indices == [box] and sim.walls.boxes == [{"walls": box}]
    assert sim.walls.box_of(box[3]) == box and sim.walls.box_of(99) is None
    assert sim.walls.face_walls(box[4]) == box[:4]
    assert np.isnan(sim.walls.given_area(0)) and sim.walls.plane(4).area == pytest.approx(2.0)
    assert sim.walls.resolve(sim.walls.plane(2)) == ("plane", 2) and sim.walls.resolve(3) == ("plane", 3)
    other = dem.Simulation(dt=1e-5)
    other.walls.add_plane((0, 0, 0), (0, 0, 1))
    with pytest.raises(ValueError, match="another simulation"):
        other.walls.resolve(sim.walls.plane(0))
    with pytest.raises(TypeError, match="plane index"):
        sim.walls.resolve("floor")
    with pytest.raises(IndexError):
        sim.walls.resolve(6)
    np.testing.assert_array_equal(sim.walls.normals[0], [1, 0, 0])
    periodic = dem.Simulation(dt=1e-5, cell=dem.PeriodicCell((0, 0, 0), (1, 1, 1)))
    assert periodic.state.has_cell and not sim.state.has_cell
    with pytest.raises(ValueError, match="periodic cell"):
        periodic.walls.add_plane((0, 0, 0), (0, 0, 1))


def test_updater_table_values_reach_the_engine():
    sim = _build("new")
    servo = sim.add_updater(dem.WallServo(5, stress=100.0, gain=1e-4, max_velocity=0.1))
    sim.run(5)
    a, b = servo.rows
    table = sim.state.updater_table
    col = int(np.argmax(table["dpar"][a] == 1e-4))
    assert table["dpar"][a, col] == 1e-4
    sim.state.set_updater_value("dpar", slice(a, b), col, 2e-4)
    assert table["dpar"][a, col] == 2e-4
    assert sim.state.current_engine.arrays["upd_dpar"][a, col] == 2e-4
    assert sim.walls.driver(5) is servo and sim.walls.plane(5).mode == "driven"


def test_snapshot_files_and_restore(tmp_path):
    a = _build("new")
    a.run(500)
    path = tmp_path / "snap.npz"
    save_snapshot(path, a.state.snapshot())
    b = restore(read_checkpoint(path), source=str(path))
    c = dem.state.restore(read_checkpoint(path))          # the older name still works
    d = dem.Simulation.from_snapshot(read_checkpoint(path))
    for sim in (a, b, c, d):
        sim.run(300)
    assert _digest(a) == _digest(b) == _digest(c) == _digest(d)
    assert b.walls.box_indices == a.walls.box_indices and b.walls.mesh_ranges == a.walls.mesh_ranges


def test_walls_module_gathers_the_wall_modules():
    assert dem.walls.WallSet is dem.wallset.WallSet and dem.walls.Wall is Wall
    assert dem.walls.MOTION_MODES is dem.motions.MOTION_MODES
    assert dem.walls.pack_motion_params is dem.motions.pack_motion_params


class _Counter:
    def __init__(self, every):
        self.every = every
        self.steps = []

    def write(self, sim):
        self.steps.append(sim.step)


def test_an_operation_runs_once_per_step_across_runs():
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.particles.add(0.01, (0, 0, 0), material=dem.Material(kn=1e4))
    w = _Counter(5)
    sim.run(10, writers=[w])
    sim.run(10, writers=[w])
    # step 10 ends the first run and starts the second: recorded once
    assert w.steps == [0, 5, 10, 15, 20]
    assert sim.operations.last_fired(w) == 20
    assert sim.operations.last_fired(_Counter(5)) is None


def _resting_on(kind):
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.particles.add(0.01, (0.0, 0.0, 0.0099), material=dem.Material(kn=1e4))
    if kind == "plane":
        w = sim.walls.plane(sim.walls.add_plane((0, 0, 0), (0, 0, 1)))
    else:
        v = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
        w = sim.walls.mesh(sim.walls.add_mesh((v, [[0, 1, 2], [0, 2, 3]])))
    return sim, w


@pytest.mark.parametrize("kind", ["plane", "mesh"])
def test_move_a_wall(kind):
    sim, w = _resting_on(kind)
    sim.run(1)
    assert sim.contacts()["overlap"][0] == pytest.approx(1e-4, rel=1e-3)
    w.move((0.0, 0.0, 2e-4))
    # the overlap grows by the displacement at once, the next step pushes the grain harder
    assert sim.contacts()["overlap"][0] == pytest.approx(3e-4, rel=1e-3)
    sim.run(1)
    assert w.force[2] < 0 and sim.particles.forces[0, 2] == pytest.approx(-w.force[2])
    if kind == "plane":
        np.testing.assert_allclose(sim.walls.points[0], [0, 0, 2e-4])
    else:
        np.testing.assert_allclose(sim.state.wall_table["wall_geo"][:, 2], 2e-4)
    # kept through an engine rebuild
    sim.particles.add(0.01, (0.5, 0.0, 0.5))
    sim.run(1)
    geo = sim.state.wall_table["wall_geo"]
    np.testing.assert_allclose(geo[:, 2] if kind == "mesh" else geo[0, 2], 2e-4)
    assert w.mode == "fixed"
    with pytest.raises(ValueError, match="displacement"):
        w.move((0.0, np.nan, 0.0))


def test_move_before_the_first_build():
    sim, w = _resting_on("plane")
    w.move((0.0, 0.0, 2e-4))
    assert sim.contacts()["overlap"][0] == pytest.approx(3e-4, rel=1e-3)
