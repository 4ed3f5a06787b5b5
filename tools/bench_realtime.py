#!/usr/bin/env python3
"""Real-time benchmark of the LCM loop (issue 5): a map's system (default the pendulum) for 60 s of
simulated time at 100 Hz, modemap-sim in real time (speed 1) and modemap-controller as two
processes over udpm (inside a private network namespace when run as root).

Pushes every 1.5 s on the last state component, alternately up and down (on the pendulum into
the wall and away from it), keep the controller busy (the pendulum otherwise rests at the
origin after 3 s). The humanoid from its table-top state of Fig. 7:

    .venv/bin/python tools/bench_realtime.py --map maps/humanoid.modemap \
        --x0 0,0.15,-0.1,0.15,-0.05,0.1,-1,-0.5 --push 0.3 --max-qps 1 Reports the controller's step latency (state
receipt -> command publish, and Algorithm 1 alone), deadline misses, skipped periods, and the
end-to-end latency the simulator sees from publishing a state to receiving its command.

    .venv/bin/python tools/bench_realtime.py [--seconds 60] [--threads 2] [--max-qps 0] [--json]
"""
from __future__ import annotations

import argparse
import json
import platform
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

from modemap import lcm_loop  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--map", default=str(ROOT / "maps" / "pendulum.modemap"))
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds (default 60)")
    ap.add_argument("--period-ms", type=float, default=10.0, help="sampling period (default 10 = 100 Hz)")
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-qps", type=int, default=0)
    ap.add_argument("--backend", default="daqp")
    ap.add_argument("--push-every", type=int, default=150, help="steps between pushes (0 = none)")
    ap.add_argument("--push", type=float, default=0.6, help="velocity push, rad/s")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="SCHED_FIFO priority for both programs (root; 0 = normal scheduling)")
    ap.add_argument("--prewarm-us", default=None,
                    help="modemap-controller --prewarm-us, microseconds or auto (default: the program's, auto; 0: off)")
    ap.add_argument("--x0", default="0.095,0.3", help="initial state (default: the pendulum's)")
    ap.add_argument("--flood", default=None, metavar="KIND:RATE",
                    help="during the run, a flood of hostile MODEMAP_STATE messages at RATE per "
                         "second (issue 26): wrong-size (n + 1 entries) or forged (right size, "
                         "current utime, random seq); from this process, on the same machine")
    ap.add_argument("--flood-after-s", type=float, default=1.0,
                    help="start the flood this many seconds after the simulator (default 1: a "
                         "live genuine stream; 0: from its start, before its first state)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    flood = None
    if args.flood is not None:
        kind, _, rate = args.flood.partition(":")
        try:
            rate = float(rate)
        except ValueError:
            ap.error(f"--flood needs KIND:RATE, got {args.flood!r}")
        if kind not in ("wrong-size", "forged") or not 0 < rate <= 1e6:
            ap.error(f"--flood KIND is wrong-size or forged and RATE in (0, 1e6], got {args.flood!r}")
        flood = (kind, rate)

    steps = int(round(args.seconds / (args.period_ms * 1e-3)))
    x0 = [float(v) for v in args.x0.split(",")]
    pushes = []
    if args.push_every > 0:
        for i, k in enumerate(range(args.push_every, steps, args.push_every)):
            push = np.zeros(len(x0))
            push[-1] = args.push if i % 2 == 0 else -args.push   # on the last state component
            pushes.append((k, push.tolist()))
    import threading
    import time

    stop, sent = threading.Event(), [0]

    def flooder(rec):
        kind, rate = flood
        rng = np.random.default_rng(0)
        n = len(x0) + (1 if kind == "wrong-size" else 0)
        if stop.wait(args.flood_after_s):
            return
        t0, k = time.perf_counter(), 0
        while not stop.is_set():
            seq = int(rng.integers(10 ** 6, 10 ** 9))
            rec.publish(lcm_loop.STATE_CHANNEL, lcm_loop.encode_state([0.01] * n, seq=seq))
            k += 1
            ahead = k / rate - (time.perf_counter() - t0)
            if ahead > 0:
                time.sleep(ahead)
        sent[0] = k

    threads = []

    def during(rec, url):
        if flood is not None:
            threads.append(threading.Thread(target=flooder, args=(rec,), daemon=True))
            threads[0].start()

    def after(rec, url):
        stop.set()
        for t in threads:
            t.join()

    with lcm_loop.lcm_network() as url:
        rec = lcm_loop.Recorder(url, channels=lcm_loop.STATUS_CHANNEL)
        try:
            r = lcm_loop.run_loop(args.map, x0, steps, pushes, lockstep=False, speed=args.speed,
                                  during=during, after=after,
                                  threads=args.threads, max_qps=args.max_qps, url=url, recorder=rec,
                                  sim_args=["--period-ms", args.period_ms, "--rt-priority", args.rt_priority,
                                            "--max-missing", 0],  # count misses, never stop early
                                  controller_args=["--period-ms", args.period_ms, "--backend", args.backend,
                                                   "--rt-priority", args.rt_priority]
                                  + ([] if args.prewarm_us is None else ["--prewarm-us", args.prewarm_us]))
        finally:
            rec.close()
    log = lcm_loop.decode_events(rec.events)
    fresh = [s for s in log.statuses if s.state_fresh]
    lat = np.array([s.step_latency_us for s in fresh])
    solve = np.array([s.solve_time_us for s in fresh])
    last = log.statuses[-1]
    sim = r["sim"]
    pct = lambda a, q: float(np.percentile(a, q)) if a.size else None
    out = {
        "steps": sim.get("steps"), "simulated_s": args.seconds, "period_ms": args.period_ms,
        "speed": args.speed, "rt_priority": args.rt_priority, "threads": args.threads, "max_qps": args.max_qps, "backend": args.backend,
        "pushes": len(pushes), "map": args.map, "prewarm_us": args.prewarm_us,
        "step_latency_p50_us": pct(lat, 50), "step_latency_p99_us": pct(lat, 99),
        "step_latency_max_us": float(lat.max()) if lat.size else None,
        "solve_time_p50_us": pct(solve, 50), "solve_time_p99_us": pct(solve, 99),
        "solve_time_max_us": float(solve.max()) if solve.size else None,
        "deadline_misses": int(last.deadline_misses), "periods_skipped": int(last.periods_skipped),
        # Fallbacks while states came (not the safe defaults before the first one, nor the
        # watchdog's once the simulator has finished).
        "fallbacks": int(sum(s.source != 0 for s in fresh)), "outside_map": int(last.outside_map),
        "e2e_latency_p50_us": sim.get("e2e_latency_p50_us"), "e2e_latency_p99_us": sim.get("e2e_latency_p99_us"),
        "e2e_latency_max_us": sim.get("e2e_latency_max_us"),
        "commands_missing": sim.get("commands_missing"), "commands_late": sim.get("commands_late"),
        "outside_domain_steps": sim.get("outside_steps"), "final_state_norm": sim.get("final_state_norm"),
        "sim_exit_code": r["sim_rc"], "controller_exit_code": r["controller_rc"],
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, load avg {os.getloadavg()[0]:.2f}",
        "flood": args.flood, "flood_sent": sent[0],
        "statuses": len(log.statuses),   # one per command published
    }
    if args.json:
        print(json.dumps(out))
        return 0
    f = lambda v: "n/a" if v is None else f"{v:.1f}"
    print(f"{Path(args.map).stem}, {out['steps']} steps in real time ({args.seconds:g} s at {1e3 / args.period_ms:g} Hz, "
          f"speed {args.speed:g}), {len(pushes)} pushes, {args.threads} threads, max_qps {args.max_qps}, "
          f"{args.backend}, {'SCHED_FIFO ' + str(args.rt_priority) if args.rt_priority else 'normal scheduling'}; "
          f"{out['machine']}")
    print("| quantity | p50 | p99 | max |")
    print("|---|---|---|---|")
    print(f"| controller step (state receipt -> command publish), us | {f(out['step_latency_p50_us'])} | "
          f"{f(out['step_latency_p99_us'])} | {f(out['step_latency_max_us'])} |")
    print(f"| Algorithm 1 alone (membership + QPs + choice), us | {f(out['solve_time_p50_us'])} | "
          f"{f(out['solve_time_p99_us'])} | {f(out['solve_time_max_us'])} |")
    print(f"| end to end (sim publishes state -> sim receives command), us | {f(out['e2e_latency_p50_us'])} | "
          f"{f(out['e2e_latency_p99_us'])} | {f(out['e2e_latency_max_us'])} |")
    print(f"deadline misses {out['deadline_misses']}, periods skipped {out['periods_skipped']}, commands "
          f"missing {out['commands_missing']}, late {out['commands_late']}, fallbacks {out['fallbacks']}, "
          f"states outside the map {out['outside_map']}, (x, u) outside every domain "
          f"{out['outside_domain_steps']}, final |x| {out['final_state_norm']}")
    if flood is not None:
        print(f"flood {args.flood}: {sent[0]} hostile states sent during the run; statuses "
              f"{len(log.statuses)} for {out['steps']} simulator steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
