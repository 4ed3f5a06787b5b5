#!/usr/bin/env python3
"""A map with one region of many vertices, for the start-up benchmark (issue 26: building the
controller was quadratic in the vertices of a region): the first stored sequence of a map, its
region replaced by the vertex form conv(V) of ``--vertices`` seeded random convex combinations of
its stored vertices (inside the region, so inside X_f^z: every vertex's QP is feasible), the other
entries kept with ``--keep``.

    .venv/bin/python tools/vertex_map.py maps/pendulum.modemap -o /tmp/v4k.modemap --vertices 4000
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))


def main(argv=None) -> int:
    from modemap.map_file import ModeSequenceMap, StoredSequence, read_map, write_map

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--vertices", type=int, default=4000)
    ap.add_argument("--keep", action="store_true", help="keep the map's other entries")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.vertices < 1:
        ap.error("--vertices must be >= 1")
    src = read_map(args.map)
    first = src.sequences[0]
    V = np.asarray(first.vertices, dtype=float)
    rng = np.random.default_rng(args.seed)
    # Sparse convex weights (3 vertices each): points spread through the region, not its centre.
    W = np.zeros((args.vertices, len(V)))
    for i in range(args.vertices):
        idx = rng.choice(len(V), size=min(3, len(V)), replace=False)
        W[i, idx] = rng.dirichlet(np.ones(len(idx)))
    seqs = [StoredSequence(first.z, None, W @ V)]
    if args.keep:
        seqs += list(src.sequences[1:])
    write_map(ModeSequenceMap(src.problem, seqs, dict(src.metadata)), args.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
