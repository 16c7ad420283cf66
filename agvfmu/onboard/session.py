"""The MAVLink side of ``agvfmu onboard``: upload the script, start and stop a run, fetch its log.

One small interface, :class:`OnboardSession`, over the gateway's :class:`~agvfmu.mavlink.link.Link`
(bytes in and out) and :class:`~agvfmu.mavlink.vehicle.VehicleTracker` (the vehicle's mode,
arming and texts; GUIDED and arming asked for with ``--arm``): :meth:`~OnboardSession.upload`
(MAVLink FTP with pymavlink's ``mavftp``, then MAV_CMD_SCRIPTING restart),
:meth:`~OnboardSession.start`, :meth:`~OnboardSession.stop` (the script's ``AGV_ENABLE``) and
:meth:`~OnboardSession.fetch_log` (the newest dataflash logs over FTP). Each waits for the
script's own answer (its STATUSTEXT) and fails with :class:`OnboardError` saying what happened.

Where the files are: a board with an SD card keeps scripts in ``/APM/scripts`` and logs in
``/APM/LOGS``; SITL in ``scripts`` and ``logs`` of its folder (FTP's ``/``). The session looks at
FTP's root and uses whichever is there.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import AgvfmuError
from ..mavlink.ardupilot import command_long, mode_name
from ..mavlink.link import Link, mavlink
from ..mavlink.vehicle import VehicleTracker
from .logread import import_pymavlink
from .script import PREFIX

__all__ = ["OnboardError", "OnboardSession", "StartResult", "open_session"]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

_HEARTBEAT_PERIOD = 1.0
_RETRY = 1.0
_FTP_BURST = 239  # bytes a burst read asks per packet: MAVLink FTP's most (pymavlink's default is 80)
_FTP_RATE_MIN = 10_000.0  # bytes/s a download is waited for at least
_SCRIPT_ERROR = r"(Lua|Scripting): .*([Ee]rror|fail).*"  # ArduPilot's texts of a script that does not run


class OnboardError(AgvfmuError, RuntimeError):
    """An onboard command could not do what it was asked (the message says why)."""


@dataclass(frozen=True)
class StartResult:
    """A started run: its number and the script's text."""

    run: int
    text: str


class _FtpMaster:
    """What pymavlink's MAVFTP needs of a connection (``mav``, ``recv_match``, its ids), over a Link.

    Messages that are not FTP's are handed to ``others`` (the session keeps the vehicle's state).
    """

    def __init__(self, link: Link, others: Callable[[Any, float], None]) -> None:
        self.link = link
        self.mav = link.mav
        self.source_system = link.mav.srcSystem
        self.source_component = link.mav.srcComponent
        self._others = others
        self._ftp: deque[Any] = deque()

    def recv_match(self, type: Any = None, timeout: float | None = None, blocking: bool = True) -> Any:
        deadline = time.monotonic() + (timeout or 0.0)
        while True:
            if self._ftp:
                return self._ftp.popleft()
            left = deadline - time.monotonic()
            if left <= 0.0 or not self.link.wait(left):
                return None
            for item in self.link.receive():
                if item.message.get_type() == "FILE_TRANSFER_PROTOCOL":
                    self._ftp.append(item.message)
                else:
                    self._others(item.message, item.arrival)


