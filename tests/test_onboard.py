"""agvfmu onboard: the generated Lua run in a Lua interpreter (lupa, Lua 5.4, double precision).

The script's traced kernels against the Python functions they are traced from (bit for bit),
the whole script against the Python twin made of the gateway's own parts (the same commands,
texts and log numbers, bit for bit, on a simulated vehicle, with late updates), its safety
(every stop zero speed and turn rate and a named text), ArduPilot's limits (100 locals a
function, 10,000 instructions an update, no allocation in the update loop, parameter names of
16 characters), the log read back into the gateway's CSV columns, and its single-precision
cost (the traced graph in numpy float32).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import random
import re
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from lupa import lua54

from agvfmu.core import ConstantCurvature, Gains, ReferenceSample, Response, Vehicle, track, tracking_error
from agvfmu.core.kinematics import body_velocity, select_scalar
from agvfmu.core.response import (
    RoverModel,
    _channel,
    _Segment,
    command_for,
    compose_pose,
    delivered_yaw_rate,
    relative_pose,
)
from agvfmu.fmi.native.trace import INPUTS, PARAMETERS, Traced
from agvfmu.mavlink.control import Limits, body_setpoint
from agvfmu.mavlink.flightlog import LOG_COLUMNS
from agvfmu.mavlink.frames import Pose, pose_from_ned, yaw_rate_from_omega
from agvfmu.mavlink.plan import place_reference
from agvfmu.onboard import emulate
from agvfmu.onboard.logread import ONBOARD_COLUMNS, POSE_COLUMNS, run_errors, runs_from_records, write_csv
from agvfmu.onboard.lua import lua_kernel, lua_program
from agvfmu.onboard.script import (
    CAUSES,
    MESSAGES,
    UPDATE_STALE,
    OnboardPlan,
    generate_script,
    make_onboard_plan,
    parameter_defaults,
)
from agvfmu.onboard.twin import OnboardTwin, VehicleState
from agvfmu.sim.vehiclefile import VehicleFile, write_vehicle
from tests.helpers.onboard import LuaAutopilot, closed_loop

ROUTE = "warehouse-route"
CAR_ROUTE = "route v=0.4: line 4; arc 1.5 90; line 2; arc 1.5 -90; line 2"
SKID = Response(speed_dead_time=0.17, speed_lag=0.157, accel_max=1.03, yaw_dead_time=0.06, yaw_accel_max=2.1)
CAR = Response(
    speed_dead_time=0.2, yaw_dead_time=0.06, speed_lag=0.15, yaw_lag=0.05, accel_max=1.0, yaw_accel_max=2.1,
    yaw_full_speed=0.8, turn_radius_min=0.9, yaw_gain=0.9, speed_gain=1.05,
)  # fmt: skip


@pytest.fixture(scope="module")
def vehicle_files(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("vehicles")
    return {
        name: write_vehicle(folder / f"{name}.toml", VehicleFile(r))
        for name, r in (("skid", SKID), ("car", CAR))
    }


def _kernel_module(plan: OnboardPlan) -> object:
    """The plan's kernels (and the script's copysign and wrap) as a table of Lua functions."""
    kernels = plan.kernels()
    template = (Path(emulate.__file__).parent / "template.lua").read_text()
    prelude = template[template.index("local sin, cos") : template.index("-- generated kernels")]
    text = (
        prelude
        + lua_program(kernels.tracker, "agv_tracker", INPUTS + PARAMETERS)
        + "\n".join(lua_kernel(k) for k in kernels.kernels)
    )
    names = ["agv_tracker", "wrap", "copysign"] + [k.name for k in kernels.kernels]
    return lua54.LuaRuntime(unpack_returned_tuples=True).execute(
        text + "\nreturn {" + ", ".join(f"{n}={n}" for n in names) + "}"
    )


def _same(a: float, b: float) -> bool:
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b) or (math.isnan(a) and math.isnan(b))


def _equal(lua: tuple | float, python: tuple | float) -> None:
    lua = lua if isinstance(lua, tuple) else (lua,)
    python = python if isinstance(python, tuple) else (python,)
    assert len(lua) == len(python)
    for a, b in zip(lua, python, strict=True):
        if isinstance(b, bool):
            assert a is b
        else:
            assert _same(float(a), float(b)), (lua, python)


# -- the tracer's new traced comparisons ---------------------------------------------------


def test_the_tracer_compares_for_equality_only_where_a_kernel_asks():
    from agvfmu.fmi.native.trace import Node, _Recorder

    recorder = _Recorder()
    x = recorder.record(Node("input", ("x",)))
    with pytest.raises(TypeError, match="not compared for equality"):
        _ = x == 0.0
    allowing = _Recorder(equality=True)
    y = allowing.record(Node("input", ("y",)))
    ne = y != 0.0
    assert isinstance(ne, Traced) and allowing.nodes[ne.position].op == "ne"
    assert ((y > 0.0) & True) is not None and ((y > 0.0) & False) is False  # a decided condition folds


# -- kernels against the Python functions they are traced from ------------------------------


def _random_cases(rng: random.Random, n: int, scale: float = 5.0) -> list[list[float]]:
    special = [0.0, -0.0, 1e-9, -1e-5, math.pi, -math.pi, 3.5 * math.pi, 1.0, -1.0]
    return [
        [rng.choice(special) if rng.random() < 0.15 else rng.uniform(-scale, scale) for _ in range(12)]
        for _ in range(n)
    ]


def test_the_tracker_in_lua_is_the_python_law_bit_for_bit():
    lua = _kernel_module(make_onboard_plan(ROUTE))
    rng = random.Random(17)
    for row in _random_cases(rng, 4000):
        gains = Gains(*(abs(v) + 0.05 for v in row[8:12]))
        vehicle = Vehicle(0.1, 0.5, rng.choice([0.0, 4.0]))
        reference = ReferenceSample(
            row[0], row[1], 4 * row[2], row[3] / 5, row[4] / 5, row[5] / 5, row[6] / 5
        )
        pose = (row[7], row[0] * row[1] / 5, 4 * row[11])
        expected = track(reference, *pose, gains, vehicle)
        got = lua.agv_tracker(
            *reference, *pose, *dataclasses.astuple(gains), 0.1, 0.5, vehicle.wheel_speed_max
        )
        _equal(got, tuple(expected))


@pytest.mark.slow
def test_every_kernel_in_lua_is_its_python_function_bit_for_bit(vehicle_files):
    plan = make_onboard_plan(CAR_ROUTE, vehicle_files["car"])
    constant = _kernel_module(make_onboard_plan("arc v=0.3 radius=1.5"))
    lua = _kernel_module(plan)
    model, response = plan.model, plan.response
    assert model is not None and response is not None
    geometry = plan.vehicle
    rng = random.Random(5)
    for row in _random_cases(rng, 1500):
        a, b, c, d, e, f, g, h, i, j = row[:10]
        _equal(lua.wrap(7 * a), _wrap_python(7 * a))
        _equal(lua.copysign(a, b), math.copysign(a, b))
        _equal(lua.agv_pose(a, b, c), tuple(pose_from_ned(a, b, c)))
        placed = place_reference(ConstantCurvature(a, b, c), Pose(d, e, f), Pose(g, h, i), 0.0)
        _equal(lua.agv_place(a, b, c, d, e, f, g, h, i), (placed.x0, placed.y0, placed.theta0))
        _equal(lua.agv_error(a, b, c, d, e, f), tuple(tracking_error(a, b, c, d, e, f)))
        _equal(lua.agv_body(a, b), body_velocity(a, b, geometry))
        limits = Limits(abs(c) * rng.choice([0.0, 1.0]), abs(d) * rng.choice([0.0, 1.0]))
        output = dataclasses.make_dataclass("O", ["omega_left", "omega_right"])(a, b)
        v, w, limited = body_setpoint(output, geometry, limits)
        _equal(lua.agv_limit(a, b, limits.speed_max, limits.yaw_rate_max), (v, w, 1.0 if limited else 0.0))
        yaw_max = abs(e) * rng.choice([0.0, 1.0])
        mapped = command_for(response, a / 5, b / 5, c / 5, d / 5, yaw_max, dv_ref=f / 5, domega_ref=g / 5)
        _equal(lua.agv_command(a / 5, b / 5, c / 5, d / 5, yaw_max, f / 5, g / 5), mapped)
        _equal(lua.agv_setpoint(a), (yaw_rate_from_omega(a), math.degrees(yaw_rate_from_omega(a))))
        _equal(lua.agv_radians(a * 40), math.radians(a * 40))
        dt = abs(h) / 50
        _equal(lua.agv_speed_channel(c, a, b, dt), _channel(c, a, b, dt, model.speed_lag, model.accel_max))
        _equal(lua.agv_yaw_channel(c, a, b, dt), _channel(c, a, b, dt, model.yaw_lag, model.yaw_accel_max))
        delivered = delivered_yaw_rate(a, b / 5, model, abs, min, math.copysign, select_scalar)
        _equal(lua.agv_deliver(a, b / 5), delivered)
        rover = RoverModel(a, b, c)
        turn = e / rng.choice([1.0, 1e6])
        rover._move(0.0, d, turn, dt)
        _equal(lua.agv_move(a, b, c, d, turn, dt), rover.pose)
        rover = RoverModel(a, b, c, record=1.0)
        rover.t = abs(i)
        rover._history = deque([_Segment(j, d, e, f, g / 5, h / 5)])
        at = abs(i) * rng.choice([0.5, 1.0, 2.0]) + j * 0.0
        _equal(lua.agv_pose_at(at, rover.t, a, b, c, j, d, e, f, g / 5, h / 5), rover.pose_at(at))
        motion = relative_pose((d, e, f), (g, h, i))
        _equal(lua.agv_predict(a, b, c, d, e, f, g, h, i), compose_pose((a, b, c), motion))
        sample = ConstantCurvature(a, b, c, d / 5, e / 5, 0.0).sample(abs(f) * 3)
        _equal(constant.agv_constant_curvature(abs(f) * 3, a, b, c, d / 5, e / 5, 0.0), tuple(sample))


def _wrap_python(angle: float) -> float:
    from agvfmu.core import wrap_angle

    return wrap_angle(angle)


def test_the_route_in_lua_samples_as_the_python_route():
    plan = make_onboard_plan(ROUTE)
    lua = _kernel_module(plan)
    route = place_reference(plan.reference, plan.start_pose, Pose(1.5, -2.0, 0.7), 0.0)
    starts = []
    x, y, theta, s = route.x0, route.y0, route.theta0, 0.0
    for segment in route.segments:
        starts.append((x, y, theta))
        x, y, theta, s = lua.agv_route_join(x, y, theta, s, segment.length, segment.curvature)
    assert [tuple(p[:3]) for p in route._starts] == starts
    for t in np.linspace(-1.0, route.duration + 2.0, 2001):
        s, v, dv = lua.agv_route_progress(
            float(t), route.cruise_speed, route.ramp_time, 0.0, route.duration, route.length
        )
        _equal((s, v, dv), route.progress(float(t)))
        i = max(k for k, start in enumerate(route._s_starts) if start <= s)
        got = lua.agv_route_sample(s, v, dv, *starts[i], route.segments[i].curvature, route._s_starts[i])
        _equal(got, tuple(route.sample(float(t))))


# -- the script against the twin --------------------------------------------------------------


_CASES = {
    "route, no vehicle file": (ROUTE, None, SKID, {}),
    "circle, paper gains": ("paper-circle", None, SKID, {}),
    "route, skid file, prediction": (ROUTE, "skid", SKID, {}),
    "car route, car file, prediction": (CAR_ROUTE, "car", CAR, {}),
    "car arc, car file, no prediction": ("arc v=0.4 radius=1.5", "car", CAR, {"predict": False}),
    "route, absolute": (ROUTE, "skid", SKID, {"absolute": True}),
    "line at 25 Hz, skid file": ("line v=0.5", "skid", SKID, {"rate": 25.0}),
    "route, skid file, velocity reported 3 cm/s slow": (ROUTE, "skid", SKID, {"velocity_bias": 0.03}),
    "car route, no prediction, velocity 2 cm/s fast": (
        CAR_ROUTE,
        "car",
        CAR,
        {"predict": False, "velocity_bias": -0.02},
    ),
}


@pytest.mark.parametrize("case", sorted(_CASES))
def test_the_script_sends_what_the_twin_sends_bit_for_bit(case, vehicle_files):
    spec, file, response, options = _CASES[case]
    vehicle = vehicle_files.get(file) if file else None
    plan = make_onboard_plan(spec, vehicle, predict=options.get("predict"), rate=options.get("rate", 50.0))
    if options.get("absolute"):
        plan = dataclasses.replace(plan, absolute=True)
    autopilot, twin = LuaAutopilot(generate_script(plan)), OnboardTwin(plan)
    rng = random.Random(case)
    late = lambda delay: rng.choice([delay, delay, delay + 7, delay + 19, delay + 60, 400])  # noqa: E731
    lua_vehicle, twin_vehicle = closed_loop(
        autopilot,
        response,
        24.0,
        twin,
        0.3,
        -0.2,
        0.4,
        late=late,
        velocity_bias=options.get("velocity_bias", 0.0),
    )
    assert len(autopilot.commands) == len(twin.commands) > 150
    assert autopilot.commands == twin.commands
    assert lua_vehicle.pose == twin_vehicle.pose
    assert autopilot.texts[1:] == twin.texts
    ticks = {(r["R"], r["N"]): r for r in autopilot.rows("AGVT")}
    errors = {(r["R"], r["N"]): r for r in autopilot.rows("AGVM")}
    assert len(ticks) == len(twin.ticks)
    for record in twin.ticks:
        row, at_pose = ticks[(record.run, record.tick)], errors[(record.run, record.tick)]
        _equal(
            (row["T"], row["XR"], row["YR"], row["X"], row["Y"]),
            (record.t_law, *record.sample[:2], *record.pose[:2]),
        )
        _equal((at_pose["TM"], at_pose["EX"], at_pose["EY"]), (record.pose_time, *record.error_at_pose[:2]))


# -- safety ------------------------------------------------------------------------------------

_ZERO = (0.0, 0.0)


def _running(plan: OnboardPlan, seconds: float = 3.0, **options) -> tuple[LuaAutopilot, OnboardTwin]:
    autopilot, twin = LuaAutopilot(generate_script(plan)), OnboardTwin(plan)
    closed_loop(autopilot, SKID, seconds, twin, **options)
    return autopilot, twin


def _stop_text(autopilot: LuaAutopilot) -> str:
    stops = [t for t in autopilot.texts if re.match(r"AGV: run \d+ stop: ", t)]
    assert stops, autopilot.texts
    return stops[-1]


def _events(**at):
    """An event that sets the vehicle's fields from time ``at['t']`` on."""
    t0 = at.pop("t")

    def event(t: float, state: VehicleState) -> None:
        if t >= t0:
            for name, value in at.items():
                if name == "shift":
                    state.ned = (state.ned[0] + value, state.ned[1], state.ned[2])
                elif name == "ned":
                    state.ned = value
                else:
                    setattr(state, name, value)

    return event


