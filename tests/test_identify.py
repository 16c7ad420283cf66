"""``agvfmu identify`` against simulated rovers of known response, in simulated time.

The six settings of :data:`agvfmu.tools.bench.identify.SETTINGS` are identified as the command
does it (``agvfmu simrover --ready-delay 0 --vehicle TRUTH`` with its noise and seed, and
``agvfmu identify --arm --out FILE``: the drive over in-memory MAVLink 2 in simulated time, the
fit, the vehicle file written and read back; :func:`tests.helpers.simulated.identify_vehicles`,
two at a time); each vehicle file must give the truth back: dead times within 20 ms, lags and
the acceleration limit within 10 %, gains within 3 %. The command itself over loopback is the
README workflow's test (tests/test_mavlink_realtime.py).
"""

import subprocess
import sys
from dataclasses import replace

import pytest

from agvfmu.mavlink.ardupilot import HOLD
from agvfmu.mavlink.identify import (
    SPACE_MARGIN,
    IdentifyConfig,
    IdentifyError,
    excitation,
    excitation_extent,
)
from agvfmu.mavlink.simrover import SKID_STEER, SimRoverOptions
from agvfmu.mavlink.simrun import simulate_identify
from agvfmu.mavlink.vehicle import GatewayError
from agvfmu.tools.bench.identify import SETTINGS
from tests.helpers.loopback import LOOPBACK, free_port
from tests.helpers.simulated import identify_vehicles

CONFIG = IdentifyConfig()


def rover_of(setting, index):
    """The rover ``run_settings`` starts for a setting: its truth, its noise, seed index + 1, ready at once."""
    return SimRoverOptions(
        ready_delay=0.0, response=setting.response, noise_position_std=setting.noise_position_std,
        noise_heading_std=setting.noise_heading_std, noise_speed_std=setting.noise_speed_std,
        noise_yaw_rate_std=setting.noise_yaw_rate_std, noise_seed=index + 1,
    )  # fmt: skip


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    folder = tmp_path_factory.mktemp("identify")
    runs = [(rover_of(s, i), folder / f"identified-{i}.toml") for i, s in enumerate(SETTINGS)]
    found = identify_vehicles(runs)
    return {setting.name: (setting, outcome) for setting, outcome in zip(SETTINGS, found, strict=True)}


NAMES = [s.name for s in SETTINGS]


@pytest.mark.slow  # six fits of about 10 s, two at a time
@pytest.mark.parametrize("name", NAMES)
def test_identify_finds_each_channels_dead_time_lag_limit_and_gain(outcomes, name):
    setting, outcome = outcomes[name]
    truth, r = setting.response, outcome.vehicle.response
    # a setpoint acts from the rover's next physics tick (as on Rover): its dead times are the
    # configured ones plus half a tick on average, the vehicle's delay as identify meets it
    loop = 0.5 / SimRoverOptions().physics_rate
    for field, extra in (("speed_dead_time", loop), ("yaw_dead_time", loop), ("pose_delay", 0.0)):
        assert getattr(r, field) == pytest.approx(getattr(truth, field) + extra, abs=0.020), field
    for field in ("speed_lag", "yaw_lag", "accel_max"):
        assert getattr(r, field) == pytest.approx(getattr(truth, field), rel=0.10), field
    for field in ("speed_gain", "yaw_gain"):
        assert getattr(r, field) == pytest.approx(getattr(truth, field), rel=0.03), field
    assert r.pose_rate == pytest.approx(40.0, rel=0.05)  # the highest rate the simrover grants
    assert outcome.vehicle.fit["car_like"] is truth.car_like is outcome.car_like
    if truth.car_like:
        assert r.yaw_full_speed == pytest.approx(truth.yaw_full_speed, rel=0.10)
    else:
        assert r.yaw_full_speed == 0.0 and r.turn_radius_min == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_identify_writes_a_vehicle_file_with_its_fit_and_what_it_found(outcomes, name):
    setting, outcome = outcomes[name]
    found = outcome.vehicle
    fit = found.fit
    assert outcome.path.is_file()
    assert found.plant["dead_time"] == found.response.speed_dead_time  # the nearest AGVPlant options
    for key in ("speed_rms", "yaw_rate_rms", "speed_dead_time_se", "yaw_lag_se", "samples", "excitation_s"):
        assert key in fit, key
    assert fit["speed_dead_time_se"] < 0.02 and fit["yaw_lag_se"] < 0.01  # confident where it is right
    assert 15.0 < fit["excitation_s"] < 20.0 and fit["samples"] > 500
    assert fit["excursion_m"] < 0.5 * CONFIG.space  # it stayed in its square
    printed = {row[0] for row in outcome.table}  # the table the command prints
    assert {"speed_dead_time", "yaw_lag"} <= printed
    assert outcome.left_in == (HOLD, True)  # it put the vehicle back in HOLD


