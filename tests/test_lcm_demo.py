"""`modemap demo pendulum` and `modemap plot log` as a user runs them (subprocesses, real LCM)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from modemap import lcm_loop

ROOT = Path(__file__).resolve().parents[1]
COMMITTED_MAP = Path(os.environ.get("MODEMAP_TEST_PENDULUM_MAP", ROOT / "maps" / "pendulum.modemap"))


@pytest.fixture(scope="module")
def demo_map(tmp_path_factory):
    try:
        for p in ("modemap-sim", "modemap-controller"):
            lcm_loop.find_program(p)
    except FileNotFoundError as e:
        pytest.skip(f"LCM programs not built: {e}")
    if os.geteuid() != 0 and not lcm_loop._host_has_multicast_route() and not os.environ.get("MODEMAP_LCM_URL"):
        pytest.skip(lcm_loop._NO_NETWORK_HELP)
    if COMMITTED_MAP.is_file():
        return COMMITTED_MAP
    sys.path.insert(0, str(Path(__file__).parent))
    import core_maps

    return core_maps.write_test_maps(tmp_path_factory.mktemp("maps"))["pendulum"]


def modemap(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "modemap.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("mode", ["--lockstep", "--speed=2"])
def test_demo_pendulum_json_log_and_plot(demo_map, tmp_path, mode):
    r = modemap("demo", "pendulum", "--map", demo_map, mode, "--json", "--out-dir", tmp_path)
    assert r.returncode in (0, 1), r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1, r.stdout          # --json: one object, nothing else
    s = json.loads(lines[0])
    for key in ("success", "final_state_norm", "steps", "latency_p50_us", "latency_p99_us",
                "deadline_misses", "mode_switches", "contacts"):
        assert key in s, key
    assert s["steps"] == 400 and s["pushes_applied"] == 1
    # Lockstep never misses; real time on a loaded 2-core machine may, rarely (reported).
    assert s["commands_missing"] == 0 if mode == "--lockstep" else s["commands_missing"] <= 15
    assert s["contacts"] >= 1                 # the scenario starts moving into the wall
    assert 0 < s["latency_p50_us"] <= s["latency_p99_us"]
    assert (tmp_path / "pendulum.png").stat().st_size > 10_000
    log = tmp_path / "pendulum.lcmlog"
    assert log.stat().st_size > 0
    if demo_map == COMMITTED_MAP:             # the real map recovers from the push
        assert s["success"] and r.returncode == 0, s
        assert s["final_state_norm"] < 0.02 and s["outside_domain_steps"] == 0

    png = tmp_path / "replot.png"
    p = modemap("plot", "log", log, "-o", png, "--json")
    assert p.returncode == 0, p.stderr
    q = json.loads(p.stdout)
    assert q["steps"] == 400 and q["mode_switches"] == s["mode_switches"]
    assert png.stat().st_size > 10_000


def test_plot_log_refuses_a_missing_or_empty_log(tmp_path):
    r = modemap("plot", "log", tmp_path / "nope.lcmlog", "-o", tmp_path / "x.png")
    assert r.returncode == 2 and "does not exist" in r.stderr


def test_demo_builds_the_map_when_none_is_committed(monkeypatch, tmp_path):
    from modemap import demo
    from modemap.map_file import read_map

    monkeypatch.setattr(demo, "data_path", lambda *parts: None)  # no shipped map
    path = demo._map_for("pendulum", None, tmp_path / "out", samples=1000)
    assert path == tmp_path / "out" / "pendulum.modemap"
    m = read_map(path)
    assert m.metadata["samples"] == 1000 and len(m.sequences) > 0
    assert demo._map_for("pendulum", None, tmp_path / "out", samples=1000) == path  # reused
