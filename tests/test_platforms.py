"""Every FMI platform from one Linux build (agvfmu.fmi.toolchain, zig's C compiler), tested.

Each native FMU as ``agvfmu build --native`` writes it carries a binary for each of the three
FMI 2.0 or five FMI 3.0 platforms, and rebuilding it from its own ``sources/`` as its recipe
says gives the same bytes on every platform. The Linux and Windows binaries the FMUs carry are
*run*: by one C host (agvfmu/tools/bench/loop_host.c) compiled for the same platform, natively
on x86_64 (with an empty environment), under qemu-user for aarch64 and under Wine for Windows:
the tracker replaying the paper circle's recorded inputs (the Python law to 1e-9, the x86_64
Linux run exactly) and the all-native closed loop (``simulate`` to 1e-9). The macOS binaries
cannot be run here: their Mach-O header, architecture, exported FMI functions, install name
and linked libraries are checked by reading the files.
"""

from __future__ import annotations

import os
import re
import shutil
import struct
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from agvfmu.errors import BuildError
from agvfmu.fmi.interface import POSE_SIGNALS, TRACKER
from agvfmu.fmi.toolchain import FMI_PLATFORMS, PLATFORMS, build_all_platforms, compile_for, zig_available
from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import COLUMNS, simulate
from agvfmu.tools.bench.native import LOOP_HOST_SOURCE, LOOP_RECORDED, loop_host_config, run_loop_host

HOST_SOURCE = LOOP_HOST_SOURCE  # the portable C host the bench's all-native loop runs in too
AARCH64_SYSROOT = Path("/usr/aarch64-linux-gnu")  # Debian's libc6-arm64-cross
TRACKER_OUTPUTS = ("x_e", "y_e", "theta_e", "v_cmd", "omega_cmd", "omega_left", "omega_right")
IDENTIFIER = "AGVTrackerNative"
FMU_FILE = {"2.0": f"{IDENTIFIER}.fmu", "3.0": f"{IDENTIFIER}-fmi3.fmu"}
LOOP_MODELS = {"reference": "AGVReferenceNative", "tracker": "AGVTrackerNative", "plant": "AGVPlantNative"}
LOOP_TWINS = {"reference": "AGVReference", "tracker": "AGVTracker", "plant": "AGVPlant"}
RUN_PLATFORMS = ("linux64", "win64", "x86_64-linux", "aarch64-linux", "x86_64-windows")

if not zig_available():
    pytest.fail("the platform tests need zig's C compiler: pip install ziglang", pytrace=False)


# ---------------------------------------------------------------------------------------------
# how a binary of each platform is run here


@dataclass(frozen=True)
class Runner:
    """How to run a host executable of one platform on this machine."""

    prefix: tuple[str, ...]
    env: dict[str, str]
    windows_paths: bool

    def path(self, path: Path) -> str:
        """A path as the host program sees it (Wine: drive Z: is the Unix root)."""
        return "Z:" + str(path).replace("/", "\\") if self.windows_paths else str(path)


def _wine_runner(prefix_dir: Path) -> Runner:
    wine = shutil.which("wine64") or shutil.which("wine")
    if wine is None:
        pytest.skip("Wine is not installed (apt-get install wine64 wine): the Windows binaries are not run")
    env = {
        **os.environ,
        "WINEPREFIX": str(prefix_dir),
        "WINEDEBUG": "-all",
        "WINEDLLOVERRIDES": "mscoree,mshtml=",
    }
    return Runner((wine,), env, True)


def _qemu_runner() -> Runner:
    qemu = shutil.which("qemu-aarch64")
    if qemu is None:
        pytest.skip(
            "qemu-user is not installed (apt-get install qemu-user): the aarch64 binaries are not run"
        )
    if not (AARCH64_SYSROOT / "lib" / "ld-linux-aarch64.so.1").is_file():
        pytest.skip(
            f"no aarch64 glibc in {AARCH64_SYSROOT} (apt-get install libc6-arm64-cross): the aarch64 "
            "host cannot load the FMU's binary"
        )
    return Runner((qemu, "-L", str(AARCH64_SYSROOT)), dict(os.environ), False)


@pytest.fixture(scope="module")
def runners(tmp_path_factory):
    """Platform -> a callable giving its Runner (skipping, saying why, when the tool is missing)."""
    wine_prefix = tmp_path_factory.mktemp("wineprefix")
    native = Runner((), {}, False)  # no PATH, no PYTHONHOME, no LD_LIBRARY_PATH: nothing
    made: dict[str, Runner] = {}

    def runner(platform: str) -> Runner:
        if platform not in made:
            system = PLATFORMS[platform]
            if system.os == "windows":
                made[platform] = _wine_runner(wine_prefix)
            elif system.arch == "aarch64":
                made[platform] = _qemu_runner()
            else:
                made[platform] = native
        return made[platform]

    return runner


