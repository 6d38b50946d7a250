"""Configuration of the element tests: :class:`TriaxialConfig` (the triaxial pipeline's parameters, shared by the
oedometer's preparation stages), :class:`ConfigRecord` (the JSON round trip every config of :mod:`dem.geomech`
shares) and the field groups the run records compare (:data:`RESULT_NEUTRAL`, :data:`STOP_FIELDS`,
:data:`LEGACY_DEFAULTS`)."""
import dataclasses
import json
import math

import numpy as np

from ..simulation import ACCURACY_PRESETS

__all__ = ["TriaxialConfig", "ConfigRecord", "number", "creep_window", "RECORD_FORMAT", "RESULT_NEUTRAL",
           "STOP_FIELDS", "LEGACY_DEFAULTS"]

#: config fields that do not change the results (a resumed run may change them; ``allow_unconsolidated`` and
#: ``consolidation_failure_tolerance`` only decide whether a run whose consolidation failed goes on to the shear)
RESULT_NEUTRAL = ("threads", "checkpoint_every", "allow_unconsolidated", "consolidation_failure_tolerance")


#: format tag of config.json
RECORD_FORMAT = "dem-triaxial-1"


def number(v, name, lo=None, lo_open=True, hi=None, integer=False, allow_none=False):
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


class ConfigRecord:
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
class TriaxialConfig(ConfigRecord):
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
    servo_integral_steps : int, optional
        Integral time T of the wall servo of the consolidation, in steps (``dem.WallServo(integral_time=T dt)``:
        a proportional-integral servo, integrating within 5% of the target); None (default): proportional only. A
        proportional servo lags the target of a creeping specimen by ``creep velocity / gain``: 3-4% of 10 kPa in
        the frictionless 5000-PSE expansion packing at step 184000, so the creep stop, which asks for the stresses
        within ``stress_tolerance``, never acted; 2000 removes the lag there. Not the default: on the frictional
        300-grain Ottawa-matched specimen of the README the proportional servo converged after 59000 steps
        (e 0.5029), the PI one after 88000 (e 0.5016).
    accuracy : {"fast", "balanced", "precise"}
        Narrow-phase preset of :class:`dem.Simulation` (collinearity tolerance of the PSE contact normals).
        Default ``"precise"``: the normal errors of the looser presets leave an unbalanced-force floor above 1e-3
        in a static frictional PSE packing (measured: 150 snow grains fitted from CT, friction 0.2, 100 kPa:
        ``"balanced"`` stalled at 1.3-2.3e-3 for 35000 steps, ``"precise"`` met the 1e-3 criterion after 15000);
        it costs about 3% more per step (``benchmarks/dem.md``).
    accuracy_shear : {"fast", "balanced", "precise"}, optional
        Narrow-phase preset of the shear stage (default None: ``accuracy``). The shear needs no unbalanced-force
        floor. Measured (``benchmarks/accuracy_shear.md``: 400 Ottawa-matched grains, 100 kPa, to 8% strain, one
        consolidated state): ``"balanced"`` took 0.89x the time of ``"precise"`` (1.028 against 1.097 support
        calls per evaluation) with q/p 0.0097 lower at the peak and eps_v 4e-5 apart; ``"fast"`` 0.99x (within
        the timing noise of those runs). Round 4 (``benchmarks/dem_notes.md``, before the normal predictor)
        had measured 1.26x in instructions.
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
        spheres, friction 0.3, ``servo_gain_factor`` 3: stresses up to 11.8% off 100 kPa and an unbalanced force
        of 0.078 after 8000 steps; 729 PSEs at twice the default gain: 107 / 114 / 109 kPa against 110, measured
        while a cell-servo step still evaluated the contacts twice). A record without
        this field reads it as ``"fixed"``.
    allow_unconsolidated : bool
        Shear a specimen whose consolidation failed (default False: :func:`run_triaxial` stops before the shear
        with a ValueError naming the stress reached; ``summary.json`` records the stop). Neither field changes the
        results of the stages run: a stopped run may be resumed with them changed.
    bonded : bool
        Cement the specimen after the consolidation (default False): every grain contact present at the start of
        the shear is bonded (:meth:`dem.Simulation.bond_contacts`, parallel bonds of Potyondy & Cundall 2004),
        and a bond breaks for good when its strength is exceeded. Needs ``bond_strength_normal`` and
        ``bond_strength_shear``.
    bond_strength_normal, bond_strength_shear : float, optional
        Tensile and shear strength of the grain material's bonds (Pa, > 0; default None: the grain material has
        no bond strengths). Given from the start of the run (the engine's bond law is set when it is built); no
        bond forms before the shear of a ``bonded`` run.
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
    servo_integral_steps: int = None
    accuracy: str = "precise"
    accuracy_shear: str = None
    consolidation_failure_tolerance: float = 0.1
    allow_unconsolidated: bool = False
    drainage: str = "drained"
    cell_gain: str = "measured"
    bonded: bool = False
    bond_strength_normal: float = None
    bond_strength_shear: float = None

    def __post_init__(self):
        if self.accuracy not in ACCURACY_PRESETS:
            raise ValueError(f"accuracy must be one of {sorted(ACCURACY_PRESETS)}, got {self.accuracy!r}")
        if self.accuracy_shear is not None and self.accuracy_shear not in ACCURACY_PRESETS:
            raise ValueError(f"accuracy_shear must be None or one of {sorted(ACCURACY_PRESETS)}, got "
                             f"{self.accuracy_shear!r}")
        self.n = number(self.n, "n", lo=1, lo_open=False, integer=True)
        self.confining = number(self.confining, "confining", lo=0.0)
        self.strain = number(self.strain, "strain", lo=0.0, hi=0.99)
        self.strain_rate = number(self.strain_rate, "strain_rate", lo=0.0)
        if not (isinstance(self.dt, str) and self.dt == "auto"):
            self.dt = number(self.dt, "dt", lo=0.0)
        self.kn_over_r = number(self.kn_over_r, "kn_over_r", lo=0.0)
        self.kt_over_r = number(self.kt_over_r, "kt_over_r", lo=0.0, lo_open=False)
        for k in ("friction_consolidation", "friction_shear", "friction_wall"):
            setattr(self, k, number(getattr(self, k), k, lo=0.0, lo_open=False))
        self.density_scale = number(self.density_scale, "density_scale", lo=0.0)
        self.damping = number(self.damping, "damping", lo=0.0, lo_open=False)
        if self.damping >= 1.0:
            raise ValueError(f"damping must lie in [0, 1), got {self.damping!r}")
        if self.boundary not in ("walls", "periodic"):
            raise ValueError(f"boundary must be 'walls' or 'periodic', got {self.boundary!r}")
        self.seed = number(self.seed, "seed", lo=0, lo_open=False, integer=True)
        for k in ("log_every", "checkpoint_every", "threads", "expansion_stages", "expansion_reset_every"):
            setattr(self, k, number(getattr(self, k), k, lo=1, lo_open=False, integer=True))
        for k in ("expansion_growth_steps", "expansion_relax_steps"):
            setattr(self, k, number(getattr(self, k), k, lo=0, lo_open=False, integer=True))
        if self.expansion_growth_steps + self.expansion_relax_steps < 1:
            raise ValueError("expansion_growth_steps + expansion_relax_steps must be >= 1")
        self.consolidation_max_steps = number(self.consolidation_max_steps, "consolidation_max_steps", lo=1,
                                               lo_open=False, integer=True)
        self.scale = number(self.scale, "scale", lo=0.0)
        self.expansion_initial_scale = number(self.expansion_initial_scale, "expansion_initial_scale", lo=0.0,
                                               hi=1.0)
        self.expansion_solid_fraction = number(self.expansion_solid_fraction, "expansion_solid_fraction", lo=0.0,
                                                hi=0.74)
        self.aspect = number(self.aspect, "aspect", lo=0.0)
        if not 0.1 <= self.aspect <= 10.0:
            raise ValueError(f"aspect (specimen height / width) must lie in [0.1, 10], got {self.aspect!r}")
        self.stress_tolerance = number(self.stress_tolerance, "stress_tolerance", lo=0.0)
        self.unbalanced_tolerance = number(self.unbalanced_tolerance, "unbalanced_tolerance", lo=0.0)
        self.plateau_window = number(self.plateau_window, "plateau_window", lo=1, lo_open=False, integer=True,
                                      allow_none=True)
        self.creep_tolerance = number(self.creep_tolerance, "creep_tolerance", lo=0.0, allow_none=True)
        if not (isinstance(self.creep_window, str) and self.creep_window == "auto"):
            self.creep_window = number(self.creep_window, "creep_window", lo=1, lo_open=False, integer=True)
        if self.cell_gain not in ("measured", "fixed"):
            raise ValueError(f"cell_gain must be 'measured' or 'fixed', got {self.cell_gain!r}")
        if self.drainage not in ("drained", "undrained"):
            raise ValueError(f"drainage must be 'drained' or 'undrained', got {self.drainage!r}")
        self.consolidation_max_strain_rate = number(self.consolidation_max_strain_rate,
                                                     "consolidation_max_strain_rate", lo=0.0)
        self.lateral_max_strain_rate = number(self.lateral_max_strain_rate, "lateral_max_strain_rate", lo=0.0,
                                               allow_none=True)
        self.servo_gain_factor = number(self.servo_gain_factor, "servo_gain_factor", lo=0.0)
        self.servo_gain = number(self.servo_gain, "servo_gain", lo=0.0, allow_none=True)
        self.servo_integral_steps = number(self.servo_integral_steps, "servo_integral_steps", lo=1, lo_open=False,
                                           integer=True, allow_none=True)
        self.consolidation_failure_tolerance = number(self.consolidation_failure_tolerance,
                                                       "consolidation_failure_tolerance", lo=0.0)
        if not isinstance(self.allow_unconsolidated, (bool, np.bool_)):
            raise TypeError(f"allow_unconsolidated must be True or False, got {self.allow_unconsolidated!r}")
        self.allow_unconsolidated = bool(self.allow_unconsolidated)
        if not isinstance(self.bonded, (bool, np.bool_)):
            raise TypeError(f"bonded must be True or False, got {self.bonded!r}")
        self.bonded = bool(self.bonded)
        for k in ("bond_strength_normal", "bond_strength_shear"):
            setattr(self, k, number(getattr(self, k), k, lo=0.0, allow_none=True))
        if (self.bond_strength_normal is None) != (self.bond_strength_shear is None):
            raise ValueError("bond_strength_normal and bond_strength_shear go together (Pa; --bond-strength NORMAL "
                             f"SHEAR), got {self.bond_strength_normal!r} and {self.bond_strength_shear!r}")
        if self.bonded and self.bond_strength_normal is None:
            raise ValueError("bonded=True (--bonded) needs the grain material's bond strengths: bond_strength_normal "
                             "and bond_strength_shear (Pa; --bond-strength NORMAL SHEAR)")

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


#: config fields that only decide where the consolidation stops (see ``plateau_window``)
STOP_FIELDS = ("stress_tolerance", "unbalanced_tolerance", "plateau_window", "consolidation_max_steps",
                "creep_tolerance", "creep_window")

#: what a run record without a field meant (fields added, or whose default changed, after records were written)
LEGACY_DEFAULTS = {"creep_tolerance": None, "creep_window": "auto", "drainage": "drained", "dt": 1e-5,
                    "cell_gain": "fixed"}


def creep_window(config):
    """int: W of the creep stop (steps, see ``TriaxialConfig.creep_window``); ``config.dt`` must be a number."""
    if config.creep_window != "auto":
        return int(config.creep_window)
    if config.dt == "auto":
        raise ValueError("dt = 'auto' is resolved from the grains (resolve_dt) before the creep window is known")
    return max(10 * config.log_every, int(round(0.02 / (config.strain_rate * config.dt))))
