"""Loopback helpers for tests: free ports, a rover in a thread, a message through the wire.

Everything binds to 127.0.0.1 and to ports the operating system picks, so parallel runs do
not collide, and everything stops by itself.
"""

from __future__ import annotations

import heapq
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
from dataclasses import dataclass, field
from typing import Any

from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.simrover import SimRover, SimRoverOptions

__all__ = [
    "LOOPBACK", "free_port", "rover_thread", "gateway_process", "summary_of", "wait_for", "through_the_wire",
    "Relay", "relay_thread", "packet", "pty_pair", "line_speed",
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


Rewrite = Callable[[Any, float], "list[tuple[float, bytes]] | None"]
"""A relay's hook: a message from the rover and the time (monotonic s) -> what to forward instead,
as (delay s, packet bytes) pairs, or None to forward it as it came."""


@dataclass
class Relay:
    """A MAVLink-aware TCP relay between a gateway (connecting to :attr:`url`) and a rover's ``tcpin``.

    Bytes from the gateway go to the rover as they are; each message from the rover goes through
    :attr:`rewrite` (change it, drop it, delay it), and :meth:`inject` puts extra packets on the
    way to the gateway. It is the wire a fault shows up on: the gateway and the rover are the
    real ones.
    """

    rover_port: int
    port: int = field(default_factory=lambda: free_port(socket.SOCK_STREAM))
    rewrite: Rewrite | None = None
    forwarded: list[tuple[float, str]] = field(default_factory=list)
    """(monotonic s, message type) of each message forwarded to the gateway."""
    _queue: list[tuple[float, int, bytes]] = field(default_factory=list)
    _count: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _stop: threading.Event = field(default_factory=threading.Event)

    @property
    def url(self) -> str:
        return f"tcp:{LOOPBACK}:{self.port}"

    def inject(self, packet: bytes, delay: float = 0.0) -> None:
        """Send ``packet`` to the gateway ``delay`` s from now."""
        with self._lock:
            self._count += 1
            heapq.heappush(self._queue, (time.monotonic() + delay, self._count, bytes(packet)))

    def stop(self) -> None:
        self._stop.set()

    def run(self) -> None:
        with socket.create_server((LOOPBACK, self.port)) as server:
            server.settimeout(10.0)
            gateway, _ = server.accept()
        rover = socket.create_connection((LOOPBACK, self.rover_port))
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        try:
            while not self._stop.is_set():
                readable, _, _ = select.select([gateway, rover], [], [], 0.005)
                if gateway in readable:
                    data = gateway.recv(4096)
                    if not data:
                        break
                    rover.sendall(data)
                if rover in readable:
                    data = rover.recv(4096)
                    if not data:
                        break
                    now = time.monotonic()
                    for msg in parser.parse_buffer(data) or []:
                        out = self.rewrite(msg, now) if self.rewrite is not None else None
                        for delay, packet in out if out is not None else [(0.0, bytes(msg.get_msgbuf()))]:
                            self.inject(packet, delay)
                        self.forwarded.append((now, msg.get_type()))
                with self._lock:
                    due = []
                    while self._queue and self._queue[0][0] <= time.monotonic():
                        due.append(heapq.heappop(self._queue)[2])
                for packet in due:
                    gateway.sendall(packet)
        except OSError:
            pass
        finally:
            gateway.close()
            rover.close()


@contextmanager
def relay_thread(rover_port: int, rewrite: Rewrite | None = None) -> Iterator[Relay]:
    """A :class:`Relay` to the rover listening on ``rover_port``, in a daemon thread."""
    relay = Relay(rover_port, rewrite=rewrite)
    thread = threading.Thread(target=relay.run, name="relay", daemon=True)
    thread.start()
    try:
        yield relay
    finally:
        relay.stop()
        thread.join(timeout=5.0)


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
