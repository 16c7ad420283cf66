"""`agvfmu bench --json` measures every figure the issue names and writes it as a number."""

import json
import math
import os
import subprocess
import sys

from agvfmu.tools.bench.core import build_floor_fmus, law_batch_meval_s

KEYS = (
    "law_scalar_us",
    "law_batch_meval_s",
    "law_batch_meval_s_1e4",
    "law_batch_meval_s_1e6",
    "cosim_step_us",
    "cosim_floor_step_us",
    "cosim_ratio",
    "batch_sim_s",
    "native_chost_step_us",
    "pythonfmu_chost_step_us",
    "native_fmpy_step_us",
)


def test_bench_json_has_every_key_as_a_measured_number(tmp_path):
    path = tmp_path / "bench.json"
    # the real command in its own process, as a user runs it (the FMUs it loads stay out of ours)
    done = subprocess.run(
        [sys.executable, "-m", "agvfmu", "bench", "--quick", "--json", str(path)],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "COLUMNS": "200"},
    )
    assert done.returncode == 0, done.stdout + done.stderr
    figures = json.loads(path.read_text())
    for key in KEYS:
        value = figures[key]
        assert isinstance(value, float) and math.isfinite(value) and value > 0.0, key
    for key in KEYS[2:]:
        assert key in done.stdout
    assert figures["cosim_ratio"] == figures["cosim_step_us"] / figures["cosim_floor_step_us"]
    assert figures["machine"]["cpu_count"] >= 1 and figures["machine"]["python"]
    assert figures["sizes"]["quick"] is True
    # our FMUs do more than the trivial ones: a floor that cost as much would be a wrong floor
    assert figures["cosim_step_us"] > figures["cosim_floor_step_us"]


def test_floor_fmus_have_the_variables_of_ours_and_load_in_the_master(fmu_dir, tmp_path):
    from fmpy import read_model_description

    from agvfmu.sim.cosim import ClosedLoop
    from agvfmu.sim.scenarios import load_scenario

    floor = build_floor_fmus(fmu_dir, tmp_path / "floor")
    counts = {}
    for name, path in floor.items():
        ours = read_model_description(str(fmu_dir / f"{name}.fmu")).modelVariables
        theirs = read_model_description(str(path)).modelVariables
        assert [(v.name, v.type, v.causality) for v in theirs] == [
            (v.name, v.type, v.causality) for v in ours
        ]
        counts[name] = {c: sum(v.causality == c for v in theirs) for c in ("input", "parameter", "output")}
    assert counts["AGVReference"] == {"input": 0, "parameter": 7, "output": 7}
    assert counts["AGVTracker"] == {"input": 10, "parameter": 7, "output": 8}
    assert counts["AGVPlant"] == {"input": 2, "parameter": 15, "output": 5}
    with ClosedLoop(load_scenario("paper-circle"), step=0.01, fmus=floor) as loop:
        rows, _ = loop.run(3)
    assert len(rows) == 4 and all(row[6] == 0.0 for row in rows)  # the trivial plant never moves


def test_law_batch_rate_counts_evaluations():
    assert law_batch_meval_s(1000, repeats=1) > 0.0
