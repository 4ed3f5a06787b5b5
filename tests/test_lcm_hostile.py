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
from modemap.lcm_loop import COMMAND_CHANNEL, STATE_CHANNEL, STATUS_CHANNEL

sys.path.insert(0, str(Path(__file__).parent))
import hostile_maps  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MAP = str(ROOT / "maps" / "pendulum.modemap")
INT64_MAX, INT64_MIN = 2 ** 63 - 1, -2 ** 63
HOUR_US = 3600 * 10 ** 6


@pytest.fixture(scope="module")
def programs():
    try:
        return {p: lcm_loop.find_program(p) for p in ("modemap-sim", "modemap-controller")}
    except FileNotFoundError as e:
        pytest.skip(f"LCM programs not built: {e}")


@pytest.fixture(scope="module")
def url(programs):
    try:
        with lcm_loop.lcm_network() as u:
            lcm_loop.new_lcm(u)
            yield u
    except lcm_loop.LcmUnavailable as e:
        pytest.skip(str(e))


def now_us():
    return time.time_ns() // 1000


class Session:
    """A controller process and a recorder; answer(data, seq) publishes one state and returns the
    command answering it and that command's status (in lockstep: no timing assumptions)."""

    def __init__(self, rec):
        self.rec = rec
        self.t = lcm_loop.lcm_types()

    def decoded(self, channel, cls):
        return [m for m in (lcm_loop.decode_strict(cls, d) for _, c, d in list(self.rec.events)
                            if c == channel) if m]

    def answer(self, data, seq):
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
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=2, utime=now_us() + HOUR_US), 2)
        assert not s.state_fresh and "from the future" in s.reason and s.states_stale == 1
        assert c.source != 0 and np.all(np.isfinite(c.u))
        # the next genuine state (and every one after it) is accepted: the ordering did not move
        for k in range(3, 8):
            c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=k), k)
            assert s.state_fresh and c.source == 0 and s.states_out_of_order == 0, s.reason
        # a sender restarting at seq 0 is recognised too
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=0), 0)
        assert s.state_fresh and c.source == 0
        assert ctl.running()
    assert "state stream restarted (seq 0 after 7)" in ctl.stderr
    assert "1 from the future" in ctl.stderr


@pytest.mark.parametrize("forged_seq", [INT64_MAX, 10 ** 6, INT64_MIN])
def test_one_forged_seq_is_a_counted_restart_not_a_lock_out(url, forged_seq):
    with lcm_loop.Recorder(url) as rec, _controller(url) as ctl:
        assert rec.wait_for(lambda ev: any(c == STATUS_CHANNEL for _, c, _ in ev), 5.0)
        ses = Session(rec)
        for k in (1, 2):
            c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=k), k)
            assert s.state_fresh
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=forged_seq), forged_seq)
        assert np.all(np.isfinite(c.u))
        for k in range(3, 10):
            c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=k), k)
            assert s.state_fresh and c.source == 0, (k, s.reason)
        assert s.states_out_of_order == 0
    assert ctl.stderr.count("state stream restarted") == 2, ctl.stderr
    assert " 2 stream restarts" in ctl.stderr


def test_extreme_utimes_do_not_overflow(url):
    with lcm_loop.Recorder(url) as rec, _controller(url) as ctl:
        assert rec.wait_for(lambda ev: any(c == STATUS_CHANNEL for _, c, _ in ev), 5.0)
        ses = Session(rec)
        # as a first state: INT64_MIN is not "fresh" (now - INT64_MIN overflowed before)
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=1, utime=INT64_MIN), 1)
        assert not s.have_state and s.states_stale == 1 and c.source == 3
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=2, utime=INT64_MAX), 2)
        assert not s.have_state and "from the future" in s.reason
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=3), 3)
        assert s.have_state and s.state_fresh and c.source == 0
        c, s = ses.answer(lcm_loop.encode_state([0.05, 0.0], seq=4, utime=INT64_MIN), 4)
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
