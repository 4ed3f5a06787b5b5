"""The LCM message types as an outside client sees them: package `modemap_lcm` (not `modemap`),
fingerprints unchanged by the rename, and a user's own `lcm-gen -p` bindings importable in the
same interpreter as the toolchain, speaking the same wire format."""
import shutil
import subprocess
import sys
import textwrap

import pytest

from modemap import lcm_loop

# The packed fingerprints (first 8 bytes of every message) of the four types, computed with
# lcm-gen 1.4 from lcm_types/*.lcm when the LCM package was still called `modemap`: LCM's hash
# covers the fields, not the package, so the rename must leave them equal.
FINGERPRINTS = {
    "state_t": "fe9b5b7a9e0f1ef1",
    "command_t": "cd9dbc86d4a883e5",
    "controller_status_t": "d59670113cbc2ee4",
    "push_t": "00a7f6f8252fa02a",
}


def _lcm_gen():
    try:
        return lcm_loop._lcm_gen()
    except lcm_loop.LcmUnavailable as e:
        pytest.skip(f"lcm-gen unavailable: {e}")


def test_lcm_package_is_modemap_lcm():
    for t in lcm_loop.TYPE_NAMES:
        text = (lcm_loop.lcm_types_dir() / f"{t}.lcm").read_text()
        assert "package modemap_lcm;" in text, t


def test_fingerprints_unchanged_by_the_package_rename():
    _lcm_gen()
    t = lcm_loop.lcm_types()
    got = {name: getattr(t, name)._get_packed_fingerprint().hex() for name in FINGERPRINTS}
    assert got == FINGERPRINTS


def test_user_lcm_gen_bindings_import_beside_modemap(tmp_path):
    """`lcm-gen -p` of the shipped .lcm files, put first on sys.path (as a user's project does),
    neither shadows nor is shadowed by the toolchain's `modemap`; its messages decode with the
    toolchain's bindings and back."""
    gen = _lcm_gen()
    sources = [str(lcm_loop.lcm_types_dir() / f"{t}.lcm") for t in lcm_loop.TYPE_NAMES]
    subprocess.run([gen, "-p", "--ppath", str(tmp_path / "user")] + sources, check=True,
                   capture_output=True)
    assert sorted(p.name for p in (tmp_path / "user" / "modemap_lcm").glob("*_t.py")) == \
        sorted(f"{t}.py" for t in lcm_loop.TYPE_NAMES)
    script = textwrap.dedent("""
        import sys
        sys.path.insert(0, sys.argv[1])
        import modemap.cli                      # the toolchain, not shadowed
        from modemap import lcm_loop
        from modemap_lcm import state_t, command_t   # the user's bindings
        import modemap_lcm
        assert modemap_lcm.__file__.startswith(sys.argv[1]), modemap_lcm.__file__
        s = state_t()
        s.utime, s.seq, s.step, s.n, s.x = 123, 7, 7, 2, [0.1, -0.25]
        s.mode, s.outside, s.pushed = 1, False, True
        ours = lcm_loop.decode_strict(lcm_loop.lcm_types().state_t, s.encode())
        assert ours is not None and list(ours.x) == [0.1, -0.25] and ours.mode == 1 and ours.pushed
        c = lcm_loop.lcm_types().command_t()
        c.utime, c.seq, c.state_seq, c.state_utime, c.m, c.u, c.source = 5, 3, 7, 123, 1, [0.5], 2
        back = command_t.decode(c.encode())
        assert (back.state_seq, list(back.u), back.source) == (7, [0.5], 2)
        print("ok", modemap.cli.__name__, type(ours).__module__)
    """)
    r = subprocess.run([sys.executable, "-c", script, str(tmp_path / "user")], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[:2] == ["ok", "modemap.cli"]


@pytest.mark.skipif(shutil.which("lcm-gen") is None, reason="Debian lcm-gen (liblcm-bin) not on PATH")
def test_user_cpp_bindings_are_namespaced(tmp_path):
    """lcm-gen --cpp writes modemap_lcm/*.hpp with namespace modemap_lcm: no clash with the core's
    include/modemap/ headers or the modemap:: namespace."""
    sources = [str(lcm_loop.lcm_types_dir() / f"{t}.lcm") for t in lcm_loop.TYPE_NAMES]
    subprocess.run(["lcm-gen", "--cpp", "--cpp-hpath", str(tmp_path)] + sources, check=True,
                   capture_output=True)
    hdr = (tmp_path / "modemap_lcm" / "state_t.hpp").read_text()
    assert "namespace modemap_lcm" in hdr
    assert not (tmp_path / "modemap").exists()


def test_mode_numbering_of_the_cli_json():
    """CLI JSON: modes 1-based and saying so; a stored sequence's index 0-based (the position in
    the map file, as controller_status_t.chosen_index) -- docs/lcm.md, docs/map-format.md."""
    import json
    from pathlib import Path

    from modemap.map_file import read_map

    path = Path(__file__).resolve().parents[1] / "maps" / "pendulum.modemap"
    if not path.is_file():
        pytest.skip(f"no committed map {path}")
    r = subprocess.run([sys.executable, "-m", "modemap.cli", "query", str(path), "--x0", "0.095,0.3",
                        "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["mode_numbering"] == "1-based" and out["candidates"]
    mmap = read_map(path)
    for c in out["candidates"]:
        assert c["mode_sequence"] == [i + 1 for i in mmap.sequences[c["index"]].z]
        assert min(c["mode_sequence"]) >= 1 and max(c["mode_sequence"]) <= mmap.problem.system.n_modes
