"""Safety in simulated time: one gateway run through a pose cut, a mode change, a heartbeat loss
and SIGINT (the stop the command's signal handler asks for: ``request_stop("SIGINT")``), each at a
simulated time and checked on what the rover received and on the gateway's log.

The run is shared by the tests of this module (25 s of simulated time, about a second of wall
time). No scheduling slack is needed: the times are exact, so the bounds are the rules' own.
"""

import csv
import math

import numpy as np
import pytest

from agvfmu.core.params import FIELD_GAINS
from agvfmu.mavlink.ardupilot import GUIDED, HOLD
from agvfmu.mavlink.gateway import GatewayConfig
from agvfmu.mavlink.plan import make_plan
from agvfmu.mavlink.simrover import SKID_STEER, SimRoverOptions
from agvfmu.mavlink.simrun import SimWorld, simulate_gateway
from tests.helpers.simulated import watch

RATE = 25.0
STALE = 0.5
HEARTBEAT_TIMEOUT = 2.0
ROVER = SimRoverOptions(ready_delay=0.5, response=SKID_STEER)
EPS = 1e-9  # s: the rounding of simulated times

# (event, s after the one before it; the first after the rover first moved)
TIMELINE = (
    ("pose_cut", 3.0), ("pose_back", 2.0), ("hold", 3.0), ("guided", 2.5), ("heartbeat_cut", 3.0),
    ("heartbeat_back", 3.5), ("sigint", 3.0),
)  # fmt: skip


def moving(rover):
    return rover.setpoints and rover.setpoints[-1].acted_on and rover.setpoints[-1].vx != 0.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("safety")
    gains = folder / "gains.toml"
    gains.write_text('name = "field"\n[tracker]\nk1 = 0.5\nk2 = 1.0\nk3 = 4.0\nk4 = 3.0\n')
    log_path = folder / "gateway.csv"
    events = {}

    def schedule(start):
        rover, gateway, clock = start.rover, start.program, start.world.clock
        actions = {
            "pose_cut": lambda: rover.send_poses(False), "pose_back": lambda: rover.send_poses(True),
            "hold": lambda: rover.set_mode(HOLD), "guided": lambda: rover.set_mode(GUIDED),
            "heartbeat_cut": lambda: rover.send_heartbeats(False),
            "heartbeat_back": lambda: rover.send_heartbeats(True),
            "sigint": lambda: gateway.request_stop("SIGINT"),
        }  # fmt: skip

        def timeline():
            when = clock.monotonic()
            for name, delay in TIMELINE:
                when += delay
                events[name] = when
                clock.at(when, actions[name])

        watch(clock, lambda: moving(rover), timeline)

    plan = make_plan("arc v=0.3 omega=0.2", gains, FIELD_GAINS)
    config = GatewayConfig(rate=RATE, duration=0.0, arm=True)  # --duration 0: until stopped
    with SimWorld() as world:
        sim = simulate_gateway(
            plan,
            config,
            ROVER,
            log_path=log_path,
            datagrams=False,
            world=world,
            on_start=schedule,
            until=60.0,
        )
        events["exit"] = world.clock.monotonic()
        world.clock.run(until=events["exit"] + 1.5)  # the rover comes to rest
    with log_path.open() as stream:
        rows = list(csv.DictReader(stream))
    return {"rover": sim.rover, "events": events, "rows": rows, "result": sim.result, "error": sim.error}


def setpoints_between(rover, t0, t1):
    return [s for s in rover.setpoints if t0 <= s.time < t1]


def first_zero_after(rover, t):
    return next(s for s in rover.setpoints if s.time >= t and s.vx == 0.0 and s.yaw_rate == 0.0)


def test_pose_cut_stops_within_the_stale_limit_and_the_vehicle_stops(run):
    rover, ev = run["rover"], run["events"]
    last_pose = max(t for t in rover.pose_sent if t <= ev["pose_cut"])
    zero = first_zero_after(rover, last_pose)
    print(
        f"pose cut: first zero setpoint {zero.time - last_pose:.3f} s after the last pose "
        f"(limit {STALE} + one period {1 / RATE:.3f} s)"
    )
    assert zero.time - last_pose <= STALE + 1.0 / RATE + EPS
    # before the limit it was still tracking (nothing stopped it early)
    assert all(s.vx != 0.0 for s in setpoints_between(rover, last_pose, last_pose + STALE - 1.0 / RATE))
    # from then on only zero setpoints until the pose is back, and the vehicle comes to rest
    assert all(
        s.vx == 0.0 and s.yaw_rate == 0.0 for s in setpoints_between(rover, zero.time, ev["pose_back"])
    )
    stopped = [m for m in rover.motion if zero.time + 1.0 < m.time < ev["pose_back"]]
    assert stopped and max(abs(m.v) for m in stopped) < 0.01


