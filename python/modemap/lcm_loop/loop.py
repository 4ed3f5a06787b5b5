"""The closed loop: ``run_loop`` (controller + simulator + recorder) and ``replay_states``
(a log's states fed to a fresh controller, reliability.md item 11)."""
from __future__ import annotations

import json
import subprocess
import time

from .bindings import COMMAND_CHANNEL, STATE_CHANNEL, STATUS_CHANNEL, decode_strict, lcm_types
from .logs import decode_events
from .network import lcm_network
from .programs import Program
from .recording import Recorder


def run_loop(map_path, x0, steps: int, pushes=(), lockstep: bool = False, speed: float = 1.0,
             threads: int = 2, max_qps: int = 0, budget_fraction: float | None = None,
             log_path=None, sim_args=(), controller_args=(), timeout_s: float | None = None,
             url: str | None = None, recorder=None, during=None, after=None) -> dict:
    """Start modemap-controller and modemap-sim on ``url`` (or a fresh private network), run
    ``steps`` steps and return a dict with the sim's JSON summary (``sim``), both exit codes and
    stderr texts, and the decoded messages (``log``: LoopLog). ``during(recorder, url)``
    is called while the loop runs (fault injection in tests), ``after(recorder, url)`` once the
    simulator has exited and before the controller is stopped. Lockstep runs use no QP time
    budget (deterministic) unless ``budget_fraction`` is given."""
    if url is None:
        with lcm_network() as u:
            return run_loop(map_path, x0, steps, pushes, lockstep, speed, threads, max_qps,
                            budget_fraction, log_path, sim_args, controller_args, timeout_s, u,
                            recorder, during, after)
    if budget_fraction is None:
        budget_fraction = 0.0 if lockstep else 0.5
    ctl_argv = ["--map", map_path, "--lcm-url", url, "--threads", threads, "--max-qps", max_qps,
                "--budget-fraction", budget_fraction]
    if lockstep:
        ctl_argv += ["--state-timeout-ms", 1000]  # a loaded machine must not trigger the watchdog
    ctl_argv += list(controller_args)  # last wins
    sim_argv = ["--map", map_path, "--lcm-url", url, "--steps", steps, "--json", "--quiet",
                "--x0", ",".join(repr(float(v)) for v in x0), *sim_args]
    if lockstep:
        sim_argv.append("--lockstep")
    else:
        sim_argv += ["--speed", speed]
    for step, dx in pushes:
        sim_argv += ["--push", f"{int(step)}:" + ",".join(repr(float(v)) for v in dx)]
    own_recorder = recorder is None
    rec = recorder or Recorder(url, log_path)
    ctl = sim = None
    try:
        ctl = Program("modemap-controller", ctl_argv)
        # Up when its first status (the safe default) is heard.
        if not rec.wait_for(lambda ev: any(c == STATUS_CHANNEL for _, c, _ in ev), 10.0):
            ctl.stop()
            raise RuntimeError("modemap-controller did not come up within 10 s:\n" + ctl.stderr)
        sim = Program("modemap-sim", sim_argv, stdout=subprocess.PIPE)
        if during is not None:
            during(rec, url)
        limit = timeout_s or (60.0 + (0 if lockstep else 3 * steps * 0.01 / speed))
        try:
            sim_rc = sim.wait(limit)
        except subprocess.TimeoutExpired:
            sim.stop()
            sim_rc = None
        time.sleep(0.05)  # the last status in flight
        if after is not None:
            after(rec, url)
        ctl_rc = ctl.stop()
    finally:
        for p in (sim, ctl):
            if p is not None:
                p.stop()
        if own_recorder:
            rec.close()
    out = sim.stdout.strip().splitlines()
    try:
        sim_summary = json.loads(out[-1]) if out else {}
    except json.JSONDecodeError:
        sim_summary = {}
    return dict(sim=sim_summary, sim_rc=sim_rc, controller_rc=ctl_rc, sim_stderr=sim.stderr,
                controller_stderr=ctl.stderr, log=decode_events(rec.events),
                sim_argv=sim.argv, controller_argv=ctl.argv)


def replay_states(states, map_path, url: str, controller_args=(), timeout_s: float = 5.0) -> dict:
    """Feeds recorded states (state_t, in order) one at a time to a fresh modemap-controller,
    waiting for each answer, and returns its commands by state seq (reliability.md item 11).
    The recorded utimes are old, so the staleness check is off; no QP time budget (determinism)."""
    t = lcm_types()
    argv = ["--map", map_path, "--lcm-url", url, "--max-state-age-ms", 0, "--budget-fraction", 0,
            "--state-timeout-ms", 60000, *controller_args]
    answers = {}
    with Recorder(url) as rec, Program("modemap-controller", argv) as ctl:
        if not rec.wait_for(lambda ev: any(c == STATUS_CHANNEL for _, c, _ in ev), 10.0):
            raise RuntimeError("modemap-controller did not come up within 10 s:\n" + ctl.stderr)
        seen = 0
        for s in states:
            rec.publish(STATE_CHANNEL, s.encode())

            def answered(ev, seq=s.seq):
                nonlocal seen
                for _, c, d in ev[seen:]:
                    seen += 1
                    if c == COMMAND_CHANNEL:
                        cmd = decode_strict(t.command_t, d)
                        if cmd is not None and cmd.state_seq >= 0:
                            answers.setdefault(cmd.state_seq, cmd)
                return seq in answers

            if not rec.wait_for(answered, timeout_s):
                raise RuntimeError(f"no answer to replayed state {s.seq} within {timeout_s} s")
    return answers
