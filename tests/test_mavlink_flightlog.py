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


def test_a_predicting_gateway_logs_the_reference_at_each_measured_poses_own_instant(tmp_path):
    # kills: the gateway not passing pose_reference (the columns nan with a lead), or passing the
    # reference at the predicted instant (the row's own x_ref: the "v * lead worse")
    from agvfmu.core import Response
    from agvfmu.core.params import FIELD_GAINS
    from agvfmu.mavlink.gateway import GatewayConfig
    from agvfmu.mavlink.plan import make_plan
    from agvfmu.mavlink.simrover import SimRoverOptions
    from agvfmu.mavlink.simrun import simulate_gateway

    response = Response(speed_dead_time=0.1, speed_lag=0.1, yaw_dead_time=0.1, yaw_lag=0.05, pose_delay=0.02)
    plan = make_plan("line v=0.4", None, FIELD_GAINS)
    config = GatewayConfig(arm=True, duration=6.0, absolute=True, response=response, predict=True)
    log_path = tmp_path / "run.csv"
    run = simulate_gateway(plan, config, SimRoverOptions(ready_delay=1.0, response=response), log_path=log_path,
                           until=40.0)  # fmt: skip
    assert run.error is None and run.result.fault is None, (run.error, run.result)
    with log_path.open() as stream:
        rows = [{k: (v if k == "state" else float(v)) for k, v in r.items()} for r in csv.DictReader(stream)]
    tracking = [r for r in rows if r["state"] == "tracking"]
    assert len(tracking) > 100
    reference = plan.reference()  # absolute: the scenario's own reference
    gaps = []
    for r in tracking:
        assert r["lead"] > 0.05  # the delays ahead of the measured pose
        assert r["time_pose"] == pytest.approx(r["time"] - r["lead"], abs=1e-9)
        own = reference.sample(r["time_pose"])
        assert (r["x_ref_pose"], r["y_ref_pose"]) == pytest.approx((own.x, own.y), abs=1e-9)
        assert r["error_pose"] == pytest.approx(math.hypot(r["x"] - own.x, r["y"] - own.y), abs=1e-9)
        gaps.append(math.hypot(r["x_ref"] - own.x, r["y_ref"] - own.y))
    assert min(gaps) > 0.3 * 0.1  # the row's own reference is v * lead ahead of the pose's
