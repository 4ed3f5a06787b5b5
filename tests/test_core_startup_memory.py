"""Start-up and memory of the C++ controller (issue 26): the load's work is linear in the
vertices of a region (counted: QP solves and dual cuts, not wall time), the reported memory
(statistics()["workspace_bytes"]) covers what the load allocates, the budget bounds the QPs
prepared beyond the stored sequences', and an allocation failure at load is an exception with a
message, never a crash."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
core = pytest.importorskip("modemap.core", reason="the C++ extension modemap.core is not built")
HUMANOID = ROOT / "maps" / "humanoid.modemap"
PENDULUM = ROOT / "maps" / "pendulum.modemap"
MAX_CUTS_PER_REGION = 1024  # kMaxDualCutsPerRegion


def _vertex_map(tmp_path, src, vertices):
    import vertex_map

    out = tmp_path / f"v{vertices}.modemap"
    assert vertex_map.main([str(src), "-o", str(out), "--vertices", str(vertices)]) == 0
    return core.load_map(str(out))


def test_load_work_is_linear_in_the_vertices(tmp_path):
    """One region of V vertices: at most V + 1024 QP solves at load in the interval order (the
    vertex costs and the dual-cut anchors), at most 1024 in the cost order, at most 1024 cuts; and
    the same cuts (so the same bounds) whatever V's growth did to the order (before: a
    nearest-neighbour chain, O(V^2), and a cut per vertex)."""
    from modemap.controller import cut_vertices

    M = MAX_CUTS_PER_REGION
    for V in (200, 1000, 5000):
        m = _vertex_map(tmp_path, PENDULUM, V)
        for order, most in (("interval", V + MAX_CUTS_PER_REGION), ("cost", MAX_CUTS_PER_REGION)):
            st = core.Controller(m, candidate_order=order).statistics()
            assert 0 < st["load_qp_solves"] <= most, (V, order, st["load_qp_solves"])
            assert st["load_dual_cuts"] <= MAX_CUTS_PER_REGION
        st = core.Controller(m, candidate_order="map").statistics()
        assert st["load_qp_solves"] == 0 and st["load_dual_cuts"] == 0
        assert cut_vertices(V) == (list(range(V)) if V <= M else [i * V // M for i in range(M)])
    assert cut_vertices(5) == [0, 1, 2, 3, 4]


_RSS_CHILD = r"""
import json, sys
import modemap.core as core
def rss():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) * 1024
m = core.load_map(sys.argv[1])
kw = json.loads(sys.argv[2])
before = rss()
c = core.Controller(m, **kw)
after = rss()
st = c.statistics()
print(json.dumps(dict(rss=after - before, estimate=st["workspace_bytes"],
                      prepared=st["prepared_qps"], distinct=st["distinct_sequences"],
                      left=st["shifts_not_prepared"])))
"""


def _rss(path, **kw):
    out = subprocess.run([sys.executable, "-c", _RSS_CHILD, str(path), json.dumps(kw)],
                         capture_output=True, text=True, timeout=600, check=True)
    return json.loads(out.stdout)


@pytest.mark.skipif(not HUMANOID.exists(), reason="maps/humanoid.modemap is not present")
def test_humanoid_memory_is_bounded_and_counted():
    """The humanoid controller (default settings: the DAQP backend, shifts prepared within the
    budget) grows the process by less than 150 MB (577 MB before issue 26), and the reported
    workspace_bytes is within 25 % of that growth (everything the load keeps is counted)."""
    r = _rss(HUMANOID)
    assert r["prepared"] >= r["distinct"] == 360
    assert r["rss"] < 150e6, r
    assert 0.8 < r["estimate"] / r["rss"] < 1.25, r
    r = _rss(HUMANOID, prepare_shifts=False)
    assert r["prepared"] == 360
    assert 0.8 < r["estimate"] / r["rss"] < 1.25, r


@pytest.mark.skipif(not HUMANOID.exists(), reason="maps/humanoid.modemap is not present")
def test_the_budget_bounds_what_is_prepared():
    """Every stored sequence's QP is prepared whatever the budget; the shifts only while the
    reported bytes (measured, not estimated) stay within it."""
    m = core.load_map(str(HUMANOID))
    base = core.Controller(m, prepare_shifts=False).statistics()["workspace_bytes"]
    for extra_mb in (0.5, 10.0, 40.0):
        budget = base / 1e6 + extra_mb
        st = core.Controller(m, workspace_memory_mb=budget).statistics()
        assert st["prepared_qps"] >= st["distinct_sequences"] == 360
        assert st["workspace_bytes"] <= budget * 1e6, (extra_mb, st["workspace_bytes"])
        assert st["shifts_not_prepared"] > 0
    st = core.Controller(m, workspace_memory_mb=1.0).statistics()  # below the stored QPs' need
    assert st["prepared_qps"] == st["distinct_sequences"] == 360
    assert st["shifts_not_prepared"] > 0


_RLIMIT_CHILD = r"""
import resource, sys
import modemap.core as core
def vm():
    for line in open("/proc/self/status"):
        if line.startswith("VmSize"):
            return int(line.split()[1]) * 1024
m = core.load_map(sys.argv[1])
core.Controller(m, prepare_shifts=False)  # warm: the code and the allocator's arenas mapped
hard = resource.getrlimit(resource.RLIMIT_AS)[1]
failures = []
for extra_mb in (2, 8, 24, 48, 72):
    resource.setrlimit(resource.RLIMIT_AS, (vm() + int(extra_mb * 1e6), hard))
    try:
        core.Controller(m, prepare_shifts=True, workspace_memory_mb=1024.0)
        print("built", extra_mb)
    except (MemoryError, RuntimeError) as e:
        failures.append(type(e).__name__ + ": " + str(e))
    resource.setrlimit(resource.RLIMIT_AS, (hard, hard))
for f in failures:
    print("failed", f)
"""


@pytest.mark.skipif(not HUMANOID.exists(), reason="maps/humanoid.modemap is not present")
def test_allocation_failure_at_load_is_an_exception_with_a_message():
    """Under RLIMIT_AS too small for the controller of a map (the humanoid's, ~200 MB with its
    shifts), at several limits (failing at different points of the load): a MemoryError naming
    what failed each time, and the process exits normally (before: a segfault in DAQP's setup,
    an unchecked malloc)."""
    out = subprocess.run([sys.executable, "-c", _RLIMIT_CHILD, str(HUMANOID)],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    failed = [line for line in out.stdout.splitlines() if line.startswith("failed")]
    assert len(failed) >= 3, out.stdout
    for line in failed:
        assert "MemoryError: out of memory" in line, line
