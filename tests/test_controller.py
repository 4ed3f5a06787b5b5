"""The Python reference Algorithm 1 on maps/pendulum.modemap: from the 17 states of the paper's
Fig. 6 it drives the pendulum to the origin at a cost never more than a small margin above exact
hybrid MPC; the QP order, the budget and every fallback behave as documented."""
from pathlib import Path

import numpy as np
import pytest

from modemap.controller import ExactController, ReferenceController, run_closed_loop
from modemap.coverage import EnumerationOracle
from modemap.map_file import read_map
from modemap.systems import pendulum

ROOT = Path(__file__).resolve().parents[1]
PENDULUM_MAP = ROOT / "maps" / "pendulum.modemap"
STEPS = 300
#: approximate closed-loop cost <= exact * (1 + COST_MARGIN)
COST_MARGIN = 1e-3


@pytest.fixture(scope="module")
def mmap():
    return read_map(PENDULUM_MAP)


@pytest.fixture(scope="module")
def exact_runs(mmap):
    prob = mmap.problem
    ex = ExactController(prob, EnumerationOracle(prob))
    return [run_closed_loop(prob, ex, x0, STEPS) for x0 in pendulum.FIG6_STATES]


def test_fig6_states_reach_the_origin_at_no_more_than_exact_cost(mmap, exact_runs):
    prob = mmap.problem
    ctl = ReferenceController(mmap)
    worst = -np.inf
    for x0, ex in zip(pendulum.FIG6_STATES, exact_runs):
        run = run_closed_loop(prob, ctl, x0, STEPS)
        assert not run.error and not ex.error
        assert all(s.fallback is None for s in run.steps)
        assert all(not s.uncovered for s in run.steps)
        assert np.linalg.norm(run.states[-1]) < 1e-3
        assert run.cost <= ex.cost * (1 + COST_MARGIN), (x0, run.cost, ex.cost)
        worst = max(worst, run.cost / ex.cost - 1)
    assert worst <= 1e-9          # with all QPs the map never loses against exact MPC here


def test_one_qp_per_step_is_still_stabilizing(mmap):
    prob = mmap.problem
    ctl = ReferenceController(mmap, max_qps=1)
    for x0 in pendulum.FIG6_STATES:
        run = run_closed_loop(prob, ctl, x0, STEPS)
        assert not run.error
        assert all(s.qps_solved == 1 for s in run.steps)
        assert all(s.shifted_chosen for s in run.steps[1:])      # Theorem 1: the shift is feasible
        costs = [s.cost for s in run.steps]
        # the optimal cost of the shifted sequence decreases along the run (Lyapunov function)
        assert all(b <= a + 1e-7 for a, b in zip(costs, costs[1:]))
        assert np.linalg.norm(run.states[-1]) < 1e-2


def in_cost_order(bounds, costs):
    """Candidates whose bound is their cost (unconstrained minimizer feasible) first, each group by
    increasing bound."""
    tight = [np.isfinite(c) and abs(c - b) <= 1e-7 * (1 + abs(c)) for b, c in zip(bounds, costs)]
    split = tight.index(False) if False in tight else len(tight)
    return (not any(tight[split:]) and bounds[:split] == sorted(bounds[:split])
            and bounds[split:] == sorted(bounds[split:]))


