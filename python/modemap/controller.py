"""The Python reference of Algorithm 1 (the online controller on a mode-sequence map).

The C++ controller (cpp/src/controller.cpp, ``modemap.core``) is checked against this class, so
the logic is spelled out step by step and mirrors it field for field.

One step at state x:
  1. A state of the wrong size or with NaN/Inf raises ValueError naming x, and nothing changes
     (the library API's one rule, docs/reliability.md item 25). A period with no usable state
     (none arrived, or the caller refused it) is answered by ``fallback()``: step 5 without a
     state (``state_refused`` set), what modemap-controller sends then.
  2. Candidates: the stored sequences whose region contains x (A x <= b + MEMBERSHIP_TOL; for a
     vertex-form region, conv(vertices), dist(x, conv(vertices)) <= MEMBERSHIP_TOL); a
     sequence stored with several regions counts once, named by the first of them (map order)
     that contains x.
     None: ``uncovered`` (reliability.md item 6). They are ordered by ``order``:
     "cost" (default): by a lower bound of the QP's cost, L_z(x) = J_z(x) + max(0, max_j a_j'x - b_j):
       the unconstrained minimum of the candidate's condensed QP,
       J_z(x) = x'S_z x + 2 s_z'x + r_z, S_z = Y - F'H^-1 F, s_z = y - F'H^-1 f, r_z = y0 - f'H^-1 f,
       raised by the sequence's dual cuts (``dual_cut``, ``dual_cuts``: the multipliers of its
       QP at the anchors v + DUAL_CUT_ANCHOR (mean - v) of up to MAX_CUTS_PER_REGION stored
       vertices v of each entry),
       the candidates whose unconstrained minimizer -H^-1 (F x + f) is feasible first
       (T_z x <= t_z + MEMBERSHIP_TOL, T_z = -(G H^-1 F + E), t_z = w + G H^-1 f: their J_z(x) is
       their QP cost), ties by map index. In the "cost" and "interval" orders L_z(x) is the
       bound everywhere below (pruning, the shifted-first scan, qp_bounds); in "map" J_z(x);
     "interval": by a point of the interval [L_z(x), U_z(x)] that holds the QP's cost:
       U_z(x) = sum_i w_i J_z(v_i), the QP costs at the entry's stored vertices (solved once)
       weighted by the convex weights w of the membership query of x on them, or, when the
       order decides which QPs run (max_qps set and more candidates other than the shifted
       sequence than the QPs left for them), the convex envelope of those costs at x, the
       smallest such combination (``upper_bound``; J_z is convex on X_f^z, which holds the
       vertices). The key is J_z(x)
       where the unconstrained minimizer is feasible (the interval is one point), else the
       geometric mean ``interval_midpoint(L_z(x), U_z(x))``; candidates without a finite U_z(x)
       after the others, by L_z(x); ties by map index;
     "map": map order.
  3. QPs, in this order, at most ``max_qps`` of them (None = all): the shifted previous sequence
     (z_1, ..., z_{N-1}, mode 1) when there is a previous plan (Theorem 1: feasible on the nominal
     system), then the ordered candidates, skipping a candidate equal to the shifted sequence.
     Bound pruning (``bound_pruning``, default on): task i of that fixed list is skipped
     (``qps_pruned``; not attempted) when its bound J_z(x) is >= the cheapest cost among tasks
     0 .. i - ``prune_lag`` plus PRUNE_MARGIN * (1 + |cost|) (the C++ controller's lag is its
     thread count; 1 = every earlier task). Such a task can neither win nor tie, so the outcome
     is that of the unpruned list. With a plan, bound pruning also solves the shifted sequence's
     QP first and keeps, before anything else, only the candidates whose bound is below its cost
     plus PRUNE_MARGIN * (1 + |cost|) (the C++ controller does not test the others' regions);
     ``n_candidates`` then counts the kept ones and ``candidates_complete`` is False
     (``uncovered`` stays exact).
     Lazy membership (``lazy_membership``, default on, with ``max_qps``): the C++ controller tests
     regions only until the task list is full (controller.hpp); the QPs are the same, but
     ``n_candidates`` then counts what it found: with need = max_qps - (1 if a plan else 0) and
     L' the ordered candidates other than the shifted sequence, if need = 0 and the shifted
     sequence is a candidate: 1; else with "interval" all of them (its key needs every
     candidate's query); else if L' has q = max(need, 1) elements: those of L' whose key
     (tight, bound) -- "map": the position -- is <= that of the q-th; ``candidates_complete`` is
     then False. Otherwise all of them (complete).
  4. The cheapest solved QP wins, ties going to the earlier one; its u_0 is applied and its
     (z, u) becomes the plan.
  5. No QP solved: the fallbacks of reliability.md item 5, in order: "shifted_plan" (the next
     input of the previous plan, its sequence shifted with mode 1 appended; at most N - 1 times in
     a row), "lqr" (u = K x when x is in X_g), "safe_default" (u = 0, or ``safe_input``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .condensing import condense
from .map_file import RegionStack
from .qp import solve_condensed

MEMBERSHIP_TOL = 1e-9
PRUNE_MARGIN = 1e-9   # ControllerSettings::kPruneMargin
TERMINAL_TOL = 1e-9
FALLBACKS = (None, "shifted_plan", "lqr", "safe_default")
CANDIDATE_ORDERS = ("cost", "interval", "map")
DEFAULT_ORDER = "cost"       # ControllerSettings::kDefaultCandidateOrder
DUAL_CUT_ANCHOR = 0.3        # kDualCutAnchor (cpp/src/controller.cpp)
MAX_CUTS_PER_REGION = 1024    # kMaxDualCutsPerRegion (cpp/include/modemap/sequence_bound.hpp)


def cut_vertices(count: int) -> list:
    """The stored vertices (indices, map order) of an entry with ``count`` vertices whose anchors
    give its dual cuts: all up to MAX_CUTS_PER_REGION, else floor(i count / MAX_CUTS_PER_REGION)
    for i < MAX_CUTS_PER_REGION (modemap::CutVertices)."""
    k = min(count, MAX_CUTS_PER_REGION)
    return [i * count // k for i in range(k)]
CUT_ORDERS = ("interval", "cost")   # the orders whose bound has the dual cuts


@dataclass(frozen=True)
class UnconstrainedBound:
    """J_z(x) = x'S x + 2 s'x + r: the minimum over all u of the condensed cost q_z(u, x), hence a
    lower bound of the QP's optimal cost (what the "cost" candidate order sorts by)."""

    S: np.ndarray
    s: np.ndarray
    r: float
    T: np.ndarray    # the minimizer -H^-1 (F x + f) is feasible iff T x <= t
    t: np.ndarray

    @classmethod
    def of(cls, qp) -> "UnconstrainedBound":
        L = np.linalg.cholesky(qp.H)
        HiF = np.linalg.solve(L.T, np.linalg.solve(L, qp.F))
        Hif = np.linalg.solve(L.T, np.linalg.solve(L, qp.f))
        S = qp.Y - qp.F.T @ HiF
        return cls(0.5 * (S + S.T), qp.y - qp.F.T @ Hif, float(qp.y0 - qp.f @ Hif),
                   -(qp.G @ HiF + qp.E), qp.w + qp.G @ Hif)

    def __call__(self, x) -> float:
        return float(self.r + 2.0 * self.s @ x + x @ self.S @ x)

    def tight(self, x, tol: float = MEMBERSHIP_TOL) -> bool:
        """The unconstrained minimizer is feasible at x (then J_z(x) is the QP's cost)."""
        return bool(np.all(self.T @ x <= self.t + tol))


