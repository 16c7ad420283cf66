"""The native group of ``agvfmu bench``: the native FMUs against the pythonfmu ones, in one run.

- :func:`tracker_step_costs`: one tracker step in a C host (``tracker_host.c``, loaded by
  dlopen as a tool loads an FMU) and in fmpy, native and pythonfmu. One step is what a master
  does each communication step: set the 10 inputs, read the 7 Real outputs and ``saturated``,
  and ``doStep``.
- :func:`native_loop_costs`: one macro step of the whole closed loop (reference, tracker,
  plant; paper circle): the three native FMUs through :class:`agvfmu.sim.cosim.ClosedLoop`
  (fmpy), the same master over three trivial native C FMUs with the same variables
  (``floor_fmu.c``: set stores, get returns, doStep returns at once), the three pythonfmu
  FMUs through the same master, and the three native FMUs in the portable C host
  ``loop_host.c`` (the one the platform tests run on every platform).

Figures are medians over repeats, in microseconds.
"""

from __future__ import annotations

import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import numpy as np

from ...fmi.archive import write_archive
from ...fmi.build import compile_c
from ...fmi.interface import POSE_SIGNALS, REFERENCE_SIGNALS
from ...fmi.native.codegen import INPUTS, OUTPUTS
from ...fmi.toolchain import HOST_PLATFORM, PLATFORMS, compile_for

__all__ = [
    "HOST_SOURCE",
    "LOOP_HOST_SOURCE",
    "FLOOR_SOURCE",
    "LOOP_RECORDED",
    "LoopRun",
    "LoopCosts",
    "compile_tracker_host",
    "run_tracker_host",
    "native_sizes",
    "tracker_step_costs",
    "compile_loop_host",
    "loop_host_config",
    "run_loop_host",
    "fmu_binaries",
    "build_floor_native_fmus",
    "native_loop_costs",
]

HOST_SOURCE = Path(__file__).resolve().parent / "tracker_host.c"
LOOP_HOST_SOURCE = Path(__file__).resolve().parent / "loop_host.c"
FLOOR_SOURCE = Path(__file__).resolve().parent / "floor_fmu.c"
REAL_OUTPUTS = OUTPUTS[:-1]


def compile_tracker_host(version: str, out: Path) -> Path:
    """Compile the C tracker host for FMI ``version`` ("2.0" or "3.0")."""
    flags = ["-Wextra", "-Werror", f"-DHOST_FMI={version[0]}"]
    return compile_c(HOST_SOURCE, out, flags, "the C tracker host", shared=False)


def run_tracker_host(
    host: Path,
    fmu: Path,
    folder: Path,
    inputs: np.ndarray,
    parameters: dict[str, float],
    repeat: int = 0,
    env: dict[str, str] | None = None,
) -> tuple[np.ndarray, float | None]:
    """Run a tracker FMU in the C host on rows of inputs.

    Returns the outputs (7 Reals and saturated per row) and, with ``repeat`` > 0, the mean cost
    of one step in ns. ``env`` is the host's whole environment (default: empty).
    """
    from fmpy import extract, read_model_description

    md = read_model_description(str(fmu))
    unzipped = Path(extract(str(fmu), unzipdir=str(folder / fmu.stem)))
    platform = "linux64" if md.fmiVersion == "2.0" else "x86_64-linux"
    library = unzipped / "binaries" / platform / f"{md.coSimulation.modelIdentifier}.so"
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    lines = [" ".join(str(vrs[n]) for n in INPUTS + REAL_OUTPUTS + ("saturated",))]
    lines += [f"parameter {vrs[k]} {v!r}" for k, v in parameters.items()]
    (folder / "vrs.txt").write_text("\n".join(lines) + "\n")
    np.savetxt(folder / "in.csv", inputs, delimiter=",", fmt="%.17g")
    command = [str(host), str(library), md.guid, str(folder / "vrs.txt"), str(folder / "in.csv"),
               str(folder / "out.csv"), str(repeat)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=env or {}, timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f"the C tracker host failed:\n{done.stderr[-3000:]}")
    cost = float(done.stdout.split()[-1]) if repeat else None
    return np.loadtxt(folder / "out.csv", delimiter=",", ndmin=2), cost