@pytest.mark.slow
def test_identify_measures_the_noise(outcomes):
    for setting in SETTINGS:
        _, outcome = outcomes[setting.name]
        plant, fit = outcome.vehicle.plant, outcome.vehicle.fit
        if setting.noisy:
            assert plant["noise_position_std"] == pytest.approx(setting.noise_position_std, rel=0.25)
            assert plant["noise_heading_std"] == pytest.approx(setting.noise_heading_std, rel=0.25)
            assert fit["noise_speed_std"] == pytest.approx(setting.noise_speed_std, rel=0.25)
            assert fit["noise_yaw_rate_std"] == pytest.approx(setting.noise_yaw_rate_std, rel=0.25)
        else:
            assert plant["noise_position_std"] < 1e-3 and plant["noise_heading_std"] < 1e-3
            assert fit["noise_speed_std"] < 5e-3 and fit["noise_yaw_rate_std"] < 5e-3


def test_the_excitation_fits_its_square_and_returns_towards_the_start():
    for car_like in (False, True):
        segments = excitation(CONFIG.speed, CONFIG.yaw_rate, car_like)
        assert excitation_extent(segments) <= SPACE_MARGIN * 0.5 * CONFIG.space
        assert max(abs(s.v) for s in segments) == CONFIG.speed
        assert max(abs(s.omega) for s in segments) == CONFIG.yaw_rate
        assert sum(s.v * s.duration for s in segments) == pytest.approx(0.0, abs=1e-9)  # as far back
        speeds = {abs(s.v) for s in segments if s.omega != 0.0 and s.v != 0.0}
        assert len(speeds) >= 2  # yaw steps at two speeds at least
    assert 15.0 < sum(s.duration for s in excitation(0.5, 1.0, False)) < 20.0


def test_leaving_the_square_stops_the_vehicle_and_puts_it_back_in_hold():
    # a rover that delivers 2.5 times the speed asked drives out of a square planned for the speed asked
    options = SimRoverOptions(ready_delay=0.0, response=replace(SKID_STEER, speed_gain=2.5))
    run = simulate_identify(
        IdentifyConfig(arm=True, space=3.6), options, datagrams=False, until=60.0, after=0.3
    )
    assert isinstance(run.error, IdentifyError)
    assert "left the 3.6 m square around the start" in str(run.error)
    rover = run.rover
    assert rover.mode == HOLD
    acted = [s for s in rover.setpoints if s.acted_on]
    assert acted[-1].vx == 0.0 and acted[-1].yaw_rate == 0.0
    start = rover.motion[0]
    farthest = max(max(abs(m.x - start.x), abs(m.y - start.y)) for m in rover.motion)
    assert 1.8 < farthest < 1.8 + 1.0  # out, then stopped within a dead time and braking
    assert run.identifier.setpoints[-1].v == 0.0
    # the first pose out of the square was the last one driven on: every setpoint after it is a zero
    out = next(m.time for m in rover.motion if max(abs(m.x - start.x), abs(m.y - start.y)) > 1.8)
    assert all(s.vx == 0.0 and s.yaw_rate == 0.0 for s in rover.setpoints if s.time > out + 0.05)


def _identify(*args, timeout=30.0):
    return subprocess.run(
        [sys.executable, "-m", "agvfmu", "identify", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _one_error_line(result):
    assert result.returncode == 1, result.stdout + result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    return lines[0]


def test_a_space_too_small_is_refused_before_connecting(tmp_path):
    line = _one_error_line(
        _identify("--connect", "tcp:127.0.0.1:9", "--space", "1", "--out", str(tmp_path / "v.toml"))
    )
    assert "--space 1 m is too small for --speed 0.5 m/s" in line and "at least 3." in line
    assert not (tmp_path / "v.toml").exists()


@pytest.mark.slow
def test_a_bad_url_and_no_vehicle_are_one_line_errors(tmp_path):
    out = str(tmp_path / "v.toml")
    line = _one_error_line(_identify("--connect", "/dev/no-such-device-here", "--out", out))
    assert "/dev/no-such-device-here" in line
    port = free_port()
    line = _one_error_line(
        _identify("--connect", f"udpin:{LOOPBACK}:{port}", "--connect-timeout", "1", "--out", out)
    )
    assert "no HEARTBEAT" in line
    assert not (tmp_path / "v.toml").exists()


def test_a_refused_arm_is_an_error_with_the_vehicles_reason():
    run = simulate_identify(
        IdentifyConfig(arm=True, arm_timeout=2.0),
        SimRoverOptions(ready_delay=60.0),
        datagrams=False,
        until=30.0,
    )
    assert isinstance(run.error, GatewayError)
    message = str(run.error)
    assert (
        message.startswith("the vehicle did not enter GUIDED and arm within 2 s")
        and "EKF3 waiting" in message
    )
    assert 2.0 < run.sim_time < 2.5  # given up at the arm timeout, not later
    assert not run.rover.armed and not any(s.acted_on for s in run.rover.setpoints)
