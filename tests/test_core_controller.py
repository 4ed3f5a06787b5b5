"""The C++ controller (modemap.core.Controller) against the Python reference Algorithm 1
(modemap.controller.ReferenceController) step by step, against exact hybrid MPC on the paper's
Fig. 6 closed loops, and its fallbacks."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import core_maps  # noqa: E402

core = pytest.importorskip("modemap.core")
from modemap.map_file import read_map  # noqa: E402
from modemap.systems import pendulum  # noqa: E402

FIG6_STEPS = 150


def _cpp_closed_loop(ctrl, problem, x0, steps):
    ctrl.reset()
    x = np.asarray(x0, float)
    X, log = [x], []
    for _ in range(steps):
        r = ctrl.step(x)
        log.append(r)
        try:
            x, _ = problem.system.step(x, r["u"])
        except ValueError:
            break
        X.append(x)
    return np.array(X), log


@pytest.fixture(scope="module")
def problem():
    return pendulum.problem()


@pytest.mark.parametrize("map_path", core_maps.pendulum_maps() + core_maps.pendulum_vertex_maps(),
                         ids=lambda p: p.name)
@pytest.mark.parametrize("max_qps", [1, 2, 3, None])
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("order", ["interval", "cost"])
def test_matches_reference_controller_step_by_step(map_path, max_qps, threads, order):
    """Field by field, lazy membership's candidate counts and bound pruning included (the C++
    pruning lag is the thread count: the reference's prune_lag), in the default candidate order
    and in the cost order."""
    controller = pytest.importorskip("modemap.controller")
    py_map = read_map(map_path)
    ref = controller.ReferenceController(py_map, max_qps=max_qps, prune_lag=threads, order=order)
    cpp = core.Controller(core.load_map(str(map_path)), max_qps=max_qps or 0, threads=threads,
                          candidate_order=order)
    assert cpp.lazy_membership and cpp.bound_pruning       # the defaults under test
    assert core.Controller(core.load_map(str(map_path))).candidate_order == "cost"
    prob = py_map.problem
    compared = incomplete = pruned = shortened = 0
    for x0 in pendulum.FIG6_STATES[::2]:
        ref.reset()
        cpp.reset()
        x = np.array(x0, float)
        for t in range(25):
            a = ref.step(x)
            b = cpp.step(x)
            where = f"x0={x0.tolist()} t={t}"
            assert b["fallback"] == a.fallback, where
            assert b["z"] == (tuple(a.z) if a.z is not None else None), where
            assert b["n_candidates"] == a.n_candidates, where
            assert b["candidates_complete"] == a.candidates_complete, where
            assert b["qps_solved"] == a.qps_solved, where
            assert b["qps_pruned"] == a.qps_pruned, where
            assert b["qp_indices"] == a.qp_indices, where
            assert b["chosen_index"] == a.chosen_index, where
            np.testing.assert_allclose(b["u"], a.u, rtol=1e-6, atol=1e-7, err_msg=where)
            if np.isfinite(a.cost):
                assert abs(b["cost"] - a.cost) <= 1e-6 * max(1.0, abs(a.cost)), where
            compared += 1
            incomplete += not a.candidates_complete
            pruned += a.qps_pruned
            # lazy membership or the shifted-first bound left candidates untested
            shortened += a.n_candidates < len(ref.ordered_candidates(x))
            try:
                x, _ = prob.system.step(x, a.u)
            except ValueError:
                break
    assert compared > 50
    # the stand-in map has at most one candidate per state; the committed map up to 6
    several = map_path.name not in ("pendulum_test.modemap", "pendulum_vertex_test.modemap")
    # lazy membership stopped in some steps (with "interval" only its max_qps = 1 shortcut)
    if max_qps is not None and (several or max_qps <= 2) and (order == "cost" or max_qps == 1):
        assert incomplete > 0
    if several and (max_qps is None or max_qps > threads):   # task i waits for 0 .. i - threads
        assert pruned + shortened > 0  # and bound pruning skipped QPs or their membership


def test_fig6_closed_loop_matches_exact_hybrid_mpc(problem, tmp_path_factory):
    """Paper Fig. 6: with all QPs of Z_f(x) solved, Algorithm 1 and the MIQP closed loops are
    indistinguishable. Exact hybrid MPC here = the C++ controller on the map of all 2^N sequences
    (enumeration; cross-checked against the Python oracle at the initial states in
    test_enumeration_is_exact)."""
    if not core_maps.COMMITTED_PENDULUM_MAP.is_file():
        pytest.skip("maps/pendulum.modemap not built yet")
    exact = core.Controller(core.load_map(str(core_maps.enumeration_map(tmp_path_factory.mktemp("enum")))),
                            max_qps=0, prepare_shifts=False)
    approx = core.Controller(core.load_map(str(core_maps.COMMITTED_PENDULUM_MAP)), max_qps=0)
    deviations, losses = [], []
    for x0 in pendulum.FIG6_STATES:
        Xa, la = _cpp_closed_loop(approx, problem, x0, FIG6_STEPS)
        Xe, le = _cpp_closed_loop(exact, problem, x0, FIG6_STEPS)
        assert len(Xa) == len(Xe) == FIG6_STEPS + 1, f"x0={x0}: a run left the domains"
        assert all(r["fallback"] is None for r in la), f"x0={x0}: fallback in the approximate loop"
        assert np.linalg.norm(Xa[-1]) < 0.02 and np.linalg.norm(Xe[-1]) < 0.02
        deviations.append(float(np.max(np.abs(Xa - Xe))))
        ca = sum(float(x @ problem.Q @ x + r["u"] @ problem.R @ r["u"]) for x, r in zip(Xa, la))
        ce = sum(float(x @ problem.Q @ x + r["u"] @ problem.R @ r["u"]) for x, r in zip(Xe, le))
        losses.append(ca / ce - 1.0)
    print(f"Fig. 6: max |x_approx - x_exact| per run {np.round(deviations, 4).tolist()}, "
          f"closed-loop cost loss {np.round(100 * np.array(losses), 3).tolist()} %")
    identical = sum(d < 1e-6 for d in deviations)
    assert identical >= 15, deviations          # the paper: "not possible to distinguish"
    assert max(deviations) < 0.05
    assert max(losses) < 0.01


def test_enumeration_is_exact(problem, tmp_path_factory):
    controller = pytest.importorskip("modemap.controller")
    oracle = controller.ExactController(problem)
    exact = core.Controller(core.load_map(str(core_maps.enumeration_map(tmp_path_factory.mktemp("enum")))),
                            max_qps=0, prepare_shifts=False)
    for x0 in pendulum.FIG6_STATES[::4]:
        a = oracle.step(x0)
        exact.reset()
        b = exact.step(x0)
        assert b["z"] == tuple(a.z)
        assert abs(b["cost"] - a.cost) <= 1e-6 * a.cost
    # and against the MIQP (2) itself at two states
    from modemap.hybrid_mpc import solve_miqp

    for x0 in (pendulum.FIG6_STATES[0], pendulum.FIG6_STATES[15]):
        m = solve_miqp(problem, x0)
        assert m.status == "optimal", m.message
        exact.reset()
        b = exact.step(x0)
        assert b["z"] == tuple(m.z)
        assert abs(b["cost"] - m.cost) <= 1e-5 * m.cost


def test_forced_solver_failure_uses_the_shifted_plan():
    cpp = core.Controller(core.load_map(str(core_maps.cached_test_maps()["pendulum"])))
    x = pendulum.FIG6_STATES[0]
    r0 = cpp.step(x)
    assert r0["fallback"] is None and r0["status"] == "solved"
    cpp.set_force_solver_failure(True)
    r1 = cpp.step(x)
    assert r1["fallback"] == "shifted_plan"
    assert r1["status"] == "forced_failure" and np.isinf(r1["cost"])
    assert r1["z"] == r0["z"][1:] + (0,)
    assert cpp.statistics()["fallback_shifted_plan"] == 1


def test_uncovered_state_and_nan_fall_back():
    path = core_maps.cached_test_maps()["pendulum"]
    cpp = core.Controller(core.load_map(str(path)), safe_input=np.array([0.5]))
    r = cpp.step(np.array([0.5, 3.0]))
    assert r["uncovered"] and r["n_candidates"] == 0 and r["fallback"] == "safe_default"
    np.testing.assert_array_equal(r["u"], [0.5])
    cpp.reset()
    with pytest.raises(ValueError, match=r"x has a non-finite entry \(x\[0\] = nan\)"):
        cpp.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"x must be a 1-D state of n = 2 entries, got shape \(3,\)"):
        cpp.step(np.zeros(3))
    r = cpp.fallback()  # no usable state: without a plan, the safe default
    assert r["state_refused"] and r["fallback"] == "safe_default"
    np.testing.assert_array_equal(r["u"], [0.5])
    # uncovered but inside X_g: the terminal LQR law
    m = read_map(path)
    Xg = m.problem.terminal_set
    for q in np.linspace(-0.1, 0.1, 41):
        for v in np.linspace(-1, 1, 41):
            x = np.array([q, v])
            if Xg.contains(x, 0.0) and not m.candidates(x):
                cpp.reset()
                r = cpp.step(x)
                assert r["fallback"] == "lqr"
                np.testing.assert_allclose(r["u"], m.problem.K @ x, atol=1e-12)
                return
    pytest.fail("no uncovered state inside X_g")


def test_empty_map_and_statistics():
    cpp = core.Controller(core.load_map(str(core_maps.cached_test_maps()["empty"])), threads=2)
    r = cpp.step(np.array([0.0, 0.0]))
    assert r["fallback"] == "lqr" and r["uncovered"]
    s = cpp.statistics()
    assert s["steps"] == 1 and s["fallback_lqr"] == 1 and s["latency_max"] > 0


def _seeded_states(mmap, count, seed):
    rng = np.random.default_rng(seed)
    lo, hi = pendulum.problem().sample_box        # the stand-in map's metadata has none
    return [rng.uniform(lo, hi) for _ in range(count)]


@pytest.mark.parametrize("map_path", core_maps.pendulum_maps(), ids=lambda p: p.name)
def test_candidate_order_rule_identical_in_cpp_and_python(map_path):
    """Same candidate order, same chosen sequence with 1 QP, bounds and costs to 1e-9, on seeded
    states of the sample box (the stand-in map stores sequences several times)."""
    from modemap.controller import ReferenceController

    py_map = read_map(map_path)
    cmap = core.load_map(str(map_path))
    checked = multi = 0
    states = _seeded_states(py_map, 1500, 5)
    for order in ("interval", "cost", "map"):
        cpp = core.Controller(cmap, max_qps=1, candidate_order=order)
        ref = ReferenceController(py_map, max_qps=1, order=order)
        assert cpp.candidate_order == order
        for x in states:
            a = ref.ordered_candidates(x)
            b = cpp.ordered_candidates(x)
            assert [k for k, _ in a] == [k for k, _ in b], x
            for (_, ba), (_, bb) in zip(a, b):
                assert abs(ba - bb) <= 1e-9 * max(1.0, abs(ba))
            if not a:
                continue
            ref.reset()
            cpp.reset()
            ra, rb = ref.step(x), cpp.step(x)
            assert rb["z"] == tuple(ra.z) and rb["qp_indices"] == ra.qp_indices
            assert abs(rb["cost"] - ra.cost) <= 1e-9 * max(1.0, abs(ra.cost))
            checked += 1
            multi += len(a) > 1
    assert checked > 200, checked
    if map_path == core_maps.COMMITTED_PENDULUM_MAP:
        assert multi > 20, multi      # the stand-in's few overlaps are one sequence's triangles


def test_cost_order_lowers_the_one_qp_loss(tmp_path_factory):
    """With 1 QP at tau = 0 (the paper's table's first column), the cost order loses less against
    exact hybrid MPC than map order, on seeded feasible pendulum states (maps/pendulum.modemap).
    Measured here (3000 states): 2.36 % vs 2.54 % mean, 34 vs 54 states above 1 %; all QPs 0.28 %."""
    if not core_maps.COMMITTED_PENDULUM_MAP.is_file():
        pytest.fail("maps/pendulum.modemap is missing")
    exact = core.Controller(core.load_map(str(core_maps.enumeration_map(tmp_path_factory.mktemp("enum")))),
                            max_qps=0, prepare_shifts=False)
    py_map = read_map(core_maps.COMMITTED_PENDULUM_MAP)
    cmap = core.load_map(str(core_maps.COMMITTED_PENDULUM_MAP))
    ctrl = {o: core.Controller(cmap, max_qps=1, candidate_order=o) for o in ("map", "cost")}
    every = core.Controller(cmap, max_qps=0)
    loss = {"map": [], "cost": [], "all": []}
    rng = np.random.default_rng(2)
    lo, hi = py_map.problem.sample_box
    while len(loss["all"]) < 3000:
        x = rng.uniform(lo, hi)
        exact.reset()
        opt = exact.step(x)
        if opt["fallback"] is not None:
            continue
        for key, c in list(ctrl.items()) + [("all", every)]:
            c.reset()
            r = c.step(x)
            assert r["fallback"] is None or r["uncovered"]
            loss[key].append(r["cost"] / opt["cost"] - 1.0 if r["fallback"] is None else np.nan)
    L = {k: np.array(v)[~np.isnan(v)] for k, v in loss.items()}
    mean = {k: 100 * float(np.mean(v)) for k, v in L.items()}
    above = {k: int(np.sum(v > 0.01)) for k, v in L.items()}
    print(f"1-QP loss: map order {mean['map']:.3f} % ({above['map']} states > 1 %), cost order "
          f"{mean['cost']:.3f} % ({above['cost']}); all QPs {mean['all']:.3f} %")
    assert min(L["map"]) >= -1e-9 and min(L["cost"]) >= -1e-9      # never below exact MPC
    assert mean["all"] <= mean["cost"] < mean["map"]
    assert above["cost"] < 0.8 * above["map"]


def test_bench_controller_runs_on_any_map(tmp_path, capsys):
    """tools/bench_controller.py on an 8-D map (a tiny tools/synthetic_map.py humanoid map) and on
    the stand-in pendulum map without a sample box: a table with every section, no IndexError."""
    import json

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import bench_controller
    import synthetic_map

    hmap = tmp_path / "humanoid_tiny.modemap"
    assert synthetic_map.main(["humanoid", "-o", str(hmap), "--sets", "3", "--seed", "1"]) == 0
    capsys.readouterr()
    for path in (hmap, core_maps.cached_test_maps()["pendulum"]):
        assert bench_controller.main(["--map", str(path), "--steps", "3", "--random-states", "2",
                                      "--fresh-states", "4", "--miqp-states", "0", "--no-enumeration",
                                      "--python-steps", "1", "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        names = [r["controller"] for r in out["rows"]]
        assert sum(n.startswith("membership only") for n in names) == 2
        assert sum(n == "C++ daqp" for n in names) == 10
        assert all(r["steps"] > 0 and r["p50_us"] > 0 for r in out["rows"])
    # --python-steps 0: no Python rows (and no crash on their empty timings)
    assert bench_controller.main(["--map", str(hmap), "--steps", "3", "--random-states", "2",
                                  "--fresh-states", "0", "--miqp-states", "0", "--no-enumeration",
                                  "--python-steps", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert not any(r["controller"].startswith("Python") for r in out["rows"])


def test_bench_ab_compares_two_interpreters_and_refuses_bad_arguments(capsys):
    """tools/bench_ab.py with this interpreter as its own baseline: a row per configuration with
    both builds' numbers; a malformed configuration or a baseline that is not an executable is
    refused by name (exit 2)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import bench_ab

    path = str(core_maps.cached_test_maps()["pendulum"])
    assert bench_ab.main(["--baseline-python", sys.executable, "--map", path, "--rounds", "1",
                          "--loops", "2", "--steps", "4", "--config", "cost:1:1", "interval:0:2"]) == 0
    out = capsys.readouterr().out
    rows = [ln for ln in out.splitlines() if ln.startswith("| cost:1:1") or ln.startswith("| interval:0:2")]
    assert len(rows) == 2, out
    for ln in rows:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        step_p50 = [float(v) for v in cells[3].split(" / ")]
        assert len(step_p50) == 2 and all(v > 0 for v in step_p50), ln
    for bad, what in ((["--config", "cost:x:1"], "ORDER:MAX_QPS:THREADS"),
                      (["--config", "fast:1:1"], "interval, cost or map"),
                      (["--baseline-python", "/dev/null"], "executable interpreter")):
        args = ["--map", path, "--baseline-python", sys.executable] + bad
        with pytest.raises(SystemExit) as e:
            bench_ab.main(args)
        assert e.value.code == 2
        assert what in capsys.readouterr().err
    # the baseline as this build with a controller setting
    small = ["--map", path, "--rounds", "1", "--loops", "2", "--steps", "4", "--config", "cost:3:2"]
    assert bench_ab.main(small + ["--baseline-setting", "overlap_membership=false"]) == 0
    out = capsys.readouterr().out
    assert "baseline: this build with overlap_membership=False" in out, out
    assert sum(ln.startswith("| cost:3:2") for ln in out.splitlines()) == 1, out
    assert bench_ab.main(small + ["--baseline-setting", "no_such_setting=1"]) == 1
    assert "no_such_setting" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        bench_ab.main(small + ["--baseline-setting", "overlap_membership"])
    assert e.value.code == 2 and "NAME=VALUE" in capsys.readouterr().err


