"""The MAVLink side of agvfmu: the gateway that drives an ArduPilot Rover with the law, and a
simulated rover that behaves like one (DESIGN section 8).

Modules: :mod:`.frames` (the one NED <-> tracker-frame conversion), :mod:`.link` (MAVLink 2
links, signing, receiving in one place), :mod:`.plan` (trajectory specs and placement),
:mod:`.control` (the law in-process or through AGVTracker.fmu), :mod:`.gateway`,
:mod:`.simrover`.
"""
