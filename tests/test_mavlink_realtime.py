"""The real-time set: the commands as a user runs them, over real loopback sockets, in wall-clock time.

Everything else of the MAVLink layer is tested in simulated time (tests/helpers/simulated.py);
these few show that the same programs work on the wall clock over each transport, with the
command line's own parts (its signal handler, summary line, exit status and last line):

- UDP: ``agvfmu gateway --connect udpin:`` with a signing key, the rover sending to it, junk and
  forged datagrams from a third party on the same host;
- TCP client: ``agvfmu gateway --connect tcp:`` to the rover's ``tcpin``, stopped by SIGINT;
- TCP listener: ``agvfmu gateway --connect tcpin:``, the rover connecting to it, a diverging run
  (exit status 1 and one last line);
- the README's workflow: ``agvfmu simrover``, ``agvfmu identify`` (asks 40 Hz), then ``agvfmu
  gateway`` (asks 25 Hz) on the same simrover: the gateway engages within 2 s of connecting.

Serial over joined pseudo-terminals is tests/test_mavlink_serial.py's, the terminal's status line
tests/test_mavlink_terminal.py's, one field run over two processes tests/test_mavlink_field.py's.
"""

from __future__ import annotations

import csv
import math
import os
import random
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from agvfmu.core import Gains, ReferenceSample, Response, Vehicle, body_velocity, track
from agvfmu.mavlink.ardupilot import GUIDED, HOLD
from agvfmu.mavlink.link import Link, LinkError, load_signing_key, mavlink
from agvfmu.mavlink.simrover import SKID_STEER, SimRoverOptions
from agvfmu.sim.vehiclefile import load_vehicle
from agvfmu.tools.bench.field import read_log, start_rover
from tests.helpers.loopback import LOOPBACK, free_port, gateway_process, rover_thread, summary_of, wait_for

pytestmark = pytest.mark.realtime

GAINS = Gains(0.5, 1.0, 4.0, 3.0)
GAINS_TOML = 'name = "field"\n[tracker]\nk1 = 0.5\nk2 = 1.0\nk3 = 4.0\nk4 = 3.0\n'
QUICK = SimRoverOptions(ready_delay=0.3, response=Response(speed_dead_time=0.1, yaw_dead_time=0.05))


def gains_file(tmp_path, text=GAINS_TOML):
    path = tmp_path / "gains.toml"
    path.write_text(text)
    return path


def assert_commands_are_the_law(log, gains=GAINS, vehicle=Vehicle(0.1, 0.5)):
    """Every tracking row's setpoint is agvfmu.core.track of its reference and pose."""
    tracking = np.flatnonzero(log["state"] == "tracking")
    assert tracking.size > 0
    keys = ("x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref", "dv_ref", "domega_ref")
    for i in tracking:
        out = track(ReferenceSample(*(log[k][i] for k in keys)), log["x"][i], log["y"][i], log["theta"][i],
                    gains, vehicle)  # fmt: skip
        v, omega = body_velocity(out.omega_left, out.omega_right, vehicle)
        np.testing.assert_allclose([log["v_sp"][i], log["yaw_rate_sp"][i]], [v, -omega], atol=1e-9)


