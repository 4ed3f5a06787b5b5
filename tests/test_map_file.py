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


# format version 2: vertex-form regions -------------------------------------------------------
def test_writer_keeps_version_1_without_vertex_form(data):
    mmap = from_bytes(data)
    assert struct.unpack_from("<I", data, 8)[0] == 1 and not mmap.vertex_form
    assert to_bytes(mmap)[8:12] == struct.pack("<I", 1)


def test_vertex_form_round_trip(data, tmp_path):
    from modemap.map_file import with_vertex_form

    mmap = from_bytes(data)
    for vm in (with_vertex_form(mmap),
               ModeSequenceMap(mmap.problem, [s if k % 2 else StoredSequence(s.z, None, s.vertices)
                                              for k, s in enumerate(mmap.sequences)], mmap.metadata)):
        out = tmp_path / "v.modemap"
        size = write_map(vm, out)
        raw = out.read_bytes()
        assert struct.unpack_from("<I", raw, 8)[0] == 2 and size == len(raw)
        again = read_map(out)
        assert to_bytes(again) == raw
        assert len(again.sequences) == len(vm.sequences) == 17
        for a, b in zip(vm.sequences, again.sequences):
            assert a.z == b.z and (a.region is None) == (b.region is None)
            assert np.array_equal(a.vertices, b.vertices)
            if a.region is not None:
                assert np.array_equal(a.region.A, b.region.A) and np.array_equal(a.region.b, b.region.b)
            assert b.n_facets == (0 if b.region is None else b.region.n_facets)
        assert again.metadata == mmap.metadata
    # every region in vertex form: only the vertices remain (8 bytes per sequence for the 0 x n
    # region header in place of the rows)
    facet_bytes = sum(8 * s.region.A.size + 8 * s.region.b.size for s in mmap.sequences)
    assert len(to_bytes(with_vertex_form(mmap))) == len(data) - facet_bytes


def test_vertex_form_needs_a_vertex(data):
    mmap = from_bytes(data)
    s0 = mmap.sequences[0]
    bad = ModeSequenceMap(mmap.problem, [StoredSequence(s0.z, None, np.zeros((0, 2)))], mmap.metadata)
    with pytest.raises(ValueError, match="vertex form without vertices"):
        to_bytes(bad)


def test_stored_sequence_contains_in_both_forms(data):
    mmap = from_bytes(data)
    rng = np.random.default_rng(1)
    agree = inside = 0
    for s in mmap.sequences:
        v = StoredSequence(s.z, None, s.vertices)
        assert v.n_facets == 0 and s.n_facets == s.region.A.shape[0] > 0
        assert v.vertex_form and not s.vertex_form
        assert all(v.contains(x) for x in s.vertices)
        c = s.vertices.mean(axis=0)
        assert v.contains(c) and s.contains(c)
        assert not v.contains(c + 10 * (s.vertices[0] - c)) and not s.contains(c + 10 * (s.vertices[0] - c))
        lo, hi = s.vertices.min(axis=0), s.vertices.max(axis=0)
        for x in rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), size=(100, 2)):
            margin = np.max((s.region.A @ x - s.region.b) / np.linalg.norm(s.region.A, axis=1))
            if abs(margin) < 1e-6:   # conv(vertices) and the rows may differ by the format's 1e-6
                continue
            assert v.contains(x) == s.contains(x) == (margin < 0)
            agree += 1
            inside += margin < 0
    assert agree > 1600 and 300 < inside < agree - 300


def test_in_hull_against_an_lp_in_8d():
    """modemap.core.in_hull (the vertex-form membership of StoredSequence.contains and
    ModeSequenceMap.candidates) against the LP {lam >= 0, sum lam = 1, V' lam = x} feasible, on
    random 8-D point sets and points at random scales around their centroid; points within a
    relative 1e-6 of the boundary (the LP's verdict flips between scales 1 -+ 1e-6) are skipped."""
    from modemap.map_file import RegionStack
    from modemap.polytope import solve_lp

    rng = np.random.default_rng(8)
    n = 8
    checked = inside = 0
    for trial in range(6):
        k = int(rng.integers(12, 60))
        V = rng.normal(size=(k, n)) * rng.uniform(0.5, 2.0, size=n)
        c = V.mean(axis=0)

        def lp_in(x):
            A_eq = np.vstack([np.ones((1, k)), V.T])
            status, _, _ = solve_lp(np.zeros(k), A_eq=A_eq, b_eq=np.r_[1.0, x], bounds=[(0, None)] * k)
            return status == "optimal"

        seqs = [StoredSequence((0,), None, V)]
        stack = RegionStack(seqs, n)
        X = c + (rng.normal(size=(60, n)) * rng.uniform(0.05, 1.5, size=(60, 1)))
        got = stack.membership(X, 1e-9)[:, 0]
        for x, g in zip(X, got):
            lo, hi = lp_in(c + (1 - 1e-6) * (x - c)), lp_in(c + (1 + 1e-6) * (x - c))
            if lo != hi:
                continue
            assert g == lo == seqs[0].contains(x), (trial, x)
            checked += 1
            inside += lo
    assert checked > 340 and 40 < inside < checked - 40, (checked, inside)


def test_cli_inspect_and_query_of_a_vertex_form_map(tmp_path, capsys):
    pytest.importorskip("modemap.core")
    from modemap.cli import main
    from modemap.map_file import with_vertex_form

    path = tmp_path / "v.modemap"
    mmap = read_map(PENDULUM_MAP)
    write_map(with_vertex_form(mmap), path)
    assert main(["inspect", str(path), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["vertex_form_regions"] == obj["sequences"] == 17
    assert obj["facets"]["max"] == obj["facets"]["min"] == 0
    assert obj["vertices"]["min"] >= 3
    assert main(["inspect", str(path)]) == 0
    text = capsys.readouterr().out
    assert "17 in vertex form" in text and text.count(": vertex form, ") == 17
    x = mmap.sequences[0].vertices.mean(axis=0)
    assert mmap.candidates(x) == from_bytes(path.read_bytes()).candidates(x) != []


def test_region_stack_covered_is_any_membership_over_both_forms():
    """RegionStack.covered (the builder's coverage test, which skips rows already covered) equals
    'some region contains the row' from membership, on the pendulum map with half of its entries
    in vertex form."""
    from modemap.map_file import RegionStack

    mmap = read_map(ROOT / "maps" / "pendulum.modemap")
    seqs = [StoredSequence(s.z, None if k % 2 else s.region, s.vertices)
            for k, s in enumerate(mmap.sequences)]
    stack = RegionStack(seqs, 2)
    X = np.random.default_rng(4).uniform(*mmap.problem.sample_box, size=(3000, 2))
    expect = stack.membership(X).any(axis=1)
    got = stack.covered(X)
    assert 300 < expect.sum() < 2900
    np.testing.assert_array_equal(got, expect)
