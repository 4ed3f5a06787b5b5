"""Coverage of the feasible set X_f (Algorithm 2): building the mode-sequence map.

For each sample x drawn uniformly (seeded) in ``problem.sample_box``:
  1. covered: some stored inner approximation contains x            -> reject (vectorized test)
  2. no domain admits x (no u, no mode with (x, u) in D_i; LPs)       -> reject
  3. the convex-hull relaxation of (2) is infeasible at x              -> reject (exact: a
     relaxation; first an outer polytope of the relaxation's feasible set, then one LP)
  4. the oracle (exact hybrid MPC) says (2) is infeasible              -> reject
  5. otherwise grow the inner approximation of X_f^{z*(x)} until it contains x (Algorithm 3;
     Algorithm 4 when z*(x) is new).
Steps 2-3 only save oracle calls: both are necessary conditions for feasibility of (2). Their LPs
run only in front of an expensive oracle (the MIQP); the vectorized outer-polytope part of step 3
always runs.

The result does not depend on how samples are batched: a batch is tested against the map as it
was at the start of the batch, and every later sample of the batch is re-tested against the
approximations that changed since. Sample j is the same for a given seed however the build is cut
(batches of BATCH_SIZE samples from numpy's default_rng(seed)), so a resumed build continues the
same stream. Checkpoints are complete maps written atomically (map_file.write_map).
"""
from __future__ import annotations

import datetime
import itertools
import time
from dataclasses import dataclass, field, fields
from typing import Callable, Optional

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

from . import __version__
from .condensing import condense
from .inner_approximation import (ApproximationStats, DegenerateSetError, InnerApproximation,
                                  LiftedPolytope, CONTAINS_TOL, resolve_form)
from .map_file import ModeSequenceMap, RegionStack, StoredSequence, write_map
from .polytope import Polytope

BATCH_SIZE = 1024
#: The enumeration oracle is used by "auto" when s^N is at most this.
ENUMERATION_LIMIT = 4096


# oracles ----------------------------------------------------------------------------------
@dataclass
class OracleResult:
    status: str            # "optimal" | "infeasible" | "time_limit" | "error"
    z: Optional[tuple]     # 0-based mode sequence (also with "time_limit" when an incumbent exists)
    cost: float
    solve_time_s: float
    message: str = ""


class MiqpOracle:
    """z*(x) from the exact MIQP (modemap.hybrid_mpc.solve_miqp)."""

    name = "miqp"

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

    def __init__(self, problem, limit: int = ENUMERATION_LIMIT, progress=None):
        sys_ = problem.system
        s, N, n = sys_.n_modes, problem.N, sys_.n
        if s ** N > limit:
            raise ValueError(f"enumeration oracle: {s}^{N} = {s ** N} mode sequences exceed the "
                             f"limit {limit}; use the MIQP oracle")
        self.problem = problem
        scale = (np.ones(n) if problem.sample_box is None
                 else 0.5 * (problem.sample_box[1] - problem.sample_box[0]))
        dirs = [np.eye(n), -np.eye(n)]
        if n > 1:
            diag = np.array([np.roll(np.r_[1.0, 1.0, np.zeros(n - 2)], k) for k in range(n)])
            anti = np.array([np.roll(np.r_[1.0, -1.0, np.zeros(n - 2)], k) for k in range(n)])
            dirs += [diag, -diag, anti, -anti] if n > 2 else [diag[:1], -diag[:1], anti[:1], -anti[:1]]
        dirs = np.vstack(dirs) / scale          # a'x in sample-box units
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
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
            lifted._model = None   # free the HiGHS model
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

    def __call__(self, x, incumbents=()) -> OracleResult:
        # incumbents are not needed: every sequence's QP is solved
        from .qp import solve_condensed

        t0 = time.perf_counter()
        x = np.asarray(x, dtype=float)
        maybe = np.all(self.outer_A @ x <= self.outer_b, axis=1)
        best, best_cost = None, np.inf
        for k in np.flatnonzero(maybe):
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
        maybe = np.all(self.outer_A @ x <= self.outer_b, axis=1)
        return [int(k) for k in np.flatnonzero(maybe) if solve_condensed(self.qps[k], x).solved]

    def describe(self) -> dict:
        return {"oracle": "enumeration", "sequences": self.n_sequences,
                "nonempty_sequences": len(self.qps), "setup_time_s": self.setup_time_s,
                "setup_lps": self.lp_count}


def make_oracle(problem, kind="auto", formulation=None, solver=None, time_limit=None,
                progress=None):
    """``kind``: "miqp", "enumeration", or "auto" (enumeration when s^N <= ENUMERATION_LIMIT).
    ``progress(done, total)`` is called during a long set-up (the enumeration's LPs)."""
    if kind == "auto":
        kind = "enumeration" if problem.system.n_modes ** problem.N <= ENUMERATION_LIMIT else "miqp"
    if kind == "enumeration":
        return EnumerationOracle(problem, progress=progress)
    if kind == "miqp":
        return MiqpOracle(problem, formulation, solver, time_limit)
    raise ValueError(f"unknown oracle {kind!r}; use auto, miqp or enumeration")


