import os

import numpy as np
import pytest

# "Tests that tell the truth" (issue 11): under CI=true, a skip caused by a missing part of the
# build (the C++ extension, the LCM programs, a network namespace or multicast route, the fuzzers,
# the C++ test maps) is a failure, not a green run. Skips for other reasons stay skips.
MUST_NOT_SKIP = ("modemap.core", "C++ extension", "LCM programs not built", "network namespace",
                 "multicast", "lcm-gen", "Python module `lcm`", "LCM initialisation", "ctest build",
                 "not built yet", "atheris", "clang++", "MODEMAP_TEST_MAP_DIR")


def _ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def _skip_reason(rep) -> str:
    return str(rep.longrepr[2]) if isinstance(rep.longrepr, tuple) else str(rep.longrepr)


def _fail_hidden_skip(rep):
    if _ci() and rep.skipped and not hasattr(rep, "wasxfail"):
        reason = _skip_reason(rep)
        if any(p in reason for p in MUST_NOT_SKIP):
            rep.outcome = "failed"
            rep.longrepr = f"CI=true: this skip would hide a missing part of the build: {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    _fail_hidden_skip(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _fail_hidden_skip(outcome.get_result())



@pytest.fixture(scope="session")
def pendulum():
    from modemap.systems import pendulum as mod

    return mod.problem()


@pytest.fixture(scope="session")
def humanoid():
    from modemap.systems import humanoid as mod

    return mod.problem()


@pytest.fixture
def rng():
    return np.random.default_rng(0)