@pytest.mark.parametrize("pair", list(zip(core_maps.pendulum_maps(), core_maps.pendulum_vertex_maps())),
                         ids=lambda p: p[0].name)
def test_vertex_form_gives_the_same_candidates_and_controls(pair):
    """A map and its vertex-form copy (the pendulum is 2-D: conv(vertices) is the stored region, up
    to the 1e-6 the format allows): the same candidates in Python and C++ at random states (apart
    from states within 1e-7 of a region's boundary), and the same closed-loop controls."""
    from modemap.controller import ReferenceController

    h_path, v_path = pair
    h, v = read_map(h_path), read_map(v_path)
    assert not h.vertex_form and v.vertex_form and all(s.n_facets == 0 for s in v.sequences)
    ch, cv = core.Controller(core.load_map(str(h_path))), core.Controller(core.load_map(str(v_path)))
    allv = np.vstack([s.vertices for s in h.sequences])
    lo, hi = allv.min(axis=0), allv.max(axis=0)   # the regions' extent
    rng = np.random.default_rng(5)
    X = rng.uniform(lo, hi, size=(3000, 2))
    # signed distance of each state to each region's boundary (normalized rows; negative inside)
    margin = np.stack([np.max((X @ s.region.A.T - s.region.b) / np.linalg.norm(s.region.A, axis=1),
                              axis=1) for s in h.sequences], axis=1)
    compared = nonempty = 0
    for x, mg in zip(X, margin):
        if np.any(np.abs(mg) < 1e-7):
            continue
        expect = h.candidates(x)
        assert expect == [int(k) for k in np.flatnonzero(mg <= 0)]
        assert v.candidates(x) == expect, x
        assert cv.candidates(x) == expect, x
        assert ch.candidates(x) == expect, x
        assert [k for k, _ in cv.ordered_candidates(x)] == [k for k, _ in ch.ordered_candidates(x)]
        compared += 1
        nonempty += bool(expect)
    assert compared > 2900 and nonempty > 250, (compared, nonempty)
    st = cv.statistics()
    assert st["vertex_form_regions"] == len(v.sequences) and st["unboxed_regions"] == 0
    ref_h, ref_v = ReferenceController(h), ReferenceController(v)
    for x0 in pendulum.FIG6_STATES[::4]:
        Xh, log_h = _cpp_closed_loop(ch, h.problem, x0, 60)
        Xv, log_v = _cpp_closed_loop(cv, v.problem, x0, 60)
        assert [r["z"] for r in log_h] == [r["z"] for r in log_v]
        np.testing.assert_array_equal([r["u"] for r in log_h], [r["u"] for r in log_v])
        ref_h.reset()
        ref_v.reset()
        for x in Xh[:20]:
            a, b = ref_h.step(x), ref_v.step(x)
            assert a.z == b.z and a.qp_indices == b.qp_indices
            np.testing.assert_array_equal(a.u, b.u)


