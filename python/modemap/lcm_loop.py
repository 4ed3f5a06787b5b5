"""The LCM closed loop from Python: message bindings, a private multicast network, the two
programs, recording and reading logs.

- ``lcm_types()``: the Python bindings of ``lcm_types/*.lcm``, generated with lcm-gen into
  ``build/lcm_python/`` on first use (never committed) and loaded from there.
- ``lcm_network()``: a context manager that moves the calling thread into a private network
  namespace whose loopback carries multicast (root only), so that udpm:// works on a machine with
  no network and the machine's own settings are never touched; every process started inside
  inherits it. Without root it uses the host's loopback if it already has a multicast route, and
  otherwise raises ``LcmUnavailable`` with the fix.
- ``Program``: modemap-sim / modemap-controller as child processes; ``Recorder``: an LCM log
  (lcm.EventLog) of every channel; ``read_log()``: decode a log, counting what does not decode.
See docs/lcm.md.
"""
from __future__ import annotations

import contextlib
import ctypes
import hashlib
import importlib.util
import io
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
LCM_TYPES_DIR = ROOT / "lcm_types"
TYPE_NAMES = ("state_t", "command_t", "controller_status_t", "push_t")
STATE_CHANNEL, COMMAND_CHANNEL = "MODEMAP_STATE", "MODEMAP_COMMAND"
STATUS_CHANNEL, PUSH_CHANNEL = "MODEMAP_STATUS", "MODEMAP_PUSH"
#: udpm with ttl=0: packets never leave the machine (inside a private namespace, not even it).
DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=0"
#: command_t.source / controller_status_t.source.
SOURCES = {0: "qp", 1: "shifted_plan", 2: "lqr", 3: "safe_default"}
RECORDER_RECV_BUF = 8 << 20  # bytes


class LcmUnavailable(RuntimeError):
    """LCM cannot run here (no lcm module, no lcm-gen, no multicast route); the message says why
    and how to fix it."""


# Bindings --------------------------------------------------------------------------------------
_types = None


def _lcm_gen() -> str:
    for cand in (Path(sys.executable).parent / "lcm-gen", shutil.which("lcm-gen")):
        if cand and Path(cand).exists():
            return str(cand)
    raise LcmUnavailable("lcm-gen not found: install liblcm-bin (Debian) or the `lcm` wheel "
                         "(tools/setup.sh does both)")


def lcm_types():
    """The generated message classes as a namespace: ``.state_t``, ``.command_t``,
    ``.controller_status_t``, ``.push_t``. Generated once per content of lcm_types/*.lcm."""
    global _types
    if _types is not None:
        return _types
    sources = [LCM_TYPES_DIR / f"{t}.lcm" for t in TYPE_NAMES]
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sources)).hexdigest()[:16]
    out = Path(os.environ.get("MODEMAP_LCM_PY_DIR", ROOT / "build" / "lcm_python")) / digest
    pkg = out / "modemap_lcm"
    if not all((pkg / f"{t}.py").exists() for t in TYPE_NAMES):
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix="lcmgen-", dir=out.parent))
        try:
            subprocess.run([_lcm_gen(), "--python", "--ppath", str(tmp)] + [str(p) for p in sources],
                           check=True, capture_output=True)
            pkg.mkdir(parents=True, exist_ok=True)
            for t in TYPE_NAMES:  # rename: atomic if concurrent processes race here
                os.replace(tmp / "modemap_lcm" / f"{t}.py", pkg / f"{t}.py")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    class _Types:
        pass

    ns = _Types()
    for t in TYPE_NAMES:
        spec = importlib.util.spec_from_file_location(f"modemap_lcmtypes_{digest}.{t}", pkg / f"{t}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        setattr(ns, t, getattr(mod, t))
    _types = ns
    return ns


def decode_strict(cls, data: bytes):
    """Decode ``data`` as ``cls``; None if the fingerprint, a length or the size is wrong."""
    try:
        buf = io.BytesIO(data)
        msg = cls.decode(buf)
    except (ValueError, struct.error, MemoryError, OverflowError):
        return None
    if buf.tell() != len(data):
        return None  # trailing bytes
    return msg


# A private network -----------------------------------------------------------------------------
_CLONE_NEWNET = 0x40000000


def _setns(fd: int):
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.setns(fd, _CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"setns failed: {os.strerror(err)}")


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], check=check, capture_output=True, text=True)


def _host_has_multicast_route() -> bool:
    try:
        out = _ip("route", "show", "table", "all", check=False).stdout
    except FileNotFoundError:
        return False
    return any(line.startswith(("224.0.0.0/4", "multicast 224.0.0.0/4")) or " 224.0.0.0/4 " in f" {line} "
               for line in out.splitlines())