def test_pose_back_resumes_without_a_jump_in_the_reference(run):
    rows, ev = run["rows"], run["events"]
    wall = np.array([float(r["wall_time"]) for r in rows])
    states = [r["state"] for r in rows]
    i_stop = next(
        i for i, r in enumerate(rows) if wall[i] > ev["pose_cut"] and r["state"] == "stopped: pose stale"
    )
    i_resume = next(i for i in range(i_stop, len(rows)) if states[i] == "tracking")
    before, after = rows[i_stop - 1], rows[i_resume]
    assert before["state"] == "tracking"
    t_before, t_after = float(before["time"]), float(after["time"])
    # the reference's clock was held while stopped: it resumes where it stopped
    assert abs(t_after - t_before) < EPS
    jump = math.hypot(
        float(after["x_ref"]) - float(before["x_ref"]), float(after["y_ref"]) - float(before["y_ref"])
    )
    assert jump <= 0.3 * 2.0 / RATE + 1e-9
    assert wall[i_resume] - ev["pose_back"] <= 1.0 / RATE + EPS  # at the first pose back
    assert moving(run["rover"]) or any(
        s.acted_on and s.vx != 0 for s in setpoints_between(run["rover"], ev["pose_back"], ev["hold"])
    )


def test_mode_change_by_the_vehicle_stops_motion_setpoints_and_guided_resumes(run):
    rover, ev = run["rover"], run["events"]
    # the gateway learns the mode from the 1 Hz HEARTBEAT: from the next one on, only zeros
    zero = first_zero_after(rover, ev["hold"])
    assert zero.time - ev["hold"] <= 1.0 + EPS
    late = setpoints_between(rover, zero.time, ev["guided"])
    assert late and all(s.vx == 0.0 and s.yaw_rate == 0.0 for s in late)
    assert not any(s.acted_on for s in setpoints_between(rover, ev["hold"], ev["guided"]))
    assert any(r["state"] == "stopped: mode HOLD, not GUIDED" for r in run["rows"])
    resumed = [
        s for s in setpoints_between(rover, ev["guided"], ev["heartbeat_cut"]) if s.acted_on and s.vx != 0.0
    ]
    assert resumed and resumed[0].time - ev["guided"] <= 1.0 + 1.0 / RATE + EPS  # the next HEARTBEAT's


def test_heartbeat_loss_stops_and_recovery_resumes(run):
    rover, ev = run["rover"], run["events"]
    # the last HEARTBEAT came at most 1 s before the cut: lost 2 s after it, acted on at the next tick
    zero = first_zero_after(rover, ev["heartbeat_cut"])
    assert HEARTBEAT_TIMEOUT - 1.0 < zero.time - ev["heartbeat_cut"] <= HEARTBEAT_TIMEOUT + 1.0 / RATE + EPS
    late = setpoints_between(rover, zero.time, ev["heartbeat_back"])
    assert late and all(s.vx == 0.0 and s.yaw_rate == 0.0 for s in late)
    assert any(r["state"] == "stopped: vehicle heartbeat lost" for r in run["rows"])
    resumed = [s for s in setpoints_between(rover, ev["heartbeat_back"], ev["sigint"]) if s.vx != 0.0]
    assert resumed and resumed[0].time - ev["heartbeat_back"] <= 1.0 + 1.0 / RATE + EPS


def test_sigint_sends_a_stop_before_exit(run):
    rover, ev = run["rover"], run["events"]
    assert run["error"] is None, run["error"]
    assert run["result"].reason == "SIGINT" and run["result"].fault is None
    after = setpoints_between(rover, ev["sigint"], ev["exit"] + EPS)
    assert after and after[-1].vx == 0.0 and after[-1].yaw_rate == 0.0
    # the stop goes out at the loop's next wake-up (a pose, or a slot's end): within one period,
    # and from the first zero on nothing moves
    first = next(i for i, s in enumerate(after) if s.vx == 0.0 and s.yaw_rate == 0.0)
    assert after[first].time - ev["sigint"] <= 1.0 / RATE + EPS
    assert all(s.vx == 0.0 and s.yaw_rate == 0.0 for s in after[first:])
    assert not [s for s in rover.setpoints if s.time > ev["exit"]]  # nothing once it returned
    assert run["rows"][-1]["state"] == "stopped: SIGINT"
    assert abs(rover.motion[-1].v) < 0.01
