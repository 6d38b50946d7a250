"""Target density: a triaxial specimen prepared to a void ratio (or relative density) at the confining stress.

Method (the preparation-friction method of DEM practice: the grains are compacted with a chosen interparticle
friction, the looser the higher it is; Salot, Gotteland & Villard 2009, Granular Matter 11:221; YADE's triaxial
tutorial, Chareyre, lowers that friction in steps until the porosity target is met): every *trial* is the
pipeline's preparation of :mod:`dem.geomech.stages` -- expansion packing and isotropic consolidation to the confining
stress, same seed, same grains -- with the preparation friction ``friction_consolidation`` set to the trial's
value ``mu``; its result is the void ratio ``e(mu)`` at the end of the consolidation. The runs are deterministic,
so ``e(mu)`` is a function, increasing with ``mu`` (bar small steps on a small specimen):

1. ``e_min = e(0)`` (frictionless, dense) and ``e_max = e(friction_loose)`` (default 1.0, loose) are the limits of
   the procedure (:func:`specimen_limits`); a target outside ``[e_min - tol, e_max + tol]`` is a ValueError naming
   the range;
2. a bracketed root search on ``e(mu) - target`` in ``s = sqrt(mu / friction_loose)`` (the void ratio changes
   fastest at small friction): Illinois regula falsi, the next trial kept at least 10% of the bracket from its
   ends (so the bracket shrinks also where ``e`` is not smooth), until a trial is within ``tolerance`` (0.005) of
   the target, at most ``max_iterations`` trials after the two limits (else a ValueError naming the closest);
3. the specimen of the chosen friction is then the one :func:`dem.geomech.triaxial.run_triaxial` prepares
   (``friction_consolidation = mu``, the same run, bit for bit) and shears.

Trials are recorded, atomically after each one, in ``density.json`` (:func:`calibrate_friction` with
``record_path``): a killed calibration resumes from its finished trials (a trial cut off is run again from its
start, to the same result: deterministic), and the triaxial run itself resumes from its checkpoints. The record
carries the grain fingerprint and the preparation config: another library, selection or config is refused (or
started over with ``force``).
"""
import dataclasses
import json
import logging
import math
import os

import numpy as np

from morpho.validate import check_real

from .boundaries import boundary_of
from .config import TriaxialConfig, number
from .grains import fingerprint, load_grains, resolve_dt
from .records import write_json, write_summary
from .stages import Driver, build_expansion, consolidate, stage_reference
from .triaxial import run_triaxial

logger = logging.getLogger(__name__)

__all__ = ["DEFAULT_TOLERANCE", "DEFAULT_FRICTION_LOOSE", "preparation_trial", "specimen_limits",
           "void_ratio_from_relative_density", "calibrate_friction", "run_triaxial_at_density", "DENSITY_FILE"]

#: largest ``abs(e - target)`` accepted (the issue's 0.005)
DEFAULT_TOLERANCE = 0.005
#: preparation friction of the loose limit e_max
DEFAULT_FRICTION_LOOSE = 1.0
#: the calibration record inside a triaxial run folder
DENSITY_FILE = "density.json"
#: format tag of the calibration record
RECORD_FORMAT = "dem-target-density/1"

# config fields that do not change a preparation trial (friction_consolidation is the trial's own variable)
_NOT_PREPARATION = ("strain", "threads", "checkpoint_every", "allow_unconsolidated",
                    "consolidation_failure_tolerance", "friction_consolidation")


def _config(config):
    if config is None:
        return TriaxialConfig()
    if not isinstance(config, TriaxialConfig):
        raise TypeError(f"config must be a dem.geomech.config.TriaxialConfig, got {type(config).__name__}")
    return config


def _finite(v, name, lo=None, hi=None):
    return check_real(v, name, lo=lo, hi=hi)


