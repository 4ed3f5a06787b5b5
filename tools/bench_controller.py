#!/usr/bin/env python3
"""Per-control-step latency of the C++ controller (modemap.core) on a map, by backend, threads and
max_qps, and side by side in the same run the Python reference controller and exact hybrid MPC;
with --loss, the loss of optimality against exact hybrid MPC by candidate order and max_qps.

Each configuration runs the same closed loops (nominal PWA system, from the 17 Fig. 6 states when
the map is the pendulum's, and seeded random covered states) and times every step with the
controller's own clock (StepResult.total_time: membership + QPs + choice, no Python overhead).
Prints a Markdown table. Works on any map file (pendulum, humanoid, a user system's).

    .venv/bin/python tools/bench_controller.py --map maps/pendulum.modemap [--json]
    .venv/bin/python tools/bench_controller.py --loss [--loss-states 611]      # loss table
    .venv/bin/python tools/bench_controller.py --paced --paced-only             # paced loop only
    .venv/bin/python tools/bench_controller.py --map maps/humanoid.modemap --region-forms
        # the map as stored (halfspaces) against its vertex-form copy: membership and step times
    .venv/bin/python tools/bench_controller.py --map MAP --lazy-compare --backends daqp
        # the full path against lazy membership and bound pruning, interleaved
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from modemap import evaluation

ROOT = Path(__file__).resolve().parents[1]


def is_pendulum(mmap_py):
    return mmap_py.metadata.get("system") == "pendulum" and mmap_py.problem.n == 2


def closed_loop_states(mmap_py, n_random, seed, fig6=True):
    """The 17 Fig. 6 states (pendulum maps, if ``fig6``), then ``n_random`` seeded covered
    states (modemap.evaluation.covered_states)."""
    from modemap.systems import pendulum

    first = pendulum.FIG6_STATES if fig6 and is_pendulum(mmap_py) else ()
    return evaluation.covered_states(mmap_py, n_random, seed, first=first)


def controller_settings(args) -> dict:
    """The C++ controller's settings of the latency rows (--order, --no-lazy-membership,
    --no-bound-pruning, --report-after-command); only those that differ from its defaults."""
    out = {}
    if args.report_after_command:
        out["report_after_command"] = True
    if args.order is not None:
        out["candidate_order"] = args.order
    if not args.lazy_membership:
        out["lazy_membership"] = False
    if not args.bound_pruning:
        out["bound_pruning"] = False
    return out


#: The C++ controller's candidate orders (controller.hpp), the rows of --loss
ORDERS = ("map", "cost", "interval")


class Pacer:
    """With ``period``, one step per period (sleeping in between), and with ``prewarm_lead``,
    ``ctrl.prewarm()`` that long before each step (then a spin-wait to the step). ``wait()``
    returns the part of a prewarm() that ran past the state's due time (it delays the step)."""

    def __init__(self, ctrl, period=0.0, prewarm_lead=0.0):
        self.ctrl, self.period, self.lead = ctrl, period, prewarm_lead
        self.next_t = time.perf_counter()

    def restart(self):
        self.next_t = time.perf_counter()

    def wait(self) -> float:
        if not self.period:
            return 0.0
        self.next_t += self.period
        if not self.lead:
            time.sleep(max(0.0, self.next_t - time.perf_counter()))
            return 0.0
        time.sleep(max(0.0, self.next_t - self.lead - time.perf_counter()))
        t0 = time.perf_counter()
        # done a quarter of the lead before the due time, less if the sleep overran
        self.ctrl.prewarm(self.next_t - 0.25 * self.lead - t0)
        overrun = max(0.0, time.perf_counter() - max(t0, self.next_t))
        while time.perf_counter() < self.next_t:
            pass
        return overrun


