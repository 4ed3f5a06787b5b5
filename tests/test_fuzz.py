"""The fuzz targets of tools/fuzz.py, each for a few seconds from the seed corpus (the crafted
files of tests/hostile_maps.py, the reference maps of both format versions and one message of
each LCM type; for the state input rule, random message sequences): no crash, no sanitizer
report, no disagreement between the readers, no broken invariant of the state input rule; the
map targets must load vertex-form maps (format version 2). Longer runs: .venv/bin/python tools/fuzz.py --seconds 600."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SECONDS = os.environ.get("MODEMAP_FUZZ_SECONDS", "4")


def _needs(target):
    if target in ("map", "lcm", "order") and not (shutil.which("clang++") or shutil.which("clang++-14")):
        pytest.skip("clang++ (libFuzzer) not installed: run tools/setup.sh")
    if target == "python":
        pytest.importorskip("atheris", reason="atheris not installed: run tools/setup.sh")
        pytest.importorskip("modemap.core", reason="the C++ extension modemap.core is not built")
    if target == "lcm" and not shutil.which("lcm-gen"):
        pytest.skip("lcm-gen not installed (liblcm-bin): LCM programs not built")


@pytest.mark.parametrize("target", ["map", "lcm", "python", "order"])
def test_fuzz_target_runs_clean(target):
    _needs(target)
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "fuzz.py"), target, "--seconds", SECONDS],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr[-4000:]
    line = [ln for ln in r.stdout.splitlines() if ln.startswith(target + " ")]
    assert line and line[0].split()[5] == "ok", r.stdout
    runs = int(line[0].split()[1])
    assert runs >= 100, r.stdout     # it really ran inputs, not only started
    cov = int(line[0].split()[4])
    assert cov > 10, r.stdout        # with coverage feedback (instrumented), not blind
    if target in ("map", "python"):  # format version 2 reached: vertex-form maps loaded
        reached = int(line[0].rsplit(":", 1)[1].strip(" )"))
        assert reached >= 1, r.stdout
