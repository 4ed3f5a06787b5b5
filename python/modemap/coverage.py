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

This module holds the builder (entries, classification, growth, the run loop). Its parts live
beside it: the oracles (modemap.oracles), steps 2-3 and domain sampling (modemap.feasibility),
the Dask pool (modemap.dask_pool), the metadata it writes and reads (modemap.build_record) and
signal handling (modemap.build_signals); their names are re-exported here.
"""
from __future__ import annotations

import datetime
import time
from dataclasses import dataclass, fields
from typing import Optional

import numpy as np

from . import __version__
from .build_record import (LABELS, RESUMED_SETTINGS, BuildRecord, BuildStats,  # noqa: F401
                           MAX_RECORDED_FAILURES, check_same_problem, oracle_failure,
                           pending_after, strip_times)
from .build_signals import BuildInterrupted, SignalGuard, signals_deferred  # noqa: F401
from .condensing import condense
from .dask_pool import DaskPool, SchedulerError  # noqa: F401
from .feasibility import Decision, DomainSampler, FeasibilityFilter, TimedLp, decide  # noqa: F401
from .inner_approximation import (ApproximationStats, DegenerateSetError, InnerApproximation,
                                  LiftedPolytope, CONTAINS_TOL, resolve_form)
from .map_file import ModeSequenceMap, RegionStack, StoredSequence, write_map
from .oracles import (ENUMERATION_LIMIT, EnumerationOracle, FunctionOracle, MiqpOracle,  # noqa: F401
                      Oracle, OracleResult, check_oracle, make_oracle)
from .polytope import Polytope

BATCH_SIZE = 1024

# the names of the builder's parts that callers import from here
__all__ = ["BATCH_SIZE", "DEFAULT_FACET_BUDGET", "DEFAULT_INCUMBENTS", "GROW_TRIES",
           "SUPPORT_POINTS_PER_DIM", "MapBuilder", "build_map", "default_facet_budget",
           "LABELS", "BuildRecord", "BuildStats", "BuildInterrupted", "DaskPool", "SchedulerError",
           "Decision", "DomainSampler", "FeasibilityFilter", "TimedLp", "ENUMERATION_LIMIT",
           "EnumerationOracle", "FunctionOracle", "MiqpOracle", "Oracle", "OracleResult",
           "make_oracle"]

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



class MapBuilder:
    """Algorithm 2 for one MpcProblem. ``run(total_samples)`` processes samples until
    ``total_samples`` have been drawn in all (so a resumed builder continues where it stopped).

    ``oracle``: a modemap.oracles.Oracle (default: ``make_oracle(problem)``).
    ``sampling``: "domains" (default: only states that some domain admits are samples; the box
    draws that no domain admits are skipped and counted in ``box_samples``) or "box" (every draw
    of the sample box is a sample; step 2 rejects those outside the domains).
    ``facet_budget``: most facets per polytope (None: DEFAULT_FACET_BUDGET; 0: unbounded).
    A sequence whose polytope cannot grow within the budget gets another polytope, seeded at the
    sample; the map then holds several entries with that mode sequence.
    """

    def __init__(self, problem, seed: int = 0, oracle: Optional[Oracle] = None,
                 record: bool = False, metadata: Optional[dict] = None,
                 lp_prefilter: Optional[bool] = None, sampling: str = "domains",
                 facet_budget: Optional[int] = None, reproducible: bool = False, phases=None,
                 form: Optional[str] = None, incumbents: int = DEFAULT_INCUMBENTS,
                 support_points: Optional[int] = None):
        from .progress import Phases

        _check_options(problem, sampling, facet_budget, incumbents, support_points)
        self.problem = problem
        self.seed = int(seed)
        self.phases = phases if phases is not None else Phases(enabled=False)
        self.oracle = check_oracle(oracle if oracle is not None else make_oracle(problem))
        self.sampling = sampling
        self.form = resolve_form(form, problem.n)
        self.facet_budget = (default_facet_budget(problem.n) if facet_budget is None
                             else (int(facet_budget) or None))
        if self.form == "vertices":
            self.facet_budget = None        # no facets are computed
        self.n_incumbents = int(incumbents)
        self.support_points = int(SUPPORT_POINTS_PER_DIM * problem.n if support_points is None
                                  else support_points)
        # incumbents of the samples of the current batch, by box-draw index: computed when the
        # batch begins (serial and Dask builds alike) and saved in checkpoints
        self._incumbents: dict = {}
        self.reproducible = bool(reproducible)
        self.entries: list[_Entry] = []
        self.index: dict[tuple, list] = {}
        self.lifted: dict[tuple, LiftedPolytope] = {}
        self.stats = BuildStats()
        self.approx_stats = ApproximationStats()
        # the LP tests of steps 2-3 pay only when the oracle is expensive
        self.lp_prefilter = (not self.oracle.cheap) if lp_prefilter is None else bool(lp_prefilter)
        with self.phases.phase("prefilter set-up"):
            self.filter = FeasibilityFilter(
                problem, np.random.default_rng([self.seed, 1]),
                outer_bound=self.lp_prefilter or self.oracle.outer_bound_pays)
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
        self._signals = SignalGuard()
        self.speculative_tasks = 0
        self.remote_failures = 0
        self.oracle_failures = []      # BuildRecord.oracle_failures

    # resuming ----------------------------------------------------------------------------
    @classmethod
    def resume(cls, mmap: ModeSequenceMap, problem, oracle=None, record=False,
               **kwargs) -> "MapBuilder":
        """Continue a build from a map written by ``to_map`` (e.g. a checkpoint). Sampling mode,
        facet budget, form, incumbents, support points and seed come from the map unless given."""
        meta = mmap.metadata
        rec = BuildRecord.from_json(meta.get("build"))
        check_same_problem(mmap.problem, problem)
        for k, v in rec.settings().items():
            kwargs.setdefault(k, v)
        b = cls(problem, seed=meta.get("seed", 0), oracle=oracle, record=record, **kwargs)
        b.samples_done = rec.samples_done
        b.box_done = rec.box_samples_done
        b._incumbents = rec.pending_incumbents
        b.oracle_failures = list(rec.oracle_failures)
        b.stats = BuildStats.from_json(meta.get("stats", {}))
        b.stats.box_samples = b.box_done
        unproven, full = set(rec.unproven_polytopes), set(rec.full_polytopes)
        with b.phases.phase("resume", total=len(mmap.sequences), unit="polytopes") as ph:
            for k, s in enumerate(mmap.sequences):
                b._add_entry(tuple(s.z), InnerApproximation.from_vertices(
                    b._lifted(tuple(s.z)), s.vertices, facet_budget=b.facet_budget,
                    form="vertices" if s.region is None else "halfspaces"),
                    proven=k not in unproven)
                b.entries[k].full = k in full
                ph.update(k + 1)
        # the counts of the stored build, not those of re-reading its hulls (the object is shared
        # by every lifted polytope, so it is updated in place)
        saved = meta.get("approximation_stats", {})
        for f in fields(ApproximationStats):
            setattr(b.approx_stats, f.name, saved.get(f.name, 0))
        return b

    def _lifted(self, z) -> LiftedPolytope:
        lp = self.lifted.get(z)
        if lp is None:
            par = self.problem.parameters
            lp = self.lifted[z] = LiftedPolytope(
                condense(self.problem, z), stats=self.approx_stats,
                parameter_box=None if par is None else (par.n_x, par.lower, par.upper))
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
        if self.n_incumbents == 0 or not self.entries or not self.oracle.uses_incumbents:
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
        self.stats.count(label)
        if self.record:
            self.recorded_x.append(np.array(x))
            self.recorded_label.append(label)

    def _dirty_contains(self, x, dirty: set) -> bool:
        return any(self.entries[k].approx.contains(x) for k in dirty)

    def _decide(self, x, incumbents=()) -> Decision:
        """Steps 2-4 at an uncovered sample, here."""
        return decide(self.filter, self.oracle, self.lp_prefilter, x,
                      check_domains=self.sampler is None, incumbents=incumbents)

    def _process(self, x, dirty: set, decided: Optional[Decision] = None, incumbents=()) -> str:
        """Steps 1 (against the entries changed in this batch) to 5 at an uncovered sample; the
        label of its outcome. ``decided``: the answer of steps 2-4 from a Dask worker."""
        st = self.stats
        if self._dirty_contains(x, dirty):
            return "covered"
        d = self._decide(x, incumbents) if decided is None else decided
        st.filter_lps += d.lps
        st.filter_time_s += d.lp_time_s
        if d.rejected is not None:
            return d.rejected
        res = d.result
        st.oracle_calls += 1
        st.oracle_time_s += res.solve_time_s
        if res.status == "infeasible":
            return "infeasible"
        if res.z is None or res.status not in ("optimal", "time_limit"):
            self._record_failure(x, "error" if res.status != "time_limit" else res.status,
                                 res.message)
            return "oracle_error"
        # a time-limited incumbent is a feasible sequence (coverage stays sound) but not proven
        # optimal: counted, and its polytopes are marked in the map (build.unproven_polytopes)
        proven = res.status == "optimal"
        if not proven:
            st.oracle_time_limit += 1
            self._record_failure(x, "time_limit", res.message)
        return self._grow(tuple(int(i) for i in res.z), x, proven, dirty)

    def _record_failure(self, x, status, message):
        if len(self.oracle_failures) < MAX_RECORDED_FAILURES:
            self.oracle_failures.append(oracle_failure(x, status, message))

    def apply_answer(self, x, result: OracleResult) -> str:
        """Steps 1 and 5 at x with a known oracle answer (``modemap refine``: the exact MIQP's):
        counted like a sample's outcome, but not as a sample; the label of the outcome."""
        label = self._process(np.asarray(x, dtype=float), set(), decided=Decision(None, result))
        self.stats.count(label)
        return label

    def _grow(self, z, x, proven: bool, dirty: set) -> str:
        """Step 5: grow a polytope of z until it contains x (Algorithm 3), the first one of a new
        z (Algorithm 4), or another polytope of z around x when those have no room."""
        st = self.stats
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
            k = self._new_entry(z, proven, InnerApproximation.initialize, x,
                                np.random.default_rng([self.seed, 2, *z]))
            if k is None:
                return "degenerate"
            outcome = self.entries[k].approx.grow(x, x_feasible=True)
            dirty.add(k)
            if outcome == "facet_budget":
                self.entries[k].full = True
        if outcome in (None, "facet_budget"):
            # another polytope of z: a simplex around the sample
            st.new_polytopes_for_budget += 1
            lo, hi = self.problem.sample_box
            n_pieces = len(self.index.get(z, []))
            k = self._new_entry(z, proven, InnerApproximation.around, x,
                                np.random.default_rng([self.seed, 2, *z, n_pieces]),
                                scale=0.5 * (hi - lo))
            if k is None:
                return "degenerate"
            outcome = self.entries[k].approx.grow(x, x_feasible=True)
            dirty.add(k)
        self.entries[k].proven |= proven
        if outcome == "contained":
            self._expand(k)
            return "grown"
        if outcome == "facet_budget":
            st.facet_budget_limited += 1
        return "grow_incomplete"

    def _new_entry(self, z, proven, construct, x, rng, **kwargs) -> Optional[int]:
        """A new entry of z from ``construct`` (InnerApproximation.initialize or .around), or None
        when X_f^z has no interior there."""
        try:
            approx = construct(self._lifted(z), x, rng, facet_budget=self.facet_budget,
                               form=self.form, **kwargs)
        except DegenerateSetError:
            return None
        return self._add_entry(z, approx, proven)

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
                e.approx.add_vertex(y)
                self.approx_stats.support_points += 1
        self._stack_dirty = True

    def _write_checkpoint(self, path, total_samples):
        """Write the map; signals wait until the file is complete (it is renamed into place)."""
        with signals_deferred():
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
            spec = self.oracle.worker_spec()
            if spec is None:
                raise ValueError(f"--workers > 1 and --scheduler need the MIQP oracle (--oracle "
                                 f"miqp; the {self.oracle.name} oracle is faster than the traffic)")
            with self.phases.phase("starting Dask workers" if scheduler is None
                                   else f"connecting to {scheduler}"):
                pool = DaskPool(self.problem, spec, self.seed, self.lp_prefilter,
                                self.sampler is None, workers=workers, address=scheduler)
        self._signals.install()
        t_start = time.perf_counter()
        wall0 = self.stats.wall_time_s
        last_ckpt = [t_start]

        def clock():
            self.stats.wall_time_s = wall0 + time.perf_counter() - t_start

        def maybe_checkpoint():
            if checkpoint and time.perf_counter() - last_ckpt[0] >= checkpoint_every_s:
                clock()
                self._write_checkpoint(checkpoint, total_samples)
                last_ckpt[0] = time.perf_counter()

        try:
            with self.phases.phase("sampling", total=total_samples, unit="samples") as ph:
                ph.update(min(self.samples_done, total_samples))
                while self.samples_done < total_samples:
                    self._signals.raise_if_pending()
                    self._run_chunk(total_samples, batch_size, pool, ph, maybe_checkpoint)
                    clock()
        except KeyboardInterrupt:
            clock()
            try:
                if checkpoint:
                    self._write_checkpoint(checkpoint, total_samples)
            finally:
                self._signals.restore()
            raise
        finally:
            if pool is not None:
                self.remote_failures += pool.remote_failures
                pool.close()
        try:
            clock()
            if checkpoint:
                with self.phases.phase("writing the map"):
                    self._write_checkpoint(checkpoint, total_samples)
        finally:
            self._signals.restore()
        self._signals.raise_if_pending()       # arrived at the end: the map is complete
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
        rows = np.flatnonzero(in_domains)[:total_samples - self.samples_done]
        todo = [int(j) for j in rows if not covered[j] and not outer[j]]
        if start % batch_size == 0:
            self._incumbents = dict(zip((start + j for j in todo),
                                        self.incumbents_at(X[todo]) if todo else []))
        incumbents = {j: self._incumbents.get(start + j, []) for j in todo}
        dirty: set = set()
        ahead = _Speculation(pool, X, todo, incumbents,
                             already_covered=lambda x: self._dirty_contains(x, dirty))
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
                if covered[j]:
                    label = "covered"
                elif outer[j]:
                    label = "relaxation_infeasible"
                else:
                    label = self._process(X[j], dirty, ahead.result(j), incumbents.get(j, ()))
                self._label(X[j], label)
                self.samples_done = st.samples = self.samples_done + 1
                self.box_done = st.box_samples = start + j + 1
                self._signals.raise_if_pending()
                if label not in ("covered", "relaxation_infeasible"):
                    now = time.perf_counter()
                    if now - last_bar >= 0.5:
                        ph.update(self.samples_done, self._postfix())
                        last_bar = now
                    maybe_checkpoint()
        finally:
            self.speculative_tasks += ahead.cancel()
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
            "oracle_failures": self.oracle_failures[:5],
            **{k: v for k, v in self.stats.to_json().items()},
            "setup_lps": self.setup_lps,
            "speculative_tasks": self.speculative_tasks,
            "remote_failures": self.remote_failures,
            "approximation": self.approx_stats.to_json(),
            "oracle": self.oracle.describe(),
        }

    def build_record(self, target_samples: Optional[int] = None) -> BuildRecord:
        """metadata["build"] of the map as it stands (``target_samples``: the build's goal)."""
        return BuildRecord(
            samples_done=self.samples_done,
            box_samples_done=self.box_done,
            target_samples=target_samples if target_samples is not None else self.samples_done,
            complete=target_samples is None or self.samples_done >= target_samples,
            batch_size=BATCH_SIZE,
            sampling=self.sampling,
            facet_budget=self.facet_budget or 0,
            form=self.form,
            incumbents=self.n_incumbents,
            support_points=self.support_points,
            pending_incumbents=pending_after(self._incumbents, self.box_done),
            unproven_polytopes=[k for k, e in enumerate(self.entries) if not e.proven],
            full_polytopes=[k for k, e in enumerate(self.entries) if e.full],
            oracle_failures=list(self.oracle_failures))

    def to_map(self, target_samples: Optional[int] = None) -> ModeSequenceMap:
        lo, hi = self.problem.sample_box
        oracle_info = self.oracle.describe()
        meta = {
            "system": self.problem.name,
            "seed": self.seed,
            "samples": self.samples_done,
            "tool_version": __version__,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "sample_box": {"lower": lo.tolist(), "upper": hi.tolist()},
            **({"parameters": self.problem.parameters.to_json()}
               if self.problem.parameters is not None else {}),
            **({"sampling_period_s": self.problem.system.sampling_period}
               if self.problem.system.sampling_period else {}),
            # the coordinates' names (with their units, "q [rad]") travel with the map: plots
            # of it label their axes by them (plotting.coordinate_names)
            **{key: list(names) for key in ("state_names", "input_names")
               if (names := getattr(self.problem.system, key, None))},
            "formulation": oracle_info.get("formulation", ""),
            "solver": oracle_info.get("solver", ""),
            "oracle": oracle_info,
            "stats": self.stats.to_json(),
            "approximation_stats": self.approx_stats.to_json(),
            "build": self.build_record(target_samples).to_json(),
            **self.metadata_extra,
        }
        if self.reproducible:
            meta = strip_times(meta)
        seqs = [StoredSequence(e.z, e.approx.polytope(), e.approx.vertices) for e in self.entries]
        return ModeSequenceMap(self.problem, seqs, meta)


