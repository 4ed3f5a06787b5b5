"""Exact hybrid MPC, problem (2) of the paper, as a mixed-integer QP.

One formulation layer, several solvers. ``formulate(problem, formulation)`` writes (2) as matrices

    minimize    v'Hv + 2 q'v + r
    subject to  A_eq v = b_eq + B_eq x0,   A_in v <= b_in,   v[binary] in {0, 1}

in one of two formulations of the disjunction "(x_t, u_t) in D_{z_t} and x_{t+1} = A_{z_t} x_t
+ B_{z_t} u_t + c_{z_t}", with one binary per mode and step:
- ``bigm`` (the paper's): domain rows and dynamics relaxed by big-M constants from the domains'
  bounding boxes (LPs, never guessed);
- ``convex-hull``: per step and mode a copy (x^i, u^i) of the state and input, D_i homogenized by
  the binary; its relaxation is the convex hull of the disjunction, far tighter.
- ``perspective``: the convex hull with the stage cost of each copy relaxed by its perspective
  |x^i|_Q^2 / lam + |u^i|_R^2 / lam (one second-order cone per copy; ``bnb`` only, the cvxpy
  solvers get the convex hull). Tighter bounds, slower nodes: measured in docs/benchmarks.md.

- ``condensed`` (default): the condensed big-M model tightened at each state, solved by DAQP's
  branch and bound (``modemap.condensed_miqp``: the fast exact oracle).

Solvers:
- ``daqp`` (default, the ``condensed`` formulation only): see ``modemap.condensed_miqp``.
- ``bnb``: modemap's branch and bound over the binaries, each node a convex QP solved by
  Clarabel; depth first, children in the order of the relaxation's mode weights, pruned by bound.
- ``scip``: the same matrices through cvxpy to SCIP (PySCIPOpt). cvxpy hands SCIP a conic (SOC)
  problem; measured here it is orders of magnitude slower (docs/benchmarks.md), so not the default.
- ``gurobi``: through cvxpy, only with a full license: the pip wheel's size-limited license refuses
  models with a quadratic term above 200 variables, and we say so.

Whatever the solver, the returned solution is re-solved as the condensed QP (4) of the returned
mode sequence (modemap.condensing, DAQP): ``cost``, ``u`` and ``x`` are that QP's exact optimum, and
the solver's own objective is kept as ``solver_cost``.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import time
import warnings
from dataclasses import dataclass
from typing import Optional

import numpy as np
import scipy.sparse as sp

from .condensing import condense
from .qp import solve_condensed

FORMULATIONS = ("condensed", "bigm", "convex-hull", "perspective")
SOLVERS = ("daqp", "bnb", "scip", "gurobi")
DEFAULT_SOLVER = "daqp"
DEFAULT_FORMULATION = "condensed"
#: the formulation a solver gets when none is named
SOLVER_DEFAULT_FORMULATION = {"daqp": "condensed", "bnb": "convex-hull", "scip": "convex-hull",
                              "gurobi": "convex-hull"}


def resolve_choice(formulation: Optional[str], solver: Optional[str]) -> tuple:
    """(formulation, solver) with defaults filled in; ValueError for an unknown or unsupported
    pair (the condensed formulation is solved by DAQP only, and DAQP solves only it)."""
    if solver is None:
        solver = DEFAULT_SOLVER if formulation in (None, "condensed") else "bnb"
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; use one of {', '.join(SOLVERS)}")
    if formulation is None:
        formulation = SOLVER_DEFAULT_FORMULATION[solver]
    if formulation not in FORMULATIONS:
        raise ValueError(f"unknown formulation {formulation!r}; use one of {', '.join(FORMULATIONS)}")
    if (formulation == "condensed") != (solver == "daqp"):
        raise ValueError(f"formulation {formulation!r} cannot be solved by {solver!r}: the "
                         "condensed formulation is solved by daqp, the others by bnb, scip or "
                         "gurobi")
    return formulation, solver


@dataclass
class MiqpResult:
    status: str                 # "optimal" | "infeasible" | "time_limit" | "error"
    cost: float                 # objective (2a) of the returned solution; inf if none
    z: Optional[tuple]          # 0-based mode sequence of the solution, or None
    u: Optional[np.ndarray]     # (N, m)
    x: Optional[np.ndarray]     # (N + 1, n)
    solve_time_s: float
    message: str = ""
    formulation: str = ""
    solver: str = ""
    solver_cost: float = np.inf  # the MIQP solver's own objective value
    nodes: int = 0               # branch-and-bound nodes (bnb and daqp)
    bound: float = -np.inf       # proven lower bound on the optimal cost (= cost when optimal)
    #: routes tried before this answer, each "formulation/solver: status (message)" (empty when
    #: the first route answered; see RETRY_ROUTES)
    failed_routes: tuple = ()

    @property
    def has_solution(self) -> bool:
        return self.z is not None

    def to_json(self) -> dict:
        fin = lambda v: None if v is None or not np.isfinite(v) else float(v)  # noqa: E731
        return {
            "status": self.status,
            "cost": fin(self.cost),
            "mode_sequence": None if self.z is None else [int(i) + 1 for i in self.z],
            "u": None if self.u is None else self.u.tolist(),
            "x": None if self.x is None else self.x.tolist(),
            "solve_time_s": self.solve_time_s,
            "formulation": self.formulation,
            "solver": self.solver,
            "solver_cost": fin(self.solver_cost),
            "nodes": self.nodes,
            "bound": fin(self.bound),
            "message": self.message,
            "failed_routes": list(self.failed_routes),
        }


# formulation -------------------------------------------------------------------------------
@dataclass
class MiqpData:
    """Problem (2) as matrices over v; ``binary[t, i]`` is the index in v of mode i at step t."""

    H: sp.csc_matrix
    q: np.ndarray
    r: float
    A_eq: sp.csr_matrix
    b_eq: np.ndarray
    B_eq: np.ndarray          # b_eq + B_eq @ x0
    A_in: sp.csr_matrix
    b_in: np.ndarray
    binary: np.ndarray        # (N, s) indices
    lower: np.ndarray         # simple bounds on v (-inf/inf allowed)
    upper: np.ndarray
    n_vars: int
    formulation: str
    #: perspective only: per (t, i) the indices of the copies x^i_t, u^i_t and of the binary
    copies: Optional[list] = None
    xN: Optional[np.ndarray] = None


class _Builder:
    def __init__(self):
        self.n = 0
        self.lower, self.upper = [], []

    def var(self, size, lo=-np.inf, hi=np.inf):
        idx = np.arange(self.n, self.n + size)
        self.n += size
        self.lower += list(np.broadcast_to(lo, size))
        self.upper += list(np.broadcast_to(hi, size))
        return idx


class _Rows:
    def __init__(self):
        self.rows, self.cols, self.vals, self.rhs, self.x0 = [], [], [], [], []

    def add(self, idx_coef_pairs, rhs, x0_row=None):
        """One row: sum of coef * v[idx] (op) rhs (+ x0_row @ x0)."""
        r = len(self.rhs)
        for idx, coef in idx_coef_pairs:
            idx = np.atleast_1d(idx)
            coef = np.broadcast_to(np.asarray(coef, dtype=float), idx.shape)
            nz = coef != 0
            self.rows += [r] * int(nz.sum())
            self.cols += list(idx[nz])
            self.vals += list(coef[nz])
        self.rhs.append(float(rhs))
        self.x0.append(x0_row)

    def matrix(self, nvars, n):
        A = sp.csr_matrix((self.vals, (self.rows, self.cols)), shape=(len(self.rhs), nvars))
        X = np.array([np.zeros(n) if r is None else r for r in self.x0]).reshape(len(self.rhs), n)
        return A, np.array(self.rhs), X


def _sqrt_psd(M):
    """L with L'L = M for a symmetric PSD M (rows of zero eigenvalues dropped)."""
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    keep = w > 1e-12 * max(1.0, float(w.max()))
    return (V[:, keep] * np.sqrt(w[keep])).T


