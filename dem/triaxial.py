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
   :func:`undrained_path`).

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
(its reference lengths, start step, results) with the engine state in one atomic file. A stage transition (new
friction, new updaters) is a restore of the exact snapshot with those edits only, so the run is the same whether
or not it was interrupted.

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
import csv
import dataclasses
import hashlib
import json
import logging
import math
import os
import shutil

import numpy as np

from morpho.atomic import atomic_open

from .materials import Material
from .render import TRIAXIAL_SNAPSHOTS
from .simulation import Simulation
from .writers import save_png

logger = logging.getLogger(__name__)

__all__ = ["TriaxialConfig", "resolve_dt", "AUTO_DT_FRACTION", "expansion_packing", "consolidate", "shear",
           "run_triaxial", "save_specimen", "load_specimen", "load_grains", "servo_gain", "LOG_COLUMNS", "read_log",
           "plot_triaxial", "creep_window", "undrained_path"]

#: columns of ``log.csv`` (stresses in Pa, compression positive; forces in N; energies in J; lengths in m):
#: ``p``, ``q`` and ``sigma_xx/yy/zz`` from the Love-Weber stress (:func:`dem.measure.measure`), ``wall_xx/yy/zz``
#: the mean normal stress of each wall pair (NaN with a periodic cell), ``lx, ly, lz`` the box / cell lengths,
#: ``eps_z = ln(L0_z / L_z)`` and ``eps_v = ln(V0 / V)`` from the start of the row's stage; ``coordination`` is
#: ``2 Nc / N`` over the particle-particle contacts, ``coordination_no_rattlers`` without the rattlers (fewer
#: than 2 contacts, removed iteratively); ``inertial_number`` in shear only (NaN before)
LOG_COLUMNS = ("stage", "step", "time", "eps_z", "eps_v", "p", "q", "coordination", "coordination_no_rattlers",
               "n_rattlers", "mean_normal_force", "void_ratio", "porosity", "unbalanced_force", "inertial_number",
               "n_contacts", "n_wall_contacts", "kinetic_energy", "sigma_xx", "sigma_yy", "sigma_zz", "wall_xx",
               "wall_yy", "wall_zz", "lx", "ly", "lz")

STAGES = ("expansion", "consolidation", "consolidated", "shear", "done")

#: config fields that do not change the results (a resumed run may change them; ``allow_unconsolidated`` and
#: ``consolidation_failure_tolerance`` only decide whether a run whose consolidation failed goes on to the shear)
_RESULT_NEUTRAL = ("threads", "checkpoint_every", "allow_unconsolidated", "consolidation_failure_tolerance")

# files run_triaxial writes in its folder (removed by force=True)
_PRODUCTS = ("config.json", "log.csv", "checkpoint.npz", "checkpoint.prev.npz", "specimen.npz", "final.npz",
             "summary.json", "stress_strain.png", "fabric.png") + TRIAXIAL_SNAPSHOTS

#: format tag of config.json
RECORD_FORMAT = "dem-triaxial-1"


def _number(v, name, lo=None, lo_open=True, hi=None, integer=False, allow_none=False):
    if v is None and allow_none:
        return None
    if integer:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name} must be an integer, got {v!r}")
        v = int(v)
    else:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise TypeError(f"{name} must be a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi}, got {v!r}")
    return v


class _ConfigRecord:
    """JSON round trip of a config dataclass (its ``to_dict``); ``_KIND`` names it in the error messages."""

    _KIND = "triaxial"

    @classmethod
    def from_dict(cls, d):
        """A config from :meth:`to_dict` output (unknown keys are a ValueError naming them)."""
        if not isinstance(d, dict):
            raise TypeError(f"a{'n' if cls._KIND[0] in 'aeiou' else ''} {cls._KIND} config must be a dict, "
                            f"got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        extra = sorted(set(d) - known)
        if extra:
            raise ValueError(f"unknown {cls._KIND} config keys {extra}; known: {sorted(known)}")
        return cls(**d)

    def to_json(self):
        """str: the config as JSON."""
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text):
        """A config from :meth:`to_json` output."""
        return cls.from_dict(json.loads(text))


