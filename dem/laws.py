"""Registry of the compiled contact laws and of the per-contact fields of the engine.

A contact force is composed like LIGGGHTS' ``contact_models.h``: a **normal** model (elastic and viscous normal
force, and the tangential stiffness it implies), the Coulomb **tangential** spring shared by all normal models, and
an optional **rolling** resistance model. Each model is one compiled unit, a ``dem/_<name>.pxd`` of inline functions
with the signature of its kind declared in ``dem/_law.pxd`` (and in :data:`LAW_KINDS`):

* normal: ``void f(const PairParams* p, const ContactKin* c, NormalOut* o)``;
* rolling: ``void f(const PairParams* p, const ContactKin* c, const NormalOut* no, double* hist, LawOut* o)``
  (``no`` = the normal model's output, ``hist`` = the model's per-contact history slot).

This module is the single place that lists them. A :class:`Law` entry declares everything about its model:

* its compiled id, unit and function (the generated dispatch ``dem/_laws.pxi`` calls it);
* the pair parameters it reads (``params``) and those it introduces (``pair_params``: :class:`PairParam`, each with
  its **pair rule** -- how the value of a material pair is combined from the two materials' values -- appended to
  the ``PairParams`` struct of ``dem/_law_params.pxd`` and to :func:`dem.materials.pair_tables`);
* the :class:`dem.Material` keywords it introduces (``material``: :class:`MaterialParam`, with default and
  validation range; ``dem.Material(...)`` accepts them, checks them and keeps them in ``to_dict`` / checkpoints)
  or reads (their names);
* a per-law pair function (``pair``) for parameters no simple rule gives (the linear stiffnesses, the Hertz
  moduli, the dashpot from the restitution);
* its critical-step rule (``critical_step``, used by :meth:`dem.Simulation.critical_time_step`) and its NumPy
  reference (``reference``, used by :func:`dem._reference.contact_law` and the tests), both named
  ``"module:function"`` so that this module stays pure data;
* its per-contact history fields (``history``: :class:`Field`).

:data:`CONTACT_FIELDS` is the single declaration of the per-contact arrays. ``scripts/gen_engine.py`` generates from
both the parameter struct (``dem/_law_params.pxd``), the law dispatch (``dem/_laws.pxi``) and every piece of code
that grows, carries across list rebuilds, frees, exports and checkpoints the contact fields
(``dem/_contact_fields.pxi``). Adding a law is one new ``.pxd`` plus one entry here (then
``python scripts/gen_engine.py``).

Pure data: importing it loads nothing compiled (the hooks are resolved by :func:`hook` when used).
"""
import importlib
from dataclasses import dataclass, field

__all__ = ["Field", "Law", "LawKind", "PairParam", "MaterialParam", "NORMAL_LAWS", "ROLLING_LAWS", "BOND_LAWS",
           "TANGENTIAL", "LAW_KINDS", "PAIR_PARAMS", "PAIR_RULES", "CONTACT_FIELDS", "all_fields", "all_laws",
           "material_params", "pair_param", "law_id", "rolling_id", "normal_law", "hook"]


@dataclass(frozen=True)
class Field:
    """One per-contact array.

    Parameters
    ----------
    name : str
        C name (``Contacts.<name>``).
    ctype : {"int", "double"}
    width : int
        Values per contact (1 or 3).
    role : {"key", "history", "flag", "output", "proof", "scratch", "rebuild_scratch"}
        ``key``: the (i, j, kind) of the candidate; ``history``: carried across list rebuilds for persisting pairs
        and reset to ``reset`` for new ones; ``flag``: the active flag (reset at rebuild); ``output``: results of
        the last evaluation, exported only for active contacts (0 otherwise); ``proof``: reuse bounds, reset at
        every rebuild, carried by checkpoints; ``rebuild_scratch``: per-evaluation bookkeeping reset at rebuild and
        import; ``scratch``: per-evaluation values, zeroed at import.
    reset : float
        Value of a fresh slot.
    export : str or None
        Key in :meth:`dem.Simulation.contacts` / checkpoints (None: not exported).
    when : str or None
        Allocated only when this model is active (``"<kind>:<name>"``, e.g. ``"rolling:epsd2"``); None: always.
    clear : bool
        ``history`` fields: reset when the pair stops touching (the spring fields); False keeps the value while
        the pair stays in the candidate list (e.g. the state of a bond, which holds apart pairs together).
    """

    name: str
    ctype: str
    width: int
    role: str
    reset: float = 0.0
    export: str = None
    when: str = None
    doc: str = ""
    clear: bool = True


