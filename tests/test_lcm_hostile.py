"""One forged message must never take the controller down (issue 11): future utime, extreme seq,
INT64_MIN utime, and the start-up checks of --safe-input and the map's sampling period. Run over
real LCM in a private network namespace like tests/test_lcm_loop.py."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from modemap import lcm_loop
from lcm_fixtures import RecorderSession, programs, url  # noqa: F401,E402 (fixtures)
from modemap.lcm_loop import COMMAND_CHANNEL, STATE_CHANNEL, STATUS_CHANNEL

sys.path.insert(0, str(Path(__file__).parent))
import hostile_maps  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MAP = str(ROOT / "maps" / "pendulum.modemap")
INT64_MAX, INT64_MIN = 2 ** 63 - 1, -2 ** 63
HOUR_US = 3600 * 10 ** 6


def now_us():
    return time.time_ns() // 1000


class Session(RecorderSession):
    """A controller process and a recorder; answer(data, seq) publishes one state and returns the
    command answering it and that command's status (in lockstep: no timing assumptions)."""

    def answer(self, data, seq, quiet_s=0.0):
        """quiet_s: wait first, then encode data if it is a callable (a refused state gets its own answer only when no command went
        out within the last period; a restart is accepted only after --restart-silence-ms)."""
        time.sleep(quiet_s)
        if callable(data):  # encoded after the wait (its utime fresh)
            data = data()
        n_cmds = len(self.decoded(COMMAND_CHANNEL, self.t.command_t))
        self.rec.publish(STATE_CHANNEL, data)
        found = {}

        def done(_ev):
            for c in self.decoded(COMMAND_CHANNEL, self.t.command_t)[n_cmds:]:
                if c.state_seq == seq:
                    found["cmd"] = c
            if "cmd" in found:
                for st in self.decoded(STATUS_CHANNEL, self.t.controller_status_t):
                    if st.seq == found["cmd"].seq:
                        found["status"] = st
            return "status" in found

        assert self.rec.wait_for(done, 10.0), f"no answer to state {seq}"
        return found["cmd"], found["status"]

    def counted(self, data, predicate):
        """Publish a state; the first status after it that satisfies predicate (for a refused
        state that is counted, not answered, e.g. while the safe default goes out every period)."""
        n = len(self.decoded(STATUS_CHANNEL, self.t.controller_status_t))
        self.rec.publish(STATE_CHANNEL, data)
        found = []

        def done(_ev):
            found[:] = [s for s in self.decoded(STATUS_CHANNEL, self.t.controller_status_t)[n:]
                        if predicate(s)]
            return bool(found)

        assert self.rec.wait_for(done, 10.0), "no status counted the state"
        return found[0]


def _controller(url, *extra):
    argv = ["--map", MAP, "--lcm-url", url, "--period-ms", 10, "--threads", 1, "--state-timeout-ms",
            60000, *extra]
    return lcm_loop.Program("modemap-controller", argv)


def test_a_state_from_the_future_is_refused_and_does_not_lock_out(url):
    with lcm_loop.Recorder(url) as rec, _controller(url) as ctl:
        assert rec.wait_for(lambda ev: any(c == STATUS_CHANNEL for _, c, _ in ev), 5.0)
        ses = Session(rec)
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=1), 1)
        assert s.state_fresh and c.source == 0
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=2, utime=now_us() + HOUR_US), 2,
                          quiet_s=0.03)
        assert not s.state_fresh and "from the future" in s.reason and s.states_stale == 1
        assert c.source != 0 and np.all(np.isfinite(c.u))
        # the next genuine state (and every one after it) is accepted: the ordering did not move
        for k in range(3, 8):
            c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=k), k)
            assert s.state_fresh and c.source == 0 and s.states_out_of_order == 0, s.reason
        # a sender restarting at seq 0 is recognised too (after the silence of a restart), once
        # it shows two consecutive states (seq 0 is the candidate, seq 1 continues it)
        c, s = ses.answer(lambda: lcm_loop.encode_state([0.05, 0.0], seq=0), 0, quiet_s=0.1)
        assert not s.state_fresh and "two consecutive states" in s.reason, s.reason
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=1), 1)
        assert s.state_fresh and c.source == 0
        assert ctl.running()
    assert "state stream restarted (seq 1 after 7)" in ctl.stderr
    assert "1 from the future" in ctl.stderr