@pytest.mark.parametrize(
    ("event", "text"),
    [
        (_events(t=3.0, mode=4), "mode HOLD, not GUIDED"),
        (_events(t=3.0, armed=False), "disarmed"),
        (_events(t=3.0, healthy=False), "EKF unhealthy"),
        (_events(t=3.0, ned=None), "no EKF position"),
        (_events(t=3.0, ned=(math.nan, 0.0, 0.0)), "pose not finite"),
        (_events(t=3.0, shift=5.0), "pose jumped 5"),
    ],
)
def test_a_bad_state_stops_the_run_with_zero_commands_and_a_named_text(event, text):
    plan = make_onboard_plan(ROUTE)
    autopilot, twin = _running(plan, 5.0, event=event)
    stop = _stop_text(autopilot)
    assert stop.startswith(f"AGV: run 1 stop: {text}"), stop
    stopped_at = autopilot.texts.index(stop)
    assert autopilot.commands[-3:] == [_ZERO] * 3  # the stop and FINAL_STOP_SETPOINTS - 1 more
    assert autopilot.params["AGV_ENABLE"] == 0.0
    assert autopilot.commands == twin.commands and autopilot.texts[1:] == twin.texts
    assert stopped_at == len(autopilot.texts) - 1  # nothing after the stop: the run has ended
    stops = autopilot.rows("AGVS")
    assert len(stops) == 1 and CAUSES[stops[0]["St"] - 2].text.split("%")[0].rstrip() in text + " "


