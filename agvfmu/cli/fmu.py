"""Commands over the FMUs and the simulation: build, simulate, paper, scenarios."""

from __future__ import annotations

import math
import tempfile
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer
from rich.table import Table

from ..errors import AgvfmuError
from ..paths import default_build_dir
from ..sim.simulation import DIVERGENCE_BOUND
from .common import console, fail, fmu_file, output_dir, output_file, progress_bar, seconds

PAPER_SCENARIOS = ("paper-linear", "paper-circle")
EXTRA_SCENARIOS = ("straight-line", "warehouse-route")


MAX_STEPS = 1_000_000
"""More communication steps than this in one run ask for --force (time and disk, not memory)."""
KEEP_ROWS = 200_000
"""Rows kept in memory for the figure; the CSV and the metrics have every row."""
_RUN_ERRORS = (AgvfmuError, ValueError, OSError, zipfile.BadZipFile)


def build(
    out: Path = typer.Option(None, "--out", help="Folder for the .fmu files [default: build/]."),
    native: bool = typer.Option(
        False, "--native", help="Also build AGVTrackerNative (C, FMI 2.0 and 3.0) and its SSP package."
    ),
) -> None:
    """Build AGVTracker.fmu, AGVPlant.fmu, AGVReference.fmu and the SSP package of the loop."""
    try:
        folder = output_dir(out or default_build_dir(), "--out")
        with progress_bar("building the FMUs") as advance:
            _build_all(folder, native, advance)
    except _RUN_ERRORS as error:
        raise fail(str(error)) from None


def _build_all(folder: Path, native: bool = False, advance: Callable[[float], None] | None = None) -> None:
    from ..fmi.build import FMU_SCRIPTS, build_fmu
    from ..sim.ssp import SYSTEM_NAME, pack_ssp

    parts = len(FMU_SCRIPTS) + 1 + (2 if native else 0)
    for done, name in enumerate(FMU_SCRIPTS, start=1):
        console.print(f"built {name}: {build_fmu(name, folder, progress=console.print)}")
        if advance is not None:
            advance(done / parts)
    console.print(f"built {SYSTEM_NAME}: {pack_ssp(folder, folder / f'{SYSTEM_NAME}.ssp')}")
    if native:
        from ..fmi.native.build import build_native

        for (model, version), path in build_native(folder, progress=console.print).items():
            console.print(f"built {model} (FMI {version}): {path}")
        if advance is not None:
            advance((parts - 1) / parts)
        ssp = pack_ssp(folder, folder / f"{SYSTEM_NAME}Native.ssp", replace=_native_fmus(folder))
        console.print(f"built {SYSTEM_NAME}Native (all three native, FMI 2.0): {ssp}")
    if advance is not None:
        advance(1.0)


def _native_fmus(folder: Path, version: str = "2.0") -> dict[str, Path]:
    """The native FMUs in ``folder`` by the model identifier whose place they take."""
    from ..fmi.native.build import NATIVE_MODELS, fmu_file

    return {model: folder / fmu_file(native, version) for model, native in NATIVE_MODELS.items()}


def _ensure_fmus(fmu_dir: Path | None, native: bool = False) -> dict[str, Path]:
    """The loop's FMUs by model identifier (built into build/ when missing and no --fmu-dir given)."""
    from ..sim.cosim import FMU_NAMES

    folder = fmu_dir or default_build_dir()

    def wanted() -> dict[str, Path]:
        return _native_fmus(folder) if native else {name: folder / f"{name}.fmu" for name in FMU_NAMES}

    missing = [path.name for path in wanted().values() if not path.is_file()]
    if missing and fmu_dir is None:
        console.print(f"building the FMUs into {folder} (missing: {', '.join(missing)})")
        output_dir(folder, "the build folder")
        _build_all(folder, native)
    elif missing:
        raise AgvfmuError(f"--fmu-dir {folder} lacks {', '.join(missing)}")
    return {model: fmu_file(path, "--fmu-dir") for model, path in wanted().items()}


@dataclass(frozen=True)
class RunRequest:
    """What ``simulate`` (and ``paper``, per scenario) was asked for, checked."""

    name: str
    out: Path
    fmu_dir: Path | None = None
    step: float | None = None
    stop: float | None = None
    in_process: bool = False
    plot: bool = True
    ssp: Path | None = None
    tracker: Path | None = None
    force: bool = False
    native: bool = False
    vehicle: Path | None = None
    predict: bool | None = None


def _positive(value: float | None, flag: str) -> None:
    if value is not None and not (math.isfinite(value) and value > 0.0):
        raise AgvfmuError(f"{flag} must be a positive number of seconds, got {value!r}")