# necessary conditions for feasibility ------------------------------------------------------------
class FeasibilityFilter:
    """Cheap tests that reject states at which (2) is certainly infeasible.

    - ``admitted(x)``: some mode i and input u with (x, u) in D_i (one small LP per mode).
    - ``relaxation_feasible(x)``: the LP relaxation of the convex-hull formulation of (2) (per step,
      (x_t, u_t, x_{t+1}) in the convex hull of the modes' graphs; x_N in X_g) is feasible.
    - ``outer_rejects(X)``: vectorized test against an outer polytope of that relaxation's feasible
      set, from its support function in a fixed set of directions (computed once, 2n + 8n LPs).
    """

    def __init__(self, problem, rng: np.random.Generator, n_random_directions: Optional[int] = None,
                 outer_bound: bool = True):
        sys_ = problem.system
        n, m, N, s = sys_.n, sys_.m, problem.N, sys_.n_modes
        self.n, self.m = n, m
        self.lp_count, self.lp_time_s = 0, 0.0
        self.domains = [(md.domain.A[:, :n], md.domain.A[:, n:], md.domain.b) for md in sys_.modes]
        # relaxation LP: per (t, i) block [x^i_t (n), u^i_t (m), lam^i_t (1)], then x_0..x_N
        blk = n + m + 1
        nv = N * s * blk + (N + 1) * n
        xo = N * s * blk
        self.nv, self.x0_slice = nv, slice(xo, xo + n)
        Aub, bub, Aeq, beq = [], [], [], []
        for t in range(N):
            sum_x = sparse.lil_matrix((n, nv))
            nxt = sparse.lil_matrix((n, nv))
            lam = sparse.lil_matrix((1, nv))
            rhs_next = np.zeros(n)
            for i, md in enumerate(sys_.modes):
                o = (t * s + i) * blk
                D = md.domain
                row = sparse.lil_matrix((D.A.shape[0], nv))
                row[:, o:o + n + m] = D.A
                row[:, o + n + m] = -D.b.reshape(-1, 1)
                Aub.append(row)
                bub.append(np.zeros(D.A.shape[0]))
                sum_x[:, o:o + n] = np.eye(n)
                nxt[:, o:o + n] = -md.A
                nxt[:, o + n:o + n + m] = -md.B
                nxt[:, o + n + m] = -md.c.reshape(-1, 1)
                lam[0, o + n + m] = 1.0
            sum_x[:, xo + t * n:xo + (t + 1) * n] = -np.eye(n)
            nxt[:, xo + (t + 1) * n:xo + (t + 2) * n] = np.eye(n)
            Aeq += [sum_x, nxt, lam]
            beq += [np.zeros(n), rhs_next, np.ones(1)]
        Xg = problem.terminal_set
        row = sparse.lil_matrix((Xg.A.shape[0], nv))
        row[:, xo + N * n:xo + (N + 1) * n] = Xg.A
        Aub.append(row)
        bub.append(Xg.b)
        self.A_ub = sparse.vstack(Aub).tocsr()
        self.b_ub = np.concatenate(bub)
        self.A_eq = sparse.vstack(Aeq).tocsr()
        self.b_eq = np.concatenate(beq)
        fix = sparse.lil_matrix((n, nv))
        fix[:, xo:xo + n] = np.eye(n)
        self.A_eq_fixed = sparse.vstack([self.A_eq, fix]).tocsr()
        self.bounds = [(0, None) if (k < xo and k % blk == blk - 1) else (None, None)
                       for k in range(nv)]
        # outer polytope of the relaxation's feasible set in x_0
        k = 8 * n if n_random_directions is None else n_random_directions
        dirs = np.vstack([np.eye(n), -np.eye(n), rng.standard_normal((k, n))])
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        if not outer_bound:
            dirs = dirs[:0]
        hs = []
        for a in dirs:
            c = np.zeros(nv)
            c[self.x0_slice] = -a
            res = self._lp(c, self.A_eq, self.b_eq)
            hs.append(np.inf if res.status != 0 else -res.fun)
        hs = np.array(hs)
        ok = np.isfinite(hs)
        self.outer_A, self.outer_b = dirs[ok], hs[ok] + 1e-7
        self.empty = bool(np.any([h == -np.inf for h in hs]))

    def _lp(self, c, A_eq, b_eq):
        t0 = time.perf_counter()
        res = linprog(c, A_ub=self.A_ub, b_ub=self.b_ub, A_eq=A_eq, b_eq=b_eq, bounds=self.bounds,
                      method="highs")
        self.lp_time_s += time.perf_counter() - t0
        self.lp_count += 1
        return res

    def outer_rejects(self, X) -> np.ndarray:
        X = np.atleast_2d(X)
        if self.outer_A.shape[0] == 0:
            return np.zeros(X.shape[0], dtype=bool)
        return np.any(X @ self.outer_A.T > self.outer_b, axis=1)

    def admitted(self, x) -> bool:
        for Fx, Gu, b in self.domains:
            t0 = time.perf_counter()
            res = linprog(np.zeros(self.m), A_ub=Gu, b_ub=b - Fx @ x, bounds=(None, None),
                          method="highs")
            self.lp_time_s += time.perf_counter() - t0
            self.lp_count += 1
            if res.status == 0:
                return True
        return False

    def relaxation_feasible(self, x) -> bool:
        res = self._lp(np.zeros(self.nv), self.A_eq_fixed, np.concatenate([self.b_eq, x]))
        # anything but a proof of infeasibility keeps the sample (the oracle decides)
        return res.status != 2


