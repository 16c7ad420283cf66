"""``agvfmu bench`` and ``agvfmu tune``: every benchmark figure in one command, and gain tuning on Dask."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import re
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer

from ..errors import AgvfmuError
from .common import MissingExtra, console, fail, installed, output_dir, output_file, require, signals, stage

MAX_RUN_STEPS = 2_000_000_000
"""A tuning of more simulated steps than this (runs x steps) asks for --force: about half an hour
on one core of the project's machine (measured 3e5 to 1e6 run-steps a second)."""


def _group_names(text: str | None) -> tuple[str, ...]:
    return tuple(name.strip() for name in (text or "").split(",") if name.strip())


def _shown(value: float | None, unit: str) -> str:
    return "none" if value is None else f"{value:.4g} {unit}".strip()


def _repeats(count: int) -> str:
    return f"{count} repeat" + ("" if count == 1 else "s")


def bench(
    json_path: Path | None = typer.Option(None, "--json", help="Also write every figure to this JSON file."),
    quick: bool = typer.Option(
        False,
        "--quick",
        help="Fewer repeats, co-simulations over 2 s instead of 20 s, the batch with 1,000 runs "
        "instead of 10,000, 1 s per gateway point instead of 8 s (rougher figures; targets "
        "defined for the full sizes are not judged; sizes are in the JSON).",
    ),
    only: str | None = typer.Option(
        None, "--only", help="Run only these groups, comma-separated: core, native, gateway [default: all]."
    ),
    skip: str | None = typer.Option(None, "--skip", help="Skip these groups, comma-separated."),
    note: str = typer.Option("", "--note", help="Free text kept in the JSON (e.g. what else ran)."),
    identify: bool = typer.Option(
        False,
        "--identify",
        help="Instead: agvfmu identify's accuracy against simulated rovers of known response, and "
        "how long it drives (about a minute of real-time runs, all settings at once).",
    ),
) -> None:
    """Measure the law, co-simulation, batch simulator, native tracker and gateway; print the figures."""
    from rich.table import Table

    from ..tools.bench import FIGURES, TARGETS, run_benchmarks, select_groups

    if identify:
        _bench_identify()
        return
    try:
        if json_path is not None:
            output_file(json_path, "--json")
        groups = select_groups(_group_names(only), _group_names(skip))
        if "native" in groups:
            require("ziglang", "the native group (the C tracker, cross-compiled by zig)")
        result = run_benchmarks(
            groups, quick=quick, progress=lambda m: console.print(f"measuring: {m}"), note=note
        )
    except (AgvfmuError, ValueError, OSError, RuntimeError) as error:
        raise fail(str(error)) from None
    sizes = result["sizes"]
    title = f"agvfmu bench: {', '.join(groups)}" + (" --quick" if quick else "") + " (medians over repeats)"
    table = Table(title=title)
    for column in ("figure", "value", "median of", "target", "judged"):
        table.add_column(column)
    for key, figure in FIGURES.items():
        if key not in result:
            continue
        target = TARGETS.get(key)
        repeats = _repeats(sizes[figure.repeats]) if figure.repeats else "its parts"
        shown_target = f"{target.comparison} {target.bound:g}" if target else ""
        table.add_row(
            key, _shown(result[key], figure.unit), repeats, shown_target, result["judgements"].get(key, "")
        )
    console.print(table)
    m = result["machine"]
    console.print(
        f"machine: {m['platform']}, {m['cpu_model'] or m['processor']}, {m['cpu_count']} CPUs, "
        f"{m['implementation']} {m['python']}, numpy {m['numpy']}, fmpy {m['fmpy']}; "
        f"load average {result['run']['load_average_before'][0]:.2f} before, "
        f"{result['run']['load_average_after'][0]:.2f} after"
    )
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        console.print(f"wrote {json_path}")


def _bench_identify() -> None:
    from ..tools.bench import machine
    from ..tools.bench.identify import accuracy_rows, accuracy_table, run_settings

    console.print("measuring: agvfmu identify on each simrover setting (real time, all at once)")
    try:
        outcomes = run_settings()
    except (AgvfmuError, OSError, RuntimeError) as error:
        raise fail(str(error)) from None
    console.print(accuracy_table(accuracy_rows(outcomes)))
    for outcome in outcomes:
        if outcome.returncode != 0:
            said = outcome.stderr.strip()
            console.print(f"{outcome.setting.name}: identify exited {outcome.returncode}: {said}")
    m = machine()
    console.print(
        f"machine: {m['platform']}, {m['cpu_model'] or m['processor']}, {m['cpu_count']} CPUs; "
        f"load average {os.getloadavg()[0]:.2f} after"
    )


class DaskUnreachable(AgvfmuError):
    """The Dask scheduler given with --scheduler cannot be reached."""


