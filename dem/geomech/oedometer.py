"""Oedometric (K0) compression: lateral strain zero, vertical stress servoed through loading and unloading stages.

The specimen is prepared as ``dem triaxial`` prepares it (:mod:`dem.geomech.stages`): expansion packing in a rigid box
(or a periodic cell), then either (``preparation="isotropic"``, default) isotropic consolidation by the six servo
walls to ``consolidation_stress`` (default: the first stage stress) with the triaxial stop rule, or
(``preparation="k0"``) none: the first stage compresses the expanded packing vertically from rest.

Then one stage per vertical stress of ``stresses`` (increasing: loading) and of ``unload`` (decreasing:
unloading). Each stage is a stage transition of :func:`dem.geomech.stages.restage` (grain friction ``friction``,
every wall fixed at rest) with one :class:`dem.updaters.WallServo` on the z wall pair, goal the stage's stress:
the four lateral walls never move (``eps_lateral`` is exactly 0). With a periodic cell the
:class:`dem.updaters.CellServo` holds the lateral strain rates at 0 and servoes ``sigma_zz``. A stage ends at the
first logged step where the vertical stress is within ``stress_tolerance`` (relative) of its goal and the
unbalanced force ratio is below ``unbalanced_tolerance`` (``stop_reason="converged"``), or where that criterion has
stopped improving (``"plateau"``: the vertical stress has been within tolerance at every logged step of the last
``plateau_window`` steps and the smallest unbalanced force ratio of that window is not below the smallest of the
window before), or at ``stage_max_steps`` (``"max_steps"``). The stage's results are its last row.

Measured quantities (compression positive, Pa): ``sigma_v`` the mean normal stress of the two z walls, ``sigma_h``
the mean of the x and y wall pairs (the Love-Weber ``sigma_zz`` and the mean of ``sigma_xx``, ``sigma_yy`` in a
periodic cell), ``K0 = sigma_h / sigma_v``, the void ratio of the box (exact grain volumes), ``eps_lateral =
ln(A0 / A)`` of the lateral cross-section ``A = lx ly`` from the start of the oedometric stages, ``eps_axial =
ln(H0 / H)``. The compression index ``Cc`` is minus the least-squares slope of ``e`` against ``log10 sigma_v`` over
the ends of the loading stages, the swelling index ``Cs`` the same over the end of the last loading stage and the
ends of the unloading stages; each with the RMS residual of its fit (in void ratio).

:func:`run_oedometer` writes into a folder ``config.json``, a live ``log.csv`` (:data:`LOG_COLUMNS`),
``checkpoint.npz`` (and ``checkpoint.prev.npz``), ``final.npz``, ``summary.json`` and ``compression.png``; killed
at any moment, the same call resumes from the last checkpoint and writes the same log and final state bit for bit.
"""
import dataclasses
import json
import logging
import math
import os
import time

import numpy as np

from morpho.atomic import atomic_open

from ..updaters import CellServo, WallServo
from .boundaries import CellBoundary, boundary_of, servo_gain
from .config import ConfigRecord, TriaxialConfig, number
from .grains import fingerprint, load_grains, resolve_dt
from .logs import StageLog, measure_row, read_stage_log
from .plots import plot_compression
from .records import (clear_products, differences, load_checkpoint, load_resume, previous_path, save_checkpoint,
                      write_summary)
from .stages import Driver, begin_consolidation, build_expansion, restage, stage_reference
from .stoprules import RecordedRule, StageRule, StopRule

logger = logging.getLogger(__name__)

__all__ = ["OedometerConfig", "run_oedometer", "read_log", "plot_compression", "compression_index", "LOG_COLUMNS",
           "PRODUCTS", "RECORD_FORMAT"]

#: columns of ``log.csv`` (stresses in Pa, compression positive; lengths in m; see the module docstring):
#: ``target`` the stage's vertical stress goal (NaN in the expansion, the consolidation stress in the
#: consolidation), ``eps_lateral`` and ``eps_axial`` from the start of the oedometric stages (NaN before)
LOG_COLUMNS = ("stage", "step", "sigma_v", "sigma_h", "K0", "void_ratio", "eps_lateral", "eps_axial", "target",
               "p", "q", "unbalanced_force", "coordination", "n_contacts", "sigma_xx", "sigma_yy", "sigma_zz",
               "wall_xx", "wall_yy", "wall_zz", "lx", "ly", "lz", "time")