# sampling where a domain admits an input -----------------------------------------------------
class DomainSampler:
    """Which states of the sample box some domain admits: exists i, u with (x, u) in D_i.

    Per mode, rows of D_i without an input part are exact conditions on x; when no row couples x
    and u (and the input rows alone are feasible), they are the exact state projection of D_i.
    For the other modes an outer polytope of the projection (support functions in the axis
    directions and 2n seeded random ones, LPs at set-up) rejects cheaply, and one LP per mode
    decides what remains. Every decision is exact; the cheap tests only save LPs.
    """

    def __init__(self, problem, rng: np.random.Generator):
        sys_ = problem.system
        n, m = sys_.n, sys_.m
        self.n, self.m = n, m
        self.lp_count, self.lp_time_s = 0, 0.0
        self.modes = []
        dirs = np.vstack([np.eye(n), -np.eye(n), rng.standard_normal((2 * n, n))])
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        for md in sys_.modes:
            A, b = md.domain.A, md.domain.b
            F, G = A[:, :n], A[:, n:]
            x_only = np.all(np.abs(G) <= 1e-14, axis=1)
            u_only = np.all(np.abs(F) <= 1e-14, axis=1)
            coupled = ~(x_only | u_only)
            if np.any(u_only):
                res = self._lp(np.zeros(m), G[u_only], b[u_only])
                if res.status == 2:        # the input rows alone are infeasible: mode never admits
                    continue
            if not np.any(coupled):
                self.modes.append({"F": F[x_only], "b": b[x_only], "exact": True})
                continue
            # outer polytope of the projection: h(a) = max a'x over D_i
            hs = []
            for a in dirs:
                res = self._lp_full(np.concatenate([-a, np.zeros(m)]), A, b)
                if res.status == 2:
                    hs = None
                    break
                hs.append(-res.fun if res.status == 0 else np.inf)
            if hs is None:
                continue
            hs = np.array(hs)
            ok = np.isfinite(hs)
            self.modes.append({"F": np.vstack([F[x_only], dirs[ok]]),
                               "b": np.concatenate([b[x_only], hs[ok] + 1e-9]), "exact": False,
                               "Fx": F, "Gu": G, "bb": b})

    def _lp(self, c, A_ub, b_ub):
        t0 = time.perf_counter()
        res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=(None, None), method="highs")
        self.lp_time_s += time.perf_counter() - t0
        self.lp_count += 1
        return res

    _lp_full = _lp

    def admitted(self, X):
        """(mask, LPs, seconds) over the rows of X: admitted, and the LPs each row took."""
        X = np.atleast_2d(X)
        ok = np.zeros(X.shape[0], dtype=bool)
        lps = np.zeros(X.shape[0], dtype=int)
        secs = np.zeros(X.shape[0])
        maybe = []
        for md in self.modes:
            inside = np.all(X @ md["F"].T <= md["b"] + 1e-12, axis=1)
            if md["exact"]:
                ok |= inside
            else:
                maybe.append((md, inside))
        for j in np.flatnonzero(~ok):
            k0, t0 = self.lp_count, self.lp_time_s
            for md, inside in maybe:
                if inside[j]:
                    res = self._lp(np.zeros(self.m), md["Gu"], md["bb"] - md["Fx"] @ X[j])
                    if res.status == 0:
                        ok[j] = True
                        break
            lps[j], secs[j] = self.lp_count - k0, self.lp_time_s - t0
        return ok, lps, secs


# steps 2-4 of one sample, here or in a worker ------------------------------------------------
def _decide(filt, oracle, lp_prefilter, x, check_domains=True, incumbents=()):
    """(a rejection label or the oracle's OracleResult, filter LPs, their seconds)."""
    lps, t = filt.lp_count, filt.lp_time_s
    if lp_prefilter and check_domains and not filt.admitted(x):
        out = "outside_domains"
    elif lp_prefilter and not filt.relaxation_feasible(x):
        out = "relaxation_infeasible"
    else:
        out = oracle(x, incumbents) if incumbents else oracle(x)
    return out, filt.lp_count - lps, filt.lp_time_s - t


_WORKER: dict = {}


def _worker_decide(key, problem, spec, seed, lp_prefilter, check_domains, x, incumbents=()):
    """A Dask task: steps 2-4 at x. The filter and the oracle are set up once per worker process
    (``key`` names the build) and kept for the following tasks."""
    st = _WORKER.get(key)
    if st is None:
        _WORKER.clear()
        # the workers use the filter's LPs only (the vectorized outer bound runs in the loop)
        st = _WORKER[key] = (FeasibilityFilter(problem, np.random.default_rng([seed, 1]),
                                               outer_bound=False),
                             MiqpOracle(problem, *spec))
    return _decide(st[0], st[1], lp_prefilter, x, check_domains, incumbents)


class SchedulerError(RuntimeError):
    """The Dask scheduler given by --scheduler cannot be reached."""


class DaskPool:
    """Steps 2-4 of the coming samples on a dask.distributed cluster: a local one with
    ``workers`` single-threaded processes, or the scheduler at ``address``."""

    def __init__(self, problem, oracle, seed, lp_prefilter, check_domains, workers=1,
                 address=None, connect_timeout_s=10.0):
        import dataclasses
        import logging
        import uuid

        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise SchedulerError("Dask is not installed: pip install 'dask[distributed]' "
                                 "(tools/setup.sh installs it)") from None
        self.cluster = None
        if address is None:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address="127.0.0.1:0",  # no fixed port
                                        silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(address, timeout=f"{connect_timeout_s}s")
            except (OSError, TimeoutError, ValueError) as e:
                raise SchedulerError(f"cannot reach the Dask scheduler at {address}: "
                                     f"{type(e).__name__}: {e}") from None
        self.threads = max(1, sum(self.client.nthreads().values()))
        # a task not back after this long (a lost or stuck worker) is decided in the main process
        self.task_timeout_s = 60.0 + 3.0 * (oracle.time_limit or 60.0)
        prob = dataclasses.replace(problem, info={k: v for k, v in problem.info.items()
                                                  if not str(k).startswith("_")})
        self._problem = self.client.scatter(prob, broadcast=True, hash=False)
        self._args = (uuid.uuid4().hex, self._problem,
                      (oracle.formulation, oracle.solver, oracle.time_limit), seed,
                      lp_prefilter, check_domains)
        self.remote_failures = 0

    def submit(self, x, incumbents=()):
        return self.client.submit(_worker_decide, *self._args, x, list(incumbents), pure=False)

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


# the builder ------------------------------------------------------------------------------
@dataclass
class BuildStats:
    """Counts of Algorithm 2. samples = covered + outside_domains + relaxation_infeasible +
    infeasible + oracle_errors + grown + grow_incomplete + degenerate. With domain sampling,
    ``samples`` counts the states some domain admits and ``box_samples`` every state drawn from
    the sample box (the others are skipped); with box sampling the two are equal."""

    samples: int = 0
    box_samples: int = 0
    covered: int = 0
    outside_domains: int = 0
    relaxation_infeasible: int = 0
    infeasible: int = 0
    oracle_errors: int = 0
    oracle_time_limit: int = 0
    grown: int = 0
    grow_incomplete: int = 0
    facet_budget_limited: int = 0
    new_polytopes_for_budget: int = 0
    degenerate: int = 0
    oracle_calls: int = 0
    oracle_time_s: float = 0.0
    filter_lps: int = 0
    filter_time_s: float = 0.0
    sampling_lps: int = 0
    sampling_time_s: float = 0.0
    membership_time_s: float = 0.0
    wall_time_s: float = 0.0

    def to_json(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_json(cls, obj) -> "BuildStats":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in obj.items() if k in names})