def preparation_trial(library, config, friction, rows=None, density=None):
    """One preparation (expansion packing + consolidation of :mod:`dem.geomech.stages`) at preparation friction
    ``friction``.

    Parameters
    ----------
    library : GrainLibrary, (m, 8) array or path
        See :func:`dem.geomech.grains.load_grains` (ignored when ``rows`` and ``density`` are given).
    config : TriaxialConfig
        The run's config; its ``friction_consolidation`` is replaced by ``friction``.
    friction : float
        Grain friction of the expansion and the consolidation (>= 0).
    rows : (n, 8) float, optional
    density : float, optional

    Returns
    -------
    dict
        ``friction``, ``void_ratio``, ``porosity``, ``p`` (Pa), ``coordination``, ``unbalanced_force`` (last
        consolidation row), ``steps`` (consolidation), ``stop_reason``, ``converged``.
    """
    config = _config(config)
    friction = _finite(friction, "friction", lo=0.0)
    if rows is None:
        rows, density = load_grains(library, config.n, config.seed, config.scale)
    cfg = resolve_dt(dataclasses.replace(config, friction_consolidation=friction), rows, density)
    sim, info = build_expansion(rows, density, cfg)
    driver = Driver(cfg)
    b = boundary_of(sim, cfg)
    ref = stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
    driver.row(sim, b, ref, "expansion")
    driver.advance(sim, b, ref, "expansion", cfg.expansion_steps)
    sim.triaxial_info = info
    sim, res = consolidate(sim, cfg, info, _driver=driver)
    row = res["row"]
    out = {"friction": friction, "void_ratio": float(row["void_ratio"]), "porosity": float(row["porosity"]),
           "p": float(row["p"]), "coordination": float(row["coordination"]),
           "unbalanced_force": float(row["unbalanced_force"]), "steps": int(res["steps"]),
           "stop_reason": res["stop_reason"], "converged": bool(res["converged"])}
    logger.info("preparation trial: friction %.6g -> e %.5f (consolidation %d steps, %s)", friction,
                out["void_ratio"], out["steps"], out["stop_reason"])
    return out


def void_ratio_from_relative_density(relative_density, e_min, e_max):
    """Void ratio of a relative density: ``e = e_max - D (e_max - e_min)``.

    Parameters
    ----------
    relative_density : float
        D in [0, 1] (1 densest).
    e_min, e_max : float
        Limits, ``0 < e_min < e_max``.
    """
    d = _finite(relative_density, "relative_density", lo=0.0, hi=1.0)
    e_min = _finite(e_min, "e_min", lo=0.0)
    e_max = _finite(e_max, "e_max", lo=0.0)
    if not e_min < e_max:
        raise ValueError(f"e_min must be below e_max, got e_min {e_min!r}, e_max {e_max!r}")
    return e_max - d * (e_max - e_min)


class _Record:
    """The trials of one calibration (keyed by friction), stored atomically in ``path`` (or only in memory)."""

    def __init__(self, path, identity, force=False):
        self._write = write_json
        self.path = None if path is None else os.fspath(path)
        self.identity = identity
        self.trials = {}
        if self.path is None or not os.path.exists(self.path):
            return
        if force:
            os.remove(self.path)
            return
        try:
            with open(self.path, encoding="utf-8") as fh:
                old = json.load(fh)
        except (OSError, ValueError) as exc:
            raise ValueError(f"the density calibration record {self.path} is unreadable ({type(exc).__name__}: "
                             f"{exc}); delete it or use force=True (--force) to start the calibration over") \
                from None
        if not isinstance(old, dict) or old.get("format") != RECORD_FORMAT:
            raise ValueError(f"{self.path} is not a density calibration record ({RECORD_FORMAT}); use another "
                             f"folder or force=True (--force)")
        if old.get("identity") != identity:
            a, b = old.get("identity", {}), identity
            diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            if "config" in diff:
                ca, cb = a.get("config", {}), b.get("config", {})
                diff = [f"config.{k}" for k in sorted(set(ca) | set(cb)) if ca.get(k) != cb.get(k)] + \
                    [d for d in diff if d != "config"]
            raise ValueError(f"{self.path} records a calibration of another specimen (differs in: "
                             f"{', '.join(diff)}); use another folder or force=True (--force) to start over")
        for t in old.get("trials", []):
            self.trials[repr(float(t["friction"]))] = t

    def get(self, friction):
        return self.trials.get(repr(float(friction)))

    def put(self, trial, extra=None):
        self.trials[repr(float(trial["friction"]))] = trial
        self.save(extra)

    def save(self, extra=None):
        if self.path is None:
            return
        order = sorted(self.trials.values(), key=lambda t: t["friction"])
        self._write(self.path, dict({"format": RECORD_FORMAT, "identity": self.identity, "trials": order},
                                    **(extra or {})))


def _identity(config, rows, density, friction_loose):
    cfg = {k: v for k, v in config.to_dict().items() if k not in _NOT_PREPARATION}
    return {"grains": fingerprint(rows, density), "config": cfg, "friction_loose": float(friction_loose)}


