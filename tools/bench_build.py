#!/usr/bin/env python3
"""Benchmark of the map build (issue 3): `modemap build SYSTEM --samples N` wall time, peak
memory and where the time goes; optionally the per-state time of the MIQP oracle.

    .venv/bin/python tools/bench_build.py [--system pendulum] [--samples 50000] [--miqp-states 0]

The build runs as a child process (`python -m modemap.cli build ... --json`); peak memory is the
child's maximum resident set size (getrusage). Prints a markdown table.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def bench_build(system, samples, seed, oracle):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"{system}.modemap"
        cmd = [sys.executable, "-m", "modemap.cli", "build", system, "-o", str(out), "--samples",
               str(samples), "--seed", str(seed), "--oracle", oracle, "--json", "--no-progress"]
        env = dict(os.environ, PYTHONPATH=str(ROOT / "python"))
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            raise SystemExit(f"build failed ({r.returncode}):\n{r.stderr}")
        peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        return wall, peak_kb / 1024.0, json.loads(r.stdout), " ".join(cmd[3:]).replace(str(out), "FILE")


def bench_miqp(system, states, seed, time_limit):
    sys.path.insert(0, str(ROOT / "python"))
    from modemap.coverage import EnumerationOracle
    from modemap.hybrid_mpc import solve_miqp
    from modemap.systems import load_problem

    prob = load_problem(system)
    lo, hi = prob.sample_box
    X = np.random.default_rng(seed).uniform(lo, hi, size=(states, prob.n))
    exact = EnumerationOracle(prob) if prob.system.n_modes ** prob.N <= 4096 else None
    rows = []
    for form, solver in (("convex-hull", "bnb"), ("bigm", "bnb"), ("convex-hull", "scip"),
                         ("bigm", "scip")):
        times, statuses, agree = [], {}, 0
        for x in X:
            r = solve_miqp(prob, x, formulation=form, solver=solver, time_limit=time_limit)
            times.append(r.solve_time_s)
            statuses[r.status] = statuses.get(r.status, 0) + 1
            if exact is not None:
                e = exact(x)
                agree += (e.z == r.z) or (e.z is None and r.z is None)
        rows.append((f"{form}, {solver}", np.median(times), np.max(times), statuses,
                     agree if exact is not None else None))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--system", default="pendulum")
    ap.add_argument("--samples", type=int, default=50000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--oracle", default="auto", choices=["auto", "miqp", "enumeration"])
    ap.add_argument("--miqp-states", type=int, default=0,
                    help="also time the MIQP oracle (bnb and SCIP, both formulations) at this many states")
    ap.add_argument("--miqp-time-limit", type=float, default=10.0)
    args = ap.parse_args(argv)

    wall, peak_mb, s, cmd = bench_build(args.system, args.samples, args.seed, args.oracle)
    a = s["approximation"]
    o = s.get("oracle", {})
    setup = o.get("setup_time_s", 0.0)
    print(f"`modemap {cmd}` ({os.cpu_count()} cores)\n")
    print("| quantity | value |\n|---|---|")
    print(f"| wall time (process, incl. imports and set-up) | {wall:.1f} s |")
    print(f"| peak memory (max RSS) | {peak_mb:.0f} MB |")
    print(f"| oracle | {o.get('oracle', '?')} |")
    if setup:
        print(f"| oracle set-up: condense {o.get('sequences')} sequences + {o.get('setup_lps')} "
              f"outer-bound LPs | {setup:.1f} s |")
    print(f"| sampling loop (Algorithm 2) | {s['wall_time_s']:.2f} s |")
    print(f"| oracle calls (exact hybrid MPC) | {s['oracle_calls']} calls, {s['oracle_time_s']:.2f} s |")
    print(f"| LPs over C_z (Algorithms 3-4) | {a['lps']} LPs, {a['lp_time_s']:.2f} s |")
    print(f"| prefilter LPs (relaxation) | {s['filter_lps']} LPs, {s['filter_time_s']:.2f} s |")
    print(f"| hull updates (Qhull) | {a['hull_updates']} updates + {a['hull_rebuilds']} builds, "
          f"{a['hull_time_s']:.3f} s |")
    print(f"| vectorized membership + outer bound | {s['membership_time_s']:.2f} s |")
    print(f"| samples: covered / infeasible (relaxation + exact) / grown / incomplete | "
          f"{s['covered']} / {s['relaxation_infeasible']} + {s['infeasible']} / {s['grown']} / "
          f"{s['grow_incomplete']} |")
    print(f"| sequences, facets total (max) | {s['sequences']}, {s['facets_total']} "
          f"({s['facets_max']}) |")
    if args.miqp_states:
        print(f"\nMIQP oracle (`solve_miqp`, time limit {args.miqp_time_limit:g} s)"
              f" at {args.miqp_states} random states of the sample box:\n")
        print("| formulation, solver | median s | max s | statuses | same z as enumeration |\n|---|---|---|---|---|")
        for form, med, mx, st, agree in bench_miqp(args.system, args.miqp_states, args.seed,
                                                   args.miqp_time_limit):
            print(f"| {form} | {med:.3f} | {mx:.3f} | {st} | "
                  f"{'-' if agree is None else f'{agree}/{args.miqp_states}'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
