"""The onboard script in a Lua interpreter (lupa's Lua 5.4, double precision), on a Python vehicle.

:class:`LuaAutopilot` loads a generated script with the ArduPilot bindings it calls (``param``,
``Parameter``, ``millis``, ``ahrs``, ``vehicle``, ``arming``, ``gcs``, ``logger``), written in
Lua over one table ``sim`` that Python fills before each update and reads after it. The
bindings allocate nothing (every object they return is made once), so what a run allocates is
what the script allocates. They stand in for the autopilot's bindings only: the script under
test is the generated text, unchanged, and the SITL tests run it on the real autopilot.

:func:`closed_loop` drives a script (and optionally the Python twin) against a
:class:`~agvfmu.core.response.RoverModel` vehicle, each update at the script's own period.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from lupa import lua54

from agvfmu.core.response import Response, RoverModel
from agvfmu.mavlink.frames import ned_from_pose, ned_velocity, omega_from_yaw_rate
from agvfmu.mavlink.simrover import pose_speed
from agvfmu.onboard.twin import OnboardTwin, VehicleState

_BINDINGS = r"""
sim = {
  ms = 0, mode = 15, armed = true, healthy = true, has_position = true, north = 0.0, east = 0.0, yaw = 0.0,
  has_velocity = false, vn = 0.0, ve = 0.0,
  params = {}, tables = {}, commands = {}, n_commands = 0, texts = {}, logs = {}, keep_logs = true,
  n_logs = 0, modes = {}, last_turn = 0.0, last_speed = 0.0,
}
param = {}
function param:add_table(key, prefix, n)
  assert(math.type(key) == "integer" and key >= 0 and key <= 200 and n >= 1 and n <= 63 and #prefix <= 15)
  assert(sim.tables[key] == nil, "table key taken")
  sim.tables[key] = prefix
  return true
end
function param:add_param(key, index, name, default)
  local full = sim.tables[key] .. name
  assert(#full <= 16, "parameter name too long: " .. full)
  if sim.params[full] == nil then sim.params[full] = default end
  return true
end
function param:get(name) return sim.params[name] end
local P = {}
P.__index = P
function P:get() return sim.params[self.name] end
function P:set(value) sim.params[self.name] = value; return true end
function P:set_and_save(value) sim.params[self.name] = value; return true end
function Parameter(name)
  assert(sim.params[name] ~= nil, "no parameter " .. tostring(name))
  return setmetatable({name = name}, P)
end
local clock = {}
function clock:toint() return sim.ms end
function millis() return clock end
local ned = {}
function ned:x() return sim.north end
function ned:y() return sim.east end
ahrs = {}
function ahrs:healthy() return sim.healthy end
function ahrs:get_relative_position_NED_origin() if sim.has_position then return ned end return nil end
function ahrs:get_yaw_rad() return sim.yaw end
local vel = {}
function vel:x() return sim.vn end
function vel:y() return sim.ve end
function ahrs:get_velocity_NED() if sim.has_velocity then return vel end return nil end
arming = {}
function arming:is_armed() return sim.armed end
vehicle = {}
function vehicle:get_mode() return sim.mode end
function vehicle:set_mode(mode) sim.modes[#sim.modes + 1] = mode; sim.mode = mode; return true end
function vehicle:set_desired_turn_rate_and_speed(turn, speed)
  assert(type(turn) == "number" and type(speed) == "number")
  sim.n_commands = sim.n_commands + 1
  sim.last_turn, sim.last_speed = turn, speed
  if sim.keep_logs then sim.commands[sim.n_commands] = {turn, speed} end
  return sim.mode == 15
end
gcs = {}
function gcs:send_text(severity, text)
  assert(math.type(severity) == "integer" and type(text) == "string")
  sim.texts[#sim.texts + 1] = text
end
logger = {}
function logger:write(name, labels, format, ...)
  local n = select("#", ...)
  assert(#name <= 4 and #labels < 58 and #format <= 14 and n == #format, "bad logger:write " .. name)
  sim.n_logs = sim.n_logs + 1
  if sim.keep_logs then sim.logs[#sim.logs + 1] = {name, labels, ...} end
end
"""


@dataclass
class LuaAutopilot:
    """A generated script running in Lua 5.4 with the bindings reading ``state``."""

    script: str
    state: VehicleState = field(default_factory=VehicleState)

    def __post_init__(self) -> None:
        self.lua = lua54.LuaRuntime(unpack_returned_tuples=True, register_eval=False)
        self.lua.execute(_BINDINGS)
        self.sim = self.lua.globals().sim
        for name, value in self.state.params.items():
            self.sim.params[name] = float(value)
        self._texts = self._commands = self._logs = 0
        self.commands: list[tuple[float, float]] = []
        self.texts: list[str] = []
        self.logs: list[tuple[Any, ...]] = []
        chunk = self.lua.execute("return assert(load(..., '=onboard'))", self.script)
        self.update, self.delay = chunk()
        self._collect()

    @property
    def params(self) -> Any:
        return self.sim.params

    @property
    def modes(self) -> list[int]:
        return list(self.sim.modes.values())

    def _collect(self) -> None:
        texts = self.sim.texts
        while self._texts < len(texts):
            self._texts += 1
            self.texts.append(str(texts[self._texts]))
        commands = self.sim.commands
        while self._commands < len(commands):
            self._commands += 1
            turn, speed = commands[self._commands][1], commands[self._commands][2]
            self.commands.append((float(turn), float(speed)))
        logs = self.sim.logs
        while self._logs < len(logs):
            self._logs += 1
            row = logs[self._logs]
            self.logs.append(tuple(row[i] for i in range(1, len(row) + 1)))

    def step(self, now_ms: int) -> int:
        """Run one update at ``now_ms`` (the vehicle as :attr:`state` says); the delay it asked for, ms."""
        s, v = self.sim, self.state
        s.ms, s.mode, s.armed, s.healthy = now_ms, v.mode, v.armed, v.healthy
        s.has_position = v.ned is not None
        if v.ned is not None:
            s.north, s.east, s.yaw = v.ned
        s.has_velocity = v.velocity is not None
        if v.velocity is not None:
            s.vn, s.ve = v.velocity
        _, self.delay = self.update()
        v.mode = int(s.mode)
        self._collect()
        return int(self.delay)

    def rows(self, name: str) -> list[dict[str, Any]]:
        """The logged messages ``name`` as dicts of their labels."""
        out = []
        for row in self.logs:
            if row[0] == name:
                out.append(dict(zip(str(row[1]).split(","), row[2:], strict=True)))
        return out


def vehicle_state(model: RoverModel, velocity_bias: float = 0.0, **others: Any) -> VehicleState:
    """What the script reads of ``model``: its pose and its velocity, reported ``velocity_bias`` m/s
    slower along its heading than it moves (ArduPilot's EKF on SITL: issue 17)."""
    ned = ned_from_pose(*model.pose)
    v = model.velocity[0] - velocity_bias
    return VehicleState(ned=(ned.north, ned.east, ned.yaw), velocity=ned_velocity(v, model.theta), **others)


def command_of(turn_deg: float, speed: float) -> tuple[float, float]:
    """The (v m/s, omega rad/s CCW) a set_desired_turn_rate_and_speed(turn_deg, speed) asks."""
    return speed, omega_from_yaw_rate(math.radians(turn_deg))


def closed_loop(
    autopilot: LuaAutopilot, response: Response, seconds: float, twin: OnboardTwin | None = None,
    x0: float = 0.0, y0: float = 0.0, theta0: float = 0.0, start_ms: int = 1000, params: dict | None = None,
    late: Callable[[int], int] | None = None, event: Callable[[float, VehicleState], None] | None = None,
    velocity_bias: float = 0.0,
) -> tuple[RoverModel, RoverModel | None]:  # fmt: skip
    """Start a run at ``start_ms`` (AGV_ENABLE 1) and drive the script for ``seconds``.

    Each vehicle (the script's and, with ``twin``, the twin's own) is a RoverModel of
    ``response``; each command acts from the instant it was sent. ``late(delay)`` gives the ms
    until the next update instead of the delay the script asked for (an autopilot's late ticks);
    ``event(t, state)`` may change the vehicle's state (mode, health, pose) before an update;
    the velocity each vehicle reports is ``velocity_bias`` m/s slower than it moves, and it moves
    that much faster than asked (its speed loop closes on the velocity it reports).
    Returns the two models.
    """
    lua_vehicle = RoverModel(x0, y0, theta0, response, t0=start_ms * 1e-3)
    twin_vehicle = RoverModel(x0, y0, theta0, response, t0=start_ms * 1e-3) if twin is not None else None
    autopilot.params["AGV_ENABLE"] = 1.0
    if twin is not None:
        twin.params["AGV_ENABLE"] = 1.0
    for key, value in (params or {}).items():
        autopilot.params[key] = float(value)
        if twin is not None:
            twin.params[key] = float(value)
    now = start_ms
    end = start_ms + int(seconds * 1000)
    state = autopilot.state
    while now <= end:
        t = now * 1e-3
        lua_vehicle.advance(t)
        fresh = vehicle_state(lua_vehicle, velocity_bias)
        state.ned, state.velocity = fresh.ned, fresh.velocity
        if event is not None:
            event(t, state)
        sent, mode = len(autopilot.commands), state.mode
        delay = autopilot.step(now)
        for turn, speed in autopilot.commands[sent:]:
            if mode == 15:
                lua_vehicle.command(t, *command_of(turn, pose_speed(speed, velocity_bias)))
        if twin is not None and twin_vehicle is not None:
            twin_vehicle.advance(t)
            twin_state = vehicle_state(
                twin_vehicle,
                velocity_bias,
                mode=mode,
                armed=state.armed,
                healthy=state.healthy,
                params=state.params,
            )
            if event is not None:
                event(t, twin_state)
            sent = len(twin.commands)
            twin.update(now, twin_state)
            for turn, speed in twin.commands[sent:]:
                if twin_state.mode == 15:
                    twin_vehicle.command(t, *command_of(turn, pose_speed(speed, velocity_bias)))
        now += late(delay) if late is not None else delay
    return lua_vehicle, twin_vehicle
