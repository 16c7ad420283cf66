"""What the gateway knows of the vehicle, and the commands that prepare it and leave it.

The vehicle is the first system whose HEARTBEAT says it is an autopilot of a vehicle (not a
ground station, companion computer, gimbal or ADS-B receiver); from then on only its messages
count. Its HEARTBEAT gives the mode and the armed flag (and the time it was last heard),
STATUSTEXT what it says (MAVLink 2 chunks joined; a chunked text whose last chunk is a full
50 characters is shown once no further chunk came for :data:`CHUNK_WAIT` s), PARAM_VALUE its
limits (:data:`PARAMETERS`: WP_SPEED and ATC_STR_RAT_MAX), and COMMAND_ACK whether it took the
mode change and the arming. A refused arm is reported with the vehicle's own reason, the
"Arm: ..." or "PreArm: ..." STATUSTEXT that ArduPilot sends just after the COMMAND_ACK
(waited for :data:`REASON_WAIT` s; one just before it counts too).
:meth:`VehicleTracker.poll` is the periodic work: the parameters asked for, GUIDED asked for
and then arming, once a second, and the timeouts. :meth:`VehicleTracker.exit_command` is what
undoes the gateway's own changes when it ends.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass
from typing import Any

from ..errors import AgvfmuError
from .ardupilot import GUIDED, HOLD, command_long, mode_name
from .link import mavlink

__all__ = [
    "GatewayError", "OnExit", "VehicleTracker", "is_vehicle_heartbeat",
    "PARAMETERS", "CHUNK_WAIT", "REASON_WAIT",
]  # fmt: skip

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
_REFUSAL_PREFIXES = ("Arm", "PreArm")  # ArduPilot's arming checks say why in texts starting so

PARAMETERS = ("WP_SPEED", "ATC_STR_RAT_MAX")
"""The vehicle's limits read with PARAM_REQUEST_READ: speed m/s, turn rate deg/s."""
CHUNK_WAIT = 0.5
"""s: a chunked STATUSTEXT with no further chunk this long is complete."""
REASON_WAIT = 1.0
"""s: how long after a refused COMMAND_ACK the vehicle's reason is waited for (and before it, looked back)."""


class OnExit(enum.Enum):
    """What the gateway leaves the vehicle in when it ends (after its zero setpoints)."""

    HOLD = "hold"
    """HOLD, if the gateway itself switched the vehicle to GUIDED or armed it and it is still GUIDED."""
    STAY = "stay"
    """As it is."""
    DISARM = "disarm"
    """Disarmed, if it is armed and still GUIDED (a person's other mode is never overruled)."""


@dataclass(frozen=True)
class _Refusal:
    what: str
    result: int
    arrival: float