def test_leaving_guided_is_never_overruled_and_a_finished_run_leaves_the_vehicle_in_hold():
    plan = make_onboard_plan(ROUTE)
    left, _ = _running(plan, 5.0, event=_events(t=3.0, mode=0))
    assert left.modes == [] and left.state.mode == 0  # the pilot's MANUAL stands
    done, twin = _running(plan, 5.0, params={"AGV_DUR": 3.0})
    assert _stop_text(done) == "AGV: run 1 stop: tracked 3 s"
    assert done.modes == [4] == twin.modes  # HOLD (AGV_EXIT 1), it was still GUIDED
    stay, _ = _running(plan, 5.0, params={"AGV_DUR": 3.0, "AGV_EXIT": 0.0})
    assert stay.modes == []


def test_agv_enable_zero_stops_the_run():
    autopilot, twin = _running(make_onboard_plan(ROUTE), 2.0)
    autopilot.params["AGV_ENABLE"] = 0.0
    autopilot.step(4000)
    assert _stop_text(autopilot) == "AGV: run 1 stop: AGV_ENABLE set to 0" and autopilot.commands[-1] == _ZERO


@pytest.mark.parametrize("bias", [0.03, -0.03])
def test_a_velocity_reported_off_the_poses_own_is_learnt_and_the_position_tracks(bias, vehicle_files):
    """The vehicle reports its speed ``bias`` slower than its pose moves and its speed loop closes on
    that (SITL's EKF, issue 17): AGV_VBIAS 1 learns the bias and asks that much less; 0 leaves the
    law to hold the along-track error the bias needs (bias / k2)."""
    plan = make_onboard_plan("line v=0.5", vehicle_files["skid"], predict=False, duration=16.0)
    errors = {}
    for on in (0.0, 1.0):
        autopilot = LuaAutopilot(generate_script(plan))
        closed_loop(autopilot, SKID, 16.0, params={"AGV_VBIAS": on}, velocity_bias=bias)
        # after the start has settled (the setpoint-limited channel: 0.9 mm at 12 s, 2.6 mm at 10 s)
        rows = [r for r in autopilot.rows("AGVM") if r["TM"] >= 12.0]
        errors[on] = max(abs(r["EX"]) for r in rows)
        sent = [r["VS"] for r in autopilot.rows("AGVC")][-50:]
        if on:
            assert abs(sum(sent) / len(sent) - (0.5 - bias)) < 0.004  # the bias taken off what is asked
    assert errors[0.0] > 0.5 * abs(bias) / plan.gains.k2  # the law alone: about bias / k2 behind or ahead
    assert errors[1.0] < 0.002 < 0.1 * errors[0.0]


