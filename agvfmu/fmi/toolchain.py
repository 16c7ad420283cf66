"""Cross-compile C for every FMI platform on one Linux machine, with zig's C compiler.

The ``ziglang`` package (PyPI) carries zig, whose ``zig cc`` is clang with the C libraries of
every target it supports: glibc of a chosen version (so ``x86_64-linux-gnu.2.17`` builds a
library that loads on glibc 2.17 and newer), MinGW-w64 for Windows and the macOS SDK stubs.
It is run as ``python -m ziglang cc``; nothing is installed on the system.

=========================  =================  ==========================  ==========
FMI platform               FMI version        zig target                  suffix
=========================  =================  ==========================  ==========
``linux64``                2.0                ``x86_64-linux-gnu.2.17``   ``.so``
``win64``                  2.0                ``x86_64-windows-gnu``      ``.dll``
``darwin64``               2.0                ``x86_64-macos``            ``.dylib``
``x86_64-linux``           3.0                ``x86_64-linux-gnu.2.17``   ``.so``
``aarch64-linux``          3.0                ``aarch64-linux-gnu.2.17``  ``.so``
``x86_64-windows``         3.0                ``x86_64-windows-gnu``      ``.dll``
``x86_64-darwin``          3.0                ``x86_64-macos``            ``.dylib``
``aarch64-darwin``         3.0                ``aarch64-macos``           ``.dylib``
=========================  =================  ==========================  ==========

Every build is reproducible: the same sources and flags give byte-identical binaries (no
debug information, no build id, no time stamp, no path of the build machine: source folders
are mapped to ``.`` in whatever the compiler records).
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..errors import BuildError

__all__ = [
    "Platform",
    "PLATFORMS",
    "FMI_PLATFORMS",
    "HOST_PLATFORM",
    "ZIG_PACKAGE",
    "zig_available",
    "zig_command",
    "compile_for",
    "build_all_platforms",
    "zig_cache_dir",
    "is_cold",
    "cold_note",
]

ZIG_PACKAGE = "ziglang"
"""The PyPI package that brings the compiler (``pip install ziglang``)."""

_INCLUDE = Path(__file__).resolve().parent / "include"


@dataclass(frozen=True)
class Platform:
    """One FMI platform: where its binary goes in an FMU and how zig builds it.

    Attributes
    ----------
    name : str
        The folder under ``binaries/`` (FMI 2.0 ``linux64``, FMI 3.0 ``x86_64-linux``, ...).
    fmi_version : str
        "2.0" or "3.0": the standard that names the platform this way.
    zig_target : str
        ``zig cc -target`` value (architecture-os-abi, with the glibc version for Linux).
    suffix : str
        The shared library's file suffix: ``.so``, ``.dll`` or ``.dylib``.
    os : str
        "linux", "windows" or "darwin".
    arch : str
        "x86_64" or "aarch64".
    """

    name: str
    fmi_version: str
    zig_target: str
    suffix: str
    os: str
    arch: str

    def library_name(self, model_identifier: str) -> str:
        """The binary's file name in ``binaries/<name>/``: the model identifier and the suffix."""
        return model_identifier + self.suffix

    def executable_suffix(self) -> str:
        """``.exe`` on Windows, nothing elsewhere."""
        return ".exe" if self.os == "windows" else ""


def _platform(name: str, version: str, target: str) -> Platform:
    arch = target.split("-")[0]
    system = {"linux": "linux", "windows": "windows", "macos": "darwin"}[target.split("-")[1]]
    suffix = {"linux": ".so", "windows": ".dll", "darwin": ".dylib"}[system]
    return Platform(name, version, target, suffix, system, arch)


PLATFORMS: dict[str, Platform] = {
    p.name: p
    for p in (
        _platform("linux64", "2.0", "x86_64-linux-gnu.2.17"),
        _platform("win64", "2.0", "x86_64-windows-gnu"),
        _platform("darwin64", "2.0", "x86_64-macos"),
        _platform("x86_64-linux", "3.0", "x86_64-linux-gnu.2.17"),
        _platform("aarch64-linux", "3.0", "aarch64-linux-gnu.2.17"),
        _platform("x86_64-windows", "3.0", "x86_64-windows-gnu"),
        _platform("x86_64-darwin", "3.0", "x86_64-macos"),
        _platform("aarch64-darwin", "3.0", "aarch64-macos"),
    )
}
"""Every FMI platform agvfmu builds, by its ``binaries/`` folder name."""

