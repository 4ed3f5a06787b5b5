"""atheris target: the Python map reader (modemap.map_file.from_bytes) and, on the same bytes, the
C++ reader through modemap.core.parse_map. Any input must load in both or be refused by both with
MapFileError; any other exception, a disagreement, a hang or a memory blow-up is a bug. The size
field and checksum are repaired first so that the fuzzer reaches the parsers. Run by tools/fuzz.py."""
import struct
import sys
import zlib

import atheris

with atheris.instrument_imports():
    from modemap import map_file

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