def run_cpp(core, cmap, prob, x0s, steps, backend, threads, max_qps, settings, period=0.0,
            prewarm_lead=0.0):
    """Closed loops of the nominal system (modemap.simulation.closed_loop), paced by ``Pacer``.
    Returns the step latencies (with a prewarm's overrun), those of the steps after the first of
    each loop (with a plan: ``steady``, and their per-QP times ``steady_qps``), of the first
    steps (tau = 0), the membership times, QPs per step, fallbacks and the loops' cost. Uses only
    what modemap had at 08d89e7 too, so that tools/bench_ab.py can run it under a baseline's
    interpreter."""
    from modemap.simulation import closed_loop

    ctrl = core.Controller(cmap, max_qps=max_qps, threads=threads, backend=backend, **settings)
    pacer = Pacer(ctrl, period, prewarm_lead)
    out = dict(times=[], steady=[], steady_qps=[], first=[], membership=[], qps=[], fallbacks=0)
    first = [True]

    def policy(x):
        overrun = pacer.wait()
        r = ctrl.step(x)
        latency = r["total_time"] + overrun
        out["times"].append(latency)
        if first[0]:
            out["first"].append(latency)
        else:
            out["steady"].append(latency)
            out["steady_qps"].extend(r["qp_times"])
        first[0] = False
        out["membership"].append(r["membership_time"])
        out["qps"].append(r["qps_solved"])
        out["fallbacks"] += r["fallback"] is not None
        return r["u"], r

    cost = 0.0
    for x0 in x0s:
        ctrl.reset()
        pacer.restart()
        first[0] = True
        cost += closed_loop(prob, policy, x0, steps).stage_cost(prob.Q, prob.R)
    out["times"] = np.array(out["times"])
    out["mean_qps"] = float(np.mean(out.pop("qps")))
    out["cost"] = cost
    return out


def run_fresh(core, cmap, states, backend, threads, max_qps, settings, repeats=5, membership=None):
    """tau = 0 steps (reset before each): every candidate of Z_f(x), no shifted sequence."""
    ctrl = core.Controller(cmap, max_qps=max_qps, threads=threads, backend=backend, **settings)
    times, qps, fallbacks = [], [], 0
    for _ in range(repeats):
        for x in states:
            ctrl.reset()
            r = ctrl.step(x)
            times.append(r["total_time"])
            if membership is not None:
                membership.append(r["membership_time"])
            qps.append(r["qps_solved"])
            fallbacks += r["fallback"] is not None
    return np.array(times), float(np.mean(qps)), fallbacks


def run_membership(core, cmap, states, prefilter, repeats=3):
    """Membership time of tau = 0 steps (StepResult.membership_time) with or without the
    bounding-box prefilter, testing every region (no lazy membership: n_candidates is all of
    Z_f(x))."""
    ctrl = core.Controller(cmap, max_qps=1, membership_prefilter=prefilter, lazy_membership=False)
    times, cands = [], []
    for _ in range(repeats):
        for x in states:
            ctrl.reset()
            r = ctrl.step(x)
            times.append(r["membership_time"])
            cands.append(r["n_candidates"])
    return np.array(times), float(np.mean(cands)), ctrl.statistics()["unboxed_regions"]


def run_python(mmap_py, prob, x0s, steps, max_qps, settings):
    """The Python reference controller's closed loops, each step timed from Python."""
    from modemap.controller import ReferenceController

    ctrl = ReferenceController(mmap_py, max_qps=max_qps,
                               lazy_membership=settings.get("lazy_membership", True),
                               bound_pruning=settings.get("bound_pruning", True))
    times, qps = [], []

    def policy(x):
        t0 = time.perf_counter()
        r = ctrl.step(x)
        times.append(time.perf_counter() - t0)
        qps.append(r.qps_solved)
        return r.u, {}

    evaluation.closed_loops(prob, policy, ctrl.reset, x0s, steps)
    return np.array(times), float(np.mean(qps))


def run_miqp(prob, x0s, n_states, time_limit):
    from modemap.hybrid_mpc import solve_miqp

    times, statuses, label = [], [], ""
    for x0 in x0s[:n_states]:
        r = solve_miqp(prob, x0, time_limit=time_limit)
        times.append(r.solve_time_s)
        statuses.append(r.status)
        label = f"{r.solver}, {r.formulation}"
    return np.array(times), statuses, label


