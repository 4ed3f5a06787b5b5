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
    assert 100 <= humanoid.terminal_set.n_facets <= 120
    assert 15 <= humanoid.info["terminal_set_steps"] <= 21
    assert np.all(np.linalg.eigvalsh(humanoid.P) > 0)


def test_humanoid_discontinuity_is_recorded_not_hidden(humanoid):
    # the paper's model disagrees on the table-top / table-side diagonal (modes 4 and 5)
    assert len(humanoid.system.discontinuities) == 1
    assert "modes 4 (lh0,rh2) and 5 (lh0,rh3)" in humanoid.system.discontinuities[0]
