"""docs/versioning.md: old maps and logs keep loading, newer ones are refused naming the version,
and no released LCM type is changed in place (the fingerprint table)."""
import json
import re
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

from modemap import lcm_loop, map_file

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
V1 = DATA / "pendulum_reference_halfspaces.modemap"
V2 = DATA / "pendulum_reference_vertices.modemap"
DOC = ROOT / "docs" / "versioning.md"


def _with_version(data: bytes, version: int) -> bytes:
    """The file with another version and a valid checksum (only the version is wrong)."""
    body = bytearray(data[:-4])
    struct.pack_into("<I", body, 8, version)
    return bytes(body) + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def _core():
    return pytest.importorskip("modemap.core", reason="the C++ extension modemap.core is not built")


# map format -----------------------------------------------------------------------------------
@pytest.mark.parametrize("version", [3, 99, 0xFFFFFFFF])
def test_newer_map_refused_by_both_readers_naming_the_version(version, tmp_path):
    core = _core()
    data = _with_version(V2.read_bytes(), version)
    want = (f"map file invalid at byte 8: map format version {version} is newer than this "
            f"modemap reads (1..{map_file.FORMAT_VERSION}); upgrade modemap")
    with pytest.raises(map_file.MapFileError) as py:
        map_file.from_bytes(data)
    with pytest.raises(core.MapFileError) as cpp:
        core.parse_map(data)
    assert str(py.value) == want and str(cpp.value) == want
    path = tmp_path / "newer.modemap"
    path.write_bytes(data)
    with pytest.raises(core.MapFileError, match=f"version {version} is newer"):
        core.load_map(str(path))
    r = subprocess.run([sys.executable, "-m", "modemap.cli", "inspect", str(path)],
                       capture_output=True, text=True)
    assert r.returncode != 0 and f"map format version {version} is newer" in r.stderr


def test_version_zero_refused_by_both_readers():
    core = _core()
    data = _with_version(V1.read_bytes(), 0)
    with pytest.raises(map_file.MapFileError) as py:
        map_file.from_bytes(data)
    with pytest.raises(core.MapFileError) as cpp:
        core.parse_map(data)
    assert str(py.value) == str(cpp.value)
    assert "map format version 0 does not exist" in str(py.value)


@pytest.mark.parametrize("path,version", [(V1, 1), (V2, 2)], ids=["v1", "v2"])
def test_old_reference_maps_load_in_both_readers(path, version):
    core = _core()
    data = path.read_bytes()
    assert map_file.file_version(data) == version
    mmap = map_file.read_map(path)
    assert mmap.vertex_form == (version == 2)
    cmap = core.load_map(str(path))
    assert len(cmap.sequences) == len(mmap.sequences) > 0
    # the writer writes the lowest version that holds the map: the old bytes, unchanged
    assert map_file.lowest_version(mmap) == version
    assert map_file.to_bytes(mmap) == data


def test_writer_refuses_a_version_that_cannot_hold_the_map():
    mmap = map_file.read_map(V2)
    with pytest.raises(ValueError, match="version 1 cannot hold this map"):
        map_file.to_bytes(mmap, version=1)
    with pytest.raises(ValueError, match="version 3 is newer"):
        map_file.to_bytes(mmap, version=3)
    # a halfspace map may be written as version 2 on request, and reads back the same
    v1 = map_file.read_map(V1)
    assert map_file.file_version(map_file.to_bytes(v1, version=2)) == 2
    again = map_file.from_bytes(map_file.to_bytes(v1, version=2))
    assert map_file.to_bytes(again) == V1.read_bytes()


