"""Atomic writes and the output policy (:mod:`morpho._atomic`): written files respect the umask and keep the mode
of the file they replace, temporaries of a killed run are removed, and inputs are protected even with ``force``."""
import os
import stat
import time

import pytest

from morpho._atomic import TMP_TAG, atomic_open, atomic_write_text, output_policy


def test_output_policy_protects_inputs_even_with_force(tmp_path):
    inp = tmp_path / "in.txt"
    inp.write_text("input")
    link = tmp_path / "link.txt"
    os.symlink(inp, link)
    with output_policy([inp], force=True):
        for target in (inp, link, tmp_path / "." / "in.txt"):
            with pytest.raises(ValueError, match="it is an input"):
                atomic_write_text(target, "x")
        atomic_write_text(tmp_path / "out.txt", "a")
        atomic_write_text(tmp_path / "out.txt", "b")  # the command may rewrite its own output
    assert inp.read_text() == "input" and (tmp_path / "out.txt").read_text() == "b"
    with output_policy([inp], force=False):
        with pytest.raises(FileExistsError, match="pass --force"):
            atomic_write_text(tmp_path / "out.txt", "c")


def test_atomic_write_respects_umask_and_existing_mode(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "new.txt", "x")
        assert stat.S_IMODE(os.stat(tmp_path / "new.txt").st_mode) == 0o640  # mkstemp alone gives 0600
    finally:
        os.umask(old)
    p = tmp_path / "kept.txt"
    p.write_text("x")
    os.chmod(p, 0o604)
    atomic_write_text(p, "y")
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o604 and p.read_text() == "y"


def test_leftover_temporaries_of_a_killed_run_are_removed(tmp_path):
    target = tmp_path / "out.json"
    dead = 2 ** 22 + 12345  # above the default pid_max: no such process
    while True:
        try:
            os.kill(dead, 0)
            dead += 1
        except ProcessLookupError:
            break
        except PermissionError:
            dead += 1
    stale = tmp_path / f".out.json{TMP_TAG}{dead}-abcd1234.json"
    mine_old = tmp_path / f".out.json{TMP_TAG}{os.getpid()}-efgh5678.json"
    live = tmp_path / f".out.json{TMP_TAG}1-ijkl9012.json"  # pid 1 is alive: maybe writing right now
    other = tmp_path / f".other.json{TMP_TAG}{dead}-mnop3456.json"
    past = time.time() - 3600
    for f in (stale, mine_old, live, other):
        f.write_text("partial")
        os.utime(f, (past, past))
    atomic_write_text(target, "{}")
    assert target.read_text() == "{}"
    assert not stale.exists() and not mine_old.exists()
    assert live.exists() and other.exists()  # another live writer's file and other targets are left alone
    # a failing write leaves nothing behind, and the names are recognisable
    with pytest.raises(RuntimeError):
        with atomic_open(tmp_path / "fail.txt") as fh:
            fh.write("half")
            names = [p.name for p in tmp_path.iterdir() if p.name.startswith(".fail.txt" + TMP_TAG)]
            assert len(names) == 1
            raise RuntimeError
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".fail.txt")]
