"""Parametric PWA systems (issue 22, docs/parametric.md): x+ = A_i x + B_i u + E_i theta + c_i on
polytopes over (x, u, theta), theta in a box Theta; everything downstream on (x, theta)."""
import textwrap

import numpy as np
import pytest

from modemap.hybrid_mpc import solve_miqp
from modemap.polytope import Polytope
from modemap.pwa import IllPosedSystemError, PwaSystem
from modemap.systems import load_problem, pendulum, pendulum_wall


@pytest.fixture(scope="module")
def pw():
    return pendulum_wall.problem()


def test_the_problem_state_is_x_then_theta(pw):
    assert (pw.n, pw.n_x, pw.n_theta, pw.m) == (3, 2, 1, 1)
    assert pw.parameters.names == ("d [rad]",)
    np.testing.assert_allclose(pw.parameters.nominal, [0.1])
    np.testing.assert_allclose(pw.sample_box[0], [-0.12, -1.0, 0.07])
    np.testing.assert_allclose(pw.sample_box[1], [0.12, 1.0, 0.11])
    # zero weight and zero gain on theta, P and K those of the fixed pendulum (mode 1 has no theta)
    fixed = pendulum.problem()
    np.testing.assert_allclose(pw.P[:2, :2], fixed.P)
    assert np.all(pw.P[2] == 0) and np.all(pw.P[:, 2] == 0) and np.all(pw.Q[2] == 0)
    np.testing.assert_allclose(pw.K, np.hstack([fixed.K, [[0.0]]]))
    np.testing.assert_allclose(pw.state([0.01, 0.2], [0.08]), [0.01, 0.2, 0.08])
    np.testing.assert_allclose(pw.state([0.01, 0.2]), [0.01, 0.2, 0.1])  # the nominal
    with pytest.raises(ValueError, match=r"parameter 'd \[rad\]' = 0.2 is outside its box"):
        pw.state([0.0, 0.0], [0.2])
    with pytest.raises(ValueError, match="theta has 2 entries, expected 1"):
        pw.state([0.0, 0.0], [0.1, 0.1])
    with pytest.raises(ValueError, match="not finite"):
        pw.state([0.0, 0.0], [np.nan])
    with pytest.raises(ValueError, match="x has 3 entries, expected 2"):
        pw.state([0.0, 0.0, 0.1], [0.1])
    with pytest.raises(ValueError, match="has no parameters"):
        fixed.state([0.0, 0.0], [0.1])


@pytest.mark.parametrize("d", [0.07, 0.0853, 0.1, 0.11])
def test_the_exact_solve_at_theta_equals_the_fixed_system_with_theta_substituted(pw, d):
    fixed = pendulum.problem(wall_angle=d)
    rng = np.random.default_rng(int(d * 1e4))
    feasible = 0
    for _ in range(6):
        x = rng.uniform(*fixed.sample_box)
        a, b = solve_miqp(fixed, x), solve_miqp(pw, pw.state(x, [d]))
        assert a.status == b.status, (x, d)
        if a.status == "optimal":
            feasible += 1
            assert b.cost == pytest.approx(a.cost, rel=1e-7, abs=1e-9)
            assert b.z == a.z
    assert feasible >= 2


def test_the_terminal_set_slice_at_theta_is_the_fixed_terminal_set(pw):
    rng = np.random.default_rng(3)
    for d in (0.07, 0.093, 0.11):
        fixed = pendulum.problem(wall_angle=d)
        X = rng.uniform([-0.12, -1.0], [0.12, 1.0], size=(3000, 2))
        slack_fixed = (fixed.terminal_set.A @ X.T).T - fixed.terminal_set.b
        Z = np.hstack([X, np.full((len(X), 1), d)])
        slack_par = (pw.terminal_set.A @ Z.T).T - pw.terminal_set.b
        in_fixed, in_par = slack_fixed.max(1) <= 0, slack_par.max(1) <= 0
        near = np.abs(slack_fixed.max(1)) < 1e-7  # the boundary: either answer
        assert np.all(in_fixed[~near] == in_par[~near])
        assert in_fixed.sum() > 50


def test_the_terminal_set_is_invariant_and_admissible_at_sampled_x_theta(pw):
    sysm = pw.system
    Lam = sysm.modes[0].A + sysm.modes[0].B @ pw.K
    rng = np.random.default_rng(5)
    Z = rng.uniform(pw.sample_box[0], pw.sample_box[1], size=(20000, 3))
    Z = Z[pw.terminal_set.contains_many(Z, 0.0)]
    assert len(Z) > 100
    assert np.allclose(Z[:, 2], np.clip(Z[:, 2], 0.07, 0.11))
    nxt = Z @ Lam.T
    assert pw.terminal_set.contains_many(nxt, 1e-9).all()
    assert np.allclose(nxt[:, 2], Z[:, 2])                      # theta+ = theta
    U = Z @ pw.K.T
    assert all(sysm.modes[0].domain.contains(np.concatenate([z, u]), 1e-9) for z, u in zip(Z, U))