@dataclass(frozen=True)
class MaterialParam:
    """A :class:`dem.Material` keyword introduced by a law (validated with :func:`morpho.validate.check_real`).

    Parameters
    ----------
    name : str
        Keyword of ``dem.Material(...)`` and attribute of the material.
    default : float or None
        Value when the keyword is not given (also for files written before the law existed); ``to_dict`` leaves
        the key out at its default.
    lo, hi : float, optional
        Validation bounds; ``lo_open`` / ``hi_open`` exclude them.
    allow_inf, allow_none : bool
        Whether ``inf`` (rigid / unbreakable) and None (not set) are accepted.
    rigid : float, optional
        Value of :meth:`dem.Material.rigid` (walls); None: the default.
    """

    name: str
    default: float = 0.0
    lo: float = None
    hi: float = None
    lo_open: bool = False
    hi_open: bool = False
    allow_inf: bool = False
    allow_none: bool = False
    rigid: float = None
    doc: str = ""


#: pair rules a :class:`PairParam` may name (``dem.materials.PAIR_RULES`` implements them): ``min`` / ``max`` of
#: the two values, ``mean`` the arithmetic mean, ``harmonic`` the series combination ``2 a b / (a + b)`` (an ``inf``
#: partner gives ``2 a``, two give ``inf``), ``law`` computed by the law's ``pair`` function
PAIR_RULES = ("min", "max", "mean", "harmonic", "law")


@dataclass(frozen=True)
class PairParam:
    """A field of the compiled ``PairParams`` struct (one struct per material pair).

    Parameters
    ----------
    name : str
        C field name (``p.<name>`` in the law's ``.pxd``) and key of :func:`dem.materials.pair_tables`.
    material : str or None
        The :class:`dem.Material` keyword whose two values the rule combines (None with ``rule="law"``).
    rule : str
        One of :data:`PAIR_RULES`.
    """

    name: str
    material: str = None
    rule: str = "min"
    doc: str = ""


@dataclass(frozen=True)
class Law:
    """A compiled contact model: ``pxd`` (module ``dem.<pxd>``) defines ``function`` with the signature of its
    ``kind`` (see the module docstring); ``params`` are :data:`PAIR_PARAMS` entries it reads; ``pair_params`` the
    ones it introduces (:class:`PairParam`); ``material`` the :class:`dem.Material` keywords it introduces
    (:class:`MaterialParam`) or reads (str); ``pair`` (``"module:function"``, ``f(ma, mb, restitution) -> dict``)
    computes its ``rule="law"`` pair parameters; ``critical_step`` (``"module:function"``, ``f(ctx) -> dict or
    None``, normal laws: see :mod:`dem._critical`) estimates the critical time step; ``reference``
    (``"module:function"``) is its NumPy reference; ``history`` its own per-contact fields; ``needs_curvature``: it
    uses the contact's frozen equivalent curvature radius R*; ``label``: its name in error messages;
    ``keeps_separated``: the law acts between grains that are apart (a bond): its pairs stay in the contact list
    across rebuilds whatever their distance while the first value of its history slot is not 0, and are evaluated
    (geometry, then this law alone while apart) while it is 1 (give its history ``clear=False``)."""

    name: str
    kind: str
    id: int
    pxd: str
    function: str
    params: tuple = ()
    history: tuple = field(default_factory=tuple)
    needs_curvature: bool = False
    doc: str = ""
    pair_params: tuple = ()
    material: tuple = ()
    pair: str = None
    critical_step: str = None
    reference: str = None
    label: str = ""
    keeps_separated: bool = False


@dataclass(frozen=True)
class LawKind:
    """A kind of compiled model with a generated dispatch ``<dispatch>(int <id_arg>, <signature>)`` calling
    ``function(<call>)`` of the law whose id matches (C enum ``<prefix>_<NAME>``); ``off``: the enum name of id
    0 (the kind is off), None when id 0 is a law; ``fallback``: C lines of the unreachable ``else``; ``ids``: the
    name of the generated Python dict name -> id; ``contacts_member``: the ``Contacts`` member holding the active
    model's id (its laws' history fields may then be allocated only while it is active, ``Field.when =
    "<kind>:<law>"``; ``<kind>_history(c, model, k)`` returns the active model's history slot)."""

    name: str
    prefix: str
    dispatch: str
    id_arg: str
    signature: str
    call: str
    ids: str
    off: str = None
    fallback: tuple = ()
    contacts_member: str = None


