"""ArduPilot Rover SITL (the real autopilot, software in the loop) for the tests marked ``sitl``.

The SITL folder is not part of the project: tests find it through the environment variable
:data:`SITL_ENV` (``.ci/run`` sets it to ``../shared/ardupilot-sitl`` when that folder exists)
and are skipped, saying why, when it is not set (``tests/conftest.py``).

The launcher lives with the SITL bench (:mod:`agvfmu.tools.bench.sitl`, which measures on SITL
too): :func:`sitl_vehicle` boots one instance in a folder of its own on loopback ports no other
instance holds (a lock file per instance number, so parallel test processes never share one),
at a high speed-up while the estimator settles, then sets ``SIM_SPEEDUP`` to the speed-up asked
for and yields a :class:`Sitl`; it is stopped on exit, whatever happened.
"""

from __future__ import annotations

import heapq
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from agvfmu.mavlink.link import mavlink
from agvfmu.tools.bench.sitl import SITL_ENV, SKIP_REASON, Sitl, sitl_folder, sitl_vehicle

LOOPBACK = "127.0.0.1"


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind((LOOPBACK, 0))
        return int(probe.getsockname()[1])


__all__ = ["SITL_ENV", "Sitl", "sitl_folder", "sitl_vehicle", "SKIP_REASON", "Relay", "relay_thread"]


# -- a real TCP relay between a program and the real autopilot: the wire a fault is put on --------


Rewrite = Callable[[Any, float], "list[tuple[float, bytes]] | None"]
"""A relay's hook: a message from the rover and the time (monotonic s) -> what to forward instead,
as (delay s, packet bytes) pairs, or None to forward it as it came."""


@dataclass
class Relay:
    """A MAVLink-aware TCP relay between a program (connecting to :attr:`url`) and SITL's SERIAL0.

    Bytes from the gateway go to the rover as they are; each message from the rover goes through
    :attr:`rewrite` (change it, drop it, delay it), and :meth:`inject` puts extra packets on the
    way to the gateway. It is the wire a fault shows up on: the gateway and the rover are the
    real ones.
    """

    rover_port: int
    port: int = field(default_factory=lambda: free_port(socket.SOCK_STREAM))
    rewrite: Rewrite | None = None
    uplink_delay: float = 0.0
    """s each byte from the gateway is held before it goes to the rover (a telemetry link's latency)."""
    forwarded: list[tuple[float, str]] = field(default_factory=list)
    """(monotonic s, message type) of each message forwarded to the gateway."""
    _queue: list[tuple[float, int, bytes]] = field(default_factory=list)
    _uplink: list[tuple[float, bytes]] = field(default_factory=list)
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
                    self._uplink.append((time.monotonic() + self.uplink_delay, data))  # in order
                while self._uplink and self._uplink[0][0] <= time.monotonic():
                    rover.sendall(self._uplink.pop(0)[1])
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
def relay_thread(
    rover_port: int, rewrite: Rewrite | None = None, uplink_delay: float = 0.0
) -> Iterator[Relay]:
    """A :class:`Relay` to SITL's SERIAL0 on ``rover_port``, in a daemon thread, stopped on exit."""
    relay = Relay(rover_port, rewrite=rewrite, uplink_delay=uplink_delay)
    thread = threading.Thread(target=relay.run, name="relay", daemon=True)
    thread.start()
    try:
        yield relay
    finally:
        relay.stop()
        thread.join(timeout=5.0)
