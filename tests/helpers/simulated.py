"""Simulated-time helpers for the MAVLink tests: the gateway and identify as the command line runs
them, a fault on the wire, events at simulated times.

Everything here runs the real programs (:class:`~agvfmu.mavlink.gateway.Gateway`,
:class:`~agvfmu.mavlink.identify.Identifier`, :class:`~agvfmu.mavlink.simrover.SimRover`) joined
by in-memory MAVLink 2 on a :class:`~agvfmu.mavlink.simtime.SimClock`
(:mod:`agvfmu.mavlink.simrun`): nothing waits for the wall clock, and a run comes out the same
on every machine and under any load.

- :func:`message_wire`: a :data:`~agvfmu.mavlink.simtime.Wire` hook that changes, drops or delays
  whole MAVLink messages (what the loopback tests' TCP relay did);
- :func:`watch`: do something once a condition holds (polled in simulated time), e.g. put a fault
  on the wire 1.5 s after the gateway engaged;
- :func:`run_actor`: a test's own client (a ground station) as an actor on the clock;
- :class:`SimCase` and :func:`run_cases`: ``agvfmu gateway --arm`` against ``agvfmu simrover``
  (the field bench's cases) in simulated time, the errors being the vehicle's own pose against
  the reference at that pose's instant (:func:`agvfmu.tools.bench.field.true_errors`);
- :func:`identify_vehicle`: ``agvfmu identify --arm --out FILE`` in simulated time.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from agvfmu.core import Response
from agvfmu.core.params import FIELD_GAINS
from agvfmu.mavlink.gateway import GatewayConfig
from agvfmu.mavlink.identify import IdentifyConfig
from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.plan import make_plan
from agvfmu.mavlink.simrover import SKID_STEER, MotionRecord, SetpointRecord, SimRoverOptions
from agvfmu.mavlink.simrun import SimWorld, simulate_gateway, simulate_identify
from agvfmu.mavlink.simtime import SimClock, Wire
from agvfmu.sim.vehiclefile import VehicleFile, load_vehicle, write_vehicle
from agvfmu.tools.bench.field import read_log, true_errors

__all__ = [
    "Rewrite", "message_wire", "watch", "run_actor", "SimCase", "SimOutcome", "run_case", "run_cases",
    "identify_vehicle", "identify_vehicles", "Identified",
]  # fmt: skip

Rewrite = Callable[[Any, float], "list[tuple[float, bytes]] | None"]
"""A message hook: (message, simulated time s) -> what to deliver instead, as (delay s, packet
bytes) pairs ([] drops it), or None to deliver it as it came."""


def message_wire(rewrite: Rewrite, forwarded: list[tuple[float, str]] | None = None) -> Wire:
    """A wire hook that hands every whole message written to ``rewrite`` (each write of a link is
    one packet); ``forwarded`` collects (simulated s, message type) of each message that went in."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True

    def wire(data: bytes, now: float) -> list[tuple[float, bytes]] | None:
        out: list[tuple[float, bytes]] = []
        changed = False
        for msg in parser.parse_buffer(data) or []:
            if forwarded is not None:
                forwarded.append((now, msg.get_type()))
            instead = rewrite(msg, now)
            if instead is None:
                out.append((0.0, bytes(msg.get_msgbuf())))
            else:
                changed = True
                out.extend(instead)
        return out if changed else None

    return wire


def watch(
    clock: SimClock, predicate: Callable[[], Any], action: Callable[[], Any], step: float = 0.001
) -> None:
    """Call ``action()`` once, at the first multiple of ``step`` s of simulated time at which
    ``predicate()`` holds (checked between the actors' turns)."""

    def check() -> None:
        if predicate():
            action()
        else:
            clock.at(clock.monotonic() + step, check)

    clock.at(clock.monotonic(), check)


def run_actor(world: SimWorld, body: Callable[[], Any], until: float = 600.0) -> Any:
    """Run ``body()`` as an actor on the world's clock (a test's client: its waits are simulated);
    returns what it returned, raises what it raised."""
    result, error = world.run(body, "test", until)
    if error is not None:
        raise error
    return result


# -- the command line's runs, in simulated time -------------------------------------------


@dataclass(frozen=True)
class SimCase:
    """``agvfmu simrover --ready-delay 0.5`` with a response, and ``agvfmu gateway --arm`` against it.

    Attributes
    ----------
    name : str
        The rover's name, for the table.
    trajectory : str
        The gateway's ``--trajectory``.
    duration, settle : float
        Reference time tracked, and the reference time after which errors count, s.
    response : Response
        The rover's (``agvfmu simrover --vehicle FILE`` of it).
    gains, vehicle : Path or None
        The gateway's ``--gains`` and ``--vehicle`` (None: the field gains, nothing known).
    predict : bool or None
        ``--predict`` / ``--no-predict`` (None: on with a vehicle file).
    label : str
        The gain set's name, for the table.
    """

    name: str
    trajectory: str
    duration: float
    settle: float
    response: Response = SKID_STEER
    gains: Path | None = None
    vehicle: Path | None = None
    predict: bool | None = None
    label: str = "default"
    ready_delay: float = 0.5


