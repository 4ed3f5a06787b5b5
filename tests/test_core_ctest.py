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
    # configured and built by the set-up (tools/setup.sh --tests); again here after a C++ edit
    build = subprocess.run(["bash", str(ROOT / "tools" / "build_cpp_tests.sh")],
                           env=dict(os.environ, MODEMAP_CTEST_BUILD=str(BUILD)),
                           capture_output=True, text=True)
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


def _consumer(tmp_path, name, *cmake_args):
    """Configures and builds tests/cpp/consumer with the given way of finding modemap; returns
    the build directory and the configure output."""
    build = tmp_path / name
    cfg = subprocess.run(["cmake", "-S", str(ROOT / "tests" / "cpp" / "consumer"), "-B", str(build),
                          "-DCMAKE_BUILD_TYPE=Release", *cmake_args], capture_output=True, text=True)
    assert cfg.returncode == 0, cfg.stdout[-2000:] + cfg.stderr[-2000:]
    b = subprocess.run(["cmake", "--build", str(build)], capture_output=True, text=True)
    assert b.returncode == 0, b.stdout[-3000:] + b.stderr[-2000:]
    run = subprocess.run([str(build / "consumer"), str(core_maps.cached_test_maps()["pendulum"])],
                         capture_output=True, text=True)
    assert run.returncode == 0 and "fallback none" in run.stdout, run.stdout + run.stderr
    return build, cfg.stdout


def _check_messages(build):
    """The consumer's C++ state_t round trip, with the fingerprint of the Python bindings."""
    from test_lcm_messages import FINGERPRINTS

    run = subprocess.run([str(build / "messages_consumer")], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.split()[:2] == ["fingerprint", FINGERPRINTS["state_t"]], run.stdout
    assert "x 0.10 -0.25 mode 1 pushed 1" in run.stdout


def _need_build():
    if not (BUILD / "CMakeCache.txt").is_file():
        pytest.skip("needs the ctest build of test_cpp_tests_pass_under_ctest")


def test_installed_package_is_found_by_an_outside_project(tmp_path):
    """cmake --install, then tests/cpp/consumer (find_package(modemap), modemap::core and
    modemap::messages) builds, links and runs one controller step and a message round trip;
    the installed tree holds the .lcm files and the generated headers."""
    _need_build()
    prefix = tmp_path / "install"
    inst = subprocess.run(["cmake", "--install", str(BUILD), "--prefix", str(prefix)],
                          capture_output=True, text=True)
    assert inst.returncode == 0, inst.stdout[-2000:] + inst.stderr[-2000:]
    for t in ("state_t", "command_t", "controller_status_t", "push_t"):
        assert (prefix / "share" / "modemap" / "lcm_types" / f"{t}.lcm").is_file()
        assert (prefix / "include" / "modemap_lcm" / f"{t}.hpp").is_file()
    assert (prefix / "bin" / "modemap-controller").is_file()
    # The solver libraries are namespaced: no global modemap_osqp/modemap_daqp in a consumer.
    cfg_text = (prefix / "lib" / "cmake" / "modemap" / "modemapConfig.cmake").read_text()
    assert "modemap::osqp" in cfg_text and "add_library(modemap_osqp" not in cfg_text
    build, out = _consumer(tmp_path, "consumer", f"-DCMAKE_PREFIX_PATH={prefix}")
    assert "messages TRUE" in out
    _check_messages(build)


def test_library_only_install_needs_no_lcm(tmp_path):
    """cmake --install --component library: the core, its headers and config, no messages and no
    programs; the consumer builds its core program and skips the messages one."""
    _need_build()
    prefix = tmp_path / "lib-only"
    inst = subprocess.run(["cmake", "--install", str(BUILD), "--prefix", str(prefix),
                           "--component", "library"], capture_output=True, text=True)
    assert inst.returncode == 0, inst.stdout[-2000:] + inst.stderr[-2000:]
    assert not (prefix / "include" / "modemap_lcm").exists()
    assert not (prefix / "bin").exists()
    assert (prefix / "include" / "modemap" / "controller.hpp").is_file()
    build, out = _consumer(tmp_path, "consumer-lib", f"-DCMAKE_PREFIX_PATH={prefix}")
    assert "messages FALSE" in out
    assert not (build / "messages_consumer").exists()
    # Asking for the messages explicitly fails with the reason.
    req = tmp_path / "req"
    req.mkdir()
    (req / "CMakeLists.txt").write_text("cmake_minimum_required(VERSION 3.18)\nproject(r CXX)\n"
                                        "find_package(modemap REQUIRED COMPONENTS messages)\n")
    r = subprocess.run(["cmake", "-S", str(req), "-B", str(req / "b"), f"-DCMAKE_PREFIX_PATH={prefix}"],
                       capture_output=True, text=True)
    assert r.returncode != 0 and "component `messages` is not installed" in r.stderr, r.stderr[-2000:]


def test_build_tree_is_found_by_an_outside_project(tmp_path):
    """export(TARGETS): -Dmodemap_DIR=<build tree> works without installing."""
    _need_build()
    build, out = _consumer(tmp_path, "consumer-bt", f"-Dmodemap_DIR={BUILD}")
    assert "messages TRUE" in out
    _check_messages(build)


def test_the_python_package_ships_the_cmake_package(tmp_path):
    """The wheel (here the editable install of it) holds the C++ library, its headers, the solver
    libraries and modemapConfig.cmake under the package; `modemap --cmake-dir` prints the
    config's directory, and tests/cpp/consumer finds modemap::core and modemap::messages there
    (-Dmodemap_DIR=$(modemap --cmake-dir)), links and runs a step and a message round trip."""
    modemap_cli = Path(sys.executable).parent / "modemap"
    r = subprocess.run([str(modemap_cli), "--cmake-dir"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    cmake_dir = Path(r.stdout.strip())
    assert r.stdout.count("\n") == 1 and cmake_dir.is_absolute(), r.stdout
    assert (cmake_dir / "modemapConfig.cmake").is_file()
    pkg = cmake_dir.parents[2]                 # modemap/lib/cmake/modemap -> modemap/
    assert pkg.name == "modemap" and (pkg / "lib" / "libmodemap_core.a").is_file()
    assert (pkg / "include" / "modemap" / "controller.hpp").is_file()
    assert {p.name for p in (pkg / "lib" / "modemap").iterdir()} >= {"libosqp.a", "libdaqp.a"}
    import modemap.resources

    assert modemap.resources.cmake_dir() == cmake_dir
    build, out = _consumer(tmp_path, "consumer-wheel", f"-Dmodemap_DIR={cmake_dir}")
    assert "messages TRUE" in out
    _check_messages(build)


def test_cmake_dir_without_a_cmake_package_says_so(monkeypatch, capsys):
    """An install without the CMake package: exit status 1 and the reason, nothing on stdout."""
    import modemap.cli
    import modemap.resources

    monkeypatch.setattr(modemap.resources, "cmake_dir", lambda: None)
    with pytest.raises(SystemExit) as e:
        modemap.cli.main(["--cmake-dir"])
    assert e.value.code == 1
    out, err = capsys.readouterr()
    assert out == "" and "no C++ CMake package" in err