def test_map_region_and_contains_in_vertex_form():
    v_path = core_maps.pendulum_vertex_maps()[0]
    py = read_map(v_path)
    cm = core.load_map(str(v_path))
    rng = np.random.default_rng(2)
    inside = 0
    for k, s in enumerate(py.sequences):
        A, b, V = cm.region(k)
        assert A.shape == (0, 2) and b.shape == (0,) and cm.vertex_form(k)
        np.testing.assert_array_equal(V, s.vertices)
        pad = 0.1 * (V.max(axis=0) - V.min(axis=0))
        for x in rng.uniform(V.min(axis=0) - pad, V.max(axis=0) + pad, size=(100, 2)):
            assert cm.contains(k, x) == s.contains(x)
            inside += s.contains(x)
        assert all(cm.contains(k, x) for x in V)
    assert 0.2 < inside / (100 * len(py.sequences)) < 0.6, inside
    h = core.load_map(str(core_maps.pendulum_maps()[0]))
    assert not h.vertex_form(0) and h.contains(0, h.region(0)[2][0])
    with pytest.raises(ValueError, match="size n"):
        cm.contains(0, np.zeros(3))


@pytest.mark.parametrize("map_path", core_maps.pendulum_maps() + core_maps.pendulum_vertex_maps(),
                         ids=lambda p: p.name)
