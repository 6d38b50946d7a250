"""The base of the compiled updaters: triggers, the rows of the compiled table, the :class:`Updater` class."""
import numpy as np

from morpho.validate import check_int, check_positive, check_real

from ..walls import Wall
from .registry import DPAR, IPAR, STATE, UPDATERS

__all__ = ["Updater", "compile_trigger"]


def as_int(v, name, lo=None):
    return check_int(v, name, lo=lo)


def as_real(v, name, positive=False):
    """A finite float (> 0 with ``positive``)."""
    return check_positive(v, name) if positive else check_real(v, name)


def compile_trigger(trigger=None, every=None, start=None, stop=None):
    """(period, phase, start, stop) of a trigger object, an int period, or plain ``every`` / ``start`` /
    ``stop`` steps (``stop`` -1: never)."""
    if trigger is not None and (every is not None or start is not None or stop is not None):
        raise TypeError("give either trigger= or every= / start= / stop=, not both")
    if trigger is not None and not isinstance(trigger, (int, np.integer)):
        if not hasattr(trigger, "compiled"):
            raise TypeError(f"trigger must be an int period or have a compiled() method returning (period, phase, "
                            f"start, stop), got {type(trigger).__name__}")
        got = trigger.compiled()
        if got is None:
            raise TypeError(f"{trigger!r} has no compiled form (it cannot run inside the step loop)")
        try:
            period, phase, first, last = got
        except (TypeError, ValueError):
            raise TypeError(f"{trigger!r}.compiled() must return (period, phase, start, stop), got {got!r}") from None
        period = as_int(period, "trigger period", 1)
        phase = as_int(phase, "trigger phase")
        first = as_int(0 if first is None else first, "trigger start", 0)
        last = -1 if last is None else as_int(last, "trigger stop", -1)
        return period, phase, first, last
    period = as_int(1 if trigger is None and every is None else (trigger if trigger is not None else every),
                  "every", 1)
    first = 0 if start is None else as_int(start, "start", 0)
    last = -1 if stop is None else as_int(stop, "stop", 0)
    if last >= 0 and last < first:
        raise ValueError(f"stop ({last}) must not precede start ({first})")
    return period, first, first, last


def table_rows(kind, trig, ipar, dpar, state=None):
    """Compiled table rows: ``ipar`` (n, <= IPAR) ints, ``dpar`` (n, <= DPAR) reals."""
    ipar = np.atleast_2d(np.asarray(ipar, dtype=np.int32))
    dpar = np.atleast_2d(np.asarray(dpar, dtype=np.float64))
    n = len(ipar)
    ip = np.full((n, IPAR), -1, np.int32)
    ip[:, :ipar.shape[1]] = ipar
    dp = np.zeros((n, DPAR))
    dp[:, :dpar.shape[1]] = dpar
    st = np.zeros((n, STATE))
    if state is not None:
        st[:, :len(state)] = state
    return {"kind": np.full(n, UPDATERS[kind].id, np.int32), "trig": np.tile(np.asarray(trig, np.int64), (n, 1)),
            "ipar": ip, "dpar": dp, "state": st, "fired": np.zeros(n, np.int64)}


def planes_of(sim, walls):
    """Plane indices of ``walls`` (a plane index, a dem.walls.Wall, or a sequence of them)."""
    items = [walls] if isinstance(walls, (int, np.integer, Wall)) and not isinstance(walls, bool) else walls
    try:
        items = list(items)
    except TypeError:
        raise TypeError(f"walls must be a plane index, a dem.walls.Wall or a sequence of them, got "
                        f"{type(walls).__name__}") from None
    if not items:
        raise ValueError("walls must name at least one plane")
    out = []
    for w in items:
        kind, idx = sim.walls.resolve(w)
        if kind != "plane":
            raise ValueError("compiled updaters drive planes only (a mesh has no single normal)")
        if idx in out:
            raise ValueError(f"plane {idx} is named twice")
        out.append(idx)
    return out


class Updater:
    """Base of the compiled updaters: a trigger (see the module docstring) and the rows of the compiled table."""

    kind = None
    _grows = False

    #: :class:`dem.operations.Operations` puts it in its ``compiled`` list (``sim.operations.append(u)``)
    operation_kind = "compiled"

    def __init__(self, trigger=None, every=None, start=None, stop=None):
        self._trig = compile_trigger(trigger, every, start, stop)
        self._sim = None
        self._rows = None

    @property
    def trigger(self):
        """(period, phase, start, stop): the compiled trigger (stop -1: never)."""
        return self._trig

    @property
    def simulation(self):
        """dem.Simulation or None: the simulation it is registered with."""
        return self._sim

    @property
    def rows(self):
        """(start, stop) or None: its rows of the simulation's compiled updater table."""
        return self._rows

    @property
    def grows(self):
        """bool: it changes the grains' sizes (the simulation copies them back from the engine)."""
        return self._grows

    def attach(self, sim, rows):
        """Bind it to ``sim`` at table rows ``rows`` = (start, stop) (called by the simulation on registration
        and on a checkpoint restart)."""
        self._sim = sim
        self._rows = None if rows is None else (int(rows[0]), int(rows[1]))

    def compile(self, sim):
        """The rows of the compiled table for ``sim`` (dict of arrays: ``kind``, ``trig``, ``ipar``, ``dpar``,
        ``state``, ``fired``); validates against the simulation's walls / cell."""
        return self._compile(sim)

    def driven_walls(self):
        """list of int: the planes it drives (motion mode "driven"), known once compiled."""
        return self._driven_walls()

    def _table(self, key):
        if self._sim is None:
            raise RuntimeError(f"{self!r} is not registered (Simulation.add_updater)")
        a, b = self._rows
        return self._sim.state.updater_table[key][a:b]

    @property
    def fired(self):
        """int: how many times the compiled updater has fired (0 before registration)."""
        return 0 if self._sim is None else int(self._table("fired")[0])

    def _driven_walls(self):
        return []

    def _params(self):
        raise NotImplementedError

    def to_dict(self):
        """JSON-ready description (checkpoints): type, parameters, trigger and table rows."""
        d = {"type": type(self).__name__, "trigger": list(self._trig)}
        d.update(self._params())
        if self._rows is not None:
            d["rows"] = list(self._rows)
        return d

    def __repr__(self):
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self._params().items())})"

    @classmethod
    def from_dict(cls, d):
        """The updater of :meth:`to_dict` ``d`` (its trigger kept as the compiled tuple; the subclass's
        :meth:`_restore` sets its parameters)."""
        period, phase, start, stop = d["trigger"]
        u = cls.__new__(cls)
        Updater.__init__(u, every=1)
        u._trig = (int(period), int(phase), int(start), int(stop))
        u._restore(d)
        return u

    def _restore(self, d):
        """Set the parameters from a :meth:`to_dict` dict (no parameters by default)."""
