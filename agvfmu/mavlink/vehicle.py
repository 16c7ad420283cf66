"""What the gateway knows of the vehicle, and the commands that prepare it.

The vehicle is the first system whose HEARTBEAT says it is an autopilot of a vehicle (not a
ground station, companion computer, gimbal or ADS-B receiver); from then on only its messages
count. Its HEARTBEAT gives the mode and the armed flag (and the time it was last heard),
STATUSTEXT what it says (MAVLink 2 chunks joined), PARAM_VALUE its WP_SPEED, and COMMAND_ACK
whether it took the mode change and the arming. :meth:`VehicleTracker.poll` is the periodic
work: WP_SPEED asked for, GUIDED asked for and then arming, once a second, and the timeouts.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from ..errors import AgvfmuError
from .ardupilot import GUIDED, command_long, mode_name
from .link import mavlink

__all__ = ["GatewayError", "VehicleTracker", "is_vehicle_heartbeat"]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

_NO_VEHICLE_TYPES = (
    mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_TYPE_ADSB,
)  # fmt: skip
_ARMING_COMMANDS = (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE)
_COMMAND_INTERVAL = 1.0  # s between repeated mode, arming and parameter requests
_PARAM_TRIES = 3
_TEXT_CHUNK = 50  # bytes of a STATUSTEXT's text; a chunked text ends with a shorter chunk
_TEXT_CHUNKS_MAX = 8


class GatewayError(AgvfmuError, RuntimeError):
    """The gateway cannot go on: no vehicle, a vehicle that will not arm, a broken link."""


def is_vehicle_heartbeat(autopilot: int, mav_type: int) -> bool:
    """Whether a HEARTBEAT's autopilot and type say it comes from a vehicle's autopilot."""
    return autopilot != mavlink.MAV_AUTOPILOT_INVALID and mav_type not in _NO_VEHICLE_TYPES


class VehicleTracker:
    """The vehicle's identity and state, and the requests that put it in GUIDED and armed.

    Parameters
    ----------
    started : float
        monotonic s at which the gateway started (the connect timeout counts from it).
    where : str
        The link's name, for messages.
    arm : bool
        Ask for GUIDED and arming (retrying while the vehicle refuses).
    connect_timeout, arm_timeout : float
        s: give up when no vehicle heartbeat came since ``started``, or when the vehicle is not
        GUIDED and armed this long after it was first heard.
    """

    def __init__(
        self, started: float, where: str, arm: bool = False, connect_timeout: float = 10.0,
        arm_timeout: float = 90.0,
    ) -> None:  # fmt: skip
        self.started = started
        self.where = where
        self.arm = arm
        self.connect_timeout = connect_timeout
        self.arm_timeout = arm_timeout
        self.system: tuple[int, int] | None = None
        """(system id, component id) of the vehicle, once heard."""
        self.mode: int | None = None
        self.armed = False
        self.last_heartbeat = -math.inf
        """monotonic s of the vehicle's latest HEARTBEAT."""
        self.wp_speed: float | None = None
        """The vehicle's WP_SPEED, m/s, once it answered."""
        self.last_text = ""
        self._identified_at = math.inf
        self._text_chunks: dict[int, list[str]] = {}
        self._param_tries = 0
        self._param_sent = -math.inf
        self._arm_sent = -math.inf

    # -- what comes in --------------------------------------------------------------------

    def identify(self, source: tuple[int, int], autopilot: int, mav_type: int, arrival: float) -> bool:
        """A HEARTBEAT from ``source`` at ``arrival``: the vehicle if it is the first from one."""
        if self.system is None and is_vehicle_heartbeat(autopilot, mav_type):
            self.system = source
            self._identified_at = arrival
            log.info("vehicle: system %d component %d, type %d", *source, mav_type)
        return self.system == source

    @property
    def guided_and_armed(self) -> bool:
        return self.mode == GUIDED and self.armed

    def heartbeat_age(self, now: float) -> float:
        """s since the vehicle's latest HEARTBEAT (inf before the first)."""
        return now - self.last_heartbeat

    def handle(self, msg: Any, arrival: float) -> None:
        """A message from the vehicle: HEARTBEAT, STATUSTEXT, PARAM_VALUE, COMMAND_ACK; others ignored."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._heartbeat(int(msg.custom_mode), int(msg.base_mode), arrival)
        elif kind == "STATUSTEXT":
            text = self._statustext(str(msg.text).rstrip("\x00"), int(getattr(msg, "id", 0)))
            if text is not None:
                self.last_text = text
                level = logging.WARNING if msg.severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO
                log.log(level, "vehicle says: %s", text)
        elif kind == "PARAM_VALUE" and str(msg.param_id).rstrip("\x00") == "WP_SPEED":
            if self.wp_speed is None:
                log.info("vehicle WP_SPEED = %.3g m/s", msg.param_value)
            self.wp_speed = float(msg.param_value)
        elif kind == "COMMAND_ACK" and msg.command in _ARMING_COMMANDS:
            if msg.result != mavlink.MAV_RESULT_ACCEPTED:
                what = "arming" if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM else "GUIDED"
                said = f": {self.last_text}" if self.last_text else ""
                log.warning("vehicle refused %s (result %d)%s", what, msg.result, said)

    def _heartbeat(self, custom_mode: int, base_mode: int, arrival: float) -> None:
        self.last_heartbeat = arrival
        if custom_mode != self.mode and self.mode is not None:
            log.info("vehicle mode %s -> %s", mode_name(self.mode), mode_name(custom_mode))
        self.mode = custom_mode
        armed = bool(base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if armed != self.armed:
            log.info("vehicle %s", "armed" if armed else "disarmed")
        self.armed = armed

    def _statustext(self, text: str, chunk_id: int) -> str | None:
        """The whole text, joining MAVLink 2 chunks (same id; the last is short); None while incomplete."""
        if chunk_id == 0:
            return text
        parts = self._text_chunks.setdefault(chunk_id, [])
        parts.append(text)
        if len(text) == _TEXT_CHUNK and len(parts) < _TEXT_CHUNKS_MAX:
            return None
        del self._text_chunks[chunk_id]
        return "".join(parts)

    # -- periodic work ----------------------------------------------------------------------

    def poll(self, now: float, prepare: bool = True) -> list[Any]:
        """The requests to send at ``now`` (monotonic s).

        ``prepare``: ask for GUIDED and arming (when ``arm``) while the vehicle is not both;
        the gateway stops asking once it has engaged, so a pilot's later change stands.

        Raises
        ------
        GatewayError
            No vehicle heartbeat within the connect timeout, or (``arm``) not GUIDED and armed
            within the arm timeout.
        """
        if self.system is None:
            if now - self.started > self.connect_timeout:
                raise GatewayError(
                    f"no HEARTBEAT from a vehicle on {self.where} within {self.connect_timeout:g} s"
                )
            return []
        out = []
        if self.wp_speed is None and self._param_tries < _PARAM_TRIES:
            if now - self._param_sent >= _COMMAND_INTERVAL:
                out.append(mavlink.MAVLink_param_request_read_message(*self.system, b"WP_SPEED", -1))
                self._param_sent, self._param_tries = now, self._param_tries + 1
        if self.arm and prepare and not self.guided_and_armed:
            if now - self._identified_at > self.arm_timeout:
                raise GatewayError(
                    f"the vehicle did not enter GUIDED and arm within {self.arm_timeout:g} s"
                    + (f" (it said: {self.last_text})" if self.last_text else "")
                )
            if now - self._arm_sent >= _COMMAND_INTERVAL:
                if self.mode != GUIDED:
                    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    out.append(command_long(self.system, mavlink.MAV_CMD_DO_SET_MODE, flags, GUIDED))
                else:
                    out.append(command_long(self.system, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
                self._arm_sent = now
        return out
