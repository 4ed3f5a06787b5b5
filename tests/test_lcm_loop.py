"""End to end over real LCM (udpm inside a private network namespace): modemap-controller and
modemap-sim as processes, checked against the in-process closed loop of modemap.core.

Skipped, with the reason, when LCM cannot run here (not root and no multicast route), or when
the programs were not built (no LCM at build time).
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from modemap import lcm_loop
from lcm_fixtures import programs, url  # noqa: F401,E402 (fixtures)
from modemap.lcm_loop import COMMAND_CHANNEL, STATE_CHANNEL, STATUS_CHANNEL, run_loop

ROOT = Path(__file__).resolve().parents[1]
X0 = [0.095, 0.3]          # the demo's start: near the wall, moving towards it
PUSH = (30, [0.0, 0.5])    # a push towards the wall
THREADS = int(os.environ.get("MODEMAP_TEST_THREADS", "2"))


@pytest.fixture(scope="module")
def pendulum_map(tmp_path_factory):
    """maps/pendulum.modemap when committed, else the C++ tests' stand-in map (tests/core_maps.py)."""
    committed = Path(os.environ.get("MODEMAP_TEST_PENDULUM_MAP", ROOT / "maps" / "pendulum.modemap"))
    if committed.is_file():
        return str(committed)
    sys.path.insert(0, str(Path(__file__).parent))
    import core_maps

    return str(core_maps.write_test_maps(tmp_path_factory.mktemp("maps"))["pendulum"])


def in_process_loop(map_path, x0, steps, pushes=(), max_qps=0):
    """The same closed loop without LCM: modemap.core's Controller and PwaModel."""
    from modemap import core

    mp = core.load_map(map_path)
    ctl = core.Controller(mp, max_qps=max_qps, threads=1)
    model = core.PwaModel(mp)
    x = np.array(x0, float)
    push = dict((s, np.array(d)) for s, d in pushes)
    X, U = [], []
    for k in range(steps):
        if k in push:
            x = x + push[k]
        u = np.asarray(ctl.step(x)["u"])
        X.append(x.copy())
        U.append(u)
        x, _ = model.step(x, u)
    return np.array(X), np.array(U)


def last_status(log):
    assert log.statuses, "no status message recorded"
    return log.statuses[-1]


# ---------------------------------------------------------------------------------------------
def test_lockstep_over_lcm_gives_the_in_process_commands(url, pendulum_map, tmp_path):
    steps = 80
    csv = tmp_path / "sim.csv"
    r = run_loop(pendulum_map, X0, steps, [PUSH], lockstep=True, url=url, threads=THREADS,
                 sim_args=["--log-csv", csv])
    assert r["sim_rc"] in (0, 1), r["sim_stderr"]
    assert r["controller_rc"] == 0, r["controller_stderr"]
    assert r["sim"]["steps"] == steps and r["sim"]["commands_missing"] == 0
    X_ref, U_ref = in_process_loop(pendulum_map, X0, steps, [PUSH])
    answers = r["log"].answered_commands()
    states = {s.seq: s for s in r["log"].states}
    assert sorted(answers)[:steps] == list(range(steps))
    X = np.array([states[k].x for k in range(steps)])
    U = np.array([answers[k].u for k in range(steps)])
    # Same code, same doubles on the wire: identical, not merely close.
    np.testing.assert_array_equal(X, X_ref)
    np.testing.assert_array_equal(U, U_ref)
    assert states[PUSH[0]].pushed and not states[PUSH[0] - 1].pushed
    # The simulator's CSV holds the same trajectory, to the last digit (%.17g).
    rows = np.genfromtxt(csv, delimiter=",", names=True, dtype=None, encoding=None)
    assert len(rows) == steps and list(rows["step"]) == list(range(steps))
    np.testing.assert_array_equal(np.c_[rows["x0"], rows["x1"]], X_ref)
    np.testing.assert_array_equal(rows["u0"], U_ref[:, 0])
    assert set(rows["command"]) == {"received"} and rows["pushed"][PUSH[0]] == 1


