#!/usr/bin/env python3
"""Side-by-side latency of two builds of the C++ controller (this checkout and another one) on the
same closed loops, alternating rounds in one run so that both see the same machine load.

Each round runs this file once per interpreter (``--one``): every configuration's closed loops
(tools/bench_controller.py's ``run_cpp``) from the same seeded covered states (its
``closed_loop_states``, drawn once here and handed to both), stepped on the map's own PWA model; the table gives, per configuration, the median over
the rounds of the per-QP and per-step p50 / p99 of each build.

    .venv/bin/python tools/bench_ab.py --baseline-python ../other/.venv/bin/python \\
        [--map maps/humanoid.modemap] [--rounds 3] [--loops 30] [--steps 60]

The baseline interpreter must import its own ``modemap`` (an editable install of the other
checkout); a configuration is ORDER:MAX_QPS:THREADS (max_qps 0 = all). With
``--baseline-setting NAME=VALUE`` (repeatable) the baseline is this build with that controller
setting instead (``modemap.core.Controller`` keyword, e.g. ``overlap_membership=false``), and
``--baseline-python`` defaults to this interpreter; ``--this-setting NAME=VALUE`` sets one for this
build (for example ``report_after_command=true``, as modemap-controller runs it).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIGS = ("cost:1:1", "interval:1:1", "cost:10:2", "interval:10:2")


def parse_config(text: str):
    """(order, max_qps, threads) of ORDER:MAX_QPS:THREADS."""
    try:
        order, max_qps, threads = text.split(":")
        max_qps, threads = int(max_qps), int(threads)
    except ValueError:
        raise argparse.ArgumentTypeError(f"configuration {text!r} is not ORDER:MAX_QPS:THREADS")
    if order not in ("interval", "cost", "map") or max_qps < 0 or threads < 1:
        raise argparse.ArgumentTypeError(f"configuration {text!r}: ORDER is interval, cost or map, "
                                         "MAX_QPS >= 0, THREADS >= 1")
    return order, max_qps, threads


def config_arg(text: str) -> str:
    parse_config(text)
    return text


def setting_arg(text: str):
    """(name, value) of NAME=VALUE: true/false, an int, a float or a string."""
    name, sep, value = text.partition("=")
    if not sep or not name.isidentifier():
        raise argparse.ArgumentTypeError(f"setting {text!r} is not NAME=VALUE")
    low = value.strip().lower()
    if low in ("true", "false"):
        return name, low == "true"
    for kind in (int, float):
        try:
            return name, kind(value)
        except ValueError:
            pass
    return name, value


def initial_states(args) -> list:
    """The seeded covered start states of the closed loops (tools/bench_controller.py's
    ``closed_loop_states``), drawn once in this interpreter and handed to both builds."""
    sys.path.insert(0, str(ROOT / "tools"))
    import bench_controller  # noqa: E402
    from modemap.map_file import read_map

    return [list(map(float, x)) for x in
            bench_controller.closed_loop_states(read_map(args.map), args.loops, args.seed, fig6=False)]


def run_one(args) -> dict:
    """The measurement in this interpreter (its modemap), as JSON-able percentiles, from the
    states of ``--states`` (a JSON file of initial_states)."""
    sys.path.insert(0, str(ROOT / "tools"))
    import bench_controller  # noqa: E402
    from modemap import core
    from modemap.map_file import read_map

    mmap = read_map(args.map)
    cmap = core.load_map(args.map)
    x0s = [np.array(x) for x in json.loads(Path(args.states).read_text())]
    out = {}
    for text in args.config:
        order, max_qps, threads = parse_config(text)
        settings = {**dict(args.setting), "candidate_order": order}
        r = bench_controller.run_cpp(core, cmap, mmap.problem, x0s, args.steps, "daqp", threads,
                                     max_qps, settings)
        pct = lambda v: np.percentile(1e6 * np.array(v), [50, 99]).tolist() if len(v) else [np.nan] * 2  # noqa: E731
        out[text] = {"qp": pct(r["steady_qps"]), "step": pct(r["steady"]), "all": pct(r["times"]),
                     "first": pct(r["first"])}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--baseline-python", help="interpreter of the other checkout (required unless --one)")
    ap.add_argument("--map", default=str(ROOT / "maps" / "humanoid.modemap"))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--loops", type=int, default=30, help="closed loops (seeded covered start states)")
    ap.add_argument("--steps", type=int, default=60, help="steps per closed loop")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", nargs="+", type=config_arg, default=list(DEFAULT_CONFIGS),
                    help="ORDER:MAX_QPS:THREADS ... (default: %(default)s)")
    ap.add_argument("--baseline-setting", action="append", type=setting_arg, default=[],
                    metavar="NAME=VALUE",
                    help="the baseline is this build with this controller setting (repeatable)")
    ap.add_argument("--this-setting", action="append", type=setting_arg, default=[],
                    metavar="NAME=VALUE",
                    help="this build runs with this controller setting (repeatable)")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--setting", action="append", type=setting_arg, default=[], help=argparse.SUPPRESS)
    ap.add_argument("--states", help=argparse.SUPPRESS)     # with --one: the start states (JSON)
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.loops < 1 or args.steps < 2:
        ap.error("--rounds and --loops must be >= 1, --steps >= 2")
    if not Path(args.map).is_file():
        ap.error(f"--map {args.map}: not a file")
    if args.one:
        print(json.dumps(run_one(args)))
        return 0
    if args.baseline_setting and not args.baseline_python:
        args.baseline_python = sys.executable
    if not args.baseline_python or not os.access(args.baseline_python, os.X_OK):
        ap.error("--baseline-python must name an executable interpreter")
    builds = {"baseline": args.baseline_python, "this": sys.executable}
    extra = {name: [a for n, v in settings for a in ("--setting", f"{n}={v}")]
             for name, settings in (("baseline", args.baseline_setting), ("this", args.this_setting))}
    import tempfile

    states = Path(tempfile.mkdtemp(prefix="bench_ab_")) / "states.json"
    states.write_text(json.dumps(initial_states(args)))
    common = ["--one", "--map", args.map, "--loops", str(args.loops), "--steps", str(args.steps),
              "--seed", str(args.seed), "--states", str(states), "--config", *args.config]
    results = {name: [] for name in builds}
    try:
        for rnd in range(args.rounds):
            for name, py in builds.items():
                print(f"round {rnd + 1}/{args.rounds}: {name}", file=sys.stderr, flush=True)
                run = subprocess.run([py, str(Path(__file__).resolve()), *common, *extra[name]],
                                     capture_output=True, text=True)
                if run.returncode != 0:
                    print(f"{name} ({py}) failed:\n{run.stderr[-2000:]}", file=sys.stderr)
                    return 1
                results[name].append(json.loads(run.stdout.strip().splitlines()[-1]))
    finally:
        shutil.rmtree(states.parent, ignore_errors=True)
    base = (f"this build with {', '.join(f'{n}={v}' for n, v in args.baseline_setting)}"
            if args.baseline_setting else args.baseline_python)
    if args.this_setting:
        base += f"; this build with {', '.join(f'{n}={v}' for n, v in args.this_setting)}"
    print(f"map {args.map}, {args.loops} closed loops x {args.steps} steps (step: the steps with a "
          f"plan; all steps: the first ones, tau = 0, too), "
          f"median of {args.rounds} alternating rounds, load average {os.getloadavg()[0]:.1f}; "
          f"baseline: {base}")
    print("| configuration (order:max_qps:threads) | QP p50 baseline / this [us] | QP p99 | "
          "step p50 | step p99 | step p50 ratio | all steps p99 | tau = 0 p50 |")
    print("|---|---|---|---|---|---|---|---|")
    for text in args.config:
        med = {n: {f: np.median([r[text].get(f, [np.nan] * 2) for r in results[n]], axis=0)
                   for f in ("qp", "step", "all", "first")} for n in builds}
        b, a = med["baseline"], med["this"]
        print(f"| {text} | {b['qp'][0]:.1f} / {a['qp'][0]:.1f} | {b['qp'][1]:.0f} / {a['qp'][1]:.0f} | "
              f"{b['step'][0]:.1f} / {a['step'][0]:.1f} | {b['step'][1]:.0f} / {a['step'][1]:.0f} | "
              f"{b['step'][0] / a['step'][0]:.1f}x | {b['all'][1]:.0f} / {a['all'][1]:.0f} | "
              f"{b['first'][0]:.0f} / {a['first'][0]:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
