"""The hybrid MPC problem (2): a PWA system, horizon, weights and the terminal ingredients."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .polytope import Polytope
from .pwa import IllPosedSystemError, PwaSystem
from .terminal import dare_gain, max_invariant_set


@dataclass
class MpcProblem:
    """Problem (2) of the paper with P, K (H1) and X_g (H2) computed from mode 1.

    ``sample_box`` = (lower, upper) is the state box that map building samples from.
    """

    system: PwaSystem
    N: int
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    K: np.ndarray
    terminal_set: Polytope
    sample_box: Optional[tuple] = None
    name: str = ""
    info: dict = field(default_factory=dict)

    @classmethod
    def from_system(cls, system: PwaSystem, N: int, Q, R, sample_box=None, name=None):
        n, m = system.n, system.m
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        R = np.atleast_2d(np.asarray(R, dtype=float))
        if Q.shape != (n, n):
            raise IllPosedSystemError(f"Q has shape {Q.shape}, expected {(n, n)}")
        if R.shape != (m, m):
            raise IllPosedSystemError(f"R has shape {R.shape}, expected {(m, m)}")
        if not np.allclose(Q, Q.T) or np.min(np.linalg.eigvalsh(Q)) < -1e-12:
            raise IllPosedSystemError("Q must be symmetric positive semidefinite")
        if not np.allclose(R, R.T) or np.min(np.linalg.eigvalsh(R)) <= 0:
            raise IllPosedSystemError("R must be symmetric positive definite")
        if int(N) < 1:
            raise IllPosedSystemError(f"horizon N must be at least 1, got {N}")
        m1 = system.modes[0]
        P, K = dare_gain(m1.A, m1.B, Q, R)
        Lam = m1.A + m1.B @ K
        # (x, Kx) in D_1  <=>  (F + G K) x <= h
        F, G = m1.domain.A[:, :n], m1.domain.A[:, n:]
        admissible = Polytope(F + G @ K, m1.domain.b).remove_redundancy()
        X_g, steps = max_invariant_set(Lam, admissible, return_steps=True)
        if sample_box is not None:
            lo, hi = (np.asarray(v, dtype=float).reshape(-1) for v in sample_box)
            if lo.shape != (n,) or hi.shape != (n,) or np.any(lo >= hi):
                raise IllPosedSystemError(f"sample_box must be two length-{n} vectors with lower < upper")
            sample_box = (lo, hi)
        return cls(system, int(N), Q, R, P, K, X_g, sample_box, name or system.name,
                   {"terminal_set_steps": steps,
                    "closed_loop_spectral_radius": float(np.max(np.abs(np.linalg.eigvals(Lam))))})

    @property
    def n(self):
        return self.system.n

    @property
    def m(self):
        return self.system.m
