"""Condensing a fixed mode sequence, eqs. (3)-(4) of the paper.

For z = (z_0, ..., z_{N-1}) (0-based mode indices here; 1-based in everything a user reads),
the dynamics become x_{t+1} = A_{z_t} x_t + B_{z_t} u_t + c_{z_t}, so

    x_t = Abar_t x + Bbar_t u + cbar_t,                      u = (u_0, ..., u_{N-1}) in R^{Nm}

and problem (2) with z fixed is the QP (4):

    q_z(u, x) = u'H u + 2 u'(F x + f) + x'Y x + 2 y'x + y0       (the full cost (2a))
    subject to G u <= w + E x.

Rows of (G, w, E) are, in order, the domain rows of D_{z_0}, ..., D_{z_{N-1}} (each on (x_t, u_t))
followed by the rows of X_g on x_N; none is dropped, so the C++ condensing (cpp/) reproduces the
same matrices row for row. The lifted polytope C_z = {(u, x) | G u - E x <= w} is what
Algorithms 3-4 solve LPs over.

This is the only condensing in Python; everything else (MIQP checks, map building, the reference
controller) calls it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .polytope import Polytope


@dataclass
class CondensedQp:
    z: tuple
    H: np.ndarray
    F: np.ndarray
    f: np.ndarray
    Y: np.ndarray
    y: np.ndarray
    y0: float
    G: np.ndarray
    w: np.ndarray
    E: np.ndarray
    Abar: np.ndarray  # (N+1, n, n)
    Bbar: np.ndarray  # (N+1, n, N m)
    cbar: np.ndarray  # (N+1, n)

    @property
    def n(self):
        return self.Abar.shape[1]

    @property
    def n_u(self):
        return self.H.shape[0]

    def cost(self, u, x) -> float:
        """q_z(u, x): the full cost (2a) of input sequence u from state x."""
        u = np.asarray(u, dtype=float).reshape(-1)
        x = np.asarray(x, dtype=float)
        return float(u @ self.H @ u + 2 * u @ (self.F @ x + self.f) + x @ self.Y @ x
                     + 2 * self.y @ x + self.y0)

    def trajectory(self, u, x) -> np.ndarray:
        """States x_0..x_N, shape (N+1, n)."""
        u = np.asarray(u, dtype=float).reshape(-1)
        return np.einsum("tij,j->ti", self.Abar, x) + np.einsum("tij,j->ti", self.Bbar, u) + self.cbar

    def rhs(self, x) -> np.ndarray:
        """w + E x: the right-hand side of G u <= w + E x at state x."""
        return self.w + self.E @ np.asarray(x, dtype=float)

    def lifted_polytope(self) -> Polytope:
        """C_z in the variables (u, x): G u - E x <= w."""
        return Polytope(np.hstack([self.G, -self.E]), self.w)


def state_cost(problem, Abar, Bbar, cbar):
    """The state part of the cost (2a), sum_{t<N} |x_t|_Q^2 + |x_N|_P^2, of an affine trajectory
    x_t = Abar[t] x0 + Bbar[t] v + cbar[t] (t = 0..N) as (H, F, f, Y, y, y0):
    v'H v + 2 v'(F x0 + f) + x0'Y x0 + 2 y'x0 + y0. The input cost is the caller's."""
    N = len(Abar) - 1
    n, nv = Bbar.shape[1], Bbar.shape[2]
    H, F, f = np.zeros((nv, nv)), np.zeros((nv, n)), np.zeros(nv)
    Y, y, y0 = np.zeros((n, n)), np.zeros(n), 0.0
    for t in range(N + 1):
        W = problem.Q if t < N else problem.P
        BW = Bbar[t].T @ W
        H += BW @ Bbar[t]
        F += BW @ Abar[t]
        f += BW @ cbar[t]
        Y += Abar[t].T @ W @ Abar[t]
        y += Abar[t].T @ W @ cbar[t]
        y0 += float(cbar[t] @ W @ cbar[t])
    return H, F, f, Y, y, y0


def condense(problem, z: Sequence[int]) -> CondensedQp:
    """Condense problem (2) of ``problem`` (an MpcProblem) for the 0-based mode sequence ``z``."""
    sys = problem.system
    n, m, N = sys.n, sys.m, problem.N
    z = tuple(int(i) for i in z)
    if len(z) != N:
        raise ValueError(f"mode sequence has length {len(z)}, the horizon is {N}")
    for t, i in enumerate(z):
        if not 0 <= i < sys.n_modes:
            raise ValueError(f"mode sequence entry {t} is mode {i + 1}; the system has {sys.n_modes} modes")
    nu = N * m
    Abar = np.zeros((N + 1, n, n))
    Bbar = np.zeros((N + 1, n, nu))
    cbar = np.zeros((N + 1, n))
    Abar[0] = np.eye(n)
    for t, i in enumerate(z):
        md = sys.modes[i]
        Abar[t + 1] = md.A @ Abar[t]
        Bbar[t + 1] = md.A @ Bbar[t]
        Bbar[t + 1][:, t * m:(t + 1) * m] += md.B
        cbar[t + 1] = md.A @ cbar[t] + md.c
    H, F, f, Y, y, y0 = state_cost(problem, Abar, Bbar, cbar)
    for t in range(N):
        H[t * m:(t + 1) * m, t * m:(t + 1) * m] += problem.R
    H = 0.5 * (H + H.T)
    G_rows, w_rows, E_rows = [], [], []
    for t, i in enumerate(z):
        D = sys.modes[i].domain
        Fx, Gu = D.A[:, :n], D.A[:, n:]
        S = np.zeros((m, nu))
        S[:, t * m:(t + 1) * m] = np.eye(m)
        G_rows.append(Fx @ Bbar[t] + Gu @ S)
        w_rows.append(D.b - Fx @ cbar[t])
        E_rows.append(-Fx @ Abar[t])
    Xg = problem.terminal_set
    G_rows.append(Xg.A @ Bbar[N])
    w_rows.append(Xg.b - Xg.A @ cbar[N])
    E_rows.append(-Xg.A @ Abar[N])
    return CondensedQp(z, H, F, f, Y, y, y0, np.vstack(G_rows), np.concatenate(w_rows),
                       np.vstack(E_rows), Abar, Bbar, cbar)
