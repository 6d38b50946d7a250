"""Step triggers for writers and updaters (the model of HOOMD-blue's ``hoomd.trigger``).

A :class:`Trigger` answers two questions about a step number:

* ``trigger(step, time)`` -- does it fire at this step?
* ``trigger.next_step(step, dt)`` -- the smallest step after ``step`` at which it *may* fire (``None``: never
  again). :meth:`dem.Simulation.run` advances the compiled engine in one piece up to the next such step of all
  its operations, so ``next_step`` never skips a firing; it may return a step at which the trigger then does not
  fire (a condition, a negation), which only costs a return to Python.

Concrete triggers: :class:`Periodic`, :class:`On`, :class:`After`, :class:`Before`, :class:`AtTimes`,
:class:`LogSpaced`, :class:`When` (a Python condition on the simulation), and the combinators :class:`And`,
:class:`Or`, :class:`Not` (also written ``a & b``, ``a | b``, ``~a``). :func:`as_trigger` turns an integer ``N``
into ``Periodic(N)``.

Time. The engine's time at step ``s`` is ``s * dt`` (one double product), so a time-based trigger
(:class:`AtTimes`) is a set of steps once ``dt`` is known: it is given to the constructor or taken from the
simulation by :meth:`Trigger.bind` (which :meth:`dem.Simulation.run` calls for every operation).

Compiled loop. :meth:`Trigger.compiled` describes triggers that the compiled step loop can evaluate itself as
``(period, phase, start, stop)``: fire at steps ``s`` with ``start <= s``, ``s < stop`` (``stop`` None: no end)
and ``(s - phase) % period == 0``; that is :class:`Periodic`, :class:`On`, :class:`After`, :class:`Before` and
their :class:`And` combinations.
"""
import bisect
import logging
import math
import numbers
import threading
import weakref
from typing import NamedTuple, Optional

import numpy as np

from morpho.validate import check_int

logger = logging.getLogger(__name__)

__all__ = ["Trigger", "Periodic", "On", "After", "Before", "AtTimes", "LogSpaced", "When", "And", "Or", "Not",
           "CompiledTrigger", "as_trigger"]

# combinators give up searching for an exact common step after this many candidate steps and return the last
# candidate (a step at which they may not fire: safe, the caller asks again from there)
_SEARCH_LIMIT = 1000
_search = threading.local()
#: LogSpaced stops beyond this step (no run gets there)
_MAX_STEP = 2 ** 62


def _int(value, name, minimum=0):
    return check_int(value, name, lo=minimum)


def _step(step):
    return _int(step, "step", 0)


def _dt(dt, name="dt"):
    if isinstance(dt, bool) or not isinstance(dt, (numbers.Real, np.floating, np.integer)):
        raise TypeError(f"{name} must be a number, got {dt!r}")
    dt = float(dt)
    if not math.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"{name} must be finite and > 0, got {dt!r}")
    return dt


class CompiledTrigger(NamedTuple):
    """A trigger the compiled loop evaluates: fires at ``s`` with ``start <= s < stop`` (``stop`` None: no end)
    and ``(s - phase) % period == 0``; ``0 <= phase < period``."""
    period: int
    phase: int
    start: int
    stop: Optional[int]


