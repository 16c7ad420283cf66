"""The README's benchmark block, rendered from the committed results file of one bench run.

Run ``python -m agvfmu.tools.bench.readme`` to rewrite the block between the README's
``<!-- bench:start ... -->`` and ``<!-- bench:end -->`` markers from ``bench-results.json``
(what ``agvfmu bench --json bench-results.json`` wrote), or with ``--check`` to exit 1 when
the block differs from what the results file renders. Every sentence of the block is built
from the file: the figures, the sizes, the repeats, the machine and the load.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ...paths import project_root
from .figures import FIGURES, GATEWAY_LAWS, GATEWAY_RATES_HZ, GROUPS, TARGETS, gateway_key

__all__ = ["RESULTS_NAME", "START", "END", "render", "block_of", "replace_block", "main"]

RESULTS_NAME = "bench-results.json"
"""The results file, at the checkout's top level beside the README it feeds."""
START = (
    f"<!-- bench:start (generated from {RESULTS_NAME} by "
    "`python -m agvfmu.tools.bench.readme`; do not edit) -->"
)
END = "<!-- bench:end -->"
_BLOCK = re.compile(r"^<!-- bench:start\b.*?^<!-- bench:end -->$", re.DOTALL | re.MULTILINE)
_UNITS = {"us": "µs", "x": "x", "": ""}


def _value(value: float | None, unit: str) -> str:
    if value is None:
        return "none measured"
    if unit == "":
        return f"{value:.3g}" if abs(value) < 1.0 else f"{value:.3f}".rstrip("0").rstrip(".")
    text = f"{value:.3g}" if abs(value) < 10.0 else f"{value:,.1f}"
    return f"{text} {_UNITS.get(unit, unit)}".strip()


def _target(key: str) -> str:
    target = TARGETS.get(key)
    return f"{target.comparison} {target.bound:g}" if target else ""


