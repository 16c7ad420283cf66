"""ArduPilot Rover SITL (the real autopilot, software in the loop) for the tests marked ``sitl``.

The SITL folder is not part of the project: tests find it through the environment variable
:data:`SITL_ENV` (``.ci/run`` sets it to ``../shared/ardupilot-sitl`` when that folder exists)
and are skipped, saying why, when it is not set (``tests/conftest.py``).

:func:`sitl_vehicle` boots one instance in a folder of its own on loopback ports no other
instance holds (a lock file per instance number, so parallel test processes never share one),
at a high speed-up while the estimator settles (about 40 s of simulated time before arming is
possible), then sets ``SIM_SPEEDUP`` to the speed-up asked for and yields a :class:`Sitl`. It
is stopped on exit, whatever happened.
"""

from __future__ import annotations

import fcntl
import heapq
import os
import select
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agvfmu.mavlink.link import Link, mavlink

LOOPBACK = "127.0.0.1"


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind((LOOPBACK, 0))
        return int(probe.getsockname()[1])


__all__ = ["SITL_ENV", "Sitl", "sitl_folder", "sitl_vehicle", "SKIP_REASON", "Relay", "relay_thread"]

SITL_ENV = "AGVFMU_SITL"
"""Environment variable naming the ardupilot-sitl folder (with its ``sitl`` launcher)."""

SKIP_REASON = (
    f"ArduPilot Rover SITL not found: set {SITL_ENV} to the ardupilot-sitl folder "
    "(.ci/run does when ../shared/ardupilot-sitl exists)"
)

_LOCKS = Path(os.environ.get("TMPDIR", "/tmp"))
_INSTANCES = 40
_BOOT_SPEEDUP = 10.0
_READY_TIMEOUT = 60.0  # wall s for the estimator to settle at the boot speed-up


def sitl_folder() -> Path | None:
    """The ardupilot-sitl folder named by :data:`SITL_ENV`, if it holds the launcher."""
    value = os.environ.get(SITL_ENV, "")
    if not value:
        return None
    folder = Path(value)
    return folder if (folder / "sitl").is_file() and (folder / "ardurover").is_file() else None


@dataclass(frozen=True)
class Sitl:
    """A running SITL: its model, instance, speed-up, work folder and two TCP ports (SERIAL0, SERIAL1)."""

    model: str
    instance: int
    speedup: float
    workdir: Path
    port0: int
    port1: int

    @property
    def url(self) -> str:
        """SERIAL0, for the program under test."""
        return f"tcp:127.0.0.1:{self.port0}"

    @property
    def url1(self) -> str:
        """SERIAL1, a second client (a ground station, a test's observer)."""
        return f"tcp:127.0.0.1:{self.port1}"


@contextmanager
def _instance_lock() -> Iterator[int]:
    """An instance number no other test process holds (its lock file kept until the end)."""
    for instance in range(_INSTANCES):
        handle = open(_LOCKS / f"agvfmu-sitl-{instance}.lock", "w")  # noqa: SIM115
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        try:
            yield instance
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
        return
    raise RuntimeError(f"all {_INSTANCES} SITL instance numbers are taken")


def _set_param(link: Link, name: str, value: float, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    sent = -1.0
    while time.monotonic() < deadline:
        if time.monotonic() - sent > 1.0:
            link.send(
                mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
            )
            sent = time.monotonic()
        if link.wait(0.1):
            for item in link.receive():
                msg = item.message
                if msg.get_type() == "PARAM_VALUE" and str(msg.param_id).rstrip("\x00") == name:
                    if abs(msg.param_value - value) <= 1e-6 * max(1.0, abs(value)):
                        return
    raise RuntimeError(f"SITL did not take {name} = {value}")


def _wait_ready(link: Link, timeout: float) -> None:
    """Until SYS_STATUS says the pre-arm checks pass (the estimator has settled)."""
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    deadline = time.monotonic() + timeout
    asked = -1.0
    while time.monotonic() < deadline:
        if time.monotonic() - asked > 1.0:  # a ground station's heartbeat, and SYS_STATUS at 5 Hz
            link.send(link.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            link.send(
                mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
                    200000, 0, 0, 0, 0, 0,
                )
            )  # fmt: skip
            asked = time.monotonic()
        if link.wait(0.2):
            for item in link.receive():
                msg = item.message
                if msg.get_type() == "SYS_STATUS" and msg.onboard_control_sensors_health & prearm:
                    return
    raise RuntimeError(f"SITL's pre-arm checks did not pass within {timeout:g} s")


@contextmanager
def sitl_vehicle(
    workdir: Path,
    model: str = "rover-skid",
    speedup: float = 1.0,
    params: Sequence[Path] = (),
    scripts: Sequence[Path] = (),
    ready: bool = True,
) -> Iterator[Sitl]:
    """A fresh SITL (wiped EEPROM) in ``workdir``; ready to arm on entry when ``ready``.

    It boots at :data:`_BOOT_SPEEDUP` and runs at ``speedup`` once ready (an onboard script runs
    in simulated time; a companion computer's program in real time wants ``speedup = 1``).
    """
    folder = sitl_folder()
    if folder is None:
        raise RuntimeError(SKIP_REASON)
    with _instance_lock() as instance:
        boot = max(speedup, _BOOT_SPEEDUP) if ready else speedup
        command = [str(folder / "sitl"), "start", str(workdir), "--model", model, "--instance", str(instance)]
        command += ["--speedup", f"{boot:g}", "--wipe"]
        for p in params:
            command += ["--param", str(p)]
        for s in scripts:
            command += ["--script", str(s)]
        started = subprocess.run(command, capture_output=True, text=True, timeout=90)
        if started.returncode != 0:
            raise RuntimeError(f"sitl start failed: {started.stderr.strip() or started.stdout.strip()}")
        sitl = Sitl(model, instance, speedup, Path(workdir), 5760 + 10 * instance, 5762 + 10 * instance)
        try:
            if ready:
                with Link(sitl.url1, 245, 190) as link:
                    _wait_ready(link, _READY_TIMEOUT)
                    if boot != speedup:
                        _set_param(link, "SIM_SPEEDUP", speedup)
            yield sitl
        finally:
            subprocess.run([str(folder / "sitl"), "stop", str(workdir)], capture_output=True, timeout=30)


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
    """A :class:`Relay` to SITL's SERIAL0 on ``rover_port``, in a daemon thread, stopped on exit."""
    relay = Relay(rover_port, rewrite=rewrite)
    thread = threading.Thread(target=relay.run, name="relay", daemon=True)
    thread.start()
    try:
        yield relay
    finally:
        relay.stop()
        thread.join(timeout=5.0)