def test_udp_with_signing_junk_and_forged_datagrams(tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text(os.urandom(32).hex() + "\n")
    key = load_signing_key(key_file)
    log_path = tmp_path / "gateway.csv"
    port = free_port()
    args = ["--connect", f"udpin:{LOOPBACK}:{port}", "--trajectory", "arc v=0.3 omega=0.2", "--duration", "4",
            "--arm", "--gains", str(gains_file(tmp_path)), "--log", str(log_path), "--signing-key", str(key_file)]  # fmt: skip
    rng = random.Random(16)
    junk = [rng.randbytes(rng.randint(1, 280)) for _ in range(300)]
    with gateway_process(args) as gateway:
        time.sleep(1.0)  # the gateway binds its port
        with rover_thread(f"udpout:{LOOPBACK}:{port}", QUICK, signing_key=key) as rover:
            assert wait_for(lambda: rover.setpoints and rover.setpoints[-1].acted_on, 20.0), "never engaged"
            rover_port = rover.link.local_address()[1]
            with Link(f"udpout:{LOOPBACK}:{rover_port}", 255, 190) as stranger:  # unsigned, to the rover
                for _ in range(5):
                    stranger.send(
                        stranger.mav.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, HOLD)
                    )
            with Link(
                f"udpout:{LOOPBACK}:{port}", 1, 1
            ) as forger:  # unsigned poses 50 m away, to the gateway
                for k in range(20):
                    forger.send(
                        forger.mav.local_position_ned_encode(10_000_000 + 40 * k, 50.0, 50.0, 0, 0, 0, 0)
                    )
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fuzzer:
                for i, datagram in enumerate(junk):
                    fuzzer.sendto(datagram, (LOOPBACK, port))
                    if i % 20 == 19:
                        time.sleep(0.01)
            state = rover.state
            out, err = gateway.communicate(timeout=40)
    assert gateway.returncode == 0, out + err
    summary = summary_of(out)
    assert summary["reason"] == "tracked 4 s" and summary["engaged"]
    assert state == (GUIDED, True)  # the unsigned SET_MODEs were ignored
    assert rover.link.counters.unsigned_rejected >= 5
    assert summary["unsigned_rejected"] >= 20 and 0.95 * len(junk) <= summary["bad_datagrams"] <= len(junk)
    assert rover.setpoints[-1].vx == 0.0 and rover.mode == HOLD  # the signed final stop reached it
    log = read_log(log_path)
    tracking = log["state"] == "tracking"
    assert np.all(np.hypot(log["x"][tracking], log["y"][tracking]) < 5.0)  # no forged pose reached the law
    assert_commands_are_the_law(log)


def test_tcp_client_tracks_and_sigint_stops_before_exit(tmp_path):
    rover_options = SimRoverOptions(ready_delay=1.0, response=SKID_STEER, north=3.0, east=-2.0, yaw=0.7)
    port = free_port(socket.SOCK_STREAM)
    log_path = tmp_path / "gateway.csv"
    with rover_thread(f"tcpin:{LOOPBACK}:{port}", rover_options) as rover:
        args = ["--connect", f"tcp:{LOOPBACK}:{port}", "--trajectory", "paper-circle", "--duration", "0",
                "--arm", "--gains", str(gains_file(tmp_path)), "--log", str(log_path)]  # fmt: skip
        with gateway_process(args) as gateway:
            moving = lambda: (
                rover.setpoints and rover.setpoints[-1].acted_on and rover.setpoints[-1].vx != 0.0
            )  # noqa: E731
            assert wait_for(moving, 20.0), "never engaged"
            time.sleep(3.0)
            sigint = time.monotonic()
            gateway.send_signal(signal.SIGINT)
            out, err = gateway.communicate(timeout=20)
            exited = time.monotonic()
        time.sleep(1.5)  # the vehicle brakes on the final stop
    assert gateway.returncode == 130, out + err  # interrupted: 128 + SIGINT, after the stop (issue 19)
    assert err.strip().splitlines()[-1] == "error: interrupted by SIGINT"
    summary = summary_of(out)
    assert summary["engaged"] and summary["reason"] == "SIGINT" and summary["left_in"] == "HOLD"
    assert summary["pose_rate"] == 25.0  # asked for at the control rate and accepted
    assert summary["speed_max"] == pytest.approx(rover_options.wp_speed)  # WP_SPEED read from the vehicle
    assert "vehicle says: Throttle armed" in err
    after = [s for s in rover.setpoints if s.time >= sigint]
    assert after and all(s.vx == 0.0 and s.yaw_rate == 0.0 for s in after[1:])  # at most the tick under way
    assert not [s for s in rover.setpoints if s.time > exited]
    assert {(s.type_mask, s.frame) for s in rover.setpoints} == {(1479, 8)}  # velocity + yaw rate, BODY_NED
    assert rover.state == (HOLD, True) and abs(rover.motion[-1].v) < 0.01
    log = read_log(log_path)
    assert log["state"][-1] == "stopped: SIGINT"
    assert_commands_are_the_law(log)
    # the rover's true pose, in the tracker frame, is what the gateway logged (NED round trip)
    motion_t = np.array([m.time for m in rover.motion])
    for i in np.flatnonzero(log["state"] == "tracking")[::25]:
        m = rover.motion[int(np.searchsorted(motion_t, log["wall_time"][i] - log["pose_age"][i])) - 1]
        assert math.hypot(m.x - log["x"][i], m.y - log["y"][i]) < 1e-5
        assert abs(math.remainder(m.theta - log["theta"][i], math.tau)) < 1e-5


