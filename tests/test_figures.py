"""Figures that show the grains: snapshots framed on the grains (dem/render.py, dem.demo.render_snapshot), ParaView
frames with per-grain fields and the contact forces as a second dataset (dem/writers.py), the triaxial specimen at
the start and end of shear, and ``dem demo pack`` refusing a non-positive step count."""
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import dem
from dem import cli, render
from dem.demo import pack_library, paper_shapes, render_snapshot
from dem.writers import VTPWriter, grain_meshes, read_contacts_vtp, read_vtp
from morpho.transforms import random_quaternions


def _coloured_bbox(path):
    """Fractions (rows, columns) of the picture spanned by its coloured (grain) pixels."""
    import matplotlib.image as mpimg
    im = mpimg.imread(path)[..., :3]
    m = (im.max(axis=2) - im.min(axis=2)) > 0.08       # grains are coloured; the box lines and the title are grey
    ys, xs = np.nonzero(m)
    return (ys.max() - ys.min() + 1) / m.shape[0], (xs.max() - xs.min() + 1) / m.shape[1]


def _settled_in_tall_box(n=27):
    """Grains in three layers at the bottom of a box six times taller than the bed (the demo's drop box)."""
    P = paper_shapes(n, seed=4) * np.r_[[0.01] * 6, 1.0, 1.0]
    g = np.array([[i, j, k] for k in range(3) for j in range(3) for i in range(3)])[:n]
    pos = (g + 0.5) * 0.0011
    sim = dem.Simulation(dt=1e-6)
    sim.add_particles(P, pos, random_quaternions(n, seed=5), material=dem.Material(kn=1e3))
    lo, hi = np.zeros(3), np.array([0.0033, 0.0033, 6 * 0.0033])
    sim.add_box(lo, hi, material=dem.Material(kn=1e3))
    return sim, lo, hi


def test_snapshot_is_framed_on_the_grains(tmp_path):
    sim, lo, hi = _settled_in_tall_box()
    path = tmp_path / "snap.png"
    info = render_snapshot(sim, path, lo, hi, title="settled")
    v, _, _ = grain_meshes(sim.shapes, sim.geometric_centres, sim.quaternions, 4)
    lim_lo, lim_hi = info["limits"]
    # every grain inside the axes limits, and the limits no larger than the grains' extent plus the margin
    assert np.all(v >= lim_lo) and np.all(v <= lim_hi)
    extent = v.max(axis=0) - v.min(axis=0)
    assert np.all((lim_hi - lim_lo) <= extent + 2 * 0.07 * extent.max())
    # the box is six times taller than the bed: the old frame (the whole box) left the grains in its bottom sixth
    assert lim_hi[2] < 0.5 * hi[2]
    rows, cols = _coloured_bbox(path)
    assert rows > 0.6 and cols > 0.6, (rows, cols)


