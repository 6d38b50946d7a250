"""An updater is one module of ``dem.updaters`` plus its compiled unit ``dem/_upd_<name>.pxi`` and one entry of
``dem.updaters.registry.UPDATERS``: the ids, the class lookup of ``updater_from_dict``, the compiled dispatch,
release and row checks all derive from that entry."""
import importlib.util
import os
import re
import sys

import pytest

from dem import _engine, updaters
from dem.updaters.registry import UPDATERS, UpdaterKind

SIG = r"cdef int {}\(Sys\* s, const long\* tr, const int\* ip, const double\* dp, double\* st\) noexcept nogil:"


def _gen_module(repo_root):
    spec = importlib.util.spec_from_file_location("_gen_engine_upd", os.path.join(repo_root, "scripts",
                                                                                  "gen_engine.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_entry_names_its_class_and_compiled_unit(repo_root):
    ids = [e.id for e in UPDATERS.values()]
    assert len(set(ids)) == len(ids) and min(ids) > 0
    assert updaters.KINDS == _engine.UPDATER_KINDS == {n: e.id for n, e in UPDATERS.items()}
    assert _engine.UPDATER_IDS == frozenset(ids)
    types = updaters.updater_types()
    for name, e in UPDATERS.items():
        cls = types[e.cls.split(":")[1]]
        assert cls.kind == name and issubclass(cls, updaters.Updater)
        assert cls.__module__ == e.cls.split(":")[0]                  # one module per updater
        src = open(os.path.join(repo_root, "dem", e.pxi)).read()
        assert re.search(SIG.format(e.fire), src), e.pxi
        if e.release:
            assert f"cdef void {e.release}(Sys* s, const int* ip) noexcept nogil:" in open(
                os.path.join(repo_root, "dem", "_upd_common.pxi")).read() + src
        assert (e.id in _engine.UPDATER_NEEDS_CELL) == bool(e.needs_cell)
        assert _engine.UPDATER_PLANES.get(e.id, ((), ())) == (tuple(e.planes), tuple(e.optional_planes))


def test_generator_emits_every_mirror_of_a_new_updater(repo_root, monkeypatch):
    monkeypatch.setitem(UPDATERS, "nudge", UpdaterKind("nudge", 42, "NUDGE", "dem.updaters:VelocityReset",
                                                       "_upd_nudge.pxi", "upd_nudge", "release_nudge",
                                                       planes=(0,), needs_cell="a nudge"))
    text = _gen_module(repo_root).gen_updaters()
    assert "    UPD_NUDGE = 42" in text
    assert 'include "_upd_nudge.pxi"' in text
    assert "        elif kind == UPD_NUDGE:\n            if not upd_nudge(s, tr, ip, dp, st):" in text
    assert "    elif kind == UPD_NUDGE:\n        release_nudge(s, ip)" in text
    assert "or kind == UPD_NUDGE) and tr[3] >= 0" in text                 # released at its stop step
    assert "'nudge': 42" in text and "42: 'a nudge'" in text and "42: ((0,), ())" in text


def test_from_dict_goes_through_the_registry(monkeypatch):
    class Nudge(updaters.Updater):
        kind = "nudge"

        def __init__(self, amount, every=None):
            super().__init__(every=every)
            self.amount = amount

        def _params(self):
            return {"amount": self.amount}

        def _restore(self, d):
            self.amount = float(d["amount"])

    mod = type(sys)("_nudge_test_module")
    mod.Nudge = Nudge
    monkeypatch.setitem(sys.modules, "_nudge_test_module", mod)
    monkeypatch.setitem(UPDATERS, "nudge", UpdaterKind("nudge", 42, "NUDGE", "_nudge_test_module:Nudge",
                                                       "_upd_nudge.pxi", "upd_nudge"))
    back = updaters.updater_from_dict(Nudge(2.5, every=3).to_dict())
    assert type(back) is Nudge and back.amount == 2.5 and back.trigger == (3, 0, 0, -1)
    with pytest.raises(ValueError, match="unknown updater type 'Shove'.*'Nudge'"):
        updaters.updater_from_dict({"type": "Shove", "trigger": [1, 0, 0, -1]})


@pytest.mark.parametrize("make", [
    lambda: updaters.VelocityReset(every=5, start=2),
    lambda: updaters.RadiusGrowth(1.01, every=2, total=1.2),
    lambda: updaters.CellStrainRate(rates=(0.1, 0.0, -0.1), every=1, stop=50),
    lambda: updaters.CellServo(stress=1e3, gain=1e-3, max_strain_rate=0.5, every=2),
])
def test_every_registered_class_round_trips_its_record(make):
    u = make()
    back = updaters.updater_from_dict(u.to_dict())
    assert type(back) is type(u) and back.to_dict() == u.to_dict()
