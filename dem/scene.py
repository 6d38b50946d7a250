"""TOML scenes: ``dem run scene.toml`` builds exactly the same thing as the Python API.

Layout (all tables optional except ``[simulation]`` and at least one particle source)::

    [simulation]
    dt = 5e-5
    steps = 20000
    gravity = [0, 0, -9.81]
    contact_model = "linear"          # or "hertz_mindlin"
    rolling_model = "epsd2"           # rolling resistance of the pairs with rolling_friction > 0 (dem.laws)
    damping = 0.3                     # local damping
    accuracy = "balanced"             # narrow-phase preset: "fast" | "balanced" | "precise"
    allow_unstable_dt = false         # run even above the estimated critical time step (dem run --force-dt)
    threads = 1
    seed = 0

    [materials.grains]                # any name; keys of dem.Material (or rigid = true)
    density = 2650
    kn = 1e5
    kt = 7e4
    friction = 0.1
    rolling_friction = 0.0            # mu_r (0: no rolling resistance; a pair uses the smaller value)

    [[walls]]                         # type = "plane" | "box" | "stl"
    type = "box"
    lo = [0, 0, 0]
    hi = [1, 1, 4]
    material = "walls"

    [[particles]]                     # one particle: radius = r (sphere) or radii = [6] + eps = [2]
    radius = 0.05
    position = [0.5, 0.5, 1.0]

    [[grids]]                         # a grid of grains: shapes from "sphere", "paper" or a params file
    shapes = "paper"                  # "paper" (section 6.1 random PSEs), "sphere" (with radius), or a path
    counts = [5, 5, 20]
    lo = [0, 0, 0]
    hi = [1, 1, 4]
    material = "grains"
    random_orientation = true

    [domain]                          # optional: grains that leave it are reported (a logged warning and
    lo = [-1, -1, -1]                 # grains_left_domain in dem run's summary.json); contacts are found
    hi = [2, 2, 6]                    # wherever the grains are

    [output]
    dir = "out"
    vtp_every = 1000
    energy_every = 100
    checkpoint_every = 0

Relative paths are resolved against the scene file's folder. Every value is checked where it is read: a missing,
mistyped or invalid one is a TypeError or ValueError naming its table and key (``[[grids]] #0 needs counts``), a
file the scene names that is absent or unreadable (an STL wall that is not an STL mesh) a FileNotFoundError or
ValueError naming the file.

A **triaxial scene** has a ``[triaxial]`` table instead (and no other table but ``[output]``): ``dem run scene.toml``
then does what ``dem triaxial`` does (:func:`dem.triaxial.run_triaxial`: expansion packing, consolidation, shear;
rerunning it resumes)::

    [triaxial]
    library = "grains.json"           # grain library (morpho library, fit results, .npy/.csv rows)
    n = 2000
    confining = 100e3                 # Pa
    strain = 0.4
    strain_rate = 0.01                # and any other field of dem.triaxial.TriaxialConfig
    dt = 1e-5

    [output]
    dir = "triax"                     # or out = "..." in [triaxial]
"""
import logging
import os

import numpy as np

from morpho.transforms import random_quaternions
from morpho.validate import check_int, check_real

from . import demo
from ._vecmath import vec as _checked_vec
from .materials import Material
from .simulation import Simulation
from .triaxial import TriaxialConfig, run_triaxial
from .writers import CheckpointWriter, EnergyWriter, VTPWriter

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

logger = logging.getLogger(__name__)

__all__ = ["load_scene", "run_scene", "build_scene", "load_triaxial_scene"]


def _toml_load(path):
    with open(path, "rb") as fh:
        return tomllib.load(fh)


def _read_scene(path):
    """The parsed TOML of the scene file ``path`` (FileNotFoundError / ValueError naming it)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"scene file not found: {path}")
    try:
        return _toml_load(path)
    except Exception as exc:  # tomllib.TOMLDecodeError
        raise ValueError(f"{path}: invalid TOML: {exc}") from None


def _check_keys(table, allowed, where):
    _table(table, where)
    extra = set(table) - set(allowed)
    if extra:
        raise ValueError(f"{where}: unknown keys {sorted(extra)}")


# --------------------------------------------------------------------------------------------- validation helpers
# every value of a scene is checked where it is read: a TypeError / ValueError (OSError for files) naming the key

def _kind(v):
    """The TOML name of a value's type (for messages)."""
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, (int, float)):
        return f"the number {v!r}"
    return f"a {type(v).__name__}"


