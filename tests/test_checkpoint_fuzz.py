"""Fuzz (seeded random, 400 cases, a few seconds) of the checkpoint and run-record loaders: :func:`dem.state.restore`,
:meth:`dem.Simulation.load_checkpoint`, the triaxial checkpoint reader and :func:`dem.triaxial.run_triaxial`'s resume
path, fed truncated or random files, archives with missing, misshapen, wrong-dtype, out-of-range or NaN arrays,
broken ``meta`` records, and malformed ``config.json`` / ``log.csv``. Accepted: a clean result (a restored
simulation that runs) or a ValueError / TypeError / OSError with a message; never another exception (issue 27)."""
import io
import json
import os
import shutil

import numpy as np
import pytest

import dem
from dem.state import restore
from dem.geomech.config import TriaxialConfig
from dem.geomech.records import load_checkpoint
from dem.geomech.triaxial import run_triaxial

from test_triaxial import FAST, _spheres

CLEAN = (ValueError, TypeError, OSError)

TINY = dict(FAST, strain=0.001, consolidation_max_steps=300, allow_unconsolidated=True, checkpoint_every=200,
            expansion_stages=1, expansion_growth_steps=150, expansion_relax_steps=50)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A finished 12-sphere triaxial run (walls, servo and strain-rate updaters in its checkpoint)."""
    out = tmp_path_factory.mktemp("fuzz") / "run"
    lib = _spheres(12)
    cfg = TriaxialConfig(n=12, **TINY)
    run_triaxial(lib, out, cfg)
    return lib, cfg, str(out)


@pytest.fixture(scope="module")
def bases(tiny_run):
    """Valid snapshots to mutate: the triaxial checkpoint, and a periodic cell with a cell servo."""
    _, _, out = tiny_run
    with np.load(os.path.join(out, "checkpoint.npz")) as z:
        tri = {k: z[k] for k in z.files}
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), cell=dem.PeriodicCell((0, 0, 0), (0.01, 0.01, 0.01)))
    rng = np.random.default_rng(0)
    sim.add_particles(np.tile([1e-3] * 6 + [1.0, 1.0], (8, 1)), rng.uniform(0.001, 0.009, (8, 3)))
    sim.add_updater(dem.CellServo(stress=1e3, gain=1e-6, max_strain_rate=1.0, every=1))
    sim.run(20)
    return [tri, sim.state.snapshot()]


def _accept(fn, what):
    """Run ``fn``; a clean result or a clean error passes, anything else fails naming the mutation."""
    try:
        out = fn()
    except CLEAN as exc:
        assert str(exc).strip(), f"{what}: {type(exc).__name__} without a message"
        return None
    except Exception as exc:    # noqa: BLE001 (the point of the test)
        pytest.fail(f"{what}: {type(exc).__name__}: {exc}")
    return out


def _mutate(d, rng):
    """A mutated copy of snapshot ``d`` and a description of the mutation."""
    d = dict(d)
    keys = sorted(d)
    k = keys[rng.integers(len(keys))]
    a = d[k]
    op = rng.choice(["drop", "shape", "dtype", "nan", "value", "empty", "scalar", "meta", "meta"])
    if not isinstance(a, np.ndarray) or (a.dtype.kind not in "fiub" and op in ("shape", "dtype", "nan", "value")):
        op = "meta"
    if op == "drop":
        del d[k]
    elif op == "shape":
        choices = [lambda x: x[:-1] if x.ndim and len(x) else x[None], lambda x: x.reshape(-1),
                   lambda x: np.concatenate([x, x[:1]]) if x.ndim and len(x) else x[None],
                   lambda x: x[..., :-1] if x.ndim > 1 else x[:, None], lambda x: x[None]]
        d[k] = choices[rng.integers(len(choices))](a)
    elif op == "dtype":
        dt = [np.float32, np.int8, bool, np.complex128, "<U3", "S3", np.uint64][rng.integers(7)]
        d[k] = np.zeros(a.shape, dt) if dt in ("<U3", "S3") else a.astype(dt)
    elif op in ("nan", "value"):
        if a.size == 0 or a.dtype.kind not in "fiub":
            d[k] = np.array(np.nan)
        else:
            b = a.astype(np.float64 if op == "nan" or a.dtype.kind == "f" else np.int64).copy()
            flat = b.reshape(-1)
            vals = [np.nan, np.inf, -np.inf] if op == "nan" else (
                [-1, 2 ** 31 - 1, -2 ** 40, 7] if b.dtype.kind == "i" else [-1.0, 0.0, 1e300, -1e-300])
            flat[rng.integers(flat.size)] = vals[rng.integers(len(vals))]
            d[k] = b
    elif op == "empty":
        d[k] = np.zeros((0,) + a.shape[1:], a.dtype) if a.ndim else np.zeros(0)
    elif op == "scalar":
        d[k] = np.array(1.5)
    else:
        mk = "meta" if "triaxial_meta" not in d or rng.random() < 0.5 else "triaxial_meta"
        if mk not in d:
            return d, f"{op} {k} (no {mk})"
        try:
            meta = json.loads(str(d[mk]))
        except ValueError:      # (already damaged by an earlier mutation)
            d[mk] = np.array("{")
            return d, f"{op} {mk} cut"
        kind = rng.integers(4)
        path = []
        if kind == 0:
            d[mk] = np.array(str(d[mk])[: rng.integers(1, len(str(d[mk])))])      # cut JSON
        elif kind == 1:
            d[mk] = np.array(json.dumps([1, 2]))
        else:
            target = meta
            while isinstance(target, dict) and target and rng.random() < 0.6:
                sub = sorted(target)[rng.integers(len(target))]
                if not isinstance(target[sub], (dict, list)) or not target[sub]:
                    break
                if isinstance(target[sub], list):
                    break
                path.append(sub)
                target = target[sub]
            if isinstance(target, dict) and target:
                sub = sorted(target)[rng.integers(len(target))]
                if kind == 2:
                    del target[sub]
                else:
                    target[sub] = [None, "x", [], {}, -1, 1e308, [1, 2, 3], {"$float": "nan"}][rng.integers(8)]
                path.append(sub)
            d[mk] = np.array(json.dumps(meta))
        k = f"{mk}:{kind}:{'.'.join(path)}"
    return d, f"{op} {k}"


def _npz_bytes(d):
    buf = io.BytesIO()
    np.savez(buf, **d)
    return buf.getvalue()


def _damage_bytes(raw, rng):
    op = rng.integers(4)
    if op == 0:
        return raw[: rng.integers(len(raw))], "truncated"
    if op == 1:
        return rng.bytes(int(rng.integers(0, 2000))), "random bytes"
    if op == 2:
        b = bytearray(raw)
        for _ in range(int(rng.integers(1, 20))):
            b[rng.integers(len(b))] = int(rng.integers(256))
        return bytes(b), "flipped bytes"
    return raw[:22] + b"\0" * 50, "header only"


def _load_all(path, d, is_tri, what):
    """The three loaders on a mutated snapshot ``d`` (dict) and its file ``path``; a restored simulation must run."""
    def run_restored():
        sim = restore(dict(d), source=what)
        sim.run(2)
        return sim
    if d is not None:
        _accept(run_restored, what + " (restore)")

    def load():
        sim = dem.Simulation.load_checkpoint(path)
        sim.run(2)
    _accept(load, what + " (load_checkpoint)")
    if is_tri:
        _accept(lambda: load_checkpoint(path), what + " (triaxial checkpoint)")


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")     # (radii of 1e300)
def test_fuzz_checkpoint_loaders(bases, tmp_path):
    rng = np.random.default_rng(20271)
    path = str(tmp_path / "c.npz")
    cases = 0
    while cases < 400:
        base = bases[cases % len(bases)]
        is_tri = "triaxial_meta" in base
        if rng.random() < 0.25:
            raw, what = _damage_bytes(_npz_bytes(base), rng)
            d = None
        else:
            d, what = _mutate(base, rng)
            if rng.random() < 0.3:
                d, w2 = _mutate(d, rng)
                what += " + " + w2
            raw = _npz_bytes(d)
        with open(path, "wb") as fh:
            fh.write(raw)
        _load_all(path, d, is_tri, f"case {cases}: {what}")
        cases += 1


def test_unmutated_bases_restore(bases, tmp_path):
    """(the fuzz starts from valid snapshots: they restore and run)"""
    for d in bases:
        restore(dict(d)).run(2)


def test_fuzz_run_records_on_resume(tiny_run, tmp_path):
    """Malformed config.json, log.csv and checkpoint files in a run folder, then the same run_triaxial call: a
    clean result or a clean error."""
    lib, cfg, ref = tiny_run
    rng = np.random.default_rng(7)
    with open(os.path.join(ref, "config.json")) as fh:
        record = json.load(fh)
    with open(os.path.join(ref, "log.csv"), "rb") as fh:
        log = fh.read()
    with open(os.path.join(ref, "checkpoint.npz"), "rb") as fh:
        ckpt = fh.read()
    variants = [("config.json", b""), ("config.json", b"\xff\xfe garbage"), ("config.json", b"[1, 2]"),
                ("config.json", b'{"format": "dem-triaxial-1"}'), ("config.json", b"NaN"),
                ("config.json", json.dumps(dict(record, config=dict(record["config"], n="many"))).encode()),
                ("config.json", json.dumps(dict(record, grains=5)).encode()),
                ("config.json", json.dumps(dict(record, provisional=True)).encode()),
                ("config.json", json.dumps(dict(record, config=[1])).encode()),
                ("log.csv", b""), ("log.csv", log[: len(log) // 2]), ("log.csv", log.replace(b",", b";", 3)),
                ("log.csv", b"\xff" * 64), ("summary.json", b"{not json"), ("summary.json", b"NaN"),
                ("checkpoint.npz", ckpt[: len(ckpt) // 3]), ("checkpoint.npz", b""),
                ("checkpoint.npz", rng.bytes(3000)), ("checkpoint.prev.npz", b"PK\x03\x04")]
    for k, (name, data) in enumerate(variants):
        out = str(tmp_path / f"v{k}")
        shutil.copytree(ref, out)
        with open(os.path.join(out, name), "wb") as fh:
            fh.write(data)
        _accept(lambda: run_triaxial(lib, out, cfg), f"{name} = {data[:40]!r}")
