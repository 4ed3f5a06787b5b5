"""The fixtures of the tests that run modemap-sim and modemap-controller (test_lcm_*.py): the
built programs, and a private network namespace for the module with its LCM URL."""
import pytest

from modemap import lcm_loop


@pytest.fixture(scope="module")
def programs():
    try:
        return {p: lcm_loop.find_program(p) for p in ("modemap-sim", "modemap-controller")}
    except FileNotFoundError as e:
        pytest.skip(f"LCM programs not built: {e}")


@pytest.fixture(scope="module")
def url(programs):
    """This thread (and every process it starts) in a private network namespace for the module."""
    try:
        with lcm_loop.lcm_network() as u:
            lcm_loop.new_lcm(u)
            yield u
    except lcm_loop.LcmUnavailable as e:
        pytest.skip(str(e))