def loss_table(args, mmap_py):
    """The paper's table (modemap.evaluation.loss_table: tau = 0 steps at seeded feasible domain
    states against exact hybrid MPC) for every candidate order and 1, 2, 5, 10, all QPs; with
    s^N <= 4096 also closed loops against those of exact hybrid MPC (by enumeration)."""
    import tempfile

    import modemap.core as core

    prob = mmap_py.problem
    budgets = (1, 2, 5, 10, 0)
    states, exact, infeasible = evaluation.feasible_states(prob, args.loss_states, seed=args.seed + 2,
                                                           time_limit=args.miqp_time_limit)
    x0s = closed_loop_states(mmap_py, args.random_states, args.seed)
    exact_cl = None
    with tempfile.TemporaryDirectory() as tmp:
        enum = evaluation.enumeration_controller(mmap_py, tmp)
        if enum is not None:
            exact_cl = evaluation.closed_loop_costs(prob, enum, x0s, args.steps)
    cmap = evaluation.core_map(args.map)
    tables = {order: evaluation.loss_table(args.map, states, exact, budgets, order) for order in ORDERS}
    ratios = {}
    if exact_cl is not None:
        for order in ORDERS:
            for k in budgets:
                ctrl = core.Controller(cmap, max_qps=k, candidate_order=order, lazy_membership=False)
                ratios[order, k] = evaluation.closed_loop_costs(prob, ctrl, x0s, args.steps) / exact_cl
    meta = {"map": str(args.map), "sequences": cmap.n_sequences, "states": len(states),
            "infeasible_drawn": infeasible, "closed_loops": len(x0s), "steps": args.steps,
            "closed_loop_exact": "C++ enumeration of all s^N sequences" if exact_cl is not None else None}
    if args.json:
        print(json.dumps({"meta": meta, "tables": tables,
                          "closed_loop_ratio": {f"{o} {k or 'all'}": r.tolist() for (o, k), r in ratios.items()}}))
        return 0
    print(f"map {meta['map']} ({meta['sequences']} sequences); {meta['states']} seeded feasible domain "
          f"states (exact MIQP; {infeasible} infeasible ones drawn), tau = 0 steps; {len(x0s)} closed "
          f"loops x {args.steps} steps against exact hybrid MPC by enumeration"
          f"{'' if exact_cl is not None else ' (skipped: s^N > 4096)'}")
    print("| order | max_qps | not covered | candidates mean / max | loss mean [%] | loss max [%] | "
          "fallbacks | closed-loop loss mean [%] | closed-loop cost / exact, max |")
    print("|---|---|---|---|---|---|---|---|---|")
    f = lambda v, d=2: "-" if v is None else f"{v:.{d}f}"  # noqa: E731
    for order, t in tables.items():
        for k in budgets:
            key = "all" if k == 0 else str(k)
            r = ratios.get((order, k))
            print(f"| {order} | {key} | {t['not_covered']} | {t['candidates_mean']:.2f} / "
                  f"{t['candidates_max']} | {f(t['loss_mean_pct'][key])} | {f(t['loss_max_pct'][key])} | "
                  f"{t['fallbacks'][key]} | {f(None if r is None else 100 * float(np.mean(r - 1)))} | "
                  f"{f(None if r is None else float(np.max(r)))} |")
    return 0


_MEMORY_CHILD = r"""
import json, sys, time
import modemap.core as core
def rss():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) * 1024
path, backend, shifts, budget, order = (sys.argv[1], sys.argv[2], sys.argv[3] == "1",
                                        sys.argv[4], sys.argv[5])
t = time.perf_counter()
m = core.load_map(path)
t_read = time.perf_counter() - t
before = rss()
kw = dict(backend=backend, prepare_shifts=shifts, candidate_order=order)
if budget != "default":
    kw["workspace_memory_mb"] = float(budget)
t = time.perf_counter()
c = core.Controller(m, **kw)
t_build = time.perf_counter() - t
after = rss()
st = c.statistics()
print(json.dumps(dict(rss_mb=(after - before) / 1e6, estimate_mb=st["workspace_bytes"] / 1e6,
                      prepared=st["prepared_qps"], distinct=st["distinct_sequences"],
                      shifts_left=st["shifts_not_prepared"], sets=m.n_sequences,
                      read_s=t_read, build_s=t_build, solves=st.get("load_qp_solves"),
                      cuts=st.get("load_dual_cuts"))))
"""


