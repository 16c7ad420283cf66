"""The core group of ``agvfmu bench``: the law, the co-simulation loop and its floor, the batch
simulator. Importable functions that measure and return figures, each the median over repeats;
nothing here is a pass/fail test (the targets and the judgement are in :mod:`.figures`).

- :func:`law_scalar_us`: one :func:`~agvfmu.core.law.backstepping_command` on Python floats
  (the law's public entry point: error and reference in, command out), microseconds.
- :func:`law_batch_meval_s`: millions of law evaluations per second on numpy batches.
- :func:`cosim_step_us`: one macro step of the three-FMU closed loop through
  :mod:`agvfmu.sim.cosim` (:class:`~agvfmu.sim.cosim.ClosedLoop`, its own stepping loop), microseconds.
- :func:`cosim_floor_step_us`: the same master and loop driving three trivial pythonfmu FMUs
  with the same variables (names, types, causalities) whose ``do_step`` does nothing and whose
  outputs are plain attributes: the cost of fmpy plus pythonfmu alone.
- :func:`core_step_us`: one step of the same loop in-process (:func:`agvfmu.sim.simulation.simulate`):
  what the FMUs compute, without FMI and without the slave adapters. ``cosim_adapter_us`` is
  what is left: ``cosim_step_us - cosim_floor_step_us - core_step_us``.
- :func:`batch_sim_s`: wall time of :func:`agvfmu.sim.batch.simulate_batch` for a family of
  closed-loop runs of the paper's circle (per-run gains and initial poses, ideal plant).
"""

from __future__ import annotations

import statistics
import time
import timeit
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "CosimPair",
    "law_scalar_us",
    "law_batch_meval_s",
    "cosim_step_us",
    "cosim_floor_step_us",
    "cosim_pair_us",
    "master_step_us",
    "build_floor_fmus",
    "core_step_us",
    "batch_sim_s",
]


def _median(measure: Callable[[], float], repeats: int) -> float:
    return statistics.median(measure() for _ in range(max(1, repeats)))


def law_scalar_us(repeats: int = 7, number: int = 100_000) -> float:
    """Microseconds per :func:`~agvfmu.core.law.backstepping_command` on Python floats."""
    from ...core import PAPER_CIRCLE_GAINS, ReferenceSample, TrackingError, backstepping_command

    error = TrackingError(0.12, -0.25, 0.4)
    reference = ReferenceSample(1.0, 0.0, 1.6, 0.2, 0.2, 0.01, -0.02)
    gains = PAPER_CIRCLE_GAINS
    timer = timeit.Timer(lambda: backstepping_command(error, reference, gains))
    overhead = timeit.Timer(lambda: None)
    # the call of the timing lambda itself is measured apart and taken off
    return _median(lambda: (timer.timeit(number) - overhead.timeit(number)) / number * 1e6, repeats)


