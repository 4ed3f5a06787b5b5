"""``Recorder``: every LCM channel into an LCM log file (lcm.EventLog) and into memory."""
from __future__ import annotations

import os
import threading
import time

from .bindings import lcm_module
from .network import new_lcm

RECORDER_RECV_BUF = 8 << 20  # bytes


class Recorder:
    """Records every LCM channel into an LCM log file (lcm.EventLog) from a background thread, and
    keeps the events in memory. Subscribed as soon as it is constructed."""

    def __init__(self, url: str, path: str | os.PathLike | None = None, channels: str = ".*"):
        lcm = lcm_module()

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