@pytest.mark.parametrize("backend", ["daqp", "osqp"])
@pytest.mark.parametrize("order", ["interval", "cost"])
def test_lazy_membership_and_bound_pruning_keep_the_plan(map_path, backend, order):
    """Lazy membership solves the QPs of the full membership (the same list; identical costs and
    inputs with DAQP; with OSQP to 1e-3: two identical OSQP controllers already differ by up to
    ~4e-5 in u at times, OSQP's ADMM step-size adaptation being timed),
    bound pruning chooses the same plan: against the controller without both, at seeded states
    (tau = 0) and along the Fig. 6 closed loops it drives, 1 and 2 threads, 1, 2, 3 and all QPs."""
    cmap = core.load_map(str(map_path))
    prob = pendulum.problem()
    states = _seeded_states(None, 200, 9)
    stops = pruned = steps = 0
    tol = 0.0 if backend == "daqp" else 1e-3
    for max_qps in (1, 2, 3, 0):
        for threads in (1, 2):
            kw = dict(max_qps=max_qps, threads=threads, backend=backend, candidate_order=order)
            full = core.Controller(cmap, lazy_membership=False, bound_pruning=False, **kw)
            lazy = core.Controller(cmap, bound_pruning=False, **kw)
            both = core.Controller(cmap, **kw)

            def compare(x, where):
                f, l, b = full.step(x), lazy.step(x), both.step(x)
                assert l["qp_indices"] == f["qp_indices"], where
                np.testing.assert_allclose(l["qp_costs"], f["qp_costs"], rtol=tol, atol=tol, err_msg=where)
                np.testing.assert_allclose(l["u"], f["u"], rtol=0, atol=tol, err_msg=where)
                assert l["n_candidates"] <= f["n_candidates"], where
                if l["candidates_complete"]:
                    assert l["n_candidates"] == f["n_candidates"], where
                assert (b["chosen_index"], b["shifted_chosen"], b["z"], b["fallback"]) == \
                    (f["chosen_index"], f["shifted_chosen"], f["z"], f["fallback"]), where
                np.testing.assert_allclose(b["u"], f["u"], atol=1e-9 if backend == "daqp" else 1e-3,
                                           err_msg=where)
                # bound pruning skips tasks, and with a plan also the candidates whose bound is
                # at or above the shifted sequence's cost (not in the task list at all)
                assert b["qps_solved"] + b["qps_pruned"] <= f["qps_solved"], where
                if b["candidates_complete"]:
                    assert b["qps_solved"] + b["qps_pruned"] == f["qps_solved"], where
                return f, l, b

            for x in states:
                for c in (full, lazy, both):
                    c.reset()
                f, l, b = compare(x, f"tau = 0 x={x.tolist()} {kw}")
                stops += not l["candidates_complete"]
                pruned += f["qps_solved"] - b["qps_solved"]   # QPs bound pruning saved
                steps += 1
            for x0 in pendulum.FIG6_STATES:
                for c in (full, lazy, both):
                    c.reset()
                x = np.array(x0, float)
                for t in range(40):
                    f, l, b = compare(x, f"x0={x0.tolist()} t={t} {kw}")
                    stops += not l["candidates_complete"]
                    pruned += f["qps_solved"] - b["qps_solved"]
                    steps += 1
                    try:
                        x, _ = prob.system.step(x, f["u"])
                    except ValueError:
                        break
    assert steps > 4000
    if map_path.name not in ("pendulum_test.modemap", "pendulum_vertex_test.modemap"):
        assert stops > 100 and pruned > 100, (stops, pruned)
    else:
        assert stops > 100, stops