#: Labels of ``MapBuilder.record`` (one per processed sample).
LABELS = ("covered", "outside_domains", "relaxation_infeasible", "infeasible", "oracle_error",
          "grown", "grow_incomplete", "degenerate")

#: Default facet budget per polytope. Measured on the humanoid (docs/benchmarks.md): the map's
#: total facets (its size, and the online membership cost) hardly depend on the budget from 1024
#: on, while coverage rises with it; the budget caps the size of one polytope and the cost of
#: one hull (~35 ms at 4096 facets in 8-D) against the O(k^4) explosion of the hull of k points.
DEFAULT_FACET_BUDGET = 4096


#: Stored sequences handed to the exact MIQP as incumbents (the nearest entries to the sample).
DEFAULT_INCUMBENTS = 4

#: Vertex form: support points in random directions added after each growth, per state
#: dimension (MapBuilder's default support_points = this x n).
SUPPORT_POINTS_PER_DIM = 2

#: Polytopes of one sequence tried for growth before another one is started.
GROW_TRIES = 2


def default_facet_budget(n: int) -> int:
    """The facet budget when none is given (the same in every dimension; in 2-D or 3-D it is
    never reached)."""
    return DEFAULT_FACET_BUDGET


@dataclass
class _Entry:
    z: tuple
    approx: InnerApproximation
    proven: bool = True      # some sample that grew it had a proven-optimal oracle answer
    full: bool = False       # its growth hit the facet budget: not grown any more


