"""The units the builder is made of (modemap.oracles, feasibility, build_record, build_signals)
and PwaSystem.domain_boxes, each on its own: small, seeded, fast."""
from __future__ import annotations

import signal

import numpy as np
import pytest

from modemap.build_record import LABELS, BuildRecord, BuildStats, strip_times
from modemap.build_signals import BuildInterrupted, SignalGuard, signals_deferred
from modemap.coverage import MapBuilder
from modemap.feasibility import DomainSampler, FeasibilityFilter, TimedLp, domain_states
from modemap.oracles import (EnumerationOracle, FunctionOracle, MiqpOracle, Oracle, OracleResult,
                             check_oracle, make_oracle)
from modemap.systems import pendulum


@pytest.fixture(scope="module")
def prob():
    return pendulum.problem()


def test_domain_boxes_are_the_domains_bounding_boxes_computed_once(prob):
    sys_ = prob.system
    boxes = sys_.domain_boxes()
    assert len(boxes) == sys_.n_modes == 2
    for (lo, hi), md in zip(boxes, sys_.modes):
        blo, bhi = md.domain.bounding_box()
        assert np.allclose(lo, blo) and np.allclose(hi, bhi)
        assert lo.shape == (sys_.n + sys_.m,) and np.all(lo < hi)
    # cached: the very same arrays again, no LPs
    assert all(a[0] is b[0] for a, b in zip(boxes, sys_.domain_boxes()))
    lo, hi = sys_.state_domain_box()
    assert np.allclose(lo, np.min([b[0][:2] for b in boxes], axis=0))
    assert np.allclose(hi, np.max([b[1][:2] for b in boxes], axis=0))


def test_timed_lp_counts_every_lp_and_its_status():
    lp = TimedLp()
    ok = lp.solve(np.zeros(1), np.array([[1.0], [-1.0]]), np.array([1.0, 0.0]))
    bad = lp.solve(np.zeros(1), np.array([[1.0], [-1.0]]), np.array([-1.0, 0.0]))  # u <= -1, u >= 0
    assert (ok.status, bad.status) == (0, 2)
    assert lp.count == 2 and lp.time_s > 0.0


def test_filter_and_sampler_share_the_lp_count(prob):
    filt = FeasibilityFilter(prob, np.random.default_rng(0), outer_bound=False)
    assert filt.lp_count == 0 and filt.outer_A.shape == (0, 2)
    assert filt.admitted(np.zeros(2)) and filt.relaxation_feasible(np.zeros(2))
    assert filt.lp_count == 2            # one domain LP (mode 1 admits the origin), one relaxation
    far = np.array([10.0, 0.0])          # outside every domain of the pendulum (|q| is bounded)
    assert not filt.admitted(far)
    assert filt.lp_count == 2 + prob.system.n_modes
    sampler = DomainSampler(prob, np.random.default_rng(3))
    before = sampler.lp_count
    ok, lps, secs = sampler.admitted(np.array([[0.0, 0.0], [10.0, 0.0]]))
    assert ok.tolist() == [True, False]
    assert int(lps.sum()) == sampler.lp_count - before       # per-row LPs add up to the count
    X = domain_states(prob, 50, np.random.default_rng(1))
    assert X.shape == (50, 2) and np.all(sampler.admitted(X)[0])


def test_oracles_implement_the_protocol_and_a_function_is_wrapped(prob):
    miqp = MiqpOracle(prob)
    assert isinstance(miqp, Oracle) and miqp.uses_incumbents and not miqp.outer_bound_pays
    assert miqp.worker_spec() == {"kind": "miqp", "formulation": miqp.formulation,
                                  "solver": miqp.solver, "time_limit": None}
    # the worker's oracle from the spec has the same settings
    assert make_oracle(prob, **miqp.worker_spec()).describe() == miqp.describe()

    def fn(x):
        return OracleResult("infeasible", None, np.inf, 0.0)

    with pytest.raises(TypeError, match="FunctionOracle"):
        check_oracle(fn)
    wrapped = FunctionOracle(fn, cheap=True, description={"oracle": "test"})
    assert check_oracle(wrapped) is wrapped
    assert wrapped(np.zeros(2), incumbents=[(0, 0)]).status == "infeasible"
    assert wrapped.describe() == {"oracle": "test"} and wrapped.worker_spec() is None
    with pytest.raises(ValueError, match="need the MIQP oracle"):
        MapBuilder(prob, oracle=wrapped).run(10, workers=2)


