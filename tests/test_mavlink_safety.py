"""Safety over loopback: one gateway run through a pose cut, a mode change, a heartbeat loss
and SIGINT, each checked on what the rover received and on the gateway's log.

The run is shared by the tests of this module (one real-time run of about 25 s).
"""

import csv
import math
import signal
import time

import numpy as np
import pytest

from agvfmu.mavlink.ardupilot import GUIDED, HOLD
from agvfmu.mavlink.simrover import SKID_STEER, SimRoverOptions
from tests.helpers.loopback import LOOPBACK, free_port, gateway_process, rover_thread, summary_of, wait_for

RATE = 25.0
STALE = 0.5
HEARTBEAT_TIMEOUT = 2.0
ROVER = SimRoverOptions(ready_delay=0.5, response=SKID_STEER)
JITTER = 0.05  # s: scheduling slack on this shared 2-core host


def moving(rover):
    return rover.setpoints and rover.setpoints[-1].acted_on and rover.setpoints[-1].vx != 0.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("safety")
    gains = folder / "gains.toml"
    gains.write_text('name = "field"\n[tracker]\nk1 = 0.5\nk2 = 1.0\nk3 = 4.0\nk4 = 3.0\n')
    log_path = folder / "gateway.csv"
    port = free_port()
    events = {}
    with rover_thread(f"tcpin:{LOOPBACK}:{port}", ROVER) as rover:
        args = [
            "--connect",
            f"tcp:{LOOPBACK}:{port}",
            "--trajectory",
            "arc v=0.3 omega=0.2",
            "--duration",
            "0",
            "--arm",
            "--gains",
            str(gains),
            "--log",
            str(log_path),
            "--rate",
            str(RATE),
        ]
        with gateway_process(args) as gateway:
            assert wait_for(lambda: moving(rover), 20.0), "the gateway never engaged"
            time.sleep(3.0)
            events["pose_cut"] = time.monotonic()
            rover.send_poses(False)
            time.sleep(2.0)
            events["pose_back"] = time.monotonic()
            rover.send_poses(True)
            time.sleep(3.0)
            events["hold"] = time.monotonic()
            rover.set_mode(HOLD)
            time.sleep(2.5)
            events["guided"] = time.monotonic()
            rover.set_mode(GUIDED)
            time.sleep(3.0)
            events["heartbeat_cut"] = time.monotonic()
            rover.send_heartbeats(False)
            time.sleep(3.5)
            events["heartbeat_back"] = time.monotonic()
            rover.send_heartbeats(True)
            time.sleep(3.0)
            events["sigint"] = time.monotonic()
            gateway.send_signal(signal.SIGINT)
            out, err = gateway.communicate(timeout=20)
            events["exit"] = time.monotonic()
        time.sleep(1.5)
    with log_path.open() as stream:
        rows = list(csv.DictReader(stream))
    return {
        "rover": rover,
        "events": events,
        "rows": rows,
        "out": out,
        "err": err,
        "code": gateway.returncode,
    }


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
    assert zero.time - last_pose <= STALE + 1.0 / RATE + JITTER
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
    # the reference's clock was held while stopped: it resumes one control period on at most
    assert 0.0 <= t_after - t_before <= 2.0 / RATE
    jump = math.hypot(
        float(after["x_ref"]) - float(before["x_ref"]), float(after["y_ref"]) - float(before["y_ref"])
    )
    assert jump <= 0.3 * 2.0 / RATE + 1e-9
    assert wall[i_resume] - ev["pose_back"] < 0.5
    assert moving(run["rover"]) or any(
        s.acted_on and s.vx != 0 for s in setpoints_between(run["rover"], ev["pose_back"], ev["hold"])
    )


def test_mode_change_by_the_vehicle_stops_motion_setpoints_and_guided_resumes(run):
    rover, ev = run["rover"], run["events"]
    # the gateway learns the mode from the 1 Hz HEARTBEAT: after the next one, only zeros
    late = setpoints_between(rover, ev["hold"] + 1.0 + 1.0 / RATE + JITTER, ev["guided"])
    assert late and all(s.vx == 0.0 and s.yaw_rate == 0.0 for s in late)
    assert not any(s.acted_on for s in setpoints_between(rover, ev["hold"], ev["guided"]))
    assert any(r["state"] == "stopped: mode HOLD, not GUIDED" for r in run["rows"])
    resumed = [
        s for s in setpoints_between(rover, ev["guided"], ev["heartbeat_cut"]) if s.acted_on and s.vx != 0.0
    ]
    assert resumed and resumed[0].time - ev["guided"] < 1.0 + 2.0 / RATE + JITTER


def test_heartbeat_loss_stops_and_recovery_resumes(run):
    rover, ev = run["rover"], run["events"]
    late = setpoints_between(
        rover, ev["heartbeat_cut"] + HEARTBEAT_TIMEOUT + 1.0 / RATE + JITTER, ev["heartbeat_back"]
    )
    assert late and all(s.vx == 0.0 and s.yaw_rate == 0.0 for s in late)
    assert any(r["state"] == "stopped: vehicle heartbeat lost" for r in run["rows"])
    resumed = [s for s in setpoints_between(rover, ev["heartbeat_back"], ev["sigint"]) if s.vx != 0.0]
    assert resumed and resumed[0].time - ev["heartbeat_back"] < 1.0 + 2.0 / RATE + JITTER


def test_sigint_sends_a_stop_before_exit(run):
    rover, ev = run["rover"], run["events"]
    assert run["code"] == 130, run["out"] + run["err"]  # 128 + SIGINT, as every command (issue 19)
    assert run["err"].strip().splitlines()[-1] == "error: interrupted by SIGINT"
    assert summary_of(run["out"])["reason"] == "SIGINT"
    after = setpoints_between(rover, ev["sigint"], ev["exit"])
    assert after and after[-1].vx == 0.0 and after[-1].yaw_rate == 0.0
    assert not setpoints_between(rover, ev["exit"], math.inf)
    assert run["rows"][-1]["state"] == "stopped: SIGINT"
    assert abs(rover.motion[-1].v) < 0.01
