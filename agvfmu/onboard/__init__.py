"""agvfmu onboard: the tracker as an ArduPilot Rover Lua script, generated from the core.

:mod:`.script` makes the plan (trajectory, gains, the vehicle's response) and the script's text;
:mod:`.kernels` traces the project's functions into the graph :mod:`.lua` prints;
``template.lua`` is the hand-written rest; :mod:`.twin` is the same loop in Python, made of the
gateway's parts; :mod:`.emulate` evaluates the graph in single precision; :mod:`.logread`
reads the script's dataflash log back into the gateway's CSV columns; :mod:`.session` is the
MAVLink side of ``agvfmu onboard`` (upload, start, stop, log).
"""