def test_snapshot_of_a_tall_column_is_not_cropped(tmp_path):
    # grains spread over the whole height (the drop grid at step 0): the frame is the column, nothing cut off
    n = 24
    P = paper_shapes(n, seed=1) * np.r_[[0.01] * 6, 1.0, 1.0]
    c = np.column_stack([np.tile([0.0008, 0.0024], n // 2), np.full(n, 0.0016), np.linspace(0.001, 0.03, n)])
    path = tmp_path / "column.png"
    info = render.render_grains(P, c, random_quaternions(n, seed=2), path, box=((0, 0, 0), (0.0032, 0.0032, 0.032)))
    assert info["figsize"][1] > 2 * info["figsize"][0]          # a tall picture for a tall frame
    rows, cols = _coloured_bbox(path)
    # not cropped at the top or bottom; the picture is at most 3 times taller than wide, so a 10:1 column is narrow
    assert 0.6 < rows < 0.99 and cols > 0.15, (rows, cols)


def test_box_edges_are_clipped_to_the_frame():
    lo, hi = np.zeros(3), np.array([1.0, 1.0, 6.0])
    lim_lo, lim_hi = np.array([-0.05, -0.05, -0.05]), np.array([1.05, 1.05, 1.2])
    segs = render._box_segments(lo, hi, lim_lo, lim_hi)
    # the 4 floor edges and the 4 vertical edges (cut at the frame's top); the 4 top edges lie outside
    assert len(segs) == 8
    for a, b in segs:
        assert np.all(a >= lim_lo - 1e-12) and np.all(b <= lim_hi + 1e-12)
    assert sum(1 for a, b in segs if b[2] - a[2] > 0 and b[2] == pytest.approx(1.2)) == 4
    with pytest.raises(ValueError, match="margin"):
        render.frame_limits(lo, hi, margin=-1)


def _piled_scene(n=16):
    P = paper_shapes(n, seed=2)
    g = np.array([[i, j, k] for k in range(n // 4) for j in range(2) for i in range(2)]) * 0.105 + 0.055
    sim = dem.Simulation(dt=5e-5, damping=0.3)
    sim.add_particles(P, g[:n], random_quaternions(n, seed=3), material=dem.Material(kn=1e5, kt=7e4, friction=0.3))
    sim.add_box((0, 0, 0), (0.22, 0.22, 1.0), material=dem.Material(kn=1e6))
    return sim


def test_vtk_frames_have_grain_fields_and_contact_forces(tmp_path):
    sim = _piled_scene()
    w = VTPWriter(tmp_path, every=5000, resolution=3)
    sim.run(10000, writers=[w])
    assert len(w.files) == len(w.contact_files) == 3
    v, f, cell, _ = read_vtp(w.files[-1])
    g = cell["grain_id"]
    for name in ("velocity", "speed", "angular_velocity", "coordination_number"):
        assert name in cell and len(cell[name]) == len(f)
    first = np.array([np.flatnonzero(g == k)[0] for k in range(sim.n_particles)])
    np.testing.assert_allclose(cell["velocity"][first], sim.velocities, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(cell["angular_velocity"][first], sim.angular_velocities, rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(cell["coordination_number"][first], sim.coordination_numbers())
    # the second dataset: one segment per active contact of the engine, with its force
    c = sim.contacts()
    pts, lines, ccell = read_contacts_vtp(w.contact_files[-1])
    m = len(c["i"])
    assert m > 10 and np.sum(c["kind"] == 0) > 0 and np.sum(c["kind"] != 0) > 0
    assert lines.shape == (m, 2) and len(pts) == 2 * m
    np.testing.assert_array_equal(ccell["particle_i"], c["i"])
    np.testing.assert_array_equal(ccell["kind"], c["kind"])
    np.testing.assert_allclose(ccell["force"], c["force"], rtol=1e-6, atol=1e-9 * np.abs(c["force"]).max())
    np.testing.assert_allclose(ccell["force_magnitude"], np.linalg.norm(c["force"], axis=1), rtol=1e-6)
    # segments: from the mass centre of i to its partner's (pairs) or to the contact point (walls)
    x = sim.positions
    pair = c["kind"] == 0
    np.testing.assert_allclose(pts[0::2], x[c["i"]], atol=1e-6)
    np.testing.assert_allclose(pts[1::2][pair], x[c["j"][pair]], atol=1e-6)
    np.testing.assert_allclose(pts[1::2][~pair], c["point"][~pair], atol=1e-6)
    ds = ET.parse(tmp_path / "grains_contacts.pvd").getroot().findall("Collection/DataSet")
    assert [d.get("file") for d in ds] == [os.path.basename(p) for p in w.contact_files]


def test_pack_refuses_non_positive_steps(tmp_path, capsys):
    rows = np.tile([1e-3, 8e-4, 9e-4, 1e-3, 7e-4, 9e-4, 0.8, 1.2], (4, 1))
    for steps in (0, -1):
        with pytest.raises(ValueError, match="positive number of steps"):
            pack_library(rows, tmp_path / "p", n_steps=steps)
    lib = tmp_path / "rows.npy"
    np.save(lib, rows)
    for steps in ("0", "-1"):
        for what in (["pack", "--library", str(lib)], ["paper"]):
            assert cli.main(["demo", *what, "--steps", steps, "--out", str(tmp_path / "o"), "-q"]) == 2
            assert "--steps must be a positive number of steps" in capsys.readouterr().err
    assert not (tmp_path / "o").exists() and not (tmp_path / "p").exists()


@pytest.mark.parametrize("density", [0, 0.0, -2650.0, float("nan"), "2650"])
def test_pack_refuses_a_non_positive_density(tmp_path, density):
    """``density=0`` was read as "not given" and replaced by 2650 without a word."""
    rows = np.tile([1e-3, 8e-4, 9e-4, 1e-3, 7e-4, 9e-4, 0.8, 1.2], (4, 1))
    with pytest.raises(ValueError, match="density must be a positive number"):
        pack_library(rows, tmp_path / "p", n_steps=10, density=density)
    assert not (tmp_path / "p").exists()


# ------------------------------------------------------------------------------------------------ triaxial
FAST = dict(dt=5e-4, strain=0.002, strain_rate=0.02, log_every=100, checkpoint_every=700,
            expansion_growth_steps=300, expansion_relax_steps=200, consolidation_max_steps=30000)


@pytest.fixture(scope="module")
def sphere_lib(tmp_path_factory):
    from morpho.library import OTTAWA_20_30, GrainLibrary
    p = tmp_path_factory.mktemp("lib") / "spheres.json"
    GrainLibrary.from_distribution(30, seed=1, eps1=1.0, eps2=1.0, aspect_y=1.0, aspect_z=1.0, eccentricity=0.5,
                                   length_x=1.0, size=OTTAWA_20_30).save(p)
    return str(p)


def test_triaxial_writes_shear_start_and_end(sphere_lib, tmp_path, monkeypatch):
    from dem.triaxial import TriaxialConfig, run_triaxial
    cfg = TriaxialConfig(n=20, **FAST)
    out = tmp_path / "tri"
    calls = []
    orig = render.render_grains
    monkeypatch.setattr(render, "render_grains", lambda *a, **k: calls.append(orig(*a, **k)) or calls[-1])
    s = run_triaxial(sphere_lib, out, cfg)
    # the two pictures share one frame: both hold the specimen at the start of shear
    assert len(calls) == 2
    with np.load(out / "specimen.npz") as z:
        box_lo, box_hi = z["box_lo"], z["box_hi"]
    for info in calls:
        assert np.all(info["limits"][0] < box_lo) and np.all(info["limits"][1] > box_hi)
    for f in ("shear_start.png", "shear_end.png", "vtk/shear_start.vtp", "vtk/shear_start_contacts.vtp",
              "vtk/shear_end.vtp", "vtk/shear_end_contacts.vtp"):
        assert (out / f).stat().st_size > 0, f
    ds = ET.parse(out / "vtk" / "grains.pvd").getroot().findall("Collection/DataSet")
    assert [d.get("file") for d in ds] == ["shear_start.vtp", "shear_end.vtp"]
    assert float(ds[0].get("timestep")) < float(ds[1].get("timestep"))
    ds = ET.parse(out / "vtk" / "contacts.pvd").getroot().findall("Collection/DataSet")
    assert [d.get("file") for d in ds] == ["shear_start_contacts.vtp", "shear_end_contacts.vtp"]
    sim = s["simulation"]
    _, lines, ccell = read_contacts_vtp(out / "vtk" / "shear_end_contacts.vtp")
    c = sim.contacts()
    assert len(lines) == len(c["i"]) > 0 and np.sum(ccell["kind"] == 1) == np.sum(c["kind"] == 1)
    _, f, cell, _ = read_vtp(out / "vtk" / "shear_end.vtp")
    assert set(np.unique(cell["grain_id"])) == set(range(20))
    # the pictures only read the state: a run without them logs the same rows and ends in the same state
    monkeypatch.setattr(render, "triaxial_stage_snapshot", lambda *a, **k: None)
    out2 = tmp_path / "plain"
    s2 = run_triaxial(sphere_lib, out2, cfg)
    assert not (out2 / "shear_start.png").exists()
    assert (out / "log.csv").read_bytes() == (out2 / "log.csv").read_bytes()
    np.testing.assert_array_equal(s2["simulation"].positions, sim.positions)
    # a rerun of the finished run keeps its pictures
    monkeypatch.undo()
    run_triaxial(sphere_lib, out, cfg)
    assert (out / "shear_start.png").exists() and (out / "shear_end.png").exists()
