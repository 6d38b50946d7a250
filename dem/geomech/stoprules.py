"""Stop rules of the element-test stages, each fed the stage's logged rows in order: :class:`StopRule` (the
consolidation's criterion, creep stop and plateau rule of :class:`dem.geomech.config.TriaxialConfig`),
:func:`replay_rule` (that rule fed the logged rows of a resumed run), :class:`RecordedRule` (a rule with the rows
it was fed kept, its checkpoint state), :class:`StageRule` (equilibrium of an oedometric stage) and
:func:`plateau` (the plateau rule they share)."""
import math
import os

import numpy as np

from .config import creep_window
from .logs import read_log

__all__ = ["StopRule", "replay_rule", "plateau", "StageRule", "RecordedRule"]


def plateau(steps, within, unbalanced, window):
    """The plateau rule at the last of the logged rows fed so far (True: it stops there).

    Parameters
    ----------
    steps : sequence of int
        Steps of the stage's logged rows, in order (the stage's first row first).
    within : sequence of bool
        Whether each row had its stresses within tolerance.
    unbalanced : sequence of float
        Unbalanced force ratio of each row.
    window : int or None
        W (steps); None: the rule is off.

    Returns
    -------
    bool
        At the last step s, at least 2 W steps into the stage: every row of (s - W, s] within tolerance and the
        smallest unbalanced force ratio of (s - W, s] not below the smallest of (s - 2 W, s - W].
    """
    step = steps[-1]
    if window is None or not within[-1] or step - steps[0] < 2 * window:
        return False
    st = np.asarray(steps)
    recent = st > step - window
    before = (st > step - 2 * window) & ~recent
    u = np.asarray(unbalanced, float)
    if not before.any() or not all(np.asarray(within)[recent]) or not np.all(np.isfinite(u[recent | before])):
        return False
    return bool(u[recent].min() >= u[before].min())


class StopRule:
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
        if plateau(self.steps, self.within, self.unb, c.plateau_window):
            self.reason = "plateau"
            return True
        return False

    __call__ = feed


def replay_rule(config, log_path, start, upto):
    """The stop rule fed the consolidation rows of ``log_path`` logged at steps ``start`` to ``upto`` (a resume).

    Returns the rule; when it stopped at one of them, ``reason`` is set and ``steps[-1]`` is that step (the rows
    after it are not fed)."""
    rule = StopRule(config)
    if not os.path.exists(log_path):
        return rule
    data = read_log(log_path)
    keep = (data["stage"] == "consolidation") & (data["step"] >= start) & (data["step"] <= upto)
    for i in np.flatnonzero(keep):
        row = {k: data[k][i] for k in data}
        if rule.feed(row, check=int(row["step"]) > start):
            break
    return rule


class StageRule:
    """Equilibrium rule of an oedometric stage, fed every logged (converted) row of the stage in order; its state
    is a JSON-exact record (:meth:`state`) kept in the checkpoints. ``reason``: "converged", "plateau" or None.

    Parameters
    ----------
    target : float
        The stage's vertical stress goal (Pa; rows carry ``sigma_v``).
    tol, unb_tol : float
        Relative stress tolerance and unbalanced force ratio of the criterion.
    window : int or None
        W of the plateau rule (:func:`plateau`).
    state : dict, optional
        :meth:`state` of a checkpoint.
    """

    def __init__(self, target, tol, unb_tol, window, state=None):
        self.target, self.tol, self.unb_tol, self.window = target, tol, unb_tol, window
        st = state or {}
        self.steps = list(st.get("steps", []))
        self.within = list(st.get("within", []))
        self.unb = list(st.get("unb", []))
        self.reason = st.get("reason")

    def state(self):
        """dict: the rule's record (JSON-exact)."""
        return {"steps": self.steps, "within": self.within, "unb": self.unb, "reason": self.reason}

    def feed(self, row, check=True):
        """Append ``row``; with ``check``, True when the rule stops at it (``reason`` set)."""
        ok = bool(abs(row["sigma_v"] / self.target - 1.0) <= self.tol)
        unb = float(row["unbalanced_force"])
        self.steps.append(int(row["step"]))
        self.within.append(ok)
        self.unb.append(unb)
        if not check:
            return False
        if ok and unb < self.unb_tol:
            self.reason = "converged"
            return True
        if plateau(self.steps, self.within, self.unb, self.window):
            self.reason = "plateau"
            return True
        return False


class RecordedRule:
    """:class:`StopRule` with the rows it was fed kept: its checkpoint state is those rows (JSON-exact), and a
    resume rebuilds the rule by feeding them again in order (whatever the rule's internal bookkeeping)."""

    def __init__(self, config, rows=()):
        self.rule = StopRule(config)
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
        return self.rule.status()

    def state(self):
        return {"rows": self.rows}