def test_diverging_is_a_fault():
    """A vehicle that does not move: the position error grows until the fault ends the run."""
    plan = make_onboard_plan(ROUTE)
    frozen = _events(t=0.0)
    autopilot = LuaAutopilot(generate_script(plan))
    frozen_response = dataclasses.replace(SKID, speed_gain=1e-9, yaw_gain=1e-9)
    closed_loop(autopilot, frozen_response, 8.0, event=frozen)
    assert _stop_text(autopilot).startswith("AGV: run 1 stop: diverging: error 1.")
    assert autopilot.commands[-1] == _ZERO


def test_the_laws_command_pinned_at_a_limit_is_a_fault_a_car_asked_its_full_steering_is_not(vehicle_files):
    plan = make_onboard_plan("arc v=0.4 radius=1.5", duration=6.0)
    slow = VehicleState(params={"WP_SPEED": 0.2, "ATC_STR_RAT_MAX": 120.0})
    autopilot = LuaAutopilot(generate_script(plan), slow)
    twin = OnboardTwin(plan)
    closed_loop(autopilot, SKID, 6.0, twin)
    assert _stop_text(autopilot).startswith("AGV: run 1 stop: commands pinned 1.")
    assert autopilot.commands == twin.commands
    # a turn-rate limit of 10 deg/s (0.17 rad/s) where the arc needs 0.27 rad/s: the law itself asks
    # more than the vehicle may turn, the arc cannot be followed; pinned, as in the gateway
    steering = VehicleState(params={"WP_SPEED": 2.0, "ATC_STR_RAT_MAX": 10.0})
    autopilot = LuaAutopilot(generate_script(plan), steering)
    twin = OnboardTwin(plan)
    closed_loop(autopilot, SKID, 4.0, twin)
    assert _stop_text(autopilot).startswith("AGV: run 1 stop: commands pinned 1.")
    assert autopilot.commands == twin.commands
    # the car through the same arc: its mapping asks the full turn-rate limit for long stretches (it
    # turns at a fraction of the rate asked at 0.4 m/s), the law's own command stays within: no fault
    car_plan = make_onboard_plan("arc v=0.4 radius=1.5", vehicle_files["car"], duration=6.0, predict=False)
    limit = VehicleState(params={"WP_SPEED": 2.0, "ATC_STR_RAT_MAX": 36.0})
    autopilot = LuaAutopilot(generate_script(car_plan), limit)
    twin = OnboardTwin(car_plan)
    closed_loop(autopilot, CAR, 6.0, twin)
    rows = autopilot.rows("AGVC")
    at_limit = [abs(r["YS"]) >= math.radians(36.0) * (1 - 1e-6) for r in rows]
    longest = max(len(run) for run in "".join("x" if a else " " for a in at_limit).split())
    assert longest > 1.2 * plan.rate, longest  # at the limit longer than the pinned time, without a stop
    assert (
        not any("stop: commands pinned" in t for t in autopilot.texts) and autopilot.commands == twin.commands
    )