class Trigger:
    """Base class of step triggers.

    Subclasses implement :meth:`fires` (or override ``__call__``) and :meth:`next_step`; combinators also
    override :meth:`bind` and :meth:`compiled`.
    """

    #: True when firing depends on the step number alone (and, for time triggers, the bound dt)
    step_only = True

    def __call__(self, step, time=None, sim=None):
        """Whether the trigger fires at ``step``.

        Parameters
        ----------
        step : int
            Step number (>= 0).
        time : float, optional
            Simulated time at that step (informative; the built-in triggers use the step and dt).
        sim : dem.Simulation, optional
            The simulation (for :class:`When`; defaults to the one given to :meth:`bind`).

        Returns
        -------
        bool
        """
        return bool(self.fires(_step(step), time, sim))

    def fires(self, step, time, sim):
        """Whether the trigger fires at ``step`` (``step`` already validated); subclasses implement this."""
        raise NotImplementedError(f"{type(self).__name__} must implement fires(step, time, sim)")

    def next_step(self, step, dt=None):
        """Smallest step ``> step`` at which the trigger may fire, or None if it never fires again.

        The default, ``step + 1``, is always safe (a subclass that only implements :meth:`fires` is evaluated at
        every step).

        Parameters
        ----------
        step : int
        dt : float, optional
            Time step (needed by time-based triggers that are not bound to a simulation).

        Returns
        -------
        int or None
        """
        return _step(step) + 1

    def next_quiet(self, step, dt=None):
        """Smallest step ``> step`` at which the trigger may *not* fire, or None if it fires at every later step
        (the dual of :meth:`next_step`, used by :class:`Not`; the default ``step + 1`` is always safe).

        Returns
        -------
        int or None
        """
        return _step(step) + 1

    def bind(self, sim):
        """Attach the trigger to a simulation (its dt, and itself for conditions); returns ``self``."""
        return self

    def compiled(self):
        """``CompiledTrigger(period, phase, start, stop)`` for the compiled loop.

        Raises
        ------
        TypeError
            When the compiled loop cannot evaluate this trigger (the message says why).
        """
        raise TypeError(f"{type(self).__name__} cannot run in the compiled loop (only Periodic, On, After, Before "
                        "and their And combinations can)")

    def steps(self, start, stop, dt=None):
        """Steps in ``[start, stop)`` at which the trigger fires (step-only triggers), found with
        :meth:`next_step` (a convenience for checks and plots).

        Returns
        -------
        list of int
        """
        if not self.step_only:
            raise TypeError(f"{type(self).__name__} depends on the simulation state: its steps are not known "
                            "in advance")
        start, stop = _step(start), _step(stop)
        if dt is not None:
            self._set_dt(_dt(dt))
        out = []
        s = start
        if s < stop and self(s):
            out.append(s)
        while True:
            n = self.next_step(s, dt)
            if n is None or n >= stop:
                return out
            if self(n):
                out.append(n)
            s = n

    def _set_dt(self, dt):
        pass

    def __and__(self, other):
        return And(self, as_trigger(other))

    def __or__(self, other):
        return Or(self, as_trigger(other))

    def __rand__(self, other):
        return And(as_trigger(other), self)

    def __ror__(self, other):
        return Or(as_trigger(other), self)

    def __invert__(self):
        return Not(self)


def as_trigger(x):
    """``x`` as a :class:`Trigger`: an integer ``N >= 1`` becomes ``Periodic(N)``, a trigger is returned as is.

    Raises
    ------
    TypeError
        For anything else (booleans included).
    """
    if isinstance(x, Trigger):
        return x
    if isinstance(x, bool) or not isinstance(x, (numbers.Integral, np.integer)):
        raise TypeError(f"a trigger must be a dem.Trigger or a positive integer period, got {x!r}")
    return Periodic(x)


