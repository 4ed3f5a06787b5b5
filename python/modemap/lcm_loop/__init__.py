"""The LCM closed loop from Python, one module per concern (docs/lcm.md):

- ``bindings``: the message classes of lcm_types/*.lcm (``lcm_types()``), strict decoding,
  the known versions of each channel's type (``MESSAGE_VERSIONS``, docs/versioning.md),
  encoders for tests and tools, ``LcmUnavailable``;
- ``network``: ``lcm_network()``, a private network namespace where udpm multicast works without
  touching the machine's network, and ``new_lcm()``;
- ``programs``: modemap-sim / modemap-controller as child processes (``Program``);
- ``recording``: ``Recorder``, every channel into an LCM log and into memory;
- ``loop``: ``run_loop()`` (controller + simulator + recorder) and ``replay_states()``;
- ``logs``: ``read_log()``, ``decode_events()``, ``trajectory()``, ``summarize()``.
The names below are re-exported so that ``from modemap import lcm_loop`` gives all of them; the
log plot is ``modemap.plotting.plot_log``.
"""
from .bindings import (COMMAND_CHANNEL, ENVIRONMENT_CHANNEL,  # noqa: F401
                       ENVIRONMENT_STATUS_CHANNEL, LCM_PACKAGE, MESSAGE_VERSIONS, PUSH_CHANNEL,
                       SOURCES, STATE_CHANNEL, STATUS_CHANNEL, THETA_SOURCES, TYPE_NAMES,
                       LcmUnavailable, _lcm_gen, decode_strict, encode_environment, encode_push,
                       encode_state, fingerprint,
                       lcm_module, lcm_types, lcm_types_dir, message_version,
                       unknown_message_report)
from .logs import LoopLog, decode_events, read_log, summarize, trajectory  # noqa: F401
from .loop import replay_states, run_loop  # noqa: F401
from .network import (DEFAULT_URL, _NO_NETWORK_HELP, _host_has_multicast_route, lcm_network,  # noqa: F401
                      new_lcm)
from .programs import Program, find_program  # noqa: F401
from .recording import RECORDER_RECV_BUF, Recorder  # noqa: F401


def plot_log(*args, **kwargs):
    """modemap.plotting.plot_log (kept here for callers of the old name)."""
    from ..plotting import plot_log as _plot_log

    return _plot_log(*args, **kwargs)