def test_convert_map_between_versions(tmp_path):
    tool = [sys.executable, str(ROOT / "tools" / "convert_map.py")]
    one, two = tmp_path / "one.modemap", tmp_path / "two.modemap"
    r = subprocess.run(tool + ["--to-version", "1", str(V2), str(one)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "version 2" in r.stdout and "version 1" in r.stdout
    assert map_file.file_version(one.read_bytes()) == 1
    back = map_file.read_map(one)
    assert not back.vertex_form
    # the same regions: every stored vertex inside its new halfspaces, and back to version 2 equal
    src = map_file.read_map(V2)
    for a, b in zip(src.sequences, back.sequences):
        assert a.z == b.z and b.region.contains(a.vertices.mean(axis=0))
    r = subprocess.run(tool + [str(one), str(two)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert two.read_bytes() == V2.read_bytes()


def test_inspect_prints_the_format_version():
    for path, version in ((V1, 1), (V2, 2)):
        r = subprocess.run([sys.executable, "-m", "modemap.cli", "inspect", str(path)],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert f"map format version {version}" in r.stdout.splitlines()[0]
        r = subprocess.run([sys.executable, "-m", "modemap.cli", "inspect", "--json", str(path)],
                           capture_output=True, text=True)
        assert json.loads(r.stdout)["format_version"] == version


def test_docs_table_lists_the_map_versions():
    rows = re.findall(r"^\| (\d+) \|", DOC.read_text(), re.M)
    assert [int(v) for v in rows] == list(map_file.VERSIONS)


# LCM types ------------------------------------------------------------------------------------
def _doc_fingerprints():
    rows = re.findall(r"^\| `(MODEMAP_\w+)` \| `(\w+)` \| (\d+) \| `0x([0-9a-f]{16})` \|",
                      DOC.read_text(), re.M)
    return {(ch, name, int(v), int(fp, 16)) for ch, name, v, fp in rows}


def test_fingerprints_match_the_table():
    """A .lcm file changed in place changes its fingerprint: this fails until the change is a new
    type with its own row (docs/versioning.md)."""
    try:
        t = lcm_loop.lcm_types()
    except lcm_loop.LcmUnavailable as e:
        pytest.skip(f"LCM bindings unavailable: {e}")
    table = {(ch, name, v, fp) for ch, versions in lcm_loop.MESSAGE_VERSIONS.items()
             for name, v, fp in versions}
    assert table == _doc_fingerprints(), "MESSAGE_VERSIONS and docs/versioning.md differ"
    for ch, name, v, fp in table:
        got = int.from_bytes(getattr(t, name)._get_packed_fingerprint(), "big")
        assert got == fp, (f"{name} (version {v} on {ch}) has fingerprint 0x{got:016x}, the table "
                           f"says 0x{fp:016x}: a released type was changed in place; make the "
                           f"change a new type (docs/versioning.md)")
    lcm_files = {p.stem for p in (ROOT / "lcm_types").glob("*.lcm")}
    assert lcm_files == {name for _, name, _, _ in table} == set(lcm_loop.TYPE_NAMES)


def _forged_log(tmp_path):
    """A log: a genuine state, a forged unknown-fingerprint state_t, a 3-byte message, a genuine
    command, the forged one again, and a message on a channel that is not modemap's."""
    lcm = pytest.importorskip("lcm")
    try:
        t = lcm_loop.lcm_types()
    except lcm_loop.LcmUnavailable as e:
        pytest.skip(f"LCM bindings unavailable: {e}")
    good = lcm_loop.encode_state([0.1, 0.2], seq=0, utime=1)
    forged = bytes.fromhex("0123456789abcdef") + good[8:]
    c = t.command_t()
    c.seq, c.state_seq, c.m, c.u, c.source = 0, 0, 1, [0.5], 0
    path = tmp_path / "forged.lcmlog"
    log = lcm.EventLog(str(path), "w", overwrite=True)
    for i, (ch, data) in enumerate([("MODEMAP_STATE", good), ("MODEMAP_STATE", forged),
                                    ("MODEMAP_STATE", b"abc"), ("MODEMAP_COMMAND", c.encode()),
                                    ("MODEMAP_STATE", forged), ("OTHER", b"xyz")]):
        log.write_event(1000 * i, ch, data)
    log.close()
    return path


def test_log_with_an_unknown_fingerprint_is_reported_not_a_crash(tmp_path):
    log = lcm_loop.read_log(_forged_log(tmp_path))
    assert len(log.states) == 1 and len(log.commands) == 1
    assert log.undecodable == {"MODEMAP_STATE": 3}
    assert log.unknown_versions == {("MODEMAP_STATE", 0x0123456789abcdef): 2,
                                    ("MODEMAP_STATE", None): 1}
    assert log.reports[0] == ("message on MODEMAP_STATE is not a modemap state_t of any known "
                              "version (fingerprint 0x0123456789abcdef)")
    assert "shorter than a fingerprint" in log.reports[1]
    s = lcm_loop.summarize(log)
    assert s["unknown_versions_in_log"][0].endswith("x 2")


def test_message_version_recognises_every_known_version():
    for ch, versions in lcm_loop.MESSAGE_VERSIONS.items():
        for name, v, fp in versions:
            assert lcm_loop.message_version(ch, fp.to_bytes(8, "big") + b"\0") == (name, v)
        assert lcm_loop.message_version(ch, b"\xff" * 16) is None