FMI_PLATFORMS: dict[str, tuple[str, ...]] = {
    version: tuple(name for name, p in PLATFORMS.items() if p.fmi_version == version)
    for version in ("2.0", "3.0")
}
"""FMI version -> the platform names of that version, in the order above."""

HOST_PLATFORM: dict[str, str] = {"2.0": "linux64", "3.0": "x86_64-linux"}
"""FMI version -> the platform of this (x86_64 Linux) build machine."""


def zig_available() -> bool:
    """Whether ``python -m ziglang`` can be run by this interpreter."""
    return importlib.util.find_spec(ZIG_PACKAGE) is not None


def zig_command() -> list[str]:
    """``[python, -m, ziglang, cc]``, or a BuildError naming the package to install."""
    if not zig_available():
        raise BuildError(
            f"cross-compiling needs zig's C compiler: install the {ZIG_PACKAGE!r} package "
            f"(pip install {ZIG_PACKAGE}) into the Python that runs agvfmu ({sys.executable})"
        )
    return [sys.executable, "-m", ZIG_PACKAGE, "cc"]


_WARM_MARK = "agvfmu-warm-{target}"


_CACHE_DIRS: dict[tuple[str | None, ...], Path | None] = {}


def zig_cache_dir() -> Path | None:
    """zig's global cache folder (where it keeps each target's C library), or None if unknown."""
    key = tuple(os.environ.get(name) for name in ("ZIG_GLOBAL_CACHE_DIR", "XDG_CACHE_HOME", "HOME"))
    if key not in _CACHE_DIRS:
        _CACHE_DIRS[key] = _ask_zig_cache_dir()
    return _CACHE_DIRS[key]


def _ask_zig_cache_dir() -> Path | None:
    try:
        done = subprocess.run([*zig_command()[:-1], "env"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError, BuildError):
        return None
    # JSON up to zig 0.13, ZON (.global_cache_dir = "...") since
    found = re.search(r'"?\.?global_cache_dir"?\s*[:=]\s*"([^"]+)"', done.stdout)
    return Path(found.group(1)) if found else None


def is_cold(platform: Platform) -> bool:
    """Whether nothing has been compiled for ``platform``'s zig target with zig's current cache.

    The first compilation for a target builds its C library (glibc stubs, MinGW, ...) into
    zig's cache, which takes a minute or more; later ones take a second. Every successful
    :func:`compile_for` leaves a mark file in zig's own cache folder, so clearing that cache
    makes the target cold again.
    """
    cache = zig_cache_dir()
    return cache is not None and not (cache / _WARM_MARK.format(target=platform.zig_target)).is_file()


def cold_note(platform: Platform) -> str:
    """The line that says why the next compilation for ``platform`` is slow (see :func:`is_cold`)."""
    return (
        f"  {platform.name}: first build for {platform.zig_target} with this zig cache: zig builds the "
        "target's C library into its cache first (seconds to minutes, once; MinGW takes longest)"
    )


def _mark_warm(platform: Platform) -> None:
    cache = zig_cache_dir()
    if cache is None:
        return
    try:
        cache.mkdir(parents=True, exist_ok=True)
        mark = cache / _WARM_MARK.format(target=platform.zig_target)
        if not mark.is_file():
            mark.write_text("built by agvfmu\n", encoding="utf-8")
    except OSError:
        pass  # only the message about a slow first build depends on it


def _platform_flags(platform: Platform, shared: bool, target: Path) -> list[str]:
    flags = ["-target", platform.zig_target, "-O2", "-std=c99", "-g0", "-s"]
    if platform.os == "linux":
        flags += ["-fPIC", "-Wl,--build-id=none"] if shared else []
    elif platform.os == "darwin" and shared:
        # the install name would otherwise be the path the library was linked at
        flags += ["-fPIC", f"-Wl,-install_name,@rpath/{target.name}"]
    if shared:
        flags.append("-shared")
    return flags


def _libraries(platform: Platform, libraries: Iterable[str]) -> list[str]:
    # libm and libdl are separate libraries on glibc 2.17; MinGW and macOS have them in their C
    # runtime (libSystem), where "dl" does not exist as a library
    wanted = list(libraries)
    if platform.os != "linux":
        wanted = [name for name in wanted if name not in ("m", "dl")]
    return [f"-l{name}" for name in wanted]


def compile_for(
    platform: str | Platform,
    sources: Sequence[Path],
    target: Path,
    flags: Sequence[str] = (),
    fmi_version: str | None = None,
    *,
    what: str = "",
    shared: bool = True,
    libraries: Sequence[str] = ("m",),
) -> Path:
    """Compile C sources into a shared library (or an executable) for one FMI platform.

    Parameters
    ----------
    platform : str or Platform
        An FMI platform name (a key of :data:`PLATFORMS`) or the platform itself.
    sources : sequence of Path
        The C files, compiled and linked together.
    target : Path
        The file to write (its folder is created).
    flags : sequence of str
        Extra compiler flags (``-D``, ``-I``, ``-W`` ...), after the platform's own.
    fmi_version : str or None
        "2.0" or "3.0" puts that version's vendored FMI headers (``agvfmu/fmi/include``) on
        the include path; None puts both. The default is the platform's own version.
    what : str
        What is built, for the error message.
    shared : bool
        A shared library (default) or an executable (a test host).
    libraries : sequence of str
        Libraries to link (``-l``); ``m`` and ``dl`` are dropped where the C runtime has them.

    Returns
    -------
    Path
        ``target``.

    Raises
    ------
    BuildError
        When zig is not installed or the compiler fails (with its message).
    """
    chosen = PLATFORMS[platform] if isinstance(platform, str) else platform
    version = chosen.fmi_version if fmi_version is None and isinstance(platform, str) else fmi_version
    folders = {"2.0": ["fmi2"], "3.0": ["fmi3"], None: ["fmi2", "fmi3"]}
    if version not in folders:
        raise BuildError(
            f"building {what or target.name}: no FMI headers for version {version!r} (2.0 or 3.0)"
        )
    source_folders = sorted({str(Path(s).resolve().parent) for s in sources})
    prefix_maps = [f"-ffile-prefix-map={folder}=." for folder in source_folders]
    headers = [f"-I{_INCLUDE / name}" for name in folders[version]]
    compiler = zig_command()
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="agvfmu_zig_") as tmp:
        # linked in a folder of its own, so that what the linker writes beside the binary (a
        # Windows import library) never lands in the caller's folder
        linked = Path(tmp) / target.name
        command = [
            *compiler, *_platform_flags(chosen, shared, target), "-Wall", *prefix_maps,
            f"-ffile-prefix-map={_INCLUDE}=include", *headers, *flags, "-o", str(linked),
            *(str(s) for s in sources), *_libraries(chosen, libraries),
        ]  # fmt: skip
        done = subprocess.run(command, capture_output=True, text=True, cwd=tmp)
        if done.returncode != 0:
            raise BuildError(
                f"compiling {what or target.name} for {chosen.name} ({chosen.zig_target}) failed:\n"
                f"{done.stderr}"
            )
        shutil.copyfile(linked, target)
    target.chmod(0o755)
    _mark_warm(chosen)
    return target