def memory_table(maps, budget_mb, python=None, backends=("daqp", "osqp"), orders=("cost",),
                 shift_modes=(False, True)):
    """Controller start-up and memory by map: the file's size, the seconds to read it and to
    build the controller, the RSS growth of a fresh process over Controller construction, the
    reported workspace_bytes, the QPs prepared and the load's QP solves and dual cuts; by
    backend, prepare_shifts and candidate order. `python`: the interpreter of the build to
    measure (another checkout's, for a before/after table)."""
    import os
    import subprocess

    py = python or sys.executable
    print(f"interpreter: {py}; workspace_memory_mb: {budget_mb}")
    print("| map | file [MB] | sets | backend | order | prepare_shifts | QPs prepared | "
          "shifts left | read [s] | start-up [s] | start-up [s/MB] | RSS [MB] | estimate [MB] | "
          "load QP solves | load cuts |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for path in maps:
        size = os.path.getsize(path) / 1e6
        for backend in backends:
            for order in orders:
                for shifts in shift_modes:
                    out = subprocess.run([py, "-c", _MEMORY_CHILD, path, backend,
                                          "1" if shifts else "0", str(budget_mb), order],
                                         capture_output=True, text=True, timeout=3600)
                    if out.returncode != 0:
                        print(f"| {Path(path).name} | {size:.2f} | failed "
                              f"({out.returncode}): {out.stderr.strip()[-200:]} |")
                        continue
                    r = json.loads(out.stdout)
                    na = lambda v: "n/a" if v is None else str(v)  # noqa: E731
                    print(f"| {Path(path).name} | {size:.2f} | {r['sets']} | {backend} | {order} | "
                          f"{'yes' if shifts else 'no'} | {r['prepared']} | {r['shifts_left']} | "
                          f"{r['read_s']:.3f} | {r['build_s']:.2f} | {r['build_s'] / size:.2f} | "
                          f"{r['rss_mb']:.1f} | {r['estimate_mb']:.1f} | {na(r['solves'])} | "
                          f"{na(r['cuts'])} |", flush=True)
    return 0


def region_forms_table(args, mmap_py):
    """The map as stored against its copy with every region in vertex form (format version 2,
    map_file.with_vertex_form), side by side in one run: file size, load time, and per step the
    membership time (StepResult.membership_time) and the whole step, in closed loops and in
    tau = 0 steps. The two controllers alternate state by state (each closed loop runs on one,
    then on the other), so that the machine's load weighs on both alike; the candidates of both
    at the tau = 0 states are compared."""
    import os
    import tempfile

    import modemap.core as core
    from modemap.map_file import read_map, with_vertex_form, write_map

    prob = mmap_py.problem
    x0s = closed_loop_states(mmap_py, args.random_states, args.seed)
    fresh = closed_loop_states(mmap_py, args.fresh_states, args.seed + 1, fig6=False)
    n_vertex = sum(q.region is None for q in mmap_py.sequences)
    stored = ("halfspaces" if n_vertex == 0 else "vertices" if n_vertex == len(mmap_py.sequences)
              else f"{n_vertex} of {len(mmap_py.sequences)} in vertex form")
    forms = (f"as stored ({stored})", "vertices")
    rows, cands = [], {f: [] for f in forms}
    with tempfile.TemporaryDirectory() as tmp:
        vpath = os.path.join(tmp, "vertex_form.modemap")
        write_map(with_vertex_form(mmap_py), vpath)
        paths = dict(zip(forms, (args.map, vpath)))
        ctrls, load = {}, {}
        for form in forms:
            t0 = time.perf_counter()
            cmap = core.load_map(paths[form])
            t1 = time.perf_counter()
            read_map(paths[form])
            load[form] = (t1 - t0, time.perf_counter() - t1, os.path.getsize(paths[form]))
            ctrls[form] = core.Controller(cmap, max_qps=args.forms_max_qps, threads=1, backend="daqp",
                                          lazy_membership=False)   # the whole membership per form
        for kind in ("closed loops", "tau = 0 steps"):
            acc = {f: dict(memb=[], total=[], nc=[], queries=0, separated=0) for f in forms}

            def record(form, r):
                a = acc[form]
                a["memb"].append(r["membership_time"])
                a["total"].append(r["total_time"])
                a["nc"].append(r["n_candidates"])

            def count(form):   # reset() clears the statistics: add them up before each reset
                st = ctrls[form].statistics()
                acc[form]["queries"] += st["hull_queries"]
                acc[form]["separated"] += st["hull_separated"]

            def recorded(form):
                def policy(x):
                    r = ctrls[form].step(x)
                    record(form, r)
                    return r["u"], r
                return policy

            if kind == "closed loops":
                for x0 in x0s:       # each loop on one form, then on the other
                    for form in forms:
                        evaluation.closed_loops(prob, recorded(form), ctrls[form].reset, [x0], args.steps)
                        count(form)
            else:
                for _ in range(3):
                    for x in fresh:
                        for form in forms:
                            ctrls[form].reset()
                            record(form, ctrls[form].step(x))
                            count(form)
                for form in forms:
                    cands[form] = [ctrls[form].candidates(x) for x in fresh]
            for form in forms:
                a = acc[form]
                memb, total = np.array(a["memb"]), np.array(a["total"])
                rows.append(dict(form=form, kind=kind, file_bytes=load[form][2], load_s=load[form][0],
                                 py_load_s=load[form][1], steps=int(total.size),
                                 candidates=float(np.mean(a["nc"])),
                                 hull_queries_per_step=a["queries"] / max(1, total.size),
                                 hull_separated_per_step=a["separated"] / max(1, total.size),
                                 membership_p50_us=1e6 * float(np.percentile(memb, 50)),
                                 membership_p99_us=1e6 * float(np.percentile(memb, 99)),
                                 step_p50_us=1e6 * float(np.percentile(total, 50)),
                                 step_p99_us=1e6 * float(np.percentile(total, 99)),
                                 unboxed=ctrls[form].statistics()["unboxed_regions"]))
    a, b = cands.values()
    differ = sum(x != y for x, y in zip(a, b))
    meta = {"map": str(args.map), "sequences": len(mmap_py.sequences), "n": prob.n,
            "facets": int(sum(s.n_facets for s in mmap_py.sequences)),
            "vertices": int(sum(len(s.vertices) for s in mmap_py.sequences)),
            "closed_loops": len(x0s), "steps": args.steps, "fresh_states": len(fresh),
            "max_qps": args.forms_max_qps or "all", "candidate_sets_differing": differ,
            "cpus": os.cpu_count(), "load_average": os.getloadavg()[0]}
    return print_region_forms(args, meta, rows)


def print_region_forms(args, meta, rows):
    """The --region-forms table (or its JSON)."""
    if args.json:
        print(json.dumps({"meta": meta, "rows": rows}))
        return 0
    print(f"map {meta['map']}: {meta['sequences']} regions in R^{meta['n']}, {meta['facets']} facets, "
          f"{meta['vertices']} vertices; C++ daqp, 1 thread, max_qps {meta['max_qps']}; "
          f"{meta['closed_loops']} closed loops x {meta['steps']} steps and {meta['fresh_states']} "
          f"tau = 0 states x 3; {meta['cpus']} CPUs, load average {meta['load_average']:.1f}")
    print("| region form | file [MB] | load C++ / Python [ms] | steps | candidates/step | "
          "hull queries/step | outside without a query/step | "
          "membership p50 [us] | membership p99 [us] | step p50 [us] | step p99 [us] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['form']}, {r['kind']} | {r['file_bytes'] / 1e6:.2f} | {1e3 * r['load_s']:.1f} / "
              f"{1e3 * r['py_load_s']:.0f} | {r['steps']} | "
              f"{r['candidates']:.2f} | {r['hull_queries_per_step']:.1f} | "
              f"{r['hull_separated_per_step']:.1f} | {r['membership_p50_us']:.1f} | "
              f"{r['membership_p99_us']:.1f} | {r['step_p50_us']:.1f} | {r['step_p99_us']:.1f} |")
    print(f"candidate sets differing between the forms at the {meta['fresh_states']} tau = 0 states: {meta['candidate_sets_differing']}")
    return 0


def lazy_compare_table(args, mmap_py, cmap):
    """The controller without lazy membership and bound pruning (the full path: every region
    tested, every task solved), with lazy membership, and with both, side by side: the three step
    the same closed loops (driven by the full controller's inputs) and the same tau = 0 states,
    interleaved step by step, so that the machine's load weighs on all alike. Also checks that they
    choose the same plans."""
    import modemap.core as core

    prob = mmap_py.problem
    x0s = closed_loop_states(mmap_py, args.random_states, args.seed)
    fresh = closed_loop_states(mmap_py, args.fresh_states, args.seed + 1, fig6=False)
    variants = {"full (before)": dict(lazy_membership=False, bound_pruning=False),
                "lazy membership": dict(bound_pruning=False),
                "lazy + bound pruning": {}}
    rows, differ = [], 0
    for backend in args.backends:
        for threads in (1, 2):
            for max_qps in (1, 2, 5, 10, 0):
                ctrls = {v: core.Controller(cmap, max_qps=max_qps, threads=threads, backend=backend, **kw)
                         for v, kw in variants.items()}
                for kind in ("closed loops", "tau = 0 steps"):
                    acc = {v: dict(t=[], m=[], q=[], p=[]) for v in variants}

                    def step_all(x):
                        nonlocal differ
                        out = {}
                        for v, c in ctrls.items():
                            r = c.step(x)
                            a = acc[v]
                            a["t"].append(r["total_time"])
                            a["m"].append(r["membership_time"])
                            a["q"].append(r["qps_solved"])
                            a["p"].append(r["qps_pruned"])
                            out[v] = r
                        ref = out["full (before)"]
                        differ += any(r["z"] != ref["z"] for r in out.values())
                        return ref

                    def reset_all():
                        for c in ctrls.values():
                            c.reset()

                    if kind == "closed loops":   # driven by the full controller's inputs
                        evaluation.closed_loops(prob, lambda x: (step_all(x)["u"], {}), reset_all,
                                                x0s, args.steps)
                    else:
                        for x in fresh:
                            for c in ctrls.values():
                                c.reset()
                            step_all(x)
                    for v, a in acc.items():
                        rows.append(dict(kind=kind, variant=v, backend=backend, threads=threads,
                                         max_qps=max_qps or "all", qps=float(np.mean(a["q"])),
                                         pruned=float(np.mean(a["p"])),
                                         membership_p50_us=1e6 * float(np.median(a["m"])),
                                         membership_p99_us=1e6 * float(np.percentile(a["m"], 99)),
                                         **stats(np.array(a["t"]))))
    meta = {"map": str(args.map), "sequences": cmap.n_sequences, "closed_loops": len(x0s),
            "steps": args.steps, "fresh_states": len(fresh), "plans_differing": differ,
            "load_average": __import__("os").getloadavg()[0]}
    if args.json:
        print(json.dumps({"meta": meta, "rows": rows}))
        return 0
    print(f"map {meta['map']} ({meta['sequences']} sequences); {len(x0s)} closed loops x {args.steps} steps "
          f"and {len(fresh)} tau = 0 states, the three variants interleaved step by step; load average "
          f"{meta['load_average']:.1f}; steps whose applied sequence differs from the full path's: {differ}")
    print("| steps | backend | threads | max_qps | variant | QPs/step | pruned/step | membership p50 / p99 [us] | "
          "p50 [us] | p99 [us] | max [us] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['kind']} | {r['backend']} | {r['threads']} | {r['max_qps']} | {r['variant']} | {r['qps']:.2f} | "
              f"{r['pruned']:.2f} | {r['membership_p50_us']:.0f} / {r['membership_p99_us']:.0f} | "
              f"{r['p50_us']:.0f} | {r['p99_us']:.0f} | {r['max_us']:.0f} |")
    return 0


def stats(t):
    return {"p50_us": 1e6 * float(np.percentile(t, 50)), "p99_us": 1e6 * float(np.percentile(t, 99)),
            "max_us": 1e6 * float(np.max(t)), "steps": int(t.size)}


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default=str(ROOT / "maps" / "pendulum.modemap"))
    ap.add_argument("--steps", type=int, default=100, help="closed-loop steps per initial state")
    ap.add_argument("--random-states", type=int, default=33)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fresh-states", type=int, default=400, help="random covered states for tau = 0 steps (0: no tau = 0 or membership rows)")
    ap.add_argument("--python-steps", type=int, default=20,
                    help="steps per state for the Python reference (0: no Python rows)")
    ap.add_argument("--miqp-states", type=int, default=3, help="states for the exact MIQP (0 = skip)")
    ap.add_argument("--miqp-time-limit", type=float, default=60.0)
    ap.add_argument("--no-lazy-membership", dest="lazy_membership", action="store_false",
                    help="latency rows: test every region at every step (the controller before lazy membership)")
    ap.add_argument("--no-bound-pruning", dest="bound_pruning", action="store_false",
                    help="latency rows: solve every task (no pruning by the lower bounds)")
    ap.add_argument("--lazy-compare", action="store_true",
                    help="only the table of the full path against lazy membership and bound pruning, "
                         "interleaved step by step")
    ap.add_argument("--no-enumeration", dest="enumeration", action="store_false",
                    help="skip the rows on the map of all 2^N sequences")
    ap.add_argument("--paced", action="store_true",
                    help="also run with a 10 ms period (workers asleep), without and with prewarm()")
    ap.add_argument("--paced-only", action="store_true", help="only the paced rows (with --paced)")
    ap.add_argument("--paced-steps", type=int, default=30, help="steps per closed loop when paced")
    ap.add_argument("--prewarm-lead-us", type=float, default=300.0,
                    help="prewarm() this long before each paced step (< the workers' spin, 500 us)")
    ap.add_argument("--backends", type=lambda s: s.split(","), default=["daqp", "osqp"],
                    help="comma-separated QP backends of the latency rows (default daqp,osqp)")
    ap.add_argument("--loss", action="store_true",
                    help="only the loss-of-optimality table (every candidate order)")
    ap.add_argument("--order", choices=ORDERS, default=None,
                    help="candidate order of the latency rows (default: the controller's)")
    ap.add_argument("--loss-states", type=int, default=611,
                    help="seeded feasible states for --loss (the paper: 611)")
    ap.add_argument("--rt", action="store_true",
                    help="run under SCHED_FIFO priority 10 (root; the workers inherit it), as a "
                         "real-time controller would on a shared machine")
    ap.add_argument("--memory", nargs="*", metavar="MAP",
                    help="only the memory table, for these maps (default --map)")
    ap.add_argument("--workspace-memory-mb", default="default",
                    help="the controller's budget for shifts prepared at load (--memory; "
                         "default: the controller's default)")
    ap.add_argument("--memory-python", default=None,
                    help="the interpreter whose modemap.core --memory measures (another "
                         "checkout's .venv/bin/python for a before/after table)")
    ap.add_argument("--memory-backends", default="daqp,osqp", help="--memory: backends")
    ap.add_argument("--memory-orders", default="cost",
                    help="--memory: candidate orders (interval: vertex costs at load)")
    ap.add_argument("--memory-shifts", default="no,yes", help="--memory: prepare_shifts values")
    ap.add_argument("--region-forms", action="store_true",
                    help="only the table of the map as stored against its vertex-form copy")
    ap.add_argument("--forms-max-qps", type=int, default=0,
                    help="max_qps of the controllers of --region-forms (0 = all)")
    ap.add_argument("--report-after-command", action="store_true",
                    help="the C++ controller with report_after_command (as modemap-controller runs "
                         "it): the step's time is up to the command, the report after it")
    ap.add_argument("--json", action="store_true")
    return ap.parse_args(argv)


