"""tools/soak.py in a short run (the 30-minute table is in docs/benchmarks.md): under garbage,
forged times and seqs, simulator kills and a stopped controller, no bad command is applied, every
fault is counted, the controller stays up and its memory does not grow."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from modemap import lcm_loop

ROOT = Path(__file__).resolve().parents[1]


def test_short_soak_applies_no_bad_command():
    try:
        lcm_loop.find_program("modemap-controller")
        lcm_loop.find_program("modemap-sim")
    except FileNotFoundError as e:
        pytest.skip(f"LCM programs not built: {e}")
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "soak.py"), "--seconds", "24",
                        "--fault-every", "0.4", "--kill-every", "7", "--stop-every", "5", "--json"],
                       capture_output=True, text=True, timeout=300)
    if "LcmUnavailable" in r.stderr or "network namespace" in r.stderr:
        pytest.skip("no network namespace or multicast route: " + r.stderr[-300:])
    assert r.stdout.strip(), r.stderr[-3000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["ok"] and r.returncode == 0, res
    c = res["controller"]
    assert res["bad_commands_applied"] == 0
    assert res["controller_alive_at_end"] and res["controller_rc"] == 0
    assert res["sim_segments"] >= 3 and res["sim_kills"] >= 2 and res["controller_sigstops"] >= 3
    assert res["commands_applied"] > 1000 and res["qp_commands_applied"] > 0.8 * res["commands_applied"]
    f = res["faults"]
    # every forged future state was refused as such (none arrived while the controller was
    # stopped for longer than the staleness bound: at most one per SIGSTOP may be stale instead)
    assert f["future_utime"] - res["controller_sigstops"] <= c["future"] <= f["future_utime"]
    assert c["bad_messages"] >= 10 * f["garbage"] // 2 and c["nonfinite"] >= f["nan"] - res["controller_sigstops"]
    # each simulator restart and each forged INT64_MAX seq (there and back) is a counted restart
    assert c["restarts"] >= res["sim_segments"] - 1
    assert res["rss_growth_kb"] < 2048, res