#: format tag of config.json and of the checkpoint record
RECORD_FORMAT = "dem-oedometer-1"

#: config fields that do not change the results (a resumed run may change them)
_RESULT_NEUTRAL = ("threads", "checkpoint_every")

#: files run_oedometer writes in its folder (removed by force=True)
PRODUCTS = ("config.json", "log.csv", "checkpoint.npz", "checkpoint.prev.npz", "final.npz", "summary.json",
            "compression.png")

_META_KEY = "oedometer_meta"

# the preparation fields shared with the triaxial pipeline take its defaults
_TX_DEFAULTS = {f.name: f.default for f in dataclasses.fields(TriaxialConfig)}


def _stress_list(v, name, allow_empty=False):
    if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
        v = [v]
    out = tuple(number(x, f"{name}[{i}]", lo=0.0) for i, x in enumerate(v))
    if not out and not allow_empty:
        raise ValueError(f"{name} needs at least one stress")
    return out


@dataclasses.dataclass
class OedometerConfig(ConfigRecord):
    """Parameters of the oedometer test (SI units; JSON round trip with :meth:`to_dict` / :meth:`from_dict`).

    The preparation fields have the meaning and the defaults of the :class:`dem.geomech.config.TriaxialConfig` fields of
    the same names (they are validated by it, see :meth:`triaxial_config`).

    Parameters
    ----------
    n : int
        Number of grains.
    stresses : sequence of float
        Vertical stresses of the loading stages (Pa, > 0, strictly increasing).
    unload : sequence of float
        Vertical stresses of the unloading stages after the last loading one (Pa, > 0, strictly decreasing, below
        the last of ``stresses``); empty (default): no unloading.
    preparation : {"isotropic", "k0"}
        Isotropic consolidation to ``consolidation_stress`` before the first stage, or none (the first stage
        loads the expanded packing oedometrically from rest).
    consolidation_stress : float, optional
        Stress of the isotropic consolidation (Pa, default: ``stresses[0]``; the first stage's ``K0`` then
        reflects the isotropic history, about 1).
    friction : float
        Grain friction of the oedometric stages (default 0.3).
    friction_consolidation : float
        Grain friction of the expansion and consolidation (default: the triaxial one, 0.0, a dense specimen).
    stress_tolerance, unbalanced_tolerance : float
        Stage equilibrium criterion (relative error of ``sigma_v``; unbalanced force ratio). The consolidation
        uses the triaxial criterion with the same values.
    plateau_window : int or "auto"
        Steps of the plateau rule of the stages and of the consolidation; ``"auto"`` (default): ``20 log_every``.
    stage_max_steps : int
        Step cap of each oedometric stage.
    consolidation_max_steps : int
        Step cap of the consolidation.
    max_strain_rate : float
        Cap of the strain rate of the servoed z wall pair (or cell) in the stages (1/s).
    dt : float or "auto"
        Time step (s); ``"auto"`` (default): :func:`dem.geomech.grains.resolve_dt`.
    kn_over_r, kt_over_r, friction_wall, density_scale, damping, boundary, seed, log_every, checkpoint_every,
    threads, scale, expansion_initial_scale, expansion_solid_fraction, aspect, expansion_stages,
    expansion_growth_steps, expansion_relax_steps, expansion_reset_every, consolidation_max_strain_rate,
    servo_gain_factor, servo_gain, accuracy
        As in :class:`dem.geomech.config.TriaxialConfig`.
    """

    _KIND = "oedometer"

    n: int = 1000
    stresses: tuple = (50e3, 100e3, 200e3, 400e3)
    unload: tuple = ()
    preparation: str = "isotropic"
    consolidation_stress: float = None
    friction: float = 0.3
    friction_consolidation: float = _TX_DEFAULTS["friction_consolidation"]
    stress_tolerance: float = _TX_DEFAULTS["stress_tolerance"]
    unbalanced_tolerance: float = _TX_DEFAULTS["unbalanced_tolerance"]
    plateau_window: object = "auto"
    stage_max_steps: int = 500_000
    consolidation_max_steps: int = 500_000
    max_strain_rate: float = 0.2
    dt: object = "auto"
    kn_over_r: float = _TX_DEFAULTS["kn_over_r"]
    kt_over_r: float = _TX_DEFAULTS["kt_over_r"]
    friction_wall: float = _TX_DEFAULTS["friction_wall"]
    density_scale: float = _TX_DEFAULTS["density_scale"]
    damping: float = _TX_DEFAULTS["damping"]
    boundary: str = _TX_DEFAULTS["boundary"]
    seed: int = _TX_DEFAULTS["seed"]
    log_every: int = _TX_DEFAULTS["log_every"]
    checkpoint_every: int = _TX_DEFAULTS["checkpoint_every"]
    threads: int = _TX_DEFAULTS["threads"]
    scale: float = _TX_DEFAULTS["scale"]
    expansion_initial_scale: float = _TX_DEFAULTS["expansion_initial_scale"]
    expansion_solid_fraction: float = _TX_DEFAULTS["expansion_solid_fraction"]
    aspect: float = _TX_DEFAULTS["aspect"]
    expansion_stages: int = _TX_DEFAULTS["expansion_stages"]
    expansion_growth_steps: int = _TX_DEFAULTS["expansion_growth_steps"]
    expansion_relax_steps: int = _TX_DEFAULTS["expansion_relax_steps"]
    expansion_reset_every: int = _TX_DEFAULTS["expansion_reset_every"]
    consolidation_max_strain_rate: float = _TX_DEFAULTS["consolidation_max_strain_rate"]
    servo_gain_factor: float = _TX_DEFAULTS["servo_gain_factor"]
    servo_gain: float = _TX_DEFAULTS["servo_gain"]
    accuracy: str = _TX_DEFAULTS["accuracy"]

    def __post_init__(self):
        self.stresses = _stress_list(self.stresses, "stresses")
        if any(b <= a for a, b in zip(self.stresses, self.stresses[1:])):
            raise ValueError(f"stresses must be strictly increasing (loading stages), got {list(self.stresses)}")
        self.unload = _stress_list(self.unload, "unload", allow_empty=True)
        if any(b >= a for a, b in zip(self.unload, self.unload[1:])):
            raise ValueError(f"unload must be strictly decreasing (unloading stages), got {list(self.unload)}")
        if self.unload and self.unload[0] >= self.stresses[-1]:
            raise ValueError(f"the unloading stresses must lie below the last loading stress {self.stresses[-1]:g} "
                             f"Pa, got {list(self.unload)}")
        if self.preparation not in ("isotropic", "k0"):
            raise ValueError(f"preparation must be 'isotropic' or 'k0', got {self.preparation!r}")
        self.consolidation_stress = number(self.consolidation_stress, "consolidation_stress", lo=0.0,
                                                allow_none=True)
        if self.consolidation_stress is not None and self.preparation == "k0":
            raise ValueError("consolidation_stress applies to preparation='isotropic' only")
        if not (isinstance(self.plateau_window, str) and self.plateau_window == "auto"):
            self.plateau_window = number(self.plateau_window, "plateau_window", lo=1, lo_open=False,
                                              integer=True, allow_none=True)
        self.stage_max_steps = number(self.stage_max_steps, "stage_max_steps", lo=1, lo_open=False,
                                           integer=True)
        self.max_strain_rate = number(self.max_strain_rate, "max_strain_rate", lo=0.0)
        self.friction = number(self.friction, "friction", lo=0.0, lo_open=False)
        self.triaxial_config()        # validates the shared fields (TriaxialConfig's messages)

    @property
    def window(self):
        """int or None: the plateau window in steps (``"auto"`` resolved)."""
        return 20 * self.log_every if self.plateau_window == "auto" else self.plateau_window

    def triaxial_config(self):
        """The :class:`dem.geomech.config.TriaxialConfig` of the preparation stages (``confining`` the consolidation
        stress, ``friction_shear`` the oedometric friction; its strain fields are unused)."""
        shared = ("n", "friction_consolidation", "stress_tolerance", "unbalanced_tolerance", "consolidation_max_steps",
                  "dt", "kn_over_r", "kt_over_r", "friction_wall", "density_scale", "damping", "boundary", "seed",
                  "log_every", "checkpoint_every", "threads", "scale", "expansion_initial_scale",
                  "expansion_solid_fraction", "aspect", "expansion_stages", "expansion_growth_steps",
                  "expansion_relax_steps", "expansion_reset_every", "consolidation_max_strain_rate",
                  "servo_gain_factor", "servo_gain", "accuracy")
        kw = {k: getattr(self, k) for k in shared}
        return TriaxialConfig(confining=self.consolidation_stress or self.stresses[0], friction_shear=self.friction,
                              plateau_window=self.window, **kw)

    def stages(self):
        """list of (name, vertical stress): ``load_1 .. load_k`` then ``unload_1 .. unload_m``."""
        return [(f"load_{i + 1}", s) for i, s in enumerate(self.stresses)] + \
            [(f"unload_{i + 1}", s) for i, s in enumerate(self.unload)]

    def to_dict(self):
        """dict: JSON-ready copy of the fields (stress sequences as lists)."""
        d = dataclasses.asdict(self)
        d["stresses"], d["unload"] = list(self.stresses), list(self.unload)
        return d


