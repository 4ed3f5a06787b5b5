#!/usr/bin/env python3
"""Benchmark: exact hybrid MPC (MIQP) per formulation and solver, side by side in one run.

State sets (seeded): the pendulum's 17 Fig. 6 states and 50 states of its sample box (feasible
and infeasible); the humanoid's three Fig. 7 states, N feasible states drawn in its domains (a mode
drawn at random, (x, u) uniform in the domain's bounding box until inside the domain) and the
infeasible states met on the way. Rows: the default oracle (condensed / daqp), DAQP's own branch
and bound on the plain condensed big-M model (no tightening at the state, no incumbents: the
issue-8 anchor), and on request modemap's lifted branch and bound and SCIP. Every solution's cost
is its condensed QP's optimum; costs are cross-checked against SCIP where SCIP finishes.

    .venv/bin/python tools/bench_miqp.py [--states 30] [--time-limit 60] [--scip-states 3]
                                         [--scip-time-limit 300] [--lifted] [--json]

``--build-states K`` measures instead the states a humanoid map build sends to the oracle: the
box samples of ``MapBuilder`` (seed ``--build-seed``, default 1) that its ``DomainSampler``
admits and its outer bound keeps, in the build's order (coverage ignored: early in a build
almost nothing is covered), until K of them are feasible; time limit 10 s as in the build.
``--baseline-python PY`` runs the same states, state by state in turn, through the modemap that
another interpreter imports (e.g. the main checkout's ``.venv/bin/python``), in a subprocess:

    .venv/bin/python tools/bench_miqp.py --build-states 150 --baseline-python ../main/.venv/bin/python
"""
import argparse
import json
import statistics
import sys
import time

import numpy as np

from modemap import condensed_miqp
from modemap.evaluation import domain_states
from modemap.hybrid_mpc import MiqpResult, solve_miqp
from modemap.systems import humanoid, pendulum


def solve_case(problem, x0, case, time_limit):
    if case == "baseline":
        t0 = time.perf_counter()
        r = condensed_miqp.solve(problem, x0, time_limit=time_limit, tighten=False,
                                 heuristics=False)
        return MiqpResult(r.status, r.cost, r.z, None, None, time.perf_counter() - t0, r.message,
                          "condensed (plain)", "daqp-bnb", nodes=r.nodes, bound=r.bound)
    formulation, solver = case
    return solve_miqp(problem, x0, formulation=formulation, solver=solver, time_limit=time_limit)


def summarize(label, case, res):
    t = np.array([r.solve_time_s for r in res])
    nodes = np.array([max(r.nodes, 1) for r in res])
    name = ("condensed (plain big-M)", "DAQP own BnB") if case == "baseline" else case
    return {
        "states": label, "formulation": name[0], "solver": name[1], "n": len(res),
        "optimal": sum(r.status == "optimal" for r in res),
        "infeasible": sum(r.status == "infeasible" for r in res),
        "time_limit": sum(r.status == "time_limit" for r in res),
        "error": sum(r.status == "error" for r in res),
        # answers that needed another route after the first failed (MiqpResult.failed_routes)
        "retried": sum(bool(getattr(r, "failed_routes", ())) for r in res),
        "median_s": float(np.median(t)), "p95_s": float(np.percentile(t, 95)),
        "max_s": float(t.max()), "median_nodes": float(np.median(nodes)),
        "ms_per_node": float(np.median(1e3 * t / nodes)),
    }


def build_candidates(problem, seed, batches=64):
    """The uncovered states a map build of `problem` with `seed` would send to the oracle, in
    order (box draws admitted by the DomainSampler, not rejected by the outer bound)."""
    from modemap.coverage import BATCH_SIZE, MapBuilder

    b = MapBuilder(problem, seed=seed)
    for k in range(batches):
        X = b._box(k * BATCH_SIZE, BATCH_SIZE)
        ok, _, _ = b.sampler.admitted(X)
        keep = ok & ~b.filter.outer_rejects(X)
        yield from X[keep]


def _solve_row(problem, x, time_limit):
    t0 = time.perf_counter()
    r = condensed_miqp.solve(problem, x, time_limit=time_limit)
    return {"status": r.status, "t": time.perf_counter() - t0, "nodes": int(r.nodes),
            "cost": float(r.cost)}


def worker():
    """--worker: solve the humanoid states read from stdin (one JSON list per line)."""
    hum = humanoid.problem()
    condensed_miqp.get_model(hum)
    print("ready", flush=True)
    for line in sys.stdin:
        msg = json.loads(line)
        print(json.dumps(_solve_row(hum, np.array(msg["x"]), msg["time_limit"])), flush=True)


