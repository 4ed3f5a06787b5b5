#!/usr/bin/env python3
"""A large map file for benchmarking the online controller before a paper-scale build exists:
``--sets`` stored polytopes for a system (default: the humanoid, 8-D), each a true inner
approximation of its sequence's feasible set X_f^z (not a map a builder would produce: no
coverage or optimality criterion).

For each set: a seeded random state x of the sample box and the first mode sequence, among the
contact patterns 1^j c^k 1^(N-j-k) (c = each contact mode), whose condensed QP is feasible at x; then
``--vertices`` points x + r d_i (random unit directions d_i), r halved until every point is feasible
for that sequence. The region is their convex hull (Qhull, run in a child process so that a Qhull
exit() cannot take this tool down), a subset of X_f^z since X_f^z is convex. Sequences repeat when a
pattern is feasible at several states, as they may in maps with several polytopes per sequence.
With ``--per-state K`` up to K feasible sequences get a set around the same state: overlapping
regions, i.e. K candidates per state (to time steps with many QPs).

    .venv/bin/python tools/synthetic_map.py humanoid -o /tmp/humanoid_synthetic.modemap --sets 600
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))


def _hull(points, queue):
    from scipy.spatial import ConvexHull

    try:
        h = ConvexHull(points, qhull_options="Qt Q12")
        queue.put((h.equations, h.vertices))
    except Exception as e:  # QhullError, degenerate input
        queue.put(str(e))


def hull_in_child(points, timeout=60.0):
    """(equations, vertex indices) of the hull, or None if Qhull failed or exited."""
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_hull, args=(points, q))
    p.start()
    try:
        out = q.get(timeout=timeout)
    except Exception:
        out = None
    p.join(1.0)
    if p.is_alive():
        p.kill()
    return out if isinstance(out, tuple) else None


def patterns(s, N):
    out = [tuple([0] * N)]
    for c in range(1, s):
        for j in range(N):
            for k in range(1, N - j + 1):
                out.append(tuple([0] * j + [c] * k + [0] * (N - j - k)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("system", nargs="?", default="humanoid", help="built-in system name (default humanoid)")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--sets", type=int, default=600)
    ap.add_argument("--vertices", type=int, default=16, help="points per set (facets grow with them)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--radius", type=float, default=0.15, help="initial radius, fraction of the box")
    ap.add_argument("--per-state", type=int, default=1, help="sequences (overlapping sets) per state")
    args = ap.parse_args(argv)
    if args.sets < 1 or args.vertices < 2:
        ap.error("--sets must be >= 1 and --vertices >= 2")
    out = Path(args.output)
    if out.exists() and not out.is_file():
        ap.error(f"--output {out} exists and is not a regular file")

    from modemap.condensing import condense
    from modemap.map_file import ModeSequenceMap, StoredSequence, write_map
    from modemap.polytope import Polytope
    from modemap.qp import solve_condensed
    from modemap.systems import humanoid, pendulum

    prob = {"humanoid": humanoid, "pendulum": pendulum}[args.system].problem()
    n, N, s = prob.n, prob.N, prob.system.n_modes
    rng = np.random.default_rng(args.seed)
    lo, hi = prob.sample_box
    pats = patterns(s, N)
    qps = {}
    stored, tries, t0 = [], 0, time.perf_counter()

    def add_set(stored, z, x):
        D = rng.normal(size=(args.vertices, n))
        D /= np.linalg.norm(D, axis=1, keepdims=True)
        r = args.radius
        for _ in range(10):
            V = x + r * D * (hi - lo)
            if all(solve_condensed(qps[z], v).solved for v in V):
                break
            r *= 0.5
        else:
            return
        h = hull_in_child(V)
        if h is None:
            return
        eq, vidx = h
        stored.append(StoredSequence(z, Polytope(eq[:, :-1], -eq[:, -1]), V[np.sort(vidx)]))
        if len(stored) % 50 == 0:
            print(f"[synthetic_map] {len(stored)}/{args.sets} sets, {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr)

    while len(stored) < args.sets and tries < 200 * args.sets:
        tries += 1
        x = lo + (hi - lo) * rng.uniform(0.2, 0.8, n)  # the middle of the box: feasible more often
        order = rng.permutation(len(pats))
        found = []
        for i in order[:40 * args.per_state]:
            zz = pats[i]
            if zz not in qps:
                qps[zz] = condense(prob, zz)
            if solve_condensed(qps[zz], x).solved:
                found.append(zz)
                if len(found) >= args.per_state:
                    break
        for z in found:
            if len(stored) < args.sets:
                add_set(stored, z, x)

    meta = {"system": args.system, "seed": args.seed, "note": "tools/synthetic_map.py benchmark map",
            "vertices_per_set": args.vertices}
    write_map(ModeSequenceMap(prob, stored, meta), out)
    facets = [sq.n_facets for sq in stored]
    print(f"wrote {out}: {len(stored)} sets, {len({sq.z for sq in stored})} distinct sequences, "
          f"facets mean {np.mean(facets):.0f} max {max(facets)}, {out.stat().st_size / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