@dataclass
class SimOutcome:
    """What a case did: the gateway's result and log, the errors after ``settle`` (m), what the rover got."""

    case: SimCase
    reason: str
    fault: str | None
    left_in: str
    engaged: bool
    error: str | None = None
    """The exception the gateway ended with (its repr), None if none."""
    max_error: float = math.nan
    rms_error: float = math.nan
    rows: int = 0
    sim_time: float = 0.0
    wall_time: float = 0.0
    log: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    setpoints: list[SetpointRecord] = field(default_factory=list, repr=False)
    motion: list[MotionRecord] = field(default_factory=list, repr=False)


def gateway_config(case: SimCase) -> tuple[Any, GatewayConfig]:
    """The plan and configuration ``agvfmu gateway --trajectory T --duration D --arm [--gains G]
    [--vehicle V] [--[no-]predict]`` makes (agvfmu/cli/mavlink.py)."""
    plan = make_plan(case.trajectory, case.gains, FIELD_GAINS)
    response = load_vehicle(case.vehicle).response if case.vehicle is not None else None
    predict = response is not None if case.predict is None else case.predict
    return plan, GatewayConfig(duration=case.duration, arm=True, response=response, predict=predict)


def run_case(case: SimCase, workdir: Path) -> SimOutcome:
    """Run one case in simulated time; the flight log read back and the errors measured as the bench does."""
    plan, config = gateway_config(case)
    log_path = Path(workdir) / f"{abs(hash(case)) % 10**10}.csv"
    rover = SimRoverOptions(ready_delay=case.ready_delay, response=case.response)
    run = simulate_gateway(plan, config, rover, log_path=log_path, until=case.duration + 120.0, after=1.0)
    result = run.result
    outcome = SimOutcome(
        case,
        reason=result.reason if result is not None else f"error: {run.error}",
        fault=result.fault if result is not None else None,
        left_in=result.left_in if result is not None else "",
        engaged=bool(result and result.engaged),
        error=None if run.error is None else repr(run.error),
        sim_time=run.sim_time,
        wall_time=run.wall_time,
        setpoints=list(run.rover.setpoints),
        motion=list(run.rover.motion),
    )
    log = read_log(log_path) if log_path.exists() else {}
    outcome.log = log
    if log and np.any(log["state"] == "tracking"):
        when, error = true_errors(log)
        after = error[when > case.settle]
        outcome.rows = int(after.size)
        if after.size:
            outcome.max_error = float(after.max())
            outcome.rms_error = float(np.sqrt(np.mean(after**2)))
    return outcome


def _run_case_in(args: tuple[SimCase, Path]) -> SimOutcome:
    return run_case(*args)


def run_cases(cases: Sequence[SimCase], workdir: Path, jobs: int | None = None) -> list[SimOutcome]:
    """Run the cases, in order; ``jobs`` processes at a time (default: one per core, at most 2).

    Each case is deterministic, so running them side by side changes nothing but the wall time.
    """
    jobs = min(2, os.cpu_count() or 1) if jobs is None else jobs
    if jobs <= 1 or len(cases) <= 1:
        return [run_case(case, workdir) for case in cases]
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        return list(pool.map(_run_case_in, [(case, Path(workdir)) for case in cases]))


@dataclass
class Identified:
    """``agvfmu identify --arm --out FILE`` in simulated time: the file written and what it printed."""

    path: Path
    vehicle: VehicleFile
    """The vehicle file, read back."""
    table: list[tuple[str, str, str]]
    """The rows of the table the command prints (parameter, value, standard error)."""
    notes: list[str]
    car_like: bool
    speed: float
    yaw_rate: float
    """The excitation's top speed and yaw rate (the config's, capped at the vehicle's limits)."""
    sim_time: float
    drive_wall: float
    fit_wall: float
    """Wall s of the simulated drive, and of the fit."""
    left_in: tuple[int, bool]
    """The rover's (mode, armed) at the end."""


def identify_vehicle(
    options: SimRoverOptions, out: Path, config: IdentifyConfig | None = None, until: float = 300.0
) -> Identified:
    """Identify a simulated rover as the command does: drive, fit, write the vehicle file, read it back."""
    from agvfmu.sim.identification import identify_response

    run = simulate_identify(config or IdentifyConfig(arm=True), options, until=until, after=0.5)
    if run.error is not None:
        raise run.error
    assert run.recording is not None
    started = time.perf_counter()
    found = identify_response(run.recording)
    fit_wall = time.perf_counter() - started
    speed, yaw_rate = run.identifier.speed, run.identifier.yaw_rate
    source = f"agvfmu identify (simulated) --speed {speed:g} --yaw-rate {yaw_rate:g}"
    write_vehicle(out, found.vehicle_file(name="", source=source))
    return Identified(
        Path(out), load_vehicle(out), list(found.table()), list(found.notes), bool(found.car_like), speed,
        yaw_rate, run.sim_time, run.wall_time, fit_wall, run.rover.state,
    )  # fmt: skip


def _identify_in(args: tuple[SimRoverOptions, Path, IdentifyConfig | None]) -> Identified:
    return identify_vehicle(*args)


def identify_vehicles(
    runs: Sequence[tuple[SimRoverOptions, Path]],
    config: IdentifyConfig | None = None,
    jobs: int | None = None,
) -> list[Identified]:
    """:func:`identify_vehicle` of each (rover, file), ``jobs`` processes at a time (default: one per
    core, at most 2); in order."""
    jobs = min(2, os.cpu_count() or 1) if jobs is None else jobs
    if jobs <= 1 or len(runs) <= 1:
        return [identify_vehicle(options, out, config) for options, out in runs]
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        return list(pool.map(_identify_in, [(options, Path(out), config) for options, out in runs]))
