"""Oracles: z*(x), the exact hybrid MPC (2) at a sample, behind one protocol (``Oracle``).

The builder (modemap.coverage) asks an oracle only through the members of ``Oracle``; what an
oracle is good at (cheap infeasibility proofs, incumbents, running in a Dask worker) is one of
those members, never a test of its class. ``make_oracle`` is the one factory, also used by the
Dask workers to rebuild the oracle from ``worker_spec()``.
"""
from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Callable, Optional, Protocol, runtime_checkable

import numpy as np

from .condensing import condense
from .inner_approximation import LiftedPolytope

#: The enumeration oracle is used by "auto" when s^N is at most this.
ENUMERATION_LIMIT = 4096


@dataclass
class OracleResult:
    status: str            # "optimal" | "infeasible" | "time_limit" | "error"
    z: Optional[tuple]     # 0-based mode sequence (also with "time_limit" when an incumbent exists)
    cost: float
    solve_time_s: float
    message: str = ""


@runtime_checkable
class Oracle(Protocol):
    """What the builder needs of an oracle.

    - ``name``: a short label ("miqp", "enumeration", ...).
    - ``cheap``: it proves infeasibility faster than the LP tests of steps 2-3 (they are skipped).
    - ``outer_bound_pays``: the vectorized outer bound of the relaxation (10 n LPs at set-up) is
      worth its set-up in front of this oracle.
    - ``uses_incumbents``: ``__call__`` profits from the sequences of nearby stored entries (only
      the time changes, never the answer).
    - ``describe()``: the oracle's settings for the map's metadata.
    - ``worker_spec()``: keyword arguments of ``make_oracle`` that rebuild it in a Dask worker, or
      None when it cannot run there.
    - ``__call__(x, incumbents)``: the OracleResult at x.
    """

    name: str
    cheap: bool
    outer_bound_pays: bool
    uses_incumbents: bool

    def describe(self) -> dict: ...

    def worker_spec(self) -> Optional[dict]: ...

    def __call__(self, x, incumbents=()) -> OracleResult: ...


class MiqpOracle:
    """z*(x) from the exact MIQP (modemap.hybrid_mpc.solve_miqp)."""

    name = "miqp"
    uses_incumbents = True
    # the condensed branch and bound rejects infeasible states faster than the outer bound's
    # set-up pays back; the other formulations get it through the LP prefilter (not cheap)
    outer_bound_pays = False

    def __init__(self, problem, formulation=None, solver=None, time_limit=None):
        from .hybrid_mpc import resolve_choice

        self.problem, self.time_limit = problem, time_limit
        self.formulation, self.solver = resolve_choice(formulation, solver)
        # the condensed DAQP branch and bound proves most infeasible states in milliseconds,
        # faster than the relaxation LPs of MapBuilder's prefilter
        self.cheap = self.formulation == "condensed"

    def __call__(self, x, incumbents=()) -> OracleResult:
        from .hybrid_mpc import solve_miqp

        r = solve_miqp(self.problem, x, formulation=self.formulation, solver=self.solver,
                       time_limit=self.time_limit, incumbents=incumbents)
        return OracleResult(r.status, r.z, r.cost, r.solve_time_s, r.message)

    def describe(self) -> dict:
        return {"oracle": "miqp", "formulation": self.formulation, "solver": self.solver,
                "time_limit": self.time_limit}

    def worker_spec(self) -> dict:
        return {"kind": "miqp", "formulation": self.formulation, "solver": self.solver,
                "time_limit": self.time_limit}


