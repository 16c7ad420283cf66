"""The in-process law and AGVTracker.fmu give the same setpoints on a recorded pose sequence."""

import numpy as np

from agvfmu.mavlink.control import FMULaw, InProcessLaw, Limits, body_setpoint
from agvfmu.mavlink.frames import Pose, ned_from_pose, pose_from_ned
from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import simulate


def recorded_poses():
    """Reference samples and NED poses of a closed-loop run with a lagging, noisy vehicle."""
    scenario = load_scenario("warehouse-route").replace(
        plant={"dead_time": 0.25, "wheel_lag": 0.1, "wheel_accel_max": 10.0, "noise_position_std": 0.01,
               "noise_heading_std": 0.01, "noise_seed": 7},
        tracker={"k1": 0.5, "k2": 1.0, "k3": 4.0, "k4": 3.0, "wheel_speed_max": 12.0},
    )  # fmt: skip
    run = simulate(scenario, step=0.04, stop_time=30.0)
    reference = scenario.make_reference()
    samples = [reference.sample(t) for t in run["time"]]
    # what arrives over MAVLink: NED, yaw in (-pi, pi], float32 on the wire
    ned = [ned_from_pose(x, y, th) for x, y, th in zip(run["x"], run["y"], run["theta"], strict=True)]
    poses = [pose_from_ned(*np.float32(p).astype(float)) for p in ned]
    return scenario, samples, poses


def test_fmu_and_in_process_law_give_the_same_setpoints(fmu_dir):
    scenario, samples, poses = recorded_poses()
    limits = Limits(speed_max=0.6, yaw_rate_max=1.2)
    vehicle = scenario.tracker_vehicle()
    in_process = InProcessLaw(scenario)
    fmu = FMULaw(fmu_dir / "AGVTracker.fmu", scenario)
    try:
        a = np.array(
            [body_setpoint(in_process(s, p), vehicle, limits) for s, p in zip(samples, poses, strict=True)]
        )
        b = np.array([body_setpoint(fmu(s, p), vehicle, limits) for s, p in zip(samples, poses, strict=True)])
        outputs = [tuple(fmu(s, p)) for s, p in zip(samples[::97], poses[::97], strict=True)]
    finally:
        fmu.close()
    np.testing.assert_allclose(b, a, rtol=0.0, atol=1e-9)
    # the sequence exercises the law: large and small commands, and both limits
    assert a[:, 2].any() and not a[:, 2].all()
    assert np.ptp(a[:, 1]) > 1.0
    for out, (s, p) in zip(outputs, zip(samples[::97], poses[::97], strict=True), strict=True):
        np.testing.assert_allclose(out[:7], tuple(in_process(s, p))[:7], rtol=0.0, atol=1e-12)


def test_pose_conversion_round_trips_and_follows_design_section_2():
    # north-facing vehicle at 3 m north, 2 m east: tracker x = east, y = north, theta = pi/2
    assert pose_from_ned(3.0, 2.0, 0.0) == Pose(2.0, 3.0, np.pi / 2)
    # yaw 90 deg (east, clockwise) is theta 0; yaw -90 deg (west) is theta pi
    np.testing.assert_allclose(pose_from_ned(0.0, 0.0, np.pi / 2), (0.0, 0.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(pose_from_ned(0.0, 0.0, -np.pi / 2), (0.0, 0.0, np.pi), atol=1e-15)
    rng = np.random.default_rng(3)
    for x, y, th in rng.uniform(-10, 10, size=(100, 3)):
        back = pose_from_ned(*ned_from_pose(x, y, th))
        np.testing.assert_allclose(back[:2], (x, y))
        assert abs(np.remainder(back.theta - th + np.pi, 2 * np.pi) - np.pi) < 1e-12
        assert -np.pi < back.theta <= np.pi