def test_malformed_messages_are_counted_and_dropped(url, pendulum_map):
    t = lcm_loop.lcm_types()
    good = lcm_loop.encode_state([0.01, 0.0], seq=10 ** 6)
    cmd = t.command_t()
    cmd.seq, cmd.state_seq, cmd.m, cmd.u, cmd.source = 0, 0, 1, [0.0], 0
    bad_decode = {
        "fingerprint": cmd.encode(),                     # a command on the state channel
        "truncated": good[:-5],
        "trailing": good + b"\x00\x01",
        "negative_length": good[:32] + (-3).to_bytes(4, "big", signed=True) + good[36:],
        "huge_length": good[:32] + (2 ** 30).to_bytes(4, "big") + good[36:],
        "empty": b"",
    }
    refused = {  # decodes, but refused by the controller's checks
        "wrong_size": lcm_loop.encode_state([0.01, 0.0, 0.0], seq=10 ** 6 + 1),
        "nan": lcm_loop.encode_state([math.nan, 0.0], seq=10 ** 6 + 2),
        "inf": lcm_loop.encode_state([0.0, math.inf], seq=10 ** 6 + 3),
    }
    repeats = 3
    probe_seq = 10 ** 9

    def inject(rec, _url):
        # Once the simulator is up (its first state seen), so that it hears its share too.
        assert rec.wait_for(lambda ev: any(c == STATE_CHANNEL for _, c, _ in ev), 5.0)
        for _ in range(repeats):
            for data in list(bad_decode.values()) + list(refused.values()):
                rec.publish(STATE_CHANNEL, data)
                time.sleep(0.002)

    def probe(rec, _url):
        # After the run, one valid state (newest seq) makes the controller publish its counters
        # (a new stream: accepted as a restart after --restart-silence-ms of silence once it
        # shows two consecutive states, probe_seq and probe_seq + 1).
        time.sleep(0.2)
        rec.publish(STATE_CHANNEL, lcm_loop.encode_state([0.0, 0.0], seq=probe_seq))
        time.sleep(0.005)
        rec.publish(STATE_CHANNEL, lcm_loop.encode_state([0.0, 0.0], seq=probe_seq + 1))
        assert rec.wait_for(lambda ev: any(
            c == STATUS_CHANNEL
            and lcm_loop.decode_strict(t.controller_status_t, d).state_seq == probe_seq + 1
            for _, c, d in ev), 5.0)

    r = run_loop(pendulum_map, X0, 300, lockstep=True, url=url, threads=THREADS, during=inject, after=probe)
    assert r["controller_rc"] == 0, r["controller_stderr"]
    assert r["sim"]["steps"] == 300 and r["sim"]["commands_missing"] == 0, r["sim_stderr"]
    st = last_status(r["log"])
    assert st.state_seq == probe_seq + 1
    assert st.bad_messages == repeats * len(bad_decode)
    assert st.states_wrong_size == repeats
    assert st.states_nonfinite == 2 * repeats
    # A refused state is answered by a fallback (source != 0) unless a valid state arrived with
    # it, whose answer then supersedes it; never by a QP solution.
    answers = r["log"].answered_commands()
    for k in (1, 2, 3):
        assert 10 ** 6 + k not in answers or answers[10 ** 6 + k].source != 0


def test_the_simulator_drops_malformed_commands(url, pendulum_map):
    """In lockstep with the simulator's own report: it runs (no controller) until every injected
    bad command was reported dropped, then its summary counts exactly those."""
    t = lcm_loop.lcm_types()
    cmd = t.command_t()
    cmd.seq, cmd.state_seq, cmd.m, cmd.u, cmd.source = 0, 0, 1, [0.0], 0
    good = cmd.encode()
    bad = [good[:-3], good + b"\x00", lcm_loop.encode_state([0.0, 0.0], seq=0),
           good[:40] + (-1).to_bytes(4, "big", signed=True) + good[44:]]
    cmd.m, cmd.u = 2, [0.0, 0.0]
    bad.append(cmd.encode())                              # decodes, wrong input dimension
    argv = ["--map", pendulum_map, "--lcm-url", url, "--steps", 100000, "--lockstep",
            "--command-timeout-ms", 20, "--max-missing", 0, "--start-timeout-ms", 0, "--json"]
    with lcm_loop.Recorder(url) as rec:
        sim = lcm_loop.Program("modemap-sim", argv, stdout=subprocess.PIPE)
        try:
            assert rec.wait_for(lambda ev: any(c == STATE_CHANNEL for _, c, _ in ev), 30.0)
            for data in bad:
                rec.publish(COMMAND_CHANNEL, data)
            end = time.monotonic() + 60
            # a state_t on the command channel has another fingerprint: reported as a message of
            # no known command_t version (docs/versioning.md), the others as bad commands
            reported = lambda: (sim.stderr.count("dropped a bad MODEMAP_COMMAND")  # noqa: E731
                                + sim.stderr.count("message on MODEMAP_COMMAND is not a modemap "
                                                   "command_t of any known version"))
            while reported() < len(bad) and time.monotonic() < end:
                time.sleep(0.02)
        finally:
            sim.stop()
    assert reported() == len(bad), sim.stderr[-2000:]
    assert sim.stderr.count("of any known version") == 1
    summary = json.loads(sim.stdout.strip().splitlines()[-1])
    assert summary["bad_messages"] == len(bad)


