"""MAVLink 2 signing in simulated time, with the in-process law and with the FMU computing the commands.

The rover and the gateway share a key (as ``agvfmu gateway --signing-key FILE`` and ``agvfmu
simrover --signing-key FILE``) over an in-memory datagram link; a third party puts an unsigned
SET_MODE and one signed with a wrong key in the rover's input, and forged poses, unsigned and
signed with a wrong key, in the gateway's. With signing required both ends ignore and count them
(exactly); signed traffic works.
"""

import csv
import os
import time

import numpy as np
import pytest

from agvfmu.core import Gains, ReferenceSample, Vehicle, body_velocity, track
from agvfmu.core.params import FIELD_GAINS
from agvfmu.mavlink.ardupilot import GUIDED, HOLD, command_long
from agvfmu.mavlink.control import FMULaw, InProcessLaw
from agvfmu.mavlink.gateway import GatewayConfig
from agvfmu.mavlink.link import load_signing_key, mavlink
from agvfmu.mavlink.plan import make_plan
from agvfmu.mavlink.simrover import SKID_STEER, SimRoverOptions
from agvfmu.mavlink.simrun import simulate_gateway
from tests.helpers.simulated import watch

ROVER = SimRoverOptions(ready_delay=0.5, response=SKID_STEER)
MODE_CHANGES = 5  # of each kind, from each third party
FORGED = 50  # poses from each third party


def third_party(system=1, component=1, key=None):
    """A MAVLink 2 encoder of another sender: unsigned, or signing with ``key``."""
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)  # 10 us since 2015
    return mav


def wire(mav, message):
    return bytes(message.pack(mav))


@pytest.mark.parametrize("law", ["in-process", pytest.param("fmu", marks=pytest.mark.build)])
def test_signing_required_ignores_third_parties_and_signed_traffic_works(tmp_path, request, law):
    key_file = tmp_path / "key"
    key_file.write_text(os.urandom(32).hex() + "\n")
    key = load_signing_key(key_file)
    wrong = bytes(32)
    gains = tmp_path / "gains.toml"
    gains.write_text('name = "field"\n[tracker]\nk1 = 0.5\nk2 = 1.0\nk3 = 4.0\nk4 = 3.0\n')
    log_path = tmp_path / "gateway.csv"
    plan = make_plan("line v=0.3", gains, FIELD_GAINS)
    if law == "fmu":
        the_law = FMULaw(request.getfixturevalue("fmu_dir") / "AGVTracker.fmu", plan.scenario)
    else:
        the_law = InProcessLaw(plan.scenario)
    state_after = []

    def third_parties(start):
        clock, rover, gateway_input, rover_input = (
            start.world.clock,
            start.rover,
            start.transport,
            start.transport.peer,
        )

        def speak():
            delay = 0.0  # s from now
            # an unsigned SET_MODE and one signed with a wrong key, to the rover
            for sender in (third_party(255, 190), third_party(255, 190, wrong)):
                for _ in range(MODE_CHANGES):
                    set_mode = sender.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, HOLD)
                    rover_input.deliver(wire(sender, set_mode), delay)
                    do_set_mode = command_long((1, 1), mavlink.MAV_CMD_DO_SET_MODE, 1, HOLD)
                    rover_input.deliver(wire(sender, do_set_mode), delay)
                    delay += 0.05
            # forged poses 50 m away, as if from the vehicle (system 1, component 1), to the gateway
            for sender in (third_party(), third_party(key=wrong)):
                for k in range(FORGED):
                    stamp = 10_000_000 + 40 * k
                    position = sender.local_position_ned_encode(stamp, 50.0, 50.0, 0.0, 0.0, 0.0, 0.0)
                    gateway_input.deliver(wire(sender, position), delay)
                    attitude = sender.attitude_encode(stamp, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0)
                    gateway_input.deliver(wire(sender, attitude), delay)
                    delay += 0.01
            clock.at(clock.monotonic() + delay, lambda: state_after.append(rover.state))

        acting = lambda: rover.setpoints and rover.setpoints[-1].acted_on  # noqa: E731
        watch(clock, acting, speak)

    try:
        config = GatewayConfig(duration=9.0, arm=True)
        run = simulate_gateway(
            plan, config, ROVER, law=the_law, log_path=log_path, signing_key=key, on_start=third_parties,
            until=60.0, after=0.5,
        )  # fmt: skip
    finally:
        the_law.close()
    assert run.error is None, run.error
    result, rover = run.result, run.rover
    assert state_after == [(GUIDED, True)]  # the SET_MODEs were ignored
    assert result.reason == "tracked 9 s"
    # each forged message refused and counted, nothing else
    assert (
        result.counters["unsigned_rejected"] == 2 * FORGED and result.counters["bad_signature"] == 2 * FORGED
    )
    rover_counters = rover.link.counters
    assert (
        rover_counters.unsigned_rejected == 2 * MODE_CHANGES
        and rover_counters.bad_signature == 2 * MODE_CHANGES
    )
    assert rover.setpoints[-1].vx == 0.0  # the signed final stop reached the rover
    with log_path.open() as stream:
        rows = [r for r in csv.DictReader(stream) if r["state"] == "tracking"]
    x = np.array([float(r["x"]) for r in rows])
    y = np.array([float(r["y"]) for r in rows])
    assert np.all(np.hypot(x, y) < 5.0)  # no forged pose reached the law
    assert np.all(np.abs([float(r["v_sp"]) for r in rows]) <= 0.6)
    error = np.hypot([float(r["x_e"]) for r in rows], [float(r["y_e"]) for r in rows])
    assert error[-50:].max() < 0.02
    # the law (the FMU, or in process) computed the commands: agvfmu.core's for the logged reference and pose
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
