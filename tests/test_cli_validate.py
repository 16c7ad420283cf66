"""``agvfmu validate``: fmpy's validation, then the checks fmpy does not make, each shown to find
what it looks for: a binary built for another model description (GUID), a platform folder that
is not one or lacks its library, file modes an unzip would make unreadable, a path out of the
archive. The FMUs the project builds pass every one."""

import re
import subprocess
import sys
import zipfile

import pytest

from agvfmu.tools.inspect_fmu import check

pytestmark = pytest.mark.build


def _copy(source, target, *, rename=None, mode=None, add=None, description=None):
    """``source`` rewritten: entries renamed, one entry's mode changed, entries added, a new description."""
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as new:
        for info in old.infolist():
            data = old.read(info)
            if info.filename == "modelDescription.xml" and description is not None:
                data = description(data)
            name = (rename or {}).get(info.filename, info.filename)
            copy = zipfile.ZipInfo(name, info.date_time)
            copy.create_system, copy.external_attr = info.create_system, info.external_attr
            if mode is not None and info.filename == mode[0]:
                copy.external_attr = mode[1] << 16
            new.writestr(copy, data, zipfile.ZIP_DEFLATED)
        for name, data in (add or {}).items():
            new.writestr(name, data)
    return target


def _validate(path, cwd):
    return subprocess.run([sys.executable, "-m", "agvfmu", "validate", str(path)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)  # fmt: skip


def test_the_built_fmus_pass_every_check(fmu_dir, native_dir):
    for path in [*fmu_dir.glob("*.fmu"), *native_dir.glob("*.fmu")]:
        problems, notes = check(path)
        assert problems == [], (path.name, problems)
        assert any("instantiates with its GUID" in note for note in notes), (path.name, notes)
    native = check(native_dir / "AGVTrackerNative.fmu")[1]
    assert any(note.startswith("GUID: carried by") for note in native), native  # compiled in: checked


def test_a_binary_of_another_model_description_is_found(native_dir, tmp_path):
    other = "{00000000-1111-2222-3333-444444444444}"

    def new_guid(xml):
        return re.sub(rb'guid="\{[^"]*\}"', f'guid="{other}"'.encode(), xml)

    path = _copy(native_dir / "AGVTrackerNative.fmu", tmp_path / "paired-wrong.fmu", description=new_guid)
    problems, _ = check(path)
    assert any("carries GUID" in p and other in p for p in problems), problems
    done = _validate(path, tmp_path)
    assert (
        done.returncode == 1 and "problem: binaries/linux64/AGVTrackerNative.so: carries GUID" in done.stdout
    )
    assert done.stderr.count("\n") == 1 and "problem(s) found" in done.stderr


def test_platforms_modes_and_paths_are_checked(fmu_dir, tmp_path):
    source = fmu_dir / "AGVPlant.fmu"
    cases = {
        "unknown-platform": ({"rename": {"binaries/win64/AGVPlant.dll": "binaries/win65/AGVPlant.dll"}},
                             "binaries/win65: no platform FMI names"),
        "fmi3-platform": ({"add": {"binaries/x86_64-linux/AGVPlant.so": b"x"}}, "a platform of FMI 3.0, not one of FMI 2.0"),
        "no-library": ({"rename": {"binaries/win64/AGVPlant.dll": "binaries/win64/Other.dll"}},
                       "binaries/win64: has no AGVPlant.dll"),
        "unreadable": ({"mode": ("resources/agv_plant.py", 0o100600)}, "resources/agv_plant.py: file mode 0600"),
        "out-of-the-archive": ({"add": {"../evil.txt": b"x"}}, "../evil.txt: not a relative path"),
    }  # fmt: skip
    for name, (change, says) in cases.items():
        problems, _ = check(_copy(source, tmp_path / f"{name}.fmu", **change))
        assert any(says in p for p in problems), (name, problems)
    assert check(_copy(source, tmp_path / "same.fmu"))[0] == []  # the rewriting itself breaks nothing
