"""The environment over LCM (issue 22): environment_t on MODEMAP_ENVIRONMENT carries theta of a
parametric map; modemap-sim publishes it every step (--theta, --environment STEP:theta) with the
physical state in state_t; modemap-controller accepts it under the state rules and reports the
theta each step used in environment_status_t. Over real LCM in a private network namespace, like
tests/test_lcm_loop.py; the map is the small pendulum_wall test map (tests/core_maps.py)."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from modemap import lcm_loop
from lcm_fixtures import RecorderSession, programs, url  # noqa: F401,E402 (fixtures)
from modemap.lcm_loop import (COMMAND_CHANNEL, ENVIRONMENT_CHANNEL, ENVIRONMENT_STATUS_CHANNEL,
                              STATE_CHANNEL, STATUS_CHANNEL)

sys.path.insert(0, str(Path(__file__).parent))
import core_maps  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FIXED_MAP = str(ROOT / "maps" / "pendulum.modemap")
INT64_MAX = 2 ** 63 - 1
HOUR_US = 3600 * 10 ** 6


@pytest.fixture(scope="module")
def wall_map():
    pytest.importorskip("modemap.core", reason="the C++ extension modemap.core is not built")
    return str(core_maps.cached_test_maps()["pendulum_wall"])


def now_us():
    return time.time_ns() // 1000


# the closed loop with the wall moved mid-run ---------------------------------------------------
def test_the_wall_moved_mid_run_is_applied_over_lcm(wall_map, url):
    """The wall moves from d = 0.1 to 0.07 at step 5 while the pendulum swings towards it: the loop
    stays in the domains and settles; every step used the sim's theta of that step (environment_t
    of the same step, age >= 0); the commands are modemap.core's Controller.step(x, theta) on the
    logged states, and after the move they differ from the steps at the old wall."""
    from modemap import core

    r = lcm_loop.run_loop(wall_map, [0.05, 0.5], 60, lockstep=True, url=url,
                          sim_args=["--theta", "0.1", "--environment", "5:0.07"])
    sim, log = r["sim"], r["log"]
    assert r["sim_rc"] == 0 and sim["success"], r["sim_stderr"]
    assert sim["outside_steps"] == 0 and sim["final_theta"] == [0.07]
    assert sim["environment_changes"] == 1 and sim["final_state_norm"] < 0.05
    assert all(s.n == 2 for s in log.states)           # the physical state only
    assert [e.seq for e in log.environments] == list(range(61))
    assert [e.theta[0] for e in log.environments] == [0.1] * 5 + [0.07] * 56
    answers = log.answered_commands()
    env_status = {e.seq: e for e in log.environment_statuses}
    ctl = core.Controller(core.load_map(wall_map))
    old = core.Controller(core.load_map(wall_map))
    differs = 0
    for s in sorted(log.states, key=lambda s: s.seq):
        cmd = answers[s.seq]
        e = env_status[cmd.seq]
        assert e.theta_source == 0 and e.environment_seq == s.seq, (s.seq, e.theta_source)
        assert 0 <= e.theta_age_us < 50_000
        assert list(e.theta) == [0.1 if s.seq < 5 else 0.07]
        assert e.theta_changed == (s.seq == 5)
        want = ctl.step(list(s.x), theta=list(e.theta))
        assert cmd.u[0] == want["u"][0], s.seq
        assert e.fresh_start == want["fresh_start"]
        if s.seq >= 5:
            differs += cmd.u[0] != old.step(list(s.x), theta=[0.1])["u"][0]
    assert differs > 10
    last = log.environment_statuses[-1]
    assert last.theta_changes == 1 and last.environments_accepted == 61
    assert last.steps_theta_unknown == 0
    # the controller says it in its stopping summary
    assert "environment: 61 accepted" in r["controller_stderr"], r["controller_stderr"]
    assert "1 theta changes" in r["controller_stderr"]


# hostile environment messages -------------------------------------------------------------------
class Session(RecorderSession):
    """A controller and a recorder: answer(x, seq) publishes one state and returns the command
    answering it with its status and environment status."""

    def env(self, data):
        self.rec.publish(ENVIRONMENT_CHANNEL, data)

    def answer(self, x, seq, utime=None, parametric=True):
        n_cmds = len(self.decoded(COMMAND_CHANNEL, self.t.command_t))
        self.rec.publish(STATE_CHANNEL, lcm_loop.encode_state(x, seq=seq, utime=utime))
        found = {}

        def done(_ev):
            for c in self.decoded(COMMAND_CHANNEL, self.t.command_t)[n_cmds:]:
                if c.state_seq == seq:
                    found["cmd"] = c
            if "cmd" not in found:
                return False
            for st in self.decoded(STATUS_CHANNEL, self.t.controller_status_t):
                if st.seq == found["cmd"].seq:
                    found["status"] = st
            if not parametric:
                return "status" in found
            for e in self.decoded(ENVIRONMENT_STATUS_CHANNEL, self.t.environment_status_t):
                if e.seq == found["cmd"].seq:
                    found["env"] = e
            return "status" in found and "env" in found

        assert self.rec.wait_for(done, 10.0), f"no answer to state {seq}"
        return found["cmd"], found["status"], found.get("env")


def _controller(map_path, url, *extra):
    argv = ["--map", map_path, "--lcm-url", url, "--period-ms", 10, "--threads", 1,
            "--state-timeout-ms", 60000, "--budget-fraction", 0, *extra]
    return lcm_loop.Program("modemap-controller", argv)


def _up(rec):
    assert rec.wait_for(lambda ev: any(c == STATUS_CHANNEL for _, c, _ in ev), 10.0)


def test_hostile_environment_messages_are_refused_and_counted(wall_map, url):
    """One forged of each kind, then a flood: refused and counted by reason; every state is still
    answered by a QP at the last valid theta; a valid new theta is used at once; with no recent
    environment the step runs at --theta and says so."""
    x = [0.02, 0.1]
    with lcm_loop.Recorder(url) as rec, _controller(wall_map, url, "--theta", "0.09",
                                                    "--max-theta-age-ms", 200) as ctl:
        _up(rec)
        ses = Session(rec)
        c, s, e = ses.answer(x, 0)                       # no environment yet: --theta
        assert e.theta_source == 1 and list(e.theta) == [0.09] and np.isnan(e.theta_age_us)
        assert c.source == 0 and e.steps_theta_unknown == 1
        ses.env(lcm_loop.encode_environment([0.1], seq=0))
        c, s, e = ses.answer(x, 1)
        assert e.theta_source == 0 and list(e.theta) == [0.1] and e.environment_seq == 0
        assert e.theta_changed and e.theta_changes == 1
        forged = [lcm_loop.encode_environment([float("nan")], seq=1),      # non-finite
                  lcm_loop.encode_environment([0.1, 0.1], seq=2),          # wrong p
                  lcm_loop.encode_environment([0.1], seq=3)[:-4],          # truncated
                  lcm_loop.encode_environment([0.2], seq=4),               # outside Theta
                  lcm_loop.encode_environment([0.05], seq=5),              # outside Theta
                  lcm_loop.encode_environment([0.08], seq=6, utime=now_us() + HOUR_US),  # future
                  lcm_loop.encode_environment([0.08], seq=7, utime=now_us() - HOUR_US),  # stale
                  lcm_loop.encode_environment([0.08], seq=INT64_MAX),      # a restart, refused
                  lcm_loop.encode_environment([0.08], seq=0),              # a duplicate
                  b"\x00" * 5]                                             # too short
        for d in forged:
            ses.env(d)
        c, s, e = ses.answer(x, 2)
        assert c.source == 0 and e.theta_source == 0 and list(e.theta) == [0.1], e.theta
        assert (e.environments_nonfinite, e.environments_wrong_size, e.environments_outside,
                e.environments_stale, e.environments_out_of_order, e.environments_bad) \
            == (1, 1, 2, 2, 2, 2)
        assert e.environments_accepted == 1
        # a flood of 500 replays of the last seq (in bursts of 50, so that no socket buffer
        # overflows): refused, counted, the loop keeps controlling at the last valid theta
        for k in range(500):
            ses.env(lcm_loop.encode_environment([0.07], seq=0, utime=now_us() - 1000))
            if k % 50 == 49:
                time.sleep(0.005)
        c, s, e = ses.answer(x, 3)
        assert c.source == 0 and list(e.theta) == [0.1]
        assert e.environments_out_of_order == 502, e.environments_out_of_order
        # a valid new theta is used by the next state
        ses.env(lcm_loop.encode_environment([0.08], seq=1))
        c, s, e = ses.answer(x, 5)
        assert e.theta_source == 0 and list(e.theta) == [0.08] and e.environment_seq == 1
        assert e.theta_changed and c.source == 0
        # too old before the state (200 ms): unknown, the step runs at --theta and says so
        time.sleep(0.25)
        c, s, e = ses.answer(x, 6)
        assert e.theta_source == 1 and list(e.theta) == [0.09] and e.environment_seq == -1
        assert c.source == 0 and s.state_fresh and e.steps_theta_unknown == 2
        # a theta newer than the state is not used for it (the state's utime is before it)
        time.sleep(0.03)
        ses.env(lcm_loop.encode_environment([0.1], seq=2))
        c, s, e = ses.answer(x, 7, utime=now_us() - 20_000)
        assert e.theta_source == 1, e.theta_source
        c, s, e = ses.answer(x, 8)
        assert e.theta_source == 0 and list(e.theta) == [0.1]
        assert ctl.running()
    assert "environment: 3 accepted" in ctl.stderr, ctl.stderr
    assert "1 non-finite / 2 outside the box" in ctl.stderr
    assert "message on MODEMAP_ENVIRONMENT is not a modemap environment_t" in ctl.stderr


def test_a_fixed_map_refuses_environment_messages(url, programs):
    """n_theta = 0: every environment_t is refused and counted; nothing else changes (no
    environment status, the states answered by QPs)."""
    with lcm_loop.Recorder(url) as rec, _controller(FIXED_MAP, url) as ctl:
        _up(rec)
        ses = Session(rec)
        for k in range(30):
            ses.env(lcm_loop.encode_environment([0.1], seq=k))
        for k in range(3):
            c, s, _ = ses.answer([0.05, 0.0], k, parametric=False)
            assert c.source == 0 and s.state_fresh and s.bad_messages == 0
        assert ctl.running()
    assert not ses.decoded(ENVIRONMENT_STATUS_CHANNEL, ses.t.environment_status_t)
    assert "30 on a fixed map" in ctl.stderr, ctl.stderr


def test_a_parametric_state_t_has_the_physical_state(wall_map, url):
    """A state_t with (x, theta) on a parametric map is of the wrong size: refused and counted."""
    with lcm_loop.Recorder(url) as rec, _controller(wall_map, url) as ctl:
        _up(rec)
        ses = Session(rec)
        c, s, e = ses.answer([0.02, 0.1], 0)
        assert s.state_fresh and e.theta_source == 2 and list(e.theta) == [0.1]  # nominal
        time.sleep(0.03)
        c, s, e = ses.answer([0.02, 0.1, 0.1], 1)
        assert not s.state_fresh and s.states_wrong_size == 1 and e.theta_source == -1
        assert ctl.running()


# command lines ---------------------------------------------------------------------------------
def _rc(programs, prog, *args):
    return subprocess.run([programs[prog], *map(str, args)], capture_output=True, text=True,
                          timeout=20)


@pytest.mark.parametrize("prog,args,words", [
    ("modemap-sim", ["--theta", "0.2"], "--theta: theta1 (d [rad]) = 0.2 is outside [0.07, 0.11]"),
    ("modemap-sim", ["--environment", "10:0.1,0.1"], "--environment 10 has 2 entries"),
    ("modemap-sim", ["--environment", "x:0.1"], "--environment STEP"),
    ("modemap-sim", ["--x0", "0,0,0.1"], "(the physical state; theta is --theta)"),
    ("modemap-sim", ["--push", "3:0,0,0"], "--push 3 has 3 entries, the state dimension is 2"),
    ("modemap-controller", ["--theta", "nan"], "--theta"),
    ("modemap-controller", ["--theta", "0.06"], "--theta: theta1 (d [rad]) = 0.06 is outside"),
    ("modemap-controller", ["--theta", "0.1,0.1"], "--theta has 2 entries, the map has 1"),
])
def test_bad_theta_on_the_command_line(programs, wall_map, prog, args, words):
    r = _rc(programs, prog, "--map", wall_map, *args, "--steps" if prog == "modemap-sim"
            else "--max-steps", 1)
    assert r.returncode == 2 and words in r.stderr, r.stderr


@pytest.mark.parametrize("prog", ["modemap-sim", "modemap-controller"])
def test_theta_on_a_fixed_map_is_a_usage_error(programs, prog):
    r = _rc(programs, prog, "--map", FIXED_MAP, "--theta", "0.1",
            "--steps" if prog == "modemap-sim" else "--max-steps", 1)
    assert r.returncode == 2 and "the map is fixed" in r.stderr, r.stderr


def test_safe_input_of_a_parametric_map_is_checked_at_its_theta(programs, wall_map):
    """(x = 0, u) at the theta a step without an environment uses (the nominal, or --theta):
    not at theta = 0, outside the box, where no domain admits anything."""
    ok = _rc(programs, "modemap-controller", "--map", wall_map, "--safe-input", "0.5",
             "--lcm-url", "memq://", "--max-steps", 1, "--state-timeout-ms", 1)
    assert "--safe-input is outside" not in ok.stderr, ok.stderr
    bad = _rc(programs, "modemap-controller", "--map", wall_map, "--safe-input", "50",
              "--max-steps", 1)
    assert bad.returncode == 2 and "--safe-input is outside the input bounds" in bad.stderr


def test_environment_messages_in_logs(tmp_path):
    """The log reader decodes both new types into LoopLog; MESSAGE_VERSIONS knows them."""
    t = lcm_loop.lcm_types()
    st = t.environment_status_t()
    st.p, st.theta, st.theta_source, st.theta_age_us = 1, [0.08], 0, 120.0
    events = [(1, ENVIRONMENT_CHANNEL, lcm_loop.encode_environment([0.08], seq=0)),
              (2, ENVIRONMENT_STATUS_CHANNEL, st.encode()),
              (3, ENVIRONMENT_CHANNEL, lcm_loop.encode_state([0.1], seq=0))]   # wrong type
    log = lcm_loop.decode_events(events)
    assert [list(e.theta) for e in log.environments] == [[0.08]]
    assert log.environment_statuses[0].theta_age_us == 120.0
    assert log.times["environment"] == [1] and log.times["environment_status"] == [2]
    assert log.undecodable == {ENVIRONMENT_CHANNEL: 1}
    assert "message on MODEMAP_ENVIRONMENT is not a modemap environment_t" in log.reports[0]
    assert lcm_loop.THETA_SOURCES[0] == "environment"


def test_demo_pendulum_wall_moves_the_wall(wall_map, url, tmp_path):
    """`modemap demo pendulum_wall` (its scenario: the wall moved to 0.07 at step 5, 200 steps; here with the
    test map, in lockstep) runs, succeeds, and names the change in its summary."""
    import json
    import os

    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "modemap.cli", "demo", "pendulum_wall", "--map",
                        wall_map, "--lockstep", "--out-dir", str(out), "--json"],
                       capture_output=True, text=True, timeout=120,
                       env={**os.environ, "MODEMAP_LCM_URL": url})
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["success"] and summary["outside_domain_steps"] == 0
    assert summary["environment"] == ["5:0.07"] and summary["theta"] == "0.1"
    log = lcm_loop.read_log(out / "pendulum_wall.lcmlog")
    assert [e.theta[0] for e in log.environments][4:6] == [0.1, 0.07]
    assert (out / "pendulum_wall.png").is_file()