class _Speculation:
    """The Dask side of one chunk: the oracle-bound samples ``todo`` are submitted ahead of the
    loop (a window of 2 tasks per worker thread), skipping those ``already_covered`` (by the
    entries grown since the chunk began). Without a pool every sample is decided in the loop."""

    def __init__(self, pool, X, todo, incumbents, already_covered):
        self.pool, self.X = pool, X
        self.todo, self.incumbents, self.already_covered = todo, incumbents, already_covered
        self.futures: dict = {}
        self.next = 0
        self.window = 0 if pool is None else 2 * pool.threads

    def _top_up(self, current):
        while self.next < len(self.todo) and len(self.futures) < self.window + 1:
            j = self.todo[self.next]
            self.next += 1
            if j > current and self.already_covered(self.X[j]):
                continue               # already covered: no need to ask the oracle
            self.futures[j] = self.pool.submit(self.X[j], self.incumbents[j])

    def result(self, j):
        """The worker's answer of steps 2-4 at sample j, or None: decide it here (no pool, not
        submitted, or a lost worker: the same answer)."""
        if self.pool is None:
            return None
        self._top_up(j)
        fut = self.futures.pop(j, None)
        if fut is None:
            return None
        try:
            return fut.result(timeout=self.pool.task_timeout_s)
        except Exception:
            self.pool.remote_failures += 1
            fut.cancel()
            return None

    def cancel(self) -> int:
        """Cancel the tasks still out; how many there were."""
        for f in self.futures.values():
            f.cancel()
        return len(self.futures)


