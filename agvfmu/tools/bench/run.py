"""One run of every benchmark group (core, native, gateway), as the JSON ``agvfmu bench`` writes.

The JSON holds each figure of :data:`.figures.FIGURES` for the groups run (a number, or null
where nothing was measured), and four sections: ``run`` (when, how long, which groups, the
load average before and after, a note), ``machine``, ``sizes`` (every size the figures were
measured at, :data:`.figures.SIZES`) and ``judgements`` (each targeted figure against its
target, judged only at the sizes the target is defined for).
"""

from __future__ import annotations

import datetime
import math
import os
import platform
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from .figures import (
    FIGURES,
    GATEWAY_LAWS,
    GATEWAY_MEASURES,
    GATEWAY_RATES_HZ,
    GROUPS,
    derive,
    gateway_key,
    judgements,
)

__all__ = ["machine", "select_groups", "planned_sizes", "run_benchmarks"]

GATEWAY_LADDER_HZ = (200, 400, 800, 1600, 3200)


def machine() -> dict[str, Any]:
    """What the figures are measured on: platform, CPU, Python and the libraries that matter."""
    import fmpy
    import numpy
    import pythonfmu

    cpu_model = ""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("model name"):
                cpu_model = line.partition(":")[2].strip()
                break
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "numpy": numpy.__version__,
        "fmpy": fmpy.__version__,
        "pythonfmu": pythonfmu.__version__,
    }


def select_groups(only: Iterable[str] = (), skip: Iterable[str] = ()) -> tuple[str, ...]:
    """The groups to run, in :data:`.figures.GROUPS` order: ``only`` (all when empty) less ``skip``.

    Raises
    ------
    ValueError
        For a name that is not a group.
    """
    only, skip = tuple(only), tuple(skip)
    unknown = sorted(set(only + skip) - set(GROUPS))
    if unknown:
        raise ValueError(f"unknown benchmark group {', '.join(unknown)} (groups: {', '.join(GROUPS)})")
    chosen = tuple(g for g in GROUPS if (not only or g in only) and g not in skip)
    if not chosen:
        raise ValueError("no benchmark group left to run")
    return chosen


def _core_sizes(quick: bool) -> dict[str, Any]:
    return {
        "law_scalar_calls": 20_000 if quick else 200_000,
        "law_scalar_repeats": 3 if quick else 7,
        "law_batch_evaluations": 2_000_000,
        "law_batch_repeats": 3 if quick else 7,
        "cosim_step_s": 1e-3,
        "cosim_stop_time_s": 2.0 if quick else 20.0,
        "cosim_repeats": 1 if quick else 3,
        "batch_sim_runs": 1_000 if quick else 10_000,
        "batch_sim_stop_time_s": 20.0,
        "batch_sim_step_s": 0.01,
        "batch_sim_repeats": 1 if quick else 3,
    }


def _gateway_sizes(quick: bool) -> dict[str, Any]:
    return {
        "gateway_seconds": 1.0 if quick else 8.0,
        "gateway_repeats": 1,
        "gateway_rates_hz": list(GATEWAY_RATES_HZ),
        "gateway_ladder_hz": list(GATEWAY_LADDER_HZ),
    }


def planned_sizes(groups: Iterable[str], quick: bool = False) -> dict[str, Any]:
    """The sizes a run of ``groups`` measures at (the JSON's ``sizes``; :data:`.figures.SIZES`)."""
    from .native import native_sizes

    chosen = set(groups)
    sizes: dict[str, Any] = {"quick": quick}
    if "core" in chosen:
        sizes.update(_core_sizes(quick))
    if "native" in chosen:
        sizes.update(native_sizes(quick))
    if "gateway" in chosen:
        sizes.update(_gateway_sizes(quick))
    return sizes


def _core(
    fmu_dir: Path, floor_dir: Path, sizes: dict[str, Any], say: Callable[[str], None]
) -> dict[str, float]:
    from . import core

    say("law on floats")
    figures = {"law_scalar_us": core.law_scalar_us(sizes["law_scalar_repeats"], sizes["law_scalar_calls"])}
    say("law on numpy batches")
    for size, key in ((10_000, "law_batch_meval_s_1e4"), (1_000_000, "law_batch_meval_s_1e6")):
        figures[key] = core.law_batch_meval_s(size, sizes["law_batch_repeats"])
    step, stop, repeats = sizes["cosim_step_s"], sizes["cosim_stop_time_s"], sizes["cosim_repeats"]
    say(f"co-simulation and its floor, h = {step * 1e3:g} ms over {stop:g} s")
    pair = core.cosim_pair_us(fmu_dir, floor_dir, step, stop, repeats)
    figures["cosim_step_us"], figures["cosim_floor_step_us"] = pair.step_us, pair.floor_step_us
    say("the same loop in-process")
    figures["core_step_us"] = core.core_step_us(step, stop, repeats)
    say(f"batch simulator, {sizes['batch_sim_runs']} runs")
    figures["batch_sim_s"] = core.batch_sim_s(
        sizes["batch_sim_runs"],
        sizes["batch_sim_stop_time_s"],
        sizes["batch_sim_step_s"],
        sizes["batch_sim_repeats"],
    )
    return figures


