"""Issue 13, DEM side: coincident centres (item 4), energy-consistent Hertz on PSEs (5), the critical time step (6),
the start-state overlap check and relaxation (7) and the ``dem`` CLI overwrite rule (8)."""
import json
import logging

import numpy as np
import pytest

import dem
from dem import _contact_ref as ref
from dem import cli as dem_cli
from dem.contact import detect_pairs

PSE = np.array([3e-3, 2e-3, 4e-3, 2.5e-3, 2e-3, 3e-3, 0.7, 1.3])
SPHERE = np.array([2e-3] * 6 + [1.0, 1.0])
Q0 = np.array([1.0, 0.0, 0.0, 0.0])
Q1 = np.array([0.9, 0.3, -0.2, 0.25]) / np.linalg.norm([0.9, 0.3, -0.2, 0.25])
# (identical PSEs at one pose with the identity orientation are the case that had no contact: GJK's first two
# support points are exactly opposite)
PAIRS = {"pse-pse": (PSE, PSE, Q0, Q0), "pse-pse-rotated": (PSE, PSE, Q1, Q1), "pse-sphere": (PSE, SPHERE, Q1, Q0), "sphere-pse": (SPHERE, PSE, Q0, Q1),
         "sphere-sphere": (SPHERE, SPHERE, Q0, Q0)}
OFFSETS = [0.0, 1e-300, 1e-15 * 4e-3, 1e-9]


# ----------------------------------------------------------------------------------------------- item 4
@pytest.mark.parametrize("offset", OFFSETS)
@pytest.mark.parametrize("name", sorted(PAIRS))
def test_coincident_centres_get_a_contact(name, offset):
    sa, sb, qa, qb = PAIRS[name]
    pa = np.array([0.1, -0.2, 0.3])
    pb = pa + np.array([offset, 0.0, 0.0])
    c = detect_pairs(sa, pa, qa, sb, pb, qb)
    assert c.overlap[0] > 0.0
    n = c.normal[0]
    assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-12)
    # the depth is the true penetration along the normal, h_A(n) + h_B(-n) - n.(pb - pa), and (coincident
    # centres) the smallest over all directions: the brute-force minimum
    from morpho.geometry import support
    from morpho.transforms import quaternion_to_matrix
    ra, rb = quaternion_to_matrix(qa), quaternion_to_matrix(qb)
    ha = float(n @ (ra @ support((ra.T @ n)[None], sa[:6], sa[6], sa[7])[0]))
    hb = float(-n @ (rb @ support((rb.T @ -n)[None], sb[:6], sb[6], sb[7])[0]))
    assert c.overlap[0] == pytest.approx(ha + hb - n @ (pb - pa), rel=1e-9)
    brute, _ = ref.penetration_bruteforce(sa, pa, qa, sb, pb, qb, n_dirs=2000)
    assert c.overlap[0] == pytest.approx(brute, rel=2e-3)
    # the NumPy reference finds the same contact
    r = ref.contact_pair(sa, pa, qa, sb, pb, qb)
    assert r["overlap"] == pytest.approx(c.overlap[0], rel=1e-6)
    assert abs(float(r["normal"] @ n)) > 1.0 - 1e-6


def test_exactly_coincident_normal_is_deterministic():
    """Exact coincidence: spheres separate along +x (fixed axis); PSEs along the direction of the smallest
    combined extent h_A(c) + h_A(-c) (the width), the same at every call."""
    c = detect_pairs(SPHERE, (0, 0, 0), Q0, SPHERE, (0, 0, 0), Q0)
    assert np.array_equal(c.normal[0], [1.0, 0.0, 0.0]) and c.overlap[0] == pytest.approx(4e-3)
    box = np.array([3e-3, 3e-3, 5e-3, 5e-3, 1e-3, 1e-3, 1.0, 1.0])  # thinnest along z: width 2 mm
    runs = [detect_pairs(box, (0, 0, 0), Q0, box, (0, 0, 0), Q0) for _ in range(3)]
    for r in runs:
        assert abs(r.normal[0, 2]) == pytest.approx(1.0, abs=1e-9)
        assert r.overlap[0] == pytest.approx(2e-3, rel=1e-9)
        assert np.array_equal(r.normal, runs[0].normal)


