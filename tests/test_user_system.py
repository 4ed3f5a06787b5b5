"""A system that is not one of the paper's, defined only through the user-facing interface
(a system file): 3 modes (two walls), 2 inputs. The whole pipeline must work on it: validation,
terminal ingredients, exact MPC in both formulations, map building with both oracles, and the
Python and C++ controllers agreeing step by step."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from modemap.condensing import condense
from modemap.controller import ReferenceController, run_closed_loop
from modemap.coverage import build_map
from modemap.hybrid_mpc import solve_miqp
from modemap.map_file import read_map, write_map
from modemap.systems import load_problem

SYSTEM_FILE = str(Path(__file__).parent / "data" / "cart_system.py")
X0S = [np.array([0.25, 0.5]), np.array([-0.27, -0.2]), np.array([0.0, 1.0]), np.array([0.1, -0.4])]


@pytest.fixture(scope="module")
def cart():
    return load_problem(SYSTEM_FILE)


@pytest.fixture(scope="module")
def cart_map(cart, tmp_path_factory):
    b = build_map(cart, 1500, seed=3)
    path = tmp_path_factory.mktemp("cart") / "cart.modemap"
    write_map(b.to_map(), path)
    return path, b


def test_ingredients_of_a_user_system(cart):
    assert cart.system.n_modes == 3 and cart.m == 2 and cart.system.sampling_period == 0.05
    assert cart.info["closed_loop_spectral_radius"] < 1
    # X_g is invariant under u = Kx: a few states inside stay inside
    Lam = cart.system.modes[0].A + cart.system.modes[0].B @ cart.K
    c, r = cart.terminal_set.chebyshev()
    pts = c + r * np.random.default_rng(0).uniform(-1, 1, (50, 2)) / np.sqrt(2)
    assert np.all(cart.terminal_set.contains_many(pts))
    assert np.all(cart.terminal_set.contains_many(pts @ Lam.T, tol=1e-9))


def test_exact_mpc_formulations_agree_and_use_the_walls(cart):
    for x0 in X0S:
        a = solve_miqp(cart, x0, formulation="convex-hull")
        b = solve_miqp(cart, x0, formulation="bigm")
        assert a.status == b.status == "optimal"
        assert a.cost == pytest.approx(b.cost, rel=1e-6)
    right = solve_miqp(cart, X0S[0])
    left = solve_miqp(cart, X0S[1])
    assert right.z[0] == 1 and left.z[0] == 2  # starts in contact with the right / left wall


def test_map_vertices_feasible_and_controllers_agree(cart, cart_map):
    path, builder = cart_map
    mmap = read_map(path)
    assert len(mmap.sequences) >= 5
    # every stored vertex is a point of its sequence's feasible set (LP over C_z)
    for s in mmap.sequences:
        lifted = condense(cart, s.z).lifted_polytope()
        nu = lifted.dim - cart.n
        from modemap.polytope import solve_lp

        for v in s.vertices:
            st, _, _ = solve_lp(np.zeros(nu), lifted.A[:, :nu], lifted.b - lifted.A[:, nu:] @ v)
            assert st == "optimal"
    core = pytest.importorskip("modemap.core", reason="the C++ extension is not built")
    cmap = core.load_map(str(path))
    for max_qps in (1, None):
        ref = ReferenceController(mmap, max_qps=max_qps)
        ctrl = core.Controller(cmap, max_qps=max_qps or 0, threads=2)
        for x0 in X0S:
            if not mmap.candidates(x0):
                continue
            ref.reset()
            ctrl.reset()
            x = x0.copy()
            for _ in range(100):
                a = ref.step(x)
                b = ctrl.step(x)
                np.testing.assert_allclose(b["u"], a.u, atol=1e-7)
                assert (None if b["z"] is None else tuple(b["z"])) == a.z
                assert b["cost"] == pytest.approx(a.cost, rel=1e-6)
                x, _ = cart.system.step(x, a.u)
            assert np.linalg.norm(x) < 0.02


def test_cli_on_the_system_file(cart_map):
    path, _ = cart_map
    out = subprocess.run([sys.executable, "-m", "modemap.cli", "query", str(path), "--x0",
                          "0.25,0.5", "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    cands = json.loads(out.stdout)["candidates"]
    assert cands and all(len(c["mode_sequence"]) == 6 for c in cands)