# ---------------------------------------------------------------------------------------------
# what is built once per module


@pytest.fixture(scope="module")
def native_fmus(native_all_dir):
    """The six native FMUs as ``agvfmu build --native`` writes them (every platform)."""
    return native_all_dir


def _shipped(fmu: Path, into: Path) -> dict[str, Path]:
    """Platform -> the binary the FMU carries, unpacked into ``into``."""
    found = {}
    with zipfile.ZipFile(fmu) as archive:
        for name in archive.namelist():
            parts = name.split("/")
            if parts[0] == "binaries" and len(parts) == 3 and parts[2]:
                target = into / parts[1] / parts[2]
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(archive.read(name))
                found[parts[1]] = target
    return found


def _sources_of(fmu: Path, into: Path) -> Path:
    with zipfile.ZipFile(fmu) as archive:
        for name in archive.namelist():
            if name.startswith("sources/") and not name.endswith("/"):
                archive.extract(name, into)
    return into / "sources"


def _build_recipe(sources: Path, fmu: Path) -> tuple[list[Path], list[str], list[str]]:
    """What a tool compiles, as the FMU says: source files, flags and libraries.

    FMI 2.0: the model description's ``SourceFiles``; FMI 3.0: ``sources/buildDescription.xml``
    (its source files, preprocessor definitions, include folders and libraries). Nothing else
    is added but the folder itself on the include path.
    """
    with zipfile.ZipFile(fmu) as archive:
        description = ET.fromstring(archive.read("modelDescription.xml"))
        if description.get("fmiVersion") == "2.0":
            files = [f.get("name", "") for f in description.iterfind("CoSimulation/SourceFiles/File")]
            return [sources / f for f in files], [f"-I{sources}"], ["m"]
        build = ET.fromstring(archive.read("sources/buildDescription.xml"))
    configuration = build.find("BuildConfiguration")
    assert configuration is not None
    files = [sources / f.get("name", "") for f in configuration.iterfind("SourceFileSet/SourceFile")]
    flags = [f"-I{sources}"]
    for definition in configuration.iterfind("SourceFileSet/PreprocessorDefinition"):
        value = definition.get("value")
        flags.append(f"-D{definition.get('name')}" + ("" if value is None else f"={value}"))
    flags += [
        f"-I{sources / d.get('name', '')}" for d in configuration.iterfind("SourceFileSet/IncludeDirectory")
    ]
    libraries = [library.get("name", "") for library in configuration.iterfind("Library")]
    return files, flags, libraries


def _build(fmu: Path, version: str, out: Path, identifier: str, platforms=None) -> dict[str, Path]:
    sources = _sources_of(fmu, out / "unzipped")
    files, flags, libraries = _build_recipe(sources, fmu)
    assert files and all(f.is_file() for f in files), files
    return build_all_platforms(
        files, out / "binaries", identifier, flags, version, platforms=platforms, libraries=libraries
    )


@pytest.fixture(scope="module")
def shipped(native_fmus, tmp_path_factory):
    """(model identifier, FMI version) -> platform -> the binary that native FMU carries."""
    root = tmp_path_factory.mktemp("shipped")
    return {
        (model, version): _shipped(native_fmus / _fmu_name(model, version), root / model / version)
        for model in LOOP_MODELS.values()
        for version in FMI_PLATFORMS
    }


@pytest.fixture(scope="module")
def binaries(shipped):
    """FMI version -> platform -> the tracker's binary, as the FMU carries it."""
    return {version: shipped[(IDENTIFIER, version)] for version in FMI_PLATFORMS}


def _fmu_name(model: str, version: str) -> str:
    return f"{model}.fmu" if version == "2.0" else f"{model}-fmi3.fmu"


@pytest.mark.parametrize("version", list(FMI_PLATFORMS))
@pytest.mark.parametrize("model", list(LOOP_MODELS.values()))
def test_every_native_fmu_carries_a_binary_for_every_platform_of_its_version(
    model, version, shipped, native_fmus
):
    wanted = {
        "2.0": {"linux64": ".so", "win64": ".dll", "darwin64": ".dylib"},
        "3.0": {
            "x86_64-linux": ".so",
            "aarch64-linux": ".so",
            "x86_64-windows": ".dll",
            "x86_64-darwin": ".dylib",
            "aarch64-darwin": ".dylib",
        },
    }[version]  # written out here (the FMI standard's names), not taken from the toolchain
    found = shipped[(model, version)]
    assert {p: b.name for p, b in found.items()} == {p: model + suffix for p, suffix in wanted.items()}
    assert validate_fmu(str(native_fmus / _fmu_name(model, version))) == []
    for platform, binary in found.items():
        kind, machine, _ = _EXPECTED[platform]
        facts = _facts(binary)
        assert (facts.kind, facts.machine, facts.shared) == (kind, machine, True), (model, platform)


