"""atheris target: the Python map reader (modemap.map_file.from_bytes) and, on the same bytes, the
C++ reader through modemap.core.parse_map. Any input must load in both or be refused by both with
MapFileError; any other exception, a disagreement, a hang or a memory blow-up is a bug. The size
field and checksum are repaired first so that the fuzzer reaches the parsers. Run by tools/fuzz.py."""
import struct
import sys
import zlib

import atheris

# Only modemap's reader is instrumented, function by function: atheris.instrument_imports cannot
# instrument what the editable install's redirecting loader imports (it warns, and the fuzzer ran
# blind: no coverage feedback), and instrumenting numpy and scipy with it costs a minute at start.
import inspect  # noqa: E402

from modemap import map_file  # noqa: E402


def _instrument_module(mod):
    count = 0
    for obj in list(vars(mod).values()):
        if inspect.isfunction(obj) and obj.__module__ == mod.__name__:
            atheris.instrument_func(obj)
            count += 1
        elif inspect.isclass(obj) and obj.__module__ == mod.__name__:
            for attr in vars(obj).values():
                fn = getattr(attr, "__func__", attr)
                if inspect.isfunction(fn):
                    atheris.instrument_func(fn)
                    count += 1
    return count


INSTRUMENTED = _instrument_module(map_file)

from modemap import core


def _repair(data: bytes) -> bytes:
    if len(data) < 52:
        return data
    body = bytearray(data[:-4])
    struct.pack_into("<Q", body, 16, len(body) + 4)
    return bytes(body) + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def test_one_input(data: bytes):
    data = _repair(data)
    try:
        pmap = map_file.from_bytes(data)
        py = None
    except map_file.MapFileError as e:
        py = str(e)
    try:
        cmap = core.parse_map(data)
        cpp = None
    except core.MapFileError as e:
        cpp = str(e)
    if (py is None) != (cpp is None):
        raise AssertionError(f"readers disagree: Python {py!r}, C++ {cpp!r}")
    if py is None:
        # format version 2: the vertex-form entries (0 rows, conv(vertices)) are the same in both
        forms = [s.region is None for s in pmap.sequences]
        if forms != [bool(cmap.vertex_form(k)) for k in range(len(forms))]:
            raise AssertionError("readers disagree on which regions are in vertex form")
        if any(forms):
            _reached("vertex-form map loaded by both readers")
    elif data[8:12] == b"\x02\x00\x00\x00" and " sequence " in py:
        _reached("version-2 map refused in a sequence by both readers")


_COUNTS = {}


def _reached(what):
    """Counts a branch of interest; printed at 1, 2, 4, ... (tools/fuzz.py reads the last)."""
    n = _COUNTS[what] = _COUNTS.get(what, 0) + 1
    if n & (n - 1) == 0:
        print(f"[reached] {what}: {n}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()