@pytest.mark.parametrize("name", ["pse-pse", "pse-pse-rotated", "pse-sphere", "sphere-sphere"])
def test_coincident_pair_separates_in_the_engine(name):
    sa, sb, qa, qb = PAIRS[name]
    sim = dem.Simulation(dt=2e-6, gravity=(0, 0, 0))
    mat = dem.Material(density=2650.0, kn=1e3, restitution=0.5)
    sim.add_particle(sa, (0, 0, 0), qa, material=mat)
    sim.add_particle(sb, (0, 0, 0), qb, material=mat)
    # the two mass centres coincide; place the geometric centres at one point too
    xg = sim.geometric_centres
    sim2 = dem.Simulation(dt=2e-6, gravity=(0, 0, 0))
    sim2.add_particle(sa, -xg[0], qa, material=mat)
    sim2.add_particle(sb, -xg[1], qb, material=mat)
    for s in (sim, sim2):
        c = s.contacts()
        assert len(c["i"]) == 1 and c["overlap"][0] > 0.0
        assert np.linalg.norm(s.forces[0]) > 0.0
        s.run(3000)
        d0 = np.linalg.norm(s.positions[1] - s.positions[0])
        s.run(3000)
        assert np.linalg.norm(s.positions[1] - s.positions[0]) > d0
        assert len(s.contacts()["i"]) == 0


# ----------------------------------------------------------------------------------------------- item 5
def _collision(eps, model="hertz_mindlin", seed=1, dt=2e-7, checkpoint=None):
    from morpho.transforms import random_quaternions
    rng = np.random.default_rng(seed)
    sim = dem.Simulation(dt=dt, gravity=(0, 0, 0), contact_model=model)
    mat = dem.Material(density=2650.0, youngs_modulus=5e7, poisson_ratio=0.25, kn=2e4, restitution=1.0)
    q = random_quaternions(2, seed=seed)
    sim.add_particle(np.r_[rng.uniform(2e-3, 4e-3, 6), eps, eps], (0, 0, 0), q[0], velocity=(0.5, 0.05, 0),
                     angular_velocity=(3, -5, 10), material=mat)
    sim.add_particle(np.r_[rng.uniform(2e-3, 4e-3, 6), eps, eps], (0.012, 0.001, 0.0005), q[1],
                     velocity=(-0.5, 0, 0.02), angular_velocity=(-8, 2, 0), material=mat)
    return sim


def _run_collision(sim, radii=None):
    e0 = sim.energies()["total"]
    touched = False
    for _ in range(2000):
        sim.run(100)
        c = sim.contacts()
        if len(c["i"]):
            touched = True
            if radii is not None:
                radii.extend(c["curvature_radius"].tolist())
        elif touched:
            break
    assert touched
    return (sim.energies()["total"] - e0) / e0


@pytest.mark.parametrize("eps", [0.1, 0.5, 1.0, 1.5, 1.9, 1.95])
def test_hertz_pse_collision_conserves_energy(eps):
    """Frictionless, e = 1: kinetic + elastic energy after the collision equals that before, to below 0.1%
    (before the fix: +2.6% at eps 0.5, +48% at eps 1.9 for this pair)."""
    radii = []
    err = _run_collision(_collision(eps), radii)
    assert abs(err) < 1e-3
    # the radius is frozen for the whole contact
    assert len(radii) > 3 and np.all(np.array(radii) == radii[0]) and radii[0] > 0.0


