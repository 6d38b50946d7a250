"""scripts/triaxial_paper.py: a finished run leaves its record in the archive, --collect rebuilds the table and the
figures from it without running anything (the paper-size specimens run one shape per process or session)."""
import json
import os
import shutil
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))


def test_archive_then_collect(tmp_path, capsys):
    import triaxial_paper as tp

    work, arch = tmp_path / "work", tmp_path / "arch"
    common = ["--n", "40", "--strain", "0.01", "--dt", "auto", "--threads", "1", "--log-every", "100",
              "--work", str(work), "--archive", str(arch), "--quiet"]
    tp.main(common + ["--shapes", "sphere", "--out", str(tmp_path / "run")])
    name = "sphere_walls_n40_dtauto_rate0.01"
    for f in ("log.csv", "summary.json"):
        assert (arch / name / f).read_bytes() == (work / name / f).read_bytes()
    ran = json.loads((tmp_path / "run" / "triaxial_paper.json").read_text())
    # the work folder (checkpoints, specimen) is gone, as on another machine: the archive alone is enough
    shutil.rmtree(work)
    capsys.readouterr()
    tp.main(common + ["--collect", "--shapes", "sphere", "pse", "--out", str(tmp_path / "coll")])
    out = capsys.readouterr().out
    assert "pse: no finished run" in out
    got = json.loads((tmp_path / "coll" / "triaxial_paper.json").read_text())
    assert list(got["results"]) == ["sphere"]
    for key in ("peak_q_over_p", "final_q_over_p", "final_eps_v", "final_eps_z"):
        assert got["results"]["sphere"][key] == ran["results"]["sphere"][key]
    assert got["results"]["sphere"]["final_eps_z"] == pytest.approx(0.01, rel=1e-2)
    md = (tmp_path / "coll" / "triaxial_paper.md").read_text()
    assert "| spheres |" in md and "PSEs" not in md.split("|---|")[-1]
    for fig in ("fig24_stress_ratio", "fig25_volumetric", "fig26_fabric"):
        assert (tmp_path / "coll" / f"triaxial_{fig}.png").stat().st_size > 1000
    # nothing finished anywhere: a clear stop, not an empty table
    with pytest.raises(SystemExit, match="no finished run"):
        tp.main(common + ["--collect", "--shapes", "pse", "--out", str(tmp_path / "none")])


def test_expansion_packing_dt_follows_the_lightest_grain():
    """scripts/expansion_packing.py: the step is a quarter of the critical step of the whole specimen (its lightest
    grains set it), not of an arbitrary subset (the first 50 of 5000 gave a step 1.16x critical)."""
    import numpy as np
    from expansion_packing import shapes_of, stable_dt

    from dem.simulation import Simulation
    from dem.geomech.config import TriaxialConfig
    from dem.geomech.grains import specimen_materials

    rows = shapes_of("paper", 300, 0)
    order = np.argsort(rows[:, 0])[::-1]           # the smallest grains last: a prefix would miss them
    rows = rows[order]
    cfg = TriaxialConfig(n=300, friction_consolidation=0.2)
    grains, _, _, _ = specimen_materials(cfg, rows, 2650.0)
    sim = Simulation(dt=1e-9, gravity=(0, 0, 0), damping=cfg.damping)
    sim.add_particles(rows, np.arange(len(rows))[:, None] * np.array([10.0, 0, 0]), material=grains)
    whole = sim.critical_time_step()["dt_critical"]
    assert stable_dt(rows, cfg) == pytest.approx(0.25 * whole, rel=1e-9)
