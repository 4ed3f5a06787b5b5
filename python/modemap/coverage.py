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
                                  LiftedPolytope, CONTAINS_TOL)
from .map_file import ModeSequenceMap, StoredSequence, write_map
from .polytope import Polytope, PolytopeStack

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

    def __init__(self, problem, limit: int = ENUMERATION_LIMIT):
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
        for z in itertools.product(range(s), repeat=N):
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


def make_oracle(problem, kind="auto", formulation=None, solver=None, time_limit=None):
    """``kind``: "miqp", "enumeration", or "auto" (enumeration when s^N <= ENUMERATION_LIMIT)."""
    if kind == "auto":
        kind = "enumeration" if problem.system.n_modes ** problem.N <= ENUMERATION_LIMIT else "miqp"
    if kind == "enumeration":
        return EnumerationOracle(problem)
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

    def __init__(self, problem, rng: np.random.Generator, n_random_directions: Optional[int] = None):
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


def _decide(filt, oracle, lp_prefilter, x):
    if lp_prefilter and not filt.admitted(x):
        return "outside_domains"
    if lp_prefilter and not filt.relaxation_feasible(x):
        return "relaxation_infeasible"
    return oracle(x)


_WORKER = {}


def _worker_init(problem, spec, seed, lp_prefilter):
    _WORKER["filter"] = FeasibilityFilter(problem, np.random.default_rng([seed, 1]))
    _WORKER["oracle"] = MiqpOracle(problem, *spec)
    _WORKER["lp_prefilter"] = lp_prefilter


def _worker_decide(x):
    f = _WORKER["filter"]
    lps, t = f.lp_count, f.lp_time_s
    out = _decide(f, _WORKER["oracle"], _WORKER["lp_prefilter"], x)
    return out, f.lp_count - lps, f.lp_time_s - t


# the builder ------------------------------------------------------------------------------
@dataclass
class BuildStats:
    """Counts of Algorithm 2. samples = covered + outside_domains + relaxation_infeasible +
    infeasible + oracle_errors + grown + degenerate (+ not yet processed)."""

    samples: int = 0
    covered: int = 0
    outside_domains: int = 0
    relaxation_infeasible: int = 0
    infeasible: int = 0
    oracle_errors: int = 0
    oracle_time_limit: int = 0
    grown: int = 0
    grow_incomplete: int = 0
    degenerate: int = 0
    oracle_calls: int = 0
    oracle_time_s: float = 0.0
    filter_lps: int = 0
    filter_time_s: float = 0.0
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


@dataclass
class _Entry:
    z: tuple
    approx: InnerApproximation


