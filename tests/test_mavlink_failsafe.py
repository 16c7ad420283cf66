"""Faults end the run, in simulated time against the simulated rover: nonsense poses (NaN, inf, a
1 km jump) and law outputs, divergence, a heading lost after convergence, commands pinned at
their limits; and what the vehicle is left in (HOLD, as it was, disarmed; a person's mode kept).

The bad poses are put on the wire between the rover and the gateway (a hook on the in-memory
link's downlink, :func:`tests.helpers.simulated.message_wire`): the gateway, its law (in-process
or the FMU) and the rover are the real ones; events (a person's mode change, a stop request,
poses cut) happen at simulated times after the gateway engaged.
"""

import csv
import logging
import math

import pytest

from agvfmu.core import Response, TrackerOutput
from agvfmu.mavlink.ardupilot import GUIDED, HOLD, MANUAL, Setpoint
from agvfmu.mavlink.control import FMULaw, InProcessLaw, Limits, body_setpoint
from agvfmu.mavlink.gateway import GatewayConfig, OnExit
from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.plan import make_plan
from agvfmu.mavlink.safety import FINAL_STOP_SETPOINTS
from agvfmu.mavlink.simrover import SimRoverOptions
from agvfmu.mavlink.simrun import simulate_gateway
from tests.helpers.loopback import packet
from tests.helpers.simulated import message_wire, watch

FIELD = "[tracker]\nk1 = 0.5\nk2 = 1.0\nk3 = 4.0\nk4 = 3.0\n"
QUICK = SimRoverOptions(ready_delay=0.3, response=Response(speed_dead_time=0.1, yaw_dead_time=0.05))


def gains_file(tmp_path, text=FIELD):
    path = tmp_path / "gains.toml"
    path.write_text('name = "gains"\n' + text)
    return path


def corrupt_poses(after, change):
    """A message hook: from ``after[0]`` (simulated s) on, LOCAL_POSITION_NED / ATTITUDE changed by
    ``change``; ``after[1]`` is set to the time of the first changed one."""

    def rewrite(msg, now):
        if after[0] is None or now < after[0]:
            return None
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED" and ("north" in change or "east" in change):
            x, y = change.get("north", lambda v: v)(msg.x), change.get("east", lambda v: v)(msg.y)
            new = mavlink.MAVLink_local_position_ned_message(
                msg.time_boot_ms, x, y, msg.z, msg.vx, msg.vy, 0.0
            )
        elif kind == "ATTITUDE" and "yaw" in change:
            yaw = change.get("yaw", lambda v: v)(msg.yaw)
            new = mavlink.MAVLink_attitude_message(msg.time_boot_ms, 0.0, 0.0, yaw, 0.0, 0.0, msg.yawspeed)
        else:
            return None
        after[1] = after[1] or now  # the first corrupted pose on the wire
        return [(0.0, packet(new, msg.get_srcSystem(), msg.get_srcComponent()))]

    return rewrite


def after_engaging(start, delay, action):
    """Schedule ``action()`` ``delay`` s (simulated) after the gateway of a run engaged (seen to 1 ms)."""
    clock, gateway = start.world.clock, start.program
    watch(clock, lambda: gateway._result.engaged, lambda: clock.at(clock.monotonic() + delay, action))


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    """A plan with gains that converge on the quick rover (the tuner's kind of gains)."""
    path = tmp_path_factory.mktemp("failsafe") / "gains.toml"
    path.write_text('name = "field"\n' + FIELD)
    return make_plan("arc v=0.3 omega=0.2", path)


