"""C++ QP solutions equal the Python reference solve (modemap.qp.solve_condensed): DAQP to cost
relative 1e-6, OSQP (polished) within its tolerance."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import core_maps  # noqa: E402

core = pytest.importorskip("modemap.core")
from modemap.condensing import condense  # noqa: E402
from modemap.map_file import read_map  # noqa: E402
from modemap.qp import solve_condensed  # noqa: E402


@pytest.mark.parametrize("map_path", core_maps.pendulum_maps(), ids=lambda p: p.name)
def test_qp_costs_match_reference(map_path):
    py = read_map(map_path)
    cpp = core.load_map(str(map_path))
    n_checked = 0
    for k, s in enumerate(py.sequences[:60]):
        qp = condense(py.problem, s.z)
        c = s.vertices.mean(axis=0)
        points = [c] + [c + 0.95 * (v - c) for v in s.vertices]
        for x in points:
            ref = solve_condensed(qp, x)
            if not ref.solved:
                continue
            d = core.solve_qp(cpp, list(s.z), x, "daqp")
            assert d["status"] == "solved"
            assert abs(d["cost"] - ref.cost) <= 1e-6 * max(1.0, abs(ref.cost)), (k, x)
            o = core.solve_qp(cpp, list(s.z), x, "osqp")
            assert o["status"] == "solved", (k, x, o)
            assert abs(o["cost"] - ref.cost) <= 1e-4 * max(1.0, abs(ref.cost)), (k, x, o["cost"], ref.cost)
            assert o["violation"] <= 1e-6
            n_checked += 1
    assert n_checked > 20


def test_infeasible_state_is_not_solved():
    path = core_maps.cached_test_maps()["pendulum"]
    cpp = core.load_map(str(path))
    for backend in ("daqp", "osqp"):
        r = core.solve_qp(cpp, list(cpp.sequences[0]), np.array([5.0, 5.0]), backend)
        assert r["status"] != "solved" and r["u"] is None and np.isinf(r["cost"])


@pytest.mark.parametrize("map_name", ["pendulum", "humanoid"])
def test_daqp_unconstrained_shortcut_and_active_set_path_agree_with_reference(map_name):
    """The DAQP backend solves in the deviation from the unconstrained minimizer u*(x): where u*(x)
    is feasible it returns it with 0 iterations and the cost J(x) without calling DAQP; elsewhere
    it runs the active set. Both paths give the reference's u and cost."""
    path = core_maps.cached_test_maps()["pendulum"] if map_name == "pendulum" \
        else Path(__file__).parent.parent / "maps" / "humanoid.modemap"
    py = read_map(path)
    cpp = core.load_map(str(path))
    rng = np.random.default_rng(3)
    paths = {"shortcut": 0, "active set": 0}
    for s in py.sequences[:: max(1, len(py.sequences) // 25)]:
        qp = condense(py.problem, s.z)
        Hi_q = np.linalg.solve(qp.H, np.column_stack([qp.F, qp.f]))
        for scale in (0.002, 0.02, 1.0):
            x = scale * (rng.dirichlet(np.ones(len(s.vertices))) @ s.vertices)
            ref = solve_condensed(qp, x)
            if not ref.solved:
                continue
            d = core.solve_qp(cpp, list(s.z), x, "daqp")
            assert d["status"] == "solved", (s.z, x)
            assert abs(d["cost"] - ref.cost) <= 1e-6 * max(1.0, abs(ref.cost)), (s.z, x)
            assert d["violation"] <= 1e-6
            u_star = -(Hi_q[:, :-1] @ x + Hi_q[:, -1])
            if d["iterations"] == 0:
                paths["shortcut"] += 1
                assert np.max(qp.G @ u_star - qp.w - qp.E @ x) <= 0.0 + 1e-9
                np.testing.assert_allclose(d["u"], u_star, rtol=1e-9, atol=1e-9)
            else:
                paths["active set"] += 1
                assert np.max(qp.G @ u_star - qp.w - qp.E @ x) > 0.0
                assert d["cost"] >= float(u_star @ qp.H @ u_star + 2 * u_star @ (qp.F @ x + qp.f)
                                          + x @ qp.Y @ x + 2 * qp.y @ x + qp.y0) - 1e-9
    assert paths["shortcut"] >= 3 and paths["active set"] >= 3, paths


def test_overflowing_state_is_refused_not_certified():
    """A finite state so large that t - T x or u*(x) overflows: no row can be certified, so the
    DAQP backend answers "nonfinite" (never "solved"); OSQP does not solve it either."""
    path = core_maps.cached_test_maps()["pendulum"]
    cpp = core.load_map(str(path))
    z = list(cpp.sequences[0])
    for scale in (1e306, -1e306):
        x = np.full(cpp.n, scale)
        d = core.solve_qp(cpp, z, x, "daqp")
        assert d["status"] == "nonfinite" and d["u"] is None and np.isinf(d["cost"]), d
        o = core.solve_qp(cpp, z, x, "osqp")
        assert o["status"] != "solved", o
