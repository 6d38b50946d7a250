"""A wall motion mode is its compiled unit ``dem/_motion_<name>.pxi`` plus one entry of ``dem.motions.MODES``: the
ids, the parameter packing and the compiled dispatch ``wall_velocity`` (generated ``dem/_motions.pxi``) derive
from it."""
import importlib.util
import os

import numpy as np
import pytest

from dem import _engine, motions
from dem.motions import MODES, MotionMode


def _gen_module(repo_root):
    spec = importlib.util.spec_from_file_location("_gen_engine_mot", os.path.join(repo_root, "scripts",
                                                                                  "gen_engine.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_mode_is_compiled_with_its_id_and_unit(repo_root):
    assert motions.MOTION_MODES == _engine.MOTION_IDS == {n: m.id for n, m in MODES.items()}
    assert motions.MPAR_WIDTH == _engine.WALL_MPAR_WIDTH
    for name, m in MODES.items():
        assert m.name == name
        assert sum(w for _, w in m.params) <= motions.MPAR_WIDTH
        if m.function:
            unit = m.pxi or "_motion_basic.pxi"
            src = open(os.path.join(repo_root, "dem", unit)).read()
            assert (f"cdef inline void {m.function}(const Sys* s, int w, const double* p, double* out) "
                    "noexcept nogil:") in src
    assert motions.MOTION_PARAMS == {n: m.params for n, m in MODES.items() if m.params}


def test_generator_emits_every_mirror_of_a_new_mode(repo_root, monkeypatch):
    monkeypatch.setitem(MODES, "ramp", MotionMode("ramp", 9, "RAMP", (("direction", 3), ("rate", 1)),
                                                  "_motion_ramp.pxi", "motion_ramp"))
    text = _gen_module(repo_root).gen_motions()
    assert "    MOTION_RAMP = 9" in text and 'include "_motion_ramp.pxi"' in text
    assert "    elif mode == MOTION_RAMP:\n        motion_ramp(s, w, p, out)\n    else:" in text
    assert "'ramp': 9}" in text


def test_parameters_are_packed_from_the_registry(monkeypatch):
    monkeypatch.setitem(MODES, "ramp", MotionMode("ramp", 9, "RAMP", (("direction", 3), ("rate", 1))))
    row = motions.pack_motion_params("ramp", {"direction": (0, 0, 2), "rate": 0.5})
    assert row.tolist() == [0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0]
    with pytest.raises(TypeError, match="needs the parameter 'rate'"):
        motions.pack_motion_params("ramp", {"direction": (1, 0, 0)})
    with pytest.raises(TypeError, match="takes the parameters"):
        motions.pack_motion_params("sine", {"rate": 1.0})
    assert np.array_equal(motions.pack_motion_params("fixed", {}), np.zeros(motions.MPAR_WIDTH))
