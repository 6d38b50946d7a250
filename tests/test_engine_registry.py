"""The contact-law registry ``dem/laws.py`` and the code generated from it (``scripts/gen_engine.py``).

The generated files are up to date, every registered law has its own compiled id (and the compiled engine knows the
same ids), and every per-contact field of :func:`dem.laws.all_fields` that is exported survives a checkpoint round
trip (export, save, load, import, export) bit for bit, for every rolling model (a model's history fields are
allocated, exported and checkpointed only when that model is active).
"""
import subprocess
import sys

import numpy as np
import pytest

import dem
from dem import _engine, laws, motions, updaters


def test_generated_engine_files_are_up_to_date(repo_root):
    res = subprocess.run([sys.executable, "scripts/gen_engine.py", "--check"], cwd=repo_root, capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_law_ids_are_distinct_and_compiled():
    for table, compiled, reserved in ((laws.NORMAL_LAWS, _engine.NORMAL_IDS, set()),
                                      (laws.ROLLING_LAWS, _engine.ROLLING_IDS, {0})):   # rolling id 0 = off
        ids = [law.id for law in table.values()]
        assert len(set(ids)) == len(ids), ids
        assert not reserved & set(ids)
        assert compiled == {name: law.id for name, law in table.items()}
        for name, law in table.items():
            assert law.name == name
            assert set(law.params) <= set(laws.PAIR_PARAMS), name
    assert laws.rolling_id(None) == 0 and laws.rolling_id("none") == 0
    with pytest.raises(ValueError, match="rolling_model"):
        laws.rolling_id("nope")
    with pytest.raises(ValueError, match="contact_model"):
        laws.law_id("nope")


def test_contact_fields_are_unique_and_exported_names_match_the_engine():
    fields = laws.all_fields()
    assert len({f.name for f in fields}) == len(fields)
    exports = [f.export for f in fields if f.export]
    assert len(set(exports)) == len(exports)
    assert set(_engine.CONTACT_EXPORTS) == {f.export for f in fields if f.export and f.role != "proof"}
    assert set(_engine.PROOF_EXPORTS) == {f.export for f in fields if f.export and f.role == "proof"}
    for f in fields:
        assert f.ctype in ("int", "double") and f.width >= 1
        assert f.when is None or f.when.split(":")[1] in laws.LAW_KINDS[f.when.split(":")[0]][1]
    # every model's history is declared in its own entry and conditioned on that model
    for kind in ("rolling", "bond"):
        for name, law in laws.LAW_KINDS[kind][1].items():
            for f in law.history:
                assert f.role == "history" and f.when == f"{kind}:{name}"


def _pse_scene(model, contact_model):
    from morpho.transforms import random_quaternions

    mat = dem.Material(density=2650.0, kn=2e4, youngs_modulus=1e7, friction=0.4, rolling_friction=0.2,
                       restitution=0.5)
    wall = dem.Material.rigid(friction=0.4, rolling_friction=0.2)
    sim = dem.Simulation(dt=2e-5, gravity=(0.3, 0.0, -9.81), rolling_model=model, contact_model=contact_model)
    rng = np.random.default_rng(5)
    shapes = [[0.005, 0.004, 0.004, 0.003, 0.0035, 0.004, rng.uniform(0.6, 1.4), rng.uniform(0.6, 1.4)]
              if k % 2 else 0.004 for k in range(12)]
    ijk = np.array([(i, j, k) for k in range(3) for j in range(2) for i in range(2)], float)
    pos = (ijk - [0.5, 0.5, 0.0]) * 0.0105 + [0, 0, 0.006]
    sim.add_particles(shapes, pos, random_quaternions(12, seed=1), material=mat)
    sim.add_box((-0.015, -0.015, 0.0), (0.015, 0.015, 0.08), material=wall, open_top=True)
    return sim


@pytest.mark.parametrize("contact_model", ["linear", "hertz_mindlin"])
@pytest.mark.parametrize("model", sorted(laws.ROLLING_LAWS))
def test_every_exported_field_survives_a_checkpoint(tmp_path, model, contact_model):
    sim = _pse_scene(model, contact_model)
    sim.run(8000)
    eng = sim._engine
    assert eng.rolling == laws.ROLLING_LAWS[model].id
    before = eng.export_list()
    assert np.count_nonzero(before["active"]) > 5
    expected = set()
    for f in laws.all_fields():
        if f.export is None:
            continue
        present = f.when is None or f.when == f"rolling:{model}"
        assert (f.export in before) == present, f.export
        if present:
            expected.add(f.export)
            assert len(before[f.export]) == len(before["i"]), f.export
    path = tmp_path / "c.npz"
    sim.save_checkpoint(path)
    with np.load(path) as z:
        saved = {k[2:] for k in z.files if k.startswith("c_")}
    assert expected <= saved
    back = dem.Simulation.load_checkpoint(path)
    after = back._engine.export_list()
    roles = {f.export: f.role for f in laws.all_fields() if f.export}
    for key in expected:
        if roles[key] == "rebuild_scratch":
            continue    # per-evaluation bookkeeping (support-call counts): reset at import by design
        np.testing.assert_array_equal(after[key], before[key], err_msg=key)
    # history fields are not all trivially zero: the round trip compared real values
    for f in laws.ROLLING_LAWS[model].history:
        assert np.count_nonzero(before[f.export]) > 0
    assert np.count_nonzero(before["tangential_spring"]) > 0
    # and the restart continues bit for bit
    sim.run(500)
    back.run(500)
    np.testing.assert_array_equal(sim.positions, back.positions)
    np.testing.assert_array_equal(sim.angular_momenta, back.angular_momenta)


def test_every_mirror_of_the_registries_in_the_compiled_engine():
    # each kind of law: its generated id table; the pair-parameter struct order; the updaters; the motion modes
    for kind, table in laws.LAW_KINDS.values():
        assert getattr(_engine, kind.ids) == {name: law.id for name, law in table.items()}, kind.name
        assert getattr(_engine, f"NEEDS_CURVATURE_{kind.name.upper()}") == frozenset(
            law.id for law in table.values() if law.needs_curvature)
    assert _engine.PAIR_PARAM_NAMES == laws.PAIR_PARAMS
    assert _engine.pair_param_array({k: np.zeros((2, 2)) for k in laws.PAIR_PARAMS}).shape == (4, len(laws.PAIR_PARAMS))
    assert _engine.UPDATER_KINDS == updaters.KINDS
    assert _engine.MOTION_IDS == motions.MOTION_MODES