@contextmanager
def _dask_client(scheduler: str | None, workers: int | None):  # type: ignore[no-untyped-def]
    require("distributed", "tuning on Dask (--serial runs without it)")
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="5s")
        except (OSError, TimeoutError) as error:
            raise DaskUnreachable(
                f"--scheduler {scheduler}: cannot reach the Dask scheduler ({error})"
            ) from None
        try:
            yield client
        finally:
            client.close()
        return
    with signals.ignored_by_children():  # a terminal's Ctrl-C stops this process, which stops them
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            # its HTTP server (health checks) on loopback and a free port: not 0.0.0.0:8787, which
            # another cluster may hold (distributed then warns on stderr)
            scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
            silence_logs=logging.CRITICAL,
        )
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def _plant_overrides(dead_time: float | None, wheel_lag: float | None, accel: float | None) -> dict[str, Any]:
    given = {"dead_time": dead_time, "wheel_lag": wheel_lag, "wheel_accel_max": accel}
    return {k: v for k, v in given.items() if v is not None}


def tune(
    scenario: str = typer.Argument(
        ..., metavar="SCENARIO", help="A scenario: a name (see agvfmu scenarios) or a .toml file."
    ),
    budget: int = typer.Option(
        640, "--budget", help="Candidate gain sets to evaluate (each over the family)."
    ),
    scheduler: str | None = typer.Option(
        None, "--scheduler", help="Dask scheduler tcp://HOST:PORT [default: a local cluster]."
    ),
    out: Path = typer.Option(
        Path("results"), "--out", help="Folder for the tuned scenario, report and plot."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the family and of the search."),
    family_size: int = typer.Option(
        8, "--family-size", help="Runs per candidate (scenario + perturbed starts)."
    ),
    also: list[str] | None = typer.Option(
        None,
        "--also",
        help="Another scenario (name or .toml) whose reference and start join the family, with this "
        "scenario's vehicle responses and limits; repeatable.",
    ),
    position_spread: float = typer.Option(
        0.1, "--position-spread", help="Largest offset of the perturbed starts in x and y, m."
    ),
    heading_spread: float = typer.Option(
        0.2, "--heading-spread", help="Largest offset of the perturbed starts' heading, rad."
    ),
    convergence_weight: float = typer.Option(
        0.0,
        "--convergence-weight",
        help="Cost weight of the position error's integral after 10 s, 1/(m s) [default: none].",
    ),
    wheel_limit: float | None = typer.Option(
        None, "--wheel-limit", help="Tracker wheel-speed limit in rad/s [default: the scenario's, else 20]."
    ),
    dead_time: float | None = typer.Option(
        None, "--dead-time", help="Plant dead time in s [default: the scenario's]."
    ),
    wheel_lag: float | None = typer.Option(
        None, "--wheel-lag", help="Plant wheel lag in s [default: the scenario's]."
    ),
    wheel_accel_max: float | None = typer.Option(
        None, "--wheel-accel-max", help="Plant wheel acceleration limit in rad/s^2 [default: the scenario's]."
    ),
    workers: int | None = typer.Option(
        None, "--workers", help="Workers of the local cluster [default: one per core]."
    ),
    serial: bool = typer.Option(False, "--serial", help="No Dask: run the batches in this process."),
    vehicle: str | None = typer.Option(
        None,
        "--vehicle",
        help="A vehicle file (agvfmu identify) or a shipped vehicle's name (skid-steer-s8): tune for "
        "its response.",
    ),
    predict: bool | None = typer.Option(
        None,
        "--predict/--no-predict",
        help="Tune with the tracker's delay prediction [default: on with --vehicle, else the scenario's].",
    ),
    force: bool = typer.Option(
        False, "--force", help=f"Run even more than {MAX_RUN_STEPS:.0e} simulated steps (runs x steps)."
    ),
) -> None:
    """Tune k1..k4 for a scenario family; write SCENARIO-tuned.toml, SCENARIO-tuning.md and .png."""
    from ..sim.scenarios import load_scenario, vehicle_path
    from ..tools.tuning import TuningOptions, summary, tuning_legs, write_outputs
    from ..tools.tuning import tune as run_tuning

    try:
        output_dir(out, "--out")
        if not serial:
            require("distributed", "tuning on a Dask cluster (--serial runs in this process without it)")
        spec = _scenario_argument(load_scenario, scenario, "SCENARIO")
        if vehicle is not None:
            from ..sim.vehiclefile import load_vehicle

            spec = spec.with_vehicle(load_vehicle(vehicle_path(vehicle)), vehicle)
            predict = True if predict is None else predict
            measured = spec.response
            assert measured is not None
            # the batch simulator keeps poses and held commands on its grid, and one sub-step per
            # step is enough for the channels (exact for a lag or a limit alone)
            gridded = dataclasses.replace(
                measured.on_grid(spec.step), internal_step=max(measured.internal_step, spec.step)
            )
            if gridded != measured:
                spec = dataclasses.replace(spec, response=gridded)
                console.print(
                    f"note: tuning on the {spec.step:g} s grid: pose delay {measured.pose_delay:.4g} -> "
                    f"{gridded.pose_delay:.4g} s, dead times {measured.speed_dead_time:.4g} / "
                    f"{measured.yaw_dead_time:.4g} -> {gridded.speed_dead_time:.4g} / "
                    f"{gridded.yaw_dead_time:.4g} s (speed / yaw)",
                    highlight=False,
                )
        overrides = _plant_overrides(dead_time, wheel_lag, wheel_accel_max)
        if overrides:
            spec = spec.replace(plant=overrides)
        legs = tuning_legs(spec, [_scenario_argument(load_scenario, name, "--also") for name in also or ()])[
            1:
        ]
        try:
            options = TuningOptions(
                budget=budget,
                seed=seed,
                family_size=family_size,
                position_spread=position_spread,
                heading_spread=heading_spread,
                convergence_weight=convergence_weight,
                wheel_limit=wheel_limit,
                predict=predict,
            )
        except ValueError as error:  # name the flag, not the field
            raise ValueError(
                re.sub(r"TuningOptions\.(\w+)", lambda m: "--" + m[1].replace("_", "-"), str(error))
            ) from None
        if workers is not None and workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        if scheduler is not None and not scheduler.startswith(("tcp://", "tls://", "inproc://", "ucx://")):
            raise ValueError(f"--scheduler must be an address such as tcp://HOST:PORT, got {scheduler!r}")
        generations = max(1, math.ceil(options.budget / options.population))
        total = generations * options.population
        if total != options.budget:
            console.print(
                f"--budget {options.budget} is rounded up to {total} evaluations: "
                f"{generations} generation(s) of {options.population} candidates"
            )
        runs, run_steps = _tuning_size(spec, legs, options, total)
        console.print(
            f"tuning {spec.name}: {total:,} candidates x {runs // total:,} runs each = {runs:,} runs, "
            f"{run_steps:.3g} simulated steps"
        )
        if run_steps > MAX_RUN_STEPS and not force:
            raise AgvfmuError(
                f"--budget {budget} x --family-size {family_size} is {runs:,} runs of {run_steps:.3g} "
                f"steps in all, more than {MAX_RUN_STEPS:.0e} (about {run_steps / 5e5 / 3600:.2g} h on "
                "one core here): pass --force to run it anyway"
            )
        with _progress(f"tuning {spec.name}: evaluations", total) as advance:
            if serial:
                result = run_tuning(spec, options, None, advance, legs)
            else:
                with _dask_client(scheduler, workers) as client:
                    result = run_tuning(spec, options, client, advance, legs)
        figure = installed("matplotlib")
        paths = write_outputs(result, out, figure=figure)
    except (AgvfmuError, ValueError) as error:
        raise fail(str(error)) from None
    except DaskUnreachable as error:
        raise fail(str(error)) from None
    except OSError as error:
        raise fail(f"--out {out}: cannot write the results ({error.strerror or error})") from None
    console.print(summary(result))
    for path in paths.values():
        console.print(f"wrote {path}")
    if not figure:
        console.print(f"note: no figure: {MissingExtra('drawing it', 'matplotlib')}")


def _scenario_argument(load: Any, name: str, flag: str) -> Any:
    """A scenario the command takes, its errors naming the argument (an FMU is not one)."""
    try:
        return load(name)
    except AgvfmuError as error:
        said = str(error)
        raise AgvfmuError(said if name in said else f"{flag} {name}: {said}") from None


def _tuning_size(spec: Any, legs: Any, options: Any, candidates: int) -> tuple[int, float]:
    """Runs a tuning makes and the steps they simulate in all (an estimate before any work)."""
    from ..tools.tuning.search import family_members

    runs = steps = 0.0
    for leg in (spec, *legs):
        per_candidate = options.family_size * len(family_members(leg))
        runs += candidates * per_candidate
        steps += candidates * per_candidate * options.stop_for(leg) / options.step_for(leg)
    return int(runs), steps


@contextmanager
def _progress(description: str, total: int):  # type: ignore[no-untyped-def]
    """Evaluations done: a bar on a terminal, else a line at each tenth (and at most every 15 s)."""
    if not console.is_terminal:
        stage(f"{description}: {total:,}")
        done = [0, 0]

        def report(count: int) -> None:
            done[0] += int(count)
            tenth = 10 * done[0] // total
            if tenth > done[1] and done[0] < total:
                done[1] = tenth
                console.print(f"{description}: {done[0]:,} of {total:,} ({100 * done[0] // total} %)")

        yield report
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=False) as bar:
        task = bar.add_task(description, total=total)
        yield lambda count: bar.advance(task, count)
