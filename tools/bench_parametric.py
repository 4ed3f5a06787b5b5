#!/usr/bin/env python3
"""Step latency of a parametric map against its fixed counterpart, side by side in one run
(issue 22, docs/parametric.md): closed loops of modemap.core.Controller on the nominal system
from the same seeded physical states, the parametric map at theta drawn uniformly over Theta
(and at the nominal theta), the steps of the two maps interleaved so that both see the same
machine load. Prints p50 / p99 of the step time (C++ Step, without Python) with 1 and 10 QPs.

    .venv/bin/python tools/bench_parametric.py --fixed maps/pendulum.modemap \\
        --parametric maps/pendulum_wall.modemap --states 20 --steps 100
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fixed", default=str(ROOT / "maps" / "pendulum.modemap"))
    ap.add_argument("--parametric", default=str(ROOT / "maps" / "pendulum_wall.modemap"))
    ap.add_argument("--states", type=int, default=20, help="initial states (default 20)")
    ap.add_argument("--steps", type=int, default=100, help="steps per closed loop (default 100)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    if args.states < 1 or args.steps < 1:
        ap.error("--states and --steps must be >= 1")

    from modemap import core
    from modemap.map_file import read_map

    fixed_py, par_py = read_map(args.fixed), read_map(args.parametric)
    par = par_py.problem.parameters
    if par is None:
        ap.error(f"{args.parametric} is not a parametric map")
    if fixed_py.problem.n != par.n_x:
        ap.error(f"{args.fixed} has {fixed_py.problem.n} states, the parametric map {par.n_x}")
    fmap, pmap = core.load_map(args.fixed), core.load_map(args.parametric)
    rng = np.random.default_rng(args.seed)
    lo, hi = fixed_py.problem.sample_box
    # initial states the fixed map covers (the same for both maps)
    x0s = []
    while len(x0s) < args.states:
        x = rng.uniform(lo, hi)
        if fixed_py.candidates(x):
            x0s.append(x)
    thetas = {"theta uniform over Theta": [rng.uniform(par.lower, par.upper) for _ in x0s],
              "theta nominal": [par.nominal.copy() for _ in x0s]}
    sysm = fixed_py.problem.system
    print(f"{args.fixed} against {args.parametric}: {args.states} closed loops x {args.steps} "
          f"steps, {args.threads} threads, step times of modemap.core (C++), microseconds\n")
    print("| QPs | map | theta | p50 us | p99 us | fallbacks |\n|---|---|---|---|---|---|")
    for qps in (1, 10):
        cf = core.Controller(fmap, max_qps=qps, threads=args.threads)
        cp = core.Controller(pmap, max_qps=qps, threads=args.threads)
        for label, th in thetas.items():
            times = {"fixed": [], "parametric": []}
            fb = {"fixed": 0, "parametric": 0}
            psys = par_py.problem.system
            for x0, t in zip(x0s, th):
                cf.reset()
                cp.reset()
                xf, xp = x0.copy(), np.concatenate([x0, t])
                for _ in range(args.steps):
                    rf = cf.step(xf)
                    rp = cp.step(xp[:par.n_x], theta=xp[par.n_x:])
                    times["fixed"].append(rf["total_time"])
                    times["parametric"].append(rp["total_time"])
                    fb["fixed"] += rf["fallback"] is not None
                    fb["parametric"] += rp["fallback"] is not None
                    try:
                        xf, _ = sysm.step(xf, rf["u"])
                        xp, _ = psys.step(xp, rp["u"])
                    except ValueError:   # left every domain: this loop ends
                        break
            for which in ("fixed", "parametric"):
                t_us = 1e6 * np.array(times[which])
                print(f"| {qps} | {which} | {label if which == 'parametric' else '-'} | "
                      f"{np.percentile(t_us, 50):.1f} | {np.percentile(t_us, 99):.1f} | "
                      f"{fb[which]} of {len(t_us)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
