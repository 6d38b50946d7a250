"""Element tests on grain assemblies: expansion packing, isotropic consolidation and triaxial compression.

The pipeline of Zhao & Zhao (2019) sections 6.1-6.2, on any grain library (fitted from CT with
``morpho library --from-fits``, matched to a Sand Atlas table, or generated):

1. :func:`expansion_packing` -- ``n`` grains (random orientations) on a cubic lattice inside a rigid box, shrunk to
   ``expansion_initial_scale`` (half size by default), grown back to full size in ``expansion_stages`` stages by the
   compiled :class:`dem.updaters.RadiusGrowth`; each stage is a growth phase followed by a relaxation phase, and
   the velocities are zeroed every ``expansion_reset_every`` steps throughout (:class:`dem.updaters.VelocityReset`).
   The lattice spacing is the larger of ``(V_mean / expansion_solid_fraction)^(1/3)`` (the full-size solid
   fraction of the lattice) and the bounding diameter of the largest grain at its initial scale (no overlap at the
   start).
2. :func:`consolidate` -- the six walls servo-controlled (:class:`dem.updaters.WallServo`) to the confining stress,
   grain friction ``friction_consolidation``; it stops at the first logged step where every axis carries the
   confining stress within ``stress_tolerance`` (relative) and the unbalanced force ratio is below
   ``unbalanced_tolerance`` (defaults 1% and 1e-3, the issue's criterion), or (default on, ``creep_tolerance``)
   where a creeping assembly has settled: stresses on target through the last window of ``creep_window`` steps
   (2% of shear strain), its volume changing at less than 1% of the shear's strain rate there, and the unbalanced
   force no longer improving (``stop_reason = "creep"``, not converged). With ``plateau_window`` set, it also
   stops where that criterion has stopped improving: the stresses have been within tolerance at every logged step
   of the last window and the smallest unbalanced force ratio of that window is not below the smallest of the
   window before (reported as not converged, ``stop_reason = "plateau"``; see :class:`TriaxialConfig`).
3. :func:`shear` -- grain friction ``friction_shear``; the z walls move at the true axial strain rate
   ``-strain_rate`` (:class:`dem.updaters.StrainRate`, compression) while the x and y walls keep the confining
   stress (:class:`dem.updaters.WallServo`), to the axial strain ``strain``. ``eps_z = ln(H0 / H)`` and
   ``eps_v = ln(V0 / V)`` (compression / contraction positive) from the state at the start of the stage. With
   ``drainage="undrained"`` the lateral walls are strained at ``+strain_rate / 2`` each instead (constant volume;
   :func:`undrained_path`). With ``bonded`` (and the grain material's bond strengths ``bond_strength_normal``,
   ``bond_strength_shear``), every grain contact is bonded at the start of the shear
   (:meth:`dem.Simulation.bond_contacts`); ``summary.json`` gives the bonds made and those intact and broken at
   the end (``stages.bonds``).

:func:`run_triaxial` runs the three stages into a folder with a live ``log.csv``, checkpoints, the consolidated
specimen (:func:`save_specimen`, for the YADE side-by-side) and plots; killed at any moment, the same call resumes
from the last checkpoint and produces the same log and final state, bit for bit (also with another ``threads``).
A consolidation that ends at its step cap far from the confining stress stops the run before the shear unless
``allow_unconsolidated`` (:func:`run_triaxial`).

``boundary="periodic"`` replaces the box by a periodic cell (:class:`dem.PeriodicCell`) driven by the compiled
:class:`dem.updaters.CellServo` (Love-Weber stress of the contacts): isotropic stress goal in the consolidation,
then the axial strain rate on z with the lateral stresses held at the confining one.

The pipeline drives :meth:`dem.Simulation.run` in pieces between log and checkpoint steps (rather than through
writers) because a resume must drop the log rows written after the checkpoint and the checkpoint carries the stage
(its reference lengths, start step, results) with the engine state in one atomic file. A stage transition
(:func:`dem.geomech.stages.restage`: new friction, new updaters) is a restore of the exact snapshot without its
updaters and wall motion, the grain material then replaced through :meth:`dem.Simulation.set_material`, so the run
is the same whether or not it was interrupted.

Contact law and units (paper Table 2, all configurable in :class:`TriaxialConfig`): linear law with
``kn = kn_over_r * r_mean`` and ``kt = kt_over_r * r_mean`` (``r_mean`` the mean volume-equivalent radius of the
specimen's grains; 100 MPa each), no viscous damping (restitution 1) and local (Cundall) damping ``damping``, grain
density = library density x ``density_scale`` (1e6), no gravity, frictionless walls with the grains' stiffness
(a grain-wall contact has ``kn`` and ``kt``), narrow-phase preset ``"precise"`` (see ``accuracy``). The paper's
``dt = 1e-5 s`` is available (``dt=1e-5``); with the mass scaling the stable step is about 150 times larger for
its grains, and ``dt="auto"`` (:func:`resolve_dt`, the default) takes a fifth of the engine's estimate: the same
quasi-static test for far fewer steps when the logged inertial number stays small.

Servo gain (documented default, :func:`servo_gain`): a stress-controlled wall is a dashpot of coefficient
``area / gain`` pressing on the grains; the explicit update ``dsigma = -gain dt (k_wall / area) dsigma`` converges
monotonically while ``gain dt k_wall / area < 1`` (the :class:`dem.updaters.WallServo` docstring). The stiffest the
wall can get is one contact of stiffness ``kn`` per ``0.8 d_min^2`` of its area (a dense layer of the smallest
grains, ``d_min`` the smallest volume-equivalent diameter), so ``gain = servo_gain_factor * 0.8 d_min^2 / (dt kn)``
with ``servo_gain_factor = 0.5`` by default (the consolidation, which starts from a loose packing). In shear the
lateral walls use the stiffness measured at its start: ``gain = servo_gain_factor * area / (dt n_c kn)`` with
``n_c`` the grain contacts of the most loaded lateral wall (a proportional servo lags its goal by
``v_wall / gain`` while the specimen dilates, so the larger, measured gain tracks the confining stress closer).
The cell servo uses ``CELL_GAIN_SCALE`` (0.5) x ``servo_gain_factor`` x
:meth:`dem.updaters.CellServo.max_stable_gain` of a dense packing of spheres.
The wall speed is capped so that a wall pair never strains the
specimen faster than ``consolidation_max_strain_rate`` (consolidation) or ``lateral_max_strain_rate`` (the lateral
walls in shear; default twice ``strain_rate``, which keeps the inertial number of the lateral motion within a
factor 2 of the axial one, ``I = strain_rate d_mean sqrt(rho / p)``).
"""
import dataclasses
import logging
import math
import os
import time