def _interval_max(row, lo, hi):
    """max row'v over the box lo <= v <= hi."""
    return float(np.sum(np.maximum(row * lo, row * hi)))


def formulate(problem, formulation: str = DEFAULT_FORMULATION) -> MiqpData:
    """Problem (2) as an MIQP in the given formulation (cached on the problem)."""
    if formulation not in FORMULATIONS or formulation == "condensed":
        raise ValueError(f"formulate() writes one of {', '.join(FORMULATIONS[1:])}, not "
                         f"{formulation!r} (see modemap.condensed_miqp)")
    cache = problem.info.setdefault("_miqp_data", {})
    if formulation in cache:
        return cache[formulation]
    b = _Builder()
    eq, ineq = _Rows(), _Rows()
    if formulation in ("convex-hull", "perspective"):
        x_of, u_of, lam, xN, copies = _convex_hull_rows(problem, formulation, b, eq, ineq)
    else:
        x_of, u_of, lam, xN, copies = _big_m_rows(problem, b, eq, ineq)
    Xg = problem.terminal_set
    for a, bb in zip(Xg.A, Xg.b):
        ineq.add([(xN, a)], bb)
    nv = b.n
    H = _stage_cost_hessian(problem, x_of, u_of, nv)
    A_eq, b_eq, B_eq = eq.matrix(nv, problem.n)
    A_in, b_in, _ = ineq.matrix(nv, problem.n)
    data = MiqpData(sp.csc_matrix(H), np.zeros(nv), 0.0, A_eq, b_eq, B_eq, A_in, b_in, lam,
                    np.array(b.lower), np.array(b.upper), nv, formulation, copies, np.asarray(xN))
    cache[formulation] = data
    return data


