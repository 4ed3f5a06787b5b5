"""The command line under careless and hostile input (issue 11): one line 'modemap: error: ...'
naming the file and the cause, exit code 2, and no file it does not own replaced."""
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
MAP = str(ROOT / "maps" / "pendulum.modemap")


def _run(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "modemap.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def _one_error(r, *fragments):
    assert r.returncode == 2, (r.returncode, r.stdout[-500:], r.stderr[-2000:])
    lines = r.stderr.strip().splitlines()
    assert "Traceback" not in r.stderr, r.stderr
    assert lines and lines[-1].startswith(("modemap: error: ", "modemap ")), r.stderr
    for f in fragments:
        assert f in r.stderr, r.stderr
    return r.stderr


SYSTEM_FILES = {
    "raises.py": ('x = 1\nraise RuntimeError("boom")\n', ["raises.py line 2", "RuntimeError: boom"]),
    "syntax.py": ("def problem(:\n    pass\n", ["syntax.py line 1", "SyntaxError"]),
    "badimport.py": ("import no_such_module_xyz\n", ["badimport.py line 1", "No module named"]),
    "keyerror.py": ('def problem():\n    d = {}\n    return d["mass"]\n',
                    ["keyerror.py line 3", "problem() failed", "KeyError: 'mass'"]),
    "noncallable.py": ("problem = 5\n", ["noncallable.py", "not a function"]),
    "exit0.py": ("import sys\n\ndef problem():\n    sys.exit(0)\n", ["exit0.py", "sys.exit(0)"]),
}


@pytest.mark.parametrize("name", sorted(SYSTEM_FILES))
@pytest.mark.parametrize("command", ["system", "solve"])
def test_broken_system_file_is_one_error_line(tmp_path, name, command):
    text, fragments = SYSTEM_FILES[name]
    f = tmp_path / name
    f.write_text(text)
    args = [command, f] + (["--x0=0,0"] if command == "solve" else [])
    _one_error(_run(*args), *fragments)


def test_a_system_that_is_not_python():
    _one_error(_run("system", "/etc/passwd"), "/etc/passwd", "not a Python file")


@pytest.mark.parametrize("args", [["query", MAP], ["solve", "pendulum"], ["simulate", MAP]])
def test_x0_dashdash(args):
    _one_error(_run(*args, "--x0=--"), "--x0 needs comma-separated numbers")


def test_negative_x0_without_equals_is_accepted():
    r = _run("query", MAP, "--x0", "-0.05,0.1", "--json")
    assert r.returncode == 0, r.stderr
    assert '"x0": [-0.05, 0.1]' in r.stdout


@pytest.mark.parametrize("command", [["solve", "pendulum", "--x0=0,0"],
                                     ["build", "pendulum", "-o", "/tmp/modemap-never-written.modemap"]])
@pytest.mark.parametrize("value", ["-1", "nan", "inf", "0"])
def test_time_limit_must_be_positive_and_finite(command, value):
    _one_error(_run(*command, "--time-limit", value), "--time-limit", repr(value))
    assert not Path("/tmp/modemap-never-written.modemap").exists()


def _node(tmp_path, kind):
    p = tmp_path / f"out-{kind}"
    if kind == "fifo":
        os.mkfifo(p)
    elif kind == "device":
        if os.geteuid() != 0:
            pytest.skip("creating a device node needs root")
        os.mknod(p, 0o666 | stat.S_IFCHR, os.makedev(1, 3))   # like /dev/null, in tmp_path
    elif kind == "dir":
        p.mkdir()
    return p


@pytest.mark.parametrize("kind", ["fifo", "device", "dir"])
def test_build_refuses_an_output_that_is_not_a_regular_file(tmp_path, kind):
    p = _node(tmp_path, kind)
    before = os.stat(p)
    _one_error(_run("build", "pendulum", "-o", p, "--samples", "5"), str(p), "refusing to replace it")
    after = os.stat(p)
    assert stat.S_IFMT(after.st_mode) == stat.S_IFMT(before.st_mode) and after.st_ino == before.st_ino


@pytest.mark.parametrize("kind", ["fifo", "dir"])
def test_plot_coverage_refuses_an_output_that_is_not_a_regular_file(tmp_path, kind):
    p = _node(tmp_path, kind)
    _one_error(_run("plot", "coverage", MAP, "-o", p), "refusing to replace it")
    assert not (tmp_path / f"out-{kind}.png").exists()


def test_write_map_refuses_a_fifo(tmp_path):
    from modemap.map_file import MapFileError, read_map, write_map

    p = tmp_path / "fifo"
    os.mkfifo(p)
    with pytest.raises(MapFileError, match="not a regular file"):
        write_map(read_map(MAP), p)
    assert stat.S_ISFIFO(os.stat(p).st_mode)


def test_dims_must_be_integers(tmp_path):
    _one_error(_run("plot", "coverage", MAP, "-o", tmp_path / "c.png", "--dims", "1.5,2"), "--dims")
    assert not (tmp_path / "c.png").exists()


def test_seed_and_samples_are_named():
    _one_error(_run("build", "pendulum", "-o", "/tmp/modemap-never-written.modemap", "--seed", "-1"),
               "--seed")
    _one_error(_run("build", "pendulum", "-o", "/tmp/modemap-never-written.modemap", "--samples",
                    "100000000000000000000"), "--samples must be at most 1000000000")


def test_simulate_steps_are_bounded():
    _one_error(_run("simulate", MAP, "--x0=0,0", "--steps", "1000000000"), "--steps must be in [1, 100000]")


@pytest.mark.parametrize("path", ["/dev/null", "/tmp"])
def test_a_map_that_is_not_a_regular_file(path):
    _one_error(_run("inspect", path), path, "is not a regular file")


def test_a_map_under_52_bytes_gets_an_offset(tmp_path):
    f = tmp_path / "tiny.modemap"
    f.write_bytes(Path(MAP).read_bytes()[:20])
    _one_error(_run("inspect", f), "byte 0", "20 bytes")


def test_x0_file_that_is_not_a_regular_file(tmp_path):
    p = tmp_path / "states.fifo"
    os.mkfifo(p)
    _one_error(_run("query", MAP, "--x0-file", p, timeout=30), "is not a regular file")
    _one_error(_run("query", MAP, "--x0-file", "/dev/zero", timeout=30), "is not a regular file")


def test_x0_file_numbers_encoding_and_size_are_checked(tmp_path, monkeypatch):
    """Issue 26: '1_0' was read as 10 (Python's float), a non-UTF-8 file's error did not name it,
    and a file of any length was read (1e6 lines: 89 s, 1.36 GB). One reader for query and refine."""
    p = tmp_path / "states.csv"
    p.write_text("0.095,0.3\n1_0,0\n")
    for cmd in (["query", MAP], ["refine", MAP, "-o", tmp_path / "r.modemap"]):
        _one_error(_run(*cmd, "--x0-file", p, timeout=60), f"{p} line 2", "'1_0'")
    p.write_bytes(b"0.095,0.3\n0.1,\xff0.2\n")
    _one_error(_run("query", MAP, "--x0-file", p, timeout=30), f"{p} is not UTF-8 text",
               "line 2")
    for text in ("0x10,0", "1e400,0", "nan,0", "0.1,0.2.3"):
        p.write_text(text + "\n")
        _one_error(_run("query", MAP, "--x0-file", p, timeout=30), f"{p} line 1")
    # the limits, scaled down here (the real ones: MAX_X0_STATES lines, MAX_X0_FILE_BYTES bytes)
    from modemap import cli_args

    monkeypatch.setattr(cli_args, "MAX_X0_STATES", 50)
    p.write_text("0.1,0.2\n" * 51)
    with pytest.raises(cli_args.UsageError, match="more than 50 states"):
        cli_args.read_states_file(p, 2)
    ok = tmp_path / "ok.csv"
    ok.write_text("# c\n\n1.5e-1, -2E0\n+.5,3.\n")
    assert np.allclose(cli_args.read_states_file(ok, 2), [[0.15, -2.0], [0.5, 3.0]])
    monkeypatch.setattr(cli_args, "MAX_X0_FILE_BYTES", 100)
    with pytest.raises(cli_args.UsageError, match="more than 100"):
        cli_args.read_states_file(p, 2)


@pytest.mark.parametrize("args, fragment", [
    (["--incumbents", "-1"], "--incumbents must be in [0, 1000], got -1"),
    (["--support-points", "-3"], "--support-points must be in [0, 10000], got -3"),
    (["--support-points", "99999"], "--support-points must be in [0, 10000], got 99999"),
])
def test_build_vertex_form_options_are_checked(tmp_path, args, fragment):
    out = tmp_path / "m.modemap"
    _one_error(_run("build", "pendulum", "-o", out, "--samples", "10", *args), fragment)
    assert not out.exists()


def test_build_region_form_choice_is_checked(tmp_path):
    r = _run("build", "pendulum", "-o", tmp_path / "m.modemap", "--region-form", "boxes")
    assert r.returncode == 2 and "invalid choice: 'boxes'" in r.stderr


def test_two_builds_into_one_output_the_second_is_refused(tmp_path):
    """Issue 26: two builds to one -o both exited 0 and the last writer won. The output is locked
    for the whole build; a second build (or refine) into it is refused and writes nothing."""
    from modemap import cli_args

    out = tmp_path / "m.modemap"
    lock = cli_args.lock_output(out)             # this process plays the first build
    assert lock.name == ".m.modemap.lock"
    err = _one_error(_run("build", "pendulum", "-o", out, "--samples", "20", timeout=60),
                     "another modemap process is writing", str(out))
    assert not out.exists(), err
    _one_error(_run("refine", MAP, "-o", out, "--samples", "5", timeout=60),
               "another modemap process is writing")
    other = tmp_path / "other.modemap"           # another output is free
    r = _run("build", "pendulum", "-o", other, "--samples", "20", timeout=120)
    assert r.returncode == 0 and other.is_file(), r.stderr
    cli_args.release_output_locks()
    r = _run("build", "pendulum", "-o", out, "--samples", "20", timeout=120)
    assert r.returncode == 0 and out.is_file(), r.stderr      # free once released