import numpy as np

from .. import render
from ..measure import measure
from .boundaries import boundary_of
from .config import LEGACY_DEFAULTS, RECORD_FORMAT, STOP_FIELDS, TriaxialConfig
from .grains import fingerprint, load_grains, resolve_dt
from .logs import StageLog, log_columns, read_log
from .plots import plot_triaxial
from .records import (check_folder, clear_products, differences, load_resume, previous_path, read_record,
                      save_checkpoint, write_json, write_summary)
from .specimen import save_specimen
from .stages import Driver, begin_consolidation, begin_shear, build_expansion, consolidate, shear, stage_reference
from .stoprules import StopRule, replay_rule

logger = logging.getLogger(__name__)

__all__ = ["run_triaxial", "undrained_path", "triaxial_summary", "consolidation_failure"]


def run_triaxial(library, out_dir, config, progress=None, force=False, inherit=()):
    """The whole pipeline into ``out_dir``: expansion packing, consolidation, shear, plots (module docstring).

    Files: ``config.json`` (the config and the grain fingerprint; ``"provisional": true`` until the first
    checkpoint is written), ``log.csv`` (:data:`LOG_COLUMNS`, one row per ``log_every`` steps and at every stage
    start and end), ``checkpoint.npz`` (the latest; every ``checkpoint_every`` steps and at each stage end) and
    ``checkpoint.prev.npz`` (the one before), ``specimen.npz`` (the consolidated specimen, :func:`save_specimen`),
    ``final.npz`` (checkpoint of the end state), ``summary.json`` (strict JSON: a non-finite value is null and
    listed under ``non_finite``), ``stress_strain.png`` and ``fabric.png``.

    Resume: when ``out_dir`` holds a run of the same config and grains, it continues from its checkpoint (rows of
    ``log.csv`` after the checkpoint are dropped and recomputed: the log and the final state equal those of an
    uninterrupted run, whatever the thread counts). A different config (apart from ``threads``,
    ``checkpoint_every``, ``allow_unconsolidated`` and ``consolidation_failure_tolerance``, which do not change the
    results) is a ValueError unless
    ``force=True``, which starts over. Without ``force``, a folder holding any of these files but no run record
    (``config.json``) or checkpoint, or an unreadable ``config.json``, is a ValueError naming them (never
    overwritten); a run that failed before its first checkpoint (provisional record) is started over. An
    unreadable latest checkpoint falls back to the previous one (warning), else is a ValueError naming it.

    Consolidation failure: when the consolidation ends at ``consolidation_max_steps`` with an axis stress off the
    confining one by more than ``consolidation_failure_tolerance`` (10%), the run stops before the shear with a
    ValueError naming the stress reached (``summary.json`` records ``status = "stopped"`` and the reason), unless
    ``config.allow_unconsolidated`` (then a warning, also listed under ``warnings`` in the summary). The stopped
    run resumes with ``allow_unconsolidated``, or with another stop rule (e.g. a larger ``consolidation_max_steps``:
    the consolidation goes on from its end, as in a run that had that rule from the start).

    Parameters
    ----------
    library : GrainLibrary, (m, 8) array or path
    out_dir : str or Path
    config : TriaxialConfig
    progress : callable, optional
        ``progress(event)`` after every piece of the run (see :func:`expansion_packing`).
    force : bool
    inherit : sequence of str, optional
        Config fields whose default changed (``dt``, ``creep_tolerance``, ``creep_window``, ``cell_gain``) to take
        from the run record already in ``out_dir`` (its value, or what a record without the field meant) instead
        of ``config``: what the CLI passes for the options not given, so that a run started under the old
        defaults resumes with them.

    Returns
    -------
    dict
        The summary (also in ``summary.json``): void ratio and coordination after consolidation, peak and final
        ``q/p``, final ``eps_v``, step counts, wall times and particle-steps per second; ``simulation``: the final
        :class:`Simulation`.
    """

    if not isinstance(config, TriaxialConfig):
        raise TypeError(f"config must be a TriaxialConfig, got {type(config).__name__}")
    rows, density = load_grains(library, config.n, config.seed, config.scale)
    out_dir = os.fspath(out_dir)
    if inherit and not force and os.path.isfile(os.path.join(out_dir, "config.json")):
        old = read_record(os.path.join(out_dir, "config.json")).get("config", {})
        keep = {k: old.get(k, LEGACY_DEFAULTS[k]) for k in inherit if k in LEGACY_DEFAULTS and k != "drainage"}
        keep = {k: v for k, v in keep.items() if v != getattr(config, k)}
        if keep:
            logger.info("resuming with the run record's %s", ", ".join(f"{k} = {v!r}" for k, v in keep.items()))
            config = dataclasses.replace(config, **keep)
    given = config
    config = resolve_dt(config, rows, density)
    try:
        os.makedirs(out_dir, exist_ok=True)
    except (NotADirectoryError, FileExistsError) as exc:
        raise ValueError(f"cannot create the output folder {out_dir}: a part of its path is a file ({exc})") \
            from None
    cfg_path = os.path.join(out_dir, "config.json")
    ckpt = os.path.join(out_dir, "checkpoint.npz")
    record = {"config": given.to_dict(), "grains": fingerprint(rows, density), "format": RECORD_FORMAT,
              "dt": config.dt}
    if force:
        clear_products(out_dir)
    else:
        check_folder(out_dir, record)
    have_ckpt = os.path.exists(ckpt) or os.path.exists(previous_path(ckpt))
    # provisional until the first checkpoint: a run that fails before it leaves nothing that blocks a rerun (a
    # resumed run writes its record once its checkpoint has been read)
    provisional = [not have_ckpt]
    if provisional[0]:
        write_json(cfg_path, dict(record, provisional=True))
    log = StageLog(os.path.join(out_dir, "log.csv"), log_columns(config))

    def save(sim, meta):
        save_checkpoint(ckpt, sim, meta)
        if provisional[0]:
            write_json(cfg_path, record)
            provisional[0] = False
        # shear_start.png / shear_end.png and vtk/ at the shear's first and last checkpoints (reads the state only)
        render.triaxial_stage_snapshot(out_dir, sim, meta)     # (looked up at the call: patchable)

    driver = Driver(config, log=log, checkpoint=save, progress=progress)
    t0 = time.time()
    bad = []            # stop-rule fields changed since the checkpoint
    warnings = []
    try:
        if have_ckpt:
            sim, meta, _ = load_resume(ckpt)
            bad = differences(record, meta.get("record", {}))
            if bad and not set(bad) <= set(STOP_FIELDS):
                raise ValueError(f"the checkpoint in {out_dir} belongs to another run (differs in: {', '.join(bad)}); "
                                 f"use force=True (--force) to start over")
            if bad and meta["stage"] == "consolidated":
                # (stopped at its end, e.g. a failed consolidation: with another cap or rule it goes on from there,
                # as the uninterrupted run under that rule would have)
                meta = dict(meta, stage="consolidation")
            if bad and meta["stage"] not in ("expansion", "consolidation"):
                raise ValueError(f"the run in {out_dir} has finished its consolidation under another stop rule "
                                 f"(differs in: {', '.join(bad)}); use force=True (--force) to start over")
            write_json(cfg_path, record)
            log.truncate(sim.step, meta["stage"])
            info = meta["info"]
            # the thread count only sizes the engine's work partition (Simulation.threads): set in place, never a
            # rebuild (a rebuilt engine starts a new contact list and the run would leave the uninterrupted one)
            sim.threads = config.threads
            logger.info("resuming %s at step %d (stage %s)", out_dir, sim.step, meta["stage"])
        else:
            log.truncate(-1)
            sim, info = build_expansion(rows, density, config)
            meta = {"stage": "expansion", "info": info, "stage_start": 0, "record": record}
            b = boundary_of(sim, config)
            meta["ref"] = stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
            driver.row(sim, b, meta["ref"], "expansion")
        sim.triaxial_info = info
        results = meta.get("results", {})

        def base(stage, **extra):
            return dict({"info": info, "results": results, "stage": stage, "record": record}, **extra)

        driver.checkpoint = lambda s, m: save(s, base(m["stage"], ref=m["ref"], stage_start=m["stage_start"]))
        if meta["stage"] == "expansion":
            b = boundary_of(sim, config)
            driver.advance(sim, b, meta["ref"], "expansion", config.expansion_steps,
                           meta={"ref": meta["ref"], "stage_start": 0})
            results["expansion"] = {"steps": int(sim.step)}
            sim, b = begin_consolidation(sim, config, info)
            ref = stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
            driver.row(sim, b, ref, "consolidation")
            meta = base("consolidation", ref=ref, stage_start=sim.step)
            save(sim, meta)
        if meta["stage"] == "consolidation":
            # the stop rule fed the stage's logged rows (its first row, and on a resume those up to the checkpoint)
            rule = replay_rule(config, log.path, meta["stage_start"], sim.step)
            done = sim.step - meta["stage_start"]
            if (rule.reason is not None and rule.steps[-1] < sim.step) or done > config.consolidation_max_steps:
                at = rule.steps[-1] if rule.reason is not None else meta["stage_start"] + \
                    config.consolidation_max_steps
                raise ValueError(f"the consolidation stop rule (changed: {', '.join(bad) or 'nothing'}) stops "
                                 f"at step {at}, before the checkpoint in {out_dir} (step {sim.step}): use "
                                 f"force=True (--force) to start over")
            if bad:
                logger.info("resuming %s with a changed consolidation stop rule (%s): it does not stop "
                            "before the checkpoint", out_dir, ", ".join(bad))
            sim, res = consolidate(sim, config, info, _driver=driver, _ref=meta["ref"], _start=meta["stage_start"],
                                   _rule=rule)
            row = res["row"]
            keys = StopRule.stress_keys(config)
            results["consolidation"] = {"converged": res["converged"], "stop_reason": res["stop_reason"],
                                        "steps": int(sim.step - meta["stage_start"]),
                                        "void_ratio": row["void_ratio"], "porosity": row["porosity"],
                                        "coordination": row["coordination"], "p": row["p"],
                                        "unbalanced_force": row["unbalanced_force"],
                                        "stresses": {k: row[k] for k in keys}}
            # the consolidated state (the shear starts from it; a stopped run resumes from it)
            meta = base("consolidated", ref=meta["ref"], stage_start=meta["stage_start"])
            save(sim, meta)
        if meta["stage"] == "consolidated":
            failure = consolidation_failure(config, results["consolidation"])
            if failure is not None:
                if not config.allow_unconsolidated:
                    log.close()
                    stopped = triaxial_summary(read_log(log.path), config, results, info)
                    stopped.update(status="stopped", stop_reason="consolidation did not reach the confining "
                                   "stress", error=failure + "; the shear was not started")
                    write_summary(os.path.join(out_dir, "summary.json"), stopped)
                    raise ValueError(failure + "; the shear was not started: check the grain library and its "
                                     "scale, raise consolidation_max_steps, or pass allow_unconsolidated=True "
                                     "(--allow-unconsolidated) to shear it anyway")
                logger.warning("%s; shearing anyway (allow_unconsolidated)", failure)
                warnings.append(failure + "; sheared anyway (allow_unconsolidated)")
            save_specimen(sim, os.path.join(out_dir, "specimen.npz"), config.confining, config.strain_rate,
                          config.strain, friction=config.friction_shear)
            sim, b, bonds = begin_shear(sim, config, info)
            if bonds is not None:
                results["bonds"] = {"bonded": bonds}
            start = sim.step
            ref = stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
            driver.row(sim, b, ref, "shear")
            meta = base("shear", ref=ref, stage_start=start)
            save(sim, meta)
        if meta["stage"] == "shear":
            sim, res = shear(sim, config, info, _driver=driver, _ref=meta["ref"], _start=meta["stage_start"])
            results["shear"] = {"steps": int(config.shear_steps)}
            if config.bonded:
                m = measure(sim)
                results.setdefault("bonds", {}).update(intact_final=int(m["bonds_intact"]),
                                                       broken_final=int(m["bonds_broken"]))
            meta = base("done", ref=meta["ref"], stage_start=meta["stage_start"])
            save(sim, meta)
            sim.save_checkpoint(os.path.join(out_dir, "final.npz"))
        elif meta["stage"] == "done":
            failure = consolidation_failure(config, results.get("consolidation", {}))
            if failure is not None:
                warnings.append(failure + "; sheared anyway (allow_unconsolidated)")
    finally:
        log.close()
    wall = time.time() - t0
    data = read_log(os.path.join(out_dir, "log.csv"))
    plot_triaxial(data, os.path.join(out_dir, "stress_strain.png"), os.path.join(out_dir, "fabric.png"),
                  title=f"{config.n} grains, confining {config.confining:.4g} Pa")
    summary = triaxial_summary(data, config, results, info)
    summary["status"] = "complete"
    if warnings:
        summary["warnings"] = warnings
    summary["wall_clock_s_this_call"] = wall
    # time in the step loop of each stage run by this call (logging and checkpoints excluded)
    summary["timing_this_call"] = {
        k: {"steps": st, "run_s": w, "particle_steps_per_s": st * n / w if w > 0 else None, "threads": config.threads}
        for k, (st, w, n) in driver.timing.items() if st > 0}
    summary = write_summary(os.path.join(out_dir, "summary.json"), summary)
    summary["simulation"] = sim
    return summary