def _state_input_bounds(boxes, n):
    """(xlo, xhi, ulo, uhi): the box of every x and every u of some domain."""
    return (np.min([b[0][:n] for b in boxes], axis=0), np.max([b[1][:n] for b in boxes], axis=0),
            np.min([b[0][n:] for b in boxes], axis=0), np.max([b[1][n:] for b in boxes], axis=0))


def _convex_hull_rows(problem, formulation, b, eq, ineq):
    """Variables and rows of the convex-hull (and perspective) formulation: per step a copy
    (x^i_t, u^i_t, lam^i_t) per mode with lam^i_t D_i's rows, x_t and u_t their sums. Returns
    (x_of, u_of, lam, xN, copies): x_t and u_t as groups of variable indices, the binaries, x_N
    and (perspective) the copies per (t, i)."""
    sys_ = problem.system
    n, m, N, s = sys_.n, sys_.m, problem.N, sys_.n_modes
    boxes = sys_.domain_boxes()
    xlo, xhi, _, _ = _state_input_bounds(boxes, n)
    lam = np.zeros((N, s), dtype=int)
    xs = np.zeros((N, s, n), dtype=int)
    us = np.zeros((N, s, m), dtype=int)
    for t in range(N):
        for i in range(s):
            lo, hi = boxes[i]
            xs[t, i] = b.var(n, np.minimum(lo[:n], 0), np.maximum(hi[:n], 0))
            us[t, i] = b.var(m, np.minimum(lo[n:], 0), np.maximum(hi[n:], 0))
            lam[t, i] = b.var(1, 0.0, 1.0)[0]
    xN = b.var(n, xlo, xhi)
    for t in range(N):
        for i, md in enumerate(sys_.modes):
            D = md.domain
            for a, bb in zip(D.A, D.b):
                ineq.add([(xs[t, i], a[:n]), (us[t, i], a[n:]), (lam[t, i], -bb)], 0.0)
        eq.add([(lam[t], 1.0)], 1.0)
    for k in range(n):  # x_0 = sum_i x^i_0 = x0
        e = np.zeros(n)
        e[k] = 1.0
        eq.add([(xs[0, :, k], 1.0)], 0.0, e)
    for t in range(N):
        for k in range(n):
            terms = []
            for i, md in enumerate(sys_.modes):
                terms += [(xs[t, i], -md.A[k]), (us[t, i], -md.B[k]), (lam[t, i], -md.c[k])]
            nxt = [(xs[t + 1, :, k], 1.0)] if t + 1 < N else [(xN[k], 1.0)]
            eq.add(nxt + terms, 0.0)
    # x_t = sum_i xs[t, i], u_t = sum_i us[t, i]
    x_of = [xs[t] for t in range(N)] + [xN[None, :]]
    copies = ([(xs[t, i], us[t, i], lam[t, i]) for t in range(N) for i in range(s)]
              if formulation == "perspective" else None)
    u_of = [us[t] for t in range(N)]
    return x_of, u_of, lam, xN, copies


