"""The folders are the layers: each module imports only from its own layer or below, and the
module import graph has no circle."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "agvfmu"

# package folder (or top-level module) -> layer; a module may import only layers <= its own
LAYERS = {
    "_version": 0, "errors": 0, "paths": 0,
    "core": 1,
    "fmi": 2,
    "sim": 3,
    "mavlink": 4,
    "tools": 5, "onboard": 5,
    "cli": 6, "__main__": 6,
}  # fmt: skip
LAYER_NAMES = {0: "base", 1: "core", 2: "fmi", 3: "sim", 4: "mavlink", 5: "tools", 6: "cli"}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every agvfmu module this file imports, at any depth of the file (absolute names)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "agvfmu")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "agvfmu":
                continue
            for alias in node.names:  # "from . import codegen" imports a module
                candidate = f"{target}.{alias.name}"
                found.add(candidate if _is_module(candidate) else target)
    return found


def _is_module(name: str) -> bool:
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _layer(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:  # agvfmu/__init__.py re-exports the core
        return LAYERS["core"]
    return LAYERS[parts[1]]


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def test_every_module_belongs_to_a_layer():
    assert {m.split(".")[1] for m in MODULES if "." in m} <= set(LAYERS)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_a_module_imports_only_its_own_layer_or_below(module):
    own = _layer(module)
    upward = sorted(i for i in _imports(MODULES[module]) if _layer(i) > own)
    assert not upward, f"{module} ({LAYER_NAMES[own]}) imports from above: {upward}"


def test_the_core_imports_nothing_of_agvfmu_but_the_core():
    for module, path in MODULES.items():
        if module.startswith("agvfmu.core"):
            outside = sorted(i for i in _imports(path) if not i.startswith("agvfmu.core"))
            assert not outside, f"{module} imports {outside}"


def test_the_fmu_scripts_import_only_the_core_and_the_carried_fmi_modules():
    carried = {"agvfmu.core", "agvfmu.fmi.interface", "agvfmu.fmi.slave"}
    for script in sorted((ROOT / "fmu_src").glob("*.py")):
        imported = _imports(script)
        assert imported and imported <= carried, f"{script.name} imports {sorted(imported - carried)}"


def test_the_module_graph_has_no_circle():
    graph = {m: {i for i in _imports(p) if i in MODULES and i != m} for m, p in MODULES.items()}
    # a package's __init__ may re-export its own submodules; that is not a circle of logic
    for m in graph:
        graph[m] = {i for i in graph[m] if not (MODULES[m].name == "__init__.py" and i.startswith(m + "."))}
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle = path[path.index(nxt) :] + [nxt] if nxt in path else [node, nxt]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])


def test_no_test_helper_ships_in_the_product():
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        assert "import pytest" not in text and "tests." not in text.replace("contests.", ""), path


def _fresh(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    "module, check",
    [
        ("agvfmu.mavlink.link", "import os; assert 'MAVLINK20' not in os.environ, 'MAVLINK20 was set'"),
        (
            "agvfmu.tools.plotting",
            "import matplotlib; assert matplotlib.get_backend().lower() == before, matplotlib.get_backend()",
        ),
        (
            "agvfmu.sim.ssp",
            "from xml.etree import ElementTree as ET; "
            "assert 'http://ssp-standard.org/SSP1/SystemStructureDescription' not in ET._namespace_map",
        ),
    ],
)
def test_importing_a_module_changes_no_process_wide_state(module, check):
    code = (
        "import os; os.environ.pop('MAVLINK20', None); os.environ['MPLBACKEND'] = 'svg'\n"
        "import matplotlib; before = matplotlib.get_backend().lower()\n"
        f"import {module}\n{check}\n"
    )
    done = _fresh(code)
    assert done.returncode == 0, done.stderr


@pytest.mark.slow
def test_python_dash_m_agvfmu_cli_knows_every_command():
    for command in (
        "build",
        "simulate",
        "paper",
        "scenarios",
        "plot",
        "bench",
        "tune",
        "gateway",
        "simrover",
    ):
        done = subprocess.run(
            [sys.executable, "-m", "agvfmu.cli", command, "--help"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 0 and "Usage" in done.stdout, (command, done.stdout + done.stderr)
