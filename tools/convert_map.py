#!/usr/bin/env python3
"""Convert a map file between format versions (docs/versioning.md, docs/map-format.md). Version 2
(the default): every region in vertex form, the halfspaces dropped and each region stored as
conv(its vertices), which is how the builder made it. Version 1: every vertex-form region gets
the canonical facets of conv(its vertices) (Qhull), so that a modemap that reads only version 1
loads it; refused, naming the entry, when a hull cannot be computed. Prints both file sizes and
versions.

    .venv/bin/python tools/convert_map.py maps/humanoid.modemap /tmp/humanoid_vertices.modemap
    .venv/bin/python tools/convert_map.py --to-version 1 /tmp/humanoid_vertices.modemap /tmp/h1.modemap
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

from modemap.map_file import (FORMAT_VERSION, VERSION, VERSION_VERTEX_FORM, MapFileError,  # noqa: E402
                              file_version, read_map, with_halfspace_form, with_vertex_form,
                              write_map)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", help=f"input map file (version 1..{FORMAT_VERSION})")
    ap.add_argument("output", help="output map file; must differ from the input")
    ap.add_argument("--to-version", type=int, default=VERSION_VERTEX_FORM,
                    choices=range(1, FORMAT_VERSION + 1),
                    help=f"format version to write: {VERSION} halfspaces, {VERSION_VERTEX_FORM} "
                         f"vertex form (default {VERSION_VERTEX_FORM})")
    args = ap.parse_args(argv)
    if Path(args.map).resolve() == Path(args.output).resolve():
        ap.error("the output must not be the input file")
    try:
        mmap = read_map(args.map)
        converted = with_vertex_form(mmap) if args.to_version == VERSION_VERTEX_FORM \
            else with_halfspace_form(mmap)
        size = write_map(converted, args.output, version=args.to_version)
    except (MapFileError, ValueError) as e:
        print(f"convert_map: {e}", file=sys.stderr)
        return 1
    before = file_version(Path(args.map).read_bytes())
    facets = sum(s.n_facets for s in mmap.sequences)
    after = sum(s.n_facets for s in converted.sequences)
    form = "vertex form" if args.to_version == VERSION_VERTEX_FORM else f"{after} facets"
    print(f"{args.map}: version {before}, {Path(args.map).stat().st_size} bytes ({facets} facets "
          f"in {len(mmap.sequences)} regions) -> {args.output}: version {args.to_version}, "
          f"{size} bytes ({form})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
