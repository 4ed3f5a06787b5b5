"""Progress of long commands on stderr, phase by phase, and the closing summary of their times.

On a terminal each phase gets a tqdm bar (with a total when the phase knows one); otherwise a
plain line is printed every ``interval`` seconds while a phase runs, and once when a phase that
lasted more than a second ends. A ticker thread keeps the display alive during phases that
report nothing themselves (loading a system, starting workers). ``Phases.times`` holds the
seconds of each phase; ``summary_line`` puts them beside the total wall time.
"""
from __future__ import annotations

import os
import sys
import threading
import time
from contextlib import contextmanager
from typing import Optional


def process_age_s() -> Optional[float]:
    """Seconds since this process started (Linux /proc), or None where unknown."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return max(0.0, uptime - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return None


class _Phase:
    def __init__(self, owner, name, total, unit):
        self.owner, self.name, self.total, self.unit = owner, name, total, unit
        self.n, self.postfix = 0, ""
        self.t0 = time.perf_counter()
        self.bar = None
        self.lock = threading.Lock()

    def update(self, n: Optional[int] = None, postfix: str = ""):
        """Report progress: ``n`` done of the total (absolute), and a short status text."""
        with self.lock:
            if n is not None:
                self.n = n
            if postfix:
                self.postfix = postfix
        if self.bar is not None:
            self.owner._refresh_bar(self)

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        if self.total:
            done = f"{self.n}/{self.total} {self.unit} ({100.0 * self.n / self.total:.0f} %)"
            rate = self.n / el if el > 0 else 0.0
            eta = f", ~{(self.total - self.n) / rate:.0f} s left" if 0 < rate and self.n < self.total else ""
        else:
            done, eta = (f"{self.n} {self.unit}" if self.unit else ""), ""
        post = f" [{self.postfix}]" if self.postfix else ""
        return f"{self.owner.prog}: {self.name}: {done}{' ' if done else ''}{el:.0f} s{eta}{post}"


class Phases:
    """Times and displays the phases of a command. ``enabled=False``: timing only, no output."""

    def __init__(self, prog: str = "modemap", enabled: bool = True, stream=None,
                 interval: float = 10.0, tty: Optional[bool] = None):
        self.prog, self.enabled, self.interval = prog, enabled, interval
        self.stream = stream if stream is not None else sys.stderr
        self.tty = (hasattr(self.stream, "isatty") and self.stream.isatty()) if tty is None else tty
        self.times: dict = {}
        self.t0 = time.perf_counter()
        self._current: Optional[_Phase] = None
        self._stop = threading.Event()
        self._thread = None

    @contextmanager
    def phase(self, name: str, total: Optional[int] = None, unit: str = ""):
        """Time a phase (nested phases are timed, but only the outer one is displayed)."""
        if self._current is not None:           # nested: time only
            t0 = time.perf_counter()
            dummy = _Phase(self, name, total, unit)
            try:
                yield dummy
            finally:
                self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0
            return
        ph = _Phase(self, name, total, unit)
        self._current = ph
        if self.enabled and self.tty:
            from tqdm import tqdm

            ph.bar = tqdm(total=total, desc=f"{self.prog}: {name}", unit=unit or "it",
                          file=self.stream, dynamic_ncols=True, leave=False, mininterval=0.5)
        if self.enabled:
            self._start_ticker()
        try:
            yield ph
        finally:
            self._stop_ticker()
            self._current = None
            el = time.perf_counter() - ph.t0
            self.times[name] = self.times.get(name, 0.0) + el
            if ph.bar is not None:
                ph.bar.close()
            if self.enabled and el >= 1.0:
                print(f"{ph.line()} -- done", file=self.stream, flush=True)

    def _refresh_bar(self, ph):
        with ph.lock:
            ph.bar.n = ph.n
            if ph.postfix:
                ph.bar.set_postfix_str(ph.postfix, refresh=False)
        ph.bar.refresh()

    def _start_ticker(self):
        self._stop.clear()

        def tick():
            last = time.perf_counter()
            while not self._stop.wait(0.5):
                ph = self._current
                if ph is None:
                    continue
                if ph.bar is not None:
                    try:
                        self._refresh_bar(ph)
                    except Exception:   # a closed bar at the end of a phase: nothing to show
                        pass
                elif time.perf_counter() - last >= self.interval:
                    print(ph.line(), file=self.stream, flush=True)
                    last = time.perf_counter()

        self._thread = threading.Thread(target=tick, name="modemap-progress", daemon=True)
        self._thread.start()

    def _stop_ticker(self):
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None

    def total_s(self) -> float:
        """Wall time of the command: since the process started where known, else since creation."""
        age = process_age_s()
        return age if age is not None else time.perf_counter() - self.t0

    def summary_line(self, total: Optional[float] = None) -> str:
        total = self.total_s() if total is None else total
        parts = ", ".join(f"{k} {v:.1f} s" for k, v in self.times.items() if v >= 0.05)
        other = total - sum(self.times.values())
        if other >= 0.05:
            parts += (", " if parts else "") + f"other {other:.1f} s"
        return f"{total:.1f} s wall ({parts})"
