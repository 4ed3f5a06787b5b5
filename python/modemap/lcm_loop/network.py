"""A network on which LCM's udpm multicast works, without touching the machine's own.

``lcm_network()``: a context manager that moves the calling thread into a private network
namespace whose loopback carries multicast (root only), so that udpm:// works on a machine with
no network; every process started inside inherits it. Without root it uses the host's loopback if
it already has a multicast route, and otherwise raises ``LcmUnavailable`` with the fix.
``new_lcm(url)``: an ``lcm.LCM`` on that URL, or ``LcmUnavailable``.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import subprocess
import uuid

from .bindings import LcmUnavailable, lcm_module

#: udpm with ttl=0: packets never leave the machine (inside a private namespace, not even it).
DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=0"

_CLONE_NEWNET = 0x40000000


def _setns(fd: int):
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.setns(fd, _CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"setns failed: {os.strerror(err)}")


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], check=check, capture_output=True, text=True)


def _host_has_multicast_route() -> bool:
    try:
        out = _ip("route", "show", "table", "all", check=False).stdout
    except FileNotFoundError:
        return False
    return any(line.startswith(("224.0.0.0/4", "multicast 224.0.0.0/4")) or " 224.0.0.0/4 " in f" {line} "
               for line in out.splitlines())


_NO_NETWORK_HELP = (
    "LCM's udpm transport needs a multicast route, and this machine's loopback has none. Either "
    "run as root (the demo and the tests then make a private network namespace and change nothing "
    "else), or add the route yourself: `sudo ip link set lo multicast on; sudo ip route add "
    "224.0.0.0/4 dev lo`, or set MODEMAP_LCM_URL to a working LCM URL.")


@contextlib.contextmanager
def lcm_network(prefer_namespace: bool = True):
    """Yields an LCM URL that works for this thread and every process it starts.

    As root: a fresh network namespace (unique name, deleted afterwards) with loopback up and a
    multicast route; this thread enters it and returns to its own namespace on exit. Otherwise
    the host network, if it already routes multicast. $MODEMAP_LCM_URL overrides everything.
    @raises LcmUnavailable with the fix when none of these works.
    """
    if os.environ.get("MODEMAP_LCM_URL"):
        yield os.environ["MODEMAP_LCM_URL"]
        return
    if prefer_namespace and os.geteuid() == 0 and shutil.which("ip"):
        name = f"modemap-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        try:
            _ip("netns", "add", name)
        except (subprocess.CalledProcessError, FileNotFoundError) as e:
            err = getattr(e, "stderr", "") or str(e)
            if not _host_has_multicast_route():
                raise LcmUnavailable(f"cannot create a network namespace ({err.strip()}). "
                                     + _NO_NETWORK_HELP) from None
        else:
            own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
            try:
                for cmd in (["link", "set", "lo", "up"], ["link", "set", "lo", "multicast", "on"],
                            ["route", "add", "224.0.0.0/4", "dev", "lo"]):
                    _ip("netns", "exec", name, "ip", *cmd)
                target = os.open(f"/var/run/netns/{name}", os.O_RDONLY)
                try:
                    _setns(target)
                finally:
                    os.close(target)
                try:
                    yield DEFAULT_URL
                finally:
                    _setns(own)
            finally:
                os.close(own)
                _ip("netns", "del", name, check=False)
            return
    if _host_has_multicast_route():
        # Shared network: a port of our own keeps parallel runs apart.
        port = 20000 + uuid.uuid4().int % 20000
        yield f"udpm://239.255.76.67:{port}?ttl=0"
        return
    raise LcmUnavailable(_NO_NETWORK_HELP)


def new_lcm(url: str):
    lcm = lcm_module()
    try:
        return lcm.LCM(url)
    except Exception as e:  # the binding raises a bare RuntimeError/IOError
        raise LcmUnavailable(f"LCM initialisation failed for {url}: {e}. " + _NO_NETWORK_HELP) from None