# ------------------------------------------------------------------------------------------------ step sets
class Periodic(Trigger):
    """Fire at ``step = phase + k period`` for ``k = 0, 1, 2, ...``.

    Parameters
    ----------
    period : int
        Steps between firings (>= 1).
    phase : int
        First firing step (>= 0); steps before it never fire.
    """

    def __init__(self, period, phase=0):
        self.period = _int(period, "period", 1)
        self.phase = _int(phase, "phase", 0)

    def fires(self, step, time, sim):
        return step >= self.phase and (step - self.phase) % self.period == 0

    def next_step(self, step, dt=None):
        step = _step(step)
        if step < self.phase:
            return self.phase
        return self.phase + ((step - self.phase) // self.period + 1) * self.period

    def next_quiet(self, step, dt=None):
        c = _step(step) + 1
        if c < self.phase:
            return c
        if self.period == 1:
            return None
        return c + 1 if (c - self.phase) % self.period == 0 else c

    def compiled(self):
        return CompiledTrigger(self.period, self.phase % self.period, self.phase, None)

    def __repr__(self):
        return f"Periodic({self.period}, phase={self.phase})" if self.phase else f"Periodic({self.period})"


class On(Trigger):
    """Fire at one step."""

    def __init__(self, step):
        self.step = _int(step, "step", 0)

    def fires(self, step, time, sim):
        return step == self.step

    def next_step(self, step, dt=None):
        return self.step if _step(step) < self.step else None

    def next_quiet(self, step, dt=None):
        c = _step(step) + 1
        return c + 1 if c == self.step else c

    def compiled(self):
        return CompiledTrigger(1, 0, self.step, self.step + 1)

    def __repr__(self):
        return f"On({self.step})"


class After(Trigger):
    """Fire at every step ``> step``."""

    def __init__(self, step):
        self.step = _int(step, "step", 0)

    def fires(self, step, time, sim):
        return step > self.step

    def next_step(self, step, dt=None):
        return max(_step(step) + 1, self.step + 1)

    def next_quiet(self, step, dt=None):
        c = _step(step) + 1
        return c if c <= self.step else None

    def compiled(self):
        return CompiledTrigger(1, 0, self.step + 1, None)

    def __repr__(self):
        return f"After({self.step})"


class Before(Trigger):
    """Fire at every step ``< step``."""

    def __init__(self, step):
        self.step = _int(step, "step", 0)

    def fires(self, step, time, sim):
        return step < self.step

    def next_step(self, step, dt=None):
        n = _step(step) + 1
        return n if n < self.step else None

    def next_quiet(self, step, dt=None):
        return max(_step(step) + 1, self.step)

    def compiled(self):
        return CompiledTrigger(1, 0, 0, self.step)

    def __repr__(self):
        return f"Before({self.step})"


class LogSpaced(Trigger):
    """Fire at steps ``round(first 10^(k / per_decade))``, ``k = 0, 1, 2, ...`` (repeated values once).

    Parameters
    ----------
    first : int
        First firing step (>= 1).
    per_decade : int
        Firings per factor of ten (>= 1); at small steps several ``k`` round to the same step, which fires once.
    """

    def __init__(self, first=1, per_decade=10):
        self.first = _int(first, "first", 1)
        self.per_decade = _int(per_decade, "per_decade", 1)

    def _value(self, k):
        e = k / self.per_decade
        if e + math.log10(self.first) > 18.6:
            return _MAX_STEP
        return min(int(round(self.first * 10.0 ** e)), _MAX_STEP)

    def _k_below(self, step):
        # a k whose value is <= step (values are non-decreasing in k; the estimate is moved down until it is)
        if step < self.first:
            return None
        k = max(0, int(math.floor(self.per_decade * math.log10((step + 0.5) / self.first))) - 1)
        while k > 0 and self._value(k) > step:
            k -= 1
        return k

    def fires(self, step, time, sim):
        k = self._k_below(step)
        if k is None:
            return False
        while True:
            v = self._value(k)
            if v >= step:
                return v == step
            k += 1

    def next_step(self, step, dt=None):
        step = _step(step)
        k = self._k_below(step)
        if k is None:
            return self.first
        while self._value(k) <= step:
            if self._value(k) >= _MAX_STEP:
                return None
            k += 1
        v = self._value(k)
        return None if v >= _MAX_STEP else v

    def next_quiet(self, step, dt=None):
        c = _step(step) + 1
        while self.fires(c, None, None):     # runs of consecutive firing steps are short (first values only)
            c += 1
        return c

    def __repr__(self):
        return f"LogSpaced(first={self.first}, per_decade={self.per_decade})"


class AtTimes(Trigger):
    """Fire once for each time ``t_k``: at the first step whose time ``step * dt`` is ``>= t_k``.

    Parameters
    ----------
    times : float or sequence of float
        Finite times ``>= 0`` (s), in any order; times that fall on the same step fire once.
    dt : float, optional
        Time step; by default the one of the simulation the trigger is bound to (:meth:`bind`) or the ``dt``
        given to :meth:`next_step`.
    """

    def __init__(self, times, dt=None):
        try:
            t = np.array(times, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise TypeError(f"times must be numbers, got {times!r}") from None
        if len(t) == 0:
            raise ValueError("times must not be empty")
        if not np.all(np.isfinite(t)):
            raise ValueError(f"times must be finite (no NaN or inf), got {t[~np.isfinite(t)][:3].tolist()}")
        if np.any(t < 0):
            raise ValueError(f"times must be >= 0, got {t[t < 0][:3].tolist()}")
        self.times = np.sort(t)
        self.dt = None if dt is None else _dt(dt)
        self._bound_dt = None
        self._cache = (None, None)

    def _steps_for(self, dt):
        if self._cache[0] != dt:
            out = []
            for t in self.times.tolist():
                s = int(math.ceil(t / dt))
                while s > 0 and (s - 1) * dt >= t:
                    s -= 1
                while s * dt < t:
                    s += 1
                out.append(s)
            self._cache = (dt, sorted(set(out)))
        return self._cache[1]

    def _current_dt(self, dt=None):
        if self.dt is not None:
            return self.dt
        if self._bound_dt is not None:
            return self._bound_dt
        if dt is not None:
            return _dt(dt)
        raise ValueError("AtTimes needs the time step: pass dt= to AtTimes or next_step, or bind it to a "
                         "simulation")

    def _set_dt(self, dt):
        if self.dt is None:
            self._bound_dt = dt

    def bind(self, sim):
        dt = _dt(sim.dt, "sim.dt")
        if self.dt is not None and self.dt != dt:
            raise ValueError(f"AtTimes was built for dt = {self.dt!r}, the simulation has dt = {dt!r}")
        self._bound_dt = dt
        return self

    def step_list(self, dt=None):
        """Sorted firing steps (list of int) for ``dt`` (default: the trigger's dt)."""
        return list(self._steps_for(self._current_dt(dt)))

    def fires(self, step, time, sim):
        dt = self._current_dt(None if sim is None else sim.dt)
        s = self._steps_for(dt)
        i = bisect.bisect_left(s, step)
        return i < len(s) and s[i] == step

    def next_step(self, step, dt=None):
        s = self._steps_for(self._current_dt(dt))
        i = bisect.bisect_right(s, _step(step))
        return s[i] if i < len(s) else None

    def next_quiet(self, step, dt=None):
        s = self._steps_for(self._current_dt(dt))
        c = _step(step) + 1
        i = bisect.bisect_left(s, c)
        while i < len(s) and s[i] == c:
            c += 1
            i += 1
        return c

    def __repr__(self):
        return f"AtTimes({self.times.tolist()!r}" + (f", dt={self.dt!r})" if self.dt is not None else ")")


# ------------------------------------------------------------------------------------------------ conditions
class When(Trigger):
    """Fire at steps that are multiples of ``every`` where ``condition(sim)`` is true.

    Parameters
    ----------
    condition : callable
        ``condition(sim) -> bool``, evaluated (in Python) at every ``every``-th step only.
    every : int
        Evaluation period (>= 1): the run returns to Python this often while the trigger is active.

    Notes
    -----
    The simulation is the ``sim`` passed to ``__call__`` or, by default, the one of :meth:`bind` (held by a
    weak reference; :meth:`dem.Simulation.run` binds it).
    """

    step_only = False

    def __init__(self, condition, every=1):
        if not callable(condition):
            raise TypeError(f"condition must be callable (sim -> bool), got {condition!r}")
        self.condition = condition
        self.every = _int(every, "every", 1)
        self._sim = None

    def bind(self, sim):
        self._sim = weakref.ref(sim)
        return self

    def fires(self, step, time, sim):
        if step % self.every:
            return False
        if sim is None:
            sim = self._sim() if self._sim is not None else None
        if sim is None:
            raise TypeError("When needs the simulation: pass sim= or bind the trigger to a simulation")
        return bool(self.condition(sim))

    def next_step(self, step, dt=None):
        return (_step(step) // self.every + 1) * self.every

    def compiled(self):
        raise TypeError("When evaluates a Python condition: it cannot run in the compiled loop")

    def __repr__(self):
        return f"When({getattr(self.condition, '__name__', 'condition')}, every={self.every})"


# ------------------------------------------------------------------------------------------------ combinators
def _earliest(funcs, step, dt):
    """min over ``f(step, dt)`` of the candidates that are not None (None if all are)."""
    nxt = [n for n in (f(step, dt) for f in funcs) if n is not None]
    return min(nxt) if nxt else None


def _common(funcs, step, dt):
    """Smallest step > ``step`` that is a candidate of every ``f`` (each ``f(s, dt)`` returns the smallest candidate
    > s or None): each function in turn moves the candidate up until all agree. After ``_SEARCH_LIMIT`` rounds in
    all (shared by nested searches; sets that never meet, e.g. even and odd steps) the current candidate is
    returned: it is not past the true answer, so the caller only asks again from there."""
    outer = getattr(_search, "budget", None) is None
    if outer:
        _search.budget = _SEARCH_LIMIT
    try:
        c = _step(step) + 1
        while _search.budget > 0:
            _search.budget -= 1
            agreed = True
            for f in funcs:
                n = f(c - 1, dt)
                if n is None:
                    return None
                if n != c:
                    c = n
                    agreed = False
            if agreed:
                return c
        return c
    finally:
        if outer:
            _search.budget = None


class _Combinator(Trigger):
    def __init__(self, *triggers):
        if len(triggers) == 1 and not isinstance(triggers[0], Trigger) and hasattr(triggers[0], "__iter__"):
            triggers = tuple(triggers[0])
        if not triggers:
            raise ValueError(f"{type(self).__name__} needs at least one trigger")
        self.triggers = tuple(as_trigger(t) for t in triggers)
        self.step_only = all(t.step_only for t in self.triggers)

    def bind(self, sim):
        for t in self.triggers:
            t.bind(sim)
        return self

    def _set_dt(self, dt):
        for t in self.triggers:
            t._set_dt(dt)

    def __repr__(self):
        return f"{type(self).__name__}({', '.join(map(repr, self.triggers))})"


class Or(_Combinator):
    """Fire when any of the triggers fires; ``next_step`` is the earliest of theirs (exact when theirs are)."""

    def fires(self, step, time, sim):
        return any(t(step, time, sim) for t in self.triggers)

    def next_step(self, step, dt=None):
        return _earliest([t.next_step for t in self.triggers], step, dt)

    def next_quiet(self, step, dt=None):
        # quiet where every trigger is quiet
        return _common([t.next_quiet for t in self.triggers], step, dt)

    def compiled(self):
        raise TypeError("Or cannot run in the compiled loop (one compiled trigger is a single arithmetic "
                        "progression); use one operation per trigger")


def _intersect(forms):
    """Intersection of compiled progressions: a CompiledTrigger, or None when they never meet."""
    period, phase, start, stop = 1, 0, 0, None
    for p2, ph2, s2, e2 in forms:
        # intersect phase + k period with ph2 + k p2 (Chinese remainder theorem)
        g = math.gcd(period, p2)
        if (ph2 - phase) % g:
            return None
        m = p2 // g
        a = ((ph2 - phase) // g * pow(period // g, -1, m)) % m if m > 1 else 0
        lcm = period * m
        phase = (phase + period * a) % lcm
        period = lcm
        start = max(start, s2)
        stop = e2 if stop is None else (stop if e2 is None else min(stop, e2))
    if stop is not None and stop <= start:
        return None
    return CompiledTrigger(period, phase, start, stop)


class _Progression(Trigger):
    """Steps ``s`` with ``start <= s < stop`` and ``(s - phase) % period == 0`` (the compiled form, evaluated in
    Python: what :class:`And` reduces its compilable parts to)."""

    def __init__(self, form):
        self.period, self.phase, self.start, self.stop = form

    def fires(self, step, time, sim):
        return (step >= self.start and (self.stop is None or step < self.stop)
                and (step - self.phase) % self.period == 0)

    def next_step(self, step, dt=None):
        c = max(_step(step) + 1, self.start)
        r = (c - self.phase) % self.period
        if r:
            c += self.period - r
        return c if self.stop is None or c < self.stop else None

    def next_quiet(self, step, dt=None):
        c = _step(step) + 1
        if c < self.start or (self.stop is not None and c >= self.stop):
            return c
        if self.period == 1:
            return self.stop
        return c + 1 if (c - self.phase) % self.period == 0 else c

    def compiled(self):
        return CompiledTrigger(self.period, self.phase, self.start, self.stop)

    def __repr__(self):
        return f"_Progression({self.period}, {self.phase}, {self.start}, {self.stop})"


class And(_Combinator):
    """Fire when all the triggers fire.

    The parts the compiled loop can evaluate (:class:`Periodic`, :class:`On`, :class:`After`, :class:`Before`,
    ...) are first merged into one arithmetic progression (Chinese remainder theorem), so e.g.
    ``Periodic(6) & Periodic(4)`` is exactly the multiples of 12 and ``Periodic(2) & Periodic(2, phase=1)``
    never fires. ``next_step`` is then the smallest step that is a candidate (a ``next_step`` answer) of every
    remaining part, found by alternately advancing each to the current candidate; after 1000 fruitless rounds it
    returns the current candidate, which is safe.
    """

    def __init__(self, *triggers):
        super().__init__(*triggers)
        forms, rest = [], []
        for t in self.triggers:
            try:
                forms.append(t.compiled())
            except TypeError:
                rest.append(t)
        self._never = False
        self._parts = list(rest)
        if forms:
            merged = _intersect(forms)
            if merged is None:
                self._never = True
            else:
                self._parts.insert(0, _Progression(merged))
        self._compiled = None if rest else _intersect(forms)

    def fires(self, step, time, sim):
        return all(t(step, time, sim) for t in self.triggers)

    def next_step(self, step, dt=None):
        if self._never:
            _step(step)
            return None
        if len(self._parts) == 1:
            return self._parts[0].next_step(step, dt)
        return _common([t.next_step for t in self._parts], step, dt)

    def next_quiet(self, step, dt=None):
        # quiet where any part is quiet
        if self._never:
            return _step(step) + 1
        return _earliest([t.next_quiet for t in self._parts], step, dt)

    def compiled(self):
        for t in self.triggers:
            try:
                t.compiled()
            except TypeError as exc:
                raise TypeError(f"And cannot run in the compiled loop: {exc}") from None
        if self._compiled is None:
            raise TypeError(f"And of {self.triggers} never fires (incompatible periods, phases or step ranges)")
        return self._compiled


class Not(Trigger):
    """Fire when the trigger does not.

    ``Not`` swaps :meth:`~Trigger.next_step` and :meth:`~Trigger.next_quiet` of the trigger (De Morgan: the quiet
    steps of ``And`` are the earliest quiet step of any part, those of ``Or`` the common quiet steps), so e.g.
    ``Not(Periodic(3))`` skips the multiples of 3 and ``Not(After(s))`` ends after step ``s``. Where the trigger
    is a :class:`When` (or a user trigger without ``next_quiet``), every step is a candidate.
    """

    def __init__(self, trigger):
        self.trigger = as_trigger(trigger)
        self.step_only = self.trigger.step_only

    def fires(self, step, time, sim):
        return not self.trigger(step, time, sim)

    def bind(self, sim):
        self.trigger.bind(sim)
        return self

    def _set_dt(self, dt):
        self.trigger._set_dt(dt)

    def next_step(self, step, dt=None):
        return self.trigger.next_quiet(step, dt)

    def next_quiet(self, step, dt=None):
        return self.trigger.next_step(step, dt)

    def compiled(self):
        t = self.trigger
        if isinstance(t, After):
            return CompiledTrigger(1, 0, 0, t.step + 1)
        if isinstance(t, Before):
            return CompiledTrigger(1, 0, t.step, None)
        raise TypeError("Not cannot run in the compiled loop (only Not(After) and Not(Before) can)")

    def __repr__(self):
        return f"Not({self.trigger!r})"
