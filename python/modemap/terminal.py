"""Terminal ingredients of Theorem 1: P and K from the DARE of mode 1 (H1), and the maximal
constraint-admissible invariant set X_g of x+ = (A_1 + B_1 K) x inside D_1 (H2, Gilbert and Tan).
"""
from __future__ import annotations

import numpy as np
import scipy.linalg

from .polytope import Polytope, solve_lp


def dare_gain(A, B, Q, R):
    """P solving the DARE and K = -(R + B'PB)^-1 B'PA (u = K x)."""
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    P = 0.5 * (P + P.T)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return P, K


def max_invariant_set(Lam, constraints: Polytope, max_steps: int = 500, tol: float = 1e-9,
                      return_steps: bool = False):
    """Maximal invariant set of x+ = Lam x inside {x | H x <= h} (Gilbert and Tan 1991).

    Adds H Lam^k x <= h for k = 1, 2, ... until every new row is implied by the previous ones.
    Requires Lam Schur stable and the constraint set bounded with the origin inside.
    """
    H, h = constraints.A, constraints.b
    if np.max(np.abs(np.linalg.eigvals(Lam))) >= 1:
        raise ValueError("max_invariant_set: the closed loop A_1 + B_1 K is not Schur stable")
    if np.any(h <= 0):
        raise ValueError("max_invariant_set: the origin must be interior to the constraint set")
    A_all, b_all = H.copy(), h.copy()
    Lk = np.eye(Lam.shape[0])
    for k in range(1, max_steps + 1):
        Lk = Lk @ Lam
        rows = H @ Lk
        new = []
        for r, rhs in zip(rows, h):
            st, _, val = solve_lp(-r, np.vstack([A_all, r]), np.concatenate([b_all, [rhs + 1.0]]))
            if st != "optimal":
                raise ValueError(f"max_invariant_set: LP {st} at step {k}")
            if -val > rhs + tol:
                new.append((r, rhs))
        if not new:
            result = Polytope(A_all, b_all).remove_redundancy()
            return (result, k) if return_steps else result
        A_all = np.vstack([A_all] + [r for r, _ in new])
        b_all = np.concatenate([b_all, [rhs for _, rhs in new]])
    raise ValueError(f"max_invariant_set did not converge in {max_steps} steps")
