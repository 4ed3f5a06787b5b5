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


@pytest.fixture(scope="module")
def pw_map(tmp_path_factory):
    """A small pendulum_wall map (1 500 samples over (x, theta), seconds)."""
    from modemap.coverage import build_map

    out = tmp_path_factory.mktemp("pw") / "pw.modemap"
    from modemap.map_file import write_map

    write_map(build_map(pendulum_wall.problem(), 1500, seed=0).to_map(), out)
    return out


def test_a_parametric_map_names_its_parameters_and_round_trips(pw_map):
    from modemap import core
    from modemap.map_file import read_map

    m = read_map(pw_map)
    assert m.problem.parameters.names == ("d [rad]",) and m.problem.n_x == 2
    np.testing.assert_allclose(m.problem.parameters.lower, [0.07])
    np.testing.assert_allclose(m.problem.parameters.nominal, [0.1])
    np.testing.assert_allclose(m.problem.sample_box[1], [0.12, 1.0, 0.11])
    assert core.load_map(str(pw_map)).n == 3
    # soundness and coverage at (x, theta): every candidate's QP is feasible; infeasible states
    # have none
    from modemap.condensing import condense
    from modemap.qp import solve_condensed

    prob = pendulum_wall.problem()
    rng = np.random.default_rng(7)
    covered = feasible = 0
    for _ in range(60):
        z0 = rng.uniform(*prob.sample_box)
        r = solve_miqp(prob, z0)
        ks = m.candidates(z0)
        if r.status != "optimal":
            assert ks == [], z0
            continue
        feasible += 1
        covered += bool(ks)
        for k in ks:
            assert solve_condensed(condense(prob, m.sequences[k].z), z0).solved
    assert feasible >= 20 and covered >= 0.8 * feasible


def test_metadata_parameters_are_validated_by_both_readers(pw_map, tmp_path):
    import json
    import struct

    from hostile_maps import with_metadata
    from modemap import core
    from modemap.map_file import HEADER, MapFileError, read_map

    data = pw_map.read_bytes()
    (length,) = struct.unpack_from("<I", data, HEADER.size)
    meta = json.loads(data[HEADER.size + 4:HEADER.size + 4 + length])
    for bad, why in (({"names": ["a", "b", "c"], "lower": [0] * 3, "upper": [1] * 3,
                       "nominal": [0] * 3}, "1 to 2 strings"),
                     ({"names": ["d"], "lower": [0.2], "upper": [0.1], "nominal": [0.15]},
                      "lower < upper"),
                     ({"names": ["d"], "lower": [0.0], "upper": [0.1], "nominal": [0.5]},
                      "nominal value inside"),
                     ({"names": [""], "lower": [0.0], "upper": [0.1], "nominal": [0.05]},
                      "strings of 1 to 64"),
                     ("x", "not an object")):
        meta["parameters"] = bad
        out = with_metadata(data, json.dumps(meta, sort_keys=True))
        f = tmp_path / "bad.modemap"
        f.write_bytes(out)
        with pytest.raises(MapFileError, match=why):
            read_map(f)
        with pytest.raises(ValueError, match=why):
            core.load_map(str(f))


def test_the_cli_takes_theta_and_lists_the_parameters(pw_map, capsys):
    from modemap.cli import main

    assert main(["system", "pendulum_wall"]) == 0
    assert "parameter theta1 d [rad]: in [0.07, 0.11], nominal 0.1" in capsys.readouterr().out
    assert main(["solve", "pendulum_wall", "--x0", "0.09,0.3", "--theta", "0.08", "--json"]) == 0
    import json
    got = json.loads(capsys.readouterr().out)
    ref = solve_miqp(pendulum.problem(wall_angle=0.08), [0.09, 0.3])
    assert got["cost"] == pytest.approx(ref.cost, rel=1e-7)
    assert got["mode_sequence"] == [i + 1 for i in ref.z]
    assert main(["query", str(pw_map), "--x0", "0.05,0.1", "--theta", "0.09"]) == 0
    assert "x0 = [0.05, 0.1, 0.09]" in capsys.readouterr().out
    assert main(["inspect", str(pw_map)]) == 0
    assert "parameter theta1 d [rad]" in capsys.readouterr().out
    assert main(["solve", "pendulum_wall", "--x0", "0,0", "--theta", "0.2"]) == 2
    assert "outside its box [0.07, 0.11]" in capsys.readouterr().err
    assert main(["solve", "pendulum_wall", "--x0", "0,0,0.1"]) == 2
    assert "has 3 entries, system 'pendulum_wall' has 2 states" in capsys.readouterr().err
    assert main(["solve", "pendulum", "--x0", "0,0", "--theta", "0.1"]) == 2
    assert "has no parameters" in capsys.readouterr().err


