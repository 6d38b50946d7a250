"""Walls: planes of any orientation, boxes, moving walls, triangle meshes (STL)."""

import numpy as np
import pytest

import dem
from dem.walls import box_mesh, box_planes, write_stl
from morpho.shape import PolySuperellipsoid


def _bounce(normal, e=0.5, wall="plane", tmp_path=None):
    n = np.asarray(normal, float)
    n /= np.linalg.norm(n)
    r = 0.01
    mat = dem.Material(density=2600, kn=1e5, restitution=e)
    sim = dem.Simulation(dt=2e-6, gravity=(0, 0, 0))
    t1 = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    # impact inside one facet (away from the shared diagonal edge)
    sim.add_particle(r, n * (r + 1e-4) + 0.02 * t1 - 0.005 * t2, velocity=-n * 1.0, material=mat)
    if wall == "plane":
        sim.add_wall((0, 0, 0), n, material=dem.Material.rigid())
    else:
        v = np.array([t1 + t2, -t1 + t2, -t1 - t2, t1 - t2]) * 0.05
        f = np.array([[0, 1, 2], [0, 2, 3]])
        if wall == "stl":
            path = tmp_path / "square.stl"
            write_stl(path, v, f)
            sim.add_mesh(str(path), material=dem.Material.rigid())
        else:
            sim.add_mesh((v, f), material=dem.Material.rigid())
    sim.run(3000)
    return sim, n


@pytest.mark.parametrize("normal", [(0, 0, 1), (1, 2, 3), (-0.3, 1, -0.2)])
def test_plane_of_any_orientation(normal):
    sim, n = _bounce(normal)
    v = sim.velocities[0]
    assert v @ n == pytest.approx(0.5, rel=0.01)
    assert np.linalg.norm(v - (v @ n) * n) < 1e-9


@pytest.mark.parametrize("kind", ["mesh", "stl"])
def test_triangle_mesh_matches_plane(kind, tmp_path):
    sim_p, n = _bounce((0.2, -0.4, 1.0))
    sim_m, _ = _bounce((0.2, -0.4, 1.0), wall=kind, tmp_path=tmp_path)
    np.testing.assert_allclose(sim_m.velocities[0], sim_p.velocities[0], rtol=1e-3, atol=1e-6)


def test_box_contains_grains_and_planes_helper():
    pts, nrm = box_planes((0, 0, 0), (1, 2, 3))
    assert np.allclose(np.abs(nrm).sum(axis=1), 1)
    rng = np.random.default_rng(0)
    sim = dem.Simulation(dt=2e-5, gravity=(0, 0, 0))
    shape = PolySuperellipsoid((0.03, 0.02, 0.02, 0.02, 0.015, 0.01), 0.5, 1.2)
    for k in range(10):
        sim.add_particle(shape, rng.uniform(0.06, 0.24, 3), velocity=rng.normal(0, 2, 3),
                         material=dem.Material(kn=1e5))
    sim.add_box((0, 0, 0), (0.3, 0.3, 0.3), material=dem.Material(kn=1e6))
    sim.run(20000)
    x = sim.positions
    assert np.all((x > 0) & (x < 0.3))
    assert sim.energies()["dissipated"] == 0.0


def test_moving_wall_pushes_sphere_and_does_work():
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particle(0.01, (0.05, 0, 0), material=dem.Material(density=2600, kn=1e5))
    w = sim.add_wall((0, 0, 0), (1, 0, 0), material=dem.Material.rigid(), velocity=(0.5, 0, 0))
    sim.run(20000)
    # elastic collision with a moving rigid wall: the sphere leaves at 2 v_wall
    assert sim.velocities[0, 0] == pytest.approx(1.0, rel=0.01)
    assert sim.wall_points[w, 0] == pytest.approx(0.5 * 0.2, rel=1e-9)
    e = sim.energies()
    assert e["wall_work"] == pytest.approx(e["kinetic_translational"], rel=0.01)
    assert e["total"] == pytest.approx(0.0, abs=1e-3 * e["kinetic_translational"])


def test_grains_in_open_mesh_box_settle(tmp_path):
    v, f = box_mesh((0, 0, 0), (0.2, 0.2, 0.4))
    sim = dem.Simulation(dt=2e-5, damping=0.3)
    rng = np.random.default_rng(1)
    for k in range(8):
        sim.add_particle(0.02, (0.05 + 0.1 * (k % 2), 0.05 + 0.1 * ((k // 2) % 2), 0.05 + 0.1 * (k // 4)),
                         velocity=rng.normal(0, 0.1, 3), material=dem.Material(kn=1e5, friction=0.3))
    m = sim.add_mesh((v, f), material=dem.Material(kn=1e6, friction=0.3))
    sim.run(40000)
    x = sim.positions
    assert np.all((x[:, :2] > 0) & (x[:, :2] < 0.2)) and np.all(x[:, 2] > 0.019)
    weight = sim.masses.sum() * 9.81
    assert sim.mesh_forces[m][2] == pytest.approx(-weight, rel=0.02)


def test_walls_and_meshes_added_after_the_engine_exists():
    """Adding a plane or a mesh after the simulation has run keeps the moved walls and adds the new ones (the
    engine rebuild used to overwrite the new rows with the old wall state)."""
    import trimesh

    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, -9.81))
    sim.add_particle(0.01, (0, 0, 0.05), material=dem.Material(kn=1e5))
    floor = sim.add_wall((0, 0, 0), (0, 0, 1), velocity=(0, 0, 0.1))
    sim.run(10)
    top = sim.add_wall((0, 0, 0.2), (0, 0, -1))
    assert len(sim.wall_points) == 2 and sim.wall_points[0][2] == pytest.approx(10 * 1e-5 * 0.1)
    box = trimesh.creation.box(extents=(1, 1, 0.01))
    box.apply_translation((0, 0, -0.1))
    mesh = sim.add_mesh(box)
    sim.run(10)
    p = sim.wall_points
    assert len(p) == 2 and top == 1 and floor == 0 and mesh == 0
    assert p[0][2] == pytest.approx(20 * 1e-5 * 0.1)      # the moving floor kept its displacement
    assert p[1][2] == pytest.approx(0.2)
    assert len(sim._engine.arrays["tri"]) == 12