def dual_cut(qp, bound: UnconstrainedBound, chol, lam) -> Optional[tuple]:
    """(a, b) with min_u {q_z(u, x) : G u <= w + E x} >= J_z(x) + a'x - b at every state x, from
    multipliers lam >= 0 of the QP's rows (weak duality: the dual function at lam is
    J_z(x) - lam'(t - T x) - lam'G H^-1 G'lam / 4), so a = T'lam, b = lam't + lam'G H^-1 G'lam / 4
    (chol: the Cholesky factor L of H = L L'); equality where lam are the QP's multipliers. None
    when lam is not finite and >= 0 (the C++ controller's DualCut,
    cpp/include/modemap/condensing.hpp)."""
    lam = np.asarray(lam, dtype=float).reshape(-1)
    if lam.shape != (qp.G.shape[0],) or not np.all(np.isfinite(lam)) or np.any(lam < 0):
        return None
    g = np.linalg.solve(chol, qp.G.T @ lam)
    a, b = bound.T.T @ lam, float(lam @ bound.t + 0.25 * g @ g)
    return (a, b) if np.all(np.isfinite(a)) and np.isfinite(b) else None


def interval_midpoint(lo: float, hi: float) -> float:
    """The "interval" key of a cost in [lo, hi]: the geometric mean sqrt(lo hi) (the midpoint on
    the log scale: the upper bounds are often an order of magnitude above the costs), at least
    lo; 0 when lo <= 0 (the C++ controller's IntervalMidpoint)."""
    if not lo > 0.0:
        return max(lo, 0.0)
    return float(np.sqrt(lo) * np.sqrt(max(hi, lo)))


