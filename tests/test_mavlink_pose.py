"""The pose assembler, driven with explicit stamps and arrival times."""

import math

import pytest

from agvfmu.mavlink.pose import PoseAssembler


def test_a_position_and_an_attitude_of_one_stamp_make_one_pose_in_the_tracker_frame():
    poses = PoseAssembler()
    assert not poses.position(1000, 3.0, -2.0, arrival=5.000)  # half a pose
    assert poses.latest is None and poses.fresh is None
    assert poses.attitude(1000, 0.7, arrival=5.002)
    latest = poses.latest
    # x east = NED y, y north = NED x, theta = pi/2 - yaw (counter-clockwise from east)
    assert latest.pose == pytest.approx((-2.0, 3.0, math.pi / 2 - 0.7))
    assert latest.stamp_ms == 1000
    assert latest.arrival == 5.002  # the later of the two halves
    assert poses.fresh is latest
    assert poses.age(5.5) == pytest.approx(0.498)


def test_halves_of_different_instants_are_not_paired():
    poses = PoseAssembler()
    poses.position(1000, 1.0, 1.0, arrival=1.0)
    assert not poses.attitude(1006, 0.0, arrival=1.0)  # 6 ms apart: two instants
    assert poses.latest is None
    assert poses.attitude(1005, 0.0, arrival=1.01)  # 5 ms: ArduPilot's one estimate
    assert poses.latest.stamp_ms == 1005


def test_a_repeated_half_is_not_a_new_pose_and_a_stale_half_is_not_reused():
    poses = PoseAssembler()
    poses.position(1000, 0.0, 0.0, arrival=1.0)
    poses.attitude(1000, 0.0, arrival=1.0)
    poses.consume()
    assert not poses.attitude(1000, 0.1, arrival=1.02)  # the same instant again
    assert poses.fresh is None and poses.time == 1.0
    # a new position alone does not pair with the old attitude
    assert not poses.position(1040, 5.0, 5.0, arrival=1.04)
    assert poses.latest.pose.x == 0.0
    assert poses.attitude(1040, 0.0, arrival=1.041)
    assert poses.fresh.pose == pytest.approx((5.0, 5.0, math.pi / 2))


def test_consume_marks_the_pose_used_and_age_and_rate_count_arrivals():
    poses = PoseAssembler()
    assert poses.time == -math.inf and poses.age(3.0) == math.inf
    for k in range(30):
        poses.position(40 * k, 0.0, 0.0, arrival=0.04 * k)
        poses.attitude(40 * k, 0.0, arrival=0.04 * k)
    assert poses.fresh is not None
    poses.consume()
    assert poses.fresh is None and poses.latest is not None
    assert poses.rate(0.04 * 29) == 26.0  # arrivals within the last second, inclusive
    assert poses.rate(10.0) == 0.0