class EnumerationOracle:
    """z*(x) by solving the condensed QP (4) of every mode sequence that can be feasible at x.

    Exact (it is the definition of (2)) and deterministic, and for small s^N far faster than a
    branch and bound through a modeling layer. At set-up each X_f^z gets an outer polytope from
    its support function in 2n axis and 2n diagonal directions (LPs over C_z, scaled to the sample
    box); a sequence whose outer polytope excludes x is infeasible there and its QP is skipped.
    Ties are broken towards the first sequence in lexicographic order.
    """

    name = "enumeration"
    #: cheaper than the LP prefilters of MapBuilder, which it makes redundant
    cheap = True
    outer_bound_pays = True
    uses_incumbents = False    # every sequence's QP is solved

    def __init__(self, problem, limit: int = ENUMERATION_LIMIT, progress=None):
        sys_ = problem.system
        s, N = sys_.n_modes, problem.N
        if s ** N > limit:
            raise ValueError(f"enumeration oracle: {s}^{N} = {s ** N} mode sequences exceed the "
                             f"limit {limit}; use the MIQP oracle")
        self.problem = problem
        dirs = _outer_directions(problem)
        self.lp_count = 0
        self.qps, outer_b = [], []
        t0 = time.perf_counter()
        for count, z in enumerate(itertools.product(range(s), repeat=N)):
            if progress is not None and count % 64 == 0:
                progress(count, s ** N)
            qp = condense(problem, z)
            lifted = LiftedPolytope(qp, margin=0.0)
            h = []
            for a in dirs:
                st, x = lifted.argmax(a)
                if st == "infeasible":
                    h = None
                    break
                h.append(a @ x if st == "optimal" else np.inf)
            self.lp_count += lifted.stats.lps
            lifted.reset()         # frees the HiGHS model (thousands of sequences)
            if h is None:          # X_f^z is empty: the sequence is never feasible
                continue
            self.qps.append(qp)
            outer_b.append(h)
        if progress is not None:
            progress(s ** N, s ** N)
        self.setup_time_s = time.perf_counter() - t0
        self.n_sequences = s ** N
        self.outer_A = dirs
        self.outer_b = np.array(outer_b).reshape(len(self.qps), len(dirs)) + 1e-7

    def _maybe_feasible(self, x) -> np.ndarray:
        """Indices into ``qps`` whose outer polytope contains x."""
        return np.flatnonzero(np.all(self.outer_A @ x <= self.outer_b, axis=1))

    def __call__(self, x, incumbents=()) -> OracleResult:
        from .qp import solve_condensed

        t0 = time.perf_counter()
        x = np.asarray(x, dtype=float)
        best, best_cost = None, np.inf
        for k in self._maybe_feasible(x):
            sol = solve_condensed(self.qps[k], x)
            if sol.solved and sol.cost < best_cost - 1e-12:
                best, best_cost = self.qps[k].z, sol.cost
        dt = time.perf_counter() - t0
        if best is None:
            return OracleResult("infeasible", None, np.inf, dt, "no mode sequence is feasible")
        return OracleResult("optimal", best, best_cost, dt)

    def feasible_sequences(self, x) -> list:
        """0-based indices (into ``qps``) of every sequence whose QP is feasible at x."""
        from .qp import solve_condensed

        x = np.asarray(x, dtype=float)
        return [int(k) for k in self._maybe_feasible(x) if solve_condensed(self.qps[k], x).solved]

    def describe(self) -> dict:
        return {"oracle": "enumeration", "sequences": self.n_sequences,
                "nonempty_sequences": len(self.qps), "setup_time_s": self.setup_time_s,
                "setup_lps": self.lp_count}

    def worker_spec(self) -> None:
        return None            # faster than the traffic to a worker


def _outer_directions(problem) -> np.ndarray:
    """Unit directions of the enumeration's outer polytopes: the 2n axes and (n > 1) 2n diagonal
    and anti-diagonal directions of neighbouring coordinates, in sample-box units."""
    n = problem.system.n
    scale = (np.ones(n) if problem.sample_box is None
             else 0.5 * (problem.sample_box[1] - problem.sample_box[0]))
    dirs = [np.eye(n), -np.eye(n)]
    if n > 1:
        diag = np.array([np.roll(np.r_[1.0, 1.0, np.zeros(n - 2)], k) for k in range(n)])
        anti = np.array([np.roll(np.r_[1.0, -1.0, np.zeros(n - 2)], k) for k in range(n)])
        dirs += [diag, -diag, anti, -anti] if n > 2 else [diag[:1], -diag[:1], anti[:1], -anti[:1]]
    dirs = np.vstack(dirs) / scale          # a'x in sample-box units
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


class FunctionOracle:
    """A plain function x -> OracleResult as an Oracle (tests, experiments): no incumbents, not
    distributable; ``cheap`` as for Oracle; ``description``: what ``describe()`` returns."""

    name = "function"
    uses_incumbents = False
    outer_bound_pays = True

    def __init__(self, fn: Callable, cheap: bool = False, description: Optional[dict] = None):
        self.fn, self.cheap = fn, bool(cheap)
        self.description = dict(description or {})

    def __call__(self, x, incumbents=()) -> OracleResult:
        return self.fn(x)

    def describe(self) -> dict:
        return dict(self.description)

    def worker_spec(self) -> None:
        return None


def make_oracle(problem, kind="auto", formulation=None, solver=None, time_limit=None,
                progress=None) -> Oracle:
    """``kind``: "miqp", "enumeration", or "auto" (enumeration when s^N <= ENUMERATION_LIMIT).
    ``progress(done, total)`` is called during a long set-up (the enumeration's LPs)."""
    if kind == "auto":
        kind = "enumeration" if problem.system.n_modes ** problem.N <= ENUMERATION_LIMIT else "miqp"
    if kind == "enumeration":
        return EnumerationOracle(problem, progress=progress)
    if kind == "miqp":
        return MiqpOracle(problem, formulation, solver, time_limit)
    raise ValueError(f"unknown oracle {kind!r}; use auto, miqp or enumeration")


def check_oracle(oracle) -> Oracle:
    """``oracle`` if it implements Oracle, else a TypeError that says what is missing."""
    if not isinstance(oracle, Oracle):
        missing = [m for m in ("name", "cheap", "outer_bound_pays", "uses_incumbents",
                               "describe", "worker_spec") if not hasattr(oracle, m)]
        raise TypeError(f"the oracle {oracle!r} lacks {', '.join(missing)} of "
                        f"modemap.oracles.Oracle; wrap a function x -> OracleResult in "
                        f"modemap.oracles.FunctionOracle(fn)")
    return oracle