@dataclasses.dataclass
class TriaxialConfig(_ConfigRecord):
    """Parameters of the triaxial pipeline (SI units; JSON round trip with :meth:`to_dict` / :meth:`from_dict`).

    Parameters
    ----------
    n : int
        Number of grains (library rows are subsampled or cycled, seeded).
    confining : float
        Confining stress (Pa, > 0).
    strain : float
        Axial strain ``ln(H0 / H)`` at which the shear stops (in (0, 1)).
    strain_rate : float
        True axial strain rate of the shear (1/s, > 0).
    dt : float or "auto"
        Time step (s); ``"auto"`` (default): :data:`AUTO_DT_FRACTION` x the engine's critical-step estimate of the
        specimen's grains (:func:`resolve_dt`; the paper's ``dt = 1e-5`` s is about 1/150 of it for its spheres and
        stays available). A run record written before the default changed (no ``creep_tolerance`` field) was made
        with its explicit ``dt`` and resumes with it.
    kn_over_r, kt_over_r : float
        Contact stiffnesses over the mean grain radius (Pa): ``kn = kn_over_r * r_mean``.
    friction_consolidation, friction_shear : float
        Grain friction in the preparation stages (expansion and consolidation) and in the shear.
    friction_wall : float
        Wall friction (all stages).
    density_scale : float
        The grain density is the library's times this (mass scaling of the paper, 1e6).
    damping : float
        Local (Cundall) damping in [0, 1).
    boundary : {"walls", "periodic"}
        Rigid-wall box (servo walls) or periodic cell (cell servo).
    seed : int
        Grain selection, orientations and lattice jitter.
    log_every, checkpoint_every : int
        Steps between rows of ``log.csv`` (and checks of the consolidation criterion) and between checkpoints.
    threads : int
        Threads of the contact loop (results do not depend on it).
    scale : float
        Multiplies the library radii (e.g. voxels to metres).
    expansion_initial_scale : float
        Initial grain size relative to the final one, in (0, 1].
    expansion_solid_fraction : float
        Full-size solid fraction of the lattice, in (0, 0.74].
    aspect : float
        Height over width of the lattice, hence of the specimen (``nz / nx`` grains, nx = ny). A periodic cell
        has to stay wider than twice the interaction range of its largest grain in every direction (minimum
        image), also at the end of the shear, when its height is ``exp(-strain)`` of the start: a taller
        specimen (e.g. 1.5) lets 1000 elongated grains reach 40% (:func:`shear` checks this before it starts).
    expansion_stages : int
        Growth stages.
    expansion_growth_steps, expansion_relax_steps : int
        Steps of growth and of relaxation per stage.
    expansion_reset_every : int
        Steps between velocity resets during the expansion.
    stress_tolerance, unbalanced_tolerance : float
        Consolidation stop criterion (relative stress error of every axis, unbalanced force ratio).
    plateau_window : int, optional
        Steps W of the consolidation's plateau rule (default None: off). At a logged step s at least 2 W steps into
        the consolidation, it stops when every logged row of (s - W, s] has all stresses within
        ``stress_tolerance`` and the smallest unbalanced force ratio logged in (s - W, s] is not below the smallest
        of (s - 2 W, s - W]. The result is ``converged=False`` with ``stop_reason="plateau"`` and a warning. For
        frictionless non-spherical specimens whose unbalanced force wanders above 1e-3 at the target stress
        (measured: 5000 frictionless ellipsoids held 100 kPa within 0.08% from step 112000 while the ratio
        wandered between 0.0024 and 0.012 up to step 244000 in sliding bursts). The stop rule (``stress_tolerance``,
        ``unbalanced_tolerance``, ``plateau_window``, ``consolidation_max_steps``) may be changed on a run that is
        still consolidating: :func:`run_triaxial` replays the new rule over the logged rows and resumes when it
        would not have stopped before the checkpoint.
    creep_tolerance : float, optional
        Creep stop of the consolidation (default 0.01; None: off): at a logged step s at least 2 W steps into the
        stage (W = ``creep_window``), it stops when every logged row of [s - W, s] has all stresses within
        ``stress_tolerance``, the volumetric strain ``eps_v`` of those rows spans at most
        ``creep_tolerance * strain_rate * W * dt`` (the specimen creeps at less than ``creep_tolerance`` of the
        shear's strain rate, so its creep during the shear is below that fraction of the axial strain) and the
        unbalanced force is no longer improving (the smallest ratio logged in (s - W, s] is not below the smallest
        of (s - 2 W, s - W]: a specimen still converging goes on to the criterion). Reported as
        ``converged=False``, ``stop_reason="creep"`` (a warning): frictionless non-spherical grains creep in
        sliding bursts with an unbalanced force ratio far above 1e-3 at the target stress (measured: 300 grains
        matched to the Ottawa Sand Atlas table wandered between 0.005 and 0.04 for 90000 steps), where the plateau
        rule stops on its noise (the same log: windows of 5000-20000 steps stopped at a ratio of 0.04). A run
        record without this field (written before it existed) reads it as None (off).
    creep_window : int or "auto"
        W of the creep stop (steps); ``"auto"``: the steps in which the shear strains the specimen by 2%,
        ``round(0.02 / (strain_rate dt))``, at least 10 ``log_every`` (the window holds at least 10 rows).
    consolidation_max_steps : int
        The consolidation stops there even when the criterion is not met (reported; a warning is logged).
    consolidation_max_strain_rate : float
        Largest strain rate (1/s) of a servoed wall pair during the consolidation.
    lateral_max_strain_rate : float, optional
        Largest strain rate of the lateral wall pairs in shear (default ``2 strain_rate``).
    servo_gain_factor : float
        Fraction of the monotone-convergence gain bound (see the module docstring).
    servo_gain : float, optional
        Explicit servo gain (m/s per Pa for walls, 1/(Pa s) for the cell servo); overrides ``servo_gain_factor``.
    accuracy : {"fast", "balanced", "precise"}
        Narrow-phase preset of :class:`dem.Simulation` (collinearity tolerance of the PSE contact normals).
        Default ``"precise"``: the normal errors of the looser presets leave an unbalanced-force floor above 1e-3
        in a static frictional PSE packing (measured: 150 snow grains fitted from CT, friction 0.2, 100 kPa:
        ``"balanced"`` stalled at 1.3-2.3e-3 for 35000 steps, ``"precise"`` met the 1e-3 criterion after 15000);
        it costs about 3% more per step (``benchmarks/dem.md``).
    consolidation_failure_tolerance : float
        A consolidation that stopped at ``consolidation_max_steps`` has failed when an axis stress (the walls', or
        the Love-Weber stress in a periodic cell) is off the confining stress by more than this (relative, default
        0.1; a miss within it is reported as not converged and the shear goes on, as before).
    drainage : {"drained", "undrained"}
        Shear path: ``"drained"`` (lateral stress held at the confining stress, the volume free) or
        ``"undrained"`` (constant volume: the lateral walls, or the cell's lateral velocity gradient, strained at
        ``-axial / 2`` each, so ``V = Lx Ly Lz`` stays constant to rounding; the log's ``p`` and ``q`` are then the
        effective stress path, and ``summary.json`` gives the excess pore pressure ``u = p0 + q / 3 - p'`` of a
        conventional undrained test, total cell pressure constant).
    cell_gain : {"measured", "fixed"}
        Periodic cell servo gain (without an explicit ``servo_gain``): ``"fixed"``, the sphere-packing estimate
        (``CELL_GAIN_SCALE``, module docstring) throughout; ``"measured"`` (default), retuned at every logged step
        of the consolidation and the shear to at most ``CELL_GAIN_PRODUCT / (M dt)`` with ``M`` the largest
        eigenvalue of the specimen's measured affine stiffness (:func:`cell_affine_modulus`): a fixed gain above ``1
        / (M dt)`` makes the servo oscillate with a period of two steps at its strain-rate cap, the cell stays where
        it is on average and the stresses stall off the goal while the unbalanced force rises (measured: 80 periodic
        spheres, friction 0.3, ``servo_gain_factor`` 2: 114.6 / 93.7 / 93.0 kPa and an unbalanced force of 0.094
        after 8000 steps; 729 PSEs at twice the default gain: 107 / 114 / 109 kPa against 110). A record without
        this field reads it as ``"fixed"``.
    allow_unconsolidated : bool
        Shear a specimen whose consolidation failed (default False: :func:`run_triaxial` stops before the shear
        with a ValueError naming the stress reached; ``summary.json`` records the stop). Neither field changes the
        results of the stages run: a stopped run may be resumed with them changed.
    """

    n: int = 2000
    confining: float = 100e3
    strain: float = 0.4
    strain_rate: float = 0.01
    dt: float = "auto"
    kn_over_r: float = 100e6
    kt_over_r: float = 100e6
    friction_consolidation: float = 0.0
    friction_shear: float = 0.3
    friction_wall: float = 0.0
    density_scale: float = 1e6
    damping: float = 0.3
    boundary: str = "walls"
    seed: int = 0
    log_every: int = 1000
    checkpoint_every: int = 50000
    threads: int = 1
    scale: float = 1.0
    expansion_initial_scale: float = 0.5
    expansion_solid_fraction: float = 0.45
    aspect: float = 1.0
    expansion_stages: int = 4
    expansion_growth_steps: int = 2000
    expansion_relax_steps: int = 2000
    expansion_reset_every: int = 100
    stress_tolerance: float = 0.01
    unbalanced_tolerance: float = 1e-3
    plateau_window: int = None
    creep_tolerance: float = 0.01
    creep_window: int = "auto"
    consolidation_max_steps: int = 2_000_000
    consolidation_max_strain_rate: float = 1.0
    lateral_max_strain_rate: float = None
    servo_gain_factor: float = 0.5
    servo_gain: float = None
    accuracy: str = "precise"
    consolidation_failure_tolerance: float = 0.1
    allow_unconsolidated: bool = False
    drainage: str = "drained"
    cell_gain: str = "measured"

    def __post_init__(self):
        from .simulation import ACCURACY_PRESETS
        if self.accuracy not in ACCURACY_PRESETS:
            raise ValueError(f"accuracy must be one of {sorted(ACCURACY_PRESETS)}, got {self.accuracy!r}")
        self.n = _number(self.n, "n", lo=1, lo_open=False, integer=True)
        self.confining = _number(self.confining, "confining", lo=0.0)
        self.strain = _number(self.strain, "strain", lo=0.0, hi=0.99)
        self.strain_rate = _number(self.strain_rate, "strain_rate", lo=0.0)
        if not (isinstance(self.dt, str) and self.dt == "auto"):
            self.dt = _number(self.dt, "dt", lo=0.0)
        self.kn_over_r = _number(self.kn_over_r, "kn_over_r", lo=0.0)
        self.kt_over_r = _number(self.kt_over_r, "kt_over_r", lo=0.0, lo_open=False)
        for k in ("friction_consolidation", "friction_shear", "friction_wall"):
            setattr(self, k, _number(getattr(self, k), k, lo=0.0, lo_open=False))
        self.density_scale = _number(self.density_scale, "density_scale", lo=0.0)
        self.damping = _number(self.damping, "damping", lo=0.0, lo_open=False)
        if self.damping >= 1.0:
            raise ValueError(f"damping must lie in [0, 1), got {self.damping!r}")
        if self.boundary not in ("walls", "periodic"):
            raise ValueError(f"boundary must be 'walls' or 'periodic', got {self.boundary!r}")
        self.seed = _number(self.seed, "seed", lo=0, lo_open=False, integer=True)
        for k in ("log_every", "checkpoint_every", "threads", "expansion_stages", "expansion_reset_every"):
            setattr(self, k, _number(getattr(self, k), k, lo=1, lo_open=False, integer=True))
        for k in ("expansion_growth_steps", "expansion_relax_steps"):
            setattr(self, k, _number(getattr(self, k), k, lo=0, lo_open=False, integer=True))
        if self.expansion_growth_steps + self.expansion_relax_steps < 1:
            raise ValueError("expansion_growth_steps + expansion_relax_steps must be >= 1")
        self.consolidation_max_steps = _number(self.consolidation_max_steps, "consolidation_max_steps", lo=1,
                                               lo_open=False, integer=True)
        self.scale = _number(self.scale, "scale", lo=0.0)
        self.expansion_initial_scale = _number(self.expansion_initial_scale, "expansion_initial_scale", lo=0.0,
                                               hi=1.0)
        self.expansion_solid_fraction = _number(self.expansion_solid_fraction, "expansion_solid_fraction", lo=0.0,
                                                hi=0.74)
        self.aspect = _number(self.aspect, "aspect", lo=0.0)
        if not 0.1 <= self.aspect <= 10.0:
            raise ValueError(f"aspect (specimen height / width) must lie in [0.1, 10], got {self.aspect!r}")
        self.stress_tolerance = _number(self.stress_tolerance, "stress_tolerance", lo=0.0)
        self.unbalanced_tolerance = _number(self.unbalanced_tolerance, "unbalanced_tolerance", lo=0.0)
        self.plateau_window = _number(self.plateau_window, "plateau_window", lo=1, lo_open=False, integer=True,
                                      allow_none=True)
        self.creep_tolerance = _number(self.creep_tolerance, "creep_tolerance", lo=0.0, allow_none=True)
        if not (isinstance(self.creep_window, str) and self.creep_window == "auto"):
            self.creep_window = _number(self.creep_window, "creep_window", lo=1, lo_open=False, integer=True)
        if self.cell_gain not in ("measured", "fixed"):
            raise ValueError(f"cell_gain must be 'measured' or 'fixed', got {self.cell_gain!r}")
        if self.drainage not in ("drained", "undrained"):
            raise ValueError(f"drainage must be 'drained' or 'undrained', got {self.drainage!r}")
        self.consolidation_max_strain_rate = _number(self.consolidation_max_strain_rate,
                                                     "consolidation_max_strain_rate", lo=0.0)
        self.lateral_max_strain_rate = _number(self.lateral_max_strain_rate, "lateral_max_strain_rate", lo=0.0,
                                               allow_none=True)
        self.servo_gain_factor = _number(self.servo_gain_factor, "servo_gain_factor", lo=0.0)
        self.servo_gain = _number(self.servo_gain, "servo_gain", lo=0.0, allow_none=True)
        self.consolidation_failure_tolerance = _number(self.consolidation_failure_tolerance,
                                                       "consolidation_failure_tolerance", lo=0.0)
        if not isinstance(self.allow_unconsolidated, (bool, np.bool_)):
            raise TypeError(f"allow_unconsolidated must be True or False, got {self.allow_unconsolidated!r}")
        self.allow_unconsolidated = bool(self.allow_unconsolidated)

    def to_dict(self):
        """dict: JSON-ready copy of the fields."""
        return dataclasses.asdict(self)

    @property
    def shear_steps(self):
        """int: steps of the shear stage, ``round(strain / (strain_rate dt))`` (at least 1)."""
        if self.dt == "auto":
            raise ValueError("dt = 'auto' is resolved from the grains (resolve_dt) before the steps are known")
        return max(1, int(round(self.strain / (self.strain_rate * self.dt))))

    @property
    def expansion_steps(self):
        """int: steps of the expansion stage."""
        return self.expansion_stages * (self.expansion_growth_steps + self.expansion_relax_steps)