def _table(v, where):
    if not isinstance(v, dict):
        raise TypeError(f"{where} must be a table, got {_kind(v)}")
    return v


def _tables(cfg, key):
    """The array of tables ``[[key]]`` (empty when absent)."""
    v = cfg.get(key, [])
    if isinstance(v, dict):
        raise TypeError(f"{key} must be an array of tables: write [[{key}]] before each entry, not [{key}]")
    if not isinstance(v, list):
        raise TypeError(f"{key} must be an array of tables ([[{key}]]), got {_kind(v)}")
    for k, t in enumerate(v):
        if not isinstance(t, dict):
            raise TypeError(f"[[{key}]] #{k} must be a table, got {_kind(t)}")
    return v


def _need(table, key, where):
    if key not in table:
        raise ValueError(f"{where} needs {key}")
    return table[key]


def _int(v, name, lo=0):
    return check_int(v, name, lo=lo)


def _bool(v, name):
    if not isinstance(v, bool):
        raise TypeError(f"{name} must be true or false, got {_kind(v)}")
    return v


def _str(v, name):
    if not isinstance(v, str):
        raise TypeError(f"{name} must be a string, got {_kind(v)}")
    return v


def _num(v, name, lo=None, lo_open=True):
    return check_real(v, name, lo=lo, lo_open=lo_open)


def _vec(v, name, n=3):
    if isinstance(v, (str, dict)) or (isinstance(v, list) and any(isinstance(e, (bool, str, list, dict))
                                                                  for e in v)):
        raise TypeError(f"{name} must be an array of {n} numbers, got {_kind(v)}")
    return _checked_vec(v, name, n)


def _where(where, fn, *args, **kw):
    """``fn(*args, **kw)`` with its TypeError / ValueError prefixed by ``where`` (the scene key)."""
    try:
        return fn(*args, **kw)
    except (TypeError, ValueError) as exc:
        msg = str(exc) or type(exc).__name__
        if msg.startswith(where):
            raise
        raise (TypeError if isinstance(exc, TypeError) else ValueError)(f"{where}: {msg}") from None


def _read_file(path, what, where, reader):
    """``reader(path)`` of a file the scene names: FileNotFoundError when it is absent, ValueError naming it when
    it cannot be read (whatever the reader raised)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{where}: no such file: {path}")
    try:
        return reader(path)
    except MemoryError:
        raise
    except Exception as exc:  # a third-party parser of an arbitrary user file
        raise ValueError(f"{where}: cannot read {path} as {what}: {exc or type(exc).__name__}") from None


def _load_stl(path):
    import trimesh
    m = trimesh.load(path, file_type="stl", force="mesh")
    v = np.asarray(getattr(m, "vertices", ()), float)
    f = np.asarray(getattr(m, "faces", ()))
    if f.ndim != 2 or f.shape[1:] != (3,) or len(f) == 0 or v.ndim != 2 or v.shape[1:] != (3,):
        raise ValueError("no triangles in it")
    if not np.all(np.isfinite(v)):
        raise ValueError("non-finite vertices")
    return v, f


# a [[grids]] table builds at most this many grains (a typo in counts would otherwise exhaust the memory)
MAX_GRID_GRAINS = 10_000_000


def load_scene(path, allow_unstable_dt=None):
    """Parse a scene file; returns ``(simulation, run_options)`` where run_options holds steps and output.
    ``allow_unstable_dt`` (bool) overrides the scene's ``[simulation] allow_unstable_dt``."""
    path = os.fspath(path)
    cfg = _read_scene(path)
    if allow_unstable_dt is not None and isinstance(cfg.get("simulation"), dict) and allow_unstable_dt:
        cfg["simulation"]["allow_unstable_dt"] = True
    return build_scene(cfg, base=os.path.dirname(os.path.abspath(path)))


def load_triaxial_scene(path):
    """The ``[triaxial]`` table of a scene file: ``(library, out_dir, config)`` with the library path and the
    output folder resolved against the scene's folder and a :class:`dem.triaxial.TriaxialConfig`; ``None`` when
    the scene has no ``[triaxial]`` table."""
    path = os.fspath(path)
    cfg = _read_scene(path)
    if "triaxial" not in cfg:
        return None
    return triaxial_from_dict(cfg, base=os.path.dirname(os.path.abspath(path)))