@pytest.mark.parametrize("map_path", core_maps.pendulum_maps() + core_maps.pendulum_vertex_maps(),
                         ids=lambda p: p.name)
@pytest.mark.parametrize("order", ["map", "cost", "interval"])
def test_qp_bounds_are_below_qp_costs(map_path, order):
    """Mirror of the C++ CostOrderSortsByTheUnconstrainedBound check: every reported bound (J_z(x),
    raised by the dual cuts in the cost and interval orders) is at most its QP's cost, at tau = 0
    steps with every QP at each region's vertex mean and the midpoints to its vertices; where the
    unconstrained minimizer is feasible the bound is the cost itself (so a bound a few per cent
    too high is caught there)."""
    py_map = read_map(map_path)
    ctrl = core.Controller(core.load_map(str(map_path)), max_qps=0, candidate_order=order)
    checked = tight = 0
    for s in py_map.sequences:
        mean = s.vertices.mean(axis=0)
        for x in [mean] + [0.5 * (mean + v) for v in s.vertices]:
            ctrl.reset()
            r = ctrl.step(x)
            assert len(r["qp_bounds"]) == len(r["qp_costs"]) == r["qps_solved"]
            for b, c in zip(r["qp_bounds"], r["qp_costs"]):
                if not np.isfinite(c):
                    continue
                assert b <= c + 1e-9 * abs(c), (x.tolist(), b, c)
                checked += 1
                tight += b >= c - 1e-7 * (1 + abs(c))
    assert checked >= 100 and tight >= 20, (checked, tight)