class BuildInterrupted(KeyboardInterrupt):
    """SIGINT / SIGTERM / SIGHUP during a build (raised between two samples; the checkpoint is
    written before it leaves ``run``)."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def _strip_times(obj):
    """Metadata without timings and timestamps (``--reproducible``)."""
    if isinstance(obj, dict):
        return {k: _strip_times(v) for k, v in obj.items()
                if not (k.endswith("_time_s") or k == "created" or k == "setup_time_s")}
    return obj


class MapBuilder:
    """Algorithm 2 for one MpcProblem. ``run(total_samples)`` processes samples until
    ``total_samples`` have been drawn in all (so a resumed builder continues where it stopped).

    ``sampling``: "domains" (default: only states that some domain admits are samples; the box
    draws that no domain admits are skipped and counted in ``box_samples``) or "box" (every draw
    of the sample box is a sample; step 2 rejects those outside the domains).
    ``facet_budget``: most facets per polytope (None: DEFAULT_FACET_BUDGET; 0: unbounded).
    A sequence whose polytope cannot grow within the budget gets another polytope, seeded at the
    sample; the map then holds several entries with that mode sequence.
    """

    def __init__(self, problem, seed: int = 0, oracle: Optional[Callable] = None,
                 record: bool = False, metadata: Optional[dict] = None,
                 lp_prefilter: Optional[bool] = None, sampling: str = "domains",
                 facet_budget: Optional[int] = None, reproducible: bool = False, phases=None,
                 form: Optional[str] = None, incumbents: int = DEFAULT_INCUMBENTS,
                 support_points: Optional[int] = None):
        from .progress import Phases

        if problem.sample_box is None:
            raise ValueError(f"system {problem.name!r} defines no sample_box to sample from")
        if sampling not in ("domains", "box"):
            raise ValueError(f"sampling must be 'domains' or 'box', got {sampling!r}")
        if facet_budget is not None and int(facet_budget) < 0:
            raise ValueError(f"facet budget must be >= 0 (0: unbounded), got {facet_budget}")
        if facet_budget is not None and 0 < int(facet_budget) < problem.n + 1:
            raise ValueError(f"facet budget {facet_budget} is below n + 1 = {problem.n + 1}, the "
                             f"facets of a simplex")
        self.problem = problem
        self.seed = int(seed)
        self.phases = phases if phases is not None else Phases(enabled=False)
        self.oracle = oracle if oracle is not None else make_oracle(problem)
        self.sampling = sampling
        self.form = resolve_form(form, problem.n)
        self.facet_budget = (default_facet_budget(problem.n) if facet_budget is None
                             else (int(facet_budget) or None))
        if self.form == "vertices":
            self.facet_budget = None        # no facets are computed
        if int(incumbents) < 0:
            raise ValueError(f"incumbents must be >= 0, got {incumbents}")
        self.n_incumbents = int(incumbents)
        if support_points is None:
            support_points = SUPPORT_POINTS_PER_DIM * problem.n
        if int(support_points) < 0:
            raise ValueError(f"support_points must be >= 0, got {support_points}")
        self.support_points = int(support_points)
        # incumbents of the samples of the current batch, by box-draw index: computed when the
        # batch begins (serial and Dask builds alike) and saved in checkpoints
        self._incumbents: dict = {}
        self.reproducible = bool(reproducible)
        self.entries: list[_Entry] = []
        self.index: dict[tuple, list] = {}
        self.lifted: dict[tuple, LiftedPolytope] = {}
        self.stats = BuildStats()
        self.approx_stats = ApproximationStats()
        # the LP tests of steps 2-3 pay only when the oracle is expensive; the vectorized outer
        # bound of the relaxation (10 n LPs at set-up) also serves the cheap enumeration oracle
        self.lp_prefilter = (not getattr(self.oracle, "cheap", False)) if lp_prefilter is None \
            else bool(lp_prefilter)
        use_outer = self.lp_prefilter or not isinstance(self.oracle, MiqpOracle)
        with self.phases.phase("prefilter set-up"):
            self.filter = FeasibilityFilter(problem, np.random.default_rng([self.seed, 1]),
                                            outer_bound=use_outer)
        self.sampler = None
        if sampling == "domains":
            with self.phases.phase("sampler set-up"):
                self.sampler = DomainSampler(problem, np.random.default_rng([self.seed, 3]))
        self.setup_lps = self.filter.lp_count + (self.sampler.lp_count if self.sampler else 0)
        self.samples_done = 0
        self.box_done = 0
        self.record = record
        self.recorded_x: list = []
        self.recorded_label: list = []
        self.metadata_extra = dict(metadata or {})
        self._stack_dirty = True
        self._pending_signal = None
        self.speculative_tasks = 0
        self.remote_failures = 0

    # resuming ----------------------------------------------------------------------------
    @classmethod
    def resume(cls, mmap: ModeSequenceMap, problem, oracle=None, record=False,
               **kwargs) -> "MapBuilder":
        """Continue a build from a map written by ``to_map`` (e.g. a checkpoint). Sampling mode,
        facet budget and seed come from the map."""
        meta = mmap.metadata
        build = meta.get("build")
        if not isinstance(build, dict) or "samples_done" not in build:
            raise ValueError("cannot resume: the map has no build record (was it written by "
                             "'modemap build'?)")
        _check_same_problem(mmap.problem, problem)
        kwargs.setdefault("sampling", build.get("sampling", "box"))
        kwargs.setdefault("facet_budget", build.get("facet_budget", 0) or 0)
        kwargs.setdefault("form", build.get("form", "halfspaces"))
        kwargs.setdefault("incumbents", build.get("incumbents", 0))
        kwargs.setdefault("support_points", build.get("support_points", 0))
        b = cls(problem, seed=meta.get("seed", 0), oracle=oracle, record=record, **kwargs)
        b.samples_done = int(build["samples_done"])
        b.box_done = int(build.get("box_samples_done", b.samples_done))
        b._incumbents = {int(i): [tuple(int(m) for m in z) for z in zs]
                         for i, zs in build.get("pending_incumbents", {}).items()}
        b.stats = BuildStats.from_json(meta.get("stats", {}))
        b.stats.box_samples = b.box_done
        saved = meta.get("approximation_stats", {})
        unproven = set(int(k) for k in build.get("unproven_polytopes", []))
        full = set(int(k) for k in build.get("full_polytopes", []))
        with b.phases.phase("resume", total=len(mmap.sequences), unit="polytopes") as ph:
            for k, s in enumerate(mmap.sequences):
                b._add_entry(tuple(s.z), InnerApproximation.from_vertices(
                    b._lifted(tuple(s.z)), s.vertices, facet_budget=b.facet_budget,
                    form="vertices" if s.region is None else "halfspaces"),
                    proven=k not in unproven)
                b.entries[k].full = k in full
                ph.update(k + 1)
        # the counts of the stored build, not those of re-reading its hulls
        b.approx_stats.__init__(**{f.name: saved.get(f.name, 0) for f in fields(ApproximationStats)})
        return b

    def _lifted(self, z) -> LiftedPolytope:
        lp = self.lifted.get(z)
        if lp is None:
            lp = self.lifted[z] = LiftedPolytope(condense(self.problem, z), stats=self.approx_stats)
        return lp

    def _add_entry(self, z, approx, proven=True) -> int:
        k = len(self.entries)
        self.entries.append(_Entry(z, approx, proven))
        self.index.setdefault(z, []).append(k)
        self._stack_dirty = True
        return k

    # membership ---------------------------------------------------------------------------
    def _stack(self) -> RegionStack:
        """Every approximation (either form) for membership, rebuilt when one has changed."""
        if self._stack_dirty:
            self._regions = RegionStack(
                [StoredSequence(e.z, None if e.approx.D is None else Polytope(e.approx.D, e.approx.d),
                                e.approx.vertices) for e in self.entries],
                self.problem.n)
            self._stack_dirty = False
        return self._regions

    def covered_mask(self, X, tol: float = CONTAINS_TOL) -> np.ndarray:
        """For each row of X: is it inside some stored approximation?"""
        return self._stack().covered(X, tol)

    def containing(self, x, tol: float = CONTAINS_TOL) -> list:
        """Indices of the stored entries whose approximation contains x (both forms)."""
        return self._stack().containing(np.asarray(x, dtype=float), tol)

    def incumbents_at(self, X) -> list:
        """For each row x of X: the mode sequences of the ``incumbents`` stored entries with the
        vertex nearest to x (in the sample box scaled to a cube; one vectorized pass over all
        vertices). They only seed the exact MIQP's bound: its answer does not depend on them.
        Called for the oracle-bound samples of a batch when the batch begins, so that a Dask
        build (which decides samples ahead of the loop), a serial one and a resumed one hand the
        oracle the same incumbents."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if self.n_incumbents == 0 or not self.entries or not isinstance(self.oracle, MiqpOracle):
            return [[] for _ in X]
        lo, hi = self.problem.sample_box
        scale = 1.0 / np.maximum(hi - lo, 1e-12)
        V = np.vstack([e.approx.vertices for e in self.entries]) * scale
        starts = np.cumsum([0] + [len(e.approx.vertices) for e in self.entries[:-1]])
        out = []
        for x in X * scale:
            d2 = np.minimum.reduceat(np.sum((V - x) ** 2, axis=1), starts)
            zs = []
            for k in np.argsort(d2, kind="stable"):
                z = self.entries[int(k)].z
                if z not in zs:
                    zs.append(z)
                if len(zs) == self.n_incumbents:
                    break
            out.append(zs)
        return out

    # Algorithm 2 ---------------------------------------------------------------------------
    def _box(self, start: int, count: int) -> np.ndarray:
        """Box draws start .. start+count-1: batches of BATCH_SIZE from default_rng(seed)."""
        lo, hi = self.problem.sample_box
        first_batch = start // BATCH_SIZE
        last_batch = (start + count - 1) // BATCH_SIZE
        rng = np.random.default_rng(self.seed)
        out = []
        for k in range(last_batch + 1):
            batch = rng.uniform(lo, hi, size=(BATCH_SIZE, lo.size))
            if k >= first_batch:
                out.append(batch)
        allx = np.vstack(out)
        off = start - first_batch * BATCH_SIZE
        return allx[off:off + count]

    def _label(self, x, label):
        if self.record:
            self.recorded_x.append(np.array(x))
            self.recorded_label.append(label)

    def _dirty_contains(self, x, dirty: set) -> bool:
        return any(self.entries[k].approx.contains(x) for k in dirty)

    def _decide(self, x, incumbents=()):
        """Steps 2-4 at an uncovered sample: (label or OracleResult, LPs, seconds)."""
        return _decide(self.filter, self.oracle, self.lp_prefilter, x,
                       check_domains=self.sampler is None, incumbents=incumbents)

    def _process(self, x, dirty: set, decided=None, incumbents=()) -> str:
        st = self.stats
        if self._dirty_contains(x, dirty):
            st.covered += 1
            return "covered"
        res, lps, t_lp = self._decide(x, incumbents) if decided is None else decided
        st.filter_lps += lps
        st.filter_time_s += t_lp
        if isinstance(res, str):
            setattr(st, res, getattr(st, res) + 1)
            return res
        st.oracle_calls += 1
        st.oracle_time_s += res.solve_time_s
        if res.status == "infeasible":
            st.infeasible += 1
            return "infeasible"
        if res.z is None or res.status not in ("optimal", "time_limit"):
            st.oracle_errors += 1
            return "oracle_error"
        # a time-limited incumbent is a feasible sequence (coverage stays sound) but not proven
        # optimal: counted, and its polytopes are marked in the map (build.unproven_polytopes)
        proven = res.status == "optimal"
        if not proven:
            st.oracle_time_limit += 1
        z = tuple(int(i) for i in res.z)
        pieces = self.index.get(z, [])
        outcome = None
        # grow the nearest polytope of z that has room (at most GROW_TRIES of them); a polytope
        # whose growth hit the facet budget is full and no longer grown
        open_ = sorted((j for j in pieces if not self.entries[j].full),
                       key=lambda j: (self.entries[j].approx.violation(x), j))
        for k in open_[:GROW_TRIES]:
            outcome = self.entries[k].approx.grow(x, x_feasible=True)
            dirty.add(k)
            self._stack_dirty = True
            if outcome != "facet_budget":
                break
            self.entries[k].full = True
        if not pieces:              # Algorithm 4
            try:
                approx = InnerApproximation.initialize(
                    self._lifted(z), x, np.random.default_rng([self.seed, 2, *z]),
                    facet_budget=self.facet_budget, form=self.form)
            except DegenerateSetError:
                st.degenerate += 1
                return "degenerate"
            k = self._add_entry(z, approx, proven)
            outcome = approx.grow(x, x_feasible=True)
            dirty.add(k)
            if outcome == "facet_budget":
                self.entries[k].full = True
        if outcome in (None, "facet_budget"):
            # another polytope of z: a simplex around the sample
            st.new_polytopes_for_budget += 1
            lo, hi = self.problem.sample_box
            n_pieces = len(self.index.get(z, []))
            try:
                approx = InnerApproximation.around(
                    self._lifted(z), x, np.random.default_rng([self.seed, 2, *z, n_pieces]),
                    scale=0.5 * (hi - lo), facet_budget=self.facet_budget, form=self.form)
            except DegenerateSetError:
                st.degenerate += 1
                return "degenerate"
            k = self._add_entry(z, approx, proven)
            outcome = approx.grow(x, x_feasible=True)
            dirty.add(k)
        self.entries[k].proven |= proven
        if outcome == "contained":
            self._expand(k)
            st.grown += 1
            return "grown"
        if outcome == "facet_budget":
            st.facet_budget_limited += 1
        st.grow_incomplete += 1
        return "grow_incomplete"

    def _expand(self, k):
        """``support_points`` more vertices for entry k after a growth: argmax a'y over C_z for
        random directions a, uniform on the sphere of the sample box scaled to a cube (seeded by
        the sample count: a resumed build draws the same). Each is a true point of X_f^z, so the
        region stays sound and approaches X_f^z with fewer oracle calls (vertex form only: in
        halfspace form every vertex costs a hull)."""
        e = self.entries[k]
        if self.support_points == 0 or e.approx.form != "vertices":
            return
        lo, hi = self.problem.sample_box
        rng = np.random.default_rng([self.seed, 4, self.samples_done])
        lifted = e.approx.lifted
        lifted.reset()
        for _ in range(self.support_points):
            a = rng.standard_normal(self.problem.n) / (0.5 * (hi - lo))
            st, y = lifted.argmax(a / np.linalg.norm(a))
            if st == "optimal" and not e.approx.contains(y):
                e.approx._add_vertex(y)
                self.approx_stats.support_points += 1
        self._stack_dirty = True

    def _install_signals(self):
        """SIGINT, SIGTERM and SIGHUP stop the build at the end of the sample being processed
        (BuildInterrupted is raised there, and the checkpoint then holds a map between two
        samples, from which --resume continues bit for bit); a second signal stops it at once.
        Only in the main thread."""
        import signal
        import threading

        self._pending_signal = None
        if threading.current_thread() is not threading.main_thread():
            return {}

        def handler(signum, frame):
            if self._pending_signal is None:
                self._pending_signal = signum
            else:
                raise BuildInterrupted(signum)

        old = {}
        for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
            old[sig] = signal.signal(sig, handler)
        return old

    @staticmethod
    def _restore_signals(old):
        import signal

        for sig, h in old.items():
            signal.signal(sig, h)

    def _write_checkpoint(self, path, total_samples):
        """Write the map; signals wait until the file is complete (it is renamed into place)."""
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            mask = {signal.SIGTERM, signal.SIGHUP, signal.SIGINT}
            signal.pthread_sigmask(signal.SIG_BLOCK, mask)
            try:
                write_map(self.to_map(total_samples), path)
            finally:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, mask)
        else:
            write_map(self.to_map(total_samples), path)

    def run(self, total_samples: int, progress: bool = False, checkpoint: Optional[str] = None,
            checkpoint_every_s: float = 30.0, batch_size: int = BATCH_SIZE,
            workers: int = 1, scheduler: Optional[str] = None) -> BuildStats:
        """Process samples until ``total_samples`` have been drawn. With ``checkpoint`` a complete
        map is written there (atomically) every ``checkpoint_every_s`` seconds (between two
        samples) and at the end; on SIGINT, SIGTERM or SIGHUP the map of the samples processed so
        far is written, then BuildInterrupted (a KeyboardInterrupt) is raised. ``workers`` > 1 or
        a ``scheduler`` address (MIQP oracle only) runs steps 2-4 of the coming uncovered samples
        on a Dask cluster while the loop applies their results in sample order: the same map."""
        total_samples = int(total_samples)
        if total_samples < 0:
            raise ValueError(f"--samples must be >= 0, got {total_samples}")
        workers = max(1, int(workers))
        pool = None
        if workers > 1 or scheduler:
            if not isinstance(self.oracle, MiqpOracle):
                raise ValueError("--workers > 1 and --scheduler need the MIQP oracle (--oracle "
                                 "miqp; the enumeration oracle is faster than the traffic)")
            with self.phases.phase("starting Dask workers" if scheduler is None
                                   else f"connecting to {scheduler}"):
                pool = DaskPool(self.problem, self.oracle, self.seed, self.lp_prefilter,
                                self.sampler is None, workers=workers, address=scheduler)
        old_signals = self._install_signals()
        t_start = time.perf_counter()
        wall0 = self.stats.wall_time_s
        last_ckpt = [t_start]

        def maybe_checkpoint():
            if checkpoint and time.perf_counter() - last_ckpt[0] >= checkpoint_every_s:
                self.stats.wall_time_s = wall0 + time.perf_counter() - t_start
                self._write_checkpoint(checkpoint, total_samples)
                last_ckpt[0] = time.perf_counter()

        try:
            with self.phases.phase("sampling", total=total_samples, unit="samples") as ph:
                ph.update(min(self.samples_done, total_samples))
                while self.samples_done < total_samples:
                    if self._pending_signal is not None:
                        raise BuildInterrupted(self._pending_signal)
                    self._run_chunk(total_samples, batch_size, pool, ph, maybe_checkpoint)
                    self.stats.wall_time_s = wall0 + time.perf_counter() - t_start
        except KeyboardInterrupt:
            self.stats.wall_time_s = wall0 + time.perf_counter() - t_start
            try:
                if checkpoint:
                    self._write_checkpoint(checkpoint, total_samples)
            finally:
                self._restore_signals(old_signals)
            raise
        finally:
            if pool is not None:
                self.remote_failures += pool.remote_failures
                pool.close()
        try:
            self.stats.wall_time_s = wall0 + time.perf_counter() - t_start
            if checkpoint:
                with self.phases.phase("writing the map"):
                    self._write_checkpoint(checkpoint, total_samples)
        finally:
            self._restore_signals(old_signals)
        if self._pending_signal is not None:     # arrived at the end: the map is complete
            raise BuildInterrupted(self._pending_signal)
        return self.stats

    def _run_chunk(self, total_samples, batch_size, pool, ph, maybe_checkpoint):
        """Up to ``batch_size`` box draws, in order, until the target. ``box_done`` and
        ``samples_done`` advance draw by draw, so the build can stop (and resume) between any two."""
        st = self.stats
        start = self.box_done
        # a chunk ends where its batch of batch_size draws ends (also after a resume mid-batch)
        X = self._box(start, batch_size - start % batch_size)
        if self.sampler is not None:
            in_domains, lps, t_lp = self.sampler.admitted(X)
        else:
            in_domains, lps, t_lp = np.ones(len(X), dtype=bool), np.zeros(len(X), int), np.zeros(len(X))
        t_mem = time.perf_counter()
        covered = np.zeros(len(X), dtype=bool)
        covered[in_domains] = self.covered_mask(X[in_domains])
        outer = self.filter.outer_rejects(X) & ~covered
        st.membership_time_s += time.perf_counter() - t_mem
        dirty: set = set()
        futures: dict = {}
        rows = np.flatnonzero(in_domains)[:total_samples - self.samples_done]
        todo = [int(j) for j in rows if not covered[j] and not outer[j]]
        if start % batch_size == 0:
            self._incumbents = dict(zip((start + j for j in todo),
                                        self.incumbents_at(X[todo]) if todo else []))
        incumbents = {j: self._incumbents.get(start + j, []) for j in todo}
        nxt = 0
        window = 0 if pool is None else 2 * pool.threads

        def top_up(current):
            nonlocal nxt
            while nxt < len(todo) and len(futures) < window + 1:
                j = todo[nxt]
                nxt += 1
                if j > current and self._dirty_contains(X[j], dirty):
                    continue               # already covered: no need to ask the oracle
                futures[j] = pool.submit(X[j], incumbents[j])

        last_bar = time.perf_counter()
        try:
            for j in range(len(X)):
                if self.samples_done >= total_samples:
                    break
                st.sampling_lps += int(lps[j])
                st.sampling_time_s += float(t_lp[j])
                if not in_domains[j]:
                    self.box_done = st.box_samples = start + j + 1
                    continue
                x = X[j]
                if covered[j]:
                    st.covered += 1
                    label = "covered"
                elif outer[j]:
                    st.relaxation_infeasible += 1
                    label = "relaxation_infeasible"
                else:
                    decided = None
                    if pool is not None:
                        top_up(j)
                        fut = futures.pop(j, None)
                        if fut is not None:
                            try:
                                decided = fut.result(timeout=pool.task_timeout_s)
                            except Exception:          # a lost worker: decide here (same answer)
                                pool.remote_failures += 1
                                fut.cancel()
                                decided = None
                    label = self._process(x, dirty, decided, incumbents.get(j, ()))
                self._label(x, label)
                self.samples_done = st.samples = self.samples_done + 1
                self.box_done = st.box_samples = start + j + 1
                if self._pending_signal is not None:
                    raise BuildInterrupted(self._pending_signal)
                if label not in ("covered", "relaxation_infeasible"):
                    now = time.perf_counter()
                    if now - last_bar >= 0.5:
                        ph.update(self.samples_done, self._postfix())
                        last_bar = now
                    maybe_checkpoint()
        finally:
            for f in futures.values():
                self.speculative_tasks += 1
                f.cancel()
        ph.update(self.samples_done, self._postfix())

    def _postfix(self) -> str:
        st = self.stats
        return (f"polytopes {len(self.entries)}, sequences {len(self.index)}, covered "
                f"{st.covered}, grown {st.grown}, MIQPs {st.oracle_calls}")

    # output -------------------------------------------------------------------------------
    def summary(self) -> dict:
        facets = [e.approx.n_facets for e in self.entries]
        verts = [len(e.approx.vertices) for e in self.entries]
        return {
            "sequences": len(self.index),
            "polytopes": len(self.entries),
            "facets_total": int(sum(facets)),
            "facets_max": int(max(facets, default=0)),
            "facets_mean": float(np.mean(facets)) if facets else 0.0,
            "vertices_total": int(sum(verts)),
            "facet_budget": self.facet_budget or 0,
            "form": self.form,
            "sampling": self.sampling,
            "unproven_polytopes": sum(1 for e in self.entries if not e.proven),
            **{k: v for k, v in self.stats.to_json().items()},
            "setup_lps": self.setup_lps,
            "speculative_tasks": self.speculative_tasks,
            "remote_failures": self.remote_failures,
            "approximation": self.approx_stats.to_json(),
            "oracle": self.oracle.describe() if hasattr(self.oracle, "describe") else {},
        }

    def to_map(self, target_samples: Optional[int] = None) -> ModeSequenceMap:
        lo, hi = self.problem.sample_box
        oracle_info = self.oracle.describe() if hasattr(self.oracle, "describe") else {}
        meta = {
            "system": self.problem.name,
            "seed": self.seed,
            "samples": self.samples_done,
            "tool_version": __version__,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "sample_box": {"lower": lo.tolist(), "upper": hi.tolist()},
            **({"sampling_period_s": self.problem.system.sampling_period}
               if self.problem.system.sampling_period else {}),
            "formulation": oracle_info.get("formulation", ""),
            "solver": oracle_info.get("solver", ""),
            "oracle": oracle_info,
            "stats": self.stats.to_json(),
            "approximation_stats": self.approx_stats.to_json(),
            "build": {"samples_done": self.samples_done,
                      "box_samples_done": self.box_done,
                      "target_samples": target_samples if target_samples is not None
                      else self.samples_done,
                      "complete": target_samples is None or self.samples_done >= target_samples,
                      "batch_size": BATCH_SIZE,
                      "sampling": self.sampling,
                      "facet_budget": self.facet_budget or 0,
                      "form": self.form,
                      "incumbents": self.n_incumbents,
                      "support_points": self.support_points,
                      "pending_incumbents": {str(i): [list(z) for z in zs]
                                             for i, zs in self._incumbents.items()
                                             if i >= self.box_done},
                      "unproven_polytopes": [k for k, e in enumerate(self.entries) if not e.proven],
                      "full_polytopes": [k for k, e in enumerate(self.entries) if e.full]},
            **self.metadata_extra,
        }
        if self.reproducible:
            meta = _strip_times(meta)
        seqs = [StoredSequence(e.z, e.approx.polytope(), e.approx.vertices) for e in self.entries]
        return ModeSequenceMap(self.problem, seqs, meta)