def latency_rows(args, core, cmap, mmap_py, x0s, settings):
    """The rows of the latency table: closed loops, tau = 0 steps, membership, the enumeration
    map, the paced loop, the Python reference and the exact MIQP."""
    prob = mmap_py.problem
    rows = []
    for backend in (() if args.paced_only else args.backends):
        for threads in (1, 2):
            for max_qps in (1, 2, 5, 10, 0):
                r = run_cpp(core, cmap, prob, x0s, args.steps, backend, threads, max_qps, settings)
                rows.append(dict(controller=f"C++ {backend}", threads=threads,
                                 max_qps=max_qps or "all", mean_qps=r["mean_qps"],
                                 fallbacks=r["fallbacks"], closed_loop_cost=r["cost"],
                                 membership_p50_us=1e6 * float(np.median(r["membership"])),
                                 p99_with_plan_us=(1e6 * float(np.percentile(r["steady"], 99))
                                                   if r["steady"] else None),
                                 **stats(r["times"])))
    # tau = 0 steps at random covered states: several candidate QPs per step
    fresh = closed_loop_states(mmap_py, args.fresh_states, args.seed + 1, fig6=False)
    for backend in (() if args.paced_only or not fresh else args.backends):
        for threads in (1, 2):
            for max_qps in (1, 2, 5, 10, 0):
                memb = []
                t, q, fb = run_fresh(core, cmap, fresh, backend, threads, max_qps, settings,
                                     membership=memb)
                rows.append(dict(controller=f"C++ {backend}, tau = 0 steps", threads=threads,
                                 max_qps=max_qps or "all", mean_qps=q, fallbacks=fb,
                                 closed_loop_cost=None, membership_p50_us=1e6 * float(np.median(memb)),
                                 **stats(t)))
    if not args.paced_only and fresh:
        for prefilter in (False, True):
            t, q, unboxed = run_membership(core, cmap, fresh, prefilter)
            rows.append(dict(controller=f"membership only, tau = 0 steps, prefilter {'on' if prefilter else 'off'}"
                                        f" ({cmap.n_sequences - unboxed} boxes)",
                             threads=1, max_qps="-", mean_qps=None, fallbacks=None, closed_loop_cost=None,
                             candidates=q, **stats(t)))
    # Many QPs per step: the map of all 2^N sequences (exact hybrid MPC by enumeration).
    if args.enumeration and is_pendulum(mmap_py) and not args.paced_only:
        import tempfile

        sys.path.insert(0, str(ROOT / "tests"))
        import core_maps

        with tempfile.TemporaryDirectory() as tmp:
            emap = core.load_map(str(core_maps.enumeration_map(tmp)))
        for threads in (1, 2):
            for max_qps in (5, 0):
                t, q, fb = run_fresh(core, emap, fresh[:50], "daqp", threads, max_qps, settings,
                                     repeats=2)
                rows.append(dict(controller=f"C++ daqp, all {emap.n_sequences} sequences, tau = 0",
                                 threads=threads, max_qps=max_qps or "all", mean_qps=q,
                                 fallbacks=fb, closed_loop_cost=None, **stats(t)))
    if args.paced:
        lead = args.prewarm_lead_us * 1e-6
        for threads in (1, 2):
            for max_qps in (1, 0):
                for pre in (0.0, lead):
                    r = run_cpp(core, cmap, prob, x0s[:17], args.paced_steps, "daqp", threads,
                                max_qps, settings, period=0.01, prewarm_lead=pre)
                    label = "C++ daqp, 10 ms period" + (f", prewarm() {pre * 1e6:.0f} us ahead" if pre else "")
                    rows.append(dict(controller=label, threads=threads, max_qps=max_qps or "all",
                                     mean_qps=r["mean_qps"], fallbacks=r["fallbacks"],
                                     closed_loop_cost=r["cost"],
                                     p99_with_plan_us=(1e6 * float(np.percentile(r["steady"], 99))
                                                       if r["steady"] else None),
                                     **stats(r["times"])))
    for max_qps in (() if args.paced_only or args.python_steps < 1 else (1, None)):
        t, q = run_python(mmap_py, prob, x0s[:17], args.python_steps, max_qps, settings)
        rows.append(dict(controller="Python reference (DAQP)", threads=1, max_qps=max_qps or "all",
                         mean_qps=q, fallbacks=None, closed_loop_cost=None, **stats(t)))
    miqp = None
    if args.miqp_states > 0 and not args.paced_only:
        t, st, label = run_miqp(prob, x0s, args.miqp_states, args.miqp_time_limit)
        miqp = dict(controller=f"exact MIQP ({label}; {args.miqp_states} states, limit {args.miqp_time_limit:g} s)",
                    threads=1, max_qps="-", mean_qps=None, fallbacks=None, closed_loop_cost=None,
                    statuses=st, **stats(t))
        rows.append(miqp)
    return rows, miqp


