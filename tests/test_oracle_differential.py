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
