"""Per-step cost of the native and the pythonfmu trackers, side by side in one run.

In a C host (``tracker_host.c``, loaded by dlopen as a tool loads an FMU) and in fmpy. One
step is what a master does each communication step: set the 10 inputs, read the 7 Real
outputs and ``saturated``, and ``doStep``. Figures are medians over repeats, in microseconds.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ...fmi.build import compile_c
from ...fmi.native.codegen import INPUTS, OUTPUTS

__all__ = ["HOST_SOURCE", "compile_tracker_host", "run_tracker_host", "native_sizes", "tracker_step_costs"]

HOST_SOURCE = Path(__file__).resolve().parent / "tracker_host.c"
REAL_OUTPUTS = OUTPUTS[:-1]


def compile_tracker_host(version: str, out: Path) -> Path:
    """Compile the C tracker host for FMI ``version`` ("2.0" or "3.0")."""
    flags = ["-Wextra", "-Werror", f"-DHOST_FMI={version[0]}"]
    return compile_c(HOST_SOURCE, out, flags, "the C tracker host", shared=False)


def run_tracker_host(
    host: Path,
    fmu: Path,
    folder: Path,
    inputs: np.ndarray,
    parameters: dict[str, float],
    repeat: int = 0,
    env: dict[str, str] | None = None,
) -> tuple[np.ndarray, float | None]:
    """Run a tracker FMU in the C host on rows of inputs.

    Returns the outputs (7 Reals and saturated per row) and, with ``repeat`` > 0, the mean cost
    of one step in ns. ``env`` is the host's whole environment (default: empty).
    """
    from fmpy import extract, read_model_description

    md = read_model_description(str(fmu))
    unzipped = Path(extract(str(fmu), unzipdir=str(folder / fmu.stem)))
    platform = "linux64" if md.fmiVersion == "2.0" else "x86_64-linux"
    library = unzipped / "binaries" / platform / f"{md.coSimulation.modelIdentifier}.so"
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    lines = [" ".join(str(vrs[n]) for n in INPUTS + REAL_OUTPUTS + ("saturated",))]
    lines += [f"parameter {vrs[k]} {v!r}" for k, v in parameters.items()]
    (folder / "vrs.txt").write_text("\n".join(lines) + "\n")
    np.savetxt(folder / "in.csv", inputs, delimiter=",", fmt="%.17g")
    command = [str(host), str(library), md.guid, str(folder / "vrs.txt"), str(folder / "in.csv"),
               str(folder / "out.csv"), str(repeat)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=env or {}, timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f"the C tracker host failed:\n{done.stderr[-3000:]}")
    cost = float(done.stdout.split()[-1]) if repeat else None
    return np.loadtxt(folder / "out.csv", delimiter=",", ndmin=2), cost


def _fmpy_step_us(fmu: Path, inputs: np.ndarray, steps: int) -> float:
    from ...fmi.instance import FMUInstance

    with FMUInstance(fmu) as tracker:
        tracker.setup({})
        vr_in, vr_out, vr_sat = tracker.refs(INPUTS), tracker.refs(REAL_OUTPUTS), tracker.refs(("saturated",))
        set_real, get_real, get_boolean, do_step = (
            tracker.fmu.setReal, tracker.fmu.getReal, tracker.fmu.getBoolean, tracker.fmu.doStep,
        )  # fmt: skip
        rows = [list(r) for r in inputs]
        start = time.perf_counter()
        for k in range(steps):
            set_real(vr_in, rows[k % len(rows)])
            get_real(vr_out)
            get_boolean(vr_sat)
            do_step(k * 0.001, 0.001)
        return (time.perf_counter() - start) / steps * 1e6


def native_sizes(quick: bool = False) -> dict[str, int]:
    """The sizes :func:`tracker_step_costs` measures at (keys of the bench JSON's ``sizes``)."""
    rows = len(_inputs())
    native_repeat, python_repeat, fmpy_steps = (2000, 20, 2000) if quick else (20000, 200, 20000)
    return {
        "native_repeats": 3,
        "native_chost_native_steps": rows * native_repeat,
        "native_chost_pythonfmu_steps": rows * python_repeat,
        "native_fmpy_native_steps": fmpy_steps,
        "native_fmpy_pythonfmu_steps": fmpy_steps // 10,
    }


def _inputs() -> np.ndarray:
    return np.random.default_rng(0).uniform(-1.0, 1.0, (100, len(INPUTS)))


def tracker_step_costs(
    pythonfmu_tracker: Path, native_tracker: Path, quick: bool = False
) -> dict[str, float]:
    """Per-step cost of both trackers in the C host and in fmpy, measured in one run.

    Parameters
    ----------
    pythonfmu_tracker, native_tracker : Path
        The pythonfmu ``AGVTracker.fmu`` and the native FMI 2.0 tracker FMU.
    quick : bool
        Fewer steps per repeat (:func:`native_sizes` gives them).

    Returns
    -------
    dict
        ``native_chost_step_us``, ``pythonfmu_chost_step_us``, ``native_fmpy_step_us``,
        ``pythonfmu_fmpy_step_us``: each the median over the repeats, microseconds per step.
        The repeats interleave the four, so they see the same machine state.
    """
    sizes = native_sizes(quick)
    inputs = _inputs()
    rows = len(inputs)
    figures: dict[str, list[float]] = {
        k: []
        for k in (
            "native_chost_step_us",
            "pythonfmu_chost_step_us",
            "native_fmpy_step_us",
            "pythonfmu_fmpy_step_us",
        )
    }
    python_env = {"PYTHONHOME": sys.base_prefix}
    with tempfile.TemporaryDirectory(prefix="agvfmu_bench_") as tmp:
        folder = Path(tmp)
        host = compile_tracker_host("2.0", folder / "tracker_host")
        for _ in range(sizes["native_repeats"]):
            _, ns = run_tracker_host(
                host, native_tracker, folder, inputs, {}, sizes["native_chost_native_steps"] // rows, env={}
            )
            figures["native_chost_step_us"].append(_ns(ns) / 1e3)
            _, ns = run_tracker_host(
                host,
                pythonfmu_tracker,
                folder,
                inputs,
                {},
                sizes["native_chost_pythonfmu_steps"] // rows,
                env=python_env,
            )
            figures["pythonfmu_chost_step_us"].append(_ns(ns) / 1e3)
            figures["native_fmpy_step_us"].append(
                _fmpy_step_us(native_tracker, inputs, sizes["native_fmpy_native_steps"])
            )
            figures["pythonfmu_fmpy_step_us"].append(
                _fmpy_step_us(pythonfmu_tracker, inputs, sizes["native_fmpy_pythonfmu_steps"])
            )
    return {k: statistics.median(v) for k, v in figures.items()}


def _ns(cost: float | None) -> float:
    if cost is None:
        raise RuntimeError("the C tracker host printed no cost")
    return cost
