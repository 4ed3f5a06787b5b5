"""The canonical form of a hull (modemap.convex_hull): a function of the vertex set alone, so that
a resumed, a Dask and a one-run build hold the same bytes whatever order Qhull works in."""
import itertools

import numpy as np
import pytest
from scipy.optimize import linprog

from modemap.convex_hull import HullServer, canonical_hull, canonical_vertices


@pytest.fixture(scope="module")
def server():
    srv = HullServer()
    yield srv
    srv.close()


def _canonical(server, points):
    eq, vx = server.hull(points)
    V = canonical_vertices(points[vx])
    return (V, *canonical_hull(V, eq))


def _in_conv(V, x):
    """x in conv(V) by an LP (weights >= 0 summing to 1)."""
    k = V.shape[0]
    res = linprog(np.zeros(k), A_eq=np.vstack([V.T, np.ones(k)]), b_eq=np.r_[x, 1.0],
                  bounds=[(0, None)] * k, method="highs")
    return res.status == 0


@pytest.mark.parametrize("n", [2, 3])
def test_same_vertex_set_in_any_order_with_interior_points_gives_the_same_bytes(server, n):
    rng = np.random.default_rng(n)
    outer = rng.standard_normal((25, n))
    V0, D0, d0 = _canonical(server, outer)
    inner = V0.mean(axis=0) + 0.1 * rng.uniform(-1, 1, (30, n))   # interior points, dropped
    for trial in range(5):
        pts = np.vstack([outer, inner])[rng.permutation(55)]
        V, D, d = _canonical(server, pts)
        assert V.tobytes() == V0.tobytes()
        assert D.tobytes() == D0.tobytes() and d.tobytes() == d0.tobytes()


def test_a_pendulum_region_that_qhull_returns_in_three_ways_is_one(server):
    """Region 28 of the facet-budget pendulum build: Qhull gives its four facets in three row
    orders and last bits, by the order of the input and an interior point (the resumed build's
    hull and the one-run build's differed so); the canonical form is one."""
    V = np.array([[0.099999, -0.90303064], [-0.119999, 0.02891132],
                  [0.00152744, 0.78260856], [-0.119999, 0.999999]])
    raw, canon = set(), set()
    for perm in itertools.permutations(range(4)):
        for extra in (None, V.mean(axis=0)):
            P = V[list(perm)] if extra is None else np.vstack([V[list(perm)], extra])
            eq, _ = server.hull(P)
            raw.add(eq.tobytes())
            canon.add(b"".join(a.tobytes() for a in _canonical(server, P)))
    assert len(raw) > 1 and len(canon) == 1


def test_the_canonical_hull_is_the_hull(server):
    rng = np.random.default_rng(5)
    pts = rng.uniform(-1, 1, (40, 3))
    V, D, d = _canonical(server, pts)
    assert np.allclose(np.linalg.norm(D, axis=1), 1.0, atol=1e-14)
    assert np.all(V @ D.T <= d)                        # every vertex inside, exactly
    # each row is a facet: at least n vertices on it, the others strictly inside
    on = np.abs(V @ D.T - d) <= 1e-9
    assert np.all(on.sum(axis=0) >= 3)
    assert np.all(np.all(V @ D.T - d <= 1e-9, axis=1))
    X = rng.uniform(-1.2, 1.2, (300, 3))
    inside = np.all(X @ D.T <= d + 1e-12, axis=1)
    margin = np.max(X @ D.T - d, axis=1)
    for x, ins, m in zip(X, inside, margin):
        if abs(m) > 1e-7:                              # away from the boundary: the LP agrees
            assert ins == _in_conv(V, x), (x, m)
    assert 20 < inside.sum() < 280


def test_coplanar_pieces_of_a_triangulated_facet_are_one_row(server):
    cube = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    eq, vx = server.hull(cube)
    assert eq.shape[0] == 12                           # Qhull triangulates each face in two
    V = canonical_vertices(cube[vx])
    D, d = canonical_hull(V, eq)
    assert D.shape == (6, 3)
    want = {(tuple(r), o) for r, o in zip(np.eye(3), [1, 1, 1])} | \
           {(tuple(-r), 0.0) for r in np.eye(3)}
    got = {(tuple(np.round(r, 12) + 0.0), float(np.round(o, 12))) for r, o in zip(D, d)}
    assert got == want
    # sorted by incident vertices: the facet through vertex 0 (the origin) and its neighbours first
    assert np.all(np.abs(V[0]) == 0) and np.isclose(d[0], 0.0)


def test_canonical_vertices_sorts_and_removes_exact_duplicates():
    P = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 0.0], [0.0, -1.0]])
    V = canonical_vertices(P)
    assert V.tolist() == [[0.0, -1.0], [0.0, 2.0], [1.0, 0.0]]
