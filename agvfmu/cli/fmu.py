"""Commands over the FMUs and the simulation: build, simulate, paper, scenarios."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from ..errors import AgvfmuError
from ..paths import default_build_dir
from .common import console, fail, seconds

PAPER_SCENARIOS = ("paper-linear", "paper-circle")
EXTRA_SCENARIOS = ("straight-line", "warehouse-route")


def build(
    out: Path = typer.Option(None, "--out", help="Folder for the .fmu files [default: build/]."),
    native: bool = typer.Option(
        False, "--native", help="Also build AGVTrackerNative (C, FMI 2.0 and 3.0) and its SSP package."
    ),
) -> None:
    """Build AGVTracker.fmu, AGVPlant.fmu, AGVReference.fmu and the SSP package of the loop."""
    try:
        _build_all(out or default_build_dir(), native)
    except AgvfmuError as error:
        raise fail(str(error)) from None


def _build_all(folder: Path, native: bool = False) -> None:
    from ..fmi.build import build_fmus
    from ..sim.ssp import SYSTEM_NAME, pack_ssp

    for name, path in build_fmus(folder).items():
        console.print(f"built {name}: {path}")
    console.print(f"built {SYSTEM_NAME}: {pack_ssp(folder, folder / f'{SYSTEM_NAME}.ssp')}")
    if native:
        from ..fmi.native.build import build_native

        for version, path in build_native(folder).items():
            console.print(f"built AGVTrackerNative (FMI {version}): {path}")
        ssp = pack_ssp(
            folder, folder / f"{SYSTEM_NAME}Native.ssp", tracker=path.parent / "AGVTrackerNative.fmu"
        )
        console.print(f"built {SYSTEM_NAME}Native: {ssp}")


def _ensure_fmus(fmu_dir: Path | None) -> Path:
    from ..sim.cosim import FMU_NAMES

    folder = fmu_dir or default_build_dir()
    missing = [n for n in FMU_NAMES if not (folder / f"{n}.fmu").is_file()]
    if missing and fmu_dir is None:
        console.print(f"building the FMUs into {folder} (missing: {', '.join(missing)})")
        _build_all(folder)
    elif missing:
        raise AgvfmuError(f"{folder} lacks {', '.join(m + '.fmu' for m in missing)}")
    return folder


def _run_scenario(
    name: str,
    out: Path,
    fmu_dir: Path | None,
    step: float | None,
    stop: float | None,
    in_process: bool,
    plot: bool,
    ssp: Path | None = None,
    tracker: Path | None = None,
):  # type: ignore[no-untyped-def]
    from ..sim.scenarios import load_scenario
    from ..sim.simulation import simulate

    if ssp is not None:
        import tempfile

        from ..sim.cosim import cosimulate
        from ..sim.ssp import read_ssp_scenario

        with tempfile.TemporaryDirectory(prefix="agvfmu_ssp_") as unzipped:
            scenario, fmus = read_ssp_scenario(ssp, name, Path(unzipped))
            if tracker is not None:
                fmus["AGVTracker"] = tracker
            result = cosimulate(scenario, step=step, stop_time=stop, fmus=fmus)
    elif in_process:
        scenario = load_scenario(name)
        result = simulate(scenario, step=step, stop_time=stop)
    else:
        from ..sim.cosim import cosimulate

        scenario = load_scenario(name)
        fmus = {"AGVTracker": tracker} if tracker is not None else None
        result = cosimulate(scenario, _ensure_fmus(fmu_dir), step=step, stop_time=stop, fmus=fmus)
    csv_path = result.to_csv(out / f"{scenario.name}.csv")
    console.print(f"wrote {csv_path}")
    if plot:
        from ..tools.plotting import plot_result

        console.print(f"wrote {plot_result(result, out / f'{scenario.name}.png', scenario.title)}")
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
) -> None:
    """Co-simulate one scenario through the FMUs; write its CSV and figure."""
    try:
        spec, result = _run_scenario(scenario, out, fmu_dir, step, stop, in_process, plot, ssp, tracker)
    except (AgvfmuError, ValueError) as error:
        raise fail(str(error)) from None
    _print_table([(spec, result.metrics())])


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
    for scenario, m in rows:
        table.add_row(
            scenario.name, scenario.paper_claim or "-",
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
    for scenario, m in rows:
        lines.append(
            f"| {scenario.name} | {scenario.paper_claim or '-'} | {seconds(m.settling_x)} "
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
    folder = fmu_dir or default_build_dir()
    try:
        _build_all(folder)
        names = PAPER_SCENARIOS + (EXTRA_SCENARIOS if extras else ())
        rows = []
        for name in names:
            scenario, result = _run_scenario(name, out, folder, None, None, False, True)
            rows.append((scenario, result.metrics()))
    except (AgvfmuError, ValueError) as error:
        raise fail(str(error)) from None
    _print_table(rows)
    console.print(f"wrote {_write_summary(rows, out / 'summary.md')}")


def list_scenarios_command() -> None:
    """List the scenarios in models/."""
    from ..sim.scenarios import list_scenarios, load_scenario

    for name in list_scenarios():
        console.print(f"{name}: {load_scenario(name).title}")