def test_non_finite_and_complex_states_are_refused_by_the_library_api():
    """Issue 26: candidates([nan, 0]) returned every sequence; a complex x lost its imaginary part.
    Issue 25: step() follows the same rule (ValueError naming x)."""
    path = core_maps.cached_test_maps()["pendulum"]
    cpp = core.Controller(core.load_map(str(path)))
    assert cpp.candidates(np.array([0.0, 0.0]))                  # a covered state has candidates
    for bad in ([np.nan, 0.0], [0.0, np.inf], [-np.inf, np.nan]):
        for f in (cpp.candidates, cpp.ordered_candidates):
            with pytest.raises(ValueError, match="non-finite"):
                f(np.array(bad))
            with pytest.raises(ValueError, match="non-finite"):
                f(list(bad))
        with pytest.raises(ValueError, match=r"Controller\.step: x has a non-finite entry"):
            cpp.step(np.array(bad))
    for f in (cpp.step, cpp.candidates, cpp.ordered_candidates):
        for x in (np.array([0.05 + 1j, 0.0]), np.array([0.05, 0.0], dtype=complex), [0.05 + 0.5j, 0.0]):
            with pytest.raises(ValueError, match="complex"):
                f(x)
    assert cpp.statistics()["steps"] == 0                       # the refused calls did not step


