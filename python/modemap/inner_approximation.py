"""Inner approximations of the feasible set X_f^z of one mode sequence (Algorithms 3 and 4).

X_f^z = {x | exists u: G_z u <= w_z + E_z x} is the projection of the lifted polytope
C_z = {(u, x) | G_z u - E_z x <= w_z} (eq. (4b)). It is never projected: every point of the
approximation is the x-part of an LP solution over C_z, so conv(vertices) is inside X_f^z and the
QP of the sequence is feasible at every state the approximation contains.

The LPs run over C_z tightened by ``margin`` (each row, normalized, moved inwards by ``margin``):
an LP solution that violates its constraints by the solver's tolerance (HiGHS: 1e-7) is then still
a true point of C_z. The approximation is stored as the Qhull hull of its vertices, {x | D x <= d}.

Qhull runs in a child process (``convex_hull.HullServer``: in 8-D it can call exit()). A failed
hull is retried with joggled input (option QJ, offsets then recomputed from the true vertices)
and, if that fails too, the vertex is refused and the previous hull kept; every failure and child
crash is counted. The hull is always computed from scratch from the vertex list (interior points
are dropped) and kept in canonical form (``convex_hull.canonical_hull``: sorted vertices, facets
recomputed from their incident vertices and sorted by them), so the working state is a function
of the vertex set: a build resumed from a map file, a Dask build and a one-run build hold the
same bytes, whatever order Qhull returns its facets in.

Two forms (``form``): "halfspaces" keeps the Qhull hull {x | D x <= d} of the vertices (fast
membership, cheap in low dimension); "vertices" keeps only the vertex list, the region being
conv(vertices), with membership and growth directions from the Euclidean distance to the hull
(Wolfe's algorithm in the C++ core, ``modemap.core.hull_nearest``). By the upper bound theorem
the hull of k vertices in n dimensions has up to O(k^floor(n/2)) facets: in 8-D, 68 vertices gave
43 713 facets, so above 3 dimensions the vertex form is the default (``default_form``) and no
Qhull runs at all. Growth in vertex form (Algorithm 3 with the nearest point instead of a facet):
take the point p of the approximation nearest to x and add argmax (x - p)'y over C_z; since x is
in X_f^z that LP's optimum is at least (x - p)'x, so every step moves the hull toward x.

An optional facet budget bounds the H-representation: ``grow`` refuses a vertex whose hull
would exceed it (status "facet_budget"); the builder then starts another approximation of the
same sequence (any subset of X_f^z is a valid inner approximation).

Degenerate cases are values, not crashes: a lower-dimensional X_f^z (Algorithm 4 cannot span a
simplex), an LP that HiGHS fails on, a sample that no LP can reach (it is outside X_f^z up to the
tolerances), and a hull update that Qhull refuses are all counted in ``ApproximationStats``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, fields
from typing import Optional

import numpy as np
from scipy.optimize import linprog

from .convex_hull import HullFailure, HullServer, canonical_hull, canonical_vertices, hull_server
from .polytope import Polytope

__all__ = ["HullFailure", "HullServer", "InnerApproximation", "LiftedPolytope",
           "ApproximationStats", "DegenerateSetError", "max_lifted_violation"]

#: Each normalized row of C_z is tightened by this much for the LPs (see the module docstring).
LIFTED_MARGIN = 1e-6
#: Below this width (in the direction an LP pushes) X_f^z is treated as lower-dimensional.
WIDTH_TOL = 1e-7
#: A growth LP that moves the violated facet by less than this made no progress.
PROGRESS_TOL = 1e-9
#: Membership tolerance for "x is in the approximation".
CONTAINS_TOL = 1e-9
#: The two stored forms of an approximation (see the module docstring).
FORMS = ("halfspaces", "vertices")
#: Above this state dimension the vertex form is the default.
MAX_HALFSPACE_DIM = 3
#: Vertex-form growth: nearest-point steps per growth call before the sample itself (a true point
#: of X_f^z when the oracle's sequence is feasible there) is added as a vertex, times n.
NEAREST_STEPS_PER_DIM = 4


def default_form(n: int) -> str:
    """"halfspaces" up to MAX_HALFSPACE_DIM dimensions (hulls stay small), "vertices" above."""
    return "halfspaces" if n <= MAX_HALFSPACE_DIM else "vertices"


def resolve_form(form: Optional[str], n: int) -> str:
    if form in (None, "auto"):
        return default_form(n)
    if form not in FORMS:
        raise ValueError(f"region form must be one of {', '.join(FORMS)} or auto, got {form!r}")
    return form


class DegenerateSetError(ValueError):
    """X_f^z has no interior (up to WIDTH_TOL), or C_z is empty: no full-dimensional simplex."""


@dataclass
class ApproximationStats:
    """Counts and times of the LPs and hull updates, summed over every approximation that shares it."""

    lps: int = 0
    lp_failures: int = 0
    lp_time_s: float = 0.0
    hull_updates: int = 0
    hull_rebuilds: int = 0
    hull_failures: int = 0
    hull_crashes: int = 0
    hull_joggled: int = 0
    vertices_refused: int = 0
    facet_budget_hits: int = 0
    hull_time_s: float = 0.0
    degenerate: int = 0
    not_reached: int = 0
    sample_vertices: int = 0
    support_points: int = 0

    def add(self, other: "ApproximationStats"):
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def to_json(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_HIGHS_QUIET = False


def _new_highs():
    """A HiGHS instance; the first construction prints a banner on the C stdout, which would break
    '--json' output, so that one runs with file descriptor 1 pointed at /dev/null."""
    global _HIGHS_QUIET
    import highspy

    if _HIGHS_QUIET:
        h = highspy.Highs()
    else:
        import os
        import sys

        sys.stdout.flush()
        saved = os.dup(1)
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 1)
            h = highspy.Highs()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
            os.close(devnull)
        _HIGHS_QUIET = True
    h.setOptionValue("output_flag", False)
    return h


class LiftedPolytope:
    """C_z in (u, x) with normalized, tightened rows; LPs max a'x over it (the u part is free)."""

    def __init__(self, qp, margin: float = LIFTED_MARGIN, stats: Optional[ApproximationStats] = None,
                 parameter_box=None):
        C = qp.lifted_polytope()
        norms = np.linalg.norm(C.A, axis=1)
        keep = norms > 1e-12
        # a zero row 0 <= w_k with w_k < 0 makes C_z empty; keep it so the LP says infeasible
        norms = np.where(keep, norms, 1.0)
        self.A = C.A / norms[:, None]
        self.n_u = qp.n_u
        self.n = qp.n
        # A parametric problem (docs/parametric.md): theta is given exactly, so its box is not
        # tightened (the regions reach the faces of Theta) and argmax clips an LP solution's
        # theta into the box (a move of at most HiGHS' tolerance, far inside the margin of the
        # other rows): parameter_box = (first theta coordinate of x, lower, upper).
        self._theta = None
        if parameter_box is not None:
            j0, lo, hi = parameter_box
            self._theta = (int(j0), np.asarray(lo, float), np.asarray(hi, float))
            on = np.abs(self.A) > 0
            theta_only = ~on[:, :self.n_u + j0].any(axis=1) & on[:, self.n_u + j0:].any(axis=1)
            keep = keep & ~theta_only
        self.b = C.b / norms - margin * keep
        self._margin = margin * keep          # b + _margin: the rows of C_z itself
        self.stats = stats if stats is not None else ApproximationStats()
        self._model = None

    def _highs(self):
        """A persistent HiGHS model of C_z (only the objective changes between LPs: warm starts)."""
        if self._model is None:
            import highspy
            from scipy import sparse

            h = _new_highs()
            inf = highspy.kHighsInf
            nv, nr = self.A.shape[1], self.A.shape[0]
            lp = highspy.HighsLp()
            lp.num_col_, lp.num_row_ = nv, nr
            lp.col_cost_ = np.zeros(nv)
            lp.col_lower_ = np.full(nv, -inf)
            lp.col_upper_ = np.full(nv, inf)
            lp.row_lower_ = np.full(nr, -inf)
            lp.row_upper_ = self.b.copy()
            M = sparse.csc_matrix(self.A)
            lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
            lp.a_matrix_.start_ = M.indptr
            lp.a_matrix_.index_ = M.indices
            lp.a_matrix_.value_ = M.data
            h.passModel(lp)
            self._model = (h, highspy, np.arange(nv, dtype=np.int32))
        return self._model

    def reset(self):
        """Forget the warm start: the next LP starts cold, as in a freshly loaded model, so that
        a sequence of LPs gives the same points in a resumed build as in an uninterrupted one."""
        self._model = None     # a new HiGHS instance: clearSolver() keeps some state

    def argmax(self, a) -> tuple:
        """(status, x*) with x* the x-part of argmax a'x over C_z; status "optimal", "infeasible",
        "unbounded" or "failed" (counted as an LP failure)."""
        c = np.concatenate([np.zeros(self.n_u), -np.asarray(a, dtype=float)])
        t0 = time.perf_counter()
        try:
            out = self._argmax_highs(c)
            if out is None:        # ambiguous status: ask scipy's HiGHS wrapper (presolve on)
                out = self._argmax_linprog(c)
        finally:
            self.stats.lp_time_s += time.perf_counter() - t0
            self.stats.lps += 1
        if self._theta is not None and out[0] == "optimal":
            j0, lo, hi = self._theta
            out[1][j0:] = np.clip(out[1][j0:], lo, hi)
        return out

    def ray(self, x0, d) -> tuple:
        """(status, t*): the largest t with x0 + t d in the projection of C_z (an LP in (u, t))."""
        Au, Ax = self.A[:, :self.n_u], self.A[:, self.n_u:]
        c = np.zeros(self.n_u + 1)
        c[-1] = -1.0
        t0 = time.perf_counter()
        try:
            res = linprog(c, A_ub=np.hstack([Au, (Ax @ d)[:, None]]), b_ub=self.b - Ax @ x0,
                          bounds=[(None, None)] * self.n_u + [(None, 1e6)], method="highs")
        finally:
            self.stats.lp_time_s += time.perf_counter() - t0
            self.stats.lps += 1
        if res.status == 0:
            return "optimal", float(res.x[-1])
        if res.status == 2:
            return "infeasible", None
        self.stats.lp_failures += 1
        return "failed", None

    def holds(self, x, tightened: bool = True) -> bool:
        """Is x in the projection of C_z (``tightened``: of C_z tightened by the margin, a true
        point of X_f^z with room to spare; else of C_z itself, up to HiGHS' 1e-7)?"""
        Au, Ax = self.A[:, :self.n_u], self.A[:, self.n_u:]
        b = self.b if tightened else self.b + self._margin
        t0 = time.perf_counter()
        try:
            res = linprog(np.zeros(self.n_u), A_ub=Au, b_ub=b - Ax @ np.asarray(x, dtype=float),
                          bounds=[(None, None)] * self.n_u, method="highs")
        finally:
            self.stats.lp_time_s += time.perf_counter() - t0
            self.stats.lps += 1
        return res.status == 0

    def _argmax_highs(self, c):
        try:
            h, highspy, idx = self._highs()
        except ImportError:
            return None
        h.changeColsCost(len(idx), idx, c)
        h.run()
        st = h.getModelStatus()
        if st == highspy.HighsModelStatus.kOptimal:
            return "optimal", np.array(h.getSolution().col_value[self.n_u:], dtype=float)
        if st == highspy.HighsModelStatus.kInfeasible:
            return "infeasible", None
        if st == highspy.HighsModelStatus.kUnbounded:
            return "unbounded", None
        return None

    def _argmax_linprog(self, c):
        res = linprog(c, A_ub=self.A, b_ub=self.b, bounds=(None, None), method="highs")
        if res.status == 0:
            return "optimal", np.asarray(res.x[self.n_u:], dtype=float)
        if res.status == 2:
            return "infeasible", None
        if res.status == 3:
            return "unbounded", None
        self.stats.lp_failures += 1
        return "failed", None