def _fmpy_step_us(fmu: Path, inputs: np.ndarray, steps: int) -> float:
    from ...fmi.instance import FMUInstance

    with FMUInstance(fmu) as tracker:
        tracker.setup({})
        vr_in, vr_out, vr_sat = tracker.refs(INPUTS), tracker.refs(REAL_OUTPUTS), tracker.refs(("saturated",))
        set_real, get_real, get_boolean, do_step = (
            tracker.fmu.setReal, tracker.fmu.getReal, tracker.fmu.getBoolean, tracker.fmu.doStep,
        )  # fmt: skip
        rows = [list(r) for r in inputs]
        start = time.perf_counter()
        for k in range(steps):
            set_real(vr_in, rows[k % len(rows)])
            get_real(vr_out)
            get_boolean(vr_sat)
            do_step(k * 0.001, 0.001)
        return (time.perf_counter() - start) / steps * 1e6


def native_sizes(quick: bool = False) -> dict[str, Any]:
    """The sizes the native group measures at (keys of the bench JSON's ``sizes``)."""
    rows = len(_inputs())
    native_repeat, python_repeat, fmpy_steps = (2000, 20, 2000) if quick else (20000, 200, 20000)
    return {
        "native_repeats": 3,
        "native_chost_native_steps": rows * native_repeat,
        "native_chost_pythonfmu_steps": rows * python_repeat,
        "native_fmpy_native_steps": fmpy_steps,
        "native_fmpy_pythonfmu_steps": fmpy_steps // 10,
        "native_loop_step_s": 1e-3,
        "native_loop_stop_time_s": 2.0 if quick else 20.0,
        "native_loop_repeats": 1 if quick else 3,
    }


def _inputs() -> np.ndarray:
    return np.random.default_rng(0).uniform(-1.0, 1.0, (100, len(INPUTS)))


def tracker_step_costs(
    pythonfmu_tracker: Path, native_tracker: Path, quick: bool = False
) -> dict[str, float]:
    """Per-step cost of both trackers in the C host and in fmpy, measured in one run.

    Parameters
    ----------
    pythonfmu_tracker, native_tracker : Path
        The pythonfmu ``AGVTracker.fmu`` and the native FMI 2.0 tracker FMU.
    quick : bool
        Fewer steps per repeat (:func:`native_sizes` gives them).

    Returns
    -------
    dict
        ``native_chost_step_us``, ``pythonfmu_chost_step_us``, ``native_fmpy_step_us``,
        ``pythonfmu_fmpy_step_us``: each the median over the repeats, microseconds per step.
        The repeats interleave the four, so they see the same machine state.
    """
    sizes = native_sizes(quick)
    inputs = _inputs()
    rows = len(inputs)
    figures: dict[str, list[float]] = {
        k: []
        for k in (
            "native_chost_step_us",
            "pythonfmu_chost_step_us",
            "native_fmpy_step_us",
            "pythonfmu_fmpy_step_us",
        )
    }
    python_env = {"PYTHONHOME": sys.base_prefix}
    with tempfile.TemporaryDirectory(prefix="agvfmu_bench_") as tmp:
        folder = Path(tmp)
        host = compile_tracker_host("2.0", folder / "tracker_host")
        for _ in range(sizes["native_repeats"]):
            _, ns = run_tracker_host(
                host, native_tracker, folder, inputs, {}, sizes["native_chost_native_steps"] // rows, env={}
            )
            figures["native_chost_step_us"].append(_ns(ns) / 1e3)
            _, ns = run_tracker_host(
                host,
                pythonfmu_tracker,
                folder,
                inputs,
                {},
                sizes["native_chost_pythonfmu_steps"] // rows,
                env=python_env,
            )
            figures["pythonfmu_chost_step_us"].append(_ns(ns) / 1e3)
            figures["native_fmpy_step_us"].append(
                _fmpy_step_us(native_tracker, inputs, sizes["native_fmpy_native_steps"])
            )
            figures["pythonfmu_fmpy_step_us"].append(
                _fmpy_step_us(pythonfmu_tracker, inputs, sizes["native_fmpy_pythonfmu_steps"])
            )
    return {k: statistics.median(v) for k, v in figures.items()}