@dataclass
class _Chunks:
    parts: list[str]
    severity: int
    last: float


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
        self.params: dict[str, float] = {}
        """The :data:`PARAMETERS` the vehicle answered, by name."""
        self.last_text = ""
        self.refusal = ""
        """The latest refusal of GUIDED or arming as reported (with the vehicle's reason if it gave one)."""
        self.switched_to_guided = False
        """The gateway's own DO_SET_MODE GUIDED was accepted."""
        self.armed_by_gateway = False
        """The gateway's own arming was accepted."""
        self._identified_at = math.inf
        self._text_chunks: dict[int, _Chunks] = {}
        self._param_tries = dict.fromkeys(PARAMETERS, 0)
        self._param_sent = -math.inf
        self._arm_sent = -math.inf
        self._asked_guided = self._asked_arm = False
        self._asking = "GUIDED"  # what the latest mode or arming command asked for, for messages
        self.acks: dict[int, int] = {}
        """The latest COMMAND_ACK result of each mode or arming command, by command id."""
        self._refused: _Refusal | None = None
        self._refusal_text: tuple[str, float] | None = None  # the latest "Arm: ..." text, its arrival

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

    @property
    def wp_speed(self) -> float | None:
        """The vehicle's WP_SPEED, m/s, once it answered."""
        return self.params.get("WP_SPEED")

    @property
    def turn_rate_max(self) -> float | None:
        """The vehicle's ATC_STR_RAT_MAX, deg/s (0 = none), once it answered."""
        return self.params.get("ATC_STR_RAT_MAX")

    def param_settled(self, name: str, now: float) -> bool:
        """Whether parameter ``name`` was answered, or asked its last time over 1 s before ``now``."""
        return name in self.params or (
            self._param_tries[name] >= _PARAM_TRIES and now - self._param_sent >= _COMMAND_INTERVAL
        )

    def heartbeat_age(self, now: float) -> float:
        """s since the vehicle's latest HEARTBEAT (inf before the first)."""
        return now - self.last_heartbeat

    def handle(self, msg: Any, arrival: float) -> None:
        """A message from the vehicle: HEARTBEAT, STATUSTEXT, PARAM_VALUE, COMMAND_ACK; others ignored."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._heartbeat(int(msg.custom_mode), int(msg.base_mode), arrival)
        elif kind == "STATUSTEXT":
            text = self._statustext(
                str(msg.text).rstrip("\x00"), int(getattr(msg, "id", 0)), int(msg.severity), arrival
            )
            if text is not None:
                self._said(text, int(msg.severity), arrival)
        elif kind == "PARAM_VALUE" and str(msg.param_id).rstrip("\x00") in PARAMETERS:
            name = str(msg.param_id).rstrip("\x00")
            if name not in self.params:
                log.info(
                    "vehicle %s = %.4g %s", name, msg.param_value, "m/s" if name == "WP_SPEED" else "deg/s"
                )
            self.params[name] = float(msg.param_value)
        elif kind == "COMMAND_ACK" and msg.command in _ARMING_COMMANDS:
            self.acks[int(msg.command)] = int(msg.result)
            arming = msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
            if msg.result == mavlink.MAV_RESULT_ACCEPTED:
                # the exit's HOLD or disarming taken: the vehicle is in it now, before a HEARTBEAT says so
                if self._asking == "HOLD" and not arming:
                    self.mode = HOLD
                elif self._asking == "disarmed" and arming:
                    self.armed = False
                elif arming and self._asked_arm and self._asking == "arming":
                    # taken: armed now (ArduPilot acknowledges once armed), before a HEARTBEAT says so
                    self.armed_by_gateway = self.armed = True
                elif not arming and self._asked_guided and self._asking == "GUIDED":
                    # taken: in GUIDED now; the next step (arming) need not wait for the next HEARTBEAT
                    self.switched_to_guided = True
                    self.mode = GUIDED
                    self._arm_sent = -math.inf
            else:
                self._refused = _Refusal(self._asking, int(msg.result), arrival)

    def _said(self, text: str, severity: int, arrival: float) -> None:
        self.last_text = text
        level = logging.WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO
        log.log(level, "vehicle says: %s", text)
        if text.startswith(_REFUSAL_PREFIXES):
            self._refusal_text = (text, arrival)
            if self._refused is not None:
                self._report_refusal(text)

    def _report_refusal(self, reason: str | None) -> None:
        refused = self._refused
        assert refused is not None
        self.refusal = f"vehicle refused {refused.what} (result {refused.result})" + (
            f": {reason}" if reason else ", no reason given"
        )
        log.warning("%s", self.refusal)
        self._refused = None

    def _heartbeat(self, custom_mode: int, base_mode: int, arrival: float) -> None:
        self.last_heartbeat = arrival
        if custom_mode != self.mode and self.mode is not None:
            log.info("vehicle mode %s -> %s", mode_name(self.mode), mode_name(custom_mode))
            # an acknowledgement may be lost: the change the gateway asked for is its own too
            self.switched_to_guided |= custom_mode == GUIDED and self._asked_guided
        self.mode = custom_mode
        armed = bool(base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if armed != self.armed:
            log.info("vehicle %s", "armed" if armed else "disarmed")
            self.armed_by_gateway |= armed and self._asked_arm
        self.armed = armed

    def _statustext(self, text: str, chunk_id: int, severity: int, arrival: float) -> str | None:
        """The whole text, joining MAVLink 2 chunks (same id; the last is short); None while incomplete.

        A text whose length is a multiple of 50 has no short last chunk: :meth:`poll` completes
        it once no chunk came for :data:`CHUNK_WAIT` s.
        """
        if chunk_id == 0:
            return text
        chunks = self._text_chunks.setdefault(chunk_id, _Chunks([], severity, arrival))
        chunks.parts.append(text)
        chunks.last = arrival
        if len(text) == _TEXT_CHUNK and len(chunks.parts) < _TEXT_CHUNKS_MAX:
            return None
        del self._text_chunks[chunk_id]
        return "".join(chunks.parts)

    def _expire(self, now: float) -> None:
        """Complete the chunked texts no chunk came for, and report refusals no reason came for."""
        for chunk_id, chunks in list(self._text_chunks.items()):
            if now - chunks.last >= CHUNK_WAIT:
                del self._text_chunks[chunk_id]
                self._said("".join(chunks.parts), chunks.severity, chunks.last)
        refused = self._refused
        if refused is not None and now - refused.arrival >= REASON_WAIT:
            before = self._refusal_text
            recent = before is not None and 0.0 <= refused.arrival - before[1] <= REASON_WAIT
            self._report_refusal(before[0] if recent and before is not None else None)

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
        self._expire(now)
        if self.system is None:
            if now - self.started > self.connect_timeout:
                raise GatewayError(
                    f"no HEARTBEAT from a vehicle on {self.where} within {self.connect_timeout:g} s"
                )
            return []
        out = []
        asked = [n for n in PARAMETERS if n not in self.params and self._param_tries[n] < _PARAM_TRIES]
        if asked and now - self._param_sent >= _COMMAND_INTERVAL:
            for name in asked:
                out.append(mavlink.MAVLink_param_request_read_message(*self.system, name.encode(), -1))
                self._param_tries[name] += 1
            self._param_sent = now
        if self.arm and prepare and not self.guided_and_armed:
            if now - self._identified_at > self.arm_timeout:
                said = self.refusal or (f"it said: {self.last_text}" if self.last_text else "")
                raise GatewayError(
                    f"the vehicle did not enter GUIDED and arm within {self.arm_timeout:g} s"
                    + (f" ({said})" if said else "")
                )
            if now - self._arm_sent >= _COMMAND_INTERVAL:
                if self.mode != GUIDED:
                    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    out.append(command_long(self.system, mavlink.MAV_CMD_DO_SET_MODE, flags, GUIDED))
                    self._asked_guided, self._asking = True, "GUIDED"
                else:
                    out.append(command_long(self.system, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
                    self._asked_arm, self._asking = True, "arming"
                self._arm_sent = now
        return out

    def exit_command(self, on_exit: OnExit) -> tuple[str, Any] | None:
        """What to send when the gateway ends, and the state it asks for (``"HOLD"``, ``"disarmed"``).

        Only what the gateway itself did is undone, and only while the vehicle is still in
        GUIDED: a person's (or a failsafe's) mode change stands. None when nothing is to be sent.
        """
        if self.system is None or self.mode != GUIDED or on_exit is OnExit.STAY:
            return None
        if on_exit is OnExit.HOLD and (self.switched_to_guided or self.armed_by_gateway):
            flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            wanted, message = "HOLD", command_long(self.system, mavlink.MAV_CMD_DO_SET_MODE, flags, HOLD)
        elif on_exit is OnExit.DISARM and self.armed:
            wanted, message = "disarmed", command_long(self.system, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        else:
            return None
        self._asking = wanted
        self.acks.pop(int(message.command), None)
        return wanted, message

    def exit_done(self, wanted: str, command: int) -> bool:
        """Whether the vehicle took what :meth:`exit_command` asked (its ACK or its HEARTBEAT says so)."""
        if self.acks.get(command) == mavlink.MAV_RESULT_ACCEPTED:
            return True
        return self.mode == HOLD if wanted == "HOLD" else not self.armed
