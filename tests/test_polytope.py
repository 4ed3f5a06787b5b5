import numpy as np
import pytest

from modemap.polytope import Polytope


def test_box_membership_center_and_bounding_box():
    P = Polytope.from_box([-1, -2], [1, 2])
    assert P.contains([0.5, -1.9]) and not P.contains([1.1, 0])
    np.testing.assert_array_equal(P.contains_many(np.array([[0, 0], [3, 0]])), [True, False])
    c, r = P.chebyshev()
    np.testing.assert_allclose(c[0], 0, atol=1e-8)
    assert r == pytest.approx(1.0)
    lo, hi = P.bounding_box()
    np.testing.assert_allclose(lo, [-1, -2])
    np.testing.assert_allclose(hi, [1, 2])


def test_redundancy_removal_drops_implied_and_duplicate_rows():
    A = np.vstack([np.eye(2), -np.eye(2), [[1, 1]], [[2, 0]], [[1, 0]]])
    b = np.array([1, 1, 1, 1, 5, 2, 1])  # x+y<=5 implied, 2x<=2 and x<=1 duplicates
    R = Polytope(A, b).remove_redundancy()
    assert R.n_facets == 4
    pts = np.random.default_rng(1).uniform(-2, 2, (500, 2))
    np.testing.assert_array_equal(R.contains_many(pts), Polytope(A, b).contains_many(pts))


def test_empty_and_lower_dimensional_intersections():
    a = Polytope.from_box([0, 0], [1, 1])
    b = Polytope.from_box([1, 0], [2, 1])
    c = Polytope.from_box([3, 3], [4, 4])
    touching = a.intersect(b)
    assert not touching.is_empty() and not touching.is_full_dimensional()
    assert a.intersect(c).is_empty()
    assert a.chebyshev()[1] == pytest.approx(0.5)


def test_bad_data_is_refused():
    with pytest.raises(ValueError, match="rows"):
        Polytope(np.eye(2), [1, 2, 3])
    with pytest.raises(ValueError, match="NaN"):
        Polytope(np.eye(2), [1, np.nan])


def test_polytope_stack_membership_equals_one_by_one(rng):
    from modemap.polytope import PolytopeStack

    boxes = [Polytope.from_box(lo, lo + 1.0) for lo in rng.uniform(-2, 1, (7, 3))]
    boxes.append(Polytope(np.vstack([np.eye(3), -np.ones((1, 3))]), np.array([1.0, 1, 1, 0.5])))
    stack = PolytopeStack(boxes, 3)
    X = rng.uniform(-2.5, 2.5, (400, 3))
    expected = np.column_stack([p.contains_many(X) for p in boxes])
    np.testing.assert_array_equal(stack.membership(X), expected)
    assert stack.containing(X[0]) == [k for k in range(8) if expected[0, k]]
    assert PolytopeStack([], 3).membership(X).shape == (400, 0)