def _check_options(problem, sampling, facet_budget, incumbents, support_points):
    """ValueErrors for MapBuilder options out of range, naming the option."""
    if problem.sample_box is None:
        raise ValueError(f"system {problem.name!r} defines no sample_box to sample from")
    if sampling not in ("domains", "box"):
        raise ValueError(f"sampling must be 'domains' or 'box', got {sampling!r}")
    if facet_budget is not None and int(facet_budget) < 0:
        raise ValueError(f"facet budget must be >= 0 (0: unbounded), got {facet_budget}")
    if facet_budget is not None and 0 < int(facet_budget) < problem.n + 1:
        raise ValueError(f"facet budget {facet_budget} is below n + 1 = {problem.n + 1}, the "
                         f"facets of a simplex")
    if int(incumbents) < 0:
        raise ValueError(f"incumbents must be >= 0, got {incumbents}")
    if support_points is not None and int(support_points) < 0:
        raise ValueError(f"support_points must be >= 0, got {support_points}")


def build_map(problem, samples: int, seed: int = 0, oracle=None, progress: bool = False,
              checkpoint: Optional[str] = None, resume_from: Optional[ModeSequenceMap] = None,
              record: bool = False, workers: int = 1, scheduler: Optional[str] = None,
              phases=None, checkpoint_every_s: float = 30.0, **kwargs) -> MapBuilder:
    """Run Algorithm 2 and return the builder (``.to_map()``, ``.stats``, ``.summary()``).
    ``kwargs``: MapBuilder options (sampling, facet_budget, reproducible, lp_prefilter); a resumed
    build takes RESUMED_SETTINGS from the map instead."""
    if phases is None and progress:
        from .progress import Phases

        phases = Phases(prog="modemap build")
    if resume_from is not None:
        for k in RESUMED_SETTINGS:
            kwargs.pop(k, None)
        b = MapBuilder.resume(resume_from, problem, oracle=oracle, record=record, phases=phases,
                              **kwargs)
    else:
        b = MapBuilder(problem, seed=seed, oracle=oracle, record=record, phases=phases, **kwargs)
    b.run(samples, checkpoint=checkpoint, workers=workers, scheduler=scheduler,
          checkpoint_every_s=checkpoint_every_s)
    return b
