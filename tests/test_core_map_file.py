"""The C++ map loader (through modemap.core) against the Python writer and reader: the same
files load to the same data, and corrupted copies are refused by both, at the same byte."""
import re
import struct
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import core_maps  # noqa: E402

core = pytest.importorskip("modemap.core")
from modemap.map_file import MapFileError, from_bytes, read_map  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", params=core_maps.pendulum_maps(), ids=lambda p: p.name)
def map_path(request):
    return request.param


def test_loads_the_same_data(map_path):
    py = read_map(map_path)
    cpp = core.load_map(str(map_path))
    assert (cpp.n, cpp.m, cpp.horizon, cpp.n_modes) == (py.problem.n, py.problem.m, py.problem.N, 2)
    assert cpp.sequences == [s.z for s in py.sequences]
    for name in "QRPK":
        np.testing.assert_array_equal(getattr(cpp, name), getattr(py.problem, name))
    A, b = cpp.terminal_set
    np.testing.assert_array_equal(A, py.problem.terminal_set.A)
    for k in (0, len(py.sequences) - 1):
        A, b, V = cpp.region(k)
        np.testing.assert_array_equal(A, py.sequences[k].region.A)
        np.testing.assert_array_equal(b, py.sequences[k].region.b)
        np.testing.assert_array_equal(V, py.sequences[k].vertices)
    data = Path(map_path).read_bytes()
    assert core.crc32(data[:-4]) == zlib.crc32(data[:-4])


def _offset(msg):
    m = re.search(r"at byte (\d+)", msg)
    return int(m.group(1)) if m else None


def _verdicts(data):
    try:
        from_bytes(data)
        py = None
    except MapFileError as e:
        py = str(e)
    try:
        core.parse_map(data)
        cpp = None
    except core.MapFileError as e:
        cpp = str(e)
    return py, cpp


def _fix_crc(b: bytearray):
    b[-4:] = struct.pack("<I", zlib.crc32(bytes(b[:-4])) & 0xFFFFFFFF)


def test_corrupted_copies_refused_alike():
    data = core_maps.cached_test_maps()["pendulum"].read_bytes()
    rng = np.random.default_rng(7)
    cases = []
    # one seeded bit flip at a third of the offsets, spread over every section of the file (the
    # fuzz target tools/fuzz.py python runs the same differential on mutated inputs at length)
    offsets = np.sort(rng.choice(np.arange(len(data) - 4), size=(len(data) - 4) // 9, replace=False))
    for off in (int(o) for o in offsets):
        b = bytearray(data)
        b[off] ^= 1 << int(rng.integers(8))
        if off >= 24:
            _fix_crc(b)
        cases.append((f"flip@{off}", bytes(b)))
    for cut in range(0, len(data), 97):
        cases.append((f"cut@{cut}", data[:cut]))
    cases.append(("trailing", data + b"\0"))
    refused = 0
    for name, b in cases:
        py, cpp = _verdicts(b)
        assert (py is None) == (cpp is None), f"{name}: python {py!r} vs C++ {cpp!r}"
        if py is not None:
            refused += 1
            assert _offset(py) == _offset(cpp), f"{name}: python {py!r} vs C++ {cpp!r}"
    assert refused > len(cases) // 4


def test_error_carries_reason_and_offset():
    data = bytearray(core_maps.cached_test_maps()["pendulum"].read_bytes())
    data[8] = 9
    with pytest.raises(core.MapFileError) as e:
        core.parse_map(bytes(data))
    assert e.value.offset == 8 and e.value.reason == "unsupported format version"
    assert isinstance(e.value, ValueError)
    with pytest.raises(ValueError, match="cannot be opened"):
        core.load_map("/nonexistent.modemap")


@pytest.mark.parametrize("path", core_maps.pendulum_maps() + core_maps.pendulum_vertex_maps()
                         + [ROOT / "maps" / "humanoid.modemap"], ids=lambda p: p.name)
def test_every_region_loads_the_same_vertices(path):
    """Every region's vertices (and rows), as modemap.core reads them, equal read_map's: the Python
    mirror of the C++ reader's own tests (a vertex dropped by either reader fails here)."""
    py = read_map(path)
    cpp = core.load_map(str(path))
    assert len(cpp.sequences) == len(py.sequences)
    total = 0
    for k, s in enumerate(py.sequences):
        A, b, V = cpp.region(k)
        assert V.shape == s.vertices.shape, k
        np.testing.assert_array_equal(V, s.vertices, err_msg=f"region {k}")
        if s.region is not None:
            np.testing.assert_array_equal(A, s.region.A, err_msg=f"region {k}")
            np.testing.assert_array_equal(b, s.region.b, err_msg=f"region {k}")
        total += len(s.vertices)
    assert total >= len(py.sequences) * 3