def test_enumeration_oracle_agrees_with_its_feasible_sequences(prob):
    enum = EnumerationOracle(prob)
    assert enum.n_sequences == 2 ** prob.N and 0 < len(enum.qps) <= enum.n_sequences
    assert enum.worker_spec() is None and not enum.uses_incumbents
    r = enum(np.array([0.05, 0.0]))
    assert r.status == "optimal" and r.z == (0,) * prob.N   # near the origin: mode 1 throughout
    assert [enum.qps[k].z for k in enum.feasible_sequences(np.array([0.05, 0.0]))].count(r.z) == 1


def test_build_stats_count_each_label_into_its_field():
    st = BuildStats()
    for label in LABELS:
        st.count(label)
    st.count("oracle_error")
    d = st.to_json()
    assert d["oracle_errors"] == 2 and d["covered"] == d["degenerate"] == d["grown"] == 1
    assert sum(d[k] for k in ("covered", "outside_domains", "relaxation_infeasible", "infeasible",
                              "oracle_errors", "grown", "grow_incomplete", "degenerate")) == 9
    with pytest.raises(ValueError, match="unknown sample outcome 'oracle_errors'"):
        st.count("oracle_errors")
    assert BuildStats.from_json({**d, "not_a_field": 3}) == st


def test_build_record_round_trips_and_reads_old_records():
    rec = BuildRecord(samples_done=7, box_samples_done=9, target_samples=10, complete=False,
                      batch_size=1024, sampling="domains", facet_budget=4096, form="halfspaces",
                      incumbents=4, support_points=0, pending_incumbents={8: [(0, 1), (1, 1)]},
                      unproven_polytopes=[2], full_polytopes=[])
    js = rec.to_json()
    assert list(js)[:3] == ["samples_done", "box_samples_done", "target_samples"]
    assert js["pending_incumbents"] == {"8": [[0, 1], [1, 1]]}
    assert BuildRecord.from_json(js) == rec
    old = BuildRecord.from_json({"samples_done": 5})
    assert (old.box_samples_done, old.sampling, old.facet_budget, old.incumbents) == (5, "box", 0, 0)
    with pytest.raises(ValueError, match="no build record"):
        BuildRecord.from_json({"stats": {}})
    assert strip_times({"a_time_s": 1.0, "created": "x", "b": {"setup_time_s": 2, "c": 3}}) == \
        {"b": {"c": 3}}


def test_signal_guard_defers_the_first_signal_and_raises_on_the_second():
    guard = SignalGuard()
    guard.install()
    try:
        signal.raise_signal(signal.SIGHUP)
        assert guard.pending == signal.SIGHUP          # recorded, not raised
        with pytest.raises(BuildInterrupted) as e:
            guard.raise_if_pending()
        assert e.value.signum == signal.SIGHUP
        with pytest.raises(BuildInterrupted):
            signal.raise_signal(signal.SIGTERM)        # a second one stops at once
    finally:
        guard.restore()
    assert signal.getsignal(signal.SIGHUP) is not None and guard._old == {}


def test_signals_deferred_holds_a_signal_until_the_block_ends():
    guard = SignalGuard()
    guard.install()
    try:
        with signals_deferred():
            signal.raise_signal(signal.SIGHUP)
            assert guard.pending is None               # blocked inside the block
        assert guard.pending == signal.SIGHUP          # delivered when it ends
    finally:
        guard.restore()