# ---------------------------------------------------------------------------------------------------- library
def load_grains(library, n, seed=0, scale=1.0):
    """Shape rows of ``n`` grains drawn from a library, and the library density.

    Parameters
    ----------
    library : GrainLibrary, object with ``.params``, (m, 8) array, or a path (``.json`` / ``.parquet`` grain
        library, ``morpho-fit-results`` JSON, ``.npy`` / ``.csv`` of rows)
    n : int
        Grains wanted: a seeded subset of the rows when the library has at least ``n``, else the rows cycled.
    seed : int
    scale : float
        Multiplies the radii.

    Returns
    -------
    rows : (n, 8) float
    density : float
        The library density (2650 when it has none).
    """
    from .demo import _load_params

    if isinstance(library, (str, os.PathLike)) and not os.path.exists(library):
        raise FileNotFoundError(f"grain library not found: {os.fspath(library)}")
    n = _number(n, "n", lo=1, lo_open=False, integer=True)
    rows, density = _load_params(library)
    if len(rows) == 0:
        raise ValueError("the grain library has no grains")
    rng = np.random.default_rng(seed)
    idx = rng.permutation(np.resize(np.arange(len(rows)), max(n, len(rows))))[:n]
    rows = rows[idx].copy()
    rows[:, :6] *= float(scale)
    return rows, float(density or 2650.0)


def _fingerprint(rows, density):
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(rows, dtype=np.float64).tobytes())
    h.update(repr(float(density)).encode())
    return h.hexdigest()


def _equivalent_radii(rows):
    from morpho.mass import mass_properties_batch

    vol = mass_properties_batch(rows, 1.0)["volume"]
    return (3.0 * vol / (4.0 * math.pi)) ** (1.0 / 3.0), vol


#: dt = "auto" is this fraction of the critical time step estimate (:meth:`dem.Simulation.critical_time_step`)
AUTO_DT_FRACTION = 0.2


def resolve_dt(config, rows, density):
    """``config`` with a numeric ``dt``: unchanged when it is a number; for ``dt = "auto"``,
    :data:`AUTO_DT_FRACTION` x :meth:`dem.Simulation.critical_time_step` of the 64 lightest grains of ``rows``
    (full size, the shear materials: friction on, so the tangential stiffness and the rotational mobility
    count)."""
    if config.dt != "auto":
        return config
    friction = max(config.friction_shear, config.friction_consolidation, 0.1)
    return dataclasses.replace(config, dt=AUTO_DT_FRACTION * critical_step(config, rows, density, friction))


def critical_step(config, rows, density, friction):
    """:meth:`dem.Simulation.critical_time_step` (s) of the 64 lightest full-size grains of ``rows`` (the lightest
    set it) with the pipeline's grain material of ``config`` at grain friction ``friction``."""
    grains, walls, _, vol = _materials(dataclasses.replace(config, dt=1.0), rows, density)
    grains = dataclasses.replace(grains, friction=friction)
    k = min(len(rows), 64)
    light = np.argsort(vol)[:k]
    sim = Simulation(dt=1e-12, gravity=(0.0, 0.0, 0.0), damping=config.damping)
    sim.add_particles(rows[light], np.arange(k)[:, None] * np.array([1e3, 0.0, 0.0]), material=grains)
    return sim.critical_time_step()["dt_critical"]


def servo_gain(config, kn, d_min):
    """Default servo gain (m/s per Pa): ``servo_gain_factor * 0.8 d_min^2 / (dt kn)`` (module docstring), or
    ``config.servo_gain`` when given.

    Parameters
    ----------
    config : TriaxialConfig
    kn : float
        Grain-wall normal stiffness (N/m).
    d_min : float
        Smallest volume-equivalent grain diameter (m).
    """
    if config.servo_gain is not None:
        return float(config.servo_gain)
    return config.servo_gain_factor * 0.8 * d_min ** 2 / (config.dt * kn)


# ---------------------------------------------------------------------------------------------------- boundary
class _Walls:
    """The rigid-wall box: its lengths, volume, stresses and servo updaters."""

    name = "walls"

    def __init__(self, sim):
        if not sim._boxes:
            raise ValueError("the simulation has no box (Simulation.add_box)")
        self.box = list(sim._boxes[0])
        self.sim = sim

    def lengths(self):
        p = self.sim.wall_points
        return np.array([p[self.box[2 * a + 1]][a] - p[self.box[2 * a]][a] for a in range(3)])

    def bounds(self):
        p = self.sim.wall_points
        lo = np.array([p[self.box[2 * a]][a] for a in range(3)])
        hi = np.array([p[self.box[2 * a + 1]][a] for a in range(3)])
        return lo, hi

    def volume(self):
        return float(np.prod(self.lengths()))

    def wall_stresses(self):
        """(3,): mean normal stress of the two faces of each axis (Pa, compression > 0)."""
        w = self.sim.walls
        return np.array([0.5 * (w.plane(self.box[2 * a]).stress + w.plane(self.box[2 * a + 1]).stress)
                         for a in range(3)])

    def consolidation(self, config, gain):
        from .updaters import WallServo

        vmax = 0.5 * config.consolidation_max_strain_rate * float(np.mean(self.lengths()))
        return [WallServo(self.box, config.confining, gain, vmax, every=1)]

    def wall_contacts(self):
        """(6,) int: grain contacts on each face of the box at the last force evaluation."""
        c = self.sim.contacts()
        w = c["j"][c["kind"] == 1]
        return np.array([int(np.sum(w == p)) for p in self.box])

    def shear_gain(self, config, kn_wall, d_mean=None):
        """Servo gain of the lateral walls in shear from the measured wall stiffness (module docstring)."""
        if config.servo_gain is not None:
            return float(config.servo_gain)
        nc = self.wall_contacts()[:4]
        L = self.lengths()
        area = np.array([L[1] * L[2], L[1] * L[2], L[0] * L[2], L[0] * L[2]])
        k_over_a = np.maximum(nc, 1) * kn_wall / area
        return config.servo_gain_factor / (config.dt * float(np.max(k_over_a)))

    def shear(self, config, gain, start, stop):
        from .updaters import StrainRate, WallServo

        if config.drainage == "undrained":
            # constant volume: each lateral pair opens at half the axial rate (exact exp per step: V constant)
            return [StrainRate(self.box, -config.strain_rate, axis=2, every=1, start=start, stop=stop),
                    StrainRate(self.box, 0.5 * config.strain_rate, axis=0, every=1, start=start, stop=stop),
                    StrainRate(self.box, 0.5 * config.strain_rate, axis=1, every=1, start=start, stop=stop)]
        rate = config.lateral_max_strain_rate or 2.0 * config.strain_rate
        vmax = 0.5 * rate * float(np.mean(self.lengths()[:2]))
        lateral = self.box[:4]
        return [StrainRate(self.box, -config.strain_rate, axis=2, every=1, start=start, stop=stop),
                WallServo(lateral, config.confining, gain, vmax, every=1, start=start, stop=stop)]


#: extra factor of the default cell-servo gain: the estimate of :meth:`dem.updaters.CellServo.max_stable_gain` is
#: for spheres (Z = 6, branch = diameter); on 800 PSEs (Z 7.1, friction 0.2, kt = kn) the gain at
#: ``servo_gain_factor`` 0.5 reached 100 kPa and then diverged (stresses 5% apart, unbalanced force 0.05, kinetic
#: energy 4e-8 -> 4e-4 J in 6000 steps), while 0.25 and 0.125 converged in 6000 steps
CELL_GAIN_SCALE = 0.5


class _Cell:
    """The periodic cell (orthorhombic): its lengths, volume and the cell servo (:class:`dem.updaters.CellServo`,
    Love-Weber stress of the contacts)."""

    name = "periodic"

    def __init__(self, sim):
        if sim._cell is None:
            raise ValueError("the simulation has no periodic cell")
        self.sim = sim

    def lengths(self):
        return np.diag(self.sim.cell.matrix).copy()

    def bounds(self):
        c = self.sim.cell
        return np.asarray(c.origin, float).copy(), np.asarray(c.origin, float) + np.diag(c.matrix)

    def volume(self):
        return float(self.sim.cell.volume)

    def wall_stresses(self):
        return np.full(3, math.nan)

    def wall_contacts(self):
        return np.zeros(6, int)

    @staticmethod
    def gain(config, kn, d_mean):
        """Cell-servo gain (1/(Pa s)): ``CELL_GAIN_SCALE x servo_gain_factor`` x
        :meth:`dem.updaters.CellServo.max_stable_gain` of a dense packing (``Z = 6``, ``phi = 0.64``: an upper
        bound of the moduli, so a conservative gain), or ``config.servo_gain``."""
        from .updaters import CellServo
        if config.servo_gain is not None:
            return float(config.servo_gain)
        return CELL_GAIN_SCALE * config.servo_gain_factor * CellServo.max_stable_gain(kn, d_mean, config.dt)

    def consolidation(self, config, gain):
        from .updaters import CellServo
        return [CellServo(stress=config.confining, gain=gain, max_strain_rate=config.consolidation_max_strain_rate,
                          every=1)]

    def shear_gain(self, config, kn, d_mean):
        return self.gain(config, kn, d_mean)

    def shear(self, config, gain, start, stop):
        from .updaters import CellServo
        rate = config.lateral_max_strain_rate or 2.0 * config.strain_rate
        if config.drainage == "undrained":
            # constant volume: the lateral diagonal of the velocity gradient at -axial / 2 (exact exp per step)
            from .updaters import CellStrainRate
            r = config.strain_rate
            return [CellStrainRate(rates=(0.5 * r, 0.5 * r, -r), every=1, start=start, stop=stop)]
        c = config.confining
        return [CellServo(stress=(c, c, None), strain_rate=(None, None, config.strain_rate), gain=gain,
                          max_strain_rate=rate, every=1, start=start, stop=stop)]