@pytest.mark.parametrize("version", list(FMI_PLATFORMS))
def test_each_fmu_rebuilt_from_its_sources_for_every_platform_is_what_it_carries(
    version, native_fmus, shipped, tmp_path
):
    """The recipe the FMU states (its source files, include folder, libm), in another folder:
    the same bytes on every platform, so a tool building from sources/ gets the shipped FMU."""
    for model in LOOP_MODELS.values():
        again = _build(native_fmus / _fmu_name(model, version), version, tmp_path / model, model)
        carried = shipped[(model, version)]
        assert sorted(again) == sorted(carried)
        for platform, path in again.items():
            assert path.read_bytes() == carried[platform].read_bytes(), (model, platform)
            assert str(tmp_path).encode() not in path.read_bytes()


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    """Platform -> the C host compiled for it (and for that platform's FMI version)."""
    root = tmp_path_factory.mktemp("hosts")
    built = {}
    for name in RUN_PLATFORMS:
        platform = PLATFORMS[name]
        target = root / name / f"platform_host{platform.executable_suffix()}"
        flags = ["-Wextra", "-Werror", f"-DHOST_FMI={platform.fmi_version[0]}"]
        built[name] = compile_for(name, [HOST_SOURCE], target, flags, shared=False, libraries=("dl",))
    return built


@pytest.fixture(scope="module")
def circle():
    """The paper circle (20 s at 10 ms) in Python: the tracker's inputs and what it must output.

    With the wheel speed limited to 30 rad/s the law saturates at the start and then does not,
    so both branches of the saturation are replayed.
    """
    scenario = load_scenario("paper-circle").replace(tracker={"wheel_speed_max": 30.0})
    result = simulate(scenario)
    reference = scenario.make_reference()
    pose = result.data[:, [COLUMNS.index(n) for n in POSE_SIGNALS]]
    inputs = np.array([tuple(reference.sample(t)) for t in result.data[:, 0]])
    expected = result.data[:, [COLUMNS.index(n) for n in TRACKER_OUTPUTS]]
    return scenario, np.hstack([inputs, pose]), np.column_stack([expected, result.saturated])


# ---------------------------------------------------------------------------------------------
# the runs


def _run_host(host: Path, runner: Runner, config: Path, out: Path, timeout: float = 120.0):
    done = subprocess.run(
        [*runner.prefix, str(host), runner.path(config), runner.path(out)],
        capture_output=True, text=True, env=runner.env, cwd=config.parent, timeout=timeout,
    )  # fmt: skip
    return done


def _tracker_replay_config(folder: Path, runner: Runner, binary: Path, fmu: Path, scenario, inputs) -> Path:
    md = read_model_description(str(fmu))
    token = md.guid
    variables = {v.name: v for v in md.modelVariables}
    rows = folder / "inputs.csv"
    np.savetxt(rows, inputs, delimiter=",", fmt="%.17g")
    resources = "file:///nonexistent/resources" if md.fmiVersion == "2.0" else runner.path(folder)
    lines = [f"fmu tracker {runner.path(binary)} {token} {resources}"]
    for name, value in scenario.fmu_parameters()["AGVTracker"].items():
        lines.append(f"real tracker {variables[name].valueReference} {float(value)!r}")
    n = len(inputs) - 1
    lines.append(f"grid 0.0 {scenario.step!r} {n}")
    refs = " ".join(str(variables[name].valueReference) for name in TRACKER.inputs)
    lines.append(f"replay tracker {runner.path(rows)} {refs}")
    lines.append("record tracker real " + " ".join(str(variables[n].valueReference) for n in TRACKER_OUTPUTS))
    lines.append(f"record tracker boolean {variables['saturated'].valueReference}")
    config = folder / "replay.cfg"
    config.write_text("\n".join(lines) + "\n")
    return config


@pytest.fixture(scope="module")
def replays(binaries, hosts, runners, native_fmus, circle, tmp_path_factory):
    """Platform -> the host's output for the paper-circle replay (run lazily, once each)."""
    scenario, inputs, _ = circle
    done: dict[str, np.ndarray] = {}

    def replay(platform: str) -> np.ndarray:
        if platform not in done:
            version = PLATFORMS[platform].fmi_version
            runner = runners(platform)
            folder = tmp_path_factory.mktemp(f"replay_{platform}")
            fmu = native_fmus / FMU_FILE[version]
            config = _tracker_replay_config(
                folder, runner, binaries[version][platform], fmu, scenario, inputs
            )
            out = folder / "out.csv"
            result = _run_host(hosts[platform], runner, config, out)
            assert result.returncode == 0, f"{platform}: {result.stderr[-3000:]}"
            done[platform] = np.loadtxt(out, delimiter=",", ndmin=2)
        return done[platform]

    return replay


