"""`agvfmu bench`: the one entry point to every benchmark group, its JSON, its verdicts and the
README block rendered from the committed results file.

No test here asserts a speed: the figures are checked for what they are made of (keys, sizes,
derivations, judgements against the issues' targets), never for how fast anything ran.
"""

import json
import math
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from agvfmu.tools.bench import figures as bench_figures
from agvfmu.tools.bench import readme
from agvfmu.tools.bench.core import build_floor_fmus
from agvfmu.tools.bench.figures import FIGURES, GROUPS, NOT_JUDGED, SIZES, judge
from agvfmu.tools.bench.run import planned_sizes, select_groups

ROOT = Path(__file__).resolve().parents[1]

# the targets as issues 5, 6 and 11 state them, written out here (not read from the product)
ISSUE_TARGETS = {
    "law_scalar_us": ("<=", 1.5),
    "law_batch_meval_s_1e4": (">=", 10.0),
    "cosim_ratio": ("<=", 1.3),
    "batch_sim_s": ("<=", 5.0),
    "native_chost_step_us": ("<=", 0.1),
    "native_chost_speedup": (">=", 200.0),
    "native_loop_ratio": ("<=", 1.2),
    "native_loop_chost_step_us": ("<=", 1.0),
}
# the sizes the issues define the targets at: cosim over 20 s at 1 ms, batch of 10,000 x 20 s at 10 ms,
# the all-native loop (paper circle) over 20 s at 1 ms
TARGETED_AT_FULL_SIZE_ONLY = {"cosim_ratio", "batch_sim_s", "native_loop_ratio", "native_loop_chost_step_us"}
ISSUE_5_KEYS = {
    "law_scalar_us",
    "law_batch_meval_s",
    "law_batch_meval_s_1e4",
    "law_batch_meval_s_1e6",
    "cosim_step_us",
    "cosim_floor_step_us",
    "cosim_ratio",
    "batch_sim_s",
}
ISSUE_6_KEYS = {"native_chost_step_us", "pythonfmu_chost_step_us", "native_fmpy_step_us"}
ISSUE_11_KEYS = {
    "native_loop_fmpy_step_us",
    "native_loop_floor_step_us",
    "native_loop_ratio",
    "native_loop_chost_step_us",
}