def run_library(plan, law_factory, rewrite_change=None, corrupt_at=1.5, rover=QUICK, duration=6.0):
    """A gateway run over an in-memory stream; the bad poses start ``corrupt_at`` s after engaging."""
    when = [None, None]
    law = law_factory(plan.scenario)

    def corrupt_from_then(start):
        clock = start.world.clock
        after_engaging(start, corrupt_at, lambda: when.__setitem__(0, clock.monotonic()))

    try:
        downlink = message_wire(corrupt_poses(when, rewrite_change)) if rewrite_change is not None else None
        run = simulate_gateway(
            plan, GatewayConfig(duration=duration, arm=True), rover, law=law, datagrams=False,
            downlink=downlink, on_start=corrupt_from_then, until=duration + 30.0, after=0.3,
        )  # fmt: skip
    finally:
        law.close()
    assert run.error is None, run.error
    assert run.result.engaged, "never engaged"
    return run.result, run.rover, when[1]


def assert_stopped_after(sim, t_bad):
    """None of the rover's setpoints is non-finite, and it was stopped at once after the first bad pose:
    the bad pose reached the gateway when it went out (no latency), so the setpoint it gave, and
    every one after it, is a zero; and there are the final ones."""
    assert all(math.isfinite(s.vx) and math.isfinite(s.yaw_rate) for s in sim.setpoints)
    after = [s for s in sim.setpoints if s.time >= t_bad]
    assert after and all(s.vx == 0.0 and s.yaw_rate == 0.0 for s in after), after[:3]
    assert after[0].time == pytest.approx(t_bad, abs=1e-9)  # the stop went out at once
    assert len(after) == 1 + FINAL_STOP_SETPOINTS  # the bad pose's tick's zero, then the final stop


BAD_POSES = {
    "nan north": ({"north": lambda v: math.nan}, "pose not finite: y (north) = nan m"),
    "inf yaw": ({"yaw": lambda v: math.inf}, "pose not finite: heading (yaw) = nan rad"),
    "1 km jump": ({"east": lambda v: v + 1000.0}, "pose jumped 1e+03 m in "),
}


@pytest.mark.parametrize("bad", list(BAD_POSES))
def test_a_bad_pose_is_a_named_stop_with_zero_setpoints(field, bad):
    change, reason = BAD_POSES[bad]
    result, sim, t_bad = run_library(field, InProcessLaw, change)
    assert t_bad is not None
    assert result.fault is not None and result.fault.startswith(reason), result.fault
    assert result.reason == result.fault
    assert_stopped_after(sim, t_bad)
    assert sim.mode == HOLD  # the gateway had set GUIDED and armed it: --on-exit hold


@pytest.mark.build
def test_the_fmu_law_gives_the_same_stop_as_the_in_process_law(field, fmu_dir):
    change, reason = BAD_POSES["nan north"]
    fmu = fmu_dir / "AGVTracker.fmu"
    result, sim, t_bad = run_library(field, lambda scenario: FMULaw(fmu, scenario), change)
    assert result.fault == reason
    assert_stopped_after(sim, t_bad)


class NaNLaw(InProcessLaw):
    """The in-process law, whose 40th evaluation comes out NaN (an FMU or a bug could)."""

    calls = 0

    def __call__(self, reference, pose):
        self.calls += 1
        out = super().__call__(reference, pose)
        return out._replace(omega_left=math.nan) if self.calls >= 40 else out


def test_a_non_finite_law_output_is_a_named_stop_and_never_a_setpoint(field):
    result, sim, _ = run_library(field, NaNLaw, None, duration=5.0)
    assert result.fault == "law output not finite: omega_left=nan"
    moving = [s for s in sim.setpoints if s.vx != 0.0]
    assert len(moving) == 39
    assert all(s.vx == 0.0 and s.yaw_rate == 0.0 for s in sim.setpoints if s.time > moving[-1].time)
    assert all(math.isfinite(s.vx) and math.isfinite(s.yaw_rate) for s in sim.setpoints)


def test_setpoints_refuse_non_finite_values():
    with pytest.raises(ValueError, match="finite"):
        Setpoint(math.nan, 0.0)
    with pytest.raises(ValueError, match="finite"):
        Setpoint(0.0, math.inf)
    out = TrackerOutput(math.inf, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, False)
    with pytest.raises(ValueError, match="not finite: omega_left=inf"):
        body_setpoint(out, make_plan("line v=0.3").scenario.tracker_vehicle(), Limits(1.0, 1.0))