def _complete_simplex(lifted, pts, x_hint, rng, width_tol):
    """Algorithm 4's pushes: extend the affinely independent points ``pts`` of X_f^z to n + 1,
    each LP maximizing the normal of a hyperplane through the points so far (a random direction
    orthogonal to their affine span) on the side of ``x_hint`` first, the other side if that one
    is flat. Raises DegenerateSetError when X_f^z has no interior."""
    n = lifted.n
    pts = list(pts)
    while len(pts) < n + 1:
        span = np.array([p - pts[0] for p in pts[1:]]).reshape(-1, n)
        q = np.linalg.qr(span.T)[0] if len(span) else np.zeros((n, 0))
        r = rng.standard_normal(n)
        a = r - q @ (q.T @ r)
        a /= np.linalg.norm(a)
        b = a @ pts[0]
        side = 1.0 if a @ x_hint - b >= 0 else -1.0
        best = None
        for sgn in (side, -side):
            st, p = lifted.argmax(sgn * a)
            if st == "optimal" and sgn * (a @ p - b) >= width_tol:
                best = p
                break
        if best is None:
            lifted.stats.degenerate += 1
            raise DegenerateSetError(
                f"X_f^z is lower-dimensional: no LP leaves the hyperplane through the first "
                f"{len(pts)} points")
        pts.append(best)
    return pts


