"""Cemented specimens in the triaxial pipeline (``TriaxialConfig.bonded``, ``dem triaxial --bonded --bond-strength
NORMAL SHEAR``; :func:`dem.geomech.stages.begin_shear`): the contacts are bonded at the start of the shear only
(the preparation is that of the uncemented specimen, row for row), the summary gives the bonds made, intact and
broken, and a bonded run without bond strengths is refused by name."""
import json
import os

import numpy as np
import pytest

from dem import cli
from dem.geomech.config import TriaxialConfig
from dem.geomech.grains import load_grains, specimen_materials
from dem.geomech.logs import BONDED_LOG_COLUMNS, LOG_COLUMNS, read_log
from dem.geomech.triaxial import run_triaxial

from test_triaxial import FAST, _spheres, same_run
from test_triaxial_creep_stop import _strip


def test_bonded_needs_bond_strengths(tmp_path, capsys):
    with pytest.raises(ValueError, match="bonded=True .* needs the grain material's bond strengths"):
        TriaxialConfig(bonded=True)
    with pytest.raises(ValueError, match="go together"):
        TriaxialConfig(bond_strength_normal=1e6)
    with pytest.raises(ValueError, match="bond_strength_shear must be > 0"):
        TriaxialConfig(bond_strength_normal=1e6, bond_strength_shear=-1.0)
    with pytest.raises(TypeError, match="bonded must be True or False"):
        TriaxialConfig(bonded="yes")
    lib = tmp_path / "lib.json"
    _spheres(12).save(lib)
    rc = cli.main(["triaxial", "--library", str(lib), "--n", "12", "--confining", "1e5", "--strain", "0.01",
                   "--out", str(tmp_path / "out"), "--bonded", "-q"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "needs the grain material's bond strengths" in err and "--bond-strength NORMAL SHEAR" in err
    assert not os.path.exists(tmp_path / "out")


def test_grain_material_carries_the_bond_strengths_only_when_given():
    rows, density = load_grains(_spheres(12), 12)
    plain, walls, _, _ = specimen_materials(TriaxialConfig(n=12, dt=1e-5), rows, density)
    assert plain.params == () or dict(plain.params).get("bond_strength_normal") is None
    cfg = TriaxialConfig(n=12, dt=1e-5, bond_strength_normal=2e6, bond_strength_shear=3e6)
    grains, walls2, _, _ = specimen_materials(cfg, rows, density)
    p = dict(grains.params)
    assert p["bond_strength_normal"] == 2e6 and p["bond_strength_shear"] == 3e6
    assert walls2 == walls       # the walls never bond


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """The same 60-sphere specimen sheared uncemented and cemented (CLI)."""
    root = tmp_path_factory.mktemp("bonded")
    lib = root / "lib.json"
    _spheres(60).save(lib)
    base = ["triaxial", "--library", str(lib), "--n", "60", "--confining", "1e5", "--strain", "0.01",
            "--strain-rate", "0.02", "--dt", "5e-4", "--log-every", "100", "--checkpoint-every", "700", "-q",
            "--set", "expansion_growth_steps=300", "--set", "expansion_relax_steps=200",
            "--bond-strength", "2e5", "2e5"]
    assert cli.main(base + ["--out", str(root / "plain")]) == 0
    assert cli.main(base + ["--out", str(root / "bonded"), "--bonded"]) == 0
    return root


def test_bonds_form_at_the_start_of_the_shear(pair):
    plain, bonded = read_log(pair / "plain" / "log.csv"), read_log(pair / "bonded" / "log.csv")
    prep = plain["stage"] != "shear"
    assert (bonded["stage"] != "shear").sum() == prep.sum()
    for k in ("step", "p", "q", "void_ratio", "unbalanced_force", "coordination"):
        assert np.array_equal(bonded[k][prep], plain[k][prep], equal_nan=True), k    # the same, bit for bit
    sh = plain["stage"] == "shear"
    assert (bonded["q"][sh] != plain["q"][sh]).any()                # the bonds carry load in the shear
    s = json.loads((pair / "bonded" / "summary.json").read_text())
    b = s["stages"]["bonds"]
    assert b["bonded"] > 0 and b["intact_final"] + b["broken_final"] == b["bonded"]
    assert "bonds" not in json.loads((pair / "plain" / "summary.json").read_text())["stages"]
    # the log of the cemented specimen carries the bond counts: none before the shear, all intact at its start,
    # the broken ones never mended
    assert open(pair / "plain" / "log.csv").readline().strip().split(",") == list(LOG_COLUMNS)
    assert open(pair / "bonded" / "log.csv").readline().strip().split(",") == list(BONDED_LOG_COLUMNS)
    bsh = bonded["stage"] == "shear"
    assert (bonded["bonds_intact"][~bsh] == 0).all() and (bonded["bonds_broken"][~bsh] == 0).all()
    assert bonded["bonds_intact"][bsh][0] == b["bonded"] and bonded["bonds_broken"][bsh][0] == 0
    assert (np.diff(bonded["bonds_broken"][bsh]) >= 0).all()
    assert bonded["bonds_intact"][bsh][-1] == b["intact_final"]
    cfg = json.loads((pair / "bonded" / "config.json").read_text())["config"]
    assert cfg["bonded"] is True and cfg["bond_strength_normal"] == 2e5


class _Stop(Exception):
    """Raised by a progress callback: the run stops there, as if killed after its last checkpoint."""


@pytest.mark.parametrize("stage, after", [("consolidation", 3000), ("shear", 0)])
def test_run_recorded_before_the_bond_fields_resumes(tmp_path, stage, after):
    """A run folder written before ``bonded`` / ``bond_strength_*`` existed (its config.json and checkpoint records
    without them) resumes, and ends as the uninterrupted run, bit for bit."""
    lib = _spheres(60)
    cfg = TriaxialConfig(n=60, **dict(FAST, strain=0.004))
    run_triaxial(lib, tmp_path / "ref", cfg)

    def stop(ev):
        if ev["stage"] == stage and ev["step"] > after:
            raise _Stop

    with pytest.raises(_Stop):
        run_triaxial(lib, tmp_path / "old", cfg, progress=stop)
    _strip(str(tmp_path / "old"), ("bonded", "bond_strength_normal", "bond_strength_shear"))
    with open(tmp_path / "old" / "config.json") as fh:
        assert "bonded" not in json.load(fh)["config"]
    run_triaxial(lib, tmp_path / "old", cfg)
    same_run(str(tmp_path / "ref"), str(tmp_path / "old"))
