"""Series of drained triaxial tests at several confining stresses and their strength envelope.

:func:`run_series` runs one :func:`dem.geomech.triaxial.run_triaxial` specimen per confining stress, each in its own folder
``<out>/p<stress>/`` (``p50000`` for 50 kPa; an ordinary resumable run: a rerun of the series resumes each
specimen from its checkpoint and repeats nothing that has finished), serially, in worker processes
(``workers``, :class:`concurrent.futures.ProcessPoolExecutor` with the ``spawn`` start method) or on a Dask
cluster (``scheduler``, as :func:`morpho.batch.fit_batch`), then reads the runs back (:func:`envelope_from_runs`)
and writes ``<out>/envelope.json`` and ``<out>/envelope.png``.

Each run is read from its ``log.csv`` (shear rows only):

- **peak**: the row of largest ``q / p`` (for a constant confining stress, the row of largest ``q`` too);
- **critical state**: the mean of the rows in the last ``cs_fraction`` (20 %) of the shear's axial strain, with
  the standard deviation of ``q``, ``p`` and ``e`` over those rows as its spread (a specimen that has not reached a
  steady state by the end of the shear shows it as a large spread; the strain is the user's choice).

The principal stresses of a run are those of axisymmetric compression, ``sigma_1 = p + 2 q / 3`` and ``sigma_3 =
p - q / 3`` (``sigma_2 = sigma_3``; ``q = sqrt(3 J2)`` from the Love-Weber stress), so ``envelope.json`` alone
(``runs``) is enough to recompute the fits. The fits (:func:`fit_envelope`):

- **Mohr-Coulomb** (:func:`fit_mohr_coulomb`), tangent fit in the ``s-t`` plane: the line ``tau = c + sigma tan
  phi`` touches the circle of centre ``s = (sigma_1 + sigma_3) / 2`` and radius ``t = (sigma_1 - sigma_3) / 2``
  when ``t = s sin(phi) + c cos(phi)``; ordinary least squares of ``t`` on ``s`` gives ``sin(phi)`` (slope) and
  ``c cos(phi)`` (intercept). The residual of a circle, ``t - s sin(phi) - c cos(phi)`` (Pa), is its gap to the
  envelope (positive: the circle crosses the line); the fit residual is their root mean square. Peak circles give
  ``phi_peak_deg`` and ``cohesion_pa``, critical-state circles ``phi_cs_deg`` and ``cohesion_cs_pa``.
- **Critical state line** (:func:`fit_critical_state_line`): ``q = M p'`` through the origin (least squares,
  residual: RMS of ``q - M p'`` in Pa; ``phi_cs_from_M_deg = asin(3 M / (6 + M))``, the friction angle of that
  line in compression, for comparison with the tangent fit), and ``e = Gamma - lambda ln(p' / p_ref)`` (least
  squares, ``Gamma`` the void ratio at ``p' = p_ref``, 1 kPa by default as is usual in soil mechanics; residual:
  RMS of ``e``).

With two stresses a two-parameter fit is exact (residual 0): three or more give a residual that means something.
"""
import dataclasses
import logging
import math
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from ..writers import save_png
from .config import TriaxialConfig
from .logs import read_log
from .records import json_clean, read_record, write_json
from .triaxial import run_triaxial

logger = logging.getLogger(__name__)

__all__ = ["run_series", "envelope_from_runs", "fit_envelope", "fit_mohr_coulomb", "fit_critical_state_line",
           "read_run", "series_folder", "parse_stresses", "plot_envelope", "ENVELOPE_FORMAT"]

#: format tag of envelope.json
ENVELOPE_FORMAT = "dem-envelope-1"

#: files the series writes in its folder (besides the p<stress>/ run folders)
PRODUCTS = ("envelope.json", "envelope.png")


# ------------------------------------------------------------------------------------------------ inputs
def _stress_list(confining):
    """The confining stresses as a list of distinct positive finite floats (Pa); ValueError / TypeError naming the
    bad value."""
    if isinstance(confining, (str, bytes)) or not hasattr(confining, "__iter__"):
        raise TypeError(f"confining must be a sequence of stresses (Pa), got {type(confining).__name__}")
    out = []
    for v in confining:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise TypeError(f"confining stresses must be numbers (Pa), got {v!r}")
        v = float(v)
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f"confining stresses must be positive and finite (Pa), got {v!r}")
        out.append(v)
    if not out:
        raise ValueError("confining: no stress given")
    names = [series_folder(v) for v in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"confining stresses given twice: {', '.join(dup)}")
    return out


