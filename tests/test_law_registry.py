"""A contact law is one compiled unit plus one entry of ``dem/laws.py``: everything else is derived.

A throw-away law registered in memory (or appended to a temporary copy of the registry) gets its material keywords
accepted, validated and checkpointed by ``dem.Material``, its pair parameters combined by their pair rule in
``dem.materials.pair_tables``, its critical-step rule called by ``Simulation.critical_time_step``, and every mirror
of the compiled side (cimport, enum, dispatch case, id table, ``PairParams`` field, history field code) emitted by
``scripts/gen_engine.py``.
"""
import dataclasses
import importlib.util
import math
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

import dem
from dem import laws, materials
from dem._reference import contact_law
from dem.laws import Field, Law, MaterialParam, PairParam

REGISTRIES = ("dem/laws.py", "dem/updaters/registry.py", "dem/motions.py")

STICKY = Law("sticky", "rolling", 7, "_roll_sticky", "rolling_sticky", ("mu_roll", "stick"),
             history=(Field("stick_state", "double", 1, "history", 0.0, "stick_state", "rolling:sticky",
                            "throw-away history", clear=False),),
             pair_params=(PairParam("stick", "stickiness", "max", "the larger stickiness"),),
             material=(MaterialParam("stickiness", 0.5, lo=0.0, hi=10.0, allow_inf=False, rigid=0.0,
                                     doc="throw-away keyword"),),
             reference="dem._reference:rolling_cdt")


@pytest.fixture
def sticky(monkeypatch):
    """Register STICKY for the duration of a test (the registry's derived tables included)."""
    monkeypatch.setitem(laws.ROLLING_LAWS, "sticky", STICKY)
    order, decl = laws._pair_params()
    monkeypatch.setattr(laws, "PAIR_PARAMS", order)
    monkeypatch.setattr(laws, "_PAIR_DECL", decl)
    return STICKY


