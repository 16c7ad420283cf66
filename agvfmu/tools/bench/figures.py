"""What ``agvfmu bench`` reports: every figure and size declared once, how derived figures are
computed from their parts, and how a figure is judged against its target.

Nothing here measures; :mod:`.run` does, and the JSON it writes holds exactly the keys
declared here (:func:`result_keys`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "GROUPS",
    "Figure",
    "FIGURES",
    "SIZES",
    "Target",
    "TARGETS",
    "SECTIONS",
    "NOT_JUDGED",
    "GATEWAY_LAWS",
    "GATEWAY_RATES_HZ",
    "GATEWAY_MEASURES",
    "gateway_key",
    "derive",
    "judge",
    "judgements",
    "result_keys",
]

GROUPS = ("core", "native", "gateway")
"""The benchmark groups, in the order they run (``--only`` and ``--skip`` take these names)."""

SECTIONS = ("run", "machine", "sizes", "judgements")
"""The JSON's keys that are not figures: how the run went, the machine, the sizes, the verdicts."""

NOT_JUDGED = "not judged at this size"


@dataclass(frozen=True)
class Figure:
    """One figure of the benchmark.

    Attributes
    ----------
    group : str
        The group that measures it (one of :data:`GROUPS`).
    unit : str
        Its unit as printed ("us", "s", "ms", "M eval/s", "x", "" for a ratio, "Hz").
    what : str
        What was measured, in one line (the README's table reads it).
    repeats : str
        The size key holding how many repeats the figure is the median of ("" for a derived one).
    size : str
        The sizes it was measured at, as a :meth:`str.format` template over the JSON's ``sizes``
        ("" for a derived one: its parts' sizes).
    parts : tuple of str
        For a derived figure, the figures it is computed from (see :func:`derive`).
    """

    group: str
    unit: str
    what: str
    repeats: str = ""
    size: str = ""
    parts: tuple[str, ...] = ()

    def size_text(self, sizes: Mapping[str, Any]) -> str:
        """The sizes this figure was measured at, in words."""
        return self.size.format(**sizes)


GATEWAY_LAWS = ("inprocess", "fmu")
"""The gateway's laws: the core in the gateway's process, and the pythonfmu AGVTracker.fmu."""
GATEWAY_RATES_HZ = (25, 100)
"""Pose rates (Hz) at which the gateway's latencies are measured, for each law."""
GATEWAY_MEASURES: dict[str, tuple[str, str]] = {
    "median_ms": ("ms", "gateway latency (pose bytes read to setpoint written), median"),
    "p99_ms": ("ms", "gateway latency, 99th percentile"),
    "max_ms": ("ms", "gateway latency, largest"),
    "wire_median_ms": ("ms", "pose sent to setpoint received by the pose source, median"),
    "wire_p99_ms": ("ms", "pose sent to setpoint received, 99th percentile"),
    "served": ("", "pose-triggered setpoints over the poses expected in the tracking time (seconds x rate)"),
}
"""The figures of one gateway measurement (names of :func:`.gateway.measure`'s result)."""


def gateway_key(law: str, rate_hz: int, measure: str) -> str:
    """The figure key of one gateway measurement, e.g. ``gateway_fmu_25hz_p99_ms``."""
    return f"gateway_{law}_{rate_hz}hz_{measure}"


_COSIM = "h = {cosim_step_s:g} s, {cosim_stop_time_s:g} s simulated"
_NATIVE = "{native_chost_native_steps:,} steps per repeat"
_LOOP = "h = {native_loop_step_s:g} s, {native_loop_stop_time_s:g} s simulated"