NORMAL_LAWS = {
    "linear": Law("linear", "normal", 0, "_law_linear", "normal_linear", ("kn", "kt", "damp"),
                  doc="linear spring-dashpot: Fn = kn d - 2 xi sqrt(m kn) vn, kt constant",
                  label="linear contact law",
                  pair_params=(PairParam("kn", None, "law", "normal stiffness (harmonic mean; rigid-rigid: 0)"),
                               PairParam("kt", None, "law", "tangential stiffness (harmonic mean)"),
                               PairParam("damp", None, "law", "dashpot: 2 xi (linear), alpha (Hertz), from the "
                                                               "smaller restitution")),
                  material=("kn", "kt", "poisson_ratio", "restitution"),
                  pair="dem.materials:pair_linear", critical_step="dem._critical:critical_linear",
                  reference="dem._reference:normal_linear"),
    "hertz_mindlin": Law("hertz_mindlin", "normal", 1, "_law_hertz", "normal_hertz", ("estar", "gstar", "damp"),
                         needs_curvature=True,
                         doc="Hertz: Fn = kh d^1.5 - alpha sqrt(m kh) d^0.25 vn, kh = 4/3 E* sqrt(R*); "
                             "Mindlin kt = 8 G* sqrt(R* d)",
                         label="Hertz-Mindlin law",
                         pair_params=(PairParam("estar", None, "law", "E*"), PairParam("gstar", None, "law", "G*")),
                         material=("youngs_modulus", "poisson_ratio", "restitution"),
                         pair="dem.materials:pair_hertz", critical_step="dem._critical:critical_hertz",
                         reference="dem._reference:normal_hertz"),
}

#: the tangential model shared by every normal law (dem/_law_coulomb.pxd; called directly by dem/_pair.pxi)
TANGENTIAL = Law("coulomb", "tangential", 0, "_law_coulomb", "coulomb_spring", ("mu",),
                 doc="incremental spring carried in the rotating contact frame, capped at mu max(Fn, 0)",
                 pair_params=(PairParam("mu", "friction", "min", "Coulomb coefficient (the smaller)"),),
                 material=("friction",))

ROLLING_LAWS = {
    "epsd2": Law("epsd2", "rolling", 1, "_roll_epsd2", "rolling_epsd2", ("mu_roll",),
                 history=(Field("roll_spring", "double", 3, "history", 0.0, "rolling_spring", "rolling:epsd2",
                                "elastic-plastic rolling spring torque on i (N m)"),),
                 needs_curvature=True,
                 doc="elastic-plastic spring rolling resistance (EPSD2; Ai et al. 2011, Iwashita & Oda 1998): "
                     "kr = kt R*^2, |Mr| <= mu_r R* Fn, no rolling dashpot",
                 pair_params=(PairParam("mu_roll", "rolling_friction", "min",
                                        "coefficient of rolling resistance (the smaller)"),),
                 material=("rolling_friction",), reference="dem._reference:rolling_epsd2"),
    "cdt": Law("cdt", "rolling", 2, "_roll_cdt", "rolling_cdt", ("mu_roll",), needs_curvature=True,
               doc="constant directional torque (Ai et al. 2011 model A): Mr = -mu_r R* Fn w_r/|w_r|, capped at "
                   "I_r |w_r| / dt (I_r = 0.04 m* R*^2) so that it cannot reverse w_r within one step; no history",
               material=("rolling_friction",), reference="dem._reference:rolling_cdt"),
}

