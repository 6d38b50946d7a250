"""The YADE side of the triaxial side by side (scripts/triaxial_yade.py) and the dem side of the compare script on a
tiny sphere specimen: the YADE script runs, holds the confining stress, and its first loading stiffness and q/p
agree with ours."""
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import triaxial_yade_compare as tyc  # noqa: E402

N = 150
STRAIN = 0.015
CONFINING = 100e3


@pytest.fixture(scope="module")
def specimen(tmp_path_factory):
    path = tmp_path_factory.mktemp("triax_yade") / "specimen.npz"
    rec = tyc.make_sphere_specimen(str(path), n=N, seed=4, max_strain=STRAIN)
    return path, rec


@pytest.fixture(scope="module")
def dem_run(specimen, tmp_path_factory):
    path, _ = specimen
    spec = tyc.load_spec(path)
    gain, vmax = tyc.servo_defaults(spec)
    rows, info = tyc.run_dem(path, tmp_path_factory.mktemp("dem"), gain, vmax, log_every=40)
    return rows, info, (gain, vmax)


@pytest.fixture(scope="module")
def ours(specimen, dem_run, tmp_path_factory):
    """The dem side YADE is compared with: dem.triaxial (consolidate + shear) when it exists, else the plain run;
    and the hold check cadence YADE must use to match it."""
    if tyc._triaxial_module() is None:
        return dem_run[0], 200
    gain, vmax = dem_run[2]
    rows, info = tyc.run_dem_triaxial(specimen[0], tmp_path_factory.mktemp("dem_tri"), gain, vmax, log_every=40)
    assert info["hold"]["converged"]
    return rows, 40


def test_specimen_file_has_the_spec_fields(specimen):
    path, rec = specimen
    z = tyc.load_spec(path)
    for k in tyc.SPEC_KEYS:
        assert k in z, k
    assert z["positions"].shape == (N, 3) and z["quaternions"].shape == (N, 4) and z["shapes"].shape == (N, 8)
    assert np.all(z["shapes"][:, 2:] == z["radii"][:, None])
    # consolidated: inside the box, at the confining stress (the consolidation's own check)
    assert np.all(z["positions"] > z["box_lo"]) and np.all(z["positions"] < z["box_hi"])
    assert np.allclose(rec["boundary_stress"], CONFINING, rtol=0.01)
    assert float(z["kn_wall"]) == 2 * float(z["kn"])   # rigid walls: the harmonic mean of a grain and inf


def test_wall_material_gives_the_wall_stiffness():
    m = tyc.wall_material_for(1e4, 8e3, 1.5e4, 1.2e4, 0.0)
    # harmonic mean of the grain's and the wall's constants (dem.materials)
    assert math.isclose(2 * 1e4 * m.kn / (1e4 + m.kn), 1.5e4, rel_tol=1e-12)
    assert math.isclose(2 * 8e3 * m.kt / (8e3 + m.kt), 1.2e4, rel_tol=1e-12)
    assert math.isinf(tyc.wall_material_for(1e4, 1e4, 2e4, 2e4, 0.0).kn)
    with pytest.raises(ValueError, match="harmonic"):
        tyc.wall_material_for(1e4, 1e4, 3e4, 2e4, 0.0)


