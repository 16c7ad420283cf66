"""ArduPilot Rover SITL (the real autopilot, software in the loop) for the tests marked ``sitl``.

The SITL folder is not part of the project: tests find it through the environment variable
:data:`SITL_ENV` (``.ci/run`` sets it to ``../shared/ardupilot-sitl`` when that folder exists)
and are skipped, saying why, when it is not set (``tests/conftest.py``).

The launcher lives with the SITL bench (:mod:`agvfmu.tools.bench.sitl`, which measures on SITL
too): :func:`sitl_vehicle` boots one instance in a folder of its own on loopback ports no other
instance holds (a lock file per instance number, so parallel test processes never share one),
at a high speed-up while the estimator settles, then sets ``SIM_SPEEDUP`` to the speed-up asked
for and yields a :class:`Sitl`; it is stopped on exit, whatever happened.
"""

from agvfmu.tools.bench.sitl import SITL_ENV, SKIP_REASON, Sitl, sitl_folder, sitl_vehicle

__all__ = ["SITL_ENV", "Sitl", "sitl_folder", "sitl_vehicle", "SKIP_REASON"]