BOND_LAWS = {
    "parallel": Law("parallel", "bond", 1, "_law_bond_pc", "bond_parallel", ("bond_sigma_c", "bond_tau_c"),
                    label="parallel bond", keeps_separated=True,
                    doc="parallel bond (Potyondy & Cundall 2004): Fn, Fs, M from the relative motion at the contact "
                        "point; breaks for good at -Fn/A + |Ms| R/I > sigma_c or |Fs|/A + |Mn| R/J > tau_c",
                    history=(Field("bnd", "double", 11, "history", 0.0, "bond", "bond:parallel",
                                   "state (0 none, 1 intact, 2 broken), Fn (compression > 0), Fs (3), M (3) on the "
                                   "partner, radius, kn, ks per area", clear=False),),
                    pair_params=(PairParam("bond_sigma_c", None, "law", "tensile strength (the smaller; 0: none)"),
                                 PairParam("bond_tau_c", None, "law", "shear strength (the smaller; 0: none)")),
                    material=(MaterialParam("bond_strength_normal", None, lo=0.0, lo_open=True, allow_inf=True,
                                            allow_none=True, doc="tensile strength sigma_c of a bond (Pa)"),
                              MaterialParam("bond_strength_shear", None, lo=0.0, lo_open=True, allow_inf=True,
                                            allow_none=True, doc="shear strength tau_c of a bond (Pa)"),
                              MaterialParam("bond_radius_ratio", 1.0, lo=0.0, lo_open=True,
                                            doc="bond radius / the smaller grain radius (lambda)"),
                              MaterialParam("bond_normal_stiffness", None, lo=0.0, lo_open=True, allow_none=True,
                                            doc="normal stiffness per area (Pa/m); None: from the contact law"),
                              MaterialParam("bond_shear_stiffness", None, lo=0.0, lo_open=True, allow_none=True,
                                            doc="shear stiffness per area (Pa/m); None: from the contact law")),
                    pair="dem.bonds:pair_bond", reference="dem.bonds:bond_parallel"),
}

#: the kinds with a generated dispatch (dem/_laws.pxi): name -> (LawKind, its table of laws)
LAW_KINDS = {
    "normal": (LawKind("normal", "LAW", "normal_dispatch", "law",
                       "const PairParams* p, const ContactKin* c, NormalOut* o", "p, c, o", "NORMAL_IDS",
                       fallback=("# (unreachable: the engine refuses unknown ids)", "o.fel = 0.0", "o.fd = 0.0",
                                 "o.kt = 0.0", "o.e_el = 0.0")), NORMAL_LAWS),
    "rolling": (LawKind("rolling", "ROLL", "rolling_dispatch", "model",
                        "const PairParams* p, const ContactKin* c, const NormalOut* no, double* hist, LawOut* o",
                        "p, c, no, hist, o", "ROLLING_IDS", off="ROLL_NONE", contacts_member="roll"),
                ROLLING_LAWS),
    "bond": (LawKind("bond", "BOND", "bond_dispatch", "model",
                     "const PairParams* p, const ContactKin* c, double* hist, LawOut* o", "p, c, hist, o",
                     "BOND_IDS", off="BOND_NONE", contacts_member="bond"), BOND_LAWS),
}

# the historical layout of the PairParams struct (kept so that the struct does not move); the fields a new law
# introduces are appended after it in registry order (see _pair_params)
_LAYOUT = ("kn", "kt", "mu", "damp", "estar", "gstar", "mu_roll")


def all_laws():
    """Every registered law: the normal laws, the tangential model, then the other kinds' laws in order."""
    out = list(NORMAL_LAWS.values()) + [TANGENTIAL]
    for kind, (_, table) in LAW_KINDS.items():
        if kind != "normal":
            out.extend(table.values())
    return tuple(out)


def _pair_params():
    decl = {}
    for law in all_laws():
        for p in law.pair_params:
            if p.name in decl:
                raise ValueError(f"pair parameter {p.name!r} is declared twice")
            if p.rule not in PAIR_RULES:
                raise ValueError(f"pair parameter {p.name!r}: rule must be one of {PAIR_RULES}, got {p.rule!r}")
            decl[p.name] = p
    order = [n for n in _LAYOUT if n in decl] + [n for n in decl if n not in _LAYOUT]
    return tuple(order), decl


#: pair parameters (one struct per material pair, ``PairParams`` in ``dem/_law_params.pxd``), in struct order;
#: values from :func:`dem.materials.pair_tables`
PAIR_PARAMS, _PAIR_DECL = _pair_params()


def pair_param(name):
    """The :class:`PairParam` declaration of pair parameter ``name``."""
    return _PAIR_DECL[name]


def material_params():
    """dict name -> :class:`MaterialParam` of the :class:`dem.Material` keywords the laws introduce (in registry
    order; :class:`dem.Material`'s own fields are not in it)."""
    out = {}
    for law in all_laws():
        for m in law.material:
            if isinstance(m, MaterialParam):
                if m.name in out and out[m.name] != m:
                    raise ValueError(f"material parameter {m.name!r} is declared twice, differently")
                out[m.name] = m
    return out


