"""The README's Python snippets run as written, so the README cannot drift from the code.

Each ```python block runs alone, in a fresh interpreter, in a folder whose ``build/`` holds
the FMUs and the SSP package (what ``agvfmu build`` writes)."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from agvfmu.sim.ssp import SYSTEM_NAME, pack_ssp

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"^```python\n(.*?)^```$", README.read_text(encoding="utf-8"), re.S | re.M)


def test_the_readme_has_python_snippets():
    assert len(BLOCKS) >= 3


@pytest.fixture(scope="module")
def workdir(fmu_dir, tmp_path_factory):
    folder = tmp_path_factory.mktemp("readme")
    build = folder / "build"
    shutil.copytree(fmu_dir, build)
    pack_ssp(build, build / f"{SYSTEM_NAME}.ssp")
    return folder


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_a_readme_snippet_runs_as_written(workdir, index):
    done = subprocess.run(
        [sys.executable, "-c", BLOCKS[index]], cwd=workdir, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, f"README snippet {index + 1}:\n{BLOCKS[index]}\n{done.stderr[-3000:]}"