def build_states_bench(args):
    import subprocess

    hum = humanoid.problem()
    condensed_miqp.get_model(hum)
    base = None
    if args.baseline_python:
        base = subprocess.Popen([args.baseline_python, __file__, "--worker"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True)
        assert base.stdout.readline().strip() == "ready"
    rows = []
    for x in build_candidates(hum, args.build_seed):
        row = {"x": [float(v) for v in x], "new": _solve_row(hum, x, args.time_limit)}
        if base is not None:
            base.stdin.write(json.dumps({"x": row["x"], "time_limit": args.time_limit}) + "\n")
            base.stdin.flush()
            row["base"] = json.loads(base.stdout.readline())
        rows.append(row)
        n_feas = sum(r["new"]["status"] != "infeasible" for r in rows)
        if n_feas % 10 == 0 and row["new"]["status"] != "infeasible":
            print(f"  {n_feas} feasible of {len(rows)}", file=sys.stderr, flush=True)
        if n_feas >= args.build_states:
            break
    if base is not None:
        base.stdin.close()
        base.wait()
    feas = [r for r in rows if r["new"]["status"] != "infeasible"]
    infeas = [r for r in rows if r["new"]["status"] == "infeasible"]
    keys = ["new"] + (["base"] if base is not None else [])
    names = {"new": "this checkout", "base": f"baseline ({args.baseline_python})"}
    table = []
    for label, group in ((f"{len(feas)} feasible", feas), (f"{len(infeas)} infeasible", infeas)):
        if not group:
            continue
        for k in keys:
            t = np.array([r[k]["t"] for r in group])
            nd = np.array([max(r[k]["nodes"], 1) for r in group])
            st = [r[k]["status"] for r in group]
            table.append({"states": label, "oracle": names[k], "n": len(group),
                          "optimal": st.count("optimal"), "infeasible": st.count("infeasible"),
                          "time_limit": st.count("time_limit"), "error": st.count("error"),
                          "mean_s": float(t.mean()), "median_s": float(np.median(t)),
                          "p95_s": float(np.percentile(t, 95)), "max_s": float(t.max()),
                          "total_s": float(t.sum()), "mean_nodes": float(nd.mean()),
                          "median_nodes": float(np.median(nd))})
    summary = {}
    if base is not None and feas:
        both = [r for r in feas if r["new"]["status"] == r["base"]["status"] == "optimal"]
        rel = [abs(r["new"]["cost"] - r["base"]["cost"]) / max(1.0, abs(r["base"]["cost"]))
               for r in both]
        summary = {
            "ratio_of_means": float(np.mean([r["base"]["t"] for r in feas]) /
                                    np.mean([r["new"]["t"] for r in feas])),
            "median_ratio": float(np.median([r["base"]["t"] / r["new"]["t"] for r in feas])),
            "both_optimal": len(both), "max_rel_cost_diff": float(max(rel)) if rel else None,
            "status_differs": sum(r["new"]["status"] != r["base"]["status"] for r in rows)}
    if args.json:
        print(json.dumps({"rows": table, "summary": summary, "states": rows}, indent=1))
        return
    out = [f"{time.strftime('%Y-%m-%d')}; humanoid build states (MapBuilder seed "
           f"{args.build_seed}), first {len(feas)} feasible of {len(rows)} sent to the oracle; "
           f"time limit {args.time_limit:g} s; wall clock of the solve call.", "",
           "| states | oracle | optimal / infeasible / time-outs / errors | mean s | median s | "
           "p95 s | max s | total s | mean nodes | median nodes |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in table:
        out.append(f"| {r['states']} | {r['oracle']} | {r['optimal']} / {r['infeasible']} / "
                   f"{r['time_limit']} / {r['error']} | {r['mean_s']:.4f} | {r['median_s']:.4f} | "
                   f"{r['p95_s']:.4f} | {r['max_s']:.4f} | {r['total_s']:.1f} | "
                   f"{r['mean_nodes']:.0f} | {r['median_nodes']:.0f} |")
    if summary:
        out += ["", f"Feasible states: baseline mean / this mean = {summary['ratio_of_means']:.2f}x; "
                f"median per-state ratio {summary['median_ratio']:.2f}x; both optimal on "
                f"{summary['both_optimal']}, largest relative cost difference "
                f"{summary['max_rel_cost_diff']:.1e}; statuses differ on "
                f"{summary['status_differs']} of {len(rows)} states."]
    print("\n".join(out))


def main():
    if "--worker" in sys.argv:
        return worker()
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--states", type=int, default=30, help="feasible humanoid domain states (30)")
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per MIQP (default 60)")
    ap.add_argument("--scip-states", type=int, default=3,
                    help="humanoid states (Fig. 7 first) cross-checked by SCIP (default 3; 0: none)")
    ap.add_argument("--scip-time-limit", type=float, default=300.0,
                    help="seconds per SCIP cross-check (default 300)")
    ap.add_argument("--lifted", action="store_true",
                    help="also modemap's lifted branch and bound (bnb; slow on the humanoid)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--build-states", type=int, default=0, metavar="K",
                    help="instead: the first K feasible states of a humanoid map build")
    ap.add_argument("--build-seed", type=int, default=1, help="map build seed (default 1)")
    ap.add_argument("--baseline-python", default=None, metavar="PY",
                    help="with --build-states: also solve each state with the modemap of PY")
    args = ap.parse_args()
    if args.build_states:
        if "--time-limit" not in sys.argv:
            args.time_limit = 10.0   # the build's per-MIQP limit (cli.BUILD_TIME_LIMIT_S)
        return build_states_bench(args)
    rng = np.random.default_rng(args.seed)
    pend, hum = pendulum.problem(), humanoid.problem()
    pend_box = [np.asarray(x) for x in rng.uniform(*pend.sample_box, size=(50, 2))]
    # humanoid domain states: keep drawing until `--states` feasible ones (infeasible kept apart)
    condensed_miqp.get_model(hum)
    feasible, infeasible = [], []
    while len(feasible) < args.states:
        for x in domain_states(hum, 8, rng):
            r = solve_miqp(hum, x, time_limit=args.time_limit)
            (infeasible if r.status == "infeasible" else feasible).append(x)
    feasible = feasible[:args.states]
    sets = [("pendulum, 17 Fig. 6 states", pend, list(pendulum.FIG6_STATES)),
            ("pendulum, 50 box states", pend, pend_box),
            ("humanoid, 3 Fig. 7 states", hum, list(humanoid.FIG7_STATES.values())),
            (f"humanoid, {len(feasible)} feasible domain states", hum, feasible),
            (f"humanoid, {len(infeasible)} infeasible domain states", hum, infeasible)]
    cases = [("condensed", "daqp"), "baseline"]
    if args.lifted:
        cases += [("convex-hull", "bnb"), ("perspective", "bnb"), ("bigm", "bnb")]
    rows, results = [], {}
    for label, prob, states in sets:
        condensed_miqp.get_model(prob)
        for case in cases:
            res = []
            for x0 in states:      # the default and the baseline alternate state by state
                res.append(solve_case(prob, x0, case, args.time_limit))
            results[(label, str(case))] = res
            rows.append(summarize(label, case, res))
            print(f"  {label}: {rows[-1]['formulation']} / {rows[-1]['solver']}: "
                  f"median {rows[-1]['median_s']:.4f} s, max {rows[-1]['max_s']:.3f} s",
                  file=sys.stderr, flush=True)
    # side-by-side ratio on the same states, and the SCIP cross-check
    ratios = []
    for label, _, states in sets:
        a = results[(label, str(("condensed", "daqp")))]
        b = results[(label, "baseline")]
        ratios.append((label, float(np.median([y.solve_time_s / x.solve_time_s
                                               for x, y in zip(a, b)]))))
    scip = []
    hum_states = list(humanoid.FIG7_STATES.items()) + [(f"domain {k}", x)
                                                       for k, x in enumerate(feasible)]
    for name, x in hum_states[:args.scip_states]:
        s = solve_miqp(hum, x, formulation="convex-hull", solver="scip",
                       time_limit=args.scip_time_limit)
        d = solve_miqp(hum, x)
        rel = abs(s.cost - d.cost) / max(1.0, abs(s.cost)) if s.status == "optimal" else None
        scip.append({"state": name, "scip_status": s.status, "scip_s": s.solve_time_s,
                     "scip_cost": s.cost, "daqp_cost": d.cost, "daqp_s": d.solve_time_s,
                     "rel_diff": rel, "same_sequence": s.z == d.z})
        print(f"  SCIP {name}: {s.status} {s.solve_time_s:.1f} s, rel diff {rel}", file=sys.stderr)
    if args.json:
        print(json.dumps({"rows": rows, "ratios": ratios, "scip": scip}, indent=1))
        return
    out = [f"{time.strftime('%Y-%m-%d')}; time limit {args.time_limit:g} s; seed {args.seed}; "
           "wall clock of the solve call.", "",
           "| states | formulation | solver | optimal / infeasible / time-outs / errors | retried | "
           "median s | p95 s | max s | median nodes | ms per node |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['states']} | {r['formulation']} | {r['solver']} | {r['optimal']} / "
                   f"{r['infeasible']} / {r['time_limit']} / {r['error']} | {r['retried']} | "
                   f"{r['median_s']:.4f} | "
                   f"{r['p95_s']:.4f} | {r['max_s']:.4f} | {r['median_nodes']:.0f} | "
                   f"{r['ms_per_node']:.3f} |")
    out += ["", "Median per-state ratio, DAQP's own branch and bound on the plain condensed big-M "
            "model over the default (same states, same run):", ""]
    out += [f"- {label}: {ratio:.1f}x" for label, ratio in ratios]
    if scip:
        out += ["", "| state | SCIP status | SCIP s | SCIP cost | default cost | default s | "
                "relative difference | same sequence |", "|---|---|---|---|---|---|---|---|"]
        for s in scip:
            rd = "-" if s["rel_diff"] is None else f"{s['rel_diff']:.1e}"
            out.append(f"| {s['state']} | {s['scip_status']} | {s['scip_s']:.1f} | "
                       f"{s['scip_cost']:.8f} | {s['daqp_cost']:.8f} | {s['daqp_s']:.3f} | {rd} | "
                       f"{s['same_sequence']} |")
    print("\n".join(out))


if __name__ == "__main__":
    main()