def _big_m_rows(problem, b, eq, ineq):
    """Variables and rows of the big-M formulation: one x_t, u_t per step, D_i's rows and the
    dynamics of mode i relaxed by M (1 - lam^i_t), M from the domains' boxes. Returns
    (x_of, u_of, lam, xN, None) as ``_convex_hull_rows``."""
    sys_ = problem.system
    n, m, N, s = sys_.n, sys_.m, problem.N, sys_.n_modes
    boxes = sys_.domain_boxes()
    xlo, xhi, ulo, uhi = _state_input_bounds(boxes, n)
    lam = np.zeros((N, s), dtype=int)
    x = np.array([b.var(n, xlo, xhi) for _ in range(N + 1)])
    u = np.array([b.var(m, ulo, uhi) for _ in range(N)])
    for t in range(N):
        lam[t] = b.var(s, 0.0, 1.0)
    for k in range(n):
        e = np.zeros(n)
        e[k] = 1.0
        eq.add([(x[0, k], 1.0)], 0.0, e)
    Xlo, Xhi = problem.terminal_set.bounding_box()
    for t in range(N):
        eq.add([(lam[t], 1.0)], 1.0)
        for i, md in enumerate(sys_.modes):
            D = md.domain
            for a, bb in zip(D.A, D.b):
                # big-M of a domain row: its largest violation over all the domains' boxes
                M = max(0.0, max(_interval_max(a, lo, hi) for lo, hi in boxes) - bb)
                ineq.add([(x[t], a[:n]), (u[t], a[n:]), (lam[t, i], M)], bb + M)
            AB = np.hstack([md.A, md.B])
            nlo, nhi = (xlo, xhi) if t + 1 < N else (Xlo, Xhi)
            for k in range(n):
                # x_{t+1,k} - (A_i x + B_i u + c_i)_k <= M_up (1 - lam)
                M_up = max(0.0, nhi[k] + max(_interval_max(-AB[k], lo, hi) for lo, hi in boxes)
                           - md.c[k])
                M_dn = max(0.0, -nlo[k] + max(_interval_max(AB[k], lo, hi) for lo, hi in boxes)
                           + md.c[k])
                ineq.add([(x[t + 1, k], 1.0), (x[t], -md.A[k]), (u[t], -md.B[k]),
                          (lam[t, i], M_up)], md.c[k] + M_up)
                ineq.add([(x[t + 1, k], -1.0), (x[t], md.A[k]), (u[t], md.B[k]),
                          (lam[t, i], M_dn)], -md.c[k] + M_dn)
    x_of = [x[t][None, :] for t in range(N + 1)]
    u_of = [u[t][None, :] for t in range(N)]
    return x_of, u_of, lam, x[N], None


def _stage_cost_hessian(problem, x_of, u_of, nv):
    """H of the objective sum_t |x_t|_Q^2 + |u_t|_R^2 + |x_N|_P^2, with x_t (u_t) the sum of the
    variable groups ``x_of[t]`` (``u_of[t]``)."""
    n, m, N = problem.n, problem.system.m, problem.N

    def selector(groups, dim):
        S = sp.lil_matrix((dim, nv))
        for g in groups:
            for k in range(dim):
                S[k, g[k]] = 1.0
        return S.tocsr()

    H = sp.csr_matrix((nv, nv))
    for t in range(N + 1):
        Sx = selector(x_of[t], n)
        W = problem.Q if t < N else problem.P
        H = H + Sx.T @ sp.csr_matrix(W) @ Sx
    for t in range(N):
        Su = selector(u_of[t], m)
        H = H + Su.T @ sp.csr_matrix(problem.R) @ Su
    return H