def _figures() -> dict[str, Figure]:
    law, batch = "law_scalar_repeats", "law_batch_repeats"
    evaluations = "{law_batch_evaluations:,} evaluations per repeat"
    figures = {
        "law_scalar_us": Figure(
            "core",
            "us",
            "one `backstepping_command` on Python floats",
            law,
            "{law_scalar_calls:,} calls per repeat",
        ),
        "law_batch_meval_s_1e4": Figure(
            "core", "M eval/s", "law evaluations per second on numpy arrays of 10^4", batch, evaluations
        ),
        "law_batch_meval_s_1e6": Figure(
            "core", "M eval/s", "law evaluations per second on numpy arrays of 10^6", batch, evaluations
        ),
        "law_batch_meval_s": Figure(
            "core", "M eval/s", "issue 5's name for `law_batch_meval_s_1e4`", parts=("law_batch_meval_s_1e4",)
        ),
        "cosim_step_us": Figure(
            "core",
            "us",
            "one macro step of the three FMUs through `ClosedLoop` (paper circle)",
            "cosim_repeats",
            _COSIM,
        ),
        "cosim_floor_step_us": Figure(
            "core",
            "us",
            "the same master over three trivial pythonfmu FMUs with the same variables",
            "cosim_repeats",
            _COSIM,
        ),
        "cosim_ratio": Figure(
            "core",
            "",
            "`cosim_step_us / cosim_floor_step_us`",
            parts=("cosim_step_us", "cosim_floor_step_us"),
        ),
        "core_step_us": Figure(
            "core",
            "us",
            "one step of the same loop in-process (`simulate`): what the FMUs compute",
            "cosim_repeats",
            _COSIM,
        ),
        "cosim_adapter_us": Figure(
            "core",
            "us",
            "`cosim_step_us - cosim_floor_step_us - core_step_us`: what the slaves' adapters add",
            parts=("cosim_step_us", "cosim_floor_step_us", "core_step_us"),
        ),
        "batch_sim_s": Figure(
            "core",
            "s",
            "wall time of `simulate_batch` (paper circle, per-run gains and starts, ideal plant)",
            "batch_sim_repeats",
            "{batch_sim_runs:,} runs of {batch_sim_stop_time_s:g} s at h = {batch_sim_step_s:g} s",
        ),
        "native_chost_step_us": Figure(
            "native",
            "us",
            "the native C tracker, one step in a C host (set 10, get 8, doStep)",
            "native_repeats",
            _NATIVE,
        ),
        "pythonfmu_chost_step_us": Figure(
            "native",
            "us",
            "the pythonfmu tracker, one step in the same C host",
            "native_repeats",
            "{native_chost_pythonfmu_steps:,} steps per repeat",
        ),
        "native_chost_speedup": Figure(
            "native",
            "x",
            "`pythonfmu_chost_step_us / native_chost_step_us`",
            parts=("pythonfmu_chost_step_us", "native_chost_step_us"),
        ),
        "native_fmpy_step_us": Figure(
            "native",
            "us",
            "the native tracker, the same step through fmpy",
            "native_repeats",
            "{native_fmpy_native_steps:,} steps per repeat",
        ),
        "pythonfmu_fmpy_step_us": Figure(
            "native",
            "us",
            "the pythonfmu tracker, the same step through fmpy",
            "native_repeats",
            "{native_fmpy_pythonfmu_steps:,} steps per repeat",
        ),
        "native_loop_fmpy_step_us": Figure(
            "native",
            "us",
            "one macro step of the three native FMUs (FMI 2.0) through `ClosedLoop` (paper circle)",
            "native_loop_repeats",
            _LOOP,
        ),
        "native_loop_floor_step_us": Figure(
            "native",
            "us",
            "the same master over three trivial native C FMUs with the same variables (no behaviour)",
            "native_loop_repeats",
            _LOOP,
        ),
        "native_loop_ratio": Figure(
            "native",
            "",
            "`native_loop_fmpy_step_us / native_loop_floor_step_us`",
            parts=("native_loop_fmpy_step_us", "native_loop_floor_step_us"),
        ),
        "native_loop_pythonfmu_step_us": Figure(
            "native",
            "us",
            "the three pythonfmu FMUs through the same master in the same run (as `cosim_step_us`)",
            "native_loop_repeats",
            _LOOP,
        ),
        "native_loop_gain": Figure(
            "native",
            "x",
            "`native_loop_pythonfmu_step_us / native_loop_fmpy_step_us`",
            parts=("native_loop_pythonfmu_step_us", "native_loop_fmpy_step_us"),
        ),
        "native_loop_chost_step_us": Figure(
            "native",
            "us",
            "one macro step of the three native FMUs in a C host (exchange, record, three doSteps)",
            "native_loop_repeats",
            _LOOP,
        ),
    }
    for law_name in GATEWAY_LAWS:
        label = "in-process law" if law_name == "inprocess" else "AGVTracker.fmu"
        for rate in GATEWAY_RATES_HZ:
            for measure, (unit, what) in GATEWAY_MEASURES.items():
                figures[gateway_key(law_name, rate, measure)] = Figure(
                    "gateway",
                    unit,
                    f"{what}; {label}, {rate} Hz poses",
                    "gateway_repeats",
                    "{gateway_seconds:g} s of poses",
                )
    figures["gateway_highest_rate_hz"] = Figure(
        "gateway",
        "Hz",
        "highest rate of the ladder the gateway kept up with (in-process law; 0 if none)",
        "gateway_repeats",
        "{gateway_seconds:g} s per rate, ladder {gateway_ladder_hz}",
    )
    return figures


