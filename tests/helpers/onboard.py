"""The onboard script in a Lua interpreter (lupa's Lua 5.4, double precision), on a Python vehicle.

:class:`LuaAutopilot` loads a generated script with the ArduPilot bindings it calls (``param``,
``Parameter``, ``millis``, ``ahrs``, ``vehicle``, ``arming``, ``gcs``, ``logger``) answered from
a Python :class:`~agvfmu.onboard.twin.VehicleState`; every answer object is made once, so a run
of the script allocates only what the script itself allocates. It is a stand-in for the
autopilot's bindings only: the script under test is the generated one, unchanged, and the
SITL tests run it on the real autopilot.

:func:`closed_loop` drives a script (and optionally the Python twin) against a
:class:`~agvfmu.core.response.RoverModel` vehicle, each update at the script's own period.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from lupa import lua54

from agvfmu.core.response import Response, RoverModel
from agvfmu.mavlink.frames import ned_from_pose, omega_from_yaw_rate
from agvfmu.onboard.twin import OnboardTwin, VehicleState

_BINDINGS = r"""
local py = ...
param = {}
function param:add_table(key, prefix, n) return py.add_table(key, prefix, n) end
function param:add_param(key, index, name, default) return py.add_param(key, index, name, default) end
function param:get(name) return py.get_param(name) end
function param:set(name, value) return py.set_param(name, value) end
local P = {}
P.__index = P
function P:get() return py.get_param(self.name) end
function P:set(value) return py.set_param(self.name, value) end
function P:set_and_save(value) return py.set_param(self.name, value) end
function Parameter(name)
  assert(py.has_param(name), "no parameter " .. tostring(name))
  return setmetatable({name = name}, P)