def parse_stresses(text):
    """A comma-separated list of stresses (Pa), e.g. ``"50e3,100e3,200e3"``, as a list of floats.

    Raises
    ------
    ValueError
        An empty list, an item that is not a number, a stress that is not positive and finite, or a repeated one.
    """
    if not isinstance(text, str):
        raise TypeError(f"expected a comma-separated list of stresses, got {type(text).__name__}")
    items = [s.strip() for s in text.split(",")]
    if not text.strip() or any(not s for s in items):
        raise ValueError(f"a comma-separated list of stresses (Pa) has an empty item: {text!r}")
    vals = []
    for s in items:
        try:
            vals.append(float(s))
        except ValueError:
            raise ValueError(f"{s!r} in {text!r} is not a stress (a number in Pa)") from None
    return _stress_list(vals)


def series_folder(stress):
    """The run folder name of a confining stress: ``p50000`` for 50e3 Pa (``p`` + the stress in Pa, as an integer
    when it is one, else its shortest repr, e.g. ``p12345.5``)."""
    s = float(stress)
    return f"p{int(s)}" if s.is_integer() else f"p{s!r}"


# ------------------------------------------------------------------------------------------------ fits
def _xy(x, y, name_x, name_y, min_n=2):
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim != 1 or x.shape != y.shape:
        raise ValueError(f"{name_x} and {name_y} must be 1-d arrays of the same length, got shapes {x.shape} and "
                         f"{y.shape}")
    if len(x) < min_n:
        raise ValueError(f"the fit needs at least {min_n} points, got {len(x)}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError(f"{name_x} and {name_y} must be finite")
    return x, y


def fit_mohr_coulomb(sigma1, sigma3, cohesion=True):
    """Mohr-Coulomb envelope tangent to Mohr circles (module docstring: least squares of ``t = s sin(phi) + c
    cos(phi)``).

    Parameters
    ----------
    sigma1, sigma3 : (n,) float
        Major and minor principal stresses of each circle (Pa, compression positive).
    cohesion : bool
        Fit the cohesion (at least two circles); False: ``c = 0``, one circle is enough.

    Returns
    -------
    dict
        ``phi_deg``, ``cohesion_pa``, ``residual_pa`` (RMS gap between the circles and the line), ``gaps_pa``
        (n,) (each circle's ``t - s sin(phi) - c cos(phi)``), ``sin_phi``. ``phi_deg`` and ``cohesion_pa`` are NaN
        (with a warning) when the fitted ``sin(phi)`` is not inside (-1, 1) (no Mohr-Coulomb line fits them).

    Raises
    ------
    ValueError
        Shapes that differ, too few circles, non-finite stresses, ``sigma1 < sigma3``.
    """
    s1, s3 = _xy(sigma1, sigma3, "sigma1", "sigma3", 2 if cohesion else 1)
    if np.any(s1 < s3):
        raise ValueError("sigma1 must not be smaller than sigma3 (major and minor principal stresses)")
    s = 0.5 * (s1 + s3)
    t = 0.5 * (s1 - s3)
    if cohesion:
        if np.ptp(s) == 0:
            raise ValueError("the circles all have the same centre: the slope of the envelope is undefined")
        a, b = np.linalg.lstsq(np.column_stack([s, np.ones_like(s)]), t, rcond=None)[0]
    else:
        a, b = float(np.dot(s, t) / np.dot(s, s)), 0.0
    gaps = t - (a * s + b)
    out = {"sin_phi": float(a), "gaps_pa": gaps, "residual_pa": float(np.sqrt(np.mean(gaps ** 2)))}
    if not -1.0 < a < 1.0:
        logger.warning("Mohr-Coulomb fit: sin(phi) = %.6g is outside (-1, 1); phi and c undefined", a)
        out.update(phi_deg=math.nan, cohesion_pa=math.nan)
    else:
        phi = math.asin(a)
        out.update(phi_deg=math.degrees(phi), cohesion_pa=float(b / math.cos(phi)))
    return out


def fit_critical_state_line(p, q, e, p_ref=1e3):
    """Critical state line: ``q = M p'`` through the origin and ``e = Gamma - lambda ln(p' / p_ref)`` (least
    squares).

    Parameters
    ----------
    p, q, e : (n,) float
        Mean effective stress (Pa), deviator stress (Pa) and void ratio at critical state.
    p_ref : float
        Reference stress of ``Gamma`` (Pa; 1 kPa).

    Returns
    -------
    dict
        ``M``, ``M_residual_pa`` (RMS of ``q - M p``), ``phi_cs_from_M_deg`` (``asin(3 M / (6 + M))``, NaN for
        ``M`` outside [0, 3)), ``lambda``, ``Gamma``, ``Gamma_p_ref_pa``, ``csl_e_residual`` (RMS of ``e - Gamma +
        lambda ln(p / p_ref)``), ``q_residuals_pa`` and ``e_residuals`` (n,).

    Raises
    ------
    ValueError
        Fewer than two points, non-finite or non-positive ``p``, all ``p`` equal, a bad ``p_ref``.
    """
    p, q = _xy(p, q, "p", "q")
    p, e = _xy(p, e, "p", "e")
    if isinstance(p_ref, bool) or not isinstance(p_ref, (int, float)) or not math.isfinite(p_ref) or p_ref <= 0:
        raise ValueError(f"p_ref must be a positive stress (Pa), got {p_ref!r}")
    if np.any(p <= 0):
        raise ValueError("p must be positive (Pa)")
    if np.ptp(p) == 0:
        raise ValueError("all p are equal: lambda is undefined")
    m = float(np.dot(p, q) / np.dot(p, p))
    rq = q - m * p
    x = np.log(p / float(p_ref))
    slope, gamma = np.linalg.lstsq(np.column_stack([x, np.ones_like(x)]), e, rcond=None)[0]
    re = e - (gamma + slope * x)
    phi = math.degrees(math.asin(3 * m / (6 + m))) if 0 <= m < 3 else math.nan
    return {"M": m, "M_residual_pa": float(np.sqrt(np.mean(rq ** 2))), "phi_cs_from_M_deg": phi,
            "lambda": float(-slope), "Gamma": float(gamma), "Gamma_p_ref_pa": float(p_ref),
            "csl_e_residual": float(np.sqrt(np.mean(re ** 2))), "q_residuals_pa": rq, "e_residuals": re}


def _principal(p, q):
    p = np.asarray(p, float)
    q = np.asarray(q, float)
    return p + 2.0 * q / 3.0, p - q / 3.0


_RUN_KEYS = ("confining", "peak_q", "peak_p", "cs_q", "cs_p", "cs_e")


def fit_envelope(runs, p_ref=1e3):
    """The strength envelope of a series of runs.

    Parameters
    ----------
    runs : sequence of dict
        One per confining stress, with at least ``confining``, ``peak_q``, ``peak_p``, ``cs_q``, ``cs_p`` and
        ``cs_e`` (Pa, Pa, Pa, Pa, Pa, -; e.g. :func:`read_run`); at least two.
    p_ref : float
        Reference stress of ``Gamma`` (Pa).

    Returns
    -------
    dict
        ``phi_peak_deg``, ``cohesion_pa``, ``phi_peak_residual_pa`` (peak circles, tangent fit), ``phi_cs_deg``,
        ``cohesion_cs_pa``, ``phi_cs_residual_pa`` (critical-state circles), ``M``, ``M_residual_pa``,
        ``phi_cs_from_M_deg``, ``lambda``, ``Gamma``, ``Gamma_p_ref_pa``, ``csl_e_residual``, ``n_runs``,
        ``method`` (the fits in words) and ``runs`` (the given runs sorted by confining stress, each with its
        circle gaps and CSL residuals added).

    Raises
    ------
    ValueError
        Fewer than two runs, a run without one of the keys or with a non-finite value.
    """
    if isinstance(runs, dict) or not hasattr(runs, "__iter__"):
        raise TypeError(f"runs must be a sequence of dicts, got {type(runs).__name__}")
    runs = [dict(r) for r in runs]
    if len(runs) < 2:
        raise ValueError(f"an envelope needs at least two runs (confining stresses), got {len(runs)}")
    for i, r in enumerate(runs):
        miss = [k for k in _RUN_KEYS if k not in r]
        if miss:
            raise ValueError(f"run {i} has no {', '.join(miss)}")
        for k in _RUN_KEYS:
            v = r[k]
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or \
                    not math.isfinite(v):
                raise ValueError(f"run {i} ({k}) is {v!r}, not a finite number")
    runs.sort(key=lambda r: r["confining"])
    col = {k: np.array([float(r[k]) for r in runs]) for k in _RUN_KEYS}
    peak = fit_mohr_coulomb(*_principal(col["peak_p"], col["peak_q"]))
    cs = fit_mohr_coulomb(*_principal(col["cs_p"], col["cs_q"]))
    csl = fit_critical_state_line(col["cs_p"], col["cs_q"], col["cs_e"], p_ref=p_ref)
    for i, r in enumerate(runs):
        r.update(peak_gap_pa=float(peak["gaps_pa"][i]), cs_gap_pa=float(cs["gaps_pa"][i]),
                 cs_q_residual_pa=float(csl["q_residuals_pa"][i]), cs_e_residual=float(csl["e_residuals"][i]))
    return {"phi_peak_deg": peak["phi_deg"], "cohesion_pa": peak["cohesion_pa"],
            "phi_peak_residual_pa": peak["residual_pa"],
            "phi_cs_deg": cs["phi_deg"], "cohesion_cs_pa": cs["cohesion_pa"], "phi_cs_residual_pa": cs["residual_pa"],
            "M": csl["M"], "M_residual_pa": csl["M_residual_pa"], "phi_cs_from_M_deg": csl["phi_cs_from_M_deg"],
            "lambda": csl["lambda"], "Gamma": csl["Gamma"], "Gamma_p_ref_pa": csl["Gamma_p_ref_pa"],
            "csl_e_residual": csl["csl_e_residual"], "n_runs": len(runs),
            "method": {
                "principal_stresses": "axisymmetric compression: sigma_1 = p + 2q/3, sigma_3 = p - q/3",
                "mohr_coulomb": "tangent fit: least squares of t = s sin(phi) + c cos(phi), s = (sigma_1 + "
                                "sigma_3)/2, t = (sigma_1 - sigma_3)/2; residual = RMS of the circle-line gaps (Pa)",
                "csl_q_p": "least squares of q = M p' through the origin; residual = RMS of q - M p' (Pa)",
                "csl_e_lnp": "least squares of e = Gamma - lambda ln(p'/p_ref); residual = RMS of e"},
            "runs": runs}


# ------------------------------------------------------------------------------------------------ reading runs
def read_run(run_dir, cs_fraction=0.2):
    """Peak and critical state of one finished triaxial run folder (module docstring).

    Parameters
    ----------
    run_dir : str or Path
        A :func:`dem.geomech.triaxial.run_triaxial` folder (``config.json`` and ``log.csv`` with shear rows).
    cs_fraction : float
        The critical state is the mean of the shear rows in the last ``cs_fraction`` of the shear's axial strain
        (0 < cs_fraction <= 1).

    Returns
    -------
    dict
        ``confining`` (Pa, from the run's config), ``dir``, ``peak_q``, ``peak_p``, ``peak_q_over_p``,
        ``peak_eps_z``, ``peak_e``, ``cs_q``, ``cs_p``, ``cs_e``, ``cs_q_std``, ``cs_p_std``, ``cs_e_std``,
        ``cs_rows`` (rows averaged), ``cs_eps_z_from``, ``final_eps_z``, ``final_eps_v``.

    Raises
    ------
    ValueError
        A folder without a run record or log, a log without shear rows, a bad ``cs_fraction``.
    """

    if isinstance(cs_fraction, bool) or not isinstance(cs_fraction, (int, float)) or \
            not 0 < cs_fraction <= 1:
        raise ValueError(f"cs_fraction must be in (0, 1], got {cs_fraction!r}")
    run_dir = os.fspath(run_dir)
    cfg_path = os.path.join(run_dir, "config.json")
    log_path = os.path.join(run_dir, "log.csv")
    for p in (cfg_path, log_path):
        if not os.path.isfile(p):
            raise ValueError(f"{run_dir} is not a finished triaxial run: {os.path.basename(p)} is missing")
    rec = read_record(cfg_path)
    confining = float(rec["config"].get("confining", math.nan))
    log = read_log(log_path)
    sh = log["stage"] == "shear"
    if np.count_nonzero(sh) < 2:
        raise ValueError(f"{log_path} has no shear rows: the run in {run_dir} has not been sheared")
    q, p, e, ez = log["q"][sh], log["p"][sh], log["void_ratio"][sh], log["eps_z"][sh]
    with np.errstate(invalid="ignore", divide="ignore"):
        qp = np.where(p > 0, q / np.where(p > 0, p, 1.0), -np.inf)
    k = int(np.argmax(qp))
    lo = ez[-1] - cs_fraction * (ez[-1] - ez[0])
    w = ez >= lo
    return {"confining": confining, "dir": run_dir,
            "peak_q": float(q[k]), "peak_p": float(p[k]), "peak_q_over_p": float(qp[k]),
            "peak_eps_z": float(ez[k]), "peak_e": float(e[k]),
            "cs_q": float(np.mean(q[w])), "cs_p": float(np.mean(p[w])), "cs_e": float(np.mean(e[w])),
            "cs_q_std": float(np.std(q[w])), "cs_p_std": float(np.std(p[w])), "cs_e_std": float(np.std(e[w])),
            "cs_rows": int(np.count_nonzero(w)), "cs_eps_z_from": float(lo),
            "final_eps_z": float(ez[-1]), "final_eps_v": float(log["eps_v"][sh][-1])}


def envelope_from_runs(dirs, cs_fraction=0.2, p_ref=1e3):
    """The envelope of finished run folders: :func:`read_run` of each, then :func:`fit_envelope`.

    Parameters
    ----------
    dirs : sequence of str or Path
        At least two run folders (different confining stresses).
    cs_fraction : float
    p_ref : float

    Returns
    -------
    dict
        :func:`fit_envelope`'s result, plus ``cs_fraction``.
    """
    if isinstance(dirs, (str, bytes, os.PathLike)):
        raise TypeError("dirs must be a sequence of run folders, not one path")
    runs = [read_run(d, cs_fraction) for d in dirs]
    conf = [r["confining"] for r in runs]
    if len(set(conf)) != len(conf):
        raise ValueError(f"two run folders have the same confining stress: {conf}")
    env = fit_envelope(runs, p_ref=p_ref)
    env["cs_fraction"] = float(cs_fraction)
    return env


# ------------------------------------------------------------------------------------------------ plot
def plot_envelope(env, path):
    """``envelope.png``: Mohr circles at peak (solid) and critical state (dashed) with the two Mohr-Coulomb lines;
    the critical states in q-p' with the line ``q = M p'``; e against ln p' with the critical state line. Written
    atomically."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker


    runs = env["runs"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), gridspec_kw={"width_ratios": [1.8, 1, 1]})
    ax = axes[0]
    th = np.linspace(0, np.pi, 181)
    smax = 0.0
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, r in enumerate(runs):
        c = colors[i % len(colors)]
        for kind, ls in (("peak", "-"), ("cs", "--")):
            s1, s3 = _principal(r[f"{kind}_p"], r[f"{kind}_q"])
            s, t = 0.5 * (s1 + s3), 0.5 * (s1 - s3)
            ax.plot((s + t * np.cos(th)) / 1e3, t * np.sin(th) / 1e3, ls, color=c, lw=1.1,
                    label=f"{r['confining'] / 1e3:g} kPa" if kind == "peak" else None)
            smax = max(smax, float(s1))
    sig = np.linspace(0, smax * 1.05, 50)
    for kind, phi, c, ls in (("peak", env["phi_peak_deg"], env["cohesion_pa"], "-"),
                             ("cs", env["phi_cs_deg"], env["cohesion_cs_pa"], "--")):
        if phi is not None and c is not None and math.isfinite(phi) and math.isfinite(c):
            ax.plot(sig / 1e3, (c + sig * math.tan(math.radians(phi))) / 1e3, ls, color="k", lw=1,
                    label=f"{kind}: phi {phi:.1f} deg, c {c / 1e3:.2f} kPa")
    ax.set_xlabel("sigma (kPa)")
    ax.set_ylabel("tau (kPa)")
    ax.set_xlim(0, smax * 1.05 / 1e3)
    ax.set_ylim(0, None)
    ax.set_aspect("equal", adjustable="box")
    ax.set_title("Mohr circles: peak (solid), critical state (dashed)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    ax = axes[1]
    p = np.array([r["cs_p"] for r in runs])
    pk = np.array([r["peak_p"] for r in runs])
    ax.errorbar(p / 1e3, np.array([r["cs_q"] for r in runs]) / 1e3,
                xerr=np.array([r.get("cs_p_std", 0.0) for r in runs]) / 1e3,
                yerr=np.array([r.get("cs_q_std", 0.0) for r in runs]) / 1e3, fmt="o", label="critical state")
    ax.plot(pk / 1e3, np.array([r["peak_q"] for r in runs]) / 1e3, "^", label="peak")
    pp = np.linspace(0, max(p.max(), pk.max()) * 1.1, 20)
    ax.plot(pp / 1e3, env["M"] * pp / 1e3, "k-", lw=1, label=f"q = M p', M = {env['M']:.3f}")
    ax.set_xlabel("p' (kPa)")
    ax.set_ylabel("q (kPa)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax = axes[2]
    ax.errorbar(p / 1e3, [r["cs_e"] for r in runs], yerr=[r.get("cs_e_std", 0.0) for r in runs], fmt="o",
                label="critical state")
    pl = np.geomspace(p.min() / 1.3, p.max() * 1.3, 20)
    ax.plot(pl / 1e3, env["Gamma"] - env["lambda"] * np.log(pl / env["Gamma_p_ref_pa"]), "k-", lw=1,
            label=f"lambda {env['lambda']:.4f}, Gamma {env['Gamma']:.4f} (p_ref {env['Gamma_p_ref_pa'] / 1e3:g} kPa)")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xticks(p / 1e3)
    ax.set_xticklabels([f"{v / 1e3:.0f}" for v in p])
    ax.set_xlabel("p' (kPa; ticks at the critical states)")
    ax.set_ylabel("void ratio e")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    save_png(fig, path)


# ------------------------------------------------------------------------------------------------ series
def _run_one(payload):
    """Worker: one run of the series (never raises: an error is returned as a record)."""
    library, run_dir, config_dict, force = payload
    try:
        s = run_triaxial(library, run_dir, TriaxialConfig.from_dict(config_dict), force=force)
        s.pop("simulation", None)
        return {"status": "ok", "dir": run_dir, "summary": s}
    except Exception as exc:  # reported with the others' results
        return {"status": "failed", "dir": run_dir, "error": f"{type(exc).__name__}: {exc}"}


def _executor_iter(payloads, workers, scheduler):
    """Yield worker outputs as they complete (the pattern of :mod:`morpho.batch`)."""
    if scheduler is not None:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
        client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
        own = client is not scheduler
        try:
            futures = [client.submit(_run_one, p, pure=False) for p in payloads]
            for fut in dask_completed(futures):
                try:
                    yield fut.result()
                except Exception as exc:  # a lost worker
                    yield {"status": "failed", "dir": payloads[futures.index(fut)][1],
                           "error": f"{type(exc).__name__}: {exc}"}
        finally:
            if own:
                client.close()
    elif int(workers) > 1:
        with ProcessPoolExecutor(max_workers=int(workers), mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(_run_one, p): p for p in payloads}
            for fut in as_completed(futs):
                try:
                    yield fut.result()
                except Exception as exc:  # a crashed worker process
                    yield {"status": "failed", "dir": futs[fut][1], "error": f"{type(exc).__name__}: {exc}"}
    else:
        for p in payloads:
            yield _run_one(p)


def run_series(library, out_dir, config, confining, workers=1, scheduler=None, force=False, cs_fraction=0.2,
               p_ref=1e3, progress=None):
    """Triaxial tests at several confining stresses and their envelope (module docstring).

    Parameters
    ----------
    library : str, Path, GrainLibrary or (m, 8) array
        See :func:`dem.geomech.grains.load_grains` (with workers or a cluster, a path every worker can read).
    out_dir : str or Path
        The series folder: run folders ``p<stress>/`` and ``envelope.json``, ``envelope.png``.
    config : dem.geomech.config.TriaxialConfig
        The configuration of every run; its ``confining`` is replaced by each stress.
    confining : sequence of float
        At least two distinct confining stresses (Pa).
    workers : int
        Runs at the same time in worker processes (1: one after the other in this process).
    scheduler : str or dask.distributed.Client, optional
        A Dask scheduler address (or client): the runs are submitted to that cluster (``workers`` is ignored);
        the workers must see ``out_dir`` and the library at the same paths.
    force : bool
        Start every run over (:func:`dem.geomech.triaxial.run_triaxial`).
    cs_fraction, p_ref : float
        See :func:`read_run` and :func:`fit_critical_state_line`.
    progress : callable, optional
        ``progress(event)`` as each run ends: a dict with ``confining``, ``dir``, ``status`` (``"ok"`` or
        ``"failed"``), ``done`` and ``total``.

    Returns
    -------
    dict
        The envelope (as written to ``envelope.json``: :func:`envelope_from_runs`' result with ``format``,
        ``config`` and ``summaries``, each run's summary without the simulation).

    Raises
    ------
    ValueError
        Bad stresses or workers; any run that failed (after all the others have finished: they are kept, a rerun
        resumes them), naming the stresses and errors.
    """

    if not isinstance(config, TriaxialConfig):
        raise TypeError(f"config must be a TriaxialConfig, got {type(config).__name__}")
    stresses = _stress_list(confining)
    if len(stresses) < 2:
        raise ValueError(f"a series needs at least two confining stresses, got {len(stresses)}")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if isinstance(cs_fraction, bool) or not isinstance(cs_fraction, (int, float)) or not 0 < cs_fraction <= 1:
        raise ValueError(f"cs_fraction must be in (0, 1], got {cs_fraction!r}")
    out_dir = os.fspath(out_dir)
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ValueError(f"the series folder {out_dir} is an existing file")
    os.makedirs(out_dir, exist_ok=True)
    if isinstance(library, os.PathLike):
        library = os.fspath(library)
    if (workers > 1 or scheduler is not None) and isinstance(library, str):
        library = os.path.abspath(library)
    dirs = [os.path.abspath(os.path.join(out_dir, series_folder(s))) for s in stresses]
    payloads = [(library, d, dataclasses.replace(config, confining=s).to_dict(), bool(force))
                for s, d in zip(stresses, dirs)]
    by_dir = dict(zip(dirs, stresses))
    results = {}
    for i, res in enumerate(_executor_iter(payloads, min(int(workers), len(payloads)), scheduler)):
        results[res["dir"]] = res
        if res["status"] != "ok":
            logger.error("series run %s failed: %s", res["dir"], res["error"])
        if progress is not None:
            progress({"confining": by_dir[res["dir"]], "dir": res["dir"], "status": res["status"], "done": i + 1,
                      "total": len(payloads)})
    failed = [results[d] for d in dirs if results[d]["status"] != "ok"]
    if failed:
        raise ValueError("series runs failed (the others are finished; rerun the series to resume): " +
                         "; ".join(f"{by_dir[r['dir']]:.6g} Pa ({r['dir']}): {r['error']}" for r in failed))
    env = envelope_from_runs(dirs, cs_fraction=cs_fraction, p_ref=p_ref)
    for r in env["runs"]:
        r["dir"] = os.path.relpath(r["dir"], out_dir)
    doc = {"format": ENVELOPE_FORMAT, **env,
           "config": {k: v for k, v in config.to_dict().items() if k != "confining"}, "confining": stresses,
           "summaries": {series_folder(by_dir[d]): results[d]["summary"] for d in dirs}}
    clean, notes = json_clean(doc)
    if notes:
        clean["non_finite"] = notes
        logger.warning("envelope values that are not finite (written as null): %s",
                       ", ".join(f"{k} = {v}" for k, v in notes.items()))
    write_json(os.path.join(out_dir, "envelope.json"), clean, sort_keys=False)
    plot_envelope(env, os.path.join(out_dir, "envelope.png"))
    return clean