FIGURES: dict[str, Figure] = _figures()
"""Every figure key of ``agvfmu bench --json`` -> its declaration, in the order printed."""

SIZES: dict[str, tuple[str, str]] = {
    "quick": ("", "true for `--quick`: fewer repeats and smaller sizes"),
    "law_scalar_calls": ("core", "calls timed per repeat of `law_scalar_us`"),
    "law_scalar_repeats": ("core", "repeats of `law_scalar_us`"),
    "law_batch_evaluations": ("core", "law evaluations timed per repeat of each `law_batch_meval_s_*`"),
    "law_batch_repeats": ("core", "repeats of each `law_batch_meval_s_*`"),
    "cosim_step_s": ("core", "communication step of the co-simulations and of `core_step_us`, s"),
    "cosim_stop_time_s": ("core", "simulated time of each co-simulation, s"),
    "cosim_repeats": ("core", "repeats (the real and the floor FMUs interleaved) and of `core_step_us`"),
    "batch_sim_runs": ("core", "closed-loop runs of `batch_sim_s`"),
    "batch_sim_stop_time_s": ("core", "simulated time of each batch run, s"),
    "batch_sim_step_s": ("core", "step of the batch simulator, s"),
    "batch_sim_repeats": ("core", "repeats of `batch_sim_s`"),
    "native_repeats": ("native", "repeats of each tracker step cost"),
    "native_chost_native_steps": ("native", "steps timed per repeat, native tracker in the C host"),
    "native_chost_pythonfmu_steps": ("native", "steps timed per repeat, pythonfmu tracker in the C host"),
    "native_fmpy_native_steps": ("native", "steps timed per repeat, native tracker in fmpy"),
    "native_fmpy_pythonfmu_steps": ("native", "steps timed per repeat, pythonfmu tracker in fmpy"),
    "native_loop_step_s": ("native", "communication step of the native group's closed loops, s"),
    "native_loop_stop_time_s": ("native", "simulated time of each of those closed loops, s"),
    "native_loop_repeats": ("native", "repeats of each closed loop (the four interleaved)"),
    "gateway_seconds": ("gateway", "tracking time of each gateway measurement, s"),
    "gateway_repeats": ("gateway", "measurements per gateway figure"),
    "gateway_rates_hz": ("gateway", "pose rates of the latency figures, Hz"),
    "gateway_ladder_hz": ("gateway", "pose rates tried, in order, for `gateway_highest_rate_hz`, Hz"),
}
"""Every key of the JSON's ``sizes`` -> (its group, "" for all; what it is)."""


@dataclass(frozen=True)
class Target:
    """A target of issue 5 or 6, defined for this project's 2-core machine at given sizes.

    Attributes
    ----------
    comparison : str
        "<=" (the figure must not exceed ``bound``) or ">=" (must reach it).
    bound : float
        The target value, in the figure's unit.
    defined_at : dict
        The sizes (keys of :data:`SIZES`) the target is defined for; at other sizes the
        figure is not judged. Empty: the figure's own definition fixes its size.
    source : str
        Where the target comes from.
    """

    comparison: str
    bound: float
    defined_at: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""


_FULL_LOOP = {"native_loop_step_s": 1e-3, "native_loop_stop_time_s": 20.0}
"""The closed loop issue 11's targets are defined for: the paper circle at 1 ms for 20 s."""