UNSTABLE = SimRoverOptions(
    ready_delay=0.3, response=Response(speed_dead_time=0.35, yaw_dead_time=0.35, speed_lag=0.2, yaw_lag=0.2)
)
PAPER = 'name = "paper"\n[tracker]\nk1 = 1.0\nk2 = 1.0\nk3 = 25.0\nk4 = 5.0\n'  # unstable on that rover


def test_tcp_listener_a_diverging_run_exits_1_after_the_stop(tmp_path):
    port = free_port(socket.SOCK_STREAM)
    args = ["--connect", f"tcpin:{LOOPBACK}:{port}", "--trajectory", "paper-circle", "--duration", "25",
            "--arm", "--gains", str(gains_file(tmp_path, PAPER))]  # fmt: skip
    with gateway_process(args) as gateway:
        deadline = time.monotonic() + 20.0
        while True:  # the rover connects once the gateway listens
            try:
                rover_context = rover_thread(f"tcp:{LOOPBACK}:{port}", UNSTABLE)
                sim = rover_context.__enter__()
                break
            except LinkError:
                assert time.monotonic() < deadline, "the gateway never listened"
                time.sleep(0.1)
        try:
            out, err = gateway.communicate(timeout=60)
            time.sleep(1.0)
        finally:
            rover_context.__exit__(None, None, None)
    assert gateway.returncode == 1, out + err
    summary = summary_of(out)
    assert summary["fault"].startswith("commands pinned at their limits for ") and summary["engaged"]
    assert summary["reason"] == summary["fault"] and summary["left_in"] == "HOLD"
    last = err.strip().splitlines()[-1]
    assert last == f"error: stopped: {summary['fault']}"  # one line, after the stop was sent
    assert sim.setpoints[-1].vx == 0.0 and sim.setpoints[-1].yaw_rate == 0.0
    assert sim.mode == HOLD and sim.armed


def _agvfmu(*args, timeout):
    return subprocess.run(
        [sys.executable, "-m", "agvfmu", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.slow
def test_the_readme_workflow_identify_then_gateway_on_the_same_simrover(tmp_path):
    vehicle, log_path = tmp_path / "rover.toml", tmp_path / "run.csv"
    with start_rover(()) as port:  # agvfmu simrover --connect tcpin:127.0.0.1:0 --ready-delay 0.5
        connect = f"tcp:127.0.0.1:{port}"
        identified = _agvfmu("identify", "--connect", connect, "--arm", "--out", str(vehicle), timeout=120)
        assert identified.returncode == 0, identified.stdout + identified.stderr
        assert load_vehicle(vehicle).response.pose_rate == pytest.approx(40.0, rel=0.05)  # it got 40 Hz
        for words in ("speed_dead_time", "yaw_lag", f"wrote {vehicle}"):  # the table it printed, the file
            assert words in identified.stdout.replace("\n", " "), identified.stdout
        # the gateway asks for 25 Hz on the simrover identify left at 40 Hz (in HOLD, armed)
        driven = _agvfmu("gateway", "--connect", connect, "--trajectory", "warehouse-route", "--duration", "3",
                         "--arm", "--vehicle", str(vehicle), "--log", str(log_path), timeout=60)  # fmt: skip
    assert driven.returncode == 0, driven.stdout + driven.stderr
    summary = summary_of(driven.stdout)
    assert summary["reason"] == "tracked 3 s" and summary["pose_rate"] == 25.0
    with log_path.open() as stream:
        rows = list(csv.DictReader(stream))
    # --vehicle alone turns the prediction on (the simrover's skid steer, SITL's: 0.04 s speed dead
    # time plus the rover's loop, the prediction's lead: 0.048 s measured; 0 without a prediction)
    assert min(float(r["lead"]) for r in rows if r["state"] == "tracking") > 0.03
    connected = float(rows[0]["wall_time"])  # the first tick, as the gateway starts on its link
    engaged = next(float(r["wall_time"]) for r in rows if r["state"] == "tracking")
    print(f"README workflow: the gateway engaged {engaged - connected:.2f} s after connecting")
    # it stalled 121 s on "pose stale" before simrover's fix. The bound has almost no margin: the
    # gateway learns GUIDED from the HEARTBEAT after the one that named the vehicle, 1-2 s after
    # it starts by the phase of its start (tests/test_mavlink_e2e.py sweeps it in simulated time)
    assert engaged - connected < 2.0
