"""The gateway and identify against the simulated rover, in simulated time, in one process.

The same programs as on a real link (:class:`~.gateway.Gateway`, :class:`~.identify.Identifier`,
:class:`~.simrover.SimRover`), joined by an in-memory MAVLink link on a :class:`~.simtime.SimClock`
(:mod:`.simtime`): every byte they exchange is real MAVLink 2, but nothing waits for the wall
clock, so a minute of driving takes about a second and comes out the same on every run,
whatever else the machine is doing. Tests, benchmarks and the tuner's checks use this; the
real-time path (two processes over a socket) is the same code with the wall clock.

:class:`SimWorld` holds the clock and what runs on it; :func:`simulate_gateway` and
:func:`simulate_identify` are the one-call forms.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..sim.identification import Recording
from .control import InProcessLaw, Law
from .gateway import Gateway, GatewayConfig, GatewayResult
from .identify import Identifier, IdentifyConfig
from .link import Link
from .plan import TrackingPlan
from .simrover import SimRover, SimRoverOptions
from .simtime import MemoryTransport, SimClock, Wire, memory_pair

__all__ = ["SimWorld", "SimStart", "GatewayRun", "IdentifyRun", "simulate_gateway", "simulate_identify"]

Event = tuple[float, Callable[[], Any]]
"""(simulated time s, callback): something that happens during a run (a mode change, a signal)."""


@dataclass(frozen=True)
class SimStart:
    """What a run's ``on_start`` is given before the clock runs: the world (to schedule events on),
    the rover, the program, and the program's end of the link (``transport.deliver`` puts bytes
    in the program's input; ``transport.peer.deliver`` in the rover's)."""

    world: SimWorld
    rover: SimRover
    program: Any
    transport: MemoryTransport


class SimWorld:
    """A :class:`SimClock` and the rovers, links and programs on it; close it (or use ``with``) to end them.

    Parameters
    ----------
    start : float
        The clock's first reading, s.
    """

    def __init__(self, start: float = 0.0) -> None:
        self.clock = SimClock(start)

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.clock.close()

    def rover(
        self,
        options: SimRoverOptions | None = None,
        *,
        latency: float = 0.0,
        datagrams: bool = True,
        signing_key: bytes | None = None,
        require_signing: bool = True,
        duration: float = 3600.0,
        uplink: Wire | None = None,
        downlink: Wire | None = None,
    ) -> tuple[SimRover, MemoryTransport]:
        """A simulated rover running on the clock; returns it and the far end of its link (for a client).

        ``latency`` s each way; ``datagrams`` UDP-like (else a stream); ``uplink`` a hook on what
        the client sends the rover, ``downlink`` on what the rover sends the client (:data:`~.simtime.Wire`).
        """
        near, far = memory_pair(self.clock, latency, datagrams, ("rover", "client"))
        near.wire, far.wire = downlink, uplink
        rover = SimRover(
            "sim:rover", options, signing_key, require_signing, transport=near, clock=self.clock
        )  # fmt: skip
        self.clock.spawn(lambda: rover.run(duration), "rover")
        return rover, far

    def link(
        self, transport: MemoryTransport, system_id: int = 1, component_id: int = 191,
        signing_key: bytes | None = None, require_signing: bool = True,
    ) -> Link:  # fmt: skip
        """A client's MAVLink link over ``transport`` (the far end :meth:`rover` returned)."""
        return Link(
            f"sim:{transport.name}", system_id, component_id, signing_key, require_signing,
            transport=transport, clock=self.clock,
        )  # fmt: skip

    def at(self, events: Iterable[Event]) -> None:
        """Schedule ``events`` (simulated time s, callback)."""
        for when, callback in events:
            self.clock.at(when, callback)

    def run(
        self, target: Callable[[], Any], name: str, until: float, after: float = 0.0
    ) -> tuple[Any, BaseException | None]:
        """Run ``target`` as an actor until it returns or the clock reaches ``until`` (s); (result, error).

        The rest of the world goes on ``after`` s more once it returned (a rover coming to rest).
        A program still running at ``until`` is reported as a TimeoutError (and ended with the world).
        """
        actor = self.clock.spawn(target, name)
        self.clock.run(until=until, stop=lambda: actor.done, raise_errors=False)
        if not actor.done:
            return None, TimeoutError(f"{name} still running at simulated t = {self.clock.monotonic():.3f} s")
        if after > 0.0:
            self.clock.run(until=self.clock.monotonic() + after, raise_errors=False)
        return actor.result, actor.error