def _check_same_problem(stored, problem):
    """Refuse to resume a map built for another system or other MPC settings."""
    a, b = stored.system, problem.system
    why = None
    if (a.n, a.m, a.n_modes, stored.N) != (b.n, b.m, b.n_modes, problem.N):
        why = (f"dimensions differ (map: n={a.n}, m={a.m}, {a.n_modes} modes, N={stored.N}; "
               f"system: n={b.n}, m={b.m}, {b.n_modes} modes, N={problem.N})")
    else:
        for i, (ma, mb) in enumerate(zip(a.modes, b.modes), start=1):
            if not (np.allclose(ma.A, mb.A) and np.allclose(ma.B, mb.B) and np.allclose(ma.c, mb.c)
                    and ma.domain.A.shape == mb.domain.A.shape
                    and np.allclose(ma.domain.A, mb.domain.A) and np.allclose(ma.domain.b, mb.domain.b)):
                why = f"mode {i} differs"
                break
        else:
            for nm in ("Q", "R", "P"):
                if not np.allclose(getattr(stored, nm), getattr(problem, nm)):
                    why = f"{nm} differs"
            if stored.terminal_set.A.shape != problem.terminal_set.A.shape:
                why = "terminal set differs"
    if why:
        raise ValueError(f"cannot resume: the map was built for a different problem: {why}")


