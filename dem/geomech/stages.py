"""Stages of the triaxial pipeline (see :mod:`dem.geomech.triaxial`): the stage transition (:func:`restage`), the
stage runner (:class:`Driver`), the expansion packing (:func:`build_expansion`, :func:`expansion_packing`), the
consolidation (:func:`begin_consolidation`, :func:`consolidate`) and the shear (:func:`begin_shear`,
:func:`shear`)."""
import dataclasses
import json
import logging
import math
import time

import numpy as np

from morpho.mass import mass_properties_batch
from morpho.transforms import random_quaternions

from ..cell import PeriodicCell, minimum_image_width
from ..contact import bounding_radius
from ..simulation import Simulation
from ..state import restore
from ..updaters import RadiusGrowth, VelocityReset
from ..walls import MOTION_MODES
from .boundaries import boundary_of, cell_retune, consolidation_gain
from .config import TriaxialConfig, creep_window
from .grains import load_grains, pair_kn, resolve_dt, specimen_materials
from .logs import measure_row
from .stoprules import StopRule

logger = logging.getLogger(__name__)

__all__ = ["restage", "Driver", "stage_reference", "build_expansion", "expansion_packing", "begin_consolidation",
           "consolidate", "begin_shear", "shear", "check_final_cell"]


def restage(sim, friction):
    """A copy of ``sim`` continuing from its exact state with grain friction ``friction``, every compiled updater
    removed and every wall fixed at rest (the next stage then registers its own updaters). Deterministic: the
    copy is restored from a snapshot of ``sim`` (bit-exact) without its updaters and wall motion, and the grain
    material (named ``grains``) is replaced through :meth:`dem.Simulation.set_material`."""
    d = sim.state.snapshot()
    meta = json.loads(str(d["meta"]))
    meta["updaters"] = []
    for k in [k for k in d if k.startswith("upd_")]:
        del d[k]
    d["wall_mode"] = np.full_like(d["wall_mode"], MOTION_MODES["fixed"])
    d["wall_v"] = np.zeros_like(d["wall_v"])
    d["pl_v"] = np.zeros_like(d["pl_v"])
    meta["scalars"]["forces_valid"] = 0
    d["meta"] = np.array(json.dumps(meta))
    out = restore(d, source="stage transition")
    for i, m in enumerate(out.materials):
        if m.name == "grains":
            out.set_material(i, dataclasses.replace(m, friction=float(friction)))
    return out


