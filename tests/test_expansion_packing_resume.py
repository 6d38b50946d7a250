"""scripts/expansion_packing.py: checkpoints and resume. A packing stopped at checkpoints (``--stop-at-step``, as
a kill right after a checkpoint) and resumed by the same command ends bit for bit as the uninterrupted one; a
command with another configuration is refused."""
import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))

ARGS = ["--shapes", "spheres", "--n", "40", "--max-steps", "3000", "--checkpoint-every", "700", "--log-every",
        "100", "--expansion-steps", "300", "200"]


def _state(run_dir):
    from dem.state import read_checkpoint
    d = read_checkpoint(os.path.join(run_dir, "checkpoint.npz"))
    d.pop("triaxial_meta")          # (holds the wall time)
    return d


def test_interrupted_packing_resumes_bit_for_bit(tmp_path, capsys):
    import expansion_packing as ep

    ref, cut = tmp_path / "ref", tmp_path / "cut"
    assert ep.main(ARGS + ["--out", str(ref)]) == 0
    # stopped twice (in the expansion, then in the consolidation), resumed once with another thread count
    assert ep.main(ARGS + ["--out", str(cut), "--stop-at-step", "1000"]) == 3
    run = cut / "spheres_40_run"
    assert (run / "checkpoint.npz").exists() and "stopped at the checkpoint of step 1400" in capsys.readouterr().err
    assert ep.main(ARGS + ["--out", str(cut), "--stop-at-step", "2500", "--threads", "2"]) == 3
    assert ep.main(ARGS + ["--out", str(cut)]) == 0
    a, b = _state(ref / "spheres_40_run"), _state(run)
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert (ref / "spheres_40_run" / "log.csv").read_bytes() == (run / "log.csv").read_bytes()
    ja = json.loads((ref / "spheres_40.json").read_text())
    jb = json.loads((cut / "spheres_40.json").read_text())
    for k in ("void_ratio", "coordination", "coordination_histogram", "steps_expansion", "steps_consolidation",
              "unbalanced_force"):
        assert ja[k] == jb[k], k
    # a finished packing rerun: nothing is stepped again, the same outputs
    assert ep.main(ARGS + ["--out", str(cut)]) == 0
    assert json.loads((cut / "spheres_40.json").read_text())["void_ratio"] == ja["void_ratio"]


def test_other_configuration_refused(tmp_path, capsys):
    import expansion_packing as ep

    out = tmp_path / "o"
    assert ep.main(ARGS + ["--out", str(out), "--stop-at-step", "700"]) == 3
    other = [a if a != "3000" else "4000" for a in ARGS]
    capsys.readouterr()
    assert ep.main(other + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "belongs to another packing" in err and "max_steps" in err and "--force" in err
    # --force starts over
    assert ep.main(other + ["--out", str(out), "--force", "--stop-at-step", "700"]) == 3


def test_bad_checkpoint_every(tmp_path):
    import expansion_packing as ep
    with pytest.raises(SystemExit):
        ep.main(ARGS + ["--out", str(tmp_path), "--checkpoint-every", "0"])


def test_checkpoint_from_before_a_new_config_field_resumes(tmp_path):
    """A checkpoint whose record predates a TriaxialConfig field (here ``cell_gain``, whose default changed) resumes
    with the field's old meaning and ends as the uninterrupted packing."""
    import expansion_packing as ep
    from dem.state import read_checkpoint

    ref, cut = tmp_path / "ref", tmp_path / "cut"
    assert ep.main(ARGS + ["--out", str(ref)]) == 0
    assert ep.main(ARGS + ["--out", str(cut), "--stop-at-step", "1000"]) == 3
    path = cut / "spheres_40_run" / "checkpoint.npz"
    d = read_checkpoint(str(path))
    meta = json.loads(str(d["triaxial_meta"]))
    del meta["record"]["config"]["cell_gain"]
    d["triaxial_meta"] = np.array(json.dumps(meta))
    np.savez(path, **d)
    os.remove(cut / "spheres_40_run" / "checkpoint.prev.npz")
    assert ep.main(ARGS + ["--out", str(cut), "--stop-at-step", "2500"]) == 3     # resumed, and once more
    assert ep.main(ARGS + ["--out", str(cut)]) == 0
    a, b = _state(ref / "spheres_40_run"), _state(cut / "spheres_40_run")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
