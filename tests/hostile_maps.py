"""The shared corpus of crafted map files (issue 11): each a file with a valid checksum that breaks
one rule of docs/map-format.md, or bends one without breaking it. Both readers (Python
``map_file.from_bytes`` and C++ ``modemap.core.parse_map``) must give the same verdict on each;
the fuzz targets (tools/fuzz.py) start from these files.

``cases()`` returns (name, data, fragment): fragment is a piece of the expected refusal message,
or None when the file must load."""
from __future__ import annotations

import copy
import struct
import zlib
from pathlib import Path

import numpy as np

from modemap.map_file import HEADER, ModeSequenceMap, StoredSequence, from_bytes, to_bytes
from modemap.polytope import Polytope

ROOT = Path(__file__).resolve().parents[1]
PENDULUM_MAP = ROOT / "maps" / "pendulum.modemap"


def with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def fix_size_and_crc(data: bytes) -> bytes:
    """Rewrite the header's file_size and the checksum of an edited file (checksum included)."""
    body = bytearray(data[:-4])
    struct.pack_into("<Q", body, 16, len(body) + 4)
    return with_crc(bytes(body))


def with_metadata(data: bytes, text: str) -> bytes:
    """The file with its metadata string replaced by ``text`` (valid size and checksum)."""
    (k,) = struct.unpack_from("<I", data, HEADER.size)
    raw = text.encode("utf-8", "surrogatepass")
    body = data[:HEADER.size] + struct.pack("<I", len(raw)) + raw + data[HEADER.size + 4 + k:-4]
    return fix_size_and_crc(body + b"\0\0\0\0")


def patch_u32(data: bytes, offset: int, value: int) -> bytes:
    body = bytearray(data[:-4])
    struct.pack_into("<I", body, offset, value)
    return with_crc(bytes(body))


def _edit(base: ModeSequenceMap, fn) -> bytes:
    m = copy.deepcopy(base)
    fn(m)
    return to_bytes(m)


def _set_cost(name, value):
    def fn(m):
        setattr(m.problem, name, np.asarray(value, dtype=float))
    return fn


def _bomb(m, rows=20000, verts=20000):
    """One region of 20000 rows and 20000 vertices: an ~800 kB file whose naive vertex check costs
    rows x vertices x n = 8e8 multiply-adds and a 3.2 GB temporary."""
    ang = np.linspace(0, 2 * np.pi, rows, endpoint=False)
    A = np.column_stack([np.cos(ang), np.sin(ang)])
    V = 1e-3 * np.column_stack([np.cos(ang[:verts]), np.sin(ang[:verts])])
    s0 = m.sequences[0]
    m.sequences = [StoredSequence(s0.z, Polytope(A, np.full(rows, 1e-3)), V)]


def _empty_domain(m):
    md = m.problem.system.modes[1]
    dim = md.domain.A.shape[1]
    e = np.zeros((2, dim))
    e[0, 0], e[1, 0] = 1.0, -1.0
    md.domain = Polytope(e, np.array([-1.0, -1.0]))     # x1 <= -1 and x1 >= 1


def _empty_xg(m):
    n = m.problem.n
    e = np.zeros((2, n))
    e[0, 0], e[1, 0] = 1.0, -1.0
    m.problem.terminal_set = Polytope(e, np.array([-1.0, -1.0]))


def _big_a(m):
    m.problem.system.modes[0].A = m.problem.system.modes[0].A.copy()
    m.problem.system.modes[0].A[0, 0] = 1e308


def _meta(base_meta: dict, **changes) -> str:
    import json

    d = dict(base_meta)
    d.update(changes)
    return json.dumps(d, sort_keys=True)


def _nested(depth: int, inner: str = "1") -> str:
    return '{"system": "pendulum", "deep": ' + "[" * depth + inner + "]" * depth + "}"


def _vertex_form(m, keep_halfspaces=0):
    """Every entry after the first ``keep_halfspaces`` in vertex form (format version 2)."""
    m.sequences = [sq if k < keep_halfspaces else StoredSequence(sq.z, None, sq.vertices)
                   for k, sq in enumerate(m.sequences)]


def _set_last_vertex(value):
    def fn(m):
        _vertex_form(m)
        V = m.sequences[-1].vertices.copy()
        V[-1, -1] = value
        m.sequences[-1] = StoredSequence(m.sequences[-1].z, None, V)
    return fn