TARGETS: dict[str, Target] = {
    "law_scalar_us": Target("<=", 1.5, {}, "issue 5"),
    "law_batch_meval_s_1e4": Target(">=", 10.0, {}, "issue 5"),
    "cosim_ratio": Target("<=", 1.3, {"cosim_step_s": 1e-3, "cosim_stop_time_s": 20.0}, "issue 5"),
    "batch_sim_s": Target(
        "<=",
        5.0,
        {"batch_sim_runs": 10_000, "batch_sim_stop_time_s": 20.0, "batch_sim_step_s": 0.01},
        "issue 5",
    ),
    "native_chost_step_us": Target("<=", 0.1, {}, "issue 6"),
    "native_chost_speedup": Target(">=", 200.0, {}, "issue 6"),
    "native_loop_ratio": Target("<=", 1.2, _FULL_LOOP, "issue 11"),
    "native_loop_chost_step_us": Target("<=", 1.0, _FULL_LOOP, "issue 11"),
}
"""Figure key -> its target (issues 5, 6 and 11)."""


def derive(measured: Mapping[str, float]) -> dict[str, float]:
    """The derived figures whose parts are all in ``measured`` (medians of the same run).

    Parameters
    ----------
    measured : mapping
        Measured figures by key (any subset of the groups).

    Returns
    -------
    dict
        ``law_batch_meval_s`` (= ``law_batch_meval_s_1e4``), ``cosim_ratio``,
        ``cosim_adapter_us`` (us), ``native_chost_speedup``, ``native_loop_ratio``,
        ``native_loop_gain``: each present when its parts are.
    """
    rules = {
        "law_batch_meval_s": lambda m: m["law_batch_meval_s_1e4"],
        "cosim_ratio": lambda m: m["cosim_step_us"] / m["cosim_floor_step_us"],
        "cosim_adapter_us": lambda m: m["cosim_step_us"] - m["cosim_floor_step_us"] - m["core_step_us"],
        "native_chost_speedup": lambda m: m["pythonfmu_chost_step_us"] / m["native_chost_step_us"],
        "native_loop_ratio": lambda m: m["native_loop_fmpy_step_us"] / m["native_loop_floor_step_us"],
        "native_loop_gain": lambda m: m["native_loop_pythonfmu_step_us"] / m["native_loop_fmpy_step_us"],
    }
    return {
        key: float(rule(measured))
        for key, rule in rules.items()
        if all(part in measured for part in FIGURES[key].parts)
    }


def judge(key: str, value: float | None, sizes: Mapping[str, Any]) -> str:
    """How a figure stands against its target at the sizes it was measured at.

    Returns
    -------
    str
        "" when the figure has no target; "nothing measured" for a null figure; :data:`NOT_JUDGED`
        when the sizes differ from those the target is defined for; "met"; or "missed by N %"
        (N the relative distance to the bound, rounded).
    """
    target = TARGETS.get(key)
    if target is None:
        return ""
    if value is None:
        return "nothing measured"
    if any(sizes.get(size) != wanted for size, wanted in target.defined_at.items()):
        return NOT_JUDGED
    if target.comparison == "<=":
        met = value <= target.bound
    elif target.comparison == ">=":
        met = value >= target.bound
    else:
        raise ValueError(f"target of {key}: unknown comparison {target.comparison!r}")
    return "met" if met else f"missed by {abs(value / target.bound - 1.0) * 100.0:.0f} %"


def judgements(figures: Mapping[str, Any], sizes: Mapping[str, Any]) -> dict[str, str]:
    """:func:`judge` for every targeted figure in ``figures``."""
    return {key: judge(key, figures[key], sizes) for key in TARGETS if key in figures}


def result_keys(groups: Iterable[str]) -> tuple[set[str], set[str]]:
    """The keys the JSON holds for a run of ``groups``: (top-level keys, keys of ``sizes``)."""
    chosen = set(groups)
    top = set(SECTIONS) | {key for key, figure in FIGURES.items() if figure.group in chosen}
    sizes = {key for key, (group, _) in SIZES.items() if group in chosen or group == ""}
    return top, sizes