def test_updates_too_far_apart_stop_the_run():
    plan = make_onboard_plan(ROUTE)
    gap = round(UPDATE_STALE * 1000) + 20
    autopilot, twin = LuaAutopilot(generate_script(plan)), OnboardTwin(plan)
    count = iter(range(10**6))
    closed_loop(autopilot, SKID, 3.0, twin, late=lambda d: gap if next(count) == 40 else d)
    assert _stop_text(autopilot) == f"AGV: run 1 stop: no update for {gap / 1000:.2f} s"
    assert autopilot.commands == twin.commands


@pytest.mark.parametrize(
    ("state", "params", "text"),
    [
        (VehicleState(mode=4), {}, "mode HOLD, not GUIDED"),
        (VehicleState(armed=False), {}, "disarmed"),
        (VehicleState(healthy=False), {}, "EKF unhealthy"),
        (VehicleState(ned=None), {}, "no EKF position"),
        (VehicleState(), {"AGV_K3": 0.0}, "AGV_K1..K4 must be > 0"),
        (VehicleState(params={"ATC_STR_RAT_MAX": 120.0}), {}, "no speed limit: set AGV_SPD_MAX"),
        (
            VehicleState(params={"WP_SPEED": 0.0, "ATC_STR_RAT_MAX": 120.0}),
            {},
            "no speed limit: set AGV_SPD_MAX",
        ),
        (
            VehicleState(params={"WP_SPEED": 2.0, "ATC_STR_RAT_MAX": 0.0}),
            {},
            "no turn limit: set AGV_YAW_MAX",
        ),
        (VehicleState(params={"WP_SPEED": 2.0}), {}, "no turn limit: set AGV_YAW_MAX"),
    ],
)
def test_a_run_starts_only_on_a_vehicle_armed_in_guided_and_says_why_not(state, params, text):
    plan = make_onboard_plan(ROUTE)
    autopilot = LuaAutopilot(generate_script(plan), state)
    for name, value in {**params, "AGV_ENABLE": 1.0}.items():
        autopilot.params[name] = value
    autopilot.step(1000)
    assert autopilot.texts[-1] == f"AGV: not started: {text}"
    assert autopilot.commands == [] and autopilot.params["AGV_ENABLE"] == 0.0