#: ``gain x M x dt`` of the measured cell-servo gain (``TriaxialConfig.cell_gain``): half of the bound ``1`` above
#: which the proportional servo oscillated (729 frictional PSEs: stable at 0.65, a period-2 oscillation at 1.3)
CELL_GAIN_PRODUCT = 0.5


def cell_affine_modulus(sim, kn, kt):
    """Largest eigenvalue (Pa) of the affine stiffness of a periodic specimen's contact network against the
    diagonal strains, ``M_ab = (1/V) sum_c l_a l_b [(kn - kt) n_a n_b + kt delta_ab]`` (``l`` the branch vector
    through the periodic image, ``n`` the contact normal, ``V`` the cell volume; pass ``kt = 0`` for frictionless
    grains); 0 without contacts."""
    c = sim.contacts()
    pair = c["kind"] == 0
    if not np.any(pair):
        return 0.0
    x = sim.positions
    n = c["normal"][pair]
    ln = x[c["j"][pair]] + c["image"][pair] @ np.asarray(sim.cell.matrix).T - x[c["i"][pair]]
    m = (kn - kt) * np.einsum("ca,cb,ca,cb->ab", ln, ln, n, n) + kt * np.diag(np.sum(ln * ln, axis=0))
    return float(np.linalg.eigvalsh(m / sim.cell.volume).max())


def _cell_retune(sim, config, info, friction):
    """Set the gain of the cell servo rows of ``sim`` to ``min(default, CELL_GAIN_PRODUCT / (M dt))`` (M from
    :func:`cell_affine_modulus`; ``TriaxialConfig.cell_gain``). The updater table is part of the checkpoint, so a
    resumed run carries the same gain."""
    from .updaters import KINDS
    if config.boundary != "periodic" or config.cell_gain != "measured" or config.servo_gain is not None or \
            sim._upd is None:
        return
    rows = np.flatnonzero(sim._upd["kind"] == KINDS["cell_servo"])
    if not len(rows):
        return
    g = _Cell.gain(config, info["kn"], info["d_mean"])
    m = cell_affine_modulus(sim, info["kn"], info["kt"] if friction > 0 else 0.0)
    if m > 0:
        g = min(g, CELL_GAIN_PRODUCT / (m * config.dt))
    sim._upd["dpar"][rows, 6] = g
    eng = getattr(sim, "_engine", None)
    arr = getattr(eng, "arrays", {}).get("upd_dpar") if eng is not None else None
    if arr is not None and arr is not sim._upd["dpar"]:
        arr[rows, 6] = g


def _boundary(sim, config):
    return _Walls(sim) if config.boundary == "walls" else _Cell(sim)


def _restage(sim, friction):
    """A copy of ``sim`` continuing from its exact state with grain friction ``friction``, every compiled updater
    removed and every wall fixed at rest (the next stage then registers its own updaters). Deterministic: the
    copy is restored from a snapshot of ``sim`` (bit-exact) with these edits only."""
    from .state import restore
    from .walls import MOTION_MODES

    d = sim.state.snapshot()
    meta = json.loads(str(d["meta"]))
    for m in meta["materials"]:
        if m.get("name") == "grains":
            m["friction"] = float(friction)
    meta["updaters"] = []
    for k in [k for k in d if k.startswith("upd_")]:
        del d[k]
    d["wall_mode"] = np.full_like(d["wall_mode"], MOTION_MODES["fixed"])
    d["wall_v"] = np.zeros_like(d["wall_v"])
    d["pl_v"] = np.zeros_like(d["pl_v"])
    meta["scalars"]["forces_valid"] = 0
    d["meta"] = np.array(json.dumps(meta))
    return restore(d, source="stage transition")


# ---------------------------------------------------------------------------------------------------- measures
def _measure(sim, boundary, config, ref):
    """One log row of the current state (dict over :data:`LOG_COLUMNS` except ``stage``), from
    :func:`dem.measure.measure` (Love-Weber stress over the specimen volume, coordination with and without
    rattlers, void ratio from the exact grain volumes, unbalanced force, inertial number in shear) plus the wall
    stresses and the specimen lengths."""
    from .measure import measure

    rate = config.strain_rate if ref.get("stage") == "shear" else None
    m = measure(sim, strain_rate=rate, mean_diameter=ref["d_mean"])
    lengths = boundary.lengths()
    sig = m["stress"]
    wall = boundary.wall_stresses()
    return {"step": int(sim.step), "time": float(sim.time),
            "eps_z": float(math.log(ref["L0"][2] / lengths[2])), "eps_v": float(math.log(ref["V0"] / m["volume"])),
            "p": float(m["p"]), "q": float(m["q"]), "coordination": float(m["coordination"]),
            "coordination_no_rattlers": float(m["coordination_no_rattlers"]), "n_rattlers": int(m["n_rattlers"]),
            "mean_normal_force": float(m["mean_normal_force"]), "void_ratio": float(m["void_ratio"]),
            "porosity": float(m["porosity"]), "unbalanced_force": float(m["unbalanced_force"]),
            "inertial_number": float(m["inertial_number"]), "n_contacts": int(m["n_contacts"]),
            "n_wall_contacts": int(m["n_wall_contacts"]), "kinetic_energy": float(m["kinetic_energy"]),
            "sigma_xx": float(sig[0, 0]), "sigma_yy": float(sig[1, 1]), "sigma_zz": float(sig[2, 2]),
            "wall_xx": float(wall[0]), "wall_yy": float(wall[1]), "wall_zz": float(wall[2]),
            "lx": float(lengths[0]), "ly": float(lengths[1]), "lz": float(lengths[2])}


def _fmt(v):
    if isinstance(v, str):
        return v
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    return repr(float(v))


class _Log:
    """``log.csv``: one row per logged step, appended and flushed (a live log)."""

    def __init__(self, path):
        self.path = path
        self.fh = None

    #: rank of the log's stages, and of a checkpoint's stage (which rows at its own step it has written)
    _RANK = {"expansion": 0, "consolidation": 1, "consolidated": 1, "shear": 2, "done": 2}

    def truncate(self, last_step, stage=None):
        """Keep the header and the rows with ``step <= last_step`` (complete lines only), except, at ``last_step``
        itself, rows of a stage after the checkpoint's ``stage`` (written after it); rewrite atomically."""
        rank = self._RANK.get(stage, 2)
        rows = []
        if os.path.exists(self.path) and last_step >= 0:
            # (a damaged log is refused: its rows before the checkpoint cannot be recomputed)
            fix = "use force=True (--force) to start the run over"
            try:
                with open(self.path, encoding="utf-8", newline="") as fh:
                    text = fh.read()
            except UnicodeDecodeError as exc:
                raise ValueError(f"{self.path} is not a triaxial log (not UTF-8 text: {exc}); {fix}") from None
            lines = text.split("\n")
            if lines[0].split(",") != list(LOG_COLUMNS):
                raise ValueError(f"{self.path} is not a triaxial log (its header is not the {len(LOG_COLUMNS)} "
                                 f"columns {','.join(LOG_COLUMNS[:3])},...); {fix}")
            for i, line in enumerate(lines[1:-1]):   # the last piece has no newline: incomplete (a kill) or empty
                parts = line.split(",")
                if len(parts) != len(LOG_COLUMNS) or parts[0] not in self._RANK or \
                        not parts[1].lstrip("-").isdigit():
                    raise ValueError(f"{self.path} line {i + 2} is not a row of the log; {fix}")
                step = int(parts[1])
                if step < last_step or (step == last_step and self._RANK[parts[0]] <= rank):
                    rows.append(line)
        with atomic_open(self.path, "w", newline="") as fh:
            fh.write(",".join(LOG_COLUMNS) + "\n")
            for line in rows:
                fh.write(line + "\n")

    def append(self, row):
        if self.fh is None:
            self.fh = open(self.path, "a", encoding="utf-8", newline="")
        self.fh.write(",".join(_fmt(row[k]) for k in LOG_COLUMNS) + "\n")
        self.fh.flush()

    def close(self):
        if self.fh is not None:
            self.fh.close()
            self.fh = None


def read_log(path):
    """``log.csv`` as a dict of arrays (``stage`` as an array of str, the rest float; ``step`` int)."""
    return _read_stage_log(path, LOG_COLUMNS, "a triaxial log", STAGES)


def _read_stage_log(path, columns, what, stages=None):
    """A live log whose first two columns are ``stage`` and ``step`` (the triaxial and oedometer logs) as a dict of
    arrays; ``what`` names the log in the errors, ``stages`` (optional) the stage names a row may have."""
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            table = list(csv.reader(fh))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{path} is not {what} ({exc})") from None
    if not table or table[0] != list(columns):
        raise ValueError(f"{path} is not {what} (its header is not the {len(columns)} columns "
                         f"{','.join(columns[:3])},...)")
    rows = table[1:]
    for i, r in enumerate(rows):
        if len(r) != len(columns) or (stages is not None and r[0] not in stages):
            raise ValueError(f"{path} line {i + 2}: not a row of {len(columns)} columns"
                             + (" with a stage name" if stages is not None else ""))
    out = {"stage": np.array([r[0] for r in rows], dtype=str)}
    try:
        for c, k in enumerate(columns[1:], start=1):
            out[k] = np.array([float(r[c]) for r in rows])
        out["step"] = np.array([int(r[1]) for r in rows], dtype=np.int64)
    except ValueError as exc:
        raise ValueError(f"{path}: a value of the log is not a number ({exc})") from None
    return out


