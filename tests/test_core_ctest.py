"""Builds the C++ tests (tests/cpp, gtest) and runs them with ctest: any C++ failure fails here,
so the README's single test command covers the C++ side too."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import core_maps  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "ctest"


def test_cpp_tests_pass_under_ctest():
    if shutil.which("cmake") is None or shutil.which("ctest") is None:
        pytest.fail("cmake/ctest not installed: run tools/setup.sh")
    maps = core_maps.cached_test_maps()
    jobs = os.environ.get("MODEMAP_JOBS", "2")
    cfg = subprocess.run(["cmake", "-S", str(ROOT), "-B", str(BUILD), "-DMODEMAP_BUILD_TESTS=ON",
                          "-DMODEMAP_BUILD_PYTHON=OFF", "-DCMAKE_BUILD_TYPE=Release"],
                         capture_output=True, text=True)
    assert cfg.returncode == 0, cfg.stdout[-3000:] + cfg.stderr[-3000:]
    build = subprocess.run(["cmake", "--build", str(BUILD), "-j", jobs], capture_output=True, text=True)
    assert build.returncode == 0, build.stdout[-5000:] + build.stderr[-3000:]
    env = dict(os.environ, MODEMAP_TEST_MAP_DIR=str(maps["pendulum"].parent))
    # -V: every test's own output, so that a gtest case that skipped (GTEST_SKIP, e.g. without
    # MODEMAP_TEST_MAP_DIR) is seen: ctest itself counts it as passed.
    run = subprocess.run(["ctest", "-V", "--output-on-failure", "-j", jobs], cwd=BUILD, env=env,
                         capture_output=True, text=True, timeout=600)
    print(run.stdout[-4000:])
    assert run.returncode == 0, run.stdout[-8000:] + run.stderr[-2000:]
    assert "100% tests passed" in run.stdout
    skipped = [ln for ln in run.stdout.splitlines() if "[  SKIPPED ]" in ln or "***Skipped" in ln]
    assert not skipped, "C++ tests skipped:\n" + "\n".join(skipped[:20])


def test_installed_package_is_found_by_an_outside_project(tmp_path):
    """cmake --install, then tests/cpp/consumer (find_package(modemap), modemap::core) builds,
    links and runs one controller step."""
    if not (BUILD / "CMakeCache.txt").is_file():
        pytest.skip("needs the ctest build of test_cpp_tests_pass_under_ctest")
    prefix = tmp_path / "install"
    inst = subprocess.run(["cmake", "--install", str(BUILD), "--prefix", str(prefix)],
                          capture_output=True, text=True)
    assert inst.returncode == 0, inst.stdout[-2000:] + inst.stderr[-2000:]
    build = tmp_path / "consumer"
    cfg = subprocess.run(["cmake", "-S", str(ROOT / "tests" / "cpp" / "consumer"), "-B", str(build),
                          f"-DCMAKE_PREFIX_PATH={prefix}", "-DCMAKE_BUILD_TYPE=Release"],
                         capture_output=True, text=True)
    assert cfg.returncode == 0, cfg.stdout[-2000:] + cfg.stderr[-2000:]
    b = subprocess.run(["cmake", "--build", str(build)], capture_output=True, text=True)
    assert b.returncode == 0, b.stdout[-3000:] + b.stderr[-2000:]
    run = subprocess.run([str(build / "consumer"), str(core_maps.cached_test_maps()["pendulum"])],
                         capture_output=True, text=True)
    assert run.returncode == 0 and "fallback none" in run.stdout, run.stdout + run.stderr
