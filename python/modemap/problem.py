"""The hybrid MPC problem (2): a PWA system, horizon, weights and the terminal ingredients."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .polytope import Polytope
from .pwa import IllPosedSystemError, PwaSystem
from .terminal import dare_gain, max_invariant_set, max_invariant_set_parametric


@dataclass
class MpcProblem:
    """Problem (2) of the paper with P, K (H1) and X_g (H2) computed from mode 1.

    ``sample_box`` = (lower, upper) is the state box that map building samples from.

    With a parametric system (``PwaSystem(..., parameter_names=...)``, docs/parametric.md) the
    problem's state is (x, theta): ``system`` is the augmented system (theta+ = theta), Q, P and K
    carry zero blocks for theta (P and K from the DARE of mode 1 on x alone), ``terminal_set`` is
    X_g over (x, theta), ``sample_box`` is the given box over x followed by Theta (builds sample
    theta uniformly over Theta), and ``parameters`` describes theta (``n_x`` states first).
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
    #: the parameters of a parametric problem (names, box, nominal); None for a fixed one
    parameters: Optional["ParameterSpace"] = None

    @classmethod
    def from_system(cls, system: PwaSystem, N: int, Q, R, sample_box=None, name=None):
        n, m, p = system.n, system.m, system.p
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
        # (x, Kx) in D_1  <=>  (F + G K) x <= h   (+ H_t theta with parameters)
        F, G = m1.domain.A[:, :n], m1.domain.A[:, n:n + m]
        if p:
            lo_t, hi_t = system.parameter_box
            try:
                X_g, steps = max_invariant_set_parametric(
                    Lam, F + G @ K, m1.domain.A[:, n + m:], m1.domain.b, lo_t, hi_t,
                    return_steps=True)
            except ValueError as e:
                raise IllPosedSystemError(f"terminal set X_g over (x, theta): {e}") from None
        else:
            admissible = Polytope(F + G @ K, m1.domain.b).remove_redundancy()
            X_g, steps = max_invariant_set(Lam, admissible, return_steps=True)
        if sample_box is not None:
            lo, hi = (np.asarray(v, dtype=float).reshape(-1) for v in sample_box)
            if lo.shape != (n,) or hi.shape != (n,) or np.any(lo >= hi):
                raise IllPosedSystemError(f"sample_box must be two length-{n} vectors with lower < upper")
            sample_box = (lo, hi)
        info = {"terminal_set_steps": steps,
                "closed_loop_spectral_radius": float(np.max(np.abs(np.linalg.eigvals(Lam))))}
        if not p:
            return cls(system, int(N), Q, R, P, K, X_g, sample_box, name or system.name, info)
        # the augmented problem: the state (x, theta), zero weight and zero gain on theta
        Z = np.zeros
        Qa = np.block([[Q, Z((n, p))], [Z((p, n)), Z((p, p))]])
        Pa = np.block([[P, Z((n, p))], [Z((p, n)), Z((p, p))]])
        Ka = np.hstack([K, Z((m, p))])
        if sample_box is not None:
            sample_box = (np.concatenate([sample_box[0], system.parameter_box[0]]),
                          np.concatenate([sample_box[1], system.parameter_box[1]]))
        params = ParameterSpace(tuple(system.parameter_names), system.parameter_box[0].copy(),
                                system.parameter_box[1].copy(), system.parameter_nominal.copy(), n)
        return cls(system.augmented(), int(N), Qa, R, Pa, Ka, X_g, sample_box,
                   name or system.name, info, parameters=params)

    @property
    def n_x(self) -> int:
        """Number of physical states (n without the parameters)."""
        return self.n if self.parameters is None else self.parameters.n_x

    @property
    def n_theta(self) -> int:
        return 0 if self.parameters is None else len(self.parameters.names)

    def state(self, x, theta=None) -> np.ndarray:
        """The problem's state for physical state x and parameters theta: x itself for a fixed
        problem (theta must be None), (x, theta) for a parametric one (theta None: the nominal).
        ValueError naming the argument for a wrong size or a theta outside Theta."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if self.parameters is None:
            if theta is not None:
                raise ValueError(f"theta given but problem {self.name!r} has no parameters")
            return x
        if x.size != self.n_x:
            raise ValueError(f"x has {x.size} entries, expected {self.n_x} (the states of "
                             f"{self.name!r}, without its parameters)")
        return np.concatenate([x, self.parameters.check(theta, what="theta")])

    @property
    def n(self):
        """Dimension of the problem's state: (x, theta) for a parametric problem."""
        return self.system.n

    @property
    def m(self):
        return self.system.m


@dataclass
class ParameterSpace:
    """The environment parameters theta of a parametric problem: names (with units), the box
    Theta = [lower, upper] and the nominal value; they follow the ``n_x`` physical states in the
    problem's state (docs/parametric.md)."""

    names: tuple
    lower: np.ndarray
    upper: np.ndarray
    nominal: np.ndarray
    n_x: int

    def to_json(self) -> dict:
        """The map metadata "parameters" (docs/map-format.md)."""
        return {"names": list(self.names), "lower": self.lower.tolist(),
                "upper": self.upper.tolist(), "nominal": self.nominal.tolist()}

    def check(self, theta, what: str = "theta", tol: float = 0.0) -> np.ndarray:
        """theta as a vector (None: the nominal); ValueError naming the parameter when it has the
        wrong size, is not finite or lies outside Theta (beyond ``tol``)."""
        if theta is None:
            return self.nominal.copy()
        t = np.asarray(theta, dtype=float).reshape(-1)
        p = len(self.names)
        if t.size != p:
            raise ValueError(f"{what} has {t.size} entries, expected {p} ({', '.join(self.names)})")
        for k in range(p):
            if not np.isfinite(t[k]):
                raise ValueError(f"{what}: parameter {self.names[k]!r} is not finite ({t[k]})")
            if not (self.lower[k] - tol <= t[k] <= self.upper[k] + tol):
                raise ValueError(f"{what}: parameter {self.names[k]!r} = {t[k]:g} is outside its box "
                                 f"[{self.lower[k]:g}, {self.upper[k]:g}]")
        return t
