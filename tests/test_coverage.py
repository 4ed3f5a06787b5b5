"""Algorithm 2: a small seeded pendulum build reproduces its stored summary, is deterministic and
independent of batching and resuming, every sample it calls covered is inside a stored region,
and every stored vertex is a true point of its sequence's feasible set."""
import json

import numpy as np
import pytest

from modemap.condensing import condense
from modemap.coverage import (EnumerationOracle, FeasibilityFilter, FunctionOracle, MapBuilder,
                              MiqpOracle, build_map, make_oracle)
from modemap.inner_approximation import max_lifted_violation
from modemap.map_file import from_bytes, read_map, to_bytes
from modemap.systems import pendulum

SAMPLES = 3000
#: Computed once with this code (seed 0); the build must reproduce it exactly.
EXPECTED = {"sequences": 12, "covered": 2205, "relaxation_infeasible": 334, "infeasible": 423,
            "grown": 38, "grow_incomplete": 0, "degenerate": 0, "outside_domains": 0,
            "oracle_calls": 461, "facets_total": 66}
EXPECTED_FIRST = [(1,) * 10, (2, 2) + (1,) * 8, (2,) * 5 + (1,) * 5]


@pytest.fixture(scope="module")
def prob():
    return pendulum.problem()


@pytest.fixture(scope="module")
def oracle(prob):
    return EnumerationOracle(prob)


@pytest.fixture(scope="module")
def built(prob, oracle):
    return build_map(prob, SAMPLES, seed=0, oracle=oracle, record=True)


def _summary(b):
    s = b.summary()
    return {k: s[k] for k in EXPECTED}


def test_small_build_reproduces_stored_summary(built):
    assert _summary(built) == EXPECTED
    zs = [tuple(i + 1 for i in e.z) for e in built.entries]
    assert zs[:3] == EXPECTED_FIRST
    st = built.stats
    assert st.samples == SAMPLES == (st.covered + st.outside_domains + st.relaxation_infeasible
                                     + st.infeasible + st.oracle_errors + st.grown
                                     + st.grow_incomplete + st.degenerate)


def test_build_is_deterministic_and_batching_free(prob, oracle, built):
    again = MapBuilder(prob, seed=0, oracle=oracle)
    again.run(1000, batch_size=100)
    again.run(SAMPLES, batch_size=777)
    assert _summary(again) == EXPECTED
    for a, b in zip(built.entries, again.entries):
        assert a.z == b.z
        assert np.array_equal(a.approx.vertices, b.approx.vertices)
    other = build_map(prob, 500, seed=1, oracle=oracle)
    assert _summary(other) != _summary(built)


def test_every_covered_sample_is_inside_a_stored_region(built):
    mmap = from_bytes(to_bytes(built.to_map()))
    X = np.array(built.recorded_x)
    labels = np.array(built.recorded_label)
    assert len(X) == SAMPLES
    covered = X[labels == "covered"]
    grown = X[labels == "grown"]
    assert len(covered) == EXPECTED["covered"]
    for x in np.vstack([covered, grown]):
        assert mmap.candidates(x), x
    # and samples rejected as infeasible are infeasible for every stored sequence
    for x in X[labels == "infeasible"][:50]:
        assert not mmap.candidates(x)


def test_every_stored_vertex_is_feasible_for_its_sequence(prob, built):
    for e in built.entries:
        qp = condense(prob, e.z)
        for v in e.approx.vertices:
            assert max_lifted_violation(qp, v) <= 0.0, (e.z, v)
        assert np.all(e.approx.vertices @ e.approx.D.T <= e.approx.d + 1e-9)


def test_resume_from_checkpoint_continues_the_same_stream(prob, oracle, tmp_path, built):
    ckpt = tmp_path / "partial.modemap"
    first = MapBuilder(prob, seed=0, oracle=oracle)
    first.run(1500, checkpoint=str(ckpt))
    stored = read_map(ckpt)
    assert stored.metadata["build"]["samples_done"] == 1500
    resumed = build_map(prob, SAMPLES, oracle=oracle, resume_from=stored)
    assert _summary(resumed) == EXPECTED
    for a, b in zip(built.entries, resumed.entries):
        assert a.z == b.z
        assert np.allclose(np.sort(a.approx.vertices, axis=0), np.sort(b.approx.vertices, axis=0))


def test_interrupt_leaves_a_complete_map(prob, oracle, tmp_path):
    calls = {"n": 0}

    def flaky(x):
        calls["n"] += 1
        if calls["n"] == 120:
            raise KeyboardInterrupt
        return oracle(x)

    ckpt = tmp_path / "interrupted.modemap"
    b = MapBuilder(prob, seed=0, oracle=FunctionOracle(flaky, cheap=True, description=oracle.describe()))
    with pytest.raises(KeyboardInterrupt):
        b.run(SAMPLES, checkpoint=str(ckpt))
    mmap = read_map(ckpt)                       # complete and valid
    done = mmap.metadata["build"]["samples_done"]
    assert 0 < done < SAMPLES and mmap.metadata["build"]["complete"] is False
    resumed = build_map(prob, SAMPLES, oracle=oracle, resume_from=mmap)
    assert _summary(resumed) == EXPECTED


