"""The route as numbers (agvfmu.core.route_table / route_from_table, and AGVReference's table
parameters): the segments' own numbers, so the string and the table are the same route."""

import math

import pytest

from agvfmu.core import Arc, Line, make_reference, parse_route, route_from_table, route_table
from agvfmu.fmi.interface import REFERENCE, ROUTE_TABLE_ROWS, route_of_values, route_table_values, route_text

ROUTES = [
    "line 4; arc 1 90; line 1; arc 1 90; line 4; arc 0.8 -90; line 2",
    "arc 0.3 -270.5",
    "line 1e-3; arc 2.5 1e-7; line 7.25",
    "; ".join(["line 0.1"] * ROUTE_TABLE_ROWS),
]


@pytest.mark.parametrize("route", ROUTES)
def test_a_route_and_its_table_are_the_same_segments_bit_for_bit(route):
    segments = parse_route(route)
    lengths, radii, angles = route_table(segments, ROUTE_TABLE_ROWS)
    assert len(lengths) == len(radii) == len(angles) == ROUTE_TABLE_ROWS
    assert route_from_table(lengths, radii, angles) == segments
    assert route_of_values(route_table_values(route)) == segments  # through the FMU's parameter names
    # and the reference driven along it
    by_string = make_reference(0.0, 0.0, 0.0, 0.5, 0.0, route=route, ramp_time=0.1)
    by_table = make_reference(0.0, 0.0, 0.0, 0.5, 0.0, route=segments, ramp_time=0.1)
    for t in (0.0, 0.05, 1.0, 3.3, 50.0):
        assert by_string.sample(t) == by_table.sample(t)


def test_rows_are_lines_arcs_or_empty_and_the_angle_is_in_radians():
    lengths, radii, angles = route_table((Line(4.0), Arc(1.0, math.pi / 2)), 3)
    assert (lengths, radii, angles) == ((4.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, math.pi / 2, 0.0))
    values = route_table_values("line 4; arc 1 90")
    assert values == {
        "route_length_1": 4.0, "route_length_2": 0.0, "route_radius_1": 0.0, "route_radius_2": 1.0,
        "route_angle_1": 0.0, "route_angle_2": math.radians(90),
    }  # fmt: skip
    assert all(REFERENCE[name].encodes == "route" for name in values)
    assert route_table_values("") == {} and route_of_values({}) == () and route_text({}) == ""


@pytest.mark.parametrize(
    "table, words",
    [
        (((4.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), "row 3 follows the empty row 2"),
        (((4.0,), (1.0,), (0.0,)), "row 1 (4.0, 1.0, 0.0): a line is (length, 0, 0)"),
        (((0.0,), (1.0,), (0.0,)), "route table row 1: Arc.angle must not be 0"),
        (((0.0,), (-1.0,), (0.5,)), "route table row 1: Arc.radius must be > 0"),
        (((-2.0,), (0.0,), (0.0,)), "route table row 1: Line.length must be > 0"),
        (((math.nan,), (0.0,), (0.0,)), "route table row 1: Line.length"),
    ],
)
def test_a_bad_table_names_its_row(table, words):
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
        route_from_table(*table)


def test_a_route_longer_than_the_table_is_refused():
    with pytest.raises(ValueError, match="17 segments: the table has 16 rows"):
        route_table_values("; ".join(["line 1"] * 17))
