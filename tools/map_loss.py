#!/usr/bin/env python3
"""The loss of optimality of a map against exact hybrid MPC, at seeded feasible states (Table I of
the paper): mean and maximum loss with 1, 2, 5, 10 and all QPs, and the states not covered.

    .venv/bin/python tools/map_loss.py [--map maps/pendulum.modemap] [--states 1000] \\
        [--seed 20261218] [--json]

The states are uniform in the problem's sample box among those a domain admits and at which
problem (2) is feasible (modemap.evaluation.feasible_states); pick a seed the build and the
refinement never used (the build samples with --seed, refinement with [seed, 7] and its test
states with seed + 1000).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--map", default=str(ROOT / "maps" / "pendulum.modemap"), help="map file")
    ap.add_argument("--states", type=int, default=1000, help="seeded feasible states (default 1000)")
    ap.add_argument("--seed", type=int, default=20261218, help="state seed (default 20261218)")
    ap.add_argument("--order", choices=["map", "cost", "interval"], default=None,
                    help="candidate order (default: the controller's)")
    ap.add_argument("--corner-states", type=int, default=0, metavar="K",
                    help="a parametric map (docs/parametric.md): also K feasible states at each "
                         "corner of its parameter box Theta (default 0)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.states < 1:
        ap.error(f"--states must be >= 1, got {args.states}")
    from modemap.evaluation import feasible_states, loss_table
    from modemap.map_file import MapFileError, read_map
    from modemap.progress import Phases

    try:
        mmap = read_map(args.map)
    except (OSError, MapFileError) as e:
        print(f"map_loss: {e}", file=sys.stderr)
        return 1
    t0 = time.perf_counter()
    phases = Phases(prog="map_loss", enabled=not args.json)
    infeasible_states = []
    with phases.phase("exact solutions", total=args.states, unit="states") as ph:
        X, exact, infeasible = feasible_states(mmap.problem, args.states, seed=args.seed,
                                               progress=lambda k, n: ph.update(k),
                                               infeasible_out=infeasible_states)
    t_exact = time.perf_counter() - t0
    table = loss_table(mmap, X, exact, order=args.order)
    # soundness: no candidate at a state where (2) is infeasible (the draws of the same stream)
    unsound = sum(bool(mmap.candidates(x)) for x in infeasible_states)
    table.update(map=str(args.map), seed=args.seed, infeasible_draws=infeasible,
                 infeasible_with_candidates=unsound, exact_time_s=round(t_exact, 1))
    par = mmap.problem.parameters
    corners = {}
    if args.corner_states and par is not None:
        import itertools

        import numpy as np

        for k, corner in enumerate(itertools.product(*zip(par.lower, par.upper))):
            th = np.array(corner, dtype=float)
            with phases.phase(f"corner {k + 1}", total=args.corner_states, unit="states") as ph:
                bad = []
                Xc, ec, _ = feasible_states(mmap.problem, args.corner_states,
                                            seed=args.seed + 1 + k, theta=th, infeasible_out=bad,
                                            progress=lambda i, n: ph.update(i))
            t = loss_table(mmap, Xc, ec, order=args.order) if len(Xc) else {"states": 0}
            t["infeasible_with_candidates"] = sum(bool(mmap.candidates(x)) for x in bad)
            t["infeasible_draws"] = len(bad)
            corners[", ".join(f"{v:g}" for v in th)] = t
        table["theta_corners"] = corners
    if args.json:
        print(json.dumps(table))
        return 0
    print(f"{args.map}: {table['states']} feasible states (seed {args.seed}), "
          f"{table['not_covered']} not covered, candidates mean {table['candidates_mean']:.2f} "
          f"max {table['candidates_max']}; {infeasible} infeasible draws, "
          f"{unsound} of them with a candidate (must be 0)")
    print("| QPs | mean loss % | max loss % |\n|---|---|---|")
    for k in table["loss_mean_pct"]:
        mean, mx = table["loss_mean_pct"][k], table["loss_max_pct"][k]
        print(f"| {k} | {mean:.4g} | {mx:.4g} |" if mean is not None else f"| {k} | - | - |")
    if corners:
        names = ", ".join(par.names)
        print(f"\nAt the corners of Theta ({names}):\n")
        print("| theta | feasible states | not covered | mean loss % 1 / 10 / all QPs | "
              "infeasible draws with a candidate |\n|---|---|---|---|---|")
        for th, t in corners.items():
            lm = t.get("loss_mean_pct", {})
            f = lambda v: "-" if v is None else f"{v:.3g}"  # noqa: E731
            print(f"| {th} | {t['states']} | {t.get('not_covered', 0)} | {f(lm.get('1'))} / "
                  f"{f(lm.get('10'))} / {f(lm.get('all'))} | {t['infeasible_with_candidates']} of "
                  f"{t['infeasible_draws']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