# ---------------------------------------------------------------------------------------------------- log
_STAGE_RANK_BASE = {"expansion": 0, "consolidation": 1}


class _OedLog(StageLog):
    """``log.csv`` of the oedometer (:data:`LOG_COLUMNS`); converts the triaxial rows of
    :func:`dem.geomech.logs.measure_row` (``last``: the last converted row)."""

    def __init__(self, path, periodic, names):
        self.names = list(names)
        super().__init__(path, LOG_COLUMNS, self._stage_rank, "an oedometer log")
        self.periodic = periodic
        self.target = math.nan
        self.lateral0 = None      # (lx, ly, lz) at the start of the oedometric stages
        self.last = None

    def _stage_rank(self, stage):
        if stage in _STAGE_RANK_BASE:
            return _STAGE_RANK_BASE[stage]
        if stage == "done":
            return 2 + len(self.names)
        return 2 + self.names.index(stage) if stage in self.names else None

    def convert(self, row):
        if self.periodic:
            sv, sh = row["sigma_zz"], 0.5 * (row["sigma_xx"] + row["sigma_yy"])
        else:
            sv, sh = row["wall_zz"], 0.5 * (row["wall_xx"] + row["wall_yy"])
        if self.lateral0 is None:
            el = ea = math.nan
        else:
            el = math.log(self.lateral0[0] / row["lx"]) + math.log(self.lateral0[1] / row["ly"])
            ea = math.log(self.lateral0[2] / row["lz"])
        out = dict(row, sigma_v=float(sv), sigma_h=float(sh), K0=float(sh / sv) if sv != 0 else math.nan,
                   eps_lateral=float(el), eps_axial=float(ea), target=float(self.target))
        return {k: out[k] for k in LOG_COLUMNS}

    def append(self, row):
        self.last = self.convert(row)
        super().append(self.last)