def test_a_saved_enable_never_starts_a_run_at_boot():
    plan = make_onboard_plan(ROUTE)
    state = VehicleState()
    state.params["AGV_ENABLE"] = 1.0  # saved by a ground station before a reboot
    autopilot = LuaAutopilot(generate_script(plan), state)
    for ms in range(0, 1000, 20):
        autopilot.step(ms)
    assert autopilot.commands == [] and autopilot.params["AGV_ENABLE"] == 0.0
    assert autopilot.texts[0].startswith("AGV: ready: warehouse-route")


def test_every_text_fits_one_statustext():
    texts = []
    for spec in (ROUTE, "paper-circle", "arc v=0.3 radius=1.5", CAR_ROUTE):
        autopilot, _ = _running(make_onboard_plan(spec), 4.0, event=_events(t=2.0, shift=1e6))
        texts += autopilot.texts
    for c in CAUSES:
        numbers = ("INITIALISING",) if "%s" in c.text else (-1234.567, 99.5)  # a km's jump, and beyond
        texts.append(f"AGV: run 999 stop: {c.text % numbers[: c.text.count('%')]}")
    assert max(len(t) for t in texts) <= 50, max(texts, key=len)


# -- ArduPilot's limits -------------------------------------------------------------------------


def _main_chunk_locals(text: str) -> int:
    count = 0
    for line in text.split("\n"):
        found = re.match(r"local (function )?([\w, ]+?)( =|\(|$)", line)
        if found:
            count += len(found.group(2).split(","))
    return count


@pytest.mark.parametrize("spec", [ROUTE, "paper-circle", CAR_ROUTE])
def test_the_script_keeps_to_ardupilots_limits(spec, vehicle_files):
    plan = make_onboard_plan(spec, vehicle_files["car" if spec == CAR_ROUTE else "skid"])
    text = generate_script(plan)
    assert _main_chunk_locals(text) < 100  # ArduPilot's Lua: 100 locals a function
    assert all(len(name) <= 16 and name.startswith("AGV_") for name in parameter_defaults(plan))
    assert len(parameter_defaults(plan)) <= 63
    for m in MESSAGES:
        assert len(m.name) <= 4 and len(",".join(m.labels)) < 58 and len(m.format) == len(m.labels) <= 14
        assert f'"{m.name}", "{",".join(m.labels)}", "{m.format}"' in text
    # no integer division but the ring's bisection
    assert re.search(r"\b\d+//|//\s*\d", text.replace("(lo + hi) // 2", "")) is None


def test_an_update_runs_well_within_ardupilots_instruction_budget_and_allocates_nothing(vehicle_files):
    # the most work an update does: the car's mapping and predictor
    plan = make_onboard_plan(CAR_ROUTE, vehicle_files["car"])
    autopilot = LuaAutopilot(generate_script(plan))
    lua = autopilot.lua
    lua.execute("instructions = 0; debug.sethook(function() instructions = instructions + 1 end, '', 1)")
    worst = 0
    step = autopilot.step

    def counted(now_ms: int) -> int:
        nonlocal worst
        lua.execute("instructions = 0")
        delay = step(now_ms)
        worst = max(worst, lua.eval("instructions"))
        return delay

    autopilot.step = counted
    gap = 1200  # beyond MAX_SUBSTEPS sub-steps: the work stays bounded (AGV_STALE raised to let it through)
    rng = random.Random(3)
    unbounded = {
        "AGV_MAX_ERR": 1e9,
        "AGV_PIN_TIME": 1e9,
        "AGV_HDG_MAX": 1e9,
        "AGV_DUR": 0.0,
        "AGV_STALE": 2.0,
    }
    closed_loop(autopilot, CAR, 12.0, params=unbounded, late=lambda d: rng.choice([d, d, d + 30, gap]))
    print(f"\nworst update: {worst} Lua instructions (ArduPilot's SCR_VM_I_COUNT default: 10000)")
    assert worst < 7500  # 7,178 measured; after any gap: at most MAX_SUBSTEPS sub-steps of the predictor
    lua.execute("debug.sethook()")
    loaded = lua54.LuaRuntime()
    loaded.execute(_bindings_with_limits())
    loaded.execute("n = 0; debug.sethook(function() n = n + 1 end, '', 1)")
    loaded.execute("return assert(load(..., '=onboard'))()", generate_script(plan))
    assert loaded.eval("n") < 6000  # the load is one run of the script too
    # no allocation in the update loop: the bindings allocate nothing, the script nothing more (the
    # vehicle stands still from here on: the run has no fault bounds, so it goes on)
    autopilot.sim.keep_logs = False
    lua.globals().UPDATE = autopilot.update
    lua.execute("collectgarbage('stop')")
    grown = lua.execute(
        "local ms = sim.ms; local before = collectgarbage('count'); for k = 1, 2000 do sim.ms = ms + 20 * k; "
        "UPDATE() end; return collectgarbage('count') - before"
    )
    assert lua.eval("sim.n_logs") > 8000, lua.eval("sim.texts[#sim.texts]")
    assert grown < 1.0  # kB over 2000 updates