@dataclass
class ControlStep:
    """Outcome of one step (mirrors modemap::StepResult of the C++ controller)."""

    u: np.ndarray                   # applied input u_0, always finite
    z: Optional[tuple]              # 0-based mode sequence of the applied plan; None after lqr/default
    cost: float                     # q_z(u, x) of the applied QP; inf after a fallback
    n_candidates: int               # distinct candidates (found so far, unless candidates_complete)
    qps_solved: int                 # QPs attempted in this step
    fallback: Optional[str] = None  # None, "shifted_plan", "lqr" or "safe_default"
    qps_feasible: int = 0           # of those, solved
    chosen_index: int = -1          # stored index of the applied sequence; -1: shifted or fallback
    shifted_chosen: bool = False    # the shifted previous sequence won
    uncovered: bool = False         # x lies in no stored region
    state_refused: bool = False     # fallback(): no usable state this period (step never sets it)
    qp_indices: list = field(default_factory=list)  # per QP attempted: stored index, -1 = shifted
    qp_costs: list = field(default_factory=list)    # per QP attempted: cost, inf unless solved
    qp_bounds: list = field(default_factory=list)   # per QP attempted: its bound J_z(x)
    qps_pruned: int = 0             # tasks skipped by bound pruning
    candidates_complete: bool = True  # n_candidates is all of Z_f(x) (lazy membership did not stop)

    def to_json(self) -> dict:
        return {"u": self.u.tolist(), "mode_sequence": None if self.z is None else
                [i + 1 for i in self.z], "cost": self.cost if np.isfinite(self.cost) else None,
                "candidates": self.n_candidates, "candidates_complete": self.candidates_complete,
                "qps_solved": self.qps_solved, "qps_pruned": self.qps_pruned,
                "qps_feasible": self.qps_feasible, "fallback": self.fallback,
                "chosen_index": self.chosen_index, "shifted_chosen": self.shifted_chosen,
                "uncovered": self.uncovered, "state_refused": self.state_refused}


