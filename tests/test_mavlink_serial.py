"""Serial links: the whole exchange between the gateway command and the simulated rover over two
pseudo-terminals joined back to back (a null-modem cable in software), in real time (the
real-time set's serial transport); the ``--baud`` form opens the port at that rate; a bad device
is one line and status 1."""

import subprocess
import sys
import time

import pytest

from agvfmu.core import Response
from agvfmu.mavlink.ardupilot import HOLD
from agvfmu.mavlink.simrover import SimRoverOptions
from tests.helpers.loopback import gateway_process, line_speed, pty_pair, rover_thread, summary_of

ROVER = SimRoverOptions(ready_delay=0.3, response=Response(speed_dead_time=0.1, yaw_dead_time=0.05))
GAINS = 'name = "field"\n[tracker]\nk1 = 0.5\nk2 = 1.0\nk3 = 4.0\nk4 = 3.0\n'


@pytest.mark.realtime
def test_gateway_and_rover_over_joined_pseudo_terminals(tmp_path):
    gains = tmp_path / "gains.toml"
    gains.write_text(GAINS)
    with pty_pair() as (gateway_end, rover_end):
        with rover_thread(f"{rover_end},57600", ROVER) as sim:
            args = ["--connect", f"{gateway_end},57600", "--trajectory", "arc v=0.3 omega=0.2", "--duration", "3",
                    "--arm", "--gains", str(gains)]  # fmt: skip
            with gateway_process(args) as gateway:
                out, err = gateway.communicate(timeout=40)
            time.sleep(0.5)
            # a pseudo-terminal carries any speed, but keeps the one set on it: the gateway's
            # port was opened at the baud rate asked for (not pyserial's or the link's default)
            speeds = line_speed(gateway_end), line_speed(rover_end)
    assert gateway.returncode == 0, out + err
    summary = summary_of(out)
    assert summary["reason"] == "tracked 3 s" and summary["engaged"]
    assert summary["pose_rate"] == 25.0 and summary["bad_data"] == 0
    assert sum(s.acted_on and s.vx != 0.0 for s in sim.setpoints) > 50  # it drove, over the wire
    assert sim.setpoints[-1].vx == 0.0 and sim.mode == HOLD
    assert speeds == ((57600, 57600), (57600, 57600))


@pytest.mark.realtime
def test_the_baud_option_opens_the_port_at_that_rate():
    with pty_pair() as (gateway_end, _silent):
        run = subprocess.run(
            [sys.executable, "-m", "agvfmu", "gateway", "--connect", gateway_end, "--baud", "57600",
             "--trajectory", "line v=0.3", "--connect-timeout", "0.5"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        speed = line_speed(gateway_end)
    assert run.returncode == 1 and "no HEARTBEAT" in run.stderr, run.stderr  # nobody on the other end
    assert speed == (57600, 57600)


@pytest.mark.parametrize(
    "connect, extra, message",
    [
        ("/dev/agvfmu-no-such-port,57600", [], "cannot open serial port '/dev/agvfmu-no-such-port'"),
        ("/dev/null", [], "/dev/null"),
        ("/dev/ttyS-none", ["--baud", "57600"], "cannot open serial port '/dev/ttyS-none'"),
        ("/dev/ttyS-none,9600", ["--baud", "57600"], "two baud rates"),
        ("tcp:127.0.0.1:1", [], "Connection refused"),
        ("tcp:nohost", [], "expected HOST:PORT"),
    ],
)
def test_a_bad_device_or_url_is_one_line_and_status_1(connect, extra, message):
    run = subprocess.run(
        [sys.executable, "-m", "agvfmu", "gateway", "--connect", connect, *extra, "--trajectory", "line v=0.3"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert run.returncode == 1, run.stdout + run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], run.stderr
    assert "Traceback" not in run.stderr and "sleeping" not in run.stderr + run.stdout
