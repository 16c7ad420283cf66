"""``agvfmu identify`` against simulated rovers of known response, in simulated time.

The six settings of :data:`agvfmu.tools.bench.identify.SETTINGS` are identified as the command
does it (``agvfmu simrover --ready-delay 0 --vehicle TRUTH`` with its noise and seed, and
``agvfmu identify --arm --out FILE``: the drive over in-memory MAVLink 2 in simulated time, the
fit, the vehicle file written and read back; :func:`tests.helpers.simulated.identify_vehicles`,
two at a time); each vehicle file must give the truth back: dead times within 20 ms, lags and
the acceleration limit within 10 %, gains within 3 %. The command itself over loopback is the
README workflow's test (tests/test_mavlink_realtime.py).
"""

import math
import subprocess
import sys
from dataclasses import replace

import pytest

from agvfmu.core import Response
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
    assert r.accel_max == pytest.approx(truth.accel_max, rel=0.10)
    assert r.yaw_accel_max == pytest.approx(truth.yaw_accel_max, rel=0.05)
    # the trim (about 5 s on the skid steer) shows over 1.2 s steps only by its start: noise costs it
    assert r.speed_trim_time == pytest.approx(truth.speed_trim_time, rel=0.25 if setting.noisy else 0.20)
    # a first-order lag behind an acceleration limit shows only over the last accel * lag of a
    # step: checked where that is a fifth of the speed (a sixth of the yaw rate) asked or more
    for field, accel, share in (
        ("speed_lag", "accel_max", 0.5 / 5.0),
        ("yaw_lag", "yaw_accel_max", 1.0 / 6.0),
    ):
        if getattr(truth, field) * getattr(truth, accel) >= share:
            assert getattr(r, field) == pytest.approx(getattr(truth, field), rel=0.10), field
    for field in ("speed_gain", "yaw_gain"):
        assert getattr(r, field) == pytest.approx(getattr(truth, field), rel=0.03), field
    assert r.pose_rate == pytest.approx(40.0, rel=0.05)  # the highest rate the simrover grants
    # the vehicle's own caps (its WP_SPEED and ATC_STR_RAT_MAX), not the excitation's
    rover = SimRoverOptions()
    assert r.speed_max == pytest.approx(rover.wp_speed) and r.yaw_rate_max == pytest.approx(
        math.radians(rover.turn_rate_max)
    )
    assert outcome.vehicle.fit["car_like"] is truth.car_like is outcome.car_like
    if truth.car_like:
        assert r.yaw_full_speed == pytest.approx(truth.yaw_full_speed, rel=0.10)
        # the turning-radius probe (the vehicle's ATC_STR_RAT_MAX held while driving) reaches it
        assert r.turn_radius_min == pytest.approx(truth.turn_radius_min, rel=0.05)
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
    for key in (
        "speed_rms",
        "yaw_rate_rms",
        "speed_dead_time_se",
        "yaw_accel_max_se",
        "samples",
        "excitation_s",
    ):
        assert key in fit, key
    assert fit["speed_dead_time_se"] < 0.02 and fit["yaw_accel_max_se"] < 0.1  # confident where it is right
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
        # a car is also asked more than it can turn at full speed: its turning radius shows
        assert max(abs(s.omega) for s in segments) == (2.0 if car_like else 1.0) * CONFIG.yaw_rate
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


# -- the fit alone, on recordings of known responses (no vehicle, no real time) -----------------


def _recording(truth, car_like, rate_lags=(0.02, 0.06)):
    """The proposed excitation run on ``truth``: setpoints at 20 Hz, poses at 40 Hz, the reported
    speed and yaw rate ``rate_lags`` s late against the pose (as ArduPilot's EKF and gyro are)."""
    import numpy as np

    from agvfmu.sim.identification import PoseSample, Recording, SetpointSample, simulate_recording
    from agvfmu.tools.bench.sitl import proposed_excitation

    setpoints, t = [], 0.0
    for step in proposed_excitation(0.5, 1.0, car_like, 2.094):
        count = round(step.duration * 20)
        setpoints += [SetpointSample(t + i / 20, step.v, step.omega) for i in range(count)]
        t += step.duration
    times = np.arange(0.0, t + 1.5, 1 / 40) + 0.0123
    pose = simulate_recording(setpoints, truth, times, -0.01)
    v = simulate_recording(setpoints, truth, times - rate_lags[0], -0.3).v
    w = simulate_recording(setpoints, truth, times - rate_lags[1], -0.3).omega
    poses = [
        PoseSample(s + truth.pose_delay, int(s * 1000), pose.x[k], pose.y[k], pose.theta[k], v[k], w[k])
        for k, s in enumerate(times)
    ]
    return Recording(setpoints, poses, 0.0, 0.0, car_like, 4.0, speed_max=3.0, yaw_rate_max=2.094)