def test_a_heading_lost_after_convergence_ends_the_run(field):
    # the relay turns every heading by 1.5 rad 3 s after engaging (the position stays right)
    turned = {"yaw": lambda v: v + 1.5}
    result, sim, t_bad = run_library(field, InProcessLaw, turned, corrupt_at=3.0, duration=8.0)
    assert result.fault is not None and result.fault.startswith("heading error "), result.fault
    assert result.fault.endswith("rad after convergence (max 1 rad)")
    assert_stopped_after(sim, t_bad)


UNSTABLE = SimRoverOptions(
    ready_delay=0.3, response=Response(speed_dead_time=0.35, yaw_dead_time=0.35, speed_lag=0.2, yaw_lag=0.2)
)
PAPER = "[tracker]\nk1 = 1.0\nk2 = 1.0\nk3 = 25.0\nk4 = 5.0\n"  # the paper's gains: unstable on it


@pytest.mark.parametrize(
    "extra, fault, left_in",
    [
        ({}, "commands pinned at their limits for ", HOLD),
        ({"pinned_time": 60.0, "max_error": 0.1, "on_exit": OnExit.STAY}, "position error ", GUIDED),
    ],
)
def test_a_diverging_run_stops_and_leaves_the_vehicle(tmp_path, extra, fault, left_in):
    # the command's exit status and last line on such a run: tests/test_mavlink_realtime.py
    plan = make_plan("paper-circle", gains_file(tmp_path, PAPER))
    config = GatewayConfig(duration=25.0, arm=True, **extra)
    run = simulate_gateway(plan, config, UNSTABLE, datagrams=False, until=60.0, after=1.2)
    assert run.error is None, run.error
    result, sim = run.result, run.rover
    assert result.fault is not None and result.fault.startswith(fault) and result.reason == result.fault
    assert sim.setpoints[-1].vx == 0.0 and sim.setpoints[-1].yaw_rate == 0.0
    assert sim.mode == left_in and sim.armed
    if fault.startswith("position"):
        assert result.fault.endswith("m: diverging (max error 0.1 m)")
    moving = [s for s in sim.setpoints if s.vx != 0.0 or s.yaw_rate != 0.0]
    stop = [s for s in sim.setpoints if s.time > moving[-1].time]
    assert len(stop) == 1 + FINAL_STOP_SETPOINTS  # the fault's tick's zero and the final stop, no more


def engaged_run(plan, on_exit, person=None, arm=True, rover=QUICK):
    """A short run that ends by request_stop 1 s after engaging (2.5 s when ``person`` acts on the
    rover 1 s after engaging); with ``arm`` False a person puts the rover in GUIDED and arms it once ready."""

    def events(start):
        sim, gateway, clock = start.rover, start.program, start.world.clock
        if not arm:
            watch(clock, lambda: sim.ready, lambda: (sim.set_mode(GUIDED), setattr(sim, "armed", True)))
        if person is not None:
            after_engaging(start, 1.0, lambda: person(sim))
        after_engaging(start, 1.0 if person is None else 2.5, lambda: gateway.request_stop("done"))

    config = GatewayConfig(arm=arm, on_exit=on_exit)
    run = simulate_gateway(plan, config, rover, on_start=events, until=30.0, after=0.2)
    assert run.error is None, run.error
    assert run.result.engaged and run.result.reason == "done"
    return run.result, run.rover.mode, run.rover.armed


def test_exit_undoes_only_what_the_gateway_did(field):
    # it set GUIDED and armed: HOLD on exit; disarm on request
    result, mode, armed = engaged_run(field, OnExit.HOLD)
    assert (mode, armed) == (HOLD, True) and result.left_in == "HOLD"
    _, mode, armed = engaged_run(field, OnExit.DISARM)
    assert (mode, armed) == (GUIDED, False)
    # a person's MANUAL is never overruled
    _, mode, armed = engaged_run(field, OnExit.HOLD, person=lambda sim: sim.set_mode(MANUAL))
    assert mode == MANUAL
    # a person set GUIDED and armed: the gateway did neither, so it leaves it so
    _, mode, armed = engaged_run(field, OnExit.HOLD, arm=False)
    assert (mode, armed) == (GUIDED, True)


