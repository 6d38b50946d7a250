"""The live CSV logs of the element tests: :class:`StageLog` (one row per logged step, appended and flushed; a
resume truncates it to its checkpoint), :func:`read_stage_log`, the triaxial columns (:data:`LOG_COLUMNS`) and
their row of the current state (:func:`measure_row`)."""
import csv
import math
import os

import numpy as np

from morpho.atomic import atomic_open

from ..measure import measure

__all__ = ["LOG_COLUMNS", "STAGES", "StageLog", "read_log", "read_stage_log", "measure_row", "format_value",
           "STAGE_RANKS", "BONDED_LOG_COLUMNS", "log_columns"]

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

#: columns of the log of a cemented specimen (``TriaxialConfig.bonded``): :data:`LOG_COLUMNS` and the bonds
#: intact and broken (:func:`dem.measure.measure`; 0 before the shear, where the contacts are bonded)
BONDED_LOG_COLUMNS = LOG_COLUMNS + ("bonds_intact", "bonds_broken")

STAGES = ("expansion", "consolidation", "consolidated", "shear", "done")


def log_columns(config):
    """The columns of a triaxial run's ``log.csv``: :data:`BONDED_LOG_COLUMNS` when ``config.bonded``, else
    :data:`LOG_COLUMNS`."""
    return BONDED_LOG_COLUMNS if getattr(config, "bonded", False) else LOG_COLUMNS


def measure_row(sim, boundary, config, ref):
    """One log row of the current state (dict over :data:`BONDED_LOG_COLUMNS` except ``stage``), from
    :func:`dem.measure.measure` (Love-Weber stress over the specimen volume, coordination with and without
    rattlers, void ratio from the exact grain volumes, unbalanced force, inertial number in shear) plus the wall
    stresses and the specimen lengths."""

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
            "lx": float(lengths[0]), "ly": float(lengths[1]), "lz": float(lengths[2]),
            "bonds_intact": int(m["bonds_intact"]), "bonds_broken": int(m["bonds_broken"])}


def format_value(v):
    if isinstance(v, str):
        return v
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    return repr(float(v))


#: rank of the triaxial log's stages, and of a checkpoint's stage (which rows at its own step it has written)
STAGE_RANKS = {"expansion": 0, "consolidation": 1, "consolidated": 1, "shear": 2, "done": 2}


class StageLog:
    """A live log (``log.csv``) whose first two columns are ``stage`` and ``step``: one row per logged step,
    appended and flushed; :meth:`truncate` cuts it back to a checkpoint on a resume.

    Parameters
    ----------
    path : str
    columns : sequence of str, optional
        The header (default the triaxial :data:`LOG_COLUMNS`).
    ranks : dict or callable, optional
        Rank of each stage name (``ranks[stage]`` or ``ranks(stage)``; default :data:`STAGE_RANKS`): at the
        checkpoint's own step, the rows of stages ranked after the checkpoint's stage were written after it. A row
        whose stage has no rank is a damaged log.
    what : str
        Names the log in the errors (``"a triaxial log"``).
    default_rank : int
        Rank of a checkpoint stage that is not in ``ranks`` (or None).
    """

    def __init__(self, path, columns=LOG_COLUMNS, ranks=None, what="a triaxial log", default_rank=2):
        self.path = path
        self.columns = tuple(columns)
        self.ranks = STAGE_RANKS if ranks is None else ranks
        self.what = what
        self.default_rank = default_rank
        self.fh = None

    def rank(self, stage):
        """int or None: the rank of ``stage`` (None when it is not a stage of this log)."""
        if callable(self.ranks):
            return self.ranks(stage)
        return self.ranks.get(stage)

    def truncate(self, last_step, stage=None):
        """Keep the header and the rows with ``step <= last_step`` (complete lines only), except, at ``last_step``
        itself, rows of a stage after the checkpoint's ``stage`` (written after it); rewrite atomically."""
        rank = self.rank(stage)
        rank = self.default_rank if rank is None else rank
        rows = []
        cols = self.columns
        if os.path.exists(self.path) and last_step >= 0:
            # (a damaged log is refused: its rows before the checkpoint cannot be recomputed)
            fix = "use force=True (--force) to start the run over"
            try:
                with open(self.path, encoding="utf-8", newline="") as fh:
                    text = fh.read()
            except UnicodeDecodeError as exc:
                raise ValueError(f"{self.path} is not {self.what} (not UTF-8 text: {exc}); {fix}") from None
            lines = text.split("\n")
            if lines[0].split(",") != list(cols):
                raise ValueError(f"{self.path} is not {self.what} (its header is not the {len(cols)} "
                                 f"columns {','.join(cols[:3])},...); {fix}")
            for i, line in enumerate(lines[1:-1]):   # the last piece has no newline: incomplete (a kill) or empty
                parts = line.split(",")
                r = self.rank(parts[0]) if len(parts) == len(cols) else None
                if r is None or not parts[1].lstrip("-").isdigit():
                    raise ValueError(f"{self.path} line {i + 2} is not a row of the log; {fix}")
                step = int(parts[1])
                if step < last_step or (step == last_step and r <= rank):
                    rows.append(line)
        with atomic_open(self.path, "w", newline="") as fh:
            fh.write(",".join(cols) + "\n")
            for line in rows:
                fh.write(line + "\n")

    def append(self, row):
        """Write ``row`` (a dict over the columns) and flush."""
        if self.fh is None:
            self.fh = open(self.path, "a", encoding="utf-8", newline="")
        self.fh.write(",".join(format_value(row[k]) for k in self.columns) + "\n")
        self.fh.flush()

    def close(self):
        if self.fh is not None:
            self.fh.close()
            self.fh = None


def read_log(path):
    """``log.csv`` of a triaxial run as a dict of arrays (``stage`` as an array of str, the rest float; ``step``
    int): the :data:`LOG_COLUMNS`, and the bond counts of a cemented specimen (:data:`BONDED_LOG_COLUMNS`)."""
    columns = LOG_COLUMNS
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            if fh.readline().rstrip("\r\n").split(",") == list(BONDED_LOG_COLUMNS):
                columns = BONDED_LOG_COLUMNS
    except UnicodeDecodeError:
        pass            # (refused by read_stage_log, naming the file)
    return read_stage_log(path, columns, "a triaxial log", STAGES)


def read_stage_log(path, columns, what, stages=None):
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