def test_the_cpp_controller_steps_at_x_and_theta(pw_map):
    from modemap import core

    m = core.load_map(str(pw_map))
    assert (m.n, m.n_theta, list(m.parameter_names)) == (3, 1, ["d [rad]"])
    ctl = core.Controller(m)
    prob = pendulum_wall.problem()
    agree = 0
    for d in (0.075, 0.1):
        x = np.array([0.06, 0.3])
        ctl.reset()
        r = ctl.step(x, theta=[d])
        ctl.reset()
        assert r["u"][0] == ctl.step(np.append(x, d))["u"][0]
        ex = solve_miqp(prob, prob.state(x, [d]))
        if r["fallback"] is None and ex.status == "optimal":
            agree += 1
            assert r["cost"] >= ex.cost * (1 - 1e-6)   # never better than the exact optimum
    assert agree >= 1
    with pytest.raises(ValueError, match=r"parameter 'd \[rad\]' = 0.2 is outside its box"):
        ctl.step([0.0, 0.0], theta=[0.2])
    with pytest.raises(ValueError, match="theta has 2 entries, the map has 1"):
        ctl.step([0.0, 0.0], theta=[0.1, 0.1])
    with pytest.raises(ValueError, match="non-finite"):
        ctl.step([0.0, 0.0], theta=[np.nan])
    fixed = core.Controller(core.load_map(str(pendulum_map_path())))
    with pytest.raises(ValueError, match="the map has no parameters"):
        fixed.step([0.0, 0.0], theta=[0.1])


def pendulum_map_path():
    from pathlib import Path

    return Path(__file__).resolve().parents[1] / "maps" / "pendulum.modemap"


def test_humanoid_env_at_theta_solves_like_the_humanoid_with_the_wall_and_table_moved():
    """10-D (x, w, t): the wall's x and the table's height; N = 4 keeps the MIQPs small."""
    from modemap.feasibility import domain_states
    from modemap.systems import humanoid, humanoid_env

    pe = humanoid_env.problem(N=4)
    assert (pe.n, pe.n_x, pe.n_theta) == (10, 8, 2)
    assert [m.name for m in pe.system.modes] == [m.name for m in humanoid.system().modes]
    # the paper's humanoid is the slice at the nominal theta, except the hand's reach (0.60)
    paper = humanoid.problem(N=4)
    np.testing.assert_allclose(pe.P[:8, :8], paper.P)
    agree = 0
    for k, (w, t) in enumerate(((0.45, -0.05), (0.55, 0.05), (0.5, 0.0))):
        pf = humanoid_env.fixed_problem(w, t, N=4)
        for x in domain_states(pf, 3, np.random.default_rng(40 + k)):
            a, b = solve_miqp(pf, x, time_limit=60), solve_miqp(pe, pe.state(x, [w, t]), time_limit=60)
            assert a.status == b.status
            if a.status == "optimal":
                agree += 1
                assert b.cost == pytest.approx(a.cost, rel=1e-7, abs=1e-9) and b.z == a.z
    assert agree >= 3


def test_the_regions_reach_the_faces_of_theta_and_the_slice_is_drawn_there(pw_map, tmp_path, capsys):
    """theta is given exactly: its box is not tightened by the LP margin, so the inner
    approximations reach d = 0.07 and d = 0.11 (with the margin they stopped 1e-6 short and the
    map covered nothing at Theta's faces)."""
    from modemap.cli import main
    from modemap.map_file import read_map

    m = read_map(pw_map)
    lo = min(s.vertices[:, 2].min() for s in m.sequences)
    hi = max(s.vertices[:, 2].max() for s in m.sequences)
    assert (lo, hi) == (0.07, 0.11)
    assert all(0.07 <= v <= 0.11 for s in m.sequences for v in s.vertices[:, 2])
    covered = {d: sum(bool(m.candidates([0.0, 0.0, d])) for _ in [0]) for d in (0.07, 0.11)}
    assert covered == {0.07: 1, 0.11: 1}          # the origin at both faces
    for d in ("0.07", "0.11", "0.09"):
        out = tmp_path / f"cov{d}.png"
        assert main(["plot", "coverage", str(pw_map), "-o", str(out), "--theta", d]) == 0
        drawn = int(capsys.readouterr().out.split(": ")[1].split(" of ")[0])
        assert drawn >= 3 and out.stat().st_size > 10_000
    assert main(["plot", "coverage", str(pw_map), "-o", str(tmp_path / "x.png"),
                 "--theta", "0.2"]) == 2
    assert "outside its box" in capsys.readouterr().err


def test_draw_puts_the_wall_and_the_table_where_theta_says():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from modemap.systems import humanoid_env

    fig, ax = plt.subplots()
    art = pendulum_wall.draw(ax, [0.05, 0.0, 0.08], [1.0])
    wall_line = art[1].get_xdata()
    assert wall_line[0] == pytest.approx(np.sin(0.08))
    art = humanoid_env.draw(ax, np.r_[np.zeros(8), 0.45, 0.03])
    wall, table = art[0], art[1]
    assert wall.get_x() == pytest.approx(0.45)
    assert table.get_y() + table.get_height() == pytest.approx(0.03)
    plt.close(fig)
