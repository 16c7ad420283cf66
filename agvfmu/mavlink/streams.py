"""Stream-rate negotiation: MAV_CMD_SET_MESSAGE_INTERVAL down a ladder of rates.

The pose streams (LOCAL_POSITION_NED, ATTITUDE) are asked for one after the other at the
wanted rate; a stream the vehicle DENIES (ArduPilot denies what its scheduler cannot keep) is
asked again at the next lower rate of :data:`RATE_LADDER`; an unanswered request is repeated
every ``retry_interval`` s, ``max_tries`` times, and then given up (the vehicle's own rate is
used). The COMMAND_ACK of SET_MESSAGE_INTERVAL does not say which message it is for (ArduPilot
fills neither ``result_param2`` nor anything else with it), so one request is in flight at a
time and an ACK is the answer to it only while it is in flight: an ACK when none is (a late
answer to a repeated request that was already answered, or given up) is ignored, and after a
request that went out more than once the next one waits ``retry_interval`` s after its last
try, so that no late answer to it can be taken for the next one's.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from .ardupilot import command_long
from .link import mavlink

__all__ = ["RATE_LADDER", "POSE_STREAMS", "Stream", "StreamRateNegotiator"]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

RATE_LADDER = (50.0, 40.0, 25.0, 20.0, 10.0, 5.0, 2.0, 1.0)
"""Hz: the rates tried below the wanted one, highest first."""


@dataclass(frozen=True)
class Stream:
    """A message stream to ask for: its MAVLink id and name."""

    msg_id: int
    name: str


POSE_STREAMS = (
    Stream(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED"),
    Stream(mavlink.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE"),
)


@dataclass
class _Request:
    stream: Stream
    rates: list[float]
    sent_at: float = -math.inf
    tries: int = 0
    unanswered: int = 0  # tries at the current rate not answered yet


@dataclass
class StreamRateNegotiator:
    """Asks for ``streams`` at ``rate`` Hz, falling back down the ladder on DENIED.

    Attributes
    ----------
    accepted_rate : float or None
        The lowest rate the vehicle accepted for any of the streams, Hz (None until one was).
    """

    rate: float
    streams: Sequence[Stream] = POSE_STREAMS
    ladder: Sequence[float] = RATE_LADDER
    retry_interval: float = 1.0
    max_tries: int = 5
    accepted_rate: float | None = None
    _requests: list[_Request] = field(default_factory=list, init=False, repr=False)
    _quiet_until: float = field(default=-math.inf, init=False, repr=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0.0):
            raise ValueError(f"rate must be > 0, got {self.rate!r}")
        rates = [self.rate] + [r for r in self.ladder if r < self.rate]
        self._requests = [_Request(stream, list(rates)) for stream in self.streams]

    @property
    def pending(self) -> bool:
        """Whether some stream is still being negotiated."""
        return bool(self._requests)

    def poll(self, now: float, target: tuple[int, int]) -> list[Any]:
        """What to send at ``now`` (monotonic s) to the vehicle (system, component): 0 or 1 message."""
        if not self._requests or now < self._quiet_until:
            return []
        request = self._requests[0]
        if now - request.sent_at < self.retry_interval:
            return []
        if request.tries >= self.max_tries:
            log.warning("no answer to the %s rate request; going on without it", request.stream.name)
            self._next(now, request)
            return []
        interval_us = 1e6 / request.rates[0]
        message = command_long(
            target, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, request.stream.msg_id, interval_us,
            confirmation=request.tries,
        )  # fmt: skip
        request.sent_at, request.tries = now, request.tries + 1
        request.unanswered += 1
        return [message]

    def on_ack(self, result: int, now: float) -> bool:
        """The vehicle's COMMAND_ACK result for MAV_CMD_SET_MESSAGE_INTERVAL, arrived at ``now`` (s).

        Returns whether it was taken as the answer to the request in flight (False: ignored).
        """
        request = self._requests[0] if self._requests else None
        if request is None or request.unanswered == 0 or now < self._quiet_until:
            log.debug("COMMAND_ACK of SET_MESSAGE_INTERVAL with no request in flight: ignored")
            return False
        request.unanswered -= 1
        rate = request.rates[0]
        if result == mavlink.MAV_RESULT_ACCEPTED:
            log.info("vehicle streams %s at %g Hz", request.stream.name, rate)
            previous = self.accepted_rate
            self.accepted_rate = rate if previous is None else min(rate, previous)
            self._next(now, request)
            return True
        request.rates.pop(0)
        log.warning("vehicle refused %s at %g Hz (result %d)", request.stream.name, rate, result)
        if request.rates:
            self._quiet(now, request)
            request.sent_at, request.tries, request.unanswered = -math.inf, 0, 0  # the next rate
        else:
            log.warning("vehicle accepts no rate for %s; using what it sends", request.stream.name)
            self._next(now, request)
        return True

    def _quiet(self, now: float, request: _Request) -> None:
        """After a request with answers still out, ask nothing (and take no ACK) for a retry interval."""
        if request.unanswered > 0:
            self._quiet_until = max(now, request.sent_at + self.retry_interval)

    def _next(self, now: float, request: _Request) -> None:
        self._quiet(now, request)
        self._requests.pop(0)
        if self._requests:
            self._requests[0].sent_at, self._requests[0].tries = -math.inf, 0
