"""The fixtures of the tests that run modemap-sim and modemap-controller (test_lcm_*.py): the
built programs, a private network namespace for the module with its LCM URL, and the base of
their Session helpers (a recorder's decoded messages)."""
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


class RecorderSession:
    """A recorder's messages, decoded: the base of the tests' Session helpers (each adds its own
    answer())."""

    def __init__(self, rec):
        self.rec = rec
        self.t = lcm_loop.lcm_types()

    def decoded(self, channel, cls):
        return [m for m in (lcm_loop.decode_strict(cls, d) for _, c, d in list(self.rec.events)
                            if c == channel) if m]