@pytest.mark.parametrize("forged_seq", [INT64_MAX, 10 ** 6, INT64_MIN])
def test_one_forged_seq_is_refused_while_the_stream_is_alive(url, forged_seq):
    """Issue 11, tightened by issue 26: a forged seq while the stream is alive is a refused
    restart (counted, in states_out_of_order); after --restart-silence-ms (default 50 ms at this
    10 ms period) of silence it is still refused, because a new stream must show two consecutive
    states (before: accepted, and the genuine stream was refused for one silence)."""
    with lcm_loop.Recorder(url) as rec, _controller(url) as ctl:
        assert rec.wait_for(lambda ev: any(c == STATUS_CHANNEL for _, c, _ in ev), 5.0)
        ses = Session(rec)
        for k in (1, 2):
            c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=k), k)
            assert s.state_fresh
        c, s = ses.answer(lambda: lcm_loop.encode_state([0.05, 0.0], seq=forged_seq), forged_seq, quiet_s=0.03)
        assert not s.state_fresh and "stream restart refused" in s.reason and s.state_seq == 2, s.reason
        assert np.all(np.isfinite(c.u)) and s.states_out_of_order == 1
        for k in range(3, 10):
            c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=k), k)
            assert s.state_fresh and c.source == 0, (k, s.reason)
        assert s.states_out_of_order == 1
        # after a silence, the same forged seq alone is no stream: it does not continue itself
        c, s = ses.answer(lambda: lcm_loop.encode_state([0.05, 0.0], seq=forged_seq), forged_seq, quiet_s=0.1)
        assert not s.state_fresh and "two consecutive states" in s.reason, s.reason
        assert s.states_out_of_order == 2
        # and the genuine stream simply goes on
        for k in (10, 11):
            c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=k), k)
            assert s.state_fresh and c.source == 0 and s.state_seq == k
    assert ctl.stderr.count("state stream restarted") == 0, ctl.stderr
    assert ctl.stderr.count("refused a stream restart") == 2, ctl.stderr
    assert " 0 stream restarts (2 refused" in ctl.stderr


def test_extreme_utimes_do_not_overflow(url):
    with lcm_loop.Recorder(url) as rec, _controller(url) as ctl:
        assert rec.wait_for(lambda ev: any(c == STATUS_CHANNEL for _, c, _ in ev), 5.0)
        ses = Session(rec)
        # as a first state: INT64_MIN is not "fresh" (now - INT64_MIN overflowed before); before
        # any state the safe default goes out every period, so a refused state is counted there
        s = ses.counted(lcm_loop.encode_state([0.05, 0.0], seq=1, utime=INT64_MIN),
                        lambda s: s.states_stale == 1)
        assert not s.have_state and s.source == 3
        s = ses.counted(lcm_loop.encode_state([0.05, 0.0], seq=2, utime=INT64_MAX),
                        lambda s: s.states_stale == 2)
        assert not s.have_state and s.source == 3
        assert ctl.stderr.count("state stream restarted") == 0
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=3), 3)
        assert s.have_state and s.state_fresh and c.source == 0
        c, s = ses.answer(lambda: lcm_loop.encode_state([0.05, 0.0], seq=4, utime=INT64_MIN), 4, quiet_s=0.03)
        assert not s.state_fresh and s.states_stale == 3   # stale and future share the counter
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=5), 5)
        assert s.state_fresh and c.source == 0
        assert ctl.running()


