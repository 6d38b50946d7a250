"""The measured cell-servo gain of the periodic triaxial (:func:`dem.geomech.boundaries.cell_retune`): a gain
above ``1 / (M dt)`` (M the specimen's affine stiffness) makes the proportional servo oscillate with a period of two steps at its strain-rate cap; the cell
stays where it is on average, the stresses stall off the goal and the unbalanced force rises. The measured gain
(``TriaxialConfig.cell_gain = "measured"``, default) keeps ``gain M dt`` at ``CELL_GAIN_PRODUCT``
(dem/geomech/boundaries.py)."""
import os

import numpy as np
import pytest

from dem.geomech.boundaries import CELL_GAIN_PRODUCT, CellBoundary, cell_affine_modulus
from dem.geomech.config import TriaxialConfig
from dem.geomech.logs import read_log
from dem.geomech.records import differences
from dem.geomech.specimen import load_specimen
from dem.geomech.triaxial import run_triaxial

from test_triaxial import FAST, _spheres, same_run


def _cfg(**kw):
    base = dict(FAST, strain=0.002, consolidation_max_steps=8000, allow_unconsolidated=True)
    base.update(kw)
    return TriaxialConfig(n=80, boundary="periodic", friction_consolidation=0.3, **base)


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    p = tmp_path_factory.mktemp("lib") / "spheres80.json"
    _spheres(80).save(p)
    return str(p)


@pytest.fixture(scope="module")
def stiff_run(lib, tmp_path_factory):
    """servo_gain_factor 3: six times the default gain, above the oscillation bound of this specimen (factor 2 was
    above it while a cell-servo step evaluated the contacts twice, which gave the tangential springs two increments
    per step and the specimen a larger tangent modulus; with one evaluation per step factor 2 converges)."""
    out = tmp_path_factory.mktemp("peri") / "measured"
    return run_triaxial(lib, out, _cfg(servo_gain_factor=3.0)), str(out)


def test_fixed_gain_above_the_bound_stalls(lib, tmp_path):
    """The failure as reported: stresses stalled several percent off the goal, high unbalanced force, the cell
    oscillating about a fixed size (its lengths change by less than the servo's per-step cap between rows)."""
    s = run_triaxial(lib, tmp_path / "fixed", _cfg(servo_gain_factor=3.0, cell_gain="fixed"))
    c = s["stages"]["consolidation"]
    assert c["stop_reason"] == "max_steps"
    err = [abs(v / 1e5 - 1) for v in c["stresses"].values()]
    assert max(err) > 0.03 and c["unbalanced_force"] > 0.01
    log = read_log(os.path.join(tmp_path, "fixed", "log.csv"))
    cons = log["stage"] == "consolidation"
    lx = log["lx"][cons][-20:]
    # (20 rows at the servo's rate cap of 1/s would change ln lx by 20 x 100 dt = 1.0: it is 20 times less)
    assert np.ptp(np.log(lx)) < 0.05 * 20 * 100 * FAST["dt"]


def test_measured_gain_consolidates(stiff_run):
    s, out = stiff_run
    c = s["stages"]["consolidation"]
    assert c["converged"] and c["stop_reason"] == "converged"
    assert all(abs(v / 1e5 - 1) <= 0.01 for v in c["stresses"].values())
    # the gain the servo ended with: at most CELL_GAIN_PRODUCT / (M dt) of the consolidated specimen
    sim = load_specimen(os.path.join(out, "specimen.npz"))
    sim.run(1)
    m = cell_affine_modulus(sim, s["kn"], s["kt"])
    assert m > 0
    cfg = _cfg(servo_gain_factor=3.0)
    g_default = CellBoundary.gain(TriaxialConfig(**dict(cfg.to_dict(), dt=s["dt"])), s["kn"], 2 * s["r_mean"])
    assert CELL_GAIN_PRODUCT / (m * s["dt"]) < g_default      # the default would have been above the cap


def test_measured_gain_resumes_bit_identical(lib, stiff_run, tmp_path):
    _, ref = stiff_run

    class Stop(Exception):
        pass
    seen = []

    def progress(ev):
        if ev["stage"] == "consolidation":
            seen.append(ev["step"])
            if len(seen) == 12:        # past the consolidation's first checkpoints (every 700 steps)
                raise Stop
    out = str(tmp_path / "resumed")
    with pytest.raises(Stop):
        run_triaxial(lib, out, _cfg(servo_gain_factor=3.0), progress=progress)
    run_triaxial(lib, out, _cfg(servo_gain_factor=3.0))
    same_run(ref, out)


def test_old_periodic_record_keeps_the_fixed_gain():
    rec = {"config": _cfg().to_dict(), "grains": "g"}
    old = {"config": {k: v for k, v in _cfg(cell_gain="fixed").to_dict().items() if k != "cell_gain"},
           "grains": "g"}
    assert differences(dict(rec, config=dict(rec["config"], cell_gain="fixed")), old) == []
    assert differences(rec, old) == ["cell_gain"]
    with pytest.raises(ValueError, match="cell_gain"):
        TriaxialConfig(cell_gain="adaptive")