def build_map(problem, samples: int, seed: int = 0, oracle=None, progress: bool = False,
              checkpoint: Optional[str] = None, resume_from: Optional[ModeSequenceMap] = None,
              record: bool = False, workers: int = 1, scheduler: Optional[str] = None,
              phases=None, checkpoint_every_s: float = 30.0, **kwargs) -> MapBuilder:
    """Run Algorithm 2 and return the builder (``.to_map()``, ``.stats``, ``.summary()``).
    ``kwargs``: MapBuilder options (sampling, facet_budget, reproducible, lp_prefilter)."""
    if phases is None and progress:
        from .progress import Phases

        phases = Phases(prog="modemap build")
    if resume_from is not None:
        kwargs.pop("sampling", None)
        kwargs.pop("facet_budget", None)
        kwargs.pop("form", None)
        kwargs.pop("incumbents", None)
        kwargs.pop("support_points", None)
        b = MapBuilder.resume(resume_from, problem, oracle=oracle, record=record, phases=phases,
                              **kwargs)
    else:
        b = MapBuilder(problem, seed=seed, oracle=oracle, record=record, phases=phases, **kwargs)
    b.run(samples, checkpoint=checkpoint, workers=workers, scheduler=scheduler,
          checkpoint_every_s=checkpoint_every_s)
    return b
