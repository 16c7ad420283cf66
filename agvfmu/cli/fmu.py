"""Commands over the FMUs and the simulation: build, simulate, paper, scenarios.

``simulate`` takes what fmpy's does: a scenario (a name or a ``.toml``), an FMU (run alone, as
``fmpy simulate`` runs it) or an SSP package (the closed loop it packs, with its own parameter
set), ``--start-values NAME VALUE ...`` and ``--output-file FILE.csv``.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import typer

from ..errors import AgvfmuError
from ..paths import default_build_dir
from .common import (
    FMU,
    SSP,
    MissingExtra,
    archive_kind,
    console,
    fail,
    fmu_file,
    installed,
    output_dir,
    output_file,
    progress_bar,
    require,
    seconds,
    signals,
    ssp_file,
    stage,
    usage,
)

PAPER_SCENARIOS = ("paper-linear", "paper-circle")
EXTRA_SCENARIOS = ("straight-line", "warehouse-route")
LIMITED_RUN = ("paper-circle", 20.0)
"""``paper``'s run with a wheel-speed limit (rad/s): the circle asks 48.9 rad/s of the wheels,
so the figure shows the limit acting, what the law asked for and what the plant got apart."""

MAX_STEPS = 1_000_000
"""More communication steps than this in one run ask for --force (time and disk, not memory)."""
KEEP_ROWS = 200_000
"""Rows kept in memory for the figure; the CSV and the metrics have every row."""
_RUN_ERRORS = (AgvfmuError, ValueError, OSError, zipfile.BadZipFile)
_ZIG = "ziglang"


def build(
    out: Path = typer.Option(None, "--out", help="Folder for the .fmu files [default: build/]."),
    native: bool = typer.Option(
        False, "--native", help="Also build AGVTrackerNative (C, FMI 2.0 and 3.0) and its SSP package."
    ),
) -> None:
    """Build AGVTracker.fmu, AGVPlant.fmu, AGVReference.fmu and the SSP package of the loop."""
    try:
        folder = output_dir(out or default_build_dir(), "--out")
        require(_ZIG, "building the FMUs (zig's C compiler builds their status guard)")
        _build_all(folder, native)
    except _RUN_ERRORS as error:
        raise fail(str(error)) from None


def _build_all(folder: Path, native: bool = False) -> None:
    """Build the FMUs into ``folder``, a line before each (a cold build takes minutes).

    However it ends (an error, SIGINT, SIGTERM), no half-written FMU or SSP package is left: an
    archive in ``folder`` that is not a whole zip file is removed.
    """
    try:
        _build_each(folder, native)
    except BaseException:
        for path in [*folder.glob("*.fmu"), *folder.glob("*.ssp")]:
            if not zipfile.is_zipfile(path):
                path.unlink(missing_ok=True)
        raise


def _build_each(folder: Path, native: bool) -> None:
    from ..fmi.build import FMU_SCRIPTS, build_fmu
    from ..sim.ssp import SYSTEM_NAME, pack_ssp

    for name in FMU_SCRIPTS:
        stage(f"building {name} (pythonfmu, with its status guard cross-compiled by zig)")
        console.print(f"built {name}: {build_fmu(name, folder, progress=console.print)}")
    console.print(f"built {SYSTEM_NAME}: {pack_ssp(folder, folder / f'{SYSTEM_NAME}.ssp')}")
    if native:
        from ..fmi.native.build import build_native

        stage("building the native FMUs (C, FMI 2.0 and 3.0, every platform)")
        for (model, version), path in build_native(folder, progress=console.print).items():
            console.print(f"built {model} (FMI {version}): {path}")
        ssp = pack_ssp(folder, folder / f"{SYSTEM_NAME}Native.ssp", replace=_native_fmus(folder))
        console.print(f"built {SYSTEM_NAME}Native (all three native, FMI 2.0): {ssp}")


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
    if not native and not missing:
        from ..fmi.build import built_elsewhere
        from ..fmi.interface import INTERFACES

        for model, path in wanted().items():
            why = built_elsewhere(path, INTERFACES[model])
            if why is not None and fmu_dir is not None:
                raise AgvfmuError(
                    f"--fmu-dir {folder}: {path.name} was built by another agvfmu ({why}): rebuild it "
                    f"with agvfmu build --out {folder}"
                )
            if why is not None:
                console.print(f"{path.name} in {folder} was built by another agvfmu ({why}): rebuilding")
                missing.append(path.name)
    if missing and fmu_dir is None:
        if not installed(_ZIG):
            raise AgvfmuError(
                f"{folder} lacks {', '.join(missing)}, and building them needs zig's C compiler: "
                f"{MissingExtra('it', _ZIG).args[0].split(': ', 1)[1]}; or give --fmu-dir (FMUs built "
                "elsewhere), or run --in-process"
            )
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
    vehicle: str | None = None
    predict: bool | None = None
    start_values: dict[str, str] = field(default_factory=dict)
    output_file: Path | None = None
    wheel_limit: float | None = None
    """``paper``'s limited run: the tracker's and the plant's wheel_speed_max, rad/s (the run is
    named ``NAME-limit-L``)."""


def _positive(value: float | None, flag: str) -> None:
    if value is not None and not (math.isfinite(value) and value > 0.0):
        raise AgvfmuError(f"{flag} must be a positive number of seconds, got {value!r}")


def _steps(h: float, n: int) -> str:
    """A count of steps as a person reads it (``1e-300`` s steps are not a 300-digit number)."""
    return f"{n:,}" if n < 10**12 else f"about {float(n):.3g}"


def start_value_pairs(tokens: Sequence[str] | None) -> dict[str, str]:
    """``--start-values NAME VALUE ...`` (its tokens, in order) as a mapping; a name given twice refused."""
    tokens = list(tokens or ())
    if len(tokens) % 2:
        raise AgvfmuError(
            f"--start-values {' '.join(tokens)}: takes NAME VALUE pairs ({tokens[-1]} has no value)"
        )
    values: dict[str, str] = {}
    for name, value in zip(tokens[::2], tokens[1::2], strict=True):
        if name in values:
            raise AgvfmuError(f"--start-values {name}: given twice ({values[name]} and {value})")
        values[name] = value
    return values


def _typed(name: str, text: str, current: Any) -> Any:
    """``text`` as the type of the parameter it sets (given as the number or text it is)."""
    if isinstance(current, str):
        return text
    if isinstance(current, bool):
        if text.lower() not in ("true", "false", "1", "0"):
            raise AgvfmuError(f"--start-values {name} {text}: must be true or false")
        return text.lower() in ("true", "1")
    try:
        number = float(text)
    except ValueError:
        raise AgvfmuError(f"--start-values {name} {text}: not a number") from None
    if isinstance(current, int) and not number.is_integer():
        raise AgvfmuError(f"--start-values {name} {text}: must be a whole number")
    return int(number) if isinstance(current, int) else number


_COMPONENTS = {"reference": "AGVReference", "tracker": "AGVTracker", "plant": "AGVPlant"}


def apply_start_values(scenario: Any, values: dict[str, str]) -> Any:
    """The scenario with start values set by FMU variable name (``k1``, ``plant.x0``, ``AGVPlant.x0``).

    An unqualified name sets every FMU of the loop that has it (``wheel_radius``: the tracker
    and the plant); an unknown name is refused with the names there are.
    """
    from ..errors import ScenarioError

    changes: dict[str, dict[str, Any]] = {}
    sections = {section: dict(getattr(scenario, section)) for section in _COMPONENTS}
    for name, text in values.items():
        qualifier, dot, variable = name.rpartition(".")
        wanted = [s for s, m in _COMPONENTS.items() if not dot or qualifier in (s, m)]
        if dot and not wanted:
            raise AgvfmuError(
                f"--start-values {name}: no component {qualifier!r} in the loop "
                f"(components: {', '.join(f'{s} ({m})' for s, m in _COMPONENTS.items())})"
            )
        hits = [s for s in wanted if variable in sections[s]]
        if not hits:
            known = sorted({k for s in wanted for k in sections[s]})
            raise AgvfmuError(f"--start-values {name}: no such parameter (parameters: {', '.join(known)})")
        for section in hits:
            changes.setdefault(section, {})[variable] = _typed(name, text, sections[section][variable])
    try:
        return scenario.replace(**changes)
    except ScenarioError as error:
        raise AgvfmuError(f"--start-values: {error}") from None


def _check_combination(request: RunRequest, kind: str | None) -> None:
    """Flags that contradict each other are a usage error (status 2), said before any work."""
    chosen = [flag for flag, on in (("--in-process", request.in_process), ("--native", request.native),
              ("--ssp", request.ssp is not None)) if on]  # fmt: skip
    if len(chosen) > 1:
        raise usage(f"{' and '.join(chosen)}: choose one (each says which loop runs)")
    fmu_only = [flag for flag, on in (("--fmu-dir", request.fmu_dir), ("--tracker", request.tracker)) if on]
    if request.in_process and fmu_only:
        raise usage(f"--in-process and {fmu_only[0]}: the in-process loop runs no FMUs")
    if request.ssp is not None and request.fmu_dir is not None:
        raise usage("--ssp and --fmu-dir: the SSP package carries its own FMUs")
    if kind == SSP and (request.ssp is not None or request.native or fmu_only):
        flag = "--ssp" if request.ssp is not None else "--native" if request.native else fmu_only[0]
        raise usage(f"{request.name} is an SSP package, which carries its own FMUs: drop {flag}")
    if kind == FMU:
        loop = [flag for flag, on in (("--in-process", request.in_process), ("--native", request.native),
                ("--ssp", request.ssp), ("--fmu-dir", request.fmu_dir), ("--tracker", request.tracker),
                ("--vehicle", request.vehicle), ("--predict/--no-predict", request.predict is not None))
                if on]  # fmt: skip
        if loop:
            raise usage(
                f"{request.name} is an FMU, run alone (as fmpy runs it): {loop[0]} is an option of the "
                f"closed loop (a tracker FMU joins it as agvfmu simulate SCENARIO --tracker {request.name})"
            )


def _scenario_of(request: RunRequest, unzipped: Path, kind: str | None) -> tuple[Any, dict[str, Path]]:
    from ..sim.scenarios import load_scenario
    from ..sim.ssp import read_ssp_scenario

    if kind == SSP:
        package = Path(request.name)
        return read_ssp_scenario(package, _bound_parameter_set(package), unzipped)
    if request.ssp is not None:
        return read_ssp_scenario(ssp_file(request.ssp, "--ssp"), request.name, unzipped)
    return load_scenario(request.name), {}


def _bound_parameter_set(package: Path) -> str:
    """The parameter set an SSP package's system binds (as fmpy's SSP master would apply)."""
    import xml.etree.ElementTree as ET

    with zipfile.ZipFile(package) as archive:
        ssd = ET.fromstring(archive.read("SystemStructure.ssd"))
        sets = sorted(n[len("resources/") : -4] for n in archive.namelist() if n.endswith(".ssv"))
    bound: set[str] = set()
    for element in ssd.iter():
        if not element.tag.endswith("}ParameterBinding"):
            continue
        source = element.get("source", "")
        if source.endswith(".ssv"):  # a set bound by reference
            bound.add(Path(source).stem)
        for inline in element.iter():  # a set bound inline (each component its own part of it)
            if inline.tag.endswith("}ParameterSet") and inline.get("name"):
                bound.add(str(inline.get("name")))
    names = sorted(name for name in bound if name in sets)
    if len(names) == 1 or len(sets) == 1:
        return names[0] if len(names) == 1 else sets[0]
    raise AgvfmuError(
        f"{package}: binds {len(names)} parameter sets: name one with agvfmu simulate SET --ssp {package} "
        f"(it has: {', '.join(sets) or 'none'})"
    )


def _interruptible(recorder: Any) -> Any:
    """The recorder, its ``add`` checking for a signal between FMU calls (see ``signals.deferred``)."""
    add = recorder.add

    def checked(row: tuple[float, ...], saturated: bool) -> bool:
        signals.check()
        return add(row, saturated)

    recorder.add = checked
    return recorder


def _run_scenario(request: RunRequest):  # type: ignore[no-untyped-def]
    from ..sim.cosim import cosimulate, plant_parameters
    from ..sim.scenarios import vehicle_path
    from ..sim.simulation import Recorder, simulate, step_count

    _positive(request.step, "--step")
    _positive(request.stop, "--stop")
    if request.tracker is not None:
        fmu_file(request.tracker, "--tracker")
    kind = archive_kind(Path(request.name)) if Path(request.name).is_file() else None
    with tempfile.TemporaryDirectory(prefix="agvfmu_ssp_") as unzipped:
        scenario, fmus = _scenario_of(request, Path(unzipped), kind)
        if request.wheel_limit is not None:
            limit = {"wheel_speed_max": request.wheel_limit}
            scenario = dataclasses.replace(
                scenario.replace(tracker=limit, plant=limit),
                name=f"{scenario.name}-limit-{request.wheel_limit:g}",
                title=f"{scenario.title}, wheels limited to ±{request.wheel_limit:g} rad/s",
                paper_claim="",
            )
        scenario = apply_start_values(scenario, request.start_values)
        predict = request.predict
        if request.vehicle is not None:
            from ..sim.vehiclefile import load_vehicle

            scenario = scenario.with_vehicle(load_vehicle(vehicle_path(request.vehicle)), request.vehicle)
            predict = True if predict is None else predict
        in_process = request.in_process
        if not in_process:
            plant_parameters(scenario)  # a response the FMUs cannot run is refused before any work
        h = scenario.step if request.step is None else request.step
        n = step_count(scenario.stop_time if request.stop is None else request.stop, h)
        if n > MAX_STEPS and not request.force:
            raise AgvfmuError(
                f"--step {h:g} s over {h * n:g} s is {_steps(h, n)} steps, more than {MAX_STEPS:,}: "
                "pass --force to run it anyway (the CSV will be large)"
            )
        if request.ssp is None and kind != SSP and not in_process:
            fmus = _ensure_fmus(request.fmu_dir, request.native)
        if request.tracker is not None:
            fmus["AGVTracker"] = request.tracker
        csv_path = request.output_file or request.out / f"{scenario.slug}.csv"
        engine = "in-process" if in_process else "through the FMUs"
        with progress_bar(f"simulating {scenario.name} ({engine}, {n:,} steps)") as advance:

            def recorder(total: int) -> Recorder:
                made = Recorder(scenario.name, total, csv_path, keep=KEEP_ROWS, progress=advance)
                return made if in_process else _interruptible(made)

            if in_process:
                result = simulate(scenario, step=h, stop_time=h * n, recorder=recorder, predict=predict)
            else:
                with signals.deferred():
                    result = cosimulate(
                        scenario, step=h, stop_time=h * n, fmus=fmus, recorder=recorder, predict=predict
                    )
    for note in result.notes:
        console.print(f"note: {note}")
    console.print(f"wrote {csv_path}")
    if request.plot:
        _figure(result, csv_path.with_suffix(".png"), scenario)
    return scenario, result


def _figure(result: Any, png: Path, scenario: Any) -> None:
    if not installed("matplotlib"):
        console.print(f"note: no figure: {MissingExtra('drawing it', 'matplotlib')} (or --no-plot)")
        return
    from ..tools.plotting import plot_result

    console.print(f"wrote {plot_result(result, png, scenario=scenario)}")


def _simulate_fmu(
    path: Path, start_values: dict[str, str], step: float | None, stop: float | None, csv_path: Path
) -> None:
    """An FMU alone, as fmpy runs it (``fmpy simulate``): its outputs over time to a CSV."""
    from ..tools.inspect_fmu import simulate_alone

    _positive(step, "--step")
    _positive(stop, "--stop")
    stage(f"simulating {path} alone (fmpy, as 'fmpy simulate' runs it)")
    with signals.deferred():
        rows, columns = simulate_alone(path, start_values, step, stop, csv_path, signals.check)
    console.print(f"wrote {csv_path} ({rows:,} rows: {', '.join(columns)})")


def simulate(
    scenario: str = typer.Argument(
        ...,
        metavar="SCENARIO|FMU|SSP",
        help="A scenario (a name, see agvfmu scenarios, or a .toml file), an FMU (run alone, as fmpy "
        "runs it) or an SSP package (its loop and parameter set).",
    ),
    step: float | None = typer.Option(
        None, "--step", help="Communication step h in s [default: the scenario's]."
    ),
    stop: float | None = typer.Option(None, "--stop", help="Stop time in s [default: the scenario's]."),
    out: Path = typer.Option(
        Path("results"), "--out", help="Folder for NAME.csv and NAME.png [default: results]."
    ),
    output_file_path: Path | None = typer.Option(
        None, "--output-file", help="The CSV to write (the figure beside it) [default: OUT/NAME.csv]."
    ),
    start_values: list[str] | None = typer.Option(
        None,
        "--start-values",
        metavar="NAME VALUE ...",
        help="Start values of the FMUs' parameters by name (k1 2.0 x0 0.4; plant.x0 or AGVPlant.x0 for "
        "one FMU), as fmpy takes them.",
    ),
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
    plot: bool = typer.Option(True, "--plot/--no-plot", help="Write the PNG figure [default: --plot]."),
    force: bool = typer.Option(False, "--force", help=f"Run even more than {MAX_STEPS:,} steps."),
    native: bool = typer.Option(
        False, "--native", help="Run the all-native loop (AGV*Native.fmu, C, no Python in the FMUs)."
    ),
    vehicle: str | None = typer.Option(
        None,
        "--vehicle",
        help="A vehicle file (agvfmu identify) or a shipped vehicle's name (skid-steer-s8): its "
        "response drives the plant.",
    ),
    predict: bool | None = typer.Option(
        None,
        "--predict/--no-predict",
        help="The tracker's delay prediction [default: on with --vehicle, else the scenario's].",
    ),
) -> None:
    """Co-simulate one scenario through the FMUs; write its CSV and figure.

    With --vehicle the loop drives the vehicle's response: in-process always; through the FMUs
    only a response AGVPlant runs exactly (one dead time and one lag on both channels), any
    other is refused with what AGVPlant lacks. Exits with status 1 when the run diverges (after
    writing what it ran).
    """
    given = Path(scenario)
    kind = archive_kind(given) if given.is_file() else None
    request = RunRequest(
        scenario, out, fmu_dir=fmu_dir, step=step, stop=stop, in_process=in_process, plot=plot,
        ssp=ssp, tracker=tracker, force=force, native=native, vehicle=vehicle, predict=predict,
        output_file=output_file_path,
    )  # fmt: skip
    _check_combination(request, kind)
    try:
        values = start_value_pairs(start_values)
        request = dataclasses.replace(request, start_values=values)
        if output_file_path is not None:
            if output_file_path.suffix.lower() != ".csv":
                raise AgvfmuError(f"--output-file {output_file_path}: must be a .csv file")
            output_file(output_file_path, "--output-file")
        else:
            output_dir(out, "--out")
        if kind == FMU:
            from ..sim.scenarios import file_stem

            target = output_file_path or out / f"{file_stem(given.stem)}.csv"
            _simulate_fmu(given, values, step, stop, target)
            return
        if given.is_file() and given.suffix.lower() in (".fmu", ".ssp") and kind is None:
            raise AgvfmuError(f"{given}: not an {given.suffix[1:].upper()} (not a zip archive it could be)")
        spec, result = _run_scenario(request)
    except _RUN_ERRORS as error:
        raise fail(str(error)) from None
    _print_table([(spec, result)])
    if result.diverged_at is not None:
        raise fail(_diverged(spec.name, result.diverged_at))


def _diverged(name: str, t: float) -> str:
    from ..sim.simulation import DIVERGENCE_BOUND, DIVERGENCE_FACTOR

    return (
        f"{name} diverged at t = {t:.3f} s (a non-finite value, or a position error beyond "
        f"{DIVERGENCE_FACTOR:g} times the trajectory's size or {DIVERGENCE_BOUND:g} m); the CSV and "
        "figure show the run up to there"
    )


def _labelled(name: str, result: Any) -> str:
    return name if result.diverged_at is None else f"{name} (diverged at {result.diverged_at:.3f} s)"


def _limit_text(scenario: Any) -> str:
    limit = float(scenario.tracker["wheel_speed_max"])
    return f"{limit:g} rad/s" if limit > 0.0 else "none"


def _print_table(rows):  # type: ignore[no-untyped-def]
    from rich.table import Table

    table = Table(title="Measured settling times (|x_e|, |y_e| < 0.02 m, |θ_e| < 0.02 rad from then on)")
    for column in (
        "scenario",
        "paper's claim",
        "settling x_e / y_e / θ_e",
        "all",
        "wheel limit",
        "peak v / ω driven, wheel sent",
        "law asked v / ω",
        "final max |error|",
    ):
        table.add_column(column, overflow="fold")
    for scenario, result in rows:
        m = result.metrics()
        v, omega = result.driven()
        table.add_row(
            _labelled(scenario.name, result),
            scenario.paper_claim or "-",
            f"{seconds(m.settling_x)} / {seconds(m.settling_y)} / {seconds(m.settling_theta)}",
            seconds(m.settling),
            _limit_text(scenario),
            f"{v:.2f} m/s / {omega:.2f} rad/s / {m.peak_wheel:.1f} rad/s",
            f"{m.peak_v:.2f} m/s / {m.peak_omega:.2f} rad/s",
            f"{max(abs(m.final_x_e), abs(m.final_y_e), abs(m.final_theta_e)):.1e}",
        )  # fmt: skip
    console.print(table)
    return table


def _write_summary(rows, path: Path) -> Path:  # type: ignore[no-untyped-def]
    lines = [
        "| scenario | paper's claim | settling x_e | settling y_e | settling theta_e | settling all "
        "| wheel limit (rad/s) | peak v driven (m/s) | peak omega driven (rad/s) | peak wheel sent (rad/s) "
        "| law's peak v (m/s) | law's peak omega (rad/s) | final x_e | final y_e | final theta_e |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for scenario, result in rows:
        m = result.metrics()
        v, omega = result.driven()
        lines.append(
            f"| {_labelled(scenario.name, result)} | {scenario.paper_claim or '-'} | {seconds(m.settling_x)} "
            f"| {seconds(m.settling_y)} | {seconds(m.settling_theta)} | {seconds(m.settling)} "
            f"| {_limit_text(scenario)} | {v:.3f} | {omega:.3f} | {m.peak_wheel:.2f} "
            f"| {m.peak_v:.3f} | {m.peak_omega:.3f} "
            f"| {m.final_x_e:.2e} | {m.final_y_e:.2e} | {m.final_theta_e:.2e} |"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_name(path.name + ".part")
    try:
        part.write_text("\n".join(lines) + "\n", encoding="utf-8")
        part.replace(path)
    finally:
        part.unlink(missing_ok=True)
    return path


def paper(
    out: Path = typer.Option(
        Path("results"), "--out", help="Folder for the CSV files, figures and summary [default: results]."
    ),
    fmu_dir: Path = typer.Option(None, "--fmu-dir", help="Where to build the FMUs [default: build/]."),
    extras: bool = typer.Option(
        True,
        "--extras/--no-extras",
        help="Also run straight-line, warehouse-route and the circle under a wheel limit "
        "[default: --extras].",
    ),
) -> None:
    """The main job: build the FMUs, co-simulate the paper's experiments, print the table."""
    try:
        output_dir(out, "--out")
        output_file(out / "summary.md", "--out")
        folder = output_dir(fmu_dir or default_build_dir(), "--fmu-dir")
        require(_ZIG, "building the FMUs (zig's C compiler builds their status guard)")
        _build_all(folder)
        requests = [RunRequest(name, out, folder) for name in PAPER_SCENARIOS]
        if extras:
            requests += [RunRequest(name, out, folder) for name in EXTRA_SCENARIOS]
            name, limit = LIMITED_RUN
            requests.append(RunRequest(name, out, folder, wheel_limit=limit))
        rows = [_run_scenario(request) for request in requests]
    except _RUN_ERRORS as error:
        raise fail(str(error)) from None
    _print_table(rows)
    console.print(f"wrote {_write_summary(rows, out / 'summary.md')}")
    diverged = [(s.name, r.diverged_at) for s, r in rows if r.diverged_at is not None]
    if diverged:
        raise fail("; ".join(_diverged(name, t) for name, t in diverged))


def list_scenarios_command() -> None:
    """List every shipped scenario and vehicle, by the name the commands take."""
    from ..paths import models_dir
    from ..sim.scenarios import load_scenario, shipped_scenarios, shipped_vehicles
    from ..sim.vehiclefile import load_vehicle

    scenarios, vehicles = shipped_scenarios(), shipped_vehicles()
    if not scenarios:
        raise fail(f"no scenarios in {models_dir()} (set AGVFMU_MODELS to a folder of *.toml files)")
    try:
        groups: dict[str, list[tuple[str, str]]] = {}
        for name, path in scenarios.items():
            where = "scenarios" if path.parent == models_dir() else f"tuning examples ({path.parent.name}/)"
            groups.setdefault(where, []).append((name, load_scenario(path).title))
        groups["vehicles (--vehicle NAME)"] = [
            (name, load_vehicle(path).source or load_vehicle(path).name) for name, path in vehicles.items()
        ]
    except AgvfmuError as error:
        raise fail(str(error)) from None
    width = max(len(name) for entries in groups.values() for name, _ in entries)
    for heading, entries in groups.items():
        console.print(f"{heading}:")
        for name, title in entries:
            console.print(f"  {name:<{width}}  {title}".rstrip())