def consolidation_failure(config, cons):
    """The error message of a consolidation (``results`` entry ``cons``) that stopped at its step cap with an
    axis stress off the confining one by more than ``consolidation_failure_tolerance``, or None."""
    st = cons.get("stresses")
    if cons.get("stop_reason") != "max_steps" or not isinstance(st, dict):
        return None
    err = [abs(float(v) / config.confining - 1.0) if isinstance(v, (int, float)) else math.nan for v in st.values()]
    if all(e <= config.consolidation_failure_tolerance for e in err):
        return None
    axes = ", ".join(f"{k} = {format_stress(v)}" for k, v in st.items())
    return (f"the consolidation did not reach the confining stress {config.confining:.6g} Pa: after "
            f"{cons.get('steps')} steps (consolidation_max_steps) p = {format_stress(cons.get('p'))} ({axes}; "
            f"consolidation_failure_tolerance {config.consolidation_failure_tolerance:g})")


def format_stress(v):
    return f"{v:.4g} Pa" if isinstance(v, (int, float)) and v is not None else repr(v)


def triaxial_summary(log, config, results, info):
    sh = log["stage"] == "shear"
    out = {"n": config.n, "boundary": config.boundary, "confining": config.confining, "strain": config.strain,
           "strain_rate": config.strain_rate, "dt": config.dt, "kn": info["kn"], "kt": info["kt"],
           "r_mean": info["r_mean"], "stages": results}
    if np.any(sh):
        # (p = 0 where no grain touches: q / p is NaN, written as null in summary.json and listed)
        with np.errstate(invalid="ignore", divide="ignore"):
            qp = log["q"][sh] / log["p"][sh]
        k = int(np.argmax(qp))
        inertial = log["inertial_number"][sh]
        out.update(peak_q_over_p=float(qp[k]), peak_eps_z=float(log["eps_z"][sh][k]),
                   final_q_over_p=float(qp[-1]), final_eps_v=float(log["eps_v"][sh][-1]),
                   final_eps_z=float(log["eps_z"][sh][-1]),
                   max_inertial_number=float(np.nanmax(inertial)) if np.any(np.isfinite(inertial)) else math.nan)
        if getattr(config, "drainage", "drained") == "undrained":
            out["undrained"] = undrained_path(log)
    return out


def undrained_path(log):
    """The effective stress path of an undrained (constant-volume) shear from a log (:func:`read_log`).

    Returns
    -------
    dict
        ``p0`` (Pa, p' at the start of the shear), ``p_final``, ``q_final``, ``p_min``, ``p_max`` (p' over the
        shear), ``pore_pressure_final``, ``pore_pressure_max``, ``pore_pressure_min``: the excess pore pressure
        ``u = p0 + q / 3 - p'`` of a conventional undrained test (total cell pressure constant, so the total mean
        stress is ``p0 + q / 3``), and ``max_abs_eps_v`` (the volume change of the boundary, 0 to rounding).
    """
    sh = log["stage"] == "shear"
    p, q = log["p"][sh], log["q"][sh]
    u = p[0] + q / 3.0 - p
    return {"p0": float(p[0]), "p_final": float(p[-1]), "q_final": float(q[-1]), "p_min": float(p.min()),
            "p_max": float(p.max()), "pore_pressure_final": float(u[-1]), "pore_pressure_max": float(u.max()),
            "pore_pressure_min": float(u.min()), "max_abs_eps_v": float(np.max(np.abs(log["eps_v"][sh])))}