class OnboardSession:
    """A connection to a vehicle for the onboard commands.

    Parameters
    ----------
    link : Link
        Open, owned by the caller.
    timeout : float
        s to wait for the vehicle's first HEARTBEAT and for each answer.
    """

    def __init__(self, link: Link, timeout: float = 10.0) -> None:
        self.link = link
        self.timeout = timeout
        self.vehicle = VehicleTracker(time.monotonic(), link.url, arm=False, connect_timeout=timeout)
        self.texts: list[str] = []
        self.params: dict[str, float] = {}
        self.acks: dict[int, int] = {}
        """The latest COMMAND_ACK result of each command, by command id."""
        self._chunks: dict[int, list[str]] = {}
        self._collected: dict[str, list[Any]] = {}
        self._heartbeat = -math.inf
        self._ftp: Any = None

    # -- receiving ------------------------------------------------------------------------

    def _handle(self, msg: Any, arrival: float) -> None:
        kind = msg.get_type()
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT" and self.vehicle.system is None:
            self.vehicle.identify(source, msg.autopilot, msg.type, arrival)
        if source != self.vehicle.system:
            return
        if kind == "PARAM_VALUE":
            self.params[str(msg.param_id).rstrip("\x00")] = float(msg.param_value)
        elif kind == "COMMAND_ACK":
            self.acks[int(msg.command)] = int(msg.result)
        elif kind == "STATUSTEXT":
            self._statustext(str(msg.text).rstrip("\x00"), int(getattr(msg, "id", 0)))
        if kind in self._collected:
            self._collected[kind].append(msg)
        self.vehicle.handle(msg, arrival)

    def collect(self, kind: str, seconds: float) -> list[Any]:
        """The vehicle's messages of type ``kind`` received while pumping for ``seconds``."""
        self._collected[kind] = []
        try:
            self.pump(seconds)
            return self._collected[kind]
        finally:
            del self._collected[kind]

    def _statustext(self, text: str, chunk_id: int) -> None:
        """Every text the vehicle says, in order (MAVLink 2 chunks joined: the last one is short)."""
        if chunk_id == 0:
            self.texts.append(text)
            return
        parts = self._chunks.setdefault(chunk_id, [])
        parts.append(text)
        if len(text) < 50 or len(parts) >= 8:
            self.texts.append("".join(self._chunks.pop(chunk_id)))

    def pump(self, seconds: float) -> None:
        """Receive (and send our heartbeat) for ``seconds``."""
        deadline = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if now - self._heartbeat >= _HEARTBEAT_PERIOD:
                self.link.send(
                    self.link.mav.heartbeat_encode(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
                    )
                )
                self._heartbeat = now
            for request in self.vehicle.poll(now, prepare=True):
                self.link.send(request)
            left = deadline - now
            if left <= 0.0:
                return
            if self.link.wait(min(left, 0.1)):
                for item in self.link.receive():
                    self._handle(item.message, item.arrival)
                if self.link.peer_gone:
                    raise OnboardError(f"the vehicle closed the connection {self.link.url}")

    def wait_for(self, condition: Callable[[], Any], what: str, timeout: float | None = None) -> Any:
        """Pump until ``condition()`` is truthy (its value returned); OnboardError naming ``what`` if late."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            value = condition()
            if value:
                return value
            if time.monotonic() >= deadline:
                said = f" (it said: {self.texts[-1]})" if self.texts else ""
                waited = self.timeout if timeout is None else timeout
                raise OnboardError(f"{what}: no answer within {waited:g} s{said}")
            self.pump(0.1)

    def connect(self) -> None:
        """Until the vehicle's first HEARTBEAT (OnboardError after the timeout)."""
        self.wait_for(lambda: self.vehicle.system is not None and self.vehicle.mode is not None,
                      f"no vehicle HEARTBEAT on {self.link.url}")  # fmt: skip

    @property
    def target(self) -> tuple[int, int]:
        assert self.vehicle.system is not None
        return self.vehicle.system

    # -- parameters -------------------------------------------------------------------------

    def read_param(self, name: str, timeout: float = 3.0) -> float | None:
        """The vehicle's parameter ``name``, None if it has none (no answer within ``timeout``)."""
        self.params.pop(name, None)
        deadline = time.monotonic() + timeout
        sent = -math.inf
        while name not in self.params and time.monotonic() < deadline:
            if time.monotonic() - sent >= _RETRY:
                self.link.send(mavlink.MAVLink_param_request_read_message(*self.target, name.encode(), -1))
                sent = time.monotonic()
            self.pump(0.1)
        return self.params.get(name)

    def set_param(self, name: str, value: float) -> None:
        """Set ``name`` and wait for the vehicle to echo it."""
        self.params.pop(name, None)
        sent = -math.inf

        def taken() -> bool:
            nonlocal sent
            if abs(self.params.get(name, math.nan) - value) <= 1e-6 * max(1.0, abs(value)):
                return True
            if time.monotonic() - sent >= _RETRY:
                self.link.send(
                    mavlink.MAVLink_param_set_message(
                        *self.target, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32
                    )
                )
                sent = time.monotonic()
            return False

        self.wait_for(taken, f"setting {name} = {value:g}")

    def require_script(self) -> None:
        """OnboardError unless the vehicle has the script's parameters (the script is running)."""
        if self.read_param(PREFIX + "ENABLE") is None:
            raise OnboardError(
                f"the vehicle has no {PREFIX}ENABLE parameter: the onboard script is not running there "
                "(agvfmu onboard upload, and SCR_ENABLE 1)"
            )

    # -- the script's texts -----------------------------------------------------------------

    def _text_after(self, start: int, pattern: str) -> re.Match[str] | None:
        for text in self.texts[start:]:
            found = re.match(pattern, text)
            if found:
                return found
        return None

    # -- the commands -----------------------------------------------------------------------

    def upload(self, script: Path, remote_dir: str | None = None, wait_ready: float = 15.0) -> str:
        """Put ``script`` into the vehicle's scripts folder (MAVLink FTP) and restart scripting.

        Returns the remote path. Waits for the script's ``AGV: ready`` text (``wait_ready`` s;
        0 = don't wait).
        """
        folder = remote_dir or self._folder(("APM/scripts", "scripts"))
        remote = f"{folder.rstrip('/')}/{script.name}"
        mavftp = self._mavftp()
        reply = mavftp.cmd_put([str(script), remote])
        if reply.error_code == 0:
            reply = mavftp.process_ftp_reply("CreateFile", timeout=max(10.0, self.timeout))
        if reply.error_code != 0:
            raise OnboardError(
                f"could not write {remote} on the vehicle over MAVLink FTP (error {reply.error_code})"
            )
        marker = len(self.texts)
        self.restart_scripting()
        if wait_ready > 0.0:
            found = self.wait_for(
                lambda: self._text_after(marker, r"AGV: ready") or self._text_after(marker, _SCRIPT_ERROR),
                "the script did not say it is ready after the restart", wait_ready,
            )  # fmt: skip
            if not found.group(0).startswith("AGV: ready"):
                raise OnboardError(f"the vehicle could not run the script: {found.group(0)}")
        return remote

    def restart_scripting(self) -> None:
        """MAV_CMD_SCRIPTING STOP_AND_RESTART, acknowledged."""
        command = mavlink.MAV_CMD_SCRIPTING
        self.acks.pop(command, None)
        message = command_long(self.target, command, mavlink.SCRIPTING_CMD_STOP_AND_RESTART)
        sent = -math.inf

        def acked() -> bool:
            nonlocal sent
            if command in self.acks:
                return True
            if time.monotonic() - sent >= _RETRY:
                self.link.send(message)
                sent = time.monotonic()
            return False

        self.wait_for(acked, "restarting scripting (MAV_CMD_SCRIPTING)")
        if self.acks[command] != mavlink.MAV_RESULT_ACCEPTED:
            raise OnboardError(
                f"the vehicle refused to restart scripting (result {self.acks[command]}): is SCR_ENABLE 1 "
                "(a reboot after setting it)?"
            )

    def start(self, arm: bool = False, timeout: float = 10.0) -> StartResult:
        """Start a run (AGV_ENABLE 1): on a vehicle armed in GUIDED, or set GUIDED and arm it (``arm``)."""
        self.require_script()
        vehicle = self.vehicle
        if arm:
            vehicle.arm = True
            vehicle.started = time.monotonic()
            self.wait_for(lambda: vehicle.guided_and_armed, "GUIDED and arming", vehicle.arm_timeout)
            vehicle.arm = False
        elif not vehicle.guided_and_armed:
            raise OnboardError(
                f"the vehicle is in {mode_name(vehicle.mode)}, {'armed' if vehicle.armed else 'disarmed'}: "
                "a run starts only on a vehicle armed in GUIDED (or give --arm)"
            )
        marker = len(self.texts)
        self.set_param(PREFIX + "ENABLE", 1.0)
        found = self.wait_for(
            lambda: self._text_after(marker, r"AGV: run (\d+) started.*")
            or self._text_after(marker, r"AGV: not started: (.*)"),
            "the script did not answer AGV_ENABLE 1", timeout,
        )  # fmt: skip
        if found.group(0).startswith("AGV: not started"):
            raise OnboardError(f"the script refused to start: {found.group(1)}")
        return StartResult(int(found.group(1)), found.group(0))

    def stop(self, timeout: float = 5.0) -> str:
        """Stop the run (AGV_ENABLE 0); the script's text, or "not running" when none was."""
        self.require_script()
        marker = len(self.texts)
        self.set_param(PREFIX + "ENABLE", 0.0)
        try:
            found = self.wait_for(
                lambda: self._text_after(marker, r"AGV: run \d+ stop: .*"), "stopping", timeout
            )
        except OnboardError:
            return "not running"
        return str(found.group(0))

    def fetch_logs(self, folder: Path, newest: int = 1, remote_dir: str | None = None) -> list[Path]:
        """Download the ``newest`` dataflash logs (newest first) into ``folder``."""
        logs = remote_dir or self._folder(("APM/LOGS", "logs"))
        entries = self._list(logs)
        numbered = sorted(
            (int(e.name[:-4]), e.name, e.size_b)
            for e in entries
            if re.fullmatch(r"\d+\.BIN", e.name, re.IGNORECASE)
        )
        if not numbered:
            raise OnboardError(f"no dataflash logs in {logs} on the vehicle")
        paths = []
        for _, name, size in reversed(numbered[-newest:]):
            local = folder / name
            mavftp = self._mavftp()
            reply = mavftp.cmd_get([f"{logs}/{name}", str(local)])
            if reply.error_code == 0:
                # SITL serves about 40 kB/s over TCP; a radio link far less
                wait = max(60.0, self.timeout) + size / _FTP_RATE_MIN
                reply = mavftp.process_ftp_reply("OpenFileRO", timeout=wait)
            if reply.error_code != 0 or not local.is_file():
                raise OnboardError(
                    f"could not read {logs}/{name} ({size} bytes) over MAVLink FTP (error {reply.error_code})"
                )
            paths.append(local)
        return paths

    # -- FTP ----------------------------------------------------------------------------

    def _mavftp(self) -> Any:
        if self._ftp is None:
            mavftp = import_pymavlink("mavftp")
            with _quiet("pymavlink", "root"):
                master = _FtpMaster(self.link, self._handle)
                self._ftp = mavftp.MAVFTP(master, *self.target)
                self._ftp.ftp_settings.burst_read_size = _FTP_BURST
        return self._ftp

    def _list(self, folder: str) -> list[Any]:
        mavftp = self._mavftp()
        with _quiet("root"):
            reply = mavftp.cmd_list([folder])
        if reply.error_code != 0:
            return []
        return list(mavftp.list_result)

    def _folder(self, candidates: tuple[str, ...]) -> str:
        """The first of ``candidates`` (paths from FTP's root) that exists on the vehicle."""
        for candidate in candidates:
            head = candidate.split("/")[0]
            if any(e.name == head and e.is_dir for e in self._list("/")):
                return "/" + candidate
        raise OnboardError(f"the vehicle has none of the folders {', '.join(candidates)} (FTP root)")


@contextmanager
def _quiet(*names: str) -> Iterator[None]:
    """pymavlink's mavftp logs every step at INFO on the root logger: keep it to warnings."""
    loggers = [logging.getLogger() if n == "root" else logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(max(lg.level, logging.WARNING))
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


@contextmanager
def open_session(
    url: str, timeout: float = 10.0, system_id: int = 245, component_id: int = 190
) -> Iterator[OnboardSession]:
    """A connected :class:`OnboardSession` on ``url`` (a ground station's ids by default)."""
    with Link(url, system_id, component_id) as link:
        session = OnboardSession(link, timeout)
        session.connect()
        yield session