class ReferenceController:
    """Algorithm 1 on a ModeSequenceMap (see the module docstring for the exact rules)."""

    def __init__(self, mmap, max_qps: Optional[int] = None, safe_input=None,
                 order: str = DEFAULT_ORDER,
                 lazy_membership: bool = True, bound_pruning: bool = True, prune_lag: int = 1):
        if max_qps is not None and int(max_qps) < 1:
            raise ValueError(f"max_qps must be >= 1 (or None for all), got {max_qps}")
        if int(prune_lag) < 1:
            raise ValueError(f"prune_lag must be >= 1, got {prune_lag}")
        self.lazy_membership, self.bound_pruning = bool(lazy_membership), bool(bound_pruning)
        self.prune_lag = int(prune_lag)
        if order not in CANDIDATE_ORDERS:
            raise ValueError(f"order must be one of {CANDIDATE_ORDERS}, got {order!r}")
        self.order = order
        self.map = mmap
        self.problem = mmap.problem
        self.n, self.m, self.N = self.problem.n, self.problem.m, self.problem.N
        self.max_qps = None if max_qps is None else int(max_qps)
        self.safe_input = (np.zeros(self.m) if safe_input is None
                           else np.asarray(safe_input, dtype=float).reshape(self.m))
        self._qps, self._bounds = {}, {}
        self.stored_qps = [self._qp(s.z) for s in mmap.sequences]
        first = {}
        #: owner[k]: the first stored index (map order) of sequence k's mode sequence
        self.owner = [first.setdefault(tuple(s.z), k) for k, s in enumerate(mmap.sequences)]
        self._regions = RegionStack(mmap.sequences, self.n)
        self._stored_z = {}     # stored sequence -> its entries, map order
        for k, sq in enumerate(mmap.sequences):
            self._stored_z.setdefault(tuple(int(i) for i in sq.z), []).append(k)
        self._vertex_costs, self._anchor_lams, self._cuts = {}, {}, {}
        self.reset()

    def _qp(self, z):
        z = tuple(int(i) for i in z)
        if z not in self._qps:
            self._qps[z] = condense(self.problem, z)
            self._bounds[z] = UnconstrainedBound.of(self._qps[z])
        return self._qps[z]

    def bound(self, z, x) -> float:
        """The lower bound of sequence z's QP cost at x: J_z(x), the unconstrained minimum of its
        condensed QP; in the CUT_ORDERS ("cost", "interval"), for a stored sequence, J_z(x) plus
        the largest of its dual cuts above 0 (``dual_cuts``)."""
        z = tuple(int(i) for i in z)
        self._qp(z)
        x = np.asarray(x, dtype=float)
        j = self._bounds[z](x)
        if self.order not in CUT_ORDERS or z not in self._stored_z:
            return j
        A, b = self.dual_cuts(z)
        return j + max(0.0, float(np.max(A @ x - b, initial=0.0)))

    def dual_cuts(self, z):
        """(A, b): the dual cuts (``dual_cut``) of stored sequence z from the multipliers of its
        QPs at the anchors v + DUAL_CUT_ANCHOR (mean - v) of the stored vertices v at
        ``cut_vertices`` of all its entries (mean: the entry's vertex mean; those with a
        multiplier > 0), so
        J_z(x) + max(0, max_i A_i x - b_i) <= its QP cost at every x, exactly at the anchors."""
        z = tuple(int(i) for i in z)
        if z not in self._cuts:
            qp, cuts = self._qp(z), []
            chol = np.linalg.cholesky(qp.H)
            for k in self._stored_z[z]:
                for lam in self._anchor_multipliers(k):
                    if lam is not None and lam.max(initial=0.0) > 0.0:
                        c = dual_cut(qp, self._bounds[z], chol, lam)
                        if c is not None:
                            cuts.append(c)
            self._cuts[z] = (np.array([a for a, _ in cuts]).reshape(-1, self.n),
                             np.array([b for _, b in cuts], dtype=float))
        return self._cuts[z]

    def vertex_costs(self, k) -> np.ndarray:
        """The QP cost of stored entry k's sequence at each of its stored vertices (inf where that
        QP is not solved): the values behind the "interval" order's upper bound."""
        if k not in self._vertex_costs:
            qp = self.stored_qps[k]
            self._vertex_costs[k] = np.array(     # QpSolution.cost is inf unless solved
                [solve_condensed(qp, v).cost for v in self.map.sequences[k].vertices],
                dtype=float).reshape(-1)
        return self._vertex_costs[k]

    def _anchor_multipliers(self, k) -> list:
        """The multipliers (None where not solved) of stored entry k's QP at the anchors
        v + DUAL_CUT_ANCHOR (mean - v) of its vertices v at ``cut_vertices`` (mean: the mean of
        all its vertices)."""
        if k not in self._anchor_lams:
            qp, V = self.stored_qps[k], self.map.sequences[k].vertices
            mean = V.mean(axis=0) if len(V) else None
            self._anchor_lams[k] = [solve_condensed(qp, V[i] + DUAL_CUT_ANCHOR * (mean - V[i])).lam
                                    for i in cut_vertices(len(V))]
        return self._anchor_lams[k]

    def upper_bound(self, k, x, envelope: bool = True) -> float:
        """An upper bound of stored entry k's QP cost at x from its vertex costs (J_z is convex
        on X_f^z): with ``envelope`` their convex envelope at x, min sum_i w_i J_z(v_i) over the
        convex weights w with sum_i w_i v_i = x (modemap.core.hull_upper_bound, the C++
        controller's simplex), else sum_i w_i J_z(v_i) for the weights of the membership query
        (modemap.core.hull_weights). inf when x is not within MEMBERSHIP_TOL of the hull or no
        combination of solved vertex QPs gives x."""
        from . import core

        V = self.map.sequences[k].vertices
        x = np.asarray(x, dtype=float)
        if len(V) == 0:
            return np.inf
        if envelope:
            return float(core.hull_upper_bound(V, self.vertex_costs(k), x, MEMBERSHIP_TOL))
        inside, S, w = core.hull_weights(V, x, MEMBERSHIP_TOL)
        if not inside:
            return np.inf
        u = float(w @ self.vertex_costs(k)[S])
        return u if np.isfinite(u) else np.inf

    def _interval_key(self, k, bound, x, envelope):
        """(no finite upper bound, key): key = J_z(x) when the unconstrained minimizer is
        feasible, else interval_midpoint(L_z(x), U_z(x)) (module docstring, step 2)."""
        if self._bounds[tuple(self.map.sequences[k].z)].tight(x):
            return (False, bound)
        u = self.upper_bound(k, x, envelope)
        return (False, interval_midpoint(bound, u)) if np.isfinite(u) else (True, bound)

    def _interval_sort(self, cands, x, need, shifted=None):
        """Sorts (index, bound) pairs in place by the interval key: with the envelope bound when
        more of them than ``need`` (None: all QPs) are other than the shifted sequence."""
        others = sum(1 for k, _ in cands if tuple(self.map.sequences[k].z) != shifted)
        envelope = need is not None and others > need
        cands.sort(key=lambda kb: (*self._interval_key(kb[0], kb[1], x, envelope), kb[0]))

    def reset(self):
        """Forget the previous plan: the next step is a tau = 0 step."""
        self.plan_z: Optional[tuple] = None
        self.plan_u: Optional[np.ndarray] = None   # (N, m)
        self.plan_remaining = 0

    def candidates(self, x) -> list:
        """Stored indices whose region contains x, in map order."""
        return self._regions.containing(x, MEMBERSHIP_TOL)

    def ordered_candidates(self, x) -> list:
        """[(stored index, J_z(x))] of the distinct candidates at x in the QP order of a tau = 0
        step."""
        out = self._ordered(x)
        if self.order == "interval":
            self._interval_sort(out, np.asarray(x, dtype=float).reshape(-1), self.max_qps)
        return out

    def _ordered(self, x) -> list:
        """The distinct candidates at x, with their bounds, in the candidate order ("interval":
        not sorted here, see _interval_sort)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        out, seen = [], set()
        for k in self.candidates(x):
            if self.owner[k] not in seen:       # the first region of its sequence containing x
                seen.add(self.owner[k])
                out.append((k, self.bound(self.map.sequences[k].z, x)))
        if self.order == "cost":
            z = lambda k: tuple(self.map.sequences[k].z)
            out.sort(key=lambda kb: (not self._bounds[z(kb[0])].tight(x), kb[1], kb[0]))
        return out

    def step(self, x) -> ControlStep:
        """One step at state x (module docstring). ValueError naming x for a state of the wrong
        size or with a NaN/Inf entry; the controller is then unchanged."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.size != self.n:
            raise ValueError(f"ReferenceController.step: x has {x.size} entries, the map's state "
                             f"has {self.n}")
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            raise ValueError(f"ReferenceController.step: x[{bad[0]}] is not finite "
                             f"({float(x[bad[0]])}); a state must be finite")
        cands = self._ordered(x)
        shifted = None if self.plan_z is None else self.plan_z[1:] + (0,)
        # shifted first: its QP before membership; a sequence whose bound is at or above its
        # cost (+ PRUNE_MARGIN relative) can neither win nor tie and is not tested
        first = None
        listed, thresholded = cands, False
        if shifted is not None and self.bound_pruning:
            first = solve_condensed(self._qp(shifted), x)
            if first.solved:
                below = first.cost + PRUNE_MARGIN * (1 + abs(first.cost))
                listed, thresholded = [(k, b) for k, b in cands if b < below], True
        if self.order == "interval":
            need = None if self.max_qps is None else self.max_qps - (0 if shifted is None else 1)
            self._interval_sort(listed, x, need, shifted)
        n_cand, complete = self._candidates_found(x, listed, shifted)
        complete = complete and not thresholded
        r = ControlStep(self.safe_input.copy(), None, np.inf, n_cand, 0, uncovered=not cands,
                        candidates_complete=complete)
        tasks = []                                          # (stored index or -1, qp, bound)
        if shifted is not None:
            tasks.append((-1, self._qp(shifted), self.bound(shifted, x)))
        limit = self.max_qps if self.max_qps is not None else len(cands) + 1
        for k, bnd in listed:
            if len(tasks) >= limit:
                break
            if shifted is not None and tuple(self.map.sequences[k].z) == shifted:
                continue
            tasks.append((k, self.stored_qps[k], bnd))
        tasks = tasks[:limit]
        best = None
        costs = []                                          # per task: cost, inf unless solved
        for i, (k, qp, bnd) in enumerate(tasks):
            earlier = costs[:max(0, i - self.prune_lag + 1)]
            low = min(earlier, default=np.inf)
            if self.bound_pruning and np.isfinite(low) and bnd >= low + PRUNE_MARGIN * (1 + abs(low)):
                r.qps_pruned += 1
                costs.append(np.inf)
                continue
            sol = first if (i == 0 and first is not None) else solve_condensed(qp, x)
            costs.append(sol.cost if sol.solved else np.inf)
            r.qps_solved += 1
            r.qp_indices.append(k)
            r.qp_bounds.append(bnd)
            r.qp_costs.append(sol.cost if sol.solved else np.inf)
            if sol.solved:
                r.qps_feasible += 1
                if best is None or sol.cost < best[2]:
                    best = (k, qp, sol.cost, sol.u)
        if best is None:
            return self._fallback(r, x)
        k, qp, cost, u = best
        r.u = u[:self.m].copy()
        r.z, r.cost, r.chosen_index, r.shifted_chosen = qp.z, cost, k, k < 0
        self.plan_z, self.plan_u, self.plan_remaining = qp.z, u.reshape(self.N, self.m), self.N - 1
        return r

    def _candidates_found(self, x, cands, shifted):
        """(n_candidates, candidates_complete) as the C++ lazy membership reports them (module
        docstring, step 3) for the ordered candidates ``cands``."""
        if not self.lazy_membership or self.max_qps is None:
            return len(cands), True
        need = self.max_qps - (0 if shifted is None else 1)
        others = [(k, b) for k, b in cands
                  if shifted is None or tuple(self.map.sequences[k].z) != shifted]
        if need == 0 and len(others) < len(cands):
            return 1, False
        q = max(need, 1)
        if len(others) < q:
            return len(cands), True
        if self.order == "map":
            return q, False
        if self.order == "interval":   # every candidate's key needs its hull query
            return len(cands), True
        key = lambda kb: (not self._bounds[tuple(self.map.sequences[kb[0]].z)].tight(x), kb[1])
        last = key(others[q - 1])
        return sum(1 for c in others if key(c) <= last), False

    def fallback(self) -> ControlStep:
        """No usable state this period (none arrived, or the caller refused the one that did):
        the fallbacks of step 5 without a state -- the shifted previous plan while it lasts, else
        the safe default (the terminal LQR law needs a state) -- with ``state_refused`` set, as
        modemap-controller answers such a period (modemap.core's ``Controller.fallback()``)."""
        r = ControlStep(self.safe_input.copy(), None, np.inf, 0, 0, state_refused=True)
        return self._fallback(r, None)

    def _fallback(self, r: ControlStep, x) -> ControlStep:
        r.cost, r.chosen_index, r.shifted_chosen = np.inf, -1, False
        if self.plan_z is not None and self.plan_remaining > 0:
            self.plan_z = self.plan_z[1:] + (0,)
            self.plan_u = np.vstack([self.plan_u[1:], np.zeros((1, self.m))])
            self.plan_remaining -= 1
            r.u, r.z, r.fallback = self.plan_u[0].copy(), self.plan_z, "shifted_plan"
            return r
        self.plan_z, self.plan_u, self.plan_remaining = None, None, 0
        if x is not None and self.problem.terminal_set.contains(x, TERMINAL_TOL):
            u = self.problem.K @ x
            if np.all(np.isfinite(u)):
                r.u, r.fallback = u, "lqr"
                return r
        r.u, r.fallback = self.safe_input.copy(), "safe_default"
        return r


