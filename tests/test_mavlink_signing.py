"""MAVLink 2 signing over loopback UDP, with the FMU computing the commands.

The rover sends to the gateway's UDP port (as ArduPilot's simulator sends to a ground station);
a third party on the same host sends an unsigned SET_MODE and forged poses, unsigned and signed
with a wrong key. With signing required both ends ignore and count them; signed traffic works.
"""

import csv
import os
import time

import numpy as np

from agvfmu.core import Gains, ReferenceSample, Vehicle, body_velocity, track
from agvfmu.mavlink.ardupilot import GUIDED, HOLD, command_long
from agvfmu.mavlink.link import Link, load_signing_key, mavlink
from agvfmu.mavlink.simrover import SKID_STEER, SimRoverOptions
from tests.helpers.loopback import LOOPBACK, free_port, gateway_process, rover_thread, summary_of, wait_for

ROVER = SimRoverOptions(ready_delay=0.5, response=SKID_STEER)


def third_party(port, key=None, system=1, component=1):
    """A MAVLink 2 sender to a local UDP port: unsigned, or signing with ``key``."""
    return Link(f"udpout:{LOOPBACK}:{port}", system, component, signing_key=key)


def test_signing_required_ignores_third_parties_and_signed_traffic_works(tmp_path, fmu_dir):
    key_file = tmp_path / "key"
    key_file.write_text(os.urandom(32).hex() + "\n")
    key = load_signing_key(key_file)
    wrong = bytes(32)
    gains = tmp_path / "gains.toml"
    gains.write_text('name = "field"\n[tracker]\nk1 = 0.5\nk2 = 1.0\nk3 = 4.0\nk4 = 3.0\n')
    log_path = tmp_path / "gateway.csv"
    port = free_port()
    args = ["--connect", f"udpin:{LOOPBACK}:{port}", "--trajectory", "line v=0.3", "--duration", "9",
            "--arm", "--gains", str(gains), "--log", str(log_path), "--signing-key", str(key_file),
            "--fmu", str(fmu_dir / "AGVTracker.fmu")]  # fmt: skip
    with gateway_process(args) as gateway:
        time.sleep(1.0)  # the gateway binds its port
        with rover_thread(f"udpout:{LOOPBACK}:{port}", ROVER, signing_key=key) as rover:
            assert wait_for(lambda: rover.setpoints and rover.setpoints[-1].acted_on, 20.0), "never engaged"
            rover_port = rover.link.local_address()[1]
            # an unsigned SET_MODE and one signed with a wrong key, to the rover
            for sender in (third_party(rover_port, system=255, component=190),
                           third_party(rover_port, wrong, system=255, component=190)):  # fmt: skip
                for _ in range(5):
                    sender.send(
                        sender.mav.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, HOLD)
                    )
                    sender.send(command_long((1, 1), mavlink.MAV_CMD_DO_SET_MODE, 1, HOLD))
                    time.sleep(0.05)
                sender.close()
            # forged poses 50 m away, as if from the vehicle (system 1, component 1), to the gateway
            forged = 0
            for sender in (third_party(port), third_party(port, wrong)):
                for k in range(50):
                    stamp = 10_000_000 + 40 * k
                    sender.send(sender.mav.local_position_ned_encode(stamp, 50.0, 50.0, 0.0, 0.0, 0.0, 0.0))
                    sender.send(sender.mav.attitude_encode(stamp, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0))
                    forged += 2
                    time.sleep(0.01)
                sender.close()
            assert rover.state == (GUIDED, True)  # the SET_MODEs were ignored
            out, err = gateway.communicate(timeout=40)
            rover_counters = rover.link.counters
    assert gateway.returncode == 0, out + err
    summary = summary_of(out)
    assert summary["reason"] == "tracked 9 s"
    assert summary["unsigned_rejected"] >= forged // 2 and summary["bad_signature"] >= forged // 2
    assert rover_counters.unsigned_rejected >= 10 and rover_counters.bad_signature >= 10
    assert rover.setpoints[-1].vx == 0.0  # the signed final stop reached the rover
    with log_path.open() as stream:
        rows = [r for r in csv.DictReader(stream) if r["state"] == "tracking"]
    x = np.array([float(r["x"]) for r in rows])
    y = np.array([float(r["y"]) for r in rows])
    assert np.all(np.hypot(x, y) < 5.0)  # no forged pose reached the law
    assert np.all(np.abs([float(r["v_sp"]) for r in rows]) <= 0.6)
    error = np.hypot([float(r["x_e"]) for r in rows], [float(r["y_e"]) for r in rows])
    assert error[-50:].max() < 0.02
    # the FMU computed the commands: they are agvfmu.core's for the logged reference and pose
    gains, vehicle = Gains(0.5, 1.0, 4.0, 3.0), Vehicle(0.1, 0.5)
    names = ("x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref", "dv_ref", "domega_ref")
    for r in rows:
        out = track(
            ReferenceSample(*(float(r[k]) for k in names)),
            float(r["x"]),
            float(r["y"]),
            float(r["theta"]),
            gains,
            vehicle,
        )
        v, omega = body_velocity(out.omega_left, out.omega_right, vehicle)
        np.testing.assert_allclose(
            [float(r["v_sp"]), float(r["yaw_rate_sp"])], [v, -omega], rtol=0, atol=1e-9
        )