def test_the_yaw_rate_is_limited_by_the_vehicles_turn_rate(tmp_path):
    # ATC_STR_RAT_MAX 20 deg/s read from the vehicle; paper gains ask for far more
    rover = SimRoverOptions(ready_delay=0.3, turn_rate_max=20.0, response=Response())
    plan = make_plan("arc v=0.3 omega=0.2", None)
    config = GatewayConfig(duration=2.0, arm=True, absolute=True, pinned_time=30.0, max_error=30.0)
    run = simulate_gateway(plan, config, rover, until=30.0)
    assert run.error is None, run.error
    result, sim = run.result, run.rover
    cap = math.radians(20.0)
    assert result.yaw_rate_max == pytest.approx(cap)
    acted = [abs(s.yaw_rate) for s in sim.setpoints if s.acted_on]
    assert acted and max(acted) <= cap + 1e-6 and max(acted) > 0.9 * cap  # the limit acted


def test_a_pause_starts_the_pinned_time_again(field, caplog):
    # the speed limit (0.05 m/s against the arc's 0.3 m/s) holds every command at its limit; the
    # rover's poses stop for 0.9 s every 1.5 s, so each stretch of tracking (0.6 s of poses and
    # 0.5 s until the pose is stale) is shorter than the pinned time, and all of them are longer
    caplog.set_level(logging.INFO, logger="agvfmu")

    def pauses(start):
        sim, gateway = start.rover, start.program
        for k in range(3):
            after_engaging(start, 1.5 * k + 0.6, lambda: sim.send_poses(False))
            after_engaging(start, 1.5 * k + 1.5, lambda: sim.send_poses(True))
        after_engaging(start, 5.1, lambda: gateway.request_stop("done"))

    config = GatewayConfig(arm=True, speed_max=0.05, pinned_time=1.5, max_error=5.0)
    run = simulate_gateway(field, config, QUICK, on_start=pauses, until=30.0)
    assert run.error is None, run.error
    result, sim = run.result, run.rover
    assert result.fault is None and result.reason == "done", result.fault
    stops = [r for r in caplog.records if r.getMessage() == "zero setpoints: stopped: pose stale"]
    assert len(stops) == 3  # three pauses, each a stop
    moving = [s for s in sim.setpoints if s.vx != 0.0]
    assert moving and max(abs(s.vx) for s in moving) <= 0.05 + 1e-9  # at the limit all along
    assert moving[-1].time - moving[0].time > 4.0  # pinned for far longer than 1.5 s in all


def test_a_large_heading_error_before_convergence_is_no_fault(tmp_path):
    # the rover faces west, the reference (absolute) goes east from under it: the law turns it round,
    # with a heading error near pi at the start, which is no fault as it has not converged yet
    rover = SimRoverOptions(ready_delay=0.3, yaw=-math.pi / 2, response=QUICK.response)
    plan = make_plan("line v=0.2", gains_file(tmp_path))
    log_path = tmp_path / "run.csv"
    config = GatewayConfig(duration=3.0, arm=True, absolute=True, pinned_time=30.0, max_error=5.0)
    run = simulate_gateway(plan, config, rover, log_path=log_path, until=30.0)
    assert run.error is None, run.error
    result = run.result
    assert result.fault is None and result.reason == "tracked 3 s", result.fault
    with log_path.open() as stream:
        heading_errors = [
            abs(float(r["theta_e"])) for r in csv.DictReader(stream) if r["state"] == "tracking"
        ]
    assert heading_errors[0] > 3.0 and min(heading_errors) < 1.0  # it was turned round