def read_log(path):
    """``log.csv`` of :func:`run_oedometer` as a dict of arrays (``stage`` str, ``step`` int, the rest float)."""
    return read_stage_log(path, LOG_COLUMNS, "an oedometer log")


# ---------------------------------------------------------------------------------------------------- analysis
def compression_index(sigma, e):
    """Minus the least-squares slope of ``e`` against ``log10 sigma`` and the RMS residual of the fit.

    Parameters
    ----------
    sigma : (m,) float
        Vertical stresses (Pa, > 0).
    e : (m,) float
        Void ratios.

    Returns
    -------
    index : float or None
        ``-de / dlog10(sigma)`` (None with fewer than 2 distinct stresses).
    residual : float or None
        RMS of the fit residuals (void ratio).
    """
    s = np.asarray(sigma, float)
    e = np.asarray(e, float)
    ok = np.isfinite(s) & np.isfinite(e) & (s > 0)
    s, e = s[ok], e[ok]
    if len(np.unique(s)) < 2:
        return None, None
    x = np.log10(s)
    A = np.column_stack([x, np.ones_like(x)])
    coef = np.linalg.lstsq(A, e, rcond=None)[0]
    res = e - A @ coef
    return float(-coef[0]), float(np.sqrt(np.mean(res ** 2)))


# ---------------------------------------------------------------------------------------------------- files
def _check_meta(meta):
    """What is wrong with an oedometer checkpoint's record (str), or None."""
    if not isinstance(meta, dict) or meta.get("format") != RECORD_FORMAT or \
            not isinstance(meta.get("stage"), str) or not isinstance(meta.get("info"), dict):
        return f"format {RECORD_FORMAT!r} with a stage and the grain info"
    return None


def _load_ckpt(path):
    return load_checkpoint(path, _META_KEY, _check_meta, "oedometer")