def triaxial_from_dict(cfg, base="."):
    """``(library, out_dir, TriaxialConfig)`` of a parsed triaxial scene (see the module docstring)."""
    _check_keys(cfg, {"triaxial", "output"}, "a triaxial scene")
    t = dict(_table(cfg["triaxial"], "[triaxial]"))
    lib = t.pop("library", None)
    if not isinstance(lib, str):
        raise ValueError("[triaxial] needs library = \"path of a grain library\"")
    out = t.pop("out", None)
    o = cfg.get("output", {})
    _check_keys(o, {"dir"}, "[output] of a triaxial scene")
    out = out if out is not None else o.get("dir")
    if not isinstance(out, str):
        raise ValueError("a triaxial scene needs the output folder: [triaxial] out = \"...\" or [output] dir")

    def p(rel):
        return rel if os.path.isabs(rel) else os.path.join(base, rel)
    try:
        config = TriaxialConfig.from_dict(t)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"[triaxial]: {exc}") from None
    return p(lib), p(out), config


def build_scene(cfg, base="."):
    """Build a :class:`Simulation` from a parsed scene dict (see the module docstring).

    Raises
    ------
    TypeError, ValueError
        Naming the table and key of a missing, mistyped or invalid value.
    OSError
        A file the scene names (STL wall, grid shapes) is missing.
    """
    if isinstance(cfg, dict) and "triaxial" in cfg:
        raise ValueError("a [triaxial] scene runs the triaxial pipeline: use run_scene or dem run (or "
                         "dem.triaxial.run_triaxial)")
    if not isinstance(cfg, dict) or "simulation" not in cfg:
        raise ValueError("a scene needs a [simulation] table")
    _check_keys(cfg, {"simulation", "materials", "walls", "particles", "grids", "output", "domain"}, "scene")
    s = cfg["simulation"]
    _check_keys(s, {"dt", "steps", "gravity", "contact_model", "damping", "threads", "seed", "skin", "tolerances",
                    "accuracy", "allow_unstable_dt", "rolling_model"}, "[simulation]")
    where = "[simulation]"
    if "dt" not in s:
        raise ValueError("[simulation] needs dt")
    for key in ("contact_model", "accuracy", "rolling_model"):
        if key in s:
            _str(s[key], f"{where} {key}")
    tol = s.get("tolerances")
    if tol is not None:
        _check_keys(tol, {"e_l", "e_m", "e_c", "max_iter", "gjk_max_iter"}, f"{where} tolerances")
        tol = {k: (_int(v, f"{where} tolerances.{k}", lo=1) if k.endswith("max_iter")
                   else _num(v, f"{where} tolerances.{k}", lo=0.0)) for k, v in tol.items()}
    steps = _int(s.get("steps", 0), f"{where} steps")
    seed = _int(s.get("seed", 0), f"{where} seed")
    dom = None
    if "domain" in cfg:
        d = cfg["domain"]
        _check_keys(d, {"lo", "hi"}, "[domain]")
        dom = (_vec(_need(d, "lo", "[domain]"), "[domain] lo"), _vec(_need(d, "hi", "[domain]"), "[domain] hi"))
    sim = _where(where, Simulation, dt=s["dt"], gravity=_vec(s.get("gravity", (0.0, 0.0, -9.81)), f"{where} gravity"),
                 contact_model=s.get("contact_model", "linear"),
                 damping=_num(s.get("damping", 0.0), f"{where} damping", lo=0.0, lo_open=False),
                 skin=None if s.get("skin") is None else _num(s["skin"], f"{where} skin", lo=0.0),
                 threads=s.get("threads", 1), tolerances=tol, accuracy=s.get("accuracy", "balanced"),
                 allow_unstable_dt=_bool(s.get("allow_unstable_dt", False), f"{where} allow_unstable_dt"),
                 rolling_model=s.get("rolling_model", "epsd2"))
    if dom is not None:
        _where("[domain]", setattr, sim, "domain", dom)
    mats = {}
    for name, d in _table(cfg.get("materials", {}), "[materials]").items():
        w = f"[materials.{name}]"
        _table(d, w)
        mats[name] = _where(w, Material.from_dict, dict(d, name=_str(d.get("name", name), f"{w} name")))

    def mat(name, where):
        if name is None:
            return None
        _str(name, f"{where} material")
        if name not in mats:
            raise ValueError(f"{where}: unknown material {name!r} (defined: {sorted(mats)})")
        return mats[name]

    def p(rel, key):
        rel = _str(rel, key)
        return rel if os.path.isabs(rel) else os.path.join(base, rel)

    for k, w in enumerate(_tables(cfg, "walls")):
        where = f"[[walls]] #{k}"
        t = _str(w.get("type", "plane"), f"{where} type")
        if t == "plane":
            _check_keys(w, {"type", "point", "normal", "material", "velocity"}, where)
            _where(where, sim.add_wall, _vec(_need(w, "point", where), f"{where} point"),
                   _vec(_need(w, "normal", where), f"{where} normal"), mat(w.get("material"), where),
                   _vec(w.get("velocity", (0.0, 0.0, 0.0)), f"{where} velocity"))
        elif t == "box":
            _check_keys(w, {"type", "lo", "hi", "material", "open_top"}, where)
            _where(where, sim.add_box, _vec(_need(w, "lo", where), f"{where} lo"),
                   _vec(_need(w, "hi", where), f"{where} hi"),
                   mat(w.get("material"), where), open_top=_bool(w.get("open_top", False), f"{where} open_top"))
        elif t == "stl":
            _check_keys(w, {"type", "path", "material", "velocity", "scale", "offset"}, where)
            v, f = _read_file(p(_need(w, "path", where), f"{where} path"), "an STL mesh", where, _load_stl)
            v = v * _num(w.get("scale", 1.0), f"{where} scale", lo=0.0) \
                + _vec(w.get("offset", (0.0, 0.0, 0.0)), f"{where} offset")
            _where(where, sim.add_mesh, (v, f), mat(w.get("material"), where),
                   _vec(w.get("velocity", (0.0, 0.0, 0.0)), f"{where} velocity"))
        else:
            raise ValueError(f"{where}: type must be 'plane', 'box' or 'stl', got {t!r}")
    for k, q in enumerate(_tables(cfg, "particles")):
        where = f"[[particles]] #{k}"
        _check_keys(q, {"radius", "radii", "eps", "position", "quaternion", "velocity", "angular_velocity",
                        "material"}, where)
        if "radius" in q:
            shape = _num(q["radius"], f"{where} radius", lo=0.0)
        elif "radii" in q and "eps" in q:
            shape = np.concatenate([_vec(q["radii"], f"{where} radii", 6), _vec(q["eps"], f"{where} eps", 2)])
        else:
            raise ValueError(f"{where}: give radius, or radii (6) and eps (2)")
        _where(where, sim.add_particle, shape, _vec(_need(q, "position", where), f"{where} position"),
               _vec(q.get("quaternion", (1.0, 0.0, 0.0, 0.0)), f"{where} quaternion", 4),
               _vec(q.get("velocity", (0.0, 0.0, 0.0)), f"{where} velocity"),
               _vec(q.get("angular_velocity", (0.0, 0.0, 0.0)), f"{where} angular_velocity"),
               mat(q.get("material"), where))
    for k, g in enumerate(_tables(cfg, "grids")):
        where = f"[[grids]] #{k}"
        _check_keys(g, {"shapes", "radius", "counts", "lo", "hi", "material", "random_orientation", "jitter",
                        "scale"}, where)
        counts = _need(g, "counts", where)
        if not isinstance(counts, list) or len(counts) != 3:
            raise TypeError(f"{where} counts must be an array of 3 integers (grains along x, y, z), got "
                            f"{_kind(counts)}{f' of {len(counts)}' if isinstance(counts, list) else ''}")
        counts = [_int(c, f"{where} counts", lo=1) for c in counts]
        n = counts[0] * counts[1] * counts[2]
        if n > MAX_GRID_GRAINS:
            raise ValueError(f"{where} counts {counts} make {n} grains (more than {MAX_GRID_GRAINS})")
        lo = _vec(_need(g, "lo", where), f"{where} lo")
        hi = _vec(_need(g, "hi", where), f"{where} hi")
        if not np.all(hi > lo):
            raise ValueError(f"{where}: hi must exceed lo on every axis, got lo {lo.tolist()}, hi {hi.tolist()}")
        jitter = _num(g.get("jitter", 0.0), f"{where} jitter", lo=0.0, lo_open=False)
        scale = _num(g.get("scale", 1.0), f"{where} scale", lo=0.0)
        rng = np.random.default_rng(seed + k)
        spacing = (hi - lo) / np.asarray(counts)
        # grid indices (i, j, l), i fastest
        idx = np.indices((counts[2], counts[1], counts[0])).reshape(3, -1).T[:, ::-1]
        pos = lo + (idx + 0.5) * spacing + rng.uniform(-1, 1, (n, 3)) * jitter * spacing
        src = _str(g.get("shapes", "sphere"), f"{where} shapes")
        if src == "sphere":
            if "radius" not in g:
                raise ValueError(f"{where}: shapes = 'sphere' needs radius")
            rows = np.tile([_num(g["radius"], f"{where} radius", lo=0.0)] * 6 + [1.0, 1.0], (n, 1))
        elif src == "paper":
            rows = demo.paper_shapes(n, seed=seed + k)
        else:
            rows, _ = _read_file(p(src, f"{where} shapes"), "a grain library or (n, 8) parameter rows",
                                 f"{where} shapes", demo.load_shape_rows)
            if len(rows) == 0:
                raise ValueError(f"{where} shapes: {src} holds no grains")
            rows = rows[np.resize(np.arange(len(rows)), n)]
        rows = rows.copy()
        rows[:, :6] *= scale
        quats = None
        if _bool(g.get("random_orientation", True), f"{where} random_orientation"):
            quats = random_quaternions(n, seed=rng.integers(1 << 31))
        _where(where, sim.add_particles, rows, pos, quats, mat(g.get("material"), where))
    if sim.n_particles == 0:
        raise ValueError("the scene defines no particles ([[particles]] or [[grids]])")
    out = dict(_table(cfg.get("output", {}), "[output]"))
    _check_keys(out, {"dir", "vtp_every", "energy_every", "checkpoint_every", "resolution"}, "[output]")
    if "dir" in out:
        out["dir"] = p(out["dir"], "[output] dir")
    for key in ("vtp_every", "energy_every", "checkpoint_every"):
        if key in out:
            out[key] = _int(out[key], f"[output] {key}")
    if "resolution" in out:
        out["resolution"] = _int(out["resolution"], "[output] resolution", lo=2)
        if out["resolution"] > 64:
            raise ValueError(f"[output] resolution must be <= 64 (12 x resolution^2 triangles per grain), got "
                             f"{out['resolution']}")
    opts = {"steps": steps, "output": out}
    return sim, opts


