"""Exact hybrid MPC (2): formulations agree, condensing agrees, Theorem 1 holds in closed loop."""
import numpy as np
import pytest

from modemap.condensing import condense
from modemap.hybrid_mpc import fixed_sequence_objective, solve_miqp
from modemap.qp import solve_condensed
from modemap.simulation import closed_loop, exact_mpc_policy
from modemap.systems import humanoid as humanoid_mod
from modemap.systems import pendulum as pendulum_mod


@pytest.fixture(scope="module")
def fig6_solutions(pendulum):
    return {f: [solve_miqp(pendulum, x0, formulation=f) for x0 in pendulum_mod.FIG6_STATES]
            for f in ("convex-hull", "bigm")}


def test_fig6_states_same_cost_with_both_formulations(fig6_solutions):
    ch, bm = fig6_solutions["convex-hull"], fig6_solutions["bigm"]
    assert all(r.status == "optimal" for r in ch + bm)
    for a, b in zip(ch, bm):
        assert a.cost == pytest.approx(b.cost, rel=1e-6)
    costs = np.array([r.cost for r in ch])
    # the states moving toward the wall (larger x2) end up in contact, the others never touch it
    seqs = ["".join(str(i + 1) for i in r.z) for r in ch]
    assert seqs[0] == "1" * 10 and "2" in seqs[-1]
    assert costs.min() == pytest.approx(1.5861, rel=1e-4)  # x0 = (0.095, -0.3)
    assert costs[-1] == pytest.approx(146.3005, rel=1e-4)


def test_fixed_optimal_sequence_condensed_qp_gives_the_miqp_cost(pendulum, fig6_solutions):
    for x0, r in list(zip(pendulum_mod.FIG6_STATES, fig6_solutions["bigm"]))[::3]:
        qp = solve_condensed(condense(pendulum, r.z), x0)
        assert qp.solved and qp.cost == pytest.approx(r.cost, rel=1e-9)
        # the MIQP formulation itself with the binaries fixed: independent of condensing
        for f in ("convex-hull", "bigm"):
            assert fixed_sequence_objective(pendulum, r.z, x0, f) == pytest.approx(qp.cost, rel=1e-6)
        # and the returned trajectory obeys the dynamics of the returned modes
        for t, i in enumerate(r.z):
            np.testing.assert_allclose(pendulum.system.modes[i].step(r.x[t], r.u[t]), r.x[t + 1],
                                       atol=1e-9)


def test_exact_closed_loop_converges_with_decreasing_cost(pendulum):
    policy = exact_mpc_policy(pendulum)
    for x0 in (pendulum_mod.FIG6_STATES[0], pendulum_mod.FIG6_STATES[-1]):
        res = closed_loop(pendulum, policy, x0, steps=150)
        assert res.stopped == "" and res.steps == 150
        V = np.array([info["cost"] for info in res.infos])
        # Theorem 1: V(x_{t+1}) <= V(x_t) - |x_t|_Q^2 - |u_t|_R^2
        decrease = V[:-1] - V[1:]
        stage = np.array([x @ pendulum.Q @ x + u @ pendulum.R @ u
                          for x, u in zip(res.states[:-2], res.inputs[:-1])])
        assert np.all(decrease >= stage - 1e-6 * V[:-1])
        assert np.linalg.norm(res.states[-1]) < 0.01
        assert V[-1] < 1e-2 * V[0]


def test_infeasible_state_reports_infeasible(pendulum):
    r = solve_miqp(pendulum, [0.12, 1.0])
    assert r.status == "infeasible" and r.z is None and r.cost == np.inf


def test_bad_states_are_refused(pendulum):
    with pytest.raises(ValueError, match="3 entries, the system has state dimension 2"):
        solve_miqp(pendulum, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="NaN"):
        solve_miqp(pendulum, [np.nan, 0.0])
    with pytest.raises(ValueError, match="unknown formulation"):
        solve_miqp(pendulum, [0.0, 0.0], formulation="lifted")


def test_humanoid_fig7_state_gives_a_feasible_incumbent_within_the_time_limit(humanoid):
    x0 = humanoid_mod.FIG7_STATES["wall"]
    r = solve_miqp(humanoid, x0, formulation="convex-hull", time_limit=20)
    assert r.status in ("optimal", "time_limit") and r.has_solution
    assert r.solve_time_s < 40
    # the incumbent is a real solution of (2): dynamics, domains and terminal set hold
    for t, i in enumerate(r.z):
        md = humanoid.system.modes[i]
        assert md.domain.contains(np.concatenate([r.x[t], r.u[t]]), tol=1e-6)
        np.testing.assert_allclose(md.step(r.x[t], r.u[t]), r.x[t + 1], atol=1e-8)
    assert humanoid.terminal_set.contains(r.x[-1], tol=1e-6)
    assert 1 in r.z  # a push toward the wall uses the wall contact mode (lh1, rh0)


def test_gurobi_without_a_usable_license_is_an_error_status_not_a_crash(pendulum):
    try:
        import gurobipy  # noqa: F401
        pytest.skip("gurobipy is installed here; this test checks the missing-solver path")
    except ImportError:
        pass
    r = solve_miqp(pendulum, pendulum_mod.FIG6_STATES[0], solver="gurobi")
    assert r.status == "error" and r.z is None
    assert "Gurobi failed" in r.message and "GUROBI" in r.message.upper()


def test_perspective_formulation_gives_the_same_optimum(pendulum, fig6_solutions):
    for x0, r in list(zip(pendulum_mod.FIG6_STATES, fig6_solutions["convex-hull"]))[::4]:
        p = solve_miqp(pendulum, x0, formulation="perspective")
        assert p.status == "optimal" and p.cost == pytest.approx(r.cost, rel=1e-6)
        # with the binaries fixed, the cone relaxation is exact: the condensed QP's cost
        assert fixed_sequence_objective(pendulum, r.z, x0, "perspective") == pytest.approx(r.cost, rel=1e-6)


def test_solve_tells_a_state_outside_every_domain_from_one_that_cannot_reach_x_g(capsys):
    """Issue 25: `modemap solve` at an infeasible x0 says why: in no mode's domain (the closest
    mode and the constraint it violates, by how much), or in a domain but with no mode sequence
    reaching X_g within N steps."""
    import json

    from modemap.cli import main

    assert main(["solve", "pendulum", "--x0=5,0"]) == 0
    out = capsys.readouterr().out
    assert ("x0 lies in no mode's domain: the closest is mode 2 (wall), whose constraint q <= 0.12 "
            "(row 1 of its domain) x0 violates by 4.88") in out
    assert main(["solve", "pendulum", "--x0=0.0,0.999", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["status"] == "infeasible"
    assert obj["reason"] == ("no mode sequence reaches the terminal set X_g within N = 10 steps from "
                             "x0 (x0 lies in the domain of mode 1 (free))")
