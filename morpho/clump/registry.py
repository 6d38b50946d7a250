"""The registry of sphere-clump methods: one :class:`ClumpMethod` per name.

Each method module of :mod:`morpho.clump` registers its method when imported (``register_method(...)`` at its end);
:func:`morpho.clump.sphere_clump` looks the method up here, so a new method is one new module plus one line
importing it in ``morpho/clump/__init__.py`` (or, outside the package, one :func:`register_method` call).

A method's ``build(shape, n_spheres, *, free, seed, n_candidates, n_cover, resolution, min_gain, n_points,
smoothing, maxiter)`` returns the centres (k, 3) and radii (k,) in the shape frame; ``free`` is
``allow_protrusion``; the other keywords are :func:`~morpho.clump.sphere_clump`'s (None = the method's default),
checked by the method itself. :func:`sphere_clump` has already checked the shape, ``n_spheres`` and ``free``.
"""
import dataclasses
from typing import Callable

__all__ = ["ClumpMethod", "register_method", "unregister_method", "get_method", "method_names"]


@dataclasses.dataclass(frozen=True)
class ClumpMethod:
    """One clump method: its ``name``, its ``build`` function (see the module docstring) and a one-line
    ``description``."""

    name: str
    build: Callable
    description: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name or self.name != self.name.strip():
            raise ValueError(f"a clump method needs a non-empty name without blanks at its ends, got {self.name!r}")
        if not callable(self.build):
            raise TypeError(f"clump method {self.name!r}: build must be callable, got {type(self.build).__name__}")


_REGISTRY = {}


def register_method(method, replace=False):
    """Add a :class:`ClumpMethod` under its name (``replace`` to override an existing one); returns it."""
    if not isinstance(method, ClumpMethod):
        raise TypeError(f"register_method needs a ClumpMethod, got {type(method).__name__}")
    if method.name in _REGISTRY and not replace:
        raise ValueError(f"clump method {method.name!r} is already registered (pass replace=True to override it)")
    _REGISTRY[method.name] = method
    return method


def unregister_method(name):
    """Remove a method (e.g. one a test registered); returns its entry."""
    try:
        return _REGISTRY.pop(name)
    except KeyError:
        raise ValueError(f"unknown clump method {name!r}") from None


def method_names():
    """Names of the registered methods, in registration order (tuple)."""
    return tuple(_REGISTRY)


def get_method(name):
    """The :class:`ClumpMethod` of ``name``; ValueError naming the registered methods otherwise."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"method must be one of {method_names()}, got {name!r}") from None
