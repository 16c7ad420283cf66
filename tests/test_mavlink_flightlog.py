"""The flight log's CSV: the columns, exact numbers, nan where a tick had nothing."""

import csv
import math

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
