"""Scenario files: units, defaults, and clear refusals."""

import math

import pytest

from agvfmu.errors import ScenarioError
from agvfmu.sim.scenarios import list_scenarios, load_scenario, scenario_from_dict


def test_the_required_scenarios_exist_with_the_papers_values():
    assert {"paper-linear", "paper-circle", "straight-line", "warehouse-route"} <= set(list_scenarios())
    circle = load_scenario("paper-circle")
    assert circle.reference["theta_ref0"] == math.pi / 2
    assert circle.plant["theta0"] == pytest.approx(2 * math.pi / 3, abs=1e-15)
    assert (circle.gains().k1, circle.gains().k2, circle.gains().k3, circle.gains().k4) == (1.4, 1.4, 25, 5)
    linear = load_scenario("paper-linear")
    assert linear.reference["theta_ref0"] == pytest.approx(math.pi / 3, abs=1e-15)
    assert (linear.reference["v_ref0"], linear.reference["omega_ref0"]) == (0.2, 0.2)
    assert (linear.plant["x0"], linear.plant["y0"], linear.plant["theta0"]) == (1.3, 1.0, math.pi / 2)
    assert load_scenario("straight-line").reference["omega_ref0"] == 0.0
    assert load_scenario("warehouse-route").reference["route"]


def test_vehicle_geometry_reaches_both_tracker_and_plant():
    s = scenario_from_dict({"name": "t", "vehicle": {"wheel_radius": 0.07}})
    assert s.tracker["wheel_radius"] == s.plant["wheel_radius"] == 0.07
    s = scenario_from_dict({"name": "t", "vehicle": {"wheel_radius": 0.07}, "plant": {"wheel_radius": 0.08}})
    assert (s.tracker["wheel_radius"], s.plant["wheel_radius"]) == (0.07, 0.08)


@pytest.mark.parametrize(
    "data, message",
    [
        ({"name": "t", "tracker": {"k5": 1.0}}, "no parameter 'k5'"),
        ({"name": "t", "tracker": {"k1": -1.0}}, r"Gains\.k1"),
        ({"name": "t", "plant": {"dead_time": -1.0}}, r"dead_time"),
        ({"name": "t", "reference": {"route": "line x"}}, "numbers expected"),
        ({"name": "t", "reference": {"theta_ref0": 1.0, "theta_ref0_deg": 57}}, "twice"),
        ({"name": "t", "gains": {}}, "unknown key or section 'gains'"),
        ({"tracker": {}}, "no name"),
    ],
)
def test_bad_scenarios_are_refused_with_the_reason(data, message):
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(data)


def test_unknown_scenario_names_the_known_ones():
    with pytest.raises(ScenarioError, match="paper-circle"):
        load_scenario("no-such-scenario")


def test_replace_changes_only_known_parameters():
    s = load_scenario("paper-circle").replace(tracker={"k3": 10.0})
    assert s.gains().k3 == 10.0
    with pytest.raises(ScenarioError):
        s.replace(tracker={"k9": 1.0})
    with pytest.raises(ScenarioError, match=r"Gains\.k2"):
        s.replace(tracker={"k2": 0.0})


@pytest.mark.parametrize(
    "name, stem",
    [
        ("paper-circle", "paper-circle"),
        ("../../escape", "escape"),
        ("/etc/passwd", "etc-passwd"),
        ("a b/c", "a-b-c"),
        ("..", "scenario"),
        ("tuned (k1=0.5)", "tuned-k1-0.5"),
    ],
)
def test_a_scenario_name_becomes_a_safe_file_stem(name, stem):
    from agvfmu.sim.scenarios import file_stem

    assert file_stem(name) == stem
    assert "/" not in file_stem(name) and not file_stem(name).startswith(".")


def test_every_shipped_scenario_and_vehicle_has_the_name_the_commands_take():
    from agvfmu.paths import models_dir
    from agvfmu.sim.scenarios import scenario_path, shipped_scenarios, shipped_vehicles, vehicle_path

    files = {p.stem: p for folder in ("", "tuning") for p in (models_dir() / folder).glob("*.toml")}
    assert shipped_scenarios() == files and "laggy-circle" in files  # kills: models/tuning/ left out
    for name, path in files.items():
        assert scenario_path(name) == path
        assert load_scenario(name).name  # each loads by its name
    vehicles = {p.stem: p for p in (models_dir() / "vehicles").glob("*.toml")}
    assert shipped_vehicles() == vehicles and vehicle_path("skid-steer-s8") == vehicles["skid-steer-s8"]
    with pytest.raises(ScenarioError, match=r"no vehicle file 'nope'.*skid-steer-s8"):
        vehicle_path("nope")
    with pytest.raises(ScenarioError, match=r"no scenario 'nope'.*laggy-circle"):
        load_scenario("nope")


def test_a_scenario_includes_a_shipped_vehicle_by_its_name(tmp_path):
    from agvfmu.sim.scenarios import shipped_vehicles
    from agvfmu.sim.vehiclefile import load_vehicle

    (tmp_path / "s.toml").write_text('name = "s"\nvehicle = "skid-steer-s8"\n', encoding="utf-8")
    assert (
        load_scenario(tmp_path / "s.toml").response
        == load_vehicle(shipped_vehicles()["skid-steer-s8"]).response
    )


@pytest.mark.parametrize(
    "content, message",
    [
        (b"PK\x03\x04" + bytes(200), r"not a scenario file \(TOML text\): it is an FMU or SSP package"),
        (bytes(range(256)), r"not a scenario file \(TOML text\): it is binary"),
        (b'name = "v"\nvehicle = "r.toml"\n[vehicle]\nwheel_radius = 0.1\n', r"gives vehicle twice"),
        (b'name = "g"\n[tracker]\nk1 = 2.0\nk3 = 9.0\n', r"gives k1, k3 but not k2, k4: give all four gains"),
    ],
    ids=["zip", "binary", "vehicle-twice", "some-gains"],
)
def test_a_file_that_is_no_scenario_is_refused_by_what_it_is(tmp_path, content, message):
    path = tmp_path / "x.toml"
    path.write_bytes(content)
    with pytest.raises(ScenarioError, match=message):
        load_scenario(path)
    with pytest.raises(ScenarioError, match="is a folder"):
        load_scenario(tmp_path)


def test_no_gains_at_all_are_the_defaults():
    s = scenario_from_dict({"name": "d", "tracker": {"wheel_speed_max": 10.0}})
    assert (s.gains().k1, s.gains().k2, s.gains().k3, s.gains().k4) == (1.4, 1.4, 25.0, 5.0)