def main(argv=None):
    args = parse_args(argv)
    settings = controller_settings(args)
    if args.memory is not None:
        return memory_table(args.memory or [args.map], args.workspace_memory_mb,
                            python=args.memory_python,
                            backends=tuple(args.memory_backends.split(",")),
                            orders=tuple(args.memory_orders.split(",")),
                            shift_modes=tuple(v == "yes" for v in args.memory_shifts.split(",")))
    if args.rt:
        import os

        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))

    import modemap.core as core
    from modemap.map_file import read_map

    mmap_py = read_map(args.map)
    cmap = core.load_map(args.map)
    if args.loss:
        return loss_table(args, mmap_py)
    if args.region_forms:
        return region_forms_table(args, mmap_py)
    if args.lazy_compare:
        return lazy_compare_table(args, mmap_py, cmap)
    x0s = closed_loop_states(mmap_py, args.random_states, args.seed)
    if not x0s:
        print(f"bench_controller: the map {args.map} covers none of the sampled states", file=sys.stderr)
        return 1
    rows, miqp = latency_rows(args, core, cmap, mmap_py, x0s, settings)
    meta = {"map": str(args.map), "sequences": cmap.n_sequences, "initial_states": len(x0s),
            "steps_per_state": args.steps, "machine": platform.processor() or platform.machine(),
            "cpus": __import__("os").cpu_count(), "load_average": __import__("os").getloadavg()[0],
            "sched_fifo": bool(args.rt), "settings": settings}
    if args.json:
        print(json.dumps({"meta": meta, "rows": rows}))
        return 0
    loops = (f"{min(17, len(x0s))} paced closed loops x {args.paced_steps} steps" if args.paced_only
             else f"{meta['initial_states']} closed loops x {args.steps} steps")
    settings = "".join(f", {k} {('on' if v else 'off') if isinstance(v, bool) else v}"
                       for k, v in settings.items())
    print(f"map {meta['map']} ({meta['sequences']} sequences), {loops}, {meta['cpus']} CPUs, "
          f"load average {meta['load_average']:.1f}{', SCHED_FIFO' if args.rt else ''}{settings}")
    print("| controller | threads | max_qps | QPs/step | membership p50 [us] | p50 [us] | p99 [us] | "
          "p99 with a plan [us] | max [us] | fallbacks |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        q = "-" if r["mean_qps"] is None else f"{r['mean_qps']:.2f}"
        fb = "-" if r["fallbacks"] is None else r["fallbacks"]
        mb = f"{r['membership_p50_us']:.1f}" if r.get("membership_p50_us") is not None else "-"
        pp = "-" if r.get("p99_with_plan_us") is None else f"{r['p99_with_plan_us']:.1f}"
        print(f"| {r['controller']} | {r['threads']} | {r['max_qps']} | {q} | {mb} | {r['p50_us']:.1f} | "
              f"{r['p99_us']:.1f} | {pp} | {r['max_us']:.1f} | {fb} |")
    if miqp:
        print(f"MIQP statuses: {miqp['statuses']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
