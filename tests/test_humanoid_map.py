"""The committed seeded humanoid map (maps/humanoid.modemap; command in docs/reproduction.md):
it loads in C++, covers the three Fig. 7 states with their exact optimal sequences, is sound
there, the C++ controller brings each Fig. 7 state to the equilibrium over LCM in lockstep with
every command feasible for the PWA model, and C++ and the Python reference controller agree."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from modemap import core, lcm_loop
from modemap.condensing import condense
from modemap.controller import ReferenceController, run_closed_loop
from modemap.hybrid_mpc import solve_miqp
from modemap.map_file import read_map
from modemap.qp import solve_condensed
from modemap.systems import humanoid

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "maps" / "humanoid.modemap"


@pytest.fixture(scope="module")
def hmap():
    return read_map(MAP)


def test_loads_in_cpp_and_covers_the_fig7_states_soundly(hmap):
    cmap = core.load_map(str(MAP))
    assert cmap.n_sequences == len(hmap.sequences) >= 200 and cmap.n == 8
    seqs = [tuple(z) for z in cmap.sequences]
    ctl = core.Controller(cmap)
    for name, x in humanoid.FIG7_STATES.items():
        cand = ctl.candidates(np.asarray(x, dtype=float))
        assert cand, f"{name} not covered"
        exact = solve_miqp(hmap.problem, x)
        assert exact.status == "optimal"
        assert exact.z in {seqs[j] for j in cand}, name    # the optimal sequence is a candidate
        for j in cand:                                      # every candidate is feasible there
            assert solve_condensed(condense(hmap.problem, seqs[j]), x).solved, (name, seqs[j])


def test_cpp_and_python_reference_controllers_agree(hmap):
    from modemap.cli import _CppController

    x0 = humanoid.FIG7_STATES["table_top"]
    py = run_closed_loop(hmap.problem, ReferenceController(hmap), x0, 40)
    cpp = run_closed_loop(hmap.problem, _CppController(core, str(MAP), None), x0, 40)
    assert [s.z for s in py.steps] == [s.z for s in cpp.steps]
    np.testing.assert_allclose(cpp.inputs, py.inputs, atol=1e-6)
    assert cpp.cost == pytest.approx(py.cost, rel=1e-8)
    assert np.linalg.norm(cpp.states[-1]) < 0.05 * np.linalg.norm(x0)


@pytest.mark.parametrize("name", list(humanoid.FIG7_STATES))
def test_fig7_push_recovery_over_lcm_in_lockstep(tmp_path, name):
    try:
        for p in ("modemap-sim", "modemap-controller"):
            lcm_loop.find_program(p)
    except FileNotFoundError as e:
        pytest.skip(f"LCM programs not built: {e}")
    if os.geteuid() != 0 and not lcm_loop._host_has_multicast_route() and \
            not os.environ.get("MODEMAP_LCM_URL"):
        pytest.skip(lcm_loop._NO_NETWORK_HELP)
    x0 = ",".join(repr(float(v)) for v in humanoid.FIG7_STATES[name])
    r = subprocess.run([sys.executable, "-m", "modemap.cli", "demo", "humanoid", "--map", str(MAP),
                        f"--x0={x0}", "--lockstep", "--json", "--out-dir", str(tmp_path)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["success"] and s["steps"] == 100
    assert s["outside_domain_steps"] == 0          # every applied (x, u) lies in some domain
    assert s["commands_missing"] == 0 and s["final_state_norm"] < 0.02
    assert s["contacts"] >= 1                      # each Fig. 7 motion uses a contact


def test_interval_order_bounds_hold_and_lower_the_few_qp_loss(hmap):
    """The "interval" order on the paper-scale map: at seeded covered states (tau = 0 steps),
    U_z(x) (the Python reference's upper_bound, from the vertex costs and the hull query's
    weights) is at or above each candidate's QP cost and its bound L_z(x) (J_z(x) raised by the
    dual cuts) at or below it and at or above J_z(x), strictly above at many; C++ and Python
    give the same order; and with 1 and 2 QPs the loss against the best of all candidates is
    in the interval and cost orders (both with the dual cuts) below half that of the map order
    (measured when written, 60 states, 1 QP: interval 9.3 %, cost 6.8 %, map 61 %; the cost
    order without the cuts: 64 %)."""
    from modemap.evaluation import domain_states

    cmap = core.load_map(str(MAP))
    orders = ("interval", "cost", "map")
    ctl = {o: core.Controller(cmap, max_qps=0, candidate_order=o) for o in orders}
    ref = ReferenceController(hmap, order="interval")
    rng = np.random.default_rng(5)
    loss = {(o, q): [] for o in orders for q in (1, 2)}
    checked = raised = 0
    gap_l, gap_j = [], []
    while len(loss[("map", 1)]) < 60:
        for x in domain_states(hmap.problem, 20, rng):
            oc = {o: ctl[o].ordered_candidates(x) for o in orders}
            if len(oc["map"]) < 2:
                continue
            costs = {k: core.solve_qp(cmap, list(cmap.sequences[k]), x)["cost"] for k, _ in oc["map"]}
            best = min(costs.values())
            assert np.isfinite(best)
            lower = dict(oc["interval"])
            for k, bound in oc["map"]:
                upper = ref.upper_bound(k, x)
                assert bound <= costs[k] * (1 + 1e-7) + 1e-7
                assert bound - 1e-9 <= lower[k] <= costs[k] * (1 + 1e-7) + 1e-7, (k, bound, lower[k])
                raised += lower[k] > bound * (1 + 1e-6) + 1e-9
                gap_l.append((costs[k] - lower[k]) / costs[k])
                gap_j.append((costs[k] - bound) / costs[k])
                assert costs[k] <= upper * (1 + 1e-6) + 1e-6, (k, costs[k], upper)
                checked += 1
            if len(loss[("map", 1)]) < 20:          # the Python order, on the first states
                assert [k for k, _ in ref.ordered_candidates(x)] == [k for k, _ in oc["interval"]]
            for o in orders:
                for q in (1, 2):
                    loss[(o, q)].append(min(costs[k] for k, _ in oc[o][:q]) / best - 1)
    mean = {key: 100 * float(np.mean(v)) for key, v in loss.items()}
    print("loss against the best candidate [%]:", {f"{o} {q}": round(v, 2) for (o, q), v in mean.items()})
    print(f"mean (cost - bound) / cost: J_z {np.mean(gap_j):.3f}, L_z {np.mean(gap_l):.3f}; "
          f"L_z > J_z at {raised} of {checked}")
    assert checked > 200
    assert raised > checked / 4 and np.mean(gap_l) < 0.75 * np.mean(gap_j)
    for q in (1, 2):
        for o in ("interval", "cost"):
            assert mean[(o, q)] < 0.5 * mean[("map", q)], mean


SAME_STEP_KEYS = ("z", "qp_indices", "qps_solved", "qps_pruned", "n_candidates",
                  "candidates_complete", "chosen_index", "fallback", "uncovered")


def same_steps(hmap, first, second, states, steps, label):
    """Steps two C++ controllers side by side in closed loops from ``states`` (driven by the
    first one's inputs on the PWA model), asserting at every step the same results (tasks,
    prune decisions, report, cost and input); yields the two step dicts."""
    for x0 in states:
        first.reset()
        second.reset()
        x = np.array(x0, float)
        for t in range(steps):
            a, b = first.step(x), second.step(x)
            where = f"{label} x0={x0.tolist()} t={t}"
            for key in SAME_STEP_KEYS:
                assert a[key] == b[key], (key, where)
            assert a["cost"] == b["cost"] or not np.isfinite(b["cost"]), where
            np.testing.assert_array_equal(a["u"], b["u"], err_msg=where)
            yield a, b
            try:
                x, _ = hmap.problem.system.step(x, a["u"])
            except ValueError:
                break


@pytest.mark.parametrize("order", ["cost", "map"])
def test_overlapped_membership_changes_no_result(hmap, order):
    """overlap_membership (the workers start on the candidates' QPs while the lazy scan goes
    on): step by step the same tasks, prune decisions, costs and inputs as without it, in
    closed loops from seeded covered states with 5 and 10 QPs on 2 threads."""
    from modemap.evaluation import domain_states

    cmap = core.load_map(str(MAP))
    rng = np.random.default_rng(11)
    probe = core.Controller(cmap, max_qps=1, candidate_order="map")
    states = [x for x in domain_states(hmap.problem, 60, rng) if probe.candidates(x)][:12]
    assert len(states) >= 8
    overlapped = several = 0
    for max_qps in (5, 10):
        on = core.Controller(cmap, max_qps=max_qps, threads=2, candidate_order=order)
        off = core.Controller(cmap, max_qps=max_qps, threads=2, candidate_order=order,
                              overlap_membership=False)
        assert on.overlap_membership and not off.overlap_membership
        for a, _ in same_steps(hmap, on, off, states, 25, f"max_qps={max_qps}"):
            overlapped += a["qps_solved"] >= 2
            several += a["qps_solved"] + a["qps_pruned"] >= 3
    assert overlapped > 20 and several > 10, (overlapped, several)


def test_load_separators_prove_outside_exactly_and_spare_queries(hmap):
    """The load separators (supporting halfspaces of each vertex-form region, found at load from
    the other regions' vertices in its box): the same map Z_f(x) at seeded domain states (the
    plain StoredSequence::Contains, which never meets a prefilter: the controller's own scan is
    checked by test_prefilters_change_no_step_at_the_regions_own_vertices), and at tau = 0 fewer
    hull queries than there are regions whose box holds the state and which do not contain it."""
    from modemap.evaluation import domain_states

    cmap = core.load_map(str(MAP))
    fast = core.Controller(cmap, max_qps=10)
    plain = core.Controller(cmap, max_qps=10, membership_prefilter=False)
    stats = fast.statistics()
    n_regions = len(hmap.sequences)
    assert stats["vertex_form_regions"] == n_regions
    assert n_regions <= stats["load_separators"] <= 48 * n_regions, stats
    assert plain.statistics()["load_separators"] == 0
    rng = np.random.default_rng(5)
    states = domain_states(hmap.problem, 150, rng)
    covered = 0
    for x in states:
        assert fast.candidates(x) == plain.candidates(x), x.tolist()
        covered += bool(fast.candidates(x))
    assert covered >= 40, covered
    # tau = 0 steps with every QP (every region whose box holds x is tested): the queries on
    # regions that do not hold x, against their count (each needs a query without the
    # prefilters after the box; the axes box alone spares about a tenth of them)
    every = core.Controller(cmap, max_qps=0)
    lo = np.array([s.vertices.min(0) for s in hmap.sequences])
    hi = np.array([s.vertices.max(0) for s in hmap.sequences])
    queries = inside = outside = 0
    for x in [x for x in states if fast.candidates(x)][:40]:
        every.reset()
        every.step(x)
        queries += every.statistics()["hull_queries"]
        inbox = set(np.flatnonzero(np.all((x >= lo - 1e-6) & (x <= hi + 1e-6), axis=1)).tolist())
        holding = set(every.candidates(x))
        inside += len(holding)
        outside += len(inbox - holding)
    assert outside > 200, outside
    assert queries - inside < 0.6 * outside, (queries, inside, outside)


def test_prefilters_change_no_step_at_the_regions_own_vertices(hmap):
    """The controller's prefilters (vertex box, principal-axes box, load separators, cached
    separating hyperplanes) are exact where they are tightest: at the regions' own stored
    vertices (every 40th, each a tau = 0 step), membership_prefilter on and off give the same
    candidate count and the same QPs. A separator whose offset is raised by 1e-6 excludes its
    region at its own boundary and changes almost all of these steps."""
    cmap = core.load_map(str(MAP))
    on = core.Controller(cmap, max_qps=10)
    off = core.Controller(cmap, max_qps=10, membership_prefilter=False)
    assert on.statistics()["load_separators"] > 0 and off.statistics()["load_separators"] == 0
    steps = contained = 0
    for k, s in enumerate(hmap.sequences):
        for v in s.vertices[::40]:
            on.reset()
            off.reset()
            a, b = on.step(v), off.step(v)
            where = f"region {k} vertex {v.tolist()}"
            assert a["n_candidates"] == b["n_candidates"], where
            assert a["qp_indices"] == b["qp_indices"], where
            assert a["qp_costs"] == b["qp_costs"], where
            steps += 1
            contained += a["n_candidates"] >= 1
    assert steps >= 600 and contained == steps, (steps, contained)


def test_report_after_command_gives_the_same_steps_sooner(hmap):
    """report_after_command (modemap-controller's setting): in closed loops from seeded covered
    states, with 1 and 10 QPs, the same commands, plans and reports step by step as without it;
    the report-only work (candidate counts with 1 QP, uncovered proofs) is timed apart."""
    from modemap.evaluation import domain_states

    cmap = core.load_map(str(MAP))
    rng = np.random.default_rng(3)
    probe = core.Controller(cmap, max_qps=1)
    states = [x for x in domain_states(hmap.problem, 60, rng) if probe.candidates(x)][:8]
    assert len(states) >= 6
    deferred = uncovered = 0
    for max_qps, threads in ((1, 1), (10, 2)):
        plain = core.Controller(cmap, max_qps=max_qps, threads=threads)
        after = core.Controller(cmap, max_qps=max_qps, threads=threads, report_after_command=True)
        assert after.report_after_command and not plain.report_after_command
        for a, b in same_steps(hmap, plain, after, states, 25, f"max_qps={max_qps}"):
            assert a["report_time"] == 0.0
            deferred += b["report_time"] > 0
            uncovered += b["uncovered"] and b["report_time"] > 0
    assert deferred > 100 and uncovered > 0, (deferred, uncovered)
