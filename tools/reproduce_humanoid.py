#!/usr/bin/env python3
"""Reproduce the humanoid results of the paper (Section V-B, Fig. 7 and its table) from a map.

    .venv/bin/python tools/reproduce_humanoid.py --map maps/humanoid.modemap [--states 611]
        [--seed 0] [--steps 100] [--time-limit 30] [--orders interval,cost,map] [--out docs/img]
        [--json FILE] [--no-motions]

Prints Markdown tables (ours beside the paper's numbers):
- the map: sequences, polytopes, facets, file size, build samples;
- the paper's table on `--states` seeded random *feasible* states drawn in the domains (a mode
  at random, (x, u) uniform in its domain's box until inside, kept when the exact MIQP is
  feasible): states not covered, candidates per state (mean, max), loss of optimality against the
  exact MIQP with 1, 2, 5, 10 and all QPs (the C++ controller through modemap.core, tau = 0,
  mean over covered states of J / J* - 1);
- the three push-recovery motions of Fig. 7 (table top, table side, wall): closed-loop cost of
  the C++ controller (all QPs) against exact hybrid MPC over `--steps` steps, and a Fig. 7-like
  figure (docs/img/humanoid_fig7.png) of the controller's motions.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from modemap import core  # noqa: E402
from modemap.evaluation import PAPER_BUDGETS, feasible_states, loss_table  # noqa: E402
from modemap.controller import CANDIDATE_ORDERS as ORDERS  # noqa: E402
from modemap.map_file import read_map  # noqa: E402
from modemap.plotting import plot_frames  # noqa: E402
from modemap.simulation import closed_loop, exact_mpc_policy  # noqa: E402
from modemap.systems import humanoid  # noqa: E402

PAPER = {"sequences": 593, "not_covered": 11, "states": 611, "cand_mean": 6.71, "cand_max": 39,
         "loss": {1: 39.0, 2: 13.3, 5: 3.30, 10: 2.00, 0: 1.86},
         "motions": {"table_top": 1.11, "table_side": 0.0, "wall": 0.0}}


def map_table(path, mmap):
    seqs = {s.z for s in mmap.sequences}
    facets = np.array([s.n_facets for s in mmap.sequences]) if mmap.sequences else np.zeros(1)
    build = mmap.metadata.get("build", {})
    stats = mmap.metadata.get("stats", {})
    return {"sequences": len(seqs), "polytopes": len(mmap.sequences),
            "facets_mean": float(facets.mean()), "facets_max": int(facets.max()),
            "file_bytes": os.path.getsize(path), "samples": build.get("samples_done"),
            "domain_samples": stats.get("domain_samples"), "build_time_s": stats.get("wall_time_s")}


def paper_table(map_path, prob, n_states, seed, time_limit, orders):
    """The table for each candidate order (one set of states and exact MIQPs for all); the first
    order's numbers at the top level, every order's under "by_order"."""
    t0 = time.perf_counter()
    X, exact, infeasible = feasible_states(prob, n_states, seed=seed, time_limit=time_limit)
    exact_s = time.perf_counter() - t0
    by_order = {o: loss_table(map_path, X, exact, order=o) for o in orders}
    t = dict(by_order[orders[0]])
    t.update(exact_optimal=sum(r.status == "optimal" for r in exact),
             exact_time_limit=sum(r.status == "time_limit" for r in exact),
             infeasible_draws=infeasible, exact_time_s=exact_s, by_order=by_order)
    return t


def motions(map_path, prob, steps, out, time_limit):
    from modemap.cli import _CppController
    from modemap.controller import run_closed_loop

    rows, runs = [], []
    for name, x0 in humanoid.FIG7_STATES.items():
        ex = closed_loop(prob, exact_mpc_policy(prob, time_limit=time_limit), x0, steps)
        ctl = _CppController(core, map_path, None)
        ap = run_closed_loop(prob, ctl, x0, steps)
        fallbacks = sum(1 for s in ap.steps if s.fallback)
        ex_cost = float(sum(x @ prob.Q @ x + u @ prob.R @ u for x, u in zip(ex.states[:-1], ex.inputs)))
        rows.append({"motion": name, "exact_cost": ex_cost, "map_cost": ap.cost,
                     "loss_pct": 100 * (ap.cost / ex_cost - 1), "steps": len(ap.inputs),
                     "fallback_steps": fallbacks, "final_norm": float(np.linalg.norm(ap.states[-1])),
                     "stopped": ap.error or ""})
        runs.append((name.replace("_", " "), ap.states, ap.inputs))
    fig = plot_frames(Path(out) / "humanoid_fig7.png", runs, humanoid.draw,
                      title="push recovery with the map (C++ controller, all QPs)")
    return rows, fig


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--map", default=str(ROOT / "maps" / "humanoid.modemap"))
    ap.add_argument("--states", type=int, default=611)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--time-limit", type=float, default=30.0, help="per exact MIQP (s)")
    ap.add_argument("--orders", default=",".join(ORDERS),
                    help="candidate orders of the controller, comma-separated (interval, cost, "
                         "map); the loss rows are given for each (default: all three)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "img"))
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--no-motions", action="store_true")
    args = ap.parse_args(argv)
    orders = [o.strip() for o in args.orders.split(",") if o.strip()]
    if not orders or any(o not in ORDERS for o in orders):
        ap.error(f"--orders: a comma-separated list of {', '.join(ORDERS)}, got {args.orders!r}")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    mmap = read_map(args.map)
    prob = mmap.problem
    res = {"map": map_table(args.map, mmap)}
    res["table"] = paper_table(args.map, prob, args.states, args.seed, args.time_limit, orders)
    if not args.no_motions:
        res["motions"], res["figure"] = motions(args.map, prob, args.steps, args.out, args.time_limit)
    m, t = res["map"], res["table"]
    print("| quantity | ours | paper |\n|---|---|---|")
    print(f"| mode sequences (polytopes) | {m['sequences']} ({m['polytopes']}) | {PAPER['sequences']} |")
    print(f"| facets per polytope, mean / max | {m['facets_mean']:.1f} / {m['facets_max']} | - |")
    print(f"| map file | {m['file_bytes'] / 1e6:.2f} MB | - |")
    print(f"| feasible test states not covered | {t['not_covered']} of {t['states']} | "
          f"{PAPER['not_covered']} of {PAPER['states']} |")
    print(f"| candidates per state, mean / max | {t['candidates_mean']:.2f} / "
          f"{t['candidates_max']} | {PAPER['cand_mean']} / {PAPER['cand_max']} |")
    for o in orders:
        to = t["by_order"][o]
        for k in PAPER_BUDGETS:
            label = "all" if k == 0 else str(k)
            mean, mx = to["loss_mean_pct"][label], to["loss_max_pct"][label]
            ours = "-" if mean is None else f"{mean:.2f} % / {mx:.1f} %"
            print(f"| loss of optimality, {label} QP(s), {o} order (mean / max) | {ours} | "
                  f"{PAPER['loss'][k]} % |")
    for r in res.get("motions", []):
        print(f"| Fig. 7 {r['motion']}: closed-loop loss vs exact MPC ({r['steps']} steps, "
              f"{r['fallback_steps']} fallback steps) | {r['loss_pct']:.2f} % | "
              f"{PAPER['motions'][r['motion']]} % |")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
