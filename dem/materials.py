"""Materials and the pair parameters of the contact laws.

A :class:`Material` describes one body material. The contact between two materials uses combined parameters:

* normal stiffness (linear law) -- the harmonic mean ``2 k1 k2 / (k1 + k2)``: two grains of one material meet with
  that material's ``kn``; an infinitely stiff (rigid) partner gives ``2 k``;
* tangential stiffness likewise (``kt`` defaults to the Mindlin no-slip ratio ``kn 2(1 - nu)/(2 - nu)``);
* friction and restitution -- the smaller of the two;
* Hertz-Mindlin -- ``1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2`` and ``1/G* = (2 - nu1)/G1 + (2 - nu2)/G2`` with
  ``G = E / (2 (1 + nu))``; a rigid body has ``youngs_modulus = inf``.

Viscous damping is derived from the restitution coefficient consistently with each law:

* linear spring-dashpot: ``F = kn d + 2 xi sqrt(m* kn) d'`` with ``xi = -ln e / sqrt(pi^2 + ln^2 e)``, exact for
  the linear law (the contact ends when the overlap returns to zero);
* Hertz: ``F = kh d^1.5 + alpha sqrt(m* kh) d^0.25 d'``. In the scaled variables this is
  ``x'' = -x^1.5 - alpha x^0.25 x'`` whatever the impact velocity, so the restitution is velocity independent and
  ``alpha(e)`` is found once by integrating that ODE and inverting ``e(alpha)`` (Chung & Ooi test 3 then returns
  the input restitution).
"""
import functools
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from morpho.validate import check_real

from . import laws

logger = logging.getLogger(__name__)

__all__ = ["Material", "linear_damping_ratio", "hertz_damping_coefficient", "hertz_restitution",
           "pair_tables", "pair_linear", "pair_hertz", "PAIR_RULES"]


def _num(value, name, allow_inf=False, allow_none=False, lo=None, hi=None, lo_open=True):
    return check_real(value, name, lo=lo, hi=hi, lo_open=lo_open, allow_inf=allow_inf, allow_none=allow_none)


def _check_param(p, value):
    """``value`` of the registered :class:`dem.laws.MaterialParam` ``p``, validated."""
    return check_real(value, p.name, lo=p.lo, hi=p.hi, lo_open=p.lo_open, hi_open=p.hi_open,
                      allow_inf=p.allow_inf, allow_none=p.allow_none)


# the Material fields of this module (the registered laws' own keywords are in Material.params)
_FIELDS = ("density", "youngs_modulus", "poisson_ratio", "friction", "restitution", "kn", "kt", "name",
           "rolling_friction")