def test_hertz_frozen_radius_survives_rebuild_and_checkpoint(tmp_path):
    a = _collision(1.5)
    while not len(a.contacts()["i"]):
        a.run(200)
    a.run(300)
    r0 = a.contacts()["curvature_radius"][0]
    path = tmp_path / "mid_contact.npz"
    a.save_checkpoint(path)
    b = dem.Simulation.load_checkpoint(path)
    assert b.contacts()["curvature_radius"][0] == r0
    a._ensure_engine().request_rebuild()
    a.run(1)
    b.run(1)
    assert a.contacts()["curvature_radius"][0] == r0
    a.run(3000)
    b.run(3000)
    for k in ("positions", "velocities", "quaternions", "angular_velocities"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert a.energies() == b.energies()


def test_hertz_sphere_radius_is_exact():
    sim = dem.Simulation(dt=1e-7, gravity=(0, 0, 0), contact_model="hertz_mindlin")
    mat = dem.Material(density=2650.0, youngs_modulus=5e7, restitution=1.0)
    sim.add_particle(0.003, (0, 0, 0), material=mat)
    sim.add_particle(0.002, (0.00499, 0, 0), material=mat)
    assert sim.contacts()["curvature_radius"][0] == pytest.approx(0.003 * 0.002 / 0.005, rel=1e-15)


# ----------------------------------------------------------------------------------------------- item 6
GLASS = dem.Material(density=2500.0, youngs_modulus=5e7, poisson_ratio=0.25, restitution=1.0, kn=1e4,
                     name="glass")


def _sphere_on_plane(dt, model="hertz_mindlin", allow=False, h=0.01):
    sim = dem.Simulation(dt=dt, contact_model=model, allow_unstable_dt=allow)
    sim.add_particle(0.005, (0, 0, 0.005 + h), material=GLASS)
    sim.add_wall((0, 0, 0), (0, 0, 1))
    return sim


def test_issue_hertz_scene_with_huge_dt_is_refused():
    sim = _sphere_on_plane(1e-2)
    with pytest.raises(ValueError, match="critical time step"):
        sim.run(10)
    est = sim.critical_time_step()
    assert est["margin"] == pytest.approx(1e-2 / est["dt_critical"]) and est["margin"] > 10
    forced = _sphere_on_plane(1e-2, allow=True)
    forced.run(5)
    assert forced.step == 5


@pytest.mark.parametrize("model", ["hertz_mindlin", "linear"])
def test_critical_step_estimate_is_conservative(model, caplog):
    """0.6 x the estimate is stable (the bounce keeps its speed) and warned about; three times it blows up."""
    dtc = _sphere_on_plane(1e-6, model).critical_time_step()["dt_critical"]
    v0 = np.sqrt(2 * 9.81 * 0.01)
    with caplog.at_level(logging.WARNING, logger="dem.simulation"):
        ok = _sphere_on_plane(0.6 * dtc, model)
        ok.run(int(0.15 / (0.6 * dtc)))
    assert any("critical time step" in r.getMessage() for r in caplog.records)  # 0.6 > 0.5: warned
    assert np.abs(ok.velocities).max() < 1.2 * v0
    bad = _sphere_on_plane(3.0 * dtc, model, allow=True)
    vmax = 0.0
    for _ in range(20):
        bad.run(max(1, int(0.15 / (3.0 * dtc)) // 20))
        vmax = max(vmax, float(np.abs(bad.velocities).max()))
    assert not vmax < 2.0 * v0


def test_small_dt_does_not_warn(caplog):
    with caplog.at_level(logging.WARNING, logger="dem.simulation"):
        sim = _sphere_on_plane(1e-6)
        sim.run(10)
    assert not [r for r in caplog.records if "critical" in r.getMessage()]
    assert sim.start_report["time_step"]["margin"] < dem.Simulation.DT_WARN_FRACTION


# ----------------------------------------------------------------------------------------------- item 7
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


# ----------------------------------------------------------------------------------------------- item 8 (dem)
SCENE = """
[simulation]
dt = {dt}
steps = 20
contact_model = "hertz_mindlin"
[materials.glass]
density = 2500
youngs_modulus = 5e7
poisson_ratio = 0.25
[[walls]]
type = "plane"
point = [0, 0, 0]
normal = [0, 0, 1]
[[particles]]
radius = 0.005
position = [0, 0, 0.015]
material = "glass"
[output]
dir = "out"
energy_every = 10
"""


def _scene(tmp_path, dt=1e-6):
    p = tmp_path / "scene.toml"
    p.write_text(SCENE.format(dt=dt))
    return p


def test_dem_run_refuses_to_overwrite_its_scene(tmp_path, capsys):
    p = _scene(tmp_path)
    before = p.read_text()
    assert dem_cli.main(["run", str(p), "--out", str(p), "-q"]) == 2
    assert dem_cli.main(["run", str(p), "--out", str(p), "-q", "--force"]) == 2
    assert "input" in capsys.readouterr().err
    assert p.read_text() == before
    # a scene inside the output folder where an output goes
    q = tmp_path / "o2" / "energies.csv"
    q.parent.mkdir()
    q.write_text(SCENE.format(dt=1e-6))
    assert dem_cli.main(["run", str(q), "--out", str(q.parent), "-q", "--force"]) == 2
    assert q.read_text() == SCENE.format(dt=1e-6)


def test_dem_run_refuses_existing_outputs_without_force(tmp_path, capsys):
    p = _scene(tmp_path)
    assert dem_cli.main(["run", str(p), "-q"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["stability_margin"] == pytest.approx(1e-6 / summary["dt_critical"])
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["stability_margin"] == \
        summary["stability_margin"]
    mtime = (tmp_path / "out" / "final.npz").stat().st_mtime_ns
    assert dem_cli.main(["run", str(p), "-q"]) == 2
    assert "--force" in capsys.readouterr().err
    assert (tmp_path / "out" / "final.npz").stat().st_mtime_ns == mtime
    assert dem_cli.main(["run", str(p), "-q", "--force"]) == 0


def test_dem_run_refuses_an_unstable_dt_unless_forced(tmp_path, capsys):
    p = _scene(tmp_path, dt=1e-2)
    assert dem_cli.main(["run", str(p), "-q"]) == 2
    assert "critical time step" in capsys.readouterr().err
    assert dem_cli.main(["run", str(p), "-q", "--force-dt", "--force"]) == 0
    assert json.loads(capsys.readouterr().out)["stability_margin"] > 10


def test_dem_demo_pack_refuses_to_overwrite_its_library(tmp_path, capsys):
    lib = tmp_path / "rows.npy"
    np.save(lib, np.tile(PSE * 10, (4, 1)))
    before = lib.read_bytes()
    assert dem_cli.main(["demo", "pack", "--library", str(lib), "--out", str(lib), "-q"]) == 2
    assert lib.read_bytes() == before
    (tmp_path / "pk").mkdir()
    (tmp_path / "pk" / "summary.json").write_text("{}")
    assert dem_cli.main(["demo", "pack", "--library", str(lib), "--out", str(tmp_path / "pk"), "-q"]) == 2
    assert "--force" in capsys.readouterr().err
    assert (tmp_path / "pk" / "summary.json").read_text() == "{}"


def test_point_mobility_matches_dense_sampling():
    """The rotational mobility of the time-step estimate (326 sampled normals) is within 5% of a dense sampling
    (2000 random normals) in any force direction and within 15% along the normal (it peaks sharply at edges);
    along the normal it is smaller. (A 15% lower mobility raises the time-step estimate by under 8%.)"""
    from morpho.geometry import support
    from morpho.transforms import quaternion_to_matrix, random_quaternions
    from dem.demo import paper_shapes
    sim = dem.Simulation(dt=1e-6, gravity=(0, 0, 0))
    rows = np.vstack([paper_shapes(6, seed=3), PSE, SPHERE])
    sim.add_particles(rows, np.arange(len(rows))[:, None] * np.array([1.0, 0, 0]),
                      random_quaternions(len(rows), seed=4))
    sim._ensure_engine()
    p = sim._p
    est = dem.Simulation._point_mobility(p)
    est_n = dem.Simulation._point_mobility(p, normal_only=True)
    dirs = np.random.default_rng(0).normal(size=(2000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    for k, row in enumerate(rows[:-1]):
        R = quaternion_to_matrix(np.r_[p["qrt"][k][0], -p["qrt"][k][1:]])
        x = (support(dirs @ R.T, row[:6], row[6], row[7]) - p["centroid"][k]) @ R
        z = np.zeros(len(x))
        cx = np.stack([np.stack([z, -x[:, 2], x[:, 1]], 1), np.stack([x[:, 2], z, -x[:, 0]], 1),
                       np.stack([-x[:, 1], x[:, 0], z], 1)], 1)
        dense = float(np.linalg.eigvalsh(np.einsum("nji,j,njk->nik", cx, 1.0 / p["I"][k], cx)).max())
        assert est[k] == pytest.approx(dense, rel=0.05)
        t = np.cross(x, dirs)
        dense_n = float(np.max(np.einsum("nk,k,nk->n", t, 1.0 / p["I"][k], t)))
        assert est_n[k] == pytest.approx(dense_n, rel=0.15) and est_n[k] <= est[k]
    # a sphere: r^2 / I = 2.5 / m
    assert est[-1] == pytest.approx(2.5 / p["m"][-1], rel=1e-12)
