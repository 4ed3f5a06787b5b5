#!/usr/bin/env python3
"""Soak test of the real-time loop (issue 11): modemap-controller and modemap-sim over LCM (a
private network namespace as root, like the tests) for a long run, with pushes and a fault
schedule, then one table.

Faults, in rotation every --fault-every seconds: garbage bytes, a truncated state, a state with a
forged future utime (+1 h, next seq), a state with seq = INT64_MAX (current utime), a stale state
(utime - 10 s), a state with utime = INT64_MIN, a NaN state, a wrong-size state, a push on
MODEMAP_PUSH. Every --kill-every seconds the simulator is killed (SIGKILL and SIGTERM in turn) and
restarted from its last logged state at seq 0; every --stop-every seconds the controller is
stopped (SIGSTOP) for --stop-ms and continued.

A *bad command applied* is a command the simulator applied (answering its own state) that is
non-finite, or a QP solution (source 0) whose (x, u) lies in no mode's domain. The run passes when
there are none and the controller stayed up.

    .venv/bin/python tools/soak.py --minutes 30            # the table of docs/benchmarks.md
    .venv/bin/python tools/soak.py --seconds 20 --json     # quick check (tests/test_soak.py)
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

from modemap import lcm_loop  # noqa: E402
from modemap.lcm_loop import COMMAND_CHANNEL, PUSH_CHANNEL, STATE_CHANNEL, STATUS_CHANNEL  # noqa: E402

INT64_MAX, INT64_MIN = 2 ** 63 - 1, -2 ** 63



# modemap-controller's stopping summary, one pattern per counter (so that a counter added to the
# line does not hide the others).
SUMMARY_FIELDS = {
    "steps": r"stopping after (\d+) steps",
    "no_state_defaults": r"(\d+) safe defaults before the first state",
    "fallbacks": r"(\d+) fallbacks",
    "deadline_misses": r"(\d+) deadline misses",
    "periods_skipped": r"(\d+) periods skipped",
    "outside_map": r"(\d+) states outside the map",
    "stale": r"refused (\d+) stale",
    "future": r"(\d+) from the future",
    "out_of_order": r"(\d+) out of order",
    "wrong_size": r"(\d+) wrong size",
    "nonfinite": r"(\d+) non-finite",
    "bad_messages": r"(\d+) bad messages",
    "restarts": r"(\d+) stream restarts",
}


def parse_controller_summary(stderr: str) -> dict:
    """The counters of the last "stopping after" line of modemap-controller's stderr ({} if none)."""
    lines = [ln for ln in stderr.splitlines() if "modemap-controller: stopping after" in ln]
    if not lines:
        return {}
    out = {}
    for key, pattern in SUMMARY_FIELDS.items():
        mt = re.search(pattern, lines[-1])
        if mt:
            out[key] = int(mt.group(1))
    return out

def log(msg):
    print(f"[soak] {time.strftime('%H:%M:%S')} {msg}", file=sys.stderr, flush=True)


def rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


class Monitor:
    """Listens to states (to forge plausible ones) and keeps the newest controller status."""

    def __init__(self, url):
        self.t = lcm_loop.lcm_types()
        self.lc = lcm_loop.new_lcm(url)
        self.last_state = None
        self.last_status = None
        self.statuses = 0
        self.commands = 0
        self._stop = threading.Event()
        for ch in (STATE_CHANNEL, STATUS_CHANNEL, COMMAND_CHANNEL):
            self.lc.subscribe(ch, self._on).set_queue_capacity(10000)
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _on(self, channel, data):
        if channel == STATE_CHANNEL:
            m = lcm_loop.decode_strict(self.t.state_t, data)
            if m is not None and m.n == 2 and abs(m.seq) < 2 ** 40:
                self.last_state = m
        elif channel == STATUS_CHANNEL:
            m = lcm_loop.decode_strict(self.t.controller_status_t, data)
            if m is not None:
                self.last_status = m
                self.statuses += 1
        else:
            self.commands += 1

    def _run(self):
        while not self._stop.is_set():
            self.lc.handle_timeout(50)

    def publish(self, channel, data):
        self.lc.publish(channel, data)

    def close(self):
        self._stop.set()
        self._th.join(2.0)


