#!/usr/bin/env python3
"""Benchmark: exact hybrid MPC (MIQP) solve time per formulation and solver.

States: the 17 pendulum Fig. 6 states and the three humanoid Fig. 7 states. Prints a Markdown
table (median / max solve time, time-outs reported as such). Usage:

    .venv/bin/python tools/bench_miqp.py [--time-limit 60] [--scip-states 2] [--skip-scip]
"""
import argparse
import statistics
import sys
import time

import numpy as np

from modemap.hybrid_mpc import solve_miqp
from modemap.systems import humanoid, pendulum


def run(problem, states, formulation, solver, time_limit):
    rows = []
    for x0 in states:
        r = solve_miqp(problem, x0, formulation=formulation, solver=solver, time_limit=time_limit)
        rows.append(r)
        print(f"  {problem.name:9s} {formulation:11s} {solver:5s} {r.status:10s} "
              f"cost {r.cost:10.4f} {r.solve_time_s:7.2f} s", file=sys.stderr, flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per MIQP (default 60)")
    ap.add_argument("--scip-states", type=int, default=2,
                    help="how many pendulum states SCIP is run on (it is slow; default 2)")
    ap.add_argument("--skip-scip", action="store_true")
    args = ap.parse_args()
    pend, hum = pendulum.problem(), humanoid.problem()
    cases = []
    for f in ("convex-hull", "perspective", "bigm"):
        cases.append(("pendulum (17 Fig. 6 states)", pend, pendulum.FIG6_STATES, f, "bnb"))
    for f in ("convex-hull", "perspective", "bigm"):
        cases.append(("humanoid (3 Fig. 7 states)", hum, list(humanoid.FIG7_STATES.values()), f, "bnb"))
    if not args.skip_scip:
        for f in ("convex-hull", "bigm"):
            cases.append((f"pendulum ({args.scip_states} Fig. 6 states)", pend,
                          pendulum.FIG6_STATES[:args.scip_states], f, "scip"))
        cases.append(("humanoid (3 Fig. 7 states)", hum, list(humanoid.FIG7_STATES.values()),
                      "convex-hull", "scip"))
    lines = [f"Time limit {args.time_limit:g} s per MIQP; {time.strftime('%Y-%m-%d')}; "
             "times are wall clock of the solve call.", "",
             "| states | formulation | solver | optimal | time-outs (incumbent / none) | median s | max s | per-state s |",
             "|---|---|---|---|---|---|---|---|"]
    for label, prob, states, f, solver in cases:
        res = run(prob, states, f, solver, args.time_limit)
        t = [r.solve_time_s for r in res]
        opt = sum(r.status == "optimal" for r in res)
        to_inc = sum(r.status == "time_limit" and r.has_solution for r in res)
        to_none = sum(r.status == "time_limit" and not r.has_solution for r in res)
        per = ", ".join(f"{x:.2f}{'*' if r.status == 'time_limit' else ''}" for x, r in zip(t, res)) \
            if len(res) <= 3 else "-"
        lines.append(f"| {label} | {f} | {solver} | {opt}/{len(res)} | {to_inc} / {to_none} | "
                     f"{statistics.median(t):.3f} | {max(t):.3f} | {per} |")
    lines.append("")
    lines.append("`*` = stopped by the time limit. Paper (Gurobi 7, 2.4 GHz i7): 2.3 s, 9.6 s, 3.0 s "
                 "on the three humanoid states.")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