def test_wrong_size_states_raise_in_candidates_and_step():
    """Issue 25 item 7: candidates() / ordered_candidates() of a state of the wrong size or shape
    answered [] (no candidate: a wrong answer) and now raise ValueError naming x, n and the
    shape; step() follows the same rule (issue 25: one rule for the library API; it used to
    answer a silent safe default) and changes nothing: no step counted, the plan kept (the next
    step is the one without the bad call)."""
    path = core_maps.cached_test_maps()["pendulum"]
    cpp = core.Controller(core.load_map(str(path)))
    plain = core.Controller(core.load_map(str(path)))
    for bad, shape in (([0.0], r"\(1,\)"), ([0.0, 0.0, 0.0], r"\(3,\)"), ([[0.0, 0.0]], r"\(1, 2\)"),
                       (np.zeros((2, 1)), r"\(2, 1\)"), (0.0, r"\(\)"), ([], r"\(0,\)")):
        for f, name in ((cpp.candidates, "candidates"), (cpp.ordered_candidates, "ordered_candidates"),
                        (cpp.step, "step")):
            with pytest.raises(ValueError, match=rf"Controller\.{name}: x must be a 1-D state of "
                                                 rf"n = 2 entries, got shape {shape}"):
                f(bad)
    assert cpp.statistics()["steps"] == 0 and cpp.statistics()["refused_states"] == 0
    x0 = np.array([0.095, 0.0])
    a, b = cpp.step(x0), plain.step(x0)
    with pytest.raises(ValueError):
        cpp.step([0.0, 0.0, 0.0])
    a, b = cpp.step(0.9 * x0), plain.step(0.9 * x0)
    assert a["u"] == b["u"] and a["z"] == b["z"] and a["shifted_chosen"] == b["shifted_chosen"]
    assert cpp.statistics()["steps"] == 2
    doc = core.Controller.step.__doc__
    assert "ValueError naming x" in doc and "wrong size" in doc and "fallback()" in doc