def _bindings_with_limits() -> str:
    from tests.helpers.onboard import _BINDINGS

    return _BINDINGS + "\nsim.params['WP_SPEED'] = 2.0; sim.params['ATC_STR_RAT_MAX'] = 120.0\n"


# -- the log read back ------------------------------------------------------------------------


def test_the_log_reads_back_into_the_gateways_columns_and_pairs_each_pose_with_its_own_instant(
    tmp_path, vehicle_files
):
    plan = make_onboard_plan(ROUTE, vehicle_files["skid"])
    autopilot, twin = LuaAutopilot(generate_script(plan)), OnboardTwin(plan)
    closed_loop(autopilot, SKID, 12.0, twin, params={"AGV_DUR": 10.0})
    records = []
    for row in autopilot.logs:
        fields = dict(zip(str(row[1]).split(","), row[2:], strict=True))
        fields["TimeUS"] = len(records) * 1000
        records.append((row[0], fields))
    (run,) = runs_from_records(records)
    assert run.header["K1"] == plan.gains.k1 and run.stop == "stopped: tracked 10 s"
    path = write_csv(run, tmp_path / "onboard.csv")
    with path.open() as stream:
        rows = list(csv.DictReader(stream))
    assert tuple(rows[0]) == ONBOARD_COLUMNS and ONBOARD_COLUMNS[: len(LOG_COLUMNS)] == LOG_COLUMNS
    assert set(POSE_COLUMNS) <= set(ONBOARD_COLUMNS)
    tracking = [r for r in rows if r["state"] == "tracking"]
    assert len(tracking) == len(twin.ticks) and rows[-1]["state"] == "stopped: tracked 10 s"
    for row, record in zip(tracking, twin.ticks, strict=True):
        assert float(row["time"]) == record.t_law and float(row["lead"]) == record.lead
        assert record.lead == pytest.approx(plan.lead, abs=1e-12) and plan.lead > 0.0
        assert float(row["time_pose"]) == pytest.approx(float(row["time"]) - record.lead, abs=1e-12)
        assert (float(row["x_law"]), float(row["x"])) == (record.law_pose.x, record.pose.x)
        assert float(row["x_e_pose"]) == record.error_at_pose[0]
        # the gateway log's meaning of the pose-instant columns: the distance, and theta - theta_ref
        x, y, x_ref, y_ref = (float(row[c]) for c in ("x", "y", "x_ref_pose", "y_ref_pose"))
        assert float(row["error_pose"]) == pytest.approx(math.hypot(x - x_ref, y - y_ref), abs=1e-9)
        heading = float(row["theta"]) - float(row["theta_ref_pose"])
        assert float(row["theta_error_pose"]) == pytest.approx(
            math.atan2(math.sin(heading), math.cos(heading)), abs=1e-9
        )
    error = run_errors(run, 8.0)
    expected = max(math.hypot(*r.error_at_pose[:2]) for r in twin.ticks if r.pose_time >= 8.0)
    assert error["max"] == expected
    # agvfmu plot reads it as the gateway's log it is (its tracking rows, its stop)
    from agvfmu.tools.plotting import GATEWAY, read_run_csv

    back = read_run_csv(path)
    assert back.kind == GATEWAY and len(back.result.data) == len(twin.ticks)
    assert len(back.stops) == 1


# -- the command line ---------------------------------------------------------------------------


def test_onboard_script_writes_a_script_and_refuses_what_the_gateway_refuses(tmp_path, vehicle_files):
    from typer.testing import CliRunner

    from agvfmu.cli.main import app

    runner = CliRunner()
    out = tmp_path / "agv.lua"
    done = runner.invoke(
        app,
        [
            "onboard",
            "script",
            "--trajectory",
            CAR_ROUTE,
            "--vehicle",
            str(vehicle_files["car"]),
            "--out",
            str(out),
        ],
    )
    assert done.exit_code == 0, done.output
    LuaAutopilot(out.read_text())  # loads
    assert "mapping and prediction" in done.output
    tight = runner.invoke(app, ["onboard", "script", "--trajectory", "route: line 2; arc 0.5 90", "--vehicle",
                                str(vehicle_files["car"]), "--out", str(out)])  # fmt: skip
    assert tight.exit_code == 1 and "tighter than the vehicle's minimum turning radius" in tight.output
    for args, message in (
        (["--trajectory", ROUTE, "--out", str(tmp_path / "agv.txt")], "must end in .lua"),
        (["--trajectory", "nowhere", "--out", str(out)], "no scenario 'nowhere'"),
        (["--trajectory", ROUTE, "--predict", "--out", str(out)], "needs the vehicle's response"),
        (["--trajectory", ROUTE, "--rate", "500", "--out", str(out)], "1-100 Hz"),
    ):
        bad = runner.invoke(app, ["onboard", "script", *args])
        assert bad.exit_code == 1 and message in bad.output, (args, bad.output)


