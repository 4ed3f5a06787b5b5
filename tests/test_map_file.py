"""Map file (docs/map-format.md): exact round trip, and every kind of corrupt file refused with a
message that names the byte offset."""
import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from modemap.map_file import (HEADER, MapFileError, ModeSequenceMap, StoredSequence, from_bytes,
                              read_map, to_bytes, write_map)
from modemap.polytope import Polytope

ROOT = Path(__file__).resolve().parents[1]
PENDULUM_MAP = ROOT / "maps" / "pendulum.modemap"


@pytest.fixture(scope="module")
def data():
    return PENDULUM_MAP.read_bytes()


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def _patch(data: bytes, offset: int, new: bytes) -> bytes:
    """Replace bytes at offset and recompute the checksum (so only the patched field is wrong)."""
    body = data[:-4]
    body = body[:offset] + new + body[offset + len(new):]
    return _with_crc(body)


def _first_mode_offsets(data):
    (meta_len,) = struct.unpack_from("<I", data, HEADER.size)
    name_at = HEADER.size + 4 + meta_len
    (name_len,) = struct.unpack_from("<I", data, name_at)
    a_dims = name_at + 4 + name_len
    return a_dims, a_dims + 8   # A's dimensions, A's first entry


def test_committed_pendulum_map_reads(data):
    mmap = from_bytes(data)
    assert mmap.problem.n == 2 and mmap.problem.m == 1 and mmap.problem.N == 10
    assert len(mmap.sequences) == 17
    assert mmap.metadata["system"] == "pendulum" and mmap.metadata["seed"] == 0
    assert mmap.metadata["samples"] == 50000


def test_round_trip_is_exact(data, tmp_path):
    mmap = from_bytes(data)
    assert to_bytes(mmap) == data
    out = tmp_path / "copy.modemap"
    assert write_map(mmap, out) == len(data)
    again = read_map(out)
    assert out.read_bytes() == data
    for a, b in zip(mmap.sequences, again.sequences):
        assert a.z == b.z
        assert np.array_equal(a.region.A, b.region.A) and np.array_equal(a.region.b, b.region.b)
        assert np.array_equal(a.vertices, b.vertices)
    for a, b in zip(mmap.problem.system.modes, again.problem.system.modes):
        assert np.array_equal(a.A, b.A) and np.array_equal(a.domain.A, b.domain.A)
    assert np.array_equal(mmap.problem.P, again.problem.P)
    assert np.array_equal(mmap.problem.terminal_set.A, again.problem.terminal_set.A)
    assert again.metadata == mmap.metadata
    assert not list(tmp_path.glob(".*.tmp"))    # the temporary file was renamed


def _refused(data, *fragments):
    with pytest.raises(MapFileError) as e:
        from_bytes(data)
    msg = str(e.value)
    for frag in fragments:
        assert frag in msg, msg
    return msg


def test_truncated(data):
    _refused(data[:-10], "truncated", "byte 16", f"says {len(data)} bytes")
    _refused(data[:30], "truncated", "30 bytes")


def test_wrong_magic(data):
    _refused(b"MODEMAQ\x00" + data[8:], "byte 0", "wrong magic")


def test_wrong_version(data):
    _refused(data[:8] + struct.pack("<I", 3) + data[12:], "byte 8", "format version 3")


def test_checksum(data):
    k = len(data) // 2
    bad = data[:k] + bytes([data[k] ^ 0x01]) + data[k + 1:]
    _refused(bad, f"byte {len(data) - 4}", "checksum mismatch")


def test_inconsistent_dimensions(data):
    a_dims, _ = _first_mode_offsets(data)
    _refused(_patch(data, a_dims, struct.pack("<II", 3, 2)), f"byte {a_dims}", "mode 1 A is 3x2",
             "expected 2x2")
    # the header's n disagrees with the metadata's sample_box (checked first) and every matrix
    _refused(_patch(data, 24, struct.pack("<I", 3)), "byte 52", '"sample_box" needs "lower": a list of 3')


def test_nan(data):
    _, a_first = _first_mode_offsets(data)
    _refused(_patch(data, a_first, struct.pack("<d", float("nan"))), f"byte {a_first}",
             "non-finite number in mode 1 A")


def test_empty_polytope_and_inconsistent_region(data):
    mmap = from_bytes(data)
    s0 = mmap.sequences[0]
    empty = Polytope(np.zeros((0, 2)), np.zeros(0))
    bad = ModeSequenceMap(mmap.problem, [StoredSequence(s0.z, empty, s0.vertices)], mmap.metadata)
    _refused(to_bytes(bad), "sequence 0 region is empty (no inequalities)", "byte ")
    shifted = s0.vertices + 10.0
    bad = ModeSequenceMap(mmap.problem, [StoredSequence(s0.z, s0.region, shifted)], mmap.metadata)
    _refused(to_bytes(bad), "sequence 0 region is empty or inconsistent", "byte ")


