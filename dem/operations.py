"""Operations of a simulation: writers, Python updaters and compiled updaters, each on a trigger.

:class:`Operations` is the container a :class:`dem.Simulation` owns (``sim.operations``); :meth:`dem.Simulation.run`
runs, at every step where their triggers fire, first the Python updaters (in insertion order), then the writers
(those of ``sim.operations``, then those passed to ``run``). Compiled updaters run inside the compiled step loop
and are held in :attr:`Operations.compiled` for the engine.

* a **writer** has a ``trigger`` (a :class:`dem.triggers.Trigger`, or the older integer ``every``) and a
  ``write(sim)`` method (optional ``start(sim)`` / ``close(sim)``, called at the beginning and end of each run);
* a **Python updater** has a ``trigger`` and an ``update(sim)`` method: :class:`PythonUpdater` wraps a function
  (slow control: each firing is a return to Python; use a compiled updater for per-step control);
* a **compiled updater** declares ``operation_kind = "compiled"``.

An object may also declare ``operation_kind`` (``"writer"``, ``"updater"`` or ``"compiled"``) to choose its list.
"""
import logging
import weakref

from .triggers import Trigger, as_trigger

logger = logging.getLogger(__name__)

__all__ = ["Operations", "PythonUpdater", "operation_trigger"]

_KINDS = ("writer", "updater", "compiled")


def operation_trigger(op):
    """The :class:`~dem.triggers.Trigger` of a writer or updater: its ``trigger`` attribute, else its integer
    ``every`` as ``Periodic(every)``.

    Raises
    ------
    TypeError
        When the object has neither.
    """
    t = getattr(op, "trigger", None)
    if t is None:
        every = getattr(op, "every", None)
        if every is None:
            raise TypeError(f"{type(op).__name__} has neither a 'trigger' nor an integer 'every'")
        try:
            return as_trigger(every)
        except (TypeError, ValueError):
            raise TypeError(f"{type(op).__name__}.every must be an integer >= 1, got {every!r}") from None
    if not isinstance(t, Trigger):
        try:
            return as_trigger(t)
        except (TypeError, ValueError):
            raise TypeError(f"{type(op).__name__}.trigger must be a dem.Trigger or an integer >= 1, "
                            f"got {t!r}") from None
    return t


class PythonUpdater:
    """Call ``fn(sim)`` when ``trigger`` fires, before the writers of that step.

    Parameters
    ----------
    trigger : dem.triggers.Trigger or int
        When to run (an integer ``N`` means every ``N`` steps).
    fn : callable
        ``fn(sim)``; it may change the state (e.g. :meth:`dem.Simulation.set_velocities`, wall velocities).
    name : str, optional
        Label for logs and ``repr``.
    """

    operation_kind = "updater"

    def __init__(self, trigger, fn, name=None):
        if not callable(fn):
            raise TypeError(f"fn must be callable (fn(sim)), got {fn!r}")
        self.trigger = as_trigger(trigger)
        self.fn = fn
        self.name = name if name is not None else getattr(fn, "__name__", "updater")
        self.calls = 0

    def update(self, sim):
        """Run the function on ``sim``."""
        self.fn(sim)
        self.calls += 1

    def __repr__(self):
        return f"PythonUpdater({self.trigger!r}, {self.name})"


class Operations:
    """Writers, Python updaters and compiled updaters of a simulation (see the module docstring).

    Attributes
    ----------
    writers : list
    updaters : list
        Python updaters (run before the writers of a step).
    compiled : list
        Compiled updaters (run by the engine inside its step loop).
    """

    def __init__(self, owner=None):
        self.writers = []
        self.updaters = []
        self.compiled = []
        # the Simulation whose engine runs the compiled updaters (append() registers them with it)
        self._owner = owner
        # the step each operation last ran at (each runs once per step, also across run() calls): id -> step,
        # with the object itself held weakly when it can be (writers passed to one run only are not kept alive)
        self._fired = {}
        self._alive = weakref.WeakValueDictionary()
        self._kept = {}

    def last_fired(self, op):
        """The step at which :meth:`mark_fired` last recorded ``op`` (None: never)."""
        k = id(op)
        if k not in self._fired:
            return None
        if self._alive.get(k) is op or self._kept.get(k) is op:
            return self._fired[k]
        # (an object that died, its id reused by a new one)
        del self._fired[k]
        return None

    def mark_fired(self, op, step):
        """Record that ``op`` ran at ``step`` (:meth:`dem.Simulation.run`)."""
        k = id(op)
        self._fired[k] = step
        try:
            self._alive[k] = op
        except TypeError:
            self._kept[k] = op      # (not weakly referenceable: kept)

    @staticmethod
    def _kind(op):
        kind = getattr(op, "operation_kind", None)
        if kind is not None:
            if kind not in _KINDS:
                raise ValueError(f"operation_kind must be one of {_KINDS}, got {kind!r}")
            return kind
        if callable(getattr(op, "write", None)):
            return "writer"
        if callable(getattr(op, "update", None)):
            return "updater"
        raise TypeError(f"{type(op).__name__} is not an operation: it needs a write(sim) or update(sim) method "
                        "or an operation_kind")

    def _list(self, kind):
        return {"writer": self.writers, "updater": self.updaters, "compiled": self.compiled}[kind]

    def append(self, op):
        """Add a writer, Python updater or compiled updater (by its ``operation_kind``, else by its ``write`` or
        ``update`` method); returns ``op``."""
        kind = self._kind(op)
        if kind == "compiled" and self._owner is not None:
            # compiled into the owner's step loop (dem.Simulation.add_updater appends it to ``compiled``)
            return self._owner.add_updater(op)
        if kind != "compiled":
            operation_trigger(op)       # validate now rather than at the next run
        lst = self._list(kind)
        if any(o is op for o in lst):
            raise ValueError(f"{op!r} is already in the operations")
        lst.append(op)
        return op

    def extend(self, ops):
        """Add several operations."""
        for op in ops:
            self.append(op)

    def remove(self, op):
        """Remove an operation (``ValueError`` if it is not there). Compiled updaters of a simulation stay for
        its lifetime (they are part of its compiled state and of its checkpoints)."""
        if self._owner is not None and any(o is op for o in self.compiled):
            raise ValueError(f"{op!r} is compiled into the simulation and cannot be removed")
        for lst in (self.writers, self.updaters, self.compiled):
            for i, o in enumerate(lst):
                if o is op:
                    del lst[i]
                    return
        raise ValueError(f"{op!r} is not in the operations")

    def clear(self):
        """Remove every writer and Python updater (and the compiled updaters of a container without a
        simulation)."""
        self.writers.clear()
        self.updaters.clear()
        if self._owner is None:
            self.compiled.clear()

    def __iter__(self):
        return iter(self.updaters + self.writers + self.compiled)

    def __len__(self):
        return len(self.writers) + len(self.updaters) + len(self.compiled)

    def __contains__(self, op):
        return any(o is op for o in self)

    def __repr__(self):
        return (f"Operations(writers={len(self.writers)}, updaters={len(self.updaters)}, "
                f"compiled={len(self.compiled)})")
