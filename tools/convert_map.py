#!/usr/bin/env python3
"""Rewrite a map file with every region in vertex form (docs/map-format.md, version 2): the
halfspaces are dropped and each region is stored as conv(its vertices), which is how the builder
made it. Prints both file sizes.

    .venv/bin/python tools/convert_map.py maps/humanoid.modemap /tmp/humanoid_vertices.modemap
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

from modemap.map_file import MapFileError, read_map, with_vertex_form, write_map  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", help="input map file (version 1 or 2)")
    ap.add_argument("output", help="output map file (version 2); must differ from the input")
    args = ap.parse_args(argv)
    if Path(args.map).resolve() == Path(args.output).resolve():
        ap.error("the output must not be the input file")
    try:
        mmap = read_map(args.map)
    except MapFileError as e:
        print(f"convert_map: {e}", file=sys.stderr)
        return 1
    size = write_map(with_vertex_form(mmap), args.output)
    facets = sum(s.n_facets for s in mmap.sequences)
    print(f"{args.map}: {Path(args.map).stat().st_size} bytes ({facets} facets in "
          f"{len(mmap.sequences)} regions) -> {args.output}: {size} bytes (vertex form)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