def test_stopping_the_state_stream_makes_the_controller_fall_back(url, pendulum_map):
    t = lcm_loop.lcm_types()
    period_ms, timeout_ms = 10, 30

    def wait(rec, _url):
        # Until the controller has published 20 "no state received" statuses (the previous plan,
        # then the safe default), however slowly a loaded machine runs.
        assert rec.wait_for(lambda ev: sum(
            1 for _, c, d in ev if c == STATUS_CHANNEL and "no state received" in
            lcm_loop.decode_strict(t.controller_status_t, d).reason) >= 20, 60.0)

    r = run_loop(pendulum_map, X0, 40, lockstep=True, url=url, threads=THREADS, after=wait,
                 controller_args=["--state-timeout-ms", timeout_ms, "--period-ms", period_ms])
    assert r["controller_rc"] == 0
    log = r["log"]
    last_fresh = max(i for i, s in enumerate(log.statuses) if s.state_fresh)
    after = log.statuses[last_fresh + 1:]
    idle = [s for s in after if s.state_seq == log.statuses[last_fresh].state_seq and not s.state_fresh
            and "no state received" in s.reason]
    assert len(idle) >= 15, [s.reason for s in after]
    assert all(s.have_state and s.source != 0 for s in idle)
    # The previous plan first (its remaining inputs), then the safe default.
    assert idle[0].source == 1 and idle[-1].source == 3
    sources = [s.source for s in idle]
    assert sources == sorted(sources)
    # Commands kept coming once per period (publish times), not in a burst.
    # (the controller's own publish times: an absolute schedule, so a late period is followed by
    # a shorter one, never by a burst of back-to-back messages)
    gaps = np.diff([s.utime for s in idle]) * 1e-3
    assert np.median(gaps) == pytest.approx(period_ms, rel=0.3), gaps
    assert np.mean(gaps < 0.3 * period_ms) <= 0.1, gaps


def test_a_push_the_map_cannot_handle_is_reported_not_a_crash(url, pendulum_map):
    r = run_loop(pendulum_map, X0, 60, [(20, [0.0, 3.0])], lockstep=True, url=url, threads=THREADS)
    assert r["sim_rc"] == 1, r["sim_stderr"]          # flagged, not crashed
    assert "outside every domain" in r["sim_stderr"]
    assert r["sim"]["outside_steps"] > 0 and r["sim"]["commands_missing"] == 0
    assert r["controller_rc"] == 0, r["controller_stderr"]
    st = last_status(r["log"])
    assert st.outside_map > 0 and st.fallbacks > 0
    pushed = [s for s in r["log"].statuses if "no stored polytope" in s.reason]
    assert pushed, "the uncovered state was not reported in the status"
    # Every command stayed finite.
    assert all(np.all(np.isfinite(c.u)) for c in r["log"].commands)


def test_a_recorded_log_replays_to_the_same_commands(url, pendulum_map, tmp_path):
    log_path = tmp_path / "run.lcmlog"
    r = run_loop(pendulum_map, X0, 60, [PUSH], lockstep=True, url=url, threads=THREADS, log_path=log_path)
    assert r["sim"]["commands_missing"] == 0
    log = lcm_loop.read_log(log_path)
    recorded = log.answered_commands()
    states = sorted({s.seq: s for s in log.states}.values(), key=lambda s: s.seq)
    assert len(states) == 61
    replayed = lcm_loop.replay_states(states, pendulum_map, url, ["--threads", THREADS])
    assert sorted(replayed) == sorted(recorded)
    for seq, c in recorded.items():
        assert list(replayed[seq].u) == list(c.u), seq
        assert replayed[seq].source == c.source