def test_qp_order_shifted_first_then_candidate_order(mmap):
    x = np.array([0.095, 0.1])
    cands = ReferenceController(mmap).candidates(x)
    assert cands == [0, 14, 15, 16]
    by_map = ReferenceController(mmap, order="map").step(x)
    assert by_map.n_candidates == 4 and by_map.qp_indices == cands   # tau = 0: map order, no shift
    # the "interval" (default) and "cost" orders: their bounds (J_z raised by the dual cuts)
    # prune 14 once 0 is solved; map order's bound J_z(x) does not
    assert by_map.qps_pruned == 0
    unconstrained = {k: ReferenceController(mmap, order="map").bound(mmap.sequences[k].z, x)
                     for k in cands}
    for order in ("interval", "cost"):
        step = ReferenceController(mmap, order=order).step(x)
        assert step.qp_indices == [0, 15, 16] and step.qps_pruned == 1, (order, step.qp_indices)
        assert step.cost == by_map.cost
        assert all(unconstrained[k] - 1e-9 <= b <= c + 1e-9 * abs(c)
                   for k, b, c in zip(step.qp_indices, step.qp_bounds, step.qp_costs))
        assert any(b > unconstrained[k] + 1e-6 for k, b in zip(step.qp_indices, step.qp_bounds))
    ctl = ReferenceController(mmap, order="cost")
    first = ctl.step(x)
    assert first.qp_indices[0] == 0                  # 0 (1^10): its unconstrained minimizer is feasible
    assert in_cost_order(first.qp_bounds, first.qp_costs)
    assert first.cost == min(first.qp_costs) and by_map.cost == first.cost
    x1, _ = mmap.problem.system.step(x, first.u)
    second = ctl.step(x1)
    assert second.qp_indices[0] == -1                           # the shifted sequence first
    shifted = first.z[1:] + (0,)
    assert all(mmap.sequences[k].z != shifted for k in second.qp_indices[1:])
    assert second.qps_solved == len(second.qp_indices)
    assert in_cost_order(second.qp_bounds[1:], second.qp_costs[1:])
    assert ReferenceController(mmap, max_qps=2).step(x).qps_solved == 2
    with pytest.raises(ValueError, match="order"):
        ReferenceController(mmap, order="random")


def test_bound_is_the_unconstrained_minimum(mmap):
    """J_z(x) equals min_u q_z(u, x) (the stationary point), and lies below the QP's optimum."""
    from modemap.qp import solve_condensed

    ctl = ReferenceController(mmap, order="map")      # ("interval" and "cost" add the dual cuts)
    rng = np.random.default_rng(3)
    for k in range(len(mmap.sequences)):
        qp = ctl.stored_qps[k]
        x = rng.uniform(*mmap.problem.sample_box)
        u_star = -np.linalg.solve(qp.H, qp.F @ x + qp.f)
        assert abs(ctl.bound(qp.z, x) - qp.cost(u_star, x)) <= 1e-8 * max(1.0, abs(qp.cost(u_star, x)))
        sol = solve_condensed(qp, x)
        if sol.solved:
            assert ctl.bound(qp.z, x) <= sol.cost + 1e-9 * sol.cost


def test_duplicate_sequences_are_one_candidate(mmap):
    """A mode sequence stored with several regions is one candidate, named by its first region."""
    from modemap.map_file import ModeSequenceMap, StoredSequence
    from modemap.polytope import Polytope

    s0 = mmap.sequences[0]
    box = Polytope.from_box(*mmap.problem.sample_box)
    lo, hi = mmap.problem.sample_box
    V = np.array([[a, b] for a in (lo[0], hi[0]) for b in (lo[1], hi[1])])
    dup = ModeSequenceMap(mmap.problem, [s0, StoredSequence(s0.z, box, V), mmap.sequences[1],
                                         StoredSequence(s0.z, box, V)], mmap.metadata)
    x = s0.vertices.mean(axis=0)
    ctl = ReferenceController(dup, order="map")
    assert ctl.candidates(x)[:2] == [0, 1] and ctl.owner == [0, 0, 2, 0]
    r = ctl.step(x)
    assert 0 in r.qp_indices and 1 not in r.qp_indices and 3 not in r.qp_indices
    y = np.array([0.0, -0.9])                    # only the box copies of s0 contain y
    assert ctl.candidates(y)[:2] == [1, 3] and ctl.ordered_candidates(y)[0][0] == 1
    assert r.n_candidates == len(set(r.qp_indices))