def _run_scenario(request: RunRequest):  # type: ignore[no-untyped-def]
    from ..sim.cosim import cosimulate
    from ..sim.scenarios import load_scenario
    from ..sim.simulation import Recorder, simulate, step_count
    from ..sim.ssp import read_ssp_scenario

    _positive(request.step, "--step")
    _positive(request.stop, "--stop")
    if request.tracker is not None:
        fmu_file(request.tracker, "--tracker")
    with tempfile.TemporaryDirectory(prefix="agvfmu_ssp_") as unzipped:
        if request.ssp is not None:
            scenario, fmus = read_ssp_scenario(fmu_file(request.ssp, "--ssp"), request.name, Path(unzipped))
        else:
            scenario, fmus = load_scenario(request.name), {}
        predict = request.predict
        if request.vehicle is not None:
            from ..sim.vehiclefile import load_vehicle

            scenario = scenario.with_vehicle(load_vehicle(request.vehicle), str(request.vehicle))
            predict = True if predict is None else predict
        h = scenario.step if request.step is None else request.step
        n = step_count(scenario.stop_time if request.stop is None else request.stop, h)
        if n > MAX_STEPS and not request.force:
            raise AgvfmuError(
                f"--step {h!r} s over {h * n:g} s is {n:,} steps, more than {MAX_STEPS:,}: "
                "pass --force to run it anyway (the CSV will be large)"
            )
        if request.ssp is None and not request.in_process:
            fmus = _ensure_fmus(request.fmu_dir, request.native)
        if request.tracker is not None:
            fmus["AGVTracker"] = request.tracker
        csv_path = request.out / f"{scenario.slug}.csv"
        with progress_bar(f"simulating {scenario.name}") as advance:

            def recorder(total: int) -> Recorder:
                return Recorder(scenario.name, total, csv_path, keep=KEEP_ROWS, progress=advance)

            if request.in_process:
                result = simulate(scenario, step=h, stop_time=h * n, recorder=recorder, predict=predict)
            else:
                result = cosimulate(
                    scenario, step=h, stop_time=h * n, fmus=fmus, recorder=recorder, predict=predict
                )
    for note in result.notes:
        console.print(f"note: {note}")
    console.print(f"wrote {csv_path}")
    if request.plot:
        from ..tools.plotting import plot_result

        console.print(f"wrote {plot_result(result, request.out / f'{scenario.slug}.png', scenario=scenario)}")
    return scenario, result


def simulate(
    scenario: str = typer.Argument(..., help="Scenario name in models/ (e.g. paper-circle) or a .toml file."),
    step: float | None = typer.Option(
        None, "--step", help="Communication step h in s [default: the scenario's]."
    ),
    stop: float | None = typer.Option(None, "--stop", help="Stop time in s [default: the scenario's]."),
    out: Path = typer.Option(Path("results"), "--out", help="Folder for SCENARIO.csv and SCENARIO.png."),
    fmu_dir: Path | None = typer.Option(
        None, "--fmu-dir", help="Folder of the three FMUs [default: build/, built if missing]."
    ),
    in_process: bool = typer.Option(False, "--in-process", help="Run the loop in-process, without the FMUs."),
    ssp: Path | None = typer.Option(
        None, "--ssp", help="Run the FMUs and the parameter set SCENARIO of this SSP package."
    ),
    tracker: Path | None = typer.Option(
        None, "--tracker", help="Another tracker FMU in AGVTracker's place (e.g. build/AGVTrackerNative.fmu)."
    ),
    plot: bool = typer.Option(True, "--plot/--no-plot", help="Write the PNG figure."),
    force: bool = typer.Option(False, "--force", help=f"Run even more than {MAX_STEPS:,} steps."),
    native: bool = typer.Option(
        False, "--native", help="Run the all-native loop (AGV*Native.fmu, C, no Python in the FMUs)."
    ),
    vehicle: Path | None = typer.Option(
        None, "--vehicle", help="A vehicle file (agvfmu identify): its response drives the plant."
    ),
    predict: bool | None = typer.Option(
        None,
        "--predict/--no-predict",
        help="The tracker's delay prediction [default: on with --vehicle, else the scenario's].",
    ),
) -> None:
    """Co-simulate one scenario through the FMUs; write its CSV and figure.

    With --vehicle the in-process loop drives the vehicle's response; the FMU loop's AGVPlant
    runs its nearest wheel model (and says so). Exits with status 1 when the run diverges
    (after writing what it ran).
    """
    request = RunRequest(
        scenario, out, fmu_dir=fmu_dir, step=step, stop=stop, in_process=in_process, plot=plot,
        ssp=ssp, tracker=tracker, force=force, native=native, vehicle=vehicle, predict=predict,
    )  # fmt: skip
    try:
        output_dir(out, "--out")
        spec, result = _run_scenario(request)
    except _RUN_ERRORS as error:
        raise fail(str(error)) from None
    _print_table([(spec, result)])
    if result.diverged_at is not None:
        raise fail(_diverged(spec.name, result.diverged_at))