def test_controller_safe_default_and_refusals(url, pendulum_map):
    """reliability.md 1 and 3: safe default before the first state; stale, out-of-order,
    wrong-size and NaN states refused, counted, answered by a fallback in the same step."""
    t = lcm_loop.lcm_types()
    now = lambda: time.time_ns() // 1000

    def decoded(rec, channel, cls):
        return [m for m in (lcm_loop.decode_strict(cls, d) for _, c, d in list(rec.events) if c == channel) if m]

    def status_for(rec, data, seq):
        """Publish a state; the command that answers it and that command's status."""
        n_cmds = len(decoded(rec, COMMAND_CHANNEL, t.command_t))
        rec.publish(STATE_CHANNEL, data)
        found = {}

        def done(_ev):
            for c in decoded(rec, COMMAND_CHANNEL, t.command_t)[n_cmds:]:
                if c.state_seq == seq:
                    found["cmd"] = c
            if "cmd" in found:
                for st in decoded(rec, STATUS_CHANNEL, t.controller_status_t):
                    if st.seq == found["cmd"].seq:
                        found["status"] = st
            return "status" in found

        assert rec.wait_for(done, 3.0), f"no answer to state {seq}"
        return found["cmd"], found["status"]

    argv = ["--map", pendulum_map, "--lcm-url", url, "--period-ms", 10, "--max-state-age-ms", 100,
            "--threads", THREADS, "--state-timeout-ms", 60000]
    with lcm_loop.Recorder(url) as rec, lcm_loop.Program("modemap-controller", argv) as ctl:
        assert rec.wait_for(lambda ev: sum(c == STATUS_CHANNEL for _, c, _ in ev) >= 3, 5.0)
        first = decoded(rec, STATUS_CHANNEL, t.controller_status_t)[:3]
        assert all(not s.have_state and s.source == 3 and "no state yet" in s.reason for s in first)
        cmds = decoded(rec, COMMAND_CHANNEL, t.command_t)[:3]
        assert all(c.state_seq == -1 and list(c.u) == [0.0] and c.source == 3 for c in cmds)

        # before any state the safe default goes out every period: a refused state is counted in
        # the next one (refused input is answered at most once per period, issue 26)
        n_status = len(decoded(rec, STATUS_CHANNEL, t.controller_status_t))
        rec.publish(STATE_CHANNEL, lcm_loop.encode_state([0.0, 0.0], seq=5, utime=now() - 10 ** 6))
        assert rec.wait_for(lambda ev: any(
            st.states_stale == 1 for st in decoded(rec, STATUS_CHANNEL, t.controller_status_t)[n_status:]), 3.0)
        s = next(st for st in decoded(rec, STATUS_CHANNEL, t.controller_status_t)[n_status:] if st.states_stale == 1)
        c = next(cm for cm in decoded(rec, COMMAND_CHANNEL, t.command_t) if cm.seq == s.seq)
        assert not s.have_state and c.source == 3 and list(c.u) == [0.0]

        c, s = status_for(rec, lcm_loop.encode_state([0.095, 0.0], seq=6), 6)  # a Fig. 6 state: covered
        assert s.have_state and s.state_fresh and c.source == 0 and s.qps_solved >= 1

        cases = [("states_stale", lcm_loop.encode_state([0.05, 0.0], seq=7, utime=now() - 10 ** 6), 7),
                 ("states_out_of_order", lcm_loop.encode_state([0.05, 0.0], seq=6), 6),
                 ("states_wrong_size", lcm_loop.encode_state([0.05], seq=8), 8),
                 ("states_nonfinite", lcm_loop.encode_state([math.nan, 0.0], seq=9), 9)]
        for field, data, seq in cases:
            before = getattr(s, field)
            time.sleep(0.03)  # a refused state is answered when no command went out in the period
            c, s = status_for(rec, data, seq)
            assert getattr(s, field) == before + 1, field
            assert not s.state_fresh and c.source != 0 and s.reason, (field, s.reason)
            assert np.all(np.isfinite(c.u))
        assert ctl.running()
    assert ctl.proc.returncode == 0