# ---------------------------------------------------------------------------------------------------- driver
class Driver:
    """Runs a stage in pieces between log and checkpoint steps (library: no printing)."""

    def __init__(self, config, log=None, checkpoint=None, progress=None):
        self.config = config
        self.log = log
        self.checkpoint = checkpoint    # fn(sim, meta) or None
        self.progress = progress
        self.timing = {}                # stage -> [steps, wall seconds, particles] run by this driver

    def row(self, sim, boundary, ref, stage):
        row = measure_row(sim, boundary, self.config, dict(ref, stage=stage))
        row["stage"] = stage
        if self.log is not None:
            self.log.append(row)
        return row

    def advance(self, sim, boundary, ref, stage, end, stop=None, meta=None, retune=None):
        """Run ``sim`` to step ``end`` (logging every ``log_every`` steps, checkpointing every
        ``checkpoint_every``) or until ``stop(row)`` is true at a logged step; returns the last row (or None).
        ``retune(sim)`` runs after each logged row (before the checkpoint)."""

        cfg = self.config
        last = None
        tim = self.timing.setdefault(stage, [0, 0.0, sim.n_particles])
        while sim.step < end:
            cur = sim.step
            nxt = min(end, (cur // cfg.log_every + 1) * cfg.log_every,
                      (cur // cfg.checkpoint_every + 1) * cfg.checkpoint_every)
            t0 = time.perf_counter()
            sim.run(nxt - cur, progress=False)
            tim[0] += nxt - cur
            tim[1] += time.perf_counter() - t0
            logged = sim.step % cfg.log_every == 0 or sim.step == end
            if logged:
                last = self.row(sim, boundary, ref, stage)
                if retune is not None:
                    retune(sim)
            stopped = logged and stop is not None and stop(last)
            if self.progress is not None:
                ev = {"stage": stage, "step": int(sim.step), "done": int(nxt - cur), "end": int(end),
                      "row": last if logged else None}
                if logged and hasattr(stop, "status"):
                    ev["criterion"] = stop.status()
                self.progress(ev)
            if stopped:
                return last
            if self.checkpoint is not None and sim.step % cfg.checkpoint_every == 0 and sim.step < end:
                self.checkpoint(sim, dict(meta or {}, stage=stage))
        return last


def stage_reference(boundary, sim, solid_volume, d_mean, density):
    return {"L0": boundary.lengths().tolist(), "V0": boundary.volume(), "solid_volume": solid_volume,
            "d_mean": d_mean, "density": density}


def build_expansion(rows, density, config):
    """The expansion-packing simulation with its compiled schedule (not yet run)."""


    n = len(rows)
    grains, walls, r_eq, vol = specimen_materials(config, rows, density)
    s0 = config.expansion_initial_scale
    small = rows.copy()
    small[:, :6] *= s0
    mp = mass_properties_batch(rows, 1.0)
    rb = bounding_radius(rows, about=mp["centroid"])
    spacing = max((float(np.mean(vol)) / config.expansion_solid_fraction) ** (1.0 / 3.0),
                  2.0 * float(rb.max()) * s0 * 1.02)
    k = max(1, int(math.ceil((n / config.aspect) ** (1.0 / 3.0))))
    nx = ny = k
    nz = int(math.ceil(n / (nx * ny)))
    rng = np.random.default_rng(config.seed)
    ii, jj, kk = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    idx = np.column_stack([ii.ravel(), jj.ravel(), kk.ravel()])
    idx = idx[np.lexsort((idx[:, 0], idx[:, 1], idx[:, 2]))][:n]
    slack = spacing - 2.0 * rb * s0
    pos = (idx + 0.5) * spacing + rng.uniform(-0.5, 0.5, (n, 3)) * slack[:, None] * 0.9
    quats = random_quaternions(n, seed=int(rng.integers(2 ** 31)))
    # the small grains' mass centres: the scaling is about the mass centre, so the lattice site is the centre
    lo = np.zeros(3)
    hi = np.array([nx, ny, nz], float) * spacing
    # an explicit Verlet skin (the default follows the current radii, which grow): every stage and every
    # checkpoint of the run then uses the same one
    skin = 0.3 * float(np.median(rb))
    cell = None
    if config.boundary == "periodic":
        cell = PeriodicCell(lo, hi)
    sim = Simulation(dt=config.dt, gravity=(0.0, 0.0, 0.0), contact_model="linear", damping=config.damping,
                     threads=config.threads, skin=skin, cell=cell, accuracy=config.accuracy)
    sim.add_particles(small, pos, quats, material=grains)
    if cell is None:
        sim.add_box(lo, hi, material=walls)
    g = (1.0 / s0) ** (1.0 / config.expansion_stages)
    per = config.expansion_growth_steps + config.expansion_relax_steps
    if s0 < 1.0:
        for st in range(config.expansion_stages):
            a = st * per
            gs = max(1, config.expansion_growth_steps)
            sim.add_updater(RadiusGrowth(g ** (1.0 / gs), every=1, start=a, until=a + gs, total=g))
    if config.expansion_reset_every <= config.expansion_steps:     # (else: no reset falls in the expansion)
        sim.add_updater(VelocityReset(every=config.expansion_reset_every, start=config.expansion_reset_every,
                                      stop=config.expansion_steps))
    info = {"spacing": spacing, "lattice": [nx, ny, nz], "box_lo": lo.tolist(), "box_hi": hi.tolist(),
            "kn": grains.kn, "kt": grains.kt, "kn_wall": pair_kn(grains, walls), "r_mean": float(np.mean(r_eq)),
            "d_mean": float(2 * np.mean(r_eq)),
            "d_min": float(2 * np.min(r_eq)), "solid_volume": float(np.sum(vol)),
            "density": grains.density}
    return sim, info


def expansion_packing(library, n, config=None, progress=None, _driver=None):
    """Expansion packing (paper section 6.1): lattice at ``expansion_initial_scale``, grown back in stages with
    velocity resets inside a fixed box (module docstring).

    Parameters
    ----------
    library : GrainLibrary, (m, 8) array or path
        See :func:`load_grains`.
    n : int
        Number of grains.
    config : TriaxialConfig, optional
        Its ``n`` is replaced by ``n``.
    progress : callable, optional
        ``progress(event)`` after every piece of the run: a dict with ``stage``, ``step`` (the global step),
        ``done`` (steps of this piece), ``end`` (the stage's last step; for the consolidation the cap
        ``consolidation_max_steps``) and ``row`` (the log row of this step, or None).

    Returns
    -------
    Simulation
        At the end of the expansion; ``sim.triaxial_info`` holds the lattice, stiffnesses and grain sizes.
    """
    config = dataclasses.replace(config or TriaxialConfig(), n=n)
    rows, density = load_grains(library, config.n, config.seed, config.scale)
    config = resolve_dt(config, rows, density)
    sim, info = build_expansion(rows, density, config)
    driver = _driver or Driver(config, progress=progress)
    b = boundary_of(sim, config)
    driver.advance(sim, b, stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"]),
                   "expansion", config.expansion_steps)
    sim.triaxial_info = info
    return sim


def begin_consolidation(sim, config, info):
    """The consolidation stage set up on an expanded specimen: grain friction restaged to
    ``friction_consolidation`` and the boundary's consolidation updaters added; returns ``(sim, boundary)``."""
    sim = restage(sim, config.friction_consolidation)
    b = boundary_of(sim, config)
    for u in b.consolidation(config, consolidation_gain(sim, config, info)):
        sim.add_updater(u)
    return sim, b


def begin_shear(sim, config, info):
    """The shear stage set up on a consolidated specimen: grain friction restaged to ``friction_shear``, the
    boundary's shear updaters (drained or undrained, from the current step for ``shear_steps``) added and, with
    ``config.bonded``, every grain contact bonded (:meth:`dem.Simulation.bond_contacts`); returns
    ``(sim, boundary, bonds)`` (``bonds``: the number of contacts bonded, None when not ``bonded``)."""
    sim = restage(sim, config.friction_shear)
    if config.accuracy_shear is not None and config.accuracy_shear != sim.accuracy:
        sim.accuracy = config.accuracy_shear
        logger.info("shear stage on the %r narrow-phase preset", config.accuracy_shear)
    start = sim.step
    b = boundary_of(sim, config)
    gain = b.shear_gain(config, info["kn_wall"], info["d_mean"])
    for u in b.shear(config, gain, start, start + config.shear_steps):
        sim.add_updater(u)
    bonds = None
    if config.bonded:
        bonds = int(sim.bond_contacts())
        logger.info("bonded %d grain contacts at the start of the shear (step %d)", bonds, start)
    return sim, b, bonds


def consolidate(sim, config, info=None, progress=None, _driver=None, _ref=None, _start=None, _rule=None):
    """Isotropic consolidation by servo walls to ``config.confining`` (module docstring).

    Parameters
    ----------
    sim : Simulation
        A packing in a box (e.g. :func:`expansion_packing`); the grain friction is set to
        ``friction_consolidation`` and the walls are servoed (a new :class:`Simulation` continuing from ``sim``'s
        state is returned; ``sim`` itself is not changed).
    config : TriaxialConfig
    info : dict, optional
        Grain sizes and stiffnesses (``sim.triaxial_info`` of :func:`expansion_packing`).
    progress : callable, optional

    Returns
    -------
    sim : Simulation
        The consolidated simulation.
    result : dict
        ``converged`` (bool: the stress and unbalanced-force criterion was met), ``stop_reason``
        (``"converged"``, ``"creep"``, ``"plateau"`` or ``"max_steps"``), ``steps``, the last log row ``row``.
    """
    if config.dt == "auto":
        config = dataclasses.replace(config, dt=sim.dt)
    info = info or getattr(sim, "triaxial_info", None)
    if info is None:
        raise ValueError("consolidate needs the grain sizes and stiffnesses: pass info= (expansion_packing sets "
                         "sim.triaxial_info)")
    if _start is None:
        sim, b = begin_consolidation(sim, config, info)
    else:
        b = boundary_of(sim, config)
    sim.triaxial_info = info
    driver = _driver or Driver(config, progress=progress)
    start = sim.step if _start is None else _start
    ref = _ref or stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
    rule = _rule if _rule is not None else StopRule(config)
    if _start is None:
        # the stage's first row: logged, and the start of the plateau rule's history
        rule.feed(driver.row(sim, b, ref, "consolidation"), check=False)
    row = None
    if rule.reason is None:
        row = driver.advance(sim, b, ref, "consolidation", start + config.consolidation_max_steps,
                             stop=rule, meta={"ref": ref, "stage_start": start},
                             retune=lambda s: cell_retune(s, config, info, config.friction_consolidation))
    if row is None:     # (a resumed run stopping at its checkpoint's own, already logged, row)
        row = measure_row(sim, b, config, dict(ref, stage="consolidation"))
        row["stage"] = "consolidation"
    reason = rule.reason or "max_steps"
    ok = reason == "converged"
    if reason == "creep":
        logger.warning("consolidation stopped on the creep rule after %d steps (stresses within %.3g of %.6g Pa and "
                       "eps_v spanning at most %.3g of the shear's strain rate for %d steps; unbalanced force %.3g, "
                       "above %.3g): not converged", sim.step - start, config.stress_tolerance, config.confining,
                       config.creep_tolerance, creep_window(config), row["unbalanced_force"],
                       config.unbalanced_tolerance)
    elif reason == "plateau":
        logger.warning("consolidation stopped on the plateau rule after %d steps (stresses within %.3g of %.6g Pa "
                       "for %d steps, unbalanced force %.3g not improving, above %.3g): not converged",
                       sim.step - start, config.stress_tolerance, config.confining, config.plateau_window,
                       row["unbalanced_force"], config.unbalanced_tolerance)
    elif not ok:
        logger.warning("consolidation stopped after %d steps without meeting the criterion (stresses within "
                       "%.3g of %.6g Pa, unbalanced force < %.3g): last row %s", sim.step - start,
                       config.stress_tolerance, config.confining, config.unbalanced_tolerance, row)
    return sim, {"converged": bool(ok), "stop_reason": reason, "steps": int(sim.step - start), "row": row}


def shear(sim, config, info=None, progress=None, _driver=None, _ref=None, _start=None):
    """Triaxial compression: z walls at the axial strain rate, x and y walls servoed at the confining stress, grain
    friction ``friction_shear``, to the axial strain ``config.strain`` (module docstring).

    Returns
    -------
    sim : Simulation
        A new simulation continuing from ``sim`` (``sim`` is not changed), at the end of the shear.
    result : dict
        ``steps``, ``row`` (the last log row), ``ref`` (``L0``, ``V0``: lengths and volume at the start); with
        ``config.bonded``, ``bonds`` (contacts bonded at the start, :func:`begin_shear`).
    """
    if config.dt == "auto":
        config = dataclasses.replace(config, dt=sim.dt)
    info = info or getattr(sim, "triaxial_info", None)
    if info is None:
        raise ValueError("shear needs the grain sizes and stiffnesses: pass info= (sim.triaxial_info)")
    bonds = None
    if _start is None:
        if config.boundary == "periodic":
            check_final_cell(sim, config)
        sim, b, bonds = begin_shear(sim, config, info)
        start = sim.step
    else:
        start = _start
        b = boundary_of(sim, config)
    sim.triaxial_info = info
    driver = _driver or Driver(config, progress=progress)
    ref = _ref or stage_reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
    if _start is None and driver.log is not None:
        driver.row(sim, b, ref, "shear")
    row = driver.advance(sim, b, ref, "shear", start + config.shear_steps, meta={"ref": ref, "stage_start": start},
                         retune=lambda s: cell_retune(s, config, info, config.friction_shear))
    out = {"steps": int(sim.step - start), "row": row, "ref": ref}
    if bonds is not None:
        out["bonds"] = bonds
    return sim, out


def check_final_cell(sim, config):
    """ValueError before a periodic shear that cannot reach ``config.strain``: the cell height shrinks to
    ``exp(-strain)`` of the start and must stay above the minimum-image limit ``2 (2 r_max + skin)``."""

    h = float(np.diag(sim.cell.matrix)[2])
    final = h * math.exp(-config.strain)
    need = minimum_image_width(np.max(sim.bounding_radii), sim.state.skin)
    if final <= need:
        eps_max = math.log(h / need)
        raise ValueError(
            f"the periodic cell cannot be sheared to eps_z = {config.strain:g}: its height would shrink from "
            f"{h:.6g} m to {final:.6g} m, below the minimum-image limit 2 x (2 x largest bounding radius + skin) = "
            f"{need:.6g} m (this specimen reaches eps_z = {eps_max:.3g} at most); use more grains, a taller "
            f"specimen (aspect, now {config.aspect:g}) or a smaller strain")
