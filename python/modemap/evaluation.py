"""Measuring a map against exact hybrid MPC: seeded feasible test states and the paper's table
(states not covered, candidates per state, loss of optimality with a QP budget), and closed loops
of a controller on the nominal system (``closed_loops``, on modemap.simulation's stepper).

The loss is measured with the C++ controller (modemap.core, the code the real-time program runs)
at tau = 0, i.e. from the map's candidates alone: loss = J / J* - 1 with J the cost of the
controller's chosen QP and J* the exact MIQP optimum. Used by ``modemap refine``,
tools/reproduce_humanoid.py and the benchmarks.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .feasibility import domain_states  # noqa: F401  (seeded test states, re-exported)

#: QP budgets of the paper's table (0: all candidates)
PAPER_BUDGETS = (1, 2, 5, 10, 0)


def feasible_states(problem, count: int, seed: int = 0, time_limit: Optional[float] = None,
                    progress=None, max_solves: Optional[int] = None, theta=None,
                    infeasible_out: Optional[list] = None):
    """``count`` seeded domain states at which problem (2) is feasible, with their exact
    solutions (modemap.hybrid_mpc.solve_miqp). Returns (states, results, n_infeasible).
    ``max_solves``: stop after that many MIQPs even with fewer states (a system feasible almost
    nowhere in its box would otherwise keep drawing). ``theta``: a parametric problem's states
    at that theta (domain_states). ``infeasible_out``: a list that receives the states proven
    infeasible (for soundness checks)."""
    from .hybrid_mpc import solve_miqp

    rng = np.random.default_rng(seed)
    states, results, infeasible = [], [], 0
    solves = 0
    while len(states) < count and (max_solves is None or solves < max_solves):
        for x in domain_states(problem, max(8, count - len(states)), rng, theta=theta):
            if max_solves is not None and solves >= max_solves:
                break
            solves += 1
            r = solve_miqp(problem, x, time_limit=time_limit)
            if r.z is None:
                infeasible += r.status == "infeasible"
                if infeasible_out is not None and r.status == "infeasible":
                    infeasible_out.append(x)
                continue
            states.append(x)
            results.append(r)
            if progress is not None:
                progress(len(states), count)
            if len(states) == count:
                break
    return np.array(states).reshape(-1, problem.n), results, infeasible


def build_quality(mmap, count: int, seed: int, budgets: Sequence[int] = (1, 10, 0),
                  time_limit: Optional[float] = None, progress=None) -> dict:
    """How good a freshly built map is, on ``count`` seeded feasible states it was not built
    from: the loss_table with ``budgets`` QPs against proven exact optima (time-limited answers
    are left out), the states tried and the seconds it took."""
    import time

    t0 = time.perf_counter()
    X, exact, infeasible = feasible_states(mmap.problem, count, seed=seed, time_limit=time_limit,
                                           progress=progress, max_solves=20 * count)
    keep = [k for k, r in enumerate(exact) if r.status == "optimal"]
    X, exact = X[keep], [exact[k] for k in keep]
    out = loss_table(mmap, X, exact, budgets=budgets) if len(X) else {"states": 0}
    out.update(seed=int(seed), infeasible_draws=int(infeasible),
               time_s=time.perf_counter() - t0)
    return out


def core_map(mmap_or_path):
    """The map as modemap.core loads it (from a ModeSequenceMap or a file path)."""
    from . import core
    from .map_file import ModeSequenceMap, to_bytes

    if isinstance(mmap_or_path, ModeSequenceMap):
        return core.parse_map(to_bytes(mmap_or_path))
    return core.load_map(str(mmap_or_path))


def controller(cmap, max_qps: int, order: Optional[str] = None):
    from . import core

    if order is None:
        return core.Controller(cmap, max_qps=max_qps)
    return core.Controller(cmap, max_qps=max_qps, candidate_order=order)


def loss_table(mmap_or_path, states, exact, budgets: Sequence[int] = PAPER_BUDGETS,
               order: Optional[str] = None) -> dict:
    """The paper's table on the given states (exact: their solve_miqp results)."""
    cmap = core_map(mmap_or_path)
    seqs = [tuple(z) for z in cmap.sequences]
    ctls = {k: controller(cmap, k, order) for k in budgets}
    probe = ctls[budgets[-1]]
    n_cand, loss, fallbacks = [], {k: [] for k in budgets}, {k: 0 for k in budgets}
    for x, r in zip(states, exact):
        x = np.asarray(x, dtype=float)
        distinct = {seqs[j] for j in probe.candidates(x)}   # a sequence may own several polytopes
        n_cand.append(len(distinct))
        if not distinct:
            continue
        for k, c in ctls.items():
            c.reset()
            step = c.step(x)
            fallbacks[k] += step["fallback"] is not None
            loss[k].append(step["cost"] / r.cost - 1.0 if np.isfinite(step["cost"]) else np.inf)
    n_cand = np.array(n_cand, dtype=int)
    covered = int(np.sum(n_cand > 0))

    def stat(v, f):
        return float(100 * f(v)) if len(v) else None

    def key(k):
        return "all" if k == 0 else str(k)

    return {"states": len(states), "not_covered": len(states) - covered,
            "candidates_mean": float(n_cand.mean()) if len(n_cand) else 0.0,
            "candidates_max": int(n_cand.max()) if len(n_cand) else 0,
            "loss_mean_pct": {key(k): stat(loss[k], np.mean) for k in budgets},
            "loss_max_pct": {key(k): stat(loss[k], np.max) for k in budgets},
            "fallbacks": {key(k): fallbacks[k] for k in budgets},
            "order": order or "default"}