# branch and bound ----------------------------------------------------------------------------
class _Relaxation:
    """The relaxation of (2) with some binaries fixed, solved by Clarabel: a QP, or for the
    perspective formulation a second-order cone program (one cone per mode copy)."""

    def __init__(self, data: MiqpData, x0, problem=None):
        import clarabel

        self.data = data
        self.clarabel = clarabel
        nv = data.n_vars
        persp = data.copies is not None
        if persp and problem is None:
            raise ValueError("the perspective relaxation needs the problem's weights")
        n_sig = len(data.copies) if persp else 0
        ntot = nv + n_sig
        fin_lo = np.isfinite(data.lower)
        fin_hi = np.isfinite(data.upper)
        I = sp.identity(nv, format="csr")

        def pad(M):
            return sp.hstack([M, sp.csr_matrix((M.shape[0], n_sig))]).tocsr() if n_sig else M

        blocks = [pad(data.A_eq), pad(data.A_in), pad(I[fin_hi]), pad(-I[fin_lo])]
        rhs = [data.b_eq + data.B_eq @ x0, data.b_in, data.upper[fin_hi], -data.lower[fin_lo]]
        self.cones = [clarabel.ZeroConeT(data.A_eq.shape[0]),
                      clarabel.NonnegativeConeT(data.A_in.shape[0] + int(fin_hi.sum() + fin_lo.sum()))]
        if persp:
            Lq, Lr = _sqrt_psd(problem.Q), _sqrt_psd(problem.R)
            r2 = 1.0 / np.sqrt(2.0)
            rows, cols, vals = [], [], []
            r = 0
            for k, (xi, ui, li) in enumerate(data.copies):
                # 2 (sig/2) lam >= |Lq x^i|^2 + |Lr u^i|^2 as a second-order cone:
                # (sig/2 + lam)/sqrt2 >= |(Lq x^i, Lr u^i, (sig/2 - lam)/sqrt2)|   (s = -A v)
                sig = nv + k
                entries = [[(sig, -0.5 * r2), (li, -r2)]]
                entries += [[(int(j), -c) for j, c in zip(xi, row) if c != 0] for row in Lq]
                entries += [[(int(j), -c) for j, c in zip(ui, row) if c != 0] for row in Lr]
                entries += [[(sig, -0.5 * r2), (li, r2)]]
                for e in entries:
                    for j, c in e:
                        rows.append(r)
                        cols.append(j)
                        vals.append(c)
                    r += 1
                self.cones.append(clarabel.SecondOrderConeT(len(entries)))
            extra = sp.csr_matrix((vals, (rows, cols)), shape=(r, ntot))
            blocks.append(extra)
            rhs.append(np.zeros(r))
            # objective: the epigraph variables plus the terminal cost |x_N|_P^2
            Sx = sp.csr_matrix((np.ones(problem.n), (np.arange(problem.n), data.xN)),
                               shape=(problem.n, ntot))
            H = Sx.T @ sp.csr_matrix(problem.P) @ Sx
            self.q = np.concatenate([2.0 * data.q, np.ones(n_sig)])
        else:
            H = data.H
            self.q = 2.0 * data.q
        self.A = sp.vstack(blocks).tocsc()
        self.b0 = np.concatenate(rhs)
        base = data.A_eq.shape[0] + data.A_in.shape[0]
        self.hi_rows = np.full(nv, -1)
        self.hi_rows[fin_hi] = base + np.arange(fin_hi.sum())
        self.lo_rows = np.full(nv, -1)
        self.lo_rows[fin_lo] = base + fin_hi.sum() + np.arange(fin_lo.sum())
        self.P = sp.triu(2.0 * H, format="csc")
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        self.settings.tol_gap_abs = 1e-8
        self.settings.tol_gap_rel = 1e-8
        self.settings.tol_feas = 1e-8

    def solve(self, fixed: dict, time_left: float):
        """fixed: binary index -> 0/1. Returns (status, objective, v)."""
        b = self.b0.copy()
        for j, val in fixed.items():
            b[self.hi_rows[j]] = val
            b[self.lo_rows[j]] = -val
        self.settings.time_limit = max(time_left, 1e-3)
        solver = self.clarabel.DefaultSolver(self.P, self.q, self.A, b, self.cones, self.settings)
        sol = solver.solve()
        st = str(sol.status)
        if st in ("Solved", "AlmostSolved"):
            return "solved", float(sol.obj_val) + self.data.r, np.array(sol.x)[:self.data.n_vars]
        if "Infeasible" in st:
            return "infeasible", np.inf, None
        return st.lower(), np.inf, None


def _solve_bnb(problem, data: MiqpData, x0, time_limit, rel_gap=1e-7, abs_gap=1e-9):
    """Depth-first branch and bound on the mode of one step at a time (the most fractional)."""
    t_start = time.perf_counter()
    deadline = np.inf if time_limit is None else t_start + time_limit
    relax = _Relaxation(data, x0, problem)
    N, s = data.binary.shape
    best_cost, best_z = np.inf, None
    nodes = 0
    failed_relaxations = 0
    timed_out = False
    stack = [({}, -np.inf)]
    while stack:
        if time.perf_counter() > deadline:
            timed_out = True
            break
        fixed, parent_bound = stack.pop()
        if parent_bound >= best_cost - max(abs_gap, rel_gap * abs(best_cost)):
            continue
        status, bound, v = relax.solve(fixed, deadline - time.perf_counter())
        nodes += 1
        if status == "infeasible":
            continue
        if status != "solved":
            if time.perf_counter() > deadline:
                timed_out = True
                break
            # A relaxation Clarabel could not solve gives no bound: keep the parent's bound and
            # branch on the first free step (exactness is kept, only pruning is lost here).
            failed_relaxations += 1
            bound = parent_bound
            free = [t for t in range(N) if int(data.binary[t, 0]) not in fixed]
            if not free:
                z = tuple(int(max(range(s), key=lambda i: fixed[int(data.binary[t, i])]))
                          for t in range(N))
                qp = solve_condensed(condense(problem, z), x0)
                if qp.solved and qp.cost < best_cost:
                    best_cost, best_z = qp.cost, z
                continue
            t = free[0]
            order = range(s - 1, -1, -1)
        else:
            if bound >= best_cost - max(abs_gap, rel_gap * abs(best_cost)):
                continue
            lam = v[data.binary]  # (N, s)
            frac = np.minimum(lam, 1 - lam).max(axis=1)
            if np.all(frac <= 1e-6):
                z = tuple(int(i) for i in np.argmax(lam, axis=1))
                qp = solve_condensed(condense(problem, z), x0)
                cost = qp.cost if qp.solved else bound
                if cost < best_cost:
                    best_cost, best_z = cost, z
                continue
            t = int(np.argmax(frac))
            order = np.argsort(lam[t])
        # children: fix the mode at step t; push the least promising first (popped last)
        for i in order:
            child = dict(fixed)
            for k in range(s):
                child[int(data.binary[t, k])] = 1.0 if k == i else 0.0
            stack.append((child, bound))
    return best_z, best_cost, nodes, timed_out, time.perf_counter() - t_start, failed_relaxations


