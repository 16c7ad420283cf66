"""The command line starts light: importing it, ``--version`` and every ``COMMAND -h`` load none
of the heavy packages (each command imports what it runs when it runs), and the option defaults
written out for that (the MAVLink commands') are the configurations' own.

How long startup takes is measured, not asserted: ``python -m agvfmu.tools.bench.startup``.
"""

import dataclasses
import json
import os
import subprocess
import sys

import pytest

HEAVY = ("scipy", "dask", "distributed", "matplotlib", "ziglang", "numpy", "pymavlink", "fmpy", "serial",
         "pydantic")  # fmt: skip
"""Never imported to start the command line; the first four are the issue's, the rest cost as much
(pydantic: typer's type coercion, which COMMAND -h does not need)."""

COMMANDS = ("build", "simulate", "paper", "scenarios", "info", "validate", "bench", "tune", "gateway",
            "simrover", "identify", "plot")  # fmt: skip


def _loaded_after(code: str) -> list[str]:
    """The heavy packages a fresh interpreter has imported after running ``code``."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))\n"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_importing_the_command_line_imports_nothing_heavy():
    assert _loaded_after("import agvfmu.cli.main") == []


@pytest.mark.parametrize("args", [["--version"], ["-h"], *([c, "-h"] for c in COMMANDS)], ids=" ".join)
def test_version_and_every_help_run_without_anything_heavy(args):
    code = (
        "import sys\n"
        "from agvfmu.cli.main import main\n"
        f"sys.argv = ['agvfmu', *{args!r}]\n"
        "import contextlib, io\n"
        "out = io.StringIO()\n"
        "with contextlib.redirect_stdout(out):\n"
        "    try:\n"
        "        main()\n"
        "    except SystemExit as stop:\n"
        "        assert stop.code == 0, stop.code\n"
        "assert out.getvalue().strip(), 'printed nothing'\n"
    )
    assert _loaded_after(code) == []


def test_the_mavlink_options_defaults_are_the_configurations_own():
    from agvfmu.cli import identify, mavlink, simrover
    from agvfmu.mavlink.gateway import GatewayConfig
    from agvfmu.mavlink.identify import IdentifyConfig
    from agvfmu.mavlink.simrover import FRAMES, SimRoverOptions
    from agvfmu.mavlink.vehicle import OnExit

    for written, config in (
        (mavlink._GATEWAY, GatewayConfig()),
        (identify._IDENTIFY, IdentifyConfig()),
        (simrover._ROVER, SimRoverOptions()),
    ):
        for name, value in vars(written).items():
            own = getattr(config, name)
            assert (own.value if isinstance(own, OnExit) else own) == value, (type(config).__name__, name)
    assert [c.value for c in mavlink.ExitChoice] == [e.value for e in OnExit]
    assert simrover.FRAME_NAMES == tuple(FRAMES)
    fields = {f.name for f in dataclasses.fields(GatewayConfig)}
    assert set(mavlink._GATEWAY_FLAGS) <= fields and set(identify._IDENTIFY_FLAGS) <= {
        f.name for f in dataclasses.fields(IdentifyConfig)
    }


def test_every_option_shows_one_default():
    done = subprocess.run(
        [sys.executable, "-m", "agvfmu", "gateway", "-h"], capture_output=True, text=True, timeout=120,
        env={**os.environ, "COLUMNS": "400"},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    for line in done.stdout.splitlines():
        assert line.count("[default:") <= 1, line
    assert "[default: --rate]" in " ".join(done.stdout.split())