def test_fallback_answers_a_period_without_a_state():
    """fallback(): what modemap-controller sends in a period with no usable state, the chain
    a refused state got before issue 25: the shifted plan while it lasts, then the safe default;
    counted in steps and refused_states; the same as the Python reference's fallback()."""
    path = core_maps.cached_test_maps()["pendulum"]
    mmap = read_map(path)
    cpp = core.Controller(core.load_map(str(path)), max_qps=0, threads=1)
    from modemap.controller import ReferenceController

    ref = ReferenceController(mmap)
    r = cpp.fallback(utime=7)
    assert r["state_refused"] and r["fallback"] == "safe_default" and r["n_candidates"] == 0
    assert r["qps_solved"] == 0 and np.isinf(r["cost"]) and r["z"] is None
    assert ref.fallback().fallback == "safe_default"
    x = np.array([0.095, 0.0])
    ok, rok = cpp.step(x), ref.step(x)
    assert ok["fallback"] is None and ok["z"] == rok.z
    N = mmap.problem.N
    for k in range(1, N + 1):
        f, rf = cpp.fallback(), ref.fallback()
        assert f["state_refused"] and rf.state_refused
        assert f["fallback"] == rf.fallback == ("shifted_plan" if k < N else "safe_default"), k
        assert f["z"] == rf.z
        np.testing.assert_allclose(f["u"], rf.u, atol=1e-6)
    st = cpp.statistics()
    assert st["steps"] == N + 2 and st["refused_states"] == N + 1
    assert st["fallback_shifted_plan"] == N - 1 and st["fallback_safe_default"] == 2
    assert "fallback(utime=0)" in core.Controller.fallback.__doc__
