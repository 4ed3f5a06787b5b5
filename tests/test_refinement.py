"""Optimality-aware refinement (modemap refine): it lowers the measured loss of optimality on a
seeded pendulum set and keeps the map sound (every region inside its sequence's feasible set)."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from modemap.condensing import condense
from modemap.evaluation import feasible_states, loss_table
from modemap.map_file import read_map
from modemap.qp import solve_condensed

ROOT = Path(__file__).resolve().parents[1]
from modemap.refinement import refine

PENDULUM_MAP = Path(__file__).resolve().parents[1] / "maps" / "pendulum.modemap"
#: an unrefined build (1500 samples; tests/test_map_equality.py has its command); the shipped
#: pendulum map is refined already (maps/README.md)
UNREFINED_MAP = Path(__file__).resolve().parent / "data" / "pendulum_reference_halfspaces.modemap"


@pytest.fixture(scope="module")
def refined():
    mmap = read_map(UNREFINED_MAP)
    out, stats = refine(mmap, 4000, threshold=0.01, seed=1)
    return mmap, out, stats


def _sound(mmap, rng, per_region=30):
    """Every vertex, and random points of every region, are feasible for its sequence's QP."""
    lo, hi = mmap.problem.sample_box
    for s in mmap.sequences:
        qp = condense(mmap.problem, s.z)
        for v in s.vertices:
            assert solve_condensed(qp, v).solved, (s.z, v)
        X = rng.uniform(lo, hi, size=(20000, mmap.problem.n))
        inside = X[np.all(X @ s.region.A.T <= s.region.b, axis=1)][:per_region]
        for x in inside:
            assert solve_condensed(qp, x).solved, (s.z, x)


def test_refinement_lowers_the_loss_on_a_seeded_pendulum_set(refined):
    mmap, out, stats = refined
    assert stats.refined >= 1 and stats.feasible > 2000
    X, exact, _ = feasible_states(mmap.problem, 400, seed=1001)
    before, after = loss_table(mmap, X, exact), loss_table(out, X, exact)
    assert after["not_covered"] <= before["not_covered"]
    # with every QP the map was far from optimal at some states; after refinement it is not
    assert before["loss_max_pct"]["all"] > 50
    assert after["loss_max_pct"]["all"] < 1e-6
    assert after["loss_mean_pct"]["all"] < before["loss_mean_pct"]["all"]
    # and the 1-QP loss falls too
    assert after["loss_mean_pct"]["1"] < before["loss_mean_pct"]["1"]
    assert out.metadata["refinement"]["refined"] == stats.refined


def test_the_shipped_pendulum_map_is_refined_and_near_optimal_on_unseen_states():
    """maps/pendulum.modemap is the refined map of maps/README.md: at 1000 seeded feasible states
    from a seed neither the build (0), the refinement (1) nor its test states (1001) used, its
    loss with all QPs is below 0.1 % on average, and every state is covered."""
    mmap = read_map(PENDULUM_MAP)
    assert mmap.metadata["refinement"]["threshold"] == 0.01
    X, exact, _ = feasible_states(mmap.problem, 1000, seed=20261218)
    t = loss_table(mmap, X, exact)
    assert t["not_covered"] == 0
    assert t["loss_mean_pct"]["all"] < 0.1 and t["loss_mean_pct"]["1"] < 0.1
    assert t["loss_max_pct"]["all"] < 10


def test_refined_map_stays_sound(refined):
    _, out, _ = refined
    _sound(out, np.random.default_rng(4))


def test_threshold_above_every_loss_changes_nothing():
    mmap = read_map(PENDULUM_MAP)
    out, stats = refine(mmap, 300, threshold=1e9, seed=2)
    assert stats.refined == stats.uncovered     # only uncovered samples are acted on
    assert [s.z for s in out.sequences][:len(mmap.sequences)] == [s.z for s in mmap.sequences]


def test_refine_cli(tmp_path):
    exe = [sys.executable, "-m", "modemap.cli", "refine", str(PENDULUM_MAP)]
    out = tmp_path / "ref.modemap"
    r = subprocess.run(exe + ["-o", str(out), "--samples", "300", "--test-states", "50", "--json"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    assert obj["sequences_after"] >= obj["sequences_before"] == 17
    assert read_map(out).problem.n == 2
    for bad, why in ((["-o", str(PENDULUM_MAP)], "input map"), (["-o", "/dev/null"], "refusing"),
                     (["-o", str(out), "--samples", "0"], "--samples"),
                     (["-o", str(out), "--threshold", "nan"], "--threshold")):
        r = subprocess.run(exe + bad, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and why in r.stderr, (bad, r.stderr)


def test_loss_table_takes_the_candidate_order():
    """loss_table(order=...) runs the C++ controller in that order: 'map' and 'cost' give the
    same all-QP loss (the same candidates) and each reports its order."""
    mmap = read_map(ROOT / "maps" / "pendulum.modemap")
    X, exact, _ = feasible_states(mmap.problem, 40, seed=5)
    by_map, by_cost = loss_table(mmap, X, exact, order="map"), loss_table(mmap, X, exact, order="cost")
    assert by_map["order"] == "map" and by_cost["order"] == "cost"
    assert by_map["states"] == by_cost["states"] == 40
    assert by_map["loss_mean_pct"]["all"] == pytest.approx(by_cost["loss_mean_pct"]["all"], abs=1e-9)