def test_resume_refuses_another_problem(prob, oracle, built):
    import modemap.systems.pendulum as pend

    other = pend.problem()
    other.Q = other.Q * 2
    with pytest.raises(ValueError, match="different problem: Q differs"):
        MapBuilder.resume(built.to_map(SAMPLES), other, oracle=oracle)


def test_feasibility_filter_is_a_relaxation(prob, built):
    f = FeasibilityFilter(prob, np.random.default_rng(0))
    labels = np.array(built.recorded_label)
    X = np.array(built.recorded_x)
    feasible = X[(labels == "covered") | (labels == "grown")]
    assert not np.any(f.outer_rejects(feasible))
    for x in feasible[:20]:
        assert f.admitted(x) and f.relaxation_feasible(x)
    assert not f.relaxation_feasible(np.array([0.12, 1.0]))
    assert not f.admitted(np.array([0.5, 0.0]))


def test_enumeration_oracle_matches_the_miqp_on_an_infeasible_and_a_feasible_state(prob, oracle):
    r = oracle(np.array([0.12, 1.0]))
    assert r.status == "infeasible" and r.z is None
    r = oracle(np.array([0.095, -0.5]))
    assert r.status == "optimal" and r.z == (0,) * 10
    assert r.cost == pytest.approx(28.436198937, rel=1e-6)   # SCIP's incumbent (modemap solve)
    assert make_oracle(prob).describe()["oracle"] == "enumeration"
    assert isinstance(make_oracle(prob, "miqp"), MiqpOracle)


def test_cli_build_json_and_errors(tmp_path, capsys):
    from modemap.cli import main

    out = tmp_path / "small.modemap"
    assert main(["build", "pendulum", "-o", str(out), "--samples", "400", "--seed", "0",
                 "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["samples"] == 400 and obj["sequences"] >= 1 and obj["file_size"] == out.stat().st_size
    assert main(["build", "nosuchsystem", "-o", str(out), "--samples", "10"]) == 2
    assert "unknown system 'nosuchsystem'" in capsys.readouterr().err
    assert main(["build", "pendulum", "-o", str(out), "--samples", "-1"]) == 2
    assert "--samples must be >= 0" in capsys.readouterr().err


def test_cli_plot_coverage(tmp_path, capsys):
    from pathlib import Path

    from modemap.cli import main

    pend_map = Path(__file__).resolve().parents[1] / "maps" / "pendulum.modemap"
    png = tmp_path / "cov.png"
    assert main(["plot", "coverage", str(pend_map), "-o", str(png), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["drawn"] == obj["sequences"] == 17
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_miqp_oracle_with_workers_builds_the_sequential_map(prob, oracle):
    seq = build_map(prob, 300, seed=0, oracle=MiqpOracle(prob))
    par = build_map(prob, 300, seed=0, oracle=MiqpOracle(prob), workers=2)
    assert _summary(par) == _summary(seq)
    assert [e.z for e in par.entries] == [e.z for e in seq.entries]
    for a, b in zip(seq.entries, par.entries):
        assert np.array_equal(a.approx.vertices, b.approx.vertices)
    # the MIQP oracle agrees with the enumeration on the sequences it selects
    enum = build_map(prob, 300, seed=0, oracle=oracle)
    assert [e.z for e in enum.entries] == [e.z for e in seq.entries]


def test_build_reports_its_quality_on_held_out_exact_states(tmp_path, capsys):
    """Issue 25: `modemap build` ends with coverage and loss at seeded feasible states it was not
    built from, and names the refinement command when the map is far from exact MPC."""
    import json

    from modemap import cli

    out = tmp_path / "q.modemap"
    assert cli.main(["build", "pendulum", "-o", str(out), "--samples", "400", "--seed", "1",
                     "--quality-states", "40", "--no-progress", "--json"]) == 0
    q = json.loads(capsys.readouterr().out)["quality"]
    assert q["states"] == 40 and q["seed"] == 2001 and q["time_s"] > 0
    assert set(q["loss_mean_pct"]) == {"1", "10", "all"}
    assert q["not_covered"] == 1              # seeded: one of the 40 lies outside the coarse map
    # a 400-sample map is coarse: the report says so and names the command that refines it
    assert cli.main(["build", "pendulum", "-o", str(out), "--samples", "400", "--seed", "1",
                     "--quality-states", "40", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "quality on 40 held-out feasible states" in text
    assert "covered 39 (97.5 %)" in text and f"modemap refine {out} -o REFINED.modemap" in text
    assert cli.main(["build", "pendulum", "-o", str(out), "--samples", "50",
                     "--quality-states", "0", "--no-progress", "--json"]) == 0
    assert "quality" not in json.loads(capsys.readouterr().out)
    assert cli.main(["build", "pendulum", "-o", str(out), "--quality-states", "-1"]) == 2
