#!/usr/bin/env python3
"""Benchmark of the map build (issues 3, 9): `modemap build SYSTEM --samples N` wall time, peak
memory and where the time goes; optionally the per-state time of the MIQP oracle.

    .venv/bin/python tools/bench_build.py [--system pendulum] [--samples 50000] [--miqp-states 0]
    .venv/bin/python tools/bench_build.py --system humanoid --samples 10000 --workers 1,2 \
        [--facet-budgets 128,256,1024] [--time-limit S] [--oracle miqp]

The build runs as a child process (`python -m modemap.cli build ... --json`); peak memory is the
child's maximum resident set size (wait4; Dask workers are separate processes, reported by the
build as their own). With several --workers or --facet-budgets, one build per value and one row
each: wall time, MIQPs and their time, sequences, polytopes, facets (mean, max), file size, peak
memory, and the coverage of a seeded set of 2000 domain states (states some domain admits: the
fraction inside some polytope of the map). The Dask projection: the build's parallel share
(steps 2-4: MIQPs and prefilter LPs) divided by W, plus its sequential share.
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


def bench_build(system, samples, seed, oracle, extra=(), coverage_states=0):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"{system}.modemap"
        cmd = [sys.executable, "-m", "modemap.cli", "build", system, "-o", str(out), "--samples",
               str(samples), "--seed", str(seed), "--oracle", oracle, "--json", "--no-progress",
               *extra]
        env = dict(os.environ, PYTHONPATH=str(ROOT / "python"))
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        with tempfile.TemporaryFile() as so, tempfile.TemporaryFile() as se:
            import threading

            def pump(src, dst):
                for chunk in iter(lambda: src.read(65536), b""):
                    dst.write(chunk)

            ts = [threading.Thread(target=pump, args=(p.stdout, so)),
                  threading.Thread(target=pump, args=(p.stderr, se))]
            for t in ts:
                t.start()
            _, status, ru = os.wait4(p.pid, 0)
            for t in ts:
                t.join()
            p.returncode = os.waitstatus_to_exitcode(status)
            so.seek(0)
            se.seek(0)
            stdout, stderr = so.read().decode(), se.read().decode()
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            raise SystemExit(f"build failed ({p.returncode}):\n{stderr}")
        summary = json.loads(stdout)
        if coverage_states:
            summary["coverage"] = domain_coverage(system, out, coverage_states)
        return wall, ru.ru_maxrss / 1024.0, summary, " ".join(cmd[3:]).replace(str(out), "FILE")


def domain_coverage(system, path, count, seed=12345):
    """(covered, count): seeded states some domain admits, and how many lie in some polytope."""
    sys.path.insert(0, str(ROOT / "python"))
    from modemap.coverage import DomainSampler
    from modemap.map_file import read_map
    from modemap.map_file import RegionStack

    mmap = read_map(path)
    prob = mmap.problem
    lo, hi = np.array(mmap.metadata["sample_box"]["lower"]), np.array(mmap.metadata["sample_box"]["upper"])
    ds = DomainSampler(prob, np.random.default_rng(seed))
    rng = np.random.default_rng(seed)
    X = np.zeros((0, prob.n))
    while len(X) < count:
        B = rng.uniform(lo, hi, size=(20000, prob.n))
        X = np.vstack([X, B[ds.admitted(B)[0]]])
    X = X[:count]
    stack = RegionStack(mmap.sequences, prob.n)
    covered = int(np.sum(np.any(stack.membership(X, 1e-9), axis=1)))
    return covered, count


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


def facet_sweep(system, budgets, sequence, samples, seed, held_out=1500):
    """The representation alone: Algorithm 2 with an oracle restricted to one mode sequence
    (its condensed QP decides feasibility), one build per facet budget; coverage of that
    sequence's feasible set on seeded domain states where its QP is feasible."""
    sys.path.insert(0, str(ROOT / "python"))
    from modemap.condensing import condense
    from modemap.coverage import DomainSampler, FunctionOracle, MapBuilder, OracleResult
    from modemap.map_file import to_bytes
    from modemap.qp import solve_condensed
    from modemap.systems import load_problem

    prob = load_problem(system)
    z = tuple(int(c) - 1 for c in (sequence.split("^")[0] * int(sequence.split("^")[1])
                                  if "^" in sequence else sequence))
    qp = condense(prob, z)

    def oracle(x):
        t0 = time.perf_counter()
        sol = solve_condensed(qp, x)
        if not sol.solved:
            return OracleResult("infeasible", None, np.inf, time.perf_counter() - t0)
        return OracleResult("optimal", z, sol.cost, time.perf_counter() - t0)

    restricted = FunctionOracle(oracle, cheap=True, description={"oracle": f"restricted to {sequence}"})
    rng = np.random.default_rng(99)
    ds = DomainSampler(prob, np.random.default_rng(5))
    X = np.zeros((0, prob.n))
    while len(X) < held_out:
        B = rng.uniform(*prob.sample_box, size=(20000, prob.n))
        X = np.vstack([X, B[ds.admitted(B)[0]]])
    H = np.array([x for x in X[:held_out] if solve_condensed(qp, x).solved])
    print(f"`tools/bench_build.py --system {system} --facet-sweep {','.join(map(str, budgets))} "
          f"--sequence {sequence} --samples {samples}`: {len(H)} of {held_out} seeded domain "
          f"states are feasible for {sequence}\n")
    print("| facet budget | wall s | polytopes | facets mean / max | vertices mean | hull s | "
          "LPs | file MB | coverage of the feasible states |\n|---|---|---|---|---|---|---|---|---|")
    for bud in budgets:
        t0 = time.perf_counter()
        b = MapBuilder(prob, seed=seed, oracle=restricted, facet_budget=bud)
        b.run(samples)
        wall = time.perf_counter() - t0
        s = b.summary()
        cov = b.covered_mask(H)
        a = b.approx_stats
        size = len(to_bytes(b.to_map()))
        print(f"| {bud or 'none'} | {wall:.0f} | {s['polytopes']} | {s['facets_mean']:.0f} / "
              f"{s['facets_max']} | {s['vertices_total'] / max(s['polytopes'], 1):.1f} | "
              f"{a.hull_time_s:.1f} | {a.lps} | {size / 1e6:.2f} | {cov.sum()} "
              f"({100.0 * cov.mean():.1f} %) |", flush=True)
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--system", default="pendulum")
    ap.add_argument("--samples", type=int, default=50000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--oracle", default="auto", choices=["auto", "miqp", "enumeration"])
    ap.add_argument("--workers", default="1", help="comma list: one build per worker count")
    ap.add_argument("--facet-budgets", default="", help="comma list: one build per facet budget")
    ap.add_argument("--time-limit", type=float, default=None, help="per MIQP, seconds")
    ap.add_argument("--coverage-states", type=int, default=2000,
                    help="seeded domain states for the coverage column (0: none)")
    ap.add_argument("--facet-sweep", default="",
                    help="comma list of facet budgets: the representation alone, one sequence")
    ap.add_argument("--sequence", default="1^10", help="with --facet-sweep: 1-based modes, "
                    "e.g. 1^10 or 2211111111")
    ap.add_argument("--miqp-states", type=int, default=0,
                    help="also time the MIQP oracle (bnb and SCIP, both formulations) at this many states")
    ap.add_argument("--miqp-time-limit", type=float, default=10.0)
    args = ap.parse_args(argv)
    if args.facet_sweep:
        return facet_sweep(args.system, [int(b) for b in args.facet_sweep.split(",")],
                           args.sequence, args.samples, args.seed)
    workers = [int(w) for w in args.workers.split(",") if w]
    budgets = [int(b) for b in args.facet_budgets.split(",") if b] or [None]
    runs = [(w, bud) for bud in budgets for w in workers]
    common = [] if args.time_limit is None else ["--time-limit", str(args.time_limit)]
    if len(runs) > 1:
        return compare(args, runs, common)

    wall, peak_mb, s, cmd = bench_build(args.system, args.samples, args.seed, args.oracle,
                                        common + (["--workers", str(workers[0])] if workers[0] > 1 else [])
                                        + ([] if budgets[0] is None else ["--facet-budget", str(budgets[0])]),
                                        args.coverage_states)
    a = s["approximation"]
    o = s.get("oracle", {})
    ph = s.get("phases_s", {})
    print(f"`modemap {cmd}` ({os.cpu_count()} cores)\n")
    print("| quantity | value |\n|---|---|")
    print(f"| wall time (process, incl. imports and set-up) | {wall:.1f} s |")
    print(f"| phases | " + ", ".join(f"{k} {v:.1f} s" for k, v in ph.items()) + " |")
    print(f"| peak memory (max RSS) | {peak_mb:.0f} MB |")
    print(f"| oracle | {o.get('oracle', '?')} |")
    print(f"| samples in the domains / box draws | {s['samples']} / {s['box_samples']} |")
    print(f"| oracle calls (exact hybrid MPC) | {s['oracle_calls']} calls, {s['oracle_time_s']:.2f} s; "
          f"{s['oracle_time_limit']} at the time limit |")
    print(f"| LPs over C_z (Algorithms 3-4) | {a['lps']} LPs, {a['lp_time_s']:.2f} s |")
    print(f"| prefilter LPs (relaxation) | {s['filter_lps']} LPs, {s['filter_time_s']:.2f} s |")
    print(f"| sampling LPs (domains) | {s['sampling_lps']} LPs, {s['sampling_time_s']:.2f} s |")
    print(f"| hull computations (Qhull, child process) | {a['hull_updates']} updates + "
          f"{a['hull_rebuilds']} builds, {a['hull_time_s']:.3f} s; failures {a['hull_failures']} "
          f"(crashes {a['hull_crashes']}, joggled {a['hull_joggled']}) |")
    print(f"| vectorized membership + outer bound | {s['membership_time_s']:.2f} s |")
    print(f"| samples: covered / infeasible (relaxation + exact) / grown / incomplete (budget) | "
          f"{s['covered']} / {s['relaxation_infeasible']} + {s['infeasible']} / {s['grown']} / "
          f"{s['grow_incomplete']} ({s['facet_budget_limited']}) |")
    print(f"| sequences, polytopes, facets total (mean, max), budget | {s['sequences']}, "
          f"{s['polytopes']}, {s['facets_total']} ({s['facets_mean']:.0f}, {s['facets_max']}), "
          f"{s['facet_budget']} |")
    print(f"| file size | {s['file_size'] / 1e6:.2f} MB |")
    if "coverage" in s:
        c, n = s["coverage"]
        print(f"| coverage of {n} seeded domain states | {c} ({100.0 * c / n:.1f} %) |")
    if args.miqp_states:
        print(f"\nMIQP oracle (`solve_miqp`, time limit {args.miqp_time_limit:g} s)"
              f" at {args.miqp_states} random states of the sample box:\n")
        print("| formulation, solver | median s | max s | statuses | same z as enumeration |\n|---|---|---|---|---|")
        for form, med, mx, st, agree in bench_miqp(args.system, args.miqp_states, args.seed,
                                                   args.miqp_time_limit):
            print(f"| {form} | {med:.3f} | {mx:.3f} | {st} | "
                  f"{'-' if agree is None else f'{agree}/{args.miqp_states}'} |")
    return 0


def compare(args, runs, common):
    rows, cmds = [], []
    for w, bud in runs:
        extra = list(common) + (["--workers", str(w)] if w > 1 else []) + \
            ([] if bud is None else ["--facet-budget", str(bud)])
        wall, peak, s, cmd = bench_build(args.system, args.samples, args.seed, args.oracle, extra,
                                         args.coverage_states)
        rows.append((w, bud, wall, peak, s))
        cmds.append(cmd)
    print(f"{os.cpu_count()} cores; commands:\n")
    for c in cmds:
        print(f"    modemap {c}")
    print("\n| workers | facet budget | wall s | MIQPs (s) | at time limit | domain / box samples | "
          "sequences | polytopes | facets mean / max | file MB | peak MB | coverage |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for w, bud, wall, peak, s in rows:
        cov = s.get("coverage")
        covs = f"{cov[0]}/{cov[1]} ({100.0 * cov[0] / cov[1]:.1f} %)" if cov else "-"
        print(f"| {w} | {s['facet_budget'] or 'none'} | {wall:.0f} | {s['oracle_calls']} "
              f"({s['oracle_time_s']:.0f}) | {s['oracle_time_limit']} | {s['samples']} / "
              f"{s['box_samples']} | {s['sequences']} | {s['polytopes']} | "
              f"{s['facets_mean']:.0f} / {s['facets_max']} | {s['file_size'] / 1e6:.2f} | "
              f"{peak:.0f} | {covs} |")
    # Dask projection from the first row: parallel share = steps 2-4 (MIQPs + prefilter LPs)
    w0, _, wall0, _, s0 = rows[0]
    par = s0["oracle_time_s"] + s0["filter_time_s"]
    seq = max(0.0, wall0 - par / w0)
    print(f"\nDask projection from the {w0}-worker run: sequential share {seq:.0f} s "
          f"(set-up, sampling, growth LPs, hulls, membership), parallel share {par:.0f} s "
          f"({s0['oracle_calls']} MIQPs, {par / max(s0['oracle_calls'], 1):.3f} s each with the "
          f"prefilter LP):")
    print("\n| workers | projected wall s |\n|---|---|")
    for w in (1, 2, 4, 8, 16, 32, 64):
        print(f"| {w} | {seq + par / w:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
