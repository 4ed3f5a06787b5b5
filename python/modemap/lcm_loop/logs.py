"""Reading runs: ``read_log`` (an LCM log file), ``decode_events``, ``trajectory`` and
``summarize``.

Mode indices here are those of the wire: 0-based (``state_t.mode``, ``sequence``), -1 for none.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..simulation import Trajectory
from .bindings import (COMMAND_CHANNEL, ENVIRONMENT_CHANNEL, ENVIRONMENT_STATUS_CHANNEL,
                       MESSAGE_VERSIONS, PUSH_CHANNEL, STATE_CHANNEL, STATUS_CHANNEL, decode_strict, fingerprint, lcm_module, lcm_types,
                       message_version, unknown_message_report)


@dataclass
class LoopLog:
    """A closed-loop run decoded: messages per channel in arrival order, with their receive time
    (us), and the count of messages that did not decode (per channel). Of those, the ones whose
    fingerprint is no known version of the channel's type (docs/versioning.md) are also counted
    by (channel, fingerprint) in ``unknown_versions`` (fingerprint None: shorter than 8 bytes),
    with one report line each in ``reports``. Messages of a known older version of a type (none
    yet: every type is at version 1) are decoded with their own class into ``older_versions``,
    keyed by (channel, type name). A parametric map's run also has ``environments``
    (environment_t: the world's theta, from the simulator or a perception node) and
    ``environment_statuses`` (environment_status_t: the theta each controller step used, its source
    and age, and the environment counters)."""

    states: list = field(default_factory=list)
    commands: list = field(default_factory=list)
    statuses: list = field(default_factory=list)
    pushes: list = field(default_factory=list)
    environments: list = field(default_factory=list)
    environment_statuses: list = field(default_factory=list)
    times: dict = field(default_factory=lambda: {"state": [], "command": [], "status": [], "push": [],
                                                 "environment": [], "environment_status": []})
    undecodable: dict = field(default_factory=dict)
    unknown_versions: dict = field(default_factory=dict)
    reports: list = field(default_factory=list)
    older_versions: dict = field(default_factory=dict)

    def trajectory(self) -> Trajectory:
        """``trajectory(self)``: what the plots take."""
        return trajectory(self)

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
             STATUS_CHANNEL: ("status", t.controller_status_t, "statuses"), PUSH_CHANNEL: ("push", t.push_t, "pushes"),
             ENVIRONMENT_CHANNEL: ("environment", t.environment_t, "environments"),
             ENVIRONMENT_STATUS_CHANNEL: ("environment_status", t.environment_status_t,
                                          "environment_statuses")}
    log = LoopLog()
    current = {channel: versions[0][0] for channel, versions in MESSAGE_VERSIONS.items()}
    for stamp, channel, data in events:
        if channel not in kinds:
            continue
        key, cls, attr = kinds[channel]
        known = message_version(channel, data)
        if known is None:  # no version of this channel's type: reported, counted, skipped
            log.undecodable[channel] = log.undecodable.get(channel, 0) + 1
            k = (channel, fingerprint(data))
            if k not in log.unknown_versions:
                log.reports.append(unknown_message_report(channel, data))
            log.unknown_versions[k] = log.unknown_versions.get(k, 0) + 1
            continue
        if known[0] != current[channel]:  # a known older version: its own class
            older = decode_strict(getattr(t, known[0]), data)
            if older is None:
                log.undecodable[channel] = log.undecodable.get(channel, 0) + 1
            else:
                log.older_versions.setdefault((channel, known[0]), []).append((stamp, older))
            continue
        msg = decode_strict(cls, data)
        if msg is None:
            log.undecodable[channel] = log.undecodable.get(channel, 0) + 1
            continue
        getattr(log, attr).append(msg)
        log.times[key].append(stamp)
    return log


def read_log(path: str | os.PathLike) -> LoopLog:
    """Decode an LCM log file (lcm-logger's or ours)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"LCM log {path} does not exist")
    if not p.is_file():
        raise ValueError(f"LCM log {path} is not a regular file")
    ev = lcm_module().EventLog(str(path), "r")
    try:
        events = [(e.timestamp, e.channel, e.data) for e in ev]
    finally:
        ev.close()
    return decode_events(events)


def trajectory(log: LoopLog) -> Trajectory:
    """The simulated trajectory of a log, one row per state published by the simulator."""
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
    return Trajectory(steps, X, U, modes, pushed, sources, lat)


def _nearest_rank(values: np.ndarray, q: float):
    """The controller's percentile (modemap::LatencyWindow): nearest rank, None when empty."""
    return float(np.percentile(values, q, method="inverted_cdf")) if values.size else None


def summarize(log: LoopLog, mode_names=None) -> dict:
    """Numbers of a run: steps, final state and its norm, mode switches, contacts (entries into a
    mode other than mode 1), pushes, fallbacks, and the controller's latency and misses.

    What each count and percentile covers:
    ``fallback_steps``: the simulator's states answered by a fallback (source > 0);
    ``fallbacks``: the controller's count (its last status): commands after its first accepted
    state that are no QP solution, answers to refused states and idle periods included;
    ``no_state_defaults``: the safe defaults it sent before its first accepted state ("no state
    yet", statuses with have_state false; not fallbacks);
    ``latency_p50_us`` / ``latency_p99_us`` / ``latency_max_us``: the controller's step latency
    (state receipt to command published) of every accepted state of the log (fresh statuses),
    nearest rank as the controller's status -- which covers the last 4096 answered states,
    refused ones included, as of each status: the two agree on a run of accepted states only
    shorter than that;
    the simulator's end-to-end latency (state publish to command receipt) is in its own summary."""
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
        "fallbacks": int(last.fallbacks) if last else 0,
        "no_state_defaults": sum(1 for s in log.statuses if not s.have_state),
        "latency_p50_us": _nearest_rank(fresh_lat, 50),
        "latency_p99_us": _nearest_rank(fresh_lat, 99),
        "latency_max_us": float(fresh_lat.max()) if fresh_lat.size else None,
        "solve_time_p50_us": float(np.median([s.solve_time_us for s in log.statuses if s.state_fresh]))
        if fresh_lat.size else None,
        "deadline_misses": int(last.deadline_misses) if last else 0,
        "periods_skipped": int(last.periods_skipped) if last else 0,
        "outside_map": int(last.outside_map) if last else 0,
        "bad_messages": int(last.bad_messages) if last else 0,
        "undecodable_in_log": dict(log.undecodable),
        "unknown_versions_in_log": [f"{r} x {n}" for r, n in
                                    zip(log.reports, log.unknown_versions.values())],
    }
    if mode_names:
        out["mode_steps"] = {mode_names[i]: int(np.count_nonzero(used == i)) for i in range(len(mode_names))}
    return out