_NO_NETWORK_HELP = (
    "LCM's udpm transport needs a multicast route, and this machine's loopback has none. Either "
    "run as root (the demo and the tests then make a private network namespace and change nothing "
    "else), or add the route yourself: `sudo ip link set lo multicast on; sudo ip route add "
    "224.0.0.0/4 dev lo`, or set MODEMAP_LCM_URL to a working LCM URL.")


@contextlib.contextmanager
def lcm_network(prefer_namespace: bool = True):
    """Yields an LCM URL that works for this thread and every process it starts.

    As root: a fresh network namespace (unique name, deleted afterwards) with loopback up and a
    multicast route; this thread enters it and returns to its own namespace on exit. Otherwise
    the host network, if it already routes multicast. $MODEMAP_LCM_URL overrides everything.
    @raises LcmUnavailable with the fix when none of these works.
    """
    if os.environ.get("MODEMAP_LCM_URL"):
        yield os.environ["MODEMAP_LCM_URL"]
        return
    if prefer_namespace and os.geteuid() == 0 and shutil.which("ip"):
        name = f"modemap-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        try:
            _ip("netns", "add", name)
        except (subprocess.CalledProcessError, FileNotFoundError) as e:
            err = getattr(e, "stderr", "") or str(e)
            if not _host_has_multicast_route():
                raise LcmUnavailable(f"cannot create a network namespace ({err.strip()}). "
                                     + _NO_NETWORK_HELP) from None
        else:
            own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
            try:
                for cmd in (["link", "set", "lo", "up"], ["link", "set", "lo", "multicast", "on"],
                            ["route", "add", "224.0.0.0/4", "dev", "lo"]):
                    _ip("netns", "exec", name, "ip", *cmd)
                target = os.open(f"/var/run/netns/{name}", os.O_RDONLY)
                try:
                    _setns(target)
                finally:
                    os.close(target)
                try:
                    yield DEFAULT_URL
                finally:
                    _setns(own)
            finally:
                os.close(own)
                _ip("netns", "del", name, check=False)
            return
    if _host_has_multicast_route():
        # Shared network: a port of our own keeps parallel runs apart.
        port = 20000 + uuid.uuid4().int % 20000
        yield f"udpm://239.255.76.67:{port}?ttl=0"
        return
    raise LcmUnavailable(_NO_NETWORK_HELP)


def new_lcm(url: str):
    try:
        import lcm
    except ImportError:
        raise LcmUnavailable("the Python module `lcm` is missing: pip install lcm "
                             "(tools/setup.sh does)") from None
    try:
        return lcm.LCM(url)
    except Exception as e:  # the binding raises a bare RuntimeError/IOError
        raise LcmUnavailable(f"LCM initialisation failed for {url}: {e}. " + _NO_NETWORK_HELP) from None


# Programs --------------------------------------------------------------------------------------
def find_program(name: str) -> str:
    """modemap-sim / modemap-controller: $MODEMAP_BIN_DIR, next to this Python (the venv), the
    build tree, then PATH."""
    cands = []
    if os.environ.get("MODEMAP_BIN_DIR"):
        cands.append(Path(os.environ["MODEMAP_BIN_DIR"]) / name)
    cands.append(Path(sys.executable).parent / name)
    cands += sorted((ROOT / "build").glob(f"*/cpp/programs/{name}"), key=lambda p: -p.stat().st_mtime)
    for c in cands:
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    found = shutil.which(name)
    if found:
        return found
    raise FileNotFoundError(f"{name} not found (looked in $MODEMAP_BIN_DIR, {Path(sys.executable).parent}, "
                            f"{ROOT / 'build'}/*/cpp/programs, PATH): run tools/setup.sh to build it")


class Program:
    """A child process with its stderr kept in a temporary file; stop() sends SIGTERM."""

    def __init__(self, name: str, args: list[str], stdout=subprocess.DEVNULL):
        self.name = name
        self._err = tempfile.TemporaryFile(mode="w+")
        self._out = tempfile.TemporaryFile(mode="w+") if stdout == subprocess.PIPE else None
        self.argv = [find_program(name)] + [str(a) for a in args]
        self.proc = subprocess.Popen(self.argv, stdout=self._out or stdout, stderr=self._err,
                                     start_new_session=True)

    def wait(self, timeout: float | None = None) -> int:
        return self.proc.wait(timeout)

    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 5.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    @property
    def stderr(self) -> str:
        self._err.seek(0)
        return self._err.read()

    @property
    def stdout(self) -> str:
        if self._out is None:
            return ""
        self._out.seek(0)
        return self._out.read()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