def _ns(cost: float | None) -> float:
    if cost is None:
        raise RuntimeError("the C tracker host printed no cost")
    return cost


# -- the whole loop --------------------------------------------------------------------------

LOOP_KINDS: dict[str, str] = {"AGVReference": "reference", "AGVTracker": "tracker", "AGVPlant": "plant"}
"""The loop's FMUs (by the pythonfmu model identifier, as :class:`~agvfmu.sim.cosim.ClosedLoop`
takes them) -> their name in the C host's config."""
LOOP_RECORDED = ("time", *REFERENCE_SIGNALS[:5], *POSE_SIGNALS, *REAL_OUTPUTS, "saturated")
"""The columns of each row the C host writes for :func:`loop_host_config`'s loop."""


def compile_loop_host(platform: str, out: Path) -> Path:
    """Compile ``loop_host.c`` for one FMI platform (its FMI version) with zig; returns ``out``."""
    chosen = PLATFORMS[platform]
    flags = ["-Wextra", "-Werror", f"-DHOST_FMI={chosen.fmi_version[0]}"]
    return compile_for(platform, [LOOP_HOST_SOURCE], out, flags, what="the C loop host", shared=False,
                       libraries=("dl",))  # fmt: skip


def fmu_binaries(fmu: Path, into: Path) -> dict[str, Path]:
    """Unpack the binaries an FMU carries into ``into/<platform>/``; platform -> binary."""
    found = {}
    with zipfile.ZipFile(fmu) as archive:
        for name in archive.namelist():
            parts = name.split("/")
            if len(parts) == 3 and parts[0] == "binaries" and parts[2]:
                target = into / parts[1] / parts[2]
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(archive.read(name))
                found[parts[1]] = target
    return found


_WORDS = {"Real": "real", "Float64": "real", "Boolean": "boolean", "String": "string"}


def loop_host_config(
    fmus: Mapping[str, Path],
    binaries: Mapping[str, Path],
    parameters: Mapping[str, Mapping[str, Any]],
    step: float,
    steps: int,
    *,
    resources: str,
    path_of: Callable[[Path], str] = str,
    timed: bool = False,
) -> str:
    """The C host's config for the closed loop (reference -> tracker <- plant, tracker -> plant).

    Parameters
    ----------
    fmus : mapping of str to Path
        The loop's FMUs by the pythonfmu model identifier (``AGVReference``, ``AGVTracker``,
        ``AGVPlant``): their model descriptions give the value references and the token.
    binaries : mapping of str to Path
        The same keys -> the binary the host loads (of one platform, the host's).
    parameters : mapping
        :meth:`agvfmu.sim.scenarios.Scenario.fmu_parameters`: set in initialization mode.
    step : float
        The communication step, s.
    steps : int
        How many steps (``steps + 1`` rows, at ``k * step``).
    resources : str
        The resource location given to each instantiation (FMI 2.0 a URI, FMI 3.0 a path).
    path_of : callable
        How the host sees a path (Wine: ``Z:\\...``).
    timed : bool
        Ask the host for the cost of one macro step (it then writes the last row only).

    Returns
    -------
    str
        The config's text: each row the host writes holds :data:`LOOP_RECORDED`.
    """
    from fmpy import read_model_description

    lines, refs = [], {}
    for model, kind in LOOP_KINDS.items():
        md = read_model_description(str(fmus[model]))
        lines.append(f"fmu {kind} {path_of(binaries[model])} {md.guid} {resources}")
        variables = {v.name: v for v in md.modelVariables}
        for name, value in parameters[model].items():
            variable = variables[name]
            word = _WORDS.get(variable.type, "integer")
            text = value if word == "string" else (repr(float(value)) if word == "real" else int(value))
            lines.append(f"{word} {kind} {variable.valueReference} {text}")
        refs[kind] = {name: v.valueReference for name, v in variables.items()}

    def vrs(kind: str, names: Sequence[str]) -> str:
        return " ".join(str(refs[kind][n]) for n in names)

    wheels = ("omega_left", "omega_right")  # the tracker's outputs, the plant's inputs
    lines += [
        f"grid 0.0 {step!r} {steps}",
        f"connect reference tracker {len(REFERENCE_SIGNALS)} {vrs('reference', REFERENCE_SIGNALS)} "
        f"{vrs('tracker', REFERENCE_SIGNALS)}",
        f"connect plant tracker {len(POSE_SIGNALS)} {vrs('plant', POSE_SIGNALS)} "
        f"{vrs('tracker', POSE_SIGNALS)}",
        f"record reference real {vrs('reference', REFERENCE_SIGNALS[:5])}",
        f"record plant real {vrs('plant', POSE_SIGNALS)}",
        f"record tracker real {vrs('tracker', REAL_OUTPUTS)}",
        f"record tracker boolean {vrs('tracker', ('saturated',))}",
        f"connect tracker plant {len(wheels)} {vrs('tracker', wheels)} {vrs('plant', wheels)}",
    ]
    if timed:
        lines.append("timed")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class LoopRun:
    """What the C loop host gave.

    Attributes
    ----------
    data : numpy.ndarray
        The rows written (all of them, or the last one only when timed), columns
        :data:`LOOP_RECORDED`.
    step_ns : float or None
        The mean wall time of one macro step, ns (timed runs only).
    """

    data: np.ndarray
    step_ns: float | None