def test_safe_defaults_before_the_first_state_are_not_fallbacks(url, pendulum_map):
    """Issue 25: a controller started well before the simulator sent hundreds of "no state yet"
    safe defaults, and its status counted them as fallbacks (200 of 399); its status p99 and its
    stopping summary's p99 were not said to cover the same thing. Now: those defaults are counted
    apart (the stopping summary, the status reason), `fallbacks` counts only what comes after the
    first accepted state, and the summary's p50/p99 are the last status' (the same window)."""
    import re

    t = lcm_loop.lcm_types()
    steps = 60
    ctl_argv = ["--map", pendulum_map, "--lcm-url", url, "--threads", THREADS, "--period-ms", 5,
                "--budget-fraction", 0, "--state-timeout-ms", 60000]
    sim_argv = ["--map", pendulum_map, "--lcm-url", url, "--steps", steps, "--lockstep", "--quiet",
                "--x0", ",".join(map(repr, X0))]
    with lcm_loop.Recorder(url) as rec:
        ctl = lcm_loop.Program("modemap-controller", ctl_argv)
        try:
            # at least 20 periods without a state before the simulator starts
            assert rec.wait_for(lambda ev: sum(c == STATUS_CHANNEL for _, c, _ in ev) >= 20, 30.0), ctl.stderr
            sim = lcm_loop.Program("modemap-sim", sim_argv)
            assert sim.wait(120) in (0, 1), sim.stderr
            time.sleep(0.1)  # the last status in flight
        finally:
            assert ctl.stop() == 0
        log = lcm_loop.decode_events(rec.events)
    before = [s for s in log.statuses if not s.have_state]
    after = [s for s in log.statuses if s.have_state]
    assert len(before) >= 20 and len(after) >= steps
    assert all(s.source == 3 and s.fallbacks == 0 for s in before), [s.fallbacks for s in before]
    # the status reason carries the running count of the defaults before the first state
    counts = [int(re.search(r"safe default \((\d+) before the first state, not counted in "
                            r"fallbacks\)", s.reason).group(1)) for s in before]
    assert counts == list(range(1, len(before) + 1)), counts[:5]
    last = log.statuses[-1]
    assert last.fallbacks == sum(1 for s in after if s.source != 0)
    assert last.steps == len(log.statuses)
    summary = lcm_loop.summarize(log)
    assert summary["no_state_defaults"] == len(before) and summary["fallbacks"] == last.fallbacks
    # the stopping summary: the defaults apart, the fallbacks and the latency as the last status
    line = next(ln for ln in ctl.stderr.splitlines() if "stopping after" in ln)
    assert f"{len(before)} safe defaults before the first state (no state yet; not fallbacks)" in line
    assert f"{last.fallbacks} fallbacks after it" in line
    answered = sum(1 for s in log.statuses if s.state_fresh)
    mt = re.search(r"step latency \(state receipt to command published\) of the last (\d+) of "
                   r"(\d+) answered states \(as the status\): p50 ([\d.]+) us, p99 ([\d.]+) us", line)
    assert mt, line
    assert int(mt.group(1)) == int(mt.group(2)) == answered
    assert float(mt.group(3)) == pytest.approx(last.latency_p50_us, abs=0.06)
    assert float(mt.group(4)) == pytest.approx(last.latency_p99_us, abs=0.06)
    # and the log's summary uses the controller's percentile (nearest rank) on the same answers
    assert summary["latency_p99_us"] == pytest.approx(last.latency_p99_us, abs=1e-3)
    assert summary["latency_p50_us"] == pytest.approx(last.latency_p50_us, abs=1e-3)


