"""Semantic equality of two maps: the promise a build keeps across machines.

On one machine with the pinned libraries (tools/constraints.txt), a seeded build gives the same
bytes whatever the order of work (one run, resumed, Dask workers), as long as no MIQP stopped at
its wall-clock limit. Across machines the BLAS kernels differ per CPU, so the last bits of a
hull's normal or of the DARE's P may differ; what a build then promises is this equality:

- the same problem (horizon, dimensions, modes) with P, K, Q, R equal up to the tolerance;
- the same mode sequences in the same order, each stored in the same form;
- each region the same set up to the tolerance: every vertex of one within ``tol`` of a vertex
  of the other and back (halfspace form: the same for the rows [a, b] of A x <= b).

Tolerances are relative: ``tol * max(1, |largest coordinate|)``. Two machines whose rounding
breaks an exact tie between two optimal mode sequences differently build different maps; that
is the one case this equality does not cover.
"""
from __future__ import annotations

import numpy as np

from .map_file import ModeSequenceMap

#: Default relative tolerance of ``map_differences``.
DEFAULT_TOL = 1e-9


def _scaled(tol, *arrays):
    m = max([1.0] + [float(np.max(np.abs(a))) for a in arrays if np.size(a)])
    return tol * m


def _set_distance(A: np.ndarray, B: np.ndarray) -> float:
    """The Hausdorff distance (max norm) between the finite sets of rows of A and of B."""
    if A.shape != B.shape:
        return np.inf
    if A.size == 0:
        return 0.0
    worst = 0.0
    for X, Y in ((A, B), (B, A)):
        for start in range(0, X.shape[0], 512):
            d = np.max(np.abs(X[start:start + 512, None, :] - Y[None, :, :]), axis=2)
            worst = max(worst, float(np.max(np.min(d, axis=1))))
    return worst


def map_differences(a: ModeSequenceMap, b: ModeSequenceMap, tol: float = DEFAULT_TOL,
                    limit: int = 20) -> list:
    """What differs between maps ``a`` and ``b`` beyond the tolerance (see the module docstring),
    as sentences naming the entry; an empty list when they are semantically equal. At most
    ``limit`` differences are listed (the last one says how many more there were)."""
    out = []
    pa, pb = a.problem, b.problem
    for what, x, y in (("horizon N", pa.N, pb.N), ("state dimension", pa.n, pb.n),
                       ("input dimension", pa.m, pb.m),
                       ("number of modes", len(pa.system.modes), len(pb.system.modes))):
        if x != y:
            out.append(f"{what}: {x} against {y}")
    if out:
        return out
    for name in ("P", "K", "Q", "R"):
        x, y = np.asarray(getattr(pa, name)), np.asarray(getattr(pb, name))
        if x.shape != y.shape or np.max(np.abs(x - y)) > _scaled(tol, x, y):
            out.append(f"problem {name} differs by more than the tolerance")
    if len(a.sequences) != len(b.sequences):
        out.append(f"{len(a.sequences)} stored sequences against {len(b.sequences)}")
        return out
    more = 0
    for k, (s, t) in enumerate(zip(a.sequences, b.sequences)):
        found = []
        if tuple(s.z) != tuple(t.z):
            found.append(f"entry {k}: mode sequence {tuple(s.z)} against {tuple(t.z)}")
        elif s.vertex_form != t.vertex_form:
            found.append(f"entry {k}: stored by {'vertices' if s.vertex_form else 'halfspaces'} "
                         f"against {'vertices' if t.vertex_form else 'halfspaces'}")
        else:
            Va, Vb = np.asarray(s.vertices, float), np.asarray(t.vertices, float)
            dv = _set_distance(Va, Vb)
            if dv > _scaled(tol, Va, Vb):
                found.append(f"entry {k} (sequence {tuple(s.z)}): {len(Va)} vertices against "
                             f"{len(Vb)}" if Va.shape != Vb.shape else
                             f"entry {k} (sequence {tuple(s.z)}): vertices differ by {dv:.3g}")
            if not s.vertex_form:
                Ha = np.c_[s.region.A, s.region.b]
                Hb = np.c_[t.region.A, t.region.b]
                dh = _set_distance(Ha, Hb)
                if dh > _scaled(tol, Ha, Hb):
                    found.append(f"entry {k} (sequence {tuple(s.z)}): {len(Ha)} facets against "
                                 f"{len(Hb)}" if Ha.shape != Hb.shape else
                                 f"entry {k} (sequence {tuple(s.z)}): facets differ by {dh:.3g}")
        for f in found:
            if len(out) < limit:
                out.append(f)
            else:
                more += 1
    if more:
        out.append(f"... and {more} more differences")
    return out