def run_loop_host(
    host: Path,
    config: Path,
    out: Path,
    prefix: Sequence[str] = (),
    env: Mapping[str, str] | None = None,
    timeout: float = 300.0,
) -> LoopRun:
    """Run the C loop host on ``config``, writing ``out``.

    ``prefix`` runs it through another program (``qemu-aarch64 -L ...``, ``wine``); ``env`` is
    its whole environment (default: empty). A failure is a RuntimeError with the host's stderr.
    """
    done = subprocess.run(
        [*prefix, str(host), *(_host_path(prefix, p) for p in (config, out))],
        capture_output=True, text=True, env=dict(env or {}), cwd=config.parent, timeout=timeout,
    )  # fmt: skip
    if done.returncode != 0:
        raise RuntimeError(f"the C loop host failed ({done.returncode}):\n{done.stderr[-3000:]}")
    words = done.stdout.split()
    return LoopRun(np.loadtxt(out, delimiter=",", ndmin=2), float(words[-1]) if words else None)


def _host_path(prefix: Sequence[str], path: Path) -> str:
    wine = bool(prefix) and Path(prefix[0]).name.startswith("wine")
    return "Z:" + str(path).replace("/", "\\") if wine else str(path)


def build_floor_native_fmus(native_fmus: Mapping[str, Path], out_dir: Path) -> dict[str, Path]:
    """Trivial native C FMUs (``floor_fmu.c``) with the model descriptions of ``native_fmus``.

    Parameters
    ----------
    native_fmus : mapping of str to Path
        FMI 2.0 native FMUs by the pythonfmu model identifier.
    out_dir : Path
        Where the floor FMUs are written (same file names).

    Returns
    -------
    dict
        The same keys -> the floor FMU: the same variables, value references and token, a
        binary for this machine whose calls only store and return values.
    """
    platform = HOST_PLATFORM["2.0"]
    built = {}
    for model, fmu in native_fmus.items():
        with zipfile.ZipFile(fmu) as archive:
            root = ET.fromstring(archive.read("modelDescription.xml"))
        identifier = root.get("modelName", "")
        root.set("description", "benchmark floor: the variables of " + identifier + ", no behaviour")
        cosim = root.find("CoSimulation")
        if cosim is None:
            raise RuntimeError(f"{fmu.name} is not a co-simulation FMU")
        identifier = cosim.get("modelIdentifier", identifier)
        for flag in ("canGetAndSetFMUstate", "canSerializeFMUstate"):
            cosim.set(flag, "false")
        for files in cosim.findall("SourceFiles"):
            cosim.remove(files)
        with tempfile.TemporaryDirectory(prefix="agvfmu_floor_") as tmp:
            library = Path(tmp) / PLATFORMS[platform].library_name(identifier)
            compile_for(platform, [FLOOR_SOURCE], library, what="the floor FMU")
            entries = {
                "modelDescription.xml": ET.tostring(root, encoding="UTF-8", xml_declaration=True),
                f"binaries/{platform}/{library.name}": library.read_bytes(),
            }
        built[model] = write_archive(out_dir / fmu.name, entries)
    return built