class InnerApproximation:
    """conv(vertices), a subset of X_f^z, with its facets {x | D x <= d} (Algorithms 3 and 4).

    Create it with ``InnerApproximation.initialize`` (Algorithm 4) or ``from_vertices`` (resuming
    from a stored map); grow it with ``grow`` (Algorithm 3). ``facet_budget`` (None: unbounded)
    caps the number of facets: a vertex that would exceed it is refused.
    """

    def __init__(self, lifted: LiftedPolytope, vertices: np.ndarray,
                 facet_budget: Optional[int] = None, form: str = "halfspaces"):
        self.lifted = lifted
        self.stats = lifted.stats
        self.n = lifted.n
        if form not in FORMS:
            raise ValueError(f"region form must be one of {FORMS}, got {form!r}")
        self.form = form
        self.facet_budget = facet_budget if form == "halfspaces" else None
        points = np.array(vertices, dtype=float).reshape(-1, self.n)
        if form == "vertices":
            self._points, self.D, self.d = canonical_vertices(points), None, None
            return
        t0 = time.perf_counter()
        self.stats.hull_rebuilds += 1
        try:
            hull = self._hull_of(points)
        finally:
            self.stats.hull_time_s += time.perf_counter() - t0
        if hull is None:
            self.stats.degenerate += 1
            raise DegenerateSetError(f"Qhull cannot build the hull of the first vertices "
                                     f"(nearly flat): {self._last_hull_error}")
        self._points, self.D, self.d = hull

    # construction -----------------------------------------------------------------------
    @classmethod
    def initialize(cls, lifted: LiftedPolytope, x_hint, rng: np.random.Generator,
                   width_tol: float = WIDTH_TOL,
                   facet_budget: Optional[int] = None, form: str = "halfspaces") -> "InnerApproximation":
        """Algorithm 4: n + 1 LPs over C_z give the vertices of a full-dimensional simplex in X_f^z.

        The first two maximize and minimize a random direction a'x; each further one pushes away
        from a hyperplane through the points found so far, on the side of ``x_hint`` (the sample
        that triggered the approximation), and on the other side if that side is flat.
        Raises DegenerateSetError when C_z is empty or X_f^z has no interior.
        """
        n = lifted.n
        lifted.reset()
        x_hint = np.asarray(x_hint, dtype=float)
        a = rng.standard_normal(n)
        a /= np.linalg.norm(a)
        st1, p1 = lifted.argmax(a)
        st2, p2 = lifted.argmax(-a)
        if st1 != "optimal" or st2 != "optimal":
            lifted.stats.degenerate += 1
            raise DegenerateSetError(f"Algorithm 4: the first LPs over C_z returned {st1}, {st2}")
        if a @ (p1 - p2) < width_tol:
            lifted.stats.degenerate += 1
            raise DegenerateSetError(f"X_f^z is flat in a random direction (width {a @ (p1 - p2):.3g})")
        pts = _complete_simplex(lifted, [p1, p2], x_hint, rng, width_tol)
        return cls(lifted, np.array(pts), facet_budget=facet_budget, form=form)

    @classmethod
    def around(cls, lifted: LiftedPolytope, x, rng: np.random.Generator, scale=None,
               facet_budget: Optional[int] = None, form: str = "halfspaces") -> "InnerApproximation":
        """A simplex of X_f^z that contains x: from x, n + 1 LPs shoot rays in the directions of a
        randomly rotated regular simplex (scaled by ``scale``, e.g. the sample box half-widths)
        to the boundary of (the tightened) C_z; x is a convex combination of the n + 1 points.
        Raises DegenerateSetError when x is not inside the tightened X_f^z."""
        n = lifted.n
        lifted.reset()          # the LPs below must not depend on earlier ones (resumption)
        x = np.asarray(x, dtype=float)
        E = np.eye(n + 1) - 1.0 / (n + 1)
        basis = np.linalg.svd(E)[0][:, :n]             # orthonormal basis of the sum-zero plane
        dirs = E @ basis                                 # n + 1 directions summing to zero
        q, r = np.linalg.qr(rng.standard_normal((n, n)))
        dirs = dirs @ (q * np.sign(np.diag(r))).T
        if scale is not None:
            dirs = dirs * np.asarray(scale, dtype=float)
        pts = []
        for d in dirs:
            st, t = lifted.ray(x, d)
            if st != "optimal" or t < WIDTH_TOL:
                # x on the boundary of X_f^z (e.g. at an input or velocity bound): a simplex
                # with x itself as a vertex still contains it
                return cls.with_vertex(lifted, x, rng, facet_budget=facet_budget, form=form)
            pts.append(x + t * d)
        return cls(lifted, np.array(pts), facet_budget=facet_budget, form=form)

    @classmethod
    def with_vertex(cls, lifted: LiftedPolytope, x, rng: np.random.Generator,
                    width_tol: float = WIDTH_TOL, facet_budget: Optional[int] = None,
                    form: str = "halfspaces"):
        """A full-dimensional simplex of X_f^z with the feasible state x as a vertex (for an x on
        the boundary of X_f^z, where no simplex around it fits): Algorithm 4's pushes away from
        the hyperplane through the points so far, starting from x. Precondition: x is in X_f^z
        (the exact oracle's sequence at x). Raises DegenerateSetError when X_f^z has no interior."""
        x = np.asarray(x, dtype=float)
        pts = _complete_simplex(lifted, [x], x, rng, width_tol)
        return cls(lifted, np.array(pts), facet_budget=facet_budget, form=form)

    @classmethod
    def from_vertices(cls, lifted: LiftedPolytope, vertices,
                      facet_budget: Optional[int] = None,
                      form: str = "halfspaces") -> "InnerApproximation":
        """Rebuild from stored vertices (true points of X_f^z; used to resume a build)."""
        return cls(lifted, vertices, facet_budget=facet_budget, form=form)

    # hull -------------------------------------------------------------------------------
    _last_hull_error = ""

    def _hull_of(self, points):
        """(extreme points, D, d) of conv(points) in canonical form (convex_hull.canonical_hull:
        a function of the vertex set, not of the order of work), or None (failure counted).

        Qhull's default options first (again once after a crash of the child, which may be
        transient), then joggled input (QJ); the offsets are always recomputed from the true
        points, so every vertex satisfies D x <= d exactly."""
        if self.n == 1:
            V = canonical_vertices(points[[int(points.argmin()), int(points.argmax())]])
            return V, np.array([[-1.0], [1.0]]), np.array([-V[0, 0], V[-1, 0]])
        server = hull_server()
        attempts = [None, "QJ"]
        for options in attempts:
            try:
                eq, vx = server.hull(points, options)
            except HullFailure as e:
                self.stats.hull_failures += 1
                self.stats.hull_crashes += int(e.crashed)
                self._last_hull_error = str(e).strip().splitlines()[0] if str(e).strip() else "failed"
                if e.crashed and len(attempts) == 2:
                    attempts.insert(1, options)   # a crash may be transient: once more, as it was
                continue
            if eq.shape[0] == 0 or not np.all(np.isfinite(eq)):
                self.stats.hull_failures += 1
                self._last_hull_error = "Qhull returned no finite facets"
                continue
            if options is not None:
                self.stats.hull_joggled += 1
            V = canonical_vertices(points[vx])
            D, d = canonical_hull(V, eq)
            return V, D, d
        return None

    def add_vertex(self, y) -> str:
        """Add ``y``, a known point of X_f^z (an LP solution over C_z, a feasible sample), as a
        vertex: "added", "facet_budget" (hull refused: too many facets) or "hull_failure" (the
        approximation is then unchanged). Precondition: y is in X_f^z (the caller's proof)."""
        if self.form == "vertices":
            self._points = canonical_vertices(np.vstack([self._points, y]))
            return "added"
        t0 = time.perf_counter()
        try:
            hull = self._hull_of(np.vstack([self._points, y]))
            self.stats.hull_updates += 1
            if hull is None:
                self.stats.vertices_refused += 1
                return "hull_failure"
            if self.facet_budget is not None and hull[1].shape[0] > self.facet_budget:
                self.stats.facet_budget_hits += 1
                return "facet_budget"
            self._points, self.D, self.d = hull
            return "added"
        finally:
            self.stats.hull_time_s += time.perf_counter() - t0

    # queries ----------------------------------------------------------------------------
    @property
    def vertices(self) -> np.ndarray:
        """The vertices (halfspace form: the extreme points), sorted lexicographically: the order
        depends on the set alone (convex_hull.canonical_vertices), never on the order of work."""
        return self._points

    @property
    def n_facets(self) -> int:
        """Facets of the stored halfspace form (0 in vertex form: none are computed)."""
        return 0 if self.D is None else self.D.shape[0]

    def nearest(self, x) -> tuple:
        """(distance, nearest point) of conv(vertices) to x (vertex form and halfspace form)."""
        from . import core

        d, p, _ = core.hull_nearest(self._points, np.asarray(x, dtype=float), 0.0)
        return float(d), np.asarray(p)

    def violation(self, x) -> float:
        """How far x is outside: max(D x - d) (halfspaces; facet rows have unit normals) or the
        distance to conv(vertices) (vertex form); <= 0 or 0 inside."""
        if self.D is None:
            return self.nearest(x)[0]
        return float(np.max(self.D @ np.asarray(x, dtype=float) - self.d))

    def contains(self, x, tol: float = CONTAINS_TOL) -> bool:
        if self.D is None:
            from . import core

            return bool(core.in_hull(self._points, np.asarray(x, dtype=float)[None], tol)[0])
        return self.violation(x) <= tol

    def polytope(self) -> Optional[Polytope]:
        """{x | D x <= d}, or None in vertex form (the region is conv(vertices))."""
        if self.D is None:
            return None
        return Polytope(self.D.copy(), self.d.copy())

    # Algorithm 3 --------------------------------------------------------------------------
    def grow(self, x, tol: float = CONTAINS_TOL, max_steps: int = 1000,
             x_feasible: bool = False) -> str:
        """Algorithm 3: add vertices of X_f^z until x is inside.

        Halfspace form: each step takes the facet i most violated by x and adds argmax D_i x over
        C_z. Vertex form: each step adds argmax (x - p)'y over C_z for the point p of the
        approximation nearest to x; when these steps end without reaching x (after
        NEAREST_STEPS_PER_DIM n of them, or at an LP that makes no progress or fails) and
        ``x_feasible`` (the oracle's sequence is feasible at x), x itself is added as a vertex if
        it is a point of C_z (one LP). Returns "contained" (x is inside), "not_reached" (an LP
        made no progress: x is outside X_f^z up to the tolerances), "facet_budget" (the next
        vertex would exceed the facet budget), "lp_failure", "hull_failure" or "max_steps". The
        approximation stays a valid inner approximation whatever the outcome. The LPs start cold
        at each call (determinism).
        """
        x = np.asarray(x, dtype=float)
        self.lifted.reset()
        if self.form == "vertices":
            return self._grow_nearest(x, tol, max_steps, x_feasible)
        for _ in range(max_steps):
            viol = self.D @ x - self.d
            i = int(np.argmax(viol))
            if viol[i] <= tol:
                return "contained"
            st, y = self.lifted.argmax(self.D[i])
            if st != "optimal":
                if st != "failed":
                    self.stats.lp_failures += 1
                return "lp_failure"
            if self.D[i] @ y - self.d[i] <= PROGRESS_TOL:
                self.stats.not_reached += 1
                return "not_reached"
            added = self.add_vertex(y)
            if added != "added":
                return added
        return "max_steps"

    def _grow_nearest(self, x, tol, max_steps, x_feasible) -> str:
        steps = min(max_steps, NEAREST_STEPS_PER_DIM * self.n)
        outcome = "max_steps"
        for _ in range(steps):
            dist, p = self.nearest(x)
            if dist <= tol:
                return "contained"
            a = (x - p) / dist
            st, y = self.lifted.argmax(a)
            if st != "optimal":
                if st != "failed":
                    self.stats.lp_failures += 1
                outcome = "lp_failure"
                break
            # a'y >= a'x when x is in the tightened X_f^z: the hull's support in direction a
            # must grow; if it cannot, x is outside the tightened set (e.g. on the boundary)
            if a @ y - a @ p <= PROGRESS_TOL:
                outcome = "not_reached"
                break
            self.add_vertex(y)
        if self.contains(x, tol):
            return "contained"
        # a sample on the boundary of X_f^z (an input or velocity bound active, as at the
        # Fig. 7 states) is a true point of C_z but not of the tightened C_z: it still is a
        # vertex of an inner approximation, as with_vertex makes it in halfspace form
        if x_feasible and self.lifted.holds(x, tightened=False):
            self.stats.sample_vertices += 1
            self.add_vertex(x)
            return "contained"
        if outcome == "not_reached":
            self.stats.not_reached += 1
        return outcome


def max_lifted_violation(qp, x) -> float:
    """min over u of the largest normalized violation of G u <= w + E x (an LP); <= 0 iff
    x is in X_f^z. Used by tests and checks to prove that a point is a true point of X_f^z."""
    G = qp.G
    rhs = qp.rhs(x)
    norms = np.linalg.norm(np.hstack([qp.G, -qp.E]), axis=1)
    norms = np.where(norms > 1e-12, norms, 1.0)
    # variables (u, t): minimize t subject to G u - norms t <= rhs
    A = np.hstack([G, -norms[:, None]])
    c = np.zeros(G.shape[1] + 1)
    c[-1] = 1.0
    res = linprog(c, A_ub=A, b_ub=rhs, bounds=[(None, None)] * G.shape[1] + [(-1.0, None)],
                  method="highs")
    if res.status != 0:
        raise RuntimeError(f"feasibility LP failed: {res.message}")
    return float(res.x[-1])
