"""Necessary conditions for feasibility of (2), and sampling where a domain admits an input.

Both classes decide with small LPs through one ``TimedLp`` (count and seconds of every LP, which
the build record reports). ``decide`` is steps 2-4 of Algorithm 2 at one uncovered sample, the
same in the main process and in a Dask worker.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

from .oracles import OracleResult


class TimedLp:
    """``linprog`` (HiGHS) counted and timed: ``count`` LPs in ``time_s`` seconds."""

    def __init__(self):
        self.count, self.time_s = 0, 0.0

    def solve(self, c, A_ub=None, b_ub=None, A_eq=None, b_eq=None, bounds=(None, None)):
        t0 = time.perf_counter()
        res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds,
                      method="highs")
        self.time_s += time.perf_counter() - t0
        self.count += 1
        return res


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
        n, m = sys_.n, sys_.m
        self.n, self.m = n, m
        self.lps = TimedLp()
        self.domains = [(md.domain.A[:, :n], md.domain.A[:, n:], md.domain.b) for md in sys_.modes]
        self._relaxation(problem)
        # outer polytope of the relaxation's feasible set in x_0
        k = 8 * n if n_random_directions is None else n_random_directions
        dirs = np.vstack([np.eye(n), -np.eye(n), rng.standard_normal((k, n))])
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        if not outer_bound:
            dirs = dirs[:0]
        hs = []
        for a in dirs:
            c = np.zeros(self.nv)
            c[self.x0_slice] = -a
            res = self._relaxation_lp(c, self.A_eq, self.b_eq)
            hs.append(np.inf if res.status != 0 else -res.fun)
        hs = np.array(hs)
        ok = np.isfinite(hs)
        self.outer_A, self.outer_b = dirs[ok], hs[ok] + 1e-7
        self.empty = bool(np.any([h == -np.inf for h in hs]))

    def _relaxation(self, problem):
        """The relaxation LP's rows: per (t, i) block [x^i_t (n), u^i_t (m), lam^i_t (1)], then
        x_0..x_N."""
        sys_ = problem.system
        n, m, N, s = sys_.n, sys_.m, problem.N, sys_.n_modes
        blk = n + m + 1
        nv = N * s * blk + (N + 1) * n
        xo = N * s * blk
        self.nv, self.x0_slice = nv, slice(xo, xo + n)
        Aub, bub, Aeq, beq = [], [], [], []
        for t in range(N):
            sum_x = sparse.lil_matrix((n, nv))
            nxt = sparse.lil_matrix((n, nv))
            lam = sparse.lil_matrix((1, nv))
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
            beq += [np.zeros(n), np.zeros(n), np.ones(1)]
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

    @property
    def lp_count(self) -> int:
        return self.lps.count

    @property
    def lp_time_s(self) -> float:
        return self.lps.time_s

    def _relaxation_lp(self, c, A_eq, b_eq):
        return self.lps.solve(c, self.A_ub, self.b_ub, A_eq, b_eq, self.bounds)

    def outer_rejects(self, X) -> np.ndarray:
        X = np.atleast_2d(X)
        if self.outer_A.shape[0] == 0:
            return np.zeros(X.shape[0], dtype=bool)
        return np.any(X @ self.outer_A.T > self.outer_b, axis=1)

    def admitted(self, x) -> bool:
        for Fx, Gu, b in self.domains:
            if self.lps.solve(np.zeros(self.m), Gu, b - Fx @ x).status == 0:
                return True
        return False

    def relaxation_feasible(self, x) -> bool:
        res = self._relaxation_lp(np.zeros(self.nv), self.A_eq_fixed, np.concatenate([self.b_eq, x]))
        # anything but a proof of infeasibility keeps the sample (the oracle decides)
        return res.status != 2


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
        self.lps = TimedLp()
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
                res = self.lps.solve(np.zeros(m), G[u_only], b[u_only])
                if res.status == 2:        # the input rows alone are infeasible: mode never admits
                    continue
            if not np.any(coupled):
                self.modes.append({"F": F[x_only], "b": b[x_only], "exact": True})
                continue
            # outer polytope of the projection: h(a) = max a'x over D_i
            hs = []
            for a in dirs:
                res = self.lps.solve(np.concatenate([-a, np.zeros(m)]), A, b)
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

    @property
    def lp_count(self) -> int:
        return self.lps.count

    @property
    def lp_time_s(self) -> float:
        return self.lps.time_s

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
            k0, t0 = self.lps.count, self.lps.time_s
            for md, inside in maybe:
                if inside[j]:
                    res = self.lps.solve(np.zeros(self.m), md["Gu"], md["bb"] - md["Fx"] @ X[j])
                    if res.status == 0:
                        ok[j] = True
                        break
            lps[j], secs[j] = self.lps.count - k0, self.lps.time_s - t0
        return ok, lps, secs


def domain_states(problem, count: int, rng: np.random.Generator, max_draws: int = 10 ** 7,
                  theta=None):
    """``count`` states uniform in the problem's sample box among those some domain admits
    (exists i, u with (x, u) in D_i; exact, DomainSampler). ``theta``: a parametric problem's
    states at that theta (x uniform in its box), instead of theta uniform over Theta."""
    if problem.sample_box is None:
        raise ValueError("the problem has no sample_box to draw test states from")
    lo, hi = problem.sample_box
    if theta is not None:
        t = problem.parameters.check(theta)
        lo, hi = lo.copy(), hi.copy()
        lo[problem.n_x:] = hi[problem.n_x:] = t
    sampler = DomainSampler(problem, np.random.default_rng(rng.integers(2 ** 32)))
    out, drawn = [], 0
    while len(out) < count:
        if drawn >= max_draws:
            raise RuntimeError(f"only {len(out)} of {count} states admitted by a domain in "
                               f"{drawn} draws of the sample box")
        X = rng.uniform(lo, hi, size=(max(64, 4 * (count - len(out))), problem.n))
        drawn += len(X)
        ok, _, _ = sampler.admitted(X)
        out.extend(X[ok][:count - len(out)])
    return np.array(out)


@dataclass
class Decision:
    """Steps 2-4 at one sample: ``rejected``, the label of the necessary condition that failed
    ("outside_domains", "relaxation_infeasible"), or else the oracle's ``result``; the filter's
    LPs and their seconds."""

    rejected: Optional[str]
    result: Optional[OracleResult]
    lps: int = 0
    lp_time_s: float = 0.0


def decide(filt: FeasibilityFilter, oracle, lp_prefilter: bool, x, check_domains: bool = True,
           incumbents=()) -> Decision:
    """Steps 2-4 at an uncovered sample (the LP tests of steps 2-3 only with ``lp_prefilter``;
    step 2 only with ``check_domains``, i.e. box sampling)."""
    lps, t = filt.lp_count, filt.lp_time_s
    rejected, result = None, None
    if lp_prefilter and check_domains and not filt.admitted(x):
        rejected = "outside_domains"
    elif lp_prefilter and not filt.relaxation_feasible(x):
        rejected = "relaxation_infeasible"
    else:
        result = oracle(x, incumbents)
    return Decision(rejected, result, filt.lp_count - lps, filt.lp_time_s - t)