def test_dem_side_strain_history_and_lateral_servo(dem_run, specimen):
    rows, info, _ = dem_run
    z = tyc.load_spec(specimen[0])
    assert info["hold"]["converged"]
    shear = [r for r in rows if r["stage"] == "shear"]
    assert shear[0]["eps_z"] == 0.0 and shear[-1]["eps_z"] >= STRAIN
    # StrainRate: ln H follows the prescribed rate at every logged step (to rounding of the wall drift)
    rate = float(z["strain_rate"])
    for r in shear[1:]:
        k = r["step"] - shear[0]["step"]
        assert math.isclose(r["eps_z"], rate * k * float(z["dt"]), rel_tol=1e-9)
    # the lateral walls stay at the confining stress (servo) while the axial stress rises
    lat = np.array([[r["sxx"], r["syy"]] for r in shear[len(shear) // 4:]])
    assert np.max(np.abs(lat / CONFINING - 1.0)) < 0.03
    assert shear[-1]["szz"] > 1.3 * CONFINING


@pytest.mark.peers
@pytest.mark.slow
def test_yade_script_runs_holds_stress_and_matches_dem(specimen, dem_run, ours, tmp_path):
    if shutil.which("yade") is None:
        pytest.skip("yade is not installed (Debian package 'yade'): the YADE side cannot run")
    path, _ = specimen
    gain, vmax = dem_run[2]
    rows_d, check_every = ours
    rows_y, res = tyc.run_yade(path, tmp_path / "yade", gain, vmax, log_every=40, check_every=check_every,
                               timeout=600)
    assert (tmp_path / "yade" / "log.csv").exists()
    on_disk = json.load(open(tmp_path / "yade" / "result.json"))
    assert on_disk["n"] == N and on_disk["version"].startswith("20")
    assert res["hold"]["converged"]
    hold = [r for r in rows_y if r["stage"] == "hold"][-1]
    for k in ("sxx", "syy", "szz"):
        assert abs(hold[k] / CONFINING - 1.0) <= 0.01
    shear = [r for r in rows_y if r["stage"] == "shear"]
    assert shear[-1]["eps_z"] >= STRAIN
    lat = np.array([[r["sxx"], r["syy"]] for r in shear[len(shear) // 4:]])
    assert np.max(np.abs(lat / CONFINING - 1.0)) < 0.03
    # Love-Weber p of YADE's interactions (mass centre to contact point at walls) equals the boundary p in
    # quasi-static shear
    assert abs(shear[-1]["p_lw"] / shear[-1]["p"] - 1.0) < 0.02
    # the same specimen, law and servo: first loading stiffness and q/p agree with dem
    cmp_ = tyc.compare(rows_d, rows_y)
    assert math.isfinite(cmp_["dem"]["stiffness_q"]) and cmp_["dem"]["stiffness_q"] > 0
    assert abs(cmp_["relative_difference"]["stiffness_q"]) < 0.05
    assert abs(cmp_["relative_difference"]["peak_qp"]) < 0.05


def _synthetic_log(scale=1.0, ev_scale=1.0, n=801):
    """Shear rows with q/p = scale * tanh(eps / 0.01) * (1 - eps) and eps_v = -ev_scale * eps^2, p = 1e5."""
    eps = np.linspace(0.0, 0.4, n)
    p = np.full(n, 1e5)
    qp = scale * np.tanh(eps / 0.01) * (1.0 - eps)
    rows = [{"stage": "hold", "step": 0, "eps_z": 0.0, "eps_v": 0.0, "p": 1e5, "q": 0.0, "coordination": 5.0,
             "mean_normal_force": 0.05}]
    for k, e in enumerate(eps):
        rows.append({"stage": "shear", "step": k, "eps_z": e, "eps_v": -ev_scale * e * e, "p": p[k],
                     "q": qp[k] * p[k], "coordination": 4.0, "mean_normal_force": 0.08})
    return rows, eps, qp


def test_compare_and_ensemble_on_synthetic_logs():
    a, eps, qp = _synthetic_log()
    b, _, _ = _synthetic_log(scale=1.02, ev_scale=1.05)
    s = tyc.summary(a)
    assert s["peak_qp"] == pytest.approx(qp.max()) and s["eps_z_at_peak"] == pytest.approx(eps[np.argmax(qp)])
    assert s["end_qp"] == pytest.approx(np.mean(qp[eps >= (1 - 0.25) * eps.max()]))
    assert s["eps_v_end"] == pytest.approx(-0.16)
    # slope of q against eps_z to 0.1% strain: least squares of the logged points
    sel = eps <= 1e-3 + 1e-12
    assert np.count_nonzero(sel) == 3
    assert s["stiffness_q"] == pytest.approx(np.polyfit(eps[sel], qp[sel] * 1e5, 1)[0])
    assert math.isnan(tyc.summary(_synthetic_log(n=401)[0])["stiffness_q"])   # fewer than 3 points
    c = tyc.compare(a, b)
    assert c["relative_difference"]["peak_qp"] == pytest.approx(1 / 1.02 - 1)
    assert c["relative_difference"]["end_qp"] == pytest.approx(1 / 1.02 - 1)
    assert c["relative_difference"]["eps_v_end"] == pytest.approx((-0.16 + 0.168) / 0.168)
    assert c["relative_difference"]["eps_v_curve_max"] == pytest.approx(0.008 / 0.168, rel=1e-6)
    assert c["within_target"] == {"peak_qp": True, "end_qp": True, "eps_v": True}
    assert tyc.compare(a, _synthetic_log(scale=1.1)[0])["within_target"]["peak_qp"] is False
    e = tyc.ensemble([a, b], [b, b])
    q = e["quantities"]["peak_qp"]
    assert q["dem_mean"] == pytest.approx(0.5 * (qp.max() + 1.02 * qp.max()))
    assert q["yade_sd"] == pytest.approx(0.0, abs=1e-12) and q["dem_sd"] == pytest.approx(0.02 * qp.max() / 2 ** 0.5)
    assert q["relative_difference"] == pytest.approx((1.01 - 1.02) / 1.02)
    assert e["n_replicas"] == 2 and e["within_target"]["end_qp"]
