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
    return _gilbert_tan(Lam, lambda Lk: H @ Lk, h, H.copy(), h.copy(), max_steps, tol,
                        return_steps, f"max_invariant_set did not converge in {max_steps} steps")


def _gilbert_tan(Lam, rows_of, h, A_all, b_all, max_steps, tol, return_steps, not_converged):
    """The loop of Gilbert and Tan: for k = 1, 2, ... add the rows ``rows_of(Lam^k)`` <= h that
    the set so far {A_all z <= b_all} does not imply (an LP each), until none is added."""
    Lk = np.eye(Lam.shape[0])
    for k in range(1, max_steps + 1):
        Lk = Lk @ Lam
        rows = rows_of(Lk)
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
    raise ValueError(not_converged)


def max_invariant_set_parametric(Lam, Hx, Ht, h, theta_lower, theta_upper, max_steps: int = 500,
                                 tol: float = 1e-9, return_steps: bool = False):
    """Maximal invariant set of (x, theta)+ = (Lam x, theta) inside {H_x x + H_t theta <= h} and
    theta in the box [theta_lower, theta_upper] (Gilbert and Tan on the augmented system,
    docs/parametric.md): X_g = {(x, theta) | theta in Theta, H_x Lam^k x + H_t theta <= h for all
    k >= 0}. Its slice at a fixed theta is the maximal invariant set of x+ = Lam x inside
    {H_x x <= h - H_t theta}, the fixed system's X_g.

    Requires Lam Schur stable and the origin of x interior for every theta in Theta (each row's
    smallest slack over the box positive), which makes X_g finitely determined: the rows
    H_x Lam^k x + H_t theta <= h tend to H_t theta <= h, implied with a margin on Theta.
    ValueError otherwise, or if not determined within ``max_steps``."""
    Hx, Ht = np.atleast_2d(np.asarray(Hx, float)), np.atleast_2d(np.asarray(Ht, float))
    h = np.asarray(h, float).reshape(-1)
    lo, hi = np.asarray(theta_lower, float).reshape(-1), np.asarray(theta_upper, float).reshape(-1)
    n, p = Hx.shape[1], Ht.shape[1]
    if np.max(np.abs(np.linalg.eigvals(Lam))) >= 1:
        raise ValueError("max_invariant_set: the closed loop A_1 + B_1 K is not Schur stable")
    worst = h - np.maximum(Ht * lo, Ht * hi).sum(axis=1)
    on_x = np.any(Hx != 0.0, axis=1)   # a row on theta alone only has to hold on Theta
    bad = np.where(np.where(on_x, worst <= 0, worst < -tol))[0]
    if bad.size:
        k = int(bad[0])
        raise ValueError(f"max_invariant_set: the origin of x is not interior to the constraint "
                         f"set for every theta in Theta (row {k + 1}, slack {worst[k]:.3g})")
    box = np.hstack([np.zeros((2 * p, n)), np.vstack([np.eye(p), -np.eye(p)])])
    box_b = np.concatenate([hi, -lo])
    return _gilbert_tan(Lam, lambda Lk: np.hstack([Hx @ Lk, Ht]), h,
                        np.vstack([np.hstack([Hx, Ht]), box]), np.concatenate([h, box_b]),
                        max_steps, tol, return_steps,
                        f"max_invariant_set: the terminal set over (x, theta) is not finitely "
                        f"determined within {max_steps} steps")