@dataclass(frozen=True)
class LoopCosts:
    """Per macro step of the closed loop, microseconds, medians over the repeats (interleaved).

    Attributes
    ----------
    native_fmpy_step_us : float
        The three native FMUs through :class:`~agvfmu.sim.cosim.ClosedLoop`.
    floor_fmpy_step_us : float
        The same master over the trivial native FMUs of :func:`build_floor_native_fmus`.
    pythonfmu_fmpy_step_us : float
        The three pythonfmu FMUs through the same master (what ``cosim_step_us`` measures).
    native_chost_step_us : float
        The three native FMUs in the C loop host.
    """

    native_fmpy_step_us: float
    floor_fmpy_step_us: float
    pythonfmu_fmpy_step_us: float
    native_chost_step_us: float


def native_loop_costs(
    fmu_dir: Path, native_dir: Path, step: float = 1e-3, stop_time: float = 20.0, repeats: int = 3
) -> LoopCosts:
    """One macro step of the paper circle's loop, four ways, measured in one run.

    Parameters
    ----------
    fmu_dir : Path
        The pythonfmu FMUs (``AGVTracker.fmu``, ...).
    native_dir : Path
        The native FMUs (``agvfmu.fmi.native.build.build_native``; FMI 2.0 used).
    step, stop_time : float
        The communication step and the simulated time, s.
    repeats : int
        Each figure is the median over this many runs; the four take turns in each repeat.
    """
    from ...fmi.native.build import NATIVE_MODELS, fmu_file
    from ...sim.scenarios import load_scenario
    from ...sim.simulation import step_count
    from .core import master_step_us

    native = {model: native_dir / fmu_file(identifier, "2.0") for model, identifier in NATIVE_MODELS.items()}
    pythonfmu = {model: fmu_dir / f"{model}.fmu" for model in NATIVE_MODELS}
    scenario = load_scenario("paper-circle")
    n = step_count(stop_time, step)
    figures: dict[str, list[float]] = {name: [] for name in LoopCosts.__dataclass_fields__}
    with tempfile.TemporaryDirectory(prefix="agvfmu_bench_loop_") as tmp:
        folder = Path(tmp)
        floor = build_floor_native_fmus(native, folder / "floor")
        host = compile_loop_host(HOST_PLATFORM["2.0"], folder / "loop_host")
        binaries = {
            m: fmu_binaries(f, folder / "binaries" / m)[HOST_PLATFORM["2.0"]] for m, f in native.items()
        }
        config = folder / "loop.cfg"
        config.write_text(
            loop_host_config(
                native,
                binaries,
                scenario.fmu_parameters(),
                step,
                n,
                resources="file:///nonexistent",
                timed=True,
            )  # fmt: skip
        )
        for _ in range(max(1, repeats)):
            figures["native_fmpy_step_us"].append(master_step_us(native, step, stop_time))
            figures["floor_fmpy_step_us"].append(master_step_us(floor, step, stop_time))
            figures["pythonfmu_fmpy_step_us"].append(master_step_us(pythonfmu, step, stop_time))
            run = run_loop_host(host, config, folder / "loop.csv")
            if run.step_ns is None:
                raise RuntimeError("the C loop host printed no cost")
            figures["native_chost_step_us"].append(run.step_ns / 1e3)
        shutil.rmtree(folder / "binaries", ignore_errors=True)
    return LoopCosts(**{name: statistics.median(values) for name, values in figures.items()})