class _Trials:
    """Runs (or reads back from the record) the preparation trials of a specimen."""

    def __init__(self, library, config, friction_loose, record_path=None, force=False, progress=None):
        self.config = _config(config)
        self.friction_loose = _finite(friction_loose, "friction_loose", lo=0.0)
        if self.friction_loose <= 0.0:
            raise ValueError(f"friction_loose must be > 0, got {friction_loose!r}")
        self.rows, self.density = load_grains(library, self.config.n, self.config.seed, self.config.scale)
        self.record = _Record(record_path, _identity(self.config, self.rows, self.density, self.friction_loose),
                              force=force)
        self.progress = progress
        self.order = []     # frictions in the order this calibration used them

    def __call__(self, friction):
        friction = float(friction)
        t = self.record.get(friction)
        if t is None:
            t = preparation_trial(None, self.config, friction, rows=self.rows, density=self.density)
            self.record.put(t)
        else:
            logger.info("preparation trial at friction %.6g read back from %s: e %.5f", friction,
                        self.record.path, t["void_ratio"])
        self.order.append(friction)
        if self.progress is not None:
            self.progress(dict(t, trial=len(self.order)))
        return t

    def limits(self):
        lo, hi = self(0.0), self(self.friction_loose)
        return lo, hi


def specimen_limits(library, n, config=None, confining=None, friction_loose=DEFAULT_FRICTION_LOOSE,
                    record_path=None, force=False, progress=None):
    """e_min and e_max of a library by the pipeline's preparation at the confining stress.

    ``e_min``: frictionless compaction (the densest state of the procedure); ``e_max``: compaction at grain
    friction ``friction_loose`` (a loose state). Both are the void ratio after the consolidation of
    :mod:`dem.geomech.stages` (expansion packing in a box, servo walls or the periodic cell, ``config``'s stop rule).

    Parameters
    ----------
    library : GrainLibrary, (m, 8) array or path
    n : int
        Number of grains.
    config : TriaxialConfig, optional
        Preparation settings (its ``n`` is replaced by ``n``, its ``confining`` by ``confining`` when given).
    confining : float, optional
        Confining stress (Pa) of the consolidation.
    friction_loose : float
        Preparation friction of ``e_max`` (> 0; default 1.0).
    record_path : str, optional
        Trial record (JSON, written atomically after each trial; read back by a rerun).
    force : bool
        Replace a record of another specimen.
    progress : callable, optional
        ``progress(trial)`` after each trial (the trial's dict, with ``trial`` its number).

    Returns
    -------
    dict
        ``e_min``, ``e_max``, ``friction_dense`` (0), ``friction_loose``, ``n``, ``confining``, ``trials`` (the two
        trials' records, see :func:`preparation_trial`).
    """
    config = _config(config)
    over = {"n": number(n, "n", lo=1, lo_open=False, integer=True)}
    if confining is not None:
        over["confining"] = number(confining, "confining", lo=0.0)
    config = dataclasses.replace(config, **over)
    trials = _Trials(library, config, friction_loose, record_path, force, progress)
    lo, hi = trials.limits()
    out = {"e_min": lo["void_ratio"], "e_max": hi["void_ratio"], "friction_dense": 0.0,
           "friction_loose": trials.friction_loose, "n": config.n, "confining": config.confining,
           "trials": [lo, hi]}
    if not lo["void_ratio"] < hi["void_ratio"]:
        logger.warning("e_min %.5f is not below e_max %.5f: friction %.3g did not loosen the packing",
                       lo["void_ratio"], hi["void_ratio"], trials.friction_loose)
    return out


