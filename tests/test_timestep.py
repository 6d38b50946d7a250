"""The critical time step (:mod:`dem.timestep`, the laws' ``critical_step`` hooks in :mod:`dem._critical`): a
step above it is refused unless allowed, the estimate is conservative and quiet for small steps, and the rotational
mobility it samples matches a dense sampling."""
import logging

import numpy as np
import pytest

import dem
from dem.demo import paper_shapes
from morpho.geometry import support
from morpho.transforms import quaternion_to_matrix, random_quaternions


PSE = np.array([3e-3, 2e-3, 4e-3, 2.5e-3, 2e-3, 3e-3, 0.7, 1.3])
SPHERE = np.array([2e-3] * 6 + [1.0, 1.0])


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


def test_point_mobility_matches_dense_sampling():
    """The rotational mobility of the time-step estimate (326 sampled normals) is within 5% of a dense sampling
    (2000 random normals) in any force direction and within 15% along the normal (it peaks sharply at edges);
    along the normal it is smaller. (A 15% lower mobility raises the time-step estimate by under 8%.)"""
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
