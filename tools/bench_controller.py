#!/usr/bin/env python3
"""Per-control-step latency of the C++ controller (modemap.core) on a map, by backend, threads and
max_qps, and side by side in the same run the Python reference controller and exact hybrid MPC.

Each configuration runs the same closed loops (nominal PWA system, from the 17 Fig. 6 states and
seeded random covered states) and times every step with the controller's own clock
(StepResult.total_time: membership + QPs + choice, no Python overhead). Prints a Markdown table.

    .venv/bin/python tools/bench_controller.py --map maps/pendulum.modemap [--json]
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def closed_loop_states(mmap_py, n_random, steps, seed):
    """Initial states: Fig. 6 plus random states that the map covers."""
    from modemap.systems import pendulum

    rng = np.random.default_rng(seed)
    x0s = [np.asarray(x, float) for x in pendulum.FIG6_STATES] if mmap_py.problem.n == 2 else []
    lo, hi = mmap_py.problem.sample_box
    tries = 0
    while len(x0s) < 17 + n_random and tries < 100000:
        tries += 1
        x = rng.uniform(lo, hi)
        if mmap_py.candidates(x):
            x0s.append(x)
    return x0s


def run_cpp(core, cmap, prob, x0s, steps, backend, threads, max_qps, period=0.0):
    ctrl = core.Controller(cmap, max_qps=max_qps, threads=threads, backend=backend)
    times, qps, fallbacks, cost = [], [], 0, 0.0
    for x0 in x0s:
        ctrl.reset()
        x = np.array(x0, float)
        for _ in range(steps):
            if period:
                time.sleep(period)
            r = ctrl.step(x)
            times.append(r["total_time"])
            qps.append(r["qps_solved"])
            fallbacks += r["fallback"] is not None
            cost += float(x @ prob.Q @ x + r["u"] @ prob.R @ r["u"])
            try:
                x, _ = prob.system.step(x, r["u"])
            except ValueError:
                break
    return np.array(times), float(np.mean(qps)), fallbacks, cost


def run_fresh(core, cmap, states, backend, threads, max_qps, repeats=5):
    """tau = 0 steps (reset before each): every candidate of Z_f(x), no shifted sequence."""
    ctrl = core.Controller(cmap, max_qps=max_qps, threads=threads, backend=backend)
    times, qps, fallbacks = [], [], 0
    for _ in range(repeats):
        for x in states:
            ctrl.reset()
            r = ctrl.step(x)
            times.append(r["total_time"])
            qps.append(r["qps_solved"])
            fallbacks += r["fallback"] is not None
    return np.array(times), float(np.mean(qps)), fallbacks


def run_python(mmap_py, prob, x0s, steps, max_qps):
    from modemap.controller import ReferenceController

    ctrl = ReferenceController(mmap_py, max_qps=max_qps)
    times, qps, cost = [], [], 0.0
    for x0 in x0s:
        ctrl.reset()
        x = np.array(x0, float)
        for _ in range(steps):
            t0 = time.perf_counter()
            r = ctrl.step(x)
            times.append(time.perf_counter() - t0)
            qps.append(r.qps_solved)
            cost += float(x @ prob.Q @ x + r.u @ prob.R @ r.u)
            try:
                x, _ = prob.system.step(x, r.u)
            except ValueError:
                break
    return np.array(times), float(np.mean(qps)), cost


def run_miqp(prob, x0s, n_states, time_limit):
    from modemap.hybrid_mpc import solve_miqp

    times, statuses, label = [], [], ""
    for x0 in x0s[:n_states]:
        r = solve_miqp(prob, x0, time_limit=time_limit)
        times.append(r.solve_time_s)
        statuses.append(r.status)
        label = f"{r.solver}, {r.formulation}"
    return np.array(times), statuses, label


def stats(t):
    return {"p50_us": 1e6 * float(np.percentile(t, 50)), "p99_us": 1e6 * float(np.percentile(t, 99)),
            "max_us": 1e6 * float(np.max(t)), "steps": int(t.size)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default=str(ROOT / "maps" / "pendulum.modemap"))
    ap.add_argument("--steps", type=int, default=100, help="closed-loop steps per initial state")
    ap.add_argument("--random-states", type=int, default=33)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fresh-states", type=int, default=400, help="random covered states for tau = 0 steps")
    ap.add_argument("--python-steps", type=int, default=20, help="steps per state for the Python reference")
    ap.add_argument("--miqp-states", type=int, default=3, help="states for the exact MIQP (0 = skip)")
    ap.add_argument("--miqp-time-limit", type=float, default=60.0)
    ap.add_argument("--no-enumeration", dest="enumeration", action="store_false",
                    help="skip the rows on the map of all 2^N sequences")
    ap.add_argument("--paced", action="store_true", help="also run with a 10 ms period (workers asleep)")
    ap.add_argument("--rt", action="store_true",
                    help="run under SCHED_FIFO priority 10 (root; the workers inherit it), as a "
                         "real-time controller would on a shared machine")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.rt:
        import os

        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))

    import modemap.core as core
    from modemap.map_file import read_map

    mmap_py = read_map(args.map)
    prob = mmap_py.problem
    cmap = core.load_map(args.map)
    x0s = closed_loop_states(mmap_py, args.random_states, args.steps, args.seed)
    rows = []
    for backend in ("daqp", "osqp"):
        for threads in (1, 2):
            for max_qps in (1, 2, 5, 0):
                t, q, fb, cost = run_cpp(core, cmap, prob, x0s, args.steps, backend, threads, max_qps)
                rows.append(dict(controller=f"C++ {backend}", threads=threads,
                                 max_qps=max_qps or "all", mean_qps=q, fallbacks=fb,
                                 closed_loop_cost=cost, **stats(t)))
    # tau = 0 steps at random covered states: several candidate QPs per step
    fresh = closed_loop_states(mmap_py, args.fresh_states, 1, args.seed + 1)[17:]
    for backend in ("daqp", "osqp"):
        for threads in (1, 2):
            for max_qps in (1, 2, 5, 0):
                t, q, fb = run_fresh(core, cmap, fresh, backend, threads, max_qps)
                rows.append(dict(controller=f"C++ {backend}, tau = 0 steps", threads=threads,
                                 max_qps=max_qps or "all", mean_qps=q, fallbacks=fb,
                                 closed_loop_cost=None, **stats(t)))
    # Many QPs per step: the map of all 2^N sequences (exact hybrid MPC by enumeration).
    if args.enumeration and prob.n == 2:
        import tempfile

        sys.path.insert(0, str(ROOT / "tests"))
        import core_maps

        with tempfile.TemporaryDirectory() as tmp:
            emap = core.load_map(str(core_maps.enumeration_map(tmp)))
        for threads in (1, 2):
            for max_qps in (5, 0):
                t, q, fb = run_fresh(core, emap, fresh[:50], "daqp", threads, max_qps, repeats=2)
                rows.append(dict(controller=f"C++ daqp, all {emap.n_sequences} sequences, tau = 0",
                                 threads=threads, max_qps=max_qps or "all", mean_qps=q,
                                 fallbacks=fb, closed_loop_cost=None, **stats(t)))
    if args.paced:
        for threads in (1, 2):
            t, q, fb, cost = run_cpp(core, cmap, prob, x0s[:17], 30, "daqp", threads, 0, period=0.01)
            rows.append(dict(controller="C++ daqp, 10 ms period", threads=threads, max_qps="all",
                             mean_qps=q, fallbacks=fb, closed_loop_cost=cost, **stats(t)))
    for max_qps in (1, None):
        t, q, cost = run_python(mmap_py, prob, x0s[:17], args.python_steps, max_qps)
        rows.append(dict(controller="Python reference (DAQP)", threads=1, max_qps=max_qps or "all",
                         mean_qps=q, fallbacks=None, closed_loop_cost=None, **stats(t)))
    miqp = None
    if args.miqp_states > 0:
        t, st, label = run_miqp(prob, x0s, args.miqp_states, args.miqp_time_limit)
        miqp = dict(controller=f"exact MIQP ({label}; {args.miqp_states} states, limit {args.miqp_time_limit:g} s)",
                    threads=1, max_qps="-", mean_qps=None, fallbacks=None, closed_loop_cost=None,
                    statuses=st, **stats(t))
        rows.append(miqp)
    meta = {"map": str(args.map), "sequences": cmap.n_sequences, "initial_states": len(x0s),
            "steps_per_state": args.steps, "machine": platform.processor() or platform.machine(),
            "cpus": __import__("os").cpu_count(), "load_average": __import__("os").getloadavg()[0],
            "sched_fifo": bool(args.rt)}
    if args.json:
        print(json.dumps({"meta": meta, "rows": rows}))
        return 0
    print(f"map {meta['map']} ({meta['sequences']} sequences), {meta['initial_states']} closed loops "
          f"x {args.steps} steps, {meta['cpus']} CPUs, load average {meta['load_average']:.1f}"
          f"{', SCHED_FIFO' if args.rt else ''}")
    print("| controller | threads | max_qps | QPs/step | p50 [us] | p99 [us] | max [us] | fallbacks |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        q = "-" if r["mean_qps"] is None else f"{r['mean_qps']:.2f}"
        fb = "-" if r["fallbacks"] is None else r["fallbacks"]
        print(f"| {r['controller']} | {r['threads']} | {r['max_qps']} | {q} | {r['p50_us']:.1f} | "
              f"{r['p99_us']:.1f} | {r['max_us']:.1f} | {fb} |")
    if miqp:
        print(f"MIQP statuses: {miqp['statuses']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
