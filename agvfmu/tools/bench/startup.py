"""How long the command line takes to start: whole-process runs, beside ``fmpy --help``.

``python -m agvfmu.tools.bench.startup [--repeats N]`` runs ``agvfmu --version``, ``agvfmu -h``
and ``agvfmu COMMAND -h`` for every command, and ``fmpy --help`` (fmpy's own command line, in
the same environment), N times each, interleaved so that the machine's load falls on all of
them alike, and prints the median and the fastest wall time of each (from starting the process
to its exit). The figures are for reading as a ratio to fmpy's in the same run: the machines
here are shared.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

COMMANDS = ("build", "simulate", "paper", "scenarios", "info", "validate", "bench", "tune", "gateway",
            "simrover", "identify", "plot")  # fmt: skip


def _script(name: str) -> str:
    """The console script ``name`` beside this interpreter (the virtual environment's), else on PATH."""
    beside = Path(sys.executable).parent / name
    found = str(beside) if beside.is_file() else shutil.which(name)
    if found is None:
        raise SystemExit(f"error: no {name} script beside {sys.executable} or on PATH")
    return found


def measure(repeats: int = 7) -> dict[str, list[float]]:
    """Wall times (s) of each command line, ``repeats`` whole-process runs each, interleaved."""
    agvfmu, fmpy = _script("agvfmu"), _script("fmpy")
    runs = {
        "fmpy --help": [fmpy, "--help"],
        "agvfmu --version": [agvfmu, "--version"],
        "agvfmu -h": [agvfmu, "-h"],
    }
    runs.update({f"agvfmu {c} -h": [agvfmu, c, "-h"] for c in COMMANDS})
    times: dict[str, list[float]] = {name: [] for name in runs}
    environment = {**os.environ, "COLUMNS": "100"}
    for _ in range(repeats):
        for name, command in runs.items():
            started = time.perf_counter()
            done = subprocess.run(command, capture_output=True, env=environment)
            times[name].append(time.perf_counter() - started)
            if done.returncode != 0:
                raise SystemExit(f"error: {name} exited {done.returncode}: {done.stderr.decode()[-300:]}")
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="runs of each command line (default 7)")
    repeats = parser.parse_args().repeats
    times = measure(repeats)
    reference = statistics.median(times["fmpy --help"])
    print(f"startup, median and fastest of {repeats} whole-process runs each (load average "
          f"{os.getloadavg()[0]:.2f}):")  # fmt: skip
    for name, values in times.items():
        median = statistics.median(values)
        print(
            f"  {name:<26} {median:6.3f} s  (fastest {min(values):.3f} s, "
            f"{median / reference:.2f} x fmpy --help)"
        )


if __name__ == "__main__":
    main()