def read_csv(path: Path, n: int, m: int):
    rows = []
    if not path.is_file():
        return rows
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            try:
                x = [float(r[f"x{i}"]) for i in range(n)]
                u = [float(r[f"u{i}"]) for i in range(m)]
                rows.append((x, u, int(r["outside"]), r["command"], int(r["source"])))
            except (KeyError, ValueError, TypeError):
                pass  # the last line of a killed simulator may be cut
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--map", default=str(ROOT / "maps" / "pendulum.modemap"))
    g = p.add_mutually_exclusive_group()
    g.add_argument("--minutes", type=float, help="duration (default 30)")
    g.add_argument("--seconds", type=float, help="duration in seconds")
    p.add_argument("--fault-every", type=float, default=2.0, help="seconds between faults (default 2)")
    p.add_argument("--kill-every", type=float, default=60.0, help="seconds between simulator kills")
    p.add_argument("--stop-every", type=float, default=45.0, help="seconds between SIGSTOPs")
    p.add_argument("--stop-ms", type=float, default=300.0, help="SIGSTOP length (default 300)")
    p.add_argument("--push", type=float, default=0.2, help="velocity push size (default 0.2)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    args = p.parse_args(argv)
    duration = 60 * (args.minutes if args.minutes is not None else
                     (30 if args.seconds is None else args.seconds / 60))
    if not duration > 0 or not args.fault_every > 0:
        p.error("the duration and --fault-every must be > 0")
    from modemap.map_file import read_map

    mmap = read_map(args.map)
    n, m = mmap.problem.n, mmap.problem.m
    period = mmap.metadata.get("sampling_period_s") or 0.01
    rng = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="modemap-soak-"))
    x0 = [0.095, 0.3][:n] + [0.0] * max(0, n - 2)

    with lcm_loop.lcm_network() as url:
        mon = Monitor(url)
        ctl = lcm_loop.Program("modemap-controller", [
            "--map", args.map, "--lcm-url", url, "--threads", args.threads, "--max-qps", 0])
        t_end = time.monotonic() + duration
        segments, faults, kills, stops = [], {}, 0, 0
        rss = []
        sim = None
        seg = 0

        def start_sim(x):
            nonlocal seg
            seg += 1
            path = work / f"sim{seg}.csv"
            steps = int(duration / period) + 1000
            s = lcm_loop.Program("modemap-sim", [
                "--map", args.map, "--lcm-url", url, "--steps", steps, "--quiet", "--json",
                "--max-missing", 0, "--x0", ",".join(repr(v) for v in x), "--log-csv", path,
                "--start-timeout-ms", 2000], stdout=subprocess.PIPE)
            segments.append((s, path))
            return s

        try:
            time.sleep(0.5)
            sim = start_sim(x0)
            t0 = time.monotonic()
            next_fault, next_kill, next_stop, next_rss = t0 + 3, t0 + args.kill_every, \
                t0 + args.stop_every, t0 + 10
            kinds = ["garbage", "truncated", "future_utime", "seq_int64_max", "stale", "utime_int64_min",
                     "nan", "wrong_size", "push"]
            k = 0
            while time.monotonic() < t_end:
                now = time.monotonic()
                if not ctl.running():
                    log("the controller died")
                    break
                if now >= next_rss:
                    rss.append((now - t0, rss_kb(ctl.proc.pid)))
                    next_rss += 10
                if now >= next_fault:
                    kind = kinds[k % len(kinds)]
                    k += 1
                    st = mon.last_state
                    seq = (st.seq + 1) if st is not None else 1
                    x = list(st.x) if st is not None else x0
                    us = time.time_ns() // 1000
                    if kind == "garbage":
                        for _ in range(10):
                            mon.publish(STATE_CHANNEL, os.urandom(rng.randint(0, 120)))
                    elif kind == "truncated":
                        mon.publish(STATE_CHANNEL, lcm_loop.encode_state(x, seq=seq)[:-5])
                    elif kind == "future_utime":
                        mon.publish(STATE_CHANNEL, lcm_loop.encode_state(x, seq=seq, utime=us + 3600 * 10 ** 6))
                    elif kind == "seq_int64_max":
                        mon.publish(STATE_CHANNEL, lcm_loop.encode_state(x, seq=INT64_MAX))
                    elif kind == "stale":
                        mon.publish(STATE_CHANNEL, lcm_loop.encode_state(x, seq=seq, utime=us - 10 ** 7))
                    elif kind == "utime_int64_min":
                        mon.publish(STATE_CHANNEL, lcm_loop.encode_state(x, seq=seq, utime=INT64_MIN))
                    elif kind == "nan":
                        mon.publish(STATE_CHANNEL, lcm_loop.encode_state([math.nan] * n, seq=seq))
                    elif kind == "wrong_size":
                        mon.publish(STATE_CHANNEL, lcm_loop.encode_state(x + [0.0], seq=seq))
                    else:
                        dx = [0.0] * n
                        dx[-1] = rng.uniform(-args.push, args.push)
                        mon.publish(PUSH_CHANNEL, lcm_loop.encode_push(dx))
                    faults[kind] = faults.get(kind, 0) + 1
                    next_fault += args.fault_every
                if now >= next_stop:
                    os.kill(ctl.proc.pid, signal.SIGSTOP)
                    time.sleep(args.stop_ms / 1000)
                    os.kill(ctl.proc.pid, signal.SIGCONT)
                    stops += 1
                    next_stop += args.stop_every
                if now >= next_kill or (sim is not None and not sim.running()):
                    if sim.running():
                        sim.proc.send_signal(signal.SIGKILL if kills % 2 == 0 else signal.SIGTERM)
                        sim.wait(10)
                        kills += 1
                    rows = read_csv(segments[-1][1], n, m)
                    x = rows[-1][0] if rows else x0
                    sim = start_sim(x)
                    next_kill += args.kill_every
                time.sleep(0.02)
        finally:
            if sim is not None:
                sim.stop()
            time.sleep(0.2)
            rss.append((time.monotonic() - t0, rss_kb(ctl.proc.pid)))
            ctl_alive = ctl.running()
            ctl_rc = ctl.stop()
            mon.close()

    applied = bad = outside = missing = qp = 0
    for s, path in segments:
        for x, u, out, cmd, src in read_csv(path, n, m):
            if cmd != "received":
                missing += 1
                continue
            applied += 1
            qp += src == 0
            outside += out
            if not all(math.isfinite(v) for v in u) or (src == 0 and out):
                bad += 1
    summary = parse_controller_summary(ctl.stderr)
    warm = [r for t, r in rss if t >= min(60.0, duration / 4)] or [r for _, r in rss]
    res = {
        "duration_s": round(duration), "map": Path(args.map).name, "sim_segments": len(segments),
        "sim_kills": kills, "controller_sigstops": stops, "faults": faults,
        "commands_applied": applied, "qp_commands_applied": qp, "bad_commands_applied": bad,
        "steps_outside_domains": outside, "sim_steps_without_command": missing,
        "controller": summary, "controller_alive_at_end": ctl_alive, "controller_rc": ctl_rc,
        "rss_kb_after_warmup": warm[0] if warm else 0, "rss_kb_end": rss[-1][1] if rss else 0,
    }
    res["rss_growth_kb"] = res["rss_kb_end"] - res["rss_kb_after_warmup"]
    ok = bad == 0 and ctl_alive and bool(summary)
    res["ok"] = ok
    if args.json:
        print(json.dumps(res))
    else:
        c = summary
        refused = sum(c.get(k, 0) for k in ("stale", "future", "out_of_order", "wrong_size", "nonfinite"))
        print("| run | commands applied (QP) | bad commands applied | refused states (stale / future / "
              "out of order / size / NaN) | bad messages | restarts detected | fallbacks | deadline "
              "misses | periods skipped | sim steps without command | controller RSS after warm-up -> end |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        print(f"| {duration / 60:.1f} min, {len(segments)} sim runs ({kills} killed), {stops} SIGSTOPs, "
              f"{sum(faults.values())} faults | {applied} ({qp}) | {bad} | {refused} ({c.get('stale', 0)} / "
              f"{c.get('future', 0)} / {c.get('out_of_order', 0)} / {c.get('wrong_size', 0)} / "
              f"{c.get('nonfinite', 0)}) | {c.get('bad_messages', 0)} | {c.get('restarts', 0)} | "
              f"{c.get('fallbacks', 0)} | {c.get('deadline_misses', 0)} | {c.get('periods_skipped', 0)} | "
              f"{missing} | {res['rss_kb_after_warmup'] / 1024:.1f} -> {res['rss_kb_end'] / 1024:.1f} MB |")
        print(f"faults: {faults}; result: {'ok' if ok else 'FAILED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