def _bench(tmp_path, *options):
    path = tmp_path / "bench.json"
    # the real command in its own process, as a user runs it (the FMUs it loads stay out of ours)
    done = subprocess.run(
        [sys.executable, "-m", "agvfmu", "bench", "--quick", "--json", str(path), *options],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "COLUMNS": "250"},
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return json.loads(path.read_text()), done.stdout


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One `agvfmu bench --quick --json` run of every group (the default), and what it printed."""
    return _bench(tmp_path_factory.mktemp("bench"), "--note", "test run")


def _row(stdout, key):
    rows = [line for line in stdout.splitlines() if f" {key} " in line]
    assert len(rows) == 1, (key, rows)
    return rows[0]


def _expected_judgement(key, value, full_size):
    comparison, bound = ISSUE_TARGETS[key]
    if key in TARGETED_AT_FULL_SIZE_ONLY and not full_size:
        return "not judged at this size"
    met = value <= bound if comparison == "<=" else value >= bound
    return "met" if met else f"missed by {round(abs(value - bound) / bound * 100.0)} %"


# -- the JSON of one run ----------------------------------------------------------------------


def test_the_json_holds_exactly_the_documented_keys(quick):
    result, _ = quick
    figure_keys = set(FIGURES)
    assert set(result) == {"run", "machine", "sizes", "judgements"} | figure_keys
    assert ISSUE_5_KEYS | ISSUE_6_KEYS | ISSUE_11_KEYS <= figure_keys
    assert set(result["sizes"]) == set(SIZES)
    assert set(result["judgements"]) == set(ISSUE_TARGETS)
    assert set(result["run"]) == {
        "started_utc",
        "wall_time_s",
        "groups",
        "load_average_before",
        "load_average_after",
        "note",
    }
    assert result["run"]["groups"] == ["core", "native", "gateway"] and result["run"]["note"] == "test run"
    machine = result["machine"]
    assert set(machine) == {
        "platform",
        "processor",
        "cpu_model",
        "cpu_count",
        "python",
        "implementation",
        "numpy",
        "fmpy",
        "pythonfmu",
    }
    assert machine["cpu_count"] == os.cpu_count() and machine["numpy"] == np.__version__
    for key in figure_keys:
        value = result[key]
        if FIGURES[key].group == "gateway" and value is None:
            continue  # null: nothing was measured (e.g. no setpoint at all)
        assert isinstance(value, float) and math.isfinite(value), key


@pytest.mark.slow
def test_a_run_of_some_groups_holds_exactly_their_keys(tmp_path):
    result, stdout = _bench(tmp_path, "--only", "core,native", "--skip", "native")
    expected = {k for k, f in FIGURES.items() if f.group == "core"}
    assert set(result) - {"run", "machine", "sizes", "judgements"} == expected
    assert result["run"]["groups"] == ["core"]
    assert set(result["sizes"]) == {k for k, (group, _) in SIZES.items() if group in ("", "core")}
    assert set(result["judgements"]) == {
        "law_scalar_us",
        "law_batch_meval_s_1e4",
        "cosim_ratio",
        "batch_sim_s",
    }
    assert "native_chost_step_us" not in stdout and "gateway_" not in stdout


def test_derived_figures_are_computed_from_their_parts(quick):
    r, _ = quick
    assert r["cosim_ratio"] == r["cosim_step_us"] / r["cosim_floor_step_us"]
    assert r["cosim_adapter_us"] == r["cosim_step_us"] - r["cosim_floor_step_us"] - r["core_step_us"]
    assert r["native_chost_speedup"] == r["pythonfmu_chost_step_us"] / r["native_chost_step_us"]
    assert r["native_loop_ratio"] == r["native_loop_fmpy_step_us"] / r["native_loop_floor_step_us"]
    assert r["native_loop_gain"] == r["native_loop_pythonfmu_step_us"] / r["native_loop_fmpy_step_us"]
    assert r["law_batch_meval_s"] == r["law_batch_meval_s_1e4"]
    assert r["law_batch_meval_s_1e4"] != r["law_batch_meval_s_1e6"]  # two measurements, not one copied


def test_the_sizes_are_those_of_a_quick_run(quick):
    sizes = quick[0]["sizes"]
    assert sizes["quick"] is True
    assert (sizes["cosim_step_s"], sizes["cosim_stop_time_s"]) == (1e-3, 2.0)
    assert (sizes["batch_sim_runs"], sizes["batch_sim_stop_time_s"], sizes["batch_sim_step_s"]) == (
        1000,
        20.0,
        0.01,
    )
    assert sizes["gateway_seconds"] == 1.0 and sizes["gateway_rates_hz"] == [25, 100]
    assert (sizes["native_loop_step_s"], sizes["native_loop_stop_time_s"], sizes["native_loop_repeats"]) == (
        1e-3,
        2.0,
        1,
    )
    assert sizes == planned_sizes(GROUPS, quick=True)


def test_the_gateway_figures_are_each_measurement_in_its_place(quick):
    r, _ = quick
    sizes = r["sizes"]
    for law in ("inprocess", "fmu"):
        for rate in sizes["gateway_rates_hz"]:
            key = f"gateway_{law}_{rate}hz_"
            median, p99, largest = r[key + "median_ms"], r[key + "p99_ms"], r[key + "max_ms"]
            assert 0.0 <= median <= p99 <= largest, key
            assert 0.0 <= r[key + "wire_median_ms"] <= r[key + "wire_p99_ms"], key
            assert r[key + "served"] > 0.0, key  # gateway.measure counts against seconds x rate; may pass 1
    assert r["gateway_highest_rate_hz"] in [0.0] + [float(rate) for rate in sizes["gateway_ladder_hz"]]


# -- targets: the right target, judged only at its size ---------------------------------------


def test_the_json_and_the_table_judge_each_target_of_the_issues(quick):
    r, stdout = quick
    for key in ISSUE_TARGETS:
        expected = _expected_judgement(key, r[key], full_size=False)
        assert r["judgements"][key] == expected, key
        row = _row(stdout, key)
        assert expected in row and f"{ISSUE_TARGETS[key][0]} {ISSUE_TARGETS[key][1]:g}" in row, row
    for key in TARGETED_AT_FULL_SIZE_ONLY:
        assert r["judgements"][key] == "not judged at this size"
        assert " met " not in _row(stdout, key)


FULL = planned_sizes(GROUPS, quick=False)


@pytest.mark.parametrize(
    "key, value, sizes, expected",
    [
        ("batch_sim_s", 4.9, FULL, "met"),
        ("batch_sim_s", 6.0, FULL, "missed by 20 %"),
        ("batch_sim_s", 0.5, {**FULL, "batch_sim_runs": 1000}, NOT_JUDGED),
        ("batch_sim_s", 0.5, {**FULL, "batch_sim_step_s": 0.02}, NOT_JUDGED),
        ("cosim_ratio", 1.29, FULL, "met"),
        ("cosim_ratio", 1.56, FULL, "missed by 20 %"),
        ("cosim_ratio", 1.0, {**FULL, "cosim_stop_time_s": 2.0}, NOT_JUDGED),
        ("law_scalar_us", 1.5, {**FULL, "law_scalar_calls": 10}, "met"),
        ("law_scalar_us", 1.8, FULL, "missed by 20 %"),
        ("law_batch_meval_s_1e4", 10.5, FULL, "met"),
        ("law_batch_meval_s_1e4", 8.0, FULL, "missed by 20 %"),
        ("law_batch_meval_s_1e6", 1.0, FULL, ""),
        ("native_chost_step_us", 0.09, FULL, "met"),
        ("native_chost_step_us", 0.15, FULL, "missed by 50 %"),
        ("native_chost_speedup", 250.0, FULL, "met"),
        ("native_chost_speedup", 150.0, FULL, "missed by 25 %"),
        ("cosim_step_us", 1e9, FULL, ""),
        ("native_loop_ratio", 1.19, FULL, "met"),
        ("native_loop_ratio", 1.44, FULL, "missed by 20 %"),
        ("native_loop_ratio", 1.0, {**FULL, "native_loop_stop_time_s": 2.0}, NOT_JUDGED),
        ("native_loop_chost_step_us", 0.9, FULL, "met"),
        ("native_loop_chost_step_us", 1.5, FULL, "missed by 50 %"),
        ("native_loop_chost_step_us", 0.5, {**FULL, "native_loop_step_s": 0.01}, NOT_JUDGED),
        ("native_loop_fmpy_step_us", 1e9, FULL, ""),
    ],
)
def test_judge_compares_with_the_right_target_at_its_size(key, value, sizes, expected):
    assert judge(key, value, sizes) == expected


def test_a_full_run_judges_every_target():
    """The full sizes are the ones the targets are defined for: nothing is left unjudged."""
    for key, (_, bound) in ISSUE_TARGETS.items():
        for value in (bound * 0.5, bound * 2.0):
            assert judge(key, value, FULL) == _expected_judgement(key, value, full_size=True), (key, value)
    assert (FULL["batch_sim_runs"], FULL["cosim_stop_time_s"], FULL["cosim_step_s"]) == (10_000, 20.0, 1e-3)
    assert (FULL["native_loop_stop_time_s"], FULL["native_loop_step_s"]) == (20.0, 1e-3)


def test_groups_are_chosen_by_name_and_a_wrong_name_is_refused():
    assert select_groups() == ("core", "native", "gateway")
    assert select_groups(only=("gateway", "core")) == ("core", "gateway")
    assert select_groups(skip=("gateway",)) == ("core", "native")
    with pytest.raises(ValueError, match="unknown benchmark group bogus"):
        select_groups(only=("bogus",))
    with pytest.raises(ValueError, match="no benchmark group left"):
        select_groups(only=("core",), skip=("core",))
    done = subprocess.run(
        [sys.executable, "-m", "agvfmu", "bench", "--skip", "bogus"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode != 0 and "unknown benchmark group bogus" in done.stdout + done.stderr


# -- the floor FMUs ---------------------------------------------------------------------------


def _outputs(instance):
    values = {}
    for v in instance.model_description.modelVariables:
        if v.causality == "output":
            getter = {"Real": instance.fmu.getReal, "Boolean": instance.fmu.getBoolean}[v.type]
            values[v.name] = getter([v.valueReference])[0]
    return values


def _drive(path, steps=5):
    """Outputs after initialization and after each of ``steps`` steps with non-zero inputs."""
    from agvfmu.fmi.instance import FMUInstance

    with FMUInstance(path) as instance:
        instance.setup({})
        seen = [_outputs(instance)]
        inputs = [v for v in instance.model_description.modelVariables if v.causality == "input"]
        for k in range(steps):
            for i, v in enumerate(inputs):
                instance.set_value(v.name, 0.3 + 0.1 * i + 0.05 * k)
            instance.call("doStep", k * 0.01, 0.01)
            seen.append(_outputs(instance))
    return seen


@pytest.fixture(scope="module")
def floor(fmu_dir, tmp_path_factory):
    return build_floor_fmus(fmu_dir, tmp_path_factory.mktemp("floor"))


def test_floor_fmus_have_the_variables_of_ours(fmu_dir, floor):
    assert set(floor) == {"AGVReference", "AGVTracker", "AGVPlant"}
    for name, path in floor.items():
        ours = read_model_description(str(fmu_dir / f"{name}.fmu")).modelVariables
        theirs = read_model_description(str(path)).modelVariables
        assert [(v.name, v.type, v.causality, v.variability) for v in theirs] == [
            (v.name, v.type, v.causality, v.variability) for v in ours
        ], name
    tracker = read_model_description(str(floor["AGVTracker"])).modelVariables
    assert (
        sum(v.causality == "input" for v in tracker) == 10
        and sum(v.causality == "output" for v in tracker) == 8
    )


def test_floor_fmus_do_nothing_where_ours_compute(fmu_dir, floor):
    for name, path in floor.items():
        seen = _drive(path)
        start = {k: (False if isinstance(v, bool) else 0.0) for k, v in seen[0].items()}
        assert all(outputs == start for outputs in seen), (name, seen)
        # the same drive moves the real FMU's outputs: the check above can tell the two apart
        real = _drive(fmu_dir / f"{name}.fmu")
        assert any(outputs != real[0] for outputs in real[1:]), name


def test_the_master_drives_the_floor_fmus(floor):
    from agvfmu.sim.cosim import ClosedLoop
    from agvfmu.sim.scenarios import load_scenario

    with ClosedLoop(load_scenario("paper-circle"), step=0.01, fmus=floor) as loop:
        rows, _ = loop.run(3)
    assert len(rows) == 4 and all(row[1:].tolist() == [0.0] * (len(row) - 1) for row in np.asarray(rows))


# -- the native floor FMUs ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def native_floor(native_dir, tmp_path_factory):
    from agvfmu.fmi.native.build import NATIVE_MODELS, fmu_file
    from agvfmu.tools.bench.native import build_floor_native_fmus

    native = {model: native_dir / fmu_file(identifier, "2.0") for model, identifier in NATIVE_MODELS.items()}
    return native, build_floor_native_fmus(native, tmp_path_factory.mktemp("native_floor"))


def test_native_floor_fmus_have_the_variables_of_the_native_ones_and_do_nothing(native_floor):
    from fmpy.validation import validate_fmu

    native, floor = native_floor
    assert set(floor) == {"AGVReference", "AGVTracker", "AGVPlant"}
    for name, path in floor.items():
        ours, theirs = read_model_description(str(native[name])), read_model_description(str(path))
        assert [
            (v.name, v.type, v.causality, v.variability, v.valueReference) for v in theirs.modelVariables
        ] == [(v.name, v.type, v.causality, v.variability, v.valueReference) for v in ours.modelVariables], (
            name
        )
        assert theirs.guid == ours.guid and validate_fmu(str(path)) == [], name
        with zipfile.ZipFile(path) as archive:
            assert [n for n in archive.namelist() if not n.endswith("/")] == [
                f"binaries/linux64/{ours.coSimulation.modelIdentifier}.so",
                "modelDescription.xml",
            ]
        seen = _drive(path)
        start = {k: (False if isinstance(v, bool) else 0.0) for k, v in seen[0].items()}
        assert all(outputs == start for outputs in seen), (name, seen)
        real = _drive(native[name])  # the same drive moves the native FMU's outputs
        assert any(outputs != real[0] for outputs in real[1:]), name


def test_the_master_drives_the_native_floor_fmus_and_the_bench_times_the_loops(native_floor, fmu_dir):
    from agvfmu.sim.cosim import ClosedLoop
    from agvfmu.sim.scenarios import load_scenario
    from agvfmu.tools.bench.native import native_loop_costs

    native, floor = native_floor
    with ClosedLoop(load_scenario("paper-circle"), step=0.01, fmus=floor) as loop:
        rows, _ = loop.run(3)
    assert len(rows) == 4 and all(row[1:].tolist() == [0.0] * (len(row) - 1) for row in np.asarray(rows))
    costs = native_loop_costs(fmu_dir, native["AGVTracker"].parent, step=0.01, stop_time=0.2, repeats=1)
    assert all(math.isfinite(v) and v > 0.0 for v in vars(costs).values()), costs


# -- the README block: generated from the committed results file -------------------------------


def test_the_readme_block_is_what_the_committed_results_render():
    results = json.loads((ROOT / readme.RESULTS_NAME).read_text(encoding="utf-8"))
    block = readme.block_of((ROOT / "README.md").read_text(encoding="utf-8"))
    assert block == readme.render(results), "run python -m agvfmu.tools.bench.readme"
    assert results["sizes"]["quick"] is False and results["run"]["groups"] == list(GROUPS)
    assert set(results) == {"run", "machine", "sizes", "judgements"} | set(FIGURES)


def test_the_readme_tool_rewrites_and_checks_the_block(quick, tmp_path):
    result, _ = quick
    (tmp_path / "r.json").write_text(json.dumps(result))
    page = tmp_path / "README.md"
    page.write_text("# title\n\n<!-- bench:start old -->\nstale\n<!-- bench:end -->\n\n## after\n")
    args = ["--readme", str(page), "--results", str(tmp_path / "r.json")]
    assert readme.main([*args, "--check"]) == 1
    assert readme.main(args) == 0
    text = page.read_text()
    assert text.startswith("# title\n\n" + readme.START) and text.endswith(readme.END + "\n\n## after\n")
    assert readme.main([*args, "--check"]) == 0
    page.write_text(text.replace("| met |", "| missed |", 1))
    assert readme.main([*args, "--check"]) == 1


def test_the_block_words_each_figure_as_measured_in_this_run(quick):
    result, _ = quick
    block = readme.render(result)
    m = result["machine"]
    assert (
        f"{m['cpu_count']} CPUs" in block and m["python"] in block and result["run"]["started_utc"] in block
    )
    assert "--quick" in block and "test run." in block
    rows = {line.split(" | ")[0].strip("| `"): line for line in block.splitlines() if line.startswith("| `")}
    assert set(rows) == {k for k, f in FIGURES.items() if f.group != "gateway"}
    assert "1,000 runs of 20 s at h = 0.01 s" in rows["batch_sim_s"] and "1 repeat " in rows["batch_sim_s"]
    assert rows["batch_sim_s"].endswith("| <= 5 | not judged at this size |")
    assert "7 repeats" not in block and "3 repeats" in rows["law_scalar_us"]
    assert f"{result['sizes']['gateway_seconds']:g} s of poses" in block


def test_the_documented_figures_and_sizes_agree():
    for key, figure in FIGURES.items():
        assert figure.group in GROUPS, key
        assert (figure.repeats == "") == bool(figure.parts), key  # measured, or derived
        assert figure.repeats == "" or SIZES[figure.repeats][0] == figure.group, key
        assert all(part in FIGURES for part in figure.parts), key
    for key, target in bench_figures.TARGETS.items():
        assert set(target.defined_at) <= set(SIZES), key
