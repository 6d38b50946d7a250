"""Run folders of ``dem triaxial`` (:mod:`dem.geomech.records`, :func:`dem.geomech.triaxial.run_triaxial`): resume
with another thread count, foreign files in --out, shear after a failed consolidation, strict JSON, unreadable
checkpoints and run records, damaged logs, a run that failed before its first checkpoint.
Small specimens (12 to 60 spheres, a few thousand steps)."""
import json
import os
import shutil

import numpy as np
import pytest

from dem import cli
from dem.geomech.config import TriaxialConfig
from dem.geomech.logs import read_log
from dem.geomech.triaxial import run_triaxial

from test_triaxial import FAST, _spheres, same_run

# 60 spheres: expansion 2000 steps, consolidation capped at 4000 (it ends within 1% of the confining stress),
# shear 400 steps; checkpoints every 700 steps
BASE = dict(FAST, strain=0.004, consolidation_max_steps=4000)


class _Interrupt(Exception):
    pass


def _stop_after(stage, step):
    def progress(ev):
        if ev["stage"] == stage and ev["step"] > step:
            raise _Interrupt
    return progress


def _strict(path):
    """The JSON file at ``path`` parsed strictly (NaN / Infinity tokens are an error)."""
    def refuse(tok):
        raise ValueError(f"{path}: non-standard JSON token {tok}")
    with open(path, encoding="utf-8") as fh:
        return json.loads(fh.read(), parse_constant=refuse)


def same_state(a, b):
    """log.csv and final.npz of the runs in ``a`` and ``b`` equal bit for bit, apart from the thread count the
    final snapshot records in its settings (``meta["threads"]``, which does not change results)."""
    with open(os.path.join(a, "log.csv")) as fa, open(os.path.join(b, "log.csv")) as fb:
        assert fa.read() == fb.read()
    with np.load(os.path.join(a, "final.npz")) as za, np.load(os.path.join(b, "final.npz")) as zb:
        assert set(za.files) == set(zb.files)
        for k in za.files:
            if k == "meta":
                ma, mb = json.loads(str(za[k])), json.loads(str(zb[k]))
                ma.pop("threads"), mb.pop("threads")
                assert ma == mb
            else:
                np.testing.assert_array_equal(za[k], zb[k], err_msg=k)


@pytest.fixture(scope="module")
def lib60():
    return _spheres(60)


@pytest.fixture(scope="module")
def ref60(lib60, tmp_path_factory):
    """The uninterrupted single-thread run."""
    out = tmp_path_factory.mktemp("ref") / "one"
    s = run_triaxial(lib60, out, TriaxialConfig(n=60, **BASE))
    assert s["stages"]["consolidation"]["stop_reason"] == "max_steps" and "peak_q_over_p" in s
    return str(out), s


# (the 2-thread part of each case is kept short: two threads on a loaded 2-core machine are slow)
@pytest.mark.parametrize("first,second,stage,step", [(1, 2, "shear", 6300), (2, 1, "expansion", 700)])
def test_resume_with_another_thread_count_is_bit_identical(lib60, ref60, tmp_path, first, second, stage, step):
    """Interrupted after a checkpoint (shear at step 6300, or expansion at 700), resumed with another --threads:
    log.csv and the final state equal the uninterrupted single-thread run bit for bit (the resume used to rebuild
    the engine, which moved the grains by ~1e-6 m within 2000 steps)."""
    ref, _ = ref60
    out = str(tmp_path / "k")
    with pytest.raises(_Interrupt):
        run_triaxial(lib60, out, TriaxialConfig(n=60, **dict(BASE, threads=first)),
                     progress=_stop_after(stage, step))
    assert not os.path.exists(os.path.join(out, "final.npz"))
    run_triaxial(lib60, out, TriaxialConfig(n=60, **dict(BASE, threads=second)))
    same_state(ref, out)


def test_foreign_files_are_not_overwritten(lib60, tmp_path, capsys):
    """A folder with the user's own summary.json, log.csv and final.npz but no config.json is refused (files named,
    left as they were) instead of being taken as a fresh run and replaced."""
    out = tmp_path / "mine"
    out.mkdir()
    mine = {"summary.json": b'{"my": "results"}', "log.csv": b"a,b\n1,2\n", "final.npz": b"my own archive"}
    for name, data in mine.items():
        (out / name).write_bytes(data)
    cfg = TriaxialConfig(n=60, **BASE)
    with pytest.raises(ValueError, match="no triaxial run record") as exc:
        run_triaxial(lib60, out, cfg)
    msg = str(exc.value)
    assert all(name in msg for name in mine) and "--force" in msg
    args = ["triaxial", "--library", str(tmp_path / "lib.json"), "--n", "60", "--confining", "1e5", "--strain",
            "0.004", "--out", str(out), "-q"]
    lib60.save(args[2])
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert "summary.json" in err and "--force" in err
    for name, data in mine.items():
        assert (out / name).read_bytes() == data, name
    assert not (out / "config.json").exists()


