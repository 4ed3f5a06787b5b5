"""docs/quickstart.md runs as written: its Python block, in an empty directory, builds the cart's
map, writes and loads it, and the C++ controller brings the cart from the wall to the origin; its
C++ blocks (main.cpp, CMakeLists.txt and the shell commands) build against the installed CMake
package (`modemap --cmake-dir`) and close the same loop in C++."""
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEXT = (ROOT / "docs" / "quickstart.md").read_text()
FINAL = r"final state \[?\s*(\S+)\s+(\S+?)\s*\]? \| steps (\d+) \| QPs (\d+)"


def _blocks(lang):
    return re.findall(rf"```{lang}\n(.*?)```", TEXT, flags=re.S)


@pytest.fixture(scope="module")
def quickstart(tmp_path_factory):
    """The Python block run in an empty directory: (directory, its output)."""
    d = tmp_path_factory.mktemp("quickstart")
    blocks = _blocks("python")
    assert len(blocks) == 1 and len(blocks[0].splitlines()) <= 30
    (d / "quickstart.py").write_text(blocks[0])
    r = subprocess.run([sys.executable, "quickstart.py"], cwd=d, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return d, r.stdout


def test_the_quickstart_script_runs_and_controls_the_cart(quickstart):
    d, out = quickstart
    assert (d / "cart.modemap").is_file()
    sequences = int(re.search(r"^(\d+) mode sequences$", out, flags=re.M).group(1))
    assert sequences >= 5                        # the walls make it hybrid
    m = re.search(FINAL, out)
    assert m, out
    x = [float(m.group(1)), float(m.group(2))]
    assert abs(x[0]) < 0.01 and abs(x[1]) < 0.01, out   # from (0.25, 0.5) in the wall
    assert int(m.group(3)) == 100 and int(m.group(4)) >= 100


def test_the_cpp_quickstart_builds_against_the_installed_package(quickstart):
    """main.cpp + CMakeLists.txt as the page shows them, configured and built by the page's own
    commands (find_package(modemap) through `modemap --cmake-dir`), reach the Python loop's final
    state on the map the script wrote."""
    if shutil.which("cmake") is None:
        pytest.fail("cmake not installed: run tools/setup.sh")
    d, py_out = quickstart
    cpp, cmake, sh = _blocks("cpp"), _blocks("cmake"), _blocks("sh")
    assert len(cpp) == 1 and len(cmake) == 1 and len(sh) == 1
    assert len(cpp[0].splitlines()) <= 30
    assert "std::make_shared<const modemap::ModeSequenceMap>" in cpp[0]
    assert "find_package(modemap" in cmake[0] and "--cmake-dir" in sh[0]
    (d / "main.cpp").write_text(cpp[0])
    (d / "CMakeLists.txt").write_text(cmake[0])
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    r = subprocess.run(["bash", "-euo", "pipefail", "-c", sh[0]], cwd=d, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    assert re.search(r"^u0 \S+, fallback none$", r.stdout, flags=re.M), r.stdout
    m, p = re.search(FINAL, r.stdout), re.search(FINAL, py_out)
    assert m and p, r.stdout
    # the same map, controller and PWA model: the same loop as the Python block's
    assert [float(m.group(i)) for i in (1, 2)] == pytest.approx([float(p.group(i)) for i in (1, 2)],
                                                                abs=2e-4)
    assert m.group(3, 4) == p.group(3, 4)
