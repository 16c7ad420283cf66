"""agvfmu: backstepping trajectory tracking for differential-drive AGVs.

The folders are the layers, each importing only those below it:

- :mod:`agvfmu.core`: the law, the error transform, kinematics, references and the plant model
  (pure Python numerics, re-exported here);
- :mod:`agvfmu.fmi`: the FMU interfaces (declared once), the pythonfmu slave base, the FMU
  build with its status guard, one fmpy-backed FMU instance, the native C FMUs;
- :mod:`agvfmu.sim`: scenarios, the in-process loop, the co-simulation master, SSP, the batch
  simulator;
- :mod:`agvfmu.mavlink`: the MAVLink gateway for ArduPilot Rover and a simulated rover;
- :mod:`agvfmu.tools`: figures, benchmarks, gain tuning;
- :mod:`agvfmu.cli`: the ``agvfmu`` command line.

This module imports only the core, so the copy an FMU carries stays light.
"""

from ._version import __version__
from .core import *  # noqa: F403
from .core import __all__ as _core_all

__all__ = ["__version__", *_core_all]