def test_failed_consolidation_stops_before_the_shear(lib60, ref60, tmp_path, capsys):
    """A consolidation that ends at its step cap far from the confining stress stops the run with an error naming
    the stress reached and the target (summary.json: status stopped, the reason); --allow-unconsolidated resumes it
    into the shear, with the same results as a run that had the option from the start; a larger cap resumes the
    consolidation, with the same results as the run that had that cap from the start."""
    cut = dict(BASE, consolidation_max_steps=300)
    out = str(tmp_path / "stop")
    with pytest.raises(ValueError, match="did not reach the confining stress 100000 Pa") as exc:
        run_triaxial(lib60, out, TriaxialConfig(n=60, **cut))
    assert "p = " in str(exc.value) and "allow_unconsolidated" in str(exc.value)
    s = _strict(os.path.join(out, "summary.json"))
    assert s["status"] == "stopped" and "confining stress" in s["stop_reason"] and "p = " in s["error"]
    assert s["stages"]["consolidation"]["stop_reason"] == "max_steps" and "peak_q_over_p" not in s
    assert not os.path.exists(os.path.join(out, "final.npz"))
    assert "shear" not in set(read_log(os.path.join(out, "log.csv"))["stage"])
    longer = str(tmp_path / "longer")
    shutil.copytree(out, longer)
    run_triaxial(lib60, longer, TriaxialConfig(n=60, **BASE))
    same_run(ref60[0], longer)
    # the command: exit 2 with the message; --allow-unconsolidated continues from the consolidated checkpoint
    path = str(tmp_path / "lib.json")
    lib60.save(path)
    args = ["triaxial", "--library", path, "--n", "60", "--confining", "1e5", "--strain", "0.004", "--dt", "5e-4",
            "--strain-rate", "0.02", "--log-every", "100", "--checkpoint-every", "700", "-q", "--out", out,
            "--set", "expansion_growth_steps=300", "--set", "expansion_relax_steps=200",
            "--set", "consolidation_max_steps=300"]
    assert cli.main(args) == 2
    assert "did not reach the confining stress" in capsys.readouterr().err
    assert cli.main(args + ["--allow-unconsolidated"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["status"] == "complete" and "did not reach" in printed["warnings"][0]
    ref = str(tmp_path / "allowed")
    run_triaxial(lib60, ref, TriaxialConfig(n=60, **dict(cut, allow_unconsolidated=True)))
    same_run(ref, out)


def test_summary_is_strict_json_when_values_are_not_finite(tmp_path):
    """Grains that never touch (a sparse lattice, walls servoed for 10 steps): p = 0 in the shear, q/p is NaN. The
    summary is strict JSON: the value null and listed under non_finite (it used to be a bare NaN token); the
    returned summary is what the file holds."""
    lib = _spheres(12)
    cfg = TriaxialConfig(n=12, **dict(FAST, strain=0.001, expansion_solid_fraction=0.002, expansion_stages=1,
                                      expansion_growth_steps=10, expansion_relax_steps=10, expansion_reset_every=5,
                                      consolidation_max_steps=10, allow_unconsolidated=True))
    out = str(tmp_path / "sparse")
    s = run_triaxial(lib, out, cfg)
    written = _strict(os.path.join(out, "summary.json"))
    assert s["stages"]["consolidation"]["p"] == 0.0
    for k in ("peak_q_over_p", "final_q_over_p", "max_inertial_number"):
        assert written[k] is None and written["non_finite"][k] == "nan", k
    s.pop("simulation")
    assert s == written
    for name in ("config.json",):
        _strict(os.path.join(out, name))


def test_unreadable_checkpoint_and_record(lib60, ref60, tmp_path):
    """A truncated or empty checkpoint.npz is named with what to do (it was a BadZipFile / EOFError traceback);
    with the previous checkpoint kept, the run falls back to it (warning) and ends as the uninterrupted run; a
    corrupted config.json is reported as unreadable, not as another configuration."""
    ref, _ = ref60
    cfg = TriaxialConfig(n=60, **BASE)
    out = str(tmp_path / "k")
    with pytest.raises(_Interrupt):
        run_triaxial(lib60, out, cfg, progress=_stop_after("consolidation", 3000))
    ck = os.path.join(out, "checkpoint.npz")
    prev = os.path.join(out, "checkpoint.prev.npz")
    assert os.path.exists(prev)
    saved = {p: open(p, "rb").read() for p in (ck, prev)}
    for damage in (lambda b: b[: len(b) // 2], lambda b: b"", lambda b: b[:100]):
        for p in (ck, prev):
            with open(p, "wb") as fh:
                fh.write(damage(saved[p]))
        with pytest.raises(ValueError, match="cannot read the checkpoint") as exc:
            run_triaxial(lib60, out, cfg)
        assert "checkpoint.npz" in str(exc.value) and "delete" in str(exc.value).lower()
    # only the latest is damaged: resumed from the previous one
    with open(prev, "wb") as fh:
        fh.write(saved[prev])
    with open(ck, "wb") as fh:
        fh.write(saved[ck][:1000])
    run_triaxial(lib60, out, cfg)
    same_run(ref, out)
    # a corrupted run record
    with open(os.path.join(out, "config.json"), "wb") as fh:
        fh.write(b'{"config": {"n": 60, \xff')
    with pytest.raises(ValueError, match="unreadable or corrupted") as exc:
        run_triaxial(lib60, out, cfg)
    assert "different configuration" not in str(exc.value) and "config.json" in str(exc.value)


def test_run_failed_before_its_first_checkpoint_does_not_block(lib60, tmp_path):
    """A first run that fails before writing its first checkpoint (here: stopped in the expansion, step 200 of a
    700-step checkpoint period) leaves a provisional config.json: a rerun with other settings starts over instead of
    refusing 'a different configuration'."""
    out = str(tmp_path / "f")
    with pytest.raises(_Interrupt):
        run_triaxial(lib60, out, TriaxialConfig(n=60, **BASE), progress=_stop_after("expansion", 200))
    assert not os.path.exists(os.path.join(out, "checkpoint.npz"))
    assert _strict(os.path.join(out, "config.json"))["provisional"] is True
    other = TriaxialConfig(n=60, **dict(BASE, strain=0.002))
    s = run_triaxial(lib60, out, other)
    assert s["final_eps_z"] == pytest.approx(0.002, rel=1e-9)
    rec = _strict(os.path.join(out, "config.json"))
    assert "provisional" not in rec and rec["config"]["strain"] == 0.002
    ref = str(tmp_path / "ref")
    run_triaxial(lib60, ref, other)
    same_run(ref, out)


def test_out_below_a_file(lib60, tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="a part of its path is a file"):
        run_triaxial(lib60, tmp_path / "file" / "sub", TriaxialConfig(n=60, **BASE))


def test_malformed_log_is_named(ref60, tmp_path):
    """read_log (the resume replays the consolidation rows from it): a wrong header, a short row or a word among the
    numbers is a ValueError naming the file (it was a KeyError / TypeError)."""
    with open(os.path.join(ref60[0], "log.csv")) as fh:
        lines = fh.read().split("\n")
    p = tmp_path / "log.csv"
    for text, msg in (("stage,step\nexpansion,0\n", "not a triaxial log"),
                      ("\n".join(lines[:3] + [lines[3][:40]]) + "\n", "line 4"),
                      ("\n".join(lines[:3] + [lines[3].replace(",", ",x", 1)]) + "\n", "not a number")):
        p.write_text(text)
        with pytest.raises(ValueError, match=msg) as exc:
            read_log(p)
        assert str(p) in str(exc.value)


def test_foreign_checkpoint_leaves_no_record(lib60, tmp_path):
    """A folder whose checkpoint.npz is not a triaxial checkpoint: refused by name, and no config.json written
    beside it (a rerun is refused the same way, not taken as a run of this configuration)."""
    out = tmp_path / "foreign"
    out.mkdir()
    np.savez(out / "checkpoint.npz", mine=np.arange(3))
    for _ in range(2):
        with pytest.raises(ValueError, match="checkpoint.npz"):
            run_triaxial(lib60, out, TriaxialConfig(n=60, **BASE))
        assert sorted(os.listdir(out)) == ["checkpoint.npz"]


def test_damaged_log_and_specimen_are_named(lib60, ref60, tmp_path):
    """A resume never drops a damaged log.csv silently (its rows before the checkpoint cannot be recomputed: it
    used to keep only the header and go on); a truncated specimen.npz is a ValueError naming it (BadZipFile)."""
    from dem.geomech.specimen import load_specimen

    ref, _ = ref60
    out = str(tmp_path / "copy")
    shutil.copytree(ref, out)
    log = os.path.join(out, "log.csv")
    with open(log) as fh:
        text = fh.read()
    lines = text.split("\n")
    for bad, msg in ((text.replace("stage,step", "stage;step", 1), "not a triaxial log"),
                     ("\n".join(lines[:5] + [lines[5][:30]] + lines[6:]), "line 6 is not a row"),
                     (text.encode("utf-8")[:50] + b"\xff\xfe\n", "not UTF-8")):
        with open(log, "wb") as fh:
            fh.write(bad if isinstance(bad, bytes) else bad.encode())
        with pytest.raises(ValueError, match=msg):
            run_triaxial(lib60, out, TriaxialConfig(n=60, **BASE))
        with open(log, "rb") as fh:
            assert fh.read() == (bad if isinstance(bad, bytes) else bad.encode())
    spec = os.path.join(out, "specimen.npz")
    assert load_specimen(spec).n_particles == 60
    with open(spec, "rb") as fh:
        raw = fh.read()
    with open(spec, "wb") as fh:
        fh.write(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="cannot read the specimen file .*specimen.npz"):
        load_specimen(spec)