# closed loops -----------------------------------------------------------------------------
def core_policy(ctrl):
    """A modemap.core.Controller as a modemap.simulation policy: x -> (u, the step's report)."""
    def policy(x):
        r = ctrl.step(x)
        return r["u"], r

    return policy


def closed_loops(problem, policy, reset, x0s, steps: int) -> list:
    """simulation.closed_loop of ``policy`` from each initial state on the nominal system,
    ``reset()`` (the controller's plan) before each; a list of ClosedLoopResult."""
    from .simulation import closed_loop

    out = []
    for x0 in x0s:
        reset()
        out.append(closed_loop(problem, policy, x0, steps))
    return out


def closed_loop_costs(problem, ctrl, x0s, steps: int) -> np.ndarray:
    """The stage cost sum_t |x_t|_Q^2 + |u_t|_R^2 of the C++ controller's closed loop from each
    initial state."""
    loops = closed_loops(problem, core_policy(ctrl), ctrl.reset, x0s, steps)
    return np.array([r.stage_cost(problem.Q, problem.R) for r in loops])


def covered_states(mmap, count: int, seed: int, first=()) -> list:
    """``first``, then ``count`` seeded states that the map covers: uniform in the sample box (the
    vertices' box when it has none), or, when the map covers too little of it (an 8-D map),
    random convex combinations of a random region's vertices."""
    rng = np.random.default_rng(seed)
    out = [np.asarray(x, float) for x in first]
    lo, hi = sample_box(mmap)
    target, tries = len(out) + count, 0
    while len(out) < target and tries < 50 * count:
        tries += 1
        x = rng.uniform(lo, hi)
        if mmap.candidates(x):
            out.append(x)
    while len(out) < target and mmap.sequences:
        V = mmap.sequences[rng.integers(len(mmap.sequences))].vertices
        x = rng.dirichlet(np.ones(len(V))) @ V
        if mmap.candidates(x):
            out.append(x)
    return out


def sample_box(mmap) -> tuple:
    """The problem's sample box, or the bounding box of the map's vertices when it has none."""
    box = mmap.problem.sample_box
    if box is not None:
        return box
    V = np.vstack([s.vertices for s in mmap.sequences])
    return V.min(axis=0), V.max(axis=0)


def enumeration_map(problem, path, lo, hi, vertices=None, metadata=None):
    """Write a map holding every one of the s^N mode sequences with the box [lo, hi] as region
    (``vertices``: the stored vertices, default the box's corners): the C++ controller on it with
    every QP solves the QP of each sequence, i.e. it is exact hybrid MPC (2) by enumeration (the
    MIQP's optimum is the cheapest feasible QP) wherever the box holds x. Returns ``path``."""
    import itertools

    from .map_file import ModeSequenceMap, StoredSequence, write_map
    from .polytope import Polytope

    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    V = (np.array(list(itertools.product(*zip(lo, hi)))) if vertices is None
         else np.asarray(vertices, dtype=float))
    box = Polytope.from_box(lo, hi)
    s, N = problem.system.n_modes, problem.N
    seqs = [StoredSequence(z, box, V) for z in itertools.product(range(s), repeat=N)]
    write_map(ModeSequenceMap(problem, seqs, dict(metadata or {"note": "every mode sequence"})), path)
    return Path(path)


def enumeration_controller(mmap, folder, limit: int = 4096):
    """Exact hybrid MPC (2) through the C++ core when s^N <= ``limit``: the controller with every
    QP on ``enumeration_map`` of a box around the sample box (half its width on each side),
    written in ``folder``; None above the limit."""
    from . import core

    prob = mmap.problem
    if prob.system.n_modes ** prob.N > limit:
        return None
    lo, hi = sample_box(mmap)
    pad = 0.5 * (hi - lo)
    path = enumeration_map(prob, Path(folder) / "enumeration.modemap", lo - pad, hi + pad)
    return core.Controller(core.load_map(str(path)), max_qps=0, prepare_shifts=False)