def run_scene(path, steps=None, out_dir=None, progress=None, allow_unstable_dt=False):
    """Load and run a scene file; returns the :class:`Simulation` (outputs as configured in ``[output]``).
    ``allow_unstable_dt=True`` runs even above the estimated critical time step. A triaxial scene (a
    ``[triaxial]`` table) runs :func:`dem.triaxial.run_triaxial` (resuming a run in its folder) and returns the
    final simulation; ``steps`` does not apply to it and ``progress`` is its event callback."""
    tri = load_triaxial_scene(path)
    if tri is not None:
        lib, out, config = tri
        return run_triaxial(lib, out_dir if out_dir is not None else out, config,
                            progress=progress if callable(progress) else None)["simulation"]
    sim, opts = load_scene(path, allow_unstable_dt=allow_unstable_dt or None)
    out = opts["output"]
    if out_dir is not None:
        out["dir"] = os.fspath(out_dir)
    n = opts["steps"] if steps is None else int(steps)
    writers = []
    d = out.get("dir")
    if d:
        os.makedirs(d, exist_ok=True)
        if out.get("vtp_every", 0):
            writers.append(VTPWriter(os.path.join(d, "vtp"), int(out["vtp_every"]),
                                     resolution=int(out.get("resolution", 6))))
        ev = out.get("energy_every", max(1, n // 200) if n else 0)
        if ev:
            writers.append(EnergyWriter(os.path.join(d, "energies.csv"), int(ev),
                                        plot=os.path.join(d, "energies.png")))
        if out.get("checkpoint_every", 0):
            writers.append(CheckpointWriter(os.path.join(d, "checkpoints"), int(out["checkpoint_every"])))
    sim.run(n, writers=writers, progress=progress)
    if d:
        sim.save_checkpoint(os.path.join(d, "final.npz"))
    return sim