def law_batch_meval_s(size: int, repeats: int = 7) -> float:
    """Millions of law evaluations per second, :func:`backstepping_command` on arrays of ``size``."""
    from ...core import PAPER_CIRCLE_GAINS, ReferenceSample, TrackingError, backstepping_command

    rng = np.random.default_rng(0)
    error = TrackingError(*rng.uniform(-1.0, 1.0, (3, size)))
    reference = ReferenceSample(*rng.uniform(-1.0, 1.0, (7, size)))
    number = max(1, int(2e6 // size))

    def measure() -> float:
        start = time.perf_counter()
        for _ in range(number):
            backstepping_command(error, reference, PAPER_CIRCLE_GAINS)
        return size * number / (time.perf_counter() - start) / 1e6

    return _median(measure, repeats)


def master_step_us(fmu_paths: Mapping[str, Path], step: float, stop_time: float) -> float:
    """Microseconds per macro step of the master's loop (:class:`agvfmu.sim.cosim.ClosedLoop`).

    ``fmu_paths``: the three FMUs by the pythonfmu model identifier (``AGVTracker`` ...), any
    FMI 2.0 FMUs with those variables (pythonfmu, native, floor); paper circle, one run of
    ``stop_time`` s at ``step`` s, timed from the first step to the last (not instantiation).
    """
    from ...sim.cosim import ClosedLoop
    from ...sim.scenarios import load_scenario
    from ...sim.simulation import step_count

    n = step_count(stop_time, step)
    with ClosedLoop(load_scenario("paper-circle"), step=step, fmus=fmu_paths) as loop:
        start = time.perf_counter()
        loop.run(n)
        elapsed = time.perf_counter() - start
    return elapsed / n * 1e6


def cosim_step_us(fmu_dir: Path, step: float = 1e-3, stop_time: float = 20.0, repeats: int = 3) -> float:
    """Microseconds per macro step of the three agvfmu FMUs in ``fmu_dir`` (paper circle)."""
    from ...sim.cosim import FMU_NAMES

    paths = {name: Path(fmu_dir) / f"{name}.fmu" for name in FMU_NAMES}
    return _median(lambda: master_step_us(paths, step, stop_time), repeats)


def cosim_floor_step_us(
    floor_dir: Path, step: float = 1e-3, stop_time: float = 20.0, repeats: int = 3
) -> float:
    """Microseconds per macro step of the same master over the trivial FMUs in ``floor_dir``."""
    return cosim_step_us(floor_dir, step, stop_time, repeats)


@dataclass(frozen=True)
class CosimPair:
    """Medians of the real and the floor co-simulation, measured interleaved (microseconds)."""

    step_us: float
    floor_step_us: float


def cosim_pair_us(
    fmu_dir: Path, floor_dir: Path, step: float = 1e-3, stop_time: float = 20.0, repeats: int = 3
) -> CosimPair:
    """:func:`cosim_step_us` and :func:`cosim_floor_step_us`, one of each per repeat in turn, so
    both see the same machine state; each the median over ``repeats``."""
    ours, floor = [], []
    for _ in range(max(1, repeats)):
        ours.append(cosim_step_us(fmu_dir, step, stop_time, repeats=1))
        floor.append(cosim_floor_step_us(floor_dir, step, stop_time, repeats=1))
    return CosimPair(statistics.median(ours), statistics.median(floor))


_FLOOR_TYPES = {"Real": ("Real", "0.0"), "Integer": ("Integer", "0"), "Boolean": ("Boolean", "False")}


def _floor_script(model_name: str, variables: list[tuple[str, str, str, str]]) -> str:
    lines = [
        f'"""Trivial {model_name}: the variables of agvfmu\'s, no behaviour (benchmark floor)."""',
        "",
        "from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability",
        "from pythonfmu.variables import Boolean, Integer, Real, String",
        "",
        "",
        f"class {model_name}(Fmi2Slave):",
        '    description = "benchmark floor"',
        "",
        "    def __init__(self, **kwargs):",
        "        super().__init__(**kwargs)",
    ]
    for name, kind, causality, variability in variables:
        start = '""' if kind == "String" else _FLOOR_TYPES[kind][1]
        initial = {"parameter": "Fmi2Initial.exact", "output": "Fmi2Initial.calculated"}.get(
            causality, "None"
        )
        lines += [
            f"        self.{name} = {start}",
            f"        self.register_variable({kind}({name!r}, causality=Fmi2Causality.{causality}, "
            f"variability=Fmi2Variability.{variability}, initial={initial}))",
        ]
    lines += ["", "    def do_step(self, current_time, step_size):", "        return True", ""]
    return "\n".join(lines)


def build_floor_fmus(fmu_dir: Path, out_dir: Path) -> dict[str, Path]:
    """Build trivial pythonfmu FMUs with the variables of the agvfmu FMUs in ``fmu_dir``.

    Their slave scripts are generated from the real FMUs' model descriptions (same names,
    types, causalities and variabilities, in the same order), so the same master loads and
    drives them; ``do_step`` returns at once and every output is a plain attribute.
    """
    from fmpy import read_model_description
    from pythonfmu.builder import FmuBuilder

    from ...sim.cosim import FMU_NAMES

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name in FMU_NAMES:
        description = read_model_description(str(Path(fmu_dir) / f"{name}.fmu"))
        variables = [(v.name, v.type, v.causality, v.variability) for v in description.modelVariables]
        script = out_dir / "src" / f"{name}.py"
        script.parent.mkdir(parents=True, exist_ok=True)
        script.write_text(_floor_script(name, variables), encoding="utf-8")
        paths[name] = Path(FmuBuilder.build_FMU(script, dest=out_dir))
    return paths


def core_step_us(step: float = 1e-3, stop_time: float = 20.0, repeats: int = 3) -> float:
    """Microseconds per step of :func:`agvfmu.sim.simulation.simulate` (paper circle): the work the
    three FMUs do inside (reference sample, tracker, plant step) without FMI or the slaves."""
    from ...sim.scenarios import load_scenario
    from ...sim.simulation import simulate, step_count

    scenario = load_scenario("paper-circle")
    n = step_count(stop_time, step)

    def measure() -> float:
        start = time.perf_counter()
        simulate(scenario, step, stop_time)
        return (time.perf_counter() - start) / n * 1e6

    return _median(measure, repeats)


def batch_sim_s(runs: int = 10_000, stop_time: float = 20.0, step: float = 0.01, repeats: int = 3) -> float:
    """Wall time (s) of the batch simulator for ``runs`` closed loops of the paper's circle.

    Each run has its own gains (the paper's, each scaled by a factor in [e^-0.5, e^0.5]) and
    its own initial pose (the paper's, moved by up to 0.2 m and 0.2 rad); ideal plant.
    The time includes building the runs.
    """
    from ...sim.batch import BatchRuns, simulate_batch
    from ...sim.scenarios import load_scenario

    scenario = load_scenario("paper-circle")
    rng = np.random.default_rng(5)
    paper = np.array([scenario.tracker[k] for k in ("k1", "k2", "k3", "k4")])
    start = np.array([scenario.plant[k] for k in ("x0", "y0", "theta0")])
    gains = paper * np.exp(rng.uniform(-0.5, 0.5, (runs, 4)))
    poses = start + rng.uniform(-0.2, 0.2, (runs, 3))

    def measure() -> float:
        begin = time.perf_counter()
        simulate_batch(BatchRuns.like(scenario, gains=gains, pose0=poses), step, stop_time)
        return time.perf_counter() - begin

    return _median(measure, repeats)
