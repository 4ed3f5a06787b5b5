"""Measuring a map against exact hybrid MPC: seeded feasible test states and the paper's table
(states not covered, candidates per state, loss of optimality with a QP budget).

The loss is measured with the C++ controller (modemap.core, the code the real-time program runs)
at tau = 0, i.e. from the map's candidates alone: loss = J / J* - 1 with J the cost of the
controller's chosen QP and J* the exact MIQP optimum. Used by ``modemap refine``,
tools/reproduce_humanoid.py and the benchmarks.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from .feasibility import domain_states  # noqa: F401  (seeded test states, re-exported)

#: QP budgets of the paper's table (0: all candidates)
PAPER_BUDGETS = (1, 2, 5, 10, 0)


def feasible_states(problem, count: int, seed: int = 0, time_limit: Optional[float] = None,
                    progress=None):
    """``count`` seeded domain states at which problem (2) is feasible, with their exact
    solutions (modemap.hybrid_mpc.solve_miqp). Returns (states, results, n_infeasible)."""
    from .hybrid_mpc import solve_miqp

    rng = np.random.default_rng(seed)
    states, results, infeasible = [], [], 0
    while len(states) < count:
        for x in domain_states(problem, max(8, count - len(states)), rng):
            r = solve_miqp(problem, x, time_limit=time_limit)
            if r.z is None:
                infeasible += r.status == "infeasible"
                continue
            states.append(x)
            results.append(r)
            if progress is not None:
                progress(len(states), count)
            if len(states) == count:
                break
    return np.array(states), results, infeasible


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
    n_cand, loss = [], {k: [] for k in budgets}
    for x, r in zip(states, exact):
        x = np.asarray(x, dtype=float)
        distinct = {seqs[j] for j in probe.candidates(x)}   # a sequence may own several polytopes
        n_cand.append(len(distinct))
        if not distinct:
            continue
        for k, c in ctls.items():
            c.reset()
            step = c.step(x)
            loss[k].append(step["cost"] / r.cost - 1.0 if np.isfinite(step["cost"]) else np.inf)
    n_cand = np.array(n_cand, dtype=int)
    covered = int(np.sum(n_cand > 0))

    def stat(v, f):
        return float(100 * f(v)) if len(v) else None

    return {"states": len(states), "not_covered": len(states) - covered,
            "candidates_mean": float(n_cand.mean()) if len(n_cand) else 0.0,
            "candidates_max": int(n_cand.max()) if len(n_cand) else 0,
            "loss_mean_pct": {("all" if k == 0 else str(k)): stat(loss[k], np.mean) for k in budgets},
            "loss_max_pct": {("all" if k == 0 else str(k)): stat(loss[k], np.max) for k in budgets},
            "order": order or "default"}