class MapBuilder:
    """Algorithm 2 for one MpcProblem. ``run(total_samples)`` processes samples until
    ``total_samples`` have been drawn in all (so a resumed builder continues where it stopped)."""

    def __init__(self, problem, seed: int = 0, oracle: Optional[Callable] = None,
                 record: bool = False, metadata: Optional[dict] = None,
                 lp_prefilter: Optional[bool] = None):
        if problem.sample_box is None:
            raise ValueError(f"system {problem.name!r} defines no sample_box to sample from")
        self.problem = problem
        self.seed = int(seed)
        self.oracle = oracle if oracle is not None else make_oracle(problem)
        self.entries: list[_Entry] = []
        self.index: dict[tuple, int] = {}
        self.stats = BuildStats()
        self.approx_stats = ApproximationStats()
        self.filter = FeasibilityFilter(problem, np.random.default_rng([self.seed, 1]))
        self.stats.filter_lps, self.stats.filter_time_s = self.filter.lp_count, self.filter.lp_time_s
        self.samples_done = 0
        self.record = record
        self.recorded_x: list = []
        self.recorded_label: list = []
        self.metadata_extra = dict(metadata or {})
        self._stack_dirty = True
        # the LP tests of steps 2-3 pay only when the oracle is expensive (an MIQP)
        self.lp_prefilter = (not getattr(self.oracle, "cheap", False)) if lp_prefilter is None \
            else bool(lp_prefilter)

    # resuming ----------------------------------------------------------------------------
    @classmethod
    def resume(cls, mmap: ModeSequenceMap, problem, oracle=None, record=False) -> "MapBuilder":
        """Continue a build from a map written by ``to_map`` (e.g. a checkpoint)."""
        meta = mmap.metadata
        build = meta.get("build")
        if not isinstance(build, dict) or "samples_done" not in build:
            raise ValueError("cannot resume: the map has no build record (was it written by "
                             "'modemap build'?)")
        _check_same_problem(mmap.problem, problem)
        b = cls(problem, seed=meta.get("seed", 0), oracle=oracle, record=record)
        b.samples_done = int(build["samples_done"])
        b.stats = BuildStats.from_json(meta.get("stats", {}))
        b.stats.filter_lps += b.filter.lp_count            # this builder's outer-bound LPs
        b.stats.filter_time_s += b.filter.lp_time_s
        for s in mmap.sequences:
            lifted = LiftedPolytope(condense(problem, s.z), stats=b.approx_stats)
            b.index[tuple(s.z)] = len(b.entries)
            b.entries.append(_Entry(tuple(s.z), InnerApproximation.from_vertices(lifted, s.vertices)))
        return b

    # membership ---------------------------------------------------------------------------
    def _stack(self) -> PolytopeStack:
        """All facets of all approximations in one matrix, for vectorized membership."""
        if self._stack_dirty:
            self._regions = PolytopeStack([Polytope(e.approx.D, e.approx.d) for e in self.entries],
                                          self.problem.n)
            self._stack_dirty = False
        return self._regions

    def covered_mask(self, X, tol: float = CONTAINS_TOL) -> np.ndarray:
        """For each row of X: is it inside some stored approximation?"""
        return np.any(self._stack().membership(X, tol), axis=1)

    # Algorithm 2 ---------------------------------------------------------------------------
    def _samples(self, start: int, count: int) -> np.ndarray:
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

    def _decide(self, x):
        """Steps 2-4 at an uncovered sample: a rejection label, or the oracle's OracleResult."""
        return _decide(self.filter, self.oracle, self.lp_prefilter, x)

    def _process(self, x, dirty: set, decided=None) -> str:
        st = self.stats
        if self._dirty_contains(x, dirty):
            st.covered += 1
            return "covered"
        res = self._decide(x) if decided is None else decided
        if isinstance(res, str):
            setattr(st, res, getattr(st, res) + 1)
            return res
        st.oracle_calls += 1
        st.oracle_time_s += res.solve_time_s
        if res.status == "infeasible":
            st.infeasible += 1
            return "infeasible"
        if res.z is None:
            st.oracle_errors += 1
            return "oracle_error"
        if res.status == "time_limit":
            st.oracle_time_limit += 1
        z = tuple(int(i) for i in res.z)
        k = self.index.get(z)
        if k is None:
            lifted = LiftedPolytope(condense(self.problem, z), stats=self.approx_stats)
            rng = np.random.default_rng([self.seed, 2, *z])
            try:
                approx = InnerApproximation.initialize(lifted, x, rng)
            except DegenerateSetError:
                st.degenerate += 1
                return "degenerate"
            k = len(self.entries)
            self.index[z] = k
            self.entries.append(_Entry(z, approx))
        outcome = self.entries[k].approx.grow(x)
        dirty.add(k)
        self._stack_dirty = True
        if outcome == "contained":
            st.grown += 1
            return "grown"
        st.grow_incomplete += 1
        return "grow_incomplete"

    def _pool(self, workers: int):
        """Worker processes that run steps 2-4 ahead of the sequential loop (MIQP oracle only)."""
        if not isinstance(self.oracle, MiqpOracle):
            raise ValueError("--workers > 1 needs the MIQP oracle (the enumeration oracle is "
                             "faster than the inter-process traffic)")
        import dataclasses
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        prob = dataclasses.replace(self.problem, info={k: v for k, v in self.problem.info.items()
                                                       if not str(k).startswith("_")})
        spec = (self.oracle.formulation, self.oracle.solver, self.oracle.time_limit)
        return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_worker_init,
                                   initargs=(prob, spec, self.seed, self.lp_prefilter))

    def _run_batch_parallel(self, X, todo, pool, window):
        """Steps 2-4 of the samples ``todo`` (indices into X) in the pool, ``window`` ahead;
        results are applied in sample order, so the map is the sequential one."""
        futures = {}
        order = list(todo)
        nxt = 0
        dirty_now: set = set()

        def top_up(current):
            nonlocal nxt
            while nxt < len(order) and len(futures) < window + 1:
                j = order[nxt]
                nxt += 1
                if j > current and self._dirty_contains(X[j], dirty_now):
                    continue               # already covered: no need to ask the oracle
                futures[j] = pool.submit(_worker_decide, X[j])
        return futures, top_up, dirty_now

    def run(self, total_samples: int, progress: bool = False, checkpoint: Optional[str] = None,
            checkpoint_every_s: float = 30.0, batch_size: int = BATCH_SIZE,
            workers: int = 1) -> BuildStats:
        """Process samples until ``total_samples`` have been drawn. With ``checkpoint`` a complete
        map is written there (atomically) every ``checkpoint_every_s`` seconds and at the end; on
        KeyboardInterrupt the map of the samples processed so far is written, then it re-raises.
        ``workers`` > 1 (MIQP oracle only) runs steps 2-4 of the coming uncovered samples in that
        many processes while the loop applies their results in order: the same map, sooner."""
        total_samples = int(total_samples)
        if total_samples < 0:
            raise ValueError(f"--samples must be >= 0, got {total_samples}")
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=total_samples, initial=min(self.samples_done, total_samples),
                       unit="sample", dynamic_ncols=True, mininterval=0.5)
        t_start = time.perf_counter()
        wall0 = self.stats.wall_time_s
        last_ckpt = last_bar = t_start
        workers = max(1, int(workers))
        pool = self._pool(workers) if workers > 1 else None
        # filter LPs: those of earlier runs (and resumed builds) + this run's, here and in workers
        base_lps, base_lp_time = self.stats.filter_lps, self.stats.filter_time_s
        own_lps, own_lp_time = self.filter.lp_count, self.filter.lp_time_s
        remote_lps, remote_lp_time = 0, 0.0
        try:
            while self.samples_done < total_samples:
                count = min(batch_size, total_samples - self.samples_done)
                X = self._samples(self.samples_done, count)
                t_mem = time.perf_counter()
                covered = self.covered_mask(X)
                outer = self.filter.outer_rejects(X) & ~covered
                self.stats.membership_time_s += time.perf_counter() - t_mem
                if pool is not None:
                    futures, top_up, dirty = self._run_batch_parallel(
                        X, [j for j in range(count) if not covered[j] and not outer[j]], pool,
                        2 * workers)
                else:
                    dirty = set()
                for j in range(count):
                    x = X[j]
                    if covered[j]:
                        self.stats.covered += 1
                        label = "covered"
                    elif outer[j]:
                        self.stats.relaxation_infeasible += 1
                        label = "relaxation_infeasible"
                    elif pool is not None:
                        top_up(j)
                        fut = futures.pop(j, None)
                        decided = None
                        if fut is not None:
                            decided, lps, t_lp = fut.result()
                            remote_lps += lps
                            remote_lp_time += t_lp
                        label = self._process(x, dirty, decided)
                    else:
                        label = self._process(x, dirty)
                    self._label(x, label)
                    self.samples_done += 1
                    self.stats.samples = self.samples_done
                    if (label != "covered" and label != "relaxation_infeasible") or j == count - 1:
                        # between two samples the map is complete: report and checkpoint here
                        now = time.perf_counter()
                        if bar is not None and (now - last_bar >= 0.5 or j == count - 1):
                            self._update_bar(bar)
                            last_bar = now
                        if checkpoint and now - last_ckpt >= checkpoint_every_s:
                            self._sync_times(base_lps, base_lp_time, own_lps, own_lp_time,
                                             remote_lps, remote_lp_time, wall0, t_start)
                            write_map(self.to_map(total_samples), checkpoint)
                            last_ckpt = time.perf_counter()
                self._sync_times(base_lps, base_lp_time, own_lps, own_lp_time, remote_lps,
                                 remote_lp_time, wall0, t_start)
        except KeyboardInterrupt:
            self.stats.wall_time_s = wall0 + time.perf_counter() - t_start
            if checkpoint:
                write_map(self.to_map(total_samples), checkpoint)
            raise
        finally:
            if bar is not None:
                bar.close()
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
        self.stats.wall_time_s = wall0 + time.perf_counter() - t_start
        if checkpoint:
            write_map(self.to_map(total_samples), checkpoint)
        return self.stats

    def _sync_times(self, base_lps, base_lp_time, own_lps, own_lp_time, remote_lps,
                    remote_lp_time, wall0, t_start):
        self.stats.filter_lps = base_lps + self.filter.lp_count - own_lps + remote_lps
        self.stats.filter_time_s = base_lp_time + self.filter.lp_time_s - own_lp_time + remote_lp_time
        self.stats.wall_time_s = wall0 + time.perf_counter() - t_start

    def _update_bar(self, bar):
        st = self.stats
        bar.n = self.samples_done
        bar.set_postfix(seq=len(self.entries), cov=st.covered,
                        infeas=st.infeasible + st.relaxation_infeasible + st.outside_domains,
                        grown=st.grown, oracle=st.oracle_calls, refresh=False)
        bar.refresh()

    # output -------------------------------------------------------------------------------
    def summary(self) -> dict:
        facets = [e.approx.n_facets for e in self.entries]
        verts = [len(e.approx.vertices) for e in self.entries]
        return {
            "sequences": len(self.entries),
            "facets_total": int(sum(facets)),
            "facets_max": int(max(facets, default=0)),
            "vertices_total": int(sum(verts)),
            **{k: v for k, v in self.stats.to_json().items()},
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
                      "target_samples": target_samples if target_samples is not None
                      else self.samples_done,
                      "complete": target_samples is None or self.samples_done >= target_samples,
                      "batch_size": BATCH_SIZE},
            **self.metadata_extra,
        }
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
              record: bool = False, workers: int = 1) -> MapBuilder:
    """Run Algorithm 2 and return the builder (``.to_map()``, ``.stats``, ``.summary()``)."""
    if resume_from is not None:
        b = MapBuilder.resume(resume_from, problem, oracle=oracle, record=record)
    else:
        b = MapBuilder(problem, seed=seed, oracle=oracle, record=record)
    b.run(samples, progress=progress, checkpoint=checkpoint, workers=workers)
    return b