class Recorder:
    """Records every LCM channel into an LCM log file (lcm.EventLog) from a background thread, and
    keeps the events in memory. Subscribed as soon as it is constructed."""

    def __init__(self, url: str, path: str | os.PathLike | None = None, channels: str = ".*"):
        import lcm

        # A large socket buffer (capped by net.core.rmem_max): this Python thread may fall behind
        # the two compiled programs for a while on a loaded machine and must not lose messages.
        if url.startswith("udpm://") and "recv_buf_size" not in url:
            url += ("&" if "?" in url else "?") + f"recv_buf_size={RECORDER_RECV_BUF}"
        self.lc = new_lcm(url)
        self.events: list[tuple[int, str, bytes]] = []
        self._log = lcm.EventLog(str(path), "w", overwrite=True) if path else None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        sub = self.lc.subscribe(channels, self._on)
        sub.set_queue_capacity(1 << 20)  # LCM drops beyond 30 queued messages by default
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on(self, channel: str, data: bytes):
        t = time.time_ns() // 1000
        with self._lock:
            self.events.append((t, channel, data))
            if self._log is not None:
                self._log.write_event(t, channel, data)

    def _run(self):
        while not self._stop.is_set():
            self.lc.handle_timeout(50)

    def publish(self, channel: str, data: bytes):
        self.lc.publish(channel, data)

    def count(self, channel: str) -> int:
        with self._lock:
            return sum(1 for _, c, _ in self.events if c == channel)

    def wait_for(self, predicate, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                if predicate(self.events):
                    return True
            time.sleep(0.005)
        return False

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        # Let the last messages in flight arrive.
        while self.lc.handle_timeout(20) > 0:
            pass
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# The closed loop ----------------------------------------------------------------------------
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



# Logs ------------------------------------------------------------------------------------------
@dataclass
class LoopLog:
    """A closed-loop run decoded: messages per channel in arrival order, with their receive time
    (us), and the count of messages that did not decode (per channel)."""

    states: list = field(default_factory=list)
    commands: list = field(default_factory=list)
    statuses: list = field(default_factory=list)
    pushes: list = field(default_factory=list)
    times: dict = field(default_factory=lambda: {"state": [], "command": [], "status": [], "push": []})
    undecodable: dict = field(default_factory=dict)

    def answered_commands(self) -> dict:
        """state seq -> the first command answering it."""
        out = {}
        for c in self.commands:
            if c.state_seq >= 0 and c.state_seq not in out:
                out[c.state_seq] = c
        return out


def decode_events(events) -> LoopLog:
    t = lcm_types()
    kinds = {STATE_CHANNEL: ("state", t.state_t, "states"), COMMAND_CHANNEL: ("command", t.command_t, "commands"),
             STATUS_CHANNEL: ("status", t.controller_status_t, "statuses"), PUSH_CHANNEL: ("push", t.push_t, "pushes")}
    log = LoopLog()
    for stamp, channel, data in events:
        if channel not in kinds:
            continue
        key, cls, attr = kinds[channel]
        msg = decode_strict(cls, data)
        if msg is None:
            log.undecodable[channel] = log.undecodable.get(channel, 0) + 1
            continue
        getattr(log, attr).append(msg)
        log.times[key].append(stamp)
    return log


def read_log(path: str | os.PathLike) -> LoopLog:
    """Decode an LCM log file (lcm-logger's or ours)."""
    import lcm

    if not Path(path).is_file():
        raise FileNotFoundError(f"LCM log {path} does not exist")
    ev = lcm.EventLog(str(path), "r")
    try:
        events = [(e.timestamp, e.channel, e.data) for e in ev]
    finally:
        ev.close()
    return decode_events(events)


def trajectory(log: LoopLog):
    """The simulated trajectory of a log, one row per state published by the simulator:
    (steps, X (T x n), U (T x m, NaN where no command answered), modes (T,), pushed (T,),
    sources (T,), latencies_us (T,) of the answering step)."""
    states = [s for s in log.states if s.n == len(s.x)]
    # The simulator's own stream: keep the first state of each seq (injected ones are extra).
    seen, rows = set(), []
    for s in states:
        if s.seq not in seen:
            seen.add(s.seq)
            rows.append(s)
    rows.sort(key=lambda s: s.seq)
    answers = log.answered_commands()
    stat_by_seq = {}
    for st in log.statuses:
        stat_by_seq.setdefault(st.seq, st)
    n = rows[0].n if rows else 0
    m = next((c.m for c in log.commands), 1)
    X = np.array([s.x for s in rows]).reshape(len(rows), n)
    U = np.full((len(rows), m), np.nan)
    sources = np.full(len(rows), -1)
    lat = np.full(len(rows), np.nan)
    for i, s in enumerate(rows):
        c = answers.get(s.seq)
        if c is not None:
            U[i] = c.u
            sources[i] = c.source
            st = stat_by_seq.get(c.seq)
            if st is not None:
                lat[i] = st.step_latency_us
    steps = np.array([s.step for s in rows])
    # state_t.mode is the mode of the step *into* the state; shift to "mode used at step k".
    modes = np.array([s.mode for s in rows[1:]] + [-1]) if rows else np.array([])
    pushed = np.array([s.pushed for s in rows], dtype=bool)
    return steps, X, U, modes, pushed, sources, lat


def summarize(log: LoopLog, mode_names=None) -> dict:
    """Numbers of a run: steps, final state and its norm, mode switches, contacts (entries into a
    mode other than mode 1), pushes, fallbacks, and the controller's latency and misses."""
    steps, X, U, modes, pushed, sources, lat = trajectory(log)
    used = modes[modes >= 0]
    switches = int(np.count_nonzero(np.diff(used) != 0)) if used.size else 0
    contacts = int(np.count_nonzero((used[1:] != 0) & (used[:-1] == 0))) + int(used.size > 0 and used[0] != 0)
    fresh_lat = np.array([s.step_latency_us for s in log.statuses if s.state_fresh])
    last = log.statuses[-1] if log.statuses else None
    out = {
        "steps": int(steps[-1]) if steps.size else 0,
        "final_state": X[-1].tolist() if len(X) else [],
        "final_state_norm": float(np.linalg.norm(X[-1])) if len(X) else None,
        "mode_switches": switches,
        "contacts": contacts,
        "pushes_applied": int(pushed.sum()),
        "commands": len(log.commands),
        "answered_states": int(np.count_nonzero(sources >= 0)),
        "fallback_steps": int(np.count_nonzero(sources > 0)),
        "latency_p50_us": float(np.percentile(fresh_lat, 50)) if fresh_lat.size else None,
        "latency_p99_us": float(np.percentile(fresh_lat, 99)) if fresh_lat.size else None,
        "latency_max_us": float(fresh_lat.max()) if fresh_lat.size else None,
        "solve_time_p50_us": float(np.median([s.solve_time_us for s in log.statuses if s.state_fresh]))
        if fresh_lat.size else None,
        "deadline_misses": int(last.deadline_misses) if last else 0,
        "periods_skipped": int(last.periods_skipped) if last else 0,
        "outside_map": int(last.outside_map) if last else 0,
        "bad_messages": int(last.bad_messages) if last else 0,
        "undecodable_in_log": dict(log.undecodable),
    }
    if mode_names:
        out["mode_steps"] = {mode_names[i]: int(np.count_nonzero(used == i)) for i in range(len(mode_names))}
    return out


def plot_log(log: LoopLog, png: str | os.PathLike, title: str = "", period_s: float = 0.01,
             mode_names=None) -> str:
    """PNG of state, input and mode against time; pushes as dashed lines, fallback steps marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps, X, U, modes, pushed, sources, _ = trajectory(log)
    t = steps * period_s
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True, constrained_layout=True)
    for i in range(X.shape[1]):
        ax[0].plot(t, X[:, i], label=f"x{i + 1}")
    ax[0].set_ylabel("state")
    for i in range(U.shape[1]):
        ax[1].step(t, U[:, i], where="post", label=f"u{i + 1}")
    fb = sources > 0
    if fb.any():
        ax[1].plot(t[fb], U[fb, 0], "rx", label="fallback")
    ax[1].set_ylabel("input")
    ax[2].step(t, np.where(modes >= 0, modes + 1, np.nan), where="post", color="k")
    ax[2].set_ylabel("mode")
    nm = int(np.nanmax(np.r_[modes, 0])) + 1
    ax[2].set_yticks(range(1, nm + 1))
    if mode_names:
        ax[2].set_yticks(range(1, len(mode_names) + 1))
        ax[2].set_yticklabels([f"{i + 1} {n}" for i, n in enumerate(mode_names)])
    ax[2].set_xlabel("time [s]")
    for a in ax:
        for tp in t[pushed]:
            a.axvline(tp, color="tab:red", ls="--", lw=1)
        a.grid(alpha=0.3)
    ax[0].legend(loc="upper right")
    ax[1].legend(loc="upper right")
    if title:
        ax[0].set_title(title)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return str(png)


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


# Helpers for tests and tools -------------------------------------------------------------------
def encode_state(x, seq: int, utime: int | None = None, n: int | None = None) -> bytes:
    t = lcm_types()
    s = t.state_t()
    s.utime = time.time_ns() // 1000 if utime is None else utime
    s.seq, s.step = seq, seq
    s.x = list(x)
    s.n = len(s.x) if n is None else n
    s.mode, s.outside, s.pushed = -1, False, False
    return s.encode()


def encode_push(dx, seq: int = 0) -> bytes:
    t = lcm_types()
    p = t.push_t()
    p.utime, p.seq, p.dx = time.time_ns() // 1000, seq, list(dx)
    p.n = len(p.dx)
    return p.encode()