def hook(ref):
    """The function a ``"module:function"`` reference of a :class:`Law` names (None for None)."""
    if ref is None:
        return None
    mod, _, fn = ref.partition(":")
    return getattr(importlib.import_module(mod), fn)


#: the engine's own per-contact fields, in storage order (law history fields are appended by :func:`all_fields`)
CONTACT_FIELDS = (
    Field("ci", "int", 1, "key", 0, "i", doc="particle index"),
    Field("cj", "int", 1, "key", 0, "j", doc="partner: particle or wall index"),
    Field("ck", "int", 1, "key", 0, "kind", doc="0 particle pair, 1 plane, 2 facet"),
    Field("cim", "int", 3, "key", 0, "image",
          doc="periodic image of the partner (dem/_cell.pxi): it sits at x_j + h @ image (0 without a cell)"),
    Field("hc", "int", 1, "history", 0, "have_cache", doc="1 when ncache holds a direction"),
    Field("stg", "int", 1, "history", 0, "stage", doc="outcome of the last evaluation (ST_*)"),
    Field("rst", "double", 1, "history", 0.0, "curvature_radius",
          doc="equivalent curvature radius R* frozen at first touch (0: not touching)"),
    Field("ft", "double", 3, "history", 0.0, "tangential_spring", doc="tangential spring force on the partner"),
    Field("ncache", "double", 3, "history", 0.0, "normal_cache", doc="warm-start / separating direction"),
    Field("nrt", "double", 3, "history", 0.0, "normal_rate",
          doc="change of the contact normal per evaluation, from the last two LM solutions (warm-start predictor)"),
    Field("nag", "int", 1, "history", 0, "normal_age",
          doc="evaluations since the last LM solution (0: no reference, the predictor is off)"),
    Field("act", "int", 1, "flag", 0, "active", doc="1 when in contact at the last evaluation"),
    Field("ov", "double", 1, "output", 0.0, "overlap"),
    Field("fnm", "double", 1, "output", 0.0, "normal_force", doc="signed normal force"),
    Field("eel", "double", 1, "output", 0.0, "elastic_energy"),
    Field("cf", "double", 3, "output", 0.0, "force", doc="force exerted by i on its partner"),
    Field("cp", "double", 3, "output", 0.0, "point"),
    Field("cn", "double", 3, "output", 0.0, "normal", doc="unit normal from i to the partner"),
    Field("gsk", "double", 1, "proof", -1.0, "gap_bound", doc="skip while mv[i] + mv[j] < gsk"),
    Field("cth", "double", 1, "proof", -1.0, "cert_bound", doc="certified while mv[i] + mv[j] < cth"),
    Field("dlast", "double", 1, "proof", 0.0, "eval_mark", doc="mv[i] + mv[j] at the last evaluation"),
    Field("dgl", "double", 1, "proof", -1.0, "search_mark", doc="mv[i] + mv[j] at the last seed search"),
    Field("wfl", "int", 1, "rebuild_scratch", 0, None, doc="what the last evaluation reused (bit flags)"),
    Field("nsc", "int", 1, "rebuild_scratch", 0, "support_calls", doc="narrow-phase support calls"),
    Field("cdis", "double", 1, "scratch", 0.0, None, doc="energy dissipated at the last evaluation"),
    Field("ta", "double", 3, "scratch", 0.0, None, doc="torque on i"),
    Field("tb", "double", 3, "scratch", 0.0, None, doc="torque on the partner"),
)


def all_fields():
    """Every per-contact field: :data:`CONTACT_FIELDS` then the history fields of the registered laws."""
    out = list(CONTACT_FIELDS)
    for law in all_laws():
        out.extend(law.history)
    names = [f.name for f in out]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate contact field names: {names}")
    return tuple(out)


def normal_law(name):
    """The :class:`Law` of normal model ``name`` (ValueError naming the registered ones otherwise)."""
    try:
        return NORMAL_LAWS[name]
    except (KeyError, TypeError):
        raise ValueError(f"contact_model must be one of {', '.join(map(repr, NORMAL_LAWS))}, got {name!r}") from None


def law_id(name):
    """Compiled id of normal model ``name``."""
    return normal_law(name).id


def rolling_id(name):
    """Compiled id of rolling model ``name`` (None or "none": 0, off)."""
    if name is None or name == "none":
        return 0
    try:
        return ROLLING_LAWS[name].id
    except KeyError:
        raise ValueError(f"rolling_model must be one of {sorted(ROLLING_LAWS)} or None, got {name!r}") from None
