"""Builds that never die (issue 9): a Qhull child that crashes or refuses is counted and survived;
a SIGTERM in the middle of `modemap build` leaves a complete checkpoint from which --resume gives
the same bytes as an uninterrupted build; the facet budget bounds every polytope and keeps the
map sound; domain sampling reports box and domain draws; Dask workers give the sequential map."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from modemap import inner_approximation as ia_mod
from modemap.condensing import condense
from modemap.coverage import (DomainSampler, EnumerationOracle, FunctionOracle, MapBuilder, MiqpOracle,
                              OracleResult, build_map)
from modemap.inner_approximation import HullFailure, HullServer, max_lifted_violation
from modemap.map_file import read_map, to_bytes
from modemap.qp import solve_condensed
from modemap.systems import pendulum

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def prob():
    return pendulum.problem()


@pytest.fixture(scope="module")
def oracle(prob):
    return EnumerationOracle(prob)


@pytest.fixture(scope="module")
def reference(prob, oracle):
    return build_map(prob, 3000, seed=0, oracle=oracle, reproducible=True)


def _same_regions(a, b):
    assert [e.z for e in a.entries] == [e.z for e in b.entries]
    for x, y in zip(a.entries, b.entries):
        assert np.array_equal(x.approx.vertices, y.approx.vertices)
        assert np.array_equal(x.approx.D, y.approx.D) and np.array_equal(x.approx.d, y.approx.d)


# Qhull failures ---------------------------------------------------------------------------
def test_hull_server_answers_and_reports_a_refusal():
    srv = HullServer()
    try:
        cube = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
        eq, vx = srv.hull(cube)
        assert sorted(vx.tolist()) == list(range(8)) and eq.shape == (12, 4)
        with pytest.raises(HullFailure) as e:
            srv.hull(np.zeros((5, 3)))            # all points equal: Qhull refuses (no exit)
        assert not e.value.crashed and "QH" in str(e.value)
        pid = srv.pid
        with pytest.raises(HullFailure) as e:
            srv.hull(cube, "exit")                # the child calls exit(7), as under qh_errexit
        assert "exit status 7" in str(e.value)
        assert e.value.crashed and srv.crashes == 1
        eq2, _ = srv.hull(cube)                   # restarted
        assert srv.pid != pid and np.array_equal(eq, eq2)
    finally:
        srv.close()


def test_a_crashed_hull_child_is_counted_and_the_map_is_unchanged(prob, oracle, reference,
                                                                  monkeypatch):
    calls = {"n": 0}
    real = HullServer.hull

    def killing(self, points, options=None):
        calls["n"] += 1
        if calls["n"] in (10, 25):                # Qhull exits mid-build, twice
            return real(self, points, "exit")
        return real(self, points, options)

    monkeypatch.setattr(HullServer, "hull", killing)
    b = build_map(prob, 3000, seed=0, oracle=oracle, reproducible=True)
    assert b.approx_stats.hull_crashes == 2 and b.approx_stats.hull_failures == 2
    assert b.approx_stats.hull_joggled == 0       # the retry as it was succeeded
    _same_regions(b, reference)


def test_a_hull_that_always_fails_refuses_the_vertex_and_the_build_goes_on(prob, oracle, monkeypatch):
    real = HullServer.hull
    calls = {"n": 0}

    def failing(self, points, options=None):
        calls["n"] += 1
        if calls["n"] > 30:                        # from then on Qhull exits on every input
            return real(self, points, "exit")
        return real(self, points, options)

    monkeypatch.setattr(HullServer, "hull", failing)
    b = build_map(prob, 1500, seed=0, oracle=oracle)
    st = b.approx_stats
    assert st.vertices_refused > 0 and st.hull_crashes >= 3 * st.vertices_refused
    assert b.stats.samples == 1500 and b.stats.grow_incomplete > 0
    for e in b.entries:                            # still valid inner approximations
        qp = condense(prob, e.z)
        for v in e.approx.vertices:
            assert max_lifted_violation(qp, v) <= 0.0
        assert np.all(e.approx.vertices @ e.approx.D.T <= e.approx.d + 1e-9)


def test_joggled_hull_keeps_every_vertex_inside(prob):
    """QJ (the retry after a refusal) returns facets of perturbed points; the offsets are
    recomputed so that the true vertices satisfy D v <= d."""
    from modemap.inner_approximation import InnerApproximation, LiftedPolytope

    lifted = LiftedPolytope(condense(prob, (0,) * 10))
    a = InnerApproximation.initialize(lifted, np.zeros(2), np.random.default_rng(0))
    pts = np.vstack([a.vertices, a.vertices.mean(axis=0) + 1e-13])   # nearly duplicate point
    out = a._hull_of(pts)
    assert out is not None
    V, D, d = out
    assert np.all(pts @ D.T <= d + 1e-12)


# interruption and resumption ----------------------------------------------------------------
def _cli(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT / "python"))
    return subprocess.Popen([sys.executable, "-m", "modemap.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, **kw)


def test_sigterm_mid_build_checkpoints_and_resume_gives_the_same_bytes(tmp_path):
    # the project's own branch and bound (tens of ms per MIQP) keeps the build busy for seconds
    args = ["pendulum", "--samples", "500", "--seed", "3", "--oracle", "miqp", "--formulation",
            "convex-hull", "--solver", "bnb", "--reproducible", "--checkpoint-every", "0.5",
            "--no-progress", "--json"]
    full = tmp_path / "full.modemap"
    r = _cli("build", "-o", str(full), *args)
    out, err = r.communicate(timeout=300)
    assert r.returncode == 0, err
    total = json.loads(out)
    assert total["samples"] == 500 and total["oracle_calls"] > 30

    part = tmp_path / "part.modemap"
    p = _cli("build", "-o", str(part), *args)
    t0 = time.time()
    while not part.exists() and time.time() - t0 < 120 and p.poll() is None:
        time.sleep(0.05)
    time.sleep(0.3)
    assert p.poll() is None, "the build ended before it could be interrupted"
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 128 + signal.SIGTERM, err
    assert "stopped by SIGTERM" in err and "--resume" in err
    stopped = read_map(part)                       # a complete, valid map
    done = stopped.metadata["build"]["samples_done"]
    assert 0 < done < 500 and stopped.metadata["build"]["complete"] is False
    r = _cli("build", "-o", str(part), *args, "--resume")
    out, err = r.communicate(timeout=300)
    assert r.returncode == 0, err
    assert part.read_bytes() == full.read_bytes()


def test_reproducible_maps_are_byte_identical_and_others_carry_timings(prob, oracle, reference):
    again = build_map(prob, 3000, seed=0, oracle=oracle, reproducible=True)
    assert to_bytes(again.to_map()) == to_bytes(reference.to_map())
    timed = build_map(prob, 300, seed=0, oracle=oracle)
    meta = timed.to_map().metadata
    assert "created" in meta and "oracle_time_s" in meta["stats"]
    assert "created" not in reference.to_map().metadata


# facet budget --------------------------------------------------------------------------------
def test_facet_budget_bounds_every_polytope_and_keeps_the_map_sound(prob, oracle, tmp_path):
    b = build_map(prob, 3000, seed=0, oracle=oracle, facet_budget=4)
    facets = [e.approx.n_facets for e in b.entries]
    assert max(facets) <= 4
    assert b.stats.new_polytopes_for_budget > 0 and len(b.entries) > len(b.index)
    zs = [e.z for e in b.entries]
    assert len(set(zs)) < len(zs)                 # one sequence owns several polytopes
    path = tmp_path / "budget.modemap"
    from modemap.map_file import write_map

    write_map(b.to_map(), path)
    mmap = read_map(path)                         # format v1 holds repeated sequences
    assert len(mmap.sequences) == len(b.entries)
    rng = np.random.default_rng(7)
    X = rng.uniform(*prob.sample_box, size=(400, 2))
    checked = 0
    for x in X:
        for k in mmap.candidates(x):
            assert solve_condensed(condense(prob, mmap.sequences[k].z), x).solved, (x, k)
            checked += 1
    assert checked > 100
    # resuming keeps the budget and the 'full' marks: the same map as one run, to the byte
    # (the working state is canonical: Qhull's row order does not reach it)
    first = MapBuilder(prob, seed=0, oracle=oracle, facet_budget=4, reproducible=True)
    first.run(1200)
    resumed = MapBuilder.resume(first.to_map(3000), prob, oracle=oracle, reproducible=True)
    resumed.run(3000)
    _same_regions(resumed, b)
    b.reproducible = True
    assert to_bytes(resumed.to_map()) == to_bytes(b.to_map())


def test_facet_budget_map_is_the_same_bytes_resumed_from_a_file_and_with_two_dask_workers(
        prob, tmp_path):
    """Three orders of work, one map: a one-run build, a build interrupted at 700 samples and
    resumed from its file, and a Dask build with two workers (the MIQP oracle, which a Dask build
    runs ahead of the loop), all with a facet budget so that hulls are refused and rebuilt."""
    kw = dict(seed=0, facet_budget=4, reproducible=True)
    one = build_map(prob, 1500, oracle=MiqpOracle(prob), **kw)
    assert one.stats.oracle_time_limit == 0 and one.stats.oracle_errors == 0
    assert one.approx_stats.facet_budget_hits > 0
    want = to_bytes(one.to_map())
    first = MapBuilder(prob, oracle=MiqpOracle(prob), **kw)
    first.run(700)
    from modemap.map_file import write_map

    write_map(first.to_map(1500), tmp_path / "part.modemap")
    resumed = MapBuilder.resume(read_map(tmp_path / "part.modemap"), prob,
                                oracle=MiqpOracle(prob), reproducible=True)
    resumed.run(1500)
    assert to_bytes(resumed.to_map()) == want
    par = build_map(prob, 1500, oracle=MiqpOracle(prob), workers=2, **kw)
    assert to_bytes(par.to_map()) == want


# sampling ------------------------------------------------------------------------------------
def test_domain_sampling_counts_box_draws_and_only_admitted_states(prob, oracle):
    import dataclasses

    # a sample box twice as wide as the pendulum's domains in q: half the draws are not admitted
    lo, hi = prob.sample_box
    wide = dataclasses.replace(prob, sample_box=(np.array([-0.3, lo[1]]), np.array([0.3, hi[1]])))
    b = MapBuilder(wide, seed=0, oracle=oracle, record=True)
    b.run(1000)
    st = b.stats
    assert st.samples == 1000 and st.outside_domains == 0
    assert 1500 < st.box_samples < 3000
    X = np.array(b.recorded_x)
    ds = DomainSampler(prob, np.random.default_rng(0))
    assert np.all(ds.admitted(X)[0])
    box = MapBuilder(wide, seed=0, oracle=oracle, sampling="box", lp_prefilter=True)
    box.run(1000)
    n_out = int(np.sum(~ds.admitted(box._box(0, 1000))[0]))
    assert n_out > 300
    assert box.stats.box_samples == box.stats.samples == 1000
    # box sampling: the draws outside the domains are samples, rejected by steps 2-3
    assert box.stats.outside_domains + box.stats.relaxation_infeasible >= n_out


# honest statuses -----------------------------------------------------------------------------
def test_time_limited_incumbents_are_counted_and_marked_not_proven(prob, oracle):
    def limited(x):
        r = oracle(x)
        if r.status == "optimal" and r.z[0] == 1:   # pretend every sequence starting in mode 2 timed out
            return OracleResult("time_limit", r.z, r.cost, r.solve_time_s, "time limit")
        return r

    b = build_map(prob, 3000, seed=0,
                  oracle=FunctionOracle(limited, cheap=True, description=oracle.describe()))
    unproven = [k for k, e in enumerate(b.entries) if not e.proven]
    assert b.stats.oracle_time_limit > 0 and unproven
    assert all(b.entries[k].z[0] == 1 for k in unproven)
    meta = b.to_map().metadata
    assert meta["build"]["unproven_polytopes"] == unproven
    assert b.summary()["unproven_polytopes"] == len(unproven)


# Dask ------------------------------------------------------------------------------------------
def test_dask_two_workers_build_the_one_worker_map(prob):
    seq = build_map(prob, 300, seed=0, oracle=MiqpOracle(prob), reproducible=True)
    par = build_map(prob, 300, seed=0, oracle=MiqpOracle(prob), workers=2, reproducible=True)
    assert to_bytes(par.to_map()) == to_bytes(seq.to_map())
    assert seq.stats.oracle_calls > 20


def test_unreachable_scheduler_is_a_clear_error(tmp_path):
    r = _cli("build", "pendulum", "-o", str(tmp_path / "x.modemap"), "--samples", "10",
             "--oracle", "miqp", "--scheduler", "tcp://127.0.0.1:9", "--no-progress")
    out, err = r.communicate(timeout=120)
    assert r.returncode == 2
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in err
    assert "Traceback" not in err and not (tmp_path / "x.modemap").exists()


# a small humanoid build ----------------------------------------------------------------------
def test_small_seeded_humanoid_build_is_sound():
    """8-D: a seeded build of 120 domain samples with the default exact oracle (time-limited
    answers are feasible incumbents) stays within the facet budget, and every candidate the map
    gives at a state, inside or on the boundary of its polytopes, has a feasible condensed QP."""
    from modemap.coverage import make_oracle
    from modemap.systems import humanoid

    prob = humanoid.problem()
    b = build_map(prob, 120, seed=0, oracle=make_oracle(prob, "miqp", time_limit=1.0),
                  reproducible=True)
    st = b.stats
    assert st.samples == 120 and st.box_samples > 10 * st.samples   # ~4 % of the box is admitted
    assert st.outside_domains == 0 and st.oracle_calls >= 60
    assert len(b.entries) >= 10 and max(e.approx.n_facets for e in b.entries) <= 4096
    assert st.grown + st.covered > 30
    mmap = b.to_map()
    rng = np.random.default_rng(11)
    qps, checked = {}, 0
    for e in b.entries[:40]:
        V = e.approx.vertices
        for w in rng.dirichlet(np.full(len(V), 0.3), size=3):       # near faces, inside
            x = w @ V
            cands = mmap.candidates(x)
            assert cands
            for k in cands:
                z = mmap.sequences[k].z
                qp = qps.setdefault(z, condense(prob, z))
                assert solve_condensed(qp, x).solved, (x, z)
                checked += 1
    assert checked >= 120


# vertex form, incumbents and support points ---------------------------------------------------
def test_vertex_form_build_with_support_points_is_sound_and_resumes_bit_for_bit(prob, oracle,
                                                                                tmp_path):
    """The pendulum in vertex form (no hull at all), with 4 support points per growth and the MIQP
    oracle's incumbents: every vertex is a true point of its X_f^z; the map file is format 2 and
    reads back the same; stopping mid-batch and resuming gives the same map as one run; the
    vertex-form map covers about what the halfspace map covers."""
    b = build_map(prob, 3000, seed=0, oracle=oracle, form="vertices", support_points=4,
                  reproducible=True)
    assert b.form == "vertices" and all(e.approx.D is None for e in b.entries)
    assert b.approx_stats.hull_updates == 0 and b.approx_stats.support_points > 20
    for e in b.entries:
        qp = condense(prob, e.z)
        assert max(max_lifted_violation(qp, v) for v in e.approx.vertices) <= 0, e.z
    data = to_bytes(b.to_map())
    assert int.from_bytes(data[8:12], "little") == 2
    path = tmp_path / "v.modemap"
    path.write_bytes(data)
    back = read_map(path)
    assert all(s.region is None for s in back.sequences)
    assert all(np.array_equal(s.vertices, e.approx.vertices) for s, e in zip(back.sequences, b.entries))
    first = MapBuilder(prob, seed=0, oracle=oracle, form="vertices", support_points=4)
    first.run(1111)                                    # mid-batch (1024 draws per batch)
    resumed = MapBuilder.resume(first.to_map(3000), prob, oracle=oracle)
    assert resumed.form == "vertices" and resumed.support_points == 4
    resumed.run(3000)
    assert [e.z for e in resumed.entries] == [e.z for e in b.entries]
    assert all(np.array_equal(x.approx.vertices, y.approx.vertices)
               for x, y in zip(resumed.entries, b.entries))
    X = np.random.default_rng(3).uniform(*prob.sample_box, size=(3000, 2))
    reference = build_map(prob, 3000, seed=0, oracle=oracle)
    cov_v, cov_h = b.covered_mask(X).mean(), reference.covered_mask(X).mean()
    assert cov_h > 0.2 and cov_v >= 0.9 * cov_h, (cov_v, cov_h)


def test_incumbents_come_from_the_nearest_entries_and_are_fixed_per_batch(prob):
    """With the MIQP oracle, each oracle call of a batch gets the sequences of the nearest stored
    entries as they were when the batch began (seen by a recording oracle)."""
    seen = []

    class Recording(MiqpOracle):
        def __call__(self, x, incumbents=()):
            seen.append((np.array(x), list(incumbents)))
            return super().__call__(x, incumbents)

    b = MapBuilder(prob, seed=0, oracle=Recording(prob), incumbents=3)
    b.run(2500)
    with_inc = [(x, inc) for x, inc in seen if inc]
    assert len(with_inc) > 5 and all(1 <= len(inc) <= 3 for _, inc in with_inc)
    assert all(len(set(map(tuple, inc))) == len(inc) for _, inc in with_inc)   # distinct
    # the first incumbent is a sequence stored at the time; none given in the first batch
    assert not any(inc for x, inc in seen[:3])
    stored = {e.z for e in b.entries}
    assert all(tuple(inc[0]) in stored for _, inc in with_inc)
    zero = MapBuilder(prob, seed=0, oracle=MiqpOracle(prob), incumbents=0)
    zero.run(2500)
    assert [e.z for e in zero.entries] == [e.z for e in b.entries]   # the answers do not change


def test_oracle_failures_are_listed_resumed_and_named(prob, oracle, tmp_path):
    """Issue 26: an oracle error or time limit is not only a count. The map's build record lists
    each such state with the status and the reason, a resumed build keeps the list, the summary
    names the first ones, and a clean build's file has no such field."""
    from modemap.map_file import write_map

    def failing(x):
        if x[0] > 0.09:                            # near the wall: the solver "cycles"
            return OracleResult("error", None, np.inf, 0.0, "DAQP branch and bound failed (exit flag -2)")
        return oracle(x)

    fo = FunctionOracle(failing, cheap=True, description=oracle.describe())
    b = build_map(prob, 1500, seed=0, oracle=fo, reproducible=True)
    fails = b.to_map().metadata["build"]["oracle_failures"]
    assert b.stats.oracle_errors == len(fails) > 0
    assert all(f["x"][0] > 0.09 and f["status"] == "error" and "exit flag -2" in f["message"]
               for f in fails)
    assert b.summary()["oracle_failures"] == fails[:5]
    first = MapBuilder(prob, seed=0, oracle=fo, reproducible=True)
    first.run(700)
    write_map(first.to_map(1500), tmp_path / "part.modemap")
    resumed = MapBuilder.resume(read_map(tmp_path / "part.modemap"), prob, oracle=fo,
                                reproducible=True)
    resumed.run(1500)
    assert resumed.to_map().metadata["build"]["oracle_failures"] == fails
    assert to_bytes(resumed.to_map()) == to_bytes(b.to_map())
    clean = build_map(prob, 300, seed=0, oracle=oracle, reproducible=True)
    assert "oracle_failures" not in clean.to_map().metadata["build"]


def test_strict_build_fails_on_oracle_time_limits_and_resume_refuses_another_seed(tmp_path):
    def run(*args):
        p = _cli(*args)
        stdout, stderr = p.communicate(timeout=300)
        return subprocess.CompletedProcess(args, p.returncode, stdout, stderr)

    out = tmp_path / "strict.modemap"
    # modemap's own branch and bound (tens of ms per MIQP) with a 1 ms limit stops at the limit
    r = run("build", "pendulum", "-o", str(out), "--samples", "40", "--oracle", "miqp",
            "--formulation", "convex-hull", "--solver", "bnb", "--time-limit", "0.001",
            "--strict", "--no-progress")
    assert r.returncode == 3, r.stdout + r.stderr
    assert "--strict:" in r.stderr and "time limits" in r.stderr and out.is_file()
    assert "oracle failures: x = [" in r.stdout
    fails = read_map(out).metadata["build"]["oracle_failures"]
    assert fails and all(f["status"] in ("error", "time_limit") for f in fails)
    r = run("build", "pendulum", "-o", str(out), "--samples", "80", "--resume", "--seed", "5")
    assert r.returncode == 2 and "--seed 5 differs from the seed 0" in r.stderr, r.stderr
