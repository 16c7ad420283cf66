"""The FMUs as FMI Cross-Check test FMUs: the layout of the Modelica Association's fmi-cross-check
repository, ready to be submitted there.

For every native FMU (FMI 2.0 and 3.0) and every platform it carries a binary for::

    OUT/fmus/<fmi version>/cs/<platform>/agvfmu/<agvfmu version>/<model>/
        <model>.fmu        the FMU
        <model>_in.csv     its inputs over time (the tracker and the plant; the reference has none)
        <model>_ref.csv    its outputs over time, the result an importing tool must reproduce
        <model>_ref.opt    start time, stop time, step size and relative tolerance
        ReadMe.md          what the model is and how the files were made
        LICENSE.txt        agvfmu's licence (MIT)

Every FMU runs with its default parameters (the importing tools set none): the tracker with
the paper circle's gains, the plant from the origin, the reference as a straight line at
0.2 m/s. The inputs are the signals of the paper circle's closed loop (``paper-circle`` in
process, :func:`agvfmu.sim.simulation.simulate`); the reference results are computed by
agvfmu's Python core, which the native C equals bit for bit (tests/test_native*.py), on the
communication grid of the ``_ref.opt`` file. The pythonfmu FMUs are not included: an importing
tool runs an FMU without a Python installation, which they need.

``fmpy.cross_check.validate_vendor_repo.validate_test_fmu`` finds nothing to report on any of
these folders (tests/test_crosscheck.py).
"""

from __future__ import annotations

import importlib.metadata
import shutil
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .._version import __version__
from ..core import DiffDrivePlant, Gains, PlantOptions, Vehicle, make_reference, track
from ..core.law import ReferenceSample
from ..errors import AgvfmuError
from ..fmi.interface import DEFAULT_EXPERIMENT, PLANT, REFERENCE, TRACKER, FmuInterface
from ..fmi.native.build import NATIVE_MODELS, VERSIONS, fmu_file
from ..paths import project_root
from .scenarios import load_scenario
from .simulation import simulate

__all__ = ["TOOL", "CrossCheckModel", "write_cross_check", "model_folders"]

TOOL = "agvfmu"
"""The exporting tool's folder name in the repository."""

_INPUT_SCENARIO = "paper-circle"
_RELATIVE_TOLERANCE = 1e-4


@dataclass(frozen=True)
class CrossCheckModel:
    """One test FMU's folder: where it is and what it holds."""

    folder: Path
    model: str
    fmi_version: str
    platform: str


def _rows(header: tuple[str, ...], rows: Sequence[tuple[float, ...]]) -> str:
    lines = [",".join(header)]
    lines += [",".join(repr(float(v)) for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def _real_outputs(interface: FmuInterface) -> tuple[str, ...]:
    return tuple(s.name for s in interface.variables if s.causality == "output" and s.type == "Real")


def _times() -> list[float]:
    experiment = DEFAULT_EXPERIMENT
    steps = int(round((experiment.stop_time - experiment.start_time) / experiment.step_size))
    return [experiment.start_time + k * experiment.step_size for k in range(steps + 1)]


def _tracker_files() -> tuple[str, str]:
    """_in.csv (the closed loop's reference and pose) and _ref.csv (the law on them, default gains)."""
    scenario = load_scenario(_INPUT_SCENARIO)
    loop = simulate(scenario, stop_time=DEFAULT_EXPERIMENT.stop_time)
    trajectory = scenario.make_reference()
    starts = TRACKER.parameter_starts()
    gains = Gains(*(starts[k] for k in ("k1", "k2", "k3", "k4")))
    vehicle = Vehicle(starts["wheel_radius"], starts["track_width"], starts["wheel_speed_max"])
    inputs, outputs = [], []
    names = _real_outputs(TRACKER)
    for k, t in enumerate(_times()):
        pose = tuple(float(loop[name][k]) for name in TRACKER.inputs[7:])
        values = (*trajectory.sample(t), *pose)
        inputs.append((t, *values))
        x, y, theta = values[7:]
        result = track(ReferenceSample(*values[:7]), x, y, theta, gains, vehicle)
        outputs.append((t, *(getattr(result, name) for name in names)))
    return _rows(("time", *TRACKER.inputs), inputs), _rows(("time", *names), outputs)


def _plant_files() -> tuple[str, str]:
    """_in.csv (the closed loop's wheel speeds) and _ref.csv (the default plant driven by them)."""
    loop = simulate(load_scenario(_INPUT_SCENARIO), stop_time=DEFAULT_EXPERIMENT.stop_time)
    starts = PLANT.parameter_starts()
    vehicle = Vehicle(starts["wheel_radius"], starts["track_width"])
    options = PlantOptions(**{k: starts[k] for k in PlantOptions.__dataclass_fields__})
    plant = DiffDrivePlant(starts["x0"], starts["y0"], starts["theta0"], vehicle, options)
    inputs, outputs = [], []
    times = _times()
    for k, t in enumerate(times):
        wheels = tuple(float(loop[name][k]) for name in PLANT.inputs)
        inputs.append((t, *wheels))
        outputs.append((t, *plant.measured_pose, *plant.velocity))
        if k + 1 < len(times):
            plant.step(t, times[k + 1] - t, *wheels)
    return _rows(("time", *PLANT.inputs), inputs), _rows(("time", *_real_outputs(PLANT)), outputs)


def _reference_files() -> tuple[None, str]:
    """No inputs; _ref.csv: the default reference (a straight line from the origin at 0.2 m/s)."""
    starts = REFERENCE.parameter_starts()
    reference = make_reference(**starts)
    rows = [(t, *reference.sample(t)) for t in _times()]
    return None, _rows(("time", *_real_outputs(REFERENCE)), rows)


_FILES = {"AGVTracker": _tracker_files, "AGVPlant": _plant_files, "AGVReference": _reference_files}

_README = """# {model} (agvfmu {version}, FMI {fmi_version}, co-simulation, {platform})

{description}

A native C FMU: it needs no Python and no environment variables. Its documentation is in
`documentation/index.html` inside the FMU; its C sources are in `sources/`.

## The experiment

- The FMU runs with its default parameters (the start values of its model description).
- {inputs}
- `{model}_ref.csv` holds its Real outputs at every communication point from {start} s to
  {stop} s in steps of {step} s (`{model}_ref.opt`). They were computed by agvfmu's Python core,
  the code the FMU's C is generated from and equals bit for bit.
- Set the inputs at each communication point, then read the outputs{feedthrough}.

## Exported by

agvfmu {version}: backstepping trajectory tracking for differential-drive AGVs.
Licence: MIT (`LICENSE.txt`).
"""

_FEEDTHROUGH = " (they depend directly on the inputs of the same point)"
_INPUTS = {
    "AGVTracker": (
        "`AGVTracker_in.csv`: the reference and the measured pose of the paper circle's closed loop "
        "(agvfmu's scenario `paper-circle`), one row per communication point"
    ),
    "AGVPlant": (
        "`AGVPlant_in.csv`: the wheel-speed commands of the paper circle's closed loop, held over each step"
    ),
    "AGVReference": "The FMU has no inputs.",
}


def _licence() -> str:
    try:
        distribution = importlib.metadata.distribution("agvfmu")
        for file in distribution.files or []:
            if file.name == "LICENSE" and not str(file).startswith("agvfmu/"):
                return file.read_text(encoding="utf-8")
    except importlib.metadata.PackageNotFoundError:
        pass
    path = project_root() / "LICENSE"
    if path.is_file():
        return path.read_text(encoding="utf-8")
    raise AgvfmuError("agvfmu's LICENSE file is not found (neither installed nor in the checkout)")


def _platforms(fmu: Path) -> list[str]:
    with zipfile.ZipFile(fmu) as archive:
        names = archive.namelist()
    return sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and not n.endswith("/")})


