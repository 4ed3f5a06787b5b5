"""Crafted map files with valid checksums (tests/hostile_maps.py, issue 11): both readers give the
same verdict with the reason and the byte offset, in bounded time, and the toolchain turns each
refusal into one error line."""
import random
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import hostile_maps  # noqa: E402

from modemap.map_file import MapFileError, from_bytes, read_map  # noqa: E402

core = pytest.importorskip("modemap.core", reason="the C++ extension modemap.core is not built")
CASES = hostile_maps.cases()
ROOT = Path(__file__).resolve().parents[1]


def _verdict(fn, data):
    try:
        fn(data)
        return None
    except (MapFileError, core.MapFileError) as e:
        return str(e)


@pytest.mark.parametrize("name,data,fragment", CASES, ids=[c[0] for c in CASES])
def test_both_readers_give_the_same_verdict(name, data, fragment):
    t = time.perf_counter()
    py = _verdict(from_bytes, data)
    t_py = time.perf_counter() - t
    t = time.perf_counter()
    cpp = _verdict(core.parse_map, data)
    t_cpp = time.perf_counter() - t
    if fragment is None:
        assert py is None and cpp is None, (py, cpp)
    else:
        assert py is not None and fragment in py, py
        assert cpp is not None and fragment in cpp, cpp
        assert "byte " in py and "byte " in cpp
        # the same byte offset in both readers
        assert py.split("byte ")[1].split(":")[0] == cpp.split("byte ")[1].split(":")[0], (py, cpp)
    # bounded cost: the largest file here is ~1 MB; each verdict takes well under a second
    assert t_py < 2.0 and t_cpp < 2.0, (t_py, t_cpp)


def test_the_bomb_costs_memory_linear_in_its_size():
    """The 20000 x 20000 region (21.8 s and >6 GB before) is refused before any product is formed:
    the peak of allocations while reading stays below a few times the file size."""
    import tracemalloc

    data = dict((c[0], c[1]) for c in CASES)["bomb_20000x20000"]
    tracemalloc.start()
    with pytest.raises(MapFileError, match="check budget"):
        from_bytes(data)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 4 * len(data), (peak, len(data))


def test_sampling_period_is_the_documented_key_only():
    by_name = dict((c[0], c[1]) for c in CASES)
    assert core.parse_map(by_name["period_nested_h"]).sampling_period_s == 0.01
    assert from_bytes(by_name["period_nested_h"]).problem.system.sampling_period == 0.01
    assert core.parse_map(by_name["period_absent"]).sampling_period_s == 0.0


def test_differential_mutations_agree():
    """Seeded random edits of the corpus (checksum and size repaired, so the parsers see them):
    the Python and C++ readers accept or refuse each one alike."""
    rng = random.Random(11)
    seeds = [c[1] for c in CASES if 100 < len(c[1]) < 100000]
    disagreements = []
    for it in range(1500):
        d = bytearray(rng.choice(seeds)[:-4])
        for _ in range(rng.randint(1, 4)):
            kind = rng.randrange(4)
            if kind == 0 and len(d) > 52:
                d[rng.randrange(48, len(d))] = rng.randrange(256)
            elif kind == 1 and len(d) > 60:
                at = rng.randrange(48, len(d) - 4)
                struct.pack_into("<I", d, at, rng.choice([0, 1, 2, 3, 255, 2**31, 2**32 - 1]))
            elif kind == 2 and len(d) > 60:
                at = rng.randrange(48, len(d) - 8)
                struct.pack_into("<d", d, at, rng.choice([0.0, -1.0, 1e13, -1e300, 1e-320, 2.0]))
            else:
                cut = rng.randrange(48, len(d) + 1)
                d = d[:cut] + bytes(rng.randrange(256) for _ in range(rng.randint(0, 8))) + d[cut:]
        data = hostile_maps.fix_size_and_crc(bytes(d) + b"\0\0\0\0")
        py, cpp = _verdict(from_bytes, data), _verdict(core.parse_map, data)
        if (py is None) != (cpp is None):
            disagreements.append((it, py, cpp))
    assert not disagreements, disagreements[:5]


@pytest.mark.parametrize("path", ["/dev/null", "/dev/zero", "/tmp"])
def test_a_map_path_that_is_not_a_regular_file(path):
    with pytest.raises(MapFileError, match="is not a regular file"):
        read_map(path)
    with pytest.raises(core.MapFileError, match="is not a regular file"):
        core.load_map(path)


@pytest.mark.parametrize("name", ["sample_box_5", "sample_box_x", "sample_box_no_upper", "nested_5000",
                                  "integer_100000_digits", "bomb_20000x20000"])
def test_inspect_gives_one_error_line(name, tmp_path):
    data = dict((c[0], c[1]) for c in CASES)[name]
    f = tmp_path / f"{name}.modemap"
    f.write_bytes(data)
    r = subprocess.run([sys.executable, "-m", "modemap.cli", "inspect", str(f)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("modemap: error: ") and "byte " in lines[0], r.stderr
