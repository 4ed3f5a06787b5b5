"""Python mirrors of the mutants an outside mutation run found uncaught (issue 21, "tests that
would catch a refactor's mistakes"): the hull membership's tolerance, the controller's lower
bounds against its QP costs, and the vertices the C++ reader loads."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from modemap.map_file import StoredSequence, read_map

core = pytest.importorskip("modemap.core")
MAPS = Path(__file__).resolve().parents[1] / "maps"


@pytest.mark.parametrize("n", [2, 3, 8])
def test_points_just_outside_a_simplex_facet_are_outside_at_a_smaller_tolerance(n):
    """Points 1e-8 outside a simplex along a facet's normal: outside at tol 1e-9, inside at 1e-7
    (a 100x looser inside test, ynorm <= 100 tol, fails the first assertion), through
    modemap.core.in_hull and the vertex-form StoredSequence.contains that uses it."""
    rng = np.random.default_rng(n)
    V = np.vstack([np.zeros(n), np.eye(n)])            # facet x_1 >= 0 has outward normal -e_1
    # points on that facet (convex weights of the other vertices), then 1e-8 beyond it
    W = rng.dirichlet(np.ones(n), size=20)
    on_facet = W @ V[[0] + list(range(2, n + 1))]
    outside = on_facet - 1e-8 * np.eye(n)[0]
    inside = on_facet + 1e-3 * (V.mean(axis=0) - on_facet)
    assert not np.any(core.in_hull(V, outside, 1e-9))
    assert np.all(core.in_hull(V, outside, 1e-7))
    assert np.all(core.in_hull(V, inside, 1e-9))
    s = StoredSequence((0,), None, V)
    assert [s.contains(x, 1e-9) for x in outside[:5]] == [False] * 5
    assert [s.contains(x, 1e-7) for x in outside[:5]] == [True] * 5


@pytest.mark.parametrize("name", ["pendulum", "humanoid"])
def test_the_cpp_reader_loads_the_vertices_and_regions_read_map_reads(name):
    path = MAPS / f"{name}.modemap"
    if not path.is_file():
        pytest.skip(f"no committed map {path}")
    py, cpp = read_map(path), core.load_map(str(path))
    assert cpp.n_sequences == len(py.sequences)
    for k, s in enumerate(py.sequences):
        A, b, V = cpp.region(k)
        assert tuple(cpp.sequences[k]) == tuple(s.z)
        assert V.shape == s.vertices.shape and np.array_equal(V, s.vertices), k
        if s.region is None:
            assert A.shape == (0, py.problem.n) and cpp.vertex_form(k)
        else:
            assert np.array_equal(A, s.region.A) and np.array_equal(b, s.region.b), k


@pytest.mark.parametrize("order", ["cost", "interval"])
def test_every_qp_bound_is_below_its_cost(order):
    """The lower bound the scan orders and prunes by (J_z(x) raised by the dual cuts) never
    exceeds the QP's cost, at tau = 0 states of the humanoid map and along its closed loops
    (a bound 5 % too high breaks this at many QPs)."""
    path = MAPS / "humanoid.modemap"
    if not path.is_file():
        pytest.skip(f"no committed map {path}")
    mmap = read_map(path)
    cmap = core.load_map(str(path))
    ctrl = core.Controller(cmap, max_qps=0, candidate_order=order)
    rng = np.random.default_rng(3)
    checked = 0
    for k in rng.choice(len(mmap.sequences), size=12, replace=False):
        V = mmap.sequences[int(k)].vertices
        x = rng.dirichlet(np.ones(len(V))) @ V          # inside region k
        ctrl.reset()
        for _ in range(6):                              # tau = 0, then steps with a plan
            r = ctrl.step(x)
            for b, c in zip(r["qp_bounds"], r["qp_costs"]):
                if np.isfinite(c):
                    assert b <= c * (1 + 1e-9) + 1e-9, (order, b, c)
                    checked += 1
            try:
                x, _ = mmap.problem.system.step(x, r["u"])
            except ValueError:
                break
    assert checked >= 50
