"""The ``dem`` command line (:mod:`dem.cli`) and its output rule: ``dem run`` never writes over its scene, refuses
existing outputs and an unstable step unless forced; ``dem demo pack`` never writes over its library."""
import json

import numpy as np
import pytest

from dem import cli as dem_cli


PSE = np.array([3e-3, 2e-3, 4e-3, 2.5e-3, 2e-3, 3e-3, 0.7, 1.3])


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