def _differences(record, old):
    return differences(record, old, _RESULT_NEUTRAL, {})


def _check_folder(out_dir, record, have_ckpt):
    cfg_path = os.path.join(out_dir, "config.json")
    if os.path.exists(cfg_path):
        try:
            with open(cfg_path, "rb") as fh:
                old = json.loads(fh.read().decode("utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ValueError(f"the run record {cfg_path} is unreadable ({type(exc).__name__}: {exc}); use "
                             f"force=True (--force) to start over") from None
        if not isinstance(old, dict) or old.get("format") != RECORD_FORMAT:
            raise ValueError(f"{cfg_path} is not a dem oedometer run record (format {RECORD_FORMAT!r}); use another "
                             f"folder, or force=True (--force) to replace the files of {out_dir}")
        diff = _differences(record, old)
        if diff:
            raise ValueError(f"{out_dir} holds an oedometer run with a different configuration (differs in: "
                             f"{', '.join(diff)}); use another folder, or force=True (--force) to start over")
    elif not have_ckpt:
        found = [n for n in PRODUCTS if os.path.lexists(os.path.join(out_dir, n))]
        if found:
            raise ValueError(f"{out_dir} holds {', '.join(found)} but no oedometer run record (config.json): not a "
                             f"run to resume, and they would be overwritten; use another folder, or force=True "
                             f"(--force) to replace them")


# ---------------------------------------------------------------------------------------------------- servo
def _stage_updaters(sim, boundary, cfg, tri, info, target):
    if cfg.boundary == "periodic":
        gain = CellBoundary.gain(tri, info["kn"], info["d_mean"])
        return [CellServo(stress=(None, None, target), strain_rate=(0.0, 0.0, None), gain=gain,
                          max_strain_rate=cfg.max_strain_rate, every=1)]
    gain = servo_gain(tri, info["kn_wall"], info["d_min"])
    vmax = 0.5 * cfg.max_strain_rate * float(boundary.lengths()[2])
    return [WallServo(boundary.box[4:6], target, gain, vmax, every=1)]


# ---------------------------------------------------------------------------------------------------- pipeline
def run_oedometer(library, out_dir, config, progress=None, force=False):
    """Oedometric compression into ``out_dir``: preparation, loading and unloading stages, log, plot, summary
    (module docstring).

    Parameters
    ----------
    library : GrainLibrary, (m, 8) array or path
        See :func:`dem.geomech.grains.load_grains`.
    out_dir : str or Path
    config : OedometerConfig
    progress : callable, optional
        ``progress(event)`` after every piece of the run: a dict with ``stage``, ``step``, ``done``, ``end`` (the
        stage's step cap) and ``row`` (the triaxial measure row of this step, or None), plus ``oedometer_row`` (the
        converted :data:`LOG_COLUMNS` row, or None) and ``target``.
    force : bool
        Start over in ``out_dir`` even when it holds another run.

    Returns
    -------
    dict
        The summary (also in ``summary.json``): per stage its stop reason, steps, ``sigma_v``, ``sigma_h``,
        ``K0``, void ratio, ``eps_lateral``; ``Cc``, ``Cs`` and their fit residuals; ``simulation``: the final
        :class:`dem.Simulation`.

    Notes
    -----
    Resume: when ``out_dir`` holds a run of the same config and grains, it continues from its checkpoint (the log
    rows after it are dropped and recomputed: the log and the final state equal those of an uninterrupted run). A
    different config (apart from ``threads`` and ``checkpoint_every``) is a ValueError unless ``force``.
    """
    if not isinstance(config, OedometerConfig):
        raise TypeError(f"config must be an OedometerConfig, got {type(config).__name__}")
    rows, density = load_grains(library, config.n, config.seed, config.scale)
    tri = resolve_dt(config.triaxial_config(), rows, density)
    out_dir = os.fspath(out_dir)
    try:
        os.makedirs(out_dir, exist_ok=True)
    except (NotADirectoryError, FileExistsError) as exc:
        raise ValueError(f"cannot create the output folder {out_dir}: a part of its path is a file ({exc})") \
            from None
    cfg_path = os.path.join(out_dir, "config.json")
    ckpt = os.path.join(out_dir, "checkpoint.npz")
    record = {"format": RECORD_FORMAT, "config": json.loads(config.to_json()),
              "grains": fingerprint(rows, density), "dt": tri.dt}
    if force:
        clear_products(out_dir, PRODUCTS)
    have_ckpt = os.path.exists(ckpt) or os.path.exists(previous_path(ckpt))
    _check_folder(out_dir, record, have_ckpt)
    plan = config.stages()
    names = [p[0] for p in plan]
    log = _OedLog(os.path.join(out_dir, "log.csv"), config.boundary == "periodic", names)
    driver = Driver(tri, log=log, progress=None)
    if progress is not None:
        driver.progress = lambda ev: progress(dict(ev, oedometer_row=log.last if ev.get("row") is not None
                                                   else None, target=log.target))
    state = {}          # the current stage's rule (its state goes into the checkpoints)

    def save(sim, meta):
        rule = state.get("rule")
        meta = dict(meta, format=RECORD_FORMAT, record=record, target=log.target, lateral0=log.lateral0,
                    rule=None if rule is None else rule.state())
        save_checkpoint(ckpt, sim, meta, _META_KEY)

    t0 = time.time()
    try:
        if have_ckpt:
            sim, meta, _ = load_resume(ckpt, _load_ckpt)
            bad = _differences(record, meta.get("record", {}))
            if bad:
                raise ValueError(f"the checkpoint in {out_dir} belongs to another run (differs in: {', '.join(bad)}); "
                                 f"use force=True (--force) to start over")
            log.truncate(sim.step, meta["stage"])
            resumed_done = meta["stage"] == "done"
            sim.threads = config.threads
            log.target, log.lateral0 = meta.get("target", math.nan), meta.get("lateral0")
            logger.info("resuming %s at step %d (stage %s)", out_dir, sim.step, meta["stage"])
        else:
            log.truncate(-1)
            resumed_done = False
            sim, info = build_expansion(rows, density, tri)
            b = boundary_of(sim, tri)
            meta = {"stage": "expansion", "info": info, "stage_start": 0, "results": {"oedometer": []},
                    "ref": stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])}
            driver.row(sim, b, meta["ref"], "expansion")
        with atomic_open(cfg_path, "w") as fh:
            fh.write(json.dumps(record, indent=1, sort_keys=True) + "\n")
        info = meta["info"]
        results = meta["results"]
        sim.triaxial_info = info

        def base(stage, ref, stage_start):
            return {"stage": stage, "info": info, "results": results, "ref": ref, "stage_start": stage_start}

        driver.checkpoint = lambda s, m: save(s, base(m["stage"], m["ref"], m["stage_start"]))

        def begin(sim, k):
            """Stage transition to oedometric stage k (or 'done' past the last): returns (sim, meta)."""
            if k >= len(plan):
                state.pop("rule", None)
                return sim, base("done", meta["ref"], sim.step)
            name, target = plan[k]
            sim = restage(sim, config.friction)
            b = boundary_of(sim, tri)
            if log.lateral0 is None:
                log.lateral0 = [float(v) for v in b.lengths()]
            for u in _stage_updaters(sim, b, config, tri, info, target):
                sim.add_updater(u)
            log.target = float(target)
            ref = stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
            state["rule"] = StageRule(target, config.stress_tolerance, config.unbalanced_tolerance, config.window)
            driver.row(sim, b, ref, name)
            state["rule"].feed(log.last, check=False)
            m = base(name, ref, sim.step)
            save(sim, m)
            return sim, m

        if meta["stage"] == "expansion":
            b = boundary_of(sim, tri)
            driver.advance(sim, b, meta["ref"], "expansion", tri.expansion_steps,
                           meta={"ref": meta["ref"], "stage_start": 0})
            results["expansion"] = {"steps": int(sim.step)}
            if config.preparation == "isotropic":
                sim, b = begin_consolidation(sim, tri, info)
                log.target = float(tri.confining)
                ref = stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
                state["rule"] = RecordedRule(tri)
                state["rule"].feed(driver.row(sim, b, ref, "consolidation"), check=False)
                meta = base("consolidation", ref, sim.step)
                save(sim, meta)
            else:
                sim, meta = begin(sim, 0)
        elif meta["stage"] == "consolidation":
            state["rule"] = RecordedRule(tri, (meta.get("rule") or {}).get("rows", ()))
        elif meta["stage"] != "done":
            state["rule"] = StageRule(log.target, config.stress_tolerance, config.unbalanced_tolerance,
                                       config.window, meta.get("rule"))

        if meta["stage"] == "consolidation":
            b = boundary_of(sim, tri)
            rule = state["rule"]
            row = None
            if rule.reason is None:
                row = driver.advance(sim, b, meta["ref"], "consolidation",
                                     meta["stage_start"] + tri.consolidation_max_steps, stop=rule,
                                     meta={"ref": meta["ref"], "stage_start": meta["stage_start"]})
            if row is None:
                row = measure_row(sim, b, tri, dict(meta["ref"], stage="consolidation"))
            reason = rule.reason or "max_steps"
            if reason != "converged":
                logger.warning("consolidation stopped (%s) after %d steps: p = %.6g Pa, unbalanced force %.3g",
                               reason, sim.step - meta["stage_start"], row["p"], row["unbalanced_force"])
            results["consolidation"] = {"stop_reason": reason, "converged": reason == "converged",
                                        "steps": int(sim.step - meta["stage_start"]), "stress": tri.confining,
                                        "void_ratio": row["void_ratio"], "p": row["p"],
                                        "unbalanced_force": row["unbalanced_force"],
                                        "stresses": {k: row[k] for k in StopRule.stress_keys(tri)}}
            sim, meta = begin(sim, 0)

        while meta["stage"] != "done":
            k = names.index(meta["stage"])
            name, target = plan[k]
            b = boundary_of(sim, tri)
            rule = state["rule"]
            if rule.reason is None:
                driver.advance(sim, b, meta["ref"], name, meta["stage_start"] + config.stage_max_steps,
                               stop=lambda r: rule.feed(log.last),
                               meta={"ref": meta["ref"], "stage_start": meta["stage_start"]})
            last = log.convert(dict(measure_row(sim, b, tri, dict(meta["ref"], stage=name)), stage=name))
            reason = rule.reason or "max_steps"
            if reason != "converged":
                logger.warning("oedometer stage %s (sigma_v %.6g Pa) stopped (%s) after %d steps: sigma_v = %.6g Pa, "
                               "unbalanced force %.3g", name, target, reason, sim.step - meta["stage_start"],
                               last["sigma_v"], last["unbalanced_force"])
            results["oedometer"].append(
                {"name": name, "target": float(target), "stop_reason": reason, "converged": reason == "converged",
                 "steps": int(sim.step - meta["stage_start"]), "step": int(sim.step),
                 **{c: last[c] for c in ("sigma_v", "sigma_h", "K0", "void_ratio", "eps_lateral", "eps_axial",
                                         "unbalanced_force", "coordination")}})
            sim, meta = begin(sim, k + 1)
        final = os.path.join(out_dir, "final.npz")
        if not (resumed_done and os.path.exists(final)):   # (a finished run rerun: its files are kept as they are)
            save(sim, meta)
            sim.save_checkpoint(final)
    finally:
        log.close()
    data = read_log(log.path)
    summary = _summary(config, tri, info, results)
    plot_compression(data, results["oedometer"], os.path.join(out_dir, "compression.png"),
                     title=f"{config.n} grains, oedometer ({config.boundary}), friction {config.friction:g}")
    summary["status"] = "complete"
    summary["wall_clock_s_this_call"] = time.time() - t0
    summary = write_summary(os.path.join(out_dir, "summary.json"), summary)
    summary["simulation"] = sim
    return summary


def _summary(config, tri, info, results):
    st = results["oedometer"]
    load = [s for s in st if s["name"].startswith("load_")]
    unl = [s for s in st if s["name"].startswith("unload_")]
    cc, cc_res = compression_index([s["sigma_v"] for s in load], [s["void_ratio"] for s in load])
    cs = cs_res = None
    if unl and load:
        pts = [load[-1]] + unl
        cs, cs_res = compression_index([s["sigma_v"] for s in pts], [s["void_ratio"] for s in pts])
    return {"n": config.n, "boundary": config.boundary, "preparation": config.preparation,
            "stresses": list(config.stresses), "unload": list(config.unload), "friction": config.friction,
            "dt": tri.dt, "kn": info["kn"], "kt": info["kt"], "r_mean": info["r_mean"],
            "Cc": cc, "Cc_residual": cc_res, "Cs": cs, "Cs_residual": cs_res,
            "K0": {s["name"]: s["K0"] for s in st},
            "max_abs_eps_lateral": float(max(abs(s["eps_lateral"]) for s in st)) if st else None,
            "stages": results}
