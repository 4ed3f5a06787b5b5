"""Algorithms 3 and 4: every vertex is a true point of X_f^z (checked by LP), degenerate cases
are counted, not crashes."""
from dataclasses import dataclass

import numpy as np
import pytest

from modemap.condensing import condense
from modemap.inner_approximation import (ApproximationStats, DegenerateSetError, InnerApproximation,
                                         LiftedPolytope, max_lifted_violation)
from modemap.polytope import Polytope
from modemap.systems import pendulum


@pytest.fixture(scope="module")
def prob():
    return pendulum.problem()


@dataclass
class FakeQp:
    """A lifted polytope given directly: C = {(u, x) | A (u, x) <= b} (the interface of
    CondensedQp that inner_approximation uses)."""

    A: np.ndarray
    b: np.ndarray
    n_u: int
    n: int

    def lifted_polytope(self):
        return Polytope(self.A, self.b)


def _box(n_u, n, half=1.0):
    dim = n_u + n
    return FakeQp(np.vstack([np.eye(dim), -np.eye(dim)]), np.full(2 * dim, half), n_u, n)


def test_algorithm4_uses_n_plus_1_lps_and_spans_a_simplex(prob):
    qp = condense(prob, (0,) * 10)
    lifted = LiftedPolytope(qp)
    x = np.array([0.05, 0.2])
    ia = InnerApproximation.initialize(lifted, x, np.random.default_rng(0))
    assert lifted.stats.lps == 3
    V = ia.vertices
    assert V.shape == (3, 2) and ia.n_facets == 3
    assert abs(np.linalg.det(np.c_[V[1:] - V[0]])) > 1e-3        # full-dimensional simplex
    for v in V:
        assert max_lifted_violation(qp, v) <= -0.9e-6             # strictly inside, by the margin