def test_program_exit_codes_and_help(programs, pendulum_map, tmp_path):
    for p in programs.values():
        h = subprocess.run([p, "--help"], capture_output=True, text=True)
        assert h.returncode == 0 and "--lcm-url" in h.stdout
        r = subprocess.run([p], capture_output=True, text=True)
        assert r.returncode == 2 and "--map" in r.stderr
        r = subprocess.run([p, "--map", str(tmp_path / "missing.modemap")], capture_output=True, text=True)
        assert r.returncode == 2 and "missing.modemap" in r.stderr
        bad = tmp_path / "truncated.modemap"
        bad.write_bytes(Path(pendulum_map).read_bytes()[:100])
        r = subprocess.run([p, "--map", str(bad)], capture_output=True, text=True)
        assert r.returncode == 2 and "truncated" in r.stderr, r.stderr
        r = subprocess.run([p, "--map", pendulum_map, "--bogus"], capture_output=True, text=True)
        assert r.returncode == 2 and "--bogus" in r.stderr
    r = subprocess.run([programs["modemap-sim"], "--map", pendulum_map, "--x0", "1,2,3"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--x0 has 3 entries" in r.stderr


def test_sim_stops_cleanly_on_sigterm(url, pendulum_map):
    sim = lcm_loop.Program("modemap-sim", ["--map", pendulum_map, "--lcm-url", url, "--steps", 10000,
                                           "--start-timeout-ms", 0, "--max-missing", 0, "--quiet"])
    time.sleep(0.3)
    assert sim.running()
    assert sim.stop() == 4
    assert "stopped by signal" in sim.stderr


def test_pushes_from_the_push_channel(url, pendulum_map):
    def push(rec, _url):
        # once the simulator runs (its 5th state seen), not after a fixed sleep
        assert rec.wait_for(lambda ev: sum(c == STATE_CHANNEL for _, c, _ in ev) >= 5, 30.0)
        rec.publish(lcm_loop.PUSH_CHANNEL, lcm_loop.encode_push([0.0, 0.2]))

    r = run_loop(pendulum_map, [0.0, 0.0], 100, lockstep=False, speed=1.0, url=url, threads=THREADS, during=push)
    pushed = [s for s in r["log"].states if s.pushed]
    assert len(pushed) == 1 and r["sim"]["pushes"] == 1
    assert abs(pushed[0].x[1] - 0.2) < 0.05   # from rest: the velocity is mostly the push's


def test_overruns_are_counted_and_skipped_never_caught_up(url, pendulum_map):
    """reliability.md 2: every step made 25 ms long (fault injection) against a 10 ms period."""
    steps = 50
    r = run_loop(pendulum_map, X0, steps, lockstep=False, speed=1.0, url=url, threads=THREADS,
                 controller_args=["--inject-step-delay-ms", 25], sim_args=["--max-missing", 0])
    assert r["controller_rc"] == 0, r["controller_stderr"]
    fresh = [s for s in r["log"].statuses if s.state_fresh]
    last = fresh[-1]
    assert last.deadline_misses == len(fresh)           # each step ended after its deadline
    # Bounds from what was measured, not from the nominal period (a loaded machine publishes the
    # states more slowly): at most one answer per 25 ms of the run, and every state published
    # before the last answer was answered or superseded (counted).
    states = sorted(r["log"].states, key=lambda s: s.seq)
    run_ms = (last.utime - states[0].utime) * 1e-3
    assert len(fresh) <= run_ms / 25 + 2, (len(fresh), run_ms)
    published_before = sum(1 for s in states if s.seq <= last.state_seq)
    assert len(fresh) + last.periods_skipped >= published_before - 1, \
        (len(fresh), last.periods_skipped, published_before)
    assert last.periods_skipped >= 0.3 * published_before
    # Never two steps back to back to catch up: consecutive answers are >= one step apart and
    # each answers the newest state, skipping those that queued up.
    gaps = np.diff([s.utime for s in fresh]) * 1e-3
    assert np.all(gaps >= 20), gaps
    seqs = [s.state_seq for s in fresh]
    assert all(b > a for a, b in zip(seqs, seqs[1:])) and seqs[-1] - seqs[0] > len(seqs)
    assert r["sim"]["commands_missing"] >= steps - len(fresh) - 1   # the simulator saw it too


def test_fuzzed_state_messages_are_all_accounted_for(url, pendulum_map):
    """Random corruptions of state messages: the controller survives, and every message is
    either dropped as undecodable, refused by a named check, answered, or superseded."""
    t = lcm_loop.lcm_types()
    rng = np.random.default_rng(0)
    count = 300
    argv = ["--map", pendulum_map, "--lcm-url", url, "--threads", THREADS, "--state-timeout-ms", 60000]
    with lcm_loop.Recorder(url) as rec, lcm_loop.Program("modemap-controller", argv) as ctl:
        assert rec.wait_for(lambda ev: any(c == STATUS_CHANNEL for _, c, _ in ev), 5.0)
        for i in range(count):
            b = bytearray(lcm_loop.encode_state(rng.normal(0, [0.03, 0.3]), seq=100 + i))
            op = rng.integers(5)
            if op == 0:                                   # flip 1-4 random bytes
                for j in rng.integers(0, len(b), rng.integers(1, 5)):
                    b[j] ^= int(rng.integers(1, 256))
            elif op == 1:                                 # truncate
                b = b[: int(rng.integers(0, len(b)))]
            elif op == 2:                                 # trailing garbage
                b += bytes(rng.integers(0, 256, int(rng.integers(1, 16)), dtype=np.uint8))
            elif op == 3:                                 # random array length
                b[32:36] = int(rng.integers(-2 ** 31, 2 ** 31)).to_bytes(4, "big", signed=True)
            # op == 4: unchanged
            rec.publish(STATE_CHANNEL, bytes(b))
            time.sleep(0.0005)
        probe_seq = 2 ** 62
        time.sleep(0.2)  # a restart (new seq) is accepted after --restart-silence-ms of silence
        rec.publish(STATE_CHANNEL, lcm_loop.encode_state([0.0, 0.0], seq=probe_seq))
        probe = {}

        def probed(ev):  # the status of the command answering the probe (fresh or refused)
            for _, c, d in ev:
                if c == COMMAND_CHANNEL and "cmd" not in probe:
                    m = lcm_loop.decode_strict(t.command_t, d)
                    if m.state_seq == probe_seq:
                        probe["cmd"] = m
                elif c == STATUS_CHANNEL and "cmd" in probe:
                    m = lcm_loop.decode_strict(t.controller_status_t, d)
                    if m.seq == probe["cmd"].seq:
                        probe["s"] = m
            return "s" in probe

        assert rec.wait_for(probed, 5.0), "the controller did not answer after the fuzzing"
        assert ctl.running()
        statuses = [lcm_loop.decode_strict(t.controller_status_t, d) for _, c, d in list(rec.events)
                    if c == STATUS_CHANNEL]
    s = probe["s"]
    answered = sum(1 for x in statuses if x.state_fresh and x.seq < s.seq)
    refused = s.states_stale + s.states_out_of_order + s.states_wrong_size + s.states_nonfinite
    assert s.bad_messages > 0 and refused > 0 and answered > 0
    # The probe itself is in the counters if it was refused (a fuzzed seq or utime ahead of it).
    assert s.bad_messages + refused + answered + s.periods_skipped == count + (not s.state_fresh), \
        (s.bad_messages, refused, answered, s.periods_skipped)
    assert ctl.proc.returncode == 0


def test_without_root_or_route_the_fix_is_explained(monkeypatch):
    monkeypatch.delenv("MODEMAP_LCM_URL", raising=False)
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    monkeypatch.setattr(lcm_loop.network, "_host_has_multicast_route", lambda: False)
    with pytest.raises(lcm_loop.LcmUnavailable, match="ip route add 224.0.0.0/4 dev lo"):
        with lcm_loop.lcm_network():
            pass
    monkeypatch.setenv("MODEMAP_LCM_URL", "udpm://239.255.76.67:7667?ttl=0")
    with lcm_loop.lcm_network() as u:
        assert u == "udpm://239.255.76.67:7667?ttl=0"


def test_strict_decoding_in_python():
    t = lcm_loop.lcm_types()
    good = lcm_loop.encode_state([0.1, -0.2], seq=3)
    s = lcm_loop.decode_strict(t.state_t, good)
    assert (s.seq, s.n, list(s.x)) == (3, 2, [0.1, -0.2])
    for bad in (good[:-1], good + b"\x00", good[:32] + b"\xff\xff\xff\xfd" + good[36:], b"", b"\x00" * 8):
        assert lcm_loop.decode_strict(t.state_t, bad) is None
    assert lcm_loop.decode_strict(t.command_t, good) is None   # fingerprint