def test_fallbacks_in_order(mmap):
    prob = mmap.problem
    ctl = ReferenceController(mmap)
    # tau = 0, outside every region and outside X_g: safe default
    r = ctl.step(np.array([0.12, 1.0]))
    assert r.uncovered and r.fallback == "safe_default" and np.array_equal(r.u, [0.0])
    assert r.z is None and r.cost == np.inf
    # inside X_g with no plan and no QP allowed to succeed: LQR
    ctl.reset()
    x = np.array([0.001, 0.0])
    assert prob.terminal_set.contains(x)
    empty = ReferenceController(type(mmap)(prob, [], mmap.metadata))
    r = empty.step(x)
    assert r.fallback == "lqr" and np.allclose(r.u, prob.K @ x)
    # a bad state raises ValueError naming x and changes nothing (issue 25: one rule for the
    # library API); a period without a usable state is answered by fallback(): after a valid
    # step, the shifted plan's next input
    ctl.reset()
    ok = ctl.step(np.array([0.05, 0.2]))
    plan = (ctl.plan_z, ctl.plan_u.copy(), ctl.plan_remaining)
    for bad, what in (([np.nan, 0.0], r"x\[0\] is not finite \(nan\)"),
                      ([0.0, -np.inf], r"x\[1\] is not finite \(-inf\)"),
                      ([0.0, 0.0, 0.0], "x has 3 entries, the map's state has 2")):
        with pytest.raises(ValueError, match=what):
            ctl.step(np.array(bad))
    assert ctl.plan_z == plan[0] and ctl.plan_remaining == plan[2]
    np.testing.assert_array_equal(ctl.plan_u, plan[1])
    r = ctl.fallback()
    assert r.state_refused and r.fallback == "shifted_plan"
    assert r.z == ok.z[1:] + (0,)
    assert np.allclose(r.u, ctl.plan_u[0])
    # a disturbance to an infeasible state: the shifted plan again, at most N - 1 times in a row
    fallbacks = [ctl.step(np.array([0.12, 1.0])).fallback for _ in range(prob.N)]
    assert fallbacks == ["shifted_plan"] * (prob.N - 2) + ["safe_default"] * 2
    with pytest.raises(ValueError, match="max_qps"):
        ReferenceController(mmap, max_qps=0)


def test_cpp_core_matches_the_reference(mmap):
    core = pytest.importorskip("modemap.core")
    cpp = core.Controller(core.load_map(str(PENDULUM_MAP)), max_qps=0)
    ref = ReferenceController(mmap)
    prob = mmap.problem
    for x0 in pendulum.FIG6_STATES[::4]:
        cpp.reset()
        ref.reset()
        x = x0.copy()
        for _ in range(60):
            a, b = ref.step(x), cpp.step(x)
            assert a.z == b["z"] and a.qp_indices == list(b["qp_indices"])
            assert np.allclose(a.u, b["u"], atol=1e-6)
            x, _ = prob.system.step(x, a.u)


def test_cli_simulate_json(capsys):
    import json

    from modemap.cli import main

    assert main(["simulate", str(PENDULUM_MAP), "--x0", "0.095,-0.5", "--steps", "50",
                 "--max-qps", "2", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["steps"] == 50 and len(obj["states"]) == 51 and obj["fallbacks"] == {}
    assert obj["mode_sequences"][0] == [1] * 10
    assert main(["simulate", str(PENDULUM_MAP), "--x0", "0.1", "--steps", "5"]) == 2
    assert "has 1 entries" in capsys.readouterr().err


def test_vertex_form_map_gives_the_same_closed_loops(mmap):
    """The pendulum map with every region in vertex form (conv(vertices): the same 2-D sets) runs
    the Fig. 6 closed loops to the same states and costs as the halfspace map (membership through
    modemap.core.in_hull)."""
    pytest.importorskip("modemap.core")
    from modemap.map_file import with_vertex_form

    prob = mmap.problem
    vmap = with_vertex_form(mmap)
    a, b = ReferenceController(mmap), ReferenceController(vmap)
    for x0 in pendulum.FIG6_STATES[::2]:
        ra, rb = run_closed_loop(prob, a, x0, 80), run_closed_loop(prob, b, x0, 80)
        assert [s.z for s in ra.steps] == [s.z for s in rb.steps]
        assert [s.n_candidates for s in ra.steps] == [s.n_candidates for s in rb.steps]
        np.testing.assert_array_equal(ra.states, rb.states)
        assert rb.cost == ra.cost and all(not s.uncovered for s in rb.steps)


def test_cli_simulate_prints_steps_only_with_verbose(capsys):
    """Issue 25: without --verbose one summary line (naming the controller), with it one line per
    step before it; --help names the default controller."""
    from modemap.cli import build_parser, main

    args = ["simulate", str(PENDULUM_MAP), "--x0", "0.095,-0.5", "--steps", "20", "--max-qps", "2"]
    assert main(args) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("python controller: total cost"), out
    assert main(args + ["--verbose"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 21 and out[0].startswith("t=   0") and "total cost" in out[-1]
    sim = build_parser()._subparsers._group_actions[0].choices["simulate"]
    assert "(the default)" in " ".join(sim.format_help().split())