def _gen_module(repo_root):
    spec = importlib.util.spec_from_file_location("_gen_engine_test", os.path.join(repo_root, "scripts",
                                                                                   "gen_engine.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_registry_declarations_are_consistent():
    fields = {f.name for f in dataclasses.fields(dem.Material)}
    declared = [p.name for law in laws.all_laws() for p in law.pair_params]
    assert sorted(declared) == sorted(laws.PAIR_PARAMS)             # each struct field declared exactly once
    for law in laws.all_laws():
        assert set(law.params) <= set(laws.PAIR_PARAMS), law.name
        for p in law.pair_params:
            assert p.rule in laws.PAIR_RULES
            assert (p.material is None) == (p.rule == "law"), p.name
            assert p.material is None or p.material in fields or p.material in laws.material_params()
        for m in law.material:
            name = m.name if isinstance(m, MaterialParam) else m
            assert isinstance(m, MaterialParam) != (name in fields), name   # new keyword xor an existing field
        for ref in (law.pair, law.critical_step, law.reference):
            assert ref is None or callable(laws.hook(ref)), ref
        if law.kind == "normal":
            assert law.critical_step and law.reference and law.pair, law.name


def test_unknown_law_errors_list_the_registry():
    with pytest.raises(ValueError, match="'linear', 'hertz_mindlin'"):
        dem.Simulation(dt=1e-5, contact_model="hooke")
    with pytest.raises(ValueError, match="contact_model must be one of"):
        materials.pair_tables([dem.Material(kn=1e5)], "hooke")


def test_material_keywords_of_a_registered_law(sticky):
    m = dem.Material(kn=1e5, stickiness=2.0)
    assert m.stickiness == 2.0 and dem.Material(kn=1e5).stickiness == 0.5     # the declared default
    assert dem.Material.rigid().stickiness == 0.0                             # the declared rigid value
    with pytest.raises(ValueError, match="stickiness must be <= 10.0"):
        dem.Material(stickiness=11.0)
    with pytest.raises(TypeError, match="stickiness must be a number"):
        dem.Material(stickiness="high")
    with pytest.raises(TypeError, match="unexpected keyword"):
        dem.Material(stickyness=1.0)
    # JSON / checkpoints: written when not the default, read back; files without the key take the default
    d = m.to_dict()
    assert d["stickiness"] == 2.0 and "stickiness" not in dem.Material(kn=1e5).to_dict()
    assert dem.Material.from_dict(d) == m
    old = {k: v for k, v in d.items() if k != "stickiness"}
    assert dem.Material.from_dict(old).stickiness == 0.5
    assert dataclasses.replace(m, friction=0.2).stickiness == 2.0
    # the pair rule of the law's parameter ("max") fills the pair tables
    t = materials.pair_tables([m, dem.Material(kn=2e5, stickiness=3.0)], "linear")
    assert t["stick"].tolist() == [[2.0, 3.0], [3.0, 3.0]]
    assert t["kn"][0, 1] == 2 * 1e5 * 2e5 / 3e5


def test_material_keywords_survive_a_checkpoint(sticky, tmp_path):
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
    sim.add_particle(0.01, (0, 0, 0), material=dem.Material(kn=1e5, stickiness=4.0))
    sim.add_particle(0.01, (0.03, 0, 0), material=dem.Material(kn=1e5))
    sim.run(2)
    sim.save_checkpoint(tmp_path / "c.npz")
    back = dem.Simulation.load_checkpoint(tmp_path / "c.npz")
    got = sorted(m.stickiness for m in back.materials)
    assert got == [0.5, 4.0]


def _rule(ctx):
    return {"dt_critical": 1.25 * ctx.meff, "stiffness": 1.0, "basis": "test rule"}


def test_critical_step_goes_through_the_law_hook(monkeypatch):
    sim = dem.Simulation(dt=1e-6, gravity=(0, 0, 0))
    sim.add_particle(0.01, (0, 0, 0), material=dem.Material(kn=1e5))
    sim.add_particle(0.01, (0.03, 0, 0), material=dem.Material(kn=1e5))
    real = sim.critical_time_step()
    assert real["basis"] == "2 sqrt(m_eff/k_max)"
    monkeypatch.setitem(laws.NORMAL_LAWS, "linear", dataclasses.replace(laws.NORMAL_LAWS["linear"],
                                                                        critical_step=f"{__name__}:_rule"))
    est = sim.critical_time_step()
    assert est["basis"] == "test rule" and est["dt_critical"] == 1.25 * est["effective_mass"]
    assert est["margin"] == sim.dt / est["dt_critical"]


def test_generator_emits_every_mirror_of_a_new_law(sticky, repo_root):
    gen = _gen_module(repo_root)
    text = gen.gen_laws()
    assert "from dem._roll_sticky cimport rolling_sticky" in text
    assert "    ROLL_STICKY = 7" in text
    assert "    elif model == ROLL_STICKY:\n        rolling_sticky(p, c, no, hist, o)" in text
    assert "'sticky': 7" in text and re.search(r"PAIR_PARAM_NAMES = \(.*'stick', ", text)
    assert "\n    double stick\n" in gen.gen_params()
    fields = gen.gen_fields()
    assert "    double* stick_state    # history, width 1; throw-away history" in fields
    assert "    if c.roll == ROLL_STICKY:\n        t = realloc(c.stick_state, 1 * cap * sizeof(double))" in fields
    assert "    if model == ROLL_STICKY:\n        return &c.stick_state[1 * k]" in fields
    assert "out['stick_state']" in fields
    clear = fields[fields.index("cdef inline void contacts_clear_history"):fields.index("cdef object contacts_export")]
    assert "stick_state" not in clear and "c.ft[3 * k + 0]" in clear      # clear=False: kept apart


def test_one_entry_in_a_copy_of_the_registry_regenerates_the_engine_files(repo_root, tmp_path):
    # the registries (pure data) and the generator, with empty package files: nothing compiled is needed
    (tmp_path / "dem" / "updaters").mkdir(parents=True)
    (tmp_path / "scripts").mkdir()
    (tmp_path / "dem" / "__init__.py").write_text("")
    (tmp_path / "dem" / "updaters" / "__init__.py").write_text("")
    for rel in REGISTRIES + ("scripts/gen_engine.py",) + tuple(_gen_module(repo_root).TARGETS):
        shutil.copy(os.path.join(repo_root, rel), tmp_path / rel)

    def check():
        return subprocess.run([sys.executable, "scripts/gen_engine.py", "--check"], cwd=tmp_path,
                              capture_output=True, text=True)

    assert check().returncode == 0
    # the one entry (a new rolling model with a new pair parameter and a new material keyword)
    with open(tmp_path / "dem" / "laws.py", "a") as fh:
        fh.write('\nROLLING_LAWS["sticky"] = Law("sticky", "rolling", 7, "_roll_sticky", "rolling_sticky", '
                 '("stick",), pair_params=(PairParam("stick", "stickiness", "max"),), '
                 'material=(MaterialParam("stickiness", 0.5, lo=0.0),))\n'
                 'PAIR_PARAMS, _PAIR_DECL = _pair_params()\n')
    res = check()
    assert res.returncode == 1 and "dem/_law_params.pxd" in res.stdout and "dem/_laws.pxi" in res.stdout
    subprocess.run([sys.executable, "scripts/gen_engine.py"], cwd=tmp_path, check=True, capture_output=True)
    assert check().returncode == 0
    assert "double stick" in (tmp_path / "dem" / "_law_params.pxd").read_text()
    assert "ROLL_STICKY = 7" in (tmp_path / "dem" / "_laws.pxi").read_text()
    # a hand edit of a generated file is caught
    with open(tmp_path / "dem" / "_contact_fields.pxi", "a") as fh:
        fh.write("# hand edit\n")
    assert check().returncode == 1


def test_reference_hooks_match_the_reference_contact_law():
    # the NumPy reference of each normal law, through the registry, is what contact_law uses
    kw = dict(kn=1e5, kt=8e4, mu=0.0, damp=0.3, estar=1e7, gstar=4e6, mu_roll=0.0)
    for law in laws.NORMAL_LAWS.values():
        fel, fd, kt, eel = laws.hook(law.reference)(1e-4, -0.01, 1e-3, 0.005, kw)
        f, ft, fn, e, diss = contact_law(law.id, False, 1e-5, 1e-4, (0, 0, 1), (0, 0, -0.01), 1e-3, 0.005,
                                         ft=(0, 0, 0), **kw)
        assert fn == fel + fd and e == eel and math.isfinite(kt)
        assert np.array_equal(f, fn * np.array([0.0, 0.0, 1.0]))
