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
        map_file.from_bytes(data)
        py = None
    except map_file.MapFileError as e:
        py = str(e)
    try:
        core.parse_map(data)
        cpp = None
    except core.MapFileError as e:
        cpp = str(e)
    if (py is None) != (cpp is None):
        raise AssertionError(f"readers disagree: Python {py!r}, C++ {cpp!r}")


if __name__ == "__main__":
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()
