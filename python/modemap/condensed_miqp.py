"""Exact hybrid MPC (2) as a condensed big-M MIQP, tightened at each state, solved by DAQP.

This is the default oracle of modemap (``formulation="condensed"``, ``solver="daqp"``).

Model. Write every mode as mode 1 plus a low-rank difference: with E (n x r) an orthonormal basis
of the range of all [A_i - A_1, B_i - B_1, c_i - c_1],

    x_{t+1} = A_1 x_t + B_1 u_t + c_1 + E w_t,     w_t = Phi_{z_t} (x_t, u_t, 1),

so x_t is affine in (x0, u, w) and (2) condenses to a QP in (u, w) (N(m + r) variables; r = 2 for
the humanoid, 1 for the pendulum) plus one binary delta_{t,i} per step and *possible* mode. The
disjunction "(x_t, u_t) in D_{z_t} and w_t = Phi_{z_t}(...)" is written with big-M constants.

Tightening at x0 (the levers that make it fast; all are exact, none drops a feasible solution):
- interval reachability: boxes X_t containing every x_t of every feasible solution from x0
  (mode boxes from LPs over the domains, then interval images of the mode dynamics); a mode
  whose domain misses the box of step t is impossible there and gets no binary; a step with one
  possible mode is fixed (its rows are hard, w_t an equality);
- big-M constants from those boxes (not from the domains' global bounding boxes), and a row that
  every other possible mode already satisfies on its box is a hard row;
- rows common to all domains are hard; rows on u_t alone implied by its simple bounds are dropped
  (no row is dropped on the strength of a derived box: that would be circular);
- simple bounds on u_t and w_t from the boxes; an empty box proves infeasibility with no QP.

The binaries get the regularization eps * delta^2: since exactly one binary per branching step
is 1 at an integer point, it adds the constant eps * (number of branching steps) to every
integer solution (removed again), so the search is exact while the Hessian is positive definite.

Search: DAQP's branch and bound (binaries as simple bounds of sense 16, node QPs warm started
from the parent's working set, depth first). An incumbent (e.g. the sequence of a nearby state)
prunes through DAQP's ``fval_bound``. The time limit is DAQP's own; at expiry the best integer
solution is returned with the root relaxation's value as the lower bound.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

#: constraint senses of DAQP (see daqp.solve's docstring)
_SENSE_INEQ, _SENSE_EQ, _SENSE_BINARY = 0, 5, 16
_INF = 1e30
#: feasibility tolerance of the interval tests (absolute, on rows normalized to unit norm)
BOX_TOL = 1e-9
#: regularization of the binaries, relative to the mean diagonal of the continuous Hessian
BINARY_REG = 1e-4


def _row_normalize(A, b):
    nrm = np.linalg.norm(A, axis=1)
    nrm[nrm == 0] = 1.0
    return A / nrm[:, None], b / nrm


def _tighten_box(A, b, lo, hi, passes: int = 2):
    """Shrink the box lo <= v <= hi to (a box around) its intersection with {A v <= b}: feasibility-
    based bound tightening (interval propagation of each row onto each variable). Returns
    (lo, hi), or None when the intersection is empty."""
    lo, hi = lo.copy(), hi.copy()
    pos, neg = A > 0, A < 0
    for _ in range(passes):
        part = np.minimum(A * lo, A * hi)            # min of a_kj v_j on the box
        rowmin = part.sum(axis=1)
        if np.any(rowmin > b + BOX_TOL):
            return None
        slack = (b - rowmin)[:, None] + part          # b_k - sum_{l != j} min a_kl v_l
        with np.errstate(divide="ignore", invalid="ignore"):
            q = slack / A
        new_hi = np.min(np.where(pos, q, np.inf), axis=0)
        new_lo = np.max(np.where(neg, q, -np.inf), axis=0)
        lo = np.maximum(lo, new_lo)
        hi = np.minimum(hi, new_hi)
        if np.any(lo > hi + BOX_TOL):
            return None
        hi = np.maximum(lo, hi)
    return lo, hi


def _box_max(A, lo, hi):
    """max over the box lo <= v <= hi of each row of A (rows of A x (n+m))."""
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return A @ c + np.abs(A) @ r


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
        Hz = np.zeros((nz, nz))
        Fz = np.zeros((nz, n))
        fz = np.zeros(nz)
        Y = np.zeros((n, n))
        y = np.zeros(n)
        y0 = 0.0
        for t in range(N + 1):
            W = problem.Q if t < N else problem.P
            BW = Bz[t].T @ W
            Hz += BW @ Bz[t]
            Fz += BW @ Ax[t]
            fz += BW @ cx[t]
            Y += Ax[t].T @ W @ Ax[t]
            y += Ax[t].T @ W @ cx[t]
            y0 += float(cx[t] @ W @ cx[t])
        for t in range(N):
            Hz += self.Su[t].T @ problem.R @ self.Su[t]
        self.Hz = 0.5 * (Hz + Hz.T)
        self.Fz, self.fz, self.Y, self.y, self.y0 = Fz, fz, Y, y, y0
        ev = np.linalg.eigvalsh(self.Hz)
        self.hessian_pd = bool(ev[0] > 1e-10 * max(1.0, ev[-1]))
        self.eps = BINARY_REG * max(1e-12, float(np.mean(np.diag(self.Hz))))
        # domains: rows normalized; boxes of each domain (LPs, cached on the problem)
        from .hybrid_mpc import _domain_boxes

        boxes = _domain_boxes(problem)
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
        self.mode_dyn = [(md.A, md.B, md.c) for md in modes]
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
        self.u_only = [np.all(self.spec_A[i][:, :n] == 0, axis=1) for i in range(s)]
        self.common_u_only = np.all(self.common_A[:, :n] == 0, axis=1)
        self.Xg_rows = (self.Xg_A @ Bz[N], self.Xg_b - self.Xg_A @ cx[N], self.Xg_A @ Ax[N])

    # reachability ---------------------------------------------------------------------------
    def reachable_boxes(self, x0):
        """Per step t the boxes B[t][i] = (lo, hi) on (x_t, u_t) of every possible mode i (None if
        mode i is impossible at t), or None if some step has no possible mode (infeasible)."""
        n = self.n
        xlo, xhi = x0.copy(), x0.copy()
        out = []
        for t in range(self.N):
            step = []
            nlo = np.full(n, np.inf)
            nhi = np.full(n, -np.inf)
            for i in range(self.s):
                lo = np.concatenate([np.maximum(xlo, self.box_lo[i, :n]), self.box_lo[i, n:]])
                hi = np.concatenate([np.minimum(xhi, self.box_hi[i, :n]), self.box_hi[i, n:]])
                if np.any(lo > hi + BOX_TOL):
                    step.append(None)
                    continue
                hi = np.maximum(lo, hi)
                # the domain's rows shrink the box; an empty result makes the mode impossible
                tight = _tighten_box(self.dom_A[i], self.dom_b[i], lo, hi)
                if tight is None:
                    step.append(None)
                    continue
                lo, hi = tight
                step.append((lo, hi))
                A, B, c = self.mode_dyn[i]
                AB = np.hstack([A, B])
                cen, rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
                ncen = AB @ cen + c
                nrad = np.abs(AB) @ rad
                nlo = np.minimum(nlo, ncen - nrad)
                nhi = np.maximum(nhi, ncen + nrad)
            if all(b is None for b in step):
                return None
            out.append(step)
            if t + 1 < self.N:
                xlo, xhi = np.maximum(nlo, self.x_lo), np.minimum(nhi, self.x_hi)
            else:
                xlo, xhi = np.maximum(nlo, self.Xg_lo), np.minimum(nhi, self.Xg_hi)
            if np.any(xlo > xhi + BOX_TOL):
                return None
            xhi = np.maximum(xlo, xhi)
        return out

    @staticmethod
    def _implied_by_u_bounds(A, b, u_only, n, ulo, uhi):
        """Rows on u_t alone that the simple bounds ulo <= u_t <= uhi imply (safe to drop: the
        simple bounds are constraints of the model)."""
        if not u_only.any():
            return np.zeros(len(b), dtype=bool)
        return u_only & (_box_max(A[:, n:], ulo, uhi) <= b + BOX_TOL)

    # the tightened instance at x0 --------------------------------------------------------------
    def instance(self, x0, boxes=None):
        """DAQP data of the MIQP at x0: dict, or None when infeasibility is proven by the boxes."""
        n, m, N, r, nz = self.n, self.m, self.N, self.r, self.nz
        if boxes is None:
            boxes = self.reachable_boxes(x0)
        if boxes is None:
            return None
        possible = [[i for i in range(self.s) if boxes[t][i] is not None] for t in range(N)]
        # binaries: one per (t, i) with i possible at a step with at least two possible modes
        bin_of = {}
        for t in range(N):
            if len(possible[t]) >= 2:
                for i in possible[t]:
                    bin_of[(t, i)] = len(bin_of)
        nb = len(bin_of)
        Z, UB, LB, EQ, BIN = [], [], [], [], []   # blocks: zeta coefs, rhs, eq flag, binary coefs

        def add(blk, keep=None, bins=(), eq=False, negate=False):
            Gz, g0, Gx = blk
            rhs = g0 - Gx @ x0
            if negate:
                Gz, rhs = -Gz, -rhs
            if keep is not None:
                Gz, rhs = Gz[keep], rhs[keep]
                bins = [(j, c[keep]) for j, c in bins]
            if Gz.shape[0] == 0:
                return
            Z.append(Gz)
            UB.append(rhs)
            EQ.append(eq)
            BIN.append(bins)

        zlo = np.full(nz, -_INF)
        zhi = np.full(nz, _INF)
        for t in range(N):
            poss = possible[t]
            ulo = np.min([boxes[t][i][0][n:] for i in poss], axis=0)
            uhi = np.max([boxes[t][i][1][n:] for i in poss], axis=0)
            zlo[t * m:(t + 1) * m] = ulo
            zhi[t * m:(t + 1) * m] = uhi
            # rows common to all domains are hard
            drop = self._implied_by_u_bounds(self.common_A, self.common_b, self.common_u_only, n,
                                             ulo, uhi)
            add(self.common_rows[t], ~drop)
            if r:   # w_t = Phi_i (v_t, 1): its range over the possible modes bounds w_t
                wlo, whi = np.full(r, np.inf), np.full(r, -np.inf)
                for i in poss:
                    lo, hi = boxes[t][i]
                    Ph = self.Phi[i]
                    cen = Ph[:, :-1] @ (0.5 * (lo + hi)) + Ph[:, -1]
                    rad = np.abs(Ph[:, :-1]) @ (0.5 * (hi - lo))
                    wlo, whi = np.minimum(wlo, cen - rad), np.maximum(whi, cen + rad)
                zlo[N * m + t * r:N * m + (t + 1) * r] = wlo
                zhi[N * m + t * r:N * m + (t + 1) * r] = whi
            if len(poss) == 1:      # a fixed step: its domain rows hard, w_t an equality
                i = poss[0]
                drop = self._implied_by_u_bounds(self.spec_A[i], self.spec_b[i], self.u_only[i],
                                                 n, ulo, uhi)
                add(self.spec_rows[t][i], ~drop)
                if r:
                    add(self.w_rows[t][i], eq=True)
                continue
            # several possible modes: multiple big-M rows, one constant per other mode k from
            # its box (a'v <= b + sum_k M_k delta_k; tighter than one M times (1 - delta_i))
            for i in poss:
                others = [k for k in poss if k != i]
                A_, b_ = self.spec_A[i], self.spec_b[i]
                if A_.shape[0]:
                    Mk = np.array([np.maximum(_box_max(A_, *boxes[t][k]) - b_, 0.0)
                                   for k in others])                 # (others, rows)
                    drop = self._implied_by_u_bounds(A_, b_, self.u_only[i], n, ulo, uhi)
                    add(self.spec_rows[t][i], ~drop,
                        [(bin_of[(t, k)], -Mk[a]) for a, k in enumerate(others)])
                if r:
                    Ph = self.Phi[i]
                    up, dn = [], []
                    for k in others:
                        lo, hi = boxes[t][k]
                        D = self.Phi[k] - Ph           # w - Phi_i v = (Phi_k - Phi_i)(v, 1)
                        cen = D[:, :-1] @ (0.5 * (lo + hi)) + D[:, -1]
                        rad = np.abs(D[:, :-1]) @ (0.5 * (hi - lo))
                        up.append(np.maximum(cen + rad, 0.0))
                        dn.append(np.maximum(-(cen - rad), 0.0))
                    add(self.w_rows[t][i], None,
                        [(bin_of[(t, k)], -up[a]) for a, k in enumerate(others)])
                    add(self.w_rows[t][i], None,
                        [(bin_of[(t, k)], -dn[a]) for a, k in enumerate(others)], negate=True)
        add(self.Xg_rows)                 # terminal set on x_N
        nrow_z = sum(z.shape[0] for z in Z)
        n_sum = len({t for (t, _) in bin_of})
        nv = nb + nz
        A = np.zeros((nrow_z + n_sum, nv))
        bu = np.empty(nrow_z + n_sum)
        bl = np.full(nrow_z + n_sum, -_INF)
        sense = np.zeros(nrow_z + n_sum, dtype=np.intc)
        k = 0
        for Gz, rhs, eq, bins in zip(Z, UB, EQ, BIN):
            h = Gz.shape[0]
            A[k:k + h, nb:] = Gz
            for j, c in bins:
                A[k:k + h, j] += c
            bu[k:k + h] = rhs
            if eq:
                bl[k:k + h] = rhs
                sense[k:k + h] = _SENSE_EQ
            k += h
        for t in sorted({t for (t, _) in bin_of}):   # exactly one mode per branching step
            for i in possible[t]:
                A[k, bin_of[(t, i)]] = 1.0
            bu[k] = bl[k] = 1.0
            sense[k] = _SENSE_EQ
            k += 1
        # simple bounds: binaries first, then zeta
        lo_s = np.concatenate([np.zeros(nb), zlo])
        hi_s = np.concatenate([np.ones(nb), zhi])
        s_s = np.concatenate([np.full(nb, _SENSE_BINARY, dtype=np.intc), np.zeros(nz, dtype=np.intc)])
        H = np.zeros((nv, nv))
        H[:nb, :nb] = 2.0 * self.eps * np.eye(nb)
        H[nb:, nb:] = 2.0 * self.Hz
        f = np.concatenate([np.zeros(nb), 2.0 * (self.Fz @ x0 + self.fz)])
        const = float(x0 @ self.Y @ x0 + 2 * self.y @ x0 + self.y0)
        return dict(H=H, f=f, A=A, bu=np.concatenate([hi_s, bu]), bl=np.concatenate([lo_s, bl]),
                    sense=np.concatenate([s_s, sense]), nb=nb, bin_of=bin_of,
                    possible=possible, const=const, shift=self.eps * n_sum)

    def roundings(self, inst, y, x0) -> list:
        """Mode sequences suggested by a relaxed solution y (heuristic incumbents): the largest
        binary per step, and the mode whose domain the relaxed (x_t, u_t) violates least."""
        m = self.m
        zeta = y[inst["nb"]:]
        z_dom = []
        for t in range(self.N):
            v = np.concatenate([self.Ax[t] @ x0 + self.Bz[t] @ zeta + self.cx[t],
                                zeta[t * m:(t + 1) * m]])
            z_dom.append(min(inst["possible"][t],
                             key=lambda i: float(np.max(self.dom_A[i] @ v - self.dom_b[i]))))
        return [self.sequence_of(inst, y), tuple(z_dom)]

    def sequence_of(self, inst, yv) -> tuple:
        z = []
        for t in range(self.N):
            poss = inst["possible"][t]
            if len(poss) == 1:
                z.append(poss[0])
            else:
                z.append(max(poss, key=lambda i: yv[inst["bin_of"][(t, i)]]))
        return tuple(z)


def get_model(problem) -> CondensedMiqp:
    cache = problem.info.setdefault("_condensed_miqp", [])
    if not cache:
        cache.append(CondensedMiqp(problem))
    return cache[0]


def solve(problem, x0, time_limit: Optional[float] = None,
          incumbents: Sequence[Sequence[int]] = ()) -> CondensedResult:
    """Exact hybrid MPC (2) at x0 by DAQP's branch and bound on the tightened condensed model.

    ``incumbents``: mode sequences (0-based) to try first; each feasible one is an upper bound.
    Never raises for solver trouble: the status says what happened.
    """
    import daqp

    from .condensing import condense
    from .qp import solve_condensed

    t0 = time.perf_counter()
    model = get_model(problem)
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    inst = model.instance(x0)
    if inst is None:
        return CondensedResult("infeasible", None, np.inf, np.inf, 0, time.perf_counter() - t0,
                               "problem (2) is infeasible at this state (proven by the reachable "
                               "boxes: some step meets no domain)")
    nb, nrows = inst["nb"], int(inst["A"].shape[0])

    def result(status, z, cost, bound, nodes, message=""):
        return CondensedResult(status, z, cost, bound, nodes, time.perf_counter() - t0, message,
                               nb, nrows)

    root = _root_relaxation(inst)
    if root is None:
        return result("infeasible", None, np.inf, np.inf, 1,
                      "problem (2) is infeasible at this state (its relaxation is)")
    root_y, root_bound = root
    # incumbents: the caller's sequences, then two roundings of the root relaxation
    best_z, best_cost = None, np.inf
    seen = set()
    for z in [tuple(int(i) for i in z) for z in incumbents] + model.roundings(inst, root_y, x0):
        if z in seen or len(z) != model.N or not all(0 <= i < model.s for i in z):
            continue
        seen.add(z)
        sol = solve_condensed(condense(problem, z), x0)
        if sol.solved and sol.cost < best_cost:
            best_z, best_cost = z, sol.cost
    kwargs = {}
    if best_z is not None:
        if best_cost <= root_bound + 1e-9 * max(1.0, abs(best_cost)):
            return result("optimal", best_z, best_cost, best_cost, 1,
                          "an incumbent meets the root relaxation's bound")
        # DAQP's objective 0.5 y'Hy + f'y = J - const + shift: prune what cannot beat it
        kwargs["fval_bound"] = best_cost - inst["const"] + inst["shift"] + \
            1e-7 * abs(best_cost) + 1e-9
    if time_limit is not None:
        kwargs["time_limit"] = max(time_limit - (time.perf_counter() - t0), 1e-4)
    yv, fval, flag, info = daqp.solve(inst["H"], inst["f"], inst["A"], inst["bu"], inst["bl"],
                                      inst["sense"], **kwargs)
    nodes = int(info.get("nodes", 0)) + 1
    flag = int(flag)
    if flag in (1, 5):      # optimal / feasible (stopped early: the time limit)
        z = model.sequence_of(inst, np.asarray(yv))
        cost = float(fval) + inst["const"] - inst["shift"]
        if best_z is not None and best_cost <= cost:
            z, cost = best_z, best_cost
        if flag == 1:
            return result("optimal", z, cost, cost, nodes)
        return result("time_limit", z, cost, root_bound, nodes,
                      "time limit reached; best incumbent returned")
    if flag == -1:
        if best_z is not None:   # nothing beats the incumbent
            return result("optimal", best_z, best_cost, best_cost, nodes,
                          "no mode sequence beats the incumbent")
        return result("infeasible", None, np.inf, np.inf, nodes,
                      "problem (2) is infeasible at this state")
    if flag == -7:
        if best_z is not None:
            return result("time_limit", best_z, best_cost, root_bound, nodes,
                          "time limit reached; best incumbent returned")
        return result("time_limit", None, np.inf, root_bound, nodes,
                      "time limit reached before any feasible mode sequence was found")
    msg = f"DAQP branch and bound failed (exit flag {flag})"
    if best_z is not None:
        return result("error", best_z, best_cost, root_bound, nodes,
                      msg + "; the best incumbent is feasible but not proven optimal")
    return result("error", None, np.inf, root_bound, nodes, msg)


def _root_relaxation(inst):
    """(y, lower bound on (2)) of the continuous relaxation, or None if it is infeasible.

    Raises RuntimeError if DAQP fails on it for another reason."""
    import daqp

    sense = inst["sense"].copy()
    sense[sense == _SENSE_BINARY] = _SENSE_INEQ
    y, fval, flag, _ = daqp.solve(inst["H"], inst["f"], inst["A"], inst["bu"], inst["bl"], sense)
    if int(flag) == -1:
        return None
    if int(flag) not in (1, 2):
        return np.zeros(inst["A"].shape[1]), -np.inf
    # the relaxation's eps * delta^2 term is at most the shift; subtracting it keeps a bound
    return np.asarray(y), float(fval) + inst["const"] - inst["shift"]
