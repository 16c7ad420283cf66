"""Loopback helpers for tests: free ports, a rover in a thread, a message through the wire.

Everything binds to 127.0.0.1 and to ports the operating system picks, so parallel runs do
not collide, and everything stops by itself.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.simrover import SimRover, SimRoverOptions

__all__ = [
    "LOOPBACK", "free_port", "rover_thread", "gateway_process", "summary_of", "wait_for", "through_the_wire",
]  # fmt: skip

LOOPBACK = "127.0.0.1"


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that is free now (UDP by default; ``socket.SOCK_STREAM`` for TCP)."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind((LOOPBACK, 0))
        return int(probe.getsockname()[1])


@contextmanager
def rover_thread(
    url: str,
    options: SimRoverOptions | None = None,
    signing_key: bytes | None = None,
    require_signing: bool = True,
    duration: float = 120.0,
) -> Iterator[SimRover]:
    """A :class:`SimRover` running in a daemon thread for at most ``duration`` s; stopped on exit."""
    rover = SimRover(url, options, signing_key, require_signing)
    thread = threading.Thread(target=rover.run, args=(duration,), name="simrover", daemon=True)
    thread.start()
    try:
        yield rover
    finally:
        rover.stop()
        thread.join(timeout=5.0)


@contextmanager
def gateway_process(args: list[str]) -> Iterator[subprocess.Popen[str]]:
    """``python -m agvfmu gateway ARGS`` as a subprocess (text pipes); killed on exit if still running."""
    process = subprocess.Popen(
        [sys.executable, "-m", "agvfmu", "gateway", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield process
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate(timeout=10)


def summary_of(stdout: str) -> dict[str, Any]:
    """The ``summary:`` JSON line the gateway command prints when it ends."""
    for line in stdout.splitlines():
        if line.startswith("summary: "):
            return dict(json.loads(line[len("summary: ") :]))
    raise ValueError(f"no summary line in the gateway's output:\n{stdout}")


def wait_for(predicate: Callable[[], Any], timeout: float) -> bool:
    """Poll ``predicate`` every 10 ms until it is true (True) or ``timeout`` s pass (False)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def through_the_wire(message: Any, system: int = 1, component: int = 1) -> Any:
    """``message`` packed as MAVLink 2 by (system, component) and parsed back, as a link delivers it."""
    packet = message.pack(mavlink.MAVLink(None, srcSystem=system, srcComponent=component))
    parsed = mavlink.MAVLink(None).parse_buffer(bytes(packet))
    assert parsed is not None and len(parsed) == 1, parsed
    return parsed[0]