def _main_table(result: Mapping[str, Any]) -> list[str]:
    sizes = result["sizes"]
    lines = [
        "| key | what was measured | sizes | median of | measured | target | judged |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, figure in FIGURES.items():
        if key not in result or figure.group == "gateway":
            continue
        count = sizes[figure.repeats] if figure.repeats else 0
        repeats = f"{count} repeat{'' if count == 1 else 's'}" if figure.repeats else "derived"
        size = figure.size_text(sizes) if figure.size else "its parts'"
        cells = (f"`{key}`", figure.what, size, repeats, _value(result[key], figure.unit), _target(key))
        lines.append("| " + " | ".join(cells + (result["judgements"].get(key, ""),)) + " |")
    return lines


def _gateway_table(result: Mapping[str, Any]) -> list[str]:
    sizes = result["sizes"]
    lines = [
        "| law | pose rate | gateway latency median / p99 / max | pose sent to setpoint received, "
        "median / p99 | setpoints per expected pose |",
        "|---|---|---|---|---|",
    ]
    for law in GATEWAY_LAWS:
        for rate in GATEWAY_RATES_HZ:

            def ms(name: str, law: str = law, rate: int = rate) -> str:
                value = result[gateway_key(law, rate, name)]
                return "none" if value is None else f"{value:.3g}"

            served = result[gateway_key(law, rate, "served")]
            label = "in-process" if law == "inprocess" else "AGVTracker.fmu"
            lines.append(
                f"| {label} | {rate} Hz | {ms('median_ms')} / {ms('p99_ms')} / {ms('max_ms')} ms "
                f"| {ms('wire_median_ms')} / {ms('wire_p99_ms')} ms "
                f"| {'none' if served is None else f'{served:.3f}'} |"
            )
    highest = result["gateway_highest_rate_hz"]
    ladder = sizes["gateway_ladder_hz"]
    kept = (
        f"{highest:g} Hz of poses"
        + (" (the top of the ladder: the limit was not reached)" if highest == ladder[-1] else "")
        if highest
        else f"none of the ladder's rates (the lowest is {ladder[0]} Hz)"
    )
    lines += [
        "",
        f"Each row is one measurement of {sizes['gateway_seconds']:g} s of poses over loopback UDP, the pose",
        "source in its own process, control at the pose rate; gateway latency runs from reading the",
        "pose's bytes to writing the setpoint; the last column counts the pose-triggered setpoints",
        f"against the {sizes['gateway_seconds']:g} s x rate poses expected. Trying the rates "
        f"{', '.join(str(r) for r in ladder)} Hz",
        f"in turn ({sizes['gateway_seconds']:g} s each, in-process law),",
        "the gateway kept up (at least 98 % of the poses served, p99 gateway latency below one period)",
        f"with {kept}.",
    ]
    return lines


def _core_sentences(result: Mapping[str, Any]) -> list[str]:
    parts = ("cosim_step_us", "cosim_floor_step_us", "core_step_us")
    if not all(result.get(k) is not None for k in parts):
        return []
    step, floor, core = (result[k] for k in parts)
    return [
        "",
        f"In this run the core's own work (`core_step_us`, {core:.3g} µs a step) alone makes",
        f"`(cosim_floor_step_us + core_step_us) / cosim_floor_step_us` = {(floor + core) / floor:.3f}: the",
        "ratio the co-simulation would have if the slaves' adapters cost nothing; they added",
        f"{step - floor - core:.3g} µs a step (`cosim_adapter_us`).",
    ]


def render(result: Mapping[str, Any]) -> str:
    """The README block (markers included) for the results of one ``agvfmu bench --json`` run.

    Parameters
    ----------
    result : mapping
        The JSON ``agvfmu bench --json`` writes (:func:`agvfmu.tools.bench.run_benchmarks`).

    Returns
    -------
    str
        Markdown from the start marker to the end marker, without a final newline.
    """
    run, m, sizes = result["run"], result["machine"], result["sizes"]
    load_before, load_after = run["load_average_before"], run["load_average_after"]
    options = [f"--json {RESULTS_NAME}"] + (["--quick"] if sizes["quick"] else [])
    if tuple(run["groups"]) != GROUPS:
        options.append(f"--only {','.join(run['groups'])}")
    intro = [
        f"Figures of one run of `agvfmu bench {' '.join(options)}` (groups: {', '.join(run['groups'])}),",
        f"started {run['started_utc']}, {run['wall_time_s'] / 60.0:.1f} min long, on {m['platform']}",
        f"({m['cpu_model'] or m['processor']}, {m['cpu_count']} CPUs), {m['implementation']} {m['python']},",
        f"numpy {m['numpy']}, fmpy {m['fmpy']}, pythonfmu {m['pythonfmu']}.",
        f"The 1-minute load average was {load_before[0]:.2f} before and {load_after[0]:.2f} after the run.",
    ]
    if run["note"]:
        intro.append(f"{run['note'].rstrip('.')}.")
    intro += [
        "Each measured figure is the median of the repeats its row names, in this one run; a derived",
        "figure is computed from its parts' medians. The targets are those of issues 5 and 6 for this",
        "project's 2-core machine, judged only at the sizes they are defined for.",
    ]
    lines = [START, *intro, "", *_main_table(result), *_core_sentences(result)]
    if "gateway_highest_rate_hz" in result:
        lines += ["", *_gateway_table(result)]
    return "\n".join([*lines, END])


def block_of(readme: str) -> str:
    """The bench block of a README's text (markers included).

    Raises
    ------
    ValueError
        When the README has no block between the markers.
    """
    found = _BLOCK.search(readme)
    if found is None:
        raise ValueError("the README has no <!-- bench:start ... --> ... <!-- bench:end --> block")
    return found.group(0)


def replace_block(readme: str, block: str) -> str:
    """The README's text with its bench block replaced by ``block``."""
    block_of(readme)
    return _BLOCK.sub(lambda _match: block, readme, count=1)


def main(argv: Sequence[str] | None = None) -> int:
    """Rewrite (or with ``--check`` compare) the README's bench block; the exit status."""
    root = project_root()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="Only compare; exit 1 if the block differs.")
    parser.add_argument("--readme", type=Path, default=root / "README.md", help="The README [%(default)s].")
    parser.add_argument(
        "--results", type=Path, default=root / RESULTS_NAME, help="The results [%(default)s]."
    )
    args = parser.parse_args(argv)
    readme = args.readme.read_text(encoding="utf-8")
    block = render(json.loads(args.results.read_text(encoding="utf-8")))
    if args.check:
        if block_of(readme) == block:
            return 0
        sys.stderr.write(f"{args.readme}: the bench block differs from what {args.results} renders\n")
        return 1
    updated = replace_block(readme, block)
    if updated != readme:
        args.readme.write_text(updated, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
