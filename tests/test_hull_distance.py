"""modemap.core's hull queries (cpp/src/hull_distance.cpp, Wolfe's algorithm) at the edge of the
tolerance: the Python mirror of tests/cpp/hull_distance_test.cc (same names, same numbers)."""
import numpy as np
import pytest

core = pytest.importorskip("modemap.core")


def _simplex(n):
    return np.vstack([np.zeros(n), np.eye(n)])


def _outside_facets(n, distance):
    """Points `distance` outside every facet of conv(0, e_1, ..., e_n), along its outer normal
    from its centroid (the nearest point of the simplex is that centroid)."""
    out = []
    for i in range(n):
        c = np.full(n, 1.0 / n)
        c[i] = -distance
        out.append(c)
    out.append(np.full(n, 1.0 / n) + distance / np.sqrt(n))
    return np.array(out)


@pytest.mark.parametrize("n", [2, 3, 8])
def test_points_just_outside_the_tolerance_are_outside(n):
    V = _simplex(n)
    X = _outside_facets(n, 1e-8)
    assert not core.in_hull(V, X, 1e-9).any()
    assert core.in_hull(V, X, 2e-8).all()
    for x in X:
        distance, nearest, converged = core.hull_nearest(V, x, 1e-9)
        assert converged
        assert distance == pytest.approx(1e-8, abs=1e-12)
        assert np.linalg.norm(nearest - x) == pytest.approx(1e-8, abs=1e-12)


@pytest.mark.parametrize("n", [2, 3, 8])
def test_points_just_inside_the_tolerance_are_inside(n):
    V = _simplex(n)
    assert core.in_hull(V, _outside_facets(n, 0.5e-9), 1e-9).all()
