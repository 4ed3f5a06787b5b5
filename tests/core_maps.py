"""Small pendulum map files for the C++ core tests (tests/test_core_*.py, tests/cpp/).

Not a coverage algorithm: a seeded, fast stand-in until maps/pendulum.modemap is committed.
Sequences are the contact patterns free^j wall^k free^(N-j-k); at each state of a grid the
cheapest feasible one (by the Python reference QP) gets a small triangle around the state whose
three vertices are all feasible for it, so the triangle lies inside X_f^z (X_f^z is convex).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

from modemap.condensing import condense
from modemap.map_file import ModeSequenceMap, StoredSequence, with_vertex_form, write_map
from modemap.polytope import Polytope
from modemap.qp import solve_condensed
from modemap.systems import pendulum


def _sequences(N):
    out = []
    for j in range(0, 6):
        for k in range(0, N + 1):
            if j + k > N or (k == 0 and j > 0):
                continue
            out.append(tuple([0] * j + [1] * k + [0] * (N - j - k)))
    return out


def pendulum_test_map(n_grid=(9, 9), seed=0, extra_states=()):
    prob = pendulum.problem()
    rng = np.random.default_rng(seed)
    seqs = _sequences(prob.N)
    qps = {z: condense(prob, z) for z in seqs}
    lo, hi = prob.sample_box
    grid = [np.array([a, b]) for a in np.linspace(lo[0], hi[0], n_grid[0])
            for b in np.linspace(lo[1], hi[1], n_grid[1])]
    wall = [np.array([a, b]) for a in (0.101, 0.104, 0.108, 0.113) for b in np.linspace(lo[1], hi[1], 9)]
    states = list(extra_states) + grid + wall
    scale = 0.04 * (hi - lo)
    stored = []
    for x in states:
        best = None
        for z in seqs:
            sol = solve_condensed(qps[z], x)
            if sol.solved and (best is None or sol.cost < best[1]):
                best = (z, sol.cost)
        if best is None:
            continue
        z = best[0]
        ang = rng.uniform(0, 2 * np.pi)
        dirs = [np.array([np.cos(ang + a), np.sin(ang + a)]) for a in (0, 2 * np.pi / 3, 4 * np.pi / 3)]
        r = 1.0
        for _ in range(8):
            V = np.array([x + r * scale * d for d in dirs])
            if all(solve_condensed(qps[z], v).solved for v in V):
                break
            r *= 0.5
        else:
            continue
        hull = ConvexHull(V)
        region = Polytope(hull.equations[:, :-1], -hull.equations[:, -1])
        stored.append(StoredSequence(z, region, V))
    meta = {"system": "pendulum", "seed": seed, "samples": len(states), "tool_version": "test",
            "note": "tests/core_maps.py stand-in map"}
    return ModeSequenceMap(prob, stored, meta)


def write_test_maps(folder) -> dict:
    """Writes pendulum_test.modemap, its vertex-form copy pendulum_vertex_test.modemap (format
    version 2; the regions are triangles, so conv(vertices) is the same set) and an empty-map file;
    returns {name: path}."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    mmap = pendulum_test_map(extra_states=pendulum.FIG6_STATES)
    paths = {"pendulum": folder / "pendulum_test.modemap", "empty": folder / "empty.modemap",
             "pendulum_vertex": folder / "pendulum_vertex_test.modemap"}
    write_map(mmap, paths["pendulum"])
    write_map(with_vertex_form(mmap), paths["pendulum_vertex"])
    write_map(ModeSequenceMap(mmap.problem, [], {"system": "pendulum"}), paths["empty"])
    paths["pendulum_wall"] = folder / "pendulum_wall_test.modemap"
    write_map(pendulum_wall_test_map(), paths["pendulum_wall"])
    return paths


def pendulum_wall_test_map(samples=800, seed=0):
    """A small parametric map (issue 22): the builder on pendulum_wall, state (q, qdot, d)."""
    from modemap.coverage import build_map
    from modemap.systems import pendulum_wall

    return build_map(pendulum_wall.problem(), samples, seed=seed, reproducible=True).to_map()


if __name__ == "__main__":
    import sys
    print(write_test_maps(sys.argv[1] if len(sys.argv) > 1 else "build/test_maps"))


ROOT = Path(__file__).resolve().parents[1]
COMMITTED_PENDULUM_MAP = ROOT / "maps" / "pendulum.modemap"


def cached_test_maps() -> dict:
    """write_test_maps() into build/test_maps/<hash of this file>/, once (the maps are seeded)."""
    import hashlib

    digest = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:12]
    folder = ROOT / "build" / "test_maps" / digest
    names = {"pendulum": folder / "pendulum_test.modemap", "empty": folder / "empty.modemap",
             "pendulum_vertex": folder / "pendulum_vertex_test.modemap",
             "pendulum_wall": folder / "pendulum_wall_test.modemap"}
    if not all(p.is_file() for p in names.values()):
        write_test_maps(folder)
    return names


def pendulum_maps() -> list:
    """The maps the core tests run on: the stand-in, and maps/pendulum.modemap once committed."""
    out = [cached_test_maps()["pendulum"]]
    if COMMITTED_PENDULUM_MAP.is_file():
        out.append(COMMITTED_PENDULUM_MAP)
    return out


def pendulum_vertex_maps() -> list:
    """pendulum_maps() in vertex form (format version 2, every region conv(its vertices)): the
    stand-in's copy, and maps/pendulum.modemap converted into the same cache folder."""
    from modemap.map_file import read_map

    maps = cached_test_maps()
    out = [maps["pendulum_vertex"]]
    if COMMITTED_PENDULUM_MAP.is_file():
        import hashlib

        # named by the committed map's bytes: a new committed map is converted again
        digest = hashlib.sha256(COMMITTED_PENDULUM_MAP.read_bytes()).hexdigest()[:12]
        path = maps["pendulum_vertex"].parent / f"pendulum_committed_vertex_{digest}.modemap"
        if not path.is_file():
            write_map(with_vertex_form(read_map(COMMITTED_PENDULUM_MAP)), path)
        out.append(path)
    return out


def enumeration_map(folder) -> Path:
    """modemap.evaluation.enumeration_map of the pendulum: every one of the 2^N mode sequences
    with a box 1 beyond the sample box as region (the sample box's corners as vertices)."""
    from modemap.evaluation import enumeration_map as write_enumeration_map

    prob = pendulum.problem()
    lo, hi = prob.sample_box
    V = np.array([[a, b] for a in (lo[0], hi[0]) for b in (lo[1], hi[1])])
    path = Path(folder) / "pendulum_enumeration.modemap"
    if not path.is_file():
        write_enumeration_map(prob, path, lo - 1.0, hi + 1.0, V,
                              {"system": "pendulum", "note": "all sequences"})
    return path
