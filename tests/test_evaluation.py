"""modemap.evaluation: covered test states, exact hybrid MPC by enumeration through the C++ core,
closed loops on modemap.simulation's stepper, and the paper's loss table."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from modemap import evaluation
from modemap.hybrid_mpc import solve_miqp
from modemap.map_file import read_map

core = pytest.importorskip("modemap.core")
MAP = Path(__file__).resolve().parents[1] / "maps" / "pendulum.modemap"


@pytest.fixture(scope="module")
def mmap():
    return read_map(MAP)


def test_covered_states_keep_the_given_ones_first_and_are_covered(mmap):
    first = [np.array([0.01, 0.0])]
    X = evaluation.covered_states(mmap, 12, seed=4, first=first)
    assert len(X) == 13 and np.array_equal(X[0], first[0])
    assert all(mmap.candidates(x) for x in X[1:])
    again = evaluation.covered_states(mmap, 12, seed=4, first=first)
    assert all(np.array_equal(a, b) for a, b in zip(X, again))        # seeded


def test_the_enumeration_controller_is_exact_hybrid_mpc(mmap, tmp_path):
    enum = evaluation.enumeration_controller(mmap, tmp_path)
    X, exact, _ = evaluation.feasible_states(mmap.problem, 6, seed=3)
    for x, r in zip(X, exact):
        enum.reset()
        assert enum.step(x)["cost"] == pytest.approx(r.cost, rel=1e-6, abs=1e-9)
    assert evaluation.enumeration_controller(mmap, tmp_path, limit=1) is None


def test_closed_loop_costs_are_the_stage_costs_of_the_stepped_loop(mmap):
    prob = mmap.problem
    ctrl = core.Controller(evaluation.core_map(MAP), max_qps=0)
    x0s = evaluation.covered_states(mmap, 3, seed=1)
    costs = evaluation.closed_loop_costs(prob, ctrl, x0s, 15)
    for x0, c in zip(x0s, costs):          # the same loop stepped by hand
        ctrl.reset()
        x, total = np.array(x0), 0.0
        for _ in range(15):
            u = ctrl.step(x)["u"]
            total += float(x @ prob.Q @ x + u @ prob.R @ u)
            x, _ = prob.system.step(x, u)
        assert c == pytest.approx(total, rel=1e-12)
    assert np.all(costs > 0)


def test_loss_table_counts_fallbacks_per_budget(mmap):
    X, exact, _ = evaluation.feasible_states(mmap.problem, 20, seed=8)
    t = evaluation.loss_table(MAP, X, exact, budgets=(1, 0))
    assert t["states"] == 20 and set(t["fallbacks"]) == {"1", "all"}
    assert all(0 <= v <= 20 - t["not_covered"] for v in t["fallbacks"].values())
    assert t["loss_max_pct"]["all"] is not None and t["loss_max_pct"]["all"] < 1e-6
