"""The README's command list runs as written: every `.venv/bin/modemap ...` line of its "Using it"
block is either run here (from a scratch directory that holds the checkout's .venv and a copy of
maps/, so nothing in the checkout is written) or named in SLOW with the test that covers it."""
import json
import os
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Commands not run here, by their first two words, with where they are covered instead.
SLOW = {
    "build pendulum": "the 5e4-sample build (~12 s alone); tests/test_coverage.py and "
                      "tests/test_build_robust.py run the same command on fewer samples",
    "refine pendulum.modemap": "tests/test_refinement.py::test_refine_cli runs modemap refine",
    "build humanoid": "the paper-scale build (~20 min): tools/bench_build.py",
    "demo pendulum": "tests/test_lcm_demo.py runs the demo in a network namespace",
    "demo humanoid": "tests/test_humanoid_map.py runs the Fig. 7 lockstep",
    "plot animation": "tests/test_plotting.py draws animations of a recorded log",
}


def readme_commands():
    text = (ROOT / "README.md").read_text()
    block = text.split("## Using it", 1)[1].split("\n\n", 2)[1]
    cmds = []
    for line in block.splitlines():
        line = line.strip()
        if line.startswith(".venv/bin/modemap"):
            cmds.append(shlex.split(line, comments=True))
    return cmds


COMMANDS = readme_commands()


def test_the_readme_lists_its_commands():
    assert len(COMMANDS) >= 12
    named = {" ".join(c[1:3]) for c in COMMANDS}
    assert set(SLOW) <= named, f"SLOW names commands the README no longer has: {set(SLOW) - named}"


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    d = tmp_path_factory.mktemp("readme")
    (d / ".venv").symlink_to(ROOT / ".venv")
    shutil.copytree(ROOT / "maps", d / "maps")
    return d


@pytest.mark.parametrize("cmd", [c for c in COMMANDS if " ".join(c[1:3]) not in SLOW],
                         ids=lambda c: " ".join(c[1:3]))
def test_a_readme_command_runs_as_written(scratch, cmd):
    before = (ROOT / "maps" / "pendulum.modemap").read_bytes()
    env = dict(os.environ, MPLBACKEND="Agg")
    r = subprocess.run(cmd, cwd=scratch, capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, f"{shlex.join(cmd)}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    if "--json" in cmd:
        obj = json.loads(r.stdout)
        assert isinstance(obj, dict) and obj
    if "-o" in cmd:
        out = scratch / cmd[cmd.index("-o") + 1]
        assert out.is_file() and out.stat().st_size > 100, out
    assert (ROOT / "maps" / "pendulum.modemap").read_bytes() == before
