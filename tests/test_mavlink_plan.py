"""Trajectory specs, placement relative to the vehicle, the gains file, and bad input on the CLI."""

import math
import subprocess
import sys

import pytest

from agvfmu.core import ConstantCurvature, Route, tracking_error
from agvfmu.errors import ScenarioError
from agvfmu.mavlink.frames import Pose
from agvfmu.mavlink.plan import make_plan, place_reference
from tests.helpers.loopback import free_port


def test_inline_specs_make_the_core_references():
    line = make_plan("line v=0.4").reference()
    assert isinstance(line, ConstantCurvature) and (line.v, line.omega) == (0.4, 0.0)
    arc = make_plan("arc v=0.5 omega=0.25").reference()
    assert isinstance(arc, ConstantCurvature) and (arc.v, arc.omega) == (0.5, 0.25)
    assert make_plan("arc v=0.5 radius=-2").reference().omega == -0.25
    route = make_plan("route v=0.5 ramp=2: line 4; arc 1 90; line 2").reference()
    assert isinstance(route, Route) and route.cruise_speed == 0.5 and route.ramp_time == 2.0
    assert route.length == pytest.approx(6.0 + math.pi / 2)
    assert make_plan("ROUTE: line 3").reference().cruise_speed == 0.5


@pytest.mark.parametrize(
    "spec, words",
    [
        ("line speed=3", "'speed=3' is not an option"),
        ("arc v=fast", "v= needs a number"),
        ("arc omega=1 radius=2", "not both"),
        ("route v=0.5", "needs segments"),
        ("route: line 4; turn 3", "expected 'line LENGTH'"),
        ("line: line 4", "only 'route'"),
        ("no-such-scenario", "no scenario"),
        ("", "empty"),
    ],
)
def test_bad_specs_say_why(spec, words):
    with pytest.raises(ScenarioError, match=words):
        make_plan(spec)


def test_placement_keeps_the_scenario_initial_tracking_error():
    plan = make_plan("paper-circle")
    vehicle = Pose(12.0, -3.0, -2.5)
    placed = place_reference(plan.reference(), plan.start_pose, vehicle, 0.0)
    r0 = plan.reference().sample(0.0)
    s = plan.start_pose
    expected = tracking_error(s.x, s.y, s.theta, r0.x, r0.y, r0.theta)
    p0 = placed.sample(0.0)
    got = tracking_error(vehicle.x, vehicle.y, vehicle.theta, p0.x, p0.y, p0.theta)
    assert got == pytest.approx(expected, abs=1e-12)
    # and the motion is rigid: later samples keep their distances to the start
    for t in (3.0, 10.0):
        a, b = plan.reference().sample(t), placed.sample(t)
        assert math.hypot(a.x - s.x, a.y - s.y) == pytest.approx(math.hypot(b.x - vehicle.x, b.y - vehicle.y))


def test_gains_file_is_a_scenario_file(tmp_path):
    path = tmp_path / "tuned.toml"
    path.write_text(
        'name = "tuned"\n[tracker]\nk1 = 0.7\nk2 = 1.1\nk3 = 3.0\nk4 = 2.0\nwheel_speed_max = 9.0\n'
    )
    plan = make_plan("paper-circle", path)
    assert (plan.gains().k1, plan.gains().k4, plan.scenario.tracker["wheel_speed_max"]) == (0.7, 2.0, 9.0)
    assert plan.scenario.reference["v_ref0"] == 0.2  # the trajectory is still the circle
    path.write_text('name = "bad"\n[tracker]\nk1 = -1\n')
    with pytest.raises(ScenarioError, match="k1"):
        make_plan("paper-circle", path)


@pytest.mark.parametrize(
    "args, words",
    [
        (["gateway", "--connect", "udpin:127.0.0.1:9", "--trajectory", "arc v=x"], "v= needs a number"),
        (
            ["gateway", "--connect", "udpin:127.0.0.1:9", "--trajectory", "line", "--rate", "0"],
            "rate must be > 0",
        ),
        (["gateway", "--connect", "nosuchscheme:1:2:3", "--trajectory", "line"], "cannot open"),
        (
            ["simrover", "--connect", "udpin:127.0.0.1:9", "--speed-dead-time", "-1"],
            "--speed-dead-time must be >= 0",
        ),
        (
            [
                "gateway",
                "--connect",
                f"udpin:127.0.0.1:{free_port()}",
                "--trajectory",
                "line",
                "--connect-timeout",
                "1",
            ],
            "no HEARTBEAT from a vehicle",
        ),
    ],
)
def test_cli_bad_input_exits_nonzero_with_one_line(args, words):
    done = subprocess.run([sys.executable, "-m", "agvfmu", *args], capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    assert words in done.stderr and "Traceback" not in done.stderr


def test_the_gateways_default_gains_are_the_committed_tuning_result():
    """FIELD_GAINS are what the committed field-family tuning wrote, and the gateway's plan takes them."""
    import dataclasses

    from agvfmu.core.params import FIELD_GAINS
    from agvfmu.mavlink.plan import gains_from_file, make_plan
    from agvfmu.paths import models_dir

    tuned = gains_from_file(models_dir() / "tuning" / "field-family-tuned.toml")
    assert {k: tuned[k] for k in ("k1", "k2", "k3", "k4")} == dataclasses.asdict(FIELD_GAINS)
    report = (models_dir() / "tuning" / "field-family-tuning.md").read_text()
    assert f"{FIELD_GAINS.k1:.4g}, {FIELD_GAINS.k2:.4g}, {FIELD_GAINS.k3:.4g}, {FIELD_GAINS.k4:.4g}" in report
    plan = make_plan("paper-circle", None, FIELD_GAINS)
    assert plan.scenario.gains() == FIELD_GAINS
    assert make_plan("paper-circle").scenario.gains() != FIELD_GAINS  # the scenario's own, when not asked


def test_the_frames_velocity_conversions_invert_each_other():
    """Forward speed and yaw rate to NED and back, with the signs of Rover's messages."""
    import math

    from agvfmu.mavlink.frames import (
        ned_velocity,
        omega_from_yawspeed,
        speed_from_ned_velocity,
        yawspeed_from_omega,
    )

    assert ned_velocity(1.0, 0.0) == pytest.approx((0.0, 1.0))  # heading east: vy (east) positive
    for v, theta in ((0.7, 0.3), (-0.4, 2.9), (1.2, -1.7)):
        assert speed_from_ned_velocity(*ned_velocity(v, theta), theta) == pytest.approx(v)
    assert speed_from_ned_velocity(0.0, 1.0, math.pi) == pytest.approx(-1.0)  # reversing west
    assert yawspeed_from_omega(0.5) == -0.5 and omega_from_yawspeed(yawspeed_from_omega(0.5)) == 0.5
