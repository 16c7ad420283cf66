"""agvfmu onboard: the law as an ArduPilot Lua script, generated from the core."""
