"""Oedometric (K0) compression: lateral strain zero, vertical stress servoed through loading and unloading stages.

The specimen is prepared as ``dem triaxial`` prepares it (:mod:`dem.triaxial`): expansion packing in a rigid box
(or a periodic cell), then either (``preparation="isotropic"``, default) isotropic consolidation by the six servo
walls to ``consolidation_stress`` (default: the first stage stress) with the triaxial stop rule, or
(``preparation="k0"``) none: the first stage compresses the expanded packing vertically from rest.

Then one stage per vertical stress of ``stresses`` (increasing: loading) and of ``unload`` (decreasing:
unloading). Each stage is a stage transition of :func:`dem.triaxial._restage` (grain friction ``friction``,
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
import shutil

import numpy as np

from morpho.atomic import atomic_open

from .. import triaxial as _tx
from ..triaxial import TriaxialConfig, load_grains, resolve_dt

logger = logging.getLogger(__name__)

__all__ = ["OedometerConfig", "run_oedometer", "read_log", "plot_compression", "compression_index", "LOG_COLUMNS"]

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

_PRODUCTS = ("config.json", "log.csv", "checkpoint.npz", "checkpoint.prev.npz", "final.npz", "summary.json",
             "compression.png")

_META_KEY = "oedometer_meta"

# the preparation fields shared with the triaxial pipeline take its defaults
_TX_DEFAULTS = {f.name: f.default for f in dataclasses.fields(TriaxialConfig)}


def _stress_list(v, name, allow_empty=False):
    if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
        v = [v]
    out = tuple(_tx._number(x, f"{name}[{i}]", lo=0.0) for i, x in enumerate(v))
    if not out and not allow_empty:
        raise ValueError(f"{name} needs at least one stress")
    return out


@dataclasses.dataclass
class OedometerConfig(_tx._ConfigRecord):
    """Parameters of the oedometer test (SI units; JSON round trip with :meth:`to_dict` / :meth:`from_dict`).

    The preparation fields have the meaning and the defaults of the :class:`dem.triaxial.TriaxialConfig` fields of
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
        Time step (s); ``"auto"`` (default): :func:`dem.triaxial.resolve_dt`.
    kn_over_r, kt_over_r, friction_wall, density_scale, damping, boundary, seed, log_every, checkpoint_every,
    threads, scale, expansion_initial_scale, expansion_solid_fraction, aspect, expansion_stages,
    expansion_growth_steps, expansion_relax_steps, expansion_reset_every, consolidation_max_strain_rate,
    servo_gain_factor, servo_gain, accuracy
        As in :class:`dem.triaxial.TriaxialConfig`.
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
        self.consolidation_stress = _tx._number(self.consolidation_stress, "consolidation_stress", lo=0.0,
                                                allow_none=True)
        if self.consolidation_stress is not None and self.preparation == "k0":
            raise ValueError("consolidation_stress applies to preparation='isotropic' only")
        if not (isinstance(self.plateau_window, str) and self.plateau_window == "auto"):
            self.plateau_window = _tx._number(self.plateau_window, "plateau_window", lo=1, lo_open=False,
                                              integer=True, allow_none=True)
        self.stage_max_steps = _tx._number(self.stage_max_steps, "stage_max_steps", lo=1, lo_open=False,
                                           integer=True)
        self.max_strain_rate = _tx._number(self.max_strain_rate, "max_strain_rate", lo=0.0)
        self.friction = _tx._number(self.friction, "friction", lo=0.0, lo_open=False)
        self.triaxial_config()        # validates the shared fields (TriaxialConfig's messages)

    @property
    def window(self):
        """int or None: the plateau window in steps (``"auto"`` resolved)."""
        return 20 * self.log_every if self.plateau_window == "auto" else self.plateau_window

    def triaxial_config(self):
        """The :class:`dem.triaxial.TriaxialConfig` of the preparation stages (``confining`` the consolidation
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


def _rank(stage, names):
    if stage in _STAGE_RANK_BASE:
        return _STAGE_RANK_BASE[stage]
    if stage == "done":
        return 2 + len(names)
    return 2 + names.index(stage)


class _OedLog:
    """``log.csv`` of the oedometer (:data:`LOG_COLUMNS`), appended and flushed; converts the triaxial rows of
    :func:`dem.triaxial._measure` (``last``: the last converted row)."""

    def __init__(self, path, periodic, names):
        self.path = path
        self.periodic = periodic
        self.names = list(names)
        self.fh = None
        self.target = math.nan
        self.lateral0 = None      # (lx, ly, lz) at the start of the oedometric stages
        self.last = None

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
        if self.fh is None:
            self.fh = open(self.path, "a", encoding="utf-8", newline="")
        self.fh.write(",".join(_tx._fmt(self.last[k]) for k in LOG_COLUMNS) + "\n")
        self.fh.flush()

    def truncate(self, last_step, stage=None):
        """Keep the header and the complete rows up to the checkpoint at ``last_step`` in stage ``stage`` (at that
        step, the rows of stages up to ``stage``); rewrite atomically."""
        keep = []
        fix = "use force=True (--force) to start the run over"
        if os.path.exists(self.path) and last_step >= 0:
            try:
                with open(self.path, encoding="utf-8", newline="") as fh:
                    lines = fh.read().split("\n")
            except UnicodeDecodeError as exc:
                raise ValueError(f"{self.path} is not an oedometer log (not UTF-8 text: {exc}); {fix}") from None
            if lines[0].split(",") != list(LOG_COLUMNS):
                raise ValueError(f"{self.path} is not an oedometer log (its header is not {','.join(LOG_COLUMNS[:4])}"
                                 f",...); {fix}")
            rank = _rank(stage, self.names)
            known = set(_STAGE_RANK_BASE) | set(self.names)
            for i, line in enumerate(lines[1:-1]):   # the last piece has no newline: incomplete (a kill) or empty
                parts = line.split(",")
                if len(parts) != len(LOG_COLUMNS) or parts[0] not in known or not parts[1].isdigit():
                    raise ValueError(f"{self.path} line {i + 2} is not a row of the oedometer log; {fix}")
                step = int(parts[1])
                if step < last_step or (step == last_step and _rank(parts[0], self.names) <= rank):
                    keep.append(line)
        with atomic_open(self.path, "w", newline="") as fh:
            fh.write(",".join(LOG_COLUMNS) + "\n")
            for line in keep:
                fh.write(line + "\n")

    def close(self):
        if self.fh is not None:
            self.fh.close()
            self.fh = None


def read_log(path):
    """``log.csv`` of :func:`run_oedometer` as a dict of arrays (``stage`` str, ``step`` int, the rest float)."""
    return _tx._read_stage_log(path, LOG_COLUMNS, "an oedometer log")


# ---------------------------------------------------------------------------------------------------- stage rule
class _StageRule:
    """Equilibrium rule of an oedometric stage, fed every logged (converted) row of the stage in order; its state
    is a JSON-exact record (:meth:`state`) kept in the checkpoints. ``reason``: "converged", "plateau" or None."""

    def __init__(self, target, tol, unb_tol, window, state=None):
        self.target, self.tol, self.unb_tol, self.window = target, tol, unb_tol, window
        st = state or {}
        self.steps = list(st.get("steps", []))
        self.within = list(st.get("within", []))
        self.unb = list(st.get("unb", []))
        self.reason = st.get("reason")

    def state(self):
        return {"steps": self.steps, "within": self.within, "unb": self.unb, "reason": self.reason}

    def feed(self, row, check=True):
        step = int(row["step"])
        ok = bool(abs(row["sigma_v"] / self.target - 1.0) <= self.tol)
        unb = float(row["unbalanced_force"])
        self.steps.append(step)
        self.within.append(ok)
        self.unb.append(unb)
        if not check:
            return False
        if ok and unb < self.unb_tol:
            self.reason = "converged"
            return True
        w = self.window
        if w is None or not ok or step - self.steps[0] < 2 * w:
            return False
        st = np.asarray(self.steps)
        recent = st > step - w
        before = (st > step - 2 * w) & ~recent
        u = np.asarray(self.unb, float)
        if not before.any() or not all(np.asarray(self.within)[recent]) or \
                not np.all(np.isfinite(u[recent | before])):
            return False
        if u[recent].min() >= u[before].min():
            self.reason = "plateau"
            return True
        return False


class _Recorded:
    """The consolidation stop rule of :mod:`dem.triaxial` (``_StopRule``) with the rows it was fed kept: its
    checkpoint state is those rows (JSON-exact), and a resume rebuilds the rule by feeding them again in order
    (whatever the rule's internal bookkeeping)."""

    def __init__(self, config, rows=()):
        self.rule = _tx._StopRule(config)
        self.rows = []
        for i, r in enumerate(rows):
            self.feed(r, check=i > 0)

    @property
    def reason(self):
        return self.rule.reason

    def feed(self, row, check=True):
        self.rows.append(dict(row))
        return self.rule.feed(row, check=check)

    __call__ = feed

    def status(self):
        return self.rule.status() if hasattr(self.rule, "status") else {}

    def state(self):
        return {"rows": self.rows}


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


def plot_compression(log, stages, path, title=""):
    """``e`` against ``sigma_v`` (log axis) and ``K0`` against ``sigma_v`` of an oedometer log
    (:func:`read_log`): the logged path of the oedometric stages (line) and the stage ends (markers); PNG
    written atomically.

    Parameters
    ----------
    log : dict of arrays
    stages : list of dict
        The ``summary["stages"]["oedometer"]`` entries (``name``, ``sigma_v``, ``void_ratio``, ``K0``).
    path : str
    title : str
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..writers import save_png

    sel = np.array([s.startswith(("load_", "unload_")) for s in log["stage"]], bool)
    sel &= log["sigma_v"] > 0
    fig, axes = plt.subplots(2, 1, figsize=(5, 6.5), sharex=True)
    axes[0].semilogx(log["sigma_v"][sel], log["void_ratio"][sel], "-", lw=0.8, color="0.6", label="path")
    axes[1].semilogx(log["sigma_v"][sel], log["K0"][sel], "-", lw=0.8, color="0.6")
    loading = [s for s in stages if s["name"].startswith("load_")]
    for kind, mk, col in (("load_", "o", "C0"), ("unload_", "s", "C3")):
        pts = [s for s in stages if s["name"].startswith(kind)]
        if pts and kind == "unload_" and loading:
            pts = loading[-1:] + pts        # the unloading branch starts at the last loading stage
        if pts:
            sv = [s["sigma_v"] for s in pts]
            axes[0].semilogx(sv, [s["void_ratio"] for s in pts], mk + "-", color=col,
                             label="loading" if kind == "load_" else "unloading")
            axes[1].semilogx(sv, [s["K0"] for s in pts], mk + "-", color=col)
    axes[0].set_ylabel("void ratio e")
    axes[1].set_ylabel("K0 = sigma_h / sigma_v")
    axes[1].set_xlabel("sigma_v (Pa)")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    axes[0].set_title(title, fontsize=9)
    fig.tight_layout()
    save_png(fig, path)


# ---------------------------------------------------------------------------------------------------- files
def _save_ckpt(path, sim, meta):
    from ..simulation import _atomic_savez
    data = sim.state.snapshot()
    data[_META_KEY] = np.array(json.dumps(_tx._json_tagged(meta), allow_nan=False))
    if os.path.exists(path):
        os.replace(path, _tx._prev_path(path))
    _atomic_savez(path, **data)


def _load_ckpt(path):
    from ..state import read_checkpoint, restore
    d = read_checkpoint(path)
    if _META_KEY not in d:
        raise ValueError(f"{path} is not an oedometer checkpoint (no {_META_KEY!r} record)")
    raw = d.pop(_META_KEY)
    try:
        meta = json.loads(str(raw), object_hook=_tx._json_untag)
    except ValueError as exc:
        raise ValueError(f"{path}: its {_META_KEY!r} record is unreadable ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != RECORD_FORMAT or \
            not isinstance(meta.get("stage"), str) or not isinstance(meta.get("info"), dict):
        raise ValueError(f"{path}: its {_META_KEY!r} record is not an oedometer run record")
    return restore(d, source=path), meta


def _load_resume(ckpt):
    errors = []
    for path in (ckpt, _tx._prev_path(ckpt)):
        if not os.path.exists(path):
            continue
        try:
            sim, meta = _load_ckpt(path)
        except (ValueError, TypeError, OSError) as exc:
            errors.append(str(exc))
            continue
        if errors:
            logger.warning("%s; resuming from the previous checkpoint %s instead", errors[0], path)
        return sim, meta
    folder = os.path.dirname(ckpt) or "."
    raise ValueError(f"the run in {folder} cannot be resumed: {'; '.join(errors)}. Delete the unreadable "
                     f"checkpoint file(s), use another folder, or force=True (--force) to start over")


def _differences(record, old):
    a, b = record.get("config", {}), old.get("config", {})
    diff = sorted(k for k in set(a) | set(b) if k not in _RESULT_NEUTRAL and a.get(k) != b.get(k))
    if old.get("grains") != record.get("grains"):
        diff.append("grains (library or selection)")
    return diff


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
        found = [n for n in _PRODUCTS if os.path.lexists(os.path.join(out_dir, n))]
        if found:
            raise ValueError(f"{out_dir} holds {', '.join(found)} but no oedometer run record (config.json): not a "
                             f"run to resume, and they would be overwritten; use another folder, or force=True "
                             f"(--force) to replace them")


def _clear(out_dir):
    for name in _PRODUCTS:
        p = os.path.join(out_dir, name)
        if os.path.isdir(p):
            shutil.rmtree(p)
        elif os.path.exists(p):
            os.remove(p)


# ---------------------------------------------------------------------------------------------------- servo
def _stage_updaters(sim, boundary, cfg, tri, info, target):
    from ..updaters import CellServo, WallServo

    if cfg.boundary == "periodic":
        gain = _tx._Cell.gain(tri, info["kn"], info["d_mean"])
        return [CellServo(stress=(None, None, target), strain_rate=(0.0, 0.0, None), gain=gain,
                          max_strain_rate=cfg.max_strain_rate, every=1)]
    gain = _tx.servo_gain(tri, info["kn_wall"], info["d_min"])
    vmax = 0.5 * cfg.max_strain_rate * float(boundary.lengths()[2])
    return [WallServo(boundary.box[4:6], target, gain, vmax, every=1)]


# ---------------------------------------------------------------------------------------------------- pipeline
def run_oedometer(library, out_dir, config, progress=None, force=False):
    """Oedometric compression into ``out_dir``: preparation, loading and unloading stages, log, plot, summary
    (module docstring).

    Parameters
    ----------
    library : GrainLibrary, (m, 8) array or path
        See :func:`dem.triaxial.load_grains`.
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
    import time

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
              "grains": _tx._fingerprint(rows, density), "dt": tri.dt}
    if force:
        _clear(out_dir)
    have_ckpt = os.path.exists(ckpt) or os.path.exists(_tx._prev_path(ckpt))
    _check_folder(out_dir, record, have_ckpt)
    plan = config.stages()
    names = [p[0] for p in plan]
    log = _OedLog(os.path.join(out_dir, "log.csv"), config.boundary == "periodic", names)
    driver = _tx._Driver(tri, log=log, progress=None)
    if progress is not None:
        driver.progress = lambda ev: progress(dict(ev, oedometer_row=log.last if ev.get("row") is not None
                                                   else None, target=log.target))
    state = {}          # the current stage's rule (its state goes into the checkpoints)

    def save(sim, meta):
        rule = state.get("rule")
        meta = dict(meta, format=RECORD_FORMAT, record=record, target=log.target, lateral0=log.lateral0,
                    rule=None if rule is None else rule.state())
        _save_ckpt(ckpt, sim, meta)

    t0 = time.time()
    try:
        if have_ckpt:
            sim, meta = _load_resume(ckpt)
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
            sim, info = _tx._build_expansion(rows, density, tri)
            b = _tx._boundary(sim, tri)
            meta = {"stage": "expansion", "info": info, "stage_start": 0, "results": {"oedometer": []},
                    "ref": _tx._reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])}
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
            sim = _tx._restage(sim, config.friction)
            b = _tx._boundary(sim, tri)
            if log.lateral0 is None:
                log.lateral0 = [float(v) for v in b.lengths()]
            for u in _stage_updaters(sim, b, config, tri, info, target):
                sim.add_updater(u)
            log.target = float(target)
            ref = _tx._reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
            state["rule"] = _StageRule(target, config.stress_tolerance, config.unbalanced_tolerance, config.window)
            driver.row(sim, b, ref, name)
            state["rule"].feed(log.last, check=False)
            m = base(name, ref, sim.step)
            save(sim, m)
            return sim, m

        if meta["stage"] == "expansion":
            b = _tx._boundary(sim, tri)
            driver.advance(sim, b, meta["ref"], "expansion", tri.expansion_steps,
                           meta={"ref": meta["ref"], "stage_start": 0})
            results["expansion"] = {"steps": int(sim.step)}
            if config.preparation == "isotropic":
                sim, b = _tx._begin_consolidation(sim, tri, info)
                log.target = float(tri.confining)
                ref = _tx._reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
                state["rule"] = _Recorded(tri)
                state["rule"].feed(driver.row(sim, b, ref, "consolidation"), check=False)
                meta = base("consolidation", ref, sim.step)
                save(sim, meta)
            else:
                sim, meta = begin(sim, 0)
        elif meta["stage"] == "consolidation":
            state["rule"] = _Recorded(tri, (meta.get("rule") or {}).get("rows", ()))
        elif meta["stage"] != "done":
            state["rule"] = _StageRule(log.target, config.stress_tolerance, config.unbalanced_tolerance,
                                       config.window, meta.get("rule"))

        if meta["stage"] == "consolidation":
            b = _tx._boundary(sim, tri)
            rule = state["rule"]
            row = None
            if rule.reason is None:
                row = driver.advance(sim, b, meta["ref"], "consolidation",
                                     meta["stage_start"] + tri.consolidation_max_steps, stop=rule,
                                     meta={"ref": meta["ref"], "stage_start": meta["stage_start"]})
            if row is None:
                row = _tx._measure(sim, b, tri, dict(meta["ref"], stage="consolidation"))
            reason = rule.reason or "max_steps"
            if reason != "converged":
                logger.warning("consolidation stopped (%s) after %d steps: p = %.6g Pa, unbalanced force %.3g",
                               reason, sim.step - meta["stage_start"], row["p"], row["unbalanced_force"])
            results["consolidation"] = {"stop_reason": reason, "converged": reason == "converged",
                                        "steps": int(sim.step - meta["stage_start"]), "stress": tri.confining,
                                        "void_ratio": row["void_ratio"], "p": row["p"],
                                        "unbalanced_force": row["unbalanced_force"],
                                        "stresses": {k: row[k] for k in _tx._StopRule.stress_keys(tri)}}
            sim, meta = begin(sim, 0)

        while meta["stage"] != "done":
            k = names.index(meta["stage"])
            name, target = plan[k]
            b = _tx._boundary(sim, tri)
            rule = state["rule"]
            if rule.reason is None:
                driver.advance(sim, b, meta["ref"], name, meta["stage_start"] + config.stage_max_steps,
                               stop=lambda r: rule.feed(log.last),
                               meta={"ref": meta["ref"], "stage_start": meta["stage_start"]})
            last = log.convert(dict(_tx._measure(sim, b, tri, dict(meta["ref"], stage=name)), stage=name))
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
    summary = _tx._write_summary(os.path.join(out_dir, "summary.json"), summary)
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