class ExactController:
    """Exact hybrid MPC (2) with the same step interface: the oracle's z*(x), then its QP."""

    def __init__(self, problem, oracle=None):
        from .coverage import make_oracle

        self.problem = problem
        self.oracle = oracle if oracle is not None else make_oracle(problem)
        self._qps = {}
        self._last = None
        self.last_status = ""

    def reset(self):
        self._last = None

    def step(self, x) -> ControlStep:
        x = np.asarray(x, dtype=float).reshape(-1)
        m = self.problem.m
        # the previous sequence shifted (ending in mode 1) is a feasible incumbent (Theorem 1)
        inc = [] if self._last is None else [tuple(self._last[1:]) + (0,)]
        res = self.oracle(x, incumbents=inc)
        self.last_status = res.status
        if res.z is None:
            return ControlStep(np.zeros(m), None, np.inf, 0, 0, fallback="safe_default")
        z = tuple(res.z)
        if z not in self._qps:
            self._qps[z] = condense(self.problem, z)
        sol = solve_condensed(self._qps[z], x)
        if not sol.solved:
            return ControlStep(np.zeros(m), None, np.inf, 0, 1, fallback="safe_default")
        self._last = z
        return ControlStep(sol.u[:m].copy(), z, sol.cost, 0, 1, qps_feasible=1)


@dataclass
class ClosedLoop:
    states: np.ndarray      # (T + 1, n)
    inputs: np.ndarray      # (T, m)
    modes: list             # active mode (0-based) at each step
    steps: list             # ControlStep per step
    cost: float             # sum of x'Qx + u'Ru over the run (the closed-loop cost)
    error: str = ""         # why the run stopped early, if it did


def run_closed_loop(problem, controller, x0, steps: int) -> ClosedLoop:
    """The nominal PWA system (1) in closed loop with ``controller.step`` (reset first), through
    modemap.simulation.closed_loop."""
    from .simulation import closed_loop

    controller.reset()

    def policy(x):
        st = controller.step(x)
        return st.u, st

    res = closed_loop(problem, policy, x0, steps)
    log = res.infos[:res.steps]
    return ClosedLoop(res.states, res.inputs, list(res.modes), log,
                      res.stage_cost(problem.Q, problem.R), res.stopped)
