"""agvfmu: backstepping trajectory tracking for differential-drive AGVs.

The law and everything numeric live in :mod:`agvfmu.core` (pure Python, re-exported here).
The adapters over it: the FMU slaves (``fmu_src/``, built by :mod:`agvfmu.fmu_build`), the
fmpy co-simulation master (:mod:`agvfmu.cosim`), the in-process simulation
(:mod:`agvfmu.simulation`) and the command line (:mod:`agvfmu.cli`).

This module imports only the core, so the copy an FMU carries stays light.
"""

from ._version import __version__
from .core import *  # noqa: F403
from .core import __all__ as _core_all

__all__ = ["__version__", *_core_all]
