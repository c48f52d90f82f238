"""Test harness: two network namespaces joined by a veth pair, a "drone" at 192.168.10.1 and a
"laptop" at 192.168.10.2, created for one test and removed afterwards (also on failure).

Traffic to 192.168.10.1 only ever flows inside these namespaces: the veth pair is created with
both ends already inside them, so no interface of the host ever carries these addresses.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import uuid

import pytest

DRONE_IP, LAPTOP_IP = "192.168.10.1", "192.168.10.2"


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


def require_netns() -> None:
    """Skip (with the reason) where namespaces cannot be made: not root, or no ``ip``."""
    if os.geteuid() != 0:
        pytest.skip("needs root to create network namespaces (ip netns)")
    if shutil.which("ip") is None:
        pytest.skip("needs iproute2's `ip` to create network namespaces")


@contextlib.contextmanager
def drone_and_laptop():
    """Yield ``(drone_ns, laptop_ns)``; both namespaces are deleted on exit."""
    require_netns()
    tag = uuid.uuid4().hex[:8]
    ns_d, ns_l = f"mbdrone{tag}", f"mblaptop{tag}"
    made = []
    try:
        for ns in (ns_d, ns_l):
            r = _ip("netns", "add", ns, check=False)
            if r.returncode != 0:
                pytest.skip(f"cannot create a network namespace here: {r.stderr.strip()}")
            made.append(ns)
        steps = [
            ("link", "add", "name", f"vd{tag}", "netns", ns_d, "type", "veth",
             "peer", "name", f"vl{tag}", "netns", ns_l),
            ("-n", ns_d, "addr", "add", f"{DRONE_IP}/24", "dev", f"vd{tag}"),
            ("-n", ns_l, "addr", "add", f"{LAPTOP_IP}/24", "dev", f"vl{tag}"),
            ("-n", ns_d, "link", "set", f"vd{tag}", "up"),
            ("-n", ns_l, "link", "set", f"vl{tag}", "up"),
            ("-n", ns_d, "link", "set", "lo", "up"),
            ("-n", ns_l, "link", "set", "lo", "up"),
        ]
        for s in steps:
            r = _ip(*s, check=False)
            if r.returncode != 0:
                raise RuntimeError(f"ip {' '.join(s)}: {r.stderr.strip()}")
        yield ns_d, ns_l
    finally:
        for ns in made:
            _ip("netns", "del", ns, check=False)


def popen_in(ns: str, argv, **kw) -> subprocess.Popen:
    """Start ``argv`` inside namespace ``ns`` in its own process group."""
    return subprocess.Popen(["ip", "netns", "exec", ns, *map(str, argv)], start_new_session=True, **kw)


def stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 10.0) -> int:
    """Signal ``proc``'s process group (SIGINT first, SIGKILL if it lingers); its return code."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
    return proc.returncode