def model_folders(out: Path) -> list[Path]:
    """Every test FMU's folder under ``out`` (as :func:`write_cross_check` wrote them)."""
    return sorted(p.parent for p in out.glob("fmus/*/cs/*/*/*/*/*.fmu"))


def write_cross_check(out: Path, fmu_dir: Path) -> list[CrossCheckModel]:
    """Write the cross-check layout of the native FMUs in ``fmu_dir`` into ``out``.

    Parameters
    ----------
    out : Path
        The repository folder (``fmus/`` is written under it; what was there for this version of
        agvfmu is replaced).
    fmu_dir : Path
        A folder with the six native FMUs (``agvfmu build --native``): each is placed in the
        folder of every platform it carries a binary for.

    Returns
    -------
    list of CrossCheckModel
        The folders written.
    """
    fmus = {
        (model, version): fmu_dir / fmu_file(native, version)
        for model, native in NATIVE_MODELS.items()
        for version in VERSIONS
    }
    missing = [path.name for path in fmus.values() if not path.is_file()]
    if missing:
        raise AgvfmuError(f"{fmu_dir} lacks {', '.join(missing)} (agvfmu build --native writes them)")
    files = {model: make() for model, make in _FILES.items()}
    licence = _licence()
    experiment = DEFAULT_EXPERIMENT
    options = (
        f"StartTime,{experiment.start_time!r}\nStopTime,{experiment.stop_time!r}\n"
        f"StepSize,{experiment.step_size!r}\nRelTol,{_RELATIVE_TOLERANCE!r}\n"
    )
    interfaces = {"AGVTracker": TRACKER, "AGVPlant": PLANT, "AGVReference": REFERENCE}
    written = []
    for (model, version), fmu in sorted(fmus.items()):
        native = NATIVE_MODELS[model]
        for platform in _platforms(fmu):
            folder = out / "fmus" / version / "cs" / platform / TOOL / __version__ / native
            if folder.exists():
                shutil.rmtree(folder)
            folder.mkdir(parents=True)
            shutil.copyfile(fmu, folder / f"{native}.fmu")
            inputs, reference = files[model]
            if inputs is not None:
                (folder / f"{native}_in.csv").write_text(inputs, encoding="utf-8")
            (folder / f"{native}_ref.csv").write_text(reference, encoding="utf-8")
            (folder / f"{native}_ref.opt").write_text(options, encoding="utf-8")
            readme = _README.format(
                model=native, version=__version__, fmi_version=version, platform=platform,
                description=interfaces[model].description, inputs=_INPUTS[model].replace(model, native),
                start=experiment.start_time, stop=experiment.stop_time, step=experiment.step_size,
                feedthrough=_FEEDTHROUGH if model == "AGVTracker" else "",
            )  # fmt: skip
            (folder / "ReadMe.md").write_text(readme, encoding="utf-8")
            (folder / "LICENSE.txt").write_text(licence, encoding="utf-8")
            written.append(CrossCheckModel(folder, native, version, platform))
    return written