SITL_LIKE = {
    # what the step tests of ArduPilot Rover SITL showed (agvfmu.tools.bench.sitl)
    "skid steer": Response(
        speed_dead_time=0.15, speed_lag=0.15, accel_max=1.0, speed_trim_time=4.0, yaw_dead_time=0.03,
        yaw_accel_max=2.1, pose_delay=0.004,
    ),
    "Ackermann": Response(
        speed_dead_time=0.25, speed_lag=0.45, accel_max=1.0, speed_trim_time=0.9, yaw_dead_time=0.03,
        yaw_lag=0.05, yaw_accel_max=2.1, yaw_full_speed=1.0, turn_radius_min=0.9, pose_delay=0.004,
    ),
}  # fmt: skip


@pytest.mark.slow  # the fit of a whole recording: 25-60 s
@pytest.mark.parametrize("name", list(SITL_LIKE))
def test_the_fit_finds_the_yaw_ramp_the_speed_trim_and_the_turning_radius(name):
    # kills: yaw_accel_max left out of the fit (the issue: always 0, so a 0.7 s "lag" and a gain
    # of 1.5); the trim left out (the speed gain biased by the overshoot); the reported rates
    # taken at their own time (the yaw dead time 0.06 s late); no radius search with the delivery free
    from agvfmu.sim.identification import identify_response

    truth = SITL_LIKE[name]
    found = identify_response(_recording(truth, truth.car_like))
    r = found.response
    for field in ("speed_dead_time", "yaw_dead_time", "pose_delay"):
        assert getattr(r, field) == pytest.approx(getattr(truth, field), abs=0.005), field
    for field in ("speed_lag", "accel_max", "speed_trim_time", "yaw_accel_max", "turn_radius_min"):
        assert getattr(r, field) == pytest.approx(getattr(truth, field), rel=0.02, abs=1e-3), field
    for field in ("speed_gain", "yaw_gain", "yaw_full_speed"):
        assert getattr(r, field) == pytest.approx(getattr(truth, field), rel=0.01, abs=1e-3), field
    assert found.speed_report_lag == pytest.approx(0.02, abs=0.003)
    assert found.yaw_rate_report_lag == pytest.approx(0.06, abs=0.003)
    assert (r.speed_max, r.yaw_rate_max) == (3.0, 2.094)  # the caps the vehicle answered
    assert found.fit_section()["yaw_rate_report_lag"] == found.yaw_rate_report_lag


@pytest.mark.slow  # a fit: about 20 s
def test_a_clock_that_falls_behind_is_said_in_the_notes():
    from dataclasses import replace as copy

    from agvfmu.sim.identification import identify_response

    recording = _recording(SITL_LIKE["skid steer"], False)
    late = [copy(p, arrival=p.arrival + (0.5 if i > len(recording.poses) // 2 else 0.0))
            for i, p in enumerate(recording.poses)]  # fmt: skip
    found = identify_response(copy(recording, poses=late))
    assert any("clock fell 0.50 s behind" in note for note in found.notes)


def test_the_least_squares_is_numpy_only_and_finds_a_bounded_optimum():
    import numpy as np

    from agvfmu.sim.identification import least_squares

    t = np.linspace(0.0, 3.0, 60)
    data = 2.0 * (1.0 - np.exp(-t / 0.4))
    fit = lambda x: x[0] * (1.0 - np.exp(-t / x[1])) - data  # noqa: E731
    x, residual, jac = least_squares(fit, np.array([1.0, 1.0]), np.array([0.0, 0.01]), np.array([5.0, 5.0]),
                                     np.array([1.0, 1.0]))  # fmt: skip
    assert x == pytest.approx([2.0, 0.4], rel=1e-6) and float(residual @ residual) < 1e-12
    assert jac.shape == (60, 2)
    # an optimum beyond a bound stops at the bound
    x, _, _ = least_squares(fit, np.array([1.0, 1.0]), np.array([0.0, 0.01]), np.array([1.5, 5.0]),
                            np.array([1.0, 1.0]))  # fmt: skip
    assert x[0] == 1.5


def test_identification_imports_without_scipy():
    script = (
        "import sys; sys.modules['scipy'] = None; sys.modules['scipy.optimize'] = None\n"
        "import agvfmu.sim.identification as i; print(i.identify_response.__name__)"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
