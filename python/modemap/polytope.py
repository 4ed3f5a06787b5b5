"""H-polytopes {x | A x <= b} on scipy's HiGHS linear programs.

Everything here is exact up to the LP tolerance ``TOL``; nothing is approximated by boxes or grids.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

TOL = 1e-9


class LpError(RuntimeError):
    """An LP that HiGHS could not solve for a reason other than infeasibility or unboundedness."""


def solve_lp(c, A_ub=None, b_ub=None, A_eq=None, b_eq=None, bounds=None):
    """Minimize c'x subject to the constraints; free variables unless ``bounds`` says otherwise.

    Returns (status, x, value) with status one of "optimal", "infeasible", "unbounded".
    """
    n = len(c)
    if bounds is None:
        bounds = [(None, None)] * n
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
    if res.status == 0:
        return "optimal", res.x, float(res.fun)
    if res.status == 2:
        return "infeasible", None, np.inf
    if res.status == 3:
        return "unbounded", None, -np.inf
    raise LpError(f"HiGHS failed (status {res.status}): {res.message}")


@dataclass
class Polytope:
    """The set {x | A x <= b}."""

    A: np.ndarray
    b: np.ndarray

    def __post_init__(self):
        self.A = np.atleast_2d(np.asarray(self.A, dtype=float))
        self.b = np.asarray(self.b, dtype=float).reshape(-1)
        if self.A.shape[0] != self.b.shape[0]:
            raise ValueError(f"polytope has {self.A.shape[0]} rows in A but {self.b.shape[0]} in b")
        if not (np.all(np.isfinite(self.A)) and np.all(np.isfinite(self.b))):
            raise ValueError("polytope data contains NaN or Inf")

    # construction -----------------------------------------------------------------------
    @classmethod
    def from_box(cls, lower, upper) -> "Polytope":
        lower = np.asarray(lower, dtype=float)
        upper = np.asarray(upper, dtype=float)
        n = lower.size
        return cls(np.vstack([np.eye(n), -np.eye(n)]), np.concatenate([upper, -lower]))

    @property
    def dim(self) -> int:
        return self.A.shape[1]

    @property
    def n_facets(self) -> int:
        return self.A.shape[0]

    def intersect(self, other: "Polytope") -> "Polytope":
        if other.dim != self.dim:
            raise ValueError(f"cannot intersect polytopes of dimension {self.dim} and {other.dim}")
        return Polytope(np.vstack([self.A, other.A]), np.concatenate([self.b, other.b]))

    # queries ----------------------------------------------------------------------------
    def contains(self, x, tol: float = TOL) -> bool:
        return bool(np.all(self.A @ np.asarray(x, dtype=float) <= self.b + tol))

    def contains_many(self, X, tol: float = TOL) -> np.ndarray:
        """Membership of each row of X."""
        return np.all(np.asarray(X) @ self.A.T <= self.b + tol, axis=1)

    def chebyshev(self):
        """Center and radius of the largest inscribed ball; radius -inf if empty.

        A radius of 0 means a nonempty polytope without interior. Radius is capped at 1e6 for
        unbounded sets.
        """
        norms = np.linalg.norm(self.A, axis=1)
        n = self.dim
        c = np.zeros(n + 1)
        c[-1] = -1.0
        A_ub = np.hstack([self.A, norms[:, None]])
        status, z, _ = solve_lp(c, A_ub, self.b, bounds=[(None, None)] * n + [(None, 1e6)])
        if status != "optimal":
            return None, -np.inf
        return z[:n], float(z[-1])

    def is_empty(self, tol: float = TOL) -> bool:
        """True when there is no point at all (lower-dimensional polytopes are not empty)."""
        status, _, _ = solve_lp(np.zeros(self.dim), self.A, self.b + tol)
        return status == "infeasible"

    def is_full_dimensional(self, tol: float = 1e-7) -> bool:
        _, r = self.chebyshev()
        return r > tol

    def support(self, direction):
        """max direction'x over the polytope; (value, argmax). +inf when unbounded."""
        status, x, val = solve_lp(-np.asarray(direction, dtype=float), self.A, self.b)
        if status == "unbounded":
            return np.inf, None
        if status == "infeasible":
            raise ValueError("support function of an empty polytope")
        return -val, x

    def bounding_box(self):
        """(lower, upper) from 2 n LPs."""
        lo = np.empty(self.dim)
        hi = np.empty(self.dim)
        for i in range(self.dim):
            e = np.zeros(self.dim)
            e[i] = 1.0
            hi[i], _ = self.support(e)
            v, _ = self.support(-e)
            lo[i] = -v
        return lo, hi

    def remove_redundancy(self, tol: float = 1e-8) -> "Polytope":
        """Drop duplicate, zero and implied rows (one LP per row)."""
        A, b = self.A, self.b
        norms = np.linalg.norm(A, axis=1)
        zero = norms < 1e-12
        if np.any(b[zero] < -tol):
            raise ValueError("polytope is empty: a zero row has a negative right-hand side")
        A, b = A[~zero] / norms[~zero, None], b[~zero] / norms[~zero]
        # exact duplicates (after normalization): keep the tightest
        order = np.lexsort((b,) + tuple(np.round(A, 10).T))
        keep_rows = []
        prev = None
        for i in order:
            key = tuple(np.round(A[i], 10))
            if key != prev:
                keep_rows.append(i)
                prev = key
        keep_rows.sort()
        A, b = A[keep_rows], b[keep_rows]
        keep = np.ones(len(b), dtype=bool)
        for i in range(len(b)):
            keep[i] = False
            others_A, others_b = A[keep], b[keep]
            # maximize a_i x subject to the other kept rows and a_i x <= b_i + 1 (keeps it bounded)
            A_ub = np.vstack([others_A, A[i]])
            b_ub = np.concatenate([others_b, [b[i] + 1.0]])
            status, _, val = solve_lp(-A[i], A_ub, b_ub)
            if status == "infeasible":
                raise ValueError("polytope is empty")
            if -val > b[i] + tol:
                keep[i] = True
        return Polytope(A[keep], b[keep])


class PolytopeStack:
    """Many H-polytopes stacked for vectorized membership: one matrix product for all of them.

    The map's online evaluation (is D_z x <= d_z, for every stored z?) in Python: the coverage
    builder, the reference controller and ``modemap query`` all use it.
    """

    def __init__(self, polytopes, dim: int):
        polytopes = list(polytopes)
        self.count = len(polytopes)
        if polytopes:
            self.A = np.vstack([p.A for p in polytopes])
            self.b = np.concatenate([p.b for p in polytopes])
            counts = [p.n_facets for p in polytopes]
            self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
        else:
            self.A, self.b, self.starts = np.zeros((0, dim)), np.zeros(0), np.zeros(0, int)

    def membership(self, X, tol: float = TOL) -> np.ndarray:
        """Boolean (len(X), count): row i of X inside polytope k."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if self.count == 0:
            return np.zeros((X.shape[0], 0), dtype=bool)
        worst = np.maximum.reduceat(X @ self.A.T - self.b, self.starts, axis=1)
        return worst <= tol

    def containing(self, x, tol: float = TOL) -> list:
        """Indices of the polytopes that contain the single point x, in order."""
        return [int(k) for k in np.flatnonzero(self.membership(x, tol)[0])]
