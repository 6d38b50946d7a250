"""Malformed TOML scenes (issue 27 items 2 and 4): the named defects give a TypeError / ValueError / OSError naming the
key, and a seeded fuzz of valid scenes (keys deleted, values swapped for other types or bad values, tables turned
into arrays, truncated or corrupted text, binary garbage) gets only a clean result or one of those errors with a
message, never another exception."""
import json
import math
import os
import random

import numpy as np
import pytest

from conftest import REPO
from dem.cli import main
from dem.scene import build_scene, load_scene, load_triaxial_scene

ACCEPTED = (ValueError, TypeError, OSError)


def _value(v):
    """A TOML value (inline tables and arrays: a whole scene fits on one line per top-level key)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(e) for e in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_value(e)}" for k, e in v.items()) + "}"
    raise TypeError(type(v))


def dumps(cfg):
    return "".join(f"{json.dumps(k)} = {_value(v)}\n" for k, v in cfg.items())


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    import trimesh
    d = tmp_path_factory.mktemp("assets")
    trimesh.creation.box(extents=(0.2, 0.2, 0.02)).export(d / "floor.stl")
    np.save(d / "rows.npy", np.tile([0.004, 0.004, 0.003, 0.003, 0.005, 0.004, 1.0, 0.8], (3, 1)))
    (d / "not_a_mesh.toml").write_text('[simulation]\ndt = 1e-5\n')
    (d / "garbage.stl").write_bytes(bytes(random.Random(5).getrandbits(8) for _ in range(400)))
    return d


def _rich(assets):
    """A small scene with every table and key kind of the loader."""
    return {
        "simulation": {"dt": 1e-5, "steps": 10, "gravity": [0.0, 0.0, -9.81], "contact_model": "linear",
                       "damping": 0.2, "threads": 1, "seed": 3, "skin": 0.001, "accuracy": "fast",
                       "tolerances": {"e_l": 1e-3, "max_iter": 40}, "allow_unstable_dt": False,
                       "rolling_model": "epsd2"},
        "materials": {"grains": {"density": 2650.0, "kn": 1e4, "kt": 7e3, "friction": 0.2,
                                 "rolling_friction": 0.1},
                      "walls": {"rigid": True, "friction": 0.1}},
        "walls": [{"type": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0], "material": "walls",
                   "velocity": [0.0, 0.0, 0.0]},
                  {"type": "box", "lo": [-0.1, -0.1, 0.0], "hi": [0.1, 0.1, 0.2], "open_top": True},
                  {"type": "stl", "path": str(assets / "floor.stl"), "scale": 1.0, "offset": [0.0, 0.0, -0.05],
                   "material": "walls"}],
        "particles": [{"radius": 0.005, "position": [0.0, 0.0, 0.05], "velocity": [0.0, 0.0, -0.1],
                       "material": "grains"},
                      {"radii": [0.004, 0.004, 0.003, 0.003, 0.005, 0.004], "eps": [1.0, 0.8],
                       "position": [0.03, 0.0, 0.05], "quaternion": [1.0, 0.0, 0.0, 0.0],
                       "angular_velocity": [0.0, 1.0, 0.0]}],
        "grids": [{"shapes": "sphere", "radius": 0.004, "counts": [2, 2, 1], "lo": [-0.05, -0.05, 0.08],
                   "hi": [0.05, 0.05, 0.1], "material": "grains", "random_orientation": False, "jitter": 0.1},
                  {"shapes": str(assets / "rows.npy"), "counts": [2, 1, 1], "lo": [-0.05, -0.05, 0.12],
                   "hi": [0.05, 0.05, 0.14], "scale": 1.0}],
        "domain": {"lo": [-1.0, -1.0, -1.0], "hi": [1.0, 1.0, 1.0]},
        "output": {"vtp_every": 0, "energy_every": 5, "checkpoint_every": 0, "resolution": 4},
    }


def _triaxial_scene():
    return {"triaxial": {"library": "grains.json", "n": 20, "confining": 1e5, "strain": 0.1, "dt": 1e-5,
                         "strain_rate": 0.01}, "output": {"dir": "out"}}


# --------------------------------------------------------------------------------------------- the named defects
BASE = {"simulation": {"dt": 1e-5}, "particles": [{"radius": 0.01, "position": [0.0, 0.0, 0.02]}]}
GRID = {"shapes": "sphere", "radius": 0.004, "counts": [2, 2, 2], "lo": [0.0, 0.0, 0.0], "hi": [0.1, 0.1, 0.1]}


def _with(**extra):
    return dict(BASE, **extra)


@pytest.mark.parametrize("cfg, err, match", [
    (_with(grids=[{k: v for k, v in GRID.items() if k != "counts"}]), ValueError, r"\[\[grids\]\] #0 needs counts"),
    (_with(grids=[dict(GRID, counts=[0, 2, 2])]), ValueError, r"\[\[grids\]\] #0 counts must be >= 1, got 0"),
    (_with(grids=[dict(GRID, counts=[2, -3, 2])]), ValueError, r"\[\[grids\]\] #0 counts must be >= 1, got -3"),
    (_with(grids=[dict(GRID, counts=[2, 2])]), TypeError, r"counts must be an array of 3 integers"),
    (_with(grids=[dict(GRID, counts=[2, 2.5, 2])]), TypeError, r"counts must be an integer"),
    (_with(grids=[dict(GRID, counts=[10 ** 6] * 3)]), ValueError, r"counts .* make 1000000000000000000 grains"),
    (_with(grids=[dict(GRID, hi=[0.1, 0.0, 0.1])]), ValueError, r"hi must exceed lo"),
    (_with(walls=[{"type": "plane", "normal": [0, 0, 1]}]), ValueError, r"\[\[walls\]\] #0 needs point"),
    (_with(walls=[{"type": "plane", "point": [0, 0, 0]}]), ValueError, r"\[\[walls\]\] #0 needs normal"),
    (_with(walls={"type": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}), TypeError,
     r"walls must be an array of tables: write \[\[walls\]\]"),
    (_with(walls=[{"type": "box", "lo": [0, 0, 0]}]), ValueError, r"\[\[walls\]\] #0 needs hi"),
    (_with(walls=[{"type": "plane", "point": "origin", "normal": [0, 0, 1]}]), TypeError, r"#0 point must be"),
    (_with(particles=[{"radius": 0.01}]), ValueError, r"\[\[particles\]\] #0 needs position"),
    (_with(particles={"radius": 0.01, "position": [0, 0, 0]}), TypeError, r"particles must be an array of tables"),
    (_with(materials={"m": 3}), TypeError, r"\[materials.m\] must be a table"),
    (_with(materials={"m": {"density": "heavy"}}), TypeError, r"\[materials.m\]: density must be a number"),
    (_with(simulation={"dt": "small"}), TypeError, r"\[simulation\]: dt must be a number"),
    (_with(simulation={"dt": 1e-5, "damping": "lots"}), TypeError, r"\[simulation\] damping must be a number"),
    (_with(simulation={"dt": 1e-5, "steps": 2.5}), TypeError, r"\[simulation\] steps must be an integer"),
    (_with(simulation=[1, 2]), TypeError, r"\[simulation\] must be a table"),
    (_with(output={"resolution": 100000}), ValueError, r"\[output\] resolution must be <= 64"),
    (_with(output={"energy_every": -1}), ValueError, r"\[output\] energy_every must be >= 0"),
    (_with(domain={"lo": [0, 0, 0], "hi": [1, 1]}), ValueError, r"\[domain\] hi must have shape"),
])
def test_scene_errors_name_the_key(cfg, err, match):
    with pytest.raises(err, match=match):
        build_scene(cfg)


@pytest.mark.parametrize("name, err, match", [
    ("not_a_mesh.toml", ValueError, r"\[\[walls\]\] #0: cannot read .*not_a_mesh.toml as an STL mesh"),
    ("garbage.stl", ValueError, r"\[\[walls\]\] #0: cannot read .*garbage.stl as an STL mesh"),
    ("missing.stl", FileNotFoundError, r"\[\[walls\]\] #0: no such file: .*missing.stl"),
    (".", FileNotFoundError, r"\[\[walls\]\] #0: no such file"),
])
def test_stl_wall_that_is_not_an_stl(assets, name, err, match):
    with pytest.raises(err, match=match):
        build_scene(_with(walls=[{"type": "stl", "path": name}]), base=str(assets))


def test_grid_shapes_file_unreadable(assets):
    g = dict(GRID, shapes="garbage.stl")
    with pytest.raises(ValueError, match=r"\[\[grids\]\] #0 shapes: cannot read .*garbage.stl"):
        build_scene(_with(grids=[g]), base=str(assets))
    with pytest.raises(FileNotFoundError, match=r"\[\[grids\]\] #0 shapes: no such file"):
        build_scene(_with(grids=[dict(GRID, shapes="nothing.npy")]), base=str(assets))


def test_cli_out_below_a_file(tmp_path, capsys):
    (tmp_path / "file").write_text("mine")
    scene = tmp_path / "s.toml"
    scene.write_text(dumps(BASE))
    rc = main(["run", str(scene), "--steps", "2", "--out", str(tmp_path / "file" / "sub"), "-q"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "cannot be created" in err and "is a file" in err and "Traceback" not in err
    assert (tmp_path / "file").read_text() == "mine"


# --------------------------------------------------------------------------------------------- the fuzz
POOL = [0, -1, 1, 3, 2.5, -2.5, 1e300, -1e300, math.nan, math.inf, -math.inf, True, False, "", "abc", "sphere",
        "paper", "plane", "stl", "x.toml", [], [0], [1, 2], [1, 2, 3], [0.0, 0.0, -1.0], [1, 2, 3, 4, 5, 6],
        [[1]], ["a", "b", "c"], [True, 1, 2], [{}], {}, {"x": 1}, {"type": "plane"}, 2 ** 62, -2 ** 63]


def _slots(obj, path=()):
    """Every (container, key) of a nested dict/list structure."""
    out = []
    items = obj.items() if isinstance(obj, dict) else enumerate(obj)
    for k, v in items:
        out.append((obj, k))
        if isinstance(v, (dict, list)):
            out += _slots(v, path + (k,))
    return out


def _perturb(v, rnd):
    if isinstance(v, bool):
        return not v
    if isinstance(v, (int, float)):
        return rnd.choice([0, -v, v * 1e300 if v else 1e300, math.nan, -1, v + 0.5, int(v) if math.isfinite(v) else 1])
    if isinstance(v, str):
        if v.endswith((".stl", ".npy")):          # a file the scene names: missing, a folder, not what it should be
            return rnd.choice([v + "x", os.path.dirname(v), v.replace("floor.stl", "garbage.stl"),
                               v.replace("floor.stl", "not_a_mesh.toml"), v.replace("rows.npy", "floor.stl")])
        return rnd.choice(["", v + "x", "../" + v, "/nonexistent/" + v, v.upper(), "stl", "sphere"])
    if isinstance(v, list):
        w = list(v)
        op = rnd.randrange(4)
        if op == 0 and w:
            w.pop(rnd.randrange(len(w)))
        elif op == 1:
            w.append(rnd.choice(POOL))
        elif op == 2:
            return w[0] if w else {}
        else:
            return {"0": w}
        return w
    if isinstance(v, dict):
        return rnd.choice([[v], [], list(v), dict(v, unknown_key=1)])
    return v


def mutate(cfg, rnd):
    cfg = json.loads(json.dumps(cfg))      # deep copy (every value of a scene is JSON-able, nan included)
    for _ in range(rnd.randint(1, 3)):
        slots = _slots(cfg)
        if not slots:
            break
        obj, k = rnd.choice(slots)
        op = rnd.randrange(4)
        if op == 0:
            del obj[k]
        elif op == 1:
            obj[k] = json.loads(json.dumps(rnd.choice(POOL)))
        elif op == 2:
            obj[k] = _perturb(obj[k], rnd)
        elif isinstance(obj, dict):
            obj[rnd.choice(["extra", "Counts", "point ", "type"])] = rnd.choice(POOL)
    return cfg


def _corrupt(text, rnd):
    b = bytearray(text.encode())
    op = rnd.randrange(5)
    if op == 0:
        return bytes(b[:rnd.randrange(len(b) + 1)])                                   # truncated
    if op == 1:
        i = rnd.randrange(len(b))
        return bytes(b[:i] + b[i + rnd.randint(1, 40):])                              # a span deleted
    if op == 2:
        i = rnd.randrange(len(b))
        return bytes(b[:i] + bytes(rnd.getrandbits(8) for _ in range(rnd.randint(1, 8))) + b[i:])
    if op == 3:
        for _ in range(rnd.randint(1, 5)):                                            # characters swapped
            b[rnd.randrange(len(b))] = rnd.choice(b"[]{}=\",.#\n 0x-")
        return bytes(b)
    return bytes(rnd.getrandbits(8) for _ in range(rnd.randint(0, 300)))              # binary garbage


def _check(path, run_small):
    """Load (and, when small, run 2 steps of) a scene: a clean result or an accepted error with a message."""
    try:
        if load_triaxial_scene(path) is not None:
            return "ok"
        sim, opts = load_scene(path)
        if run_small and sim.n_particles <= 50:
            sim.run(2, progress=False)
        return "ok"
    except ACCEPTED as exc:
        assert str(exc).strip(), f"{type(exc).__name__} without a message for {path.read_bytes()[:2000]!r}"
        return type(exc).__name__
    except Exception as exc:  # noqa: BLE001 -- the point of the test
        pytest.fail(f"{type(exc).__name__}: {exc}\nscene:\n{path.read_bytes()[:4000]!r}")


def test_fuzz_scene_loader(tmp_path, assets, caplog):
    rnd = random.Random(2027)
    scenes = [_rich(assets), _triaxial_scene()]
    texts = [(REPO / "data" / "scenes" / f).read_text() for f in ("sphere_drop.toml", "packing_paper.toml")]
    import tomllib
    scenes += [tomllib.loads(t) for t in texts]
    texts.append(dumps(_rich(assets)))
    path = tmp_path / "scene.toml"
    seen = {}
    for trial in range(1200):
        if trial % 3 == 2:
            path.write_bytes(_corrupt(rnd.choice(texts), rnd))
        else:
            base = scenes[trial % len(scenes)]
            path.write_text(dumps(mutate(base, rnd)))
        caplog.clear()
        out = _check(path, run_small=trial % 5 == 0)
        seen[out] = seen.get(out, 0) + 1
    # the fuzz reaches every outcome: clean scenes and each kind of refusal
    assert seen.get("ok", 0) > 20 and seen.get("ValueError", 0) > 50 and seen.get("TypeError", 0) > 20, seen
    assert seen.get("FileNotFoundError", 0) > 0, seen


def test_huge_quaternion_is_normalised():
    # found by the fuzz: |q|^2 overflowed, the zero quaternion then failed the run with a confusing error
    import dem
    row = [0.01, 0.01, 0.01, 0.01, 0.02, 0.01, 1.0, 1.0]
    for build in ("one", "many"):
        sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
        ref = dem.Simulation(dt=1e-5, gravity=(0, 0, 0))
        if build == "one":
            sim.add_particle(row, (0, 0, 0), quaternion=(1e300, 1e300, 0, 0))
            ref.add_particle(row, (0, 0, 0), quaternion=(1, 1, 0, 0))
        else:
            sim.add_particles([row], [(0, 0, 0)], quaternions=[(1e300, 1e300, 0, 0)])
            ref.add_particles([row], [(0, 0, 0)], quaternions=[(1, 1, 0, 0)])
        sim.run(1)
        ref.run(1)
        assert np.allclose(sim.quaternions, ref.quaternions, atol=1e-15)


@pytest.mark.parametrize("normal", [(1e300, 1e300, 0.0), (1e-300, 1e-300, 0.0)])
def test_extreme_wall_normal_keeps_its_direction(normal):
    # found by the fuzz: |n|^2 overflowed and the plane got the normal (0, 0, 0), silently (or underflowed: refused)
    import dem
    sim = dem.Simulation(dt=1e-5)
    sim.add_wall((0, 0, 0), normal)
    assert np.allclose(sim.wall_normals, [[2 ** -0.5, 2 ** -0.5, 0.0]], atol=1e-15)
