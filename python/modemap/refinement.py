"""Optimality-aware refinement of a map (``modemap refine``).

Coverage (Algorithm 2) stores a sequence only where no stored region contains the sample, so a
state can be covered by sequences that are all far from optimal there (on the pendulum, inside
the wall, every stored candidate at two seeded states costs 2.5x and 6.2x the optimum). The
refinement pass samples states (seeded, in the domains), solves the exact MIQP, and compares its
cost J* with the map's best candidate (every candidate's QP, i.e. the controller with all QPs at
tau = 0). Where the loss J / J* - 1 exceeds a threshold (or no region contains the state), it
hands the sample with its optimal sequence z* to the builder's Algorithm 3: the nearest polytope
of z* with room grows until it contains the state, or a new polytope of z* starts there.
Every vertex added is a true point of X_f^{z*}, so the map stays sound: refinement only adds
feasible sequences where they are feasible.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Optional

import numpy as np

DEFAULT_THRESHOLD = 0.05


@dataclass
class RefineStats:
    samples: int = 0
    feasible: int = 0
    uncovered: int = 0
    above_threshold: int = 0
    refined: int = 0            # samples handed to Algorithm 3
    grown: int = 0              # ... whose state the polytope of z* now contains
    new_sequences: int = 0
    exact_time_s: float = 0.0
    time_s: float = 0.0

    def to_json(self):
        return asdict(self)


def best_candidate_cost(builder, x, qp_cache: dict) -> float:
    """min over the map's candidates at x of their QP cost (inf if none contains x)."""
    from .condensing import condense
    from .qp import solve_condensed

    idx = builder.containing(x)
    best = np.inf
    for z in {builder.entries[k].z for k in idx}:
        qp = qp_cache.get(z)
        if qp is None:
            qp = qp_cache[z] = condense(builder.problem, z)
        sol = solve_condensed(qp, x)
        if sol.solved:
            best = min(best, sol.cost)
    return best


def refine(mmap, samples: int, threshold: float = DEFAULT_THRESHOLD, seed: int = 1,
           time_limit: Optional[float] = None, progress=None, states=None,
           reproducible: bool = False):
    """Refine ``mmap`` (a ModeSequenceMap written by ``modemap build``) on ``samples`` seeded
    domain states, after the given ``states`` (rows; e.g. states a user needs covered: each is
    treated like a sample). ``reproducible``: no timings or timestamps in the metadata, so that
    the same input and arguments give the same bytes. Returns (refined map, RefineStats)."""
    from .coverage import MapBuilder
    from .feasibility import domain_states
    from .oracles import MiqpOracle, OracleResult
    from .hybrid_mpc import solve_miqp

    if not (np.isfinite(threshold) and threshold >= 0):
        raise ValueError(f"threshold must be a non-negative number, got {threshold}")
    given = np.zeros((0, mmap.problem.n)) if states is None else np.atleast_2d(
        np.asarray(states, dtype=float))
    if given.shape[1] != mmap.problem.n or not np.all(np.isfinite(given)):
        raise ValueError(f"states must be finite rows of {mmap.problem.n} numbers")
    if int(samples) < 0 or int(samples) + len(given) < 1:
        raise ValueError(f"nothing to refine on: samples = {samples} and no states given")
    t0 = time.perf_counter()
    problem = mmap.problem
    builder = MapBuilder.resume(mmap, problem, oracle=MiqpOracle(problem), lp_prefilter=False,
                                reproducible=reproducible)
    n_before = len({e.z for e in builder.entries})
    stats = RefineStats()
    qp_cache = {}
    rng = np.random.default_rng([seed, 7])
    X = given if int(samples) == 0 else np.vstack([given, domain_states(problem, int(samples), rng)])
    for k, x in enumerate(X):
        stats.samples += 1
        t1 = time.perf_counter()
        r = solve_miqp(problem, x, time_limit=time_limit)
        stats.exact_time_s += time.perf_counter() - t1
        if progress is not None:
            progress(k + 1, len(X), stats)
        if r.z is None or r.status != "optimal":
            continue                 # infeasible, or not proven: no optimality claim to act on
        stats.feasible += 1
        best = best_candidate_cost(builder, x, qp_cache)
        if np.isfinite(best) and best <= (1.0 + threshold) * r.cost + 1e-9:
            continue
        if np.isfinite(best):
            stats.above_threshold += 1
        else:
            stats.uncovered += 1
        stats.refined += 1
        outcome = builder.apply_answer(x, OracleResult("optimal", tuple(r.z), r.cost,
                                                       r.solve_time_s))
        stats.grown += outcome == "grown"
    stats.new_sequences = len({e.z for e in builder.entries}) - n_before
    out = builder.to_map()
    stats.time_s = time.perf_counter() - t0
    record = {"samples": int(samples), "threshold": float(threshold), "seed": int(seed),
              **stats.to_json()}
    if reproducible:
        record = {k: v for k, v in record.items() if not k.endswith("time_s")}
    out.metadata["refinement"] = record
    return out, stats