# ---------------------------------------------------------------------------------------------------- driver
class _Driver:
    """Runs a stage in pieces between log and checkpoint steps (library: no printing)."""

    def __init__(self, config, log=None, checkpoint=None, progress=None):
        self.config = config
        self.log = log
        self.checkpoint = checkpoint    # fn(sim, meta) or None
        self.progress = progress
        self.timing = {}                # stage -> [steps, wall seconds, particles] run by this driver

    def row(self, sim, boundary, ref, stage):
        row = _measure(sim, boundary, self.config, dict(ref, stage=stage))
        row["stage"] = stage
        if self.log is not None:
            self.log.append(row)
        return row

    def advance(self, sim, boundary, ref, stage, end, stop=None, meta=None, retune=None):
        """Run ``sim`` to step ``end`` (logging every ``log_every`` steps, checkpointing every
        ``checkpoint_every``) or until ``stop(row)`` is true at a logged step; returns the last row (or None).
        ``retune(sim)`` runs after each logged row (before the checkpoint)."""
        import time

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


def _reference(boundary, sim, solid_volume, d_mean, density):
    return {"L0": boundary.lengths().tolist(), "V0": boundary.volume(), "solid_volume": solid_volume,
            "d_mean": d_mean, "density": density}


def _materials(config, rows, density):
    r_eq, vol = _equivalent_radii(rows)
    r_mean = float(np.mean(r_eq))
    kn = config.kn_over_r * r_mean
    kt = config.kt_over_r * r_mean
    grains = Material(density=density * config.density_scale, kn=kn, kt=kt,
                      friction=config.friction_consolidation, restitution=1.0, name="grains")
    walls = Material(density=density * config.density_scale, kn=kn, kt=kt, friction=config.friction_wall,
                     restitution=1.0, name="walls")
    return grains, walls, r_eq, vol


def _pair_kn(a, b):
    from .materials import pair_tables
    return float(pair_tables([a, b], "linear")["kn"][0, 1])


def _build_expansion(rows, density, config):
    """The expansion-packing simulation with its compiled schedule (not yet run)."""
    from morpho.transforms import random_quaternions

    from .contact import bounding_radius
    from .updaters import RadiusGrowth, VelocityReset
    from morpho.mass import mass_properties_batch

    n = len(rows)
    grains, walls, r_eq, vol = _materials(config, rows, density)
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
        from .cell import PeriodicCell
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
            "kn": grains.kn, "kt": grains.kt, "kn_wall": _pair_kn(grains, walls), "r_mean": float(np.mean(r_eq)),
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
    sim, info = _build_expansion(rows, density, config)
    driver = _driver or _Driver(config, progress=progress)
    b = _boundary(sim, config)
    driver.advance(sim, b, _reference(b, sim, info["solid_volume"], info["d_mean"], info["density"]),
                   "expansion", config.expansion_steps)
    sim.triaxial_info = info
    return sim


#: config fields that only decide where the consolidation stops (see ``plateau_window``)
_STOP_FIELDS = ("stress_tolerance", "unbalanced_tolerance", "plateau_window", "consolidation_max_steps",
                "creep_tolerance", "creep_window")

#: what a run record without a field meant (fields added, or whose default changed, after records were written)
_LEGACY_DEFAULTS = {"creep_tolerance": None, "creep_window": "auto", "drainage": "drained", "dt": 1e-5,
                    "cell_gain": "fixed"}


def creep_window(config):
    """int: W of the creep stop (steps, see ``TriaxialConfig.creep_window``); ``config.dt`` must be a number."""
    if config.creep_window != "auto":
        return int(config.creep_window)
    if config.dt == "auto":
        raise ValueError("dt = 'auto' is resolved from the grains (resolve_dt) before the creep window is known")
    return max(10 * config.log_every, int(round(0.02 / (config.strain_rate * config.dt))))


class _StopRule:
    """The consolidation's stop rule, fed every logged row of the stage in order (the stage's first row too).

    Values are compared as written to ``log.csv`` (``repr`` round trip, exact), so a rule fed from the log of a
    resumed run decides exactly as in the uninterrupted run. ``reason`` is ``"converged"``, ``"plateau"`` or None.
    """

    def __init__(self, config):
        self.config = config
        self.steps, self.within, self.unb, self.eps_v, self.err = [], [], [], [], []
        self.reason = None
        self._window = None

    @property
    def window(self):
        """int or None: W of the creep stop (None when it is off; computed when first needed)."""
        if self.config.creep_tolerance is None:
            return None
        if self._window is None:
            self._window = creep_window(self.config)
        return self._window

    @staticmethod
    def stress_keys(config):
        """The log columns of the stresses the rule checks (the walls' with walls, Love-Weber in a cell)."""
        return ("wall_xx", "wall_yy", "wall_zz") if config.boundary == "walls" else ("sigma_xx", "sigma_yy",
                                                                                    "sigma_zz")

    def _stresses_ok(self, row):
        c = self.config
        sig = np.array([float(row[k]) for k in self.stress_keys(c)])
        err = np.abs(sig / c.confining - 1.0)
        self._last_err = float(np.max(err)) if np.all(np.isfinite(err)) else math.inf
        return bool(np.all(err <= c.stress_tolerance))

    def _creep_span(self):
        """(span of eps_v over the rows of [s - W, s], its limit) at the last row s, or None."""
        c = self.config
        if c.creep_tolerance is None or not math.isfinite(self.eps_v[-1]):
            return None
        w = self.window
        s = self.steps[-1]
        if s - self.steps[0] < 2 * w:
            return None
        st = np.asarray(self.steps)
        recent = st >= s - w
        ev = np.asarray(self.eps_v)[recent]
        if not all(np.asarray(self.within)[recent]) or not np.all(np.isfinite(ev)):
            return None
        # the unbalanced force no longer improving: the smallest of (s - W, s] not below that of (s - 2W, s - W]
        u = np.asarray(self.unb)
        last, before = (st > s - w), (st > s - 2 * w) & (st <= s - w)
        if not before.any() or not np.all(np.isfinite(u[last | before])) or u[last].min() < u[before].min():
            return None
        return float(ev.max() - ev.min()), c.creep_tolerance * c.strain_rate * w * c.dt

    def status(self):
        """The criterion's current values (for a progress display): ``unbalanced`` and ``unbalanced_tolerance``,
        ``stress_error`` (largest relative axis error) and ``stress_tolerance``, ``creep_rate`` (1/s, the span of
        eps_v over the last creep window over its duration; None before a full window) and ``creep_limit``, and
        ``earliest_stop``: the first step at which the creep stop can act (stresses within tolerance since the
        last row that was not), None when off; ``estimated_stop``: where the creep stop is expected (the decay of
        the creep rate from the window before to the last one extrapolated as an exponential to ``creep_limit``;
        ``earliest_stop`` once the rate is below it; None while it cannot be estimated)."""
        c = self.config
        out = {"unbalanced": self.unb[-1] if self.unb else None, "unbalanced_tolerance": c.unbalanced_tolerance,
               "stress_error": self.err[-1] if self.err else None, "stress_tolerance": c.stress_tolerance,
               "creep_rate": None, "creep_limit": None, "earliest_stop": None, "estimated_stop": None}
        if c.creep_tolerance is not None and self.steps and math.isfinite(self.eps_v[-1]):
            w = self.window
            out["creep_limit"] = c.creep_tolerance * c.strain_rate
            st = np.asarray(self.steps)
            recent = st >= st[-1] - w
            ev = np.asarray(self.eps_v)[recent]
            if st[-1] - st[0] >= w and np.all(np.isfinite(ev)):
                out["creep_rate"] = float(ev.max() - ev.min()) / (w * c.dt)
            bad = np.flatnonzero(~np.asarray(self.within))
            first = int(st[bad[-1]]) + w + 1 if len(bad) else int(st[0]) + w
            out["earliest_stop"] = earliest = max(first, int(st[0]) + 2 * w)
            prev = (st >= st[-1] - 2 * w) & (st <= st[-1] - w)
            evp = np.asarray(self.eps_v)[prev]
            r, lim = out["creep_rate"], out["creep_limit"]
            if r is not None and r <= lim:
                out["estimated_stop"] = max(earliest, int(st[-1]))
            elif r is not None and st[-1] - st[0] >= 2 * w and np.all(np.isfinite(evp)):
                rp = float(evp.max() - evp.min()) / (w * c.dt)
                if rp > r > 0:
                    est = st[-1] + w / math.log(rp / r) * math.log(r / lim)
                    out["estimated_stop"] = int(max(earliest, min(est, 2 ** 62)))
        return out

    def feed(self, row, check=True):
        """Append ``row``; with ``check``, True when the rule stops at it (``reason`` set)."""
        c = self.config
        step = int(row["step"])
        ok = self._stresses_ok(row)
        unb = float(row["unbalanced_force"])
        self.steps.append(step)
        self.within.append(ok)
        self.unb.append(unb)
        self.eps_v.append(float(row.get("eps_v", math.nan)))
        self.err.append(self._last_err)
        if not check:
            return False
        if ok and unb < c.unbalanced_tolerance:
            self.reason = "converged"
            return True
        span = self._creep_span() if ok else None
        if span is not None and span[0] <= span[1]:
            self.reason = "creep"
            return True
        w = c.plateau_window
        if w is None or not ok or step - self.steps[0] < 2 * w:
            return False
        st = np.asarray(self.steps)
        recent = st > step - w
        before = (st > step - 2 * w) & ~recent
        u = np.asarray(self.unb)
        if not before.any() or not all(np.asarray(self.within)[recent]) or \
                not np.all(np.isfinite(u[recent | before])):
            return False
        if u[recent].min() >= u[before].min():
            self.reason = "plateau"
            return True
        return False

    __call__ = feed


def _replay(config, log_path, start, upto):
    """The stop rule fed the consolidation rows of ``log_path`` logged at steps ``start .. upto`` (a resume).

    Returns the rule; when it stopped at one of them, ``reason`` is set and ``steps[-1]`` is that step (the rows
    after it are not fed)."""
    rule = _StopRule(config)
    if not os.path.exists(log_path):
        return rule
    data = read_log(log_path)
    keep = (data["stage"] == "consolidation") & (data["step"] >= start) & (data["step"] <= upto)
    for i in np.flatnonzero(keep):
        row = {k: data[k][i] for k in data}
        if rule.feed(row, check=int(row["step"]) > start):
            break
    return rule