def fixed_sequence_objective(problem, z, x0, formulation: str = DEFAULT_FORMULATION) -> float:
    """Objective of the MIQP formulation with its binaries fixed to the mode sequence z (0-based).

    An independent check of condensing: it must equal the condensed QP (4)'s optimal cost.
    Returns inf when the sequence is infeasible from x0.
    """
    data = formulate(problem, formulation)
    relax = _Relaxation(data, np.asarray(x0, dtype=float), problem)
    fixed = {int(data.binary[t, i]): (1.0 if i == zt else 0.0)
             for t, zt in enumerate(z) for i in range(data.binary.shape[1])}
    status, value, _ = relax.solve(fixed, 60.0)
    return value if status == "solved" else np.inf


# cvxpy backends ------------------------------------------------------------------------------
def _solve_cvxpy(data: MiqpData, x0, solver, time_limit, verbose):
    import cvxpy as cp

    nv = data.n_vars
    binset = np.zeros(nv, dtype=bool)
    binset[data.binary.ravel()] = True
    vc = cp.Variable(int((~binset).sum()))
    vb = cp.Variable(int(binset.sum()), boolean=True)
    # v = Pc vc + Pb vb
    Pc = sp.csr_matrix((np.ones(vc.size), (np.where(~binset)[0], np.arange(vc.size))), shape=(nv, vc.size))
    Pb = sp.csr_matrix((np.ones(vb.size), (np.where(binset)[0], np.arange(vb.size))), shape=(nv, vb.size))
    v = Pc @ vc + Pb @ vb
    cons = [data.A_eq @ v == data.b_eq + data.B_eq @ x0, data.A_in @ v <= data.b_in]
    fl, fh = np.isfinite(data.lower), np.isfinite(data.upper)
    cons += [v[np.where(fl)[0]] >= data.lower[fl], v[np.where(fh)[0]] <= data.upper[fh]]
    L = _sqrt_psd(data.H.toarray())
    prob = cp.Problem(cp.Minimize(cp.sum_squares(L @ v) + 2 * data.q @ v + data.r), cons)
    if solver == "scip":
        params = {"display/verblevel": 4 if verbose else 0}
        if time_limit is not None:
            params["limits/time"] = float(time_limit)
        kwargs = dict(solver=cp.SCIP, scip_params=params)
    else:
        params = {"OutputFlag": 1 if verbose else 0}
        if time_limit is not None:
            params["TimeLimit"] = float(time_limit)
        kwargs = dict(solver=cp.GUROBI, **params)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        # cvxpy warns "Solution may be inaccurate" at a time limit; the status says it already
        warnings.simplefilter("ignore", UserWarning)
        prob.solve(**kwargs)
    elapsed = time.perf_counter() - t0
    st = prob.status
    if st in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return "infeasible", None, np.inf, elapsed
    hit_limit = time_limit is not None and elapsed >= 0.95 * time_limit
    if vb.value is None:
        return ("time_limit" if hit_limit else "error"), None, np.inf, elapsed
    lam = np.zeros(nv)
    lam[binset] = vb.value
    z = tuple(int(i) for i in np.argmax(lam[data.binary], axis=1))
    status = "optimal" if st == cp.OPTIMAL and not hit_limit else ("time_limit" if hit_limit else "optimal")
    return status, z, float(prob.value), elapsed


def _gurobi_message(err) -> str:
    text = str(err).strip()
    if "size-limited" in text or "too large" in text.lower() or "restricted" in text.lower():
        return ("Gurobi refused the model: the pip gurobipy license is size-limited (at most 200 "
                "variables once a quadratic term appears). Use --solver bnb, or install a full "
                f"Gurobi license. ({text})")
    return f"Gurobi failed: {text}"


