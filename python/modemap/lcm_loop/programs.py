"""modemap-sim and modemap-controller as child processes (``Program``), found by
``find_program``."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path


def find_program(name: str) -> str:
    """modemap-sim / modemap-controller: $MODEMAP_BIN_DIR, next to this Python (the venv), the
    environment's scripts directory (where the wheel installs them), then PATH."""
    cands = []
    if os.environ.get("MODEMAP_BIN_DIR"):
        cands.append(Path(os.environ["MODEMAP_BIN_DIR"]) / name)
    cands.append(Path(sys.executable).parent / name)
    cands.append(Path(sysconfig.get_path("scripts")) / name)
    for c in cands:
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    found = shutil.which(name)
    if found:
        return found
    raise FileNotFoundError(f"{name} not found (looked in $MODEMAP_BIN_DIR, "
                            f"{', '.join(sorted({str(c.parent) for c in cands}))}, PATH): it is built "
                            "with the package when LCM (liblcm-dev, liblcm-bin) is installed; "
                            "reinstall modemap, or run tools/setup.sh in a checkout")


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
