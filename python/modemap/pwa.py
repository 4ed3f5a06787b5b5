"""Piecewise-affine systems, eq. (1) of the paper: x+ = A_i x + B_i u + c_i when (x, u) in D_i.

``PwaSystem`` validates its data at construction and refuses ill-posed systems with an
``IllPosedSystemError`` that names the mode (1-based, as in the paper) and the constraint at fault.

A *parametric* system (issue 22, docs/parametric.md) has environment parameters theta in a box
Theta: x+ = A_i x + B_i u + E_i theta + c_i on D_i, a polytope over (x, u, theta). Every check
holds for every theta in Theta. Everything downstream (condensing, the MIQP, the map, the C++
controller) works on the augmented state (x, theta) with theta+ = theta (``augmented()``).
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
    #: n x p: the effect of the environment parameters theta (parametric systems only; None: 0).
    #: With parameters, ``domain`` is a polytope over (x, u, theta).
    E: Optional[np.ndarray] = None

    def __post_init__(self):
        self.A = np.atleast_2d(np.asarray(self.A, dtype=float))
        self.B = np.asarray(self.B, dtype=float)
        if self.B.ndim == 1:
            self.B = self.B.reshape(-1, 1)
        self.c = np.asarray(self.c, dtype=float).reshape(-1)
        if self.E is not None:
            self.E = np.asarray(self.E, dtype=float)
            if self.E.ndim == 1:
                self.E = self.E.reshape(-1, 1)

    def step(self, x, u, theta=None):
        out = self.A @ x + self.B @ u + self.c
        if self.E is not None and theta is not None:
            out = out + self.E @ np.asarray(theta, dtype=float).reshape(-1)
        return out


def _describe_row(row: np.ndarray, rhs: float, n: int, names: Optional[Sequence[str]] = None) -> str:
    """``row . z <= rhs`` with z = (x, u) named x1.., u1.. (or ``names``, one per entry)."""
    terms = []
    for j, a in enumerate(row):
        if abs(a) > 1e-12:
            var = names[j] if names is not None else (f"x{j + 1}" if j < n else f"u{j - n + 1}")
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
    #: Environment parameters (docs/parametric.md): names with their unit in brackets, e.g.
    #: ("d [rad]",); the box Theta = (lower, upper); the nominal value used before any is known
    #: (default the box centre). None: a fixed system (everything as before).
    parameter_names: Optional[Sequence[str]] = field(default=None, repr=False)
    parameter_box: Optional[tuple] = field(default=None, repr=False)
    parameter_nominal: Optional[Sequence[float]] = field(default=None, repr=False)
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
        self._check_parameters()
        self._check_dimensions()
        if self.validate:
            self._check_well_posed()
        if self.simplify_domains:
            for md in self.modes:
                md.domain = md.domain.remove_redundancy()
            # the boxes of the simplified rows: the same sets, but the LPs may round differently
            # and the MIQP's big-M constants are computed from them
            self._domain_boxes = {}
        self._augmented = None

    # parameters ---------------------------------------------------------------------------
    @property
    def p(self) -> int:
        """Number of environment parameters (0: a fixed system)."""
        return 0 if self.parameter_names is None else len(self.parameter_names)

    @property
    def parametric(self) -> bool:
        return self.p > 0

    def _check_parameters(self):
        if self.parameter_names is None:
            if self.parameter_box is not None or self.parameter_nominal is not None:
                raise IllPosedSystemError("parameter_box / parameter_nominal given without "
                                          "parameter_names")
            for i, md in enumerate(self.modes, start=1):
                if md.E is not None:
                    raise IllPosedSystemError(f"mode {i}: E given but the system has no "
                                              f"parameters (parameter_names)")
            return
        names = tuple(self.parameter_names)
        if not names or not all(isinstance(v, str) and v.strip() for v in names):
            raise IllPosedSystemError(f"parameter_names must be non-empty strings, got {names!r}")
        if len(set(names)) != len(names):
            raise IllPosedSystemError(f"parameter_names must be distinct, got {names!r}")
        self.parameter_names = names
        p = len(names)
        if self.parameter_box is None:
            raise IllPosedSystemError("a parametric system needs parameter_box = (lower, upper)")
        try:
            lo, hi = (np.asarray(v, dtype=float).reshape(-1) for v in self.parameter_box)
        except (TypeError, ValueError):
            raise IllPosedSystemError(f"parameter_box must be (lower, upper), two length-{p} "
                                      f"vectors, got {self.parameter_box!r}") from None
        if lo.shape != (p,) or hi.shape != (p,):
            raise IllPosedSystemError(f"parameter_box must be two length-{p} vectors, got lengths "
                                      f"{lo.size} and {hi.size}")
        for k in range(p):
            if not (np.isfinite(lo[k]) and np.isfinite(hi[k]) and lo[k] < hi[k]):
                raise IllPosedSystemError(f"parameter {names[k]!r}: the box [{lo[k]}, {hi[k]}] "
                                          f"must be finite with lower < upper")
        self.parameter_box = (lo, hi)
        nom = (0.5 * (lo + hi) if self.parameter_nominal is None
               else np.asarray(self.parameter_nominal, dtype=float).reshape(-1))
        if nom.shape != (p,):
            raise IllPosedSystemError(f"parameter_nominal must have {p} entries, got {nom.size}")
        for k in range(p):
            if not (lo[k] <= nom[k] <= hi[k]):
                raise IllPosedSystemError(f"parameter {names[k]!r}: the nominal value {nom[k]} is "
                                          f"outside its box [{lo[k]}, {hi[k]}]")
        self.parameter_nominal = nom

    def _lifted(self):
        """The modes as (A, B, c, domain) over the lifted state z = (x, theta): A = [[A_i, E_i],
        [0, I]], B = [B_i; 0], c = [c_i; 0], the domain over (x, theta, u) with the rows of Theta
        added. The modes themselves for a fixed system."""
        if not self.parametric:
            return [(md.A, md.B, md.c, md.domain) for md in self.modes]
        n, m, p = self.n, self.m, self.p
        lo, hi = self.parameter_box
        theta_rows = np.hstack([np.zeros((2 * p, n)), np.vstack([np.eye(p), -np.eye(p)]),
                                np.zeros((2 * p, m))])
        out = []
        for md in self.modes:
            E = md.E if md.E is not None else np.zeros((n, p))
            A = np.block([[md.A, E], [np.zeros((p, n)), np.eye(p)]])
            B = np.vstack([md.B, np.zeros((p, m))])
            c = np.concatenate([md.c, np.zeros(p)])
            D = md.domain.A
            D = np.hstack([D[:, :n], D[:, n + m:], D[:, n:n + m]])  # (x, u, theta) -> (x, theta, u)
            dom = Polytope(np.vstack([D, theta_rows]), np.concatenate([md.domain.b, hi, -lo]))
            out.append((A, B, c, dom))
        return out

    def _variable_names(self) -> list:
        """Names of the lifted variables (x, theta, u) for messages."""
        xs = [f"x{j + 1}" for j in range(self.n)]
        us = [f"u{j + 1}" for j in range(self.m)]
        th = [f"theta{k + 1} ({nm})" for k, nm in enumerate(self.parameter_names or ())]
        return xs + th + us

    def augmented(self) -> "PwaSystem":
        """The fixed system on the augmented state (x, theta) with theta+ = theta: what the
        problem, the maps and the controllers use (docs/parametric.md). ``self`` when fixed."""
        if not self.parametric:
            return self
        if self._augmented is None:
            modes = [Mode(A, B, c, dom, md.name)
                     for (A, B, c, dom), md in zip(self._lifted(), self.modes)]
            aug = PwaSystem(modes, name=self.name, validate=False, allow_discontinuity=True,
                            simplify_domains=self.simplify_domains,
                            sampling_period=self.sampling_period,
                            state_names=tuple(self.state_names or [f"x{j + 1}" for j in range(self.n)])
                            + tuple(self.parameter_names),
                            input_names=self.input_names)
            aug.discontinuities = list(self.discontinuities)
            aug.parameters_of = self
            self._augmented = aug
        return self._augmented

    # construction -----------------------------------------------------------------------
    @classmethod
    def from_continuous(cls, modes: Sequence[dict], h: float, name: str = "pwa", **kwargs):
        """Explicit Euler: x+ = x + h (A x + B u + E theta + c). Each dict has A, B, c, domain
        (and name; E with parameters, the keywords parameter_names, parameter_box, ...)."""
        if not h > 0:
            raise IllPosedSystemError(f"sampling period h must be positive, got {h}")
        out = []
        for k, md in enumerate(modes):
            Ac = np.atleast_2d(np.asarray(md["A"], dtype=float))
            Bc = np.asarray(md["B"], dtype=float)
            if Bc.ndim == 1:
                Bc = Bc.reshape(-1, 1)
            cc = np.asarray(md.get("c", np.zeros(Ac.shape[0])), dtype=float).reshape(-1)
            Ec = md.get("E")
            Ed = None if Ec is None else h * np.asarray(Ec, dtype=float).reshape(Ac.shape[0], -1)
            out.append(Mode(np.eye(Ac.shape[0]) + h * Ac, h * Bc, h * cc, md["domain"],
                            md.get("name", f"mode{k + 1}"), E=Ed))
        return cls(out, name=name, sampling_period=float(h), **kwargs)

    @property
    def n_modes(self) -> int:
        return len(self.modes)

    # validation -------------------------------------------------------------------------
    def _check_dimensions(self):
        n, m, p = self.n, self.m, self.p
        for i, md in enumerate(self.modes, start=1):
            if md.E is not None and md.E.shape != (n, p):
                raise IllPosedSystemError(f"mode {i}: E has shape {md.E.shape}, expected {(n, p)}")
            if p and md.domain.dim != n + m + p:
                raise IllPosedSystemError(
                    f"mode {i}: domain is a polytope in R^{md.domain.dim}, expected "
                    f"R^{n + m + p} (x, u, theta)")
            if md.E is not None and not np.all(np.isfinite(md.E)):
                raise IllPosedSystemError(f"mode {i}: E contains NaN or Inf")
            if md.A.shape != (n, n):
                raise IllPosedSystemError(f"mode {i}: A has shape {md.A.shape}, expected {(n, n)}")
            if md.B.shape != (n, m):
                raise IllPosedSystemError(f"mode {i}: B has shape {md.B.shape}, expected {(n, m)}")
            if md.c.shape != (n,):
                raise IllPosedSystemError(f"mode {i}: c has length {md.c.size}, expected {n}")
            if not p and md.domain.dim != n + m:
                raise IllPosedSystemError(
                    f"mode {i}: domain is a polytope in R^{md.domain.dim}, expected R^{n + m} (x, u)")
            for nm, arr in (("A", md.A), ("B", md.B), ("c", md.c)):
                if not np.all(np.isfinite(arr)):
                    raise IllPosedSystemError(f"mode {i}: {nm} contains NaN or Inf")

    def _check_well_posed(self, tol: float = 1e-7):
        """The assumptions of Section II; for a parametric system, for every theta in Theta (the
        checks run on the lifted domains over (x, theta, u))."""
        n, m, p = self.n, self.m, self.p
        lifted = self._lifted()
        names = self._variable_names() if p else None
        some = " for some theta in Theta" if p else ""
        for i, (md, (_, _, _, dom)) in enumerate(zip(self.modes, lifted), start=1):
            _, r = dom.chebyshev()
            if not r > tol:
                raise IllPosedSystemError(
                    f"mode {i} ({md.name}): domain D_{i} is empty or has no interior"
                    + (" at every theta in Theta" if p else ""))
            lo, hi = (self.domain_box(i - 1) if not p else dom.bounding_box())
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
                k = int(np.where(~(np.isfinite(lo) & np.isfinite(hi)))[0][0])
                var = names[k] if p else (f"x{k + 1}" if k < n else f"u{k - n + 1}")
                raise IllPosedSystemError(f"mode {i} ({md.name}): domain D_{i} is unbounded in {var}")
        m1 = self.modes[0]
        if np.any(np.abs(m1.c) > 1e-12):
            raise IllPosedSystemError(f"mode 1: c_1 must be 0 (the origin is its equilibrium), "
                                      f"got c_1 = {m1.c}")
        if p and m1.E is not None and np.any(np.abs(m1.E) > 0.0):
            k = int(np.where(np.any(np.abs(m1.E) > 0.0, axis=0))[0][0])
            raise IllPosedSystemError(
                f"mode 1: E_1 must be 0 (mode 1 must not depend on the parameters: the terminal "
                f"cost P and gain K come from its DARE on x alone), but column {k + 1} "
                f"(parameter {self.parameter_names[k]!r}) is not")
        # the origin (x, u) = 0 interior to D_1 (for every theta: the rows' smallest slack over
        # the box Theta, in closed form)
        slack = m1.domain.b.copy()
        if p:
            lo_t, hi_t = self.parameter_box
            At = m1.domain.A[:, n + m:]
            slack -= np.maximum(At * lo_t, At * hi_t).sum(axis=1)
        # a row on theta alone (no x, u part) only has to hold on all of Theta
        norm_xu = np.linalg.norm(m1.domain.A[:, :n + m], axis=1)
        bad = np.where(np.where(norm_xu > 0, slack <= tol * norm_xu, slack < -tol))[0]
        if bad.size:
            k = bad[0]
            row = m1.domain.A[k]
            if p:
                row = np.concatenate([row[:n], row[n + m:], row[n:n + m]])
            raise IllPosedSystemError(
                f"mode 1: the origin (x, u) = 0 is not interior to D_1"
                + (" at every theta in Theta" if p else "")
                + f": constraint {k + 1} ({_describe_row(row, m1.domain.b[k], n, names)}) is not "
                f"strictly satisfied")
        for (i, mi), (j, mj) in combinations(enumerate(self.modes, start=1), 2):
            Ai, Bi, ci, Di = lifted[i - 1]
            Aj, Bj, cj, Dj = lifted[j - 1]
            inter = Di.intersect(Dj)
            _, r = inter.chebyshev()
            if r > tol:
                raise IllPosedSystemError(
                    f"modes {i} ({mi.name}) and {j} ({mj.name}): domains overlap in their interiors"
                    f"{some} (a ball of radius {r:.3g} fits in D_{i} and D_{j})")
            if r == -np.inf:
                continue
            # shared boundary: the map must agree there (continuity, Section II)
            dA = np.hstack([Ai - Aj, Bi - Bj])
            dc = ci - cj
            for k in range(n):
                if np.allclose(dA[k], 0.0, atol=1e-12) and abs(dc[k]) < 1e-12:
                    continue
                for sign in (1.0, -1.0):
                    st, z, val = solve_lp(-sign * dA[k], inter.A, inter.b)
                    if st != "optimal":
                        continue
                    gap = -val + sign * dc[k]
                    if gap > 1e-6 * max(1.0, np.abs(dc[k])):
                        at = "(x, u)" if not p else "(x, theta, u)"
                        msg = (f"modes {i} ({mi.name}) and {j} ({mj.name}): the map is discontinuous "
                               f"on their shared boundary: component x{k + 1}+ differs by {gap:.3g} "
                               f"at {at} = {np.round(z, 6).tolist()}")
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
