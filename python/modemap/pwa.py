"""Piecewise-affine systems, eq. (1) of the paper: x+ = A_i x + B_i u + c_i when (x, u) in D_i.

``PwaSystem`` validates its data at construction and refuses ill-posed systems with an
``IllPosedSystemError`` that names the mode (1-based, as in the paper) and the constraint at fault.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from typing import Optional, Sequence

import numpy as np

from .polytope import Polytope, solve_lp

#: state_names / input_names: strings of 1 to this many characters, e.g. "q [rad]" (the map's
#: metadata carries them; both map readers check the same bound, docs/map-format.md)
MAX_COORDINATE_NAME = 64


class IllPosedSystemError(ValueError):
    """The system definition violates an assumption of the paper (Section II)."""


@dataclass
class Mode:
    """One affine piece: dynamics (A, B, c) valid on the polytope ``domain`` of (x, u)."""

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    domain: Polytope
    name: str = ""

    def __post_init__(self):
        self.A = np.atleast_2d(np.asarray(self.A, dtype=float))
        self.B = np.asarray(self.B, dtype=float)
        if self.B.ndim == 1:
            self.B = self.B.reshape(-1, 1)
        self.c = np.asarray(self.c, dtype=float).reshape(-1)

    def step(self, x, u):
        return self.A @ x + self.B @ u + self.c


def _describe_row(row: np.ndarray, rhs: float, n: int) -> str:
    terms = []
    for j, a in enumerate(row):
        if abs(a) > 1e-12:
            var = f"x{j + 1}" if j < n else f"u{j - n + 1}"
            terms.append(f"{a:+.4g}*{var}")
    return (" ".join(terms) or "0") + f" <= {rhs + 0.0:.4g}"


@dataclass
class PwaSystem:
    """A well-posed, continuous PWA system with the origin an equilibrium of mode 1 (index 0)."""

    modes: list
    name: str = "pwa"
    validate: bool = field(default=True, repr=False)
    #: Continuity on shared boundaries is an assumption of the paper (Section II). A system that is
    #: knowingly discontinuous (the paper's own humanoid is, at the table corner) may set this; the
    #: discontinuities found are then kept in ``discontinuities`` instead of raising.
    allow_discontinuity: bool = field(default=False, repr=False)
    #: Remove redundant rows of each domain once validated (smaller QPs online).
    simplify_domains: bool = field(default=True, repr=False)
    #: Sampling period in seconds, when known (set by from_continuous); the real-time programs
    #: run at this period (map metadata ``sampling_period_s``).
    sampling_period: Optional[float] = None
    #: Optional names of the state and input coordinates with their unit in brackets, e.g.
    #: ("q [rad]", "qdot [rad/s]"): axis labels of the plots (default x1.., u1..).
    state_names: Optional[Sequence[str]] = field(default=None, repr=False)
    input_names: Optional[Sequence[str]] = field(default=None, repr=False)
    #: domain_box(i) once computed, by mode (the domains do not change after construction)
    _domain_boxes: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        if not self.modes:
            raise IllPosedSystemError("a PWA system needs at least one mode")
        self.n = self.modes[0].A.shape[0]
        self.m = self.modes[0].B.shape[1]
        for what, names, dim in (("state_names", self.state_names, self.n),
                                 ("input_names", self.input_names, self.m)):
            if names is not None and (len(names) != dim or not all(isinstance(v, str) for v in names)):
                raise IllPosedSystemError(f"{what} must be {dim} strings, got {names!r}")
            if names is not None and not all(1 <= len(v) <= MAX_COORDINATE_NAME for v in names):
                raise IllPosedSystemError(f"{what} must be strings of 1 to {MAX_COORDINATE_NAME} "
                                          f"characters (they travel in the map's metadata), got "
                                          f"{names!r}")
        self.discontinuities = []
        self._check_dimensions()
        if self.validate:
            self._check_well_posed()
        if self.simplify_domains:
            for md in self.modes:
                md.domain = md.domain.remove_redundancy()
            # the boxes of the simplified rows: the same sets, but the LPs may round differently
            # and the MIQP's big-M constants are computed from them
            self._domain_boxes = {}

    # construction -----------------------------------------------------------------------
    @classmethod
    def from_continuous(cls, modes: Sequence[dict], h: float, name: str = "pwa", **kwargs):
        """Explicit Euler: x+ = x + h (A x + B u + c). Each dict has A, B, c, domain (and name)."""
        if not h > 0:
            raise IllPosedSystemError(f"sampling period h must be positive, got {h}")
        out = []
        for k, md in enumerate(modes):
            Ac = np.atleast_2d(np.asarray(md["A"], dtype=float))
            Bc = np.asarray(md["B"], dtype=float)
            if Bc.ndim == 1:
                Bc = Bc.reshape(-1, 1)
            cc = np.asarray(md.get("c", np.zeros(Ac.shape[0])), dtype=float).reshape(-1)
            out.append(Mode(np.eye(Ac.shape[0]) + h * Ac, h * Bc, h * cc, md["domain"],
                            md.get("name", f"mode{k + 1}")))
        return cls(out, name=name, sampling_period=float(h), **kwargs)

    @property
    def n_modes(self) -> int:
        return len(self.modes)

    # validation -------------------------------------------------------------------------
    def _check_dimensions(self):
        n, m = self.n, self.m
        for i, md in enumerate(self.modes, start=1):
            if md.A.shape != (n, n):
                raise IllPosedSystemError(f"mode {i}: A has shape {md.A.shape}, expected {(n, n)}")
            if md.B.shape != (n, m):
                raise IllPosedSystemError(f"mode {i}: B has shape {md.B.shape}, expected {(n, m)}")
            if md.c.shape != (n,):
                raise IllPosedSystemError(f"mode {i}: c has length {md.c.size}, expected {n}")
            if md.domain.dim != n + m:
                raise IllPosedSystemError(
                    f"mode {i}: domain is a polytope in R^{md.domain.dim}, expected R^{n + m} (x, u)")
            for nm, arr in (("A", md.A), ("B", md.B), ("c", md.c)):
                if not np.all(np.isfinite(arr)):
                    raise IllPosedSystemError(f"mode {i}: {nm} contains NaN or Inf")

    def _check_well_posed(self, tol: float = 1e-7):
        n, m = self.n, self.m
        for i, md in enumerate(self.modes, start=1):
            _, r = md.domain.chebyshev()
            if not r > tol:
                raise IllPosedSystemError(
                    f"mode {i} ({md.name}): domain D_{i} is empty or has no interior")
            lo, hi = self.domain_box(i - 1)
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
                k = int(np.where(~(np.isfinite(lo) & np.isfinite(hi)))[0][0])
                var = f"x{k + 1}" if k < n else f"u{k - n + 1}"
                raise IllPosedSystemError(f"mode {i} ({md.name}): domain D_{i} is unbounded in {var}")
        m1 = self.modes[0]
        if np.any(np.abs(m1.c) > 1e-12):
            raise IllPosedSystemError(f"mode 1: c_1 must be 0 (the origin is its equilibrium), "
                                      f"got c_1 = {m1.c}")
        slack = m1.domain.b
        bad = np.where(slack <= tol * np.linalg.norm(m1.domain.A, axis=1))[0]
        if bad.size:
            k = bad[0]
            raise IllPosedSystemError(
                f"mode 1: the origin (x, u) = 0 is not interior to D_1: constraint {k + 1} "
                f"({_describe_row(m1.domain.A[k], m1.domain.b[k], n)}) is not strictly satisfied")
        for (i, mi), (j, mj) in combinations(enumerate(self.modes, start=1), 2):
            inter = mi.domain.intersect(mj.domain)
            _, r = inter.chebyshev()
            if r > tol:
                raise IllPosedSystemError(
                    f"modes {i} ({mi.name}) and {j} ({mj.name}): domains overlap in their interiors "
                    f"(a ball of radius {r:.3g} fits in D_{i} and D_{j})")
            if r == -np.inf:
                continue
            # shared boundary: the map must agree there (continuity, Section II)
            dA = np.hstack([mi.A - mj.A, mi.B - mj.B])
            dc = mi.c - mj.c
            for k in range(n):
                if np.allclose(dA[k], 0.0, atol=1e-12) and abs(dc[k]) < 1e-12:
                    continue
                for sign in (1.0, -1.0):
                    st, z, val = solve_lp(-sign * dA[k], inter.A, inter.b)
                    if st != "optimal":
                        continue
                    gap = -val + sign * dc[k]
                    if gap > 1e-6 * max(1.0, np.abs(dc[k])):
                        msg = (f"modes {i} ({mi.name}) and {j} ({mj.name}): the map is discontinuous "
                               f"on their shared boundary: component x{k + 1}+ differs by {gap:.3g} "
                               f"at (x, u) = {np.round(z, 6).tolist()}")
                        if not self.allow_discontinuity:
                            raise IllPosedSystemError(msg)
                        self.discontinuities.append(msg)
                        break
                else:
                    continue
                break
        self._check_stabilizable()

    def _check_stabilizable(self):
        """PBH test on (A_1, B_1) for every eigenvalue on or outside the unit circle."""
        A, B = self.modes[0].A, self.modes[0].B
        for lam in np.linalg.eigvals(A):
            if abs(lam) >= 1 - 1e-9:
                M = np.hstack([A - lam * np.eye(self.n), B])
                if np.linalg.matrix_rank(M, tol=1e-9) < self.n:
                    raise IllPosedSystemError(
                        f"mode 1: (A_1, B_1) is not stabilizable: eigenvalue {lam:.6g} of A_1 is "
                        f"not controllable")

    # evaluation -------------------------------------------------------------------------
    def active_modes(self, x, u, tol: float = 1e-7) -> list:
        """0-based indices of the modes whose domain contains (x, u)."""
        xu = np.concatenate([np.asarray(x, dtype=float), np.asarray(u, dtype=float)])
        return [i for i, md in enumerate(self.modes) if md.domain.contains(xu, tol)]

    def step(self, x, u, tol: float = 1e-7):
        """One step of (1). Returns (x+, mode index) or raises ValueError outside every domain."""
        modes = self.active_modes(x, u, tol)
        if not modes:
            raise ValueError(f"(x, u) = ({np.round(x, 6).tolist()}, {np.round(u, 6).tolist()}) "
                             f"is outside every domain of system {self.name!r}")
        i = modes[0]
        return self.modes[i].step(np.asarray(x, float), np.asarray(u, float)), i

    def domain_box(self, i: int) -> tuple:
        """The bounding box (lower, upper) of the domain D_i of mode i (0-based) in (x, u):
        2 (n + m) LPs, computed once. ValueError when D_i is empty."""
        box = self._domain_boxes.get(i)
        if box is None:
            box = self._domain_boxes[i] = self.modes[i].domain.bounding_box()
        return box

    def domain_boxes(self) -> list:
        """``domain_box(i)`` of every mode: the big-M constants and interval bounds of
        modemap.hybrid_mpc and modemap.condensed_miqp, and ``state_domain_box``."""
        return [self.domain_box(i) for i in range(self.n_modes)]

    def state_domain_box(self):
        """Bounding box of the union of the domains' projections on x."""
        lo = np.full(self.n, np.inf)
        hi = np.full(self.n, -np.inf)
        for l, h in self.domain_boxes():
            lo = np.minimum(lo, l[: self.n])
            hi = np.maximum(hi, h[: self.n])
        return lo, hi