@dataclass(frozen=True, init=False)
class Material:
    """A body material (SI units).

    Parameters
    ----------
    density : float
        kg/m^3 (> 0). Walls ignore it.
    youngs_modulus : float, optional
        Pa; required by the Hertz-Mindlin law. ``inf`` is a rigid body.
    poisson_ratio : float
        In [0, 0.5).
    friction : float
        Coulomb coefficient (>= 0).
    restitution : float
        Normal restitution coefficient in [0, 1] (1 = no viscous damping).
    kn, kt : float, optional
        Normal / tangential stiffness (N/m) of the linear law; ``kn`` is required by that law, ``kt`` defaults to
        ``kn 2 (1 - nu) / (2 - nu)``. ``inf`` is a rigid body.
    name : str
        Label used in scenes and logs.
    rolling_friction : float
        Coefficient of rolling resistance mu_r (>= 0, dimensionless): the elastic-plastic spring rolling model
        "epsd2" (Ai et al. 2011; :data:`dem.laws.ROLLING_LAWS`) limits the rolling torque of a contact to
        ``mu_r R* Fn``. A pair uses the smaller of its two values; 0 (default) is off, and when every pair is off
        nothing of the model is built (no per-contact rolling history, no rolling code in the step).
    **law_params
        The keywords the registered contact laws introduce (:func:`dem.laws.material_params`: name, default,
        range), e.g. the bond strengths of a bonded-contact law; each is an attribute of the material.
    params : tuple, optional
        ``(name, value)`` pairs of those keywords (what :attr:`params` holds; ``dataclasses.replace`` passes it).
    """

    density: float = 2650.0
    youngs_modulus: float = None
    poisson_ratio: float = 0.25
    friction: float = 0.0
    restitution: float = 1.0
    kn: float = None
    kt: float = None
    name: str = field(default="", compare=True)
    rolling_friction: float = 0.0
    #: ((name, value), ...) of every keyword of :func:`dem.laws.material_params`, in registry order
    params: tuple = ()

    def __init__(self, density=2650.0, youngs_modulus=None, poisson_ratio=0.25, friction=0.0, restitution=1.0,
                 kn=None, kt=None, name="", rolling_friction=0.0, params=(), **law_params):
        known = laws.material_params()
        given = dict(params.items() if isinstance(params, dict) else params)
        given.update(law_params)
        extra = set(given) - set(known)
        if extra:
            raise TypeError(f"Material() got unexpected keyword argument(s) {sorted(extra)} (the registered laws' "
                            f"material keywords are {sorted(known)})")
        set_ = object.__setattr__
        set_(self, "density", _num(density, "density", lo=0.0))
        set_(self, "youngs_modulus", _num(youngs_modulus, "youngs_modulus", allow_inf=True, allow_none=True, lo=0.0))
        set_(self, "poisson_ratio", _num(poisson_ratio, "poisson_ratio", lo=0.0, lo_open=False, hi=0.4999999))
        set_(self, "friction", _num(friction, "friction", lo=0.0, lo_open=False))
        set_(self, "restitution", _num(restitution, "restitution", lo=0.0, lo_open=False, hi=1.0))
        set_(self, "kn", _num(kn, "kn", allow_inf=True, allow_none=True, lo=0.0))
        set_(self, "kt", _num(kt, "kt", allow_inf=True, allow_none=True, lo=0.0, lo_open=False))
        set_(self, "name", name)
        set_(self, "rolling_friction", _num(rolling_friction, "rolling_friction", lo=0.0, lo_open=False))
        set_(self, "params", tuple((k, _check_param(p, given.get(k, p.default))) for k, p in known.items()))
        if not isinstance(self.name, str):
            raise TypeError("name must be a string")

    def __getattr__(self, key):
        # the registered laws' keywords (only called when normal lookup fails)
        if not key.startswith("_") and key != "params":
            for k, v in self.__dict__.get("params", ()):
                if k == key:
                    return v
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {key!r}")

    @classmethod
    def rigid(cls, friction=0.0, restitution=1.0, name="rigid", rolling_friction=0.0, **law_params):
        """An infinitely stiff material (walls): the partner's stiffness alone sets the contact (the registered
        laws' keywords take their declared ``rigid`` value, else their default, unless given)."""
        kw = {k: p.rigid for k, p in laws.material_params().items() if p.rigid is not None}
        kw.update(law_params)
        return cls(density=1.0, youngs_modulus=math.inf, poisson_ratio=0.0, friction=friction,
                   restitution=restitution, kn=math.inf, kt=math.inf, name=name, rolling_friction=rolling_friction,
                   **kw)

    @property
    def shear_modulus(self):
        """float or None: ``E / (2 (1 + nu))``."""
        if self.youngs_modulus is None:
            return None
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def tangential_stiffness(self):
        """float or None: ``kt``, or ``kn 2 (1 - nu)/(2 - nu)`` when ``kt`` is not given."""
        if self.kt is not None:
            return self.kt
        if self.kn is None:
            return None
        return self.kn * 2.0 * (1.0 - self.poisson_ratio) / (2.0 - self.poisson_ratio)

    def to_dict(self):
        """JSON-friendly dict (``inf`` written as the string "inf"); the registered laws' keywords are written
        when they differ from their default (files stay readable by builds without those laws)."""
        out = {}
        for k in _FIELDS:
            v = getattr(self, k)
            if k == "rolling_friction" and v == 0.0:
                continue    # (the default; files without it stay readable by builds before rolling resistance)
            out[k] = "inf" if isinstance(v, float) and math.isinf(v) else v
        known = laws.material_params()
        for k, v in self.params:
            if v != known[k].default:
                out[k] = "inf" if isinstance(v, float) and math.isinf(v) else v
        return out

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict` (also accepts TOML tables); missing keys take their defaults."""
        if not isinstance(d, dict):
            raise TypeError("a material must be a table/dict")
        known = set(_FIELDS) | set(laws.material_params())
        extra = set(d) - known - {"rigid"}
        if extra:
            raise ValueError(f"unknown material keys: {sorted(extra)}")
        kw = {k: (math.inf if v == "inf" else v) for k, v in d.items() if k in known}
        if d.get("rigid"):
            kw.setdefault("name", "rigid")
            return cls.rigid(**{k: v for k, v in kw.items() if k not in _FIELDS or k in (
                "friction", "restitution", "name", "rolling_friction")})
        return cls(**kw)


def linear_damping_ratio(e):
    """Damping ratio ``xi`` of the linear spring-dashpot giving restitution ``e`` (``e = 0``: critical, 1)."""
    e = _num(e, "restitution", lo=0.0, lo_open=False, hi=1.0)
    if e == 0.0:
        return 1.0
    le = math.log(e)
    return -le / math.sqrt(math.pi ** 2 + le * le)


def hertz_restitution(alpha):
    """Restitution of ``x'' = -x^1.5 - alpha x^0.25 x'``, ``x(0) = 0``, ``x'(0) = 1`` (contact ends at x = 0).

    Returns 0 when the contact does not end within 200 scaled times (the body stays in contact).
    """
    from scipy.integrate import solve_ivp

    alpha = float(alpha)
    if alpha == 0.0:
        return 1.0

    def rhs(t, y):
        x = max(y[0], 0.0)
        return [y[1], -x ** 1.5 - alpha * x ** 0.25 * y[1]]

    def out(t, y):
        return y[0]
    out.terminal = True
    out.direction = -1
    sol = solve_ivp(rhs, (0.0, 200.0), [0.0, 1.0], events=out, rtol=1e-11, atol=1e-13, max_step=0.05,
                    first_step=1e-6)
    if sol.t_events[0].size == 0 or sol.t_events[0][0] <= 0.0:
        return 0.0
    return float(-sol.y_events[0][0][1])


@functools.lru_cache(maxsize=256)
def hertz_damping_coefficient(e):
    """``alpha`` of the Hertz dashpot giving restitution ``e`` (inverse of :func:`hertz_restitution`).

    ``e = 0`` returns the smallest ``alpha`` for which the body does not leave the contact.
    """
    from scipy.optimize import brentq

    e = _num(e, "restitution", lo=0.0, lo_open=False, hi=1.0)
    if e == 1.0:
        return 0.0
    hi = 1.0
    while hertz_restitution(hi) > max(e, 1e-6) and hi < 1e4:
        hi *= 2.0
    if e == 0.0:
        lo = hi / 2.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if hertz_restitution(mid) > 0.0:
                lo = mid
            else:
                hi = mid
        return hi
    return float(brentq(lambda a: hertz_restitution(a) - e, 0.0, hi, xtol=1e-12, rtol=1e-12))


def _pair_mean(a, b):
    if math.isinf(a) and math.isinf(b):
        return math.inf
    if math.isinf(a):
        return 2.0 * b
    if math.isinf(b):
        return 2.0 * a
    return 2.0 * a * b / (a + b)


#: the pair rules of :data:`dem.laws.PAIR_RULES` (but ``law``): the pair value from the two materials' values
PAIR_RULES = {"min": min, "max": max, "mean": lambda a, b: 0.5 * (a + b), "harmonic": _pair_mean}


def _needs(law, key, ma, mb):
    for m in (ma, mb):
        if getattr(m, key) is None:
            raise ValueError(f"the {law.label or law.name} needs {key} for material {m.name or m!r}")


def pair_linear(ma, mb, e):
    """Pair parameters of the linear law (:data:`dem.laws.NORMAL_LAWS` ``"linear"``): ``kn``, ``kt`` (harmonic
    means; a rigid-rigid pair 0: walls never touch) and ``damp = 2 xi(e)``."""
    _needs(laws.NORMAL_LAWS["linear"], "kn", ma, mb)
    kn = _pair_mean(ma.kn, mb.kn)
    kt = _pair_mean(ma.tangential_stiffness, mb.tangential_stiffness)
    if math.isinf(kn):
        kn = 0.0  # rigid-rigid pairs never touch (walls)
        kt = 0.0
    return {"kn": kn, "kt": kt, "damp": 2.0 * linear_damping_ratio(e)}


def pair_hertz(ma, mb, e):
    """Pair parameters of the Hertz-Mindlin law: ``estar``, ``gstar`` and ``damp = alpha(e)``."""
    _needs(laws.NORMAL_LAWS["hertz_mindlin"], "youngs_modulus", ma, mb)
    inv_e = (1 - ma.poisson_ratio ** 2) / ma.youngs_modulus + (1 - mb.poisson_ratio ** 2) / mb.youngs_modulus
    inv_g = (2 - ma.poisson_ratio) / ma.shear_modulus + (2 - mb.poisson_ratio) / mb.shear_modulus
    return {"estar": 1.0 / inv_e if inv_e > 0 else 0.0, "gstar": 1.0 / inv_g if inv_g > 0 else 0.0,
            "damp": hertz_damping_coefficient(e)}


def pair_tables(materials, model):
    """Combined pair parameters of all material pairs.

    Parameters
    ----------
    materials : sequence of Material
    model : str
        The normal law (a name of :data:`dem.laws.NORMAL_LAWS`): its parameters are computed, those of the other
        normal laws stay 0; the parameters of the tangential and of every other kind of model (rolling, ...) are
        always computed.

    Returns
    -------
    dict of (M, M) float arrays
        ``restitution`` and every field of :data:`dem.laws.PAIR_PARAMS`: ``kn``, ``kt`` (linear law), ``mu``,
        ``damp`` (``2 xi`` for the linear law, ``alpha`` for Hertz), ``estar``, ``gstar`` (Hertz), ``mu_roll``
        (rolling resistance, the smaller of the two materials' ``rolling_friction``), then the fields of the
        other registered laws, each by its pair rule.
    """
    law = laws.normal_law(model)
    active = [law] + [l for l in laws.all_laws() if l.kind != "normal"]
    pair_fn = [laws.hook(l.pair) for l in active]
    rules = [(p.name, p.material, PAIR_RULES[p.rule]) for l in active for p in l.pair_params if p.rule != "law"]
    M = len(materials)
    t = {k: np.zeros((M, M)) for k in laws.PAIR_PARAMS + ("restitution",)}
    for a, ma in enumerate(materials):
        for b, mb in enumerate(materials):
            e = min(ma.restitution, mb.restitution)
            t["restitution"][a, b] = e
            for key, mat_key, rule in rules:
                t[key][a, b] = rule(getattr(ma, mat_key), getattr(mb, mat_key))
            for fn in pair_fn:
                if fn is not None:
                    for key, v in fn(ma, mb, e).items():
                        t[key][a, b] = v
    return t