@dataclass
class GatewayRun:
    """A simulated gateway run: its result (or the error it ended with), the rover, and the times."""

    result: GatewayResult | None
    error: BaseException | None
    rover: SimRover
    gateway: Gateway
    sim_time: float
    wall_time: float
    log_path: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def simulate_gateway(
    plan: TrackingPlan,
    config: GatewayConfig,
    rover: SimRoverOptions | None = None,
    *,
    law: Law | None = None,
    log_path: Path | None = None,
    events: Iterable[Event] = (),
    until: float = 600.0,
    latency: float = 0.0,
    datagrams: bool = True,
    signing_key: bytes | None = None,
    uplink: Wire | None = None,
    downlink: Wire | None = None,
    world: SimWorld | None = None,
    on_gateway: Callable[[Gateway], None] | None = None,
    after: float = 0.0,
    on_start: Callable[[SimStart], None] | None = None,
) -> GatewayRun:
    """Run the gateway on ``plan`` against a simulated rover in simulated time (at most ``until`` s).

    ``events`` happen at their simulated times (``on_gateway`` is given the gateway first, so an
    event can call its :meth:`~.gateway.Gateway.request_stop`); ``world`` an existing world to
    run in (its other rovers and programs go on), else one made and closed here; ``after`` s of
    the world once the gateway has returned (the rover coming to rest); ``on_start`` is given the
    world, the rover, the gateway and its end of the link before the clock runs (:class:`SimStart`).
    """
    own = world is None
    sim = world or SimWorld()
    started = time.perf_counter()
    try:
        vehicle, end = sim.rover(rover, latency=latency, datagrams=datagrams, signing_key=signing_key,
                                 uplink=uplink, downlink=downlink)  # fmt: skip
        link = sim.link(end, config.system_id, config.component_id, signing_key)
        the_law = law or InProcessLaw(plan.scenario)
        gateway = Gateway(link, plan, the_law, config, log_path)
        if on_gateway is not None:
            on_gateway(gateway)
        if on_start is not None:
            on_start(SimStart(sim, vehicle, gateway, end))
        sim.at(events)
        result, error = sim.run(gateway.run, "gateway", until, after)
        return GatewayRun(
            result, error, vehicle, gateway, sim.clock.monotonic(), time.perf_counter() - started, log_path
        )
    finally:
        if own:
            sim.close()


@dataclass
class IdentifyRun:
    """A simulated identify run: the recording (or the error it ended with) and the rover."""

    recording: Recording | None
    error: BaseException | None
    rover: SimRover
    identifier: Identifier
    sim_time: float
    wall_time: float


def simulate_identify(
    config: IdentifyConfig,
    rover: SimRoverOptions | None = None,
    *,
    events: Iterable[Event] = (),
    until: float = 300.0,
    latency: float = 0.0,
    datagrams: bool = True,
    uplink: Wire | None = None,
    downlink: Wire | None = None,
    world: SimWorld | None = None,
    after: float = 0.0,
    on_start: Callable[[SimStart], None] | None = None,
) -> IdentifyRun:
    """Run identify's excitation against a simulated rover in simulated time (at most ``until`` s).

    ``on_start`` as for :func:`simulate_gateway` (the program is the :class:`~.identify.Identifier`).
    """
    own = world is None
    sim = world or SimWorld()
    started = time.perf_counter()
    try:
        vehicle, end = sim.rover(
            rover, latency=latency, datagrams=datagrams, uplink=uplink, downlink=downlink
        )
        identifier = Identifier(sim.link(end, config.system_id, config.component_id), config)
        if on_start is not None:
            on_start(SimStart(sim, vehicle, identifier, end))
        sim.at(events)
        recording, error = sim.run(identifier.run, "identify", until, after)
        return IdentifyRun(recording, error, vehicle, identifier, sim.clock.monotonic(),
                           time.perf_counter() - started)  # fmt: skip
    finally:
        if own:
            sim.close()