def build_all_platforms(
    sources: Sequence[Path],
    out_dir: Path,
    model_identifier: str,
    flags: Sequence[str] = (),
    fmi_version: str = "2.0",
    *,
    platforms: Sequence[str] | None = None,
    libraries: Sequence[str] = ("m",),
) -> dict[str, Path]:
    """Compile a model's sources for every platform of an FMI version.

    Parameters
    ----------
    sources : sequence of Path
        The C files of the model.
    out_dir : Path
        Each binary is written to ``out_dir/<platform>/<model_identifier><suffix>``, which is
        the layout of an FMU's ``binaries/`` folder.
    model_identifier : str
        The FMU's model identifier (the binary's base name).
    flags : sequence of str
        Extra compiler flags, the same for every platform.
    fmi_version : str
        "2.0" (linux64, win64, darwin64) or "3.0" (five platforms).
    platforms : sequence of str or None
        A subset of that version's platforms; None for all.
    libraries : sequence of str
        Libraries to link where they are separate (``m``).

    Returns
    -------
    dict of str to Path
        Platform name -> the binary written.
    """
    if fmi_version not in FMI_PLATFORMS:
        raise BuildError(f"no FMI platforms for version {fmi_version!r} (2.0 or 3.0)")
    names = FMI_PLATFORMS[fmi_version] if platforms is None else tuple(platforms)
    unknown = [n for n in names if n not in FMI_PLATFORMS[fmi_version]]
    if unknown:
        raise BuildError(f"{unknown} are not FMI {fmi_version} platforms: {FMI_PLATFORMS[fmi_version]}")
    built = {}
    for name in names:
        platform = PLATFORMS[name]
        target = out_dir / name / platform.library_name(model_identifier)
        built[name] = compile_for(
            platform, sources, target, flags, fmi_version,
            what=f"{model_identifier} (FMI {fmi_version})", libraries=libraries,
        )  # fmt: skip
    return built
