"""``agvfmu bench`` and ``agvfmu tune``: benchmark figures, and gain tuning on Dask."""

from __future__ import annotations

import json
import logging
import math
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ..errors import AgvfmuError
from .common import console, fail

_UNITS = {
    "law_scalar_us": "us",
    "law_batch_meval_s_1e4": "M eval/s",
    "law_batch_meval_s_1e6": "M eval/s",
    "cosim_step_us": "us",
    "cosim_floor_step_us": "us",
    "cosim_ratio": "",
    "core_step_us": "us",
    "cosim_adapter_us": "us",
    "batch_sim_s": "s",
    "native_chost_step_us": "us",
    "pythonfmu_chost_step_us": "us",
    "native_chost_speedup": "x",
    "native_fmpy_step_us": "us",
    "pythonfmu_fmpy_step_us": "us",
}


def bench(
    json_path: Path | None = typer.Option(None, "--json", help="Also write the figures to this JSON file."),
    quick: bool = typer.Option(
        False,
        "--quick",
        help="Fewer repeats, co-simulations over 2 s instead of 20 s, the batch with 1,000 runs "
        "instead of 10,000 (the figures are then rougher; sizes are in the JSON).",
    ),
) -> None:
    """Measure the law, the co-simulation and the batch simulator; print (and write) the figures."""
    from ..tools.bench import TARGETS, run_benchmarks

    try:
        figures = run_benchmarks(quick=quick, progress=lambda m: console.print(f"measuring: {m}"))
    except (AgvfmuError, ValueError, OSError) as error:
        raise fail(str(error)) from None
    table = Table(title="agvfmu bench (medians over repeats)" + (" --quick" if quick else ""))
    for column in ("figure", "value", "target", "status"):
        table.add_column(column)
    for key, unit in _UNITS.items():
        value = figures[key]
        target = TARGETS.get(key)
        status = ""
        if target is not None:
            comparison, bound = target
            ok = value <= bound if comparison == "<=" else value >= bound
            status = "met" if ok else f"missed by {abs(value / bound - 1.0) * 100.0:.0f} %"
        shown = f"{value:.3f} {unit}".strip()
        table.add_row(key, shown, f"{target[0]} {target[1]:g}" if target else "", status)
    console.print(table)
    m = figures["machine"]
    console.print(
        f"machine: {m['platform']}, {m['cpu_count']} CPUs, Python {m['python']}, numpy {m['numpy']}"
    )
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")
        console.print(f"wrote {json_path}")


@contextmanager
def _dask_client(scheduler: str | None, workers: int | None):  # type: ignore[no-untyped-def]
    from distributed import Client, LocalCluster

    if scheduler is not None:
        client = Client(scheduler, timeout="5s")
        try:
            yield client
        finally:
            client.close()
        return
    cluster = LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=logging.ERROR,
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
    scenario: str = typer.Argument(..., help="Scenario name in models/ or a .toml file."),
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
) -> None:
    """Tune k1..k4 for a scenario family; write SCENARIO-tuned.toml, SCENARIO-tuning.md and .png."""
    from ..sim.scenarios import load_scenario
    from ..tools.tuning import TuningOptions, write_outputs
    from ..tools.tuning import tune as run_tuning

    try:
        spec = load_scenario(scenario)
        overrides = _plant_overrides(dead_time, wheel_lag, wheel_accel_max)
        if overrides:
            spec = spec.replace(plant=overrides)
        options = TuningOptions(budget=budget, seed=seed, family_size=family_size, wheel_limit=wheel_limit)
        if workers is not None and workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        if scheduler is not None and not scheduler.startswith(("tcp://", "tls://", "inproc://", "ucx://")):
            raise ValueError(f"--scheduler must be an address such as tcp://HOST:PORT, got {scheduler!r}")
        generations = max(1, math.ceil(options.budget / options.population))
        total = generations * options.population
        columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
        with Progress(*columns, console=console, transient=False) as bar:
            task = bar.add_task(f"tuning {spec.name}: evaluations", total=total)
            advance = lambda count: bar.advance(task, count)  # noqa: E731
            if serial:
                result = run_tuning(spec, options, None, advance)
            else:
                with _dask_client(scheduler, workers) as client:
                    result = run_tuning(spec, options, client, advance)
        paths = write_outputs(result, out)
    except (AgvfmuError, ValueError) as error:
        raise fail(str(error)) from None
    except (OSError, TimeoutError) as error:
        raise fail(f"cannot reach the Dask scheduler {scheduler}: {error}") from None
    t, b = result.tuned, result.baseline
    console.print(
        f"tuned k1..k4 = {', '.join(f'{g:.4g}' for g in t.gains)}: cost {t.cost:.4f} against "
        f"{b.cost:.4f} with the scenario's gains ({100.0 * result.improvement:.1f} % lower); "
        f"peak wheel {t.peak_wheel:.2f} rad/s (limit {result.wheel_limit:g}), "
        f"{t.diverged} of {len(t.run_costs)} runs diverged (scenario's gains: {b.diverged})"
    )
    for path in paths.values():
        console.print(f"wrote {path}")