def _controller_rc(programs, *args, timeout=20):
    return subprocess.run([programs["modemap-controller"], *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("value", ["1000", "-4.5", "nan"])
def test_safe_input_outside_the_input_bounds_is_refused(programs, value):
    r = _controller_rc(programs, "--map", MAP, f"--safe-input={value}", "--max-steps", 1)
    assert r.returncode == 2, r.stderr
    assert "--safe-input" in r.stderr


@pytest.mark.parametrize("value", ["upper", "", "Interval"])
def test_an_unknown_candidate_order_is_refused(programs, value):
    r = _controller_rc(programs, "--map", MAP, f"--candidate-order={value}", "--max-steps", 1)
    assert r.returncode == 2, r.stderr
    assert "--candidate-order" in r.stderr and "'map', 'cost' or 'interval'" in r.stderr, r.stderr


@pytest.mark.parametrize("value", ["Auto", "-1", "nan", "2e6", "300us"])
def test_a_bad_prewarm_lead_is_refused(programs, value):
    r = _controller_rc(programs, "--map", MAP, "--prewarm-us", value, "--lcm-url", "memq://",
                       "--max-steps", 1)
    assert r.returncode == 2, r.stderr
    assert "--prewarm-us" in r.stderr, r.stderr


def test_each_prewarm_lead_is_accepted_and_takes_one_argument(programs):
    # (the option's value is read once: the argument after it is the next option, not a value)
    for value in ("auto", "0", "300", "1000000"):
        r = _controller_rc(programs, "--map", MAP, "--prewarm-us", value, "--lcm-url", "memq://",
                           "--max-steps", 1)
        assert r.returncode == 0, (value, r.stderr)


def test_each_candidate_order_is_accepted(programs):
    for order in ("interval", "cost", "map"):
        r = _controller_rc(programs, "--map", MAP, "--candidate-order", order, "--lcm-url", "memq://",
                           "--max-steps", 1)
        assert r.returncode == 0, (order, r.stderr)


def test_safe_input_inside_the_input_bounds_is_sent(url):
    with lcm_loop.Recorder(url) as rec, _controller(url, "--safe-input", "3.5") as ctl:
        assert rec.wait_for(lambda ev: sum(c == COMMAND_CHANNEL for _, c, _ in ev) >= 2, 5.0)
        cmds = Session(rec).decoded(COMMAND_CHANNEL, lcm_loop.lcm_types().command_t)
        assert all(c.source == 3 and list(c.u) == [3.5] for c in cmds[:2])
        assert ctl.running()


def test_the_period_comes_from_the_documented_key_only(programs, tmp_path):
    cases = dict((c[0], c[1]) for c in hostile_maps.cases())
    nested = tmp_path / "nested_h.modemap"
    nested.write_bytes(cases["period_nested_h"])
    for prog in ("modemap-controller", "modemap-sim"):
        r = subprocess.run([programs[prog], "--map", nested, "--lcm-url", "memq://", "--help"],
                           capture_output=True, text=True)
        assert r.returncode == 0
    # the controller reports its period at start-up; --max-steps 1 ends it at once (memq://)
    r = _controller_rc(programs, "--map", nested, "--lcm-url", "memq://", "--max-steps", 1)
    assert r.returncode == 0, r.stderr
    assert "period 10.000 ms" in r.stderr, r.stderr
    for name in ("period_1e9", "period_1e300"):
        bad = tmp_path / f"{name}.modemap"
        bad.write_bytes(cases[name])
        for prog in ("modemap-controller", "modemap-sim"):
            r = subprocess.run([programs[prog], "--map", bad, "--lcm-url", "memq://"],
                               capture_output=True, text=True, timeout=20)
            assert r.returncode == 2 and "sampling_period_s" in r.stderr and "byte 52" in r.stderr, r.stderr
    r = _controller_rc(programs, "--map", MAP, "--period-ms", "1e12", "--max-steps", 1)
    assert r.returncode == 2 and "--period-ms must be in" in r.stderr


@pytest.mark.parametrize("name", ["R_negative", "P_1e300", "A1_1e308", "empty_terminal_set", "flags_1",
                                  "bomb_20000x20000"])
def test_the_programs_refuse_a_crafted_map_at_once(programs, tmp_path, name):
    data = dict((c[0], c[1]) for c in hostile_maps.cases())[name]
    f = tmp_path / f"{name}.modemap"
    f.write_bytes(data)
    for prog in ("modemap-controller", "modemap-sim"):
        t = time.perf_counter()
        r = subprocess.run([programs[prog], "--map", f, "--lcm-url", "memq://"], capture_output=True,
                           text=True, timeout=20)
        assert r.returncode == 2 and "byte " in r.stderr, r.stderr
        assert time.perf_counter() - t < 5.0


# ---------------------------------------------------------------------------------------------
# Issue 26: floods, refused input that must not multiply output, absurd pushes, option ranges.
def _summary_counts(stderr):
    """The controller's stopping summary: restarts accepted and refused, refused states not answered."""
    import re
    m = re.search(r"(\d+) stream restarts \((\d+) refused: the stream was not silent for [\d.]+ ms\), "
                  r"(\d+) refused states not answered", stderr)
    assert m, stderr[-2000:]
    return dict(zip(("restarts", "restarts_refused", "refused_unanswered"), map(int, m.groups())))


def test_a_flood_of_plausible_forged_states_does_not_take_over(url):
    """Right-size states with the current utime and random seqs, a few thousand at up to ~20 kHz,
    during a genuine lockstep run: every forged one is refused and counted (none is accepted),
    every genuine state is answered by Algorithm 1, and no forged one is answered."""
    import random
    rng = random.Random(26)
    steps, cap = 3000, 4000
    sent, sent_utime = [], []

    def flood(rec, _url):
        assert rec.wait_for(lambda ev: any(c == STATE_CHANNEL for _, c, _ in ev), 20.0)
        end = time.monotonic() + 30.0
        pos = n_states = 0
        while len(sent) < cap and time.monotonic() < end:
            if len(sent) % 50 == 0:   # the simulator's last state? (the recorder hears its own too)
                new = rec.events[pos:]
                pos += len(new)
                n_states += sum(1 for _, c, _ in new if c == STATE_CHANNEL)
                if n_states - len(sent) > steps:
                    break
            seq, utime = rng.randrange(-2 ** 63, 2 ** 63), now_us()
            sent.append(seq)
            sent_utime.append(utime)
            rec.publish(STATE_CHANNEL, lcm_loop.encode_state([0.05, 0.0], seq=seq, utime=utime))
            if len(sent) % 20 == 0:
                time.sleep(0.001)                               # at most ~20 states per ms

    r = lcm_loop.run_loop(MAP, [0.095, 0.3], steps, lockstep=True, url=url, threads=1, during=flood)
    assert r["controller_rc"] == 0, r["controller_stderr"]
    assert len(sent) >= 500, len(sent)                          # the flood overlapped the run
    assert r["sim_rc"] == 0 and r["sim"]["steps"] == steps and r["sim"]["commands_missing"] == 0, \
        r["sim_stderr"][-2000:]
    counts = _summary_counts(r["controller_stderr"])
    answers = r["log"].answered_commands()
    end_seq = answers[steps].seq                                # the answer to the final state
    forged = set(sent) - {s.seq for s in r["log"].states if s.seq <= steps}
    # no forged state took over while the genuine stream ran (after its final state the stream
    # is silent, and a forged state may then be accepted as a restart: that is the rule)
    taken = [st for st in r["log"].statuses if st.state_fresh and st.state_seq in forged and st.seq < end_seq]
    assert not taken, [(st.seq, st.state_seq) for st in taken]
    last = next(st for st in r["log"].statuses if st.seq == end_seq)
    # every forged state was refused: a refused restart (or older than the genuine stream: out of
    # order); both in states_out_of_order of the status (LCM type unchanged); a few may be lost
    # in transit on a loaded machine, none is accepted
    n_before = sum(1 for u in sent_utime if u <= last.utime)
    assert 0.9 * n_before <= last.states_out_of_order <= n_before, (last.states_out_of_order, n_before)
    assert counts["restarts_refused"] > 0.5 * len(sent), counts
    genuine = {s.seq for s in r["log"].states}
    assert set(range(steps)) <= genuine
    for k in range(steps):
        assert answers[k].source == 0, (k, answers[k].source)    # Algorithm 1, never a fallback
    forged_answered = [c for c in r["log"].commands if c.state_seq in forged and c.seq < end_seq]
    print(f"forged sent {len(sent)} ({n_before} before the final answer), refused (out of order + "
          f"refused restarts) {last.states_out_of_order}, {counts}, genuine answered by a QP {steps}/{steps}, "
          f"forged answered {len(forged_answered)}")
    assert not forged_answered, len(forged_answered)


def test_refused_states_do_not_multiply_output(url):
    """A flood of wrong-size states (a few thousand in about a second) beside a genuine stream at
    the 10 ms period: all counted, at most one command per period answers refused input."""
    t = lcm_loop.lcm_types()
    with lcm_loop.Recorder(url) as rec, _controller(url) as ctl:
        assert rec.wait_for(lambda ev: any(c == STATUS_CHANNEL for _, c, _ in ev), 5.0)
        ses = Session(rec)
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=1), 1)
        assert s.state_fresh
        n_before = len(ses.decoded(COMMAND_CHANNEL, t.command_t))
        flood, seq, t0 = 0, 2, time.monotonic()
        next_genuine = t0
        while flood < 3000:
            now = time.monotonic()
            if now >= next_genuine:
                rec.publish(STATE_CHANNEL, lcm_loop.encode_state([0.05, 0.0], seq=seq))
                seq += 1
                next_genuine += 0.010
            rec.publish(STATE_CHANNEL, lcm_loop.encode_state([0.05, 0.0, 0.0], seq=10 ** 9 + flood))
            flood += 1
            if flood % 10 == 0:
                time.sleep(0.002)
        flood_s = time.monotonic() - t0
        last_genuine = seq - 1
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=seq), seq)  # counters after the flood
        assert ctl.running()
        cmds = ses.decoded(COMMAND_CHANNEL, t.command_t)[n_before:]
        statuses = {st.seq: st for st in ses.decoded(STATUS_CHANNEL, t.controller_status_t)}
    assert s.states_wrong_size >= 0.9 * flood and s.states_wrong_size <= flood, (s.states_wrong_size, flood)
    refused_answers = [cm for cm in cmds if not statuses[cm.seq].state_fresh]
    periods = flood_s / 0.010
    # at most one command per period answers refused input (before: one per refused state)
    assert len(refused_answers) <= periods + 2, (len(refused_answers), periods, flood)
    assert len(cmds) <= (last_genuine - 1) + periods + 3, (len(cmds), last_genuine, periods)
    fresh = {cm.state_seq for cm in cmds if statuses[cm.seq].state_fresh}
    # the genuine stream is answered (a state superseded in a burst is counted as skipped)
    assert len(fresh) + s.periods_skipped >= last_genuine - 1, (len(fresh), s.periods_skipped)
    counts = _summary_counts(ctl.stderr)
    print(f"wrong-size flood {flood} in {flood_s:.2f} s ({periods:.0f} periods), counted "
          f"{s.states_wrong_size}, commands answering refused input {len(refused_answers)}, all "
          f"commands {len(cmds)} for {last_genuine - 1} genuine states, {counts}")
    assert counts["refused_unanswered"] >= flood - len(refused_answers) - 0.1 * flood, counts