@pytest.mark.parametrize("platform", RUN_PLATFORMS)
def test_tracker_binary_replays_the_paper_circle_as_the_python_law(platform, replays, circle):
    """Run natively (x86_64), under qemu-user (aarch64) or under Wine (Windows)."""
    _, inputs, expected = circle
    data = replays(platform)
    assert data.shape == (len(inputs), 1 + expected.shape[1])
    np.testing.assert_allclose(data[:, 0], np.arange(len(inputs)) * 0.01, rtol=0, atol=1e-12)
    np.testing.assert_allclose(data[:, 1:-1], expected[:, :-1], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(data[:, -1], expected[:, -1])
    assert expected[:, -1].any() and not expected[:, -1].all()  # the replay saturates, then does not


@pytest.mark.parametrize("platform", [p for p in RUN_PLATFORMS if p not in ("linux64", "x86_64-linux")])
def test_tracker_binary_agrees_with_x86_64_linux(platform, replays):
    """aarch64 Linux (the same glibc libm): bit for bit. Windows: to 1e-13, because MinGW's
    sin, cos and atan2 (the Universal C runtime's) round some results differently from glibc's
    by one unit in the last place (measured: 7.1e-15 at most, in about 1 % of the values)."""
    linux = replays("linux64" if PLATFORMS[platform].fmi_version == "2.0" else "x86_64-linux")
    if PLATFORMS[platform].os == "linux":
        np.testing.assert_array_equal(replays(platform), linux)
    else:
        np.testing.assert_allclose(replays(platform), linux, rtol=0, atol=1e-13)


# ---------------------------------------------------------------------------------------------
# the closed loop of three native FMUs, once they all exist


def _loop_fmus(native_fmus: Path, version: str) -> dict[str, Path]:
    suffix = "" if version == "2.0" else "-fmi3"
    found = {kind: native_fmus / f"{model}{suffix}.fmu" for kind, model in LOOP_MODELS.items()}
    missing = [path.name for path in found.values() if not path.is_file()]
    if missing:
        pytest.skip(f"the all-native closed loop needs {', '.join(missing)}, which agvfmu does not build yet")
    return found


@pytest.mark.parametrize("platform", RUN_PLATFORMS)
def test_all_native_paper_circle_loop_on_every_platform(
    platform, native_fmus, shipped, hosts, runners, tmp_path
):
    """The binaries the three FMUs carry; on x86_64 Linux the host has an empty environment."""
    version = PLATFORMS[platform].fmi_version
    fmus = _loop_fmus(native_fmus, version)
    runner = runners(platform)
    scenario = load_scenario("paper-circle").replace(tracker={"wheel_speed_max": 30.0})
    models = {LOOP_TWINS[kind]: fmu for kind, fmu in fmus.items()}
    binaries = {
        model: shipped[(read_model_description(str(fmu)).coSimulation.modelIdentifier, version)][platform]
        for model, fmu in models.items()
    }
    resources = "file:///nonexistent/resources" if version == "2.0" else runner.path(tmp_path)
    n = 2000
    text = loop_host_config(
        models,
        binaries,
        scenario.fmu_parameters(),
        scenario.step,
        n,
        resources=resources,
        path_of=runner.path,
    )
    config = tmp_path / "loop.cfg"
    config.write_text(text)
    done = _run_host(hosts[platform], runner, config, tmp_path / "loop.csv")
    assert done.returncode == 0, done.stderr[-3000:]
    data = np.loadtxt(tmp_path / "loop.csv", delimiter=",", ndmin=2)
    expected = simulate(scenario, step=scenario.step, stop_time=n * scenario.step)
    columns = [COLUMNS.index(name) for name in LOOP_RECORDED[:-1]]
    assert LOOP_RECORDED[-1] == "saturated" and len(LOOP_RECORDED) == 1 + 5 + 3 + 7 + 1
    np.testing.assert_allclose(data[:, :-1], expected.data[:, columns], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(data[:, -1].astype(bool), expected.saturated)
    assert expected.saturated.any()
    if platform == "linux64":  # the bench's timed run: the same loop, the last row only, and its cost
        (tmp_path / "timed.cfg").write_text(text + "timed\n")
        timed = run_loop_host(hosts[platform], tmp_path / "timed.cfg", tmp_path / "timed.csv", env={})
        np.testing.assert_array_equal(timed.data, data[-1:])
        assert timed.step_ns is not None and timed.step_ns > 0.0


# ---------------------------------------------------------------------------------------------
# what every binary is, read from the file


FMI2_CALLS = (
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate", "fmi2FreeInstance",
    "fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate",
    "fmi2Reset", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal",
    "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate",
    "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
    "fmi2GetDirectionalDerivative", "fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives",
    "fmi2DoStep", "fmi2CancelStep", "fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus",
    "fmi2GetBooleanStatus", "fmi2GetStringStatus",
)  # fmt: skip


def _fmi3_calls() -> tuple[str, ...]:
    header = Path(__file__).parents[1] / "agvfmu" / "fmi" / "include" / "fmi3" / "fmi3FunctionTypes.h"
    return tuple(sorted(set(re.findall(r"typedef \w+\s+(fmi3\w+)TYPE", header.read_text()))))


@dataclass(frozen=True)
class BinaryFacts:
    """What a shared library says about itself."""

    kind: str  # "ELF", "PE" or "Mach-O"
    machine: str  # "x86_64" or "aarch64"
    shared: bool
    exports: frozenset[str]
    libraries: tuple[str, ...]
    install_name: str = ""


def _read_pe(data: bytes) -> BinaryFacts:
    pe = struct.unpack_from("<I", data, 0x3C)[0]
    assert data[pe : pe + 4] == b"PE\0\0"
    machine, sections, _, _, _, optional_size, characteristics = struct.unpack_from("<HHIIIHH", data, pe + 4)
    optional = pe + 24
    assert struct.unpack_from("<H", data, optional)[0] == 0x20B  # PE32+
    directories = optional + 112
    table = [
        (
            struct.unpack_from("<I", data, s + 12)[0], struct.unpack_from("<I", data, s + 8)[0],
            struct.unpack_from("<I", data, s + 20)[0],
        )
        for s in (optional + optional_size + 40 * i for i in range(sections))
    ]  # fmt: skip

    def offset(rva: int) -> int:
        for address, size, raw in table:
            if address <= rva < address + max(size, 1):
                return rva - address + raw
        raise AssertionError(f"RVA {rva:#x} is in no section")

    def text(rva: int) -> str:
        at = offset(rva)
        return data[at : data.index(b"\0", at)].decode()

    export_rva = struct.unpack_from("<I", data, directories)[0]
    names = set()
    if export_rva:
        count, names_rva = (
            struct.unpack_from("<I", data, offset(export_rva) + 24)[0],
            struct.unpack_from("<I", data, offset(export_rva) + 32)[0],
        )
        names = {text(struct.unpack_from("<I", data, offset(names_rva) + 4 * i)[0]) for i in range(count)}
    import_rva = struct.unpack_from("<I", data, directories + 8)[0]
    libraries = []
    at = offset(import_rva) if import_rva else None
    while at is not None:
        name_rva = struct.unpack_from("<I", data, at + 12)[0]
        if name_rva == 0:
            break
        libraries.append(text(name_rva))
        at += 20
    return BinaryFacts(
        "PE", {0x8664: "x86_64", 0xAA64: "aarch64"}.get(machine, hex(machine)), bool(characteristics & 0x2000),
        frozenset(names), tuple(libraries),
    )  # fmt: skip


def _read_macho(data: bytes) -> BinaryFacts:
    magic, cputype, _, filetype, ncmds, _, _ = struct.unpack_from("<IiiIIII", data, 0)
    assert magic == 0xFEEDFACF, hex(magic)  # 64-bit little-endian Mach-O
    at, libraries, install_name, exports = 32, [], "", set()
    for _ in range(ncmds):
        command, size = struct.unpack_from("<II", data, at)
        if command in (0xC, 0xD, 0x80000018):  # LC_LOAD_DYLIB, LC_ID_DYLIB, LC_LOAD_WEAK_DYLIB
            name_at = struct.unpack_from("<I", data, at + 8)[0]
            name = data[at + name_at : data.index(b"\0", at + name_at)].decode()
            if command == 0xD:
                install_name = name
            else:
                libraries.append(name)
        elif command == 0x2:  # LC_SYMTAB: external symbols defined in a section
            symoff, nsyms, stroff, _ = struct.unpack_from("<IIII", data, at + 8)
            for i in range(nsyms):
                strx, n_type, _, _, _ = struct.unpack_from("<IBBHQ", data, symoff + 16 * i)
                if n_type & 0x01 and n_type & 0x0E == 0x0E:
                    exports.add(
                        data[stroff + strx : data.index(b"\0", stroff + strx)].decode().removeprefix("_")
                    )
        at += size
    return BinaryFacts(
        "Mach-O", {0x01000007: "x86_64", 0x0100000C: "aarch64"}.get(cputype, hex(cputype)), filetype == 6,
        frozenset(exports), tuple(libraries), install_name,
    )  # fmt: skip


def _read_elf(path: Path, data: bytes) -> BinaryFacts:
    assert data[:4] == b"\x7fELF" and data[4] == 2  # 64-bit
    elf_type, machine = struct.unpack_from("<HH", data, 16)
    dynamic = subprocess.run(["readelf", "-d", "-W", "--dyn-syms", str(path)], capture_output=True, text=True)
    assert dynamic.returncode == 0, dynamic.stderr
    libraries = tuple(re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", dynamic.stdout))
    exports = frozenset(
        m.group(1) for m in re.finditer(r"FUNC\s+GLOBAL\s+DEFAULT\s+\d+\s+(\w+)", dynamic.stdout)
    )
    return BinaryFacts(
        "ELF", {62: "x86_64", 183: "aarch64"}.get(machine, str(machine)), elf_type == 3, exports, libraries
    )


def _facts(path: Path) -> BinaryFacts:
    data = path.read_bytes()
    if data[:2] == b"MZ":
        return _read_pe(data)
    if data[:4] == b"\xcf\xfa\xed\xfe":
        return _read_macho(data)
    return _read_elf(path, data)


_EXPECTED = {
    "linux64": ("ELF", "x86_64", ".so"),
    "win64": ("PE", "x86_64", ".dll"),
    "darwin64": ("Mach-O", "x86_64", ".dylib"),
    "x86_64-linux": ("ELF", "x86_64", ".so"),
    "aarch64-linux": ("ELF", "aarch64", ".so"),
    "x86_64-windows": ("PE", "x86_64", ".dll"),
    "x86_64-darwin": ("Mach-O", "x86_64", ".dylib"),
    "aarch64-darwin": ("Mach-O", "aarch64", ".dylib"),
}
"""What each FMI platform's binary must be (the FMI standard's platform names)."""
_ALLOWED_LIBRARIES = {
    "linux": {"libc.so.6", "libm.so.6"},
    "darwin": {"/usr/lib/libSystem.B.dylib"},
    # the Universal C runtime (in Windows 10 and later, and in every Visual C++ redistributable)
    "windows": {"KERNEL32.dll"}
    | {
        f"api-ms-win-crt-{p}-l1-1-0.dll"
        for p in (
            "heap",
            "runtime",
            "string",
            "stdio",
            "math",
            "convert",
            "environment",
            "time",
            "utility",
            "locale",
            "filesystem",
            "private",  # the UCRT's home of strchr, strstr, memcmp ... (the route parser's strchr)
        )
    },
}


@pytest.mark.parametrize("platform", list(_EXPECTED))
@pytest.mark.parametrize("model", list(LOOP_MODELS.values()))
def test_every_platform_binary_is_a_shared_library_exporting_every_fmi_call(platform, model, shipped):
    """Read from the file: format, architecture, the FMI functions exported, what it links."""
    system = PLATFORMS[platform]
    path = shipped[(model, system.fmi_version)][platform]
    kind, machine, suffix = _EXPECTED[platform]  # written out here, not taken from the toolchain
    assert path.name == f"{model}{suffix}"
    facts = _facts(path)
    assert (facts.kind, facts.machine, facts.shared) == (kind, machine, True)
    calls = FMI2_CALLS if system.fmi_version == "2.0" else _fmi3_calls()
    assert len(calls) > 30 and not set(calls) - facts.exports, sorted(set(calls) - facts.exports)
    assert set(facts.libraries) <= _ALLOWED_LIBRARIES[system.os], facts.libraries
    if system.os == "darwin":
        assert facts.install_name == f"@rpath/{model}.dylib"
        assert facts.libraries == ("/usr/lib/libSystem.B.dylib",)
    if system.os == "linux":
        assert "libm.so.6" in facts.libraries  # every model calls sin and cos


def _glibc_versions(path: Path) -> set[tuple[int, ...]]:
    done = subprocess.run(["objdump", "-T", str(path)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return {tuple(int(p) for p in v.split(".")) for v in re.findall(r"GLIBC_([0-9.]+)", done.stdout)}


@pytest.mark.parametrize("platform", ["linux64", "x86_64-linux", "aarch64-linux"])
@pytest.mark.parametrize("model", list(LOOP_MODELS.values()))
def test_linux_binaries_need_no_glibc_newer_than_2_17(platform, model, shipped):
    versions = _glibc_versions(shipped[(model, PLATFORMS[platform].fmi_version)][platform])
    assert versions and max(versions) <= (2, 17), sorted(versions)


def test_without_zig_a_build_error_names_the_package_to_install(tmp_path):
    """The interpreter without site-packages (so without ziglang) but with agvfmu on its path."""
    script = (
        "import sys; from pathlib import Path\n"
        "from agvfmu.errors import BuildError\n"
        "from agvfmu.fmi.toolchain import compile_for\n"
        "try:\n"
        f"    compile_for('win64', [Path({str(HOST_SOURCE)!r})], Path({str(tmp_path / 'x.dll')!r}))\n"
        "except BuildError as error:\n"
        "    print(error); sys.exit(0)\n"
        "sys.exit(1)\n"
    )
    root = Path(__file__).parents[1]
    done = subprocess.run(
        [sys.executable, "-S", "-c", script], capture_output=True, text=True, env={"PYTHONPATH": str(root)}
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "pip install ziglang" in done.stdout
    with pytest.raises(BuildError, match="not FMI 3.0 platforms"):
        build_all_platforms([HOST_SOURCE], tmp_path, "X", fmi_version="3.0", platforms=["win64"])


# ---------------------------------------------------------------------------------------------
# the pythonfmu FMUs: their guard on linux64 and win64, and what every FMU holds

PYTHONFMU_MODELS = ("AGVTracker", "AGVPlant", "AGVReference")


def _entry(fmu: Path, name: str, into: Path) -> Path:
    with zipfile.ZipFile(fmu) as archive:
        target = into / name.replace("/", "_")
        target.write_bytes(archive.read(name))
    return target


@pytest.mark.parametrize("model", PYTHONFMU_MODELS)
def test_pythonfmu_fmus_guard_linux64_for_glibc_2_17_and_win64(model, fmu_dir, tmp_path):
    fmu = fmu_dir / f"{model}.fmu"
    linux = _entry(fmu, f"binaries/linux64/{model}.so", tmp_path)
    versions = _glibc_versions(linux)
    assert versions and max(versions) <= (2, 17), sorted(versions)
    facts = _facts(linux)
    assert (facts.kind, facts.machine) == ("ELF", "x86_64") and not set(FMI2_CALLS) - facts.exports
    assert set(facts.libraries) <= {"libc.so.6", "libdl.so.2"}  # libpython is loaded at run time
    windows = _facts(_entry(fmu, f"binaries/win64/{model}.dll", tmp_path))
    assert (windows.kind, windows.machine, windows.shared) == ("PE", "x86_64", True)
    assert not set(FMI2_CALLS) - windows.exports, sorted(set(FMI2_CALLS) - windows.exports)
    # the guard imports no Python and no Visual C++ runtime: it loads pythonfmu's DLL itself
    assert set(windows.libraries) <= _ALLOWED_LIBRARIES["windows"]
    inner = _facts(_entry(fmu, f"binaries/win64/{model}_pythonfmu.dll", tmp_path))
    assert "python3.dll" in inner.libraries and "fmi2DoStep" in inner.exports  # pythonfmu's own


@pytest.mark.parametrize(
    "environment, said",
    [
        ({}, "agvfmu guard: cannot load libpython python3.dll (the dynamic loader's search path)"),
        (
            {"AGVFMU_LIBPYTHON": "Z:\\nonexistent\\python3.dll"},
            "agvfmu guard: cannot load libpython Z:\\nonexistent\\python3.dll (AGVFMU_LIBPYTHON)",
        ),
    ],
    ids=["no Python", "AGVFMU_LIBPYTHON wrong"],
)
def test_win64_guard_under_wine_refuses_to_instantiate_without_python_saying_why(
    environment, said, fmu_dir, hosts, runners, tmp_path
):
    """Wine has no Windows CPython here: the guard's refusal is what can be run."""
    runner = runners("win64")
    folder = tmp_path / "AGVTracker"
    with zipfile.ZipFile(fmu_dir / "AGVTracker.fmu") as archive:
        archive.extractall(folder)
    md = read_model_description(str(fmu_dir / "AGVTracker.fmu"))
    config = tmp_path / "guard.cfg"
    binary = runner.path(folder / "binaries" / "win64" / "AGVTracker.dll")
    config.write_text(f"fmu tracker {binary} {md.guid} file:///resources\ngrid 0 0.01 1\n")
    env = {k: v for k, v in runner.env.items() if k not in ("PYTHONHOME", "AGVFMU_LIBPYTHON")}
    done = _run_host(
        hosts["win64"], Runner(runner.prefix, {**env, **environment}, True), config, tmp_path / "x.csv"
    )
    assert done.returncode == 2, done.stderr[-2000:]
    assert "host: instantiation failed: tracker" in done.stderr
    assert f"[tracker] status 4 logStatusFatal: {said}" in done.stderr, done.stderr[-2000:]
    assert "set AGVFMU_LIBPYTHON=C:\\path\\to\\python3.dll" in done.stderr


def _build_machine_paths() -> list[str]:
    import tempfile

    root = Path(__file__).resolve().parents[1]
    found = {
        str(root),
        sys.prefix,
        sys.base_prefix,
        sys.exec_prefix,
        str(Path.home()),
        tempfile.gettempdir() + "/",
    }
    return sorted(p for p in found if len(p) > 4)


def _all_fmus(fmu_dir: Path, native_fmus: Path) -> list[Path]:
    fmus = sorted(fmu_dir.glob("*.fmu")) + sorted(native_fmus.glob("*.fmu"))
    assert len(fmus) >= 5, fmus
    return fmus


def test_no_fmu_holds_a_path_of_the_build_machine(fmu_dir, native_fmus):
    """The checkout, the virtual environment, the interpreter's prefix, the home and temp folders."""
    paths = [p.encode() for p in _build_machine_paths()]
    for fmu in _all_fmus(fmu_dir, native_fmus):
        with zipfile.ZipFile(fmu) as archive:
            for entry in archive.infolist():
                data = archive.read(entry)
                for path in paths:
                    assert path not in data, f"{fmu.name}: {entry.filename} holds {path.decode()}"


def test_every_fmu_entry_is_readable_by_everyone_with_a_fixed_time(fmu_dir, native_fmus):
    for fmu in _all_fmus(fmu_dir, native_fmus):
        with zipfile.ZipFile(fmu) as archive:
            entries = archive.infolist()
        names = [e.filename for e in entries]
        assert names == sorted(names) and len(set(names)) == len(names), fmu.name
        for entry in entries:
            mode = entry.external_attr >> 16
            expected = 0o040755 if entry.is_dir() else 0o100644
            assert (fmu.name, entry.filename, oct(mode), entry.date_time) == (
                fmu.name, entry.filename, oct(expected), (1980, 1, 1, 0, 0, 0)
            )  # fmt: skip


def test_pythonfmu_fmus_rebuilt_are_byte_identical(fmu_dir, tmp_path):
    from agvfmu.fmi.build import build_fmus

    again = build_fmus(tmp_path / "again")
    for model, path in again.items():
        assert path.read_bytes() == (fmu_dir / f"{model}.fmu").read_bytes(), model


def test_native_fmus_rebuilt_are_byte_identical(native_fmus, tmp_path):
    from agvfmu.fmi.native.build import build_native

    build_native(tmp_path / "again")
    for path in sorted(native_fmus.glob("*.fmu")):
        assert (tmp_path / "again" / path.name).read_bytes() == path.read_bytes(), path.name


@pytest.mark.parametrize("model", PYTHONFMU_MODELS)
def test_pythonfmu_fmus_carry_no_build_tooling_and_run_without_it(model, fmu_dir, tmp_path):
    from agvfmu.fmi.build import PYTHONFMU_BUILD_TOOLING

    with zipfile.ZipFile(fmu_dir / f"{model}.fmu") as archive:
        names = set(archive.namelist())
        archive.extractall(tmp_path)
    carried = {
        n.removeprefix("resources/pythonfmu/")
        for n in names
        if n.startswith("resources/pythonfmu/") and not n.endswith("/")
    }
    assert carried == {
        "__init__.py", "_version.py", "default_experiment.py", "enums.py", "fmi2slave.py", "logmsg.py", "variables.py",
    }  # fmt: skip
    assert not carried & set(PYTHONFMU_BUILD_TOOLING)
    # the slave module imported from resources/ alone (no site-packages: -S -I), as the FMU does
    module = (tmp_path / "resources" / "slavemodule.txt").read_text().strip()
    script = (
        f"import sys; sys.path.insert(0, {str(tmp_path / 'resources')!r})\n"
        f"import {module}, pythonfmu\n"
        "assert pythonfmu.__file__.startswith(sys.path[0]), pythonfmu.__file__\n"
        "assert not [m for m in sys.modules if m.startswith('pythonfmu.') and m[10:] + '.py' in "
        f"{PYTHONFMU_BUILD_TOOLING!r}]\n"
    )
    done = subprocess.run([sys.executable, "-I", "-S", "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_the_guid_changes_with_the_interface_only(fmu_dir):
    from agvfmu.fmi.build import interface_guid

    with zipfile.ZipFile(fmu_dir / "AGVTracker.fmu") as archive:
        text = archive.read("modelDescription.xml")
    root = ET.fromstring(text)
    assert root.get("guid") == "{" + interface_guid(root) + "}"
    guid = interface_guid(root)
    root.set("version", "99.0")
    root.set("generationTool", "another")
    assert interface_guid(root) == guid  # a release or a tool is not an interface change
    variable = root.find("ModelVariables/ScalarVariable/Real")
    assert variable is not None
    variable.set("start", "0.123")
    assert interface_guid(root) != guid
    others = {read_model_description(str(fmu_dir / f"{m}.fmu")).guid for m in PYTHONFMU_MODELS}
    assert len(others) == 3