def _last_region_offset(data: bytes, base: ModeSequenceMap) -> int:
    """Byte offset of the last sequence's region (a vertex-form region: 8 header bytes, then the
    vertex matrix up to the checksum)."""
    V = base.sequences[-1].vertices
    return len(data) - 4 - (8 + 8 * V.size) - 8


def _v2_edit(v2: bytes, base_v: ModeSequenceMap, region_cols=None, vertex_cols=None,
             no_vertices=False) -> bytes:
    """The version-2 file ``v2`` with its last region's header or vertex matrix changed."""
    at = _last_region_offset(v2, base_v)
    body = bytearray(v2[:-4])
    if region_cols is not None:
        struct.pack_into("<I", body, at + 4, region_cols)
    if vertex_cols is not None:
        struct.pack_into("<I", body, at + 12, vertex_cols)
    if no_vertices:  # 0 x n vertex matrix, the vertex data removed
        body = body[:at + 8] + struct.pack("<II", 0, base_v.problem.n)
    return fix_size_and_crc(bytes(body) + b"\0\0\0\0")


def cases(base_data: bytes | None = None):
    data = PENDULUM_MAP.read_bytes() if base_data is None else base_data
    base = from_bytes(data)
    md = base.metadata
    n = base.problem.n
    Q, R, P = base.problem.Q, base.problem.R, base.problem.P
    base_v = copy.deepcopy(base)
    _vertex_form(base_v)
    v2 = to_bytes(base_v)
    last = len(base.sequences) - 1
    out = [
        ("pendulum", data, None),
        # memory and time bomb
        ("bomb_20000x20000", _edit(base, _bomb), "check budget"),
        ("region_2000x2000", _edit(base, lambda m: _bomb(m, 2000, 2000)), None),
        # metadata schema (TypeError/KeyError/RecursionError in inspect before)
        ("sample_box_5", with_metadata(data, _meta(md, sample_box=5)), '"sample_box" is not an object'),
        ("sample_box_x", with_metadata(data, _meta(md, sample_box="x")), '"sample_box" is not an object'),
        ("sample_box_no_upper", with_metadata(data, _meta(md, sample_box={"lower": [0.0] * n})),
         '"sample_box" needs "upper"'),
        ("sample_box_wrong_length", with_metadata(data, _meta(md, sample_box={"lower": [0], "upper": [1]})),
         '"sample_box" needs "lower"'),
        ("sample_box_strings", with_metadata(data, _meta(md, sample_box={"lower": ["a"] * n, "upper": [1] * n})),
         "non-number"),
        ("sample_box_reversed", with_metadata(data, _meta(md, sample_box={"lower": [1] * n, "upper": [0] * n})),
         "lower > upper"),
        ("sample_box_null", with_metadata(data, _meta(md, sample_box=None)), None),
        ("nested_5000", with_metadata(data, _nested(5000)), "nested deeper than 64"),
        ("nested_250", with_metadata(data, _nested(250)), "nested deeper than 64"),
        ("nested_63", with_metadata(data, _nested(63)), None),
        ("nested_64", with_metadata(data, _nested(64)), "nested deeper than 64"),
        ("integer_100000_digits", with_metadata(data, '{"x": ' + "9" * 100000 + "}"), "number of 100000 characters"),
        ("integer_64_digits", with_metadata(data, '{"x": ' + "9" * 64 + "}"), None),
        ("float_overflow", with_metadata(data, '{"x": 1e400}'), "out of range"),
        ("nan_literal", with_metadata(data, '{"x": NaN}'), "not JSON"),
        ("infinity_literal", with_metadata(data, '{"x": -Infinity}'), "not JSON"),
        ("lone_surrogate", with_metadata(data, '{"x": "\\ud800"}'), "not JSON"),
        ("brackets_in_strings", with_metadata(data, '{"x": "' + "[" * 500 + '"}'), None),
        ("metadata_array", with_metadata(data, "[1, 2]"), "not a JSON object"),
        ("metadata_truncated_json", with_metadata(data, '{"x": [1, 2'), "not JSON"),
        ("system_not_string", with_metadata(data, '{"system": 5}'), '"system" is not a string'),
        # the coordinates' names (issue 25): n / m strings of 1 to 64 characters (code points)
        ("names_ok", with_metadata(data, _meta(md, state_names=["q [rad]", "qdot [rad/s]"],
                                               input_names=["tau [N m]"])), None),
        ("names_null", with_metadata(data, _meta(md, state_names=None, input_names=None)), None),
        ("names_unicode_64", with_metadata(data, _meta(md, state_names=["\u00e9" * 64, "\u2202x"])), None),
        ("state_names_short", with_metadata(data, _meta(md, state_names=["q"])),
         '"state_names" is not a list of 2 strings'),
        ("state_names_numbers", with_metadata(data, _meta(md, state_names=[1, 2])),
         '"state_names" is not a list of 2 strings'),
        ("state_names_string", with_metadata(data, _meta(md, state_names="q, qdot")),
         '"state_names" is not a list of 2 strings'),
        ("state_names_empty_entry", with_metadata(data, _meta(md, state_names=["", "v"])),
         '"state_names" entry 1 has 0 characters (1 to 64)'),
        ("input_names_65", with_metadata(data, _meta(md, input_names=["\u00e9" * 65])),
         '"input_names" entry 1 has 65 characters (1 to 64)'),
        ("input_names_two", with_metadata(data, _meta(md, input_names=["a", "b"])),
         '"input_names" is not a list of 1 strings'),
        # sampling period: one documented key, a sane range
        ("period_nested_h", with_metadata(data, _meta(md, stats={"h": 1e-6})), None),
        ("period_1e9", with_metadata(data, _meta(md, sampling_period_s=1e9)), '"sampling_period_s" = 1e+09'),
        ("period_1e300", with_metadata(data, _meta(md, sampling_period_s=1e300)), "outside [1e-06, 10]"),
        ("period_zero", with_metadata(data, _meta(md, sampling_period_s=0)), "outside [1e-06, 10]"),
        ("period_string", with_metadata(data, _meta(md, sampling_period_s="0.01")), "not a number"),
        ("period_bool", with_metadata(data, _meta(md, sampling_period_s=True)), "not a number"),
        ("period_absent", with_metadata(data, _meta({k: v for k, v in md.items() if k != "sampling_period_s"})), None),
        # what the guarantees rest on
        ("R_negative", _edit(base, _set_cost("R", -R)), "R is not positive definite"),
        ("R_zero", _edit(base, _set_cost("R", 0 * R)), "R is not positive definite"),
        ("Q_negative", _edit(base, _set_cost("Q", -np.eye(n))), "Q is not positive semidefinite"),
        ("P_negated", _edit(base, _set_cost("P", -P)), "P is not positive semidefinite"),
        ("Q_asymmetric", _edit(base, _set_cost("Q", Q + np.triu(np.ones((n, n)), 1))), "Q is not symmetric"),
        ("Q_zero", _edit(base, _set_cost("Q", 0 * Q)), None),
        ("P_1e300", _edit(base, _set_cost("P", 1e300 * np.eye(n))), "exceeds the bound 1e12"),
        ("A1_1e308", _edit(base, _big_a), "exceeds the bound 1e12"),
        ("empty_terminal_set", _edit(base, _empty_xg), "terminal set is empty"),
        ("empty_domain", _edit(base, _empty_domain), "mode 2 domain is empty"),
        ("flags_1", patch_u32(data, 12, 1), "byte 12: flags = 1"),
        ("reserved_7", patch_u32(data, 44, 7), "byte 44: reserved = 7"),
        ("under_52_bytes", data[:40], "byte 0"),
        ("header_only", with_crc(data[:48]), "byte 16"),
        # format version 2: vertex-form regions (0 rows: the region is conv(vertices))
        ("v2_vertex_form", v2, None),
        ("v2_mixed_forms", _edit(base, lambda m: _vertex_form(m, keep_halfspaces=len(m.sequences) // 2)), None),
        ("v2_halfspaces_only", patch_u32(data, 8, 2), None),
        ("v2_no_vertices", _v2_edit(v2, base_v, no_vertices=True), "region has no vertices"),
        ("v1_zero_rows", patch_u32(v2, 8, 1), "sequence 0 region is empty (no inequalities)"),
        ("v2_nan_vertex", _edit(base, _set_last_vertex(np.nan)), f"non-finite number in sequence {last} vertices"),
        ("v2_huge_vertex", _edit(base, _set_last_vertex(1e300)), "exceeds the bound 1e12"),
        ("v2_region_columns", _v2_edit(v2, base_v, region_cols=n + 1),
         f"sequence {last} region is a polytope in R^{n + 1}, expected R^{n}"),
        ("v2_region_columns_zero", _v2_edit(v2, base_v, region_cols=0),
         f"sequence {last} region is a polytope in R^0, expected R^{n}"),
        ("v2_vertex_columns", _v2_edit(v2, base_v, vertex_cols=n - 1 if n > 1 else 2),
         f"sequence {last} vertices is"),
        ("v3", patch_u32(v2, 8, 3), "format version 3"),
    ]
    return out
