"""Loopback helpers for the real-time tests: free ports, a rover in a thread, the gateway command
in a process, pseudo-terminals joined back to back; and a message through the wire.

Everything binds to 127.0.0.1 and to ports the operating system picks, so parallel runs do
not collide, and everything stops by itself. (A fault on the wire between two programs is put
there in simulated time: :func:`tests.helpers.simulated.message_wire`.)
"""

from __future__ import annotations

import json
import os
import pty
import select
import socket
import subprocess
import sys
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.simrover import SimRover, SimRoverOptions

__all__ = [
    "LOOPBACK", "free_port", "rover_thread", "gateway_process", "summary_of", "wait_for", "through_the_wire",
    "packet", "pty_pair", "line_speed",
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


def packet(message: Any, system: int = 1, component: int = 1) -> bytes:
    """``message`` packed as MAVLink 2 by (system, component)."""
    return bytes(message.pack(mavlink.MAVLink(None, srcSystem=system, srcComponent=component)))


@contextmanager
def pty_pair() -> Iterator[tuple[str, str]]:
    """Two pseudo-terminals joined back to back, as a null-modem cable: (device A, device B).

    What is written to A is read from B and the other way round (a thread copies between
    the two masters). Both devices are raw; the masters are closed on exit.
    """
    master_a, slave_a = pty.openpty()
    master_b, slave_b = pty.openpty()
    for fd in (slave_a, slave_b):
        tty.setraw(fd)
    names = (os.ttyname(slave_a), os.ttyname(slave_b))
    # the slaves stay open here so that a master never reads EIO while a side reopens
    _pty_slaves.update({names[0]: slave_a, names[1]: slave_b})
    stop = threading.Event()

    def copy() -> None:
        peers = {master_a: master_b, master_b: master_a}
        while not stop.is_set():
            readable, _, _ = select.select(list(peers), [], [], 0.02)
            for fd in readable:
                try:
                    data = os.read(fd, 4096)
                except OSError:
                    continue
                if data:
                    os.write(peers[fd], data)

    thread = threading.Thread(target=copy, name="pty-relay", daemon=True)
    thread.start()
    try:
        yield names
    finally:
        stop.set()
        thread.join(timeout=2.0)
        for name in names:
            _pty_slaves.pop(name, None)
        for fd in (master_a, master_b, slave_a, slave_b):
            os.close(fd)


_pty_slaves: dict[str, int] = {}  # device -> the open slave of a :func:`pty_pair`


def line_speed(device: str) -> tuple[int, int]:
    """(input, output) speed, baud, a program set on a device of an open :func:`pty_pair`.

    A pseudo-terminal carries bytes at any speed, but it keeps the speed its opener set (as
    termios constants; read here from the pair's own open slave): that is how a test sees
    which baud rate a serial link asked for.
    """
    attributes = termios.tcgetattr(_pty_slaves[device])
    speeds = {
        getattr(termios, name): int(name[1:])
        for name in dir(termios)
        if name[1:].isdigit() and name[0] == "B"
    }
    return speeds[attributes[4]], speeds[attributes[5]]
