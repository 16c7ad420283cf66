"""The MAVLink side of agvfmu: the gateway that drives an ArduPilot Rover with the law, and a
simulated rover that behaves like one (as measured on Rover's own simulator; see the README).

Modules, from the wire up: :mod:`.transport` (UDP, TCP, serial bytes), :mod:`.link` (MAVLink 2
links, signing, receiving in one place), :mod:`.frames` (the one NED <-> tracker-frame
conversion), :mod:`.ardupilot` (Rover's modes, the setpoint's type mask), :mod:`.plan`
(trajectory specs and placement), :mod:`.control` (the law in-process or through
AGVTracker.fmu); the gateway's parts: :mod:`.pose` (position + attitude -> pose),
:mod:`.streams` (stream-rate negotiation), :mod:`.vehicle` (the vehicle's state and arming),
:mod:`.clock` (control slots, reference time), :mod:`.safety` (stop causes),
:mod:`.flightlog` (the CSV); :mod:`.gateway` composes them; :mod:`.simrover`.
"""