def _cart(E1=(0.0, 0.0), box=((0.3,), (0.5,)), nominal=None, wall_rows=None, free_extra=None):
    """A cart between two walls; theta = the right wall's position (m)."""
    box_rows = Polytope.from_box([-1, -2, -5, -1], [1, 2, 5, 1])
    side = np.array([[1.0, 0.0, 0.0, -1.0]])
    free = Polytope(np.vstack([box_rows.A, side] + ([free_extra[0]] if free_extra else [])),
                    np.concatenate([box_rows.b, [0.0]] + ([free_extra[1]] if free_extra else [])))
    wall = Polytope(np.vstack([box_rows.A, -side]), np.concatenate([box_rows.b, [0.0]]))
    modes = [dict(name="free", A=[[0, 1], [0, 0]], B=[[0], [1]], E=[[E1[0]], [E1[1]]],
                  domain=free),
             dict(name="wall", A=[[0, 1], [-100, 0]], B=[[0], [1]], E=[[0], [100]],
                  domain=wall if wall_rows is None else wall_rows)]
    return PwaSystem.from_continuous(modes, 0.05, name="cart", parameter_names=("w [m]",),
                                     parameter_box=box, parameter_nominal=nominal)


def test_validation_holds_for_every_theta_and_names_the_parameter():
    s = _cart()
    assert s.p == 1 and s.augmented().n == 3
    with pytest.raises(IllPosedSystemError, match=r"E_1 must be 0.*parameter 'w \[m\]'"):
        _cart(E1=(0.0, 1.0))
    with pytest.raises(IllPosedSystemError, match=r"parameter 'w \[m\]': the box"):
        _cart(box=((0.5,), (0.3,)))
    with pytest.raises(IllPosedSystemError, match=r"nominal value 0.9 is outside"):
        _cart(nominal=[0.9])
    # the wall reaches the origin for part of Theta: not interior to D_1 at every theta
    with pytest.raises(IllPosedSystemError, match=r"not interior to D_1 at every theta"):
        _cart(box=((-0.1,), (0.5,)))
    # mode 1 cut by a row on theta alone: empty for part of Theta
    with pytest.raises(IllPosedSystemError, match=r"theta1 \(w \[m\]\)"):
        _cart(free_extra=([[0.0, 0.0, 0.0, 1.0]], [0.4]))
    # overlapping domains for some theta
    over = Polytope.from_box([-1, -2, -5, -1], [1, 2, 5, 1])
    over = Polytope(np.vstack([over.A, [[-1.0, 0, 0, 1.0]]]), np.concatenate([over.b, [0.05]]))
    with pytest.raises(IllPosedSystemError, match="overlap in their interiors for some theta"):
        _cart(wall_rows=over)
    with pytest.raises(IllPosedSystemError, match=r"R\^2, expected R\^3 \(x, u, theta\)"):
        PwaSystem.from_continuous([dict(A=[[0]], B=[[1]], E=[[0]],
                                        domain=Polytope.from_box([-1, -1], [1, 1]))], 0.1,
                                  parameter_names=("a",), parameter_box=([0], [1]))
    with pytest.raises(IllPosedSystemError, match="E given but the system has no parameters"):
        PwaSystem.from_continuous([dict(A=[[0]], B=[[1]], E=[[0]],
                                        domain=Polytope.from_box([-1, -1], [1, 1]))], 0.1)


def test_a_user_system_file_with_parameters_solves_like_its_fixed_slices(tmp_path):
    f = tmp_path / "cart_wall.py"
    f.write_text(textwrap.dedent('''
        import numpy as np
        from modemap import MpcProblem, Polytope, PwaSystem

        def system(w=None):
            box = Polytope.from_box([-1, -2, -5] + ([] if w is not None else [-1]),
                                    [1, 2, 5] + ([] if w is not None else [1]))
            if w is None:   # parametric: the wall position w is theta
                side, rhs = np.array([[1.0, 0, 0, -1.0]]), 0.0
                E = dict(free=[[0], [0]], wall=[[0], [100]])
            else:
                side, rhs = np.array([[1.0, 0, 0]]), w
                E = None
            free = Polytope(np.vstack([box.A, side]), np.concatenate([box.b, [rhs]]))
            wall = Polytope(np.vstack([box.A, -side]), np.concatenate([box.b, [-rhs]]))
            c = [0, 0] if w is None else [0, 100 * w]
            modes = [dict(name="free", A=[[0, 1], [0, 0]], B=[[0], [1]], domain=free),
                     dict(name="wall", A=[[0, 1], [-100, 0]], B=[[0], [1]], c=c, domain=wall)]
            kw = {}
            if w is None:
                modes[0]["E"], modes[1]["E"] = E["free"], E["wall"]
                kw = dict(parameter_names=("w [m]",), parameter_box=([0.3], [0.5]))
            return PwaSystem.from_continuous(modes, 0.05, name="cart_wall", **kw)

        def problem(w=None):
            return MpcProblem.from_system(system(w), N=8, Q=np.eye(2), R=np.eye(1),
                                          sample_box=([-1, -2], [1, 2]))
    '''))
    par = load_problem(str(f))
    import importlib.util
    spec = importlib.util.spec_from_file_location("cart_wall_again", f)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rng = np.random.default_rng(11)
    agree = 0
    for w in (0.3, 0.41, 0.5):
        fixed = mod.problem(w)
        for _ in range(4):
            x = rng.uniform([-0.6, -1.5], [0.6, 1.5])
            a, b = solve_miqp(fixed, x), solve_miqp(par, par.state(x, [w]))
            assert a.status == b.status
            if a.status == "optimal":
                agree += 1
                assert b.cost == pytest.approx(a.cost, rel=1e-7, abs=1e-9) and b.z == a.z
    assert agree >= 4