@pytest.mark.parametrize("args, message", [
    (["--max-steps", "-1"], "--max-steps must be >= 0"),
    (["--budget-fraction", "5"], "--budget-fraction must be in [0, 1]"),
    (["--budget-fraction", "1.01"], "--budget-fraction must be in [0, 1]"),
    (["--budget-fraction", "-0.1"], "--budget-fraction must be in [0, 1]"),
    (["--restart-silence-ms", "-1"], "--restart-silence-ms must be in"),
])
def test_out_of_range_controller_options_are_refused(programs, args, message):
    r = _controller_rc(programs, "--map", MAP, "--lcm-url", "memq://", *args, timeout=10)
    assert r.returncode == 2 and message in r.stderr, r.stderr


def test_in_range_controller_options_are_accepted(programs):
    for args in (["--budget-fraction", "0"], ["--budget-fraction", "1"], ["--budget-fraction", "0.5"],
                 ["--restart-silence-ms", "0"], ["--restart-silence-ms", "200"]):
        r = _controller_rc(programs, "--map", MAP, "--lcm-url", "memq://", "--max-steps", 1, *args)
        assert r.returncode == 0, (args, r.stderr)


def test_the_simulator_refuses_absurd_and_wrong_size_pushes(url):
    """dx = 1e300 (the state would overflow), a push whose result is beyond the documented bound,
    non-finite and wrong-n pushes: refused and counted; a sane push is applied; the state stays
    finite."""
    import json
    argv = ["--map", MAP, "--lcm-url", url, "--steps", 100000, "--lockstep", "--command-timeout-ms", 5,
            "--max-missing", 0, "--start-timeout-ms", 0, "--json", "--x0", "0.0,0.0"]
    pushes = [[1e300, 0.0], [0.0, -1e300], [1e7, 0.0], [0.1], [0.0, 0.1, 0.2], [0.0, 1e-6]]
    with lcm_loop.Recorder(url) as rec:
        sim = lcm_loop.Program("modemap-sim", argv, stdout=subprocess.PIPE)
        try:
            assert rec.wait_for(lambda ev: any(c == STATE_CHANNEL for _, c, _ in ev), 30.0)
            for dx in pushes:
                rec.publish(lcm_loop.PUSH_CHANNEL, lcm_loop.encode_push(dx))
                time.sleep(0.02)
            end = time.monotonic() + 30
            while (sim.stderr.count("push refused") < 5 or "push (0, 1e-06) applied" not in sim.stderr) \
                    and time.monotonic() < end and sim.running():
                time.sleep(0.02)
            time.sleep(0.1)           # a few more steps with the state that resulted
        finally:
            rc = sim.stop()
        states = [lcm_loop.decode_strict(lcm_loop.lcm_types().state_t, d) for _, c, d in list(rec.events)
                  if c == STATE_CHANNEL]
    assert rc == 4, sim.stderr[-2000:]                          # stopped by us, not by an overflow
    assert "became non-finite" not in sim.stderr
    summary = json.loads(sim.stdout.strip().splitlines()[-1])
    assert summary["pushes"] == 1 and summary["pushes_refused"] == 5, summary
    assert all(np.isfinite(v) for v in summary["final_state"]) and summary["final_state_norm"] < 10
    assert all(np.all(np.isfinite(s.x)) and np.max(np.abs(s.x)) < 10 for s in states)
    assert sim.stderr.count("push refused") == 5
    assert "exceeds the bound" in sim.stderr and "entries" in sim.stderr
    assert "5 pushes refused" in sim.stderr


def test_a_state_of_no_known_version_is_reported_by_fingerprint(url):
    """docs/versioning.md: a message on MODEMAP_STATE whose fingerprint is no known state_t
    version is counted in bad_messages and named by channel and fingerprint; the genuine stream
    goes on."""
    with lcm_loop.Recorder(url) as rec, _controller(url) as ctl:
        assert rec.wait_for(lambda ev: any(c == STATUS_CHANNEL for _, c, _ in ev), 5.0)
        ses = Session(rec)
        good = lcm_loop.encode_state([0.05, 0.0], seq=1)
        rec.publish(STATE_CHANNEL, bytes.fromhex("0123456789abcdef") + good[8:])
        rec.publish(STATE_CHANNEL, b"abc")
        c, s = ses.answer(good, 1)
        assert s.state_fresh and c.source == 0 and s.bad_messages == 2
        assert ctl.running()
    assert ("message on MODEMAP_STATE is not a modemap state_t of any known version "
            "(fingerprint 0x0123456789abcdef)") in ctl.stderr
    assert "(3 bytes, shorter than a fingerprint)" in ctl.stderr
    assert "2 bad messages (2 of no known message version)" in ctl.stderr
