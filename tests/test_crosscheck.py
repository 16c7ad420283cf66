"""``agvfmu cross-check OUT``: the fmi-cross-check repository layout, validated by fmpy's own
cross-check validator, and each test FMU reproducing its reference result when an importing tool
(fmpy here) runs it with its inputs and options."""

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.cross_check import validate_result
from fmpy.cross_check.validate_vendor_repo import read_csv, validate_repo, validate_test_fmu
from fmpy.util import read_ref_opt_file
from typer.testing import CliRunner

from agvfmu._version import __version__
from agvfmu.cli.main import app
from agvfmu.sim.crosscheck import model_folders, write_cross_check

pytestmark = pytest.mark.build


@pytest.fixture(scope="module")
def repository(native_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("xc")
    result = CliRunner().invoke(app, ["cross-check", str(out), "--fmu-dir", str(native_dir)])
    assert result.exit_code == 0, result.output
    return out


def test_the_layout_is_the_repositorys(repository):
    folders = model_folders(repository)
    # native_dir carries this machine's binaries: linux64 (FMI 2.0) and x86_64-linux (FMI 3.0)
    expected = {
        f"fmus/{version}/cs/{platform}/agvfmu/{__version__}/{model}"
        for version, platform in (("2.0", "linux64"), ("3.0", "x86_64-linux"))
        for model in ("AGVTrackerNative", "AGVPlantNative", "AGVReferenceNative")
    }
    assert {f.relative_to(repository).as_posix() for f in folders} == expected
    for folder in folders:
        model = folder.name
        names = {p.name for p in folder.iterdir()}
        wanted = {f"{model}.fmu", f"{model}_ref.csv", f"{model}_ref.opt", "ReadMe.md", "LICENSE.txt"}
        if model != "AGVReferenceNative":  # the reference has no inputs
            wanted.add(f"{model}_in.csv")
        assert names == wanted, folder
        assert "MIT" in (folder / "LICENSE.txt").read_text()


def test_fmpys_validator_finds_no_problem_in_any_folder(repository):
    for folder in model_folders(repository):
        assert validate_test_fmu(str(folder)) == [], folder
    fmus, results, problems = validate_repo(str(repository))
    # all six counted; it validates the FMI 2.0 ones itself (fmpy 0.3's repository check knows 1.0 and 2.0)
    assert (fmus, results, problems) == (6, 0, [])


@pytest.mark.parametrize("folder_index", range(6))
def test_an_importing_tool_reproduces_each_reference_result(repository, folder_index):
    folder = model_folders(repository)[folder_index]
    model = folder.name
    options = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    reference = read_csv(str(folder / f"{model}_ref.csv"))
    inputs = folder / f"{model}_in.csv"
    result = simulate_fmu(
        str(folder / f"{model}.fmu"), start_time=options["StartTime"], stop_time=options["StopTime"],
        step_size=options["StepSize"], output_interval=options["StepSize"],
        input=read_csv(str(inputs)) if inputs.exists() else None,
        output=[n for n in reference.dtype.names[1:]],
    )  # fmt: skip
    assert validate_result(result, reference, options["StartTime"], options["StopTime"]) is None
    # and closer than the cross-check's band: the same numbers where the tool records what it set
    if model != "AGVTrackerNative":  # fmpy records a feedthrough FMU's outputs after its step
        for name in reference.dtype.names[1:]:
            np.testing.assert_allclose(result[name], reference[name], rtol=0, atol=1e-9, err_msg=name)


def test_a_folder_without_the_six_fmus_is_refused(tmp_path):
    with pytest.raises(Exception, match="lacks AGVTrackerNative.fmu"):
        write_cross_check(tmp_path / "out", tmp_path)
    result = CliRunner().invoke(app, ["cross-check", str(tmp_path / "out"), "--fmu-dir", str(tmp_path)])
    assert result.exit_code == 1 and "lacks" in result.output


@pytest.mark.slow
def test_every_platform_of_agvfmu_build_native_gets_its_folders(native_all_dir, tmp_path):
    """With the FMUs agvfmu build --native writes: 3 models x (3 FMI 2.0 + 5 FMI 3.0 platforms)."""
    written = write_cross_check(tmp_path, native_all_dir)
    platforms = {(m.fmi_version, m.platform) for m in written}
    assert platforms == {
        ("2.0", "linux64"), ("2.0", "win64"), ("2.0", "darwin64"), ("3.0", "x86_64-linux"),
        ("3.0", "aarch64-linux"), ("3.0", "x86_64-windows"), ("3.0", "x86_64-darwin"), ("3.0", "aarch64-darwin"),
    }  # fmt: skip
    assert len(written) == 24
    for model in written:
        assert validate_test_fmu(str(model.folder)) == [], model.folder
    assert validate_repo(str(tmp_path))[2] == []
