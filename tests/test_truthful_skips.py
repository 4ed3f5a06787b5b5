"""CI=true turns a skip that hides a missing part of the build into a failure (tests/conftest.py);
other skips stay skips, and without CI nothing changes."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

PROBE = '''
import pytest

def test_lcm_skip():
    pytest.skip("LCM programs not built: modemap-sim")

def test_extension_skip():
    pytest.importorskip("modemap_no_such_module", reason="the C++ extension modemap.core is not built")

def test_other_skip():
    pytest.skip("gurobipy is installed here; this test checks the missing-solver path")
'''
MODULE_PROBE = '''
import pytest
core = pytest.importorskip("modemap_no_such_module", reason="the C++ extension modemap.core is not built")

def test_never_runs():
    pass
'''


def _run(tmp_path, ci, probe=PROBE):
    shutil.copy(HERE / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_probe.py").write_text(probe)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    if ci:
        env["CI"] = "true"
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider",
                           str(tmp_path)], capture_output=True, text=True, env=env, cwd=tmp_path)


def test_ci_true_fails_hidden_skips(tmp_path):
    r = _run(tmp_path, ci=True)
    assert r.returncode != 0, r.stdout
    assert "FAILED" in r.stdout and "test_lcm_skip" in r.stdout and "test_extension_skip" in r.stdout
    assert "SKIPPED" in r.stdout and "gurobipy is installed" in r.stdout  # an honest skip stays
    # a module-level importorskip (collection) fails the run too
    r = _run(tmp_path, ci=True, probe=MODULE_PROBE)
    assert r.returncode != 0 and "ERROR" in r.stdout and "CI=true" in r.stdout, r.stdout


def test_without_ci_they_are_skips(tmp_path):
    r = _run(tmp_path, ci=False)
    assert r.returncode == 0, r.stdout
    assert "3 skipped" in r.stdout, r.stdout
    r = _run(tmp_path, ci=False, probe=MODULE_PROBE)
    assert r.returncode in (0, 5) and "1 skipped" in r.stdout, r.stdout   # 5: no test ran