def calibrate_friction(library, config, void_ratio, tolerance=DEFAULT_TOLERANCE,
                       friction_loose=DEFAULT_FRICTION_LOOSE, max_iterations=10, record_path=None, force=False,
                       progress=None):
    """The preparation friction whose specimen has ``void_ratio`` within ``tolerance`` after consolidation.

    Parameters
    ----------
    library : GrainLibrary, (m, 8) array or path
    config : TriaxialConfig
        The run's config (``n``, ``confining``, ``seed``, stop rule, ...; ``friction_consolidation`` is the
        unknown).
    void_ratio : float
        Target void ratio (> 0).
    tolerance : float
        Largest accepted ``abs(e - target)`` (default 0.005).
    friction_loose : float
        Upper end of the friction range (its void ratio is ``e_max``).
    max_iterations : int
        Trials after the two limits.
    record_path : str, optional
        Trial record (:func:`specimen_limits`).
    force : bool
    progress : callable, optional

    Returns
    -------
    dict
        ``friction`` (the chosen one), ``void_ratio`` (its trial's), ``target``, ``tolerance``, ``iterations``
        (trials in the search, the two limits included), ``e_min``, ``e_max``, ``method``, ``trials`` (in the
        order used).

    Raises
    ------
    ValueError
        The target outside ``[e_min - tolerance, e_max + tolerance]`` (naming the range), or no trial within the
        tolerance after ``max_iterations`` (naming the closest).
    """
    config = _config(config)
    target = _finite(void_ratio, "void_ratio", lo=0.0)
    if target <= 0:
        raise ValueError(f"void_ratio must be > 0, got {void_ratio!r}")
    tol = _finite(tolerance, "tolerance", lo=0.0)
    if tol <= 0:
        raise ValueError(f"tolerance must be > 0, got {tolerance!r}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
        raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    trials = _Trials(library, config, friction_loose, record_path, force, progress)
    mu_hi = trials.friction_loose
    lo, hi = trials.limits()
    e_min, e_max = lo["void_ratio"], hi["void_ratio"]
    method = (f"preparation friction: bracketed search (Illinois regula falsi in sqrt(mu)) on the void ratio after "
              f"consolidation, friction in [0, {mu_hi:g}]")

    def result(t):
        used = [trials.record.get(m) for m in trials.order]
        return {"friction": t["friction"], "void_ratio": t["void_ratio"], "target": target, "tolerance": tol,
                "iterations": len(trials.order), "e_min": e_min, "e_max": e_max, "method": method, "trials": used}

    if not (e_min - tol <= target <= e_max + tol) or not e_min < e_max:
        raise ValueError(f"target void ratio {target:.4g} is outside the range this library reaches with "
                         f"{config.n} grains at {config.confining:.4g} Pa: e_min {e_min:.4f} (frictionless "
                         f"preparation) to e_max {e_max:.4f} (preparation friction {mu_hi:g}), tolerance {tol:g}")
    for t in (lo, hi):
        if abs(t["void_ratio"] - target) <= tol:
            return result(t)
    # bracket in s = sqrt(mu / mu_hi): f(a) < 0 < f(b)
    a, fa = 0.0, e_min - target
    b, fb = 1.0, e_max - target
    side = 0
    best = min((lo, hi), key=lambda t: abs(t["void_ratio"] - target))
    for _ in range(max_iterations):
        s = (a * fb - b * fa) / (fb - fa)
        w = b - a
        s = min(max(s, a + 0.1 * w), b - 0.1 * w)
        mu = float(mu_hi * s * s)
        t = trials(mu)
        f = t["void_ratio"] - target
        if abs(f) < abs(best["void_ratio"] - target):
            best = t
        if abs(f) <= tol:
            logger.info("target void ratio %.4g reached: friction %.6g, e %.5f after %d trials", target, mu,
                        t["void_ratio"], len(trials.order))
            return result(t)
        if f < 0:
            a, fa = s, f
            if side == -1:
                fb *= 0.5
            side = -1
        else:
            b, fb = s, f
            if side == 1:
                fa *= 0.5
            side = 1
    raise ValueError(f"no preparation friction gave the void ratio {target:.4g} within {tol:g} in "
                     f"{len(trials.order)} trials (range e {e_min:.4f}-{e_max:.4f}); closest: e "
                     f"{best['void_ratio']:.5f} at friction {best['friction']:.6g}"
                     + (f" (trials kept in {trials.record.path}: a rerun with a larger tolerance or "
                        f"max_iterations reuses them)" if trials.record.path else ""))


def run_triaxial_at_density(library, out_dir, config, void_ratio=None, relative_density=None, e_min=None,
                            e_max=None, tolerance=DEFAULT_TOLERANCE, friction_loose=DEFAULT_FRICTION_LOOSE,
                            max_iterations=10, progress=None, trial_progress=None, force=False):
    """:func:`dem.geomech.triaxial.run_triaxial` on a specimen prepared to a void ratio or relative density.

    The preparation friction is found by :func:`calibrate_friction` (trials recorded in
    ``out_dir/density.json``), then the run goes as :func:`dem.geomech.triaxial.run_triaxial` with
    ``friction_consolidation`` set to it (``config.friction_consolidation`` is not used). Rerun on the same folder,
    it resumes: the recorded trials are read back, the run resumes from its checkpoint.

    Parameters
    ----------
    library : GrainLibrary, (m, 8) array or path
    out_dir : str or Path
    config : TriaxialConfig
    void_ratio : float, optional
        Target void ratio after consolidation (exactly one of ``void_ratio`` and ``relative_density``).
    relative_density : float, optional
        Target ``D = (e_max - e) / (e_max - e_min)`` in [0, 1]; ``e_min`` and ``e_max`` as given, else the measured
        limits of the procedure (:func:`specimen_limits`, the calibration's first two trials).
    e_min, e_max : float, optional
        Limits for ``relative_density`` (both or neither).
    tolerance, friction_loose, max_iterations
        See :func:`calibrate_friction`.
    progress : callable, optional
        Of the triaxial run (:func:`dem.geomech.triaxial.run_triaxial`).
    trial_progress : callable, optional
        ``trial_progress(trial)`` after each calibration trial.
    force : bool
        Start over (the calibration record and the run).

    Returns
    -------
    dict
        The summary of :func:`dem.geomech.triaxial.run_triaxial`, with ``stages.consolidation`` gaining
        ``target_void_ratio``, ``void_ratio_tolerance``, ``preparation_friction``, ``density_iterations`` and
        ``density_method``, and ``density`` the calibration (limits, trials; also in ``summary.json``).
    """
    config = _config(config)
    if (void_ratio is None) == (relative_density is None):
        raise ValueError("give exactly one of void_ratio and relative_density")
    if (e_min is None) != (e_max is None):
        raise ValueError("give both e_min and e_max, or neither (then they are measured)")
    if e_min is not None and relative_density is None:
        raise ValueError("e_min / e_max apply to relative_density only")
    out_dir = os.fspath(out_dir)
    try:
        os.makedirs(out_dir, exist_ok=True)
    except (NotADirectoryError, FileExistsError) as exc:
        raise ValueError(f"cannot create the output folder {out_dir}: a part of its path is a file ({exc})") \
            from None
    rec = os.path.join(out_dir, DENSITY_FILE)
    given_limits = None
    restart_record = force
    if relative_density is not None:
        if e_min is None:
            lim = specimen_limits(library, config.n, config, friction_loose=friction_loose, record_path=rec,
                                  force=force, progress=trial_progress)
            restart_record = False      # (the record was just started over)
            e_min, e_max = lim["e_min"], lim["e_max"]
        else:
            given_limits = {"e_min": float(e_min), "e_max": float(e_max)}
        void_ratio = void_ratio_from_relative_density(relative_density, e_min, e_max)
        logger.info("relative density %.4g of e_min %.5f, e_max %.5f: target void ratio %.5f", relative_density,
                    e_min, e_max, void_ratio)
    cal = calibrate_friction(library, config, void_ratio, tolerance=tolerance, friction_loose=friction_loose,
                             max_iterations=max_iterations, record_path=rec, force=restart_record,
                             progress=trial_progress)
    mu = cal["friction"]
    logger.info("preparation friction %.6g (e %.5f, target %.5f, %d trials)", mu, cal["void_ratio"],
                cal["target"], cal["iterations"])
    run_cfg = dataclasses.replace(config, friction_consolidation=mu)
    summary = run_triaxial(library, out_dir, run_cfg, progress=progress, force=force)
    sim = summary.pop("simulation", None)
    cons = summary.setdefault("stages", {}).setdefault("consolidation", {})
    achieved = cons.get("void_ratio")
    if achieved is not None and achieved != cal["void_ratio"]:
        logger.warning("the run's void ratio after consolidation %.6f differs from its calibration trial %.6f",
                       achieved, cal["void_ratio"])
    cons.update(target_void_ratio=cal["target"], void_ratio_tolerance=cal["tolerance"], preparation_friction=mu,
                density_iterations=cal["iterations"], density_method=cal["method"])
    dens = {k: cal[k] for k in ("target", "tolerance", "friction", "iterations", "e_min", "e_max", "method",
                                "trials")}
    dens["friction_loose"] = float(friction_loose)
    if relative_density is not None:
        dens["relative_density"] = float(relative_density)
        dens["limits"] = given_limits or {"e_min": e_min, "e_max": e_max, "measured": True}
    summary["density"] = dens
    summary = write_summary(os.path.join(out_dir, "summary.json"), summary)
    summary["simulation"] = sim
    return summary
