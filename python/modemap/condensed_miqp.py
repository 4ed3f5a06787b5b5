"""Exact hybrid MPC (2) as a condensed big-M MIQP, tightened at each state, solved by DAQP.

This is the default oracle of modemap (``formulation="condensed"``, ``solver="daqp"``).

Model. Write every mode as mode 1 plus a low-rank difference: with E (n x r) an orthonormal basis
of the range of all [A_i - A_1, B_i - B_1, c_i - c_1],

    x_{t+1} = A_1 x_t + B_1 u_t + c_1 + E w_t,     w_t = Phi_{z_t} (x_t, u_t, 1),

so x_t is affine in (x0, u, w) and (2) condenses to a QP in (u, w) (N(m + r) variables; r = 2 for
the humanoid, 1 for the pendulum) plus one binary delta_{t,i} per step and *possible* mode. The
disjunction "(x_t, u_t) in D_{z_t} and w_t = Phi_{z_t}(...)" is written with big-M constants.

Tightening at x0 (the levers that make it fast; all are exact, none drops a feasible solution):
- interval reachability: boxes containing every (x_t, u_t) of every feasible solution from x0
  (each domain's bounding box from LPs, cut by the reachable state box and shrunk by bound
  tightening on the domain's rows, then its interval image under the mode's dynamics); then
  backward passes: each mode's box at step t shrunk by bound tightening on its dynamics rows
  (x_{t+1} must lie in the box of step t + 1, finally X_g's), alternating with forward passes
  until nothing changes; a mode whose box empties at step t is impossible there and gets no
  binary; a step with one possible mode is fixed (its rows are hard, w_t an equality);
- multiple big-M: a row of mode i reads a'v <= b + sum_{k != i} M_k delta_k with M_k the row's
  largest violation on mode k's box (not one M from the domains' global bounding boxes); a row
  with every M_k = 0 is hard;
- rows common to all domains are hard; rows on u_t alone implied by its simple bounds are dropped
  (no row is dropped on the strength of a derived box: that would be circular);
- simple bounds on u_t and w_t from the boxes; an empty box proves infeasibility with no QP;
- rows with identical coefficients (modes with equal dynamics repeat big-M rows) are kept once,
  with the smallest right-hand side, and rows with no coefficient are dropped.

The binaries get the regularization eps * delta^2: since exactly one binary per branching step
is 1 at an integer point, it adds the constant eps * (number of branching steps) to every
integer solution (removed again), so the search is exact while the Hessian is positive definite.

Where: this module builds the state-independent model once per problem (``CondensedMiqp``, the
condensing and row blocks, in numpy) and hands it to C++ (``modemap.core.CondensedMiqpModel``,
cpp/src/exact_miqp.cpp), which does everything that depends on the state: the boxes, the
instance, the relaxation, the incumbents and the search (0.1-0.3 ms for a pendulum state).

Incumbents: the caller's sequences, two roundings of the root relaxation, then a local search
(one step's mode changed at a time); each sequence is first screened by its own boxes (Reach
with the whole sequence fixed: empty means infeasible, no QP), and its QP is solved in one DAQP
workspace per state that holds the rows of every possible mode (set up once; a sequence switches
its rows on by their bounds).

Search: DAQP's branch and bound (binaries as simple bounds of sense 16, node QPs warm started
from the parent's working set, depth first). An incumbent (e.g. the sequence of a nearby state)
prunes through DAQP's ``fval_bound``. The time limit is DAQP's own; at expiry the best integer
solution is returned with the root relaxation's value as the lower bound.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

#: regularization of the binaries, relative to the mean diagonal of the continuous Hessian
BINARY_REG = 1e-4


def _row_normalize(A, b):
    nrm = np.linalg.norm(A, axis=1)
    nrm[nrm == 0] = 1.0
    return A / nrm[:, None], b / nrm


@dataclass
class CondensedResult:
    status: str          # "optimal" | "infeasible" | "time_limit" | "error"
    z: Optional[tuple]
    cost: float          # MIQP objective (2a) of the returned integer solution
    bound: float         # proven lower bound on the optimal cost (cost when optimal)
    nodes: int
    solve_time_s: float
    message: str = ""
    n_binaries: int = 0
    n_rows: int = 0


class CondensedMiqp:
    """The state-independent part of the condensed model of one MpcProblem (build once)."""

    def __init__(self, problem):
        sys_ = problem.system
        n, m, N, s = sys_.n, sys_.m, problem.N, sys_.n_modes
        self.problem = problem
        self.n, self.m, self.N, self.s = n, m, N, s
        modes = sys_.modes
        A1, B1, c1 = modes[0].A, modes[0].B, modes[0].c
        # low-rank mode differences: Delta_i = E Phi_i
        deltas = [np.hstack([md.A - A1, md.B - B1, (md.c - c1)[:, None]]) for md in modes]
        stacked = np.hstack(deltas)
        U, S, _ = np.linalg.svd(stacked, full_matrices=False)
        scale = max(1.0, float(S[0]) if S.size else 1.0)
        r = int(np.sum(S > 1e-12 * scale))
        E = U[:, :r]
        self.r = r
        self.Phi = [E.T @ D for D in deltas]          # (r, n + m + 1) each; Phi_1 = 0
        for D, Ph in zip(deltas, self.Phi):
            assert np.allclose(E @ Ph, D, atol=1e-9 * scale)
        # condensed mode-1 dynamics: x_t = Ax[t] x0 + Bz[t] zeta + cx[t], zeta = (u, w)
        nz = N * (m + r)
        self.nz = nz
        Ax = np.zeros((N + 1, n, n))
        Bz = np.zeros((N + 1, n, nz))
        cx = np.zeros((N + 1, n))
        Ax[0] = np.eye(n)
        for t in range(N):
            Ax[t + 1] = A1 @ Ax[t]
            Bz[t + 1] = A1 @ Bz[t]
            Bz[t + 1][:, t * m:(t + 1) * m] += B1
            Bz[t + 1][:, N * m + t * r:N * m + (t + 1) * r] += E
            cx[t + 1] = A1 @ cx[t] + c1
        self.Ax, self.Bz, self.cx = Ax, Bz, cx
        # selectors of u_t and w_t in zeta
        self.Su = np.zeros((N, m, nz))
        self.Sw = np.zeros((N, r, nz))
        for t in range(N):
            self.Su[t][:, t * m:(t + 1) * m] = np.eye(m)
            self.Sw[t][:, N * m + t * r:N * m + (t + 1) * r] = np.eye(r)
        # v_t = (x_t, u_t) = Vz[t] zeta + Vx[t] x0 + v0[t]
        self.Vz = np.concatenate([Bz[:N], self.Su], axis=1)          # (N, n+m, nz)
        self.Vx = np.concatenate([Ax[:N], np.zeros((N, m, n))], axis=1)
        self.v0 = np.concatenate([cx[:N], np.zeros((N, m))], axis=1)
        # cost (2a): zeta' Hz zeta + 2 zeta'(Fz x0 + fz) + x0'Y x0 + 2 y'x0 + y0
        from .condensing import state_cost

        Hz, Fz, fz, Y, y, y0 = state_cost(problem, Ax, Bz, cx)
        for t in range(N):
            Hz += self.Su[t].T @ problem.R @ self.Su[t]
        self.Hz = 0.5 * (Hz + Hz.T)
        self.Fz, self.fz, self.Y, self.y, self.y0 = Fz, fz, Y, y, y0
        self.eps = BINARY_REG * max(1e-12, float(np.mean(np.diag(self.Hz))))
        # domains: rows normalized; boxes of each domain (LPs, cached on the system)
        boxes = problem.system.domain_boxes()
        self.box_lo = np.array([b[0] for b in boxes])      # (s, n+m)
        self.box_hi = np.array([b[1] for b in boxes])
        self.dom_A, self.dom_b = [], []
        for md in modes:
            A_, b_ = _row_normalize(md.domain.A, md.domain.b)
            self.dom_A.append(A_)
            self.dom_b.append(b_)
        # rows common to every domain (same normalized row and offset) are hard constraints
        self.common = []
        for i in range(s):
            mask = np.ones(len(self.dom_b[i]), dtype=bool)
            for j in range(s):
                if j == i:
                    continue
                Aj, bj = self.dom_A[j], self.dom_b[j]
                same = (np.abs(self.dom_A[i][:, None, :] - Aj[None]).max(axis=2) < 1e-12) & \
                       (np.abs(self.dom_b[i][:, None] - bj[None]) < 1e-12)
                mask &= same.any(axis=1)
            self.common.append(mask)
        self.common_A = self.dom_A[0][self.common[0]]
        self.common_b = self.dom_b[0][self.common[0]]
        self.spec_A = [A_[~c] for A_, c in zip(self.dom_A, self.common)]
        self.spec_b = [b_[~c] for b_, c in zip(self.dom_b, self.common)]
        Xg = problem.terminal_set
        self.Xg_A, self.Xg_b = _row_normalize(Xg.A, Xg.b)
        self.Xg_lo, self.Xg_hi = Xg.bounding_box()
        self._AB = np.array([np.hstack([md.A, md.B]) for md in modes])
        self._c = np.array([md.c for md in modes])
        self.x_lo = self.box_lo[:, :n].min(axis=0)
        self.x_hi = self.box_hi[:, :n].max(axis=0)
        # row blocks on zeta, precomputed per step: rows R v_t <= b become
        # (R Vz[t]) zeta <= (b - R v0[t]) - (R Vx[t]) x0
        def block(R, b, t):
            return (R @ self.Vz[t], b - R @ self.v0[t], R @ self.Vx[t])
        self.common_rows = [block(self.common_A, self.common_b, t) for t in range(N)]
        self.spec_rows = [[block(self.spec_A[i], self.spec_b[i], t) for i in range(s)]
                          for t in range(N)]
        # w_t - Phi_x v_t = Phi_c  as  (Sw - Px Vz) zeta = (Phi_c + Px v0) + (Px Vx) x0
        self.w_rows = [[(self.Sw[t] - Ph[:, :-1] @ self.Vz[t], Ph[:, -1] + Ph[:, :-1] @ self.v0[t],
                         -(Ph[:, :-1] @ self.Vx[t])) for Ph in self.Phi] for t in range(N)]
        self.Xg_rows = (self.Xg_A @ Bz[N], self.Xg_b - self.Xg_A @ cx[N], self.Xg_A @ Ax[N])

    # reachability ---------------------------------------------------------------------------
    def __getstate__(self):
        # the C++ model (a pybind11 object) does not pickle: it is rebuilt where it is used
        state = dict(self.__dict__)
        state.pop("native", None)
        return state

    def export(self) -> dict:
        """The model as the C++ oracle (modemap.core.CondensedMiqpModel) takes it."""
        f = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
        blk = lambda b: (f(b[0]), f(b[1]), f(b[2]))  # noqa: E731
        return dict(
            n=self.n, m=self.m, N=self.N, s=self.s, r=self.r, nz=self.nz,
            box_lo=f(self.box_lo), box_hi=f(self.box_hi), dom_A=[f(a) for a in self.dom_A],
            dom_b=[f(b) for b in self.dom_b], AB=[f(a) for a in self._AB], c=f(self._c),
            x_lo=f(self.x_lo), x_hi=f(self.x_hi), xg_lo=f(self.Xg_lo), xg_hi=f(self.Xg_hi),
            common_A=f(self.common_A), common_b=f(self.common_b),
            spec_A=[f(a) for a in self.spec_A], spec_b=[f(b) for b in self.spec_b],
            common_rows=[blk(b) for b in self.common_rows],
            spec_rows=[[blk(b) for b in row] for row in self.spec_rows],
            w_rows=[[blk(b) for b in row] for row in self.w_rows],
            xg_rows=blk(self.Xg_rows), Phi=[f(P) for P in self.Phi], Hz=f(self.Hz),
            Fz=f(self.Fz), fz=f(self.fz), Y=f(self.Y), y=f(self.y), y0=float(self.y0),
            eps=float(self.eps), Ax=[f(a) for a in self.Ax], Bz=[f(b) for b in self.Bz],
            cx=f(self.cx))

def get_model(problem) -> CondensedMiqp:
    """The problem's model and its C++ counterpart (built once, cached on the problem)."""
    cache = problem.info.setdefault("_condensed_miqp", [])
    if not cache:
        cache.append(CondensedMiqp(problem))
    model = cache[0]
    if getattr(model, "native", None) is None:    # new, or unpickled in another process
        from . import core

        model.native = core.CondensedMiqpModel(model.export())
    return model


def solve(problem, x0, time_limit: Optional[float] = None,
          incumbents: Sequence[Sequence[int]] = (), tighten: bool = True,
          heuristics: bool = True) -> CondensedResult:
    """Exact hybrid MPC (2) at x0 by DAQP's branch and bound on the tightened condensed model
    (the per-state work runs in C++: cpp/src/exact_miqp.cpp).

    ``incumbents``: mode sequences (0-based) to try first; each feasible one is an upper bound
    (others are ignored). ``tighten=False, heuristics=False`` is the plain condensed big-M model
    (constants from the domains' boxes, every mode at every step) under DAQP's own branch and
    bound: the baseline that tools/bench_miqp.py measures side by side. Never raises for solver
    trouble: the status says what happened.
    """
    model = get_model(problem)
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.size != model.n or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must be {model.n} finite numbers")
    if time_limit is not None and not (np.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit}")
    inc = [[int(i) for i in z] for z in incumbents]
    r = model.native.solve(x0, 0.0 if time_limit is None else float(time_limit), inc,
                           bool(tighten), bool(heuristics))
    return CondensedResult(r["status"], r["z"], r["cost"], r["bound"], r["nodes"],
                           r["solve_time_s"], r["message"], r["n_binaries"], r["n_rows"])
