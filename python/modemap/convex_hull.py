"""Convex hulls for the builder: Qhull in a child process, and the canonical form of a hull.

Qhull runs in a child process (``HullServer``): in 8-D it can call exit() (qh_matchdupridge
during triangulation), which must not take the builder down.

``canonical_hull`` makes a hull a function of its vertex *set* alone. Qhull returns the same
facets in an order (and with last bits) that depend on the order of its input, on interior points
in it and on the Qhull and numpy versions: a build resumed from a file (whose hulls are rebuilt
from the stored vertices only) or run on another machine would otherwise hold the same polytope
as different rows. The canonical form is:

- vertices: the extreme points, exact duplicates removed, sorted lexicographically;
- facets: one row per hyperplane, each recomputed from the vertices incident to it (the unit
  normal of their affine hull, from an SVD of the sorted incident vertices, oriented as Qhull's;
  the offset the largest value of that normal over all vertices, so that every vertex satisfies
  D v <= d exactly), sorted by the tuple of incident vertex indices: a combinatorial key that
  no rounding can reorder.

On one machine the same vertex set gives the same bytes whatever the order of work; across
machines (other BLAS kernels) the rows agree to rounding (tests compare them with a tolerance).
"""
from __future__ import annotations

import os
import selectors
import struct
import subprocess
import sys
import time
from typing import Optional

import numpy as np

#: A vertex is incident to a facet when its distance to the facet's hyperplane is at most this,
#: relative to max(1, the largest vertex coordinate).
INCIDENCE_TOL = 1e-9

#: The child: reads (rows, cols, len(options)), the points (f64) and the options; answers
#: (0, facets, vertices, 0) + equations (f64) + vertex indices (u32), or (1, 0, 0, len) + message.
#: The options "exit" make it exit(7) as Qhull's qh_errexit does (the tests' forced failure).
_HULL_CHILD = r"""
import resource, struct, sys
# a hull of crafted input must not eat the machine: 4 GiB of address space at most
resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
import numpy as np
from scipy.spatial import ConvexHull
inp, out = sys.stdin.buffer, sys.stdout.buffer
def read(k):
    b = inp.read(k)
    if len(b) < k:
        sys.exit(0)
    return b
while True:
    rows, cols, olen = struct.unpack("<III", read(12))
    pts = np.frombuffer(read(8 * rows * cols), dtype="<f8").reshape(rows, cols)
    opts = read(olen).decode() or None
    if opts == "exit":   # emulates Qhull's exit() (qh_errexit) for the tests
        sys.stdout.flush()
        import os
        os._exit(7)
    try:
        h = ConvexHull(pts, qhull_options=opts)
        eq = np.ascontiguousarray(h.equations, dtype="<f8")
        vx = np.ascontiguousarray(h.vertices, dtype="<u4")
        out.write(struct.pack("<BIII", 0, eq.shape[0], vx.size, 0) + eq.tobytes() + vx.tobytes())
    except Exception as e:
        m = str(e).encode("utf-8", "replace")[:4000]
        out.write(struct.pack("<BIII", 1, 0, 0, len(m)) + m)
    out.flush()
"""


class HullFailure(RuntimeError):
    """Qhull refused the points (``crashed`` False) or its process died or hung (True)."""

    def __init__(self, message, crashed):
        super().__init__(message)
        self.crashed = crashed