def test_trailing_bytes(data):
    _refused(data + b"\x00\x00", "trailing bytes", "byte 16")
    # bytes before the checksum that the header's size accounts for
    body = bytearray(data[:-4]) + b"\x00" * 8
    struct.pack_into("<Q", body, 16, len(body) + 4)
    _refused(_with_crc(bytes(body)), "8 unexpected bytes before the checksum", f"byte {len(data) - 4}")


def test_bad_mode_index_and_metadata(data):
    mmap = from_bytes(data)
    s0 = mmap.sequences[0]
    bad = ModeSequenceMap(mmap.problem, [StoredSequence((5,) * 10, s0.region, s0.vertices)],
                          mmap.metadata)
    _refused(to_bytes(bad), "sequence 0 uses mode index 5", "byte ")
    body = bytearray(data[:-4])
    (meta_len,) = struct.unpack_from("<I", body, HEADER.size)
    body[HEADER.size + 4] = ord("[")          # the metadata is no longer a JSON object
    _refused(_with_crc(bytes(body)), f"byte {HEADER.size + 4}", "metadata is not")


def test_read_map_names_the_file(tmp_path):
    with pytest.raises(MapFileError, match="does not exist"):
        read_map(tmp_path / "missing.modemap")
    p = tmp_path / "junk.modemap"
    p.write_bytes(b"x" * 100)
    with pytest.raises(MapFileError, match=r"junk.modemap: .*byte 0: wrong magic"):
        read_map(p)


def test_cli_refuses_corrupt_file_without_traceback(tmp_path, capsys, data):
    from modemap.cli import main

    p = tmp_path / "bad.modemap"
    p.write_bytes(data[:-1])
    assert main(["inspect", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("modemap: error: ") and "truncated" in err and "Traceback" not in err


def test_cli_inspect_json(capsys):
    from modemap.cli import main

    assert main(["inspect", str(PENDULUM_MAP), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["sequences"] == 17 and obj["n"] == 2 and obj["horizon"] == 10
    assert obj["facets"]["max"] >= obj["facets"]["min"] >= 3
    assert len(obj["checksum"]) == 8


def test_cli_query_states_and_csv(tmp_path, capsys):
    from modemap.cli import main

    assert main(["query", str(PENDULUM_MAP), "--x0", "0.095,0.1", "--json"]) == 0
    one = json.loads(capsys.readouterr().out)
    assert [c["mode_sequence"] for c in one["candidates"]][0] == [1] * 10
    assert len(one["candidates"]) == 4
    csv = tmp_path / "states.csv"
    csv.write_text("0.095,0.1\n# comment\n0.12,1.0\n0,0\n")
    assert main(["query", str(PENDULUM_MAP), "--x0-file", str(csv), "--json"]) == 0
    many = json.loads(capsys.readouterr().out)
    assert [len(r["candidates"]) for r in many] == [4, 0, 1]
    assert many[1]["x0"] == [0.12, 1.0]
    csv.write_text("0.1,0.2,0.3\n")
    assert main(["query", str(PENDULUM_MAP), "--x0-file", str(csv)]) == 2
    assert "line 1" in capsys.readouterr().err
    assert main(["query", str(PENDULUM_MAP)]) == 2
    assert "exactly one of --x0 and --x0-file" in capsys.readouterr().err


def test_committed_map_vertices_are_feasible_for_their_sequences(data):
    """Each stored region is conv(vertices) and must lie in X_f^z: at every vertex v the condensed
    QP (4) of z has a feasible input sequence (an LP: the least uniform slack t with
    G u <= w + E v + t is <= 1e-7), and at the vertices' mean the QP is solved."""
    from modemap.condensing import condense
    from modemap.polytope import solve_lp
    from modemap.qp import solve_condensed

    mmap = from_bytes(data)
    prob = mmap.problem
    checked = 0
    for k, s in enumerate(mmap.sequences):
        qp = condense(prob, s.z)
        nu = qp.G.shape[1]
        A = np.hstack([qp.G, -np.ones((qp.G.shape[0], 1))])
        c = np.zeros(nu + 1)
        c[-1] = 1.0
        for v in s.vertices:
            status, sol, t = solve_lp(c, A, qp.rhs(v), bounds=[(None, None)] * nu + [(-1.0, None)])
            assert status == "optimal" and t <= 1e-7, (k, s.z, v, status, t)
            checked += 1
        assert solve_condensed(qp, s.vertices.mean(axis=0)).solved, (k, s.z)
    assert checked >= len(mmap.sequences) * 3