def _gain(sim, config, info):
    if config.boundary == "periodic":
        return _Cell.gain(config, info["kn"], info["d_mean"])
    return servo_gain(config, info["kn_wall"], info["d_min"])


def _begin_consolidation(sim, config, info):
    """The consolidation stage set up on an expanded specimen: grain friction restaged to
    ``friction_consolidation`` and the boundary's consolidation updaters added; returns ``(sim, boundary)``."""
    sim = _restage(sim, config.friction_consolidation)
    b = _boundary(sim, config)
    for u in b.consolidation(config, _gain(sim, config, info)):
        sim.add_updater(u)
    return sim, b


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
        sim, b = _begin_consolidation(sim, config, info)
    else:
        b = _boundary(sim, config)
    sim.triaxial_info = info
    driver = _driver or _Driver(config, progress=progress)
    start = sim.step if _start is None else _start
    ref = _ref or _reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
    rule = _rule if _rule is not None else _StopRule(config)
    if _start is None:
        # the stage's first row: logged, and the start of the plateau rule's history
        rule.feed(driver.row(sim, b, ref, "consolidation"), check=False)
    row = None
    if rule.reason is None:
        row = driver.advance(sim, b, ref, "consolidation", start + config.consolidation_max_steps,
                             stop=rule, meta={"ref": ref, "stage_start": start},
                             retune=lambda s: _cell_retune(s, config, info, config.friction_consolidation))
    if row is None:     # (a resumed run stopping at its checkpoint's own, already logged, row)
        row = _measure(sim, b, config, dict(ref, stage="consolidation"))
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
        ``steps``, ``row`` (the last log row), ``ref`` (``L0``, ``V0``: lengths and volume at the start).
    """
    if config.dt == "auto":
        config = dataclasses.replace(config, dt=sim.dt)
    info = info or getattr(sim, "triaxial_info", None)
    if info is None:
        raise ValueError("shear needs the grain sizes and stiffnesses: pass info= (sim.triaxial_info)")
    if _start is None:
        if config.boundary == "periodic":
            _check_final_cell(sim, config)
        sim = _restage(sim, config.friction_shear)
        start = sim.step
        b = _boundary(sim, config)
        gain = b.shear_gain(config, info["kn_wall"], info["d_mean"])
        for u in b.shear(config, gain, start, start + config.shear_steps):
            sim.add_updater(u)
    else:
        start = _start
        b = _boundary(sim, config)
    sim.triaxial_info = info
    driver = _driver or _Driver(config, progress=progress)
    ref = _ref or _reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
    if _start is None and driver.log is not None:
        driver.row(sim, b, ref, "shear")
    row = driver.advance(sim, b, ref, "shear", start + config.shear_steps, meta={"ref": ref, "stage_start": start},
                         retune=lambda s: _cell_retune(s, config, info, config.friction_shear))
    return sim, {"steps": int(sim.step - start), "row": row, "ref": ref}


def _check_final_cell(sim, config):
    """ValueError before a periodic shear that cannot reach ``config.strain``: the cell height shrinks to
    ``exp(-strain)`` of the start and must stay above the minimum-image limit ``2 (2 r_max + skin)``."""
    from .cell import minimum_image_width

    h = float(np.diag(sim.cell.matrix)[2])
    final = h * math.exp(-config.strain)
    need = minimum_image_width(np.max(sim.bounding_radii), sim._config()["skin"])
    if final <= need:
        eps_max = math.log(h / need)
        raise ValueError(
            f"the periodic cell cannot be sheared to eps_z = {config.strain:g}: its height would shrink from "
            f"{h:.6g} m to {final:.6g} m, below the minimum-image limit 2 x (2 x largest bounding radius + skin) = "
            f"{need:.6g} m (this specimen reaches eps_z = {eps_max:.3g} at most); use more grains, a taller "
            f"specimen (aspect, now {config.aspect:g}) or a smaller strain")


# ---------------------------------------------------------------------------------------------------- specimen
def save_specimen(sim, path, confining, strain_rate, max_strain, friction=None):
    """Write the specimen of ``sim`` (grains in a box) for the peer codes (``.npz``, atomically).

    Keys: ``positions (n, 3)`` mass centres, ``quaternions (n, 4)`` shape frames (w, x, y, z), ``shapes (n, 8)``
    (eps1, eps2, rx+, rx-, ry+, ry-, rz+, rz-), ``radii (n,)`` (sphere radius, NaN for non-spheres), ``box_lo``,
    ``box_hi`` (3,) the inner wall planes, ``density``, ``kn``, ``kt`` (grain-grain, N/m), ``kn_wall``, ``kt_wall``
    (grain-wall, as the engine combines them), ``friction`` (grain-grain, ``friction`` if given else the current
    one), ``friction_wall``, ``damping`` (local), ``restitution``, ``dt``, ``confining`` (Pa), ``strain_rate``
    (1/s), ``max_strain``, ``gravity (3,)``, ``periodic`` (bool: ``box_lo``, ``box_hi`` are then the periodic cell,
    orthorhombic, and the wall entries those of the wall material the pipeline defines).
    """
    from .materials import pair_tables

    periodic = sim._cell is not None
    b = _Cell(sim) if periodic else _Walls(sim)
    lo, hi = b.bounds()
    mats = sim.materials
    mi = sim.material_indices
    if len(set(mi.tolist())) != 1:
        raise ValueError("save_specimen needs a single grain material")
    g = int(mi[0])
    if periodic:
        names = [m.name for m in mats]
        wm = names.index("walls") if "walls" in names else g
    else:
        wm = int(sim._planes["mat"][b.box[0]])
    t = pair_tables(mats, sim.contact_model)
    sh = sim.shapes
    sph = sim.is_sphere
    data = {"positions": sim.positions, "quaternions": sim.quaternions,
            "shapes": np.column_stack([sh[:, 6:8], sh[:, :6]]),
            "radii": np.where(sph, sh[:, 0], np.nan),
            "box_lo": lo, "box_hi": hi, "density": np.float64(mats[g].density),
            "kn": np.float64(t["kn"][g, g]), "kt": np.float64(t["kt"][g, g]),
            "kn_wall": np.float64(t["kn"][g, wm]), "kt_wall": np.float64(t["kt"][g, wm]),
            "friction": np.float64(mats[g].friction if friction is None else friction),
            "friction_wall": np.float64(t["mu"][g, wm]), "damping": np.float64(sim.damping),
            "restitution": np.float64(t["restitution"][g, g]), "dt": np.float64(sim.dt),
            "confining": np.float64(confining), "strain_rate": np.float64(strain_rate),
            "max_strain": np.float64(max_strain), "gravity": np.asarray(sim.gravity, float),
            "periodic": np.bool_(periodic)}
    from .simulation import _atomic_savez
    _atomic_savez(path, **data)


def load_specimen(path, threads=1):
    """A :class:`Simulation` of the specimen written by :func:`save_specimen` (grains at rest in the fixed box or
    the periodic cell, grain material named ``grains`` with the specimen's friction, walls ``walls``)."""
    from .state import read_checkpoint

    path = os.fspath(path)
    d = read_checkpoint(path, what="specimen file")
    need = ("positions", "quaternions", "shapes", "box_lo", "box_hi", "density", "kn", "kt", "kn_wall", "kt_wall",
            "friction", "friction_wall", "damping", "restitution", "dt", "gravity")
    miss = [k for k in need if k not in d]
    if miss:
        raise ValueError(f"{path} is not a specimen file (missing {miss})")
    n = len(d["positions"]) if d["positions"].ndim else 0
    for k, shape in (("positions", (n, 3)), ("quaternions", (n, 4)), ("shapes", (n, 8)), ("box_lo", (3,)),
                     ("box_hi", (3,)), ("gravity", (3,))):
        if d[k].shape != shape or d[k].dtype.kind not in "fiu":
            raise ValueError(f"{path}: {k!r} is a {d[k].dtype} array of shape {d[k].shape}, expected {shape} numbers")
    for k in need[5:15]:
        if d[k].shape != () or d[k].dtype.kind not in "fiu":
            raise ValueError(f"{path}: {k!r} is a {d[k].dtype} array of shape {d[k].shape}, expected a number")
    kn, kt = float(d["kn"]), float(d["kt"])
    grains = Material(density=float(d["density"]), kn=kn, kt=kt, friction=float(d["friction"]),
                      restitution=float(d["restitution"]), name="grains")
    # the wall material whose harmonic combination with the grains gives kn_wall, kt_wall
    def partner(k, kw):
        if kw >= 2.0 * k * (1 - 1e-12):
            return math.inf
        return kw * k / (2.0 * k - kw)
    walls = Material(density=float(d["density"]), kn=partner(kn, float(d["kn_wall"])),
                     kt=partner(kt, float(d["kt_wall"])), friction=float(d["friction_wall"]),
                     restitution=float(d["restitution"]), name="walls")
    sh = d["shapes"]
    rows = np.column_stack([sh[:, 2:8], sh[:, 0:2]])
    periodic = bool(d.get("periodic", False))
    cell = None
    if periodic:
        from .cell import PeriodicCell
        cell = PeriodicCell(d["box_lo"], d["box_hi"])
    sim = Simulation(dt=float(d["dt"]), gravity=d["gravity"], contact_model="linear", damping=float(d["damping"]),
                     threads=threads, cell=cell)
    sim.add_particles(rows, d["positions"], d["quaternions"], material=grains)
    if periodic:
        sim._material_index(walls)     # the wall material is part of the specimen (save_specimen round trip)
    else:
        sim.add_box(d["box_lo"], d["box_hi"], material=walls)
    return sim


# ---------------------------------------------------------------------------------------------------- pipeline
def _json_tagged(obj):
    """``obj`` with every non-finite float replaced by ``{"$float": "nan" | "inf" | "-inf"}`` (strict JSON, read
    back exactly by :func:`_json_untag`)."""
    if isinstance(obj, dict):
        return {k: _json_tagged(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_tagged(v) for v in obj]
    if isinstance(obj, (float, np.floating)) and not math.isfinite(obj):
        return {"$float": repr(float(obj))}
    return obj


def _json_untag(d):
    if len(d) == 1 and "$float" in d and d["$float"] in ("nan", "inf", "-inf"):
        return float(d["$float"])
    return d


def _json_clean(obj, path="", notes=None):
    """``obj`` made JSON-ready for a reader: NumPy scalars and arrays as Python values, every non-finite float as
    None, its dotted path and value recorded in ``notes`` (a dict, returned second)."""
    notes = {} if notes is None else notes
    if isinstance(obj, dict):
        return {k: _json_clean(v, f"{path}.{k}" if path else str(k), notes)[0] for k, v in obj.items()}, notes
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [_json_clean(v, f"{path}[{i}]", notes)[0] for i, v in enumerate(obj)], notes
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj), notes
    if isinstance(obj, (int, np.integer)):
        return int(obj), notes
    if isinstance(obj, (float, np.floating)):
        if not math.isfinite(obj):
            notes[path] = repr(float(obj))
            return None, notes
        return float(obj), notes
    return obj, notes


def _write_json(path, obj, sort_keys=True):
    """Write ``obj`` as strict JSON (no NaN / Infinity tokens), atomically."""
    text = json.dumps(obj, indent=1, sort_keys=sort_keys, allow_nan=False)
    with atomic_open(path, "w") as fh:
        fh.write(text + "\n")


def _write_summary(path, summary):
    """``summary.json``: strict JSON; a value that is NaN or infinite is written as null and listed, with its
    value, under ``non_finite`` (e.g. ``{"stages.consolidation.unbalanced_force": "nan"}``). Returns what was
    written."""
    clean, notes = _json_clean({k: v for k, v in summary.items() if k != "non_finite"})
    if notes:
        clean["non_finite"] = notes
        logger.warning("summary values that are not finite (written as null): %s",
                       ", ".join(f"{k} = {v}" for k, v in notes.items()))
    _write_json(path, clean, sort_keys=False)
    return clean


def _prev_path(path):
    return path[:-len(".npz")] + ".prev.npz" if path.endswith(".npz") else path + ".prev"


def _save_ckpt(path, sim, meta):
    """The checkpoint (snapshot + the pipeline's record ``meta``), atomically; the one it replaces is kept as
    ``checkpoint.prev.npz`` (the fallback of :func:`_load_resume` when the latest is unreadable)."""
    data = sim.state.snapshot()
    data["triaxial_meta"] = np.array(json.dumps(_json_tagged(meta), allow_nan=False))
    from .simulation import _atomic_savez
    if os.path.exists(path):
        os.replace(path, _prev_path(path))
    _atomic_savez(path, **data)


def _load_ckpt(path):
    """(Simulation, meta) of a triaxial checkpoint; ValueError naming the file when it is unreadable, truncated or
    not a triaxial checkpoint."""
    from .state import read_checkpoint, restore

    d = read_checkpoint(path)
    if "triaxial_meta" not in d:
        raise ValueError(f"{path} is not a triaxial checkpoint (no 'triaxial_meta' record)")
    raw = d.pop("triaxial_meta")
    try:
        if raw.dtype.kind != "U" or raw.ndim != 0:
            raise ValueError("not a JSON text")
        meta = json.loads(str(raw), object_hook=_json_untag)
    except ValueError as exc:
        raise ValueError(f"{path}: its 'triaxial_meta' record is unreadable ({exc})") from None
    bad = _check_meta(meta)
    if bad:
        raise ValueError(f"{path}: its 'triaxial_meta' record is not a triaxial run record ({bad})")
    return restore(d, source=path), meta


def _check_meta(meta):
    """What is wrong with a checkpoint's pipeline record (str), or None."""
    if not isinstance(meta, dict):
        return "not a JSON object"
    if meta.get("stage") not in STAGES:
        return f"unknown stage {meta.get('stage')!r}"
    for k, types in (("info", dict), ("ref", dict), ("stage_start", int), ("record", dict)):
        if not isinstance(meta.get(k), types) or isinstance(meta.get(k), bool):
            return f"no {k!r} of type {types.__name__}"
    if not isinstance(meta.get("results", {}), dict):
        return "'results' is not an object"
    for k in ("kn", "kt", "kn_wall", "r_mean", "d_mean", "d_min", "solid_volume", "density"):
        v = meta["info"].get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            return f"info {k!r} is {v!r}, not a positive number"
    ref = meta["ref"]
    L0, V0 = ref.get("L0"), ref.get("V0")
    if not (isinstance(L0, list) and len(L0) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                          and math.isfinite(v) and v > 0 for v in L0)):
        return f"ref 'L0' is {L0!r}, not three positive lengths"
    for k in ("V0", "solid_volume", "d_mean", "density"):
        v = ref.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            return f"ref {k!r} is {v!r}, not a positive number"
    return None


