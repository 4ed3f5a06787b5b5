"""The C++ sources follow .clang-format (Google style, 100 columns): clang-format --dry-run
--Werror over cpp/ and tests/cpp/ reports nothing. clang-format comes with tools/setup.sh (the
Debian package clang-format); without it this test fails with that instruction (it does not skip:
an unenforced format is what this test exists to prevent)."""
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUFFIXES = {".cpp", ".hpp", ".cc", ".h"}


def _sources():
    files = [p for d in ("cpp", "tests/cpp") for p in sorted((ROOT / d).rglob("*"))
             if p.suffix in SUFFIXES and p.is_file()]
    assert len(files) >= 40, files   # the tree is there (a wrong root would pass vacuously)
    return files


def test_cpp_sources_are_clang_formatted():
    exe = shutil.which("clang-format")
    if exe is None:
        pytest.fail("clang-format is not installed: run tools/setup.sh (Debian package "
                    "clang-format) or apt-get install clang-format")
    files = _sources()
    run = subprocess.run([exe, "--dry-run", "--Werror", "--style=file", *map(str, files)],
                         cwd=ROOT, capture_output=True, text=True)
    offenders = sorted({line.split(":")[0] for line in run.stderr.splitlines()
                        if ": error:" in line})
    assert run.returncode == 0, (
        f"{len(offenders)} C++ files are not clang-formatted (fix: clang-format -i FILE):\n"
        + "\n".join(offenders[:40]) + "\n" + run.stderr[-2000:])
