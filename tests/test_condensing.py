"""Condensing (3)-(4) against direct step-by-step evaluation."""
import numpy as np
import pytest

from modemap.condensing import condense


@pytest.mark.parametrize("system_fixture", ["pendulum", "humanoid"])
def test_condensed_trajectory_cost_and_constraints_match_direct_evaluation(system_fixture, request, rng):
    prob = request.getfixturevalue(system_fixture)
    sys_ = prob.system
    n, m, N = sys_.n, sys_.m, prob.N
    for _ in range(3):
        z = tuple(int(i) for i in rng.integers(0, sys_.n_modes, N))
        qp = condense(prob, z)
        x0 = rng.normal(size=n) * 0.05
        u = rng.normal(size=N * m) * 0.1
        X = qp.trajectory(u, x0)
        x = x0.copy()
        cost = 0.0
        viol = []
        for t in range(N):
            ut = u[t * m:(t + 1) * m]
            np.testing.assert_allclose(X[t], x, atol=1e-12)
            cost += x @ prob.Q @ x + ut @ prob.R @ ut
            D = sys_.modes[z[t]].domain
            viol.append(D.A @ np.concatenate([x, ut]) - D.b)
            x = sys_.modes[z[t]].step(x, ut)
        cost += x @ prob.P @ x
        viol.append(prob.terminal_set.A @ x - prob.terminal_set.b)
        np.testing.assert_allclose(X[N], x, atol=1e-12)
        assert qp.cost(u, x0) == pytest.approx(cost, rel=1e-10)
        np.testing.assert_allclose(qp.G @ u - qp.rhs(x0), np.concatenate(viol), atol=1e-10)


def test_wrong_sequences_are_refused(pendulum):
    with pytest.raises(ValueError, match="length 3, the horizon is 10"):
        condense(pendulum, (0, 0, 0))
    with pytest.raises(ValueError, match="entry 2 is mode 3; the system has 2 modes"):
        condense(pendulum, (0, 0, 2) + (0,) * 7)