def test_growth_reaches_samples_and_every_vertex_is_feasible(prob):
    z = (1, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    qp = condense(prob, z)
    lifted = LiftedPolytope(qp)
    rng = np.random.default_rng(1)
    X = rng.uniform([0.1, -1.0], [0.12, 0.0], size=(300, 2))
    feasible = [x for x in X if max_lifted_violation(qp, x) <= -1e-6]
    assert len(feasible) == 78
    ia = InnerApproximation.initialize(lifted, feasible[0], rng)
    outcomes = [ia.grow(x) for x in feasible]
    assert outcomes.count("contained") == len(feasible)
    for x in feasible:
        assert ia.contains(x)
    for v in ia.vertices:
        assert max_lifted_violation(qp, v) <= -0.9e-6
    # the stored H-representation is exactly the hull of the vertices
    assert np.all(ia.vertices @ ia.D.T <= ia.d + 1e-9)
    assert ia.n_facets == len(ia.vertices) == 5
    assert lifted.stats.lp_failures == 0 and lifted.stats.hull_failures == 0


def test_sample_outside_is_not_reached_and_approximation_stays_valid(prob):
    qp = condense(prob, (0,) * 10)
    lifted = LiftedPolytope(qp)
    ia = InnerApproximation.initialize(lifted, np.zeros(2), np.random.default_rng(0))
    outside = np.array([0.12, 1.0])
    assert max_lifted_violation(qp, outside) > 0
    assert ia.grow(outside) == "not_reached"
    assert lifted.stats.not_reached == 1
    assert not ia.contains(outside)
    for v in ia.vertices:
        assert max_lifted_violation(qp, v) <= 0


def test_lower_dimensional_set_is_refused_and_counted():
    # C = {(u, x1, x2) | |u| <= 1, |x1| <= 1, x2 = 0}: X_f is a segment in R^2
    A = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    b = np.array([1, 1, 1, 1, 0, 0], float)
    lifted = LiftedPolytope(FakeQp(A, b, 1, 2), margin=0.0)
    with pytest.raises(DegenerateSetError):
        InnerApproximation.initialize(lifted, np.zeros(2), np.random.default_rng(0))
    assert lifted.stats.degenerate == 1


def test_empty_lifted_polytope_is_refused_and_counted():
    A = np.array([[1.0, 0.0], [-1.0, 0.0]])
    b = np.array([-1.0, -1.0])                       # u <= -1 and u >= 1
    lifted = LiftedPolytope(FakeQp(A, b, 1, 1))
    with pytest.raises(DegenerateSetError, match="infeasible"):
        InnerApproximation.initialize(lifted, np.zeros(1), np.random.default_rng(0))
    assert lifted.stats.degenerate == 1


def test_one_dimensional_state():
    lifted = LiftedPolytope(_box(1, 1, half=2.0), margin=0.0)
    ia = InnerApproximation.initialize(lifted, np.array([0.5]), np.random.default_rng(0))
    assert ia.contains(np.array([1.9])) and ia.contains(np.array([-1.9]))
    assert sorted(ia.vertices.ravel().tolist()) == [-2.0, 2.0]


def test_three_dimensional_hull_merges_coplanar_facets():
    # X_f = the cube [-1, 1]^3: growth must end at its 6 facets and 8 vertices
    stats = ApproximationStats()
    lifted = LiftedPolytope(_box(2, 3), margin=0.0, stats=stats)
    rng = np.random.default_rng(3)
    ia = InnerApproximation.initialize(lifted, np.zeros(3), rng)
    for x in rng.uniform(-1, 1, size=(300, 3)):
        assert ia.grow(x) == "contained"
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    for c in corners * 0.999:
        assert ia.grow(c) == "contained"
    assert len(ia.vertices) == 8 and ia.n_facets == 6
    assert np.allclose(np.sort(np.abs(ia.vertices), axis=None), 1.0)
    assert stats.hull_failures == 0 and stats.lp_failures == 0


# vertex form ---------------------------------------------------------------------------------
def test_vertex_form_growth_contains_every_feasible_sample_with_true_vertices(prob):
    """The same samples as the halfspace test: nearest-point growth reaches all of them, no hull
    is computed, every vertex is a true point of X_f^z, and conv(vertices) equals the halfspace
    form's region where both are checked (2-D: the two agree on containment)."""
    z = (1, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    qp = condense(prob, z)
    lifted = LiftedPolytope(qp)
    rng = np.random.default_rng(1)
    X = rng.uniform([0.1, -1.0], [0.12, 0.0], size=(300, 2))
    feasible = [x for x in X if max_lifted_violation(qp, x) <= -1e-6]
    ia = InnerApproximation.initialize(lifted, feasible[0], rng, form="vertices")
    assert ia.form == "vertices" and ia.n_facets == 0 and ia.polytope() is None
    outcomes = [ia.grow(x) for x in feasible]
    assert outcomes.count("contained") == len(feasible) == 78
    assert all(ia.contains(x) for x in feasible)
    assert lifted.stats.hull_updates == 0 and lifted.stats.hull_rebuilds == 0
    for v in ia.vertices:
        assert max_lifted_violation(qp, v) <= -0.9e-6
    # containment by distance agrees with the hull of the same vertices
    h = InnerApproximation.from_vertices(LiftedPolytope(qp), ia.vertices)
    for x in rng.uniform([0.09, -1.2], [0.13, 0.2], size=(400, 2)):
        if abs(h.violation(x)) > 1e-7:
            assert ia.contains(x) == h.contains(x), x


def test_vertex_form_in_8d_reaches_interior_points_and_refuses_outside_ones():
    """A box C = [-1, 1]^(2+8) (u free of x): X_f is the cube [-1, 1]^8 tightened by the margin.
    Growth reaches random interior points within 4 n steps or by adding the sample itself, a
    point outside is not reached and the region stays inside the cube."""
    qp = _box(2, 8)
    lifted = LiftedPolytope(qp)
    rng = np.random.default_rng(5)
    ia = InnerApproximation.initialize(lifted, np.zeros(8), rng, form="vertices")
    pts = rng.uniform(-0.95, 0.95, size=(40, 8))
    outcomes = [ia.grow(x, x_feasible=True) for x in pts]
    assert outcomes == ["contained"] * 40
    assert all(ia.contains(x) for x in pts)
    assert np.all(np.abs(ia.vertices) <= 1.0 - 0.9e-6)
    assert lifted.stats.sample_vertices <= 40
    outside = np.full(8, 1.5)
    assert ia.grow(outside, x_feasible=True) == "not_reached"
    assert not ia.contains(outside)
    # distance: exact for a point straight out of a face of the (grown) cube approximation
    d, p = ia.nearest(np.r_[3.0, np.zeros(7)])
    assert 2.0 <= d <= 3.0 and np.all(np.abs(p) <= 1.0)


def test_region_form_choice():
    from modemap.inner_approximation import resolve_form

    assert resolve_form(None, 2) == "halfspaces" and resolve_form("auto", 3) == "halfspaces"
    assert resolve_form("auto", 4) == "vertices" and resolve_form("halfspaces", 8) == "halfspaces"
    with pytest.raises(ValueError, match="region form"):
        resolve_form("boxes", 2)