def _load_average() -> list[float]:
    """The 1-, 5- and 15-minute load averages: how busy the (shared) machine was."""
    return [round(load, 2) for load in os.getloadavg()]


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _gateway(tracker: Path, sizes: dict[str, Any], say: Callable[[str], None]) -> dict[str, float | None]:
    from .gateway import measure

    seconds = sizes["gateway_seconds"]
    figures: dict[str, float | None] = {}
    for law in GATEWAY_LAWS:
        for rate in sizes["gateway_rates_hz"]:
            say(f"gateway latency, {law} law, {rate} Hz poses, {seconds:g} s")
            row = measure(float(rate), seconds, tracker if law == "fmu" else None)
            for name in GATEWAY_MEASURES:
                figures[gateway_key(law, rate, name)] = _finite_or_none(row[name])
    highest = 0.0
    for rate in sizes["gateway_ladder_hz"]:
        say(f"gateway, in-process law, does it keep up with {rate} Hz poses?")
        if not measure(float(rate), seconds, None)["keeps_up"]:
            break
        highest = float(rate)
    figures["gateway_highest_rate_hz"] = highest
    return figures


def run_benchmarks(
    groups: Iterable[str] = GROUPS,
    quick: bool = False,
    progress: Callable[[str], None] | None = None,
    note: str = "",
) -> dict[str, Any]:
    """Run the benchmark ``groups`` and return every figure, as ``agvfmu bench --json`` writes it.

    Parameters
    ----------
    groups : iterable of str
        Names from :data:`.figures.GROUPS` (see :func:`select_groups`).
    quick : bool
        The same quantities with fewer repeats and smaller sizes (co-simulations over 2 s
        instead of 20 s, the batch with 1,000 runs instead of 10,000, 1 s per gateway point
        instead of 8 s); the sizes used are under ``"sizes"``, and targets defined for the
        full sizes are then "not judged at this size".
    progress : callable, optional
        Called with a short text before each measurement.
    note : str
        Free text kept in ``run.note`` (e.g. what else ran on the machine).
    """
    from ...fmi.build import build_fmus

    chosen = select_groups(only=tuple(groups))
    say = progress or (lambda _message: None)
    started = datetime.datetime.now(datetime.timezone.utc)
    clock = time.perf_counter()
    load_before = _load_average()
    sizes = planned_sizes(chosen, quick)
    figures: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="agvfmu_bench_") as tmp:
        say("building the FMUs")
        fmu_dir = Path(tmp) / "fmus"
        tracker = build_fmus(fmu_dir)["AGVTracker"]
        if "core" in chosen:
            from .core import build_floor_fmus

            say("building the trivial floor FMUs")
            floor_dir = Path(tmp) / "floor"
            build_floor_fmus(fmu_dir, floor_dir)
            figures.update(_core(fmu_dir, floor_dir, sizes, say))
        if "native" in chosen:
            from ...fmi.native.build import build_native
            from .native import native_loop_costs, tracker_step_costs

            say("building the native FMUs (this machine's binaries)")
            native_dir = Path(tmp) / "native"
            native = build_native(native_dir, platforms="host")[("AGVTrackerNative", "2.0")]
            say("native and pythonfmu trackers, per step, in a C host and in fmpy")
            figures.update(tracker_step_costs(tracker, native, quick=quick))
            step, stop = sizes["native_loop_step_s"], sizes["native_loop_stop_time_s"]
            say(f"all-native loop, its native floor, pythonfmu loop: h = {step * 1e3:g} ms over {stop:g} s")
            loop = native_loop_costs(fmu_dir, native_dir, step, stop, sizes["native_loop_repeats"])
            figures.update(
                native_loop_fmpy_step_us=loop.native_fmpy_step_us,
                native_loop_floor_step_us=loop.floor_fmpy_step_us,
                native_loop_pythonfmu_step_us=loop.pythonfmu_fmpy_step_us,
                native_loop_chost_step_us=loop.native_chost_step_us,
            )
        if "gateway" in chosen:
            figures.update(_gateway(tracker, sizes, say))
    figures.update(derive(figures))
    return {
        "run": {
            "started_utc": started.isoformat(timespec="seconds"),
            "wall_time_s": round(time.perf_counter() - clock, 1),
            "groups": list(chosen),
            "load_average_before": load_before,
            "load_average_after": _load_average(),
            "note": note,
        },
        "machine": machine(),
        "sizes": sizes,
        "judgements": judgements(figures, sizes),
        **{key: figures[key] for key in FIGURES if key in figures},
    }