def _diverged(name: str, t: float) -> str:
    return (
        f"{name} diverged at t = {t:.3f} s (a non-finite value or a position error beyond "
        f"{DIVERGENCE_BOUND:g} m); the CSV and figure show the run up to there"
    )


def _labelled(name: str, result: Any) -> str:
    return name if result.diverged_at is None else f"{name} (diverged at {result.diverged_at:.3f} s)"


def _print_table(rows) -> Table:  # type: ignore[no-untyped-def]
    table = Table(title="Measured settling times (|x_e|, |y_e| < 0.02 m, |θ_e| < 0.02 rad from then on)")
    for column in (
        "scenario",
        "paper's claim",
        "settling x_e / y_e / θ_e",
        "all",
        "peak v / ω / wheel",
        "final max |error|",
    ):
        table.add_column(column, overflow="fold")
    for scenario, result in rows:
        m = result.metrics()
        table.add_row(
            _labelled(scenario.name, result),
            scenario.paper_claim or "-",
            f"{seconds(m.settling_x)} / {seconds(m.settling_y)} / {seconds(m.settling_theta)}",
            seconds(m.settling),
            f"{m.peak_v:.2f} m/s / {m.peak_omega:.2f} rad/s / {m.peak_wheel:.1f} rad/s",
            f"{max(abs(m.final_x_e), abs(m.final_y_e), abs(m.final_theta_e)):.1e}",
        )  # fmt: skip
    console.print(table)
    return table


def _write_summary(rows, path: Path) -> Path:  # type: ignore[no-untyped-def]
    lines = [
        "| scenario | paper's claim | settling x_e | settling y_e | settling theta_e | settling all "
        "| peak v (m/s) | peak omega (rad/s) | peak wheel (rad/s) | final x_e | final y_e | final theta_e |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for scenario, result in rows:
        m = result.metrics()
        name = scenario.name + (
            "" if result.diverged_at is None else f" (diverged at {result.diverged_at:.3f} s)"
        )
        lines.append(
            f"| {name} | {scenario.paper_claim or '-'} | {seconds(m.settling_x)} "
            f"| {seconds(m.settling_y)} | {seconds(m.settling_theta)} | {seconds(m.settling)} "
            f"| {m.peak_v:.3f} | {m.peak_omega:.3f} | {m.peak_wheel:.2f} "
            f"| {m.final_x_e:.2e} | {m.final_y_e:.2e} | {m.final_theta_e:.2e} |"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def paper(
    out: Path = typer.Option(Path("results"), "--out", help="Folder for the CSV files, figures and summary."),
    fmu_dir: Path = typer.Option(None, "--fmu-dir", help="Where to build the FMUs [default: build/]."),
    extras: bool = typer.Option(
        True, "--extras/--no-extras", help="Also run straight-line and warehouse-route."
    ),
) -> None:
    """The main job: build the FMUs, co-simulate the paper's experiments, print the table."""
    try:
        output_dir(out, "--out")
        output_file(out / "summary.md", "--out")
        folder = output_dir(fmu_dir or default_build_dir(), "--fmu-dir")
        with progress_bar("building the FMUs") as advance:
            _build_all(folder, advance=advance)
        names = PAPER_SCENARIOS + (EXTRA_SCENARIOS if extras else ())
        rows = [_run_scenario(RunRequest(name, out, folder)) for name in names]
    except _RUN_ERRORS as error:
        raise fail(str(error)) from None
    _print_table(rows)
    console.print(f"wrote {_write_summary(rows, out / 'summary.md')}")
    diverged = [(s.name, r.diverged_at) for s, r in rows if r.diverged_at is not None]
    if diverged:
        raise fail("; ".join(_diverged(name, t) for name, t in diverged))


def list_scenarios_command() -> None:
    """List the scenarios in models/."""
    from ..paths import models_dir
    from ..sim.scenarios import list_scenarios, load_scenario

    names = list_scenarios()
    if not names:
        raise fail(f"no scenarios in {models_dir()} (set AGVFMU_MODELS to a folder of *.toml files)")
    try:
        for name in names:
            console.print(f"{name}: {load_scenario(name).title}")
    except AgvfmuError as error:
        raise fail(str(error)) from None