def test_the_shipped_route_is_refused_for_the_car_with_its_reason(vehicle_files):
    """The warehouse route's 0.8 m arc is tighter than the car's 0.9 m minimum turning radius."""
    from agvfmu.errors import AgvfmuError

    with pytest.raises(
        AgvfmuError, match=r"radius of 0\.8 m, tighter than the vehicle's minimum turning radius of 0\.9"
    ):
        make_onboard_plan(ROUTE, vehicle_files["car"])
    make_onboard_plan(CAR_ROUTE, vehicle_files["car"])  # 1.5 m arcs: driven


@pytest.mark.slow
def test_the_mavlink_commands_say_plainly_when_there_is_no_vehicle(tmp_path):
    from typer.testing import CliRunner

    from agvfmu.cli.main import app

    runner = CliRunner()
    for command in (["start"], ["stop"], ["log", "--out", str(tmp_path / "x.csv")]):
        done = runner.invoke(app, ["onboard", *command, "--connect", "tcp:127.0.0.1:1"])
        assert done.exit_code == 1 and "cannot open MAVLink connection" in done.output, done.output
    script = tmp_path / "x.lua"
    missing = runner.invoke(app, ["onboard", "upload", "--connect", "tcp:127.0.0.1:1", str(script)])
    assert missing.exit_code == 1 and "no such file" in missing.output
    neither = runner.invoke(app, ["onboard", "log", "--out", str(tmp_path / "x.csv")])
    assert neither.exit_code == 1 and "give --connect URL" in neither.output
    garbage = tmp_path / "00000001.BIN"
    garbage.write_bytes(b"not a log" * 100)
    unread = runner.invoke(app, ["onboard", "log", "--file", str(garbage), "--out", str(tmp_path / "x.csv")])
    assert unread.exit_code == 1 and "not a dataflash log" in unread.output


# -- single precision ---------------------------------------------------------------------------


@pytest.mark.slow
def test_the_traced_graph_in_double_is_the_python_law_and_in_single_precision_stays_close():
    plan = make_onboard_plan(ROUTE)
    tracker = plan.kernels().tracker
    rng = random.Random(2)
    worst = {"v": 0.0, "omega": 0.0}
    for _ in range(3000):
        reference = ReferenceSample(rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-4, 4),
                                    rng.uniform(0, 1), rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1))  # fmt: skip
        pose = (
            reference.x + rng.uniform(-0.5, 0.5),
            reference.y + rng.uniform(-0.5, 0.5),
            reference.theta + rng.uniform(-0.5, 0.5),
        )
        inputs = dict(zip(INPUTS, (*reference, *pose), strict=True))
        inputs.update(zip(PARAMETERS, (*dataclasses.astuple(plan.gains), 0.1, 0.5, 0.0), strict=True))
        double = emulate.evaluate(tracker, inputs, float)
        assert double == tuple(track(reference, *pose, plan.gains, Vehicle(0.1, 0.5)))
        single = emulate.evaluate(tracker, inputs, np.float32)
        worst["v"] = max(worst["v"], abs(float(single[2]) - double[2]))
        worst["omega"] = max(worst["omega"], abs(float(single[3]) - double[3]))
    print(
        f"\nsingle precision, 50 m from the origin: |dv| <= {worst['v']:.2e} m/s, |domega| <= {worst['omega']:.2e} rad/s"
    )
    assert worst["v"] < 1e-4 and worst["omega"] < 1e-3


@pytest.mark.slow
def test_single_precision_costs_micrometres_of_tracking_near_the_origin():
    plan = make_onboard_plan(ROUTE, duration=35.0)
    figures = []
    for offset in (0.0, 100.0, 1000.0):
        double = emulate.closed_loop(plan, SKID, 30.0, float, start=(offset, -offset, 0.3))
        single = emulate.closed_loop(plan, SKID, 30.0, np.float32, start=(offset, -offset, 0.3))
        after = double.time >= 8.0
        cost = float(np.abs(single.errors - double.errors)[after].max())
        figures.append((offset, double.errors[after].max(), single.errors[after].max(), cost))
    print("\n" + "\n".join(f"{o:6.0f} m off: max error after 8 s {d * 100:.3f} cm double, {s * 100:.3f} cm single; "
                           f"difference {c * 1e6:.1f} um" for o, d, s, c in figures))  # fmt: skip
    assert figures[0][3] < 5e-6 and figures[1][3] < 5e-5 and figures[2][3] < 5e-4
