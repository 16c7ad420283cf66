"""Figures: PNG files of the size asked for, drawn without touching matplotlib's global state."""

import struct
import subprocess
import sys

from agvfmu.sim.scenarios import load_scenario
from agvfmu.sim.simulation import simulate
from agvfmu.tools.plotting import plot_result


def _png_size(path):
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n" and header[12:16] == b"IHDR"
    return struct.unpack(">II", header[16:24])


def test_plot_result_writes_a_png_of_the_documented_size(tmp_path):
    run = simulate(load_scenario("paper-circle"), 0.01, 2.0)
    path = plot_result(run, tmp_path / "figures" / "circle.png", "a title")
    assert path == tmp_path / "figures" / "circle.png"
    assert _png_size(path) == (1320, 935)  # 12 x 8.5 inches at 110 dpi
    assert path.stat().st_size > 20_000  # four panels of curves, not an empty canvas


def test_drawing_selects_no_backend_and_leaves_no_pyplot_figure(tmp_path):
    code = (
        "import os, sys; os.environ['MPLBACKEND'] = 'svg'\n"
        "import matplotlib; before = matplotlib.get_backend().lower()\n"
        "from pathlib import Path\n"
        "from agvfmu.sim.scenarios import load_scenario\n"
        "from agvfmu.sim.simulation import simulate\n"
        "from agvfmu.tools.plotting import plot_result\n"
        f"plot_result(simulate(load_scenario('paper-circle'), 0.01, 1.0), Path({str(tmp_path / 'a.png')!r}))\n"
        "assert matplotlib.get_backend().lower() == before, matplotlib.get_backend()\n"
        "assert 'matplotlib.pyplot' not in sys.modules or not sys.modules['matplotlib.pyplot'].get_fignums()\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "a.png").is_file()
