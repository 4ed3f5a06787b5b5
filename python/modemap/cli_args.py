"""The command line's argument types, checks and output (modemap.cli and its command modules):
``UsageError`` (exit code 2), the bounds of what a command accepts, vectors and seconds parsed
with messages that name the option, output paths refused before any work, and ``emit`` (--json).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import stat
from pathlib import Path

import numpy as np


class UsageError(Exception):
    """Bad input on the command line: printed as 'modemap: error: ...' with exit code 2."""


# Bounds of what a command keeps in memory or works on (docs/reliability.md).
MAX_SIMULATE_STEPS = 100_000     # simulate keeps every state, input and step record
MAX_SAMPLES = 1_000_000_000      # build: far above any useful map, refuses typos like 1e20
MAX_TIME_LIMIT = 1e7             # seconds
MAX_X0_FILE_BYTES = 16 << 20     # --x0-file of query and refine
MAX_X0_STATES = 100_000          # states in one --x0-file (query answers each, refine solves each)
#: A number as a user writes one: no '_' separators (float() takes "1_0" as 10), no hex, no words.
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


def parse_vector(text: str, n: int | None = None, what: str = "--x0") -> np.ndarray:
    if not isinstance(text, str):   # argparse gives a list for "--x0=--"
        raise UsageError(f"{what} needs comma-separated numbers, e.g. {what}=0.1,-0.2")
    tokens = [t for t in text.replace(" ", "").replace("\t", "").split(",") if t != ""]
    bad = [t for t in tokens if not _NUMBER.fullmatch(t)]
    if bad:
        if any(t.lower().lstrip("+-") in ("nan", "inf", "infinity") for t in bad):
            raise UsageError(f"{what} contains NaN or Inf: {text!r}")
        raise UsageError(f"{what} must be comma-separated numbers, got {bad[0]!r} in {text!r}")
    v = np.array([float(t) for t in tokens])
    if not np.all(np.isfinite(v)):
        raise UsageError(f"{what} has a number beyond the floating-point range: {text!r}")
    if n is not None and v.size != n:
        raise UsageError(f"{what} has {v.size} entries, the system has state dimension {n}")
    return v


def problem_state(prob, x_text, theta_text=None, option: str = "--x0") -> np.ndarray:
    """The problem's state from --x0 (and --theta): x itself for a fixed system; (x, theta) for a
    parametric one (docs/parametric.md), theta from --theta or, without it, the nominal value.
    UsageError naming the option for a wrong size, a theta outside Theta, or --theta given to a
    system without parameters."""
    par = getattr(prob, "parameters", None)
    if par is None:
        if theta_text is not None:
            raise UsageError(f"--theta given, but system {prob.name!r} has no parameters")
        return parse_vector(x_text, prob.n, option)
    x = parse_vector(x_text, None, option)
    if x.size != par.n_x:
        raise UsageError(f"{option} has {x.size} entries, system {prob.name!r} has {par.n_x} states "
                         f"(and the parameters {', '.join(par.names)}, given by --theta)")
    theta = None if theta_text is None else parse_vector(theta_text, None, "--theta")
    try:
        return np.concatenate([x, par.check(theta, what="--theta")])
    except ValueError as e:
        raise UsageError(str(e)) from None


def add_theta_option(s):
    """--theta of the commands that take a state (one definition)."""
    s.add_argument("--theta", help="environment parameters of a parametric system, comma "
                                   "separated (default: the system's nominal value; "
                                   "docs/parametric.md)")


def read_states_file(path, n: int | None, option: str = "--x0-file") -> list:
    """The states of a text file, one comma-separated state per line ('#' comments, blank lines
    skipped), each checked by parse_vector (``n``: the state dimension, None: any). Refuses what is
    not a regular file (a FIFO would block, /dev/zero never end), more than MAX_X0_FILE_BYTES or
    MAX_X0_STATES, and text that is not UTF-8, naming the file and the line or byte."""
    path = Path(path)
    if not path.exists():
        raise UsageError(f"{option} {path} does not exist")
    if not path.is_file():
        raise UsageError(f"{option} {path} is not a regular file")
    size = path.stat().st_size
    if size > MAX_X0_FILE_BYTES:
        raise UsageError(f"{option} {path} has {size} bytes, more than {MAX_X0_FILE_BYTES}")
    data = path.read_bytes()[:MAX_X0_FILE_BYTES + 1]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise UsageError(f"{option} {path} is not UTF-8 text (byte {e.start}, line {line})") from None
    states = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if len(states) == MAX_X0_STATES:
            raise UsageError(f"{option} {path} has more than {MAX_X0_STATES} states")
        states.append(parse_vector(line, n, what=f"{path} line {lineno}"))
    return states


def positive_seconds(text: str) -> float:
    """argparse type of --time-limit: a finite number of seconds > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds, got {text!r}") from None
    if not (math.isfinite(v) and 0 < v <= MAX_TIME_LIMIT):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds in (0, "
                                         f"{MAX_TIME_LIMIT:g}], got {text!r}")
    return v


def seconds_or_none(text: str) -> float:
    """argparse type of build --time-limit: "none" (no limit, returned as 0.0) or a positive
    finite number of seconds."""
    if text.strip().lower() == "none":
        return 0.0
    return positive_seconds(text)


def check_output_path(path, what: str = "output") -> None:
    """Refuse, before any work, an output path that exists and is not a regular file (a device,
    FIFO, socket or directory): writing it (temporary file + rename) would replace it."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    except OSError as e:
        raise UsageError(f"cannot use {path} as the {what}: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a directory" if stat.S_ISDIR(st.st_mode) else
                "a character device" if stat.S_ISCHR(st.st_mode) else
                "a block device" if stat.S_ISBLK(st.st_mode) else
                "a FIFO" if stat.S_ISFIFO(st.st_mode) else
                "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise UsageError(f"{what} {path} exists and is {kind}; refusing to replace it "
                         f"(give the path of a regular file)")


def emit(args, obj, text: str):
    """Print ``obj`` as JSON with --json, else the human-readable ``text``."""
    if getattr(args, "json", False):
        print(json.dumps(obj, default=_to_json))
    else:
        print(text)


def _to_json(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o).__name__)


_HELD_LOCKS = []   # the lock files this process holds (open until it exits)


def lock_output(path) -> Path:
    """Take the exclusive lock of output ``path`` for the rest of this process, or refuse: two
    builds (or refinements) into one file would each overwrite the other's checkpoints, the last
    writer winning silently. The lock is an flock on ".NAME.lock" beside the file (the map itself
    is replaced atomically, so its own inode cannot carry a lock); release_output_locks() drops
    it, and the kernel when the process ends, however it ends. Returns the lock file's path."""
    import fcntl

    out = Path(path)
    lock = out.resolve().parent / f".{out.name}.lock"
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as e:
        raise UsageError(f"cannot lock {path}: {lock}: {e.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise UsageError(f"another modemap process is writing {path} (it holds {lock}); wait for "
                         f"it or write to another file") from None
    _HELD_LOCKS.append(fd)
    return lock


def release_output_locks():
    """Drop the output locks this process took (cli.main, when its command ends)."""
    while _HELD_LOCKS:
        os.close(_HELD_LOCKS.pop())


def check_map_output(path) -> Path:
    """A map file path we may write (atomically, by write_map): refused up front when it names
    something that is not a regular file (a device, FIFO, socket or folder) or cannot be
    written."""
    out = Path(path)
    parent = out.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"cannot create the folder of {path}: {e.strerror}") from None
    check_output_path(path, "map file")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"cannot write the map file {path}: its folder is not writable")
    return out