# entry point ---------------------------------------------------------------------------------
#: When a route fails (status "error": a solver's own failure, e.g. DAQP's branch and bound
#: cycling, exit flag -2), solve_miqp asks the next of these that differs from it; SCIP only when
#: PySCIPOpt is installed. Every route solves the same problem (2) exactly.
RETRY_ROUTES = (("condensed", "daqp"), ("convex-hull", "bnb"), ("bigm", "bnb"),
                ("convex-hull", "scip"))


def solve_miqp(problem, x0, formulation: Optional[str] = None, solver: Optional[str] = None,
               time_limit: Optional[float] = None, verbose: bool = False,
               incumbents=(), retry: Optional[bool] = None) -> MiqpResult:
    """Solve (2) at x0. Never raises for solver trouble: the status says what happened.

    ``formulation`` / ``solver``: None picks the defaults (condensed / daqp; see resolve_choice).
    ``time_limit`` (seconds): on expiry the best incumbent, if any, is returned with status
    "time_limit" and ``bound`` the proven lower bound; never reported as optimal. With retries the
    limit covers all routes together.
    ``incumbents``: mode sequences (0-based) known to be good, e.g. the previous step's shifted
    sequence or a map's candidates (daqp only; each is checked by its QP, so any list is safe).
    ``retry``: when the route fails (status "error"), the other routes of RETRY_ROUTES are tried
    in order; the answer names the failed ones (``failed_routes``, and its message). "error" is
    returned only when every route failed, with each one's reason. None (default): retry when the
    route is the default one (condensed/daqp, what the builder's and the tools' oracle use); any
    other route answers for itself (a solver asked for by name that is not installed or licensed
    is an error, not a detour).
    """
    formulation, solver = resolve_choice(formulation, solver)
    if retry is None:
        retry = (formulation, solver) == (DEFAULT_FORMULATION, DEFAULT_SOLVER)
    if time_limit is not None and not (np.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit}")
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.size != problem.n:
        raise ValueError(f"x0 has {x0.size} entries, the system has state dimension {problem.n}")
    if not np.all(np.isfinite(x0)):
        raise ValueError("x0 contains NaN or Inf")
    t0 = time.perf_counter()
    r = _solve_route(problem, x0, formulation, solver, time_limit, verbose, incumbents)
    if r.status != "error" or not retry:
        return r
    failed = [r]
    for form, sol in RETRY_ROUTES:
        if (form, sol) in [(f.formulation, f.solver) for f in failed]:
            continue
        if sol == "scip" and importlib.util.find_spec("pyscipopt") is None:
            continue
        left = None
        if time_limit is not None:
            left = time_limit - (time.perf_counter() - t0)
            if left <= 0:
                break
        r = _solve_route(problem, x0, form, sol, left, verbose, incumbents)
        if r.status != "error":
            break
        failed.append(r)
    routes = tuple(f"{f.formulation}/{f.solver}: {f.status} ({f.message})" for f in failed)
    if r.status == "error":
        return dataclasses.replace(
            failed[0], solve_time_s=time.perf_counter() - t0, failed_routes=routes,
            message="every route failed: " + "; ".join(routes))
    note = f"answered by {r.formulation}/{r.solver} after " + "; ".join(routes)
    return dataclasses.replace(r, solve_time_s=time.perf_counter() - t0, failed_routes=routes,
                               message=(r.message + "; " if r.message else "") + note)


