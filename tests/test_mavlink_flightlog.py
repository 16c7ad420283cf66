"""The flight log's CSV: the columns, exact numbers, nan where a tick had nothing."""

import csv
import math

import pytest

from agvfmu.core import ReferenceSample, TrackerOutput
from agvfmu.mavlink.ardupilot import Setpoint
from agvfmu.mavlink.flightlog import LOG_COLUMNS, FlightLog
from agvfmu.mavlink.frames import Pose


def test_rows_read_back_exactly(tmp_path):
    path = tmp_path / "logs" / "flight.csv"
    sample = ReferenceSample(1.0, 2.0, 0.3, 0.4, 0.05, 0.01, -0.02)
    output = TrackerOutput(3.1, 2.9, 0.41, 0.06, 0.1 / 3, -0.2, 0.03, False)
    with FlightLog(path) as log:
        log.write(100.25, "tracking", Pose(0.9, 2.1, 0.29), 0.004, 1.5, sample, output, Setpoint(0.3, -0.06))
        log.write(100.5, "stopped: pose stale", Pose(0.9, 2.1, 0.29), 0.254, setpoint=Setpoint(0.0, 0.0))
        log.write(100.0, "waiting: no pose yet", None, math.inf)
    with path.open() as stream:
        reader = csv.reader(stream)
        assert tuple(next(reader)) == LOG_COLUMNS
        rows = [dict(zip(LOG_COLUMNS, r, strict=True)) for r in reader]
    track, stop, wait = rows
    assert float(track["time"]) == 1.5 and float(track["wall_time"]) == 100.25
    assert [
        float(track[k]) for k in ("x_ref", "y_ref", "theta_ref", "v_ref", "omega_ref", "dv_ref", "domega_ref")
    ] == list(sample)
    assert [float(track[k]) for k in ("x", "y", "theta")] == [0.9, 2.1, 0.29]
    assert float(track["x_e"]) == 0.1 / 3  # repr: exact
    assert [float(track[k]) for k in ("omega_left", "omega_right", "v_cmd", "omega_cmd")] == [
        3.1,
        2.9,
        0.41,
        0.06,
    ]
    assert (float(track["v_sp"]), float(track["yaw_rate_sp"]), float(track["pose_age"])) == (
        0.3,
        -0.06,
        0.004,
    )
    assert track["state"] == "tracking"
    assert stop["state"] == "stopped: pose stale" and math.isnan(float(stop["time"]))
    assert math.isnan(float(stop["x_ref"])) and (float(stop["v_sp"]), float(stop["yaw_rate_sp"])) == (
        0.0,
        0.0,
    )
    assert (
        math.isnan(float(wait["x"]))
        and math.isnan(float(wait["v_sp"]))
        and float(wait["pose_age"]) == math.inf
    )


def test_no_path_writes_nothing(tmp_path):
    with FlightLog(None) as log:
        log.write(1.0, "tracking", None, 0.0)
    assert list(tmp_path.iterdir()) == []


def _rows(path):
    with path.open() as stream:
        reader = csv.reader(stream)
        assert tuple(next(reader)) == LOG_COLUMNS
        return [dict(zip(LOG_COLUMNS, r, strict=True)) for r in reader]


def test_a_predicting_row_pairs_the_measured_pose_with_the_reference_at_its_own_instant(tmp_path):
    path = tmp_path / "flight.csv"
    law_reference = ReferenceSample(1.2, 2.0, 0.3, 0.5, 0.0, 0.0, 0.0)  # at time, lead s after the pose
    own = ReferenceSample(1.1, 2.0, 0.28, 0.5, 0.0, 0.0, 0.0)  # at the measured pose's instant
    output = TrackerOutput(3.0, 3.0, 0.5, 0.0, 0.01, 0.02, 0.0, False)
    with FlightLog(path) as log:
        log.write(
            10.0, "tracking", Pose(1.07, 2.04, 0.31), 0.01, 5.0, law_reference, output, Setpoint(0.5, 0.0),
            Pose(1.17, 2.05, 0.31), 0.2, own,
        )  # fmt: skip
        log.write(10.04, "tracking", Pose(1.09, 2.0, 0.3), 0.01, 5.04, law_reference, output, None, None, 0.2)
    predicted, unknown = _rows(path)
    assert float(predicted["time_pose"]) == 5.0 - 0.2
    assert [float(predicted[k]) for k in ("x_ref_pose", "y_ref_pose", "theta_ref_pose")] == [1.1, 2.0, 0.28]
    assert float(predicted["error_pose"]) == math.hypot(
        1.07 - 1.1, 2.04 - 2.0
    )  # 5 cm, not the 13 cm to x_ref
    assert float(predicted["theta_error_pose"]) == 0.31 - 0.28
    assert float(predicted["x_law"]) == 1.17 and float(predicted["lead"]) == 0.2
    # predicting, but no reference at the pose's instant given: nothing is made up
    assert all(math.isnan(float(unknown[k])) for k in ("time_pose", "x_ref_pose", "error_pose"))


def test_without_prediction_the_pose_and_the_law_share_the_reference(tmp_path):
    path = tmp_path / "flight.csv"
    sample = ReferenceSample(1.0, 0.0, 3.1, 0.5, 0.0, 0.0, 0.0)
    output = TrackerOutput(3.0, 3.0, 0.5, 0.0, 0.0, 0.0, 0.0, False)
    with FlightLog(path) as log:
        log.write(1.0, "tracking", Pose(1.0, 0.03, -3.1), 0.0, 2.0, sample, output, Setpoint(0.5, 0.0))
        log.write(1.5, "stopped: pose stale", Pose(1.0, 0.03, -3.1), 0.3, setpoint=Setpoint(0.0, 0.0))
    row, stop = _rows(path)
    assert float(row["time_pose"]) == 2.0 and float(row["x_ref_pose"]) == 1.0
    assert float(row["error_pose"]) == 0.03
    assert float(row["theta_error_pose"]) == pytest.approx(
        2 * math.pi - 6.2, abs=1e-12
    )  # wrapped into (-pi, pi]
    assert math.isnan(float(stop["error_pose"]))
