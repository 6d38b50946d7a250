"""Tests of morpho.clump.registry: a method added by one registry entry is used by sphere_clump, clump_shapes and
the exports' given clumps, and the entries are checked."""
import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho.clump import (METHODS, ClumpMethod, SphereClump, clump_shapes, get_method, method_names,
                          register_method, sphere_clump, unregister_method)

NAME = "centre-test"
SHAPE = PolySuperellipsoid((1.0, 0.8, 0.7, 0.6, 0.5, 0.45), 0.7, 1.1)


def _build_centre(shape, n_spheres, *, free, seed, n_candidates, n_cover, resolution, min_gain, n_points, smoothing,
                  maxiter):
    """A throw-away method: ``n_spheres`` equal spheres on the x axis, radius = the smallest half-length."""
    r = 0.5 * float(np.min(shape.radii)) * (1.5 if free else 1.0)
    x = np.linspace(-0.2, 0.2, int(n_spheres))
    return np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1), np.full(int(n_spheres), r)


@pytest.fixture
def centre_method():
    entry = register_method(ClumpMethod(NAME, _build_centre, "test method"))
    try:
        yield entry
    finally:
        unregister_method(NAME)
    assert NAME not in method_names()


def test_a_registered_method_is_used_by_sphere_clump_and_clump_shapes(centre_method):
    assert NAME in method_names() and NAME not in METHODS and get_method(NAME) is centre_method
    c = sphere_clump(SHAPE, 3, method=NAME)
    assert isinstance(c, SphereClump) and len(c) == 3
    np.testing.assert_array_equal(c.radii, np.full(3, 0.5 * 0.45))
    assert sphere_clump(SHAPE, 2, method=NAME, allow_protrusion=True).radii[0] == 1.5 * 0.5 * 0.45
    # the common checks still come first
    with pytest.raises(ValueError, match="n_spheres must be a positive integer"):
        sphere_clump(SHAPE, 0, method=NAME)
    with pytest.raises(TypeError, match="allow_protrusion must be a bool"):
        sphere_clump(SHAPE, 2, method=NAME, allow_protrusion="yes")
    many = clump_shapes([SHAPE, SHAPE], n_spheres=4, method=NAME, workers=1)
    assert [len(m) for m in many] == [4, 4]


def test_unknown_methods_name_the_registered_ones(centre_method):
    unregister_method(NAME)
    try:
        with pytest.raises(ValueError, match=r"method must be one of \('optimized', 'optimized-grid', "
                                             r"'optimized-sobol', 'greedy'\), got 'centre-test'"):
            sphere_clump(SHAPE, 2, method=NAME)
        with pytest.raises(ValueError, match="method must be one of"):
            clump_shapes([SHAPE], n_spheres=2, method=NAME)
    finally:
        register_method(centre_method)


def test_registry_entries_are_checked(centre_method):
    assert METHODS == ("optimized", "optimized-grid", "optimized-sobol", "greedy")
    with pytest.raises(ValueError, match="already registered"):
        register_method(ClumpMethod(NAME, _build_centre))
    assert register_method(ClumpMethod(NAME, _build_centre, "again"), replace=True).description == "again"
    with pytest.raises(TypeError, match="build must be callable"):
        ClumpMethod("x", None)
    with pytest.raises(ValueError, match="non-empty name"):
        ClumpMethod("", _build_centre)
    with pytest.raises(TypeError, match="needs a ClumpMethod"):
        register_method("x")
    with pytest.raises(ValueError, match="unknown clump method 'nope'"):
        unregister_method("nope")