def _solve_route(problem, x0, formulation, solver, time_limit, verbose, incumbents) -> MiqpResult:
    """One route of solve_miqp (arguments checked by it)."""
    t0 = time.perf_counter()
    nodes = 0
    failed = 0
    bound = -np.inf
    try:
        if solver == "daqp":
            from . import condensed_miqp

            r = condensed_miqp.solve(problem, x0, time_limit=time_limit, incumbents=incumbents)
            if r.z is None:
                return MiqpResult(r.status, np.inf, None, None, None, r.solve_time_s, r.message,
                                  formulation, solver, nodes=r.nodes, bound=r.bound)
            z, solver_cost, nodes, bound, status = r.z, r.cost, r.nodes, r.bound, r.status
            msg0 = r.message
        else:
            data = formulate(problem, formulation)
            msg0 = ""
            if solver == "bnb":
                z, solver_cost, nodes, timed_out, _, failed = _solve_bnb(problem, data, x0,
                                                                         time_limit)
                if z is None:
                    status = "time_limit" if timed_out else "infeasible"
                else:
                    status = "time_limit" if timed_out else "optimal"
            else:
                status, z, solver_cost, _ = _solve_cvxpy(data, x0, solver, time_limit, verbose)
    except Exception as e:  # solver libraries raise their own error types (GurobiError, ...)
        elapsed = time.perf_counter() - t0
        msg = _gurobi_message(e) if solver == "gurobi" else f"{solver} failed: {e}"
        return MiqpResult("error", np.inf, None, None, None, elapsed, msg, formulation, solver)
    elapsed = time.perf_counter() - t0
    if z is None:
        msg = {"infeasible": "problem (2) is infeasible at this state",
               "time_limit": "time limit reached before any feasible mode sequence was found"}.get(
                   status, "the solver returned no solution")
        return MiqpResult(status, np.inf, None, None, None, elapsed, msg, formulation, solver,
                          nodes=nodes)
    qp = condense(problem, z)
    sol = solve_condensed(qp, x0)
    if not sol.solved:
        return MiqpResult("error", np.inf, None, None, None, elapsed,
                          f"the solver's mode sequence {[i + 1 for i in z]} is infeasible as a QP "
                          f"({sol.status})", formulation, solver, solver_cost, nodes)
    if status == "optimal":
        bound = sol.cost if solver != "daqp" else min(bound, sol.cost)
    msg = msg0 or ("time limit reached; best incumbent returned" if status == "time_limit" else "")
    if failed:
        msg += (("; " if msg else "") + f"{failed} QP relaxation(s) could not be solved; their "
                "subtrees were searched without a bound")
    return MiqpResult(status, sol.cost, z, sol.u.reshape(problem.N, problem.m),
                      qp.trajectory(sol.u, x0), elapsed, msg, formulation, solver, solver_cost,
                      nodes, bound)


def explain_infeasible(problem, x0) -> str:
    """Why problem (2) has no solution at x0, in words (``modemap solve``): either x0 lies in no
    mode's domain -- no input u puts (x0, u) in any D_i; the message names the mode whose
    state-only rows (those without an input term) x0 violates least, scaled by the rows' norms,
    and that row -- or some mode admits x0, and then no mode sequence reaches the terminal set
    X_g within N steps."""
    from .polytope import solve_lp

    x0 = np.asarray(x0, float)
    system = problem.system
    n = system.n
    names = list(getattr(system, "state_names", None) or [f"x{i + 1}" for i in range(n)])
    admits = []
    closest = None          # (scaled violation, mode index, row index, raw violation)
    for i, md in enumerate(system.modes):
        D, d = md.domain.A, md.domain.b
        Dx, Du = D[:, :n], D[:, n:]
        rhs = d - Dx @ x0
        state_only = np.all(np.abs(Du) <= 1e-12, axis=1)
        if np.any(state_only):
            viol = -rhs[state_only]
            scale = np.maximum(np.linalg.norm(Dx[state_only], axis=1), 1e-12)
            k = int(np.argmax(viol / scale))
            if viol[k] > 1e-9:
                row = int(np.flatnonzero(state_only)[k])
                cand = (viol[k] / scale[k], i, row, viol[k])
                closest = cand if closest is None or cand[0] < closest[0] else closest
                continue
        status, _, _ = solve_lp(np.zeros(Du.shape[1]), Du, rhs)
        if status != "infeasible":
            admits.append(i)
    mode_name = lambda i: f"mode {i + 1}" + (f" ({system.modes[i].name})" if system.modes[i].name else "")
    if admits:
        return (f"no mode sequence reaches the terminal set X_g within N = {problem.N} steps from "
                f"x0 (x0 lies in the domain of {', '.join(mode_name(i) for i in admits)})")
    if closest is None:
        return ("x0 lies in no mode's domain: no input u puts (x0, u) in any of them (their "
                "input-dependent rows cannot all hold)")
    _, i, row, v = closest
    a = system.modes[i].domain.A[row, :n]
    short = [nm.split(" [")[0] for nm in names]           # "q [rad]" -> "q"
    terms = " ".join(f"{'+' if c >= 0 else '-'} {'' if abs(c) == 1 else f'{abs(c):g} '}{short[j]}"
                     for j, c in enumerate(a) if c != 0)
    terms = terms[2:] if terms.startswith("+ ") else "-" + terms[2:]
    return (f"x0 lies in no mode's domain: the closest is {mode_name(i)}, whose constraint "
            f"{terms} <= {system.modes[i].domain.b[row]:g} (row {row + 1} of its domain) x0 "
            f"violates by {v:.3g}")
