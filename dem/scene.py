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

    [output]
    dir = "out"
    vtp_every = 1000
    energy_every = 100
    checkpoint_every = 0

Relative paths are resolved against the scene file's folder.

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

from .materials import Material
from .simulation import Simulation

logger = logging.getLogger(__name__)

__all__ = ["load_scene", "run_scene", "build_scene", "load_triaxial_scene"]


def _toml_load(path):
    try:
        import tomllib
    except ModuleNotFoundError:  # Python < 3.11
        import tomli as tomllib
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
    extra = set(table) - set(allowed)
    if extra:
        raise ValueError(f"{where}: unknown keys {sorted(extra)}")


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
    from .triaxial import TriaxialConfig

    _check_keys(cfg, {"triaxial", "output"}, "a triaxial scene")
    t = dict(cfg["triaxial"])
    if not isinstance(t, dict):
        raise ValueError("[triaxial] must be a table")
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
    """Build a :class:`Simulation` from a parsed scene dict (see the module docstring)."""
    if isinstance(cfg, dict) and "triaxial" in cfg:
        raise ValueError("a [triaxial] scene runs the triaxial pipeline: use run_scene or dem run (or "
                         "dem.triaxial.run_triaxial)")
    if not isinstance(cfg, dict) or "simulation" not in cfg:
        raise ValueError("a scene needs a [simulation] table")
    _check_keys(cfg, {"simulation", "materials", "walls", "particles", "grids", "output"}, "scene")
    s = cfg["simulation"]
    _check_keys(s, {"dt", "steps", "gravity", "contact_model", "damping", "threads", "seed", "skin", "tolerances",
                    "accuracy", "allow_unstable_dt", "rolling_model"}, "[simulation]")
    if "dt" not in s:
        raise ValueError("[simulation] needs dt")
    sim = Simulation(dt=s["dt"], gravity=s.get("gravity", (0.0, 0.0, -9.81)),
                     contact_model=s.get("contact_model", "linear"), damping=s.get("damping", 0.0),
                     skin=s.get("skin"), threads=s.get("threads", 1), tolerances=s.get("tolerances"),
                     accuracy=s.get("accuracy", "balanced"),
                     allow_unstable_dt=bool(s.get("allow_unstable_dt", False)),
                     rolling_model=s.get("rolling_model", "epsd2"))
    seed = int(s.get("seed", 0))
    mats = {name: Material.from_dict(dict(d, name=d.get("name", name)))
            for name, d in cfg.get("materials", {}).items()}

    def mat(name, wall=False):
        if name is None:
            return None
        if name not in mats:
            raise ValueError(f"unknown material {name!r} (defined: {sorted(mats)})")
        return mats[name]

    def p(rel):
        return rel if os.path.isabs(rel) else os.path.join(base, rel)

    for k, w in enumerate(cfg.get("walls", [])):
        t = w.get("type", "plane")
        where = f"[[walls]] #{k}"
        if t == "plane":
            _check_keys(w, {"type", "point", "normal", "material", "velocity"}, where)
            sim.add_wall(w["point"], w["normal"], mat(w.get("material")), w.get("velocity", (0.0, 0.0, 0.0)))
        elif t == "box":
            _check_keys(w, {"type", "lo", "hi", "material", "open_top"}, where)
            sim.add_box(w["lo"], w["hi"], mat(w.get("material")), open_top=bool(w.get("open_top", False)))
        elif t == "stl":
            _check_keys(w, {"type", "path", "material", "velocity", "scale", "offset"}, where)
            import trimesh
            m = trimesh.load(p(w["path"]), force="mesh")
            v = np.asarray(m.vertices, float) * float(w.get("scale", 1.0)) + np.asarray(w.get("offset", (0, 0, 0)))
            sim.add_mesh((v, np.asarray(m.faces)), mat(w.get("material")), w.get("velocity", (0.0, 0.0, 0.0)))
        else:
            raise ValueError(f"{where}: type must be 'plane', 'box' or 'stl', got {t!r}")
    for k, q in enumerate(cfg.get("particles", [])):
        _check_keys(q, {"radius", "radii", "eps", "position", "quaternion", "velocity", "angular_velocity",
                        "material"}, f"[[particles]] #{k}")
        if "radius" in q:
            shape = float(q["radius"])
        elif "radii" in q and "eps" in q:
            shape = np.concatenate([np.asarray(q["radii"], float), np.asarray(q["eps"], float)])
        else:
            raise ValueError(f"[[particles]] #{k}: give radius, or radii (6) and eps (2)")
        sim.add_particle(shape, q["position"], q.get("quaternion", (1.0, 0.0, 0.0, 0.0)),
                         q.get("velocity", (0.0, 0.0, 0.0)), q.get("angular_velocity", (0.0, 0.0, 0.0)),
                         mat(q.get("material")))
    for k, g in enumerate(cfg.get("grids", [])):
        where = f"[[grids]] #{k}"
        _check_keys(g, {"shapes", "radius", "counts", "lo", "hi", "material", "random_orientation", "jitter",
                        "scale"}, where)
        counts = [int(c) for c in g["counts"]]
        lo, hi = np.asarray(g["lo"], float), np.asarray(g["hi"], float)
        n = int(np.prod(counts))
        rng = np.random.default_rng(seed + k)
        spacing = (hi - lo) / np.asarray(counts)
        idx = np.array([[i, j, l] for l in range(counts[2]) for j in range(counts[1]) for i in range(counts[0])])
        pos = lo + (idx + 0.5) * spacing + rng.uniform(-1, 1, (n, 3)) * float(g.get("jitter", 0.0)) * spacing
        src = g.get("shapes", "sphere")
        if src == "sphere":
            if "radius" not in g:
                raise ValueError(f"{where}: shapes = 'sphere' needs radius")
            rows = np.tile([float(g["radius"])] * 6 + [1.0, 1.0], (n, 1))
        elif src == "paper":
            from .demo import paper_shapes
            rows = paper_shapes(n, seed=seed + k)
        else:
            from .demo import _load_params
            rows, _ = _load_params(p(src))
            rows = rows[np.resize(np.arange(len(rows)), n)]
        rows = rows.copy()
        rows[:, :6] *= float(g.get("scale", 1.0))
        quats = None
        if g.get("random_orientation", True):
            from morpho.transforms import random_quaternions
            quats = random_quaternions(n, seed=rng.integers(1 << 31))
        sim.add_particles(rows, pos, quats, mat(g.get("material")))
    if sim.n_particles == 0:
        raise ValueError("the scene defines no particles ([[particles]] or [[grids]])")
    out = dict(cfg.get("output", {}))
    _check_keys(out, {"dir", "vtp_every", "energy_every", "checkpoint_every", "resolution"}, "[output]")
    if "dir" in out:
        out["dir"] = p(out["dir"])
    opts = {"steps": int(s.get("steps", 0)), "output": out}
    return sim, opts


def run_scene(path, steps=None, out_dir=None, progress=None, allow_unstable_dt=False):
    """Load and run a scene file; returns the :class:`Simulation` (outputs as configured in ``[output]``).
    ``allow_unstable_dt=True`` runs even above the estimated critical time step. A triaxial scene (a
    ``[triaxial]`` table) runs :func:`dem.triaxial.run_triaxial` (resuming a run in its folder) and returns the
    final simulation; ``steps`` does not apply to it and ``progress`` is its event callback."""
    from .writers import CheckpointWriter, EnergyWriter, VTPWriter

    tri = load_triaxial_scene(path)
    if tri is not None:
        from .triaxial import run_triaxial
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