def _load_resume(ckpt):
    """(Simulation, meta, path) of the latest readable checkpoint of a run: ``ckpt``, else (warning) the previous
    one kept beside it; ValueError naming the files and what to do when neither can be read."""
    prev = _prev_path(ckpt)
    errors = []
    for path in (ckpt, prev):
        if not os.path.exists(path):
            continue
        try:
            sim, meta = _load_ckpt(path)
        except (ValueError, TypeError, OSError) as exc:
            errors.append(str(exc))
            continue
        if errors:
            logger.warning("%s; resuming from the previous checkpoint %s instead", errors[0], path)
        return sim, meta, path
    folder = os.path.dirname(ckpt) or "."
    raise ValueError(f"the run in {folder} cannot be resumed: {'; '.join(errors)}. Delete or move the "
                     f"unreadable checkpoint file(s) to start the run over, use another folder, or force=True "
                     f"(--force) to start over in this one")


def plot_triaxial(log, path_stress, path_fabric, title=""):
    """The shear curves of a log (:func:`read_log`): ``q/p`` and ``eps_v`` against ``eps_z`` (``path_stress``),
    coordination and mean normal force against ``eps_z`` (``path_fabric``); PNG files written atomically."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = log["stage"] == "shear"
    ez = log["eps_z"][sel]
    with np.errstate(invalid="ignore", divide="ignore"):
        qp = log["q"][sel] / log["p"][sel]
    for path, panels in ((path_stress, (("q/p", qp), ("eps_v", log["eps_v"][sel]))),
                         (path_fabric, (("coordination", log["coordination"][sel]),
                                        ("mean normal force (N)", log["mean_normal_force"][sel])))):
        fig, axes = plt.subplots(2, 1, figsize=(5, 6), sharex=True)
        for ax, (lab, y) in zip(axes, panels):
            ax.plot(ez, y, "-", lw=1.2)
            ax.set_ylabel(lab)
            ax.grid(alpha=0.3)
        axes[-1].set_xlabel("eps_z = ln(H0/H)")
        axes[0].set_title(title, fontsize=9)
        fig.tight_layout()
        save_png(fig, path)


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
    import time

    if not isinstance(config, TriaxialConfig):
        raise TypeError(f"config must be a TriaxialConfig, got {type(config).__name__}")
    rows, density = load_grains(library, config.n, config.seed, config.scale)
    out_dir = os.fspath(out_dir)
    if inherit and not force and os.path.isfile(os.path.join(out_dir, "config.json")):
        old = _read_record(os.path.join(out_dir, "config.json")).get("config", {})
        keep = {k: old.get(k, _LEGACY_DEFAULTS[k]) for k in inherit if k in _LEGACY_DEFAULTS and k != "drainage"}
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
    record = {"config": given.to_dict(), "grains": _fingerprint(rows, density), "format": RECORD_FORMAT,
              "dt": config.dt}
    if force:
        _clear(out_dir)
    else:
        _check_folder(out_dir, record)
    have_ckpt = os.path.exists(ckpt) or os.path.exists(_prev_path(ckpt))
    # provisional until the first checkpoint: a run that fails before it leaves nothing that blocks a rerun (a
    # resumed run writes its record once its checkpoint has been read)
    provisional = [not have_ckpt]
    if provisional[0]:
        _write_json(cfg_path, dict(record, provisional=True))
    log = _Log(os.path.join(out_dir, "log.csv"))

    def save(sim, meta):
        _save_ckpt(ckpt, sim, meta)
        if provisional[0]:
            _write_json(cfg_path, record)
            provisional[0] = False
        # shear_start.png / shear_end.png and vtk/ at the shear's first and last checkpoints (reads the state only)
        from .render import triaxial_stage_snapshot
        triaxial_stage_snapshot(out_dir, sim, meta)

    driver = _Driver(config, log=log, checkpoint=save, progress=progress)
    t0 = time.time()
    bad = []            # stop-rule fields changed since the checkpoint
    warnings = []
    try:
        if have_ckpt:
            sim, meta, _ = _load_resume(ckpt)
            bad = _differences(record, meta.get("record", {}))
            if bad and not set(bad) <= set(_STOP_FIELDS):
                raise ValueError(f"the checkpoint in {out_dir} belongs to another run (differs in: {', '.join(bad)}); "
                                 f"use force=True (--force) to start over")
            if bad and meta["stage"] == "consolidated":
                # (stopped at its end, e.g. a failed consolidation: with another cap or rule it goes on from there,
                # as the uninterrupted run under that rule would have)
                meta = dict(meta, stage="consolidation")
            if bad and meta["stage"] not in ("expansion", "consolidation"):
                raise ValueError(f"the run in {out_dir} has finished its consolidation under another stop rule "
                                 f"(differs in: {', '.join(bad)}); use force=True (--force) to start over")
            _write_json(cfg_path, record)
            log.truncate(sim.step, meta["stage"])
            info = meta["info"]
            # the thread count only sizes the engine's work partition (Simulation.threads): set in place, never a
            # rebuild (a rebuilt engine starts a new contact list and the run would leave the uninterrupted one)
            sim.threads = config.threads
            logger.info("resuming %s at step %d (stage %s)", out_dir, sim.step, meta["stage"])
        else:
            log.truncate(-1)
            sim, info = _build_expansion(rows, density, config)
            meta = {"stage": "expansion", "info": info, "stage_start": 0, "record": record}
            b = _boundary(sim, config)
            meta["ref"] = _reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
            driver.row(sim, b, meta["ref"], "expansion")
        sim.triaxial_info = info
        results = meta.get("results", {})

        def base(stage, **extra):
            return dict({"info": info, "results": results, "stage": stage, "record": record}, **extra)

        driver.checkpoint = lambda s, m: save(s, base(m["stage"], ref=m["ref"], stage_start=m["stage_start"]))
        if meta["stage"] == "expansion":
            b = _boundary(sim, config)
            driver.advance(sim, b, meta["ref"], "expansion", config.expansion_steps,
                           meta={"ref": meta["ref"], "stage_start": 0})
            results["expansion"] = {"steps": int(sim.step)}
            sim, b = _begin_consolidation(sim, config, info)
            ref = _reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
            driver.row(sim, b, ref, "consolidation")
            meta = base("consolidation", ref=ref, stage_start=sim.step)
            save(sim, meta)
        if meta["stage"] == "consolidation":
            # the stop rule fed the stage's logged rows (its first row, and on a resume those up to the checkpoint)
            rule = _replay(config, log.path, meta["stage_start"], sim.step)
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
            keys = _StopRule.stress_keys(config)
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
            failure = _consolidation_failure(config, results["consolidation"])
            if failure is not None:
                if not config.allow_unconsolidated:
                    log.close()
                    stopped = _summary(read_log(log.path), config, results, info)
                    stopped.update(status="stopped", stop_reason="consolidation did not reach the confining "
                                   "stress", error=failure + "; the shear was not started")
                    _write_summary(os.path.join(out_dir, "summary.json"), stopped)
                    raise ValueError(failure + "; the shear was not started: check the grain library and its "
                                     "scale, raise consolidation_max_steps, or pass allow_unconsolidated=True "
                                     "(--allow-unconsolidated) to shear it anyway")
                logger.warning("%s; shearing anyway (allow_unconsolidated)", failure)
                warnings.append(failure + "; sheared anyway (allow_unconsolidated)")
            save_specimen(sim, os.path.join(out_dir, "specimen.npz"), config.confining, config.strain_rate,
                          config.strain, friction=config.friction_shear)
            sim = _restage(sim, config.friction_shear)
            start = sim.step
            b = _boundary(sim, config)
            gain = b.shear_gain(config, info["kn_wall"], info["d_mean"])
            for u in b.shear(config, gain, start, start + config.shear_steps):
                sim.add_updater(u)
            ref = _reference(b, sim, info["solid_volume"], info["d_mean"], info["density"])
            driver.row(sim, b, ref, "shear")
            meta = base("shear", ref=ref, stage_start=start)
            save(sim, meta)
        if meta["stage"] == "shear":
            sim, res = shear(sim, config, info, _driver=driver, _ref=meta["ref"], _start=meta["stage_start"])
            results["shear"] = {"steps": int(config.shear_steps)}
            meta = base("done", ref=meta["ref"], stage_start=meta["stage_start"])
            save(sim, meta)
            sim.save_checkpoint(os.path.join(out_dir, "final.npz"))
        elif meta["stage"] == "done":
            failure = _consolidation_failure(config, results.get("consolidation", {}))
            if failure is not None:
                warnings.append(failure + "; sheared anyway (allow_unconsolidated)")
    finally:
        log.close()
    wall = time.time() - t0
    data = read_log(os.path.join(out_dir, "log.csv"))
    plot_triaxial(data, os.path.join(out_dir, "stress_strain.png"), os.path.join(out_dir, "fabric.png"),
                  title=f"{config.n} grains, confining {config.confining:.4g} Pa")
    summary = _summary(data, config, results, info)
    summary["status"] = "complete"
    if warnings:
        summary["warnings"] = warnings
    summary["wall_clock_s_this_call"] = wall
    # time in the step loop of each stage run by this call (logging and checkpoints excluded)
    summary["timing_this_call"] = {
        k: {"steps": st, "run_s": w, "particle_steps_per_s": st * n / w if w > 0 else None, "threads": config.threads}
        for k, (st, w, n) in driver.timing.items() if st > 0}
    summary = _write_summary(os.path.join(out_dir, "summary.json"), summary)
    summary["simulation"] = sim
    return summary


def _read_record(path):
    """The run record in ``config.json`` (dict), or ValueError naming the file when it is unreadable, corrupted
    or not a dem triaxial record."""
    folder = os.path.dirname(path) or "."
    try:
        with open(path, "rb") as fh:
            old = json.loads(fh.read().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"the run record {path} is unreadable or corrupted ({type(exc).__name__}: {exc}); delete "
                         f"it to resume from the run's checkpoint (which carries the record), or use force=True "
                         f"(--force) to start over in {folder}") from None
    if not isinstance(old, dict) or old.get("format", RECORD_FORMAT) != RECORD_FORMAT or \
            not isinstance(old.get("config"), dict) or not isinstance(old.get("grains"), str):
        raise ValueError(f"{path} is not a dem triaxial run record (format {RECORD_FORMAT!r}); use another folder, "
                         f"or force=True (--force) to replace the files of {folder}")
    return old


def _check_folder(out_dir, record):
    """Refuse (ValueError) what ``run_triaxial`` must not overwrite or resume in ``out_dir`` without ``force``:
    a run of another configuration, an unreadable run record, files of the pipeline's names with neither a run
    record nor a checkpoint. A provisional record with no checkpoint (a run that failed before its first
    checkpoint) is removed with its log: the folder then starts afresh."""
    cfg_path = os.path.join(out_dir, "config.json")
    ckpt = os.path.join(out_dir, "checkpoint.npz")
    have_ckpt = os.path.exists(ckpt) or os.path.exists(_prev_path(ckpt))
    old = _read_record(cfg_path) if os.path.exists(cfg_path) else None
    if old is not None and old.get("provisional") is True and not have_ckpt:
        logger.info("%s holds a run that stopped before its first checkpoint: starting over", out_dir)
        for name in ("config.json", "log.csv"):
            if os.path.isfile(os.path.join(out_dir, name)):
                os.remove(os.path.join(out_dir, name))
        old = None
    if old is not None:
        diff = _differences(record, old)
        # a changed stop rule alone is decided at the checkpoint (run_triaxial): resumable while consolidating
        if not set(diff) <= set(_STOP_FIELDS):
            raise ValueError(f"{out_dir} holds a triaxial run with a different configuration (differs in: "
                             f"{', '.join(diff)}); use another folder, or force=True (--force) to start over")
    elif not have_ckpt:
        found = [name for name in _PRODUCTS if os.path.lexists(os.path.join(out_dir, name))]
        if found:
            raise ValueError(f"{out_dir} holds {', '.join(found)} but no triaxial run record (config.json) or "
                             f"checkpoint: not a run to resume, and they would be overwritten; use another "
                             f"folder, or force=True (--force) to replace them")


def _consolidation_failure(config, cons):
    """The error message of a consolidation (``results`` entry ``cons``) that stopped at its step cap with an
    axis stress off the confining one by more than ``consolidation_failure_tolerance``, or None."""
    st = cons.get("stresses")
    if cons.get("stop_reason") != "max_steps" or not isinstance(st, dict):
        return None
    err = [abs(float(v) / config.confining - 1.0) if isinstance(v, (int, float)) else math.nan for v in st.values()]
    if all(e <= config.consolidation_failure_tolerance for e in err):
        return None
    axes = ", ".join(f"{k} = {_fmt_stress(v)}" for k, v in st.items())
    return (f"the consolidation did not reach the confining stress {config.confining:.6g} Pa: after "
            f"{cons.get('steps')} steps (consolidation_max_steps) p = {_fmt_stress(cons.get('p'))} ({axes}; "
            f"consolidation_failure_tolerance {config.consolidation_failure_tolerance:g})")


def _fmt_stress(v):
    return f"{v:.4g} Pa" if isinstance(v, (int, float)) and v is not None else repr(v)


def _differences(record, old):
    """Names of the result-changing config fields (and the grains) in which two run records differ."""
    a, b = record.get("config", {}), old.get("config", {})
    # (a field added after a record was written has its default there, or the meaning it had then:
    # _LEGACY_DEFAULTS)
    dflt = {f.name: f.default for f in dataclasses.fields(TriaxialConfig)}
    dflt.update(_LEGACY_DEFAULTS)
    diff = sorted(k for k in set(a) | set(b)
                  if k not in _RESULT_NEUTRAL and a.get(k, dflt.get(k)) != b.get(k, dflt.get(k)))
    if old.get("grains") != record.get("grains"):
        diff.append("grains (library or selection)")
    return diff


def _summary(log, config, results, info):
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


def _clear(out_dir):
    for name in _PRODUCTS:
        p = os.path.join(out_dir, name)
        if os.path.isdir(p):
            shutil.rmtree(p)
        elif os.path.exists(p):
            os.remove(p)
