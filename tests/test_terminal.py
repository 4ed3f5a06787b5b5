"""Terminal ingredients and built-in systems against the check values of systems.md."""
import numpy as np
import pytest


def test_pendulum_dare_gain_and_terminal_set(pendulum):
    np.testing.assert_allclose(pendulum.P, [[6543.9, 2037.2], [2037.2, 651.65]], rtol=2e-5)
    np.testing.assert_allclose(pendulum.K, [[-19.74, -6.31]], atol=6e-3)
    assert pendulum.terminal_set.n_facets == 45
    # H2: X_g invariant and admissible: its vertices map inside it, (x, Kx) inside D_1
    from scipy.spatial import HalfspaceIntersection

    Xg = pendulum.terminal_set
    c, _ = Xg.chebyshev()
    V = HalfspaceIntersection(np.hstack([Xg.A, -Xg.b[:, None]]), c).intersections
    Lam = pendulum.system.modes[0].A + pendulum.system.modes[0].B @ pendulum.K
    assert np.all(Xg.contains_many(V @ Lam.T, tol=1e-8))
    D1 = pendulum.system.modes[0].domain
    XU = np.hstack([V, V @ pendulum.K.T])
    assert np.all(D1.contains_many(XU, tol=1e-8))


def test_pendulum_modes_are_the_paper_matrices(pendulum):
    m1, m2 = pendulum.system.modes
    np.testing.assert_allclose(m1.A, [[1, 0.01], [0.1, 1]])
    np.testing.assert_allclose(m2.A, [[1, 0.01], [-9.9, 1]])
    np.testing.assert_allclose(m2.B.ravel(), [0, 0.01])
    np.testing.assert_allclose(m2.c, [0, 1])


def test_humanoid_modes_in_paper_order_with_contact_entries(humanoid):
    sys_ = humanoid.system
    assert [md.name for md in sys_.modes] == ["lh0,rh0", "lh1,rh0", "lh0,rh1", "lh0,rh2", "lh0,rh3"]
    wall = sys_.modes[1]
    # v_bx <- q_lhx: -h kappa; v_by <- v_lhy: -h beta; c for v_bx: +4 (deviation coordinates)
    assert wall.A[6, 0] == pytest.approx(-20.0)
    assert wall.B[7, 1] == pytest.approx(-100.0)
    assert wall.c[6] == pytest.approx(4.0)
    np.testing.assert_allclose(sys_.modes[0].c, 0)
    for md in sys_.modes:
        assert 29 <= md.domain.n_facets <= 31


def test_humanoid_terminal_ingredients(humanoid):
    rho = humanoid.info["closed_loop_spectral_radius"]
    assert rho == pytest.approx(0.949, abs=2e-3)
    # pinned (systems.md): a tolerance bug that gave 101 facets / 17 steps passed 100-120 / 15-21
    assert humanoid.terminal_set.n_facets == 110
    assert humanoid.info["terminal_set_steps"] == 19
    assert np.all(np.linalg.eigvalsh(humanoid.P) > 0)


def _lp_max(c, P):
    from modemap.polytope import solve_lp

    status, _, val = solve_lp(-np.asarray(c), P.A, P.b)
    assert status == "optimal", status
    return -val


def test_humanoid_terminal_set_is_invariant_and_admissible(humanoid):
    """H2 as for the pendulum, by LPs (8-D vertex enumeration is not needed): for every facet
    a'x <= b of X_g, max a' (A1 + B1 K) x over X_g <= b; for every row of D_1, the row at (x, Kx)
    stays within its bound over X_g."""
    Xg = humanoid.terminal_set
    m1 = humanoid.system.modes[0]
    Lam = m1.A + m1.B @ humanoid.K
    for a, b in zip(Xg.A, Xg.b):
        assert _lp_max(a @ Lam, Xg) <= b + 1e-7 * max(1.0, abs(b))
    n = humanoid.n
    for d, e in zip(m1.domain.A, m1.domain.b):
        row = d[:n] + d[n:] @ humanoid.K
        assert _lp_max(row, Xg) <= e + 1e-7 * max(1.0, abs(e))
    # and X_g holds the equilibrium in its interior
    assert np.all(Xg.b > 0)


def test_humanoid_discontinuity_is_recorded_not_hidden(humanoid):
    # the paper's model disagrees on the table-top / table-side diagonal (modes 4 and 5)
    assert len(humanoid.system.discontinuities) == 1
    assert "modes 4 (lh0,rh2) and 5 (lh0,rh3)" in humanoid.system.discontinuities[0]
