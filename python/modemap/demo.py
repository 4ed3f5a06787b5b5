"""``modemap demo SYSTEM``: the closed loop as a robotics group runs it, end to end.

modemap-controller and modemap-sim are started as two processes talking over LCM (udpm, inside a
private network namespace when run as root: see lcm_loop.lcm_network), a push-recovery scenario
runs (pendulum: start near the wall, a push towards the wall midway), every message is recorded
into an LCM log, and the run is summarised (text or one JSON object) and plotted.
Also ``modemap plot log LOG -o PNG`` for any recorded run.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from . import lcm_loop
from .plotting import _names_from_map, animate_log, plot_log
from .resources import data_path

#: Push-recovery scenarios: initial state, one push (step, state increment), steps.
#: Pendulum (paper Section V-A): the wall is at q = 0.1 rad; starting at q = 0.095 rad moving
#: towards it, the controller has to use the wall; at t = 0.3 s, while the pendulum is still
#: close to the wall, a push of +0.7 rad/s throws it back into the wall, a second contact that
#: the controller must use to recover; 4 s in all. (A push from rest near the origin cannot reach
#: the wall inside the map: at q = 0 the feasible set ends near 0.78 rad/s, and the controller
#: brakes anything below that before contact.)
#: Humanoid (paper Section V-B, Fig. 7): the initial state is the state right after the push (the
#: "table top" motion: body pushed left and down, the right hand must use the table); 100 steps
#: of 0.1 s. The committed maps/humanoid.modemap covers the three Fig. 7 states.
SCENARIOS = {
    "pendulum": dict(x0=[0.095, 0.3], push_step=30, push=[0.0, 0.7], steps=400, period_s=0.01),
    "humanoid": dict(x0=[0.0, 0.15, -0.1, 0.15, -0.05, 0.1, -1.0, -0.5], push_step=None,
                     push=None, steps=100, period_s=0.1, build_samples=300, time_limit=5,
                     start="from the state after the push"),
    # Parametric (issue 22): the pendulum swinging towards the wall at d = 0.1 rad, the wall
    # moved to 0.07 rad at step 5 (environment_t over LCM; docs/parametric.md).
    "pendulum_wall": dict(x0=[0.05, 0.5], push_step=None, push=None, steps=200, period_s=0.01,
                          build_samples=1500, theta=[0.1], environment=[(5, [0.07])],
                          start="no push"),
}
#: Success of a run (besides healthy programs, no (x, u) outside every domain and few missing
#: commands): with --tol D, the final distance to the origin is at most D; a built-in scenario's
#: default D is SUCCESS_NORM; any other system's default rule comes from its map: the final
#: state lies in the terminal set X_g (A x <= b + TERMINAL_TOL), where the terminal LQR law keeps
#: it and brings it to the origin (the set the MPC's terminal constraint steers into).
SUCCESS_NORM = 0.02   # final |x| below which a built-in push-recovery run counts as recovered
TERMINAL_TOL = 1e-6
MAX_MISSING_FRACTION = 0.01  # real time: commands that may miss their step in a successful run


def _map_for(system: str, map_path: str | None, out_dir: Path, samples: int,
             time_limit: float | None = None) -> Path:
    if map_path:
        p = Path(map_path)
        if not p.is_file():
            raise FileNotFoundError(f"map file {p} does not exist")
        return p
    shipped = data_path("maps", f"{system}.modemap")  # maps/ of a checkout, or the wheel's
    if shipped is not None and shipped.is_file():
        return shipped
    built = out_dir / f"{system}.modemap"
    if built.is_file():
        return built
    print(f"[demo] no shipped map {system}.modemap: building one ({samples} samples, seed 0) into {built}",
          file=sys.stderr)
    out_dir.mkdir(parents=True, exist_ok=True)
    extra = [] if time_limit is None else ["--time-limit", str(time_limit)]
    r = subprocess.run([sys.executable, "-m", "modemap.cli", "build", system, "-o", str(built),
                        "--samples", str(samples), "--seed", "0"] + extra, stdout=subprocess.DEVNULL)
    if r.returncode != 0 or not built.is_file():
        raise RuntimeError(f"`modemap build {system}` failed (exit code {r.returncode})")
    return built


def _map_names(map_path):
    """(system, metadata, mode names) of a map for names and units in plots; Nones if unreadable."""
    system, metadata = _names_from_map(map_path)
    return system, metadata, ([md.name for md in system.modes] if system is not None else None)


def _lcm_errors(func):
    """LcmUnavailable (no `lcm` module, no lcm-gen, no multicast) as a one-line error, exit 2."""
    import functools

    @functools.wraps(func)
    def wrapped(args):
        try:
            return func(args)
        except lcm_loop.LcmUnavailable as e:
            print(f"modemap: error: {e}", file=sys.stderr)
            return 2
    return wrapped


@_lcm_errors
def cmd_demo(args) -> int:
    scen = dict(SCENARIOS.get(args.system, {}))
    if not scen and not (args.x0 and args.map):
        raise ValueError(f"no demo scenario for {args.system!r}: give --map and --x0 "
                         f"(scenarios: {', '.join(SCENARIOS)})")
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    map_path = _map_for(args.system, args.map, out_dir,
                        scen.get("build_samples", 20000) if args.build_samples is None
                        else args.build_samples, scen.get("time_limit"))
    x0 = [float(v) for v in args.x0.split(",")] if args.x0 else scen["x0"]
    steps = args.steps or scen.get("steps", 300)
    if args.push:
        pushes = []
        for p in args.push:
            st, _, dx = p.partition(":")
            pushes.append((int(st), [float(v) for v in dx.split(",")]))
    elif args.no_push or not scen or scen.get("push") is None:
        pushes = []
    else:
        pushes = [(scen["push_step"], scen["push"])]
    # Parametric maps: the world's theta at start and its changes (modemap-sim --theta,
    # --environment), the scenario's unless given.
    theta = args.theta or (",".join(repr(float(v)) for v in scen["theta"]) if scen.get("theta")
                           else None)
    if args.environment:
        environment = list(args.environment)
    else:
        environment = [f"{st}:" + ",".join(repr(float(v)) for v in t)
                       for st, t in scen.get("environment", [])]
    env_args = (["--theta", theta] if theta else []) + \
        [a for e in environment for a in ("--environment", e)]
    stem = Path(args.system).stem  # a built-in name, or a system file's name without .py
    log_path = Path(args.log) if args.log else out_dir / f"{stem}.lcmlog"
    png = Path(args.plot) if args.plot else out_dir / f"{stem}.png"
    period_s = scen.get("period_s", 0.01)
    if not args.json:
        print(f"[demo] {args.system}: map {map_path}, x0 = {x0}, {steps} steps, pushes {pushes}, "
              f"{'lockstep' if args.lockstep else f'real time x{args.speed:g}'}", file=sys.stderr)
    t0 = time.monotonic()
    try:
        rt = ["--rt-priority", args.rt_priority] if args.rt_priority else []
        r = lcm_loop.run_loop(str(map_path), x0, steps, pushes, lockstep=args.lockstep, speed=args.speed,
                              threads=args.threads, max_qps=args.max_qps, log_path=log_path,
                              sim_args=rt + env_args, controller_args=rt)
    except lcm_loop.LcmUnavailable as e:
        print(f"modemap: error: {e}", file=sys.stderr)
        return 2
    wall = time.monotonic() - t0
    system, metadata, names = _map_names(map_path)
    summary = lcm_loop.summarize(r["log"], names)
    sim = r["sim"]
    summary.update(
        system=args.system, map=str(map_path), lockstep=args.lockstep, x0=x0,
        pushes=[[s, list(d)] for s, d in pushes],
        outside_domain_steps=sim.get("outside_steps"), commands_missing=sim.get("commands_missing"),
        commands_late=sim.get("commands_late"),
        e2e_latency_p50_us=sim.get("e2e_latency_p50_us"), e2e_latency_p99_us=sim.get("e2e_latency_p99_us"),
        sim_exit_code=r["sim_rc"], controller_exit_code=r["controller_rc"],
        log=str(log_path), plot=str(png), wall_time_s=round(wall, 3))
    norm = summary["final_state_norm"]
    reached, rule = _reached(summary.get("final_state"), norm, args.tol, scen, map_path)
    summary["success_rule"] = rule
    # Recovered, never outside the domains, programs healthy; on a loaded machine a real-time run
    # may lose a command now and then (reported), which alone does not fail the demo.
    summary["success"] = bool(r["sim_rc"] in (0, 1) and r["controller_rc"] == 0 and reached
                              and sim.get("outside_steps") == 0
                              and (sim.get("commands_missing") or 0) <= MAX_MISSING_FRACTION * steps)
    start = (f"push at step {', '.join(str(s) for s, _ in pushes)}" if pushes else
             scen.get("start") if not args.x0 and scen.get("start") else
             f"no push, from x0 = {np.round(x0, 4).tolist()}")
    if environment:  # a parametric run: the world's changes
        start += "; theta " + (f"{theta} then " if theta else "") + ", ".join(
            f"{e.split(':')[1]} from step {e.split(':')[0]}" for e in environment)
        summary["theta"] = theta
        summary["environment"] = environment
    plot_log(r["log"], png, title=f"modemap demo {args.system}: "
                      f"{'lockstep' if args.lockstep else 'real time'}, {start}", period_s=period_s,
                      mode_names=names, system=system, metadata=metadata)
    if args.animate:
        gif = out_dir / f"{stem}.gif"
        spec = args.system if args.system in SCENARIOS or args.system.endswith(".py") else None
        _animate(r["log"], gif, map_path, period_s, f"modemap demo {args.system}", system_spec=spec,
                 show_progress=not args.json)
        summary["animation"] = str(gif)
    if args.json:
        print(json.dumps(summary))
    else:
        fmt = lambda v: "n/a" if v is None else f"{v:.1f}"
        ms = summary.get("mode_steps") or {}
        print(f"{'SUCCESS' if summary['success'] else 'FAILED'}: {summary['steps']} steps, final state "
              f"{np.round(summary['final_state'], 5).tolist()} (distance to the origin "
              f"{norm:.2e}; success rule: {rule})\n"
              f"  mode switches {summary['mode_switches']}, contacts made {summary['contacts']}"
              + (f" ({', '.join(f'{k}: {v} steps' for k, v in ms.items())})" if ms else "") + "\n"
              f"  pushes {summary['pushes_applied']}, fallback steps {summary['fallback_steps']} (safe "
              f"defaults before the first state, not fallbacks: {summary['no_state_defaults']}), states "
              f"outside the map {summary['outside_map']}, (x, u) outside every domain "
              f"{sim.get('outside_steps')}\n"
              f"  controller step latency (state receipt -> command published, accepted states) p50 "
              f"{fmt(summary['latency_p50_us'])} us, p99 {fmt(summary['latency_p99_us'])} us, max "
              f"{fmt(summary['latency_max_us'])} us; deadline misses {summary['deadline_misses']}\n"
              f"  state -> command (end to end) p50 {fmt(sim.get('e2e_latency_p50_us'))} us, p99 "
              f"{fmt(sim.get('e2e_latency_p99_us'))} us; commands missing {sim.get('commands_missing')}, "
              f"late {sim.get('commands_late')}\n"
              f"  log {log_path} (replay: lcm-logplayer), plot {png}")
        if not summary["success"]:
            print(r["sim_stderr"].strip()[-2000:], file=sys.stderr)
    return 0 if summary["success"] else 1


@_lcm_errors
def cmd_plot_log(args) -> int:
    log = lcm_loop.read_log(args.log)
    if not log.states:
        raise ValueError(f"{args.log} holds no decodable MODEMAP_STATE message")
    system, metadata, names = _map_names(args.map) if args.map else (None, None, None)
    if args.system:
        from .systems import load_system

        system = load_system(args.system)[0].system
        names = names or [md.name for md in system.modes]
    plot_log(log, args.output, title=args.title or Path(args.log).name,
             period_s=args.period_ms * 1e-3, mode_names=names, system=system, metadata=metadata)
    s = lcm_loop.summarize(log, names)
    if getattr(args, "json", False):
        print(json.dumps({"plot": str(args.output), **s}))
    else:
        print(f"wrote {args.output}: {s['steps']} steps, final |x| {s['final_state_norm']:.3g}, "
              f"{s['mode_switches']} mode switches")
    return 0


def _reached(final_state, norm, tol, scen, map_path):
    """(whether the final state meets the success rule, the rule in words): SUCCESS_NORM's
    comment above."""
    if norm is None or final_state is None:
        return False, "no final state"
    if tol is None and scen:
        tol = SUCCESS_NORM
    if tol is not None:
        return bool(norm <= tol), f"final distance to the origin <= {tol:g}"
    from .map_file import read_map

    Xg = read_map(map_path).problem.terminal_set
    x = np.asarray(final_state, float)
    inside = x.size == Xg.A.shape[1] and bool(np.all(Xg.A @ x <= Xg.b + TERMINAL_TOL))
    return inside, "final state in the terminal set X_g of the map"


def _animate(log, gif, map_path, period_s, title, dims=(0, 1), fps=25, max_frames=200,
             system_spec=None, show_progress=True, phases=None) -> dict:
    """The GIF, with a progress display on stderr (a bar on a terminal, else a line every 10 s).
    Names, units and the drawing function from ``system_spec`` (a built-in name or a system file
    the user named, systems.load_system) when given; the map gives regions, domains and names."""
    from .progress import Phases

    mmap = None
    if map_path:
        from .map_file import read_map

        mmap = read_map(map_path)
    system = draw = None
    if system_spec:
        from .systems import load_system

        problem, draw = load_system(system_spec)
        system = problem.system
    if phases is None:
        phases = Phases(prog="modemap animation", enabled=show_progress)
    with phases.phase("frames", unit="frames") as ph:
        def progress(done, total):
            ph.total = total
            if ph.bar is not None:
                ph.bar.total = total
            ph.update(done)

        return animate_log(log, gif, period_s=period_s, mmap=mmap, dims=dims, fps=fps,
                           max_frames=max_frames, title=title, system=system, draw=draw,
                           progress=progress)


@_lcm_errors
def cmd_plot_animation(args) -> int:
    out = Path(args.output)
    if out.suffix.lower() != ".gif":
        raise ValueError(f"--output {out}: the animation is written as a GIF (name it .gif)")
    log = lcm_loop.read_log(args.log)
    if not log.states:
        raise ValueError(f"{args.log} holds no decodable MODEMAP_STATE message")
    dims = (0, 1)
    if args.dims:
        dims = tuple(int(v) - 1 for v in args.dims.split(","))
    info = _animate(log, out, args.map, args.period_ms * 1e-3, args.title or Path(args.log).name,
                    dims=dims, fps=args.fps, max_frames=args.max_frames, system_spec=args.system,
                    show_progress=not args.json)
    if args.json:
        print(json.dumps(info))
    else:
        print(f"wrote {out}: {info['frames']} frames (every {info['stride']} steps), {info['duration_s']} s")
    return 0


def register(sub) -> None:
    """Adds `demo` and `plot log` to the modemap command line (the `plot` group may already exist)."""
    s = sub.add_parser("demo", help="closed loop over LCM: modemap-controller + modemap-sim, "
                                    "push-recovery scenario, log, summary, plot")
    s.add_argument("system", help=f"built-in system with a scenario ({', '.join(SCENARIOS)}) "
                                  "or any system with --map and --x0")
    s.add_argument("--map", help="map file (default: maps/SYSTEM.modemap, else built)")
    s.add_argument("--lockstep", action="store_true",
                   help="the simulator waits for each command (deterministic) instead of real time")
    s.add_argument("--speed", type=float, default=1.0, help="real-time speed factor (default 1)")
    s.add_argument("--steps", type=int, default=0, help="steps (default: the scenario's)")
    s.add_argument("--x0", help="initial state, comma separated (default: the scenario's)")
    s.add_argument("--push", action="append", metavar="STEP:D,D,...",
                   help="push(es) instead of the scenario's (repeatable)")
    s.add_argument("--no-push", action="store_true", help="no push")
    s.add_argument("--theta", metavar="V,V,...",
                   help="parametric map: the world's parameters at start (default: the "
                        "scenario's, else the map's nominal)")
    s.add_argument("--environment", action="append", metavar="STEP:V,V,...",
                   help="parametric map: the world's parameters from step STEP on, instead of "
                        "the scenario's (repeatable)")
    s.add_argument("--threads", type=int, default=2, help="controller threads (default 2)")
    s.add_argument("--max-qps", type=int, default=0, help="QPs per step, 0 = all (default)")
    s.add_argument("--rt-priority", type=int, default=0,
                   help="run both programs with SCHED_FIFO at this priority (root; default 0 = off)")
    s.add_argument("--tol", type=float, default=None,
                   help=f"success: final distance to the origin at most this (default: "
                        f"{SUCCESS_NORM} for a built-in scenario; for any other system the final "
                        f"state in the map's terminal set X_g)")
    s.add_argument("--out-dir", default=str(Path("build") / "demo"),
                   help="where the log, the plot and a built map go (default build/demo under "
                        "the current directory)")
    s.add_argument("--log", help="LCM log file (default OUT_DIR/SYSTEM.lcmlog)")
    s.add_argument("--plot", help="PNG (default OUT_DIR/SYSTEM.png)")
    s.add_argument("--build-samples", type=int, default=None,
                   help="samples if the map has to be built (default: the scenario's; 20000)")
    s.add_argument("--animate", action="store_true",
                   help="also write an animated GIF of the run (OUT_DIR/SYSTEM.gif)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_demo)

    plot = sub.choices.get("plot")
    if plot is None:
        plot = sub.add_parser("plot", help="figures")
        plot_sub = plot.add_subparsers(dest="plot_kind", required=True, metavar="KIND")
    else:
        plot_sub = next(a for a in plot._actions if isinstance(a, argparse._SubParsersAction))
    s = plot_sub.add_parser("log", help="state, input and mode against time of a recorded LCM run")
    s.add_argument("log", help="LCM log (modemap demo --log, lcm-logger)")
    s.add_argument("-o", "--output", required=True, help="PNG to write")
    s.add_argument("--map", help="map file, to name the modes (and the coordinates, with units)")
    s.add_argument("--system", help="built-in name or system file (problem()) whose state and "
                                    "input names label the axes (default: the map's)")
    s.add_argument("--period-ms", type=float, default=10.0, help="sampling period (default 10)")
    s.add_argument("--title", help="figure title")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_plot_log)

    s = plot_sub.add_parser("animation", help="animated GIF of a recorded LCM run (state in the map's "
                                              "plane, and the system if it can draw itself)")
    s.add_argument("log", help="LCM log (modemap demo --log, lcm-logger)")
    s.add_argument("-o", "--output", required=True, help="GIF to write")
    s.add_argument("--map", help="map file: regions, mode domains, names and units")
    s.add_argument("--system", help="built-in name or system file (problem(), optionally "
                                    "draw(ax, x, u)): names and units, and the drawing of the "
                                    "system beside the plane (never taken from the map)")
    s.add_argument("--dims", help="two 1-based state coordinates of the plane (default 1,2)")
    s.add_argument("--period-ms", type=float, default=10.0, help="sampling period (default 10)")
    s.add_argument("--fps", type=int, default=25, help="frames per second (default 25)")
    s.add_argument("--max-frames", type=int, default=200,
                   help="at most this many frames: every k-th step (default 200)")
    s.add_argument("--title", help="figure title")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_plot_animation)
