"""Vehicle files (agvfmu.sim.vehiclefile): written, read back, bad ones refused by name."""

from __future__ import annotations

from pathlib import Path

import pytest

from agvfmu.core import Response
from agvfmu.errors import ScenarioError
from agvfmu.sim.vehiclefile import VehicleFile, load_vehicle, write_vehicle


def test_round_trip_and_nearest_plant(tmp_path: Path) -> None:
    response = Response(speed_dead_time=0.25, yaw_dead_time=0.05, speed_lag=0.12, accel_max=1.0, yaw_gain=0.5)
    written = VehicleFile.from_response(response, fit={"speed_rms": 0.01}, name="rover", source="test")
    path = write_vehicle(tmp_path / "rover.toml", written)
    read = load_vehicle(path)
    assert read == written
    options = read.plant_options()
    assert (options.dead_time, options.wheel_lag, options.wheel_accel_max) == (0.25, 0.12, 10.0)
    assert not (tmp_path / "rover.toml.part").exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[plant]\ndead_time = 0.1\n", "no \\[response\\]"),
        ("[response]\nspeed_dead_tim = 0.1\n", "speed_dead_tim"),
        ("[response]\nspeed_lag = -1.0\n", "speed_lag"),
        ("[response]\nspeed_lag = nan\n", "speed_lag"),
        ("[response]\nspeed_lag = 'x'\n", "speed_lag"),
        ("[response]\n[plant]\nwheel_lag = -1.0\n", "wheel_lag"),
        ("wheels = 3\n[response]\n", "wheels"),
        ("[response\n", "cannot read"),
    ],
)
def test_bad_files_name_what_is_wrong(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=message):
        load_vehicle(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="not found"):
        load_vehicle(tmp_path / "none.toml")
