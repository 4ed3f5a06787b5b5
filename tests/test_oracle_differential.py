"""The default exact oracle against the definition of (2) on systems no one tuned it for: seeded
random small PWA systems (tests/random_pwa.py: 2-4 states, 1-2 inputs, 2-3 modes, elastic walls)
at seeded states, against the cheapest feasible condensed QP of all s^N mode sequences. No error,
no time limit, the same feasibility verdict and the same optimal cost."""
import numpy as np
import pytest

from modemap.hybrid_mpc import solve_miqp
from random_pwa import enumerate_optimum, random_problem

#: seeds covering (n, m, s) = (4,2,3) (4,1,2) (3,2,2) (3,1,3) (2,1,2) (2,2,2) (4,2,3)
SEEDS = [1, 4, 5, 9, 11, 12, 14]
CONTACT = {}      # seed -> how many enumerated optima press a wall (filled by the tests above)


@pytest.mark.parametrize("seed", SEEDS)
def test_default_oracle_finds_the_enumerated_optimum(seed):
    problem = random_problem(seed)
    rng = np.random.default_rng(seed)
    lo, hi = problem.sample_box
    feasible = contact = 0
    for j in range(6):
        x = 0.5 * rng.uniform(lo, hi)
        if j % 3 == 0:
            x[0] = hi[0] * rng.uniform(0.7, 1.0)   # at or in the right wall
        cost, z = enumerate_optimum(problem, x)
        r = solve_miqp(problem, x)
        assert r.status in ("optimal", "infeasible"), (seed, x, r.status, r.message)
        if not np.isfinite(cost):
            assert r.status == "infeasible", (seed, x, r.cost)
            continue
        feasible += 1
        contact += any(zi != 0 for zi in z)
        assert r.status == "optimal", (seed, x, r.message)
        assert r.cost == pytest.approx(cost, rel=1e-6, abs=1e-9), (seed, x, r.z, z)
    assert feasible >= 2, feasible
    CONTACT[seed] = contact


def test_the_random_systems_make_and_break_contact():
    """The cases are hybrid: most seeds' optima press a wall at some state (run after the above)."""
    if len(CONTACT) < len(SEEDS):
        pytest.skip("needs every test_default_oracle_finds_the_enumerated_optimum case first")
    assert sum(c > 0 for c in CONTACT.values()) >= len(SEEDS) // 2, CONTACT


def test_a_failed_route_is_retried_by_another_and_named(monkeypatch):
    """DAQP's branch and bound can stop with its cycling flag (-2) on a well-posed problem (seen
    on a cart-pole between two walls): the oracle then asks the lifted model under modemap's own
    branch and bound, and the answer says which route failed and why."""
    import dataclasses

    from modemap import condensed_miqp

    problem = random_problem(9)
    x = np.array(0.5 * problem.sample_box[1])
    cost, z = enumerate_optimum(problem, x)
    assert np.isfinite(cost)
    real = condensed_miqp.solve

    def cycling(*args, **kwargs):
        r = real(*args, **kwargs)
        return dataclasses.replace(r, status="error", z=None, cost=np.inf,
                                   message="DAQP branch and bound failed (exit flag -2)")

    monkeypatch.setattr(condensed_miqp, "solve", cycling)
    r = solve_miqp(problem, x)
    assert r.status == "optimal" and r.cost == pytest.approx(cost, rel=1e-6)
    assert (r.formulation, r.solver) == ("convex-hull", "bnb")
    assert r.failed_routes == ("condensed/daqp: error (DAQP branch and bound failed (exit flag -2))",)
    assert "answered by convex-hull/bnb after condensed/daqp" in r.message
    assert r.to_json()["failed_routes"] == list(r.failed_routes)
    # retry=False: the failure itself, as before
    assert solve_miqp(problem, x, retry=False).status == "error"


def test_error_only_when_every_route_failed_and_each_reason_is_named(monkeypatch):
    from modemap import hybrid_mpc

    def failing(problem, x0, formulation, solver, *rest):
        return hybrid_mpc.MiqpResult("error", np.inf, None, None, None, 0.0,
                                     f"{solver} broke", formulation, solver)

    monkeypatch.setattr(hybrid_mpc, "_solve_route", failing)
    problem = random_problem(11)
    r = solve_miqp(problem, np.zeros(problem.n))
    assert r.status == "error" and r.message.startswith("every route failed: ")
    tried = [f.split(":")[0] for f in r.failed_routes]
    assert tried[:3] == ["condensed/daqp", "convex-hull/bnb", "bigm/bnb"]
    assert all(f"{t.split('/')[1]} broke" in r.message for t in tried)