end
local clock = {}
function clock:toint() return py.ms() end
function millis() return clock end
local ned = {}
function ned:x() return py.north() end
function ned:y() return py.east() end
ahrs = {}
function ahrs:healthy() return py.healthy() end
function ahrs:get_relative_position_NED_origin() if py.has_position() then return ned end return nil end
function ahrs:get_yaw_rad() return py.yaw() end
arming = {}
function arming:is_armed() return py.armed() end
vehicle = {}
function vehicle:get_mode() return py.mode() end
function vehicle:set_mode(mode) return py.set_mode(mode) end
function vehicle:set_desired_turn_rate_and_speed(turn, speed) return py.command(turn, speed) end
gcs = {}
function gcs:send_text(severity, text) return py.text(severity, text) end
logger = {}
function logger:write(name, labels, format, ...) return py.log(name, labels, format, ...) end
"""


@dataclass
class LuaAutopilot:
    """A generated script running in Lua 5.4 with Python answering its bindings."""

    script: str
    state: VehicleState = field(default_factory=VehicleState)
    now_ms: int = 0
    params: dict[str, float] = field(default_factory=dict)
    commands: list[tuple[float, float]] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    logs: list[tuple] = field(default_factory=list)
    modes: list[int] = field(default_factory=list)
    keep_logs: bool = True

    def __post_init__(self) -> None:
        self.lua = lua54.LuaRuntime(unpack_returned_tuples=True, register_eval=False)
        self._tables: dict[int, str] = {}
        self.lua.execute(_BINDINGS, self)
        loaded = self.lua.execute(
            "local text = ...; local chunk = assert(load(text, '=onboard')); return chunk", self.script
        )
        self.update, self.delay = loaded()

    # -- the bindings ----------------------------------------------------------------------

    def add_table(self, key: int, prefix: str, n: int) -> bool:
        assert 0 <= key <= 200 and 1 <= n <= 63 and len(prefix) <= 15 and key not in self._tables
        self._tables[key] = prefix
        return True

    def add_param(self, key: int, index: int, name: str, default: float) -> bool:
        full = self._tables[key] + name
        assert len(full) <= 16, full
        self.params.setdefault(full, float(default))
        return True

    def has_param(self, name: str) -> bool:
        return name in self.params or name in self.state.params

    def get_param(self, name: str) -> float | None:
        if name in self.params:
            return self.params[name]
        return self.state.params.get(name)

    def set_param(self, name: str, value: float) -> bool:
        self.params[name] = float(value)
        return True

    def ms(self) -> int:
        return self.now_ms

    def healthy(self) -> bool:
        return self.state.healthy

    def has_position(self) -> bool:
        return self.state.ned is not None

    def north(self) -> float:
        return self.state.ned[0]

    def east(self) -> float:
        return self.state.ned[1]

    def yaw(self) -> float:
        return self.state.ned[2]

    def armed(self) -> bool:
        return self.state.armed

    def mode(self) -> int:
        return self.state.mode

    def set_mode(self, mode: int) -> bool:
        self.modes.append(int(mode))
        self.state.mode = int(mode)
        return True

    def command(self, turn: float, speed: float) -> bool:
        self.commands.append((float(turn), float(speed)))
        return self.state.mode == 15

    def text(self, severity: int, text: str) -> None:
        self.texts.append(str(text))

    def log(self, name: str, labels: str, fmt: str, *values) -> None:
        assert len(fmt) == len(labels.split(",")) == len(values) and len(fmt) <= 14 and len(labels) < 58
        if self.keep_logs:
            self.logs.append((str(name), *values))

    # -- driving it ------------------------------------------------------------------------

    def step(self, now_ms: int) -> int:
        """Run one update at ``now_ms``; the delay (ms) it asked for until the next."""
        self.now_ms = now_ms
        _, self.delay = self.update()
        return int(self.delay)

    def rows(self, name: str) -> list[tuple]:
        return [row[1:] for row in self.logs if row[0] == name]


def vehicle_state(model: RoverModel, **others) -> VehicleState:
    ned = ned_from_pose(*model.pose)
    return VehicleState(ned=(ned.north, ned.east, ned.yaw), **others)


def command_of(turn_deg: float, speed: float) -> tuple[float, float]:
    """The (v m/s, omega rad/s CCW) a set_desired_turn_rate_and_speed(turn_deg, speed) asks."""
    return speed, omega_from_yaw_rate(math.radians(turn_deg))


def closed_loop(
    autopilot: LuaAutopilot,
    response: Response,
    seconds: float,
    twin: OnboardTwin | None = None,
    x0: float = 0.0,
    y0: float = 0.0,
    theta0: float = 0.0,
    start_ms: int = 1000,
    params: dict | None = None,
    late: Callable[[int], int] | None = None,
) -> tuple[RoverModel, RoverModel | None]:
    """Start a run at ``start_ms`` (AGV_ENABLE 1) and drive the script for ``seconds``.

    Each vehicle (the script's and, with ``twin``, the twin's own) is a RoverModel of
    ``response``; each command acts from the instant it was sent. ``late(delay)`` gives the ms
    until the next update instead of the delay the script asked for (an autopilot's late ticks).
    Returns the two models.
    """
    lua_vehicle = RoverModel(x0, y0, theta0, response, t0=start_ms * 1e-3)
    twin_vehicle = RoverModel(x0, y0, theta0, response, t0=start_ms * 1e-3) if twin is not None else None
    autopilot.params["AGV_ENABLE"] = 1.0
    if twin is not None:
        twin.params["AGV_ENABLE"] = 1.0
    for key, value in (params or {}).items():
        autopilot.params[key] = value
        if twin is not None:
            twin.params[key] = value
    now = start_ms
    end = start_ms + int(seconds * 1000)
    while now <= end:
        t = now * 1e-3
        lua_vehicle.advance(t)
        autopilot.state.ned = vehicle_state(lua_vehicle).ned
        sent = len(autopilot.commands)
        delay = autopilot.step(now)
        for turn, speed in autopilot.commands[sent:]:
            lua_vehicle.command(t, *command_of(turn, speed))
        if twin is not None and twin_vehicle is not None:
            twin_vehicle.advance(t)
            state = vehicle_state(
                twin_vehicle,
                mode=autopilot.state.mode,
                armed=autopilot.state.armed,
                healthy=autopilot.state.healthy,
                params=autopilot.state.params,
            )
            sent = len(twin.commands)
            twin.update(now, state)
            for turn, speed in twin.commands[sent:]:
                twin_vehicle.command(t, *command_of(turn, speed))
        now += late(delay) if late is not None else delay
    return lua_vehicle, twin_vehicle