class HullServer:
    """scipy.spatial.ConvexHull in a long-lived child process, restarted after a crash.

    Qhull calls exit() on some topology errors in high dimension; in the child that only ends
    the child. A request that takes longer than ``timeout_s`` kills the child (a hang is a crash);
    the child's address space is limited to 4 GiB (a crafted map cannot make it eat the machine).
    """

    timeout_s = 120.0

    def __init__(self):
        self._proc = None
        self.starts = 0
        self.crashes = 0

    @property
    def pid(self):
        return None if self._proc is None else self._proc.pid

    def _ensure(self):
        if self._proc is None or self._proc.poll() is not None:
            env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
                       MKL_NUM_THREADS="1")
            self._proc = subprocess.Popen([sys.executable, "-c", _HULL_CHILD], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                          close_fds=True, env=env)
            self.starts += 1
        return self._proc

    def close(self):
        p, self._proc = self._proc, None
        if p is not None and p.poll() is None:
            try:
                p.stdin.close()
                p.wait(timeout=2)
            except Exception:
                p.kill()
                p.wait()

    def _kill(self):
        p, self._proc = self._proc, None
        if p is not None:
            if p.poll() is None:
                p.kill()
            p.wait()
        self.crashes += 1

    def _read(self, p, nbytes, deadline):
        fd = p.stdout.fileno()
        chunks, got = [], 0
        with selectors.DefaultSelector() as sel:
            sel.register(fd, selectors.EVENT_READ)
            while got < nbytes:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    raise HullFailure(f"Qhull did not answer within {self.timeout_s:g} s", True)
                b = os.read(fd, nbytes - got)
                if not b:
                    raise HullFailure(f"the Qhull process died (exit status {p.wait()})", True)
                chunks.append(b)
                got += len(b)
        return b"".join(chunks)

    def hull(self, points: np.ndarray, options: Optional[str] = None):
        """(equations, vertex indices) of ConvexHull(points, qhull_options=options)."""
        pts = np.ascontiguousarray(points, dtype="<f8")
        opts = (options or "").encode()
        p = self._ensure()
        try:
            p.stdin.write(struct.pack("<III", pts.shape[0], pts.shape[1], len(opts))
                          + pts.tobytes() + opts)
            p.stdin.flush()
            deadline = time.monotonic() + self.timeout_s
            status, rows, nv, mlen = struct.unpack("<BIII", self._read(p, 13, deadline))
            if status != 0:
                raise HullFailure(self._read(p, mlen, deadline).decode("utf-8", "replace"), False)
            cols = pts.shape[1] + 1
            eq = np.frombuffer(self._read(p, 8 * rows * cols, deadline), dtype="<f8")
            vx = np.frombuffer(self._read(p, 4 * nv, deadline), dtype="<u4")
        except (BrokenPipeError, HullFailure) as e:
            crashed = not isinstance(e, HullFailure) or e.crashed
            if crashed:
                self._kill()
            raise HullFailure(str(e) or "the Qhull process died", crashed) from None
        return eq.reshape(rows, cols).copy(), vx.astype(np.int64)


_SERVER: Optional[HullServer] = None


def hull_server() -> HullServer:
    """The process's HullServer (started on first use)."""
    global _SERVER
    if _SERVER is None:
        import atexit

        _SERVER = HullServer()
        atexit.register(_SERVER.close)
    return _SERVER


def canonical_vertices(points) -> np.ndarray:
    """The rows of ``points``, exact duplicates removed, sorted lexicographically."""
    pts = np.asarray(points, dtype=float)
    if pts.shape[0] == 0:
        return pts.copy()
    return np.unique(pts, axis=0)


def canonical_hull(vertices: np.ndarray, equations: np.ndarray):
    """(D, d) of the hull of ``vertices`` (canonical, see the module docstring) from Qhull's
    ``equations`` (rows [normal, offset] with normal . x + offset <= 0 inside).

    Precondition: ``vertices`` is canonical (``canonical_vertices``) and holds the hull's
    extreme points. A Qhull facet with fewer than n incident vertices (joggled input, QJ) keeps
    Qhull's normal; its offset is still the largest value over the vertices."""
    V = np.asarray(vertices, dtype=float)
    n = V.shape[1]
    Dq, dq = equations[:, :-1], -equations[:, -1]
    tol = INCIDENCE_TOL * max(1.0, float(np.max(np.abs(V))) if V.size else 1.0)
    incident = np.abs(V @ Dq.T - dq) <= tol          # vertices x facets
    rows = {}
    for i in range(Dq.shape[0]):
        idx = np.flatnonzero(incident[:, i])
        normal = None
        if idx.size >= n:
            P = V[idx]
            _, s, vt = np.linalg.svd(P - P.mean(axis=0))
            # the incident vertices span a hyperplane (n - 1 directions) unless degenerate
            if n == 1 or s[n - 2] > tol:
                normal = vt[n - 1]
                if normal @ Dq[i] < 0:
                    normal = -normal
                key = (0, tuple(idx.tolist()))
        if normal is None:
            normal = Dq[i] / np.linalg.norm(Dq[i])
            key = (1, tuple(idx.tolist()), tuple(np.round(normal, 12).tolist()))
        rows.setdefault(key, normal)   # coplanar pieces of one triangulated facet: one row
    keys = sorted(rows)
    D = np.array([rows[k] for k in keys]).reshape(-1, n)
    d = np.max(V @ D.T, axis=0) if keys else np.zeros(0)
    return D, d
