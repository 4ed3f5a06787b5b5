"""The fast exact oracle (modemap.condensed_miqp, the default of solve_miqp) against independent
exact answers: enumeration of every mode sequence's QP (pendulum, a user system), SCIP and the
SCIP-proven optima of the three Fig. 7 humanoid states; honest statuses (infeasible, time limit
with incumbent and bound); incumbents never change the answer."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from modemap import condensed_miqp
from modemap.condensing import condense
from modemap.coverage import EnumerationOracle
from modemap.hybrid_mpc import resolve_choice, solve_miqp
from modemap.qp import solve_condensed
from modemap.systems import humanoid as humanoid_mod
from modemap.systems import load_problem

TWO_CARTS = str(Path(__file__).parent / "data" / "two_carts_system.py")
# optimal costs proven by SCIP (convex-hull formulation through cvxpy; docs/benchmarks.md)
FIG7_OPTIMA = {"table_top": (28.17669584, "3344333333"), "table_side": (20.29494762, "1155111111"),
               "wall": (22.38769512, "1112211111")}


def seq(z):
    return "".join(str(i + 1) for i in z)


def _agree_with_enumeration(problem, states):
    enum = EnumerationOracle(problem)
    n_feasible = 0
    for x in states:
        ref = enum(x)
        got = solve_miqp(problem, x)
        assert got.status == ("optimal" if ref.z is not None else "infeasible"), x
        if ref.z is None:
            assert got.z is None and got.cost == np.inf
            continue
        n_feasible += 1
        assert got.cost == pytest.approx(ref.cost, rel=1e-6, abs=1e-9), x
        assert got.bound <= got.cost + 1e-9 and got.bound >= got.cost - 1e-6 * got.cost
        # the returned sequence is optimal: its own QP has the optimal cost
        qp = solve_condensed(condense(problem, got.z), x)
        assert qp.solved and qp.cost == pytest.approx(ref.cost, rel=1e-6, abs=1e-9)
    return n_feasible


def test_pendulum_agrees_with_enumeration_of_all_1024_sequences(pendulum):
    rng = np.random.default_rng(8)
    lo, hi = pendulum.sample_box
    states = list(rng.uniform(lo, hi, size=(50, 2))) + [np.array([0.095, -0.5 + 0.05 * i])
                                                        for i in range(0, 17, 4)]
    n_feasible = _agree_with_enumeration(pendulum, states)
    assert 15 <= n_feasible < len(states)   # both feasible and infeasible states were checked


def test_user_system_with_three_modes_and_four_states_agrees_with_enumeration():
    prob = load_problem(TWO_CARTS)
    assert (prob.n, prob.m, prob.system.n_modes) == (4, 2, 3)
    rng = np.random.default_rng(1)
    lo, hi = prob.sample_box
    n_feasible = _agree_with_enumeration(prob, list(rng.uniform(lo, hi, size=(40, 4))))
    assert n_feasible >= 15


def test_user_system_agrees_with_the_lifted_convex_hull_branch_and_bound():
    prob = load_problem(TWO_CARTS)
    enum = EnumerationOracle(prob)
    rng = np.random.default_rng(5)
    feasible = [x for x in rng.uniform(*prob.sample_box, size=(30, 4)) if enum(x).z is not None]
    assert len(feasible) >= 3
    for x in feasible[:3]:
        a = solve_miqp(prob, x)
        b = solve_miqp(prob, x, formulation="convex-hull", solver="bnb", time_limit=120)
        assert a.status == b.status == "optimal"
        assert a.cost == pytest.approx(b.cost, rel=1e-6)


@pytest.mark.parametrize("name", list(FIG7_OPTIMA))
def test_humanoid_fig7_states_proven_optimal(humanoid, name):
    cost, z = FIG7_OPTIMA[name]
    r = solve_miqp(humanoid, humanoid_mod.FIG7_STATES[name], time_limit=300)
    assert r.status == "optimal" and r.formulation == "condensed" and r.solver == "daqp"
    assert r.cost == pytest.approx(cost, rel=1e-6)
    assert seq(r.z) == z
    assert r.bound == pytest.approx(r.cost, rel=1e-9)


@pytest.mark.parametrize("state", ["wall", "table_side"])
def test_humanoid_state_agrees_with_scip(state):
    """SCIP on the convex-hull formulation, an independent model and solver, on the humanoid with
    a 4-step horizon (the same system, costs and terminal set; SCIP needs 1.5 min at N = 10)."""
    pytest.importorskip("pyscipopt", reason="SCIP (PySCIPOpt) is the cross-check solver")
    short = humanoid_mod.problem(N=4)
    x = humanoid_mod.FIG7_STATES[state]
    scip = solve_miqp(short, x, formulation="convex-hull", solver="scip", time_limit=600)
    ours = solve_miqp(short, x)
    assert scip.status == "optimal", scip.message
    assert ours.status == "optimal" and len(ours.z) == 4
    assert ours.cost == pytest.approx(scip.cost, rel=1e-6)
    assert ours.z == scip.z


def test_infeasible_states_are_proven_infeasible(humanoid, pendulum):
    # outside every domain: the reachable boxes prove it with no QP at all
    x = np.array(humanoid_mod.FIG7_STATES["wall"], dtype=float)
    x[4] = 0.5   # body far outside its box
    r = solve_miqp(humanoid, x)
    assert r.status == "infeasible" and r.z is None and r.nodes == 0
    # inside the domains but unable to reach X_g (enumeration agrees): pendulum at full speed
    x = np.array([0.1, 1.0])
    assert EnumerationOracle(pendulum)(x).z is None
    assert solve_miqp(pendulum, x).status == "infeasible"


def test_time_limit_gives_incumbent_and_a_valid_bound(humanoid):
    cost, _ = FIG7_OPTIMA["table_top"]
    r = condensed_miqp.solve(humanoid, humanoid_mod.FIG7_STATES["table_top"], time_limit=1e-3)
    assert r.status == "time_limit"
    assert r.bound <= cost + 1e-6          # a lower bound of the proven optimum
    assert r.z is not None                  # the root relaxation's roundings give an incumbent
    assert r.cost >= cost - 1e-6
    qp = solve_condensed(condense(humanoid, r.z), humanoid_mod.FIG7_STATES["table_top"])
    assert qp.solved and qp.cost == pytest.approx(r.cost, rel=1e-9)
    # through solve_miqp the status stays time_limit (never reported as optimal)
    res = solve_miqp(humanoid, humanoid_mod.FIG7_STATES["table_top"], time_limit=1e-3)
    assert res.status == "time_limit" and res.bound <= cost + 1e-6


def test_incumbents_never_change_the_answer(pendulum, humanoid):
    x = humanoid_mod.FIG7_STATES["table_side"]
    cost, z = FIG7_OPTIMA["table_side"]
    for inc in ([tuple(int(c) - 1 for c in z)], [(0,) * 10], [(4,) * 10], [(1, 2)], [(9,) * 10]):
        r = solve_miqp(humanoid, x, incumbents=inc)
        assert r.status == "optimal" and r.cost == pytest.approx(cost, rel=1e-6), inc
    r = solve_miqp(pendulum, [0.095, 0.3], incumbents=[(1,) * 10])
    assert r.status == "optimal" and r.cost == pytest.approx(
        EnumerationOracle(pendulum)([0.095, 0.3]).cost, rel=1e-6)


def test_formulation_and_solver_pairs():
    assert resolve_choice(None, None) == ("condensed", "daqp")
    assert resolve_choice(None, "scip") == ("convex-hull", "scip")
    assert resolve_choice("bigm", None) == ("bigm", "bnb")
    with pytest.raises(ValueError, match="cannot be solved by 'scip'"):
        resolve_choice("condensed", "scip")
    with pytest.raises(ValueError, match="cannot be solved by 'daqp'"):
        resolve_choice("bigm", "daqp")


def test_solve_cli_reports_the_bound_and_refuses_a_bad_time_limit():
    exe = [sys.executable, "-m", "modemap.cli"]
    out = subprocess.run(exe + ["solve", "humanoid", "--x0=0,0,0,0,0,0,1,-0.5", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    obj = json.loads(out.stdout)
    assert obj["status"] == "optimal" and obj["solver"] == "daqp"
    assert obj["cost"] == pytest.approx(FIG7_OPTIMA["wall"][0], rel=1e-6)
    assert obj["bound"] == pytest.approx(obj["cost"], rel=1e-9)
    for bad in ("-1", "nan", "0"):
        out = subprocess.run(exe + ["solve", "pendulum", "--x0=0.1,0", "--time-limit", bad],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 2 and "--time-limit" in out.stderr, out.stderr


def test_a_problem_with_its_oracle_model_pickles_for_worker_processes(pendulum):
    import pickle

    x = [0.095, 0.3]
    first = solve_miqp(pendulum, x)                 # builds and caches the C++ model
    copy = pickle.loads(pickle.dumps(pendulum))     # what Dask and process pools send
    again = solve_miqp(copy, x)
    assert again.status == "optimal" and again.cost == pytest.approx(first.cost, rel=1e-12)


def _trajectory(problem, z, x0, u):
    """(x_t, u_t), t < N, of the mode sequence z from x0 under the stacked input u."""
    m, out, x = problem.m, [], np.asarray(x0, dtype=float)
    for t, i in enumerate(z):
        md = problem.system.modes[i]
        ut = u[t * m:(t + 1) * m]
        out.append(np.concatenate([x, ut]))
        x = md.A @ x + md.B @ ut + md.c
    return out


def _inside(boxes, z, traj, tol=1e-7):
    return all(boxes["alive"][t][i] and np.all(v >= boxes["lo"][t][i] - tol)
               and np.all(v <= boxes["hi"][t][i] + tol) for t, (i, v) in enumerate(zip(z, traj)))


@pytest.mark.parametrize("system", ["two_carts", "pendulum"])
def test_reachable_boxes_contain_every_feasible_trajectory(system, pendulum):
    """The forward-backward boxes (and the boxes of a whole sequence, which screen the local
    search) contain (x_t, u_t) of every feasible solution met: feasible sequences' QP optima,
    optimal sequences included, at random states; they never prune a feasible sequence."""
    prob = load_problem(TWO_CARTS) if system == "two_carts" else pendulum
    native = condensed_miqp.get_model(prob).native
    enum = EnumerationOracle(prob)
    rng = np.random.default_rng(3)
    s, N = prob.system.n_modes, prob.N
    checked = optimal = 0
    for x in rng.uniform(*prob.sample_box, size=(25, prob.n)):
        root = native.reach(x)
        best = enum(x)
        if best.z is None:
            continue
        assert root["feasible"]
        seqs = [tuple(best.z)] + [tuple(rng.integers(s, size=N)) for _ in range(40)] + \
            [(0,) * N, (s - 1,) * (N // 2) + (0,) * (N - N // 2)]
        for k, z in enumerate(seqs):
            qp = solve_condensed(condense(prob, z), x)
            if not qp.solved:
                continue
            traj = _trajectory(prob, z, x, qp.u)
            assert _inside(root, z, traj), (x, z)
            own = native.reach(x, list(z))
            assert own["feasible"] and _inside(own, z, traj), (x, z)
            checked += 1
            optimal += k == 0
    assert optimal >= 8 and checked >= 30


def test_backward_passes_shrink_the_boxes_and_keep_the_optimum(humanoid):
    """On the humanoid the backward passes (dynamics rows against the next step's box) shrink
    the forward boxes; the Fig. 7 optima stay inside, and the oracle's answers do not change."""
    native = condensed_miqp.get_model(humanoid).native
    for name, (cost, zs) in FIG7_OPTIMA.items():
        x = humanoid_mod.FIG7_STATES[name]
        z = tuple(int(c) - 1 for c in zs)
        fwd, fb = native.reach(x, [], 1), native.reach(x)
        assert fwd["feasible"] and fb["feasible"]
        width = lambda b: sum(float(np.sum(b["hi"][t][i] - b["lo"][t][i]))  # noqa: E731
                              for t in range(humanoid.N) for i in range(humanoid.system.n_modes)
                              if b["alive"][t][i])
        shrunk = 0
        for t in range(humanoid.N):          # forward-backward boxes lie inside the forward ones
            for i in range(humanoid.system.n_modes):
                if fb["alive"][t][i]:
                    assert fwd["alive"][t][i]
                    assert np.all(fb["lo"][t][i] >= fwd["lo"][t][i] - 1e-12)
                    assert np.all(fb["hi"][t][i] <= fwd["hi"][t][i] + 1e-12)
                    shrunk += float(np.sum(fb["hi"][t][i] - fb["lo"][t][i])) < \
                        float(np.sum(fwd["hi"][t][i] - fwd["lo"][t][i])) - 1e-3
        assert shrunk >= 10 and width(fb) < 0.99 * width(fwd), name
        qp = solve_condensed(condense(humanoid, z), x)
        assert qp.solved and qp.cost == pytest.approx(cost, rel=1e-6)
        assert _inside(fb, z, _trajectory(humanoid, z, x, qp.u)), name
    with pytest.raises(ValueError, match="passes"):
        native.reach(humanoid_mod.FIG7_STATES["wall"], [], 0)
    with pytest.raises(ValueError, match="prefix"):
        native.reach(humanoid_mod.FIG7_STATES["wall"], [7])


def test_tightened_model_without_heuristics_agrees_with_the_plain_big_m_model(pendulum):
    """The tightening alone (reachable boxes, mode pruning, multiple big-M constants; no root
    heuristics, no incumbents, which find the optimum even under an invalid tightening) against
    the plain big-M model (domain boxes, every mode at every step) on 200 seeded pendulum states:
    the same status and optimal cost. Big-M constants 10 % too small cut off optima here."""
    rng = np.random.default_rng(21)
    lo, hi = pendulum.sample_box
    feasible = 0
    for x in rng.uniform(lo, hi, size=(200, 2)):
        tight = condensed_miqp.solve(pendulum, x, tighten=True, heuristics=False)
        plain = condensed_miqp.solve(pendulum, x, tighten=False, heuristics=False)
        assert tight.status == plain.status, (x.tolist(), tight.status, plain.status)
        if plain.status != "optimal":
            assert plain.status == "infeasible", (x.tolist(), plain.message)
            continue
        feasible += 1
        assert tight.cost == pytest.approx(plain.cost, rel=1e-6, abs=1e-9), x.tolist()
    assert 40 <= feasible < 200, feasible
